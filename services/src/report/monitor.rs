//! The run monitor: turns the beliefs and commands of a run into trace rows, and evaluates the
//! learned model against the simulator's ground truth (evaluation only, never fed back).
//!
//! The monitor keeps a shadow of the learner's transition counts, rebuilt from the same
//! beliefs with the same update rule, so it can evaluate a run whose learner lives in another
//! process without asking that process for its model.

use imsl_common::atg::Atg;
use imsl_common::learner::LearnerConfig;
use imsl_common::msg::{Belief, Command, NO_ACTION, flags};
use imsl_common::watch::{self, Watch};
use imsl_sim::eval::{AspectMap, TvStats, tv_stats};
use imsl_sim::timeline::TruthTimeline;
use imsl_sim::truth::Truth;
use serde::Serialize;

/// One row of `trace.csv`: the learner's state after the update of cycle `k` and the action
/// it then took.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TraceRow {
    pub k: u64,
    pub action: u32,
    pub theta: f64,
    pub aspects: u32,
    pub m1: f64,
    pub m2_min: f64,
    pub m2_median: f64,
    pub m2_max: f64,
    /// Total-variation distance of the learned model from the truth (NaN without truth).
    pub tv_mean: f64,
    pub tv_max: f64,
    /// Pose the actuator reported for the frame of cycle `k`.
    pub pose: f64,
    /// Aspect the belief of cycle `k` favours.
    pub belief_argmax: u32,
    /// That aspect's probability `P(s|z)`: how much of the belief the learner's update gives
    /// the favoured row (the rest is spread over the other aspects' rows).
    pub belief_max: f64,
    /// The true aspect of that pose (-1 without ground truth or out of every aspect).
    pub true_aspect: i64,
    /// Whether a fault (a failed action or a frame without image) came between the previous
    /// action and the observation of cycle `k` (the pending command was re-issued).
    pub fault: bool,
    /// `--watch` runs only (`None` otherwise, and `trace.csv` then has no `watch` column): what
    /// the watch did at cycle `k`.
    pub watch: Option<WatchMark>,
}

/// What the watch did at one cycle, for `trace.csv`'s `watch` column: the names of what
/// happened joined by `+`, in this order (empty if nothing): `reactivated` (the test
/// re-activated the habituated learner), `relearned` (rows re-learned while already learning
/// again), `restored` (re-learned rows given their state back as unreachable), `habituated`
/// (the learner habituated and the watch began, the first time or again).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct WatchMark {
    pub reactivated: bool,
    pub relearned: bool,
    pub restored: bool,
    pub habituated: bool,
}

impl std::fmt::Display for WatchMark {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names = [
            (self.reactivated, "reactivated"),
            (self.relearned, "relearned"),
            (self.restored, "restored"),
            (self.habituated, "habituated"),
        ];
        let mut first = true;
        for (_, name) in names.iter().filter(|(on, _)| *on) {
            if !first {
                f.write_str("+")?;
            }
            f.write_str(name)?;
            first = false;
        }
        Ok(())
    }
}

/// Whether two traces are the same, bit for bit (NaN equal to NaN, unlike `==`).
pub fn same_trace(a: &[TraceRow], b: &[TraceRow]) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

/// The final state of a monitored run.
#[derive(Clone, Debug, Default)]
pub struct Progress {
    pub actions: u64,
    /// Faulted cycles (failed action or no image), each answered by a re-issued command.
    pub faults: u64,
    pub aspects: u32,
    pub m1: f64,
    pub done: bool,
}

/// Builds trace rows from a run's beliefs and commands.
pub struct Monitor {
    /// The truth in force at each cycle (a world's `[[events]]` change it).
    truth: Option<TruthTimeline>,
    map: AspectMap,
    shadow: Atg,
    /// The learner's watch, mirrored on the shadow (`--watch`), so the shadow re-learns the
    /// rows the learner re-learns.
    watch: Option<Watch>,
    /// The learner's parameters: the shadow reads beliefs as the learner does.
    config: LearnerConfig,
    prev_belief: Option<Vec<f64>>,
    /// The action whose outcome the next good belief shows (the learner's pending action).
    pending: Option<u32>,
    /// A faulted cycle came since the last row.
    faulted: bool,
    rows: Vec<TraceRow>,
    /// [`Monitor::coverage`] of each row.
    coverage: Vec<f64>,
    progress: Progress,
}

impl Monitor {
    /// A monitor for a world with `n_actions` actions, evaluating against `truth` if given.
    pub fn new(n_actions: usize, config: &LearnerConfig, truth: Option<TruthTimeline>) -> Self {
        let n_true = truth.as_ref().map_or(0, TruthTimeline::n_aspects);
        Monitor {
            truth,
            map: AspectMap::new(n_true),
            shadow: Atg::new(n_actions, config),
            watch: config.watch().then(|| Watch::new(config.watch_relearn())),
            config: *config,
            prev_belief: None,
            pending: None,
            faulted: false,
            rows: Vec::new(),
            coverage: Vec::new(),
            progress: Progress::default(),
        }
    }

    /// Records the belief of cycle `k` and the command the learner decided from it.
    ///
    /// Like the learner, a faulted belief ([`flags::FAULT`]) is not counted and answered by a
    /// re-issued command ([`flags::RETRY`]): it gives no row; the next row is marked `fault`.
    pub fn observe(&mut self, belief: &Belief, command: &Command) {
        let probs = belief.probs();
        if belief.stamp.has(flags::FAULT) {
            self.faulted = true;
            self.progress.faults += 1;
            self.progress.aspects = command.aspects;
            self.progress.m1 = command.m1;
            return;
        }
        self.shadow.ensure_aspects(probs.len());
        let cleaned = self.config.clean_belief(probs);
        let mut step = watch::WatchStep::default();
        if let (Some(prev), Some(action)) = (&self.prev_belief, self.pending)
            && action != NO_ACTION
        {
            step = watch::count(
                self.watch.as_mut(),
                belief.stamp.k,
                &mut self.shadow,
                prev,
                action as usize,
                &cleaned,
                self.config.threshold(),
            );
        }
        let mark = self.watch.as_mut().map(|w| {
            let was_watching = w.watching();
            w.after(
                &self.shadow,
                watch::is_habituated(&self.shadow, self.config.threshold()),
            );
            WatchMark {
                reactivated: step.reactivated,
                relearned: !step.reactivated && !step.relearned.is_empty(),
                restored: !step.restored.is_empty(),
                habituated: !was_watching && w.watching(),
            }
        });
        self.prev_belief = Some(cleaned.into_owned());
        self.pending = Some(command.action);
        let fault = std::mem::take(&mut self.faulted);
        let argmax = argmax(probs);
        let truth = self.truth.as_ref().map(|t| t.at(belief.stamp.k));
        let true_aspect = truth.and_then(|t| t.aspect_of(belief.theta));
        if let Some(t) = true_aspect {
            self.map.observe(argmax, t);
        }
        let tv = match truth {
            Some(truth) => self.tv(truth),
            None => TvStats {
                mean: f64::NAN,
                max: f64::NAN,
                pairs: 0,
            },
        };
        self.progress.aspects = command.aspects;
        self.progress.m1 = command.m1;
        if command.stamp.has(flags::DONE) {
            self.progress.done = true;
            return;
        }
        self.progress.actions += 1;
        if let Some(truth) = truth {
            let c = self.coverage_of(truth);
            self.coverage.push(c);
        }
        self.rows.push(TraceRow {
            k: command.stamp.k,
            action: command.action,
            theta: command.theta,
            aspects: command.aspects,
            m1: command.m1,
            m2_min: command.m2_min,
            m2_median: command.m2_median,
            m2_max: command.m2_max,
            tv_mean: tv.mean,
            tv_max: tv.max,
            pose: belief.theta,
            belief_argmax: argmax as u32,
            belief_max: probs.get(argmax).copied().unwrap_or(f64::NAN),
            true_aspect: true_aspect.map_or(-1, |t| t as i64),
            fault,
            watch: mark,
        });
    }

    fn tv(&self, truth: &Truth) -> TvStats {
        let atg = &self.shadow;
        tv_stats(
            atg.n_aspects(),
            atg.n_actions(),
            |s, a| (atg.total(s, a) > 0.0).then(|| atg.distribution(s, a)),
            &self.map,
            truth,
        )
    }

    /// The fraction of the true `(aspect, action)` pairs that some learned row with data maps
    /// onto: 1 once the model has evidence for every true transition row.
    fn coverage_of(&self, truth: &Truth) -> f64 {
        let atg = &self.shadow;
        let (n_true, n_actions) = (truth.aspects().len(), atg.n_actions());
        let mut seen = vec![false; n_true * n_actions];
        for s in 0..atg.n_aspects() {
            let Some(ts) = self.map.map(s) else { continue };
            for a in 0..n_actions {
                if atg.total(s, a) > 0.0 {
                    seen[ts * n_actions + a] = true;
                }
            }
        }
        seen.iter().filter(|&&x| x).count() as f64 / seen.len().max(1) as f64
    }

    /// Per row (with ground truth; empty without), the fraction of the true pairs the model
    /// had evidence for (kept beside the rows, not in `trace.csv`).
    pub fn coverage(&self) -> &[f64] {
        &self.coverage
    }

    /// The rows so far, one per action taken.
    pub fn rows(&self) -> &[TraceRow] {
        &self.rows
    }

    /// Actions, aspects, M1 and whether the learner has finished.
    pub fn progress(&self) -> &Progress {
        &self.progress
    }

    /// The shadow's watch (`--watch` runs): its re-activations are the learner's.
    pub fn watch(&self) -> Option<&Watch> {
        self.watch.as_ref()
    }

    /// The learned-to-true aspect map built so far.
    pub fn aspect_map(&self) -> &AspectMap {
        &self.map
    }
}

/// Index of the largest entry (the first on ties); 0 for an empty slice.
pub fn argmax(xs: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in xs.iter().enumerate() {
        if *x > xs[best] {
            best = i;
        }
    }
    best
}
