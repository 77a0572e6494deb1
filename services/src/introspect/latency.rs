//! `imsl latency --run NAME`: live per-hop and end-to-end latency of a running run, from the
//! `t_ns` publish stamps of its messages, observed read-only (see [`imsl_transport::Observer`]).
//!
//! Two kinds of figures: for each stage, the time from the publish of its input to the publish
//! of its output (the input hop plus the stage's work), with frame-to-command and the whole
//! cycle end to end; and for each topic, the publish-to-receive delivery latency to this
//! observer (a subscriber woken by the same notification as the pipeline's own).

use crate::node::timing::Spread;
use crate::run::timebase::{Clock, MonotonicClock};
use anyhow::{Result, bail};
use imsl_common::msg::{Topic, flags};
use imsl_transport::{Observed, Observer};
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Cycles kept while waiting for their later messages; older incomplete ones are dropped.
const KEEP_CYCLES: u64 = 64;

/// A publish-to-publish segment: from `from`'s message of cycle k to `to`'s of cycle k + `dk`.
#[derive(Clone, Copy, Debug)]
struct Segment {
    name: &'static str,
    from: Topic,
    to: Topic,
    dk: u64,
}

const SEGMENTS: [Segment; 7] = [
    Segment {
        name: "actuator_state -> frame (camera)",
        from: Topic::ActuatorState,
        to: Topic::Frame,
        dk: 0,
    },
    Segment {
        name: "frame -> features (feature-extraction)",
        from: Topic::Frame,
        to: Topic::Features,
        dk: 0,
    },
    Segment {
        name: "features -> belief (aspect-inference)",
        from: Topic::Features,
        to: Topic::Belief,
        dk: 0,
    },
    Segment {
        name: "belief -> command (learner)",
        from: Topic::Belief,
        to: Topic::Command,
        dk: 0,
    },
    Segment {
        name: "command -> actuator_state (actuator)",
        from: Topic::Command,
        to: Topic::ActuatorState,
        dk: 1,
    },
    Segment {
        name: "end to end: frame -> command",
        from: Topic::Frame,
        to: Topic::Command,
        dk: 0,
    },
    Segment {
        name: "whole cycle: actuator_state k -> k+1",
        from: Topic::ActuatorState,
        to: Topic::ActuatorState,
        dk: 1,
    },
];

fn index(t: Topic) -> usize {
    Topic::ALL.iter().position(|&x| x == t).unwrap_or(0)
}

/// Accumulates observed stamps into latency figures.
#[derive(Debug)]
pub struct LatencyStats {
    /// Messages published before this time (history samples) are not counted.
    since_ns: u64,
    /// Publish time of each topic's message, per cycle.
    published: BTreeMap<u64, [Option<u64>; 5]>,
    segments: Vec<Vec<u64>>,
    delivery: Vec<Vec<u64>>,
    cycles_done: u64,
    /// Whether the run's final (`DONE`) command was seen.
    pub done: bool,
}

impl LatencyStats {
    /// Counts messages published at or after `since_ns`.
    pub fn new(since_ns: u64) -> Self {
        LatencyStats {
            since_ns,
            published: BTreeMap::new(),
            segments: vec![Vec::new(); SEGMENTS.len()],
            delivery: vec![Vec::new(); Topic::ALL.len()],
            cycles_done: 0,
            done: false,
        }
    }

    /// Records a message of `topic`, cycle `k`, stamped `t_ns` and received at `recv_ns`.
    /// Messages marked `DONE` end the run and are not counted; an unstamped message (`t_ns`
    /// 0, an old binary) or one from before `since_ns` is ignored.
    pub fn observe(&mut self, topic: Topic, k: u64, t_ns: u64, stamp_flags: u32, recv_ns: u64) {
        if stamp_flags & flags::DONE != 0 {
            self.done |= topic == Topic::Command;
            return;
        }
        if t_ns == 0 || t_ns < self.since_ns {
            return;
        }
        self.delivery[index(topic)].push(recv_ns.saturating_sub(t_ns));
        let slot = &mut self.published.entry(k).or_default()[index(topic)];
        if slot.is_some() {
            // A resend after a restart: the first publish is the one the pipeline acted on.
            return;
        }
        *slot = Some(t_ns);
        for (i, s) in SEGMENTS.iter().enumerate() {
            let pair = if s.to == topic && k >= s.dk {
                (k - s.dk, k)
            } else if s.from == topic {
                (k, k + s.dk)
            } else {
                continue;
            };
            let from = self.published.get(&pair.0).and_then(|p| p[index(s.from)]);
            let to = self.published.get(&pair.1).and_then(|p| p[index(s.to)]);
            if let (Some(a), Some(b)) = (from, to)
                && (pair.0 != pair.1 || s.from != s.to)
            {
                self.segments[i].push(b.saturating_sub(a));
                if i == SEGMENTS.len() - 1 {
                    self.cycles_done += 1;
                }
            }
        }
        let keep_from = k.saturating_sub(KEEP_CYCLES);
        self.published = self.published.split_off(&keep_from);
    }

    /// Whole cycles measured so far.
    pub fn cycles(&self) -> u64 {
        self.cycles_done
    }

    /// The report as a table.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let row = |out: &mut String, name: &str, v: &[u64]| {
            let line = match Spread::of(v) {
                Some(s) => format!(
                    "{name:<44} {:>7} {:>11.1} {:>11.1}\n",
                    s.n,
                    s.median_ns as f64 / 1e3,
                    s.p99_ns as f64 / 1e3
                ),
                None => format!("{name:<44} {:>7} {:>11} {:>11}\n", 0, "-", "-"),
            };
            out.push_str(&line);
        };
        out.push_str(&format!(
            "{:<44} {:>7} {:>11} {:>11}\n",
            "publish to publish (input hop + stage)", "n", "median us", "p99 us"
        ));
        for (s, v) in SEGMENTS.iter().zip(&self.segments) {
            row(&mut out, s.name, v);
        }
        out.push_str(&format!(
            "{:<44} {:>7} {:>11} {:>11}\n",
            "publish to receive (delivery to observer)", "n", "median us", "p99 us"
        ));
        for (t, v) in Topic::ALL.iter().zip(&self.delivery) {
            row(&mut out, t.name(), v);
        }
        out
    }
}

/// Observes run `run` for `seconds` (0: until Ctrl-C or the end of the run) and prints the
/// latency table.
pub fn latency(run: &str, seconds: f64) -> Result<ExitCode> {
    if !seconds.is_finite() || seconds < 0.0 {
        bail!("--seconds {seconds}: expected a number of seconds >= 0 (0: until Ctrl-C)");
    }
    let clock = MonotonicClock;
    let mut observer = Observer::open(run, "latency", &Topic::ALL)?;
    let start = Instant::now();
    let limit = (seconds > 0.0).then(|| Duration::from_secs_f64(seconds));
    let mut stats = LatencyStats::new(clock.now_ns());
    eprintln!(
        "imsl latency: observing run {run} {}",
        match limit {
            Some(_) => format!("for {seconds} s (Ctrl-C ends earlier)"),
            None => "until Ctrl-C or the end of the run".to_string(),
        }
    );
    let mut interrupted = false;
    let mut gone = false;
    loop {
        let left = limit.map(|l| l.saturating_sub(start.elapsed()));
        if left.is_some_and(|l| l.is_zero()) || stats.done {
            break;
        }
        // Wake at least once a second to notice a run that went away.
        let wait = left.map_or(Duration::from_secs(1), |l| l.min(Duration::from_secs(1)));
        match observer.wait(Some(wait)) {
            Ok(true) => {}
            // Quiet for a second: stop if every service of the run has gone (stopped).
            Ok(false) => {
                if observer.publisher_count() == 0 {
                    gone = true;
                    break;
                }
            }
            Err(e) if e.is_interrupted() => {
                interrupted = true;
                break;
            }
            Err(e) => return Err(e.into()),
        }
        observer.drain(&mut |m: Observed<'_>| {
            let s = m.stamp();
            stats.observe(m.topic(), s.k, s.t_ns, s.flags, clock.now_ns());
        })?;
    }
    observer.close()?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "run {run}: {} cycles in {secs:.1} s ({:.1} cycles/s){}",
        stats.cycles(),
        stats.cycles() as f64 / secs.max(1e-9),
        if stats.done {
            ", run finished"
        } else if gone {
            ", run stopped"
        } else if interrupted {
            ", interrupted"
        } else {
            ""
        }
    );
    print!("{}", stats.table());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feeds a synthetic run: cycle k's messages published 10, 20, 30, 40, 50 us apart.
    fn synthetic(cycles: u64, since: u64) -> LatencyStats {
        let mut stats = LatencyStats::new(since);
        for k in 0..cycles {
            let base = 1_000_000 + k * 50_000;
            for (i, t) in Topic::ALL.iter().enumerate() {
                let t_ns = base + i as u64 * 10_000;
                stats.observe(*t, k, t_ns, 0, t_ns + 3_000);
            }
        }
        stats
    }

    #[test]
    fn segments_and_cycles_from_stamps() {
        let stats = synthetic(20, 0);
        // State k -> state k+1 is measured for 19 pairs.
        assert_eq!(stats.cycles(), 19);
        let med = |i: usize| Spread::of(&stats.segments[i]).unwrap().median_ns;
        assert_eq!(med(0), 10_000);
        assert_eq!(med(3), 10_000);
        // Command k at +40 us, state k+1 at +50 us.
        assert_eq!(med(4), 10_000);
        assert_eq!(med(5), 30_000);
        assert_eq!(med(6), 50_000);
        assert_eq!(Spread::of(&stats.delivery[1]).unwrap().median_ns, 3_000);
        let table = stats.table();
        assert!(table.contains("end to end: frame -> command"), "{table}");
        assert!(table.contains("30.0"), "{table}");
    }

    #[test]
    fn history_resends_and_done_are_not_counted() {
        let mut stats = synthetic(3, 1_050_000);
        // Cycle 0 was published before the observer started.
        assert_eq!(stats.segments[0].len(), 2);
        let before = stats.segments[3].len();
        stats.observe(Topic::Command, 2, 9_999_999, 0, 10_000_000);
        assert_eq!(stats.segments[3].len(), before, "a resend counted");
        assert!(!stats.done);
        stats.observe(Topic::Command, 3, 2_000_000, flags::DONE, 2_000_001);
        assert!(stats.done);
    }
}
