//! Opens the hardware actuator a driver name designates, with each driver's default options.

use crate::dynamixel::{DxlOptions, DynamixelDriver};
use crate::grbl::{GrblDriver, GrblOptions};
use crate::ptu::{PtuDriver, PtuOptions};
use imsl_common::driver::{ActuatorDriver, DriverFault, DriverSpec};
use imsl_common::msg::Fault;

pub use imsl_common::driver::DEFAULT_DYNAMIXEL_ID;

/// Opens the hardware actuator `spec` names (`ptu:`, `grbl:`, `dynamixel:`). The simulated
/// and replayed actuators are not hardware and are opened by the actuator service itself;
/// camera drivers are not actuators. Both are refused with a [`Fault::Device`] naming why.
pub fn open_actuator(spec: &DriverSpec) -> Result<Box<dyn ActuatorDriver>, DriverFault> {
    match spec {
        DriverSpec::Ptu { device, baud } => Ok(Box::new(PtuDriver::open(
            device,
            *baud,
            PtuOptions::default(),
        )?)),
        DriverSpec::Grbl { device, baud } => Ok(Box::new(GrblDriver::open(
            device,
            *baud,
            GrblOptions::default(),
        )?)),
        DriverSpec::Dynamixel { device, baud, id } => Ok(Box::new(DynamixelDriver::open(
            device,
            *baud,
            *id,
            DxlOptions::default(),
        )?)),
        DriverSpec::Sim | DriverSpec::Replay(_) => Err(DriverFault::new(
            Fault::Device,
            format!(
                "driver '{spec}' is not a hardware actuator and is not in imsl-hw; the actuator service opens it"
            ),
        )),
        DriverSpec::Freenect { .. } | DriverSpec::Openni2 { .. } | DriverSpec::Realsense { .. } => {
            Err(DriverFault::new(
                Fault::Device,
                format!("driver '{spec}' is a camera, not an actuator"),
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::devsim::{DxlSim, DxlSimConfig, GrblSim, GrblSimConfig, PtuSim, PtuSimConfig};

    fn spec(s: &str) -> DriverSpec {
        DriverSpec::parse(s).unwrap()
    }

    #[test]
    fn opens_each_hardware_actuator_by_name() {
        let ptu = PtuSim::spawn(PtuSimConfig::default()).unwrap();
        let grbl = GrblSim::spawn(GrblSimConfig::default()).unwrap();
        let dxl = DxlSim::spawn(DxlSimConfig::default()).unwrap();
        for (kind, path) in [
            ("ptu", ptu.path()),
            ("grbl", grbl.path()),
            ("dynamixel", dxl.path()),
        ] {
            let name = format!("{kind}:{}@115200", path.display());
            let mut driver = open_actuator(&spec(&name)).unwrap();
            assert!(driver.describe().starts_with(kind), "{}", driver.describe());
            assert!(driver.pose().unwrap().is_finite());
        }
    }

    #[test]
    fn the_dynamixel_driver_talks_to_the_servo_id_of_its_name() {
        let dxl = DxlSim::spawn(DxlSimConfig {
            id: 7,
            ..DxlSimConfig::default()
        })
        .unwrap();
        let path = dxl.path().display().to_string();
        let mut driver = open_actuator(&spec(&format!("dynamixel:{path}#7"))).unwrap();
        assert!(driver.pose().unwrap().is_finite());
        assert!(driver.describe().contains('7'), "{}", driver.describe());
        drop(driver);
        // The default ID 1 finds no servo on this bus.
        let e = open_actuator(&spec(&format!("dynamixel:{path}")))
            .err()
            .unwrap();
        assert_ne!(e.fault, Fault::None, "{e}");
    }

    #[test]
    fn refuses_non_hardware_and_camera_drivers_with_a_reason() {
        for (name, reason) in [
            ("sim", "not a hardware actuator"),
            ("replay:run.mcap", "not a hardware actuator"),
            ("freenect", "is a camera"),
            ("realsense:123", "is a camera"),
        ] {
            let e = open_actuator(&spec(name)).err().unwrap();
            assert_eq!(e.fault, Fault::Device);
            assert!(e.message.contains(reason), "{name}: {e}");
        }
        let e = open_actuator(&spec("ptu:/nonexistent/tty@9600"))
            .err()
            .unwrap();
        assert_eq!(e.fault, Fault::Disconnected, "{e}");
    }
}
