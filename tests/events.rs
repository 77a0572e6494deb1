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
    run_seed(world, mode, out, run, 3, extra)
}

fn run_seed(world: &Path, mode: &str, out: &Path, run: &str, seed: u64, extra: &[&str]) {
    let mut cmd = imsl();
    let seed = seed.to_string();
    cmd.args(["run", "--quiet", "--mode", mode, "--seed", &seed, "--world"])
        .arg(world)
        .args(["--run", run, "--out"])
        .arg(out)
        .args(extra);
    let output = run_to_end(&mut cmd, WATCHDOG);
    assert_ok(&output, &format!("imsl run --mode {mode}"));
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
    // Poses near bin -0.4 show balls 0 3 (true aspect 3) before cycle 40 and balls 0 3 4
    // (true aspect 4) from cycle 40 on.
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let idx = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let (k_col, pose_col, true_col) = (idx("k"), idx("pose"), idx("true_aspect"));
    let mut after = 0;
    for line in trace.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let k: u64 = f[k_col].parse().unwrap();
        let pose: f64 = f[pose_col].parse().unwrap();
        if (pose + 0.4).abs() < 0.02 {
            let want = if k >= 40 { "4" } else { "3" };
            assert_eq!(f[true_col], want, "cycle {k} at pose {pose}: {line}");
            after += usize::from(k >= 40);
        }
    }
    assert!(after > 0, "no move to bin -0.4 after the event");
}

/// A turntable whose cube changes mid-run (`worlds/turntable.toml` with face 1's large yellow
/// disc removed at cycle 40) gives the same trace in both modes, and its ground truth follows:
/// the poses that show face 1 have another true aspect from cycle 40 on.
#[test]
fn a_turntable_whose_marker_goes_is_the_same_in_both_modes() {
    let tmp = TempDir::new("tt-events");
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../worlds/turntable.toml"),
    )
    .expect("read worlds/turntable.toml");
    let world = tmp.path().join("turntable-marker.toml");
    std::fs::write(
        &world,
        format!(
            "{text}
[[events]]
at = 40
face = 1
marker = 0
remove = true
"
        ),
    )
    .unwrap();
    let (a, b) = (tmp.path().join("inproc"), tmp.path().join("processes"));
    let rb = run_name("ttev1");
    let extra = ["--max-actions", "100"];
    run(&world, "inproc", &a, &run_name("ttev0"), &extra);
    run(&world, "processes", &b, &rb, &extra);
    let trace = read(&a.join("trace.csv"));
    assert_eq!(trace, read(&b.join("trace.csv")), "trace.csv differs");
    assert_eq!(read(&a.join("atg.json")), read(&b.join("atg.json")));
    assert!(leftover_files(&rb).unwrap().is_empty());
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let idx = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let (k_col, pose_col, true_col) = (idx("k"), idx("pose"), idx("true_aspect"));
    let (mut before, mut after) = (Vec::new(), Vec::new());
    for line in trace.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let k: u64 = f[k_col].parse().unwrap();
        let pose: f64 = f[pose_col].parse().unwrap();
        if (pose - std::f64::consts::FRAC_PI_2).abs() < 0.1 {
            let side = if k >= 40 { &mut after } else { &mut before };
            side.push(f[true_col].to_string());
        }
    }
    assert!(
        !before.is_empty() && !after.is_empty(),
        "{before:?} {after:?}"
    );
    before.dedup();
    after.dedup();
    assert_eq!(
        before.len(),
        1,
        "one true aspect of face 1 before: {before:?}"
    );
    assert_eq!(after.len(), 1, "one true aspect of face 1 after: {after:?}");
    assert_ne!(
        before, after,
        "the true aspect of face 1 changes at the event"
    );
}

/// `imsl render --cycle K` renders the scene in force at cycle K: on `worlds/room-moved.toml`
/// pan bin -0.4 shows balls 0 3 before the event at cycle 2000 and balls 0 3 4 from it on, as
/// the real feature extraction finds them; without `--cycle`, the base scene.
#[test]
fn render_follows_the_events() {
    let tmp = TempDir::new("render-events");
    let world = Path::new(env!("CARGO_MANIFEST_DIR")).join("../worlds/room-moved.toml");
    let blobs = |extra: &[&str]| -> String {
        let mut cmd = imsl();
        cmd.args(["render", "--action", "4", "--world"])
            .arg(&world)
            .arg("--out")
            .arg(tmp.path().join("frame.png"))
            .arg("--overlay")
            .arg(tmp.path().join("overlay.png"))
            .args(extra);
        let out = run_to_end(&mut cmd, Duration::from_secs(120));
        assert_ok(&out, "imsl render");
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        let of = stdout
            .split(" of ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .unwrap_or_else(|| panic!("no blob count in {stdout}"));
        of.to_string()
    };
    assert_eq!(blobs(&[]), "2");
    assert_eq!(blobs(&["--cycle", "1999"]), "2");
    assert_eq!(blobs(&["--cycle", "2000"]), "3");
    assert_eq!(
        blobs(&["--k", "2000"]),
        "2",
        "--k draws noise in the base scene"
    );
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&read(&out.join("summary.json"))).expect("summary.json is json")
}

/// A watching run is the same in both modes: the learner and the monitor's shadow of it (whose
/// model error the trace reports) run the same watch, through a habituation, a re-activation
/// (the ball moved at cycle 150), rows given their state back and a re-habituation.
#[test]
fn a_watching_run_is_the_same_in_both_modes() {
    let tmp = TempDir::new("watch");
    let world = moved_world(tmp.path(), 150);
    let (a, b) = (tmp.path().join("inproc"), tmp.path().join("processes"));
    let rb = run_name("watch1");
    let extra = ["--watch", "--threshold", "0.02", "--max-actions", "600"];
    run(&world, "inproc", &a, &run_name("watch0"), &extra);
    run(&world, "processes", &b, &rb, &extra);
    assert_eq!(read(&a.join("trace.csv")), read(&b.join("trace.csv")));
    assert_eq!(read(&a.join("atg.json")), read(&b.join("atg.json")));
    let (sa, sb) = (summary(&a), summary(&b));
    assert_eq!(sa["actions"].as_u64(), Some(600), "{sa}");
    assert!(sa["habituations"].as_u64().unwrap() >= 2, "{sa}");
    assert!(sa["reactivations"].as_u64().unwrap() >= 1, "{sa}");
    for key in ["habituations", "reactivations", "reactivated_at"] {
        assert_eq!(sa[key], sb[key], "{key}");
    }
    assert!(leftover_files(&rb).unwrap().is_empty());
    // The trace's last column records what the watch did: the first habituation here.
    let trace = read(&a.join("trace.csv"));
    assert!(trace.lines().next().unwrap().ends_with(",fault,watch"));
    let marks: Vec<&str> = trace
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap())
        .filter(|m| !m.is_empty())
        .collect();
    assert_eq!(
        marks.iter().filter(|m| m.contains("habituated")).count() as u64,
        sa["habituations"].as_u64().unwrap(),
        "{marks:?}"
    );
    assert_eq!(
        marks.iter().filter(|m| m.contains("reactivated")).count() as u64,
        sa["reactivations"].as_u64().unwrap(),
        "{marks:?}"
    );
    // The row of balls 0 3, which the event made unreachable, is given its state back.
    assert!(marks.iter().any(|m| m.contains("restored")), "{marks:?}");
    // A run without --watch reports none of the watch's keys, and its trace has the columns
    // of the contract only.
    let c = tmp.path().join("plain");
    run(
        &world,
        "inproc",
        &c,
        &run_name("watch2"),
        &["--max-actions", "50"],
    );
    assert!(summary(&c).get("reactivations").is_none());
    let plain = read(&c.join("trace.csv"));
    assert_eq!(
        plain.lines().next().unwrap(),
        "k,action,theta,aspects,m1,m2_min,m2_median,m2_max,tv_mean,tv_max,pose,belief_argmax,belief_max,true_aspect,fault"
    );
}

/// The goal of re-activation (issue 16): on `worlds/room-moved.toml` (ball 4 moved at cycle
/// 2000 so that bin -0.4 shows another aspect, no aspect created), the watching learner
/// re-activates within 2000 actions of the event and re-habituates with a model within 0.05
/// (mean TV) of the new truth (the default `--watch-relearn action`; docs/experiments.md,
/// "Re-activation", has the figures of more seeds and of the `rows` rule, which misses it).
#[test]
fn the_watch_reactivates_after_the_ball_moves_and_relearns_the_new_truth() {
    let tmp = TempDir::new("goal");
    let world = Path::new(env!("CARGO_MANIFEST_DIR")).join("../worlds/room-moved.toml");
    let out = tmp.path().join("out");
    // Seed 0 habituates at cycle 790, before the event (a run still learning at the event has
    // nothing to watch yet).
    run_seed(
        &world,
        "inproc",
        &out,
        &run_name("goal"),
        0,
        &["--watch", "--max-actions", "4500"],
    );
    let s = summary(&out);
    let trace = read(&out.join("trace.csv"));
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let idx = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let rows: Vec<Vec<f64>> = trace
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    let (k, m1, tv) = (idx("k"), idx("m1"), idx("tv_mean"));
    // Habituated before the event.
    assert!(
        rows.iter().any(|r| r[k] < 2000.0 && r[m1] < 0.001),
        "no habituation before the event: {s}"
    );
    let at: Vec<u64> = s["reactivated_at"]
        .as_array()
        .expect("reactivated_at")
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    let first = *at
        .iter()
        .find(|&&c| c >= 2000)
        .expect("a re-activation after the event");
    assert!(
        at.iter().all(|&c| c >= 2000),
        "a false alarm before the event: {at:?}"
    );
    assert!(
        first - 2000 <= 2000,
        "re-activated {} actions after the event",
        first - 2000
    );
    let back = rows
        .iter()
        .find(|r| r[k] > first as f64 && r[m1] < 0.001)
        .unwrap_or_else(|| panic!("never re-habituated after cycle {first}: {s}"));
    // The trace's watch column names the same cycles.
    let mark = |cycle: f64| {
        trace
            .lines()
            .skip(1)
            .find(|l| l.split(',').next() == Some(&cycle.to_string()))
            .and_then(|l| l.rsplit(',').next())
            .unwrap_or_default()
            .to_string()
    };
    assert!(mark(first as f64).contains("reactivated"), "cycle {first}");
    assert!(mark(back[k]).contains("habituated"), "cycle {}", back[k]);
    eprintln!(
        "re-activated at {first} ({} after the event), re-habituated at {} with tv_mean {}",
        first - 2000,
        back[k],
        back[tv]
    );
    assert!(back[tv] <= 0.05, "tv_mean {} at re-habituation", back[tv]);
}
