//! The transport's error type.

use std::fmt::Debug;

/// Everything that can go wrong in the transport.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A run name that cannot name iceoryx2 resources.
    #[error("invalid run name {run:?}: expected {expected}")]
    InvalidRun { run: String, expected: &'static str },
    /// A host name that cannot name a host's domain.
    #[error("invalid host name {host:?}: expected {expected}")]
    InvalidHost {
        host: String,
        expected: &'static str,
    },
    /// A node name iceoryx2 does not accept.
    #[error("invalid node name {name:?}: expected {expected}")]
    InvalidNodeName {
        name: String,
        expected: &'static str,
    },
    /// SIGINT or SIGTERM was received: the process should exit cleanly.
    #[error("interrupted by a termination signal (SIGINT or SIGTERM)")]
    Interrupted,
    /// A frame loan larger than the publisher was created for.
    #[error(
        "frame payload of {len} bytes exceeds the {max} bytes this frame publisher was created for"
    )]
    FrameTooLarge { len: usize, max: usize },
    /// A frame whose payload length does not match the layout its header describes.
    #[error(
        "malformed frame on {service}: header says {width}x{height} ({expected} payload bytes) but the payload has {got} bytes"
    )]
    MalformedFrame {
        service: String,
        width: u32,
        height: u32,
        expected: String,
        got: usize,
    },
    /// An iceoryx2 call failed.
    #[error("iceoryx2 {op} failed for {target}: {detail}")]
    Iceoryx {
        op: &'static str,
        target: String,
        detail: String,
    },
    /// A system call or file operation failed.
    #[error("{op} failed: {source}")]
    Io {
        op: String,
        #[source]
        source: std::io::Error,
    },
}

impl TransportError {
    /// Whether this is [`TransportError::Interrupted`].
    pub fn is_interrupted(&self) -> bool {
        matches!(self, TransportError::Interrupted)
    }

    /// Wraps an iceoryx2 error; a shorthand for `map_err`.
    pub fn ice(op: &'static str, target: impl Into<String>, err: impl Debug) -> Self {
        TransportError::Iceoryx {
            op,
            target: target.into(),
            detail: format!("{err:?}"),
        }
    }
}
