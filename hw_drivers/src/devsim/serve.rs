//! A device simulator run for a user (`imsl devsim`): which device, its settings, and faults
//! written as text (`drop=N`, `corrupt=N`, `limit`, `unplug=SECONDS`), injected at once or
//! after a delay.

use super::SimFault;
use super::{DevSimError, DxlSim, DxlSimConfig, GrblSim, GrblSimConfig, PtuSim, PtuSimConfig};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The simulated devices.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceKind {
    Ptu,
    Grbl,
    Dynamixel,
}

impl DeviceKind {
    /// The driver prefix of this device (`ptu`, `grbl`, `dynamixel`).
    pub fn driver(self) -> &'static str {
        match self {
            DeviceKind::Ptu => "ptu",
            DeviceKind::Grbl => "grbl",
            DeviceKind::Dynamixel => "dynamixel",
        }
    }
}

/// Settings a user may give a simulator.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ServeOptions {
    /// Where to publish the port (a symbolic link to the pty); default a fresh temporary path.
    pub link: Option<PathBuf>,
    /// The servo's ID (Dynamixel only; default 1).
    pub dxl_id: Option<u8>,
}

/// One running simulator of any kind.
pub enum AnySim {
    Ptu(PtuSim),
    Grbl(GrblSim),
    Dynamixel(DxlSim, u8),
}

impl AnySim {
    /// Starts a simulator of `kind` with `options`.
    pub fn spawn(kind: DeviceKind, options: &ServeOptions) -> Result<AnySim, DevSimError> {
        let link = options.link.clone();
        if options.dxl_id.is_some() && kind != DeviceKind::Dynamixel {
            return Err(super::config_error(
                "id",
                options.dxl_id.unwrap_or_default(),
                "no servo ID: only the dynamixel simulator has one",
            ));
        }
        Ok(match kind {
            DeviceKind::Ptu => AnySim::Ptu(PtuSim::spawn(PtuSimConfig {
                link,
                ..PtuSimConfig::default()
            })?),
            DeviceKind::Grbl => AnySim::Grbl(GrblSim::spawn(GrblSimConfig {
                link,
                ..GrblSimConfig::default()
            })?),
            DeviceKind::Dynamixel => {
                let id = options.dxl_id.unwrap_or(DxlSimConfig::default().id);
                let sim = DxlSim::spawn(DxlSimConfig {
                    link,
                    id,
                    ..DxlSimConfig::default()
                })?;
                AnySim::Dynamixel(sim, id)
            }
        })
    }

    /// The path a driver opens (stable across a simulated unplug).
    pub fn path(&self) -> &Path {
        match self {
            AnySim::Ptu(s) => s.path(),
            AnySim::Grbl(s) => s.path(),
            AnySim::Dynamixel(s, _) => s.path(),
        }
    }

    /// The `--actuator` driver name that talks to this simulator.
    pub fn driver_name(&self) -> String {
        let path = self.path().display();
        match self {
            AnySim::Ptu(_) => format!("ptu:{path}"),
            AnySim::Grbl(_) => format!("grbl:{path}"),
            AnySim::Dynamixel(_, 1) => format!("dynamixel:{path}"),
            AnySim::Dynamixel(_, id) => format!("dynamixel:{path}#{id}"),
        }
    }

    /// Injects `fault`.
    pub fn inject(&self, fault: SimFault) -> Result<(), DevSimError> {
        match self {
            AnySim::Ptu(s) => s.inject(fault),
            AnySim::Grbl(s) => s.inject(fault),
            AnySim::Dynamixel(s, _) => s.inject(fault),
        }
    }

    /// Stops the simulator and removes its port.
    pub fn stop(self) -> Result<(), DevSimError> {
        match self {
            AnySim::Ptu(s) => s.stop(),
            AnySim::Grbl(s) => s.stop(),
            AnySim::Dynamixel(s, _) => s.stop(),
        }
    }
}

/// The forms [`parse_fault`] accepts.
pub const FAULT_FORMS: &str =
    "drop=N, corrupt=N, limit, unplug=SECONDS or refuse=CODE (GRBL; refuse=off ends it)";

fn bad_fault(spec: &str, expected: &'static str) -> DevSimError {
    DevSimError::Fault {
        spec: spec.to_string(),
        expected,
    }
}

/// Parses a fault: `drop=N` (swallow the next N replies), `corrupt=N` (corrupt the next N
/// replies), `limit` (the next move hits a limit or obstruction), `unplug=SECONDS` (the port
/// vanishes and comes back after that long), `refuse=CODE` (GRBL: every move is answered
/// `error:CODE` until `refuse=off`).
pub fn parse_fault(spec: &str) -> Result<SimFault, DevSimError> {
    let spec = spec.trim();
    let (kind, arg) = match spec.split_once('=') {
        Some((k, a)) => (k.trim(), Some(a.trim())),
        None => (spec, None),
    };
    let count = |a: Option<&str>| {
        a.and_then(|a| a.parse::<u32>().ok())
            .filter(|n| *n > 0)
            .ok_or_else(|| bad_fault(spec, "a positive count, as in drop=3"))
    };
    match kind {
        "drop" => count(arg).map(SimFault::DropReplies),
        "corrupt" => count(arg).map(SimFault::CorruptReplies),
        "limit" if arg.is_none() => Ok(SimFault::HitLimit),
        "refuse" => match arg {
            Some("off") => Ok(SimFault::RefuseMoves(None)),
            _ => arg
                .and_then(|a| a.parse::<u8>().ok())
                .filter(|c| *c > 0)
                .map(|c| SimFault::RefuseMoves(Some(c)))
                .ok_or_else(|| bad_fault(spec, "a GRBL error code 1-255, as in refuse=20")),
        },
        "unplug" => {
            let down = arg
                .and_then(|a| a.parse::<f64>().ok())
                .filter(|s| s.is_finite() && *s >= 0.0 && *s <= 86_400.0)
                .ok_or_else(|| bad_fault(spec, "seconds in [0, 86400], as in unplug=1.5"))?;
            Ok(SimFault::Disconnect {
                down: Duration::from_secs_f64(down),
            })
        }
        _ => Err(bad_fault(spec, FAULT_FORMS)),
    }
}

/// A fault to inject after a delay from the simulator's start.
#[derive(Clone, Debug, PartialEq)]
pub struct TimedFault {
    pub after: Duration,
    pub fault: SimFault,
}

/// Parses `SECONDS:FAULT` (e.g. `10:unplug=2`): inject FAULT (see [`parse_fault`]) that many
/// seconds after the start.
pub fn parse_timed_fault(spec: &str) -> Result<TimedFault, DevSimError> {
    let (after, fault) = spec
        .split_once(':')
        .ok_or_else(|| bad_fault(spec, "SECONDS:FAULT, as in 10:unplug=2"))?;
    let after = after
        .trim()
        .parse::<f64>()
        .ok()
        .filter(|s| s.is_finite() && *s >= 0.0 && *s <= 86_400.0 * 365.0)
        .ok_or_else(|| bad_fault(spec, "a delay of non-negative seconds before ':'"))?;
    Ok(TimedFault {
        after: Duration::from_secs_f64(after),
        fault: parse_fault(fault)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_fault_form() {
        assert_eq!(parse_fault("drop=3").unwrap(), SimFault::DropReplies(3));
        assert_eq!(
            parse_fault(" corrupt = 2 ").unwrap(),
            SimFault::CorruptReplies(2)
        );
        assert_eq!(parse_fault("limit").unwrap(), SimFault::HitLimit);
        assert_eq!(
            parse_fault("unplug=1.5").unwrap(),
            SimFault::Disconnect {
                down: Duration::from_millis(1500)
            }
        );
        assert_eq!(
            parse_timed_fault("10:unplug=2").unwrap(),
            TimedFault {
                after: Duration::from_secs(10),
                fault: SimFault::Disconnect {
                    down: Duration::from_secs(2)
                }
            }
        );
    }

    #[test]
    fn rejects_malformed_faults_naming_them() {
        for bad in [
            "",
            "drop",
            "drop=0",
            "drop=x",
            "limit=2",
            "unplug",
            "unplug=-1",
            "unplug=nan",
            "melt",
            "x:limit",
            "-1:limit",
            "5",
        ] {
            let e = parse_timed_fault(bad)
                .err()
                .into_iter()
                .chain(parse_fault(bad).err())
                .next()
                .expect("an error");
            assert!(e.to_string().contains(bad.trim()), "{bad}: {e}");
        }
        assert!(parse_fault("5").is_err());
    }

    #[test]
    fn serves_each_device_under_its_driver_name() {
        let dir = std::env::temp_dir().join(format!("imsl-serve-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for kind in [DeviceKind::Ptu, DeviceKind::Grbl, DeviceKind::Dynamixel] {
            let link = dir.join(kind.driver());
            let sim = AnySim::spawn(
                kind,
                &ServeOptions {
                    link: Some(link.clone()),
                    dxl_id: (kind == DeviceKind::Dynamixel).then_some(7),
                },
            )
            .unwrap();
            assert_eq!(sim.path(), link);
            assert!(sim.driver_name().starts_with(kind.driver()));
            sim.inject(SimFault::DropReplies(1)).unwrap();
            sim.stop().unwrap();
            assert!(std::fs::symlink_metadata(&link).is_err());
        }
        let e = AnySim::spawn(
            DeviceKind::Ptu,
            &ServeOptions {
                link: None,
                dxl_id: Some(3),
            },
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("id"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
