//! Tests of the recording format and the replay drivers on small synthetic recordings.

use super::*;
use crate::mcap_io::{RecordingWriter, read_info};
use imsl_common::msg::{Belief, FeatureSet, FrameLayout};

struct TempFile(PathBuf);

impl TempFile {
    fn new(tag: &str) -> TempFile {
        let dir = std::env::temp_dir().join(format!("imsl-hw-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        TempFile(dir.join(format!("{tag}.mcap")))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
        // The folder is this test process's own: gone once its last recording is.
        if let Some(dir) = self.0.parent() {
            let _ = std::fs::remove_dir(dir);
        }
    }
}

const W: u32 = 4;
const H: u32 = 3;

fn frame(k: u64) -> (FrameHeader, Vec<u8>) {
    let header = FrameHeader {
        stamp: Stamp::new(k),
        width: W,
        height: H,
        fx: 5.0,
        fy: 5.5,
        cx: 1.5,
        cy: 1.0,
        depth_scale: 0.001,
        theta: k as f64 * 0.1,
        action: k as u32,
        _reserved: 0,
    };
    let len = FrameLayout {
        width: W,
        height: H,
    }
    .len();
    let payload = (0..len).map(|i| (i as u64 * 7 + k * 13) as u8).collect();
    (header, payload)
}

fn state(k: u64, theta: f64, fault: u32) -> ActuatorState {
    ActuatorState {
        stamp: Stamp::new(k),
        theta,
        commanded_theta: theta,
        action: if k == 0 { NO_ACTION } else { (k - 1) as u32 },
        fault,
    }
}

fn command(k: u64, action: u32) -> Command {
    Command {
        stamp: Stamp::new(k),
        action,
        aspects: 1,
        theta: action as f64 * 0.5,
        m1: 0.5,
        ..Default::default()
    }
}

/// A recorded run of `n` cycles: cycle k has state k, frame k (10 ms apart), features, belief
/// and command k (action k % 3); the state of cycle 3 is a recorded fault.
fn record(path: &Path, n: u64) {
    let mut md = BTreeMap::new();
    md.insert("world".to_string(), "test".to_string());
    let mut w = RecordingWriter::create(path, &md).unwrap();
    for k in 0..n {
        let t = 1_000_000_000 + k * 10_000_000;
        let fault = u32::from(k == 3);
        w.write_state(&state(k, k as f64 * 0.25, fault), t).unwrap();
        let (h, p) = frame(k);
        w.write_frame(&h, &p, t + 1).unwrap();
        let mut fs = Box::<FeatureSet>::default();
        fs.stamp = Stamp::new(k);
        w.write_features(&fs, t + 2).unwrap();
        let mut b = Box::<Belief>::default();
        b.stamp = Stamp::new(k);
        b.count = 1;
        b.probs[0] = 1.0;
        w.write_belief(&b, t + 3).unwrap();
        w.write_command(&command(k, (k % 3) as u32), t + 4).unwrap();
    }
    w.finish().unwrap();
}

fn source(path: &Path) -> ReplaySource {
    ReplaySource {
        path: path.to_path_buf(),
        pace: Pace::Lockstep,
    }
}

#[test]
fn recording_round_trips_every_topic_and_its_summary() {
    let file = TempFile::new("roundtrip");
    record(&file.0, 5);
    let info = read_info(&file.0).unwrap();
    assert_eq!(info.metadata["world"], "test");
    assert_eq!(info.metadata["format"], crate::mcap_io::FORMAT_VERSION);
    for topic in [
        topics::ACTUATOR_STATE,
        topics::COLOR,
        topics::DEPTH,
        topics::CAMERA_INFO,
        topics::FRAME,
        topics::FEATURES,
        topics::BELIEF,
        topics::COMMAND,
    ] {
        assert_eq!(info.count(topic), 5, "{topic}");
    }
    let items: Vec<Recorded> = RecordingReader::open(&file.0, Select::All)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(items.len(), 25);
    let frames: Vec<&RecordedFrame> = items
        .iter()
        .filter_map(|i| match i {
            Recorded::Frame(f) => Some(f),
            _ => None,
        })
        .collect();
    for (k, f) in frames.iter().enumerate() {
        let (h, p) = frame(k as u64);
        assert_eq!(f.header, h);
        assert_eq!(f.payload, p);
    }
    let no_frames = RecordingReader::open(&file.0, Select::NoFrames)
        .unwrap()
        .count();
    assert_eq!(no_frames, 20);
}

#[test]
fn lockstep_camera_delivers_frame_k_rewinds_and_reports_the_end() {
    let file = TempFile::new("camera");
    record(&file.0, 6);
    let mut cam = ReplayCamera::open(&source(&file.0)).unwrap();
    assert_eq!(cam.frames(), 6);
    let format = cam.format();
    assert_eq!((format.width, format.height, format.fx), (W, H, 5.0));
    let mut header = format;
    let mut payload = vec![0u8; format.layout().len()];
    for k in [0u64, 1, 2, 4, 2, 5] {
        cam.capture(k, -1.0, &mut header, &mut payload).unwrap();
        assert_eq!(payload, frame(k).1, "cycle {k}");
        assert_eq!((header.stamp.k, header.theta), (k, -1.0));
    }
    assert!(cam.covers(5) && !cam.covers(6));
    let e = cam.capture(6, 0.0, &mut header, &mut payload).unwrap_err();
    assert_eq!(e.fault, Fault::Disconnected);
    assert!(
        e.message
            .contains("no frame for cycle 6 (its last frame is of cycle 5)"),
        "{e}"
    );
    assert!(cam.describe().contains("6 frames 4x3"));
}

#[test]
fn paced_camera_follows_the_recorded_clock() {
    let file = TempFile::new("paced");
    record(&file.0, 8);
    let spec = format!("{}?pace=recorded", file.0.display());
    let source = ReplaySource::parse(Path::new(&spec)).unwrap();
    assert_eq!(source.pace, Pace::Recorded);
    let mut cam = ReplayCamera::open(&source).unwrap();
    let mut header = cam.format();
    let mut payload = vec![0u8; header.layout().len()];
    let start = Instant::now();
    cam.capture(0, 0.0, &mut header, &mut payload).unwrap();
    assert_eq!(payload, frame(0).1);
    // Frames are 10 ms apart: after 35 ms the next one due is frame 4 (at 40 ms).
    std::thread::sleep(Duration::from_millis(35));
    cam.capture(1, 0.0, &mut header, &mut payload).unwrap();
    assert!(start.elapsed() >= Duration::from_millis(40));
    assert_eq!(payload, frame(4).1);
    assert_eq!(header.stamp.k, 1);
}

#[test]
fn paced_camera_signals_the_end_of_its_recording() {
    let file = TempFile::new("paced-end");
    record(&file.0, 3);
    let spec = format!("{}?pace=recorded", file.0.display());
    let mut cam = ReplayCamera::open(&ReplaySource::parse(Path::new(&spec)).unwrap()).unwrap();
    let end = cam.end_signal();
    let mut header = cam.format();
    let mut payload = vec![0u8; header.layout().len()];
    cam.capture(0, 0.0, &mut header, &mut payload).unwrap();
    assert!(end.get().is_none());
    // The three frames span 20 ms: after 50 ms the stream has none left.
    std::thread::sleep(Duration::from_millis(50));
    let e = cam.capture(1, 0.0, &mut header, &mut payload).unwrap_err();
    assert_eq!(e.fault, Fault::Disconnected);
    assert!(
        e.message
            .contains("no frame for cycle 1 (its last frame is of cycle 2)"),
        "{e}"
    );
    assert_eq!(end.get(), Some(&StreamEnd { k: 1, last: 2 }));
}

#[test]
fn replay_options_are_parsed_and_checked() {
    let p = ReplaySource::parse(Path::new("run.mcap")).unwrap();
    assert_eq!(
        (p.path.to_str(), p.pace),
        (Some("run.mcap"), Pace::Lockstep)
    );
    let p = ReplaySource::parse(Path::new("a/run.mcap?pace=lockstep")).unwrap();
    assert_eq!(p.path, PathBuf::from("a/run.mcap"));
    for bad in ["run.mcap?pace=fast", "run.mcap?speed=2"] {
        let e = ReplaySource::parse(Path::new(bad)).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains(bad) && text.contains("pace=recorded"),
            "{text}"
        );
    }
}

#[test]
fn actuator_answers_recorded_poses_faults_and_divergence() {
    let file = TempFile::new("actuator");
    record(&file.0, 6);
    let mut act = ReplayActuator::open(&source(&file.0)).unwrap();
    assert_eq!(act.pose().unwrap(), 0.0);
    assert_eq!(act.execute(0, 0, 0.0).unwrap(), 0.25);
    assert_eq!(act.execute(1, 1, 0.5).unwrap(), 0.5);
    // The recorded state of cycle 3 is a timeout fault; the pose is still the recorded one.
    let e = act.execute(2, 2, 1.0).unwrap_err();
    assert_eq!(e.fault, Fault::Timeout);
    assert_eq!(act.pose().unwrap(), 0.75);
    assert_eq!(act.execute(3, 0, 0.0).unwrap(), 1.0);
    let e = act.execute(4, 2, 1.0).unwrap_err();
    assert_eq!(e.fault, Fault::Device);
    assert!(
        e.message.contains("diverged at cycle 4")
            && e.message.contains("asked for action 2 (theta 1)")
            && e.message.contains("recording has action 1 (theta 0.5)"),
        "{e}"
    );
    // The last command has no recorded outcome (the run ended there).
    let e = act.execute(5, 2, 1.0).unwrap_err();
    assert!(e.message.contains("no actuator state for cycle 6"), "{e}");
    let e = act.execute(9, 0, 0.0).unwrap_err();
    assert!(e.message.contains("no command for cycle 9"), "{e}");
}

#[test]
fn camera_only_and_broken_files_are_refused_with_the_file_named() {
    let file = TempFile::new("camonly");
    let mut w = RecordingWriter::create(&file.0, &BTreeMap::new()).unwrap();
    let (h, p) = frame(0);
    w.write_frame(&h, &p, 5).unwrap();
    w.finish().unwrap();
    assert_eq!(ReplayCamera::open(&source(&file.0)).unwrap().frames(), 1);
    let e = ReplayActuator::open(&source(&file.0))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&file.0.display().to_string()) && e.contains("camera-only"),
        "{e}"
    );

    let junk = TempFile::new("junk");
    std::fs::write(&junk.0, b"not an mcap file at all").unwrap();
    let e = ReplayCamera::open(&source(&junk.0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("junk.mcap"), "{e}");
    let missing = ReplayCamera::open(&source(Path::new("/nonexistent/x.mcap")))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("/nonexistent/x.mcap"), "{missing}");
}
