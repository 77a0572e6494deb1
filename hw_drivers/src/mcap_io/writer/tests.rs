//! The recording's clocks: wall-clock ROS stamps and publish times, the monotonic stamp kept.

use super::super::{Recorded, RecordingReader, Select, read_info};
use super::*;
use imsl_common::msg::{FrameLayout, Stamp};

#[test]
fn monotonic_stamps_become_wall_clock_and_stay_in_the_imsl_fields() {
    let dir = std::env::temp_dir().join(format!("imsl-hw-writer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("clock.mcap");
    // A machine up for an hour, on 2026-01-01.
    let (mono, wall) = (3_600_000_000_000u64, 1_767_225_600_000_000_000u64);
    let offset = (wall - mono) as i64;
    let mut w = RecordingWriter::create_monotonic(&path, &BTreeMap::new(), offset).unwrap();
    let (width, height) = (2, 2);
    let header = FrameHeader {
        stamp: Stamp {
            t_ns: mono,
            ..Stamp::new(0)
        },
        width,
        height,
        depth_scale: 0.001,
        ..Default::default()
    };
    let payload = vec![7u8; FrameLayout { width, height }.len()];
    w.write_frame(&header, &payload, wall + 5_000).unwrap();
    let state = ActuatorState {
        stamp: Stamp {
            t_ns: mono + 1_000,
            ..Stamp::new(0)
        },
        ..Default::default()
    };
    w.write_state(&state, wall + 6_000).unwrap();
    w.finish().unwrap();

    let bytes = std::fs::read(&path).unwrap();
    let mut seen = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let expected = if m.channel.topic == topics::ACTUATOR_STATE {
            wall + 1_000
        } else {
            wall
        };
        assert_eq!(m.publish_time, expected, "{}", m.channel.topic);
        assert!(m.log_time >= wall, "{}", m.channel.topic);
        if m.channel
            .schema
            .as_ref()
            .unwrap()
            .name
            .starts_with("sensor_msgs/")
        {
            // CDR: 4 bytes of encapsulation, then header.stamp (int32 sec, uint32 nanosec).
            let sec = i32::from_le_bytes(m.data[4..8].try_into().unwrap());
            let nsec = u32::from_le_bytes(m.data[8..12].try_into().unwrap());
            assert_eq!(
                sec as u64 * 1_000_000_000 + u64::from(nsec),
                wall,
                "{}",
                m.channel.topic
            );
            seen += 1;
        }
    }
    assert_eq!(seen, 3, "camera info, colour and depth carry a ROS header");
    let info = read_info(&path).unwrap();
    assert_eq!(info.metadata[MONOTONIC_TO_WALL], offset.to_string());
    // The monotonic stamps replay unchanged.
    for item in RecordingReader::open(&path, Select::All).unwrap() {
        match item.unwrap() {
            Recorded::Frame(f) => assert_eq!(f.header.stamp.t_ns, mono),
            Recorded::State(s) => assert_eq!(s.stamp.t_ns, mono + 1_000),
            _ => {}
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
