//! Read-only access to a running run's topics, for the introspection commands (`imsl latency`,
//! `imsl echo`, `imsl hz`): check that a run is live, open its transport as an extra
//! observer node, subscribe to some of its topics and drain what arrives.
//!
//! An observer only subscribes. Under the lockstep QoS a subscriber whose queue is full would
//! hold its publisher back, so an observer must drain promptly (it reads headers in place and
//! never blocks between waits); it never publishes, so the pipeline never waits for it.

use super::{
    FrameSubscriber, Subscriber, Transport, TransportError, Waitable, cleanup_run, run_config,
};
use iceoryx2::prelude::*;
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, FrameHeader, Stamp, Topic};
use std::time::Duration;

/// Why a run could not be observed.
#[derive(Debug, thiserror::Error)]
pub enum ObserveError {
    #[error("run {run} is not running (no service imsl/{run}/command exists)")]
    NotRunning { run: String },
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// Whether run `run` is live: its command topic exists (every process of a run opens it, and
/// iceoryx2 removes it once the last port of it is gone).
pub fn run_is_live(run: &str) -> Result<bool, TransportError> {
    let config = run_config(run)?;
    let name = Topic::Command.service_name(crate::split_domain(run)?.0);
    let service =
        ServiceName::new(&name).map_err(|e| TransportError::ice("service name", &name, e))?;
    ipc::Service::does_exist(&service, &config, MessagingPattern::PublishSubscribe)
        .map_err(|e| TransportError::ice("service lookup", &name, e))
}

/// Opens the transport of the running run `run` as node `label`, or says it is not running.
pub fn open_run(run: &str, label: &str) -> Result<Transport, ObserveError> {
    if !run_is_live(run)? {
        return Err(ObserveError::NotRunning {
            run: run.to_string(),
        });
    }
    Ok(Transport::open(run, label)?)
}

/// One message seen on a topic of the run, borrowed in place from shared memory.
#[derive(Clone, Copy, Debug)]
pub enum Observed<'a> {
    ActuatorState(&'a ActuatorState),
    Frame(&'a FrameHeader),
    Features(&'a FeatureSet),
    Belief(&'a Belief),
    Command(&'a Command),
}

impl Observed<'_> {
    /// The topic the message came on.
    pub fn topic(&self) -> Topic {
        match self {
            Observed::ActuatorState(_) => Topic::ActuatorState,
            Observed::Frame(_) => Topic::Frame,
            Observed::Features(_) => Topic::Features,
            Observed::Belief(_) => Topic::Belief,
            Observed::Command(_) => Topic::Command,
        }
    }

    /// The message's stamp.
    pub fn stamp(&self) -> &Stamp {
        match self {
            Observed::ActuatorState(m) => &m.stamp,
            Observed::Frame(m) => &m.stamp,
            Observed::Features(m) => &m.stamp,
            Observed::Belief(m) => &m.stamp,
            Observed::Command(m) => &m.stamp,
        }
    }
}

/// Subscriptions of an observer node to some topics of a running run.
pub struct Observer {
    state: Option<Subscriber<ActuatorState>>,
    frame: Option<FrameSubscriber>,
    features: Option<Subscriber<FeatureSet>>,
    belief: Option<Subscriber<Belief>>,
    command: Option<Subscriber<Command>>,
    // Dropped last: the ports above belong to this node.
    transport: Transport,
}

impl Observer {
    /// Opens run `run` as node `label` and subscribes to `topics`. Each subscription first
    /// receives the topic's last sample (history), which may be old.
    pub fn open(run: &str, label: &str, topics: &[Topic]) -> Result<Observer, ObserveError> {
        let transport = open_run(run, label)?;
        let want = |t: Topic| topics.contains(&t);
        Ok(Observer {
            state: want(Topic::ActuatorState)
                .then(|| transport.subscriber())
                .transpose()?,
            frame: want(Topic::Frame)
                .then(|| transport.frame_subscriber())
                .transpose()?,
            features: want(Topic::Features)
                .then(|| transport.subscriber())
                .transpose()?,
            belief: want(Topic::Belief)
                .then(|| transport.subscriber())
                .transpose()?,
            command: want(Topic::Command)
                .then(|| transport.subscriber())
                .transpose()?,
            transport,
        })
    }

    /// Closes the observer's node and then cleans up after the run: if the run stopped while
    /// it was observed, the run's own cleanup had to leave what this node still held (the
    /// run's global segment); with the run still live only dead nodes are touched.
    pub fn close(self) -> Result<(), TransportError> {
        let run = self.transport.run().to_string();
        drop(self);
        cleanup_run(&run).map(|_| ())
    }

    /// The observer's transport.
    pub fn transport(&self) -> &Transport {
        &self.transport
    }

    /// Publishers registered on the subscribed topics: 0 once every service of the run has
    /// exited (the observer's own subscriptions keep the services themselves alive).
    pub fn publisher_count(&self) -> usize {
        self.state.as_ref().map_or(0, |s| s.publisher_count())
            + self.frame.as_ref().map_or(0, |s| s.publisher_count())
            + self.features.as_ref().map_or(0, |s| s.publisher_count())
            + self.belief.as_ref().map_or(0, |s| s.publisher_count())
            + self.command.as_ref().map_or(0, |s| s.publisher_count())
    }

    /// Blocks until a subscribed topic has data (`Ok(true)`) or `timeout` passed (`Ok(false)`);
    /// `Err(Interrupted)` on SIGINT/SIGTERM.
    pub fn wait(&self, timeout: Option<Duration>) -> Result<bool, TransportError> {
        let mut sources: Vec<&dyn Waitable> = Vec::new();
        if let Some(s) = &self.state {
            sources.push(s);
        }
        if let Some(s) = &self.frame {
            sources.push(s);
        }
        if let Some(s) = &self.features {
            sources.push(s);
        }
        if let Some(s) = &self.belief {
            sources.push(s);
        }
        if let Some(s) = &self.command {
            sources.push(s);
        }
        Ok(self.transport.wait_any(&sources, timeout)?.is_some())
    }

    /// Receives everything queued on the subscribed topics without blocking, in pipeline order
    /// of the topics, and passes each message to `f`; returns how many there were.
    pub fn drain(&mut self, f: &mut dyn FnMut(Observed<'_>)) -> Result<usize, TransportError> {
        let mut n = 0;
        if let Some(s) = &mut self.state {
            while let Some(m) = s.try_recv()? {
                f(Observed::ActuatorState(&m));
                n += 1;
            }
        }
        if let Some(s) = &mut self.frame {
            while let Some(m) = s.try_recv()? {
                f(Observed::Frame(m.header()));
                n += 1;
            }
        }
        if let Some(s) = &mut self.features {
            while let Some(m) = s.try_recv()? {
                f(Observed::Features(&m));
                n += 1;
            }
        }
        if let Some(s) = &mut self.belief {
            while let Some(m) = s.try_recv()? {
                f(Observed::Belief(&m));
                n += 1;
            }
        }
        if let Some(s) = &mut self.command {
            while let Some(m) = s.try_recv()? {
                f(Observed::Command(&m));
                n += 1;
            }
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_that_does_not_exist_is_not_running() {
        let run = format!("observe-none-{}", std::process::id());
        assert!(!run_is_live(&run).unwrap());
        let err = Observer::open(&run, "observer", &Topic::ALL).err().unwrap();
        assert!(err.to_string().contains("is not running"), "{err}");
        assert!(run_is_live("bad/name").is_err());
    }

    #[test]
    fn an_observer_sees_the_messages_of_a_live_run_with_their_stamps() {
        let run = format!("observe-live-{}", std::process::id());
        {
            let t = Transport::open(&run, "producer").unwrap();
            let commands = t.publisher::<Command>().unwrap();
            let beliefs = t.publisher::<Belief>().unwrap();
            let mut obs =
                Observer::open(&run, "observer", &[Topic::Command, Topic::Belief]).unwrap();
            for k in 0..3u64 {
                let c = Command {
                    stamp: Stamp {
                        t_ns: 100 + k,
                        ..Stamp::new(k)
                    },
                    ..Default::default()
                };
                commands.send(&c).unwrap();
            }
            beliefs.send_with(|b| b.stamp = Stamp::new(7)).unwrap();
            assert_eq!(obs.publisher_count(), 2);
            let mut seen = Vec::new();
            while seen.len() < 4 {
                assert!(obs.wait(Some(Duration::from_secs(10))).unwrap(), "no data");
                obs.drain(&mut |m| seen.push((m.topic(), m.stamp().k, m.stamp().t_ns)))
                    .unwrap();
            }
            assert!(seen.contains(&(Topic::Belief, 7, 0)));
            let cmds: Vec<_> = seen.iter().filter(|s| s.0 == Topic::Command).collect();
            assert_eq!(cmds.len(), 3);
            assert_eq!(cmds[2].2, 102);
            drop((commands, beliefs));
            assert_eq!(obs.publisher_count(), 0);
            drop(t);
            obs.close().unwrap();
        }
        assert_eq!(
            crate::leftover_files(&run).unwrap(),
            Vec::<std::path::PathBuf>::new()
        );
    }
}
