//! A simulated GRBL 1.1h controller driving a turntable on its X axis (units are degrees:
//! `$100` is steps per degree).
//!
//! Modelled from the GRBL 1.1 sources: the power-up and soft-reset banner
//! (`Grbl 1.1h ['$' for help]`), line input with GRBL's filtering (spaces and comments dropped,
//! letters upper-cased, `\r` and `\n` both end a line, 80-character lines), one `ok` or
//! `error:N` per line (empty lines included), the real-time bytes `?` (status report
//! `<Idle|MPos:45.000,0.000,0.000|FS:0,0>` with `WCO` and `Ov` fields at GRBL's refresh
//! counts, `WPos` when `$10=0`), `!` (feed hold), `~` (resume) and 0x18 (soft reset; during
//! motion it raises `ALARM:3`). G-code: `G0`, `G1` (needs `F`), `G4 P`, `G17`, `G20`/`G21`,
//! `G53`, `G54`, `G90`/`G91`, `G92`/`G92.1`, `G94`, `M0`-`M2`, `M3`-`M5`, `M7`-`M9`, `M30`, `F`,
//! `S`, `T`, `N`, `X`/`Y`/`Z`, with GRBL's error codes for bad words (1, 2), unsupported
//! commands (20), modal-group clashes (21), undefined feed (22), non-integer G (23), repeated
//! words (25), missing axis words (26), missing P (28), G53 misuse (30), negative values (4).
//! System commands: `$`, `$$`, `$#`, `$G`, `$I`, `$N`, `$C`, `$X`, `$H` (homing, `error:5` when
//! `$22=0`), `$n=value` (with `error:3`, `error:8`, `error:10`); in the alarm state G-code is
//! refused with `error:9`. Moves run one after another at the feed or the axis maximum rate (no
//! acceleration ramp); soft limits (`$20=1`) check targets against `[-$130, 0]` and raise
//! `ALARM:2`; [`SimFault::HitLimit`](super::SimFault::HitLimit) trips a hard limit halfway
//! through the next move (`ALARM:1`). Both lock the controller (`[MSG:Reset to continue]`,
//! nothing answered, not even `?`) until a soft reset, after which it stays in the alarm state
//! (`[MSG:'$H'|'$X' to unlock]`) until `$X` or `$H`. Homing moves to the switch at `$25` and
//! sets the position to `-$27`. Coming back after an unplug is a power-up (an Arduino resets
//! when its USB port opens): position 0, in alarm if homing is enabled. Not modelled: jogging
//! (`$J=`), `$SLP`, `$RST`, startup blocks, probing, arcs, spindle and coolant outputs.

use super::runner::{Device, Outbox, SimHandle};
use super::{DevSimError, SimFault, config_error};
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Settings of a simulated GRBL turntable; each maps onto a GRBL `$` setting of the X axis.
#[derive(Clone, Debug, PartialEq)]
pub struct GrblSimConfig {
    /// `$100`, steps per degree.
    pub steps_per_degree: f32,
    /// `$110`, maximum rate, degrees per minute.
    pub max_rate: f32,
    /// `$120`, acceleration, degrees per second squared (reported, not simulated).
    pub acceleration: f32,
    /// `$130`, maximum travel, degrees.
    pub max_travel: f32,
    /// `$20`, soft limits.
    pub soft_limits: bool,
    /// `$21`, hard limits.
    pub hard_limits: bool,
    /// `$22`, homing cycle (the controller starts in the alarm state when enabled).
    pub homing: bool,
    /// `$25`, homing seek rate, degrees per minute.
    pub homing_seek: f32,
    /// `$27`, homing pull-off, degrees.
    pub homing_pulloff: f32,
    /// `$10` bit 0: report machine positions (`MPos`) rather than work positions (`WPos`).
    pub report_mpos: bool,
    /// Where to publish the port; `None` makes a fresh temporary path.
    pub link: Option<PathBuf>,
}

impl Default for GrblSimConfig {
    fn default() -> Self {
        GrblSimConfig {
            steps_per_degree: 44.444,
            max_rate: 3600.0,
            acceleration: 100.0,
            max_travel: 360.0,
            soft_limits: false,
            hard_limits: false,
            homing: false,
            homing_seek: 1800.0,
            homing_pulloff: 1.0,
            report_mpos: true,
            link: None,
        }
    }
}

impl GrblSimConfig {
    fn validate(&self) -> Result<(), DevSimError> {
        for (field, v) in [
            ("steps_per_degree", self.steps_per_degree),
            ("max_rate", self.max_rate),
            ("acceleration", self.acceleration),
            ("homing_seek", self.homing_seek),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(config_error(field, v, "a positive number"));
            }
        }
        for (field, v) in [
            ("max_travel", self.max_travel),
            ("homing_pulloff", self.homing_pulloff),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(config_error(field, v, "a non-negative number"));
            }
        }
        if self.soft_limits && !self.homing {
            return Err(config_error(
                "soft_limits",
                true,
                "homing enabled as well (GRBL error:10)",
            ));
        }
        Ok(())
    }

    fn settings(&self) -> BTreeMap<u16, f32> {
        let b = |v: bool| if v { 1.0 } else { 0.0 };
        let mut s: BTreeMap<u16, f32> = [
            (0, 10.0),
            (1, 25.0),
            (2, 0.0),
            (3, 0.0),
            (4, 0.0),
            (5, 0.0),
            (6, 0.0),
            (10, b(self.report_mpos)),
            (11, 0.010),
            (12, 0.002),
            (13, 0.0),
            (20, b(self.soft_limits)),
            (21, b(self.hard_limits)),
            (22, b(self.homing)),
            (23, 0.0),
            (24, 25.0),
            (25, self.homing_seek),
            (26, 250.0),
            (27, self.homing_pulloff),
            (30, 1000.0),
            (31, 0.0),
            (32, 0.0),
        ]
        .into_iter()
        .collect();
        for (axis, (steps, rate, accel, travel)) in [
            (
                self.steps_per_degree,
                self.max_rate,
                self.acceleration,
                self.max_travel,
            ),
            (250.0, 500.0, 10.0, 200.0),
            (250.0, 500.0, 10.0, 200.0),
        ]
        .into_iter()
        .enumerate()
        {
            let a = axis as u16;
            s.insert(100 + a, steps);
            s.insert(110 + a, rate);
            s.insert(120 + a, accel);
            s.insert(130 + a, travel);
        }
        s
    }
}

/// A running simulated GRBL controller.
pub struct GrblSim {
    handle: SimHandle<GrblDevice>,
}

impl GrblSim {
    /// Validates `config`, publishes the port and powers the controller up (it prints its
    /// banner, which a driver that opens the port later does not see).
    pub fn spawn(config: GrblSimConfig) -> Result<GrblSim, DevSimError> {
        config.validate()?;
        let device = GrblDevice::new(&config);
        let handle = SimHandle::spawn(device, config.link.clone(), "grbl", |d, now, out| {
            d.power_up(now, out)
        })?;
        Ok(GrblSim { handle })
    }

    /// The path a driver opens.
    pub fn path(&self) -> &Path {
        self.handle.path()
    }

    /// Injects `fault`; returns once the controller has acted on it.
    pub fn inject(&self, fault: SimFault) -> Result<(), DevSimError> {
        self.handle.inject(fault)
    }

    /// The X position in steps right now.
    pub fn x_steps(&self) -> Result<i64, DevSimError> {
        self.handle.with(|d| d.position_steps(Instant::now())[0])
    }

    /// How many soft resets (0x18) the controller has seen.
    pub fn resets(&self) -> Result<u32, DevSimError> {
        self.handle.with(|d| d.resets)
    }

    /// How many homing cycles it has completed.
    pub fn homings(&self) -> Result<u32, DevSimError> {
        self.handle.with(|d| d.homings)
    }

    /// Stops the controller, closes the port and removes the path.
    pub fn stop(mut self) -> Result<(), DevSimError> {
        self.handle.stop()
    }
}

const BANNER: &str = "\r\nGrbl 1.1h ['$' for help]\r\n";
const LINE_BUFFER_SIZE: usize = 80;

#[derive(Clone, Copy, Debug, PartialEq)]
enum State {
    Idle,
    Run,
    Hold,
    Home,
    Alarm,
    Check,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Motion {
    Rapid,
    Linear,
}

struct Modal {
    motion: Motion,
    absolute: bool,
    inches: bool,
    feed: f32,
}

impl Modal {
    fn new() -> Modal {
        Modal {
            motion: Motion::Rapid,
            absolute: true,
            inches: false,
            feed: 0.0,
        }
    }
}

/// A planned straight move.
struct Move {
    to: [i64; 3],
    /// Units per minute along the path.
    rate: f64,
    /// A hard limit trips when the move ends.
    trips_limit: bool,
}

/// The move being executed.
struct Active {
    from: [f64; 3],
    to: [i64; 3],
    started: Instant,
    seconds: f64,
    rate: f64,
    /// Time already run before a feed hold, and when the hold began.
    held_run: f64,
    held_since: Option<Instant>,
    trips_limit: bool,
}

impl Active {
    fn fraction(&self, now: Instant) -> f64 {
        let run = match self.held_since {
            Some(_) => self.held_run,
            None => self.held_run + now.saturating_duration_since(self.started).as_secs_f64(),
        };
        if self.seconds <= 0.0 {
            1.0
        } else {
            (run / self.seconds).min(1.0)
        }
    }

    fn position(&self, now: Instant) -> [i64; 3] {
        let f = self.fraction(now);
        std::array::from_fn(|i| {
            (self.from[i] + (self.to[i] as f64 - self.from[i]) * f).round() as i64
        })
    }
}

/// A reply that waits for something to finish.
enum Pending {
    Homing { done: Instant },
    Dwell { done: Instant },
}

pub(crate) struct GrblDevice {
    settings: BTreeMap<u16, f32>,
    state: State,
    /// Alarm code of a critical event that blocks everything until a reset.
    critical: Option<u8>,
    /// Step position when no move is active.
    pos: [i64; 3],
    /// Planned end position (steps), where the next incremental move starts.
    planned: [i64; 3],
    moves: VecDeque<Move>,
    active: Option<Active>,
    modal: Modal,
    g92: [f32; 3],
    line: Vec<u8>,
    comment: bool,
    overflow: bool,
    pending: Option<Pending>,
    waiting_lines: VecDeque<Vec<u8>>,
    limit_armed: bool,
    /// The error code every move is answered with ([`SimFault::RefuseMoves`]).
    refuse: Option<u8>,
    wco_counter: u8,
    ovr_counter: u8,
    resets: u32,
    homings: u32,
}

/// The outcome of a line.
enum Status {
    Ok,
    Error(u8),
    /// No reply now (the reply follows later, or an alarm locked the controller).
    Deferred,
}

impl GrblDevice {
    fn new(c: &GrblSimConfig) -> GrblDevice {
        GrblDevice {
            settings: c.settings(),
            state: State::Idle,
            critical: None,
            pos: [0; 3],
            planned: [0; 3],
            moves: VecDeque::new(),
            active: None,
            modal: Modal::new(),
            g92: [0.0; 3],
            line: Vec::new(),
            comment: false,
            overflow: false,
            pending: None,
            waiting_lines: VecDeque::new(),
            limit_armed: false,
            refuse: None,
            wco_counter: 0,
            ovr_counter: 0,
            resets: 0,
            homings: 0,
        }
    }

    fn setting(&self, n: u16) -> f32 {
        self.settings.get(&n).copied().unwrap_or(0.0)
    }

    fn flag(&self, n: u16) -> bool {
        self.setting(n) != 0.0
    }

    fn steps_per_unit(&self, axis: usize) -> f32 {
        self.setting(100 + axis as u16)
    }

    fn position_steps(&self, now: Instant) -> [i64; 3] {
        match &self.active {
            Some(a) => a.position(now),
            None => self.pos,
        }
    }

    fn mpos(&self, now: Instant) -> [f32; 3] {
        let steps = self.position_steps(now);
        std::array::from_fn(|i| steps[i] as f32 / self.steps_per_unit(i))
    }

    fn power_up(&mut self, now: Instant, out: &mut Outbox) {
        let settings = std::mem::take(&mut self.settings);
        let resets = self.resets;
        let homings = self.homings;
        let limit_armed = self.limit_armed;
        let refuse = self.refuse;
        *self = GrblDevice {
            settings,
            resets,
            homings,
            limit_armed,
            refuse,
            ..GrblDevice::empty()
        };
        if self.flag(22) {
            self.state = State::Alarm;
        }
        self.announce(now, out);
    }

    fn empty() -> GrblDevice {
        GrblDevice::new(&GrblSimConfig::default())
    }

    fn announce(&self, now: Instant, out: &mut Outbox) {
        out.reply_at(now, BANNER);
        if self.state == State::Alarm {
            out.reply_at(now, "[MSG:'$H'|'$X' to unlock]\r\n");
        }
    }

    fn soft_reset(&mut self, now: Instant, out: &mut Outbox) {
        self.resets += 1;
        let moving = self.active.is_some() || matches!(self.pending, Some(Pending::Homing { .. }));
        self.pos = self.position_steps(now);
        self.planned = self.pos;
        self.active = None;
        self.moves.clear();
        self.pending = None;
        self.waiting_lines.clear();
        self.line.clear();
        self.comment = false;
        self.overflow = false;
        self.modal = Modal::new();
        self.g92 = [0.0; 3];
        self.wco_counter = 0;
        self.ovr_counter = 0;
        if self.critical.take().is_some() || moving {
            self.state = State::Alarm;
        } else if self.state != State::Alarm {
            self.state = State::Idle;
        }
        if moving {
            // Position is lost when motion is aborted.
            out.reply_at(now, "ALARM:3\r\n");
        }
        self.announce(now, out);
    }

    fn alarm(&mut self, now: Instant, code: u8, out: &mut Outbox) {
        self.pos = self.position_steps(now);
        self.planned = self.pos;
        self.active = None;
        self.moves.clear();
        self.state = State::Alarm;
        self.critical = Some(code);
        out.reply_at(now, format!("ALARM:{code}\r\n"));
        out.reply_at(now, "[MSG:Reset to continue]\r\n");
    }

    fn status_report(&mut self, now: Instant, out: &mut Outbox) {
        let state = match self.state {
            State::Idle => "Idle",
            State::Run => "Run",
            State::Hold => "Hold:0",
            State::Home => "Home",
            State::Alarm => "Alarm",
            State::Check => "Check",
        };
        let busy = matches!(self.state, State::Run | State::Hold | State::Home);
        let mpos = self.mpos(now);
        let wco = self.g92;
        let mut s = format!("<{state}");
        let (label, p) = if self.setting(10) as u32 & 1 == 1 {
            ("MPos", mpos)
        } else {
            ("WPos", std::array::from_fn(|i| mpos[i] - wco[i]))
        };
        s += &format!("|{label}:{:.3},{:.3},{:.3}", p[0], p[1], p[2]);
        let rate = match &self.active {
            Some(a) if a.held_since.is_none() => a.rate,
            _ => 0.0,
        };
        s += &format!("|FS:{rate:.0},0");
        if self.wco_counter > 0 {
            self.wco_counter -= 1;
        } else {
            self.wco_counter = if busy { 29 } else { 9 };
            if self.ovr_counter == 0 {
                self.ovr_counter = 1;
            }
            s += &format!("|WCO:{:.3},{:.3},{:.3}", wco[0], wco[1], wco[2]);
        }
        if self.ovr_counter > 0 {
            self.ovr_counter -= 1;
        } else {
            self.ovr_counter = if busy { 19 } else { 9 };
            s += "|Ov:100,100,100";
        }
        s += ">\r\n";
        out.reply_at(now, s);
    }

    fn end_of_line(&mut self, now: Instant, out: &mut Outbox) {
        let line = std::mem::take(&mut self.line);
        let overflow = std::mem::replace(&mut self.overflow, false);
        self.comment = false;
        let line = if overflow { None } else { Some(line) };
        match (&self.pending, line) {
            (Some(_), Some(l)) => self.waiting_lines.push_back(l),
            (Some(_), None) => self.waiting_lines.push_back(vec![0xFF]),
            (None, Some(l)) => self.execute_line(now, &l, out),
            (None, None) => out.reply_at(now, "error:11\r\n"),
        }
    }

    fn execute_line(&mut self, now: Instant, line: &[u8], out: &mut Outbox) {
        let status = if line == [0xFF] {
            Status::Error(11)
        } else if line.is_empty() {
            Status::Ok
        } else if line[0] == b'$' {
            self.system_command(now, &String::from_utf8_lossy(line), out)
        } else if self.state == State::Alarm {
            Status::Error(9)
        } else {
            self.gcode(now, &String::from_utf8_lossy(line), out)
        };
        match status {
            Status::Ok => out.reply_at(now, "ok\r\n"),
            Status::Error(code) => out.reply_at(now, format!("error:{code}\r\n")),
            Status::Deferred => {}
        }
    }

    fn system_command(&mut self, now: Instant, line: &str, out: &mut Outbox) -> Status {
        let idle_or_alarm = matches!(self.state, State::Idle | State::Alarm);
        match line {
            "$" => {
                out.reply_at(
                    now,
                    "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]\r\n",
                );
                Status::Ok
            }
            "$$" => {
                if matches!(self.state, State::Run | State::Hold) {
                    return Status::Error(8);
                }
                for (n, v) in &self.settings {
                    let integer = *n < 100 && !matches!(n, 11 | 12 | 24 | 25 | 27 | 30 | 31);
                    if integer {
                        out.reply_at(now, format!("${n}={}\r\n", *v as i64));
                    } else {
                        out.reply_at(now, format!("${n}={v:.3}\r\n"));
                    }
                }
                Status::Ok
            }
            "$#" => {
                for g in ["G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30"] {
                    out.reply_at(now, format!("[{g}:0.000,0.000,0.000]\r\n"));
                }
                let o = self.g92;
                out.reply_at(
                    now,
                    format!("[G92:{:.3},{:.3},{:.3}]\r\n", o[0], o[1], o[2]),
                );
                out.reply_at(now, "[TLO:0.000]\r\n");
                out.reply_at(now, "[PRB:0.000,0.000,0.000:0]\r\n");
                Status::Ok
            }
            "$G" => {
                let m = &self.modal;
                let motion = if m.motion == Motion::Rapid { 0 } else { 1 };
                let units = if m.inches { 20 } else { 21 };
                let dist = if m.absolute { 90 } else { 91 };
                out.reply_at(
                    now,
                    format!(
                        "[GC:G{motion} G54 G17 G{units} G{dist} G94 M5 M9 T0 F{:.0} S0]\r\n",
                        m.feed
                    ),
                );
                Status::Ok
            }
            "$I" => {
                out.reply_at(now, "[VER:1.1h.20190830:]\r\n");
                out.reply_at(now, "[OPT:V,15,128]\r\n");
                Status::Ok
            }
            "$N" => {
                out.reply_at(now, "$N0=\r\n");
                out.reply_at(now, "$N1=\r\n");
                Status::Ok
            }
            "$X" => {
                if self.state == State::Alarm {
                    out.reply_at(now, "[MSG:Caution: Unlocked]\r\n");
                    self.state = State::Idle;
                }
                Status::Ok
            }
            "$C" => match self.state {
                State::Check => {
                    out.reply_at(now, "[MSG:Disabled]\r\n");
                    out.reply_at(now, "ok\r\n");
                    self.state = State::Idle;
                    self.soft_reset(now, out);
                    Status::Deferred
                }
                State::Idle => {
                    out.reply_at(now, "[MSG:Enabled]\r\n");
                    self.state = State::Check;
                    Status::Ok
                }
                _ => Status::Error(8),
            },
            "$H" => {
                if !self.flag(22) {
                    return Status::Error(5);
                }
                if !idle_or_alarm {
                    return Status::Error(8);
                }
                let x = self.mpos(now)[0].abs() as f64;
                let seek = f64::from(self.setting(25)) / 60.0;
                let pulloff = f64::from(self.setting(27));
                let secs = (x + 2.0 * pulloff) / seek;
                self.state = State::Home;
                self.pending = Some(Pending::Homing {
                    done: now + Duration::from_secs_f64(secs),
                });
                Status::Deferred
            }
            _ => self.setting_command(line, idle_or_alarm),
        }
    }

    fn setting_command(&mut self, line: &str, idle_or_alarm: bool) -> Status {
        let body = &line[1..];
        if let Some(rest) = body.strip_prefix('N')
            && rest.as_bytes().first().is_some_and(u8::is_ascii_digit)
        {
            // A startup block: accepted, not stored.
            return if idle_or_alarm {
                Status::Ok
            } else {
                Status::Error(8)
            };
        }
        let Some((n, v)) = body.split_once('=') else {
            return Status::Error(3);
        };
        let Ok(n) = n.parse::<u16>() else {
            return Status::Error(3);
        };
        let Ok(v) = v.parse::<f32>() else {
            return Status::Error(2);
        };
        if !self.settings.contains_key(&n) {
            return Status::Error(3);
        }
        if !idle_or_alarm {
            return Status::Error(8);
        }
        if v < 0.0 {
            return Status::Error(4);
        }
        if n == 20 && v != 0.0 && !self.flag(22) {
            return Status::Error(10);
        }
        if (100..=102).contains(&n) && v == 0.0 {
            return Status::Error(4);
        }
        self.settings.insert(n, v);
        Status::Ok
    }

    /// Parses and runs a G-code block (already filtered: upper case, no spaces or comments).
    fn gcode(&mut self, now: Instant, line: &str, out: &mut Outbox) -> Status {
        let block = match parse_block(line) {
            Ok(b) => b,
            Err(code) => return Status::Error(code),
        };
        // Groups: 0 non-modal (G4, G53, G92, G92.1), 1 motion, 3 distance, 6 units, plus the
        // accepted no-op groups (plane, feed mode, coordinate system) and M groups.
        let mut groups: BTreeMap<&str, ()> = BTreeMap::new();
        let mut non_modal = None;
        let mut g53 = false;
        let mut motion = None;
        let mut absolute = None;
        let mut inches = None;
        for &(int, mantissa) in &block.g {
            let group = match (int, mantissa) {
                (0 | 1, 0) => {
                    motion = Some(if int == 0 {
                        Motion::Rapid
                    } else {
                        Motion::Linear
                    });
                    "motion"
                }
                (4, 0) | (92, 0) | (92, 1) => {
                    non_modal = Some((int, mantissa));
                    "non-modal"
                }
                (53, 0) => {
                    g53 = true;
                    "non-modal"
                }
                (90 | 91, 0) => {
                    absolute = Some(int == 90);
                    "distance"
                }
                (20 | 21, 0) => {
                    inches = Some(int == 20);
                    "units"
                }
                (17, 0) => "plane",
                (94, 0) => "feed-mode",
                (54, 0) => "coordinates",
                (_, m) if m != 0 && !matches!(int, 92) => return Status::Error(23),
                _ => return Status::Error(20),
            };
            if groups.insert(group, ()).is_some() {
                return Status::Error(21);
            }
        }
        for &m in &block.m {
            let group = match m {
                0 | 1 | 2 | 30 => "stopping",
                3..=5 => "spindle",
                7..=9 => "coolant",
                _ => return Status::Error(20),
            };
            if groups.insert(group, ()).is_some() {
                return Status::Error(21);
            }
        }
        if let Some(f) = block.f
            && f < 0.0
        {
            return Status::Error(4);
        }
        let motion_mode = motion.unwrap_or(self.modal.motion);
        if g53 && motion.is_none() {
            return Status::Error(30);
        }
        let has_axes = block.axes.iter().any(Option::is_some);
        match non_modal {
            Some((4, _)) => match block.p {
                None => return Status::Error(28),
                Some(p) if p < 0.0 => return Status::Error(4),
                _ => {}
            },
            Some((92, 0)) if !has_axes => return Status::Error(26),
            _ => {}
        }
        let feed = block.f.unwrap_or(self.modal.feed);
        let moving = has_axes && !matches!(non_modal, Some((92, _)));
        if moving && motion_mode == Motion::Linear && feed == 0.0 {
            return Status::Error(22);
        }
        if moving && let Some(code) = self.refuse {
            return Status::Error(code);
        }
        // The block is valid: apply it.
        if let Some(i) = inches {
            self.modal.inches = i;
        }
        if let Some(a) = absolute {
            self.modal.absolute = a;
        }
        if let Some(m) = motion {
            self.modal.motion = m;
        }
        let scale = if self.modal.inches { 25.4 } else { 1.0 };
        self.modal.feed = feed * scale;
        match non_modal {
            Some((4, _)) => {
                let secs = f64::from(block.p.unwrap_or(0.0));
                let done = self.motion_end(now) + Duration::from_secs_f64(secs);
                self.pending = Some(Pending::Dwell { done });
                return Status::Deferred;
            }
            Some((92, 0)) => {
                let here = self.planned_units();
                for (i, v) in block.axes.iter().enumerate() {
                    if let Some(v) = v {
                        self.g92[i] = here[i] - v * scale;
                    }
                }
                // A new offset is reported with the next status report.
                self.wco_counter = 0;
                return Status::Ok;
            }
            Some((92, 1)) => {
                self.g92 = [0.0; 3];
                self.wco_counter = 0;
                return Status::Ok;
            }
            _ => {}
        }
        if !moving {
            return Status::Ok;
        }
        let start = self.planned_units();
        let target: [f32; 3] = std::array::from_fn(|i| match block.axes[i] {
            None => start[i],
            Some(v) if g53 => v * scale,
            Some(v) if self.modal.absolute => v * scale + self.g92[i],
            Some(v) => start[i] + v * scale,
        });
        if self.flag(20) {
            for (i, t) in target.iter().enumerate() {
                let travel = self.setting(130 + i as u16);
                if *t > 0.0 || *t < -travel {
                    self.alarm(now, 2, out);
                    return Status::Deferred;
                }
            }
        }
        let to: [i64; 3] =
            std::array::from_fn(|i| (target[i] * self.steps_per_unit(i)).round() as i64);
        let moved: Vec<usize> = (0..3).filter(|&i| to[i] != self.planned[i]).collect();
        if self.state == State::Check || moved.is_empty() {
            return Status::Ok;
        }
        let max_rate = moved
            .iter()
            .map(|&i| f64::from(self.setting(110 + i as u16)))
            .fold(f64::INFINITY, f64::min);
        let rate = match motion_mode {
            Motion::Rapid => max_rate,
            Motion::Linear => f64::from(self.modal.feed).min(max_rate),
        };
        let trips_limit = std::mem::take(&mut self.limit_armed);
        let to = if trips_limit {
            std::array::from_fn(|i| self.planned[i].midpoint(to[i]))
        } else {
            to
        };
        self.moves.push_back(Move {
            to,
            rate,
            trips_limit,
        });
        self.planned = to;
        if self.state == State::Idle {
            self.state = State::Run;
        }
        Status::Ok
    }

    fn planned_units(&self) -> [f32; 3] {
        std::array::from_fn(|i| self.planned[i] as f32 / self.steps_per_unit(i))
    }

    /// When everything planned will have finished (used by a dwell, which waits for motion).
    fn motion_end(&self, now: Instant) -> Instant {
        let mut secs = match &self.active {
            Some(a) => a.seconds * (1.0 - a.fraction(now)),
            None => 0.0,
        };
        let mut from = self.active.as_ref().map(|a| a.to).unwrap_or(self.pos);
        for m in &self.moves {
            secs += self.move_seconds(from, m.to, m.rate);
            from = m.to;
        }
        now + Duration::from_secs_f64(secs)
    }

    fn move_seconds(&self, from: [i64; 3], to: [i64; 3], rate: f64) -> f64 {
        let dist: f64 = (0..3)
            .map(|i| {
                let d = (to[i] as f64 - from[i] as f64) / f64::from(self.steps_per_unit(i));
                d * d
            })
            .sum::<f64>()
            .sqrt();
        dist / (rate / 60.0)
    }

    fn advance(&mut self, now: Instant, out: &mut Outbox) {
        if let Some(a) = &self.active
            && a.fraction(now) >= 1.0
        {
            self.pos = a.to;
            let trips = a.trips_limit;
            self.active = None;
            if trips {
                self.alarm(now, 1, out);
                return;
            }
        }
        if self.active.is_none()
            && self.state == State::Run
            && let Some(m) = self.moves.pop_front()
        {
            let seconds = self.move_seconds(self.pos, m.to, m.rate);
            self.active = Some(Active {
                from: self.pos.map(|s| s as f64),
                to: m.to,
                started: now,
                seconds,
                rate: m.rate,
                held_run: 0.0,
                held_since: None,
                trips_limit: m.trips_limit,
            });
        }
        if self.active.is_none() && self.moves.is_empty() && self.state == State::Run {
            self.state = State::Idle;
        }
        match self.pending {
            Some(Pending::Homing { done }) if now >= done => {
                self.homings += 1;
                let pulloff = self.setting(27);
                for i in 0..3 {
                    self.pos[i] = (-pulloff * self.steps_per_unit(i)).round() as i64;
                }
                self.planned = self.pos;
                self.state = State::Idle;
                self.pending = None;
                out.reply_at(now, "ok\r\n");
            }
            Some(Pending::Dwell { done }) if now >= done => {
                self.pending = None;
                out.reply_at(now, "ok\r\n");
            }
            _ => {}
        }
        while self.pending.is_none()
            && self.critical.is_none()
            && let Some(line) = self.waiting_lines.pop_front()
        {
            self.execute_line(now, &line, out);
        }
    }

    fn feed_hold(&mut self, now: Instant) {
        if self.state == State::Run {
            self.state = State::Hold;
            if let Some(a) = &mut self.active {
                a.held_run += now.saturating_duration_since(a.started).as_secs_f64();
                a.held_since = Some(now);
            }
        }
    }

    fn resume(&mut self, now: Instant) {
        if self.state == State::Hold {
            self.state = State::Run;
            if let Some(a) = &mut self.active {
                a.started = now;
                a.held_since = None;
            }
        }
    }
}

/// A parsed G-code block.
#[derive(Debug, Default, PartialEq)]
struct Block {
    /// G words as (integer part, first decimal digit).
    g: Vec<(u32, u32)>,
    m: Vec<u32>,
    f: Option<f32>,
    p: Option<f32>,
    axes: [Option<f32>; 3],
}

/// Splits a filtered line into words, with GRBL's error codes.
fn parse_block(line: &str) -> Result<Block, u8> {
    let bytes = line.as_bytes();
    let mut block = Block::default();
    let mut seen = [false; 26];
    let mut i = 0;
    while i < bytes.len() {
        let letter = bytes[i];
        if !letter.is_ascii_uppercase() {
            return Err(1);
        }
        i += 1;
        let start = i;
        if i < bytes.len() && (bytes[i] == b'-' || bytes[i] == b'+') {
            i += 1;
        }
        let digits_start = i;
        while i < bytes.len() && (bytes[i].is_ascii_digit() || bytes[i] == b'.') {
            i += 1;
        }
        let text = &line[start..i];
        if i == digits_start || !bytes[digits_start..i].iter().any(u8::is_ascii_digit) {
            return Err(2);
        }
        let value: f32 = text.parse().map_err(|_| 2u8)?;
        // GRBL reads at most 8 significant digits; anything larger is not a usable value.
        if value.abs() > 99_999_999.0 {
            return Err(2);
        }
        let repeatable = matches!(letter, b'G' | b'M');
        let slot = usize::from(letter - b'A');
        if !repeatable && std::mem::replace(&mut seen[slot], true) {
            return Err(25);
        }
        match letter {
            b'G' => {
                let int = value.trunc();
                let mantissa = ((value - int) * 10.0).round() as u32;
                if value < 0.0 {
                    return Err(20);
                }
                block.g.push((int as u32, mantissa));
            }
            b'M' => {
                if value < 0.0 || value.fract() != 0.0 {
                    return Err(20);
                }
                block.m.push(value as u32);
            }
            b'F' => block.f = Some(value),
            b'P' => block.p = Some(value),
            b'X' => block.axes[0] = Some(value),
            b'Y' => block.axes[1] = Some(value),
            b'Z' => block.axes[2] = Some(value),
            b'N' | b'S' | b'T' => {}
            _ => return Err(20),
        }
    }
    Ok(block)
}

impl Device for GrblDevice {
    fn receive(&mut self, now: Instant, data: &[u8], out: &mut Outbox) {
        for &c in data {
            if self.critical.is_some() {
                // Locked after a hard or soft limit: only a reset is heard.
                if c == 0x18 {
                    self.soft_reset(now, out);
                }
                continue;
            }
            match c {
                b'?' => self.status_report(now, out),
                b'!' => self.feed_hold(now),
                b'~' => self.resume(now),
                0x18 => self.soft_reset(now, out),
                0x80..=0xFF => {}
                b'\n' | b'\r' => self.end_of_line(now, out),
                _ if self.comment => {
                    if c == b')' {
                        self.comment = false;
                    }
                }
                _ if self.overflow => {}
                _ if c <= b' ' || c == b'/' => {}
                b'(' | b';' => self.comment = true,
                _ if self.line.len() >= LINE_BUFFER_SIZE - 1 => self.overflow = true,
                _ => self.line.push(c.to_ascii_uppercase()),
            }
        }
    }

    fn tick(&mut self, now: Instant, out: &mut Outbox) {
        if self.critical.is_none() {
            self.advance(now, out);
        }
    }

    fn arm_limit_hit(&mut self) {
        self.limit_armed = true;
    }

    fn refuse_moves(&mut self, code: Option<u8>) {
        self.refuse = code;
    }

    fn reconnected(&mut self, now: Instant, out: &mut Outbox) {
        out.clear();
        self.power_up(now, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_words_with_grbl_error_codes() {
        let b = parse_block("G90G53G0X45.5").unwrap();
        assert_eq!(b.g, vec![(90, 0), (53, 0), (0, 0)]);
        assert_eq!(b.axes, [Some(45.5), None, None]);
        assert_eq!(parse_block("G92.1").unwrap().g, vec![(92, 1)]);
        assert_eq!(parse_block("1X2"), Err(1));
        assert_eq!(parse_block("GX"), Err(2));
        assert_eq!(parse_block("X1X2"), Err(25));
        assert_eq!(parse_block("Q1"), Err(20));
    }

    fn run(dev: &mut GrblDevice, now: Instant, input: &str) -> String {
        let mut out = Outbox::default();
        dev.receive(now, input.as_bytes(), &mut out);
        dev.tick(now, &mut out);
        let mut text = String::new();
        while let Some(b) = out.pop_due_for_test(now + Duration::from_secs(3600)) {
            text += &String::from_utf8_lossy(&b);
        }
        text
    }

    #[test]
    fn answers_lines_like_grbl() {
        let now = Instant::now();
        let mut dev = GrblDevice::new(&GrblSimConfig::default());
        assert_eq!(run(&mut dev, now, "\r\n"), "ok\r\nok\r\n");
        assert_eq!(run(&mut dev, now, "G1 X10\n"), "error:22\r\n");
        assert_eq!(run(&mut dev, now, "G0 G1 X10\n"), "error:21\r\n");
        assert_eq!(run(&mut dev, now, "G4\n"), "error:28\r\n");
        assert_eq!(run(&mut dev, now, "G53 X1\n"), "error:30\r\n");
        assert_eq!(run(&mut dev, now, "G2 X1\n"), "error:20\r\n");
        assert_eq!(run(&mut dev, now, "$H\n"), "error:5\r\n");
        assert_eq!(run(&mut dev, now, "$99=1\n"), "error:3\r\n");
        assert_eq!(run(&mut dev, now, "$20=1\n"), "error:10\r\n");
        assert_eq!(run(&mut dev, now, "g0 x1 (comment) ; more\n"), "ok\r\n");
        let long = format!("G0X{}\n", "1".repeat(90));
        assert_eq!(run(&mut dev, now, &long), "error:11\r\n");
        let status = run(&mut dev, now, "?");
        assert!(
            status.starts_with("<Run|MPos:0.000,0.000,0.000|FS:3600,0|WCO:0.000,0.000,0.000>"),
            "{status}"
        );
        assert_eq!(run(&mut dev, now + Duration::from_secs(1), ""), "");
        let status = run(&mut dev, now + Duration::from_secs(1), "?");
        assert!(
            status.starts_with("<Idle|MPos:0.990,0.000,0.000|FS:0,0|Ov:100,100,100>"),
            "{status}"
        );
    }

    #[test]
    fn alarms_lock_until_reset_and_unlock() {
        let now = Instant::now();
        let config = GrblSimConfig {
            soft_limits: true,
            homing: true,
            ..Default::default()
        };
        let mut dev = GrblDevice::new(&config);
        let mut out = Outbox::default();
        dev.power_up(now, &mut out);
        assert_eq!(run(&mut dev, now, "G0X-10\n"), "error:9\r\n");
        assert_eq!(
            run(&mut dev, now, "$X\n"),
            "[MSG:Caution: Unlocked]\r\nok\r\n"
        );
        assert_eq!(
            run(&mut dev, now, "G0X10\n"),
            "ALARM:2\r\n[MSG:Reset to continue]\r\n"
        );
        assert_eq!(run(&mut dev, now, "?$X\n"), "");
        let banner = run(&mut dev, now, "\x18");
        assert_eq!(banner, format!("{BANNER}[MSG:'$H'|'$X' to unlock]\r\n"));
    }
}
