//! Fuzz tests of the recording reader on stable Rust: every message decoder on mutations of
//! real encoded messages, and the reader (integrity check, summary, message stream) on
//! recordings with bytes overwritten, inserted, dropped or cut. Each gives a value or an error,
//! never a panic or a huge allocation. The budget is `PROPTEST_CASES` (`scripts/fuzz`).

use super::schema::{self, DEPTH16, RGB8};
use super::{RecordingReader, RecordingWriter, Select, read_info};
use crate::fuzz_cases;
use imsl_common::msg::{
    ActuatorState, Belief, Command, Feature, FeatureSet, FrameHeader, FrameLayout, Stamp,
};
use proptest::prelude::*;
use std::collections::BTreeMap;

/// Real payloads of every message type, as the writer encodes them.
fn payloads() -> Vec<(usize, Vec<u8>)> {
    let header = FrameHeader {
        stamp: Stamp::new(3),
        width: 4,
        height: 2,
        fx: 3.0,
        fy: 3.0,
        depth_scale: 0.001,
        ..Default::default()
    };
    let mut fs = Box::<FeatureSet>::default();
    fs.stamp = Stamp::new(3);
    fs.count = 2;
    fs.features[1] = Feature {
        x: 1.0,
        ..Default::default()
    };
    let mut b = Box::<Belief>::default();
    b.count = 3;
    b.probs[..3].copy_from_slice(&[0.2, 0.3, 0.5]);
    vec![
        (0, schema::encode_image(7, "cam", 4, 2, RGB8, 3, &[9; 24])),
        (
            1,
            schema::encode_image(7, "cam", 4, 2, DEPTH16, 2, &[1; 16]),
        ),
        (2, schema::encode_camera_info(7, "cam", &header)),
        (3, schema::encode_actuator_state(&ActuatorState::default())),
        (4, schema::encode_frame_info(&header)),
        (5, schema::encode_feature_set(&fs)),
        (6, schema::encode_belief(&b)),
        (7, schema::encode_command(&Command::default())),
    ]
}

fn decode(kind: usize, data: &[u8]) {
    // The result is either; only a panic fails.
    let _ = match kind {
        0 => schema::decode_image(data, RGB8, 3).map(|_| ()),
        1 => schema::decode_image(data, DEPTH16, 2).map(|_| ()),
        2 => schema::decode_camera_info(data).map(|_| ()),
        3 => schema::decode_actuator_state(data).map(|_| ()),
        4 => schema::decode_frame_info(data).map(|_| ()),
        5 => schema::decode_feature_set(data).map(|_| ()),
        6 => schema::decode_belief(data).map(|_| ()),
        _ => schema::decode_command(data).map(|_| ()),
    };
}

#[derive(Clone, Debug)]
enum Edit {
    Set(f64, u8),
    Insert(f64, Vec<u8>),
    Remove(f64, usize),
    Cut(f64),
}

fn edit() -> impl Strategy<Value = Edit> {
    let at = 0.0f64..1.0;
    let byte = prop_oneof![Just(0u8), Just(0xFF), Just(0x80), Just(0x7F), any::<u8>()];
    prop_oneof![
        4 => (at.clone(), byte.clone()).prop_map(|(a, v)| Edit::Set(a, v)),
        1 => (at.clone(), prop::collection::vec(byte, 1..9)).prop_map(|(a, v)| Edit::Insert(a, v)),
        1 => (at.clone(), 1usize..9).prop_map(|(a, n)| Edit::Remove(a, n)),
        1 => at.prop_map(Edit::Cut),
    ]
}

fn apply(bytes: &mut Vec<u8>, e: &Edit) {
    let n = bytes.len();
    let i = |a: f64| ((n.saturating_sub(1)) as f64 * a) as usize;
    if n == 0 {
        return;
    }
    match e {
        Edit::Set(a, v) => bytes[i(*a)] = *v,
        Edit::Insert(a, v) => {
            let at = i(*a);
            bytes.splice(at..at, v.iter().copied());
        }
        Edit::Remove(a, k) => {
            let at = i(*a);
            bytes.drain(at..(at + k).min(n));
        }
        Edit::Cut(a) => bytes.truncate(i(*a)),
    }
}

/// A small recording of three cycles.
fn recording(path: &std::path::Path) -> Vec<u8> {
    let mut w = RecordingWriter::create(path, &BTreeMap::new()).unwrap();
    let (width, height) = (4, 2);
    for k in 0..3u64 {
        let t = 1_000 + k * 10;
        w.write_state(
            &ActuatorState {
                stamp: Stamp::new(k),
                ..Default::default()
            },
            t,
        )
        .unwrap();
        let header = FrameHeader {
            stamp: Stamp::new(k),
            width,
            height,
            depth_scale: 0.001,
            ..Default::default()
        };
        let payload = vec![k as u8; FrameLayout { width, height }.len()];
        w.write_frame(&header, &payload, t + 1).unwrap();
        w.write_command(
            &Command {
                stamp: Stamp::new(k),
                ..Default::default()
            },
            t + 2,
        )
        .unwrap();
    }
    w.finish().unwrap();
    std::fs::read(path).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(fuzz_cases(512)))]

    #[test]
    fn fuzz_message_decoders_take_any_bytes(
        kind in 0usize..8,
        edits in prop::collection::vec(edit(), 0..6),
        raw in prop::collection::vec(any::<u8>(), 0..64),
    ) {
        let (k, mut data) = payloads().swap_remove(kind);
        for e in &edits {
            apply(&mut data, e);
        }
        decode(k, &data);
        decode(k, &raw);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(fuzz_cases(96)))]

    /// The integrity check catches every edit; the stream, read without it (as when a file
    /// changes after it was opened), stops on an error. Neither panics.
    #[test]
    fn fuzz_edited_recordings_are_refused_cleanly(
        edits in prop::collection::vec(edit(), 1..4),
        tag in any::<u64>(),
    ) {
        let dir = std::env::temp_dir().join(format!("imsl-hw-fuzz-{}-{tag}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        let good = recording(&path);
        let mut bad = good.clone();
        for e in &edits {
            apply(&mut bad, e);
        }
        std::fs::write(&path, &bad).unwrap();
        let opened = read_info(&path);
        if bad != good {
            prop_assert!(opened.is_err(), "an edited recording opened");
        }
        if let Ok(reader) = RecordingReader::open(&path, Select::All) {
            let items: Vec<_> = reader.collect();
            if bad != good {
                prop_assert!(items.iter().any(|i| i.is_err()), "an edited stream ended cleanly");
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
