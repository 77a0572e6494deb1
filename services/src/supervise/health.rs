//! Topic deadlines of a run: a thread that watches, read-only, every topic's notifications with a
//! deadline per topic ([`imsl_transport::watch_deadlines`], an iceoryx2 `WaitSet`), and the
//! bookkeeping of what it sees ([`Tracker`]). Watching cannot slow the lockstep pipeline.
//!
//! A stall is attributed to the service that received input but did not produce: in the ring,
//! the producer of a silent topic whose own input topic was active more recently.

use crate::run::launch::plan::{Health, topic_index};
use crate::run::service::Service;
use anyhow::{Context, Result, anyhow};
use imsl_common::msg::Topic;
use imsl_transport::{CYCLE_EVENTS, DeadlineEvent, watch_deadlines};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How often the watch thread looks at its stop flag.
const POLL: Duration = Duration::from_millis(100);

/// The service that publishes `topic`.
pub fn producer(topic: Topic) -> Service {
    crate::run::launch::plan::producer(topic)
}

/// The topic the producer of `topic` consumes (the ring's previous topic).
pub fn input_of(topic: Topic) -> Topic {
    Topic::ALL[(topic_index(topic) + Topic::ALL.len() - 1) % Topic::ALL.len()]
}

/// A change of a topic's health.
#[derive(Clone, Debug, PartialEq)]
pub enum HealthEvent {
    /// `topic` had no message for `silent` (past its `deadline`); `suspect` is the service that
    /// got input but did not produce, if it is this topic's producer.
    Stalled {
        topic: Topic,
        silent: Duration,
        deadline: Duration,
        suspect: Option<Service>,
    },
    /// `topic` has messages again.
    Recovered { topic: Topic },
}

/// The health of one topic right now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TopicHealth {
    pub topic: Topic,
    pub deadline: Duration,
    pub since_last: Option<Duration>,
    pub misses: u64,
    pub stalled: bool,
}

/// The bookkeeping of the watch, independent of iceoryx2 (so it is testable on its own).
#[derive(Debug)]
pub struct Tracker {
    deadlines: [Duration; 5],
    started: Instant,
    last: [Option<Instant>; 5],
    /// The cycle (`k % CYCLE_EVENTS`) of each topic's latest message, where its events named it.
    cycle: [Option<u64>; 5],
    misses: [u64; 5],
    stalled: [bool; 5],
    events: Vec<HealthEvent>,
}

impl Tracker {
    pub fn new(health: &Health, now: Instant) -> Tracker {
        Tracker {
            deadlines: Topic::ALL.map(|t| health.deadline(t)),
            started: now,
            last: [None; 5],
            cycle: [None; 5],
            misses: [0; 5],
            stalled: [false; 5],
            events: Vec::new(),
        }
    }

    /// `topic` got a message (a notification) at `now`.
    pub fn message(&mut self, topic: Topic, now: Instant) {
        let i = topic_index(topic);
        self.last[i] = Some(now);
        if self.stalled[i] {
            self.stalled[i] = false;
            self.events.push(HealthEvent::Recovered { topic });
        }
    }

    /// `topic` got messages of the cycles `cycles` (`k % CYCLE_EVENTS`, in any order) at `now`.
    pub fn message_of_cycles(&mut self, topic: Topic, cycles: &[u64], now: Instant) {
        let i = topic_index(topic);
        self.cycle[i] = latest_cycle(self.cycle[i], cycles);
        self.message(topic, now);
    }

    /// `topic` missed its deadline at `now`.
    pub fn missed(&mut self, topic: Topic, now: Instant) {
        let i = topic_index(topic);
        self.misses[i] += 1;
        if self.stalled[i] {
            return;
        }
        self.stalled[i] = true;
        let input = self.last[topic_index(input_of(topic))];
        let own = self.last[i];
        let nothing_yet = self.last.iter().all(Option::is_none);
        let cycles = (self.cycle[topic_index(input_of(topic))], self.cycle[i]);
        let suspect = match (input, own, cycles) {
            // By the cycles: the stage got an input it owes an output for. (The times of
            // messages seen in one wake-up of the watch come in no causal order.)
            (Some(_), Some(_), (Some(input), Some(own))) => owes_output(topic, input, own),
            (Some(input), Some(own), _) => input > own,
            (Some(_), None, _) => true,
            // Before the first message the ring starts at the actuator.
            (None, _, _) => nothing_yet && topic == Topic::ActuatorState,
        };
        self.events.push(HealthEvent::Stalled {
            topic,
            silent: now.saturating_duration_since(own.unwrap_or(self.started)),
            deadline: self.deadlines[i],
            suspect: suspect.then(|| producer(topic)),
        });
    }

    /// The events since the last call.
    pub fn take_events(&mut self) -> Vec<HealthEvent> {
        std::mem::take(&mut self.events)
    }

    /// Every topic's health at `now`.
    pub fn topics(&self, now: Instant) -> Vec<TopicHealth> {
        Topic::ALL
            .iter()
            .enumerate()
            .map(|(i, &topic)| TopicHealth {
                topic,
                deadline: self.deadlines[i],
                since_last: self.last[i].map(|t| now.saturating_duration_since(t)),
                misses: self.misses[i],
                stalled: self.stalled[i],
            })
            .collect()
    }
}

/// The latest of a topic's cycles (`k % CYCLE_EVENTS`) after one that was `previous`: the one
/// furthest ahead of it within half the range (a resend repeats a cycle, it never goes back).
fn latest_cycle(previous: Option<u64>, cycles: &[u64]) -> Option<u64> {
    let n = CYCLE_EVENTS;
    match previous {
        None => cycles.iter().copied().max(),
        Some(p) => Some(
            cycles
                .iter()
                .copied()
                .filter(|&r| (r + n - p) % n <= n / 2)
                .max_by_key(|&r| (r + n - p) % n)
                .unwrap_or(p),
        ),
    }
}

/// Whether the producer of `topic`, whose input is at cycle `input` and output at `own`
/// (both `k % CYCLE_EVENTS`), owes an output: each stage answers input k with output k, but
/// the actuator answers command k with state k + 1.
fn owes_output(topic: Topic, input: u64, own: u64) -> bool {
    let n = CYCLE_EVENTS;
    let step = u64::from(topic == Topic::ActuatorState);
    let ahead = (input + step + n - own) % n;
    (1..=n / 2).contains(&ahead)
}

/// The watch thread of a run.
pub struct HealthWatch {
    tracker: Arc<Mutex<Tracker>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<()>>>,
}

impl HealthWatch {
    /// Starts watching the topics of run `run` with the deadlines of `health`; returns once the
    /// listeners are attached.
    pub fn start(run: &str, health: &Health) -> Result<HealthWatch> {
        let tracker = Arc::new(Mutex::new(Tracker::new(health, Instant::now())));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = {
            let (run, health, tracker, stop) =
                (run.to_string(), *health, tracker.clone(), stop.clone());
            std::thread::Builder::new()
                .name("health".into())
                .spawn(move || watch(&run, &health, &tracker, &stop, ready_tx))
                .context("starting the health thread")?
        };
        let mut watch = HealthWatch {
            tracker,
            stop,
            thread: Some(thread),
        };
        if ready_rx.recv().is_err() {
            // The thread ended before attaching: its error says why.
            return Err(watch
                .join()
                .err()
                .unwrap_or_else(|| anyhow!("health watch ended")));
        }
        Ok(watch)
    }

    /// The health events since the last call.
    pub fn take_events(&self) -> Vec<HealthEvent> {
        self.lock().take_events()
    }

    /// Every topic's health now.
    pub fn topics(&self) -> Vec<TopicHealth> {
        self.lock().topics(Instant::now())
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Tracker> {
        self.tracker
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn join(&mut self) -> Result<()> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(anyhow!("the health thread panicked")),
            None => Ok(()),
        }
    }
}

impl Drop for HealthWatch {
    fn drop(&mut self) {
        let _ = self.join();
    }
}

fn watch(
    run: &str,
    health: &Health,
    tracker: &Mutex<Tracker>,
    stop: &AtomicBool,
    ready: std::sync::mpsc::Sender<()>,
) -> Result<()> {
    let deadlines = Topic::ALL.map(|t| health.deadline(t));
    let on = |event| {
        let now = Instant::now();
        let mut t = tracker
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        match event {
            DeadlineEvent::Message(topic, cycles) => t.message_of_cycles(topic, &cycles, now),
            DeadlineEvent::Missed(topic) => t.missed(topic, now),
        }
    };
    watch_deadlines(
        run,
        deadlines,
        POLL,
        stop,
        || {
            let _ = ready.send(());
        },
        on,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn the_ring_is_closed() {
        for topic in Topic::ALL {
            assert_eq!(producer(input_of(topic)), producer_of_input(topic));
        }
        assert_eq!(input_of(Topic::ActuatorState), Topic::Command);
        assert_eq!(input_of(Topic::Frame), Topic::ActuatorState);
    }

    fn producer_of_input(topic: Topic) -> Service {
        match topic {
            Topic::ActuatorState => Service::Learner,
            Topic::Frame => Service::Actuator,
            Topic::Features => Service::Camera,
            Topic::Belief => Service::FeatureExtraction,
            Topic::Command => Service::AspectInference,
        }
    }

    #[test]
    fn a_stopped_learner_is_the_suspect_and_only_it() {
        let t0 = Instant::now();
        let mut t = Tracker::new(&Health::uniform(ms(100)), t0);
        // One full cycle, then the learner receives a belief and stops.
        for (i, topic) in Topic::ALL.into_iter().enumerate() {
            t.message(topic, t0 + ms(i as u64));
        }
        t.message(Topic::ActuatorState, t0 + ms(10));
        t.message(Topic::Frame, t0 + ms(11));
        t.message(Topic::Features, t0 + ms(12));
        t.message(Topic::Belief, t0 + ms(13));
        for topic in Topic::ALL {
            t.missed(topic, t0 + ms(200));
        }
        let suspects = suspects(&mut t);
        assert_eq!(suspects, vec![Service::Learner]);
        // A second miss of a stalled topic is counted, not reported again.
        t.missed(Topic::Command, t0 + ms(300));
        assert!(t.take_events().is_empty());
        let command = t.topics(t0 + ms(300))[topic_index(Topic::Command)];
        assert_eq!((command.misses, command.stalled), (2, true));
        t.message(Topic::Command, t0 + ms(310));
        assert_eq!(
            t.take_events(),
            vec![HealthEvent::Recovered {
                topic: Topic::Command
            }]
        );
    }

    /// The services the tracker's stalls since the last call blame.
    fn suspects(t: &mut Tracker) -> Vec<Service> {
        t.take_events()
            .into_iter()
            .filter_map(|e| match e {
                HealthEvent::Stalled { suspect, .. } => suspect,
                HealthEvent::Recovered { .. } => None,
            })
            .collect()
    }

    #[test]
    fn the_cycles_blame_the_stage_that_owes_an_output_whatever_the_times() {
        let health = Health::uniform(ms(100));
        let t0 = Instant::now();
        let at = |n| t0 + ms(n);
        // Cycle 7 reached the features, whose event the watch happened to stamp before the
        // frame's (one wake-up); the camera is then stopped: feature extraction owes nothing.
        let mut t = Tracker::new(&health, t0);
        t.message_of_cycles(Topic::Command, &[6], at(1));
        t.message_of_cycles(Topic::ActuatorState, &[7], at(2));
        t.message_of_cycles(Topic::Features, &[7], at(3));
        t.message_of_cycles(Topic::Frame, &[7], at(3) + Duration::from_micros(5));
        t.message_of_cycles(Topic::Belief, &[7], at(4));
        t.message_of_cycles(Topic::Command, &[7], at(5));
        t.message_of_cycles(Topic::ActuatorState, &[8], at(6));
        t.missed(Topic::Features, at(200));
        t.missed(Topic::Frame, at(201));
        let blamed = suspects(&mut t);
        assert_eq!(blamed, vec![Service::Camera]);
        // The actuator owes state k + 1 for command k, across the wrap of the cycle ids.
        let last = CYCLE_EVENTS - 1;
        assert!(owes_output(Topic::ActuatorState, last, last));
        assert!(!owes_output(Topic::ActuatorState, last, 0));
        assert!(owes_output(Topic::Frame, 0, last));
        assert!(!owes_output(Topic::Frame, 3, 3));
        // A set of cycles seen together: the latest after the previous one, never older.
        assert_eq!(latest_cycle(Some(last), &[0, last, 1]), Some(1));
        assert_eq!(latest_cycle(Some(5), &[4]), Some(5));
        assert_eq!(latest_cycle(None, &[]), None);
    }

    #[test]
    fn a_run_that_never_started_blames_the_actuator() {
        let t0 = Instant::now();
        let mut t = Tracker::new(&Health::uniform(ms(100)), t0);
        t.missed(Topic::Frame, t0 + ms(100));
        t.missed(Topic::ActuatorState, t0 + ms(100));
        let events = t.take_events();
        assert!(matches!(
            events[0],
            HealthEvent::Stalled { suspect: None, .. }
        ));
        assert!(matches!(
            events[1],
            HealthEvent::Stalled {
                suspect: Some(Service::Actuator),
                ..
            }
        ));
    }
}
