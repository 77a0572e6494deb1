//! Reads an imsl recording back: the summary (message counts, run metadata) and a stream of the
//! recorded messages in file order, frames reassembled from their images and frame info.

use super::schema::{self, DEPTH16, RGB8};
use super::writer::METADATA_NAME;
use super::{RecordingError, topics};
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, FrameHeader};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// What the summary of a recording says.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordingInfo {
    /// The `imsl` metadata record (run description), empty if there is none.
    pub metadata: BTreeMap<String, String>,
    /// Messages per topic.
    pub counts: BTreeMap<String, u64>,
    /// Log time of the first and last message (ns).
    pub start_ns: u64,
    pub end_ns: u64,
}

impl RecordingInfo {
    /// Messages on `topic`.
    pub fn count(&self, topic: &str) -> u64 {
        self.counts.get(topic).copied().unwrap_or(0)
    }
}

/// Checks the integrity of `path` ([`super::verify()`]) and reads its summary section.
pub fn read_info(path: &Path) -> Result<RecordingInfo, RecordingError> {
    super::verify(path)?;
    let io = |e: std::io::Error| RecordingError::Io {
        path: path.to_path_buf(),
        source: e,
    };
    let mut file = File::open(path).map_err(io)?;
    let mut reader = mcap::sans_io::summary_reader::SummaryReader::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| RecordingError::mcap(path, e))? {
            mcap::sans_io::summary_reader::SummaryReadEvent::ReadRequest(n) => {
                let got = file.read(reader.insert(n)).map_err(io)?;
                reader.notify_read(got);
            }
            mcap::sans_io::summary_reader::SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(io)?;
                reader.notify_seeked(pos);
            }
        }
    }
    let summary = reader.finish().ok_or_else(|| RecordingError::Content {
        path: path.to_path_buf(),
        reason: "the file has no summary section (was the recording interrupted? \
                 `mcap recover` can repair it)"
            .into(),
    })?;
    let mut info = RecordingInfo::default();
    if let Some(stats) = &summary.stats {
        info.start_ns = stats.message_start_time;
        info.end_ns = stats.message_end_time;
        for (id, n) in &stats.channel_message_counts {
            if let Some(ch) = summary.channels.get(id) {
                *info.counts.entry(ch.topic.clone()).or_default() += n;
            }
        }
    }
    for index in &summary.metadata_indexes {
        if index.name != METADATA_NAME {
            continue;
        }
        let len = usize::try_from(index.length).map_err(|_| RecordingError::Content {
            path: path.to_path_buf(),
            reason: format!("metadata record of {} bytes", index.length),
        })?;
        let mut record = vec![0u8; len];
        file.seek(SeekFrom::Start(index.offset)).map_err(io)?;
        file.read_exact(&mut record).map_err(io)?;
        // A record is an opcode byte, a u64 length and the body.
        if record.len() < 9 {
            continue;
        }
        match mcap::parse_record(record[0], &record[9..]) {
            Ok(mcap::records::Record::Metadata(m)) => info.metadata.extend(m.metadata),
            Ok(_) => {}
            Err(e) => return Err(RecordingError::mcap(path, e)),
        }
    }
    Ok(info)
}

/// An RGB-D frame read back from a recording.
#[derive(Clone, Debug)]
pub struct RecordedFrame {
    pub header: FrameHeader,
    /// Laid out as `header.layout()` says (RGB, then little-endian `u16` depth).
    pub payload: Vec<u8>,
    /// Log time of the frame (ns).
    pub log_time: u64,
}

/// One recorded message.
#[derive(Clone, Debug)]
pub enum Recorded {
    State(ActuatorState),
    Frame(RecordedFrame),
    Features(Box<FeatureSet>),
    Belief(Box<Belief>),
    Command(Command),
}

/// Which topics a [`RecordingReader`] decodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Select {
    /// Everything.
    All,
    /// Frames only.
    Frames,
    /// Everything but frames (which are then not decoded or copied).
    NoFrames,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    State,
    Rgb,
    Depth,
    Frame,
    Features,
    Belief,
    Command,
}

fn kind_of(topic: &str) -> Option<(Kind, &'static str)> {
    Some(match topic {
        topics::ACTUATOR_STATE => (Kind::State, "imsl_msgs/msg/ActuatorState"),
        topics::COLOR => (Kind::Rgb, "sensor_msgs/msg/Image"),
        topics::DEPTH => (Kind::Depth, "sensor_msgs/msg/Image"),
        topics::FRAME => (Kind::Frame, "imsl_msgs/msg/FrameInfo"),
        topics::FEATURES => (Kind::Features, "imsl_msgs/msg/FeatureSet"),
        topics::BELIEF => (Kind::Belief, "imsl_msgs/msg/Belief"),
        topics::COMMAND => (Kind::Command, "imsl_msgs/msg/Command"),
        _ => return None,
    })
}

/// Streams the messages of a recording in file order.
pub struct RecordingReader {
    messages: mcap::io::MessageReader<BufReader<File>>,
    path: PathBuf,
    select: Select,
    rgb: Option<(u32, u32, Vec<u8>)>,
    depth: Option<(u32, u32, Vec<u8>)>,
    failed: bool,
}

impl std::fmt::Debug for RecordingReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingReader")
            .field("path", &self.path)
            .finish()
    }
}

impl RecordingReader {
    /// Opens `path` for streaming the topics `select` names.
    pub fn open(path: &Path, select: Select) -> Result<RecordingReader, RecordingError> {
        let io = |e| RecordingError::Io {
            path: path.to_path_buf(),
            source: e,
        };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        // No message of a chunk is given out before the chunk's CRC is checked; the data
        // section's and the summary's CRCs are checked when the stream reaches them.
        let options = mcap::sans_io::linear_reader::LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true)
            .with_record_length_limit(
                usize::try_from(super::verify::max_uncompressed("lz4", len)).unwrap_or(usize::MAX),
            );
        Ok(RecordingReader {
            messages: mcap::io::MessageReader::new_with_options(
                BufReader::with_capacity(1 << 20, file),
                options,
            ),
            path: path.to_path_buf(),
            select,
            rgb: None,
            depth: None,
            failed: false,
        })
    }

    /// The file being read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn content(&self, reason: String) -> RecordingError {
        RecordingError::Content {
            path: self.path.clone(),
            reason,
        }
    }

    fn decode(
        &mut self,
        message: &mcap::Message<'static>,
    ) -> Result<Option<Recorded>, RecordingError> {
        let topic = message.channel.topic.as_str();
        let Some((kind, schema_name)) = kind_of(topic) else {
            return Ok(None);
        };
        let frames = matches!(kind, Kind::Rgb | Kind::Depth | Kind::Frame);
        let wanted = match self.select {
            Select::All => true,
            Select::Frames => frames,
            Select::NoFrames => !frames,
        };
        if !wanted {
            return Ok(None);
        }
        let found = message.channel.schema.as_ref().map(|s| s.name.as_str());
        if found != Some(schema_name) || message.channel.message_encoding != "cdr" {
            return Err(self.content(format!(
                "topic {topic} has schema {} in encoding '{}', expected {schema_name} in 'cdr'",
                found.unwrap_or("(none)"),
                message.channel.message_encoding
            )));
        }
        let bad = |e: super::cdr::CdrError| RecordingError::Message {
            path: self.path.clone(),
            topic: topic.to_string(),
            sequence: message.sequence,
            source: e,
        };
        let data = &message.data[..];
        Ok(match kind {
            Kind::State => Some(Recorded::State(
                schema::decode_actuator_state(data).map_err(bad)?,
            )),
            Kind::Features => Some(Recorded::Features(
                schema::decode_feature_set(data).map_err(bad)?,
            )),
            Kind::Belief => Some(Recorded::Belief(schema::decode_belief(data).map_err(bad)?)),
            Kind::Command => Some(Recorded::Command(
                schema::decode_command(data).map_err(bad)?,
            )),
            Kind::Rgb => {
                let img = schema::decode_image(data, RGB8, 3).map_err(bad)?;
                self.rgb = Some((img.width, img.height, img.data.to_vec()));
                None
            }
            Kind::Depth => {
                let img = schema::decode_image(data, DEPTH16, 2).map_err(bad)?;
                self.depth = Some((img.width, img.height, img.data.to_vec()));
                None
            }
            Kind::Frame => {
                let header = schema::decode_frame_info(data).map_err(bad)?;
                let k = header.stamp.k;
                let (Some(rgb), Some(depth)) = (self.rgb.take(), self.depth.take()) else {
                    return Err(self.content(format!(
                        "frame info of cycle {k} is not preceded by its colour and depth images"
                    )));
                };
                let size = (header.width, header.height);
                if (rgb.0, rgb.1) != size || (depth.0, depth.1) != size {
                    return Err(self.content(format!(
                        "frame of cycle {k} is {}x{}, its colour image {}x{} and depth image {}x{}",
                        size.0, size.1, rgb.0, rgb.1, depth.0, depth.1
                    )));
                }
                let mut payload = rgb.2;
                payload.extend_from_slice(&depth.2);
                Some(Recorded::Frame(RecordedFrame {
                    header,
                    payload,
                    log_time: message.log_time,
                }))
            }
        })
    }
}

impl Iterator for RecordingReader {
    type Item = Result<Recorded, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            let message = match self.messages.next()? {
                Ok(m) => m,
                Err(e) => {
                    self.failed = true;
                    // The integrity check names the record; the stream's error does not.
                    return Some(Err(super::verify(&self.path)
                        .err()
                        .unwrap_or_else(|| RecordingError::mcap(&self.path, e))));
                }
            };
            match self.decode(&message) {
                Ok(Some(item)) => return Some(Ok(item)),
                Ok(None) => {}
                Err(e) => {
                    self.failed = true;
                    return Some(Err(e));
                }
            }
        }
    }
}
