//! Tests of the fault flow through the real chain (render, blobs, aspects, learner): drivers
//! that fail for a while and come back, against the same run without faults.

use crate::report::finish::RunResult;
use crate::run::config::LoopArgs;
use crate::run::config::{Run, RunSpec};
use crate::run::inproc::run_inproc_with;
use crate::run::mode::Mode;
use imsl_common::driver::{ActuatorDriver, CameraDriver, DriverFault};
use imsl_common::msg::{Fault, FrameHeader};
use imsl_sim::drivers::{SimActuator, SimCamera};
use std::collections::BTreeSet;

/// The noisy room without sensor or actuation noise: every driver call is a pure function of
/// the pose, so a faulted run that retries can be compared with an unfaulted one exactly.
fn quiet_room(actions: u64, seed: u64) -> Run {
    let args = LoopArgs {
        world: "room-noisy".into(),
        max_actions: actions,
        ..LoopArgs::default()
    };
    let mut spec = RunSpec::from_args(
        &args,
        "faults".into(),
        "im",
        seed,
        Mode::Inproc,
        "sim",
        "sim",
    )
    .expect("spec");
    let mut toml = spec.world_toml.clone();
    for (from, to) in [
        ("rgb_std = 0.01", "rgb_std = 0.0"),
        ("depth_std = 0.001", "depth_std = 0.0"),
        ("noise_std = 0.03", "noise_std = 0.0"),
        ("p_stuck = 0.05", "p_stuck = 0.0"),
    ] {
        assert!(
            toml.contains(from),
            "the room-noisy world no longer has '{from}'"
        );
        toml = toml.replace(from, to);
    }
    spec.world_toml = toml;
    spec.validate().expect("valid run")
}

/// A camera whose captures number `fail` (0-based call index) report a fault.
struct FaultyCamera {
    inner: SimCamera,
    fail: BTreeSet<usize>,
    calls: usize,
}

impl CameraDriver for FaultyCamera {
    fn describe(&self) -> String {
        format!("faulty {}", self.inner.describe())
    }

    fn format(&self) -> FrameHeader {
        self.inner.format()
    }

    fn capture(
        &mut self,
        k: u64,
        theta: f64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) -> Result<(), DriverFault> {
        let call = self.calls;
        self.calls += 1;
        if self.fail.contains(&call) {
            // A half-written frame, as a camera that drops out mid-transfer leaves it.
            let half = payload.len() / 2;
            payload[..half].fill(200);
            return Err(DriverFault::new(Fault::Disconnected, "camera unplugged"));
        }
        self.inner.capture(k, theta, header, payload)
    }
}

/// An actuator whose moves number `fail` (0-based call index of `execute`) fail without
/// moving; while a failure is the latest event, `pose` fails too (an unplugged device).
struct FaultyActuator {
    inner: SimActuator,
    fail: BTreeSet<usize>,
    calls: usize,
    down: bool,
}

impl ActuatorDriver for FaultyActuator {
    fn describe(&self) -> String {
        format!("faulty {}", self.inner.describe())
    }

    fn pose(&mut self) -> Result<f64, DriverFault> {
        if self.down {
            return Err(DriverFault::new(Fault::Disconnected, "no answer"));
        }
        ActuatorDriver::pose(&mut self.inner)
    }

    fn execute(&mut self, k: u64, action: u32, theta: f64) -> Result<f64, DriverFault> {
        let call = self.calls;
        self.calls += 1;
        self.down = self.fail.contains(&call);
        if self.down {
            return Err(DriverFault::new(Fault::Timeout, "move not confirmed"));
        }
        self.inner.execute(k, action, theta)
    }
}

fn run_with(run: &Run, camera_fail: &[usize], actuator_fail: &[usize]) -> RunResult {
    let camera = FaultyCamera {
        inner: SimCamera::new(&run.world, run.spec.seed),
        fail: camera_fail.iter().copied().collect(),
        calls: 0,
    };
    let actuator = FaultyActuator {
        inner: SimActuator::new(&run.world, run.spec.seed),
        fail: actuator_fail.iter().copied().collect(),
        calls: 0,
        down: false,
    };
    run_inproc_with(run, Box::new(camera), Box::new(actuator), &mut |_| {}).expect("run")
}

/// What was learned: the action sequence, the graph and the aspects.
fn learned(r: &RunResult) -> (Vec<u32>, String, String) {
    let actions = r.monitor.rows().iter().map(|row| row.action).collect();
    let atg = serde_json::to_string(r.learner.atg()).expect("atg json");
    let bank = serde_json::to_string(&r.bank).expect("bank json");
    (actions, atg, bank)
}

const ACTIONS: u64 = 40;

#[test]
fn transient_camera_faults_are_no_observation_and_change_nothing_learned() {
    let run = quiet_room(ACTIONS, 3);
    let clean = run_with(&run, &[], &[]);
    // The first frame, two frames in a row and a later one carry no image.
    let faulted = run_with(&run, &[0, 7, 8, 21], &[]);
    assert_eq!(faulted.monitor.progress().faults, 4);
    assert_eq!(clean.monitor.progress().faults, 0);
    // No aspect from a faulted frame, no count from an unobserved outcome, the same draws:
    // once the camera is back the run learns exactly what the unfaulted run learns.
    assert_eq!(learned(&faulted), learned(&clean));
    assert_eq!(faulted.learner.updates(), clean.learner.updates());
    assert_eq!(faulted.learner.actions_taken(), ACTIONS);
    assert_eq!(faulted.learner.faults(), 0, "the learner never saw a fault");
    // The rows after a fault say so.
    let marked = faulted.monitor.rows().iter().filter(|r| r.fault).count();
    assert_eq!(marked, 3, "one marked row after each run of faulted frames");
    assert!(clean.monitor.rows().iter().all(|r| !r.fault));
}

#[test]
fn failed_actions_are_retried_not_counted_and_the_run_recovers() {
    let run = quiet_room(ACTIONS, 5);
    let clean = run_with(&run, &[], &[]);
    // One failed move, then a device that is gone for three attempts.
    let faulted = run_with(&run, &[], &[2, 10, 11, 12]);
    assert_eq!(faulted.monitor.progress().faults, 4);
    assert_eq!(learned(&faulted), learned(&clean));
    assert_eq!(faulted.learner.updates(), clean.learner.updates());
    assert_eq!(faulted.learner.actions_taken(), ACTIONS);
    let marked = faulted.monitor.rows().iter().filter(|r| r.fault).count();
    assert_eq!(marked, 2);
}

#[test]
fn camera_and_actuator_faulting_together_recover() {
    let run = quiet_room(ACTIONS, 8);
    let clean = run_with(&run, &[], &[]);
    // Move 4 fails and the frame after it has no image, then the camera fails once more
    // during the retry; separately a camera fault at frame 15.
    let faulted = run_with(&run, &[5, 6, 15 + 2], &[4]);
    assert_eq!(faulted.monitor.progress().faults, 3);
    assert_eq!(learned(&faulted), learned(&clean));
}

#[test]
fn unfaulted_runs_are_unchanged_by_the_wrappers() {
    // The wrappers without faults give the plain run (guards the comparisons above).
    let run = quiet_room(20, 2);
    let plain = crate::run::inproc::run_inproc(&run, &mut |_| {}).expect("run");
    assert_eq!(learned(&run_with(&run, &[], &[])), learned(&plain));
}
