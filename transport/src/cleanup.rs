//! Removal of every iceoryx2 resource of a run, and the listing of what a run left on disk.

use super::{TransportError, domain_owns, run_config, run_prefix, split_domain};
use iceoryx2::prelude::*;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as StaticPattern;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Where POSIX shared memory lives on Linux.
const SHM_DIR: &str = "/dev/shm";
/// How long to wait for another process that is cleaning the same dead node.
const CLEANUP_WAIT: Duration = Duration::from_millis(500);

/// How long a run with no live node must have been left alone (no file of it changed) before
/// [`sweep_dead_runs`] removes it: a process that is creating the run's first node is not
/// mistaken for the remains of a dead one.
pub const SWEEP_GRACE: Duration = Duration::from_secs(2);

/// What [`cleanup_run`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes whose resources iceoryx2 removed.
    pub dead_nodes_removed: usize,
    /// Nodes of the run that are still alive (their resources are left alone).
    pub alive_nodes: usize,
    /// Services removed because no live node used them any more.
    pub services_removed: usize,
    /// Whether the run's global management segment (a node counter iceoryx2 keeps per prefix
    /// after every node is gone) was removed.
    pub global_segment_removed: bool,
    /// Files of the run that iceoryx2 left behind and the sweep removed.
    pub files_removed: Vec<PathBuf>,
}

/// Every file of run `run` (or of one host's domain of it) in `/dev/shm` and under the iceoryx2
/// root directory; a plain run's files never include its hosts' ([`super::domain_owns`]).
pub fn leftover_files(run: &str) -> Result<Vec<PathBuf>, TransportError> {
    let config = run_config(run)?;
    let root = PathBuf::from(config.global.root_path().to_string());
    let mut found = Vec::new();
    collect(Path::new(SHM_DIR), run, false, &mut found)?;
    collect(&root, run, true, &mut found)?;
    found.sort();
    Ok(found)
}

fn collect(
    dir: &Path,
    domain: &str,
    recurse: bool,
    found: &mut Vec<PathBuf>,
) -> Result<(), TransportError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(source) => {
            return Err(TransportError::Io {
                op: format!("listing {}", dir.display()),
                source,
            });
        }
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
        let name = entry.file_name().to_string_lossy().into_owned();
        if domain_owns(domain, &name) {
            found.push(path);
        } else if is_dir && recurse && !name.starts_with(&run_prefix(domain)) {
            collect(&path, domain, recurse, found)?;
        }
    }
    Ok(())
}

/// Removes every iceoryx2 resource of run `run`: the stale resources of its dead nodes, then,
/// if no node of the run is alive any more, its remaining services and any file of the run
/// still in `/dev/shm` or under `/tmp/iceoryx2`. With live nodes only the dead ones are cleaned.
pub fn cleanup_run(run: &str) -> Result<CleanupReport, TransportError> {
    split_domain(run)?;
    let config = run_config(run)?;
    let mut report = CleanupReport::default();

    let mut dead = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => report.alive_nodes += 1,
            NodeState::Dead(view) => dead.push(view),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::ice("node listing", format!("run {run}"), e))?;
    for view in dead {
        if view.blocking_remove_stale_resources(CLEANUP_WAIT).is_ok() {
            report.dead_nodes_removed += 1;
        }
    }
    if report.alive_nodes > 0 {
        return Ok(report);
    }

    // No process of the run is alive: services nobody can use any more go too.
    let mut services = Vec::new();
    ipc::Service::list(&config, |details| {
        let alive = details
            .dynamic_details
            .as_ref()
            .is_some_and(|d| d.nodes.iter().any(|n| matches!(n, NodeState::Alive(_))));
        let pattern = match details.static_details.messaging_pattern() {
            StaticPattern::PublishSubscribe(_) => Some(MessagingPattern::PublishSubscribe),
            StaticPattern::Event(_) => Some(MessagingPattern::Event),
            StaticPattern::RequestResponse(_) => Some(MessagingPattern::RequestResponse),
            StaticPattern::Blackboard(_) => Some(MessagingPattern::Blackboard),
            _ => None,
        };
        if let (false, Some(pattern)) = (alive, pattern) {
            services.push((*details.static_details.name(), pattern));
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::ice("service listing", format!("run {run}"), e))?;
    if !services.is_empty() {
        let node = NodeBuilder::new()
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| TransportError::ice("node creation", format!("run {run}"), e))?;
        for (name, pattern) in services {
            // SAFETY: no node of the run is alive, so no process uses the service.
            if let Ok(true) = unsafe { node.force_remove_service(&name, pattern) } {
                report.services_removed += 1;
            }
        }
    }

    // The per-domain node counter outlives every node by design; the run's domain is done.
    // SAFETY: no node of the run is alive.
    if let Ok(true) =
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }
    {
        report.global_segment_removed = true;
    }

    // Anything iceoryx2 still left (normally nothing) is swept by the run's file prefix.
    for path in leftover_files(run)? {
        let removed = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        match removed {
            Ok(()) => report.files_removed.push(path),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => {
                return Err(TransportError::Io {
                    op: format!("removing {}", path.display()),
                    source,
                });
            }
        }
    }
    Ok(report)
}

/// Whether every node of run `run` is dead (a run with no node at all counts as dead): a node
/// iceoryx2 cannot read yet, or one being created, counts as alive.
pub fn run_has_no_live_node(run: &str) -> Result<bool, TransportError> {
    let config = run_config(run)?;
    let mut alive = false;
    Node::<ipc::Service>::list(&config, |state| {
        if matches!(state, NodeState::Dead(_)) {
            CallbackProgression::Continue
        } else {
            alive = true;
            CallbackProgression::Stop
        }
    })
    .map_err(|e| TransportError::ice("node listing", format!("run {run}"), e))?;
    Ok(!alive)
}

/// Whether run `run` is dead: none of its nodes lives and none of its files changed for
/// `grace`.
pub fn run_is_dead(run: &str, grace: Duration) -> Result<bool, TransportError> {
    if !run_has_no_live_node(run)? {
        return Ok(false);
    }
    let now = std::time::SystemTime::now();
    for path in leftover_files(run)? {
        // A file that vanished meanwhile belongs to a process that is cleaning up right now.
        let Ok(modified) = std::fs::symlink_metadata(&path).and_then(|m| m.modified()) else {
            return Ok(false);
        };
        if now.duration_since(modified).unwrap_or_default() < grace {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Removes what every dead run on this machine left ([`run_is_dead`] with [`SWEEP_GRACE`]),
/// except the runs `keep` says are alive by other means; returns each swept run with what its
/// cleanup did. Runs with a live node are not touched. Each host's domain of a split run is a
/// run of its own here: one dead host is swept while its peer lives on.
pub fn sweep_dead_runs(
    keep: &dyn Fn(&str) -> bool,
) -> Vec<(String, Result<CleanupReport, TransportError>)> {
    let mut swept = Vec::new();
    for run in super::find_runs() {
        if keep(&run) || !matches!(run_is_dead(&run, SWEEP_GRACE), Ok(true)) {
            continue;
        }
        let report = cleanup_run(&run);
        swept.push((run, report));
    }
    swept
}
