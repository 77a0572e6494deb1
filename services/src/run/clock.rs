//! The camera's clock of a run: lockstep (one frame per actuator state, the default with
//! simulated drivers) or free-running at some frames per second (the default with hardware
//! cameras). [`ClockArg`] is the choice (`--clock`, a launch file's `run.clock`), [`ClockSpec`]
//! what `run.json` stores, [`Pacing`] its validated form.

use crate::run::mode::Mode;
use imsl_common::driver::DriverSpec;
use serde::{Deserialize, Serialize};

/// Highest frame rate accepted.
pub const MAX_FPS: f64 = 1000.0;

/// How the camera is paced, as stored in `run.json`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "mode", deny_unknown_fields)]
pub enum ClockSpec {
    /// One frame per actuator state; the run is a pure function of its inputs.
    #[default]
    Lockstep,
    /// The camera captures `fps` frames per second on its own.
    Free { fps: f64 },
}

/// The clock asked for: `--clock` on the command line, `run.clock` in a launch file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ClockArg {
    /// Free-running with a hardware camera, lockstep otherwise.
    #[default]
    Auto,
    Lockstep,
    Free,
}

/// Why a clock choice is invalid.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum ClockError {
    #[error("clock.fps (--fps): {0} is not a frame rate; expected a number in (0, {MAX_FPS}]")]
    Fps(f64),
    #[error("--clock free needs --mode processes (the in-process mode is lockstep only)")]
    Inproc,
}

/// A validated [`ClockSpec`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    Lockstep,
    /// Free-running with this frame period.
    Free {
        period_ns: u64,
    },
}

impl ClockSpec {
    /// The spec `--clock`/`--fps` ask for with camera driver `camera` in `mode`: `auto` is
    /// free-running for hardware cameras (freenect, openni2, realsense) in the process set,
    /// lockstep for sim and replay and in-process.
    pub fn from_args(clock: ClockArg, fps: f64, camera: &DriverSpec, mode: Mode) -> ClockSpec {
        let hardware = matches!(
            camera,
            DriverSpec::Freenect { .. } | DriverSpec::Openni2 { .. } | DriverSpec::Realsense { .. }
        );
        match clock {
            ClockArg::Free => ClockSpec::Free { fps },
            ClockArg::Auto if hardware && mode == Mode::Processes => ClockSpec::Free { fps },
            ClockArg::Auto | ClockArg::Lockstep => ClockSpec::Lockstep,
        }
    }

    /// Checks the frame rate.
    pub fn validate(self) -> Result<Pacing, ClockError> {
        match self {
            ClockSpec::Lockstep => Ok(Pacing::Lockstep),
            ClockSpec::Free { fps } if fps.is_finite() && fps > 0.0 && fps <= MAX_FPS => {
                Ok(Pacing::Free {
                    period_ns: (1e9 / fps).round() as u64,
                })
            }
            ClockSpec::Free { fps } => Err(ClockError::Fps(fps)),
        }
    }
}

/// The spec `clock` and `fps` ask for with the camera driver named `camera` in `mode` (see
/// [`ClockSpec::from_args`]); lockstep if the name is no driver (its validation says why).
pub fn for_camera(clock: ClockArg, fps: f64, camera: &str, mode: Mode) -> ClockSpec {
    match DriverSpec::parse(camera) {
        Ok(spec) => ClockSpec::from_args(clock, fps, &spec, mode),
        Err(_) => ClockSpec::Lockstep,
    }
}

impl Pacing {
    /// Whether the camera is free-running.
    pub fn is_free(self) -> bool {
        matches!(self, Pacing::Free { .. })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_choice_and_validation() {
        let sim = DriverSpec::Sim;
        let rs = DriverSpec::Realsense { serial: None };
        assert_eq!(
            ClockSpec::from_args(ClockArg::Auto, 30.0, &sim, Mode::Processes),
            ClockSpec::Lockstep
        );
        assert_eq!(
            ClockSpec::from_args(ClockArg::Auto, 30.0, &rs, Mode::Processes),
            ClockSpec::Free { fps: 30.0 }
        );
        assert_eq!(
            ClockSpec::from_args(ClockArg::Auto, 30.0, &rs, Mode::Inproc),
            ClockSpec::Lockstep
        );
        assert_eq!(
            ClockSpec::from_args(ClockArg::Lockstep, 30.0, &rs, Mode::Processes),
            ClockSpec::Lockstep
        );
        assert_eq!(
            ClockSpec::Free { fps: 40.0 }.validate(),
            Ok(Pacing::Free {
                period_ns: 25_000_000
            })
        );
        for bad in [0.0, -1.0, f64::NAN, 2000.0] {
            let e = ClockSpec::Free { fps: bad }.validate().unwrap_err();
            assert!(e.to_string().contains("--fps"), "{e}");
        }
        let json = serde_json::to_string(&ClockSpec::Free { fps: 15.0 }).unwrap();
        assert_eq!(json, r#"{"mode":"free","fps":15.0}"#);
        let back: ClockSpec = serde_json::from_str(&json).unwrap();
        assert_eq!(back, ClockSpec::Free { fps: 15.0 });
    }
}
