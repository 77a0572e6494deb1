//! End-to-end tests of recording and replay through the `imsl` binary: a recorded run replayed
//! with the replay camera and actuator reproduces trace.csv and atg.json exactly (in-process and
//! across modes), a learner that asks for other actions gets a divergence error that stops the
//! process set at once (no restarts), and a paced replay camera ends the run at the end of its
//! recording (also when the camera runs free).

mod support;

use imsl_hw::mcap_io::{read_info, topics};
use imsl_transport::leftover_files;
use std::path::Path;
use std::time::{Duration, Instant};
use support::*;

const WATCHDOG: Duration = Duration::from_secs(900);
const ACTIONS: &str = "50";

fn imsl_run(args: &[&str], out: &Path, extra: &[String]) -> std::process::Output {
    let mut cmd = imsl();
    cmd.args(["run", "--quiet"]).args(args);
    if !args.contains(&"--max-actions") {
        cmd.args(["--max-actions", ACTIONS]);
    }
    cmd.arg("--out").arg(out).args(extra);
    run_to_end(&mut cmd, WATCHDOG)
}

fn assert_same_run(a: &Path, b: &Path) {
    for f in ["trace.csv", "atg.json"] {
        assert_eq!(read(&a.join(f)), read(&b.join(f)), "{f} differs");
    }
}

fn replay_args(file: &Path) -> Vec<String> {
    let spec = format!("replay:{}", file.display());
    vec!["--camera".into(), spec.clone(), "--actuator".into(), spec]
}

#[test]
fn inproc_recording_replays_identically_and_divergence_is_reported() {
    let tmp = TempDir::new("replay-inproc");
    let file = tmp.path().join("run.mcap");
    let (rec, rep) = (tmp.path().join("rec"), tmp.path().join("rep"));
    let record = vec!["--record".to_string(), file.display().to_string()];
    assert_ok(
        &imsl_run(&["--mode", "inproc", "--seed", "3"], &rec, &record),
        "recording",
    );
    let info = read_info(&file).expect("the recording has a summary");
    // One trace row per action, plus the final cycle whose command ends the run.
    let cycles = read(&rec.join("trace.csv")).lines().count() as u64;
    assert_eq!(info.count(topics::FRAME), cycles);
    assert_eq!(info.count(topics::COLOR), cycles);
    assert_eq!(info.count(topics::DEPTH), cycles);
    assert_eq!(info.count(topics::CAMERA_INFO), cycles);
    assert_eq!(info.count(topics::FEATURES), cycles);
    assert_eq!(info.count(topics::BELIEF), cycles);
    assert_eq!(info.count(topics::ACTUATOR_STATE), cycles);
    assert_eq!(info.count(topics::COMMAND), cycles);
    assert_eq!(info.metadata["seed"], "3");
    assert_eq!(info.metadata["strategy"], "im");
    assert_eq!(info.metadata["world"], "room");
    assert!(info.metadata["run_spec"].contains("\"world_toml\""));

    assert_ok(
        &imsl_run(
            &["--mode", "inproc", "--seed", "3"],
            &rep,
            &replay_args(&file),
        ),
        "replay",
    );
    assert_same_run(&rec, &rep);

    // Each replay driver alone, with the simulator for the other one, also reproduces the run.
    let cam_only = tmp.path().join("cam");
    let spec = format!("replay:{}", file.display());
    assert_ok(
        &imsl_run(
            &["--mode", "inproc", "--seed", "3", "--camera", &spec],
            &cam_only,
            &[],
        ),
        "camera replay",
    );
    assert_same_run(&rec, &cam_only);

    // Another seed makes the learner choose differently: the actuator replay stops the run.
    let div = imsl_run(
        &["--mode", "inproc", "--seed", "4"],
        &tmp.path().join("div"),
        &replay_args(&file),
    );
    assert!(!div.status.success(), "a diverging replay must fail");
    let err = String::from_utf8_lossy(&div.stderr);
    assert!(
        err.contains("diverged at cycle")
            && err.contains("the learner asked for action")
            && err.contains("the recording has action"),
        "{err}"
    );
    // A longer run than the recording: the replay says where the recording ends.
    let long = imsl_run(
        &["--mode", "inproc", "--seed", "3", "--max-actions", "60"],
        &tmp.path().join("long"),
        &replay_args(&file),
    );
    assert!(!long.status.success(), "a replay past its end must fail");
    let err = String::from_utf8_lossy(&long.stderr);
    assert!(
        err.contains(&format!("no command for cycle {}", cycles - 1)),
        "{err}"
    );
    assert_finished_cycles_kept(&rec, &tmp.path().join("long"));

    // One bit flipped in the middle of the recording (inside a chunk of frames): the replay
    // refuses it at once with one line naming the file and the chunk, as the official readers
    // do, instead of feeding a different frame.
    let mut bytes = std::fs::read(&file).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x10;
    let bad = tmp.path().join("flipped.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let out = imsl_run(
        &["--mode", "inproc", "--seed", "3"],
        &tmp.path().join("flipped"),
        &replay_args(&bad),
    );
    assert!(
        !out.status.success(),
        "a corrupted recording must not replay"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].starts_with("imsl: error: ")
            && lines[0].contains(&format!("{}: chunk record at byte ", bad.display())),
        "{err}"
    );
    // An empty file, a directory and a missing file: one line each, the cause said once.
    let empty = tmp.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let dir = tmp.path().join("dir.mcap");
    std::fs::create_dir_all(&dir).unwrap();
    let missing = tmp.path().join("missing.mcap");
    for (path, cause) in [
        (&empty, "the file is empty (0 bytes), not an MCAP recording"),
        (&dir, "is a directory, not an MCAP recording"),
        (&missing, "No such file or directory (os error 2)"),
    ] {
        let out = imsl_run(
            &[
                "--mode",
                "inproc",
                "--camera",
                &format!("replay:{}", path.display()),
            ],
            &tmp.path().join("bad"),
            &[],
        );
        assert!(!out.status.success());
        let p = path.display();
        assert_eq!(
            String::from_utf8_lossy(&out.stderr),
            format!("imsl: error: --camera replay:{p}: {p}: {cause}\n")
        );
    }
}

/// A replay of recording run `rec` asked for more actions than recorded, ended by the end of
/// the recording in `long`: its outputs hold every finished cycle, the recorded ones and the
/// last one, whose command the recording lacked.
fn assert_finished_cycles_kept(rec: &Path, long: &Path) {
    let recorded = read(&rec.join("trace.csv"));
    let kept = read(&long.join("trace.csv"));
    assert!(kept.starts_with(&recorded), "{kept}");
    assert_eq!(kept.lines().count(), recorded.lines().count() + 1, "{kept}");
    let summary: serde_json::Value =
        serde_json::from_str(&read(&long.join("summary.json"))).expect("summary.json");
    assert_eq!(
        summary["actions"].as_u64(),
        Some(recorded.lines().count() as u64),
        "{summary}"
    );
    for f in ["atg.json", "atg.dot", "metrics.png"] {
        assert!(long.join(f).exists(), "{f} missing");
    }
}

#[test]
fn processes_recording_replays_identically_in_both_modes() {
    let tmp = TempDir::new("replay-proc");
    let file = tmp.path().join("run.mcap");
    let (rec, rep_in, rep_proc) = (
        tmp.path().join("rec"),
        tmp.path().join("rep-in"),
        tmp.path().join("rep-proc"),
    );
    let (r1, r2) = (run_name("rec1"), run_name("rec2"));
    let record = vec!["--record".to_string(), file.display().to_string()];
    assert_ok(
        &imsl_run(
            &["--mode", "processes", "--seed", "2", "--run", &r1],
            &rec,
            &record,
        ),
        "processes recording",
    );
    let info = read_info(&file).expect("the recording has a summary");
    let cycles = read(&rec.join("trace.csv")).lines().count() as u64;
    for topic in [
        topics::FRAME,
        topics::FEATURES,
        topics::BELIEF,
        topics::COMMAND,
    ] {
        assert_eq!(info.count(topic), cycles, "{topic}");
    }
    assert_ok(
        &imsl_run(
            &["--mode", "inproc", "--seed", "2"],
            &rep_in,
            &replay_args(&file),
        ),
        "inproc replay of a processes recording",
    );
    assert_same_run(&rec, &rep_in);
    assert_ok(
        &imsl_run(
            &["--mode", "processes", "--seed", "2", "--run", &r2],
            &rep_proc,
            &replay_args(&file),
        ),
        "processes replay",
    );
    assert_same_run(&rec, &rep_proc);
    for r in [&r1, &r2] {
        let files = leftover_files(r).expect("list leftovers");
        assert!(files.is_empty(), "run {r} left files behind: {files:?}");
    }
}

/// Asserts that a run failed with one error line naming the divergence (cycle, both actions)
/// and that no service was restarted.
fn assert_diverged(output: &std::process::Output) {
    assert!(!output.status.success(), "a diverging replay must fail");
    let err = String::from_utf8_lossy(&output.stderr);
    let line = err
        .lines()
        .find(|l| l.starts_with("imsl: error:"))
        .unwrap_or_else(|| panic!("no run error in: {err}"));
    assert!(
        line.contains("the actuator service stopped the run: replay of")
            && line.contains("diverged at cycle 1:")
            && line.contains("the learner asked for action")
            && line.contains("the recording has action"),
        "{err}"
    );
    assert!(
        !err.contains("restarting it"),
        "a divergence was restarted: {err}"
    );
}

#[test]
fn processes_divergence_and_paced_end_stop_the_run_at_once() {
    let tmp = TempDir::new("replay-stop");
    let file = tmp.path().join("run.mcap");
    let record = vec!["--record".to_string(), file.display().to_string()];
    assert_ok(
        &imsl_run(
            &["--mode", "inproc", "--seed", "3", "--max-actions", "20"],
            &tmp.path().join("rec"),
            &record,
        ),
        "recording",
    );
    let cycles = read(&tmp.path().join("rec").join("trace.csv"))
        .lines()
        .count();

    // Another seed: the learner asks for another action at cycle 1.
    let run = run_name("div");
    let started = Instant::now();
    let div = imsl_run(
        &["--mode", "processes", "--seed", "4", "--run", &run],
        &tmp.path().join("div"),
        &replay_args(&file),
    );
    assert_diverged(&div);
    // The restart path took 80 s (20 restarts with backoff); stopping at once takes a few.
    assert!(
        started.elapsed() < Duration::from_secs(60),
        "{:?}",
        started.elapsed()
    );
    // The same run asked for more actions than recorded: the end of the recording also
    // stops it at once.
    let run2 = run_name("long");
    let long = imsl_run(
        &[
            "--mode",
            "processes",
            "--seed",
            "3",
            "--max-actions",
            "30",
            "--run",
            &run2,
        ],
        &tmp.path().join("long"),
        &replay_args(&file),
    );
    assert!(!long.status.success(), "a replay past its end must fail");
    let err = String::from_utf8_lossy(&long.stderr);
    assert!(
        err.contains(&format!(
            "imsl: error: the actuator service stopped the run: {}: the recording has no \
             command for cycle {}: its run ended at cycle {} after {} actions (replay it with \
             --max-actions {} or fewer)\n",
            file.display(),
            cycles - 1,
            cycles - 1,
            cycles - 1,
            cycles - 1
        )),
        "{err}"
    );
    assert!(!err.contains("restarting it"), "{err}");
    assert_finished_cycles_kept(&tmp.path().join("rec"), &tmp.path().join("long"));
    // The status file says which service stopped the run, and why.
    let status = imsl_services::run::status::read_status(&tmp.path().join("long").join(".imsl"))
        .expect("the status of the stopped run");
    assert_eq!(status.state, "failed");
    let fatal = status
        .fatal
        .expect("the status names the service that stopped the run");
    assert_eq!(fatal.service, "actuator");
    assert!(
        fatal
            .message
            .contains("the recording has no command for cycle"),
        "{}",
        fatal.message
    );

    // A paced camera replay runs out of frames long before 1000 actions: in both modes, and
    // with the camera forced to run free (`--clock free`), the run ends there with the
    // recording's end as its error, instead of retrying forever.
    let paced = format!("replay:{}?pace=recorded", file.display());
    let (run3, run4) = (run_name("paced"), run_name("paced-free"));
    for (mode, extra) in [
        ("inproc", vec![]),
        ("processes", vec!["--run", &run3]),
        ("processes", vec!["--run", &run4, "--clock", "free"]),
    ] {
        let what = format!("{mode} {extra:?}");
        let mut args = vec!["--mode", mode, "--max-actions", "1000", "--camera", &paced];
        args.extend(extra.iter().copied());
        let out_dir = tmp.path().join(format!("paced-{mode}-{}", args.len()));
        let out = imsl_run(&args, &out_dir, &[]);
        assert!(
            !out.status.success(),
            "{what}: a paced replay past its end must fail"
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("the recording has no frame for cycle")
                && err.contains(&format!("(its last frame is of cycle {})", cycles - 1)),
            "{what}: {err}"
        );
        assert!(!err.contains("restarting it"), "{what}: {err}");
        // The run ended by an error, yet every cycle it finished is in its outputs (a paced
        // camera serves frames by their recorded times, so how many cycles finish varies).
        let summary: serde_json::Value = serde_json::from_str(&read(&out_dir.join("summary.json")))
            .unwrap_or_else(|e| panic!("{what}: summary.json: {e}"));
        let actions = summary["actions"].as_u64().unwrap_or(0) as usize;
        assert!(actions > 0 && actions <= cycles, "{what}: {summary}");
        let trace = read(&out_dir.join("trace.csv"));
        assert_eq!(trace.lines().count(), actions + 1, "{what}");
        for f in ["atg.json", "atg.dot", "metrics.png"] {
            assert!(out_dir.join(f).exists(), "{what}: {f} missing");
        }
        if mode == "processes" {
            let status = imsl_services::run::status::read_status(&out_dir.join(".imsl"))
                .expect("the status of the stopped run");
            let fatal = status.fatal.expect("the camera stopped the run");
            assert_eq!(fatal.service, "camera", "{what}");
        }
    }
    for r in [&run, &run2, &run3, &run4] {
        let files = leftover_files(r).expect("list leftovers");
        assert!(files.is_empty(), "run {r} left files behind: {files:?}");
    }
}
