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

/// A zenoh error's text without the source locations zenoh appends (` at /path/file.rs:12.`),
/// which say nothing to a user.
pub(crate) fn without_locations(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find(" at /") {
        out.push_str(&rest[..i]);
        let tail = &rest[i + 4..];
        let Some(j) = tail.find(".rs:") else {
            out.push_str(" at /");
            rest = &tail[1..];
            continue;
        };
        let after = &tail[j + 4..];
        let digits = after
            .find(|c: char| !c.is_ascii_digit())
            .unwrap_or(after.len());
        let after = &after[digits..];
        rest = after.strip_prefix('.').unwrap_or(after);
    }
    out.push_str(rest);
    out.trim_end().to_string()
}

#[cfg(test)]
mod tests {
    #[test]
    fn zenoh_source_locations_are_left_out() {
        let text = "Can not bind tcp/127.0.0.1:1: [Address already in use (os error 98) at \
                    /root/.cargo/x/tcp.rs:61.] at /root/.cargo/y/unicast.rs:338.";
        assert_eq!(
            super::without_locations(text),
            "Can not bind tcp/127.0.0.1:1: [Address already in use (os error 98)]"
        );
        assert_eq!(super::without_locations("plain"), "plain");
        assert_eq!(super::without_locations("see at /tmp/x"), "see at /tmp/x");
    }
}
