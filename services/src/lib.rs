//! The imsl process set: the five services as thin shells over `imsl-common`, and the `imsl`
//! command line, grouped in folders by role. Their transport is the `imsl-transport` crate.

pub mod cli;
pub mod experiment;
pub mod introspect;
pub mod node;
pub mod report;
pub mod run;
pub mod supervise;
pub mod tools;

/// An error and its causes on one line, as `{:#}` prints them but without a cause that an
/// outer message already quotes (`file: No such file (os error 2)` is not followed by the
/// `io::Error` it wraps a second time).
pub fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line.replace('\n', " ")
}

#[cfg(test)]
mod error_line_tests {
    use super::error_line;
    use anyhow::Context;

    #[test]
    fn a_quoted_cause_is_not_repeated() {
        let io = std::io::Error::from_raw_os_error(21);
        let e = Err::<(), _>(imsl_hw::mcap_io::RecordingError::Io {
            path: "x.mcap".into(),
            source: io,
        })
        .context("--camera replay:x.mcap")
        .unwrap_err();
        assert_eq!(
            error_line(&e),
            "--camera replay:x.mcap: x.mcap: Is a directory (os error 21)"
        );
        let plain = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_line(&plain), "outer: inner");
    }
}
