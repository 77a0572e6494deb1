//! End-to-end tests of `imsl latency`: it observes a live process set read-only, reports every
//! hop and the whole cycle from the message timestamps, ends with the run, and leaves the run's
//! result unchanged (lockstep is not disturbed).

mod support;

use imsl_transport::leftover_files;
use std::io::{BufRead, BufReader, Read};
use std::process::Stdio;
use std::time::Duration;
use support::*;

/// Far above any expected runtime: only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(900);
const ACTIONS: &str = "400";

/// The `n` and median columns of the row of `table` labelled `name`.
fn row(table: &str, name: &str) -> (u64, f64) {
    let line = table
        .lines()
        .find(|l| l.starts_with(name) && l[name.len()..].starts_with("  "))
        .unwrap_or_else(|| panic!("no row {name:?} in\n{table}"));
    let fields: Vec<&str> = line[name.len()..].split_whitespace().collect();
    let n = fields[0]
        .parse()
        .unwrap_or_else(|_| panic!("bad n in {line:?}"));
    let median = fields[1]
        .parse()
        .unwrap_or_else(|_| panic!("bad median in {line:?}"));
    (n, median)
}

#[test]
fn latency_observes_a_live_run_without_changing_it() {
    let tmp = TempDir::new("lat");
    let out = tmp.path().join("p");
    let name = run_name("lat");
    let mut run = imsl()
        .args(["run", "--quiet", "--seed", "3", "--max-actions", ACTIONS])
        .args(["--run", &name, "--out"])
        .arg(&out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .expect("start imsl run");
    let dir = out.join(".imsl");
    for _ in 0..12000 {
        if dir.join("learner.ckpt").exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Until the end of the run: the command must notice the final command and return.
    let latency = run_to_end(
        imsl().args(["latency", "--run", &name, "--seconds", "0"]),
        WATCHDOG,
    );
    let status = wait_with_watchdog(&mut run, WATCHDOG);
    assert!(status.success(), "imsl run exited with {status}");
    let table = String::from_utf8_lossy(&latency.stdout).to_string();
    assert!(
        latency.status.success(),
        "imsl latency failed: {}",
        String::from_utf8_lossy(&latency.stderr)
    );
    assert!(table.contains("run finished"), "{table}");
    for name in [
        "actuator_state -> frame (camera)",
        "frame -> features (feature-extraction)",
        "features -> belief (aspect-inference)",
        "belief -> command (learner)",
        "command -> actuator_state (actuator)",
        "end to end: frame -> command",
        "whole cycle: actuator_state k -> k+1",
        "actuator_state",
        "frame",
        "features",
        "belief",
        "command",
    ] {
        let (n, median) = row(&table, name);
        assert!(
            n > 0 && median > 0.0,
            "{name}: n {n}, median {median}\n{table}"
        );
    }
    // The whole cycle holds every stage: it is longer than any one of them.
    let (_, cycle) = row(&table, "whole cycle: actuator_state k -> k+1");
    let (_, camera) = row(&table, "actuator_state -> frame (camera)");
    assert!(cycle > camera, "{table}");

    let reference = tmp.path().join("i");
    let inproc = run_to_end(
        imsl()
            .args(["run", "--quiet", "--mode", "inproc", "--seed", "3"])
            .args(["--max-actions", ACTIONS, "--run", &run_name("ref"), "--out"])
            .arg(&reference),
        WATCHDOG,
    );
    assert!(inproc.status.success());
    assert_eq!(
        read(&out.join("trace.csv")),
        read(&reference.join("trace.csv")),
        "observing the run changed it"
    );
    let files = leftover_files(&name).expect("list leftovers");
    assert!(files.is_empty(), "run {name} left files behind: {files:?}");
}

#[test]
fn latency_of_a_run_that_is_not_running_is_a_clear_error() {
    let name = run_name("absent");
    let output = run_to_end(
        imsl().args(["latency", "--run", &name, "--seconds", "1"]),
        WATCHDOG,
    );
    assert!(!output.status.success());
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(err.contains(&format!("run {name} is not running")), "{err}");
    let files = leftover_files(&name).expect("list leftovers");
    assert!(files.is_empty(), "{files:?}");
    let bad = run_to_end(
        imsl().args(["latency", "--run", "x", "--seconds=-1"]),
        WATCHDOG,
    );
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--seconds -1"));
}

#[test]
fn latency_ends_when_the_observed_run_is_stopped_and_leaves_nothing_behind() {
    let tmp = TempDir::new("latstop");
    let out = tmp.path().join("p");
    let name = run_name("latstop");
    // A run that cannot end on its own within the test: the room habituates after about 800
    // actions, half a second on a quiet machine; the noisy room needs thousands even at 0.001.
    let mut run = imsl()
        .args([
            "run",
            "--quiet",
            "--world",
            "room-noisy",
            "--threshold",
            "1e-9",
            "--max-actions",
            "100000",
            "--run",
            &name,
            "--out",
        ])
        .arg(&out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .expect("start imsl run");
    let dir = out.join(".imsl");
    for _ in 0..12000 {
        if dir.join("learner.ckpt").exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut observer = imsl()
        .args(["latency", "--run", &name, "--seconds", "0"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start imsl latency");
    // The first line comes once the observer has subscribed; then stop the run under it.
    let mut stderr = BufReader::new(observer.stderr.take().expect("stderr"));
    let mut first = String::new();
    stderr.read_line(&mut first).expect("read stderr");
    assert!(first.contains("observing run"), "{first}");
    std::thread::sleep(Duration::from_millis(500));
    signal(run.id(), "TERM");
    let status = wait_with_watchdog(&mut run, WATCHDOG);
    assert!(status.success(), "imsl run exited with {status}");
    let status = wait_with_watchdog(&mut observer, WATCHDOG);
    let mut table = String::new();
    observer
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut table)
        .expect("read stdout");
    let latency_ok = status.success();
    assert!(latency_ok, "{table}");
    assert!(table.contains("run stopped"), "{table}");
    let files = leftover_files(&name).expect("list leftovers");
    assert!(files.is_empty(), "run {name} left files behind: {files:?}");
}
