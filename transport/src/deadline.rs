//! Topic deadlines, read-only: a listener on the data event service of every topic of a run
//! (publishers notify it after each send) and an iceoryx2 `WaitSet` deadline per topic, which
//! reports a topic that stops. A listener only receives notifications: it has no queue a
//! publisher could block on, so watching cannot slow the lockstep pipeline.

use super::{Transport, TransportError};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use imsl_common::msg::Topic;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What the watch saw of a topic.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DeadlineEvent {
    /// The topic had a message; with the cycles (`k % CYCLE_EVENTS`) its data events named,
    /// in no particular order (empty for a wake-up without a new sample).
    Message(Topic, Vec<u64>),
    /// The topic had none for its deadline.
    Missed(Topic),
}

/// Watches the topics of run `run`, each with its deadline (`deadlines`, indexed like
/// [`Topic::ALL`]), until `stop` is set (looked at every `poll`). Calls `ready` once the
/// listeners are attached, then `on` for every event, in this thread.
pub fn watch_deadlines(
    run: &str,
    deadlines: [Duration; 5],
    poll: Duration,
    stop: &AtomicBool,
    ready: impl FnOnce(),
    mut on: impl FnMut(DeadlineEvent),
) -> Result<(), TransportError> {
    let transport = Transport::open(run, "health")?;
    let mut services = Vec::with_capacity(5);
    let mut listeners: Vec<Listener<ipc::Service>> = Vec::with_capacity(5);
    for topic in Topic::ALL {
        let name = transport.service_name(topic);
        let events = transport.event(&name)?;
        listeners.push(
            events
                .listener_builder()
                .create()
                .map_err(|e| TransportError::ice("health listener", &name, e))?,
        );
        services.push(events);
    }
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| TransportError::ice("health waitset", run, e))?;
    let mut guards = Vec::with_capacity(5);
    for ((topic, listener), deadline) in Topic::ALL.iter().zip(&listeners).zip(deadlines) {
        guards.push(
            waitset
                .attach_deadline(listener, deadline)
                .map_err(|e| TransportError::ice("health deadline", topic.name(), e))?,
        );
    }
    ready();
    while !stop.load(Ordering::SeqCst) {
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    for (i, guard) in guards.iter().enumerate() {
                        if id.has_event_from(guard) {
                            let mut cycles = Vec::new();
                            let _ = listeners[i].try_wait(|activation| {
                                if let Some(r) = activation.id.as_value().checked_sub(1) {
                                    cycles.push(r as u64);
                                }
                            });
                            on(DeadlineEvent::Message(Topic::ALL[i], cycles));
                        } else if id.has_missed_deadline(guard) {
                            on(DeadlineEvent::Missed(Topic::ALL[i]));
                        }
                    }
                    CallbackProgression::Continue
                },
                poll,
            )
            .map_err(|e| TransportError::ice("health wait", run, e))?;
    }
    drop(guards);
    Ok(())
}
