//! End-to-end tests of the five-process pipeline: determinism across runs and modes, hot swap
//! of killed services, clean shutdown on SIGTERM, isolation of parallel runs, no leftovers.

mod support;

use imsl_transport::leftover_files;
use std::path::Path;
use std::time::Duration;
use support::*;

/// Far above any expected runtime: only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(900);
const ACTIONS: &str = "80";

fn run(mode: &str, seed: u64, out: &Path, run: &str, extra: &[&str]) -> std::process::Output {
    run_for(ACTIONS, mode, seed, out, run, extra)
}

fn run_for(
    actions: &str,
    mode: &str,
    seed: u64,
    out: &Path,
    run: &str,
    extra: &[&str],
) -> std::process::Output {
    let mut cmd = imsl();
    cmd.args([
        "run",
        "--quiet",
        "--mode",
        mode,
        "--seed",
        &seed.to_string(),
    ])
    .args(["--max-actions", actions, "--run", run, "--out"])
    .arg(out)
    .args(extra);
    let output = run_to_end(&mut cmd, WATCHDOG);
    assert_ok(&output, &format!("imsl run --mode {mode}"));
    output
}

fn assert_same_run(a: &Path, b: &Path) {
    assert_eq!(
        read(&a.join("trace.csv")),
        read(&b.join("trace.csv")),
        "trace.csv differs"
    );
    assert_eq!(
        read(&a.join("atg.json")),
        read(&b.join("atg.json")),
        "atg.json differs"
    );
}

fn assert_no_leftovers(run: &str) {
    let files = leftover_files(run).expect("list leftovers");
    assert!(files.is_empty(), "run {run} left files behind: {files:?}");
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&read(&out.join("summary.json"))).expect("summary.json is json")
}

#[test]
fn processes_match_inproc_bit_for_bit() {
    let tmp = TempDir::new("det");
    let (a, b, c) = (
        tmp.path().join("inproc"),
        tmp.path().join("p1"),
        tmp.path().join("p2"),
    );
    let (rb, rc) = (run_name("det1"), run_name("det2"));
    run("inproc", 5, &a, &run_name("det0"), &[]);
    run("processes", 5, &b, &rb, &[]);
    run("processes", 5, &c, &rc, &[]);
    assert_same_run(&a, &b);
    assert_same_run(&b, &c);
    let s = summary(&b);
    assert_eq!(s["mode"], "processes");
    assert_eq!(s["actions"].as_u64(), Some(ACTIONS.parse().unwrap()));
    assert!(s["aspects"].as_u64().unwrap() >= 2, "{s}");
    for f in [
        "summary.json",
        "trace.csv",
        "atg.json",
        "atg.dot",
        "metrics.png",
    ] {
        assert!(b.join(f).exists(), "{f} missing");
    }
    assert_no_leftovers(&rb);
    assert_no_leftovers(&rc);
}

/// Relative actions (`turntable-relative`): the simulated actuator turns from the pose it
/// reached, in the process set as in one process, so both give the same run; the pose the
/// trace reports moves by the turn taken, and the trace is evaluated against the truth.
#[test]
fn relative_turntable_processes_match_inproc() {
    let tmp = TempDir::new("rel");
    let (a, b) = (tmp.path().join("inproc"), tmp.path().join("p"));
    let world = ["--world", "turntable-relative"];
    run_for("40", "inproc", 3, &a, &run_name("rel0"), &world);
    let rb = run_name("rel1");
    run_for("40", "processes", 3, &b, &rb, &world);
    assert_same_run(&a, &b);
    let trace = read(&a.join("trace.csv"));
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    assert!(header.contains(&"tv_max"), "{header:?}");
    assert_eq!(summary(&a)["world"], "turntable-relative");
    assert_no_leftovers(&rb);
}

/// Kills `service` with SIGKILL once the run is under way and checks the result is unchanged.
///
/// The run is long enough (about 2 s on a fast machine) that the kill, sent as soon as the learner
/// has checkpointed its first cycle and the service's process is seen, lands mid-run.
fn kill_mid_run(service: &str) {
    const KILL_ACTIONS: &str = "300";
    let tmp = TempDir::new(service);
    let base = tmp.path().join("base");
    run_for(KILL_ACTIONS, "inproc", 9, &base, &run_name("base"), &[]);
    let out = tmp.path().join("killed");
    let name = run_name("kill");
    let dir = out.join(".imsl");
    let killer = {
        let dir = dir.clone();
        let service = service.to_string();
        std::thread::spawn(move || {
            // Under way: the learner has checkpointed at least one cycle.
            for _ in 0..60_000 {
                if dir.join("learner.ckpt").exists()
                    && let Some(pid) = service_pid(&service, &dir)
                {
                    signal(pid, "KILL");
                    return true;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            false
        })
    };
    run_for(KILL_ACTIONS, "processes", 9, &out, &name, &[]);
    assert!(
        killer.join().unwrap(),
        "the {service} process was not found to kill"
    );
    let s = summary(&out);
    assert!(
        s["restarts"].as_u64().unwrap() >= 1,
        "no restart recorded: {s}"
    );
    assert_same_run(&base, &out);
    assert_no_leftovers(&name);
}

#[test]
fn killed_camera_is_restarted_with_an_unchanged_result() {
    kill_mid_run("camera");
}

#[test]
fn killed_actuator_is_restarted_with_an_unchanged_result() {
    kill_mid_run("actuator");
}

#[test]
fn killed_learner_resumes_from_its_checkpoint() {
    kill_mid_run("learner");
}

#[test]
fn killed_aspect_inference_resumes_from_its_checkpoint() {
    kill_mid_run("aspect-inference");
}

#[test]
fn killed_feature_extraction_is_restarted_with_an_unchanged_result() {
    kill_mid_run("feature-extraction");
}

#[test]
fn sigterm_stops_every_process_and_writes_the_outputs_so_far() {
    let tmp = TempDir::new("term");
    let out = tmp.path().join("out");
    let name = run_name("term");
    let mut cmd = imsl();
    cmd.args([
        "run",
        "--quiet",
        "--mode",
        "processes",
        "--max-actions",
        "100000",
        "--run",
        &name,
    ])
    .arg("--out")
    .arg(&out);
    let mut child = cmd
        .stdin(std::process::Stdio::null())
        .spawn()
        .expect("start imsl");
    let dir = out.join(".imsl");
    for _ in 0..6000 {
        if dir.join("learner.ckpt").exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(300));
    signal(child.id(), "TERM");
    let status = wait_with_watchdog(&mut child, WATCHDOG);
    assert!(status.success(), "imsl run exited with {status}");
    let s = summary(&out);
    assert!(s["actions"].as_u64().unwrap() > 0, "{s}");
    assert_eq!(s["habituated"], false);
    for service in [
        "camera",
        "feature-extraction",
        "aspect-inference",
        "learner",
        "actuator",
    ] {
        assert_eq!(service_pid(service, &dir), None, "{service} still running");
    }
    assert_no_leftovers(&name);
}

#[test]
fn parallel_runs_are_isolated() {
    let tmp = TempDir::new("par");
    let handles: Vec<_> = [1u64, 2]
        .into_iter()
        .map(|seed| {
            let root = tmp.path().to_path_buf();
            std::thread::spawn(move || {
                let p = root.join(format!("p{seed}"));
                let name = run_name(&format!("par{seed}"));
                run("processes", seed, &p, &name, &[]);
                assert_no_leftovers(&name);
                p
            })
        })
        .collect();
    let outs: Vec<_> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    for (seed, p) in [1u64, 2].into_iter().zip(&outs) {
        let i = tmp.path().join(format!("i{seed}"));
        run("inproc", seed, &i, &run_name("ref"), &[]);
        assert_same_run(&i, p);
    }
    assert_ne!(
        read(&outs[0].join("trace.csv")),
        read(&outs[1].join("trace.csv"))
    );
}
