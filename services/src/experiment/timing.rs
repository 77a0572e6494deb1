//! The in-process chain of `inproc::run_inproc` with a clock around every stage call, so the
//! alpha experiment measures the compute time per control decision of the real chain.
//!
//! The clock lives here, in the services shell; the stages in `common`/`sim` never read one.
//! The loop is the one of `run_inproc` itself (`run_inproc_hooked` with a clock as the stage
//! hook), which the tests check by comparing the traces of both.

use crate::report::finish::RunResult;
use crate::run::config::Run;
use crate::run::factory::drivers;
use crate::run::inproc::{Stage, StageHook, run_inproc_hooked};
use anyhow::Result;
use std::time::Instant;

/// Wall-clock seconds of each stage call, one entry per control decision (cycle).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// The simulated camera's render (on a robot: the sensor, not compute).
    pub camera: Vec<f64>,
    /// Feature extraction (multi-scale LoG blobs, colour, 3D).
    pub features: Vec<f64>,
    /// Aspect inference (generalized Hough scoring, new aspects).
    pub aspects: Vec<f64>,
    /// The learner: belief update of counts and rewards, and the strategy's choice.
    pub learner: Vec<f64>,
}

/// Which stage calls count as the compute of one control decision.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ComputeScope {
    /// Everything the robot's computer does from a frame to the command: feature extraction,
    /// aspect inference and the learner (the simulated render and actuator stand in for the
    /// camera and the motion, so they are not compute).
    Chain,
    /// Only the learner's step (model update and the strategy's choice), the paper's notion in
    /// which random exploration needs no computation.
    Decision,
}

impl ComputeScope {
    /// The name used in files and messages.
    pub fn name(self) -> &'static str {
        match self {
            ComputeScope::Chain => "chain",
            ComputeScope::Decision => "decision",
        }
    }
}

impl StageTimes {
    /// Seconds of compute of each decision under `scope`.
    pub fn compute(&self, scope: ComputeScope) -> Vec<f64> {
        match scope {
            ComputeScope::Decision => self.learner.clone(),
            ComputeScope::Chain => self
                .features
                .iter()
                .zip(&self.aspects)
                .zip(&self.learner)
                .map(|((f, a), l)| f + a + l)
                .collect(),
        }
    }
}

/// A finished run and the time its stages took per decision.
pub struct TimedRun {
    pub result: RunResult,
    pub times: StageTimes,
}

/// The hook that records the wall-clock seconds of the camera, features, aspects and learner
/// calls (the monitor and the actuator run unclocked).
struct StageClock {
    times: StageTimes,
}

impl StageHook for StageClock {
    fn stage<R>(&mut self, stage: Stage, call: impl FnOnce() -> R) -> R {
        let times = match stage {
            Stage::Camera => &mut self.times.camera,
            Stage::Features => &mut self.times.features,
            Stage::Aspects => &mut self.times.aspects,
            Stage::Learner => &mut self.times.learner,
            Stage::Monitor | Stage::Actuator => return call(),
        };
        let start = Instant::now();
        let out = call();
        times.push(start.elapsed().as_secs_f64());
        out
    }
}

/// Runs all five stages in this process until the learner is done, timing every stage call.
/// The monitor (evaluation against ground truth) runs outside the clocks.
pub fn run_timed(run: &Run) -> Result<TimedRun> {
    let (camera, actuator) = drivers(run)?;
    let mut clock = StageClock {
        times: StageTimes::default(),
    };
    let result = run_inproc_hooked(run, camera, actuator, &mut |_| {}, &mut clock)?;
    Ok(TimedRun {
        result,
        times: clock.times,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::config::LoopArgs;
    use crate::run::config::RunSpec;
    use crate::run::inproc::run_inproc;
    use crate::run::mode::Mode;

    pub(crate) fn small_run(strategy: &str, actions: u64) -> Run {
        let args = LoopArgs {
            max_actions: actions,
            ..LoopArgs::default()
        };
        RunSpec::from_args(&args, "t".into(), strategy, 1, Mode::Inproc, "sim", "sim")
            .and_then(RunSpec::validate)
            .expect("valid run")
    }

    /// The timed loop is the loop of `run_inproc`: the same trace, and one time per stage and
    /// cycle (the learner's final DONE cycle included).
    #[test]
    fn the_timed_chain_is_the_inproc_chain() {
        let run = small_run("im", 12);
        let timed = run_timed(&run).expect("timed run");
        let plain = run_inproc(&run, &mut |_| {}).expect("plain run");
        assert!(crate::experiment::same_trace(
            timed.result.monitor.rows(),
            plain.monitor.rows()
        ));
        assert_eq!(timed.result.learner, plain.learner);
        let cycles = timed.result.monitor.rows().len() + 1;
        let t = &timed.times;
        for stage in [&t.camera, &t.features, &t.aspects, &t.learner] {
            assert_eq!(stage.len(), cycles);
            assert!(stage.iter().all(|s| s.is_finite() && *s >= 0.0));
        }
        // Feature extraction of a 640x480 frame cannot take zero time.
        assert!(t.features.iter().all(|s| *s > 0.0));
        let chain = t.compute(ComputeScope::Chain);
        let decision = t.compute(ComputeScope::Decision);
        for i in 0..cycles {
            assert_eq!(chain[i], t.features[i] + t.aspects[i] + t.learner[i]);
            assert_eq!(decision[i], t.learner[i]);
        }
    }
}
