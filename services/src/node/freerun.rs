//! Free-running mode: the camera captures on its own frame period instead of once per actuator
//! state, and the frame used for cycle k is the first one taken after the actuator reported the
//! pose of cycle k (the contract's rule for hardware drivers).
//!
//! - The choice of clock is [`crate::run::clock`]'s.
//! - [`FrameChooser`] tags each capture with the cycle it belongs to and its sequence number
//!   within that cycle ([`FrameHeader::seq`]; 0 is the cycle's frame).
//! - [`run_camera_free`] and [`run_features_free`] are the camera and feature-extraction loops
//!   of a free run; the other three loops are the lockstep ones of [`crate::node::loops`]. Feature
//!   extraction uses one frame per cycle, so the learner still gets exactly one belief per cycle.
//!
//! Free runs are not bit-reproducible: which frame a cycle uses depends on timing (for the
//! simulated camera the frames of one cycle are identical, so in practice they are; with real
//! cameras they are not).

use crate::node::loops::{Exit, NodeError, done_stamp, publish_done_frame};
use crate::node::ports::{FrameInbox, FrameOutbox, Outbox, PollInbox};
use crate::run::timebase::Clock;
use imsl_common::msg::{ActuatorState, FeatureSet, flags};
use imsl_common::pipeline::{CameraStage, FeatureStage};
use std::time::Duration;

/// A capture's place in the run: the actuator state it belongs to and its sequence number
/// among that cycle's frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chosen {
    pub state: ActuatorState,
    pub seq: u32,
}

#[derive(Clone, Copy, Debug)]
struct Reported {
    state: ActuatorState,
    frames: u32,
}

/// The frame-choice rule: a capture that starts at or after the `t_ns` of the latest actuator
/// state belongs to that state's cycle; the first such capture is the cycle's frame (`seq` 0),
/// later ones get 1, 2, .... A capture that started before the latest state was reported (a
/// hardware frame in flight) belongs to the previous cycle, or to none at the start.
#[derive(Clone, Debug, Default)]
pub struct FrameChooser {
    latest: Option<Reported>,
    previous: Option<Reported>,
}

impl FrameChooser {
    /// A chooser that has seen no actuator state.
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes a reported actuator state; returns whether it starts a new cycle (a state of a
    /// cycle already seen, resent after a restart, changes nothing).
    pub fn report(&mut self, state: &ActuatorState) -> bool {
        if self
            .latest
            .is_some_and(|l| state.stamp.k <= l.state.stamp.k)
        {
            return false;
        }
        self.previous = self.latest.take();
        self.latest = Some(Reported {
            state: *state,
            frames: 0,
        });
        true
    }

    /// The cycle of a capture that started at `capture_ns`, or `None` if it started before any
    /// state it could belong to.
    pub fn choose(&mut self, capture_ns: u64) -> Option<Chosen> {
        let slot = [self.latest.as_mut(), self.previous.as_mut()]
            .into_iter()
            .flatten()
            .find(|r| capture_ns >= r.state.stamp.t_ns)?;
        let seq = slot.frames;
        slot.frames = slot.frames.saturating_add(1);
        Some(Chosen {
            state: slot.state,
            seq,
        })
    }
}

/// Whether feature extraction uses a frame of cycle `k` after it used cycle `last`: the first
/// frame of each new cycle is used, every other one skipped.
pub fn uses_frame(last: Option<u64>, k: u64) -> bool {
    last.is_none_or(|l| k > l)
}

/// Free-running camera: every `period_ns` it captures at the latest reported pose and publishes
/// the frame tagged by [`FrameChooser`], its `t_ns` set to the capture's start on `clock`
/// (publishing ports keep a `t_ns` the loop set). Between captures it waits for actuator states.
/// A missed period (a capture slower than the period) is skipped, not caught up.
pub fn run_camera_free(
    stage: &mut CameraStage,
    inbox: &mut impl PollInbox<ActuatorState>,
    out: &mut impl FrameOutbox,
    clock: &dyn Clock,
    period_ns: u64,
    log: &mut dyn FnMut(&str),
) -> Result<Exit, NodeError> {
    let format = stage.format();
    let len = format.layout().len();
    let mut chooser = FrameChooser::new();
    let mut next = clock.now_ns();
    loop {
        // Take in every state reported before the next capture is due.
        loop {
            let wait = Duration::from_nanos(next.saturating_sub(clock.now_ns()));
            let Some(state) = inbox.recv_timeout_with(wait, |s| *s)? else {
                break;
            };
            if state.stamp.has(flags::DONE) {
                publish_done_frame(out, format, &state.stamp)?;
                return Ok(Exit::Done);
            }
            chooser.report(&state);
        }
        let capture_ns = clock.now_ns();
        next = next.saturating_add(period_ns).max(capture_ns);
        let Some(chosen) = chooser.choose(capture_ns) else {
            continue;
        };
        let fault = out.publish_frame(len, |h, p| {
            let fault = stage.step(&chosen.state, h, p);
            h.stamp.t_ns = capture_ns;
            h.set_seq(chosen.seq);
            fault
        })??;
        if let Some(message) = fault {
            log(&format!(
                "camera fault at cycle {}: {message}",
                chosen.state.stamp.k
            ));
        }
    }
}

/// Feature extraction in a free run: the first frame of each new cycle is used, the others
/// (later frames at the same pose) are released unread. A used frame with `seq > 0` means the
/// cycle's first frame was overwritten before this stage woke up; it is reported.
pub fn run_features_free(
    stage: &mut FeatureStage,
    inbox: &mut impl FrameInbox,
    out: &mut impl Outbox<FeatureSet>,
    log: &mut dyn FnMut(&str),
) -> Result<Exit, NodeError> {
    let mut last = None;
    loop {
        let done = inbox.recv_frame(|header, payload| -> Result<bool, NodeError> {
            if header.stamp.has(flags::DONE) {
                out.publish_with(|fs| {
                    fs.stamp = done_stamp(&header.stamp);
                    fs.count = 0;
                })?;
                return Ok(true);
            }
            let k = header.stamp.k;
            if !uses_frame(last, k) {
                return Ok(false);
            }
            if header.seq() > 0 {
                log(&format!(
                    "cycle {k}: its first frame was overwritten; using frame {} of the cycle",
                    header.seq()
                ));
            }
            out.publish_with(|fs| stage.step(header, payload, fs))??;
            last = Some(k);
            Ok(false)
        })??;
        if done {
            return Ok(Exit::Done);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::ports::PortError;
    use crate::node::ports::memory::{Frame, MemInbox, sink};
    use crate::run::factory::camera_driver;
    use crate::run::replay::ReplayGuard;
    use imsl_common::msg::Stamp;
    use imsl_common::perception::features::FeatureExtractor;
    use proptest::prelude::*;
    use std::cell::Cell;
    use std::collections::VecDeque;
    use std::rc::Rc;

    fn state(k: u64, t_ns: u64) -> ActuatorState {
        ActuatorState {
            stamp: Stamp {
                t_ns,
                ..Stamp::new(k)
            },
            theta: k as f64 * 0.1,
            ..Default::default()
        }
    }

    #[test]
    fn the_first_capture_after_a_state_is_its_cycle_frame() {
        let mut c = FrameChooser::new();
        assert_eq!(c.choose(5), None, "no pose reported yet");
        assert!(c.report(&state(0, 100)));
        assert_eq!(c.choose(99), None, "taken before the first state");
        let first = c.choose(100).unwrap();
        assert_eq!((first.state.stamp.k, first.seq), (0, 0));
        assert_eq!(c.choose(140).unwrap().seq, 1);
        assert!(c.report(&state(1, 200)));
        // A frame that started before state 1 was reported is a later frame of cycle 0.
        let late = c.choose(190).unwrap();
        assert_eq!((late.state.stamp.k, late.seq), (0, 2));
        let next = c.choose(210).unwrap();
        assert_eq!(
            (next.state.stamp.k, next.seq, next.state.theta),
            (1, 0, 0.1)
        );
        // A resent state (the actuator restarted) does not start the cycle again.
        assert!(!c.report(&state(1, 300)));
        assert_eq!(c.choose(310).unwrap().seq, 1);
    }

    proptest! {
        /// Whatever the timing, each cycle gets exactly one frame with seq 0, and it is the
        /// earliest capture at or after that cycle's state.
        #[test]
        fn exactly_one_cycle_frame_per_cycle_and_it_is_the_first_after(
            gaps in proptest::collection::vec((1u64..50, 0usize..4), 1..40),
        ) {
            let mut c = FrameChooser::new();
            let mut t = 0u64;
            let mut states = Vec::new();
            let mut tagged = Vec::new();
            for (k, (gap, captures)) in gaps.iter().enumerate() {
                t += gap;
                c.report(&state(k as u64, t));
                states.push(t);
                for _ in 0..*captures {
                    t += 3;
                    if let Some(ch) = c.choose(t) {
                        tagged.push((t, ch.state.stamp.k, ch.seq));
                    }
                }
            }
            for (k, &t_state) in states.iter().enumerate() {
                let firsts: Vec<_> = tagged.iter().filter(|f| f.1 == k as u64 && f.2 == 0).collect();
                let first_after = tagged.iter().find(|f| f.0 >= t_state).filter(|f| {
                    states.get(k + 1).is_none_or(|&next| f.0 < next)
                });
                match first_after {
                    Some(f) => prop_assert_eq!(firsts, vec![f]),
                    None => prop_assert!(firsts.is_empty()),
                }
            }
        }
    }

    #[test]
    fn feature_extraction_uses_the_first_frame_of_each_new_cycle() {
        assert!(uses_frame(None, 3));
        assert!(uses_frame(Some(2), 3));
        assert!(!uses_frame(Some(3), 3));
        assert!(!uses_frame(Some(4), 3));
    }

    /// A clock the test moves by hand.
    #[derive(Default)]
    struct ManualClock(Cell<u64>);

    impl Clock for ManualClock {
        fn now_ns(&self) -> u64 {
            self.0.get()
        }
    }

    /// Actuator states that arrive at set times on a [`ManualClock`]; waiting moves the clock.
    struct ScriptedInbox {
        clock: Rc<ManualClock>,
        script: VecDeque<ActuatorState>,
    }

    impl PollInbox<ActuatorState> for ScriptedInbox {
        fn recv_timeout_with<R>(
            &mut self,
            timeout: Duration,
            f: impl FnOnce(&ActuatorState) -> R,
        ) -> Result<Option<R>, PortError> {
            let now = self.clock.now_ns();
            let until = now + timeout.as_nanos() as u64;
            match self.script.front() {
                Some(s) if s.stamp.t_ns <= until => {
                    self.clock.0.set(now.max(s.stamp.t_ns));
                    let s = self.script.pop_front().unwrap();
                    Ok(Some(f(&s)))
                }
                Some(_) => {
                    self.clock.0.set(until);
                    Ok(None)
                }
                None => Err(PortError::Interrupted),
            }
        }
    }

    fn room_camera() -> CameraStage {
        let run = crate::run::config::test_room(5, 0);
        CameraStage::new(camera_driver(&run, &ReplayGuard::default()).unwrap())
    }

    /// The free camera captures every period at the latest pose, tags frames by the rule, and
    /// forwards the end of the run; feature extraction then uses one frame per cycle.
    #[test]
    fn free_camera_and_features_give_one_feature_set_per_cycle() {
        const PERIOD: u64 = 10;
        let clock = Rc::new(ManualClock::default());
        let mut done = state(3, 95);
        done.stamp.flags |= flags::DONE;
        let mut inbox = ScriptedInbox {
            clock: clock.clone(),
            script: [state(0, 5), state(1, 41), state(2, 43), done].into(),
        };
        let mut camera = room_camera();
        let mut frames = sink::<Frame>();
        let exit = run_camera_free(
            &mut camera,
            &mut inbox,
            &mut frames,
            &*clock,
            PERIOD,
            &mut |_| {},
        );
        assert_eq!(exit.unwrap(), Exit::Done);
        let tags: Vec<(u64, u64, u32)> = frames
            .sent
            .iter()
            .map(|(h, _)| (h.stamp.t_ns, h.stamp.k, h.seq()))
            .collect();
        // Captures at 0 (no pose: none), 10, 20, 30, 40 (cycle 0), 50 (cycle 2; cycle 1 was
        // overtaken before any capture), 60, ..., 90, then the end.
        let (last, frames_only) = tags.split_last().unwrap();
        assert_eq!(
            frames_only,
            &[
                (10, 0, 0),
                (20, 0, 1),
                (30, 0, 2),
                (40, 0, 3),
                (50, 2, 0),
                (60, 2, 1),
                (70, 2, 2),
                (80, 2, 3),
                (90, 2, 4)
            ]
        );
        assert_eq!(last.1, 3);
        assert!(frames.sent.last().unwrap().0.stamp.has(flags::DONE));
        // Every frame shows the pose of the state it is tagged with.
        for (h, p) in &frames.sent[..frames.sent.len() - 1] {
            assert_eq!(h.theta, h.stamp.k as f64 * 0.1);
            assert_eq!(p.len(), camera.format().layout().len());
        }

        let (tx, mut frame_in) = MemInbox::<Frame>::new();
        for f in frames.sent {
            tx.send(f).unwrap();
        }
        let run_features = {
            let mut stage = FeatureStage::new(FeatureExtractor::new(
                imsl_common::perception::features::FeatureParams::default()
                    .validate()
                    .unwrap(),
            ));
            let mut out = sink::<FeatureSet>();
            let mut logged = Vec::new();
            let exit = run_features_free(&mut stage, &mut frame_in, &mut out, &mut |m| {
                logged.push(m.to_string())
            });
            assert_eq!(exit.unwrap(), Exit::Done);
            assert!(logged.is_empty(), "{logged:?}");
            out.sent
        };
        let ks: Vec<u64> = run_features.iter().map(|f| f.stamp.k).collect();
        assert_eq!(ks, vec![0, 2, 3]);
        assert!(run_features[2].stamp.has(flags::DONE));
    }
}
