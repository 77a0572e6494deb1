//! Writes an imsl recording: every topic of a run as ROS 2 (CDR) messages in an MCAP file.
//!
//! Times follow the ROS convention: `log_time`, `publish_time` and the `header.stamp` of the
//! standard messages are wall-clock nanoseconds since the Unix epoch, so Foxglove and the ROS
//! tools show the date of the run. A run stamps its messages with `CLOCK_MONOTONIC`
//! (`Stamp::t_ns`, what the latency tools compare across processes): that time stays, lossless,
//! in the `stamp.t_ns` field of every `imsl_msgs` message, and the metadata key
//! [`MONOTONIC_TO_WALL`] holds the offset that turned it into the wall-clock stamps.

use super::schema::{self, DEPTH16, RGB8, SchemaDef};
use super::{RecordingError, topics};
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, FrameHeader};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The ROS frame id of the camera (colour and depth are registered).
pub const CAMERA_FRAME: &str = "imsl_camera";
/// The MCAP metadata record holding the run's description.
pub const METADATA_NAME: &str = "imsl";
/// Format version written into the metadata (`format` key).
pub const FORMAT_VERSION: &str = "imsl-mcap-1";
/// The metadata key of a recording whose messages were stamped with `CLOCK_MONOTONIC`: the
/// nanoseconds added to a `stamp.t_ns` to give its wall-clock `header.stamp` and
/// `publish_time` (signed decimal).
pub const MONOTONIC_TO_WALL: &str = "monotonic_to_wall_ns";

struct Channels {
    state: u16,
    rgb: u16,
    depth: u16,
    info: u16,
    frame: u16,
    features: u16,
    belief: u16,
    command: u16,
}

/// An MCAP file being written. [`RecordingWriter::finish`] writes the summary (indexes and
/// statistics); a writer dropped without it still closes the file as well as it can.
pub struct RecordingWriter {
    writer: mcap::Writer<BufWriter<File>>,
    channels: Channels,
    path: PathBuf,
    /// Added to a message's `stamp.t_ns` for its wall-clock stamps (0: already wall-clock).
    to_wall_ns: i64,
}

impl std::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .finish()
    }
}

impl RecordingWriter {
    /// The wall-clock time of a message stamped `t_ns` and logged at `log_time` (wall clock):
    /// its stamp moved to the wall clock if it has one, else the log time.
    fn publish_time(&self, t_ns: u64, log_time: u64) -> u64 {
        if t_ns == 0 {
            return log_time;
        }
        let wall = i128::from(t_ns) + i128::from(self.to_wall_ns);
        u64::try_from(wall.max(0)).unwrap_or(u64::MAX)
    }
}

/// MCAP sequence numbers are `u32`; the cycle is the natural one.
fn sequence(k: u64) -> u32 {
    u32::try_from(k).unwrap_or(u32::MAX)
}

impl RecordingWriter {
    /// Creates `path` (replacing it) and writes the schemas, channels and the metadata record
    /// `imsl` (`metadata` plus the `format` key), for messages stamped with the wall clock
    /// (or not at all).
    pub fn create(
        path: &Path,
        metadata: &BTreeMap<String, String>,
    ) -> Result<RecordingWriter, RecordingError> {
        RecordingWriter::create_with_offset(path, metadata, None)
    }

    /// Like [`RecordingWriter::create`], for messages stamped with `CLOCK_MONOTONIC`:
    /// `to_wall_ns` (wall clock minus monotonic clock, read together) moves their stamps to
    /// the wall clock, and is written into the metadata as [`MONOTONIC_TO_WALL`].
    pub fn create_monotonic(
        path: &Path,
        metadata: &BTreeMap<String, String>,
        to_wall_ns: i64,
    ) -> Result<RecordingWriter, RecordingError> {
        RecordingWriter::create_with_offset(path, metadata, Some(to_wall_ns))
    }

    fn create_with_offset(
        path: &Path,
        metadata: &BTreeMap<String, String>,
        to_wall_ns: Option<i64>,
    ) -> Result<RecordingWriter, RecordingError> {
        let io = |e: std::io::Error| RecordingError::Io {
            path: path.to_path_buf(),
            source: e,
        };
        let file = File::create(path).map_err(io)?;
        let options = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("imsl ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4));
        let mut writer = options
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| RecordingError::mcap(path, e))?;
        let mcap_err = |e| RecordingError::mcap(path, e);
        let mut channel = |topic: &str, def: &SchemaDef| -> Result<u16, RecordingError> {
            let schema = writer
                .add_schema(def.name, "ros2msg", def.text.as_bytes())
                .map_err(mcap_err)?;
            writer
                .add_channel(schema, topic, "cdr", &BTreeMap::new())
                .map_err(mcap_err)
        };
        let image = schema::image_schema();
        let channels = Channels {
            state: channel(topics::ACTUATOR_STATE, &schema::actuator_state_schema())?,
            rgb: channel(topics::COLOR, &image)?,
            depth: channel(topics::DEPTH, &image)?,
            info: channel(topics::CAMERA_INFO, &schema::camera_info_schema())?,
            frame: channel(topics::FRAME, &schema::frame_info_schema())?,
            features: channel(topics::FEATURES, &schema::feature_set_schema())?,
            belief: channel(topics::BELIEF, &schema::belief_schema())?,
            command: channel(topics::COMMAND, &schema::command_schema())?,
        };
        let mut md = metadata.clone();
        md.insert("format".into(), FORMAT_VERSION.into());
        if let Some(offset) = to_wall_ns {
            md.insert(MONOTONIC_TO_WALL.into(), offset.to_string());
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.into(),
                metadata: md,
            })
            .map_err(mcap_err)?;
        Ok(RecordingWriter {
            writer,
            channels,
            path: path.to_path_buf(),
            to_wall_ns: to_wall_ns.unwrap_or(0),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn put(
        &mut self,
        channel: u16,
        k: u64,
        log_time: u64,
        publish: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: sequence(k),
            log_time,
            publish_time: publish,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| RecordingError::mcap(&self.path, e))
    }

    pub fn write_state(&mut self, s: &ActuatorState, log_time: u64) -> Result<(), RecordingError> {
        let t = self.publish_time(s.stamp.t_ns, log_time);
        self.put(
            self.channels.state,
            s.stamp.k,
            log_time,
            t,
            &schema::encode_actuator_state(s),
        )
    }

    /// Writes a frame as four messages, in this order: camera info, colour image, depth image
    /// (the raw depth units, millimetres when `depth_scale` is 0.001) and frame info.
    pub fn write_frame(
        &mut self,
        h: &FrameHeader,
        payload: &[u8],
        log_time: u64,
    ) -> Result<(), RecordingError> {
        let layout = h.layout();
        if payload.len() < layout.len() {
            return Err(RecordingError::Content {
                path: self.path.clone(),
                reason: format!(
                    "frame of cycle {} is {} bytes, its {}x{} header needs {}",
                    h.stamp.k,
                    payload.len(),
                    h.width,
                    h.height,
                    layout.len()
                ),
            });
        }
        let (rgb, depth) = layout.split(payload);
        let t = self.publish_time(h.stamp.t_ns, log_time);
        let k = h.stamp.k;
        let c = (
            self.channels.info,
            self.channels.rgb,
            self.channels.depth,
            self.channels.frame,
        );
        self.put(
            c.0,
            k,
            log_time,
            t,
            &schema::encode_camera_info(t, CAMERA_FRAME, h),
        )?;
        let color = schema::encode_image(t, CAMERA_FRAME, h.width, h.height, RGB8, 3, rgb);
        self.put(c.1, k, log_time, t, &color)?;
        let depth = schema::encode_image(t, CAMERA_FRAME, h.width, h.height, DEPTH16, 2, depth);
        self.put(c.2, k, log_time, t, &depth)?;
        self.put(c.3, k, log_time, t, &schema::encode_frame_info(h))
    }

    pub fn write_features(&mut self, f: &FeatureSet, log_time: u64) -> Result<(), RecordingError> {
        let t = self.publish_time(f.stamp.t_ns, log_time);
        self.put(
            self.channels.features,
            f.stamp.k,
            log_time,
            t,
            &schema::encode_feature_set(f),
        )
    }

    pub fn write_belief(&mut self, b: &Belief, log_time: u64) -> Result<(), RecordingError> {
        let t = self.publish_time(b.stamp.t_ns, log_time);
        self.put(
            self.channels.belief,
            b.stamp.k,
            log_time,
            t,
            &schema::encode_belief(b),
        )
    }

    pub fn write_command(&mut self, c: &Command, log_time: u64) -> Result<(), RecordingError> {
        let t = self.publish_time(c.stamp.t_ns, log_time);
        self.put(
            self.channels.command,
            c.stamp.k,
            log_time,
            t,
            &schema::encode_command(c),
        )
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<(), RecordingError> {
        self.writer
            .finish()
            .map_err(|e| RecordingError::mcap(&self.path, e))?;
        let mut file = self.writer.into_inner();
        std::io::Write::flush(&mut file).map_err(|e| RecordingError::Io {
            path: self.path.clone(),
            source: e,
        })
    }
}

#[cfg(test)]
mod tests;
