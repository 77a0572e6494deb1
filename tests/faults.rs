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
    // Without --run, `imsl status` lists every live run, this one too.
    let listed = imsl_ok(&["status"]);
    assert!(listed.contains(&format!("run {name}: ")), "{listed}");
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

/// SIGTERM at the start of a run, before or around the learner's first cycle: the run stops
/// cleanly and writes its outputs (0 actions is an answer), and leaves nothing behind.
#[test]
fn sigterm_at_the_start_writes_the_outputs() {
    let tmp = TempDir::new("earlyterm");
    for (trial, delay_ms) in [0u64, 30, 120].into_iter().enumerate() {
        let name = run_name(&format!("early{trial}"));
        let out = tmp.path().join(format!("t{trial}"));
        let mut child = start_run(&name, &out, 100_000, 0);
        let start = Instant::now();
        while !out.join(".imsl").join("run.json").exists() {
            assert!(start.elapsed() < WATCHDOG, "the run never started");
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(delay_ms));
        signal(child.id(), "TERM");
        let status = wait_with_watchdog(&mut child, WATCHDOG);
        assert!(
            status.success(),
            "trial {trial}: imsl run ended with {status}"
        );
        let summary: serde_json::Value = serde_json::from_str(&read(&out.join("summary.json")))
            .unwrap_or_else(|e| panic!("trial {trial}: summary.json: {e}"));
        let actions = summary["actions"].as_u64().expect("actions");
        let rows = read(&out.join("trace.csv")).lines().count() as u64 - 1;
        assert_eq!(actions, rows, "trial {trial}: {summary}");
        assert_eq!(summary["habituated"], false, "trial {trial}");
        let left = leftover_files(&name).expect("list leftovers");
        assert!(left.is_empty(), "trial {trial}: run {name} left {left:?}");
    }
}

/// Runs `imsl` with `args` to its end and returns its exit code and stderr.
fn imsl_fails(args: &[&str]) -> (Option<i32>, String) {
    let out = run_to_end(imsl().args(args), WATCHDOG);
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// An unreadable replay recording (from the command line or a launch file) and a serial
/// device that does not exist are configuration errors: found before any service starts,
/// one line naming the file, exit status 78; nothing is restarted.
#[test]
fn unreadable_replays_and_missing_devices_end_the_run_at_once() {
    let tmp = TempDir::new("badreplay");
    let rec = tmp.path().join("rec.mcap");
    let (code, err) = imsl_fails(&[
        "run",
        "--quiet",
        "--mode",
        "inproc",
        "--max-actions",
        "3",
        "--record",
        rec.to_str().unwrap(),
        "--out",
        tmp.path().join("rec").to_str().unwrap(),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let bytes = std::fs::read(&rec).expect("the recording");
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x10;
    let cases: [(&str, Option<Vec<u8>>); 5] = [
        ("empty", Some(Vec::new())),
        ("garbage", Some(b"not a recording at all\n".repeat(100))),
        ("truncated", Some(bytes[..bytes.len() / 2].to_vec())),
        ("flipped", Some(flipped)),
        ("missing", None),
    ];
    for (what, content) in cases {
        let file = tmp.path().join(format!("{what}.mcap"));
        if let Some(content) = content {
            std::fs::write(&file, content).expect("write the case");
        }
        let replay = format!("replay:{}", file.display());
        let launch = tmp.path().join(format!("{what}.toml"));
        std::fs::write(
            &launch,
            format!("[run]\nmax_actions = 10\n\n[services.camera]\ndriver = \"{replay}\"\n"),
        )
        .expect("write the launch file");
        let out = tmp.path().join(format!("out-{what}"));
        for args in [
            vec!["run", "--quiet", "--max-actions", "10", "--camera", &replay],
            vec![
                "run",
                "--quiet",
                "--max-actions",
                "10",
                "--actuator",
                &replay,
            ],
            vec!["launch", "--quiet", launch.to_str().unwrap()],
        ] {
            let mut args = args.clone();
            args.extend(["--out", out.to_str().unwrap()]);
            let (code, err) = imsl_fails(&args);
            let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
            assert_eq!(code, Some(78), "{what} {args:?}: {err}");
            assert_eq!(lines.len(), 1, "{what} {args:?}: {err}");
            assert!(
                lines[0].starts_with("imsl: error: ")
                    && lines[0].contains(&file.display().to_string()),
                "{what} {args:?}: {err}"
            );
            // No service was started: the run folder does not exist.
            assert!(!out.join(".imsl").exists(), "{what} {args:?}");
        }
    }
    let (code, err) = imsl_fails(&[
        "run",
        "--quiet",
        "--actuator",
        "ptu:/dev/ttyNOPE0",
        "--out",
        tmp.path().join("ptu").to_str().unwrap(),
    ]);
    assert_eq!(code, Some(78), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("/dev/ttyNOPE0 does not exist"), "{err}");
}

/// `imsl run` says its run name at the start, so a second terminal can follow it.
#[test]
fn imsl_run_says_its_run_name() {
    let tmp = TempDir::new("name");
    let out = run_to_end(
        imsl()
            .args(["run", "--max-actions", "2", "--out"])
            .arg(tmp.path().join("out")),
        WATCHDOG,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("imsl: run "))
        .unwrap_or_else(|| panic!("no run name in: {err}"));
    let name = line["imsl: run ".len()..].split(' ').next().unwrap_or("");
    assert!(
        line.contains(&format!("imsl status --run {name}")) && !name.is_empty(),
        "{line}"
    );
    let summary = read(&tmp.path().join("out").join(".imsl").join("run.json"));
    assert!(summary.contains(&format!("\"{name}\"")), "{summary}");
}

/// A small seeded generator (SplitMix64) for the chaos plan.
struct Chaos(u64);

impl Chaos {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// The cycle the supervisor of the run in `dir` reports (0 before its first status).
fn cycle(dir: &Path) -> u64 {
    imsl_services::run::status::read_status(dir).map_or(0, |s| s.cycle)
}

fn wait_for_cycle(dir: &Path, child: &mut Child, k: u64) -> bool {
    while cycle(dir) < k {
        if child.try_wait().expect("check the run").is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    true
}

fn assert_same_outputs(a: &Path, b: &Path, what: &str) {
    for f in ["trace.csv", "atg.json"] {
        assert_eq!(read(&a.join(f)), read(&b.join(f)), "{what}: {f} differs");
    }
}

/// Chaos: SIGKILL of random services at random cycles (sometimes two at once, sometimes the
/// same one twice), and of the supervisor followed by a rerun; every result is the
/// uninterrupted run's and no run leaves a file. Seeded: the seed is printed, and
/// `IMSL_CHAOS_SEED` replays it; `IMSL_CHAOS_TRIALS` runs more trials (3 by default).
#[test]
fn chaos_kills_change_no_result_and_leave_nothing() {
    let seed = std::env::var("IMSL_CHAOS_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64)
        });
    let trials: u64 = std::env::var("IMSL_CHAOS_TRIALS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    eprintln!("chaos seed {seed} ({trials} trials; IMSL_CHAOS_SEED={seed} replays them)");
    let mut rng = Chaos(seed);
    let tmp = TempDir::new("chaos");
    const ACTIONS: u64 = 300;
    let run_seed = rng.below(4);
    let base = tmp.path().join("base");
    let out = run_to_end(
        imsl()
            .args(["run", "--quiet", "--mode", "inproc", "--max-actions"])
            .arg(ACTIONS.to_string())
            .args(["--seed", &run_seed.to_string(), "--out"])
            .arg(&base),
        WATCHDOG,
    );
    assert!(out.status.success(), "the baseline run failed");
    for trial in 0..trials {
        let what = format!("chaos seed {seed} trial {trial}");
        let name = run_name(&format!("chaos{trial}"));
        let out = tmp.path().join(format!("t{trial}"));
        let dir = out.join(".imsl");
        let mut child = start_run(&name, &out, ACTIONS, run_seed);
        let kill_supervisor = rng.below(4) == 0;
        let mut at = 1 + rng.below(60);
        let mut kills = Vec::new();
        if kill_supervisor {
            if wait_for_cycle(&dir, &mut child, at) {
                signal(child.id(), "KILL");
                kills.push(format!("supervisor at cycle {at}"));
            }
            let _ = child.wait();
            wait_for_services_gone(&dir);
            // The rerun of the same run folder under a new name gives the same result.
            let rerun = run_name(&format!("chaos{trial}re"));
            let mut again = start_run(&rerun, &out, ACTIONS, run_seed);
            let status = wait_with_watchdog(&mut again, WATCHDOG);
            assert!(status.success(), "{what}: the rerun ended with {status}");
            std::thread::sleep(SWEEP_GRACE);
            imsl_ok(&["clean"]);
            for r in [&name, &rerun] {
                let left = leftover_files(r).expect("list leftovers");
                assert!(left.is_empty(), "{what} ({kills:?}): run {r} left {left:?}");
            }
        } else {
            for _ in 0..1 + rng.below(2) {
                let double = rng.below(3) == 0;
                let victims: Vec<&str> = (0..if double { 2 } else { 1 })
                    .map(|_| SERVICES[rng.below(5) as usize])
                    .collect();
                if !wait_for_cycle(&dir, &mut child, at) {
                    break;
                }
                for v in &victims {
                    if let Some(pid) = service_pid(v, &dir) {
                        signal(pid, "KILL");
                        kills.push(format!("{v} at cycle {at}"));
                    }
                }
                at += 1 + rng.below(40);
            }
            let status = wait_with_watchdog(&mut child, WATCHDOG);
            assert!(
                status.success(),
                "{what} ({kills:?}): imsl run ended with {status}"
            );
            let left = leftover_files(&name).expect("list leftovers");
            assert!(
                left.is_empty(),
                "{what} ({kills:?}): run {name} left {left:?}"
            );
        }
        eprintln!("{what}: killed {kills:?}");
        assert_same_outputs(&base, &out, &format!("{what} ({kills:?})"));
    }
}
