//! The systemd notification protocol (`sd_notify(3)`), spoken directly over a Unix datagram
//! socket: a service started by a `Type=notify` unit sends `READY=1` once its ports exist,
//! `WATCHDOG=1` from its receive loop (rate-limited to one per half watchdog period),
//! `STATUS=...` with its cycle (and aspects and M1 for the learner), and `STOPPING=1`.
//! Everything is a no-op when `$NOTIFY_SOCKET` is unset (started by hand or by `imsl launch`).
//!
//! A service process uses the process-wide notifier ([`init`], [`ready`], [`tick`],
//! [`set_learner_progress`], [`stopping`]); [`Notifier`] and [`Watchdog`] are the parts.
//! Not the `sd-notify` crate: its `notify` sends on a fresh blocking socket (a full systemd
//! queue would stall the loop) and takes `@` abstract names for paths (ARCHITECTURE.md).

use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Why the notification socket could not be used.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// `$NOTIFY_SOCKET` is neither an absolute path nor an `@` abstract name.
    #[error("NOTIFY_SOCKET={0:?}: expected an absolute socket path or an @abstract name")]
    Address(String),
    /// `$WATCHDOG_USEC` is not a positive number of microseconds.
    #[error("WATCHDOG_USEC={0:?}: expected a positive number of microseconds")]
    Watchdog(String),
    #[error("NOTIFY_SOCKET {address}: {source}")]
    Io {
        address: String,
        source: std::io::Error,
    },
}

/// Parses a `$NOTIFY_SOCKET` value: an absolute path, or `@name` in the abstract namespace.
pub fn parse_address(value: &str) -> Result<SocketAddr, NotifyError> {
    let bad = || NotifyError::Address(value.to_string());
    if let Some(name) = value.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt as _;
        if name.is_empty() {
            return Err(bad());
        }
        SocketAddr::from_abstract_name(name.as_bytes()).map_err(|_| bad())
    } else if value.starts_with('/') {
        SocketAddr::from_pathname(Path::new(value)).map_err(|_| bad())
    } else {
        Err(bad())
    }
}

/// The watchdog period systemd asks for (`$WATCHDOG_USEC`), if it is meant for `pid`
/// (`$WATCHDOG_PID` unset or equal).
pub fn parse_watchdog(
    usec: Option<&str>,
    watchdog_pid: Option<&str>,
    pid: u32,
) -> Result<Option<Duration>, NotifyError> {
    let Some(usec) = usec else { return Ok(None) };
    if let Some(p) = watchdog_pid
        && p.trim().parse::<u32>().ok() != Some(pid)
    {
        return Ok(None);
    }
    match usec.trim().parse::<u64>() {
        Ok(us) if us > 0 => Ok(Some(Duration::from_micros(us))),
        _ => Err(NotifyError::Watchdog(usec.to_string())),
    }
}

/// A connection to the service manager's notification socket.
pub struct Notifier {
    socket: UnixDatagram,
    address: SocketAddr,
    label: String,
}

impl Notifier {
    /// A notifier sending to `address` (the `$NOTIFY_SOCKET` text `label`, for messages).
    pub fn new(address: SocketAddr, label: &str) -> Result<Notifier, NotifyError> {
        let io = |source| NotifyError::Io {
            address: label.to_string(),
            source,
        };
        let socket = UnixDatagram::unbound().map_err(io)?;
        // A manager that stops reading must never block the service's loop.
        socket.set_nonblocking(true).map_err(io)?;
        Ok(Notifier {
            socket,
            address,
            label: label.to_string(),
        })
    }

    /// The notifier of `$NOTIFY_SOCKET`, `None` when it is unset.
    pub fn from_env() -> Result<Option<Notifier>, NotifyError> {
        match std::env::var("NOTIFY_SOCKET") {
            Ok(value) => Notifier::new(parse_address(&value)?, &value).map(Some),
            Err(_) => Ok(None),
        }
    }

    /// Sends one datagram of newline-separated `KEY=VALUE` assignments, without blocking: a
    /// datagram the manager's full queue cannot take is dropped.
    pub fn send(&self, state: &str) -> Result<(), NotifyError> {
        match self.socket.send_to_addr(state.as_bytes(), &self.address) {
            Ok(_) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(()),
            Err(source) => Err(NotifyError::Io {
                address: self.label.clone(),
                source,
            }),
        }
    }
}

/// Rate limit of the watchdog keep-alive: due once half the period has passed since the last.
#[derive(Clone, Copy, Debug)]
pub struct Watchdog {
    period: Duration,
    last: Option<Instant>,
}

impl Watchdog {
    /// A keep-alive for a watchdog of `period`.
    pub fn new(period: Duration) -> Watchdog {
        Watchdog { period, last: None }
    }

    /// The longest a receive loop may block between keep-alives (a quarter period, so a
    /// keep-alive leaves at most about half a period after the previous one).
    pub fn wake_interval(&self) -> Duration {
        self.period / 4
    }

    /// Whether a keep-alive is due at `now`; if so, it counts as sent.
    pub fn due(&mut self, now: Instant) -> bool {
        let due = self
            .last
            .is_none_or(|t| now.duration_since(t) >= self.period / 2);
        if due {
            self.last = Some(now);
        }
        due
    }
}

/// No cycle seen yet.
const NO_CYCLE: u64 = u64::MAX;

/// The process-wide notifier of a service.
struct Process {
    notifier: Notifier,
    service: String,
    watchdog: Option<Mutex<Watchdog>>,
    cycle: AtomicU64,
    /// The learner's aspects and M1, once known.
    learner: Mutex<Option<(u32, f64)>>,
    /// A failed send was reported (once per process).
    warned: std::sync::atomic::AtomicBool,
    /// `STOPPING=1` was sent (once per process).
    stopping: std::sync::atomic::AtomicBool,
}

static PROCESS: OnceLock<Option<Process>> = OnceLock::new();

fn process() -> Option<&'static Process> {
    PROCESS.get().and_then(Option::as_ref)
}

/// Sets up the notifier of service `service` from the environment (`$NOTIFY_SOCKET`,
/// `$WATCHDOG_USEC`, `$WATCHDOG_PID`); nothing happens later if `$NOTIFY_SOCKET` is unset.
/// Returns the watchdog period, if one is asked for.
pub fn init(service: &str) -> Result<Option<Duration>, NotifyError> {
    let Some(notifier) = Notifier::from_env()? else {
        let _ = PROCESS.set(None);
        return Ok(None);
    };
    let period = parse_watchdog(
        std::env::var("WATCHDOG_USEC").ok().as_deref(),
        std::env::var("WATCHDOG_PID").ok().as_deref(),
        std::process::id(),
    )?;
    let _ = PROCESS.set(Some(Process {
        notifier,
        service: service.to_string(),
        watchdog: period.map(|p| Mutex::new(Watchdog::new(p))),
        cycle: AtomicU64::new(NO_CYCLE),
        learner: Mutex::new(None),
        warned: std::sync::atomic::AtomicBool::new(false),
        stopping: std::sync::atomic::AtomicBool::new(false),
    }));
    Ok(period)
}

/// How long a receive loop may block before it must call [`tick`]; `None` without a watchdog.
pub fn wake_interval() -> Option<Duration> {
    let p = process()?;
    let w = p.watchdog.as_ref()?;
    w.lock().ok().map(|w| w.wake_interval())
}

fn status_line(p: &Process) -> String {
    let mut s = format!("STATUS={}", p.service);
    match p.cycle.load(Ordering::Relaxed) {
        NO_CYCLE => s.push_str(": waiting for cycle 0"),
        k => s.push_str(&format!(": cycle {k}")),
    }
    if let Ok(guard) = p.learner.lock()
        && let Some((aspects, m1)) = *guard
    {
        s.push_str(&format!(", {aspects} aspects, M1 {m1:.3e}"));
    }
    s
}

fn send(p: &Process, state: &str) {
    if let Err(e) = p.notifier.send(state)
        && !p.warned.swap(true, Ordering::Relaxed)
    {
        // One line, once; a service manager that went away must not stop the service.
        eprintln!(
            "imsl {}: sd_notify: {e} (further failures not reported)",
            p.service
        );
    }
}

/// Tells the service manager the service is ready (its ports exist).
pub fn ready() {
    if let Some(p) = process() {
        send(p, &format!("READY=1\n{}", status_line(p)));
    }
}

/// Called from a receive loop on every wake-up, with the cycle of the input just received
/// (`None` on a timeout): sends `WATCHDOG=1` and the status when the keep-alive is due.
pub fn tick(cycle: Option<u64>) {
    let Some(p) = process() else { return };
    if let Some(k) = cycle {
        p.cycle.store(k, Ordering::Relaxed);
    }
    let Some(w) = &p.watchdog else { return };
    let due = w.lock().is_ok_and(|mut w| w.due(Instant::now()));
    if due {
        send(p, &format!("WATCHDOG=1\n{}", status_line(p)));
    }
}

/// The learner's progress for its status line.
pub fn set_learner_progress(aspects: u32, m1: f64) {
    if let Some(p) = process()
        && let Ok(mut guard) = p.learner.lock()
    {
        *guard = Some((aspects, m1));
    }
}

/// Tells the service manager the service is stopping, once: call it when the shutdown begins
/// (before writing final outputs), later calls send nothing.
pub fn stopping() {
    if let Some(p) = process()
        && !p.stopping.swap(true, Ordering::Relaxed)
    {
        send(p, &format!("STOPPING=1\n{}", status_line(p)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::linux::net::SocketAddrExt as _;

    #[test]
    fn addresses_parse_as_paths_or_abstract_names() {
        let a = parse_address("@imsl/test").unwrap();
        assert_eq!(a.as_abstract_name(), Some(&b"imsl/test"[..]));
        let p = parse_address("/run/systemd/notify").unwrap();
        assert_eq!(p.as_pathname(), Some(Path::new("/run/systemd/notify")));
        for bad in ["", "@", "relative/path"] {
            assert!(parse_address(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_watchdog_applies_to_its_pid_only() {
        let d = parse_watchdog(Some("2000000"), None, 7).unwrap();
        assert_eq!(d, Some(Duration::from_secs(2)));
        assert_eq!(
            parse_watchdog(Some("2000000"), Some("7"), 7).unwrap(),
            Some(Duration::from_secs(2))
        );
        assert_eq!(parse_watchdog(Some("2000000"), Some("8"), 7).unwrap(), None);
        assert_eq!(parse_watchdog(None, None, 7).unwrap(), None);
        for bad in ["0", "x", "-5"] {
            let e = parse_watchdog(Some(bad), None, 7).unwrap_err();
            assert!(e.to_string().contains("WATCHDOG_USEC"), "{e}");
        }
    }

    #[test]
    fn keep_alives_are_sent_at_most_every_half_period() {
        let mut w = Watchdog::new(Duration::from_secs(4));
        let t0 = Instant::now();
        assert!(w.due(t0));
        assert!(!w.due(t0 + Duration::from_millis(1999)));
        assert!(w.due(t0 + Duration::from_millis(2000)));
        assert!(!w.due(t0 + Duration::from_millis(3000)));
        assert!(w.due(t0 + Duration::from_millis(4100)));
        assert_eq!(w.wake_interval(), Duration::from_secs(1));
    }

    fn receive(socket: &UnixDatagram) -> String {
        let mut buf = [0u8; 512];
        socket
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        let n = socket.recv(&mut buf).unwrap();
        String::from_utf8_lossy(&buf[..n]).into_owned()
    }

    #[test]
    fn datagrams_reach_a_path_socket() {
        let dir = std::env::temp_dir().join(format!("imsl-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let server = UnixDatagram::bind(&path).unwrap();
        let label = path.display().to_string();
        let n = Notifier::new(parse_address(&label).unwrap(), &label).unwrap();
        n.send("READY=1\nSTATUS=x").unwrap();
        assert_eq!(receive(&server), "READY=1\nSTATUS=x");
        drop(server);
        let _ = std::fs::remove_dir_all(&dir);
        // Nobody listens any more: an error naming the socket, not a panic.
        let e = n.send("WATCHDOG=1").unwrap_err();
        assert!(e.to_string().contains("notify.sock"), "{e}");
    }

    #[test]
    fn datagrams_reach_an_abstract_socket() {
        let name = format!("@imsl-notify-test-{}", std::process::id());
        let addr = parse_address(&name).unwrap();
        let server = UnixDatagram::bind_addr(&addr).unwrap();
        let n = Notifier::new(addr, &name).unwrap();
        n.send("STOPPING=1").unwrap();
        assert_eq!(receive(&server), "STOPPING=1");
        // Nobody reads: once the queue is full, sends are dropped rather than blocking.
        for _ in 0..10_000 {
            n.send("WATCHDOG=1").unwrap();
        }
    }
}
