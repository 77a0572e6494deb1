//! What a live driver swap checks before the supervisor touches the run: the driver names a
//! driver of the service's kind, a replay recording opens (and, for a lockstep replay camera,
//! still holds a frame for the run's current cycle), and a serial device exists. The
//! supervisor's control thread runs the check ([`driver_check`]), so a bad driver is refused
//! with one line while the run goes on untouched.

use crate::run::service::Service;
use crate::supervise::control::DriverCheck;
use anyhow::{Context, Result, bail};
use imsl_common::driver::DriverSpec;
use imsl_hw::replay::{Pace, ReplayCamera, ReplayScript, ReplaySource};

/// The check the control thread runs on a requested driver.
pub fn driver_check() -> DriverCheck {
    Box::new(|service, driver, cycle| {
        check(service, driver, cycle).map_err(|e| crate::error_line(&e))
    })
}

/// Checks `driver` for `service` in a run at cycle `cycle`.
pub fn check(service: Service, driver: &str, cycle: u64) -> Result<DriverSpec> {
    let spec = DriverSpec::parse(driver)?;
    let role = service.name();
    let (fits, kind) = match service {
        Service::Camera => (spec.is_camera(), "a camera"),
        Service::Actuator => (spec.is_actuator(), "an actuator"),
        other => bail!("the {} service has no driver to swap", other.name()),
    };
    if !fits {
        bail!("driver '{driver}' is not {kind} driver");
    }
    let context = || format!("{role} driver {driver}");
    match (&spec, service) {
        (DriverSpec::Replay(path), Service::Camera) => {
            let source = ReplaySource::parse(path).with_context(context)?;
            let camera = ReplayCamera::open(&source).with_context(context)?;
            if camera.pace() == Pace::Lockstep && !camera.covers(cycle) {
                bail!(
                    "{}: the recording holds {} frames, none for cycle {cycle} where the run is",
                    context(),
                    camera.frames()
                );
            }
        }
        (DriverSpec::Replay(path), _) => {
            let source = ReplaySource::parse(path).with_context(context)?;
            ReplayScript::load(&source.path).with_context(context)?;
        }
        (
            DriverSpec::Ptu { device, .. }
            | DriverSpec::Grbl { device, .. }
            | DriverSpec::Dynamixel { device, .. },
            _,
        ) if !std::path::Path::new(device).exists() => {
            bail!("{}: the serial device {device} does not exist", context());
        }
        _ => {}
    }
    Ok(spec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drivers_of_the_wrong_kind_or_that_do_not_open_are_refused() {
        let err = |s, d: &str| format!("{:#}", check(s, d, 0).unwrap_err());
        assert!(err(Service::Camera, "warp:9").contains("driver 'warp:9': expected"));
        assert!(
            err(Service::Camera, "ptu:/dev/ttyUSB0").contains("is not a camera driver"),
            "{}",
            err(Service::Camera, "ptu:/dev/ttyUSB0")
        );
        assert!(err(Service::Actuator, "freenect").contains("is not an actuator driver"));
        let missing = "/nonexistent/imsl-swap.mcap";
        let e = err(Service::Camera, &format!("replay:{missing}"));
        assert!(e.contains(missing) && !e.contains('\n'), "{e}");
        let e = err(Service::Actuator, &format!("replay:{missing}"));
        assert!(e.contains(missing), "{e}");
        let e = err(Service::Actuator, "ptu:/dev/ttyNOPE0");
        assert!(e.contains("/dev/ttyNOPE0 does not exist"), "{e}");
        assert!(err(Service::Learner, "sim").contains("no driver"));
        assert_eq!(check(Service::Camera, "sim", 5).unwrap(), DriverSpec::Sim);
    }
}
