//! Hardware drivers that replace the simulated camera or actuator process.
//!
//! Actuators: [`ptu`] (FLIR / Directed Perception pan-tilt unit), [`grbl`] (GRBL stepper
//! turntable) and [`dynamixel`] (Dynamixel Protocol 2.0 servo), opened from a driver name by
//! [`actuator::open_actuator`]. [`devsim`] holds faithful device simulators on
//! pseudo-terminals that the drivers are tested against. RGB-D cameras ([`camera`]) are
//! behind cargo features and opened by [`camera::open_camera`].
//!
//! Recordings: [`mcap_io`] writes and reads a run's topics as MCAP (ROS 2 CDR); [`replay`]
//! plays one back as a camera or an actuator (`replay:FILE.mcap`).

pub mod actuator;
pub mod camera;
pub mod devsim;
pub mod dynamixel;
pub mod grbl;
pub mod mcap_io;
pub mod ptu;
pub mod replay;
mod serial;

pub use actuator::open_actuator;
pub use camera::open_camera;

/// Cases for a fuzz or property test: `PROPTEST_CASES` when set (a long run, `scripts/fuzz`),
/// else `default` (the budget the test suite runs).
#[cfg(test)]
pub(crate) fn fuzz_cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}
