//! Removing what dead runs left on this machine: their iceoryx2 files in `/dev/shm` and
//! `/tmp/iceoryx2` and their entries in the run registry. A run is dead when none of its
//! processes lives (and, for a supervised run, its supervisor is gone). Every `imsl` command
//! sweeps dead runs before it starts ([`sweep`]); `imsl clean` does it on demand and says
//! what it removed.

use crate::run::status::{self, Registered};
use anyhow::Result;
use imsl_transport::{CleanupReport, TransportError, sweep_dead_runs};
use std::process::ExitCode;

/// What the sweep removed of one dead run.
#[derive(Debug)]
pub struct Swept {
    pub run: String,
    /// Its iceoryx2 cleanup (absent for a registry entry whose run left no files).
    pub cleanup: Option<Result<CleanupReport, TransportError>>,
    /// Whether a stale registry entry (its supervisor dead) was removed.
    pub unregistered: bool,
}

/// Removes the files of every dead run, and the registry entries of dead supervisors; runs
/// whose supervisor or any process lives are left alone.
pub fn sweep() -> Vec<Swept> {
    let registered = status::registered_runs();
    let supervised_alive = |run: &str| registered.iter().any(|r| r.run == run && r.alive());
    let mut swept: Vec<Swept> = sweep_dead_runs(&supervised_alive)
        .into_iter()
        .map(|(run, cleanup)| Swept {
            run,
            cleanup: Some(cleanup),
            unregistered: false,
        })
        .collect();
    for Registered { run, .. } in registered.iter().filter(|r| !r.alive()) {
        status::unregister(run);
        match swept.iter_mut().find(|s| &s.run == run) {
            Some(s) => s.unregistered = true,
            None => swept.push(Swept {
                run: run.clone(),
                cleanup: None,
                unregistered: true,
            }),
        }
    }
    swept.sort_by(|a, b| a.run.cmp(&b.run));
    swept
}

/// One line saying what the sweep removed of a run.
pub fn describe(s: &Swept) -> String {
    let mut parts = Vec::new();
    match &s.cleanup {
        Some(Ok(r)) => {
            let files = r.files_removed.len();
            parts.push(format!(
                "{} dead node{}, {} service{}, {} file{}{}",
                r.dead_nodes_removed,
                plural(r.dead_nodes_removed),
                r.services_removed,
                plural(r.services_removed),
                files,
                plural(files),
                if r.global_segment_removed {
                    " and its management segment"
                } else {
                    ""
                }
            ));
        }
        Some(Err(e)) => parts.push(format!("cleanup failed: {e}")),
        None => {}
    }
    if s.unregistered {
        parts.push("its registry entry (supervisor gone)".into());
    }
    format!("run {}: removed {}", s.run, parts.join("; "))
}

fn plural(n: usize) -> &'static str {
    if n == 1 { "" } else { "s" }
}

/// `imsl clean`.
pub fn clean() -> Result<ExitCode> {
    imsl_transport::quiet_iceoryx2_logs();
    let swept = sweep();
    if swept.is_empty() {
        println!("nothing to clean: no dead imsl run left files on this machine");
    }
    let mut failed = false;
    for s in &swept {
        failed |= matches!(s.cleanup, Some(Err(_)));
        println!("{}", describe(s));
    }
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
