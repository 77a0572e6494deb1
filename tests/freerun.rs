//! End-to-end test of free-running mode: the real process set with a camera capturing on its
//! own frame period. Every cycle's frame must be the first one captured after the actuator
//! reported that cycle's pose, and the learner must get exactly one belief per cycle.

mod support;

use imsl_services::node::timing::{CycleTiming, TIMING_ENV, TimingLog, read_timing};
use imsl_transport::leftover_files;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;
use support::*;

/// Far above any expected runtime: only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(900);
const ACTIONS: u64 = 30;

fn rows(dir: &Path, service: &str) -> Vec<CycleTiming> {
    read_timing(&TimingLog::path(dir, service)).expect("timing log")
}

/// Rows by the cycle of their input; a cycle seen twice fails the test.
fn by_input(rows: &[CycleTiming], service: &str) -> BTreeMap<u64, CycleTiming> {
    let mut map = BTreeMap::new();
    for r in rows {
        assert!(
            map.insert(r.k_in, *r).is_none(),
            "{service} handled cycle {} twice",
            r.k_in
        );
    }
    map
}

#[test]
fn a_free_running_run_uses_the_first_frame_after_each_pose_and_one_belief_per_cycle() {
    let tmp = TempDir::new("free");
    let out = tmp.path().join("out");
    let name = run_name("free");
    let mut cmd = imsl();
    cmd.env(TIMING_ENV, "1")
        .args(["run", "--quiet", "--clock", "free", "--fps", "60"])
        .args([
            "--max-actions",
            &ACTIONS.to_string(),
            "--run",
            &name,
            "--out",
        ])
        .arg(&out);
    let output = run_to_end(&mut cmd, WATCHDOG);
    assert!(
        output.status.success(),
        "imsl run --clock free failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&read(&out.join("summary.json"))).expect("summary.json");
    assert_eq!(summary["actions"].as_u64(), Some(ACTIONS), "{summary}");
    let dir = out.join(".imsl");
    let run_json = read(&dir.join("run.json"));
    assert!(run_json.contains(r#""mode": "free""#), "{run_json}");

    // State k is the actuator's output of cycle k (state 0, sent before any command, has no row).
    let states: BTreeMap<u64, u64> = rows(&dir, "actuator")
        .iter()
        .map(|r| (r.k_out, r.publish_ns))
        .collect();
    // The camera's row of cycle k ends at the publish of the first frame after state k.
    let camera = by_input(&rows(&dir, "camera"), "camera");
    // Feature extraction's row of cycle k: the frame it used, with its capture time.
    let features = by_input(&rows(&dir, "feature-extraction"), "feature-extraction");
    let learner = by_input(&rows(&dir, "learner"), "learner");

    // One belief per cycle: the learner answered cycles 0..=ACTIONS once each (the last is the
    // end of the run).
    assert_eq!(
        learner.keys().copied().collect::<Vec<_>>(),
        (0..=ACTIONS).collect::<Vec<_>>()
    );
    for k in 1..=ACTIONS {
        let state_ns = states[&k];
        let used = features[&k];
        let first = camera[&k];
        assert!(
            used.sent_ns >= state_ns,
            "cycle {k}: frame captured at {} before the pose was reported at {state_ns}",
            used.sent_ns
        );
        // Captures are sequential: a frame captured no later than the first frame after the
        // state was published is that first frame.
        assert!(
            used.sent_ns <= first.publish_ns,
            "cycle {k}: used a frame captured at {}, after the cycle's first frame went out at {}",
            used.sent_ns,
            first.publish_ns
        );
    }
    let files = leftover_files(&name).expect("list leftovers");
    assert!(files.is_empty(), "run {name} left files behind: {files:?}");
    assert_eq!(
        service_pid("camera", &dir),
        None,
        "a service is still running"
    );
}

#[test]
fn free_running_is_refused_in_process_and_a_bad_frame_rate_is_named() {
    let tmp = TempDir::new("free-bad");
    for (args, expected) in [
        (
            &["--clock", "free", "--mode", "inproc"][..],
            "--mode processes",
        ),
        (&["--clock", "free", "--fps", "0"][..], "--fps"),
    ] {
        let mut cmd = imsl();
        cmd.args(["run", "--quiet", "--max-actions", "2", "--out"])
            .arg(tmp.path().join("out"))
            .args(args);
        let output = run_to_end(&mut cmd, WATCHDOG);
        let err = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{args:?} was accepted");
        assert!(err.contains(expected), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}
