//! Driver for a Dynamixel X-series servo (and MX series on Protocol 2.0) in position control
//! mode: a pose is the output angle in radians, 0 at the centre tick 2048, 4096 ticks per
//! revolution.
//!
//! The protocol is implemented here over `serialport` ([`packet`] holds the framing, stuffing
//! and CRC) rather than through a crate: `dynamixel2` brings its own serial stack (`serial2`)
//! next to the `serialport` the other drivers use, `rustypot` pulls in far more than the three
//! instructions needed, and the servo simulator needs the same encoder and decoder anyway.
//!
//! On connect the driver pings the servo (model and firmware), reboots it if it reports a
//! hardware error, makes sure every instruction is answered (Status Return Level 2), selects
//! position control mode, reads the position limits (48, 52) and velocity (44, 112), and
//! enables torque (64). A move writes Goal Position (116) and reads Moving (122) and Present
//! Position (132) until the servo has stopped within the tolerance of the goal. A status packet
//! that fails its CRC, or none at all, is retried; an error byte maps onto a fault (Data Limit
//! Error is [`Fault::Limit`]); the alert bit (a hardware error such as an overload) makes the
//! next call reboot the servo (instruction 0x08) before moving.

pub mod packet;

use crate::serial::{Link, deadline, ensure_open, note_failure};
use imsl_common::driver::{ActuatorDriver, DriverFault};
use imsl_common::msg::Fault;
use packet::{ERROR_ALERT, PacketError, error_text, inst};
use std::f64::consts::TAU;
use std::time::{Duration, Instant};

/// How long a servo must stand still away from its goal before the move is a fault.
const STALL_GRACE: Duration = Duration::from_millis(150);

/// Control-table addresses of the X series.
pub mod reg {
    pub const MODEL_NUMBER: u16 = 0;
    pub const FIRMWARE_VERSION: u16 = 6;
    pub const ID: u16 = 7;
    pub const RETURN_DELAY_TIME: u16 = 9;
    pub const OPERATING_MODE: u16 = 11;
    pub const VELOCITY_LIMIT: u16 = 44;
    pub const MAX_POSITION_LIMIT: u16 = 48;
    pub const MIN_POSITION_LIMIT: u16 = 52;
    pub const SHUTDOWN: u16 = 63;
    pub const TORQUE_ENABLE: u16 = 64;
    pub const STATUS_RETURN_LEVEL: u16 = 68;
    pub const HARDWARE_ERROR_STATUS: u16 = 70;
    pub const PROFILE_VELOCITY: u16 = 112;
    pub const GOAL_POSITION: u16 = 116;
    pub const MOVING: u16 = 122;
    pub const PRESENT_POSITION: u16 = 132;
}

/// Ticks per revolution.
pub const TICKS_PER_REV: f64 = 4096.0;
/// The tick of angle 0.
pub const CENTRE_TICK: i32 = 2048;
/// Operating Mode value of position control.
pub const POSITION_CONTROL: u8 = 3;
/// Velocity unit, revolutions per minute.
pub const RPM_PER_UNIT: f64 = 0.229;

/// Model numbers whose control table the driver knows (X series and MX on Protocol 2.0).
pub const KNOWN_MODELS: &[(u16, &str)] = &[
    (30, "MX-28(2.0)"),
    (311, "MX-64(2.0)"),
    (321, "MX-106(2.0)"),
    (1000, "XH430-W350"),
    (1010, "XH430-W210"),
    (1020, "XM430-W350"),
    (1030, "XM430-W210"),
    (1060, "XL430-W250"),
    (1070, "XC430-W150"),
    (1080, "XC430-W240"),
    (1090, "2XL430-W250"),
    (1100, "XH540-W270"),
    (1110, "XH540-W150"),
    (1120, "XM540-W270"),
    (1130, "XM540-W150"),
    (1190, "XL330-M077"),
    (1200, "XL330-M288"),
];

/// The model name of `model`, if known.
pub fn model_name(model: u16) -> Option<&'static str> {
    KNOWN_MODELS
        .iter()
        .find(|(n, _)| *n == model)
        .map(|(_, name)| *name)
}

/// The tick for angle `theta` (rounded to the nearest tick).
pub fn ticks_of(theta: f64) -> f64 {
    f64::from(CENTRE_TICK) + (theta * TICKS_PER_REV / TAU).round()
}

/// The angle of tick `ticks`.
pub fn theta_of(ticks: i32) -> f64 {
    (f64::from(ticks) - f64::from(CENTRE_TICK)) * TAU / TICKS_PER_REV
}

/// Options of the Dynamixel driver.
#[derive(Clone, Debug, PartialEq)]
pub struct DxlOptions {
    /// How long to wait for a status packet.
    pub reply_timeout: Duration,
    /// How often a transaction is repeated after a missing or corrupt status packet.
    pub retries: u32,
    /// How far from the goal (ticks) the servo may settle.
    pub tolerance: u32,
    /// Profile Velocity (112) to set on connect, in units of 0.229 rpm; `None` keeps it.
    pub profile_velocity: Option<u32>,
    /// Interval between position reads while the servo moves.
    pub poll_interval: Duration,
    /// How long the servo takes to boot after a Reboot instruction.
    pub reboot_delay: Duration,
}

impl Default for DxlOptions {
    fn default() -> Self {
        DxlOptions {
            reply_timeout: Duration::from_millis(100),
            retries: 2,
            tolerance: 4,
            profile_velocity: None,
            poll_interval: Duration::from_millis(10),
            reboot_delay: Duration::from_millis(600),
        }
    }
}

/// What the handshake learnt about the servo.
#[derive(Clone, Debug, PartialEq)]
pub struct DxlInfo {
    /// Model number (Ping).
    pub model: u16,
    /// Model name from [`KNOWN_MODELS`].
    pub model_name: &'static str,
    /// Firmware version (Ping).
    pub firmware: u8,
    /// Min Position Limit (52), ticks.
    pub min_ticks: i32,
    /// Max Position Limit (48), ticks.
    pub max_ticks: i32,
    /// Speed of a move, ticks per second.
    pub ticks_per_s: f64,
}

/// A status packet's error byte and parameters.
struct Status {
    error: u8,
    params: Vec<u8>,
}

/// The Dynamixel servo driver.
pub struct DynamixelDriver {
    device: String,
    baud: u32,
    id: u8,
    opts: DxlOptions,
    link: Option<Link>,
    info: DxlInfo,
    last_ticks: Option<i32>,
    resync: bool,
    reboot_needed: bool,
}

fn le_i32(bytes: &[u8]) -> Option<i32> {
    Some(i32::from_le_bytes(bytes.get(..4)?.try_into().ok()?))
}

impl DynamixelDriver {
    /// Opens `device` at `baud`, talks to servo `id` and runs the handshake.
    pub fn open(
        device: &str,
        baud: u32,
        id: u8,
        opts: DxlOptions,
    ) -> Result<DynamixelDriver, DriverFault> {
        let describe = format!("dynamixel:{device}@{baud}#{id}");
        if id > packet::MAX_ID {
            return Err(DriverFault::new(
                Fault::Device,
                format!(
                    "{describe}: servo id {id} is invalid: expected 0 to {}",
                    packet::MAX_ID
                ),
            ));
        }
        for (name, d) in [
            ("reply_timeout", opts.reply_timeout),
            ("poll_interval", opts.poll_interval),
        ] {
            if d.is_zero() {
                return Err(DriverFault::new(
                    Fault::Device,
                    format!("{describe}: option {name} must be positive"),
                ));
            }
        }
        if let Some(v) = opts.profile_velocity
            && v > 32767
        {
            return Err(DriverFault::new(
                Fault::Device,
                format!(
                    "{describe}: option profile_velocity = {v}: expected 0 to 32767 (units of 0.229 rpm)"
                ),
            ));
        }
        let mut driver = DynamixelDriver {
            device: device.to_string(),
            baud,
            id,
            opts,
            link: None,
            info: DxlInfo {
                model: 0,
                model_name: "",
                firmware: 0,
                min_ticks: 0,
                max_ticks: 0,
                ticks_per_s: 1.0,
            },
            last_ticks: None,
            resync: true,
            reboot_needed: false,
        };
        driver.ready()?;
        Ok(driver)
    }

    /// The servo as the last handshake found it.
    pub fn info(&self) -> &DxlInfo {
        &self.info
    }

    /// The goal tick for `theta`, refused with [`Fault::Limit`] outside the position limits.
    pub fn goal_for(&self, theta: f64) -> Result<i32, DriverFault> {
        let t = ticks_of(theta);
        if !t.is_finite()
            || t < f64::from(self.info.min_ticks)
            || t > f64::from(self.info.max_ticks)
        {
            return Err(self.fault(
                Fault::Limit,
                format!(
                    "target {theta} rad (tick {t}) is outside the position limits [{}, {}] ticks \
                     ([{:.4}, {:.4}] rad)",
                    self.info.min_ticks,
                    self.info.max_ticks,
                    theta_of(self.info.min_ticks),
                    theta_of(self.info.max_ticks)
                ),
            ));
        }
        Ok(t as i32)
    }

    fn describe_str(&self) -> String {
        format!("dynamixel:{}@{}#{}", self.device, self.baud, self.id)
    }

    fn fault(&self, fault: Fault, message: impl AsRef<str>) -> DriverFault {
        DriverFault::new(
            fault,
            format!("{}: {}", self.describe_str(), message.as_ref()),
        )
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
        if self.reboot_needed {
            let r = self.reboot();
            self.settle(r)?;
            self.reboot_needed = false;
            self.resync = true;
        }
        if self.resync {
            let r = self.handshake();
            self.settle(r)?;
            self.resync = false;
        }
        Ok(())
    }

    fn settle<T>(&mut self, r: Result<T, DriverFault>) -> Result<T, DriverFault> {
        if let Err(e) = &r {
            note_failure(&mut self.link, &mut self.resync, e.fault);
            // A device-side limit means the cached limits may be stale.
            if e.fault == Fault::Limit {
                self.resync = true;
            }
        }
        r
    }

    /// Sends one instruction packet and waits for its status packet, once.
    fn exchange(
        &mut self,
        instruction: u8,
        params: &[u8],
        timeout: Duration,
    ) -> Result<Option<Status>, Attempt> {
        let describe = self.describe_str();
        let id = self.id;
        let bytes = packet::encode(id, instruction, params).map_err(|e| {
            Attempt::Fatal(DriverFault::new(Fault::Device, format!("{describe}: {e}")))
        })?;
        let link = self.link.as_mut().ok_or_else(|| {
            Attempt::Fatal(DriverFault::new(
                Fault::Disconnected,
                format!("{describe}: the port is not open"),
            ))
        })?;
        link.clear_input();
        link.send(&describe, &bytes).map_err(Attempt::Fatal)?;
        let until = deadline(timeout);
        loop {
            while let Some(p) = packet::take_packet(link.buffer()) {
                match p {
                    Ok(p) if p.instruction == inst::STATUS && p.id == id => {
                        let Some((&error, params)) = p.params.split_first() else {
                            return Err(Attempt::Corrupt(PacketError::Length(p.params.len())));
                        };
                        return Ok(Some(Status {
                            error,
                            params: params.to_vec(),
                        }));
                    }
                    // Another servo's packet, or an echo of ours on a shared line.
                    Ok(_) => {}
                    Err(e) => return Err(Attempt::Corrupt(e)),
                }
            }
            if !link.fill(&describe, until).map_err(Attempt::Fatal)? {
                return Ok(None);
            }
        }
    }

    /// Sends an instruction and returns its status, retrying after a missing or corrupt one.
    fn transact(&mut self, instruction: u8, params: &[u8]) -> Result<Status, DriverFault> {
        let mut last = String::new();
        for _ in 0..=self.opts.retries {
            match self.exchange(instruction, params, self.opts.reply_timeout) {
                Ok(Some(status)) => return Ok(status),
                Ok(None) => {
                    last = format!(
                        "no status packet within {} ms",
                        self.opts.reply_timeout.as_millis()
                    )
                }
                Err(Attempt::Corrupt(e)) => last = format!("corrupt status packet ({e})"),
                Err(Attempt::Fatal(e)) => return Err(e),
            }
        }
        let fault = if last.starts_with("no status") {
            Fault::Timeout
        } else {
            Fault::Device
        };
        Err(self.fault(
            fault,
            format!(
                "instruction {instruction:#04x}: {last}, after {} attempts",
                self.opts.retries + 1
            ),
        ))
    }

    /// Checks a status's error byte; the alert bit reads the hardware error.
    fn check(&mut self, status: Status, what: &str) -> Result<Vec<u8>, DriverFault> {
        if status.error & ERROR_ALERT != 0 {
            self.reboot_needed = true;
            let hw = self
                .read_raw(reg::HARDWARE_ERROR_STATUS, 1)
                .ok()
                .and_then(|s| s.params.first().copied());
            return Err(self.fault(
                Fault::Device,
                format!(
                    "{what}: the servo reports a hardware error ({}); it will be rebooted before the next move",
                    hw.map(hardware_error_text).unwrap_or_else(|| "Hardware Error Status unreadable".into())
                ),
            ));
        }
        let code = status.error & !ERROR_ALERT;
        if code != 0 {
            let fault = if code == 6 {
                Fault::Limit
            } else {
                Fault::Device
            };
            return Err(self.fault(
                fault,
                format!("{what}: {} (error {code})", error_text(status.error)),
            ));
        }
        Ok(status.params)
    }

    fn read_raw(&mut self, addr: u16, len: u16) -> Result<Status, DriverFault> {
        let [a0, a1] = addr.to_le_bytes();
        let [l0, l1] = len.to_le_bytes();
        self.transact(inst::READ, &[a0, a1, l0, l1])
    }

    fn read(&mut self, addr: u16, len: u16) -> Result<Vec<u8>, DriverFault> {
        let status = self.read_raw(addr, len)?;
        let data = self.check(status, &format!("read of {len} bytes at {addr}"))?;
        if data.len() != usize::from(len) {
            return Err(self.fault(
                Fault::Device,
                format!(
                    "read at {addr} returned {} bytes, expected {len}",
                    data.len()
                ),
            ));
        }
        Ok(data)
    }

    fn read_u8(&mut self, addr: u16) -> Result<u8, DriverFault> {
        Ok(self.read(addr, 1)?[0])
    }

    fn read_i32(&mut self, addr: u16) -> Result<i32, DriverFault> {
        let data = self.read(addr, 4)?;
        le_i32(&data).ok_or_else(|| self.fault(Fault::Device, format!("short read at {addr}")))
    }

    fn write(&mut self, addr: u16, data: &[u8]) -> Result<(), DriverFault> {
        let mut params = addr.to_le_bytes().to_vec();
        params.extend_from_slice(data);
        let status = self.transact(inst::WRITE, &params)?;
        self.check(status, &format!("write of {} bytes at {addr}", data.len()))
            .map(|_| ())
    }

    fn handshake(&mut self) -> Result<(), DriverFault> {
        let status = self.transact(inst::PING, &[])?;
        let ping = self.check(status, "ping").or_else(|e| {
            // A servo in a hardware-error state still answers; reboot it and ping again.
            if self.reboot_needed {
                self.reboot()?;
                self.reboot_needed = false;
                let status = self.transact(inst::PING, &[])?;
                self.check(status, "ping after reboot")
            } else {
                Err(e)
            }
        })?;
        if ping.len() < 3 {
            return Err(self.fault(
                Fault::Device,
                format!("ping returned {} bytes, expected 3", ping.len()),
            ));
        }
        let model = u16::from_le_bytes([ping[0], ping[1]]);
        let firmware = ping[2];
        let Some(name) = model_name(model) else {
            return Err(self.fault(
                Fault::Device,
                format!("model number {model} is not an X-series (or MX 2.0) servo whose control table this driver knows"),
            ));
        };
        if self.read_u8(reg::HARDWARE_ERROR_STATUS)? != 0 {
            self.reboot()?;
        }
        self.ensure_status_level()?;
        if self.read_u8(reg::OPERATING_MODE)? != POSITION_CONTROL {
            // The mode lives in EEPROM, which is only writable with torque off.
            self.write(reg::TORQUE_ENABLE, &[0])?;
            self.write(reg::OPERATING_MODE, &[POSITION_CONTROL])?;
        }
        let max_ticks = self.read_i32(reg::MAX_POSITION_LIMIT)?;
        let min_ticks = self.read_i32(reg::MIN_POSITION_LIMIT)?;
        if min_ticks >= max_ticks {
            return Err(self.fault(
                Fault::Device,
                format!("position limits min {min_ticks} >= max {max_ticks}"),
            ));
        }
        if let Some(v) = self.opts.profile_velocity {
            self.write(reg::PROFILE_VELOCITY, &v.to_le_bytes())?;
        }
        let limit = self.read_i32(reg::VELOCITY_LIMIT)?.max(0);
        let profile = self.read_i32(reg::PROFILE_VELOCITY)?.max(0);
        let units = if profile == 0 || profile > limit {
            limit
        } else {
            profile
        };
        let ticks_per_s = (f64::from(units) * RPM_PER_UNIT * TICKS_PER_REV / 60.0).max(1.0);
        self.write(reg::TORQUE_ENABLE, &[1])?;
        self.info = DxlInfo {
            model,
            model_name: name,
            firmware,
            min_ticks,
            max_ticks,
            ticks_per_s,
        };
        self.last_ticks = None;
        Ok(())
    }

    /// Makes every instruction answered (level 2); a servo at level 0 or 1 does not answer
    /// the write that raises the level, so that write waits for no status.
    fn ensure_status_level(&mut self) -> Result<(), DriverFault> {
        let level = match self.read_raw(reg::STATUS_RETURN_LEVEL, 1) {
            Ok(status) => self
                .check(status, "read of the status return level")?
                .first()
                .copied()
                .unwrap_or(0),
            // Level 0 answers pings only.
            Err(e) if e.fault == Fault::Timeout => 0,
            Err(e) => return Err(e),
        };
        if level >= 2 {
            return Ok(());
        }
        let [a0, a1] = reg::STATUS_RETURN_LEVEL.to_le_bytes();
        match self.exchange(inst::WRITE, &[a0, a1, 2], self.opts.reply_timeout) {
            Ok(_) | Err(Attempt::Corrupt(_)) => {}
            Err(Attempt::Fatal(e)) => return Err(e),
        }
        let now = self.read_u8(reg::STATUS_RETURN_LEVEL)?;
        if now != 2 {
            return Err(self.fault(
                Fault::Device,
                format!("status return level stays at {now} after writing 2"),
            ));
        }
        Ok(())
    }

    /// Reboots the servo (clears a hardware error; torque comes back off).
    fn reboot(&mut self) -> Result<(), DriverFault> {
        let status = self.transact(inst::REBOOT, &[])?;
        // The alert bit may still be set in the answer to the reboot itself.
        let code = status.error & !ERROR_ALERT;
        if code != 0 {
            return Err(self.fault(
                Fault::Device,
                format!("reboot: {} (error {code})", error_text(status.error)),
            ));
        }
        std::thread::sleep(self.opts.reboot_delay);
        Ok(())
    }

    fn present(&mut self) -> Result<(bool, i32), DriverFault> {
        // Moving (122) .. Present Position (132..136) in one read.
        let data = self.read(reg::MOVING, 14)?;
        let ticks =
            le_i32(&data[10..]).ok_or_else(|| self.fault(Fault::Device, "short position read"))?;
        self.last_ticks = Some(ticks);
        Ok((data[0] != 0, ticks))
    }

    fn move_to(&mut self, goal: i32) -> Result<f64, DriverFault> {
        let from = match self.last_ticks {
            Some(t) => t,
            None => self.present()?.1,
        };
        self.write(reg::GOAL_POSITION, &goal.to_le_bytes())?;
        let travel = (f64::from(goal) - f64::from(from)).abs() / self.info.ticks_per_s;
        let until = Instant::now()
            + self.opts.reply_timeout * 2
            + Duration::from_millis(200)
            + Duration::from_secs_f64(2.0 * travel);
        let tolerance = i64::from(self.opts.tolerance);
        let mut stopped_away = 0;
        let mut stopped_since = None;
        loop {
            let (moving, ticks) = self.present()?;
            let off = (i64::from(ticks) - i64::from(goal)).abs();
            if !moving && off <= tolerance {
                return Ok(theta_of(ticks));
            }
            if !moving {
                stopped_away += 1;
                let since = *stopped_since.get_or_insert_with(Instant::now);
                // Five polls and a grace period: a servo stalled against an obstruction raises
                // its overload shortly after it stops, and that error says more than "stopped".
                if stopped_away >= 5 && since.elapsed() >= STALL_GRACE {
                    return Err(self.fault(
                        Fault::Device,
                        format!("the servo stopped at tick {ticks}, {off} ticks from the goal {goal} (tolerance {tolerance})"),
                    ));
                }
            } else {
                stopped_away = 0;
                stopped_since = None;
            }
            if Instant::now() >= until {
                return Err(self.fault(
                    Fault::Timeout,
                    format!("the move to tick {goal} did not finish (at {ticks})"),
                ));
            }
            std::thread::sleep(self.opts.poll_interval);
        }
    }
}

/// One attempt at a transaction.
enum Attempt {
    Corrupt(PacketError),
    Fatal(DriverFault),
}

/// What the bits of Hardware Error Status (70) mean.
pub fn hardware_error_text(bits: u8) -> String {
    let names = [
        (0x01, "input voltage error"),
        (0x04, "overheating"),
        (0x08, "motor encoder error"),
        (0x10, "electrical shock"),
        (0x20, "overload"),
    ];
    let found: Vec<&str> = names
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if found.is_empty() {
        format!("hardware error status {bits:#04x}")
    } else {
        format!("{} ({bits:#04x})", found.join(", "))
    }
}

impl ActuatorDriver for DynamixelDriver {
    fn describe(&self) -> String {
        self.describe_str()
    }

    fn pose(&mut self) -> Result<f64, DriverFault> {
        self.ready()?;
        let r = self.present();
        let (_, ticks) = self.settle(r)?;
        Ok(theta_of(ticks))
    }

    fn execute(&mut self, _k: u64, _action: u32, theta: f64) -> Result<f64, DriverFault> {
        self.ready()?;
        let goal = self.goal_for(theta)?;
        let r = self.move_to(goal);
        self.settle(r)
    }
}

#[cfg(test)]
mod tests;
