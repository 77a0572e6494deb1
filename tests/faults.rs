//! End-to-end tests of how runs end under faults: a killed supervisor leaves nothing behind
//! once the next `imsl` command (or `imsl clean`) runs, and a seeded chaos test of SIGKILLs.

mod support;

use imsl_transport::{SWEEP_GRACE, leftover_files};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};
use support::*;

/// Far above any expected runtime: only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(600);
const SERVICES: [&str; 5] = [
    "camera",
    "feature-extraction",
    "aspect-inference",
    "learner",
    "actuator",
];

/// Starts `imsl run --mode processes` as run `name` with outputs in `out`.
fn start_run(name: &str, out: &Path, actions: u64, seed: u64) -> Child {
    imsl()
        .args(["run", "--quiet", "--mode", "processes", "--run", name])
        .args(["--max-actions", &actions.to_string()])
        .args(["--seed", &seed.to_string(), "--out"])
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start imsl run")
}

/// Waits until the learner of the run in `dir` has checkpointed a cycle.
fn wait_for_checkpoint(dir: &Path) {
    let start = Instant::now();
    while !dir.join("learner.ckpt").exists() {
        assert!(start.elapsed() < WATCHDOG, "the learner never checkpointed");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Waits until no service process of the run in `dir` is left.
fn wait_for_services_gone(dir: &Path) {
    let start = Instant::now();
    while SERVICES.iter().any(|s| service_pid(s, dir).is_some()) {
        assert!(
            start.elapsed() < WATCHDOG,
            "services outlived their supervisor"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn imsl_ok(args: &[&str]) -> String {
    let out = run_to_end(imsl().args(args), WATCHDOG);
    assert!(
        out.status.success(),
        "imsl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Kills the supervisor of a running run with SIGKILL and waits until its services are gone.
fn kill_supervisor(name: &str, out: &Path) {
    let dir = out.join(".imsl");
    let mut child = start_run(name, out, 100_000, 0);
    wait_for_checkpoint(&dir);
    signal(child.id(), "KILL");
    let _ = child.wait();
    wait_for_services_gone(&dir);
    // The sweep leaves runs alone whose files are younger than its grace.
    std::thread::sleep(SWEEP_GRACE + Duration::from_millis(200));
}

#[test]
fn a_killed_supervisors_run_is_removed_by_the_next_command_and_by_clean() {
    let tmp = TempDir::new("killsup");
    let registry = imsl_services::run::status::registry_dir();

    // The next imsl command (here `imsl status`) sweeps the dead run.
    let name = run_name("killsup");
    kill_supervisor(&name, &tmp.path().join("a"));
    let listed = imsl_ok(&["status"]);
    assert!(!listed.contains(&name), "a dead run is listed: {listed}");
    let left = leftover_files(&name).expect("list leftovers");
    assert!(left.is_empty(), "run {name} left {left:?}");
    assert!(!registry.join(&name).exists(), "registry entry of {name}");

    // `imsl clean` does it on demand (unless another command on the machine swept it first).
    let name = run_name("clean");
    kill_supervisor(&name, &tmp.path().join("b"));
    let had = !leftover_files(&name).expect("list leftovers").is_empty();
    let said = imsl_ok(&["clean"]);
    let left = leftover_files(&name).expect("list leftovers");
    assert!(left.is_empty(), "run {name} left {left:?} after imsl clean");
    assert!(!registry.join(&name).exists(), "registry entry of {name}");
    if had {
        assert!(said.contains(&format!("run {name}: removed")), "{said}");
    }
    let again = imsl_ok(&["clean"]);
    assert!(!again.contains(&name), "{again}");
}
