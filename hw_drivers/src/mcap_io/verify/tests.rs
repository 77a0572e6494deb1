//! Bit flips in every section of a recording written by [`RecordingWriter`]: each is one error
//! naming the file and the record, at opening and in the message stream.

use super::super::{RecordingReader, RecordingWriter, Select, read_info};
use super::*;
use imsl_common::msg::{
    ActuatorState, Belief, Command, FeatureSet, FrameHeader, FrameLayout, NO_ACTION, Stamp,
};
use proptest::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("imsl-hw-verify-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A recorded run of `n` cycles with 16x12 frames, as `imsl run --record` writes it.
fn recording(path: &Path, n: u64) -> Vec<u8> {
    let mut md = BTreeMap::new();
    md.insert("world".to_string(), "room".to_string());
    let mut w = RecordingWriter::create(path, &md).unwrap();
    let (width, height) = (16, 12);
    let len = FrameLayout { width, height }.len();
    for k in 0..n {
        let t = 1_700_000_000_000_000_000 + k * 10_000_000;
        let state = ActuatorState {
            stamp: Stamp::new(k),
            theta: k as f64 * 0.25,
            commanded_theta: k as f64 * 0.25,
            action: if k == 0 { NO_ACTION } else { (k - 1) as u32 },
            fault: 0,
        };
        w.write_state(&state, t).unwrap();
        let header = FrameHeader {
            stamp: Stamp::new(k),
            width,
            height,
            fx: 20.0,
            fy: 20.0,
            cx: 7.5,
            cy: 5.5,
            depth_scale: 0.001,
            theta: state.theta,
            action: state.action,
            _reserved: 0,
        };
        let payload: Vec<u8> = (0..len).map(|i| (i as u64 * 31 + k * 7) as u8).collect();
        w.write_frame(&header, &payload, t + 1).unwrap();
        let mut fs = Box::<FeatureSet>::default();
        fs.stamp = Stamp::new(k);
        w.write_features(&fs, t + 2).unwrap();
        let mut b = Box::<Belief>::default();
        b.stamp = Stamp::new(k);
        w.write_belief(&b, t + 3).unwrap();
        let c = Command {
            stamp: Stamp::new(k),
            action: (k % 3) as u32,
            ..Default::default()
        };
        w.write_command(&c, t + 4).unwrap();
    }
    w.finish().unwrap();
    std::fs::read(path).unwrap()
}

/// The records of an MCAP file: opcode and offset.
fn records(bytes: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 8 < bytes.len() {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((bytes[pos], pos, len));
        pos += 9 + len;
    }
    out
}

fn first(bytes: &[u8], opcode: u8) -> (usize, usize) {
    records(bytes)
        .into_iter()
        .find(|r| r.0 == opcode)
        .map(|(_, at, len)| (at, len))
        .unwrap_or_else(|| panic!("no record {opcode:#04x}"))
}

fn flipped(bytes: &[u8], at: usize, bit: u8) -> Vec<u8> {
    let mut b = bytes.to_vec();
    b[at] ^= 1 << bit;
    b
}

fn error_of(path: &Path, bytes: &[u8]) -> String {
    std::fs::write(path, bytes).unwrap();
    let e = read_info(path).expect_err("a corrupted recording must not open");
    let line = e.to_string();
    assert!(line.starts_with(&path.display().to_string()), "{line}");
    assert!(!line.contains('\n'), "{line}");
    line
}

#[test]
fn an_intact_recording_passes_every_crc() {
    let tmp = TempDir::new("intact");
    let path = tmp.0.join("run.mcap");
    recording(&path, 4);
    let v = verify(&path).unwrap();
    assert!(
        v.chunks >= 1 && v.data_section_crc && v.summary_crc,
        "{v:?}"
    );
}

#[test]
fn a_flip_in_a_chunk_names_the_chunk_at_opening_and_in_the_stream() {
    let tmp = TempDir::new("chunk");
    let path = tmp.0.join("run.mcap");
    let good = recording(&path, 4);
    let (at, len) = first(&good, op::CHUNK);
    // In the compressed records, past the chunk header.
    let bad = flipped(&good, at + 9 + len - 40, 3);
    let line = error_of(&path, &bad);
    assert!(
        line.contains(&format!("chunk record at byte {at} (messages logged at ")),
        "{line}"
    );
    // The stream gives out no message of the chunk and stops on the same error.
    let items: Vec<_> = RecordingReader::open(&path, Select::All).unwrap().collect();
    assert_eq!(items.len(), 1, "{items:?}");
    let e = items[0].as_ref().unwrap_err().to_string();
    assert_eq!(e, line);
}

#[test]
fn a_flip_in_the_metadata_fails_the_data_section_crc() {
    let tmp = TempDir::new("metadata");
    let path = tmp.0.join("run.mcap");
    let good = recording(&path, 2);
    let (at, len) = first(&good, op::METADATA);
    let bad = flipped(&good, at + 9 + len - 3, 0);
    let line = error_of(&path, &bad);
    let (end, _) = first(&good, op::DATA_END);
    assert!(
        line.contains(&format!("the data section (bytes 0 to {end}) has CRC-32 ")),
        "{line}"
    );
    assert!(line.contains("the metadata"), "{line}");
}

#[test]
fn a_flip_in_the_summary_fails_the_summary_crc() {
    let tmp = TempDir::new("summary");
    let path = tmp.0.join("run.mcap");
    let good = recording(&path, 2);
    for opcode in [op::STATISTICS, op::CHUNK_INDEX, op::SCHEMA] {
        // The schemas are repeated in the summary: take the last one.
        let (at, len) = records(&good)
            .into_iter()
            .filter(|r| r.0 == opcode)
            .map(|(_, at, len)| (at, len))
            .next_back()
            .unwrap();
        let bad = flipped(&good, at + 9 + len / 2, 5);
        let line = error_of(&path, &bad);
        assert!(line.contains("the summary section (bytes "), "{line}");
        assert!(line.contains("the summary section is corrupted"), "{line}");
    }
}

#[test]
fn magic_and_file_errors_are_one_line_each() {
    let tmp = TempDir::new("magic");
    let path = tmp.0.join("run.mcap");
    let good = recording(&path, 2);
    let shown = path.display().to_string();
    let line = error_of(&path, &flipped(&good, 1, 0));
    assert_eq!(
        line,
        format!("{shown}: not an MCAP recording: the file does not start with the MCAP magic")
    );
    let line = error_of(&path, &flipped(&good, good.len() - 2, 0));
    assert_eq!(
        line,
        format!(
            "{shown}: the file does not end with the MCAP magic (bytes after the footer record \
             are corrupted)"
        )
    );
    let line = error_of(&path, b"");
    assert_eq!(
        line,
        format!("{shown}: the file is empty (0 bytes), not an MCAP recording")
    );
    let (at, _) = first(&good, op::CHUNK);
    let line = error_of(&path, &good[..at + 100]);
    assert!(
        line.starts_with(&format!("{shown}: chunk record at byte {at} is ")),
        "{line}"
    );
    assert!(line.contains("a cut-off recording"), "{line}");
    let line = error_of(&path, &good[..good.len() - 4]);
    assert!(
        line.contains("inside the closing MCAP magic (the recording was cut off)"),
        "{line}"
    );
    let mut longer = good.clone();
    longer.extend_from_slice(b"tail");
    let line = error_of(&path, &longer);
    assert!(line.contains("is followed by 12 bytes"), "{line}");
    let line = error_of(&path, &good[..good.len() - 30]);
    assert!(line.contains("the recording was cut off"), "{line}");
    let dir = tmp.0.join("dir.mcap");
    std::fs::create_dir_all(&dir).unwrap();
    let e = read_info(&dir).unwrap_err().to_string();
    assert_eq!(
        e,
        format!("{}: is a directory, not an MCAP recording", dir.display())
    );
    let missing = tmp.0.join("missing.mcap");
    let e = read_info(&missing).unwrap_err().to_string();
    assert_eq!(
        e,
        format!(
            "{}: No such file or directory (os error 2)",
            missing.display()
        )
    );
}

#[test]
fn the_stream_stops_on_a_corruption_the_opening_did_not_see() {
    // A file corrupted after it was opened: the stream checks the CRCs itself.
    let tmp = TempDir::new("late");
    let path = tmp.0.join("run.mcap");
    let good = recording(&path, 3);
    let mut reader = RecordingReader::open(&path, Select::NoFrames).unwrap();
    let (at, len) = first(&good, op::METADATA);
    std::fs::write(&path, flipped(&good, at + 9 + len - 3, 1)).unwrap();
    let items: Vec<_> = reader.by_ref().collect();
    let last = items.last().unwrap().as_ref().unwrap_err().to_string();
    assert!(last.contains("the data section"), "{last}");
    assert!(items[..items.len() - 1].iter().all(Result::is_ok));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(
        crate::fuzz_cases(64)
    ))]

    /// Any one-bit flip anywhere in the file is caught (CRC-32 detects every 1-bit error), as
    /// an error and not a panic.
    #[test]
    fn fuzz_every_one_bit_flip_is_caught(pos in 0.0f64..1.0, bit in 0u8..8) {
        let tmp = TempDir::new("flip");
        let path = tmp.0.join("run.mcap");
        let good = recording(&path, 2);
        let at = ((good.len() - 1) as f64 * pos) as usize;
        std::fs::write(&path, flipped(&good, at, bit)).unwrap();
        prop_assert!(verify(&path).is_err(), "flip of bit {} at byte {}", bit, at);
    }
}
