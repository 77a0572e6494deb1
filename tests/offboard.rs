//! End-to-end tests of a run split over two hosts joined by zenoh. Both hosts run on this
//! machine as two process sets with separate iceoryx2 domains (prefixes `imsl_<run>_h.<host>_`,
//! sharing no shared memory), each supervised by its own `imsl launch --host`, meeting only
//! through their bridges over 127.0.0.1 (multicast scouting off; ports picked free).

mod support;

use imsl_transport::{host_domain, leftover_files};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};
use support::*;

/// Far above any expected runtime: only a hung run reaches it.
const WATCHDOG: Duration = Duration::from_secs(300);
const ACTIONS: u64 = 80;

/// A TCP port on 127.0.0.1 that nothing listens on now.
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a free port");
    l.local_addr().expect("local address").port()
}

/// Writes the two-host launch file of run `name` into `dir`: camera and actuator on `robot`
/// (listening on `port`), the rest on `workstation`; `extra` is appended (more keys).
fn launch_file(dir: &Path, name: &str, port: u16, robot: &str, workstation: &str) -> PathBuf {
    launch_file_of(dir, name, port, ACTIONS, robot, workstation)
}

/// [`launch_file`] of a run of `actions` actions.
fn launch_file_of(
    dir: &Path,
    name: &str,
    port: u16,
    actions: u64,
    robot: &str,
    workstation: &str,
) -> PathBuf {
    let text = format!(
        r#"[run]
name = "{name}"
world = "room"
max_actions = {actions}
out = "out"

[health]
deadline_ms = 400

[hosts.robot]
listen = ["tcp/127.0.0.1:{port}"]
{robot}

[hosts.workstation]
connect = ["tcp/127.0.0.1:{port}"]
{workstation}

[services.camera]
host = "robot"
[services.actuator]
host = "robot"
[services.feature-extraction]
host = "workstation"
[services.aspect-inference]
host = "workstation"
[services.learner]
host = "workstation"
"#
    );
    let path = dir.join("offboard.toml");
    std::fs::write(&path, text).expect("write the launch file");
    path
}

fn start_host(file: &Path, host: &str) -> Child {
    imsl()
        .args(["launch", "--quiet", "--host", host])
        .arg(file)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start imsl launch --host")
}

/// Waits for a host's supervisor; its exit status and what it wrote to stderr.
fn finish(mut child: Child) -> (std::process::ExitStatus, String) {
    let stderr = child.stderr.take().expect("stderr");
    let err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut { stderr }, &mut s);
        s
    });
    let status = wait_with_watchdog(&mut child, WATCHDOG);
    (status, err.join().unwrap())
}

/// The outputs of the same run in one process (`--mode inproc`).
fn inproc(out: &Path, actions: u64) {
    let o = run_to_end(
        imsl()
            .args(["run", "--quiet", "--mode", "inproc", "--world", "room"])
            .args(["--max-actions", &actions.to_string(), "--out"])
            .arg(out),
        WATCHDOG,
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Processes whose command line names `needle`.
fn processes_with(needle: &str) -> Vec<u32> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == std::process::id() {
            continue;
        }
        if let Ok(cmdline) = std::fs::read(entry.path().join("cmdline"))
            && String::from_utf8_lossy(&cmdline).contains(needle)
        {
            found.push(pid);
        }
    }
    found
}

/// Waits until no process names `dir` on its command line, for at most `limit`.
fn wait_for_processes_gone(dir: &Path, limit: Duration) {
    let start = Instant::now();
    while !processes_with(&dir.display().to_string()).is_empty() {
        assert!(
            start.elapsed() < limit,
            "processes of {} left",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until the workstation's status (in `ws_dir`) names the link to the robot as down;
/// returns that status.
fn wait_for_link_down(ws_dir: &Path) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let status = status_of(ws_dir);
        if let Some(s) = &status
            && s["reason"]
                .as_str()
                .is_some_and(|r| r.contains("link to robot down"))
        {
            return s.clone();
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the workstation's status never named the link: {:?}",
            status.map(|s| s["reason"].clone())
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Nothing of run `name` is left: no process, no file of either host's domain or the run's.
fn assert_nothing_left(name: &str, dir: &Path) {
    wait_for_processes_gone(dir, Duration::from_secs(10));
    for domain in [
        name.to_string(),
        host_domain(name, "robot"),
        host_domain(name, "workstation"),
    ] {
        let files = leftover_files(&domain).expect("list leftovers");
        assert!(files.is_empty(), "{domain} left {files:?}");
    }
}

fn assert_same_outputs(a: &Path, b: &Path, actions: u64) {
    for file in ["trace.csv", "atg.json"] {
        let (x, y) = (read(&a.join(file)), read(&b.join(file)));
        assert!(
            x == y,
            "{file} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    let rows = read(&a.join("trace.csv")).lines().count();
    assert_eq!(rows as u64, actions + 1, "one row per action");
}

/// A lockstep run split over two hosts gives the outputs of the run in one process, and leaves
/// nothing behind.
#[test]
fn a_run_split_over_two_hosts_matches_the_inproc_run() {
    let tmp = TempDir::new("split");
    let name = run_name("split");
    let file = launch_file(tmp.path(), &name, free_port(), "", "");
    inproc(&tmp.path().join("inproc"), ACTIONS);
    // The hosts may start in either order; the robot first here.
    let robot = start_host(&file, "robot");
    let workstation = start_host(&file, "workstation");
    let (ws_status, ws_log) = finish(workstation);
    let (robot_status, robot_log) = finish(robot);
    assert!(ws_status.success(), "workstation: {ws_log}");
    assert!(robot_status.success(), "robot: {robot_log}");
    assert!(ws_log.contains("link to robot up"), "{ws_log}");
    assert!(robot_log.contains("host robot of run"), "{robot_log}");
    assert_same_outputs(&tmp.path().join("out"), &tmp.path().join("inproc"), ACTIONS);
    // The robot wrote no outputs of its own; each host kept its own run folder.
    assert!(tmp.path().join("out/.imsl-robot").is_dir());
    assert!(tmp.path().join("out/.imsl-workstation").is_dir());
    assert_nothing_left(&name, tmp.path());
}

/// The cycle the workstation's supervisor has seen, from its status.json.
fn status_of(dir: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("status.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// Waits until the supervisor whose folder is `dir` has seen cycle `k`.
fn wait_for_cycle(dir: &Path, k: u64) {
    let start = Instant::now();
    while status_of(dir)
        .and_then(|s| s["cycle"].as_u64())
        .unwrap_or(0)
        < k
    {
        assert!(
            start.elapsed() < WATCHDOG,
            "the run never reached cycle {k}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The robot's bridge, SIGKILLed mid-run, is restarted by the robot's supervisor; meanwhile the
/// workstation logs the link down and its health check names the link; the run then resumes
/// and ends with the outputs of the uninterrupted run.
#[test]
fn a_killed_bridge_is_restarted_and_the_run_resumes_identically() {
    let tmp = TempDir::new("linkfault");
    let name = run_name("linkfault");
    // Long enough that the bridge dies mid-run: the room runs a few hundred cycles a second.
    let actions = 600;
    let file = launch_file_of(tmp.path(), &name, free_port(), actions, "", "");
    // The bridge's restart waits long enough for the workstation's deadlines to pass.
    let text = read(&file).replace(
        "[health]",
        "[defaults]\nrestart = { policy = \"on-failure\", initial_backoff_ms = 1500 }\n\n[health]",
    );
    std::fs::write(&file, text).unwrap();
    inproc(&tmp.path().join("inproc"), actions);
    let workstation = start_host(&file, "workstation");
    let robot = start_host(&file, "robot");
    let ws_dir = tmp.path().join("out/.imsl-workstation");
    wait_for_cycle(&ws_dir, 20);
    let needle = format!("bridge\0{}\0--host\0robot", file.display());
    let bridges = processes_with(&needle);
    assert_eq!(bridges.len(), 1, "one robot bridge: {bridges:?}");
    signal(bridges[0], "KILL");
    // While the bridge is down, the workstation's status names the link.
    let s = wait_for_link_down(&ws_dir);
    assert_eq!(s_state(&s["links"], "robot"), Some("down".into()), "{s}");
    let (ws_status, ws_log) = finish(workstation);
    let (robot_status, robot_log) = finish(robot);
    assert!(ws_status.success(), "workstation: {ws_log}");
    assert!(robot_status.success(), "robot: {robot_log}");
    assert!(ws_log.contains("link to robot down"), "{ws_log}");
    assert!(
        robot_log.contains("bridge service was killed by signal 9"),
        "{robot_log}"
    );
    assert_same_outputs(&tmp.path().join("out"), &tmp.path().join("inproc"), actions);
    let summary: serde_json::Value =
        serde_json::from_str(&read(&tmp.path().join("out/summary.json"))).unwrap();
    assert_eq!(summary["actions"].as_u64(), Some(actions));
    assert_nothing_left(&name, tmp.path());
}

fn s_state(links: &serde_json::Value, peer: &str) -> Option<String> {
    links
        .as_array()?
        .iter()
        .find(|l| l["peer"] == peer)
        .and_then(|l| l["state"].as_str().map(str::to_string))
}

/// The robot's whole host dies (its supervisor SIGKILLed: its services and bridge follow it);
/// the workstation waits on the link; the robot's host started again resumes from its
/// checkpoints and the run ends with the outputs of the uninterrupted run.
#[test]
fn a_host_killed_and_started_again_resumes_from_its_checkpoints() {
    let tmp = TempDir::new("hostfault");
    let name = run_name("hostfault");
    let actions = 600;
    let file = launch_file_of(tmp.path(), &name, free_port(), actions, "", "");
    inproc(&tmp.path().join("inproc"), actions);
    let workstation = start_host(&file, "workstation");
    let mut robot = start_host(&file, "robot");
    let ws_dir = tmp.path().join("out/.imsl-workstation");
    wait_for_cycle(&ws_dir, 20);
    signal(robot.id(), "KILL");
    let _ = robot.wait();
    wait_for_processes_gone(&tmp.path().join("out/.imsl-robot"), WATCHDOG);
    // The workstation names the link while the robot is gone.
    wait_for_link_down(&ws_dir);
    let robot = start_host(&file, "robot");
    let (robot_status, robot_log) = finish(robot);
    let (ws_status, ws_log) = finish(workstation);
    assert!(ws_status.success(), "workstation: {ws_log}");
    assert!(robot_status.success(), "robot: {robot_log}");
    assert_same_outputs(&tmp.path().join("out"), &tmp.path().join("inproc"), actions);
    assert_nothing_left(&name, tmp.path());
}

/// A bridge that cannot open its link (its listening port is taken) ends its host's run with
/// one line and the configuration status instead of being restarted again and again.
#[test]
fn a_bridge_that_cannot_listen_ends_the_run_with_one_line() {
    let tmp = TempDir::new("busyport");
    let name = run_name("busyport");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a port");
    let port = taken.local_addr().expect("local address").port();
    let file = launch_file(tmp.path(), &name, port, "", "");
    let (status, log) = finish(start_host(&file, "robot"));
    assert_eq!(status.code(), Some(78), "{log}");
    assert!(log.contains("cannot open the session"), "{log}");
    assert!(!log.contains("restart 2 of"), "restarted: {log}");
    drop(taken);
    assert_nothing_left(&name, tmp.path());
}

/// `imsl swap` on a split run reaches the supervisor of the host that runs the service (the
/// robot's, for the actuator) and changes nothing in the result.
#[test]
fn a_driver_of_a_split_run_is_swapped_on_its_host() {
    let tmp = TempDir::new("splitswap");
    let name = run_name("splitswap");
    let actions = 600;
    let file = launch_file_of(tmp.path(), &name, free_port(), actions, "", "");
    // The learner is paused below for longer than the other tests' deadlines.
    let text = read(&file).replace("deadline_ms = 400", "deadline_ms = 20000");
    std::fs::write(&file, text).unwrap();
    inproc(&tmp.path().join("inproc"), actions);
    let workstation = start_host(&file, "workstation");
    let robot = start_host(&file, "robot");
    let ws_dir = tmp.path().join("out/.imsl-workstation");
    wait_for_cycle(&ws_dir, 20);
    // The learner paused, the run cannot end before the swap however fast the machine is.
    let learner = processes_with(&format!("node\0learner\0--dir\0{}", ws_dir.display()));
    assert_eq!(learner.len(), 1, "one learner: {learner:?}");
    signal(learner[0], "STOP");
    // The introspection commands see the topics of both hosts.
    let o = run_to_end(imsl().args(["topics", "--run", &name]), WATCHDOG);
    let topics = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{topics}");
    for host in ["robot", "workstation"] {
        assert!(topics.contains(&host_domain(&name, host)), "{topics}");
    }
    assert!(
        topics.contains(&format!("imsl/{name}/actuator_state")),
        "{topics}"
    );
    assert!(
        topics.contains(&format!("imsl/{name}/features")),
        "{topics}"
    );
    // Each host writes its status every 250 ms: the first may predate its link.
    let start = Instant::now();
    let status = loop {
        let o = run_to_end(imsl().args(["status", "--run", &name]), WATCHDOG);
        let status = String::from_utf8_lossy(&o.stdout).into_owned();
        let both = ["host robot, link to", "host workstation, link to"];
        if both.iter().all(|l| status.contains(l)) || start.elapsed() > Duration::from_secs(10) {
            break status;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        status.contains("host robot, link to workstation"),
        "{status}"
    );
    assert!(
        status.contains("host workstation, link to robot"),
        "{status}"
    );
    let o = run_to_end(
        imsl().args(["swap", "--run", &name, "actuator", "sim"]),
        WATCHDOG,
    );
    let said = String::from_utf8_lossy(&o.stdout).into_owned();
    signal(learner[0], "CONT");
    let (ws_status, ws_log) = finish(workstation);
    let (robot_status, robot_log) = finish(robot);
    assert!(
        o.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(said.contains("actuator: sim -> sim at cycle"), "{said}");
    assert!(ws_status.success(), "workstation: {ws_log}");
    assert!(robot_status.success(), "robot: {robot_log}");
    assert!(
        robot_log.contains("actuator: sim -> sim at cycle"),
        "{robot_log}"
    );
    assert_same_outputs(&tmp.path().join("out"), &tmp.path().join("inproc"), actions);
    assert_nothing_left(&name, tmp.path());
}
