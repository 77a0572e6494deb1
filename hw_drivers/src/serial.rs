//! Serial-port plumbing shared by the hardware drivers: exclusive opening, reads bounded by a
//! deadline, and the mapping of port errors onto driver faults.

use imsl_common::driver::DriverFault;
use imsl_common::msg::Fault;
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

/// How long a driver waits after failing to reopen its port before it reports the fault, so a
/// pipeline that retries every failed command does not spin while the device is unplugged.
pub(crate) const REOPEN_PAUSE: Duration = Duration::from_millis(200);

/// Opens the port of a driver if it is closed; a fresh port always needs a handshake, so
/// `resync` is set. A failed reopen reports its fault after [`REOPEN_PAUSE`].
pub(crate) fn ensure_open(
    link: &mut Option<Link>,
    resync: &mut bool,
    describe: &str,
    device: &str,
    baud: u32,
) -> Result<(), DriverFault> {
    if link.is_none() {
        match Link::open(describe, device, baud) {
            Ok(l) => *link = Some(l),
            Err(e) => {
                std::thread::sleep(REOPEN_PAUSE);
                return Err(e);
            }
        }
        *resync = true;
    }
    Ok(())
}

/// Records what a failed exchange means for a driver's next call: a lost port is dropped (the
/// next call reopens it), and a lost port or a timeout forces a new handshake.
pub(crate) fn note_failure(link: &mut Option<Link>, resync: &mut bool, fault: Fault) {
    match fault {
        Fault::Disconnected => {
            *link = None;
            *resync = true;
        }
        Fault::Timeout => *resync = true,
        _ => {}
    }
}

/// An open, exclusively locked serial port with a receive buffer.
pub(crate) struct Link {
    port: TTYPort,
    rx: Vec<u8>,
}

impl Link {
    /// Opens `device` at `baud` (8N1, no flow control) with an exclusive lock and discards
    /// whatever the device sent before.
    pub(crate) fn open(describe: &str, device: &str, baud: u32) -> Result<Link, DriverFault> {
        let port = serialport::new(device, baud)
            .timeout(Duration::from_millis(50))
            .open_native()
            .map_err(|e| open_fault(describe, device, &e))?;
        let mut link = Link {
            port,
            rx: Vec::new(),
        };
        link.clear_input();
        Ok(link)
    }

    /// Discards buffered input, both ours and the kernel's.
    pub(crate) fn clear_input(&mut self) {
        // Clearing can only fail on a port that is already gone; the next read reports that.
        let _ = self.port.clear(ClearBuffer::Input);
        self.rx.clear();
    }

    /// Writes all of `bytes`.
    pub(crate) fn send(&mut self, describe: &str, bytes: &[u8]) -> Result<(), DriverFault> {
        self.port
            .set_timeout(Duration::from_millis(500))
            .map_err(|e| {
                DriverFault::new(
                    Fault::Disconnected,
                    format!("{describe}: cannot configure port: {e}"),
                )
            })?;
        self.port
            .write_all(bytes)
            .map_err(|e| io_fault(describe, "write", &e))
    }

    /// The bytes received and not yet consumed.
    pub(crate) fn buffer(&mut self) -> &mut Vec<u8> {
        &mut self.rx
    }

    /// Waits until more bytes arrive or `deadline` passes; returns whether bytes arrived.
    pub(crate) fn fill(&mut self, describe: &str, deadline: Instant) -> Result<bool, DriverFault> {
        let now = Instant::now();
        if now >= deadline {
            return Ok(false);
        }
        let wait = (deadline - now).max(Duration::from_millis(1));
        self.port.set_timeout(wait).map_err(|e| {
            DriverFault::new(
                Fault::Disconnected,
                format!("{describe}: cannot configure port: {e}"),
            )
        })?;
        let mut chunk = [0u8; 512];
        match self.port.read(&mut chunk) {
            Ok(0) => Err(DriverFault::new(
                Fault::Disconnected,
                format!("{describe}: the port was closed by the other end"),
            )),
            Ok(n) => {
                self.rx.extend_from_slice(&chunk[..n]);
                Ok(true)
            }
            Err(e) if e.kind() == io::ErrorKind::TimedOut => Ok(false),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(true),
            Err(e) => Err(io_fault(describe, "read", &e)),
        }
    }

    /// Reads one line (terminated by `\n`, with any `\r` removed); `None` if `deadline` passes
    /// first. Bytes that are not valid UTF-8 are replaced, so a garbled line still arrives.
    pub(crate) fn read_line(
        &mut self,
        describe: &str,
        deadline: Instant,
    ) -> Result<Option<String>, DriverFault> {
        loop {
            if let Some(end) = self.rx.iter().position(|&b| b == b'\n') {
                let line: Vec<u8> = self.rx.drain(..=end).collect();
                let text = String::from_utf8_lossy(&line).replace(['\r', '\n'], "");
                return Ok(Some(text));
            }
            if !self.fill(describe, deadline)? {
                return Ok(None);
            }
        }
    }
}

/// The fault for a failed open: a missing device reads as unplugged, a locked one as a device
/// error naming the lock.
fn open_fault(describe: &str, device: &str, e: &serialport::Error) -> DriverFault {
    use serialport::ErrorKind as K;
    match e.kind() {
        K::NoDevice => DriverFault::new(
            Fault::Device,
            format!(
                "{describe}: cannot open {device}: it is in use by another process \
                 (exclusive lock) or is not a serial device ({e})"
            ),
        ),
        K::Io(io::ErrorKind::NotFound) => DriverFault::new(
            Fault::Disconnected,
            format!("{describe}: cannot open {device}: no such device (unplugged?)"),
        ),
        K::Io(io::ErrorKind::PermissionDenied) => DriverFault::new(
            Fault::Device,
            format!(
                "{describe}: cannot open {device}: permission denied (is the user in the dialout group?)"
            ),
        ),
        K::InvalidInput => DriverFault::new(
            Fault::Device,
            format!("{describe}: cannot open {device}: {e}"),
        ),
        _ => DriverFault::new(
            Fault::Disconnected,
            format!("{describe}: cannot open {device}: {e}"),
        ),
    }
}

/// The fault for a failed read or write: a timeout stays a timeout, anything else means the
/// port is gone.
fn io_fault(describe: &str, what: &str, e: &io::Error) -> DriverFault {
    if e.kind() == io::ErrorKind::TimedOut {
        DriverFault::new(Fault::Timeout, format!("{describe}: {what} timed out"))
    } else {
        DriverFault::new(
            Fault::Disconnected,
            format!("{describe}: {what} failed: {e}"),
        )
    }
}

/// A deadline `d` from now.
pub(crate) fn deadline(d: Duration) -> Instant {
    Instant::now() + d
}
