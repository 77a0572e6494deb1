//! Driver for FLIR / Directed Perception PTU-D46/E46 pan-tilt units (ASCII protocol), moving
//! the pan axis: a pose is the pan angle in radians, converted to steps from the resolution the
//! unit reports.
//!
//! On connect the driver selects terse feedback (`FT`), echo off (`ED`), independent mode
//! (`CI`) and enforced limits (`LE`), queries the pan resolution (`PR`) and limits (`PN`,
//! `PX`), optionally sets the speed (`PS`), and reads the speed back for its timeouts. A move is
//! `PP<steps>` then `A` (await completion) then `PP` (position query). Replies are `*`,
//! `* <value>` or `! <message>`; `!P`/`!T` (an axis met its limit switch, position lost) may
//! precede any of them and make the move a [`Fault::Limit`]; the unit is then reset (`R`)
//! before the next move. A timeout makes the next call resynchronise (flush and handshake
//! again); a lost port makes the next call reopen the device.

use crate::serial::{Link, deadline, ensure_open, note_failure};
use imsl_common::driver::{ActuatorDriver, DriverFault};
use imsl_common::msg::Fault;
use std::f64::consts::PI;
use std::time::Duration;

/// Radians per arc-second.
const RAD_PER_ARCSEC: f64 = PI / (180.0 * 3600.0);

/// Options of the PTU driver.
#[derive(Clone, Debug, PartialEq)]
pub struct PtuOptions {
    /// How long to wait for the reply to a command that does not wait for motion.
    pub reply_timeout: Duration,
    /// Pan speed to set on connect (`PS`), radians per second; `None` keeps the unit's speed.
    pub speed: Option<f64>,
    /// How long a reset (`R`, run after a limit hit) may take.
    pub reset_timeout: Duration,
}

impl Default for PtuOptions {
    fn default() -> Self {
        PtuOptions {
            reply_timeout: Duration::from_secs(1),
            speed: None,
            reset_timeout: Duration::from_secs(60),
        }
    }
}

/// What the handshake learnt about the pan axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PanAxis {
    /// Radians per step.
    pub resolution: f64,
    /// Lower limit in steps (`PN`).
    pub min_steps: i64,
    /// Upper limit in steps (`PX`).
    pub max_steps: i64,
    /// Speed in steps per second (`PS`).
    pub speed: f64,
}

impl PanAxis {
    /// The limits in radians.
    pub fn limits(&self) -> (f64, f64) {
        (
            self.min_steps as f64 * self.resolution,
            self.max_steps as f64 * self.resolution,
        )
    }
}

/// A reply to one command.
#[derive(Clone, Debug, PartialEq)]
enum Reply {
    /// `*` with the text after it (empty for a bare acknowledgement).
    Ok(String),
    /// `!` with the message after it.
    Error(String),
}

/// One received line, split into limit-hit markers and the reply they preceded.
#[derive(Clone, Debug, Default, PartialEq)]
struct Line {
    /// Axes (`'P'`, `'T'`) whose limit switch was hit.
    hits: Vec<char>,
    reply: Option<Reply>,
}

/// Splits a line: anything before the first `*` or `!` is echoed input; `!P`/`!T` are limit
/// markers; then comes `*...` or `! ...`.
fn parse_line(line: &str) -> Line {
    let mut out = Line::default();
    let Some(start) = line.find(['*', '!']) else {
        return out;
    };
    let mut rest = &line[start..];
    loop {
        let mut chars = rest.chars();
        match (chars.next(), chars.next()) {
            (Some('!'), Some(axis @ ('P' | 'T'))) => {
                out.hits.push(axis);
                rest = &rest[2..];
            }
            (Some('*'), _) => {
                out.reply = Some(Reply::Ok(rest[1..].trim().to_string()));
                return out;
            }
            (Some('!'), _) => {
                out.reply = Some(Reply::Error(rest[1..].trim().to_string()));
                return out;
            }
            _ => return out,
        }
    }
}

/// The first number in a reply's text (`185.1428`, `-3090`, or the number inside a verbose
/// sentence such as `Current Pan position is 12`).
fn first_number(text: &str) -> Option<f64> {
    // `nan` and `inf` parse as floats but are no position (a garbled reply).
    text.split_whitespace()
        .find_map(|w| w.parse::<f64>().ok().filter(|x| x.is_finite()))
}

/// Reads lines until one carries a reply; returns it with the limit markers seen on the way.
fn read_reply(
    link: &mut Link,
    describe: &str,
    cmd: &str,
    timeout: Duration,
) -> Result<(Vec<char>, Reply), DriverFault> {
    let until = deadline(timeout);
    let mut hits = Vec::new();
    loop {
        let Some(text) = link.read_line(describe, until)? else {
            return Err(DriverFault::new(
                Fault::Timeout,
                format!(
                    "{describe}: no reply to '{cmd}' within {} ms",
                    timeout.as_millis()
                ),
            ));
        };
        let line = parse_line(&text);
        hits.extend(line.hits);
        if let Some(reply) = line.reply {
            return Ok((hits, reply));
        }
    }
}

/// The PTU pan-axis driver.
pub struct PtuDriver {
    device: String,
    baud: u32,
    opts: PtuOptions,
    link: Option<Link>,
    axis: PanAxis,
    /// Last position the unit reported, steps.
    last_steps: Option<i64>,
    resync: bool,
    reset_needed: bool,
}

impl PtuDriver {
    /// Opens `device` at `baud` and runs the handshake.
    pub fn open(device: &str, baud: u32, opts: PtuOptions) -> Result<PtuDriver, DriverFault> {
        let describe = format!("ptu:{device}@{baud}");
        if opts.reply_timeout.is_zero() || opts.reset_timeout.is_zero() {
            return Err(DriverFault::new(
                Fault::Device,
                format!("{describe}: reply_timeout and reset_timeout must be positive"),
            ));
        }
        if let Some(s) = opts.speed
            && !(s.is_finite() && s > 0.0)
        {
            return Err(DriverFault::new(
                Fault::Device,
                format!("{describe}: option speed = {s}: expected a positive speed in rad/s"),
            ));
        }
        let mut driver = PtuDriver {
            device: device.to_string(),
            baud,
            opts,
            link: None,
            axis: PanAxis {
                resolution: 0.0,
                min_steps: 0,
                max_steps: 0,
                speed: 1.0,
            },
            last_steps: None,
            resync: true,
            reset_needed: false,
        };
        driver.ready()?;
        Ok(driver)
    }

    /// The pan axis as the last handshake found it.
    pub fn pan_axis(&self) -> PanAxis {
        self.axis
    }

    /// Steps for `theta`, refused with [`Fault::Limit`] beyond the unit's limits.
    pub fn steps_for(&self, theta: f64) -> Result<i64, DriverFault> {
        let steps = (theta / self.axis.resolution).round();
        if !steps.is_finite()
            || steps < self.axis.min_steps as f64
            || steps > self.axis.max_steps as f64
        {
            let (lo, hi) = self.axis.limits();
            return Err(DriverFault::new(
                Fault::Limit,
                format!(
                    "{}: pan target {theta} rad is outside the unit's limits [{lo:.5}, {hi:.5}] rad \
                     ([{}, {}] steps)",
                    self.describe_str(),
                    self.axis.min_steps,
                    self.axis.max_steps
                ),
            ));
        }
        Ok(steps as i64)
    }

    /// Connects, resynchronises and resets as needed.
    fn ready(&mut self) -> Result<(), DriverFault> {
        let describe = self.describe_str();
        ensure_open(
            &mut self.link,
            &mut self.resync,
            &describe,
            &self.device,
            self.baud,
        )?;
        if self.resync {
            let r = self.handshake();
            self.settle(r)?;
            self.resync = false;
        }
        if self.reset_needed {
            let r = self.reset();
            self.settle(r)?;
            self.reset_needed = false;
        }
        Ok(())
    }

    /// Records what a failure means for the next call, and passes the result on.
    fn settle<T>(&mut self, r: Result<T, DriverFault>) -> Result<T, DriverFault> {
        if let Err(e) = &r {
            note_failure(&mut self.link, &mut self.resync, e.fault);
        }
        r
    }

    fn handshake(&mut self) -> Result<(), DriverFault> {
        if let Some(link) = self.link.as_mut() {
            link.clear_input();
        }
        for cmd in ["FT", "ED", "CI", "LE"] {
            self.expect_ok(cmd, self.opts.reply_timeout)?;
        }
        let arcsec = self.query_number("PR")?;
        if !(arcsec.is_finite() && arcsec > 0.0) {
            return Err(self.fault(
                Fault::Device,
                format!("PR reported a resolution of {arcsec} arc-seconds"),
            ));
        }
        let resolution = arcsec * RAD_PER_ARCSEC;
        let min_steps = self.query_number("PN")?.round() as i64;
        let max_steps = self.query_number("PX")?.round() as i64;
        if min_steps >= max_steps {
            return Err(self.fault(
                Fault::Device,
                format!("the unit reports limits PN {min_steps} >= PX {max_steps}"),
            ));
        }
        if let Some(speed) = self.opts.speed {
            let steps = (speed / resolution).round().max(1.0);
            self.expect_ok(&format!("PS{steps:.0}"), self.opts.reply_timeout)?;
        }
        let speed = self.query_number("PS")?;
        if !(speed.is_finite() && speed > 0.0) {
            return Err(self.fault(
                Fault::Device,
                format!("PS reported a speed of {speed} positions/s"),
            ));
        }
        self.axis = PanAxis {
            resolution,
            min_steps,
            max_steps,
            speed,
        };
        self.last_steps = None;
        Ok(())
    }

    /// Runs the reset sweep that restores synchrony after a limit hit.
    fn reset(&mut self) -> Result<(), DriverFault> {
        if let Some(link) = self.link.as_mut() {
            link.clear_input();
        }
        // The sweep meets every limit switch on purpose: its markers are expected.
        if let (_, Reply::Error(msg)) = self.exchange("R", self.opts.reset_timeout, false)? {
            return Err(self.refused("R", &msg));
        }
        // Limits are found anew by the reset.
        self.handshake()
    }

    fn describe_str(&self) -> String {
        format!("ptu:{}@{}", self.device, self.baud)
    }

    fn fault(&self, fault: Fault, message: impl AsRef<str>) -> DriverFault {
        DriverFault::new(
            fault,
            format!("{}: {}", self.describe_str(), message.as_ref()),
        )
    }

    /// Sends `cmd` and returns the reply with the limit markers that preceded it. With
    /// `value`, a bare `*` is taken for a late acknowledgement of an earlier command (a query
    /// in terse mode always carries a value) and skipped.
    fn exchange(
        &mut self,
        cmd: &str,
        timeout: Duration,
        value: bool,
    ) -> Result<(Vec<char>, Reply), DriverFault> {
        let describe = self.describe_str();
        let link = self.link.as_mut().ok_or_else(|| {
            DriverFault::new(
                Fault::Disconnected,
                format!("{describe}: the port is not open"),
            )
        })?;
        link.send(&describe, format!("{cmd} ").as_bytes())?;
        let until = deadline(timeout);
        loop {
            let left = until.saturating_duration_since(std::time::Instant::now());
            let (hits, reply) = read_reply(link, &describe, cmd, left)?;
            if !(value && reply == Reply::Ok(String::new()) && hits.is_empty()) {
                return Ok((hits, reply));
            }
        }
    }

    /// Sends `cmd` and returns its reply, turning limit markers into a [`Fault::Limit`].
    fn transact(
        &mut self,
        cmd: &str,
        timeout: Duration,
        value: bool,
    ) -> Result<Reply, DriverFault> {
        let (hits, reply) = self.exchange(cmd, timeout, value)?;
        if hits.is_empty() {
            return Ok(reply);
        }
        self.reset_needed = true;
        let axes: Vec<&str> = hits
            .iter()
            .map(|a| if *a == 'P' { "pan" } else { "tilt" })
            .collect();
        Err(self.fault(
            Fault::Limit,
            format!(
                "the {} axis hit its limit switch during '{cmd}' (position lost); the unit \
                 will be reset before the next move",
                axes.join(" and ")
            ),
        ))
    }

    fn expect_ok(&mut self, cmd: &str, timeout: Duration) -> Result<String, DriverFault> {
        self.expect(cmd, timeout, false)
    }

    fn expect(&mut self, cmd: &str, timeout: Duration, value: bool) -> Result<String, DriverFault> {
        match self.transact(cmd, timeout, value)? {
            Reply::Ok(text) => Ok(text),
            Reply::Error(msg) => Err(self.refused(cmd, &msg)),
        }
    }

    /// The fault for an error reply to `cmd`: a refused position is a limit.
    fn refused(&self, cmd: &str, msg: &str) -> DriverFault {
        let limit = msg.contains("allowable") || msg.contains("limit");
        let fault = if limit { Fault::Limit } else { Fault::Device };
        self.fault(fault, format!("'{cmd}' refused: ! {msg}"))
    }

    fn query_number(&mut self, cmd: &str) -> Result<f64, DriverFault> {
        let text = self.expect(cmd, self.opts.reply_timeout, true)?;
        first_number(&text).ok_or_else(|| {
            self.fault(
                Fault::Device,
                format!("'{cmd}' answered '* {text}', expected a number"),
            )
        })
    }

    fn query_steps(&mut self) -> Result<i64, DriverFault> {
        let steps = self.query_number("PP")?.round() as i64;
        self.last_steps = Some(steps);
        Ok(steps)
    }

    fn move_to(&mut self, steps: i64) -> Result<f64, DriverFault> {
        let from = match self.last_steps {
            Some(s) => s,
            None => self.query_steps()?,
        };
        self.expect_ok(&format!("PP{steps}"), self.opts.reply_timeout)?;
        let travel = (steps as f64 - from as f64).abs() / self.axis.speed;
        let timeout = self.opts.reply_timeout + Duration::from_secs_f64(2.0 * travel);
        self.expect_ok("A", timeout)?;
        let reached = self.query_steps()?;
        Ok(reached as f64 * self.axis.resolution)
    }
}

impl ActuatorDriver for PtuDriver {
    fn describe(&self) -> String {
        self.describe_str()
    }

    fn pose(&mut self) -> Result<f64, DriverFault> {
        self.ready()?;
        let r = self.query_steps();
        let steps = self.settle(r)?;
        Ok(steps as f64 * self.axis.resolution)
    }

    fn execute(&mut self, _k: u64, _action: u32, theta: f64) -> Result<f64, DriverFault> {
        self.ready()?;
        let steps = self.steps_for(theta)?;
        let r = self.move_to(steps);
        self.settle(r)
    }
}

#[cfg(test)]
mod tests;
