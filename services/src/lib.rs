//! The imsl process set: the five services as thin shells over `imsl-common`, their iceoryx2
//! transport, and the `imsl` command line.

pub mod affinity;
pub mod cli;
pub mod clock;
pub mod commands;
pub mod config;
pub mod deploy;
pub mod devsim_kinect;
pub mod experiment;
#[cfg(test)]
mod fault_tests;
pub mod finish;
pub mod freerun;
pub mod health;
pub mod import;
pub mod inproc;
pub mod introspect;
pub mod introspect_latency;
pub mod launch;
pub mod monitor;
pub mod node;
pub mod node_outputs;
pub mod observe;
pub mod outputs;
pub mod placement;
pub mod plot;
pub mod ports;
pub mod record;
pub mod replay;
pub mod sd_notify;
pub mod service;
pub mod status;
pub mod supervisor;
pub mod timing;
pub mod transport;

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
