//! The control channel of a supervised run, which `imsl swap` talks to: an abstract Unix
//! socket (`imsl/<run>/control/<supervisor pid>`: no file, so nothing of it outlives the
//! supervisor, even killed) served by a thread of the supervisor. A request is one JSON line
//! ([`SwapRequest`]), the answer one JSON line ([`SwapReply`]). Only a process of the
//! supervisor's user (or root) is served, and the client checks that the socket is held by
//! the run's supervisor.
//!
//! The thread validates the driver (with the check the supervisor gives it) and hands a valid
//! request to the supervisor's loop as a [`Pending`] swap, whose answer it then sends back;
//! the loop never waits on a client.

use crate::run::service::Service;
use crate::run::status;
use crate::run::swap::{SwapRecord, SwapReply, SwapRequest, control_socket_name};
use anyhow::{Context, Result, bail};
use imsl_common::driver::DriverSpec;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::AsRawFd;
use std::os::linux::net::SocketAddrExt as _;
use std::os::unix::net::{SocketAddr, UnixListener, UnixStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::thread::JoinHandle;
use std::time::Duration;

/// How long a client may take to send its request, and to read the answer.
const CLIENT_IO: Duration = Duration::from_secs(5);
/// How long `imsl swap` waits for the supervisor to make the swap.
const SWAP_WAIT: Duration = Duration::from_secs(60);
/// How often the control thread looks at its stop flag.
const POLL_MS: libc::c_int = 100;
/// The longest request line read.
const MAX_REQUEST: u64 = 64 * 1024;

/// Checks a requested driver for a service at the run's current cycle: the parsed driver,
/// or the one-line reason it cannot be swapped in.
pub type DriverCheck = Box<dyn Fn(Service, &str, u64) -> Result<DriverSpec, String> + Send>;

/// A valid swap waiting for the supervisor's loop.
pub struct Pending {
    pub service: Service,
    pub driver: DriverSpec,
    reply: Sender<SwapReply>,
}

impl Pending {
    /// Answers the client: the swap made.
    pub fn swapped(self, record: SwapRecord) {
        let _ = self.reply.send(SwapReply::Swapped(record));
    }

    /// Answers the client: the swap refused, and why.
    pub fn refuse(self, error: String) {
        let _ = self.reply.send(SwapReply::Refused { error });
    }
}

/// The control channel's server thread; stopped and joined when dropped.
pub struct Control {
    requests: Receiver<Pending>,
    cycle: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Control {
    /// Serves the control socket of run `run` (supervised by this process).
    pub fn start(run: &str, check: DriverCheck) -> Result<Control> {
        let name = control_socket_name(run, std::process::id());
        let address = SocketAddr::from_abstract_name(name.as_bytes())
            .with_context(|| format!("the control socket name @{name}"))?;
        let listener = UnixListener::bind_addr(&address)
            .with_context(|| format!("binding the control socket @{name}"))?;
        listener
            .set_nonblocking(true)
            .context("making the control socket non-blocking")?;
        let (tx, requests) = channel();
        let cycle = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (at, stopped) = (cycle.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || serve(&listener, &check, &tx, &at, &stopped))
            .context("starting the control thread")?;
        Ok(Control {
            requests,
            cycle,
            stop,
            thread: Some(thread),
        })
    }

    /// Tells the thread the run's current cycle (what a replay camera must still cover).
    pub fn set_cycle(&self, k: u64) {
        self.cycle.store(k, Ordering::Relaxed);
    }

    /// The valid swaps requested since the last call.
    pub fn take(&self) -> Vec<Pending> {
        self.requests.try_iter().collect()
    }
}

impl Drop for Control {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn serve(
    listener: &UnixListener,
    check: &DriverCheck,
    tx: &Sender<Pending>,
    cycle: &AtomicU64,
    stop: &AtomicBool,
) {
    while !stop.load(Ordering::Relaxed) {
        let mut fd = libc::pollfd {
            fd: listener.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: polls one valid descriptor for at most POLL_MS.
        unsafe {
            libc::poll(&mut fd, 1, POLL_MS);
        }
        let Ok((stream, _)) = listener.accept() else {
            continue;
        };
        let reply = answer(&stream, check, tx, cycle, stop);
        let mut line = serde_json::to_string(&reply).unwrap_or_default();
        line.push('\n');
        let _ = (&stream).write_all(line.as_bytes());
    }
}

/// Reads one request from `stream` and answers it.
fn answer(
    stream: &UnixStream,
    check: &DriverCheck,
    tx: &Sender<Pending>,
    cycle: &AtomicU64,
    stop: &AtomicBool,
) -> SwapReply {
    let refused = |error: String| SwapReply::Refused { error };
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_read_timeout(Some(CLIENT_IO));
    let _ = stream.set_write_timeout(Some(CLIENT_IO));
    // The request is read first, so that a refused client still reads the answer.
    let mut line = String::new();
    let read = BufReader::new(stream.take(MAX_REQUEST)).read_line(&mut line);
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    match peer(stream) {
        Some((uid, _)) if uid == me || uid == 0 => {}
        Some((uid, _)) => {
            return refused(format!(
                "user {uid} may not control this run (it runs as user {me})"
            ));
        }
        None => return refused("the client's credentials cannot be read".into()),
    }
    if read.is_err() {
        return refused("no request line arrived".into());
    }
    let request: SwapRequest = match serde_json::from_str(line.trim()) {
        Ok(r) => r,
        Err(e) => {
            return refused(format!(
                "a request is one JSON line {{\"service\", \"driver\"}}: {e}"
            ));
        }
    };
    let service = match request.service.as_str() {
        "camera" => Service::Camera,
        "actuator" => Service::Actuator,
        other => {
            return refused(format!(
                "service '{other}': expected camera or actuator (only drivers are swapped)"
            ));
        }
    };
    let driver = match check(service, &request.driver, cycle.load(Ordering::Relaxed)) {
        Ok(d) => d,
        Err(e) => return refused(e),
    };
    let (reply, answer) = channel();
    if tx
        .send(Pending {
            service,
            driver,
            reply,
        })
        .is_err()
    {
        return refused("the run is ending".into());
    }
    loop {
        match answer.recv_timeout(Duration::from_millis(100)) {
            Ok(reply) => return reply,
            Err(RecvTimeoutError::Disconnected) => {
                return refused("the run ended before the swap".into());
            }
            Err(RecvTimeoutError::Timeout) if stop.load(Ordering::Relaxed) => {
                return refused("the run ended before the swap".into());
            }
            Err(RecvTimeoutError::Timeout) => {}
        }
    }
}

/// The uid and pid of the process at the other end of `stream`.
fn peer(stream: &UnixStream) -> Option<(u32, i32)> {
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: reads SO_PEERCRED of a valid socket into a ucred of the size given.
    let rc = unsafe {
        libc::getsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&mut cred as *mut libc::ucred).cast(),
            &mut len,
        )
    };
    (rc == 0).then_some((cred.uid, cred.pid))
}

/// `driver` with a relative replay path made absolute (the supervisor runs elsewhere).
fn absolute_driver(driver: &str) -> Result<String> {
    match driver.strip_prefix("replay:") {
        Some(path) if !path.is_empty() && !path.starts_with('/') => {
            let abs = std::path::absolute(path)
                .with_context(|| format!("resolving the replay path {path}"))?;
            Ok(format!("replay:{}", abs.display()))
        }
        _ => Ok(driver.to_string()),
    }
}

/// The registry entry of the host of split run `run` (on this machine) whose supervisor runs
/// `service`, by the host's status file.
fn host_running(run: &str, service: Service) -> Option<status::Registered> {
    status::registered_runs().into_iter().find(|r| {
        imsl_transport::split_domain(&r.run).is_ok_and(|(name, host)| name == run && host.is_some())
            && status::read_status(&r.dir)
                .is_ok_and(|s| s.services.iter().any(|x| x.service == service.name()))
    })
}

/// `imsl swap --run NAME SERVICE DRIVER`: asks the run's supervisor to swap the driver and
/// returns the swap it made.
pub fn request_swap(run: &str, service: Service, driver: &str) -> Result<SwapRecord> {
    imsl_transport::validate_run_name(run)?;
    if !matches!(service, Service::Camera | Service::Actuator) {
        bail!(
            "SERVICE {}: expected camera or actuator (only drivers are swapped)",
            service.name()
        );
    }
    let Some(entry) = status::registered(run).or_else(|| host_running(run, service)) else {
        bail!("run {run}: no supervisor registered (swaps need a run of imsl run or imsl launch)");
    };
    let Some(pid) = entry.supervisor.or_else(|| {
        status::read_status(&entry.dir)
            .ok()
            .map(|s| s.supervisor_pid)
    }) else {
        bail!("run {run}: its supervisor has not started yet");
    };
    if !status::pid_alive(pid) {
        bail!("run {run}: its supervisor (pid {pid}) is gone");
    }
    let name = control_socket_name(run, pid);
    let address = SocketAddr::from_abstract_name(name.as_bytes())
        .with_context(|| format!("the control socket name @{name}"))?;
    let stream = match UnixStream::connect_addr(&address) {
        Ok(stream) => stream,
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
            bail!("run {run}: its supervisor (pid {pid}) takes no swaps now (the run is ending)")
        }
        Err(e) => {
            return Err(e).with_context(|| {
                format!("run {run}: connecting to its supervisor's control socket")
            });
        }
    };
    match peer(&stream) {
        Some((_, p)) if p as u32 == pid => {}
        _ => {
            bail!("run {run}: the control socket @{name} is not held by its supervisor (pid {pid})")
        }
    }
    let request = SwapRequest {
        service: service.name().to_string(),
        driver: absolute_driver(driver)?,
    };
    let mut line = serde_json::to_string(&request).context("encoding the request")?;
    line.push('\n');
    stream.set_write_timeout(Some(CLIENT_IO))?;
    stream.set_read_timeout(Some(SWAP_WAIT))?;
    let sent = (&stream).write_all(line.as_bytes());
    // A refusal may come even when the request could not be sent whole.
    let mut answer = String::new();
    let read = BufReader::new(&stream).read_line(&mut answer);
    if answer.trim().is_empty() {
        sent.with_context(|| format!("run {run}: sending the request"))?;
        read.with_context(|| format!("run {run}: waiting for the supervisor's answer"))?;
        bail!("run {run}: the supervisor ended without answering");
    }
    match serde_json::from_str(answer.trim())
        .with_context(|| format!("run {run}: reading the supervisor's answer"))?
    {
        SwapReply::Swapped(record) => Ok(record),
        SwapReply::Refused { error } => bail!("run {run}: swap refused: {error}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_replay_paths_are_made_absolute() {
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(
            absolute_driver("replay:rec.mcap").unwrap(),
            format!("replay:{}", cwd.join("rec.mcap").display())
        );
        assert_eq!(
            absolute_driver("replay:/a/rec.mcap").unwrap(),
            "replay:/a/rec.mcap"
        );
        assert_eq!(absolute_driver("sim").unwrap(), "sim");
        assert_eq!(absolute_driver("ptu:/dev/x").unwrap(), "ptu:/dev/x");
    }

    /// The server answers a refused driver with the check's reason, and a valid one with the
    /// loop's answer; a client of another run gets nothing (the name is the run's and pid's).
    #[test]
    fn the_server_answers_requests_through_the_loop() {
        let run = format!("ctl-test-{}", std::process::id());
        let check: DriverCheck =
            Box::new(|_, driver, _| DriverSpec::parse(driver).map_err(|e| e.to_string()));
        let control = Control::start(&run, check).unwrap();
        let ask = |line: &str| {
            let name = control_socket_name(&run, std::process::id());
            let address = SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
            let stream = UnixStream::connect_addr(&address).unwrap();
            (&stream).write_all(line.as_bytes()).unwrap();
            stream
        };
        let read = |stream: UnixStream| {
            let mut answer = String::new();
            BufReader::new(&stream).read_line(&mut answer).unwrap();
            serde_json::from_str::<SwapReply>(answer.trim()).unwrap()
        };
        let bad = read(ask("{\"service\":\"camera\",\"driver\":\"warp:9\"}\n"));
        assert!(
            matches!(&bad, SwapReply::Refused { error } if error.contains("warp:9")),
            "{bad:?}"
        );
        let learner = read(ask("{\"service\":\"learner\",\"driver\":\"sim\"}\n"));
        assert!(matches!(learner, SwapReply::Refused { .. }), "{learner:?}");
        let stream = ask("{\"service\":\"actuator\",\"driver\":\"sim\"}\n");
        let pending = loop {
            if let Some(p) = control.take().pop() {
                break p;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(
            (pending.service, &pending.driver),
            (Service::Actuator, &DriverSpec::Sim)
        );
        let record = SwapRecord {
            service: "actuator".into(),
            from: "sim".into(),
            to: "sim".into(),
            cycle: 3,
            unix_ms: 0,
        };
        pending.swapped(record.clone());
        assert_eq!(read(stream), SwapReply::Swapped(record));
    }
}
