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
    /// zenoh refused to open the session: an endpoint that cannot be bound, TLS files that do
    /// not load. Starting again cannot help.
    #[error("zenoh cannot open the session: {0}")]
    Session(String),
    #[error("malformed message on the link: {0}")]
    Malformed(String),
    #[error("bridge thread: {0}")]
    Thread(String),
}

impl BridgeError {
    pub(crate) fn zenoh(what: &str, e: impl std::fmt::Display) -> BridgeError {
        BridgeError::Zenoh(format!("{what}: {e}"))
    }

    /// Whether the bridge's configuration stopped it: starting it again cannot help.
    pub fn is_config(&self) -> bool {
        matches!(self, BridgeError::Config(_) | BridgeError::Session(_))
    }

    /// Whether a termination signal ended the bridge.
    pub fn is_interrupted(&self) -> bool {
        matches!(self, BridgeError::Transport(e) if e.is_interrupted())
    }
}
