//! Opens the hardware actuator a driver name designates, with each driver's default options,
//! and guards it against a device that refuses every command ([`Refusals`]).

use crate::dynamixel::{DxlOptions, DynamixelDriver};
use crate::grbl::{GrblDriver, GrblOptions};
use crate::ptu::{PtuDriver, PtuOptions};
use imsl_common::driver::{ActuatorDriver, DriverFault, DriverSpec};
use imsl_common::msg::Fault;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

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

/// How long a device that refuses commands is given: after each refusal in a row the next
/// command waits a delay doubling from `initial` up to `max`, and refusal number `limit` in a
/// row ends the run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RefusalPolicy {
    pub initial: Duration,
    pub max: Duration,
    pub limit: u32,
}

impl Default for RefusalPolicy {
    /// 100 ms doubling to 1 s, 8 refusals: 4.5 s of waiting in all.
    fn default() -> Self {
        RefusalPolicy {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(1),
            limit: 8,
        }
    }
}

impl RefusalPolicy {
    /// The wait before the next command after `refused` refusals in a row (0 for none).
    pub fn delay(&self, refused: u32) -> Duration {
        if refused == 0 {
            return Duration::ZERO;
        }
        let doublings = (refused - 1).min(31);
        self.initial
            .checked_mul(1u32 << doublings)
            .map_or(self.max, |d| d.min(self.max))
    }
}

/// Set once a device has refused [`RefusalPolicy::limit`] commands in a row: the one-line error
/// that ends the run (no restart helps a device that refuses what it is told).
pub type RefusedSignal = Arc<OnceLock<String>>;

/// An actuator whose device answers commands with an error ([`Fault::Device`] or
/// [`Fault::Limit`]) backs off before the next one and, at the policy's limit of refusals in a
/// row, sets its [`RefusedSignal`]. Timeouts and disconnections are not refusals: an unplugged
/// device is retried until it is back. A command the device carries out resets the count.
pub struct Refusals {
    inner: Box<dyn ActuatorDriver>,
    policy: RefusalPolicy,
    refused: u32,
    signal: RefusedSignal,
}

impl Refusals {
    pub fn new(inner: Box<dyn ActuatorDriver>, policy: RefusalPolicy) -> Refusals {
        Refusals {
            inner,
            policy,
            refused: 0,
            signal: RefusedSignal::default(),
        }
    }

    /// The signal set when the device has refused too many commands.
    pub fn signal(&self) -> RefusedSignal {
        self.signal.clone()
    }
}

impl ActuatorDriver for Refusals {
    fn describe(&self) -> String {
        self.inner.describe()
    }

    fn pose(&mut self) -> Result<f64, DriverFault> {
        self.inner.pose()
    }

    fn execute(&mut self, k: u64, action: u32, theta: f64) -> Result<f64, DriverFault> {
        std::thread::sleep(self.policy.delay(self.refused));
        let result = self.inner.execute(k, action, theta);
        match &result {
            Ok(_) => self.refused = 0,
            Err(f) if matches!(f.fault, Fault::Device | Fault::Limit) => {
                self.refused += 1;
                if self.refused >= self.policy.limit {
                    let _ = self.signal.set(format!(
                        "actuator {} refused {} commands in a row, the last (command {k}, \
                         action {action}, theta {theta:?}) with: {}",
                        self.inner.describe(),
                        self.refused,
                        f.message
                    ));
                }
            }
            Err(_) => {}
        }
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::devsim::{
        DxlSim, DxlSimConfig, GrblSim, GrblSimConfig, PtuSim, PtuSimConfig, SimFault,
    };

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
    fn refusal_delays_double_up_to_the_maximum() {
        let p = RefusalPolicy::default();
        let ms = |n| p.delay(n).as_millis();
        assert_eq!(
            (ms(0), ms(1), ms(2), ms(5), ms(6), ms(40)),
            (0, 100, 200, 1000, 1000, 1000)
        );
    }

    /// A GRBL controller that answers every move with `error:20`: each refusal waits longer,
    /// the limit sets the signal naming the device and its answer; a move it carries out
    /// resets the count, and a disconnection is no refusal.
    #[test]
    fn a_device_refusing_every_move_backs_off_and_is_given_up() {
        let grbl = GrblSim::spawn(GrblSimConfig::default()).unwrap();
        let name = format!("grbl:{}@115200", grbl.path().display());
        let policy = RefusalPolicy {
            initial: Duration::from_millis(5),
            max: Duration::from_millis(20),
            limit: 4,
        };
        let mut driver = Refusals::new(open_actuator(&spec(&name)).unwrap(), policy);
        let signal = driver.signal();
        driver.execute(0, 1, 0.5).unwrap();
        grbl.inject(SimFault::RefuseMoves(Some(20))).unwrap();
        let start = std::time::Instant::now();
        for k in 1..=3 {
            let e = driver.execute(k, 2, 1.0).unwrap_err();
            assert_eq!(e.fault, Fault::Device, "{e}");
            assert!(e.message.contains("error:20"), "{e}");
            assert!(signal.get().is_none());
        }
        // Waited 5 + 10 ms before the second and third.
        assert!(start.elapsed() >= Duration::from_millis(15));
        grbl.inject(SimFault::RefuseMoves(None)).unwrap();
        driver.execute(4, 1, 0.5).unwrap();
        grbl.inject(SimFault::RefuseMoves(Some(20))).unwrap();
        for k in 5..=8 {
            driver.execute(k, 2, 1.0).unwrap_err();
        }
        let message = signal
            .get()
            .expect("the fourth refusal in a row ends the run");
        assert!(
            message.starts_with(&format!(
                "actuator {} refused 4 commands in a row",
                driver.describe()
            )),
            "{message}"
        );
        assert!(
            message.contains("command 8, action 2, theta 1.0"),
            "{message}"
        );
        assert!(
            message.contains("error:20 (unsupported or invalid g-code command found in block)"),
            "{message}"
        );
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
