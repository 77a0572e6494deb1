//! The checkpoints of the stateful services in the run folder: aspect inference, learner and
//! actuator save their state after every cycle and resume from it when restarted.

use anyhow::{Context, Result};
use imsl_common::pipeline::{AspectState, LearnerState};
use imsl_common::snapshot::{self, SlotFile};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// Checkpoint files inside a run folder.
pub const ASPECTS_CHECKPOINT: &str = "aspects.ckpt";
pub const LEARNER_CHECKPOINT: &str = "learner.ckpt";
pub const ACTUATOR_CHECKPOINT: &str = "actuator.ckpt";

pub const ASPECTS_KIND: &str = "aspect-stage";
pub const LEARNER_KIND: &str = "learner-stage";
pub const ACTUATOR_KIND: &str = "actuator-stage";

/// Loads a checkpoint if the file exists.
pub fn load_checkpoint<T: DeserializeOwned>(path: &Path, kind: &str) -> Result<Option<T>> {
    if !path.exists() {
        return Ok(None);
    }
    snapshot::load(path, kind)
        .map(Some)
        .with_context(|| format!("resuming from {}", path.display()))
}

/// The per-cycle checkpoint writer of a stage: a [`SlotFile`] at `path`, so a checkpoint costs
/// one write into the page cache on the control loop's critical path. It survives the process
/// being killed, not a power loss; the final state is written durably by the supervisor.
pub fn saver<T: Serialize>(
    path: PathBuf,
    kind: &'static str,
) -> Result<impl FnMut(&T) -> Result<(), String>> {
    let mut slots = SlotFile::open(&path, 4096)
        .with_context(|| format!("opening the checkpoint {}", path.display()))?;
    Ok(move |value: &T| {
        let bytes = snapshot::encode(kind, value).map_err(|e| e.to_string())?;
        slots.write(&bytes).map_err(|e| e.to_string())
    })
}

/// The learner checkpoint of a run folder, if any.
pub fn learner_checkpoint(dir: &Path) -> Result<Option<LearnerState>> {
    load_checkpoint(&dir.join(LEARNER_CHECKPOINT), LEARNER_KIND)
}

/// The aspect-inference checkpoint of a run folder, if any.
pub fn aspects_checkpoint(dir: &Path) -> Result<Option<AspectState>> {
    load_checkpoint(&dir.join(ASPECTS_CHECKPOINT), ASPECTS_KIND)
}
