//! The five pipeline stages as pure state machines, shared by the in-process loop and the
//! service processes.
//!
//! Each stage turns the message of cycle `k` from upstream into its own message of cycle `k`
//! (the actuator: command `k` into the state of cycle `k + 1`). Stages that keep state drop a
//! message whose `k` they have already processed, so an upstream that resends after a restart
//! is harmless; they expose their last output so a restarted service can resend it.

use crate::driver::{ActuatorDriver, CameraDriver};
use crate::learner::{Decision, Learner};
use crate::msg::{
    ActuatorState, Belief, Command, Fault, FeatureSet, FrameHeader, FrameRef, MAX_ASPECTS,
    NO_ACTION, Stamp, flags,
};
use crate::perception::aspects::AspectBank;
use crate::perception::features::FeatureExtractor;
use crate::rng::{Stream, stream_rng};
use serde::{Deserialize, Serialize};

/// Errors a stage reports instead of producing output.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error("{topic} message of cycle {k} has protocol version {found}, expected {expected}")]
    Version {
        topic: &'static str,
        k: u64,
        found: u32,
        expected: u32,
    },
    #[error("belief of cycle {k} has {count} aspects, more than the protocol's {max}")]
    TooManyAspects { k: u64, count: usize, max: usize },
    #[error("frame of cycle {k} is {found} bytes, its header describes {expected}")]
    FrameSize {
        k: u64,
        found: usize,
        expected: usize,
    },
    #[error("feature extraction: {0}")]
    Features(#[from] crate::perception::features::FeatureError),
    #[error("learner: {0}")]
    Learner(#[from] crate::learner::ObserveError),
}

fn check_version(topic: &'static str, stamp: &Stamp) -> Result<(), StageError> {
    if stamp.version != crate::msg::PROTOCOL_VERSION {
        return Err(StageError::Version {
            topic,
            k: stamp.k,
            found: stamp.version,
            expected: crate::msg::PROTOCOL_VERSION,
        });
    }
    Ok(())
}

/// Whether `k` is new after `last`.
fn is_new(last: Option<u64>, k: u64) -> bool {
    last.is_none_or(|l| k > l)
}

/// Camera: captures the frame of cycle `k` at the pose the actuator reported.
pub struct CameraStage {
    driver: Box<dyn CameraDriver>,
}

impl CameraStage {
    pub fn new(driver: Box<dyn CameraDriver>) -> Self {
        CameraStage { driver }
    }

    /// The frame format (size and intrinsics) this camera delivers.
    pub fn format(&self) -> FrameHeader {
        self.driver.format()
    }

    /// The driver's description.
    pub fn describe(&self) -> String {
        self.driver.describe()
    }

    /// Captures into `header` and `payload` (sized by `self.format().layout()`) and returns
    /// the camera fault's message, if the driver reported one.
    ///
    /// A camera fault gives a frame with [`flags::NO_IMAGE`] (header of the driver's format, an
    /// all-zero payload that is no picture); an actuator fault in `state` gives
    /// [`flags::ACTION_FAILED`]; both also set [`flags::FAULT`]. Downstream still advances in
    /// lockstep, and the cycle is no observation (see [`AspectStage::step`] and
    /// [`LearnerStage::step`]).
    pub fn step(
        &mut self,
        state: &ActuatorState,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) -> Result<Option<String>, StageError> {
        check_version("actuator_state", &state.stamp)?;
        let mut fault_message = None;
        let format = self.driver.format();
        match self
            .driver
            .capture(state.stamp.k, state.theta, header, payload)
        {
            Ok(()) => {}
            Err(fault) => {
                *header = format;
                payload.fill(0);
                fault_message = Some(fault.to_string());
            }
        }
        header.stamp = Stamp::new(state.stamp.k);
        if state.fault != Fault::None as u32 {
            header.stamp.flags |= flags::FAULT | flags::ACTION_FAILED;
        }
        if fault_message.is_some() {
            header.stamp.flags |= flags::FAULT | flags::NO_IMAGE;
        }
        header.theta = state.theta;
        header.action = state.action;
        Ok(fault_message)
    }
}

/// Feature extraction: frame to features. Stateless apart from scratch buffers.
pub struct FeatureStage {
    extractor: FeatureExtractor,
}

impl FeatureStage {
    pub fn new(extractor: FeatureExtractor) -> Self {
        FeatureStage { extractor }
    }

    /// Extracts the features of a frame into `out`. A frame with [`flags::NO_IMAGE`] (a
    /// camera fault) is not looked at: `out` gets its stamp, pose and action and no features.
    pub fn step(
        &mut self,
        header: &FrameHeader,
        payload: &[u8],
        out: &mut FeatureSet,
    ) -> Result<(), StageError> {
        check_version("frame", &header.stamp)?;
        if header.stamp.has(flags::NO_IMAGE) {
            out.stamp = header.stamp;
            out.theta = header.theta;
            out.action = header.action;
            out.count = 0;
            return Ok(());
        }
        let expected = header.layout().len();
        if payload.len() < expected {
            return Err(StageError::FrameSize {
                k: header.stamp.k,
                found: payload.len(),
                expected,
            });
        }
        // The extractor copies the stamp, pose and action of the frame into `out`.
        self.extractor
            .extract(&FrameRef::new(header, payload), out)?;
        Ok(())
    }
}

/// Checkpointed state of aspect inference.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AspectState {
    pub bank: AspectBank,
    pub last_k: Option<u64>,
    /// The last belief published, resent after a restart.
    pub last_probs: Vec<f64>,
    pub last_stamp: Stamp,
    pub last_theta: f64,
    pub last_action: u32,
}

/// Aspect inference: features to a belief over the aspects known so far.
pub struct AspectStage {
    state: AspectState,
}

impl AspectStage {
    pub fn new(bank: AspectBank) -> Self {
        AspectStage {
            state: AspectState {
                bank,
                last_k: None,
                last_probs: Vec::new(),
                last_stamp: Stamp::default(),
                last_theta: 0.0,
                last_action: NO_ACTION,
            },
        }
    }

    /// Resumes from a checkpoint.
    pub fn from_state(state: AspectState) -> Self {
        AspectStage { state }
    }

    /// The state to checkpoint.
    pub fn state(&self) -> &AspectState {
        &self.state
    }

    /// The aspects learned so far.
    pub fn bank(&self) -> &AspectBank {
        &self.state.bank
    }

    /// Infers the belief of `features` into `out`; `Ok(false)` when `k` was already processed.
    ///
    /// A faulted cycle ([`flags::FAULT`]: no image, or the action failed so the pose of the
    /// frame is not known) is no observation: no Hough scoring, no new aspect, the aspects
    /// unchanged; `out` repeats the last belief with this cycle's stamp, pose and action.
    pub fn step(&mut self, features: &FeatureSet, out: &mut Belief) -> Result<bool, StageError> {
        check_version("features", &features.stamp)?;
        let k = features.stamp.k;
        if !is_new(self.state.last_k, k) {
            return Ok(false);
        }
        if features.stamp.has(flags::FAULT) {
            let mut stamp = features.stamp;
            stamp.flags &= !flags::NEW_ASPECT;
            self.state.last_k = Some(k);
            self.state.last_stamp = stamp;
            self.state.last_theta = features.theta;
            self.state.last_action = features.action;
            self.write_last(out);
            return Ok(true);
        }
        let inference = self.state.bank.infer(features.features());
        if inference.probs.len() > MAX_ASPECTS {
            return Err(StageError::TooManyAspects {
                k,
                count: inference.probs.len(),
                max: MAX_ASPECTS,
            });
        }
        let mut stamp = features.stamp;
        if inference.created.is_some() {
            stamp.flags |= flags::NEW_ASPECT;
        }
        self.state.last_k = Some(k);
        self.state.last_probs = inference.probs;
        self.state.last_stamp = stamp;
        self.state.last_theta = features.theta;
        self.state.last_action = features.action;
        self.write_last(out);
        Ok(true)
    }

    /// Writes the last published belief into `out` (for a resend after a restart).
    pub fn write_last(&self, out: &mut Belief) {
        let s = &self.state;
        out.stamp = s.last_stamp;
        out.theta = s.last_theta;
        out.action = s.last_action;
        out.count = s.last_probs.len() as u32;
        out.probs[..s.last_probs.len()].copy_from_slice(&s.last_probs);
        out.probs[s.last_probs.len()..].fill(0.0);
    }

    /// Whether features of cycle `k` would be processed (not a duplicate).
    pub fn is_new(&self, k: u64) -> bool {
        is_new(self.state.last_k, k)
    }

    /// Whether a belief has been published.
    pub fn has_output(&self) -> bool {
        self.state.last_k.is_some()
    }
}

/// Checkpointed state of the learner service.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LearnerState {
    pub learner: Learner,
    pub seed: u64,
    pub thetas: Vec<f64>,
    pub last_command: Option<CommandRecord>,
    /// Faulted cycles answered by re-issuing the pending command (not counted by the learner).
    #[serde(default)]
    pub faults: u64,
}

/// A command as stored in a checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandRecord {
    pub k: u64,
    pub flags: u32,
    pub action: u32,
    pub aspects: u32,
    pub theta: f64,
    pub m1: f64,
    pub m2: [f64; 3],
}

impl CommandRecord {
    /// Whether `flag` is set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }

    /// The wire message of this record.
    pub fn to_message(&self) -> Command {
        let mut stamp = Stamp::new(self.k);
        stamp.flags = self.flags;
        Command {
            stamp,
            action: self.action,
            aspects: self.aspects,
            theta: self.theta,
            m1: self.m1,
            m2_min: self.m2[0],
            m2_median: self.m2[1],
            m2_max: self.m2[2],
        }
    }
}

/// The learner: belief to command, drawing from the learner stream of cycle `k`.
pub struct LearnerStage {
    state: LearnerState,
}

impl LearnerStage {
    pub fn new(learner: Learner, seed: u64, thetas: Vec<f64>) -> Self {
        LearnerStage {
            state: LearnerState {
                learner,
                seed,
                thetas,
                last_command: None,
                faults: 0,
            },
        }
    }

    /// Resumes from a checkpoint.
    pub fn from_state(state: LearnerState) -> Self {
        LearnerStage { state }
    }

    /// The state to checkpoint.
    pub fn state(&self) -> &LearnerState {
        &self.state
    }

    /// The learner.
    pub fn learner(&self) -> &Learner {
        &self.state.learner
    }

    /// Updates with the belief of cycle `k` and decides command `k`; `Ok(None)` when `k` was
    /// already processed. A command with [`flags::DONE`] ends the run (habituated or out of
    /// budget); its action is [`NO_ACTION`].
    ///
    /// A faulted belief ([`flags::FAULT`]) is not shown to the learner: nothing is counted, the
    /// previous belief and the pending action stay, no action of the budget is used and nothing
    /// is drawn. Instead the pending command is re-issued ([`flags::RETRY`]): after a failed
    /// action ([`flags::ACTION_FAILED`]) the last command again, after a camera fault alone a
    /// [`flags::HOLD`] that re-observes the pose the pending action reached. The next good
    /// belief completes the pending transition, so a transient fault changes what is learned
    /// only through the drivers' own behaviour (e.g. noise drawn for another cycle).
    ///
    /// The strategy's draws come from the learner stream of the decision's index (actions
    /// taken so far), which equals `k` in a run without faults.
    pub fn step(&mut self, belief: &Belief) -> Result<Option<(Command, Decision)>, StageError> {
        check_version("belief", &belief.stamp)?;
        let k = belief.stamp.k;
        if !self.is_new(k) {
            return Ok(None);
        }
        if belief.stamp.has(flags::FAULT) {
            return Ok(Some(self.reissue(belief)));
        }
        let learner = &self.state.learner;
        let mut rng = stream_rng(self.state.seed, Stream::Learner, learner.actions_taken());
        let decision = self
            .state
            .learner
            .observe(k, belief.probs(), false, &mut rng)?;
        let (action, theta, mut fl) = match decision.action {
            Some(a) => (a as u32, self.state.thetas[a], 0),
            None => (NO_ACTION, f64::NAN, flags::DONE),
        };
        fl |= belief.stamp.flags & flags::NEW_ASPECT;
        let record = CommandRecord {
            k,
            flags: fl,
            action,
            aspects: decision.aspects as u32,
            theta,
            m1: decision.m1,
            m2: [decision.m2.min, decision.m2.median, decision.m2.max],
        };
        self.state.last_command = Some(record);
        Ok(Some((record.to_message(), decision)))
    }

    /// The command of a faulted cycle: the pending command again, with [`flags::RETRY`].
    fn reissue(&mut self, belief: &Belief) -> (Command, Decision) {
        let k = belief.stamp.k;
        let last = self.state.last_command.filter(|c| !c.has(flags::DONE));
        let failed = belief.stamp.has(flags::ACTION_FAILED);
        let (action, theta, hold) = match last {
            Some(c) if failed => (c.action, c.theta, c.flags & flags::HOLD),
            Some(c) => (c.action, c.theta, flags::HOLD),
            None => (NO_ACTION, f64::NAN, flags::HOLD),
        };
        let learner = &self.state.learner;
        let atg = learner.atg();
        let m2 = crate::metrics::M2Stats::of(&atg.m2());
        let decision = Decision {
            k,
            action: (action != NO_ACTION).then_some(action as usize),
            habituated: false,
            budget_exhausted: false,
            updated: false,
            m1: atg.m1(),
            m2,
            aspects: atg.n_aspects(),
        };
        let record = CommandRecord {
            k,
            flags: flags::RETRY | hold,
            action,
            aspects: decision.aspects as u32,
            theta,
            m1: decision.m1,
            m2: [m2.min, m2.median, m2.max],
        };
        self.state.last_command = Some(record);
        self.state.faults += 1;
        (record.to_message(), decision)
    }

    /// Faulted cycles answered with a re-issued command so far.
    pub fn faults(&self) -> u64 {
        self.state.faults
    }

    /// Whether a belief of cycle `k` would be processed (not a duplicate).
    pub fn is_new(&self, k: u64) -> bool {
        is_new(self.state.last_command.map(|c| c.k), k)
    }

    /// The last command decided, for a resend after a restart.
    pub fn last_command(&self) -> Option<Command> {
        self.state.last_command.map(|c| c.to_message())
    }
}

/// Checkpointed state of the actuator service.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ActuatorRecord {
    /// Command `k` executed last, if any.
    pub last_k: Option<u64>,
    /// The state published for it (cycle `k + 1`).
    pub theta: f64,
    pub commanded_theta: f64,
    pub action: u32,
    pub fault: u32,
}

impl ActuatorRecord {
    /// The wire message of this record: the state of cycle `last_k + 1` (or 0).
    pub fn to_message(&self) -> ActuatorState {
        ActuatorState {
            stamp: Stamp::new(self.last_k.map_or(0, |k| k + 1)),
            theta: self.theta,
            commanded_theta: self.commanded_theta,
            action: self.action,
            fault: self.fault,
        }
    }
}

/// Actuator: executes command `k` and reports the pose of cycle `k + 1`.
pub struct ActuatorStage {
    driver: Box<dyn ActuatorDriver>,
    record: ActuatorRecord,
}

impl ActuatorStage {
    /// A fresh actuator stage: the initial state (cycle 0) reports the driver's current pose.
    pub fn new(mut driver: Box<dyn ActuatorDriver>) -> Self {
        let (theta, fault) = match driver.pose() {
            Ok(t) => (t, Fault::None),
            Err(f) => (f64::NAN, f.fault),
        };
        let record = ActuatorRecord {
            last_k: None,
            theta,
            commanded_theta: theta,
            action: NO_ACTION,
            fault: fault as u32,
        };
        ActuatorStage { driver, record }
    }

    /// Resumes after a restart with the record the previous process checkpointed.
    pub fn resume(driver: Box<dyn ActuatorDriver>, record: ActuatorRecord) -> Self {
        ActuatorStage { driver, record }
    }

    /// The state to checkpoint.
    pub fn record(&self) -> ActuatorRecord {
        self.record
    }

    /// The driver's description.
    pub fn describe(&self) -> String {
        self.driver.describe()
    }

    /// The state to publish now (cycle 0 at start, or the last result after a restart).
    pub fn current(&self) -> ActuatorState {
        self.record.to_message()
    }

    /// Executes `command`; `Ok(None)` when it was already executed (a resend) or ends the run.
    /// A [`flags::HOLD`] command does not move: it reports the pose the driver is at. On a
    /// fault the state carries its [`Fault`] code, the driver's message (second element) and
    /// the pose the driver reports, or the last known pose if it cannot.
    pub fn step(
        &mut self,
        command: &Command,
    ) -> Result<Option<(ActuatorState, Option<String>)>, StageError> {
        check_version("command", &command.stamp)?;
        let k = command.stamp.k;
        if !is_new(self.record.last_k, k) || command.stamp.has(flags::DONE) {
            return Ok(None);
        }
        let hold = command.stamp.has(flags::HOLD);
        let result = if hold {
            self.driver.pose()
        } else {
            self.driver.execute(k, command.action, command.theta)
        };
        let (theta, fault, message) = match result {
            Ok(t) => (t, Fault::None, None),
            Err(f) => (
                self.driver.pose().unwrap_or(self.record.theta),
                f.fault,
                Some(f.to_string()),
            ),
        };
        self.record = ActuatorRecord {
            last_k: Some(k),
            theta,
            commanded_theta: if hold { theta } else { command.theta },
            action: command.action,
            fault: fault as u32,
        };
        Ok(Some((self.record.to_message(), message)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::DriverFault;
    use crate::learner::LearnerConfig;
    use crate::msg::{Feature, FrameLayout};
    use crate::perception::aspects::AspectParams;

    /// A camera that fails when told to and otherwise writes a constant grey frame.
    struct Camera {
        fail: bool,
    }

    impl CameraDriver for Camera {
        fn describe(&self) -> String {
            "test camera".into()
        }
        fn format(&self) -> FrameHeader {
            FrameHeader {
                width: 4,
                height: 2,
                fx: 1.0,
                fy: 1.0,
                depth_scale: 0.001,
                ..Default::default()
            }
        }
        fn capture(
            &mut self,
            _k: u64,
            _theta: f64,
            header: &mut FrameHeader,
            payload: &mut [u8],
        ) -> Result<(), DriverFault> {
            if self.fail {
                payload.fill(7);
                return Err(DriverFault::new(Fault::Disconnected, "unplugged"));
            }
            *header = self.format();
            payload.fill(128);
            Ok(())
        }
    }

    /// An actuator that reaches every pose exactly, or fails when told to.
    #[derive(Default)]
    struct Actuator {
        pose: f64,
        fail: bool,
    }

    impl ActuatorDriver for Actuator {
        fn describe(&self) -> String {
            "test actuator".into()
        }
        fn pose(&mut self) -> Result<f64, DriverFault> {
            Ok(self.pose)
        }
        fn execute(&mut self, _k: u64, _action: u32, theta: f64) -> Result<f64, DriverFault> {
            if self.fail {
                return Err(DriverFault::new(Fault::Timeout, "no confirmation"));
            }
            self.pose = theta;
            Ok(theta)
        }
    }

    fn state(k: u64, fault: Fault) -> ActuatorState {
        ActuatorState {
            stamp: Stamp::new(k),
            theta: 0.5,
            commanded_theta: 0.5,
            action: 1,
            fault: fault as u32,
        }
    }

    fn capture(camera: &mut CameraStage, st: &ActuatorState) -> (FrameHeader, Vec<u8>) {
        let mut header = camera.format();
        let mut payload = vec![0u8; header.layout().len()];
        camera.step(st, &mut header, &mut payload).expect("step");
        (header, payload)
    }

    #[test]
    fn camera_stage_separates_camera_and_actuator_faults() {
        let mut ok = CameraStage::new(Box::new(Camera { fail: false }));
        let mut bad = CameraStage::new(Box::new(Camera { fail: true }));
        let (h, _) = capture(&mut ok, &state(3, Fault::None));
        assert_eq!(h.stamp.flags, 0);
        let (h, _) = capture(&mut ok, &state(3, Fault::Limit));
        assert_eq!(h.stamp.flags, flags::FAULT | flags::ACTION_FAILED);
        let (h, p) = capture(&mut bad, &state(4, Fault::None));
        assert_eq!(h.stamp.flags, flags::FAULT | flags::NO_IMAGE);
        assert_eq!((h.stamp.k, h.theta, h.action), (4, 0.5, 1));
        assert_eq!(
            h.layout(),
            FrameLayout {
                width: 4,
                height: 2
            }
        );
        assert!(
            p.iter().all(|&b| b == 0),
            "no half-written image is passed on"
        );
        let (h, _) = capture(&mut bad, &state(5, Fault::Disconnected));
        assert_eq!(
            h.stamp.flags,
            flags::FAULT | flags::NO_IMAGE | flags::ACTION_FAILED
        );
    }

    #[test]
    fn a_frame_without_image_gives_no_features_and_no_aspect() {
        let mut features = FeatureStage::new(FeatureExtractor::new(
            crate::perception::features::FeatureParams::default()
                .validate()
                .expect("params"),
        ));
        let mut header = FrameHeader {
            stamp: Stamp::new(9),
            theta: 0.25,
            action: 2,
            ..Default::default()
        };
        header.stamp.flags = flags::FAULT | flags::NO_IMAGE;
        // Not even a valid size or intrinsics: the frame is not looked at.
        let mut out = Box::<FeatureSet>::default();
        out.count = 5;
        features
            .step(&header, &[], &mut out)
            .expect("no-image frame");
        assert_eq!(
            (out.count, out.stamp, out.theta, out.action),
            (0, header.stamp, 0.25, 2)
        );

        let config = AspectParams::default().validate().expect("params");
        let mut aspects = AspectStage::new(AspectBank::new(config));
        let mut good = Box::<FeatureSet>::default();
        good.stamp = Stamp::new(8);
        good.count = 3;
        for (i, f) in good.features[..3].iter_mut().enumerate() {
            *f = Feature {
                x: 100.0 + 50.0 * i as f32,
                y: 80.0,
                sigma: 4.0,
                response: 0.5,
                rgb: [1.0, 0.1, 0.1],
                xyz: [0.3 * i as f32, 0.0, 2.0],
            };
        }
        let mut belief = Box::<Belief>::default();
        assert!(aspects.step(&good, &mut belief).expect("good"));
        assert!(belief.stamp.has(flags::NEW_ASPECT));
        let bank = serde_json::to_string(aspects.bank()).expect("json");
        let before = belief.probs().to_vec();
        assert!(aspects.step(&out, &mut belief).expect("faulted"));
        assert_eq!(serde_json::to_string(aspects.bank()).expect("json"), bank);
        assert_eq!(belief.probs(), &before[..]);
        assert_eq!(belief.stamp, header.stamp);
        assert!(!belief.stamp.has(flags::NEW_ASPECT));
        // The faulted cycle is processed once; a resend of it is a duplicate.
        assert!(!aspects.step(&out, &mut belief).expect("duplicate"));
        // An actuator fault with a real image is no observation either.
        let mut failed = good.clone();
        failed.stamp = Stamp::new(10);
        failed.stamp.flags = flags::FAULT | flags::ACTION_FAILED;
        failed.features[0].x += 40.0;
        assert!(aspects.step(&failed, &mut belief).expect("failed action"));
        assert_eq!(serde_json::to_string(aspects.bank()).expect("json"), bank);
    }

    fn belief(k: u64, probs: &[f64], fl: u32) -> Belief {
        let mut b = Belief {
            stamp: Stamp {
                flags: fl,
                ..Stamp::new(k)
            },
            ..Default::default()
        };
        b.count = probs.len() as u32;
        b.probs[..probs.len()].copy_from_slice(probs);
        b
    }

    fn learner_stage() -> LearnerStage {
        let learner = Learner::new(3, LearnerConfig::default(), "random").expect("learner");
        LearnerStage::new(learner, 7, vec![-0.5, 0.0, 0.5])
    }

    #[test]
    fn the_learner_reissues_instead_of_counting_a_faulted_cycle() {
        let mut stage = learner_stage();
        let (c0, _) = stage.step(&belief(0, &[1.0], 0)).unwrap().unwrap();
        assert_eq!(c0.stamp.flags, 0);
        // The action failed: the same command again, nothing counted or drawn.
        let failed = flags::FAULT | flags::ACTION_FAILED;
        let (c1, d1) = stage.step(&belief(1, &[1.0], failed)).unwrap().unwrap();
        assert_eq!((c1.action, c1.theta), (c0.action, c0.theta));
        assert_eq!(c1.stamp.flags, flags::RETRY);
        assert!(!d1.updated);
        // No image after a move that worked: hold and look again.
        let (c2, _) = stage
            .step(&belief(2, &[1.0], flags::FAULT | flags::NO_IMAGE))
            .unwrap()
            .unwrap();
        assert_eq!(c2.stamp.flags, flags::RETRY | flags::HOLD);
        assert_eq!(c2.action, c0.action);
        // The hold itself failed: the hold is repeated, not the move.
        let (c3, _) = stage.step(&belief(3, &[1.0], failed)).unwrap().unwrap();
        assert_eq!(c3.stamp.flags, flags::RETRY | flags::HOLD);
        assert_eq!(stage.learner().updates(), 0);
        assert_eq!(stage.learner().actions_taken(), 1);
        assert_eq!(stage.faults(), 3);
        // The good observation completes the pending transition, from the belief before it.
        let (c4, d4) = stage.step(&belief(4, &[0.0, 1.0], 0)).unwrap().unwrap();
        assert!(d4.updated);
        assert_eq!(c4.stamp.flags, 0);
        assert_eq!(stage.learner().updates(), 1);
        let atg = stage.learner().atg();
        assert_eq!(atg.total(0, c0.action as usize), 1.0);
        // The draw of the second decision is the one an unfaulted run makes at k = 1.
        let mut clean = learner_stage();
        clean.step(&belief(0, &[1.0], 0)).unwrap();
        let (e1, _) = clean.step(&belief(1, &[0.0, 1.0], 0)).unwrap().unwrap();
        assert_eq!(c4.action, e1.action);
        // Resends of an answered faulted cycle are dropped.
        assert!(stage.step(&belief(3, &[1.0], failed)).unwrap().is_none());
    }

    #[test]
    fn a_fault_before_any_command_holds_and_the_actuator_does_not_move() {
        let mut stage = learner_stage();
        let (c0, d0) = stage
            .step(&belief(0, &[], flags::FAULT | flags::NO_IMAGE))
            .unwrap()
            .unwrap();
        assert_eq!(c0.stamp.flags, flags::RETRY | flags::HOLD);
        assert_eq!(c0.action, NO_ACTION);
        assert!(c0.theta.is_nan() && d0.action.is_none());
        assert!(stage.learner().last_k().is_none());

        let driver = Box::new(Actuator {
            pose: 0.25,
            ..Default::default()
        });
        let mut actuator = ActuatorStage::new(driver);
        let (s1, fault) = actuator.step(&c0).unwrap().unwrap();
        assert!(fault.is_none());
        // Executing the hold's NaN target would have moved the pose to NaN.
        assert_eq!((s1.stamp.k, s1.theta, s1.fault), (1, 0.25, 0));
        // A real command moves; a failed one reports its fault and message.
        let mut cmd = c0;
        cmd.stamp = Stamp::new(1);
        cmd.action = 2;
        cmd.theta = 0.5;
        let (s2, _) = actuator.step(&cmd).unwrap().unwrap();
        assert_eq!(s2.theta, 0.5);
        cmd.stamp = Stamp::new(2);
        cmd.theta = -0.5;
        let failing = Box::new(Actuator {
            pose: 0.5,
            fail: true,
        });
        let mut actuator = ActuatorStage::resume(failing, actuator.record());
        let (s3, fault) = actuator.step(&cmd).unwrap().unwrap();
        assert_eq!(s3.fault, Fault::Timeout as u32);
        assert_eq!(s3.theta, 0.5, "the pose the driver reports after the fault");
        assert!(fault.unwrap().contains("no confirmation"));
    }
}
