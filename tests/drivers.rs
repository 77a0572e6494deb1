//! End-to-end tests of hardware drivers in the real five-process set, each against a device
//! simulator started with `imsl devsim` (its own process, as a user runs it): a fault is
//! reported and the run completes; the fakenect camera delivers frames through the chain, and
//! the end of its dump ends the run.

mod support;

use imsl_transport::leftover_files;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Stdio};
use std::time::{Duration, Instant};
use support::*;

/// Far above any expected runtime (about 20 s here): only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(300);

/// A running `imsl devsim`: its stdin (to inject faults) and its stdout lines.
struct Devsim {
    child: Child,
    stdin: ChildStdin,
    lines: std::sync::mpsc::Receiver<String>,
    driver: String,
}

impl Devsim {
    fn start(device: &str, link: &Path) -> Devsim {
        let mut child = imsl()
            .args(["devsim", device, "--link"])
            .arg(link)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start imsl devsim");
        let stdin = child.stdin.take().expect("stdin");
        let stdout = child.stdout.take().expect("stdout");
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let mut sim = Devsim {
            child,
            stdin,
            lines,
            driver: String::new(),
        };
        let line = sim.expect_line("--actuator ");
        sim.driver = line.trim_start_matches("--actuator ").to_string();
        sim
    }

    /// Waits for a line starting with `prefix`.
    fn expect_line(&mut self, prefix: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.starts_with(prefix) => return line,
                Ok(_) => {}
                Err(e) => panic!("imsl devsim printed no '{prefix}' line: {e}"),
            }
        }
    }

    fn inject(&mut self, fault: &str) {
        writeln!(self.stdin, "{fault}").expect("write to imsl devsim");
        self.expect_line(&format!("injected {fault}"));
    }

    /// Stops it with SIGINT, as Ctrl-C does, and checks it ends cleanly.
    fn stop(mut self) {
        signal(self.child.id(), "INT");
        let status = wait_with_watchdog(&mut self.child, Duration::from_secs(30));
        assert!(status.success(), "imsl devsim ended with {status}");
        self.expect_line("stopped");
    }
}

#[test]
fn devsim_serves_a_driver_until_interrupted() {
    let tmp = TempDir::new("devsim");
    for device in ["ptu", "grbl", "dynamixel"] {
        let link: PathBuf = tmp.path().join(device);
        let mut sim = Devsim::start(device, &link);
        assert_eq!(sim.driver, format!("{device}:{}", link.display()));
        let spec = imsl_common::driver::DriverSpec::parse(&sim.driver).expect("driver name");
        let mut driver = imsl_hw::open_actuator(&spec).expect("open the driver");
        let start = driver.pose().expect("pose");
        let reached = driver.execute(0, 0, start + 0.1).expect("move");
        assert!(
            (reached - start - 0.1).abs() < 0.01,
            "{device}: {start} -> {reached}"
        );
        sim.inject("unplug=0.5");
        assert!(driver.execute(1, 0, start).is_err(), "{device}: unplugged");
        std::thread::sleep(Duration::from_millis(700));
        let back = driver.execute(2, 0, start).expect("back after the unplug");
        assert!((back - start).abs() < 0.01, "{device}");
        drop(driver);
        sim.stop();
        assert!(
            std::fs::symlink_metadata(&link).is_err(),
            "the port is removed"
        );
    }
    // A malformed fault is refused at start with its text.
    let out = run_to_end(
        imsl().args(["devsim", "ptu", "--fault", "3:melt"]),
        Duration::from_secs(60),
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("melt"));
}

/// A PTU unplugged for a second in the middle of a run: the actuator reports the fault, the
/// learner re-issues the failed command instead of counting it, and the run completes its
/// actions once the unit is back.
#[test]
fn a_ptu_unplugged_mid_run_is_reported_and_the_run_completes() {
    let tmp = TempDir::new("ptu-fault");
    let mut sim = Devsim::start("ptu", &tmp.path().join("ptu"));
    let out = tmp.path().join("out");
    let run = run_name("ptu-fault");
    let actions = 30;
    let mut child = imsl()
        .args(["run", "--quiet", "--seed", "2", "--max-actions"])
        .arg(actions.to_string())
        .args(["--run", &run, "--actuator", &sim.driver, "--out"])
        .arg(&out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start imsl run");
    let stderr = child.stderr.take().expect("stderr");
    let stderr = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    // Unplug once the learner has answered a few cycles.
    let start = Instant::now();
    let ckpt = out.join(".imsl").join("learner.ckpt");
    while !ckpt.exists() {
        assert!(
            child.try_wait().expect("poll").is_none(),
            "the run ended early"
        );
        assert!(start.elapsed() < WATCHDOG, "the run never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(1500));
    sim.inject("unplug=1");
    let status = wait_with_watchdog(&mut child, WATCHDOG);
    let stderr = stderr.join().expect("stderr reader");
    assert!(status.success(), "imsl run failed: {stderr}");
    assert!(
        stderr.contains("actuator fault at command") && stderr.contains("ptu:"),
        "the fault was not reported: {stderr}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&read(&out.join("summary.json"))).expect("summary.json");
    assert_eq!(
        summary["actions"].as_u64(),
        Some(actions),
        "{summary}\n{stderr}"
    );
    let trace = read(&out.join("trace.csv"));
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (fault, pose) = (col("fault"), col("pose"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len() as u64, actions);
    assert!(
        rows.iter().any(|r| r[fault] == "1"),
        "no row marks the fault:\n{trace}"
    );
    // Every counted observation has a real pose from the unit.
    assert!(
        rows.iter()
            .all(|r| r[pose].parse::<f64>().is_ok_and(f64::is_finite))
    );
    assert!(leftover_files(&run).expect("list leftovers").is_empty());
    sim.stop();
}

/// A GRBL controller that answers every move with `error:20`: in both modes the actuator
/// backs off between the refusals and, at the eighth in a row, ends the run with one error
/// naming the device and its answer (the actuator service exits as a configuration error and
/// is not restarted), instead of the learner re-issuing the move forever.
#[test]
fn a_grbl_refusing_every_move_ends_the_run_with_its_answer() {
    let tmp = TempDir::new("grbl-refuse");
    let mut sim = Devsim::start("grbl", &tmp.path().join("grbl"));
    sim.inject("refuse=20");
    for mode in ["inproc", "processes"] {
        let out = tmp.path().join(mode);
        let run = run_name("grbl-refuse");
        let start = Instant::now();
        let output = run_to_end(
            imsl()
                .args(["run", "--quiet", "--mode", mode, "--max-actions", "1000"])
                .args(["--run", &run, "--actuator", &sim.driver, "--out"])
                .arg(&out),
            WATCHDOG,
        );
        let took = start.elapsed();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{mode}: {stderr}");
        let errors: Vec<&str> = stderr
            .lines()
            .filter(|l| l.starts_with("imsl: error:"))
            .collect();
        assert_eq!(errors.len(), 1, "{mode}: {stderr}");
        let expected = format!("actuator {}@115200 refused 8 commands in a row", sim.driver);
        assert!(errors[0].contains(&expected), "{mode}: {stderr}");
        assert!(
            errors[0].contains("failed: error:20 (unsupported or invalid g-code command"),
            "{mode}: {stderr}"
        );
        let faults = stderr.matches("actuator fault at command").count();
        assert!(
            (8..=9).contains(&faults),
            "{mode}: {faults} faults: {stderr}"
        );
        assert!(!stderr.contains("restarting it"), "{mode}: {stderr}");
        // The backoff: 100 ms doubling to 1 s between the eight refusals.
        assert!(took >= Duration::from_millis(4500), "{mode}: {took:?}");
        if mode == "processes" {
            let status = imsl_services::run::status::read_status(&out.join(".imsl"))
                .expect("the status of the stopped run");
            assert_eq!(status.fatal.expect("a fatal service").service, "actuator");
        }
        assert!(leftover_files(&run).expect("list leftovers").is_empty());
    }
    sim.stop();
}

/// Debian's fakenect replay library (package libfreenect0.5).
const FAKENECT: &str = "/usr/lib/x86_64-linux-gnu/fakenect/libfreenect.so.0.5";

#[test]
fn a_fakenect_dump_made_by_devsim_kinect_runs_through_the_five_processes() {
    // scripts/test installs the library; a test that needs it runs, never skips.
    assert!(
        Path::new(FAKENECT).is_file(),
        "{FAKENECT} is missing: run the tests with ./scripts/test, which installs libfreenect0.5"
    );
    let tmp = TempDir::new("fakenect-run");
    let dump = tmp.path().join("dump");
    // Fakenect stops at the end of its dump, and each capture takes the next frame pair. The
    // run is lockstep (one capture per cycle): free-running at 30 fps would use the dump up at
    // a rate set by the machine's load, not by the cycles.
    let made = run_to_end(
        imsl()
            .args(["devsim", "kinect"])
            .arg(&dump)
            .args(["--world", "room", "--frames", "24"]),
        WATCHDOG,
    );
    assert!(
        made.status.success(),
        "devsim kinect: {}",
        String::from_utf8_lossy(&made.stderr)
    );
    let said = String::from_utf8_lossy(&made.stdout);
    assert!(
        said.contains("fakenect dump of 24 frames of room"),
        "{said}"
    );
    let index = read(&dump.join("INDEX.txt"));
    assert_eq!(index.lines().count(), 48);

    let out = tmp.path().join("out");
    let run = run_name("fakenect");
    let output = run_to_end(
        imsl()
            .args(["run", "--quiet", "--mode", "processes", "--run", &run])
            .args(["--camera", "freenect", "--actuator", "sim"])
            .args(["--clock", "lockstep"])
            .args(["--max-actions", "12", "--out"])
            .arg(&out)
            .env("IMSL_FREENECT_LIBRARY", FAKENECT)
            .env("FAKENECT_PATH", &dump),
        WATCHDOG,
    );
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "fakenect run: {err}");
    assert!(!err.contains("camera fault"), "{err}");
    let summary: serde_json::Value =
        serde_json::from_str(&read(&out.join("summary.json"))).expect("summary.json");
    // Every action was decided from beliefs of frames that came through the camera, features
    // and aspect inference.
    assert_eq!(summary["actions"], 12, "{summary}");
    assert!(summary["aspects"].as_u64().unwrap_or(0) >= 1, "{summary}");
    assert_eq!(summary["restarts"], 0, "{summary}");
    let files = leftover_files(&run).expect("list leftovers");
    assert!(files.is_empty(), "run {run} left files behind: {files:?}");

    // More actions than the dump has frames: once fakenect has played its last entry the run
    // ends with the end of the dump as its error (lockstep, free-running as `auto` picks for
    // freenect, and in-process), instead of retrying the capture forever.
    let end = format!(
        "the fakenect dump {} has ended: fakenect played all 48 entries of its INDEX.txt",
        dump.display()
    );
    for (mode, clock) in [
        ("processes", "lockstep"),
        ("processes", "auto"),
        ("inproc", "auto"),
    ] {
        let what = format!("{mode}, --clock {clock}");
        let out = tmp.path().join(format!("long-{mode}-{clock}"));
        let run = run_name("fakenect-end");
        let output = run_to_end(
            imsl()
                .args(["run", "--quiet", "--mode", mode, "--run", &run])
                .args(["--camera", "freenect", "--actuator", "sim"])
                .args(["--clock", clock, "--max-actions", "1000", "--out"])
                .arg(&out)
                .env("IMSL_FREENECT_LIBRARY", FAKENECT)
                .env("FAKENECT_PATH", &dump),
            WATCHDOG,
        );
        let err = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{what}: ran past the dump: {err}");
        let line = err
            .lines()
            .find(|l| l.starts_with("imsl: error:"))
            .unwrap_or_else(|| panic!("{what}: no run error in: {err}"));
        assert!(
            line.contains("camera freenect:0 (") && line.contains(&end),
            "{what}: {line}"
        );
        if mode == "processes" {
            assert!(
                line.contains("the camera service stopped the run"),
                "{what}: {line}"
            );
            assert!(!err.contains("restarting it"), "{what}: {err}");
            let status = imsl_services::run::status::read_status(&out.join(".imsl"))
                .expect("the status of the stopped run");
            let fatal = status.fatal.expect("the camera stopped the run");
            assert_eq!(fatal.service, "camera", "{what}");
            assert!(fatal.message.contains(&end), "{what}: {}", fatal.message);
            assert!(
                leftover_files(&run).expect("list leftovers").is_empty(),
                "{what}: run {run} left files behind"
            );
        }
    }
}
