//! What a bridge runs with: its run, host and iceoryx2 domain, the topics it carries each way,
//! and its zenoh link (endpoints, TLS files, user and password), turned into a zenoh
//! configuration that never scouts: multicast and gossip are off, so a bridge meets only the
//! endpoints it is given.

use crate::codec::Compress;
use crate::error::BridgeError;
use imsl_common::msg::Topic;
use std::path::PathBuf;

/// The TLS files of a link: the certificate authority both ends trust, and this end's
/// certificate and private key (PEM). Both ends present their certificate (mutual TLS).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// A host's zenoh link.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LinkConfig {
    /// Endpoints this host listens on (`tcp/127.0.0.1:7447`, `tls/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Endpoints of peers this host connects to.
    pub connect: Vec<String>,
    pub tls: Option<TlsFiles>,
    /// zenoh user/password authentication: both ends present these and accept only them.
    pub user: Option<String>,
    pub password: Option<String>,
}

/// Whether an endpoint's address is a loopback one (`127.0.0.0/8`, `::1`, `localhost`).
pub fn is_loopback(endpoint: &str) -> bool {
    let Some((_, rest)) = endpoint.split_once('/') else {
        return false;
    };
    let address = rest.split(['#', '?']).next().unwrap_or("");
    let host = match address.rsplit_once(':') {
        Some((host, _port)) => host,
        None => address,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host == "localhost" {
        return true;
    }
    host.parse::<std::net::IpAddr>()
        .is_ok_and(|ip| ip.is_loopback())
}

impl LinkConfig {
    /// Checks the link: every endpoint is `tcp/` or `tls/` with a host and a port, `tls/` needs
    /// the TLS files, and an endpoint off the loopback addresses needs TLS or a user and
    /// password. The error is what was expected, for the caller to name the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        for (what, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for e in list {
                let proto = e.split_once('/').map(|(p, _)| p);
                if !matches!(proto, Some("tcp") | Some("tls"))
                    || !e.split_once('/').is_some_and(|(_, a)| a.contains(':'))
                {
                    return Err((
                        what.into(),
                        format!("{e:?}: expected tcp/HOST:PORT or tls/HOST:PORT"),
                    ));
                }
                if proto == Some("tls") && self.tls.is_none() {
                    return Err((what.into(), format!("{e:?}: a tls/ endpoint needs [tls]")));
                }
                if !is_loopback(e) && self.tls.is_none() && self.user.is_none() {
                    return Err((
                        what.into(),
                        format!(
                            "{e:?}: an endpoint off the loopback addresses needs tls or user and password_file"
                        ),
                    ));
                }
            }
        }
        if self.user.is_some() != self.password.is_some() {
            return Err(("user".into(), "user and password_file together".into()));
        }
        Ok(())
    }

    /// The zenoh configuration of this link: a peer that neither scouts nor gossips, with its
    /// endpoints, quick reconnection, and TLS and user/password authentication as set.
    /// `dictionary` is the file the accepted user/password pair is written to (zenoh reads the
    /// pairs it accepts from a file).
    pub fn zenoh_config(
        &self,
        run: &str,
        dictionary: &std::path::Path,
    ) -> Result<zenoh::Config, BridgeError> {
        let mut c = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| BridgeError::Config(format!("zenoh {key} = {value}: {e}")))
        };
        let json = |v: &[String]| format!("{v:?}");
        let text = |s: &str| format!("{s:?}");
        set("mode", text("peer"))?;
        set("scouting/multicast/enabled", "false".into())?;
        set("scouting/gossip/enabled", "false".into())?;
        set("listen/endpoints", json(&self.listen))?;
        set("connect/endpoints", json(&self.connect))?;
        // Keep trying a peer that is not there (yet, or any more) in the background: zenoh
        // tries a `connect` endpoint once when its timeout is 0, and for ever (without
        // blocking the session's start) when it is -1 and failure does not end the session.
        set("connect/timeout_ms", "-1".into())?;
        set("connect/exit_on_failure", "false".into())?;
        set(
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}".into(),
        )?;
        if let Some(tls) = &self.tls {
            let path = |p: &PathBuf| text(&p.display().to_string());
            set("transport/link/tls/root_ca_certificate", path(&tls.ca))?;
            set("transport/link/tls/listen_certificate", path(&tls.cert))?;
            set("transport/link/tls/listen_private_key", path(&tls.key))?;
            set("transport/link/tls/connect_certificate", path(&tls.cert))?;
            set("transport/link/tls/connect_private_key", path(&tls.key))?;
            set("transport/link/tls/enable_mtls", "true".into())?;
            set("transport/link/tls/verify_name_on_connect", "true".into())?;
        }
        if let (Some(user), Some(password)) = (&self.user, &self.password) {
            write_private(dictionary, &format!("{user}:{password}\n"))?;
            set("transport/auth/usrpwd/user", text(user))?;
            set("transport/auth/usrpwd/password", text(password))?;
            set(
                "transport/auth/usrpwd/dictionary_file",
                text(&dictionary.display().to_string()),
            )?;
        }
        set("access_control", access_control(run))?;
        Ok(c)
    }
}

/// The access-control policy of a bridge of run `run`: every message kind allowed, both ways,
/// on `imsl/<run>/**` only; everything else denied.
fn access_control(run: &str) -> String {
    format!(
        r#"{{
  enabled: true,
  default_permission: "deny",
  rules: [{{
    id: "run",
    messages: ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
               "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
    flows: ["egress", "ingress"],
    permission: "allow",
    key_exprs: ["imsl/{run}/**"],
  }}],
  subjects: [{{ id: "links", link_protocols: ["tcp", "tls"] }}],
  policies: [{{ rules: ["run"], subjects: ["links"] }}],
}}"#
    )
}

/// Writes `text` to a file only its owner can read.
fn write_private(path: &std::path::Path, text: &str) -> Result<(), BridgeError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(|e| BridgeError::Config(format!("writing {}: {e}", path.display())))?;
    f.write_all(text.as_bytes())
        .map_err(|e| BridgeError::Config(format!("writing {}: {e}", path.display())))
}

/// Everything a bridge runs with.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    pub run: String,
    /// This bridge's host.
    pub host: String,
    /// The host's iceoryx2 domain (`imsl_transport::host_domain`).
    pub domain: String,
    /// Topics produced on this host and read on another: local to zenoh.
    pub outbound: Vec<Topic>,
    /// Topics read on this host and produced on another: zenoh to local.
    pub inbound: Vec<Topic>,
    pub compress: Compress,
    pub link: LinkConfig,
    /// Where the bridge keeps its link state (`link.json`) and its user/password dictionary.
    pub dir: PathBuf,
}

/// The key expression of `topic` in run `run`: `imsl/<run>/<topic>` (the service name).
pub fn key_of(run: &str, topic: Topic) -> String {
    topic.service_name(run)
}

/// The key expression of host `host`'s bridge liveliness token in run `run`.
pub fn token_of(run: &str, host: &str) -> String {
    format!("imsl/{run}/bridge/{host}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_endpoints_are_told_from_others() {
        for e in [
            "tcp/127.0.0.1:7447",
            "tls/127.0.0.9:1",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
        ] {
            assert!(is_loopback(e), "{e}");
        }
        for e in [
            "tcp/10.0.0.1:7447",
            "tcp/0.0.0.0:7447",
            "tcp/[::]:1",
            "tcp/example.org:1",
        ] {
            assert!(!is_loopback(e), "{e}");
        }
    }

    #[test]
    fn the_link_carries_only_the_run_s_own_key_expressions_and_never_scouts() {
        let link = LinkConfig {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..Default::default()
        };
        let c = link
            .zenoh_config("r1", std::path::Path::new("/nonexistent"))
            .unwrap();
        let get = |key: &str| c.get_json(key).unwrap();
        assert_eq!(get("access_control/enabled"), "true");
        assert_eq!(get("access_control/default_permission"), "\"deny\"");
        let rules = get("access_control/rules");
        assert!(rules.contains("\"imsl/r1/**\""), "{rules}");
        assert_eq!(rules.matches("key_exprs").count(), 1, "{rules}");
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(get("scouting/gossip/enabled"), "false");
        assert_eq!(get("listen/endpoints"), "[]");
    }

    #[test]
    fn endpoints_off_loopback_need_tls_or_a_password() {
        let open = LinkConfig {
            listen: vec!["tcp/0.0.0.0:7447".into()],
            ..Default::default()
        };
        assert!(open.check().unwrap_err().1.contains("off the loopback"));
        let with_password = LinkConfig {
            user: Some("u".into()),
            password: Some("p".into()),
            ..open.clone()
        };
        assert!(with_password.check().is_ok());
        let local = LinkConfig {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..Default::default()
        };
        assert!(local.check().is_ok());
        let udp = LinkConfig {
            connect: vec!["udp/127.0.0.1:7447".into()],
            ..Default::default()
        };
        assert!(udp.check().is_err());
    }
}
