//! The imsl recording format: a run's topics in an MCAP file with the `ros2` profile, so
//! Foxglove and ROS 2 tooling (`ros2 bag info`, `mcap info`) open it.
//!
//! Every channel has message encoding `cdr` and a `ros2msg` schema ([`schema`]). The camera
//! uses the standard `sensor_msgs/msg/Image` (colour `rgb8`, depth `16UC1`, millimetres with
//! the usual depth scale 0.001) and `sensor_msgs/msg/CameraInfo`; imsl's own messages are
//! `imsl_msgs/msg/*`, field for field the structs of `imsl_common::msg` (lossless, NaN
//! included). Chunks are LZ4-compressed. An MCAP metadata record `imsl` describes the run
//! (format, world, strategy, seed, the whole run spec as JSON).
//!
//! Opening a recording ([`read_info`]) checks every CRC the format has and both magics
//! ([`verify()`]); the message stream checks the chunk, data-section and summary CRCs again as
//! it goes, so a corrupted recording is an error naming the record and never replays.

pub mod cdr;
#[cfg(test)]
mod fuzz;
mod reader;
pub mod schema;
mod verify;
mod writer;

pub use reader::{Recorded, RecordedFrame, RecordingInfo, RecordingReader, Select, read_info};
pub use verify::{Verified, verify};
pub use writer::{CAMERA_FRAME, FORMAT_VERSION, METADATA_NAME, MONOTONIC_TO_WALL, RecordingWriter};

use std::path::{Path, PathBuf};

/// The topics (MCAP channels) of a recording.
pub mod topics {
    pub const ACTUATOR_STATE: &str = "/imsl/actuator_state";
    pub const COLOR: &str = "/imsl/camera/color/image_raw";
    pub const DEPTH: &str = "/imsl/camera/depth/image_raw";
    pub const CAMERA_INFO: &str = "/imsl/camera/camera_info";
    pub const FRAME: &str = "/imsl/frame";
    pub const FEATURES: &str = "/imsl/features";
    pub const BELIEF: &str = "/imsl/belief";
    pub const COMMAND: &str = "/imsl/command";
}

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not a readable MCAP file: {source}", path.display())]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{}: message {sequence} on {topic}: {source}", path.display())]
    Message {
        path: PathBuf,
        topic: String,
        sequence: u32,
        source: cdr::CdrError,
    },
    #[error("{}: {reason}", path.display())]
    Content { path: PathBuf, reason: String },
}

impl RecordingError {
    pub(crate) fn mcap(path: &Path, source: mcap::McapError) -> Self {
        RecordingError::Mcap {
            path: path.to_path_buf(),
            source,
        }
    }
}
