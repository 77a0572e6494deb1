//! Driver interfaces shared by the simulated and the hardware camera and actuator, and the
//! driver names users write (`sim`, `replay:FILE`, `ptu:DEVICE@BAUD`, ...).

use crate::msg::{Fault, FrameHeader};
use std::fmt;
use std::path::PathBuf;

/// A driver's report that an operation failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{fault:?}: {message}")]
pub struct DriverFault {
    pub fault: Fault,
    pub message: String,
}

impl DriverFault {
    /// A fault of kind `fault` described by `message`.
    pub fn new(fault: Fault, message: impl Into<String>) -> Self {
        DriverFault {
            fault,
            message: message.into(),
        }
    }
}

/// Something that moves the camera or the object: a pan head, a turntable, a servo, or the
/// simulated actuator. One degree of freedom, in radians.
pub trait ActuatorDriver: Send {
    /// A one-line description for logs (`ptu:/dev/ttyUSB0@9600`).
    fn describe(&self) -> String;

    /// The pose the device is at now.
    fn pose(&mut self) -> Result<f64, DriverFault>;

    /// Moves towards `theta` for command `k` (action index `action`) and returns the pose
    /// reached once the device has settled.
    fn execute(&mut self, k: u64, action: u32, theta: f64) -> Result<f64, DriverFault>;
}

/// Something that delivers RGB-D frames: the simulated renderer, a recording, or a camera.
pub trait CameraDriver: Send {
    /// A one-line description for logs.
    fn describe(&self) -> String;

    /// Width, height, intrinsics and depth scale of the frames this driver delivers; the
    /// stamp, pose and action fields are left for [`CameraDriver::capture`].
    fn format(&self) -> FrameHeader;

    /// Writes the frame of cycle `k`, taken at pose `theta`, into `payload` (laid out by
    /// `header.layout()`), completing `header`.
    fn capture(
        &mut self,
        k: u64,
        theta: f64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) -> Result<(), DriverFault>;
}

/// A driver as users name it on the command line and in launch files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DriverSpec {
    /// The simulated driver of the world.
    Sim,
    /// A recorded session (MCAP).
    Replay(PathBuf),
    /// FLIR / Directed Perception PTU ASCII protocol.
    Ptu { device: String, baud: u32 },
    /// GRBL-controlled stepper turntable.
    Grbl { device: String, baud: u32 },
    /// Dynamixel Protocol 2.0 servo with ID `id` (0 to 252; default 1, the factory setting).
    Dynamixel { device: String, baud: u32, id: u8 },
    /// Kinect v1 through libfreenect.
    Freenect { index: u32 },
    /// OpenNI2 device or `.oni` file.
    Openni2 { uri: Option<String> },
    /// Intel RealSense.
    Realsense { serial: Option<String> },
}

/// The servo ID of `dynamixel:DEVICE[@BAUD]` without `#ID` (the factory setting).
pub const DEFAULT_DYNAMIXEL_ID: u8 = 1;
/// The largest Dynamixel servo ID (253 is reserved, 254 is the broadcast ID).
pub const MAX_DYNAMIXEL_ID: u8 = 252;

/// A driver name that could not be understood.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("driver '{spec}': expected {expected}")]
pub struct DriverSpecError {
    pub spec: String,
    /// What a driver name of this kind looks like, phrased to follow "expected".
    pub expected: String,
}

impl DriverSpec {
    /// Parses `sim`, `replay:FILE`, `ptu:DEVICE[@BAUD]`, `grbl:DEVICE[@BAUD]`,
    /// `dynamixel:DEVICE[@BAUD][#ID]`, `freenect[:INDEX]`, `openni2[:URI]`,
    /// `realsense[:SERIAL]`.
    pub fn parse(spec: &str) -> Result<DriverSpec, DriverSpecError> {
        let err = |expected: &str| DriverSpecError {
            spec: spec.to_string(),
            expected: expected.into(),
        };
        let (kind, arg) = match spec.split_once(':') {
            Some((k, a)) => (k, Some(a)),
            None => (spec, None),
        };
        let serial =
            |arg: Option<&str>, default_baud: u32| -> Result<(String, u32), DriverSpecError> {
                let arg = arg
                    .filter(|a| !a.is_empty())
                    .ok_or_else(|| err("DEVICE[@BAUD]"))?;
                match arg.rsplit_once('@') {
                    Some((dev, baud)) => {
                        let baud = baud
                            .parse::<u32>()
                            .ok()
                            .filter(|b| *b > 0)
                            .ok_or_else(|| err("a positive integer baud rate after '@'"))?;
                        if dev.is_empty() {
                            return Err(err("DEVICE[@BAUD]"));
                        }
                        Ok((dev.to_string(), baud))
                    }
                    None => Ok((arg.to_string(), default_baud)),
                }
            };
        let optional = || arg.filter(|a| !a.is_empty()).map(str::to_string);
        match kind {
            "sim" if arg.is_none() => Ok(DriverSpec::Sim),
            "replay" => match arg.filter(|a| !a.is_empty()) {
                Some(file) => Ok(DriverSpec::Replay(PathBuf::from(file))),
                None => Err(err("replay:FILE.mcap")),
            },
            "ptu" => serial(arg, 9600).map(|(device, baud)| DriverSpec::Ptu { device, baud }),
            "grbl" => serial(arg, 115_200).map(|(device, baud)| DriverSpec::Grbl { device, baud }),
            "dynamixel" => {
                let (arg, id) = match arg.and_then(|a| a.rsplit_once('#')) {
                    Some((rest, id)) => {
                        let id = id
                            .parse::<u8>()
                            .ok()
                            .filter(|i| *i <= MAX_DYNAMIXEL_ID)
                            .ok_or_else(|| err("a servo ID from 0 to 252 after '#'"))?;
                        (Some(rest), id)
                    }
                    None => (arg, DEFAULT_DYNAMIXEL_ID),
                };
                serial(arg, 57_600).map(|(device, baud)| DriverSpec::Dynamixel { device, baud, id })
            }
            "freenect" => match optional() {
                None => Ok(DriverSpec::Freenect { index: 0 }),
                Some(i) => i
                    .parse()
                    .map(|index| DriverSpec::Freenect { index })
                    .map_err(|_| err("a non-negative integer freenect index")),
            },
            "openni2" => Ok(DriverSpec::Openni2 { uri: optional() }),
            "realsense" => Ok(DriverSpec::Realsense { serial: optional() }),
            _ => Err(err("sim, replay:FILE, ptu:DEV[@BAUD], grbl:DEV[@BAUD], \
                 dynamixel:DEV[@BAUD][#ID], freenect[:INDEX], openni2[:URI] or realsense[:SERIAL]")),
        }
    }

    /// Whether this driver can act as an actuator.
    pub fn is_actuator(&self) -> bool {
        matches!(
            self,
            DriverSpec::Sim
                | DriverSpec::Replay(_)
                | DriverSpec::Ptu { .. }
                | DriverSpec::Grbl { .. }
                | DriverSpec::Dynamixel { .. }
        )
    }

    /// Whether this driver can act as a camera.
    pub fn is_camera(&self) -> bool {
        matches!(
            self,
            DriverSpec::Sim
                | DriverSpec::Replay(_)
                | DriverSpec::Freenect { .. }
                | DriverSpec::Openni2 { .. }
                | DriverSpec::Realsense { .. }
        )
    }
}

impl fmt::Display for DriverSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DriverSpec::Sim => write!(f, "sim"),
            DriverSpec::Replay(p) => write!(f, "replay:{}", p.display()),
            DriverSpec::Ptu { device, baud } => write!(f, "ptu:{device}@{baud}"),
            DriverSpec::Grbl { device, baud } => write!(f, "grbl:{device}@{baud}"),
            DriverSpec::Dynamixel {
                device,
                baud,
                id: DEFAULT_DYNAMIXEL_ID,
            } => write!(f, "dynamixel:{device}@{baud}"),
            DriverSpec::Dynamixel { device, baud, id } => {
                write!(f, "dynamixel:{device}@{baud}#{id}")
            }
            DriverSpec::Freenect { index } => write!(f, "freenect:{index}"),
            DriverSpec::Openni2 { uri: None } => write!(f, "openni2"),
            DriverSpec::Openni2 { uri: Some(u) } => write!(f, "openni2:{u}"),
            DriverSpec::Realsense { serial: None } => write!(f, "realsense"),
            DriverSpec::Realsense { serial: Some(s) } => write!(f, "realsense:{s}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_documented_form() {
        assert_eq!(DriverSpec::parse("sim").unwrap(), DriverSpec::Sim);
        assert_eq!(
            DriverSpec::parse("replay:run.mcap").unwrap(),
            DriverSpec::Replay("run.mcap".into())
        );
        assert_eq!(
            DriverSpec::parse("ptu:/dev/ttyUSB0@19200").unwrap(),
            DriverSpec::Ptu {
                device: "/dev/ttyUSB0".into(),
                baud: 19200
            }
        );
        assert_eq!(
            DriverSpec::parse("grbl:/dev/ttyACM0").unwrap(),
            DriverSpec::Grbl {
                device: "/dev/ttyACM0".into(),
                baud: 115_200
            }
        );
        assert_eq!(
            DriverSpec::parse("freenect").unwrap(),
            DriverSpec::Freenect { index: 0 }
        );
        assert_eq!(
            DriverSpec::parse("freenect:2").unwrap(),
            DriverSpec::Freenect { index: 2 }
        );
        assert_eq!(
            DriverSpec::parse("realsense").unwrap(),
            DriverSpec::Realsense { serial: None }
        );
        assert_eq!(
            DriverSpec::parse("dynamixel:/dev/ttyUSB1").unwrap(),
            DriverSpec::Dynamixel {
                device: "/dev/ttyUSB1".into(),
                baud: 57_600,
                id: 1
            }
        );
        assert_eq!(
            DriverSpec::parse("dynamixel:/dev/ttyUSB1@1000000#12").unwrap(),
            DriverSpec::Dynamixel {
                device: "/dev/ttyUSB1".into(),
                baud: 1_000_000,
                id: 12
            }
        );
        assert_eq!(
            DriverSpec::parse("dynamixel:/dev/ttyUSB1#0").unwrap(),
            DriverSpec::Dynamixel {
                device: "/dev/ttyUSB1".into(),
                baud: 57_600,
                id: 0
            }
        );
        for s in [
            "sim",
            "replay:a.mcap",
            "ptu:/dev/x@9600",
            "openni2:f.oni",
            "freenect:1",
            "dynamixel:/dev/x@57600",
            "dynamixel:/dev/x@57600#252",
        ] {
            assert_eq!(DriverSpec::parse(s).unwrap().to_string(), s);
        }
    }

    #[test]
    fn rejects_malformed_names_with_a_reason() {
        for bad in [
            "",
            "ptu",
            "ptu:",
            "ptu:/dev/x@fast",
            "ptu:@9600",
            "replay:",
            "kinect",
            "sim:x",
            "dynamixel:/dev/x#",
            "dynamixel:/dev/x#253",
            "dynamixel:/dev/x#-1",
            "dynamixel:/dev/x@57600#one",
            "dynamixel:#3",
            "dynamixel:@57600#3",
        ] {
            let e = DriverSpec::parse(bad).unwrap_err();
            assert_eq!(e.spec, bad);
            assert!(!e.expected.is_empty());
        }
        let e = DriverSpec::parse("dynamixel:/dev/x#300").unwrap_err();
        assert!(e.to_string().contains("servo ID"), "{e}");
        for (bad, line) in [
            ("ptu:", "driver 'ptu:': expected DEVICE[@BAUD]"),
            (
                "grbl:/dev/x@fast",
                "driver 'grbl:/dev/x@fast': expected a positive integer baud rate after '@'",
            ),
            ("replay:", "driver 'replay:': expected replay:FILE.mcap"),
        ] {
            assert_eq!(DriverSpec::parse(bad).unwrap_err().to_string(), line);
        }
    }
}
