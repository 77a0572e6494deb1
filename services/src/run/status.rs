//! The status of a supervised run: what the supervisor writes to `status.json` in the run folder
//! (atomically replaced several times a second) and `imsl status` reads, the registry that maps
//! a run name to its run folder while the supervisor lives, and the start records each service
//! keeps in the run folder (`<service>.starts`), from which a run's restarts are counted with
//! or without a supervisor.

use crate::run::service::Service;
use anyhow::{Context, Result};
use imsl_common::snapshot::{Durability, write_replace};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The status file inside a run folder.
pub const STATUS_FILE: &str = "status.json";

/// One service of a supervised run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ServiceStatus {
    pub service: String,
    /// Process id while it runs.
    pub pid: Option<u32>,
    /// `starting`, `running`, `restarting`, `stalled`, `swapping` (its driver is being
    /// replaced), `finished` or `failed`.
    pub state: String,
    pub restarts: u32,
    /// How its last process ended (`exited with status 1`, `was killed by signal 9`).
    pub last_exit: Option<String>,
    /// `never` or `on-failure`.
    pub restart_policy: String,
    pub affinity: Option<Vec<usize>>,
    /// `fifo:20` as in `--sched`.
    pub scheduling: Option<String>,
    /// The driver of a camera or actuator now (after any `imsl swap`).
    #[serde(default)]
    pub driver: Option<String>,
}

/// One topic of a supervised run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TopicStatus {
    pub topic: String,
    pub deadline_ms: u64,
    /// Milliseconds since its last message (`None`: none yet).
    pub last_ms_ago: Option<u64>,
    /// Deadlines missed so far.
    pub misses: u64,
    /// Whether it is past its deadline right now.
    pub stalled: bool,
}

/// The one-line error a service left when it stopped the run by exiting with `EXIT_CONFIG` (a
/// replay divergence, the end of a recording, a placement that is not permitted).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FatalStatus {
    pub service: String,
    pub message: String,
}

/// A supervised run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunStatus {
    pub run: String,
    /// `running`, `stalled` (some topic past its deadline), `done`, `interrupted`, `failed`.
    pub state: String,
    /// Why the run is stalled or failed, if it is.
    pub reason: Option<String>,
    /// The error of the service that stopped the run, if one did (absent in older files).
    #[serde(default)]
    pub fatal: Option<FatalStatus>,
    pub supervisor_pid: u32,
    pub started_unix_ms: u64,
    pub updated_unix_ms: u64,
    /// Cycles the monitor has seen (the next cycle's `k`).
    pub cycle: u64,
    pub aspects: u32,
    pub m1: f64,
    pub habituated_or_done: bool,
    pub restarts: u64,
    pub services: Vec<ServiceStatus>,
    pub topics: Vec<TopicStatus>,
    /// The host of a split run this supervisor runs (absent on one host).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host: Option<String>,
    /// A split run's zenoh links to the other hosts, as this host's bridge sees them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub links: Vec<LinkStatus>,
    /// The drivers swapped so far (`imsl swap`), in order (absent in older files).
    #[serde(default)]
    pub swaps: Vec<crate::run::swap::SwapRecord>,
}

/// One zenoh link of a split run's host to a peer host.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStatus {
    pub peer: String,
    /// `up` or `down`.
    pub state: String,
    pub changed_unix_ms: u64,
}

/// Milliseconds since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// Replaces `dir/status.json` with `status` (readers never see a partial file).
pub fn write_status(dir: &Path, status: &RunStatus) -> Result<()> {
    let text = serde_json::to_string_pretty(status).context("encoding the status")?;
    let path = dir.join(STATUS_FILE);
    write_replace(&path, text.as_bytes(), Durability::Process)
        .with_context(|| format!("writing {}", path.display()))
}

/// Reads `dir/status.json`.
pub fn read_status(dir: &Path) -> Result<RunStatus> {
    let path = dir.join(STATUS_FILE);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// The folder of the run registry (`$TMPDIR/imsl-runs`).
pub fn registry_dir() -> PathBuf {
    std::env::temp_dir().join("imsl-runs")
}

/// Records that run `run` keeps its run folder at `dir` (absolute) and is supervised by this
/// process (the entry's first line is the folder, its second the supervisor's pid).
pub fn register(run: &str, dir: &Path) -> Result<()> {
    let reg = registry_dir();
    std::fs::create_dir_all(&reg).with_context(|| format!("creating {}", reg.display()))?;
    let dir = std::path::absolute(dir).with_context(|| format!("resolving {}", dir.display()))?;
    let text = format!("{}\n{}\n", dir.display(), std::process::id());
    write_replace(&reg.join(run), text.as_bytes(), Durability::Process)
        .with_context(|| format!("registering run {run}"))
}

/// Removes the registry entry of run `run`.
pub fn unregister(run: &str) {
    let _ = std::fs::remove_file(registry_dir().join(run));
}

/// A run's entry in the registry.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Registered {
    pub run: String,
    pub dir: PathBuf,
    /// The supervisor's pid (absent in entries of older versions).
    pub supervisor: Option<u32>,
}

impl Registered {
    /// Whether its supervisor lives, by the entry's pid or else by the status file's (an
    /// entry with neither is taken as alive: its supervisor may not have written one yet).
    pub fn alive(&self) -> bool {
        match self
            .supervisor
            .or_else(|| read_status(&self.dir).ok().map(|s| s.supervisor_pid))
        {
            Some(pid) => pid_alive(pid),
            None => true,
        }
    }
}

/// The registry entry of run `run`, if any.
pub fn registered(run: &str) -> Option<Registered> {
    let text = std::fs::read_to_string(registry_dir().join(run)).ok()?;
    let mut lines = text.lines();
    let dir = PathBuf::from(lines.next()?.trim());
    let supervisor = lines.next().and_then(|l| l.trim().parse().ok());
    Some(Registered {
        run: run.to_string(),
        dir,
        supervisor,
    })
}

/// The run folder registered for run `run`, if any.
pub fn registered_dir(run: &str) -> Option<PathBuf> {
    registered(run).map(|r| r.dir)
}

/// Every entry of the registry, sorted by run name.
pub fn registered_runs() -> Vec<Registered> {
    let Ok(entries) = std::fs::read_dir(registry_dir()) else {
        return Vec::new();
    };
    let mut runs: Vec<Registered> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            // Skips the temporary files of an entry being replaced (`.NAME.tmpPID`).
            if name.starts_with('.') {
                return None;
            }
            imsl_transport::split_domain(&name).ok()?;
            registered(&name)
        })
        .collect();
    runs.sort_by(|a, b| a.run.cmp(&b.run));
    runs
}

/// Whether process `pid` exists.
pub fn pid_alive(pid: u32) -> bool {
    Path::new("/proc").join(pid.to_string()).exists()
}

/// What a service records in its run folder each time one of its processes starts and when
/// one ends cleanly (`<service>.starts`, replaced atomically).
///
/// A restart is a start that follows a process of the service which did not end cleanly
/// (killed, crashed, failed, or stopped for not producing): what a supervisor, systemd's
/// `Restart=on-failure` or a person does after a failure. A start after a clean end (the run
/// finished, or SIGTERM stopped the service after its state was saved) is no restart, so a
/// deployed set that is stopped and started again, or rebooted into, counts none. This is the
/// supervisor's own rule: it restarts only failed services.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StartRecord {
    /// Processes of the service started with this run folder.
    pub starts: u64,
    /// Starts that followed a process which did not end cleanly.
    pub restarts: u64,
    /// Whether the latest process is running, or ended without a clean stop.
    pub running: bool,
}

/// The start record of `service` in run folder `dir`.
pub fn starts_file(dir: &Path, service: Service) -> PathBuf {
    dir.join(format!("{}.starts", service.name()))
}

/// Reads the start record of `service` (an empty record if the service never started here).
pub fn read_starts(dir: &Path, service: Service) -> Result<StartRecord> {
    let path = starts_file(dir, service);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(StartRecord::default()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    serde_json::from_str(&text).with_context(|| {
        format!(
            "parsing {}: expected a start record {{\"starts\", \"restarts\", \"running\"}}",
            path.display()
        )
    })
}

fn write_starts(dir: &Path, service: Service, record: &StartRecord) -> Result<()> {
    let path = starts_file(dir, service);
    let text = serde_json::to_string(record).context("encoding a start record")?;
    write_replace(&path, text.as_bytes(), Durability::Process)
        .with_context(|| format!("writing {}", path.display()))
}

/// Records that a process of `service` starts; counts a restart if the previous one did not
/// end cleanly. Returns the new record and whether this start is a restart.
pub fn record_start(dir: &Path, service: Service) -> Result<(StartRecord, bool)> {
    let mut record = read_starts(dir, service)?;
    let restart = record.starts > 0 && record.running;
    if restart {
        record.restarts += 1;
    }
    record.starts += 1;
    record.running = true;
    write_starts(dir, service, &record)?;
    Ok((record, restart))
}

/// Records that the process of `service` ends cleanly (its state is saved).
pub fn record_clean_stop(dir: &Path, service: Service) -> Result<()> {
    let mut record = read_starts(dir, service)?;
    record.running = false;
    write_starts(dir, service, &record)
}

/// The restarts of the run in folder `dir`: those of its five services, summed.
pub fn run_restarts(dir: &Path) -> Result<u64> {
    Service::ALL
        .iter()
        .try_fold(0, |sum, &s| Ok(sum + read_starts(dir, s)?.restarts))
}

/// The exit status of a service that cannot run with the configuration it was given (a
/// required real-time priority that is not permitted, a replay that diverged): supervisors do
/// not restart it (`RestartPreventExitStatus=` in the systemd units), since a restart would fail
/// the same way.
pub const EXIT_CONFIG: u8 = 78;

/// The file in a run folder where `service` leaves the error it exits with as a configuration
/// error ([`EXIT_CONFIG`]), for its supervisor to report.
pub fn fatal_file(dir: &Path, service: Service) -> PathBuf {
    dir.join(format!("{}.fatal", service.name()))
}

/// Writes `message` (one line) to `service`'s [`fatal_file`]; the exit status says the rest
/// if the folder is not writable.
pub fn write_fatal(dir: &Path, service: Service, message: &str) {
    let line = message.replace('\n', " ");
    let _ = std::fs::write(fatal_file(dir, service), format!("{line}\n"));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_status() -> RunStatus {
        RunStatus {
            run: "r".into(),
            state: "running".into(),
            reason: None,
            fatal: None,
            supervisor_pid: 1,
            started_unix_ms: 2,
            updated_unix_ms: 3,
            cycle: 4,
            aspects: 5,
            m1: 0.5,
            habituated_or_done: false,
            restarts: 6,
            services: vec![ServiceStatus {
                service: "camera".into(),
                pid: Some(7),
                state: "running".into(),
                restarts: 0,
                last_exit: None,
                restart_policy: "on-failure".into(),
                affinity: Some(vec![0]),
                scheduling: None,
                driver: Some("sim".into()),
            }],
            topics: vec![TopicStatus {
                topic: "frame".into(),
                deadline_ms: 100,
                last_ms_ago: Some(3),
                misses: 1,
                stalled: false,
            }],
            host: None,
            links: Vec::new(),
            swaps: Vec::new(),
        }
    }

    #[test]
    fn status_round_trips_through_its_file() {
        let dir = std::env::temp_dir().join(format!("imsl-status-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let status = sample_status();
        write_status(&dir, &status).unwrap();
        assert_eq!(read_status(&dir).unwrap(), status);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_fatal_error_of_a_service_is_serialized() {
        let mut status = sample_status();
        status.state = "failed".into();
        status.fatal = Some(FatalStatus {
            service: "camera".into(),
            message: "replay diverged at cycle 3".into(),
        });
        let text = serde_json::to_string(&status).unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(value["fatal"]["service"], "camera");
        assert_eq!(value["fatal"]["message"], "replay diverged at cycle 3");
        assert_eq!(serde_json::from_str::<RunStatus>(&text).unwrap(), status);
    }

    #[test]
    fn a_run_without_a_fatal_error_has_none_also_in_older_files() {
        let status = sample_status();
        let mut value = serde_json::to_value(&status).unwrap();
        assert!(value["fatal"].is_null());
        value.as_object_mut().unwrap().remove("fatal");
        assert_eq!(serde_json::from_value::<RunStatus>(value).unwrap(), status);
    }

    #[test]
    fn only_a_start_after_an_unclean_end_is_a_restart() {
        let dir = std::env::temp_dir().join(format!("imsl-starts-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cam = Service::Camera;
        assert_eq!(read_starts(&dir, cam).unwrap(), StartRecord::default());
        assert_eq!(run_restarts(&dir).unwrap(), 0);
        // First start, then killed (no clean stop) and started again: one restart.
        assert_eq!(
            record_start(&dir, cam).unwrap(),
            (
                StartRecord {
                    starts: 1,
                    restarts: 0,
                    running: true
                },
                false
            )
        );
        let (r, restart) = record_start(&dir, cam).unwrap();
        assert_eq!(
            (r.starts, r.restarts, r.running, restart),
            (2, 1, true, true)
        );
        // Stopped cleanly and started again (systemctl restart, a reboot): no restart.
        record_clean_stop(&dir, cam).unwrap();
        assert!(!read_starts(&dir, cam).unwrap().running);
        let (r, restart) = record_start(&dir, cam).unwrap();
        assert_eq!((r.starts, r.restarts, restart), (3, 1, false));
        // Restarts of several services add up.
        record_start(&dir, Service::Learner).unwrap();
        record_start(&dir, Service::Learner).unwrap();
        record_start(&dir, Service::Learner).unwrap();
        assert_eq!(run_restarts(&dir).unwrap(), 3);
        // A damaged record is an error naming the file.
        std::fs::write(starts_file(&dir, cam), "{").unwrap();
        let e = format!("{:#}", run_restarts(&dir).unwrap_err());
        assert!(e.contains("camera.starts"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
