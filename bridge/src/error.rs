//! Why a bridge stopped.

/// Why a bridge stopped.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Transport(#[from] imsl_transport::TransportError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("bridge configuration: {0}")]
    Config(String),
    #[error("malformed message on the link: {0}")]
    Malformed(String),
}

impl BridgeError {
    pub(crate) fn zenoh(what: &str, e: impl std::fmt::Display) -> BridgeError {
        BridgeError::Zenoh(format!("{what}: {e}"))
    }

    /// Whether a termination signal ended the bridge.
    pub fn is_interrupted(&self) -> bool {
        matches!(self, BridgeError::Transport(e) if e.is_interrupted())
    }
}
