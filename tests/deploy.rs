//! End-to-end tests of on-robot deployment: launch files, services started on their own, the
//! systemd units, the introspection commands against a live run, and deadline misses of a
//! stopped service handled by its restart policy.

mod support;

use imsl_services::run::service::Service;
use imsl_transport::{cleanup_run, leftover_files};
use std::os::unix::net::UnixDatagram;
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
            !imsl_services::run::status::registry_dir()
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
    // The supervisor's count and the services' start records agree: one restart, the camera's
    // (the SIGSTOP of the never-restart learner is none).
    let out = tmp.path().join("out");
    assert_eq!(summary(&out)["restarts"], 1, "{}", summary(&out));
    let dir = out.join(".imsl");
    assert_eq!(imsl_services::run::status::run_restarts(&dir).unwrap(), 1);
    let camera =
        imsl_services::run::status::read_starts(&dir, imsl_services::run::service::Service::Camera)
            .unwrap();
    assert_eq!((camera.starts, camera.restarts), (2, 1));
}

/// The five services of launch file `file` started by hand, one by one, in pipeline order
/// (any order works), with `env` in their environment.
/// Services started by hand; a test that fails part-way still kills them and removes the run's
/// shared-memory files when this is dropped.
struct Nodes {
    run: String,
    children: Vec<(String, Child)>,
}

impl std::ops::Deref for Nodes {
    type Target = Vec<(String, Child)>;
    fn deref(&self) -> &Self::Target {
        &self.children
    }
}

impl std::ops::DerefMut for Nodes {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.children
    }
}

impl Drop for Nodes {
    fn drop(&mut self) {
        let mut killed = false;
        for (_, child) in &mut self.children {
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
                killed = true;
            }
            let _ = child.wait();
        }
        if killed {
            let _ = cleanup_run(&self.run);
        }
    }
}

fn start_nodes(file: &Path, run: &str, env: &[(&str, &str)]) -> Nodes {
    Nodes {
        run: run.to_string(),
        children: services()
            .iter()
            .map(|s| (s.to_string(), start_node(file, run, s, env)))
            .collect(),
    }
}

/// The five services of a run, in pipeline order.
fn services() -> [&'static str; 5] {
    Service::ALL.map(Service::name)
}

fn start_node(file: &Path, run: &str, service: &str, env: &[(&str, &str)]) -> Child {
    let mut cmd = imsl();
    cmd.args(["node", service, "--run", run, "--launch"])
        .arg(file)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    cmd.spawn().expect("start a service")
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&read(&dir.join("summary.json"))).expect("summary.json is JSON")
}

#[test]
fn services_started_on_their_own_join_one_run_and_write_the_outputs() {
    let tmp = TempDir::new("own");
    let run = run_name("own");
    let file = launch_file(tmp.path(), &run, 30, "seed = 3\n");
    let mut children = start_nodes(&file, &run, &[]);
    // Without a supervisor, status lists the live processes of the run.
    let (ok, out, err) = stdout_of(&["status", "--run", &run]);
    let finished_already = !ok && err.contains("no live process");
    assert!(
        finished_already || out.contains("no supervisor; live processes"),
        "{out}{err}"
    );
    for (name, child) in children.iter_mut() {
        let status = wait_with_watchdog(child, WATCHDOG);
        assert!(status.success(), "{name} ended with {status}");
    }
    let dir = tmp.path().join("out/.imsl");
    let learner = imsl_services::node::checkpoint::learner_checkpoint(&dir)
        .expect("read the learner checkpoint")
        .expect("the learner checkpointed");
    assert_eq!(learner.learner.actions_taken(), 30);
    cleanup_run(&run).expect("clean up the run");
    let files = leftover_files(&run).expect("list leftovers");
    assert!(files.is_empty(), "run {run} left {files:?}");

    // The learner wrote the run's outputs, the same as the in-process run with that seed.
    let out = tmp.path().join("out");
    let inproc = tmp.path().join("inproc");
    let (ok, _, err) = stdout_of(&[
        "run",
        "--mode",
        "inproc",
        "--world",
        "room",
        "--seed",
        "3",
        "--threshold",
        "1e-9",
        "--max-actions",
        "30",
        "--out",
        inproc.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let (got, want) = (summary(&out), summary(&inproc));
    for field in [
        "strategy",
        "world",
        "seed",
        "threshold",
        "actions",
        "habituated",
        "aspects",
        "m1",
        "tv_mean",
        "tv_max",
    ] {
        assert!(
            got.get(field).is_some(),
            "summary.json lacks {field}: {got}"
        );
        assert_eq!(got[field], want[field], "summary.json {field}");
    }
    assert_eq!(got["actions"], 30);
    assert_eq!(got["mode"], "processes");
    for file in ["trace.csv", "atg.json", "atg.dot"] {
        assert_eq!(
            read(&out.join(file)),
            read(&inproc.join(file)),
            "{file} differs from the in-process run"
        );
    }
    let header = read(&out.join("trace.csv"));
    assert!(header.starts_with("k,action,theta,aspects,m1,"), "{header}");
    let png = std::fs::read(out.join("metrics.png")).expect("metrics.png");
    assert!(png.starts_with(b"\x89PNG"), "metrics.png is a PNG");
    // Each file was renamed into place: no temporary is left.
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| !n.contains("tmp")),
        "temporary files left: {names:?}"
    );
}

/// The trace rows' cycles and the summary's action count.
fn trace_ks(out: &Path) -> (Vec<u64>, u64) {
    let trace = read(&out.join("trace.csv"));
    let ks = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    (ks, summary(out)["actions"].as_u64().unwrap())
}

/// A fake service manager: its notification socket is drained by a thread of its own, as
/// systemd drains its socket, so a service's datagram is never dropped because the test was busy
/// elsewhere (the kernel queues only `net.unix.max_dgram_qlen`, often 10, and the services send
/// without blocking).
struct Manager {
    received: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Manager {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(reader) = self.reader.take() {
            let _ = reader.join();
        }
    }
}

/// Waits until the datagrams the fake manager received (copied into `got`, in arrival order)
/// are `enough`, failing after [`PATIENCE`] with `what` and what came.
fn notifications(
    manager: &Manager,
    got: &mut Vec<String>,
    what: &str,
    enough: impl Fn(&[String]) -> bool,
) {
    let start = Instant::now();
    loop {
        got.clone_from(&manager.received.lock().unwrap());
        if enough(got) {
            return;
        }
        assert!(
            start.elapsed() < PATIENCE,
            "no {what} among the notifications {got:#?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A fake service manager for run `run`: its `$NOTIFY_SOCKET` name (abstract) and the manager
/// that reads it.
fn notify_socket(run: &str) -> (String, Manager) {
    use std::os::linux::net::SocketAddrExt as _;
    let name = format!("@imsl-test-notify-{run}");
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(&name.as_bytes()[1..])
        .expect("an abstract name");
    let socket = UnixDatagram::bind_addr(&addr).expect("bind the notification socket");
    socket
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let received = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reader = {
        let (received, stop) = (received.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 4096];
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok(n) = socket.recv(&mut buf) {
                    let text = String::from_utf8_lossy(&buf[..n]).into_owned();
                    received.lock().unwrap().push(text);
                }
            }
        })
    };
    (
        name,
        Manager {
            received,
            stop,
            reader: Some(reader),
        },
    )
}

fn from<'a>(got: &'a [String], service: &str, state: &str) -> Vec<&'a String> {
    let status = format!("STATUS={service}:");
    got.iter()
        .filter(|m| m.lines().any(|l| l == state) && m.contains(&status))
        .collect()
}

#[test]
fn a_stopped_learner_writes_everything_it_learned_and_a_restarted_one_continues() {
    let tmp = TempDir::new("term");
    let run = run_name("term");
    let file = launch_file(tmp.path(), &run, 1_000_000, "");
    // A fake service manager: the services notify it as systemd's would be (abstract socket,
    // a 400 ms watchdog).
    let (name, manager) = notify_socket(&run);
    let env = [
        ("NOTIFY_SOCKET", name.as_str()),
        ("WATCHDOG_USEC", "400000"),
    ];
    let mut children = start_nodes(&file, &run, &env);
    let mut got = Vec::new();
    notifications(&manager, &mut got, "READY=1 from every service", |got| {
        services()
            .iter()
            .all(|s| !from(got, s, "READY=1").is_empty())
    });
    // Keep-alives start before the first cycle ("waiting for cycle 0"); once the set cycles,
    // the learner's status names its aspects and M1.
    notifications(
        &manager,
        &mut got,
        "learner keep-alives naming aspects and M1",
        |got| {
            let alive = from(got, "learner", "WATCHDOG=1");
            alive.len() >= 3 && alive.iter().any(|m| m.contains(" aspects, M1 "))
        },
    );
    let dir = tmp.path().join("out/.imsl");
    let out = tmp.path().join("out");
    let actions = || {
        imsl_services::node::checkpoint::learner_checkpoint(&dir)
            .ok()
            .flatten()
            .map_or(0, |s| s.learner.actions_taken())
    };
    let wait_actions = |n: u64| {
        let start = Instant::now();
        while actions() < n {
            assert!(
                start.elapsed() < PATIENCE,
                "the run did not reach {n} actions"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    wait_actions(10);
    // systemd stops the learner's unit with SIGTERM: the outputs hold every action taken.
    let learner = children.iter().position(|(n, _)| n == "learner").unwrap();
    signal(children[learner].1.id(), "TERM");
    let status = wait_with_watchdog(&mut children[learner].1, WATCHDOG);
    assert!(status.success(), "the learner ended with {status}");
    notifications(&manager, &mut got, "STOPPING=1 from the learner", |got| {
        !from(got, "learner", "STOPPING=1").is_empty()
    });
    let taken = actions();
    let (ks, n) = trace_ks(&out);
    assert_eq!(n, taken, "summary.json after SIGTERM");
    assert_eq!(
        ks,
        (0..taken).collect::<Vec<_>>(),
        "trace.csv after SIGTERM"
    );
    assert_eq!(summary(&out)["restarts"], 0, "nothing was restarted yet");

    // Restarted, it resumes the trace from its journal; stopped again, nothing is missing.
    children[learner].1 = start_node(&file, &run, "learner", &[]);
    wait_actions(taken + 10);
    // kill -9 of the camera is a failure: started again by hand, it is the run's one restart
    // (the learner's stop by SIGTERM was clean, so its second start counts none).
    let camera = children.iter().position(|(n, _)| n == "camera").unwrap();
    signal(children[camera].1.id(), "KILL");
    let _ = children[camera].1.wait();
    children[camera].1 = start_node(&file, &run, "camera", &[]);
    wait_actions(actions() + 10);
    for (_, child) in children.iter_mut() {
        signal(child.id(), "TERM");
    }
    for (name, child) in children.iter_mut() {
        let status = wait_with_watchdog(child, WATCHDOG);
        assert!(status.success(), "{name} ended with {status}");
    }
    let taken = actions();
    let (ks, n) = trace_ks(&out);
    assert_eq!(n, taken);
    assert_eq!(
        ks,
        (0..taken).collect::<Vec<_>>(),
        "trace.csv after the restarts"
    );
    assert_eq!(summary(&out)["restarts"], 1, "{}", summary(&out));
    let starts = |s| imsl_services::run::status::read_starts(&dir, s).expect("a start record");
    use imsl_services::run::service::Service;
    use imsl_services::run::status::StartRecord;
    let record = |starts, restarts| StartRecord {
        starts,
        restarts,
        running: false,
    };
    assert_eq!(starts(Service::Camera), record(2, 1));
    assert_eq!(starts(Service::Learner), record(2, 0));
    assert_eq!(starts(Service::Actuator), record(1, 0));
    cleanup_run(&run).expect("clean up the run");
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

/// The units of a launch file and an executable whose paths hold a space, a `%` and a `$`
/// pass `systemd-analyze verify` (which checks that `ExecStart=` names an executable file, so
/// a path split at its space or with a specifier left in fails): nothing but the keys of
/// systemd 254 that an older one ignores is reported.
#[test]
fn systemd_analyze_verifies_the_units_of_awkward_paths() {
    let tmp = TempDir::new("sysd-verify");
    let dir = tmp.path().join("robot files 100%");
    std::fs::create_dir_all(&dir).unwrap();
    let exe = dir.join("imsl $HOME");
    std::fs::copy(env!("CARGO_BIN_EXE_imsl"), &exe).unwrap();
    let launch = dir.join("my run%n.toml");
    let room = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/room.toml");
    std::fs::copy(&room, &launch).unwrap();
    let out = tmp.path().join("units");
    let (ok, _, err) = stdout_of(&[
        "deploy",
        "systemd",
        launch.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--exe",
        exe.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let learner = read(&out.join("imsl-room-learner.service"));
    let exec = format!(
        "ExecStart=\"{}\" node learner --run room --launch \"{}\"",
        exe.display().to_string().replace('%', "%%"),
        std::fs::canonicalize(&launch)
            .unwrap()
            .display()
            .to_string()
            .replace('%', "%%")
    );
    assert!(learner.lines().any(|l| l == exec), "{learner}");
    let mut units: Vec<PathBuf> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    units.sort();
    let verify = std::process::Command::new("systemd-analyze")
        .arg("verify")
        .args(&units)
        .env("SYSTEMD_LOG_COLOR", "0")
        .output()
        .expect("systemd-analyze (Debian package systemd; scripts/test installs it)");
    let report = String::from_utf8_lossy(&verify.stderr).into_owned()
        + &String::from_utf8_lossy(&verify.stdout);
    let unexpected: Vec<&str> = report
        .lines()
        .filter(|l| {
            !(l.contains("Unknown key")
                && (l.contains("'RestartSteps'") || l.contains("'RestartMaxDelaySec'")))
        })
        .collect();
    assert!(
        verify.status.success() && unexpected.is_empty(),
        "systemd-analyze verify: {report}"
    );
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

/// `imsl node learner` of a run in `dir` with `sched`, started without the right to real-time
/// priority (CAP_SYS_NICE dropped from the bounding set, RLIMIT_RTPRIO 0), stderr piped.
fn start_unprivileged(file: &Path, run: &str, sched: &str, notify: &str) -> Child {
    use std::os::unix::process::CommandExt as _;
    let mut cmd = imsl();
    cmd.args([
        "node", "learner", "--run", run, "--sched", sched, "--launch",
    ])
    .arg(file)
    .env("NOTIFY_SOCKET", notify)
    .stdin(Stdio::null())
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    // SAFETY: between fork and exec, only setrlimit and prctl (async-signal-safe) are called.
    unsafe {
        cmd.pre_exec(|| {
            let none = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            if libc::setrlimit(libc::RLIMIT_RTPRIO, &none) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // Fails without CAP_SETPCAP, where CAP_SYS_NICE is not held anyway.
            const CAP_SYS_NICE: libc::c_ulong = 23;
            libc::prctl(libc::PR_CAPBSET_DROP, CAP_SYS_NICE, 0, 0, 0);
            Ok(())
        });
    }
    cmd.spawn().expect("start the learner")
}

/// The scheduling policy of process `pid` (field 41 of /proc/PID/stat).
fn policy_of(pid: u32) -> u32 {
    let stat = read(Path::new(&format!("/proc/{pid}/stat")));
    let after = stat.rsplit_once(')').expect("a stat line").1;
    // Fields after the command name start at field 3.
    after
        .split_whitespace()
        .nth(41 - 3)
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn a_refused_real_time_priority_is_one_line_and_the_service_runs_on() {
    use std::io::BufRead as _;
    let tmp = TempDir::new("rt");
    let run = run_name("rt");
    let file = launch_file(tmp.path(), &run, 10, "");
    let (name, manager) = notify_socket(&run);
    let mut child = start_unprivileged(&file, &run, "fifo:10", &name);
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let line = lines
        .next()
        .expect("a line on stderr")
        .expect("readable stderr");
    assert!(
        line.starts_with("imsl learner: SCHED_FIFO priority 10 not permitted")
            && line.contains("continuing with the default scheduler"),
        "{line}"
    );
    // It goes on to build its ports and runs at normal priority.
    notifications(&manager, &mut Vec::new(), "READY=1", |got| {
        !from(got, "learner", "READY=1").is_empty()
    });
    assert!(child.try_wait().unwrap().is_none(), "the learner stopped");
    assert_eq!(policy_of(child.id()), libc::SCHED_OTHER as u32);
    signal(child.id(), "TERM");
    let status = wait_with_watchdog(&mut child, WATCHDOG);
    assert!(status.success(), "the learner ended with {status}");
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    assert!(
        rest.iter().all(|l| !l.contains("SCHED_FIFO")),
        "the refusal is said once: {rest:?}"
    );

    // Required: the service refuses to run, with the configuration exit status.
    let mut child = start_unprivileged(&file, &run, "fifo:10:required", &name);
    let status = wait_with_watchdog(&mut child, WATCHDOG);
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(78), "{err}");
    assert!(
        err.trim().lines().count() == 1 && err.contains("required but not permitted"),
        "{err}"
    );
    let _ = cleanup_run(&run);
}
