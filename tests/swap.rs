//! End-to-end tests of `imsl swap`: a live run's simulated camera swapped mid-run for a replay
//! of a recording of the same run, and its actuator for a new simulated one, gives the
//! uninterrupted run's trace.csv and atg.json (a replay of another run changes every cycle
//! from the swap on and none before), and so does an actuator swapped for a new simulated one
//! and then for a replay; `imsl status` and summary.json show the swap; a bad
//! driver is refused with one line and the run finishes as if nothing was asked; a PTU (its
//! device simulator) swapped in for the simulated actuator drives the rest of the run.
//!
//! To swap at a known point of a run that would otherwise finish in a second, the test stops
//! the learner (SIGSTOP) at a cycle: the ring comes to rest with the drivers waiting for their
//! input, the swap is made, and the learner continues (SIGCONT).

mod support;

use imsl_transport::leftover_files;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};
use support::*;

/// Far above any expected runtime: only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(600);
const ACTIONS: &str = "200";
/// The cycle from which the learner is stopped for the swap.
const SWAP_AT: u64 = 20;

/// `imsl run --mode inproc` of the room with `seed`, recording every topic to `record` if
/// given: the uninterrupted run.
fn baseline(out: &Path, seed: u64, record: Option<&Path>) {
    let mut cmd = imsl();
    cmd.args([
        "run",
        "--quiet",
        "--mode",
        "inproc",
        "--max-actions",
        ACTIONS,
    ])
    .args(["--seed", &seed.to_string(), "--out"])
    .arg(out);
    if let Some(file) = record {
        cmd.arg("--record").arg(file);
    }
    assert_ok(&run_to_end(&mut cmd, WATCHDOG), "the baseline run");
}

/// A supervised run of the room with seed 2, stopped for swaps at [`SWAP_AT`]; when dropped
/// (a failed assertion included) it lets the learner go and stops the run.
struct Live {
    name: String,
    out: PathBuf,
    dir: PathBuf,
    child: Child,
    learner: Option<u32>,
    /// `imsl echo command` of the run, started before it, and its lines.
    echo: Option<(Reaped, std::sync::mpsc::Receiver<String>)>,
}

impl Live {
    fn start(tag: &str, out: &Path) -> Live {
        Live::start_with(tag, out, ACTIONS)
    }

    fn start_with(tag: &str, out: &Path, actions: &str) -> Live {
        let name = run_name(tag);
        std::fs::create_dir_all(out).expect("create the output folder");
        let log = std::fs::File::create(out.with_extension("log")).expect("the run's log");
        // The observer waits for the run's topics, so it sees the commands from the first on.
        let mut echo = Reaped(
            imsl()
                .args(["echo", "command", "--run", &name])
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .expect("start imsl echo"),
        );
        let (tx, lines) = std::sync::mpsc::channel();
        let stdout = echo.0.stdout.take().expect("echo's stdout");
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let child = imsl()
            .args(["run", "--quiet", "--mode", "processes", "--run", &name])
            .args(["--max-actions", actions, "--seed", "2", "--out"])
            .arg(out)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start imsl run");
        Live {
            name,
            out: out.to_path_buf(),
            dir: out.join(".imsl"),
            child,
            learner: None,
            echo: Some((echo, lines)),
        }
    }

    /// Stops the learner (SIGSTOP) once it has published a command of cycle [`SWAP_AT`] or
    /// later (seen by the run's `imsl echo command`, since the run's status is rewritten only
    /// every 250 ms), and lets the ring come to rest.
    fn pause(&mut self) {
        let start = Instant::now();
        let pid = loop {
            if let Some(pid) = service_pid("learner", &self.dir) {
                break pid;
            }
            assert!(
                self.child.try_wait().expect("check the run").is_none(),
                "the run ended before its learner started"
            );
            assert!(start.elapsed() < WATCHDOG, "the learner never started");
            std::thread::sleep(Duration::from_millis(1));
        };
        let (echo, rx) = self.echo.take().expect("one pause per run");
        loop {
            match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(line) => {
                    let k: Option<u64> = line
                        .strip_prefix("k=")
                        .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
                        .and_then(|k| k.parse().ok());
                    if k.is_some_and(|k| k >= SWAP_AT) {
                        break;
                    }
                }
                Err(_) => {
                    assert!(
                        self.child.try_wait().expect("check the run").is_none(),
                        "the run ended before cycle {SWAP_AT}"
                    );
                    assert!(start.elapsed() < WATCHDOG, "no command of cycle {SWAP_AT}");
                }
            }
        }
        // SAFETY: stops a process of the run this test started.
        unsafe {
            libc::kill(pid as libc::pid_t, libc::SIGSTOP);
        }
        self.learner = Some(pid);
        drop((echo, rx));
        // What was under way reaches the learner's queue.
        std::thread::sleep(Duration::from_millis(300));
    }

    fn resume(&mut self) {
        if let Some(pid) = self.learner.take() {
            signal(pid, "CONT");
        }
    }

    /// Lets the run finish; its log.
    fn finish(mut self) -> String {
        self.resume();
        let status = wait_with_watchdog(&mut self.child, WATCHDOG);
        let log = read(&self.out.with_extension("log"));
        assert!(status.success(), "imsl run ended with {status}: {log}");
        let left = leftover_files(&self.name).expect("list leftovers");
        assert!(left.is_empty(), "run {} left {left:?}", self.name);
        log
    }

    fn swap(&self, service: &str, driver: &str) -> Output {
        let start = Instant::now();
        let out = run_to_end(
            imsl().args(["swap", "--run", &self.name, service, driver]),
            WATCHDOG,
        );
        eprintln!("imsl swap {service} {driver}: {:?}", start.elapsed());
        out
    }

    fn status(&self, json: bool) -> String {
        let mut cmd = imsl();
        cmd.args(["status", "--run", &self.name]);
        if json {
            cmd.arg("--json");
        }
        let out = run_to_end(&mut cmd, WATCHDOG);
        assert_ok(&out, "imsl status");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// The command line of the running process of `service`.
    fn cmdline(&self, service: &str) -> (u32, String) {
        let pid = service_pid(service, &self.dir).unwrap_or_else(|| panic!("no {service}"));
        let line = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        (pid, String::from_utf8_lossy(&line).replace('\0', " "))
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.resume();
        if self.child.try_wait().ok().flatten().is_none() {
            signal(self.child.id(), "TERM");
            let _ = wait_with_watchdog(&mut self.child, WATCHDOG);
        }
    }
}

fn assert_same_run(a: &Path, b: &Path, what: &str) {
    for f in ["trace.csv", "atg.json"] {
        assert_eq!(read(&a.join(f)), read(&b.join(f)), "{what}: {f} differs");
    }
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&read(&out.join("summary.json"))).expect("summary.json")
}

/// The swap `imsl swap` reported: its stdout is `run NAME: SERVICE: FROM -> TO at cycle K`.
fn swapped(out: &Output, name: &str, expected: &str) -> u64 {
    assert_ok(out, "imsl swap");
    let said = String::from_utf8_lossy(&out.stdout);
    let line = said.trim();
    let prefix = format!("run {name}: {expected} at cycle ");
    assert!(line.starts_with(&prefix), "{said} (expected {prefix})");
    let k: u64 = line[prefix.len()..].parse().expect("the cycle");
    eprintln!("{line}");
    assert!(
        k > SWAP_AT,
        "swapped at cycle {k}, after cycle {SWAP_AT} was seen"
    );
    k
}

#[test]
fn a_camera_swapped_for_a_replay_mid_run_changes_nothing_and_status_shows_it() {
    let tmp = TempDir::new("swapcam");
    let rec = tmp.path().join("rec");
    let file = tmp.path().join("rec.mcap");
    baseline(&rec, 2, Some(&file));
    let replay = format!("replay:{}", file.display());

    let mut live = Live::start("swapcam", &tmp.path().join("live"));
    live.pause();
    let (before, _) = live.cmdline("camera");
    let others = [
        "feature-extraction",
        "aspect-inference",
        "learner",
        "actuator",
    ];
    let pids = |live: &Live| others.map(|s| live.cmdline(s).0);
    let others_before = pids(&live);
    let k = swapped(
        &live.swap("camera", &replay),
        &live.name,
        &format!("camera: sim -> {replay}"),
    );
    // The camera is a new process running the replay; the other four are the same.
    let (after, cmdline) = live.cmdline("camera");
    assert_ne!(before, after);
    assert!(cmdline.contains(&format!("--driver {replay}")), "{cmdline}");
    assert_eq!(
        pids(&live),
        others_before,
        "the other four processes ran on"
    );
    let text = live.status(false);
    assert!(
        text.contains(&format!("swapped camera: sim -> {replay} at cycle {k}"))
            && text.contains(&format!("camera driver: {replay}"))
            && text.contains("actuator driver: sim"),
        "{text}"
    );
    let json: serde_json::Value = serde_json::from_str(&live.status(true)).expect("json");
    assert_eq!(json["swaps"][0]["cycle"], k, "{json}");
    let camera = json["services"]
        .as_array()
        .and_then(|s| s.iter().find(|s| s["service"] == "camera"))
        .expect("the camera's status");
    assert_eq!(camera["driver"], replay.as_str(), "{json}");
    assert_eq!(camera["restarts"], 0, "{json}");
    let name = live.name.clone();
    let out = live.out.clone();
    let log = live.finish();
    assert!(
        log.contains(&format!("imsl: camera: sim -> {replay} at cycle {k}")),
        "{log}"
    );
    assert_same_run(&rec, &out, "camera swapped for a replay of the run");
    let s = summary(&out);
    assert_eq!(s["swaps"].as_array().map(Vec::len), Some(1), "{s}");
    assert_eq!(s["swaps"][0]["service"], "camera", "{s}");
    assert_eq!(s["swaps"][0]["from"], "sim", "{s}");
    assert_eq!(s["swaps"][0]["to"], replay.as_str(), "{s}");
    assert_eq!(s["swaps"][0]["cycle"], k, "{s}");
    assert_eq!(s["restarts"], 0, "{s}");
    assert!(imsl_services::run::status::registered(&name).is_none());

    // A replay of another run (seed 3) is what the learner sees from cycle k on: the trace is
    // the same up to k and differs after, so the swap really took effect at k.
    let other = tmp.path().join("other.mcap");
    baseline(&tmp.path().join("seed3"), 3, Some(&other));
    let replay = format!("replay:{}", other.display());
    let mut live = Live::start("swapother", &tmp.path().join("other"));
    live.pause();
    let k = swapped(
        &live.swap("camera", &replay),
        &live.name,
        &format!("camera: sim -> {replay}"),
    );
    let out = live.out.clone();
    live.finish();
    let (a, b) = (read(&rec.join("trace.csv")), read(&out.join("trace.csv")));
    let rows = |t: &str| t.lines().skip(1).map(str::to_string).collect::<Vec<_>>();
    let (a, b) = (rows(&a), rows(&b));
    let k = k as usize;
    assert_eq!(a[..k], b[..k], "the rows before the swap at cycle {k}");
    assert_ne!(a[k..], b[k..], "the rows from the swap at cycle {k} on");
}

#[test]
fn an_actuator_swapped_mid_run_for_a_new_simulated_one_then_a_replay_changes_nothing() {
    let tmp = TempDir::new("swapact");
    let base = tmp.path().join("base");
    let file = tmp.path().join("rec.mcap");
    baseline(&base, 2, Some(&file));
    let replay = format!("replay:{}", file.display());
    let mut live = Live::start("swapact", &tmp.path().join("live"));
    live.pause();
    let (before, _) = live.cmdline("actuator");
    let (camera, _) = live.cmdline("camera");
    let k = swapped(
        &live.swap("actuator", "sim"),
        &live.name,
        "actuator: sim -> sim",
    );
    let (after, cmdline) = live.cmdline("actuator");
    assert_ne!(before, after);
    assert!(cmdline.contains("--driver sim"), "{cmdline}");
    // A second swap at the same point: the replay answers from the recorded poses and checks
    // every command against the recorded one (a divergence would stop the run).
    let again = swapped(
        &live.swap("actuator", &replay),
        &live.name,
        &format!("actuator: sim -> {replay}"),
    );
    assert_eq!(again, k, "nothing moved between the two swaps");
    assert!(live.cmdline("actuator").1.contains(&replay));
    assert_eq!(
        live.cmdline("camera").0,
        camera,
        "the camera was not touched"
    );
    let out = live.out.clone();
    live.finish();
    assert_same_run(&base, &out, "actuator swapped sim -> sim -> replay");
    let s = summary(&out);
    assert_eq!(s["swaps"].as_array().map(Vec::len), Some(2), "{s}");
    assert_eq!(s["swaps"][1]["from"], "sim", "{s}");
    assert_eq!(s["swaps"][1]["to"], replay.as_str(), "{s}");
}

#[test]
fn bad_drivers_are_refused_with_one_line_and_the_run_finishes_unchanged() {
    let tmp = TempDir::new("swapbad");
    let base = tmp.path().join("base");
    baseline(&base, 2, None);
    let garbage = tmp.path().join("garbage.mcap");
    std::fs::write(&garbage, b"not a recording\n".repeat(64)).unwrap();
    let missing = tmp.path().join("missing.mcap");
    let mut live = Live::start("swapbad", &tmp.path().join("live"));
    live.pause();
    let (camera, _) = live.cmdline("camera");
    let (actuator, _) = live.cmdline("actuator");
    let garbage = format!("replay:{}", garbage.display());
    let missing = format!("replay:{}", missing.display());
    for (service, driver, says) in [
        ("camera", "warp:9", "warp:9"),
        ("camera", "ptu:/dev/ttyUSB0", "is not a camera driver"),
        ("actuator", "freenect", "is not an actuator driver"),
        (
            "actuator",
            "ptu:/dev/ttyNOPE0",
            "/dev/ttyNOPE0 does not exist",
        ),
        ("camera", missing.as_str(), missing.as_str()),
        ("actuator", missing.as_str(), missing.as_str()),
        ("camera", garbage.as_str(), garbage.as_str()),
        ("learner", "sim", "expected camera or actuator"),
    ] {
        let out = live.swap(service, driver);
        let err = String::from_utf8_lossy(&out.stderr);
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        assert!(!out.status.success(), "{service} {driver}: accepted");
        assert_eq!(lines.len(), 1, "{service} {driver}: {err}");
        assert!(
            lines[0].starts_with("imsl: error: ") && lines[0].contains(says),
            "{service} {driver}: {err}"
        );
    }
    // Another user may not swap the run's drivers (the socket's peer credentials); as root
    // the test asks as `nobody`.
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        use std::os::unix::fs::PermissionsExt as _;
        use std::os::unix::process::CommandExt as _;
        // `nobody` may not enter the checkout (a clone in a private folder): it runs a copy of
        // the binary from a folder anyone can read.
        let public = TempDir::new("swapnobody");
        let exe = public.path().join("imsl");
        std::fs::copy(env!("CARGO_BIN_EXE_imsl"), &exe).expect("copy the imsl binary");
        for path in [public.path(), exe.as_path()] {
            std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755))
                .expect("make it readable");
        }
        let out = run_to_end(
            std::process::Command::new(&exe)
                .args(["swap", "--run", &live.name, "camera", "sim"])
                .uid(65534)
                .gid(65534),
            WATCHDOG,
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.trim().lines().count() == 1,
            "{err}"
        );
        assert!(err.contains("user 65534 may not control this run"), "{err}");
    } else {
        eprintln!("not root: the refusal of another user is not tried");
    }
    // No run of that name: one line too.
    let out = run_to_end(
        imsl().args(["swap", "--run", "no-such-run", "camera", "sim"]),
        WATCHDOG,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.trim().lines().count() == 1,
        "{err}"
    );
    assert!(err.contains("no-such-run"), "{err}");
    // The run is untouched: the same processes, no swap in its status.
    assert_eq!(live.cmdline("camera").0, camera);
    assert_eq!(live.cmdline("actuator").0, actuator);
    let text = live.status(false);
    assert!(
        !text.contains("swapped") && text.contains("camera driver: sim"),
        "{text}"
    );
    let out = live.out.clone();
    live.finish();
    assert_same_run(&base, &out, "after refused swaps");
    let s = summary(&out);
    assert!(s.get("swaps").is_none(), "{s}");
}

/// A hardware driver swapped in: the simulated actuator replaced mid-run by a PTU (the device
/// simulator `imsl devsim ptu` on a pseudo-terminal, as a user tries a driver without the
/// unit); the PTU moves the rest of the run and the run completes its actions.
#[test]
fn a_simulated_actuator_swapped_for_a_ptu_mid_run_drives_the_rest_of_the_run() {
    let tmp = TempDir::new("swapptu");
    let link = tmp.path().join("ptu");
    let mut devsim = Reaped(
        imsl()
            .args(["devsim", "ptu", "--link"])
            .arg(&link)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start imsl devsim"),
    );
    let stdout = devsim.0.stdout.take().expect("devsim's stdout");
    let mut lines = BufReader::new(stdout).lines().map_while(Result::ok);
    let driver = lines
        .find_map(|l| l.strip_prefix("--actuator ").map(str::to_string))
        .expect("devsim names its driver");
    // The swap names the driver in full (with the default baud rate).
    let named = imsl_common::driver::DriverSpec::parse(&driver)
        .expect("a driver name")
        .to_string();
    let actions = 40;
    let mut live = Live::start_with("swapptu", &tmp.path().join("live"), &actions.to_string());
    live.pause();
    let k = swapped(
        &live.swap("actuator", &driver),
        &live.name,
        &format!("actuator: sim -> {named}"),
    );
    assert!(
        live.cmdline("actuator")
            .1
            .contains(&format!("--driver {named}"))
    );
    let out = live.out.clone();
    let log = live.finish();
    drop(devsim);
    let trace = read(&out.join("trace.csv"));
    assert_eq!(trace.lines().count(), actions + 1, "{log}");
    let s = summary(&out);
    assert_eq!(s["actions"], actions, "{s}");
    assert_eq!(s["swaps"][0]["to"], named.as_str(), "{s}");
    assert_eq!(s["swaps"][0]["cycle"], k, "{s}");
}

/// A child process killed and reaped when dropped (a failed assertion included).
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
