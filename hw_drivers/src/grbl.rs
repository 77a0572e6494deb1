//! Driver for a stepper turntable on a GRBL 1.1 controller, X axis in degrees (`$100` steps
//! per degree). A pose is the table angle in radians, an absolute target wrapped into
//! `[0, 2π)`.
//!
//! On connect the driver wakes the controller (`\r\n\r\n`) and waits for the `Grbl 1.1`
//! banner, soft-resetting (0x18) when the controller is already running and prints none; it
//! then flushes, reads the settings (`$$`), checks the state (`?`) and unlocks an alarm with
//! `$X`, or homes with `$H` when asked to. A move is one line,
//! `G90 G53 G0 X<deg>` (or `G1 F<rate>`), answered `ok` or `error:N`; the driver then polls
//! `?` until the report says `Idle` at the target. `ALARM:N` (a hard or soft limit) makes the
//! move a fault and the next call soft-resets and unlocks (or homes) the controller first.
//! Positions are commanded in machine coordinates (`G53`), so work offsets do not matter, and
//! quantised to whole steps so the report can be compared with the target.

use crate::serial::{Link, deadline, ensure_open, note_failure};
use imsl_common::driver::{ActuatorDriver, DriverFault};
use imsl_common::msg::Fault;
use std::collections::BTreeMap;
use std::f64::consts::TAU;
use std::time::{Duration, Instant};

/// Options of the GRBL turntable driver.
#[derive(Clone, Debug, PartialEq)]
pub struct GrblOptions {
    /// Run the homing cycle (`$H`) on connect and after an alarm instead of unlocking with
    /// `$X`; needs `$22=1`.
    pub home: bool,
    /// Feed rate in degrees per minute for `G1` moves; `None` moves with `G0` at the maximum
    /// rate (`$110`).
    pub feed: Option<f64>,
    /// Map the table angle onto negative machine positions (`X = -degrees`), GRBL's native
    /// machine space, so soft limits (`$20=1`, envelope `[-$130, 0]`) can be used.
    pub reverse: bool,
    /// How long to wait for `ok`, a status report or a setting listing.
    pub reply_timeout: Duration,
    /// How long to wait for the banner after waking, and again after a soft reset.
    pub banner_timeout: Duration,
    /// Interval between status polls while the table moves.
    pub poll_interval: Duration,
    /// How long a homing cycle may take.
    pub homing_timeout: Duration,
}

impl Default for GrblOptions {
    fn default() -> Self {
        GrblOptions {
            home: false,
            feed: None,
            reverse: false,
            reply_timeout: Duration::from_secs(1),
            banner_timeout: Duration::from_secs(3),
            poll_interval: Duration::from_millis(50),
            homing_timeout: Duration::from_secs(60),
        }
    }
}

/// What the handshake learnt from the controller.
#[derive(Clone, Debug, PartialEq)]
pub struct GrblInfo {
    /// The banner, e.g. `Grbl 1.1h ['$' for help]`.
    pub banner: String,
    /// `$100`, steps per degree.
    pub steps_per_degree: f64,
    /// `$110`, maximum rate, degrees per minute.
    pub max_rate: f64,
    /// `$120`, acceleration, degrees per second squared.
    pub acceleration: f64,
    /// `$20`, soft limits enabled.
    pub soft_limits: bool,
    /// `$130`, maximum travel, degrees.
    pub max_travel: f64,
    /// `$22`, homing enabled.
    pub homing: bool,
}

/// The meaning of a GRBL 1.1 `error:N` code.
pub fn error_meaning(code: u32) -> &'static str {
    match code {
        1 => "G-code words consist of a letter and a value; letter was not found",
        2 => "missing the expected G-code word value or numeric value format is not valid",
        3 => "Grbl '$' system command was not recognized or supported",
        4 => "negative value received for an expected positive value",
        5 => "homing cycle is not enabled via settings ($22)",
        6 => "minimum step pulse time must be greater than 3 usec",
        7 => "EEPROM read failed; restoring affected settings to defaults",
        8 => "Grbl '$' command cannot be used unless Grbl is idle",
        9 => "G-code locked out during alarm or jog state",
        10 => "soft limits cannot be enabled without homing also enabled",
        11 => "max characters per line exceeded; line was not executed",
        12 => "'$' setting value would exceed the maximum step rate",
        13 => "safety door detected as opened",
        14 => "build info or startup line exceeded the EEPROM line length",
        15 => "jog target exceeds machine travel",
        16 => "jog command has no '=' or contains prohibited g-code",
        17 => "laser mode requires PWM output",
        20 => "unsupported or invalid g-code command found in block",
        21 => "more than one g-code command from the same modal group found in block",
        22 => "feed rate has not yet been set or is undefined",
        23 => "g-code command in block requires an integer value",
        24 => "more than one g-code command that requires axis words found in block",
        25 => "repeated g-code word found in block",
        26 => "no axis words found in block for a command that requires them",
        27 => "line number value is invalid",
        28 => "g-code command is missing a required value word",
        29 => "G59.x work coordinate systems are not supported",
        30 => "G53 only allowed with G0 and G1 motion modes",
        31 => "axis words found in block when no command or modal state uses them",
        32 => "G2 and G3 arcs require at least one in-plane axis word",
        33 => "motion command target is invalid",
        34 => "arc radius value is invalid",
        35 => "G2 and G3 arcs require at least one in-plane offset word",
        36 => "unused value words found in block",
        37 => "G43.1 dynamic tool length offset is not assigned to the tool length axis",
        38 => "tool number greater than max supported value",
        _ => "unknown error code",
    }
}

/// The meaning of a GRBL 1.1 `ALARM:N` code, and whether it is a limit.
pub fn alarm_meaning(code: u32) -> (&'static str, bool) {
    match code {
        1 => (
            "hard limit triggered; position may be lost, re-homing is recommended",
            true,
        ),
        2 => (
            "soft limit: the motion target exceeds the machine travel",
            true,
        ),
        3 => ("reset while in motion; position may be lost", false),
        4 => ("probe fail: probe not in the expected initial state", false),
        5 => ("probe fail: probe did not contact the workpiece", false),
        6 => ("homing fail: reset during the homing cycle", false),
        7 => ("homing fail: safety door opened during homing", false),
        8 => (
            "homing fail: pull-off failed to clear the limit switch",
            false,
        ),
        9 => ("homing fail: could not find the limit switch", false),
        _ => ("unknown alarm", false),
    }
}

/// A parsed status report.
#[derive(Clone, Debug, PartialEq)]
struct Report {
    /// `Idle`, `Run`, `Hold`, `Alarm`, ... (without the `:n` sub-state).
    state: String,
    /// Machine X position, degrees (from `MPos`, or `WPos` plus the last `WCO`).
    x: f64,
}

/// Parses `<Idle|MPos:45.000,0.000,0.000|FS:0,0|WCO:...>`, updating `wco` when present.
fn parse_report(line: &str, wco: &mut [f64; 3]) -> Option<Report> {
    let body = line.trim().strip_prefix('<')?.strip_suffix('>')?;
    let mut fields = body.split('|');
    let state = fields.next()?.split(':').next()?.to_string();
    let triple = |v: &str| -> Option<[f64; 3]> {
        // `nan` and `inf` parse as floats but are no position (a garbled report).
        let mut it = v
            .split(',')
            .map(|x| x.parse::<f64>().ok().filter(|x| x.is_finite()));
        Some([it.next()??, it.next()??, it.next()??])
    };
    let mut mpos = None;
    let mut wpos = None;
    for f in fields {
        if let Some(v) = f.strip_prefix("MPos:") {
            mpos = Some(triple(v)?);
        } else if let Some(v) = f.strip_prefix("WPos:") {
            wpos = Some(triple(v)?);
        } else if let Some(v) = f.strip_prefix("WCO:") {
            *wco = triple(v)?;
        }
    }
    let x = match (mpos, wpos) {
        (Some(m), _) => m[0],
        (None, Some(w)) => w[0] + wco[0],
        (None, None) => return None,
    };
    Some(Report { state, x })
}

/// The answer to a line.
enum LineReply {
    Ok,
    Error(u32),
    Alarm(u32),
}

/// The GRBL turntable driver.
pub struct GrblDriver {
    device: String,
    baud: u32,
    opts: GrblOptions,
    link: Option<Link>,
    info: GrblInfo,
    wco: [f64; 3],
    /// Last reported machine X, degrees.
    last_x: Option<f64>,
    resync: bool,
    /// The controller raised an alarm and needs a reset and an unlock.
    alarm: Option<u32>,
}

impl GrblDriver {
    /// Opens `device` at `baud` and runs the handshake.
    pub fn open(device: &str, baud: u32, opts: GrblOptions) -> Result<GrblDriver, DriverFault> {
        let describe = format!("grbl:{device}@{baud}");
        if let Some(f) = opts.feed
            && !(f.is_finite() && f > 0.0)
        {
            return Err(DriverFault::new(
                Fault::Device,
                format!(
                    "{describe}: option feed = {f}: expected a positive rate in degrees per minute"
                ),
            ));
        }
        for (name, d) in [
            ("reply_timeout", opts.reply_timeout),
            ("banner_timeout", opts.banner_timeout),
            ("poll_interval", opts.poll_interval),
            ("homing_timeout", opts.homing_timeout),
        ] {
            if d.is_zero() {
                return Err(DriverFault::new(
                    Fault::Device,
                    format!("{describe}: option {name} must be positive"),
                ));
            }
        }
        let mut driver = GrblDriver {
            device: device.to_string(),
            baud,
            opts,
            link: None,
            info: GrblInfo {
                banner: String::new(),
                steps_per_degree: 1.0,
                max_rate: 1.0,
                acceleration: 0.0,
                soft_limits: false,
                max_travel: 0.0,
                homing: false,
            },
            wco: [0.0; 3],
            last_x: None,
            resync: true,
            alarm: None,
        };
        driver.ready()?;
        Ok(driver)
    }

    /// The controller as the last handshake found it.
    pub fn info(&self) -> &GrblInfo {
        &self.info
    }

    /// The machine X target (degrees, a whole number of steps) for `theta`, refused with
    /// [`Fault::Limit`] outside the soft-limit envelope when soft limits are on.
    pub fn target_for(&self, theta: f64) -> Result<f64, DriverFault> {
        if !theta.is_finite() {
            return Err(self.fault(
                Fault::Limit,
                format!("target {theta} is not a finite angle"),
            ));
        }
        let spd = self.info.steps_per_degree;
        let turn = (360.0 * spd).round();
        let mut steps = (wrap(theta).to_degrees() * spd).round();
        if steps >= turn {
            steps = 0.0;
        }
        let deg = steps / spd;
        let x = if self.opts.reverse { -deg } else { deg };
        let x = if x == 0.0 { 0.0 } else { x };
        if self.info.soft_limits
            && self.info.max_travel > 0.0
            && (x > 0.0 || x < -self.info.max_travel)
        {
            return Err(self.fault(
                Fault::Limit,
                format!(
                    "target {theta} rad is machine X {x:.4} deg, outside the soft limits [-{}, 0]{}",
                    self.info.max_travel,
                    if self.opts.reverse { "" } else { " (option reverse maps angles onto negative X)" }
                ),
            ));
        }
        Ok(x)
    }

    fn describe_str(&self) -> String {
        format!("grbl:{}@{}", self.device, self.baud)
    }

    fn fault(&self, fault: Fault, message: impl AsRef<str>) -> DriverFault {
        DriverFault::new(
            fault,
            format!("{}: {}", self.describe_str(), message.as_ref()),
        )
    }

    fn link(&mut self) -> Result<&mut Link, DriverFault> {
        let describe = self.describe_str();
        self.link.as_mut().ok_or_else(|| {
            DriverFault::new(
                Fault::Disconnected,
                format!("{describe}: the port is not open"),
            )
        })
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), DriverFault> {
        let describe = self.describe_str();
        self.link()?.send(&describe, bytes)
    }

    fn read_line(&mut self, until: Instant) -> Result<Option<String>, DriverFault> {
        let describe = self.describe_str();
        self.link()?.read_line(&describe, until)
    }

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
            self.alarm = None;
        }
        if self.alarm.is_some() {
            let r = self.recover();
            self.settle(r)?;
            self.alarm = None;
        }
        Ok(())
    }

    fn settle<T>(&mut self, r: Result<T, DriverFault>) -> Result<T, DriverFault> {
        if let Err(e) = &r {
            note_failure(&mut self.link, &mut self.resync, e.fault);
        }
        r
    }

    /// Waits for the banner; with `alive_is_enough`, an `ok` (the controller answering the
    /// wake-up lines without having reset) ends the wait early with `Ok(None)`.
    fn wait_banner(&mut self, alive_is_enough: bool) -> Result<Option<String>, DriverFault> {
        let until = deadline(self.opts.banner_timeout);
        while let Some(line) = self.read_line(until)? {
            if line.starts_with("Grbl ") {
                return Ok(Some(line));
            }
            if alive_is_enough && line == "ok" {
                return Ok(None);
            }
        }
        Ok(None)
    }

    /// Waits briefly for trailing output and discards it.
    fn flush(&mut self) -> Result<(), DriverFault> {
        std::thread::sleep(Duration::from_millis(50));
        self.link()?.clear_input();
        Ok(())
    }

    fn soft_reset(&mut self) -> Result<String, DriverFault> {
        self.link()?.clear_input();
        self.send(&[0x18])?;
        match self.wait_banner(false)? {
            Some(banner) => Ok(banner),
            None => Err(self.fault(
                Fault::Timeout,
                format!(
                    "no 'Grbl 1.1' banner within {} ms of a soft reset",
                    self.opts.banner_timeout.as_millis()
                ),
            )),
        }
    }

    fn handshake(&mut self) -> Result<(), DriverFault> {
        self.link()?.clear_input();
        self.send(b"\r\n\r\n")?;
        let banner = match self.wait_banner(true)? {
            Some(b) => b,
            None => self.soft_reset()?,
        };
        if !banner.starts_with("Grbl 1.1") {
            return Err(self.fault(
                Fault::Device,
                format!("unsupported firmware '{banner}'; expected Grbl 1.1"),
            ));
        }
        self.flush()?;
        let settings = self.read_settings()?;
        let get = |n: u16| -> Result<f64, DriverFault> {
            settings
                .get(&n)
                .copied()
                .ok_or_else(|| self.fault(Fault::Device, format!("'$$' did not list ${n}")))
        };
        let info = GrblInfo {
            banner,
            steps_per_degree: get(100)?,
            max_rate: get(110)?,
            acceleration: get(120)?,
            soft_limits: get(20)? != 0.0,
            max_travel: get(130)?,
            homing: get(22)? != 0.0,
        };
        if get(13)? != 0.0 {
            return Err(self.fault(
                Fault::Device,
                "$13=1 reports positions in inches; the turntable needs $13=0",
            ));
        }
        if !(info.steps_per_degree > 0.0 && info.max_rate > 0.0) {
            return Err(self.fault(
                Fault::Device,
                format!(
                    "$100 = {} and $110 = {} must be positive",
                    info.steps_per_degree, info.max_rate
                ),
            ));
        }
        if self.opts.home && !info.homing {
            return Err(self.fault(
                Fault::Device,
                "option home needs the homing cycle enabled ($22=1)",
            ));
        }
        self.info = info;
        self.wco = [0.0; 3];
        self.last_x = None;
        let report = self.status()?;
        if report.state == "Alarm" || self.opts.home {
            self.unlock()?;
        }
        Ok(())
    }

    /// Clears an alarm: a soft reset (needed after a limit locks the controller), then `$H`
    /// or `$X`.
    fn recover(&mut self) -> Result<(), DriverFault> {
        self.soft_reset()?;
        self.flush()?;
        self.last_x = None;
        self.unlock()
    }

    fn unlock(&mut self) -> Result<(), DriverFault> {
        if self.opts.home {
            self.command("$H", self.opts.homing_timeout)
        } else {
            self.command("$X", self.opts.reply_timeout)
        }
    }

    fn read_settings(&mut self) -> Result<BTreeMap<u16, f64>, DriverFault> {
        self.send(b"$$\n")?;
        let until = deadline(self.opts.reply_timeout);
        let mut settings = BTreeMap::new();
        loop {
            let Some(line) = self.read_line(until)? else {
                return Err(self.fault(Fault::Timeout, "no complete reply to '$$'"));
            };
            if let Some((n, v)) = line.strip_prefix('$').and_then(|l| l.split_once('='))
                && let (Ok(n), Ok(v)) = (n.parse::<u16>(), v.trim().parse::<f64>())
            {
                settings.insert(n, v);
            } else if line == "ok" && !settings.is_empty() {
                return Ok(settings);
            } else if let Some(code) = line.strip_prefix("error:") {
                let code = code.parse().unwrap_or(0);
                return Err(self.fault(
                    Fault::Device,
                    format!("'$$' failed: error:{code} ({})", error_meaning(code)),
                ));
            }
            // Anything else (a late ok, a message) is not part of the listing.
        }
    }

    /// Sends one line and waits for its `ok`.
    fn command(&mut self, line: &str, timeout: Duration) -> Result<(), DriverFault> {
        self.send(format!("{line}\n").as_bytes())?;
        match self.line_reply(line, timeout)? {
            LineReply::Ok => Ok(()),
            LineReply::Error(code) => Err(self.fault(
                if code == 15 {
                    Fault::Limit
                } else {
                    Fault::Device
                },
                format!("'{line}' failed: error:{code} ({})", error_meaning(code)),
            )),
            LineReply::Alarm(code) => Err(self.alarm_fault(code, line)),
        }
    }

    fn alarm_fault(&mut self, code: u32, during: &str) -> DriverFault {
        self.alarm = Some(code);
        let (meaning, limit) = alarm_meaning(code);
        self.fault(
            if limit { Fault::Limit } else { Fault::Device },
            format!("ALARM:{code} during '{during}' ({meaning}); the controller will be reset and unlocked"),
        )
    }

    fn line_reply(&mut self, line: &str, timeout: Duration) -> Result<LineReply, DriverFault> {
        let until = deadline(timeout);
        loop {
            let Some(reply) = self.read_line(until)? else {
                return Err(self.fault(
                    Fault::Timeout,
                    format!("no reply to '{line}' within {} ms", timeout.as_millis()),
                ));
            };
            if reply == "ok" {
                return Ok(LineReply::Ok);
            }
            if let Some(code) = reply.strip_prefix("error:") {
                return Ok(LineReply::Error(code.trim().parse().unwrap_or(0)));
            }
            if let Some(code) = reply.strip_prefix("ALARM:") {
                return Ok(LineReply::Alarm(code.trim().parse().unwrap_or(0)));
            }
            if reply.starts_with("Grbl ") {
                return Err(self.unexpected_reset());
            }
        }
    }

    fn unexpected_reset(&mut self) -> DriverFault {
        self.resync = true;
        self.fault(
            Fault::Device,
            "the controller reset itself (banner received); position may be lost",
        )
    }

    /// Polls `?` once.
    fn status(&mut self) -> Result<Report, DriverFault> {
        self.send(b"?")?;
        let until = deadline(self.opts.reply_timeout);
        loop {
            let Some(line) = self.read_line(until)? else {
                return Err(self.fault(Fault::Timeout, "no status report"));
            };
            if let Some(report) = parse_report(&line, &mut self.wco) {
                self.last_x = Some(report.x);
                return Ok(report);
            }
            if let Some(code) = line.strip_prefix("ALARM:") {
                let code = code.trim().parse().unwrap_or(0);
                return Err(self.alarm_fault(code, "?"));
            }
            if line.starts_with("Grbl ") {
                return Err(self.unexpected_reset());
            }
        }
    }

    fn move_to(&mut self, x: f64) -> Result<f64, DriverFault> {
        let from = match self.last_x {
            Some(x) => x,
            None => self.status()?.x,
        };
        let (word, rate) = match self.opts.feed {
            Some(f) => (format!("G1 F{f:.3}"), f.min(self.info.max_rate)),
            None => ("G0".to_string(), self.info.max_rate),
        };
        let line = format!("G90 G53 {word} X{x:.5}");
        self.command(&line, self.opts.reply_timeout)?;
        let v = rate / 60.0;
        let ramp = if self.info.acceleration > 0.0 {
            v / self.info.acceleration
        } else {
            0.0
        };
        let expected = (x - from).abs() / v + ramp;
        let until = deadline(self.opts.reply_timeout + Duration::from_secs_f64(2.0 * expected));
        let tolerance = (0.5 / self.info.steps_per_degree).max(0.0006);
        let mut idle_elsewhere = 0;
        loop {
            let report = self.status()?;
            match report.state.as_str() {
                "Idle" if (report.x - x).abs() <= tolerance => return Ok(report.x),
                "Idle" => {
                    idle_elsewhere += 1;
                    if idle_elsewhere >= 3 {
                        return Err(self.fault(
                            Fault::Device,
                            format!(
                                "the table stopped at X {:.3} deg, not at the target {x:.3} deg",
                                report.x
                            ),
                        ));
                    }
                }
                "Alarm" => {
                    self.alarm = Some(0);
                    return Err(self.fault(
                        Fault::Device,
                        "the controller entered the alarm state during the move",
                    ));
                }
                _ => idle_elsewhere = 0,
            }
            if Instant::now() >= until {
                return Err(self.fault(
                    Fault::Timeout,
                    format!(
                        "the move to X {x:.3} deg did not finish (state {})",
                        report.state
                    ),
                ));
            }
            std::thread::sleep(self.opts.poll_interval);
        }
    }

    /// The table angle for machine X `x` degrees.
    fn theta_of(&self, x: f64) -> f64 {
        let deg = if self.opts.reverse { -x } else { x };
        wrap(deg.to_radians())
    }
}

/// `theta` wrapped into `[0, 2π)`.
fn wrap(theta: f64) -> f64 {
    let w = theta.rem_euclid(TAU);
    if w >= TAU { 0.0 } else { w }
}

impl ActuatorDriver for GrblDriver {
    fn describe(&self) -> String {
        self.describe_str()
    }

    fn pose(&mut self) -> Result<f64, DriverFault> {
        self.ready()?;
        let r = self.status();
        let report = self.settle(r)?;
        Ok(self.theta_of(report.x))
    }

    fn execute(&mut self, _k: u64, _action: u32, theta: f64) -> Result<f64, DriverFault> {
        self.ready()?;
        let x = self.target_for(theta)?;
        let r = self.move_to(x);
        let reached = self.settle(r)?;
        Ok(self.theta_of(reached))
    }
}

#[cfg(test)]
mod tests;
