//! The five service loops: receive, step, publish. Each is generic over its ports, so the same
//! loop runs over iceoryx2 in a service process and over in-memory fakes in tests.
//!
//! The end of a run travels around the ring: the learner's final command carries
//! [`flags::DONE`]; the actuator, camera, feature extraction and aspect inference each forward
//! it and return, and the learner returns when the `DONE` belief comes back.

use crate::node::ports::{FrameInbox, FrameOutbox, Inbox, Outbox, PortError};
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, FrameHeader, Stamp, flags};
use imsl_common::pipeline::{
    ActuatorRecord, ActuatorStage, AspectStage, AspectState, CameraStage, FeatureStage,
    LearnerStage, LearnerState, StageError,
};

/// Why a service loop ended with an error.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error(transparent)]
    Stage(#[from] StageError),
    #[error("saving the checkpoint: {0}")]
    Checkpoint(String),
}

/// How a service loop ended.
#[derive(Debug, PartialEq, Eq)]
pub enum Exit {
    /// The run finished (the `DONE` marker passed through).
    Done,
}

/// `stamp` with [`flags::DONE`] set.
pub(crate) fn done_stamp(stamp: &Stamp) -> Stamp {
    let mut s = *stamp;
    s.flags |= flags::DONE;
    s
}

/// Forwards the end of the run as an empty frame of `format` for the cycle of `state`. Its
/// `t_ns` is left 0 so the publishing port stamps the publish time (a frame publisher keeps a
/// time the loop set, which would otherwise be the actuator state's).
pub(crate) fn publish_done_frame(
    out: &mut impl FrameOutbox,
    format: FrameHeader,
    state: &Stamp,
) -> Result<(), PortError> {
    out.publish_frame(0, |h, _| {
        *h = FrameHeader {
            stamp: Stamp {
                t_ns: 0,
                ..done_stamp(state)
            },
            width: 0,
            height: 0,
            ..format
        };
    })
}

/// Camera: actuator state in, frame out.
pub fn run_camera(
    stage: &mut CameraStage,
    inbox: &mut impl Inbox<ActuatorState>,
    out: &mut impl FrameOutbox,
    log: &mut dyn FnMut(&str),
) -> Result<Exit, NodeError> {
    let format = stage.format();
    let len = format.layout().len();
    loop {
        let state = inbox.recv_with(|s| *s)?;
        if state.stamp.has(flags::DONE) {
            publish_done_frame(out, format, &state.stamp)?;
            return Ok(Exit::Done);
        }
        let fault = out.publish_frame(len, |h, p| stage.step(&state, h, p))??;
        if let Some(message) = fault {
            log(&format!(
                "camera fault at cycle {}: {message}",
                state.stamp.k
            ));
        }
    }
}

/// Feature extraction: frame in, features out.
pub fn run_features(
    stage: &mut FeatureStage,
    inbox: &mut impl FrameInbox,
    out: &mut impl Outbox<FeatureSet>,
) -> Result<Exit, NodeError> {
    loop {
        // The frame stays in shared memory while the features are written into the loan.
        let done = inbox.recv_frame(|header, payload| -> Result<bool, NodeError> {
            if header.stamp.has(flags::DONE) {
                out.publish_with(|fs| {
                    fs.stamp = done_stamp(&header.stamp);
                    fs.count = 0;
                })?;
                return Ok(true);
            }
            out.publish_with(|fs| stage.step(header, payload, fs))??;
            Ok(false)
        })??;
        if done {
            return Ok(Exit::Done);
        }
    }
}

/// Aspect inference: features in, belief out; checkpoints its state after every new cycle.
pub fn run_aspects(
    stage: &mut AspectStage,
    inbox: &mut impl Inbox<FeatureSet>,
    out: &mut impl Outbox<Belief>,
    save: &mut dyn FnMut(&AspectState) -> Result<(), String>,
) -> Result<Exit, NodeError> {
    // A restarted service resends its last belief; downstream drops it if already seen.
    if stage.has_output() {
        out.publish_with(|b| stage.write_last(b))?;
    }
    loop {
        let done = inbox.recv_with(|fs| -> Result<bool, NodeError> {
            if fs.stamp.has(flags::DONE) {
                out.publish_with(|b| {
                    b.stamp = done_stamp(&fs.stamp);
                    b.count = 0;
                })?;
                return Ok(true);
            }
            // A duplicate (an upstream resent after a restart) is dropped: answering it would
            // send a second copy around the ring.
            if !stage.is_new(fs.stamp.k) {
                return Ok(false);
            }
            out.publish_with(|b| -> Result<(), NodeError> {
                stage.step(fs, b)?;
                save(stage.state()).map_err(NodeError::Checkpoint)
            })??;
            Ok(false)
        })??;
        if done {
            return Ok(Exit::Done);
        }
    }
}

/// Learner: belief in, command out; after every new cycle, before the command is published,
/// `save` gets the learner's state with the belief and the command decided from it (to
/// checkpoint them).
pub fn run_learner(
    stage: &mut LearnerStage,
    inbox: &mut impl Inbox<Belief>,
    out: &mut impl Outbox<Command>,
    save: &mut dyn FnMut(&LearnerState, &Belief, &Command) -> Result<(), String>,
) -> Result<Exit, NodeError> {
    if let Some(last) = stage.last_command() {
        out.publish_with(|c| *c = last)?;
    }
    loop {
        let step = inbox.recv_with(|b| -> Result<Option<Option<Command>>, NodeError> {
            if b.stamp.has(flags::DONE) {
                return Ok(None);
            }
            match stage.step(b)? {
                Some((command, _)) => {
                    save(stage.state(), b, &command).map_err(NodeError::Checkpoint)?;
                    Ok(Some(Some(command)))
                }
                // A duplicate of a belief already answered is dropped.
                None => Ok(Some(None)),
            }
        })??;
        match step {
            None => return Ok(Exit::Done),
            Some(Some(command)) => out.publish_with(|c| *c = command)?,
            Some(None) => {}
        }
    }
}

/// Actuator: command in, actuator state out; checkpoints after every executed command and
/// logs every driver fault.
pub fn run_actuator(
    stage: &mut ActuatorStage,
    inbox: &mut impl Inbox<Command>,
    out: &mut impl Outbox<ActuatorState>,
    save: &mut dyn FnMut(&ActuatorRecord) -> Result<(), String>,
    log: &mut dyn FnMut(&str),
) -> Result<Exit, NodeError> {
    let first = stage.current();
    out.publish_with(|s| *s = first)?;
    loop {
        let command = inbox.recv_with(|c| *c)?;
        if command.stamp.has(flags::DONE) {
            let mut last = stage.current();
            last.stamp = done_stamp(&Stamp::new(command.stamp.k + 1));
            out.publish_with(|s| *s = last)?;
            return Ok(Exit::Done);
        }
        // A command already executed (a resend after a restart) is dropped.
        if let Some((state, fault)) = stage.step(&command)? {
            if let Some(message) = fault {
                log(&format!(
                    "actuator fault at command {}: {message}",
                    command.stamp.k
                ));
            }
            save(&stage.record()).map_err(NodeError::Checkpoint)?;
            out.publish_with(|s| *s = state)?;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::ports::memory::{recorded_topic, sink, topic};
    use crate::run::config::Run;
    use crate::run::factory::{actuator_driver, camera_driver, learner_stage};
    use crate::run::inproc::run_inproc;
    use crate::run::replay::ReplayGuard;
    use imsl_common::perception::aspects::AspectBank;
    use imsl_common::perception::features::FeatureExtractor;

    fn room(actions: u64, seed: u64) -> Run {
        crate::run::config::test_room(actions, seed)
    }

    /// The five loops as threads over in-memory ports make the same decisions as the
    /// in-process loop, and all of them return once the run is done.
    #[test]
    fn loops_over_fake_ports_match_the_inproc_run() {
        let run = room(30, 4);
        let expected: Vec<(u64, u32)> = run_inproc(&run, &mut |_| {})
            .unwrap()
            .monitor
            .rows()
            .iter()
            .map(|r| (r.k, r.action))
            .collect();
        let (mut state_out, mut state_in) = topic::<ActuatorState>();
        let (mut frame_out, mut frame_in) = topic();
        let (mut features_out, mut features_in) = topic::<FeatureSet>();
        let (mut belief_out, mut belief_in) = topic::<Belief>();
        let (mut command_out, mut command_in) = recorded_topic::<Command>();
        let guard = ReplayGuard::default();
        let mut camera = CameraStage::new(camera_driver(&run, &guard).unwrap());
        let mut features = FeatureStage::new(FeatureExtractor::new(run.features.clone()));
        let mut aspects = AspectStage::new(AspectBank::new(run.aspects.clone()));
        let mut learner = learner_stage(&run, None).unwrap();
        let mut actuator = ActuatorStage::new(actuator_driver(&run, &guard, None).unwrap());
        let commands = std::thread::scope(|s| {
            s.spawn(|| {
                run_camera(&mut camera, &mut state_in, &mut frame_out, &mut |_| {}).unwrap()
            });
            s.spawn(|| run_features(&mut features, &mut frame_in, &mut features_out).unwrap());
            s.spawn(|| {
                run_aspects(&mut aspects, &mut features_in, &mut belief_out, &mut |_| {
                    Ok(())
                })
                .unwrap()
            });
            s.spawn(|| {
                run_actuator(
                    &mut actuator,
                    &mut command_in,
                    &mut state_out,
                    &mut |_| Ok(()),
                    &mut |_| {},
                )
                .unwrap()
            });
            run_learner(
                &mut learner,
                &mut belief_in,
                &mut command_out,
                &mut |_, _, _| Ok(()),
            )
            .unwrap();
            command_out.sent.clone()
        });
        let got: Vec<(u64, u32)> = commands
            .iter()
            .filter(|c| !c.stamp.has(flags::DONE))
            .map(|c| (c.stamp.k, c.action))
            .collect();
        assert_eq!(got, expected);
        assert!(commands.last().unwrap().stamp.has(flags::DONE));
    }

    /// A resent input (an upstream restarted) is dropped, not answered twice.
    #[test]
    fn aspect_inference_drops_duplicates_and_checkpoints_each_new_cycle() {
        let run = room(5, 1);
        let mut stage = AspectStage::new(AspectBank::new(run.aspects.clone()));
        let (tx, mut inbox) = crate::node::ports::memory::MemInbox::<FeatureSet>::new();
        let mut out = sink::<Belief>();
        let mut fs = Box::<FeatureSet>::default();
        for k in [0u64, 1, 1, 0, 2] {
            fs.stamp = Stamp::new(k);
            tx.send(*fs).unwrap();
        }
        fs.stamp = done_stamp(&Stamp::new(3));
        tx.send(*fs).unwrap();
        let mut saves = 0;
        let exit = run_aspects(&mut stage, &mut inbox, &mut out, &mut |_| {
            saves += 1;
            Ok(())
        });
        assert_eq!(exit.unwrap(), Exit::Done);
        let ks: Vec<u64> = out.sent.iter().map(|b| b.stamp.k).collect();
        assert_eq!(ks, vec![0, 1, 2, 3]);
        assert_eq!(saves, 3);
        assert!(out.sent[3].stamp.has(flags::DONE));
    }
}
