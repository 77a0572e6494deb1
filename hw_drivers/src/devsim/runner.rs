//! The machinery every simulator shares: the pty pair behind a stable link path, the device
//! thread that feeds received bytes to a device model and writes its replies when they fall
//! due, and fault injection on the reply stream.

use super::{DevSimError, SimFault};
use serialport::{SerialPort, TTYPort};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Marks `fd` close-on-exec.
fn set_cloexec(fd: std::os::fd::RawFd) -> std::io::Result<()> {
    // SAFETY: fcntl on a descriptor this process owns, with plain integer arguments.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFD) };
    if flags < 0 || unsafe { libc::fcntl(fd, libc::F_SETFD, flags | libc::FD_CLOEXEC) } < 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// How long the device thread waits for input before advancing its model.
const POLL: Duration = Duration::from_millis(2);

/// Bytes a device model wants to send.
#[derive(Default)]
pub(crate) struct Outbox {
    items: VecDeque<Outgoing>,
}

struct Outgoing {
    due: Instant,
    bytes: Vec<u8>,
    /// Replies are subject to fault injection; echoed input is not.
    reply: bool,
}

impl Outbox {
    /// Queues a reply to be sent at `due` (after anything queued before it).
    pub(crate) fn reply_at(&mut self, due: Instant, bytes: impl Into<Vec<u8>>) {
        self.items.push_back(Outgoing {
            due,
            bytes: bytes.into(),
            reply: true,
        });
    }

    /// Queues echoed input, sent at once.
    pub(crate) fn echo(&mut self, now: Instant, bytes: &[u8]) {
        self.items.push_back(Outgoing {
            due: now,
            bytes: bytes.to_vec(),
            reply: false,
        });
    }

    /// Removes everything not yet sent (a device reset flushes its transmit buffer).
    pub(crate) fn clear(&mut self) {
        self.items.clear();
    }

    /// The bytes of the next item due by `now` (for device-model tests).
    #[cfg(test)]
    pub(crate) fn pop_due_for_test(&mut self, now: Instant) -> Option<Vec<u8>> {
        self.pop_due(now).map(|o| o.bytes)
    }

    fn pop_due(&mut self, now: Instant) -> Option<Outgoing> {
        if self.items.front().is_some_and(|o| o.due <= now) {
            self.items.pop_front()
        } else {
            None
        }
    }
}

/// A simulated device: a protocol state machine driven by received bytes and by time.
pub(crate) trait Device: Send + 'static {
    /// Handles bytes received from the host.
    fn receive(&mut self, now: Instant, data: &[u8], out: &mut Outbox);
    /// Advances motion and emits replies that were waiting for it.
    fn tick(&mut self, now: Instant, out: &mut Outbox);
    /// Arms [`SimFault::HitLimit`] for the next move.
    fn arm_limit_hit(&mut self);
    /// Applies [`SimFault::RefuseMoves`] (only the GRBL model has it; the others ignore it).
    fn refuse_moves(&mut self, _code: Option<u8>) {}
    /// Called when the port comes back after a [`SimFault::Disconnect`].
    fn reconnected(&mut self, now: Instant, out: &mut Outbox);
}

/// A pseudo-terminal pair published under a stable path.
struct PtyLink {
    path: PathBuf,
    /// A directory created for the link, removed with it.
    owned_dir: Option<PathBuf>,
    /// Master end (the device side) and the slave end, held open so the master never sees a
    /// hang-up while no driver is connected.
    pty: Option<(TTYPort, TTYPort)>,
}

impl PtyLink {
    fn create(link: Option<PathBuf>, kind: &str) -> Result<PtyLink, DevSimError> {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let (path, owned_dir) = match link {
            Some(path) => {
                if let Ok(meta) = std::fs::symlink_metadata(&path)
                    && !meta.file_type().is_symlink()
                {
                    return Err(DevSimError::Link {
                        path,
                        source: std::io::Error::new(
                            std::io::ErrorKind::AlreadyExists,
                            "exists and is not a symbolic link",
                        ),
                    });
                }
                (path, None)
            }
            None => {
                let n = COUNTER.fetch_add(1, Ordering::Relaxed);
                let dir =
                    std::env::temp_dir().join(format!("imsl-devsim-{}-{n}", std::process::id()));
                std::fs::create_dir_all(&dir).map_err(|source| DevSimError::Link {
                    path: dir.clone(),
                    source,
                })?;
                (dir.join(kind), Some(dir))
            }
        };
        let mut link = PtyLink {
            path,
            owned_dir,
            pty: None,
        };
        link.up()?;
        Ok(link)
    }

    /// Creates a fresh pty pair and points the link at its slave.
    fn up(&mut self) -> Result<(), DevSimError> {
        let (mut master, slave) = TTYPort::pair()?;
        // A process started while the simulator runs must not inherit the pty: its copies
        // would keep an "unplugged" port alive for the driver.
        for fd in [master.as_raw_fd(), slave.as_raw_fd()] {
            set_cloexec(fd).map_err(|source| DevSimError::Link {
                path: self.path.clone(),
                source,
            })?;
        }
        master.set_timeout(POLL)?;
        let target = slave.name().ok_or_else(|| DevSimError::Link {
            path: self.path.clone(),
            source: std::io::Error::other("the pty slave has no name"),
        })?;
        let mut tmp = self.path.clone().into_os_string();
        tmp.push(".new");
        let tmp = PathBuf::from(tmp);
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&target, &tmp)
            .and_then(|()| std::fs::rename(&tmp, &self.path))
            .map_err(|source| DevSimError::Link {
                path: self.path.clone(),
                source,
            })?;
        self.pty = Some((master, slave));
        Ok(())
    }

    /// Closes the pair (the driver's end hangs up) and removes the link.
    fn down(&mut self) {
        let _ = std::fs::remove_file(&self.path);
        self.pty = None;
    }

    fn master(&mut self) -> Option<&mut TTYPort> {
        self.pty.as_mut().map(|(m, _)| m)
    }
}

impl Drop for PtyLink {
    fn drop(&mut self) {
        self.down();
        if let Some(dir) = &self.owned_dir {
            let _ = std::fs::remove_dir(dir);
        }
    }
}

enum Control<D> {
    Fault(SimFault, Sender<()>),
    Apply(Box<dyn FnOnce(&mut D) + Send>),
    Stop,
}

/// A running simulator thread and the path of its port.
pub(crate) struct SimHandle<D: Device> {
    tx: Sender<Control<D>>,
    thread: Option<JoinHandle<()>>,
    path: PathBuf,
}

impl<D: Device> SimHandle<D> {
    /// Publishes a pty under `link` (or a fresh temporary path ending in `kind`) and starts
    /// the device thread.
    pub(crate) fn spawn(
        device: D,
        link: Option<PathBuf>,
        kind: &str,
        boot: impl FnOnce(&mut D, Instant, &mut Outbox) + Send + 'static,
    ) -> Result<SimHandle<D>, DevSimError> {
        let pty = PtyLink::create(link, kind)?;
        let path = pty.path.clone();
        let (tx, rx) = mpsc::channel();
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name(format!("devsim-{kind}"))
            .spawn(move || run(device, pty, rx, boot, ready_tx))
            .map_err(DevSimError::Thread)?;
        let mut handle = SimHandle {
            tx,
            thread: Some(thread),
            path,
        };
        // The device has powered up (and sent whatever it sends then) when this arrives.
        if ready_rx.recv().is_err() {
            handle.stop()?;
            return Err(DevSimError::Stopped);
        }
        Ok(handle)
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Applies `fault`; returns once the device thread has acted on it.
    pub(crate) fn inject(&self, fault: SimFault) -> Result<(), DevSimError> {
        let (ack_tx, ack_rx) = mpsc::channel();
        self.tx
            .send(Control::Fault(fault, ack_tx))
            .map_err(|_| DevSimError::Stopped)?;
        ack_rx.recv().map_err(|_| DevSimError::Stopped)
    }

    /// Runs `f` on the device model inside its thread and returns the result.
    pub(crate) fn with<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut D) -> R + Send + 'static,
    ) -> Result<R, DevSimError> {
        let (res_tx, res_rx) = mpsc::channel();
        let apply = Box::new(move |d: &mut D| {
            let _ = res_tx.send(f(d));
        });
        self.tx
            .send(Control::Apply(apply))
            .map_err(|_| DevSimError::Stopped)?;
        res_rx.recv().map_err(|_| DevSimError::Stopped)
    }

    /// Stops the thread, closes the pty and removes the link.
    pub(crate) fn stop(&mut self) -> Result<(), DevSimError> {
        let Some(thread) = self.thread.take() else {
            return Ok(());
        };
        let _ = self.tx.send(Control::Stop);
        thread.join().map_err(|_| DevSimError::Panicked)
    }
}

impl<D: Device> Drop for SimHandle<D> {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// The device thread.
fn run<D: Device>(
    mut dev: D,
    mut pty: PtyLink,
    rx: Receiver<Control<D>>,
    boot: impl FnOnce(&mut D, Instant, &mut Outbox),
    ready: Sender<()>,
) {
    let mut out = Outbox::default();
    let now = Instant::now();
    boot(&mut dev, now, &mut out);
    while let Some(item) = out.pop_due(now) {
        if let Some(master) = pty.master() {
            let _ = master.write_all(&item.bytes);
        }
    }
    let _ = ready.send(());
    let mut drop_replies = 0u32;
    let mut corrupt_replies = 0u32;
    let mut down_until: Option<Instant> = None;
    let mut buf = [0u8; 1024];
    loop {
        loop {
            match rx.try_recv() {
                Ok(Control::Stop) | Err(TryRecvError::Disconnected) => return,
                Ok(Control::Fault(fault, ack)) => {
                    match fault {
                        SimFault::DropReplies(n) => drop_replies += n,
                        SimFault::CorruptReplies(n) => corrupt_replies += n,
                        SimFault::HitLimit => dev.arm_limit_hit(),
                        SimFault::RefuseMoves(code) => dev.refuse_moves(code),
                        SimFault::Disconnect { down } => {
                            pty.down();
                            down_until = Some(Instant::now() + down);
                        }
                    }
                    let _ = ack.send(());
                }
                Ok(Control::Apply(f)) => f(&mut dev),
                Err(TryRecvError::Empty) => break,
            }
        }
        let now = Instant::now();
        if let Some(t) = down_until
            && now >= t
        {
            match pty.up() {
                Ok(()) => {
                    down_until = None;
                    dev.reconnected(now, &mut out);
                }
                // Try again shortly; a pty can be briefly unavailable.
                Err(_) => down_until = Some(now + Duration::from_millis(20)),
            }
        }
        match pty.master() {
            Some(master) => match master.read(&mut buf) {
                Ok(n) if n > 0 => dev.receive(Instant::now(), &buf[..n], &mut out),
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(_) => std::thread::sleep(POLL),
            },
            None => std::thread::sleep(POLL),
        }
        let now = Instant::now();
        dev.tick(now, &mut out);
        while let Some(item) = out.pop_due(now) {
            let mut bytes = item.bytes;
            if item.reply && drop_replies > 0 {
                drop_replies -= 1;
                continue;
            }
            if item.reply && corrupt_replies > 0 {
                corrupt_replies -= 1;
                corrupt(&mut bytes);
            }
            if let Some(master) = pty.master() {
                // A full buffer (nobody reading) loses the bytes, as on a real line.
                let _ = master.write_all(&bytes);
            }
        }
    }
}

/// Flips the lowest bit of the last byte before any trailing line end.
fn corrupt(bytes: &mut [u8]) {
    let end = bytes.iter().rposition(|&b| b != b'\r' && b != b'\n');
    if let Some(i) = end {
        bytes[i] ^= 0x01;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corrupt_flips_the_last_byte_before_the_line_end() {
        let mut line = b"ok\r\n".to_vec();
        corrupt(&mut line);
        assert_eq!(line, b"oj\r\n");
        let mut packet = vec![0xFF, 0x10];
        corrupt(&mut packet);
        assert_eq!(packet, vec![0xFF, 0x11]);
    }

    #[test]
    fn outbox_releases_items_in_order_when_due() {
        let now = Instant::now();
        let mut out = Outbox::default();
        out.reply_at(now + Duration::from_millis(5), b"late".to_vec());
        out.echo(now, b"x");
        // The echo is queued behind the late reply and waits for it: order is preserved.
        assert!(out.pop_due(now).is_none());
        let later = now + Duration::from_millis(5);
        assert_eq!(out.pop_due(later).map(|o| o.bytes), Some(b"late".to_vec()));
        assert_eq!(out.pop_due(later).map(|o| o.bytes), Some(b"x".to_vec()));
    }
}
