//! End-to-end tests of world events (`[[events]]`): a run whose world changes mid-run gives the
//! same trace in both modes, and its frames, ground truth and evaluation follow the change.

mod support;

use imsl_transport::leftover_files;
use std::path::Path;
use std::time::Duration;
use support::*;

/// Far above any expected runtime: only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(900);

/// `worlds/room-moved.toml` with its event moved to cycle `at`.
fn moved_world(dir: &Path, at: u64) -> std::path::PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../worlds/room-moved.toml"),
    )
    .expect("read worlds/room-moved.toml");
    assert!(text.contains("at = 2000"));
    let path = dir.join("moved.toml");
    std::fs::write(&path, text.replace("at = 2000", &format!("at = {at}"))).unwrap();
    path
}

fn run(world: &Path, mode: &str, out: &Path, run: &str, extra: &[&str]) {
    let mut cmd = imsl();
    cmd.args(["run", "--quiet", "--mode", mode, "--seed", "3", "--world"])
        .arg(world)
        .args(["--run", run, "--out"])
        .arg(out)
        .args(extra);
    let output = run_to_end(&mut cmd, WATCHDOG);
    assert!(
        output.status.success(),
        "imsl run --mode {mode} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

#[test]
fn a_run_with_an_event_is_the_same_in_both_modes_and_follows_the_moved_ball() {
    let tmp = TempDir::new("events");
    let world = moved_world(tmp.path(), 40);
    let (a, b) = (tmp.path().join("inproc"), tmp.path().join("processes"));
    let rb = run_name("events1");
    run(
        &world,
        "inproc",
        &a,
        &run_name("events0"),
        &["--max-actions", "120"],
    );
    run(&world, "processes", &b, &rb, &["--max-actions", "120"]);
    let trace = read(&a.join("trace.csv"));
    assert_eq!(trace, read(&b.join("trace.csv")), "trace.csv differs");
    assert_eq!(
        read(&a.join("atg.json")),
        read(&b.join("atg.json")),
        "atg.json differs"
    );
    assert!(leftover_files(&rb).unwrap().is_empty());
    // Poses near bin -0.7 show balls 0 1 2 (true aspect 0) before cycle 40 in most moves and
    // balls 0 1 (true aspect 1) in every move from cycle 40 on.
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let idx = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let (k_col, pose_col, true_col) = (idx("k"), idx("pose"), idx("true_aspect"));
    let mut after = 0;
    for line in trace.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let k: u64 = f[k_col].parse().unwrap();
        let pose: f64 = f[pose_col].parse().unwrap();
        if (pose + 0.7).abs() < 0.02 && k >= 40 {
            assert_eq!(f[true_col], "1", "cycle {k} at pose {pose}: {line}");
            after += 1;
        }
    }
    assert!(after > 0, "no move to bin -0.7 after the event");
}
