//! Replay drivers: a recorded session (an imsl MCAP recording, see [`crate::mcap_io`]) standing
//! in for the camera or the actuator.
//!
//! `replay:FILE` (lockstep, the default) gives the camera the recorded frame of cycle `k` for
//! cycle `k`. `replay:FILE?pace=recorded` plays the recording like a free-running camera: the
//! recording starts at the first capture and runs in real time, and each capture returns the
//! first frame recorded at or after the elapsed time (waiting for it), skipping the frames that
//! went by meanwhile; once the stream has no more frames, every capture reports its end and
//! [`ReplayCamera::end_signal`] says where (a run ends on it rather than retrying). The
//! actuator always answers command `k` with the recorded pose of cycle
//! `k + 1` and reports a divergence if the command differs from the recorded one.

use crate::mcap_io::{
    Recorded, RecordedFrame, RecordingError, RecordingReader, Select, read_info, topics,
};
use imsl_common::driver::{ActuatorDriver, CameraDriver, DriverFault};
use imsl_common::msg::{ActuatorState, Command, Fault, FrameHeader, NO_ACTION, Stamp, flags};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

/// How a replayed camera paces its frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pace {
    /// The frame recorded for cycle `k` is the frame of cycle `k`.
    Lockstep,
    /// Real time from the first capture, as the frames were recorded.
    Recorded,
}

/// A `replay:` driver argument: the file and its options.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReplaySource {
    pub path: PathBuf,
    pub pace: Pace,
}

/// Why a replay could not start or continue.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("replay:{spec}: {reason}")]
    Option { spec: String, reason: String },
    #[error(
        "replay of {} diverged at cycle {k}: the learner asked for action {asked} \
         (theta {asked_theta}), the recording has action {recorded} (theta {recorded_theta})",
        path.display()
    )]
    Diverged {
        path: PathBuf,
        k: u64,
        asked: u32,
        asked_theta: f64,
        recorded: u32,
        recorded_theta: f64,
    },
    #[error(
        "{}: the recording has no {what} for cycle {k} (its last {what} is of cycle {last})",
        path.display()
    )]
    Ended {
        path: PathBuf,
        what: &'static str,
        k: u64,
        last: u64,
    },
    /// Command `k` was asked of a recording whose run ended before it (a command with the
    /// done flag at cycle `end`, after `actions` actions).
    #[error(
        "{}: the recording has no command for cycle {k}: its run ended at cycle {end} after \
         {actions} actions (replay it with --max-actions {actions} or fewer)",
        path.display()
    )]
    RunEnded {
        path: PathBuf,
        k: u64,
        end: u64,
        actions: usize,
    },
    #[error("{}: {reason}", path.display())]
    Content { path: PathBuf, reason: String },
}

impl ReplaySource {
    /// Reads the path of a `replay:` driver: `FILE` or `FILE?pace=lockstep|recorded`. A file
    /// whose name itself contains `?` is taken as it is when it exists.
    pub fn parse(path: &Path) -> Result<ReplaySource, ReplayError> {
        let plain = ReplaySource {
            path: path.to_path_buf(),
            pace: Pace::Lockstep,
        };
        let Some(text) = path.to_str() else {
            return Ok(plain);
        };
        if path.is_file() {
            return Ok(plain);
        }
        let Some((file, query)) = text.rsplit_once('?') else {
            return Ok(plain);
        };
        let err = |reason: String| ReplayError::Option {
            spec: text.to_string(),
            reason,
        };
        let mut source = ReplaySource {
            path: PathBuf::from(file),
            pace: Pace::Lockstep,
        };
        for option in query.split('&') {
            match option.split_once('=') {
                Some(("pace", "lockstep")) => source.pace = Pace::Lockstep,
                Some(("pace", "recorded")) => source.pace = Pace::Recorded,
                Some(("pace", other)) => {
                    return Err(err(format!(
                        "pace '{other}': expected pace=lockstep or pace=recorded"
                    )));
                }
                _ => {
                    return Err(err(format!(
                        "unknown option '{option}': expected pace=lockstep or pace=recorded"
                    )));
                }
            }
        }
        Ok(source)
    }
}

fn device_fault(e: impl std::fmt::Display) -> DriverFault {
    DriverFault::new(Fault::Device, e.to_string())
}

/// A camera that plays back the frames of a recording.
pub struct ReplayCamera {
    source: ReplaySource,
    format: FrameHeader,
    frames: u64,
    last_k: u64,
    reader: RecordingReader,
    /// The next frame of the stream, read ahead.
    next: Option<RecordedFrame>,
    /// Cycle of the last frame taken from the stream.
    pulled: Option<u64>,
    /// Wall time of the first capture and log time of the first frame (paced replay).
    clock: Option<(Instant, u64)>,
    first_log_time: u64,
    /// Set when a paced stream has run out of frames.
    end: EndSignal,
}

/// Where a paced replay ran out of frames: the first cycle without one, and the recorded
/// cycle of the last frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamEnd {
    pub k: u64,
    pub last: u64,
}

/// Shared with whoever must stop the run when a paced replay camera runs out of frames: empty
/// until then.
pub type EndSignal = Arc<OnceLock<StreamEnd>>;

impl std::fmt::Debug for ReplayCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplayCamera")
            .field("source", &self.source)
            .field("frames", &self.frames)
            .finish()
    }
}

impl ReplayCamera {
    /// Opens the recording and reads its first frame (which fixes the format).
    pub fn open(source: &ReplaySource) -> Result<ReplayCamera, ReplayError> {
        let path = &source.path;
        let info = read_info(path)?;
        let frames = info.count(topics::FRAME);
        let mut reader = RecordingReader::open(path, Select::Frames)?;
        let first = match reader.next() {
            Some(frame) => match frame? {
                Recorded::Frame(f) => f,
                _ => unreachable!("a frames-only reader yields frames"),
            },
            None => {
                return Err(ReplayError::Content {
                    path: path.clone(),
                    reason: format!(
                        "the recording has no frames (no {} messages)",
                        topics::FRAME
                    ),
                });
            }
        };
        let mut format = first.header;
        format.stamp = Stamp::new(0);
        format.theta = 0.0;
        format.action = NO_ACTION;
        Ok(ReplayCamera {
            source: source.clone(),
            format,
            frames,
            last_k: first.header.stamp.k + frames.saturating_sub(1),
            reader,
            first_log_time: first.log_time,
            next: Some(first),
            pulled: None,
            clock: None,
            end: EndSignal::default(),
        })
    }

    /// The signal a paced camera sets when its recording has no more frames (a lockstep
    /// camera's end is known in advance from [`ReplayCamera::covers`] and does not set it).
    pub fn end_signal(&self) -> EndSignal {
        self.end.clone()
    }

    /// Frames in the recording.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// How the frames are paced.
    pub fn pace(&self) -> Pace {
        self.source.pace
    }

    /// Whether the recording has a frame for cycle `k` in lockstep (frames of a run are
    /// recorded for cycles 0, 1, ... without gaps); a paced camera answers `true` until its
    /// stream ends.
    pub fn covers(&self, k: u64) -> bool {
        self.source.pace == Pace::Recorded || k <= self.last_k
    }

    /// The error for a cycle past the end of the recording.
    pub fn ended(&self, k: u64) -> ReplayError {
        ReplayError::Ended {
            path: self.source.path.clone(),
            what: "frame",
            k,
            last: self.last_k,
        }
    }

    fn pull(&mut self) -> Result<Option<RecordedFrame>, ReplayError> {
        let frame = match self.next.take() {
            Some(f) => Some(f),
            None => match self.reader.next() {
                None => None,
                Some(Ok(Recorded::Frame(f))) => Some(f),
                Some(Ok(_)) => unreachable!("a frames-only reader yields frames"),
                Some(Err(e)) => return Err(e.into()),
            },
        };
        if let Some(f) = &frame {
            self.pulled = Some(f.header.stamp.k);
        }
        Ok(frame)
    }

    fn rewind(&mut self) -> Result<(), ReplayError> {
        self.reader = RecordingReader::open(&self.source.path, Select::Frames)?;
        self.next = None;
        self.pulled = None;
        Ok(())
    }

    fn lockstep_frame(&mut self, k: u64) -> Result<RecordedFrame, ReplayError> {
        // A restarted pipeline may ask for a cycle the stream has passed.
        let passed = match &self.next {
            Some(f) => f.header.stamp.k > k,
            None => self.pulled.is_some_and(|p| p >= k),
        };
        if passed {
            self.rewind()?;
        }
        loop {
            let Some(f) = self.pull()? else {
                return Err(self.ended(k));
            };
            let fk = f.header.stamp.k;
            if fk < k {
                continue;
            }
            if fk > k {
                self.next = Some(f);
                return Err(ReplayError::Content {
                    path: self.source.path.clone(),
                    reason: format!("no frame for cycle {k} (the next one is of cycle {fk})"),
                });
            }
            return Ok(f);
        }
    }

    fn paced_frame(&mut self, k: u64) -> Result<RecordedFrame, ReplayError> {
        let now = Instant::now();
        let (start, first) = *self.clock.get_or_insert((now, self.first_log_time));
        let elapsed = now.duration_since(start).as_nanos() as u64;
        let target = first.saturating_add(elapsed);
        loop {
            let Some(f) = self.pull()? else {
                let _ = self.end.set(StreamEnd {
                    k,
                    last: self.last_k,
                });
                return Err(self.ended(k));
            };
            if f.log_time < target {
                continue;
            }
            let wait = f.log_time - target;
            if wait > 0 {
                std::thread::sleep(Duration::from_nanos(wait));
            }
            return Ok(f);
        }
    }
}

impl CameraDriver for ReplayCamera {
    fn describe(&self) -> String {
        format!(
            "replay camera ({}, {} frames {}x{}, {})",
            self.source.path.display(),
            self.frames,
            self.format.width,
            self.format.height,
            match self.source.pace {
                Pace::Lockstep => "lockstep",
                Pace::Recorded => "paced by the recorded times",
            }
        )
    }

    fn format(&self) -> FrameHeader {
        self.format
    }

    /// Writes the recorded frame of cycle `k` (lockstep) or the one due now (paced). A frame
    /// recorded during a camera fault (fault flag, all-zero image) replays as that fault.
    fn capture(
        &mut self,
        k: u64,
        theta: f64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) -> Result<(), DriverFault> {
        let frame = match self.source.pace {
            Pace::Lockstep => self.lockstep_frame(k),
            Pace::Recorded => self.paced_frame(k),
        }
        .map_err(|e| DriverFault::new(Fault::Disconnected, e.to_string()))?;
        let layout = frame.header.layout();
        if layout != self.format.layout() {
            return Err(device_fault(format!(
                "frame of cycle {} is {}x{}, the recording started with {}x{}",
                frame.header.stamp.k,
                layout.width,
                layout.height,
                self.format.width,
                self.format.height
            )));
        }
        let len = layout.len();
        if payload.len() < len || frame.payload.len() < len {
            return Err(device_fault(format!(
                "frame buffer of {} bytes, the recorded frame needs {len}",
                payload.len()
            )));
        }
        if frame.header.stamp.has(flags::FAULT) && frame.payload.iter().all(|&b| b == 0) {
            return Err(device_fault(format!(
                "the camera faulted at recorded cycle {}",
                frame.header.stamp.k
            )));
        }
        payload[..len].copy_from_slice(&frame.payload[..len]);
        *header = frame.header;
        header.stamp = Stamp::new(k);
        header.theta = theta;
        Ok(())
    }
}

/// The commands and actuator states of a recording, by cycle.
#[derive(Clone, Debug)]
pub struct ReplayScript {
    path: PathBuf,
    /// The cycle of the recorded run's last command (the one with the done flag), if recorded.
    end: Option<u64>,
    commands: BTreeMap<u64, Command>,
    states: BTreeMap<u64, ActuatorState>,
}

impl ReplayScript {
    /// Reads the commands and actuator states of `path` (the first of each cycle; a resend
    /// after a restart repeats it).
    pub fn load(path: &Path) -> Result<ReplayScript, ReplayError> {
        let mut commands = BTreeMap::new();
        let mut states = BTreeMap::new();
        let mut end: Option<u64> = None;
        for item in RecordingReader::open(path, Select::NoFrames)? {
            match item? {
                Recorded::Command(c) if c.stamp.has(flags::DONE) => {
                    end = Some(end.map_or(c.stamp.k, |e| e.min(c.stamp.k)));
                }
                Recorded::Command(c) if !c.stamp.has(flags::DONE) => {
                    commands.entry(c.stamp.k).or_insert(c);
                }
                Recorded::State(s) if !s.stamp.has(flags::DONE) => {
                    states.entry(s.stamp.k).or_insert(s);
                }
                _ => {}
            }
        }
        if !states.contains_key(&0) {
            return Err(ReplayError::Content {
                path: path.to_path_buf(),
                reason: format!(
                    "the recording has no actuator state of cycle 0 on {} (a camera-only \
                     recording cannot replay the actuator)",
                    topics::ACTUATOR_STATE
                ),
            });
        }
        Ok(ReplayScript {
            path: path.to_path_buf(),
            end,
            commands,
            states,
        })
    }

    /// The last recorded command's cycle.
    pub fn last_cycle(&self) -> u64 {
        self.commands.keys().next_back().copied().unwrap_or(0)
    }

    /// Commands recorded.
    pub fn commands(&self) -> usize {
        self.commands.len()
    }

    /// Checks that command `k` asks for the recorded action (index and angle, bit for bit).
    pub fn check(&self, k: u64, action: u32, theta: f64) -> Result<&Command, ReplayError> {
        let Some(recorded) = self.commands.get(&k) else {
            if let Some(end) = self.end.filter(|e| k >= *e) {
                return Err(ReplayError::RunEnded {
                    path: self.path.clone(),
                    k,
                    end,
                    actions: self.commands.range(..end).count(),
                });
            }
            return Err(ReplayError::Ended {
                path: self.path.clone(),
                what: "command",
                k,
                last: self.last_cycle(),
            });
        };
        if recorded.action != action || recorded.theta.to_bits() != theta.to_bits() {
            return Err(ReplayError::Diverged {
                path: self.path.clone(),
                k,
                asked: action,
                asked_theta: theta,
                recorded: recorded.action,
                recorded_theta: recorded.theta,
            });
        }
        Ok(recorded)
    }

    /// The recorded state of cycle `k`.
    pub fn state(&self, k: u64) -> Result<&ActuatorState, ReplayError> {
        self.states.get(&k).ok_or_else(|| ReplayError::Ended {
            path: self.path.clone(),
            what: "actuator state",
            k,
            last: self.states.keys().next_back().copied().unwrap_or(0),
        })
    }
}

/// An actuator that answers each command with the pose the recording reached for it.
#[derive(Debug)]
pub struct ReplayActuator {
    script: Arc<ReplayScript>,
    pose: f64,
    /// The recorded initial fault (the device could not report its pose), reported once.
    initial_fault: Option<Fault>,
}

impl ReplayActuator {
    /// Opens the recording of `source` (its pace option does not apply to the actuator).
    pub fn open(source: &ReplaySource) -> Result<ReplayActuator, ReplayError> {
        Ok(ReplayActuator::from_script(Arc::new(ReplayScript::load(
            &source.path,
        )?)))
    }

    /// An actuator replaying `script`, at the recorded pose of cycle 0.
    pub fn from_script(script: Arc<ReplayScript>) -> ReplayActuator {
        let initial = *script
            .state(0)
            .expect("a loaded script has the state of cycle 0");
        ReplayActuator {
            script,
            pose: initial.theta,
            initial_fault: (initial.fault != 0).then(|| Fault::from_code(initial.fault)),
        }
    }

    /// The recorded commands and states.
    pub fn script(&self) -> &Arc<ReplayScript> {
        &self.script
    }
}

impl ActuatorDriver for ReplayActuator {
    fn describe(&self) -> String {
        format!(
            "replay actuator ({}, {} commands)",
            self.script.path.display(),
            self.script.commands()
        )
    }

    fn pose(&mut self) -> Result<f64, DriverFault> {
        if let Some(fault) = self.initial_fault.take() {
            return Err(DriverFault::new(fault, "recorded fault at cycle 0"));
        }
        Ok(self.pose)
    }

    /// Answers command `k` with the recorded state of cycle `k + 1`, including a recorded fault;
    /// a command other than the recorded one is a divergence ([`Fault::Device`]).
    fn execute(&mut self, k: u64, action: u32, theta: f64) -> Result<f64, DriverFault> {
        self.initial_fault = None;
        self.script.check(k, action, theta).map_err(device_fault)?;
        let state = *self.script.state(k + 1).map_err(device_fault)?;
        self.pose = state.theta;
        if state.fault != 0 {
            return Err(DriverFault::new(
                Fault::from_code(state.fault),
                format!("recorded fault at cycle {}", k + 1),
            ));
        }
        Ok(state.theta)
    }
}

#[cfg(test)]
mod tests;
