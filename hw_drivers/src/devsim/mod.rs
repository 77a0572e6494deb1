//! Device simulators on pseudo-terminals: a FLIR PTU, a GRBL turntable and a Dynamixel X-series
//! servo, each speaking its real wire protocol so the drivers can be exercised without hardware.
//!
//! Every simulator owns the master side of a pty pair and publishes the slave under a stable
//! path (a symbolic link, like `/dev/serial/by-id/...`), which a driver opens like a real port.
//! The device model runs on its own thread: moves take time, replies follow the real formats,
//! and faults can be injected ([`SimFault`]): dropped replies, corrupted replies, a limit hit
//! (or, for the servo, an obstruction) on the next move, and an unplug that removes the port
//! and brings a new one back at the same path.

mod dynamixel;
mod grbl;
mod ptu;
mod runner;
pub mod serve;

pub use dynamixel::{DxlSim, DxlSimConfig};
pub use grbl::{GrblSim, GrblSimConfig};
pub use ptu::{PtuSim, PtuSimConfig};

use std::path::PathBuf;
use std::time::Duration;

/// A fault to inject into a running simulator.
#[derive(Clone, Debug, PartialEq)]
pub enum SimFault {
    /// Swallow the next `n` replies (the driver sees no answer and times out).
    DropReplies(u32),
    /// Corrupt the next `n` replies: the lowest bit of their last byte (before any line end)
    /// is flipped, which breaks a Dynamixel CRC or garbles an ASCII reply.
    CorruptReplies(u32),
    /// The next move stops halfway: the PTU's pan axis hits its limit switch (`!P`, position
    /// lost), the GRBL table trips a hard limit (`ALARM:1`), the servo meets an obstruction and
    /// shuts down with an overload error.
    HitLimit,
    /// From now on the device refuses every move with its error reply (GRBL: `error:CODE` to
    /// each line that moves, as a controller that does not accept the driver's G-code); the
    /// other commands are answered as before. `None` accepts moves again.
    RefuseMoves(Option<u8>),
    /// Unplug the device: the port disappears (the driver's reads and writes fail and the path
    /// vanishes) and a new port appears at the same path after `down`.
    Disconnect { down: Duration },
}

/// Why a simulator could not be started or controlled.
#[derive(Debug, thiserror::Error)]
pub enum DevSimError {
    #[error("cannot create a pseudo-terminal: {0}")]
    Pty(#[from] serialport::Error),
    #[error("cannot create the device link {path}: {source}")]
    Link {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid simulator setting {field} = {value}: expected {expected}")]
    Config {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("cannot start the simulator thread: {0}")]
    Thread(std::io::Error),
    #[error("the simulator thread is not running")]
    Stopped,
    #[error("the simulator thread panicked")]
    Panicked,
    #[error("fault '{spec}': expected {expected}")]
    Fault {
        spec: String,
        expected: &'static str,
    },
}

/// A configuration error for `field` holding `value`.
pub(crate) fn config_error(
    field: &'static str,
    value: impl std::fmt::Display,
    expected: &'static str,
) -> DevSimError {
    DevSimError::Config {
        field,
        value: value.to_string(),
        expected,
    }
}
