//! End-to-end tests of on-robot deployment: launch files, services started on their own, the
//! systemd units, the introspection commands against a live run, and deadline misses of a
//! stopped service handled by its restart policy.

mod support;

use imsl_services::transport::{cleanup_run, leftover_files};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};
use support::*;

/// Far above any expected runtime: only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(600);
/// How long a condition on a live run may take to show.
const PATIENCE: Duration = Duration::from_secs(120);

/// A launch file in `dir` for run `run`; `extra` is appended (services, health).
fn launch_file(dir: &Path, run: &str, max_actions: u64, extra: &str) -> PathBuf {
    let text = format!(
        "[run]\nname = \"{run}\"\nworld = \"room\"\nthreshold = 1e-9\nmax_actions = {max_actions}\n\
         out = \"out\"\n{extra}\n"
    );
    let path = dir.join("run.toml");
    std::fs::write(&path, text).expect("write the launch file");
    path
}

/// A supervised run that is stopped with SIGINT (and checked for leftovers) when dropped.
struct LiveRun {
    child: Option<Child>,
    run: String,
}

impl LiveRun {
    fn start(file: &Path, run: &str) -> LiveRun {
        let child = imsl()
            .args(["launch", "--quiet"])
            .arg(file)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start imsl launch");
        LiveRun {
            child: Some(child),
            run: run.to_string(),
        }
    }

    /// Stops the run with SIGINT and checks it ends cleanly and leaves nothing behind.
    fn stop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        signal(child.id(), "INT");
        let status = wait_with_watchdog(&mut child, WATCHDOG);
        assert!(status.success(), "imsl launch ended with {status}");
        let files = leftover_files(&self.run).expect("list leftovers");
        assert!(files.is_empty(), "run {} left {files:?}", self.run);
        assert!(
            !imsl_services::status::registry_dir()
                .join(&self.run)
                .exists(),
            "the registry entry of {} remained",
            self.run
        );
    }
}

impl Drop for LiveRun {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
            let _ = cleanup_run(&self.run);
        }
    }
}

fn stdout_of(args: &[&str]) -> (bool, String, String) {
    let out = run_to_end(imsl().args(args), WATCHDOG);
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn status_json(run: &str) -> Option<serde_json::Value> {
    let (ok, out, _) = stdout_of(&["status", "--run", run, "--json"]);
    ok.then(|| serde_json::from_str(&out).ok()).flatten()
}

/// Polls the run's status until `pred` holds; fails the test after [`PATIENCE`].
fn wait_status(
    run: &str,
    what: &str,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let start = Instant::now();
    loop {
        if let Some(s) = status_json(run)
            && pred(&s)
        {
            return s;
        }
        assert!(
            start.elapsed() < PATIENCE,
            "run {run}: {what} did not happen; last status {:?}",
            status_json(run)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn service<'a>(s: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    s["services"]
        .as_array()
        .and_then(|a| a.iter().find(|x| x["service"] == name))
        .unwrap_or_else(|| panic!("no service {name} in {s}"))
}

fn topic<'a>(s: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    s["topics"]
        .as_array()
        .and_then(|a| a.iter().find(|x| x["topic"] == name))
        .unwrap_or_else(|| panic!("no topic {name} in {s}"))
}

fn pid(s: &serde_json::Value, name: &str) -> u32 {
    service(s, name)["pid"]
        .as_u64()
        .unwrap_or_else(|| panic!("{name} has no pid: {s}")) as u32
}

#[test]
fn introspection_commands_observe_a_live_run() {
    let tmp = TempDir::new("intro");
    let run = run_name("intro");
    let file = launch_file(tmp.path(), &run, 1_000_000, "");
    let mut live = LiveRun::start(&file, &run);
    let s = wait_status(&run, "the first cycles", |s| {
        s["state"] == "running" && s["cycle"].as_u64() > Some(2)
    });
    for name in [
        "camera",
        "feature-extraction",
        "aspect-inference",
        "learner",
        "actuator",
    ] {
        assert!(pid(&s, name) > 0);
        assert_eq!(service(&s, name)["state"], "running", "{s}");
    }

    // topics: every topic with its publisher and its subscribers (the supervisor watches the
    // belief and command topics too).
    let (ok, out, err) = stdout_of(&["topics", "--run", &run]);
    assert!(ok, "{err}");
    for (t, subs) in [
        ("actuator_state", 1),
        ("frame", 1),
        ("features", 1),
        ("belief", 2),
        ("command", 2),
    ] {
        let line = out
            .lines()
            .find(|l| l.contains(&format!("imsl/{run}/{t} ")))
            .unwrap_or_else(|| panic!("no {t} in\n{out}"));
        let cols: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(cols[1], "1", "publishers of {t}: {line}");
        assert!(
            cols[2].parse::<usize>().unwrap() >= subs,
            "subscribers of {t}: {line}"
        );
    }
    assert!(out.contains("camera ("), "{out}");

    // echo: frames as summaries with k, size and resolution; k increases.
    let (ok, out, err) = stdout_of(&[
        "echo",
        "frame",
        "--run",
        &run,
        "--count",
        "3",
        "--timeout",
        "60",
    ]);
    assert!(ok, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 3, "{out}");
    let mut ks = Vec::new();
    for line in &lines {
        let parts: Vec<&str> = line.split_whitespace().collect();
        assert!(parts[0].starts_with("k="), "{line}");
        ks.push(parts[0][2..].parse::<u64>().unwrap());
        // Every published message carries its publish time (CLOCK_MONOTONIC seconds).
        let t: f64 = parts[1]
            .strip_prefix("t=")
            .and_then(|t| t.strip_suffix('s'))
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("no publish time in {line}"));
        assert!(t > 0.0, "{line}");
        assert_eq!(parts[2], "frame", "{line}");
        let (w, h) = parts[3].split_once('x').expect("WxH");
        let (w, h): (usize, usize) = (w.parse().unwrap(), h.parse().unwrap());
        assert_eq!(parts[4].parse::<usize>().unwrap(), w * h * 5, "{line}");
    }
    assert!(ks.windows(2).all(|p| p[0] < p[1]), "{ks:?}");
    let (ok, out, err) = stdout_of(&[
        "echo",
        "command",
        "--run",
        &run,
        "--count",
        "2",
        "--timeout",
        "60",
    ]);
    assert!(ok, "{err}");
    assert!(
        out.lines()
            .all(|l| l.contains(" command action=") && l.contains("m1=")),
        "{out}"
    );

    // hz: a positive rate over a window.
    let (ok, out, err) = stdout_of(&[
        "hz",
        "actuator_state",
        "--run",
        &run,
        "--count",
        "3",
        "--timeout",
        "60",
    ]);
    assert!(ok, "{err}");
    let rates: Vec<f64> = out
        .lines()
        .filter_map(|l| l.split("average rate ").nth(1))
        .filter_map(|r| r.split_whitespace().next()?.parse().ok())
        .collect();
    assert!(!rates.is_empty() && rates.iter().all(|r| *r > 0.0), "{out}");

    // status as text: the table of services and topics.
    let (ok, out, err) = stdout_of(&["status", "--run", &run]);
    assert!(ok, "{err}");
    assert!(
        out.starts_with(&format!("run {run}: running, cycle ")),
        "{out}"
    );
    assert!(
        out.contains("feature-extraction") && out.contains("actuator_state"),
        "{out}"
    );

    // The observers did not disturb the run: it is still progressing.
    let before = s["cycle"].as_u64().unwrap();
    wait_status(&run, "progress after the observers", |s| {
        s["cycle"].as_u64() > Some(before + 5)
    });
    live.stop();
}

#[test]
fn a_stopped_service_misses_its_deadline_and_is_handled_by_its_policy() {
    let tmp = TempDir::new("stall");
    let run = run_name("stall");
    // The learner is never restarted (a stall is only reported); the camera is.
    let file = launch_file(
        tmp.path(),
        &run,
        1_000_000,
        "[services.learner]\nrestart = { policy = \"never\" }\n\
         [services.camera]\nrestart = { policy = \"on-failure\", initial_backoff_ms = 50 }\n\
         [health]\ndeadline_ms = 1000\n",
    );
    let mut live = LiveRun::start(&file, &run);
    let s = wait_status(&run, "the first cycles", |s| s["cycle"].as_u64() > Some(2));

    // SIGSTOP the learner: the command topic misses its deadline, the learner is named, and the
    // run shows as stalled.
    let learner = pid(&s, "learner");
    signal(learner, "STOP");
    let s = wait_status(&run, "the learner stall", |s| s["state"] == "stalled");
    assert_eq!(topic(&s, "command")["stalled"], true, "{s}");
    assert!(topic(&s, "command")["misses"].as_u64() >= Some(1), "{s}");
    assert!(
        s["reason"]
            .as_str()
            .unwrap_or("")
            .starts_with("learner: no command"),
        "{s}"
    );
    assert_eq!(service(&s, "learner")["state"], "stalled", "{s}");
    assert_eq!(
        pid(&s, "learner"),
        learner,
        "a never-restart service is left alone"
    );
    let (_, text, _) = stdout_of(&["status", "--run", &run]);
    assert!(text.contains("STALLED"), "{text}");

    // SIGCONT: it recovers and the run goes on.
    signal(learner, "CONT");
    let s = wait_status(&run, "recovery", |s| s["state"] == "running");
    let cycle = s["cycle"].as_u64().unwrap();

    // SIGSTOP the camera: on-failure, so the supervisor kills and restarts it.
    let camera = pid(&s, "camera");
    signal(camera, "STOP");
    let s = wait_status(&run, "the camera restart", |s| {
        service(s, "camera")["restarts"].as_u64() >= Some(1)
            && service(s, "camera")["pid"]
                .as_u64()
                .is_some_and(|p| p as u32 != camera)
    });
    assert_eq!(
        service(&s, "camera")["last_exit"],
        "was killed by signal 9",
        "{s}"
    );
    wait_status(&run, "progress after the restart", |s| {
        s["state"] == "running" && s["cycle"].as_u64() > Some(cycle + 5)
    });
    live.stop();
}

#[test]
fn services_started_on_their_own_join_one_run() {
    let tmp = TempDir::new("own");
    let run = run_name("own");
    let file = launch_file(tmp.path(), &run, 30, "");
    // Started one by one, by hand, in pipeline order (any order works).
    let mut children: Vec<(String, Child)> = [
        "camera",
        "feature-extraction",
        "aspect-inference",
        "learner",
        "actuator",
    ]
    .iter()
    .map(|s| {
        let child = imsl()
            .args(["node", s, "--run", &run, "--launch"])
            .arg(&file)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start a service");
        (s.to_string(), child)
    })
    .collect();
    // Without a supervisor, status lists the live processes of the run.
    let (ok, out, err) = stdout_of(&["status", "--run", &run]);
    let finished_already = !ok && err.contains("no live process");
    assert!(
        finished_already || out.contains("no supervisor; live processes"),
        "{out}{err}"
    );
    for (name, child) in &mut children {
        let status = wait_with_watchdog(child, WATCHDOG);
        assert!(status.success(), "{name} ended with {status}");
    }
    let dir = tmp.path().join("out/.imsl");
    let learner = imsl_services::service::learner_checkpoint(&dir)
        .expect("read the learner checkpoint")
        .expect("the learner checkpointed");
    assert_eq!(learner.learner.actions_taken(), 30);
    cleanup_run(&run).expect("clean up the run");
    let files = leftover_files(&run).expect("list leftovers");
    assert!(files.is_empty(), "run {run} left {files:?}");
}

#[test]
fn deploy_systemd_writes_a_unit_per_service_and_a_target() {
    let tmp = TempDir::new("sysd");
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/room.toml");
    let out = tmp.path().join("units");
    let (ok, stdout, err) = stdout_of(&[
        "deploy",
        "systemd",
        examples.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        stdout.contains("systemctl enable --now imsl-room.target"),
        "{stdout}"
    );
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 6, "{names:?}");
    let camera = read(&out.join("imsl-room-camera.service"));
    let exe = std::fs::canonicalize(env!("CARGO_BIN_EXE_imsl")).unwrap();
    let launch = std::fs::canonicalize(&examples).unwrap();
    let exec = format!(
        "ExecStart={} node camera --run room --launch {}",
        exe.display(),
        launch.display()
    );
    assert!(camera.lines().any(|l| l == exec), "{camera}");
}

#[test]
fn invalid_launch_files_fail_with_the_key_and_the_file() {
    let tmp = TempDir::new("bad");
    let file = tmp.path().join("bad.toml");
    std::fs::write(&file, "[services.camera]\naffinity = [0, 0]\n").unwrap();
    let (ok, _, err) = stdout_of(&["launch", file.to_str().unwrap()]);
    assert!(!ok);
    let line = err.trim();
    assert!(!line.contains('\n') && !line.contains("panicked"), "{err}");
    assert!(
        line.contains("services.camera.affinity") && line.contains("bad.toml"),
        "{err}"
    );
    // A service refuses a file whose run has no name.
    std::fs::write(&file, "[run]\nworld = \"room\"\n").unwrap();
    let (ok, _, err) = stdout_of(&["node", "camera", "--launch", file.to_str().unwrap()]);
    assert!(!ok && err.contains("--run NAME"), "{err}");
}
