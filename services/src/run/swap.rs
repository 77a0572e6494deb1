//! A driver swap in a live run (`imsl swap --run NAME SERVICE DRIVER`): what the command asks
//! the run's supervisor and what it answers (one JSON line each way over the supervisor's
//! control socket), the record of a swap kept in `status.json` and `summary.json`, and the stop
//! record a camera or actuator process leaves in the run folder when it ends cleanly
//! (`<service>.stopped`: the last cycle it published), from which the supervisor knows the
//! cycle the new driver takes over at.

use crate::run::service::Service;
use anyhow::{Context, Result};
use imsl_common::snapshot::{Durability, write_replace};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What `imsl swap` asks the supervisor of a run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SwapRequest {
    /// `camera` or `actuator`.
    pub service: String,
    /// The new driver, as `--camera` or `--actuator` take it (a replay path made absolute).
    pub driver: String,
}

/// What the supervisor answers: the swap made, or why it was refused (the run untouched).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SwapReply {
    Swapped(SwapRecord),
    Refused { error: String },
}

/// One swap of a driver in a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SwapRecord {
    pub service: String,
    /// The driver before and after the swap.
    pub from: String,
    pub to: String,
    /// The first cycle the new driver serves (its first frame, or the first pose it reports).
    pub cycle: u64,
    pub unix_ms: u64,
}

impl SwapRecord {
    /// The swap as one line: `camera: sim -> replay:rec.mcap at cycle 20`.
    pub fn line(&self) -> String {
        format!(
            "{}: {} -> {} at cycle {}",
            self.service, self.from, self.to, self.cycle
        )
    }
}

/// The abstract Unix socket name of the control channel of run `run` supervised by process
/// `pid`. Abstract: no file, so nothing of it outlives the supervisor, even killed.
pub fn control_socket_name(run: &str, pid: u32) -> String {
    format!("imsl/{run}/control/{pid}")
}

/// How a camera or actuator process ended cleanly: the last cycle it published and whether
/// it ended because the run finished (the `DONE` marker passed through it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StopRecord {
    pub last_k: Option<u64>,
    pub done: bool,
}

/// The stop record of `service` in run folder `dir`.
pub fn stop_file(dir: &Path, service: Service) -> PathBuf {
    dir.join(format!("{}.stopped", service.name()))
}

/// Records how the process of `service` ended cleanly.
pub fn write_stop(dir: &Path, service: Service, record: &StopRecord) -> Result<()> {
    let path = stop_file(dir, service);
    let text = serde_json::to_string(record).context("encoding a stop record")?;
    write_replace(&path, text.as_bytes(), Durability::Process)
        .with_context(|| format!("writing {}", path.display()))
}

/// Takes (reads and removes) the stop record of `service`: `None` if its last process left
/// none (it was killed, or never published).
pub fn take_stop(dir: &Path, service: Service) -> Option<StopRecord> {
    let path = stop_file(dir, service);
    let text = std::fs::read_to_string(&path).ok()?;
    let _ = std::fs::remove_file(&path);
    serde_json::from_str(&text).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replies_and_records_round_trip_and_read_as_one_line() {
        let record = SwapRecord {
            service: "camera".into(),
            from: "sim".into(),
            to: "replay:/r.mcap".into(),
            cycle: 20,
            unix_ms: 1,
        };
        assert_eq!(record.line(), "camera: sim -> replay:/r.mcap at cycle 20");
        for reply in [
            SwapReply::Swapped(record),
            SwapReply::Refused { error: "no".into() },
        ] {
            let text = serde_json::to_string(&reply).unwrap();
            assert!(!text.contains('\n'));
            assert_eq!(serde_json::from_str::<SwapReply>(&text).unwrap(), reply);
        }
    }

    #[test]
    fn a_stop_record_is_taken_once() {
        let dir = std::env::temp_dir().join(format!("imsl-stop-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(take_stop(&dir, Service::Camera), None);
        let r = StopRecord {
            last_k: Some(7),
            done: false,
        };
        write_stop(&dir, Service::Camera, &r).unwrap();
        assert_eq!(take_stop(&dir, Service::Camera), Some(r));
        assert_eq!(take_stop(&dir, Service::Camera), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
