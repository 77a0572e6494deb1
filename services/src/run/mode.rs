//! How a run executes its five stages: as five processes or in one.

/// How the five stages are executed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Five OS processes over iceoryx2 shared memory, in lockstep.
    Processes,
    /// All five stages in one process (fast experiment sweeps).
    Inproc,
}

impl Mode {
    /// The name used in `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Processes => "processes",
            Mode::Inproc => "inproc",
        }
    }
}
