//! The one place a run's drivers and stages are built, for both modes: the in-process loop
//! ([`crate::run::inproc`]) and each service process ([`crate::node::entry`]) take their camera
//! and actuator drivers (simulated, replay, hardware) and their five stages from here, so both
//! run the same code from the same validated [`Run`]. Replay drivers are opened through the
//! run's [`ReplayGuard`], which watches them for the end of their recording.

use crate::report::monitor::Monitor;
use crate::run::config::Run;
use crate::run::replay::{ReplayGuard, open_camera};
use anyhow::{Context, Result};
use imsl_common::driver::{ActuatorDriver, CameraDriver, DriverSpec};
use imsl_common::learner::Learner;
use imsl_common::perception::aspects::AspectBank;
use imsl_common::perception::features::FeatureExtractor;
use imsl_common::pipeline::{
    ActuatorRecord, ActuatorStage, AspectStage, AspectState, FeatureStage, LearnerStage,
    LearnerState,
};
use imsl_hw::actuator::{RefusalPolicy, Refusals};
use imsl_hw::camera::freenect::FreenectCamera;
use imsl_hw::replay::{Pace, ReplayActuator, ReplaySource};
use imsl_sim::drivers::{SimActuator, SimCamera};
use imsl_sim::timeline::TruthTimeline;

/// Checks, before any service starts, what a service would otherwise find only when it opens
/// its driver, and would find again on every restart: that a replay recording can be read
/// (every replay driver is opened once) and that a serial device exists. A device that
/// vanishes later (unplugged mid-run) is a driver fault the services retry.
pub fn check_drivers(run: &Run) -> Result<()> {
    let guard = ReplayGuard::for_run(run)?;
    if let DriverSpec::Replay(path) = &run.camera {
        open_camera(path)?;
    }
    drop(guard);
    for (role, spec) in [("camera", &run.camera), ("actuator", &run.actuator)] {
        let device = match spec {
            DriverSpec::Ptu { device, .. }
            | DriverSpec::Grbl { device, .. }
            | DriverSpec::Dynamixel { device, .. } => device,
            _ => continue,
        };
        if !std::path::Path::new(device).exists() {
            anyhow::bail!("--{role} {spec}: the serial device {device} does not exist");
        }
    }
    Ok(())
}

/// The camera driver the run asks for. A paced replay camera is watched by `guard` for the end
/// of its recording, a freenect camera for the end of the fakenect dump it may replay.
pub fn camera_driver(run: &Run, guard: &ReplayGuard) -> Result<Box<dyn CameraDriver>> {
    match &run.camera {
        DriverSpec::Sim => Ok(Box::new(SimCamera::new(&run.world, run.spec.seed))),
        DriverSpec::Replay(path) => {
            let camera = open_camera(path)?;
            if camera.pace() == Pace::Recorded {
                guard.watch_paced(ReplaySource::parse(path)?.path, camera.end_signal());
            }
            Ok(Box::new(camera))
        }
        spec @ DriverSpec::Freenect { index } => {
            let camera =
                FreenectCamera::open(*index).with_context(|| format!("--camera {spec}"))?;
            guard.watch_dump(camera.describe(), camera.end_signal());
            Ok(Box::new(camera))
        }
        hw => imsl_hw::open_camera(hw).with_context(|| format!("--camera {hw}")),
    }
}

/// The actuator driver the run asks for: a replay actuator answers from the recording `guard`
/// loaded; a simulated actuator resumes at `pose` if given (a hardware actuator is where it
/// is, and `guard` watches it for refusing every command).
pub fn actuator_driver(
    run: &Run,
    guard: &ReplayGuard,
    pose: Option<f64>,
) -> Result<Box<dyn ActuatorDriver>> {
    if let Some(script) = guard.script() {
        return Ok(Box::new(ReplayActuator::from_script(script.clone())));
    }
    let driver: Box<dyn ActuatorDriver> = match &run.actuator {
        DriverSpec::Sim => {
            let mut sim = SimActuator::new(&run.world, run.spec.seed);
            if let Some(theta) = pose {
                sim.set_pose(theta)
                    .with_context(|| format!("restoring the actuator pose {theta}"))?;
            }
            return Ok(Box::new(sim));
        }
        DriverSpec::Replay(path) => {
            let source = ReplaySource::parse(path)?;
            let driver = ReplayActuator::open(&source)
                .with_context(|| format!("--actuator {}", run.actuator))?;
            Box::new(driver)
        }
        hw => imsl_hw::open_actuator(hw).with_context(|| format!("--actuator {hw}"))?,
    };
    // A hardware (or recorded) actuator is watched for refusing every command.
    let guarded = Refusals::new(driver, RefusalPolicy::default());
    guard.watch_refusals(guarded.signal());
    Ok(Box::new(guarded))
}

/// The camera and actuator drivers of a run, opened through a guard of their own (which loads
/// the recording a replay actuator answers from). The timed loops use them; a paced replay's
/// end is watched only by the guard [`crate::run::inproc::run_inproc`] keeps.
pub fn drivers(run: &Run) -> Result<(Box<dyn CameraDriver>, Box<dyn ActuatorDriver>)> {
    let guard = ReplayGuard::for_run(run)?;
    Ok((
        camera_driver(run, &guard)?,
        actuator_driver(run, &guard, None)?,
    ))
}

/// The feature-extraction stage.
pub fn feature_stage(run: &Run) -> FeatureStage {
    FeatureStage::new(FeatureExtractor::new(run.features.clone()))
}

/// The aspect-inference stage, fresh or resumed from its checkpoint.
pub fn aspect_stage(run: &Run, resumed: Option<AspectState>) -> AspectStage {
    match resumed {
        Some(state) => AspectStage::from_state(state),
        None => AspectStage::new(AspectBank::new(run.aspects.clone())),
    }
}

/// The learner stage, fresh or resumed from its checkpoint.
pub fn learner_stage(run: &Run, resumed: Option<LearnerState>) -> Result<LearnerStage> {
    if let Some(state) = resumed {
        return Ok(LearnerStage::from_state(state));
    }
    let thetas = run.world.actions().to_vec();
    let learner = Learner::new(thetas.len(), run.learner, &run.spec.strategy)
        .context("creating the learner")?;
    Ok(LearnerStage::new(learner, run.spec.seed, thetas))
}

/// The actuator stage, fresh or resumed from its checkpoint (a simulated actuator at the
/// checkpoint's pose).
pub fn actuator_stage(
    run: &Run,
    guard: &ReplayGuard,
    resumed: Option<ActuatorRecord>,
) -> Result<ActuatorStage> {
    Ok(match resumed {
        Some(r) => ActuatorStage::resume(actuator_driver(run, guard, Some(r.theta))?, r),
        None => ActuatorStage::new(actuator_driver(run, guard, None)?),
    })
}

/// A monitor for a run (with ground truth where the world has it).
pub fn monitor(run: &Run) -> Monitor {
    let truth = run
        .world
        .has_ground_truth()
        .then(|| TruthTimeline::new(&run.world));
    Monitor::new(run.world.actions().len(), &run.learner, truth)
}
