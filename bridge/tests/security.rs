//! The link is authenticated and encrypted: a real bridge (a child process: this test binary
//! re-executed) listens with mutual TLS and user/password on loopback; zenoh sessions without
//! the credentials, on loopback, get no session, cannot publish a command the actuator's
//! subscriber receives, and read no frame, while a session with them does all three (so the
//! test fails if the bridge accepted anyone). Certificates come from Debian's `openssl` at test
//! time. Every session keeps multicast scouting off and talks to 127.0.0.1 only.

use imsl_bridge::{BridgeConfig, Compress, LinkConfig, TlsFiles, run_bridge};
use imsl_common::msg::{Command, FrameHeader, FrameLayout, Stamp, Topic};
use imsl_transport::{Transport, cleanup_run, host_domain};
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;

const ROLE: &str = "IMSL_BRIDGE_TEST_ROLE";
const USER: &str = "imsl";
const PASSWORD: &str = "s3cret-for-the-test";

fn tmp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("imsl-bridge-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn openssl(dir: &Path, args: &[&str]) {
    let out = Process::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run openssl (Debian package openssl; scripts/test installs it)");
    assert!(
        out.status.success(),
        "openssl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A CA and certificates signed by it for `names` (each for 127.0.0.1), as `NAME.pem`/`NAME.key`.
fn certificates(dir: &Path, names: &[&str]) {
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    let mut ca = vec!["req", "-x509", "-days", "2", "-subj", "/CN=imsl-test-ca"];
    ca.extend(ec);
    ca.extend([
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
    ]);
    openssl(dir, &ca);
    std::fs::write(
        dir.join("leaf.ext"),
        "subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n\
         keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n",
    )
    .unwrap();
    for name in names {
        let subject = format!("/CN={name}");
        let (key, csr, pem) = (
            format!("{name}.key"),
            format!("{name}.csr"),
            format!("{name}.pem"),
        );
        let mut req = vec!["req", "-subj", &subject, "-keyout", &key, "-out", &csr];
        req.extend(ec);
        openssl(dir, &req);
        openssl(
            dir,
            &[
                "x509",
                "-req",
                "-in",
                &csr,
                "-CA",
                "ca.pem",
                "-CAkey",
                "ca.key",
                "-CAcreateserial",
                "-days",
                "2",
                "-extfile",
                "leaf.ext",
                "-out",
                &pem,
            ],
        );
    }
}

fn tls(dir: &Path, name: &str) -> TlsFiles {
    TlsFiles {
        ca: dir.join("ca.pem"),
        cert: dir.join(format!("{name}.pem")),
        key: dir.join(format!("{name}.key")),
    }
}

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// Entry point of the bridge child process; refuses to run on its own.
#[test]
#[ignore = "entry point of the bridge child process of the security test"]
fn child_bridge() {
    let role = std::env::var(ROLE).expect("only run as a child of the security test");
    let mut words = role.split('|');
    let (run, dir, port) = (
        words.next().unwrap().to_string(),
        PathBuf::from(words.next().unwrap()),
        words.next().unwrap().to_string(),
    );
    // SAFETY: plain prctl call; the child dies with the test.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    let config = BridgeConfig {
        domain: host_domain(&run, "robot"),
        run,
        host: "robot".into(),
        outbound: vec![Topic::Frame],
        inbound: vec![Topic::Command],
        compress: Compress::None,
        link: LinkConfig {
            listen: vec![format!("tls/127.0.0.1:{port}")],
            connect: vec![],
            tls: Some(tls(&dir, "robot")),
            user: Some(USER.into()),
            password: Some(PASSWORD.into()),
        },
        dir: dir.clone(),
    };
    match run_bridge(&config) {
        Ok(()) => std::process::exit(0),
        Err(e) if e.is_interrupted() => std::process::exit(0),
        Err(e) => {
            eprintln!("bridge failed: {e}");
            std::process::exit(1)
        }
    }
}

struct BridgeChild(Child);

impl Drop for BridgeChild {
    fn drop(&mut self) {
        let _ = Process::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A zenoh session on loopback only: no scouting, connecting to `endpoint`, with `tls` and the
/// user/password if given.
fn session(endpoint: &str, tls: Option<&TlsFiles>, password: Option<&str>) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).unwrap();
    set("mode", "\"peer\"".into());
    set("scouting/multicast/enabled", "false".into());
    set("scouting/gossip/enabled", "false".into());
    set("listen/endpoints", "[]".into());
    set("connect/endpoints", format!("[{endpoint:?}]"));
    set("connect/timeout_ms", "0".into());
    set("connect/exit_on_failure", "false".into());
    if let Some(t) = tls {
        let p = |p: &PathBuf| format!("{:?}", p.display().to_string());
        set("transport/link/tls/root_ca_certificate", p(&t.ca));
        set("transport/link/tls/connect_certificate", p(&t.cert));
        set("transport/link/tls/connect_private_key", p(&t.key));
        set("transport/link/tls/enable_mtls", "true".into());
    }
    if let Some(pw) = password {
        set("transport/auth/usrpwd/user", format!("{USER:?}"));
        set("transport/auth/usrpwd/password", format!("{pw:?}"));
    }
    zenoh::open(c).wait().expect("open a zenoh session")
}

/// What a session managed against the bridge: a peer, a frame read, a command delivered.
#[derive(Debug, PartialEq, Eq)]
struct Reach {
    peer: bool,
    frame: bool,
    command: bool,
}

fn attempt(
    s: &zenoh::Session,
    t: &Transport,
    run: &str,
    actuator: &mut imsl_transport::Subscriber<Command>,
    k: u64,
    patience: Duration,
) -> Reach {
    let frames = s
        .declare_subscriber(format!("imsl/{run}/frame"))
        .wait()
        .unwrap();
    let start = Instant::now();
    let mut reach = Reach {
        peer: false,
        frame: false,
        command: false,
    };
    let command = Command {
        stamp: Stamp::new(k),
        action: 3,
        ..Default::default()
    };
    // SAFETY: reads the bytes of a plain `repr(C)` message without padding.
    let bytes = unsafe {
        std::slice::from_raw_parts(
            (&command as *const Command).cast::<u8>(),
            size_of::<Command>(),
        )
    }
    .to_vec();
    while start.elapsed() < patience && !(reach.peer && reach.frame && reach.command) {
        t.serve_connections().unwrap();
        reach.peer |= s.info().peers_zid().wait().next().is_some();
        s.put(format!("imsl/{run}/command"), bytes.clone())
            .wait()
            .unwrap();
        if let Ok(replies) = s
            .get(format!("imsl/{run}/frame"))
            .timeout(Duration::from_millis(200))
            .wait()
        {
            while let Ok(Some(reply)) = replies.recv_timeout(Duration::from_millis(250)) {
                reach.frame |= reply.result().is_ok();
            }
        }
        reach.frame |= frames.try_recv().ok().flatten().is_some();
        while let Ok(Some(c)) = actuator.try_recv() {
            reach.command |= c.stamp.k == k;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    reach
}

#[test]
fn sessions_without_the_credentials_get_nothing_through_the_link() {
    let dir = tmp_dir("security");
    certificates(&dir, &["robot", "workstation", "intruder"]);
    let run = format!("tsec{}", std::process::id());
    let domain = host_domain(&run, "robot");
    let port = free_port();
    let _bridge = BridgeChild(
        Process::new(std::env::current_exe().unwrap())
            .args(["--ignored", "--exact", "child_bridge", "--nocapture"])
            .env(ROLE, format!("{run}|{}|{port}", dir.display()))
            .stdin(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // The robot's local side: a camera's frame (the bridge answers queries with it) and the
    // actuator's command subscriber.
    let t = Transport::open(&domain, "robot-side").unwrap();
    let mut actuator = t.subscriber::<Command>().unwrap();
    let layout = FrameLayout {
        width: 4,
        height: 2,
    };
    let camera = t.frame_publisher(layout).unwrap();
    let mut loan = camera.loan(layout.len()).unwrap();
    *loan.header_mut() = FrameHeader {
        stamp: Stamp::new(1),
        width: 4,
        height: 2,
        ..Default::default()
    };
    loan.send().unwrap();
    let tls_endpoint = format!("tls/127.0.0.1:{port}");
    let nothing = Reach {
        peer: false,
        frame: false,
        command: false,
    };

    // A plain-TCP intruder on loopback.
    let s = session(&format!("tcp/127.0.0.1:{port}"), None, None);
    let got = attempt(&s, &t, &run, &mut actuator, 100, Duration::from_secs(3));
    s.close().wait().unwrap();
    assert_eq!(got, nothing, "plain TCP");
    // An intruder with a certificate the CA signed, but no password.
    let s = session(&tls_endpoint, Some(&tls(&dir, "intruder")), None);
    let got = attempt(&s, &t, &run, &mut actuator, 101, Duration::from_secs(3));
    s.close().wait().unwrap();
    assert_eq!(got, nothing, "TLS without the password");
    // The same certificate with a wrong password.
    let s = session(&tls_endpoint, Some(&tls(&dir, "intruder")), Some("guess"));
    let got = attempt(&s, &t, &run, &mut actuator, 102, Duration::from_secs(3));
    s.close().wait().unwrap();
    assert_eq!(got, nothing, "TLS with a wrong password");
    // The workstation's credentials reach everything (the checks above can fail).
    let s = session(
        &tls_endpoint,
        Some(&tls(&dir, "workstation")),
        Some(PASSWORD),
    );
    let got = attempt(&s, &t, &run, &mut actuator, 103, Duration::from_secs(20));
    s.close().wait().unwrap();
    assert_eq!(
        got,
        Reach {
            peer: true,
            frame: true,
            command: true
        },
        "with the credentials"
    );
    drop((actuator, camera, t));
    drop(_bridge);
    let _ = cleanup_run(&domain);
    let _ = std::fs::remove_dir_all(&dir);
}
