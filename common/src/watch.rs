//! The watch of `imsl run --watch`: after habituation the learner's model is held fixed and
//! checked against what the robot keeps seeing; when the outcomes of a row disagree with it, the
//! row is learned again (re-activation).
//!
//! While habituated, the transitions the learner observes are not counted into its [`Atg`] but
//! into a window per row: its last [`WINDOW_SAMPLES`] observations (the same belief-weighted
//! counts as Algorithm 1). After each
//! observation the rows it touched are tested: a two-sample G-test (likelihood-ratio test of
//! homogeneity) between the model's counts of the row and the window's, with its chi-square
//! critical value at a false-alarm rate of about 1e-6 per test ([`WATCH_Z`]), once the window
//! holds at least [`MIN_WINDOW`] of belief mass. A row that fails re-activates the learner: it
//! becomes a new pair again, without counts and with the initial reward ([`Atg::relearn_row`];
//! the window may still hold observations from before the change, so none of it is kept), so
//! `M1` rises and the learner explores again until it habituates anew. While it re-learns, the rows not re-learned yet keep their
//! windows and their tests against the counts of the last habituation, so the other rows the
//! change touched are found and re-learned too (a change in the world seldom touches one row).
//! A new aspect re-activates the learner as before, through its initial reward.
//!
//! Which rows a re-activation re-learns is [`Relearn`]. Under [`Relearn::Action`] (the default)
//! each row's reference also gathers the observations leaving its window (so its test gains
//! power as the watch goes on), the rows of the observed action are also tested together, the
//! second stage is not used, and a row that fails makes every other row of its action a
//! suspect, re-learned with it: the rows
//! of one action share the command and the actuator, so a change seen from one aspect (a moved
//! object, a shifted boundary) is seldom confined to it, and the model's few counts per row
//! cannot show it in the other rows before the learner would re-habituate. While it re-learns,
//! only the re-learned rows are counted into the graph; the others stay held fixed as while
//! watching (their evidence goes into their windows, still tested), so the learner
//! re-habituates when what it re-learns has settled, not when the noise of a stochastic row it
//! did not re-learn happens to dip below the threshold. A re-learned row that
//! the learner cannot reach any more (no row of an aspect reachable from the current belief
//! leads to its aspect in the model, taking each re-learned row not visited yet to lead where
//! it used to) and that has no new observation gets its state back ([`Atg::restore_row`]):
//! nothing can be learned about it, and its initial reward would keep `M1` up for ever. It is
//! watched again like every row not re-learned, so if its aspect comes back its test goes on.
//!
//! Everything here is a pure function of the observations: the learner and the run monitor's
//! shadow of it run the same watch and stay bit-identical.

use crate::atg::{Atg, RowState};
use crate::math;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::fmt;
use std::str::FromStr;

/// Which rows a re-activation re-learns (`--watch-relearn`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Relearn {
    /// Only the rows the test finds (the first stage's, and the second stage's at 1%).
    Rows,
    /// The rows a row's test (against a growing reference) or its action's pooled test finds,
    /// and every other row of their actions (the suspects), except rows the learner can no
    /// longer reach; no second stage (see the module's documentation). The default: on
    /// `worlds/room-moved.toml` it is the rule that re-habituates with the new truth
    /// (docs/experiments.md, "Re-activation").
    #[default]
    Action,
}

impl Relearn {
    /// Every option, in the order of [`Relearn::NAMES`].
    pub const ALL: [Relearn; 2] = [Relearn::Rows, Relearn::Action];
    /// The names [`Relearn`] parses and displays.
    pub const NAMES: [&'static str; 2] = ["rows", "action"];

    /// The kebab-case name of this option.
    pub fn name(self) -> &'static str {
        match self {
            Relearn::Rows => "rows",
            Relearn::Action => "action",
        }
    }
}

impl fmt::Display for Relearn {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not one of [`Relearn::NAMES`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown watch re-learning rule `{0}`: expected one of rows, action")]
pub struct UnknownRelearn(pub String);

impl FromStr for Relearn {
    type Err = UnknownRelearn;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Relearn::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| UnknownRelearn(s.to_string()))
    }
}

/// The standard normal quantile of the test's false-alarm rate (1e-6, one-sided).
pub const WATCH_Z: f64 = 4.753;
/// Least belief mass a row's window needs before it is tested.
pub const MIN_WINDOW: f64 = 3.0;
/// The normal quantile of the second stage of [`Relearn::Rows`] (about 1%, one-sided): once a
/// row has shown a change, every other row whose window disagrees at this looser level is
/// re-learned with it.
pub const FOLLOW_Z: f64 = 2.326;
/// Observations of a row its window keeps (the most recent): the window is the world as it is
/// now, not a mix of before and after a change.
pub const WINDOW_SAMPLES: usize = 20;

/// The two-sample G statistic of two count vectors (zero-padded to the longer) and its degrees
/// of freedom (outcomes seen in either, minus one). 0 with 0 degrees when either is empty.
pub fn g_test(model: &[f64], window: &[f64]) -> (f64, usize) {
    let n = model.len().max(window.len());
    let at = |v: &[f64], j: usize| v.get(j).copied().filter(|x| *x > 0.0).unwrap_or(0.0);
    let (tm, tw): (f64, f64) = (0..n).fold((0.0, 0.0), |(a, b), j| {
        (a + at(model, j), b + at(window, j))
    });
    if !(tm > 0.0 && tw > 0.0) {
        return (0.0, 0);
    }
    let total = tm + tw;
    let mut g = 0.0;
    let mut outcomes = 0usize;
    for j in 0..n {
        let (om, ow) = (at(model, j), at(window, j));
        let col = om + ow;
        if col <= 0.0 {
            continue;
        }
        outcomes += 1;
        for (o, t) in [(om, tm), (ow, tw)] {
            if o > 0.0 {
                g += o * math::ln(o * total / (t * col));
            }
        }
    }
    ((2.0 * g).max(0.0), outcomes.saturating_sub(1))
}

/// The chi-square quantile with `df` degrees of freedom at normal quantile `z`
/// (Wilson-Hilferty: `df (1 - 2/(9 df) + z sqrt(2/(9 df)))^3`); infinite for `df = 0`.
pub fn chi2_quantile(df: usize, z: f64) -> f64 {
    if df == 0 {
        return f64::INFINITY;
    }
    let d = df as f64;
    let c = 2.0 / (9.0 * d);
    d * (1.0 - c + z * c.sqrt()).powi(3)
}

/// Whether the window's outcomes disagree with the model's row at the watch's level.
pub fn disagrees(model: &[f64], window: &[f64]) -> bool {
    disagrees_at(model, window, MIN_WINDOW, WATCH_Z)
}

/// Whether the window (of at least `min_mass`) disagrees with the model at normal quantile `z`.
pub fn disagrees_at(model: &[f64], window: &[f64], min_mass: f64, z: f64) -> bool {
    let mass: f64 = window.iter().filter(|x| **x > 0.0).sum();
    if mass < min_mass || mass <= 0.0 {
        return false;
    }
    let (g, df) = g_test(model, window);
    g > chi2_quantile(df, z)
}

/// The counts of a window (the sum of its observations, in order), over `n` aspects.
fn window_counts(window: &VecDeque<Vec<f64>>, n: usize) -> Vec<f64> {
    let mut counts = vec![0.0; n];
    for sample in window {
        for (c, x) in counts.iter_mut().zip(sample) {
            *c += x;
        }
    }
    counts
}

/// What one watched observation did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct WatchStep {
    /// The rows `(s, a)` re-learned because of this observation (empty if none), the test's
    /// first.
    pub relearned: Vec<(usize, usize)>,
    /// Whether this observation re-activated a habituated learner.
    pub reactivated: bool,
    /// The re-learned rows given their state back because the learner can no longer reach
    /// them ([`Relearn::Action`]).
    pub restored: Vec<(usize, usize)>,
}

/// Since the last habituation: the counts the model had then, what was seen since, and which
/// rows were found to disagree.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Since {
    /// The test's reference per row, `[s * n_actions + a][s']`: the graph's counts at
    /// habituation, and under [`Relearn::Action`] also every observation that has left the
    /// row's window since.
    baseline: Vec<Vec<f64>>,
    /// The last [`WINDOW_SAMPLES`] observations of each row since (each its belief-weighted
    /// counts), oldest first.
    windows: Vec<VecDeque<Vec<f64>>>,
    /// Rows re-learned since.
    relearned: Vec<bool>,
    /// The state of each re-learned row when it was re-learned (`None` for the others).
    saved: Vec<Option<RowState>>,
    /// Whether the learner is learning again (after a re-activation) rather than watching.
    relearning: bool,
}

impl Since {
    /// Which aspects the learner can reach from the aspects of `belief`, by the rows of the
    /// graph (a re-learned row without new counts taken to lead where it led when re-learned).
    fn reachable(&self, atg: &Atg, belief: &[f64]) -> Vec<bool> {
        let (n, na) = (atg.n_aspects(), atg.n_actions());
        let mut reached = vec![false; n];
        let mut stack: Vec<usize> = Vec::new();
        for (s, &p) in belief.iter().enumerate().take(n) {
            if p > 0.0 {
                reached[s] = true;
                stack.push(s);
            }
        }
        while let Some(s) = stack.pop() {
            for a in 0..na {
                let row = s * na + a;
                // Rows of an aspect found since the last habituation are beyond `saved`.
                let counts = match self.saved.get(row) {
                    Some(Some(saved)) if self.relearned[row] && atg.total(s, a) <= 0.0 => {
                        saved.counts()
                    }
                    _ => atg.counts(s, a),
                };
                for (t, &c) in counts.iter().enumerate().take(n) {
                    if c > 0.0 && !reached[t] {
                        reached[t] = true;
                        stack.push(t);
                    }
                }
            }
        }
        reached
    }

    /// Gives their state back to the re-learned rows without new counts of aspects the learner
    /// cannot reach from `belief` (none when the belief names no aspect); returns them.
    fn restore_unreachable(&mut self, atg: &mut Atg, belief: &[f64]) -> Vec<(usize, usize)> {
        if !belief.iter().any(|&p| p > 0.0) {
            return Vec::new();
        }
        let reached = self.reachable(atg, belief);
        let na = atg.n_actions();
        let mut restored = Vec::new();
        for row in 0..self.relearned.len() {
            let (s, a) = (row / na, row % na);
            if !self.relearned[row] || reached[s] || atg.total(s, a) > 0.0 {
                continue;
            }
            if let Some(saved) = self.saved[row].take() {
                atg.restore_row(s, a, &saved);
                self.relearned[row] = false;
                restored.push((s, a));
            }
        }
        restored
    }
}

/// The watch's state and what it has done.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Watch {
    /// Which rows a re-activation re-learns.
    relearn: Relearn,
    /// From the first habituation until a new aspect: the evidence since the last habituation;
    /// `None` while learning before habituation (or after a new aspect).
    since: Option<Since>,
    /// Re-activations so far (by the test; a new aspect's are not counted here).
    reactivations: u64,
    /// Times the learner became habituated.
    habituations: u64,
    /// The cycle of each re-activation.
    reactivated_at: Vec<u64>,
    /// Rows re-learned so far (each time a row was found to disagree, or made a suspect).
    relearned_rows: u64,
    /// Re-learned rows given their state back so far (unreachable).
    restored_rows: u64,
}

/// Counts the transition of cycle `k` into `atg`, through `watch` when the learner has one
/// ([`Watch::update`]), else directly. The learner and the monitor's shadow of it both count
/// through here, so the shadow stays the learner's graph bit for bit.
pub fn count(
    watch: Option<&mut Watch>,
    k: u64,
    atg: &mut Atg,
    prev: &[f64],
    action: usize,
    belief: &[f64],
    threshold: f64,
) -> WatchStep {
    match watch {
        Some(w) => w.update(k, atg, prev, action, belief, threshold),
        None => {
            atg.update(prev, action, belief);
            WatchStep::default()
        }
    }
}

/// Algorithm 3's habituation test: the graph knows an aspect and its `M1` is below `threshold`.
pub fn is_habituated(atg: &Atg, threshold: f64) -> bool {
    atg.n_aspects() > 0 && atg.m1() < threshold
}

impl Watch {
    /// A watch of a learner that has not habituated yet, re-learning rows as `relearn` says.
    pub fn new(relearn: Relearn) -> Watch {
        Watch {
            relearn,
            ..Watch::default()
        }
    }

    /// Which rows a re-activation re-learns.
    pub fn relearn(&self) -> Relearn {
        self.relearn
    }

    /// Re-learned rows given their state back so far (unreachable, [`Relearn::Action`]).
    pub fn restored_rows(&self) -> u64 {
        self.restored_rows
    }

    /// Whether the model is being watched (habituated and held fixed) rather than learned.
    pub fn watching(&self) -> bool {
        self.since.as_ref().is_some_and(|s| !s.relearning)
    }

    /// Re-activations by the test so far.
    pub fn reactivations(&self) -> u64 {
        self.reactivations
    }

    /// Times the learner habituated so far.
    pub fn habituations(&self) -> u64 {
        self.habituations
    }

    /// The cycles at which the test re-activated the learner.
    pub fn reactivated_at(&self) -> &[u64] {
        &self.reactivated_at
    }

    /// Rows re-learned so far.
    pub fn relearned_rows(&self) -> u64 {
        self.relearned_rows
    }

    /// Counts the transition of cycle `k` from `prev` under `action` to `belief`.
    ///
    /// While watching, the graph is held fixed: the transition goes into the windows only, and
    /// the rows it touched are tested against the graph's counts at habituation. A row that
    /// disagrees is re-learned ([`Atg::relearn_row`] with its window's counts) and the learner
    /// re-activates. While re-learning, transitions are counted into the graph as usual
    /// ([`Atg::update`]; under [`Relearn::Action`] into the re-learned rows only,
    /// [`Atg::update_rows`]) and still into the windows of the rows not re-learned yet, which
    /// are still tested, so every row the change touched is found. Under [`Relearn::Action`],
    /// re-learned rows the learner can no longer reach then get their state back. The graph must already know
    /// every aspect of both beliefs; a graph whose `M1` is at least `threshold` while watching
    /// (a new aspect) ends the watch until the next habituation.
    pub fn update(
        &mut self,
        k: u64,
        atg: &mut Atg,
        prev: &[f64],
        action: usize,
        belief: &[f64],
        threshold: f64,
    ) -> WatchStep {
        if self.watching() && atg.m1() >= threshold {
            self.since = None;
        }
        let Some(since) = self.since.as_mut() else {
            atg.update(prev, action, belief);
            return WatchStep::default();
        };
        let was_watching = !since.relearning;
        if since.relearning {
            match self.relearn {
                Relearn::Rows => {
                    atg.update(prev, action, belief);
                }
                Relearn::Action => {
                    let na = atg.n_actions();
                    let relearned = &since.relearned;
                    atg.update_rows(prev, action, belief, |s| {
                        relearned.get(s * na + action).copied().unwrap_or(true)
                    });
                }
            }
        }
        let (n, na) = (atg.n_aspects(), atg.n_actions());
        let mut flagged = Vec::new();
        for (i, &p) in prev.iter().enumerate() {
            let row = i * na + action;
            if p <= 0.0 || row >= since.windows.len() || since.relearned[row] {
                continue;
            }
            let w = &mut since.windows[row];
            let mut sample = vec![0.0; n];
            for (j, &q) in belief.iter().enumerate() {
                sample[j] = p * q;
            }
            if w.len() == WINDOW_SAMPLES
                && let Some(old) = w.pop_front()
                && self.relearn == Relearn::Action
            {
                // The observation leaving the window agreed with the reference (or the row
                // would have been re-learned): under `Action` it joins the test's reference,
                // so the test gains power as the watch goes on (the graph stays fixed).
                let reference = &mut since.baseline[row];
                if reference.len() < old.len() {
                    reference.resize(old.len(), 0.0);
                }
                for (c, x) in reference.iter_mut().zip(&old) {
                    *c += x;
                }
            }
            w.push_back(sample);
            if disagrees(&since.baseline[row], &window_counts(w, n)) {
                flagged.push((i, action));
            }
        }
        // Under `Action`, the rows of the action are also tested together: the sum of their G
        // statistics against the sum of their degrees of freedom (the likelihood ratio of "no
        // row of this action changed"), so a change seen a little in each of several thinly
        // learned rows is found though no single row could show it (a row learned from one
        // visit cannot fail alone: its largest G with a full window is 2 (ln 21 + 20 ln 1.05)
        // = 8.0, below the bound of 23.9).
        if flagged.is_empty() && self.relearn == Relearn::Action {
            let (mut g, mut df, mut mass) = (0.0, 0usize, 0.0);
            let mut seen = Vec::new();
            for s in 0..n {
                let row = s * na + action;
                if row >= since.windows.len() || since.relearned[row] {
                    continue;
                }
                let w = window_counts(&since.windows[row], n);
                let m: f64 = w.iter().filter(|x| **x > 0.0).sum();
                if m <= 0.0 {
                    continue;
                }
                let (gs, ds) = g_test(&since.baseline[row], &w);
                g += gs;
                df += ds;
                mass += m;
                seen.push((s, action));
            }
            if mass >= MIN_WINDOW && g > chi2_quantile(df, WATCH_Z) {
                flagged = seen;
            }
        }
        let mut step = WatchStep::default();
        if !flagged.is_empty() {
            // A change is established: under `Rows` every other row whose window disagrees at
            // the looser level is re-learned with the rows that showed it. Under `Action` this
            // second stage is not used: each row's own test gains power as its reference grows,
            // and at 1% over every row of the graph the second stage re-learns an unchanged
            // row at about every other re-activation (a stochastic one then restarts from one
            // visit).
            for row in 0..since.windows.len() {
                if self.relearn == Relearn::Action {
                    break;
                }
                let (s, a) = (row / na, row % na);
                if since.relearned[row] || flagged.contains(&(s, a)) {
                    continue;
                }
                let w = window_counts(&since.windows[row], n);
                if disagrees_at(&since.baseline[row], &w, 0.0, FOLLOW_Z) {
                    flagged.push((s, a));
                }
            }
            // Under `Action`, so is every other row of the actions that showed it.
            if self.relearn == Relearn::Action {
                let mut actions: Vec<usize> = flagged.iter().map(|&(_, a)| a).collect();
                actions.sort_unstable();
                actions.dedup();
                for a in actions {
                    for s in 0..n {
                        if !since.relearned[s * na + a] && !flagged.contains(&(s, a)) {
                            flagged.push((s, a));
                        }
                    }
                }
            }
            for &(s, a) in &flagged {
                let row = s * na + a;
                since.saved[row] = Some(atg.row_state(s, a));
                atg.relearn_row(s, a, &[]);
                since.relearned[row] = true;
            }
            self.relearned_rows += flagged.len() as u64;
            since.relearning = true;
            if was_watching {
                self.reactivations += 1;
                self.reactivated_at.push(k);
            }
            step.relearned = flagged;
            step.reactivated = was_watching;
        }
        if self.relearn == Relearn::Action && since.relearning {
            step.restored = since.restore_unreachable(atg, belief);
            self.restored_rows += step.restored.len() as u64;
        }
        step
    }

    /// After the habituation test of a cycle: a learner that has just habituated (first, or
    /// again after re-learning) starts being watched. The rows re-learned since the last
    /// habituation are watched against their counts now, with empty windows; the others keep
    /// their windows and the counts of the last habituation, so evidence of a change they have
    /// gathered is not lost.
    pub fn after(&mut self, atg: &Atg, habituated: bool) {
        if !habituated || self.watching() {
            return;
        }
        let (n, na) = (atg.n_aspects(), atg.n_actions());
        let counts = |r: usize| atg.counts(r / na, r % na).to_vec();
        match self.since.as_mut() {
            Some(since) if since.windows.len() == n * na => {
                for r in 0..n * na {
                    if since.relearned[r] {
                        since.baseline[r] = counts(r);
                        since.windows[r].clear();
                        since.relearned[r] = false;
                    }
                    since.saved[r] = None;
                }
                since.relearning = false;
            }
            _ => {
                self.since = Some(Since {
                    baseline: (0..n * na).map(counts).collect(),
                    windows: vec![VecDeque::new(); n * na],
                    relearned: vec![false; n * na],
                    saved: vec![None; n * na],
                    relearning: false,
                });
            }
        }
        self.habituations += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::LearnerParams;
    use proptest::prelude::*;

    fn atg() -> Atg {
        Atg::new(2, &LearnerParams::default().validate().unwrap())
    }

    #[test]
    fn the_g_statistic_of_known_tables() {
        // Same proportions: no evidence of a difference.
        assert_eq!(g_test(&[10.0, 30.0], &[1.0, 3.0]).0, 0.0);
        // 100 of outcome 0 against 5 of outcome 1: 2 (100 ln(105/100) + 5 ln(105/5)).
        let (g, df) = g_test(&[100.0, 0.0], &[0.0, 5.0]);
        let want = 2.0 * (100.0 * (105.0f64 / 100.0).ln() + 5.0 * (105.0f64 / 5.0).ln());
        assert!((g - want).abs() < 1e-9, "{g} {want}");
        assert_eq!(df, 1);
        assert_eq!(g_test(&[], &[1.0]), (0.0, 0));
        // Wilson-Hilferty is within 15% of the exact chi-square quantiles at 1e-6.
        for (df, exact) in [(1, 23.93), (2, 27.63), (5, 35.89), (10, 46.86)] {
            let q = chi2_quantile(df, WATCH_Z);
            assert!((q / exact - 1.0).abs() < 0.15, "df {df}: {q} vs {exact}");
        }
    }

    /// A graph of two aspects that has learned, 30 times each, that action 0 leads to aspect 0
    /// and action 1 to aspect 1, and the two one-hot beliefs.
    fn learned_two_aspects() -> (Atg, [f64; 2], [f64; 2]) {
        let mut g = atg();
        let (s0, s1) = ([1.0, 0.0], [0.0, 1.0]);
        for _ in 0..30 {
            for s in [&s0, &s1] {
                g.update(s, 0, &s0);
                g.update(s, 1, &s1);
            }
        }
        (g, s0, s1)
    }

    #[test]
    fn a_deterministic_row_that_flips_is_found_in_a_few_samples_and_relearned() {
        let (mut g, s0, s1) = learned_two_aspects();
        let thr = 0.001;
        assert!(g.m1() < thr);
        let mut w = Watch::new(Relearn::Rows);
        w.after(&g, true);
        assert!(w.watching());
        // Outcomes that agree are never flagged, and the model stays fixed.
        let before = g.clone();
        for k in 0..200 {
            assert_eq!(w.update(k, &mut g, &s0, 1, &s1, thr), WatchStep::default());
        }
        assert_eq!(g, before);
        // Action 0 now leads to aspect 1.
        let mut found = None;
        for k in 200..220 {
            let step = w.update(k, &mut g, &s0, 0, &s1, thr);
            if step.reactivated {
                assert_eq!(step.relearned, [(0, 0)]);
                found = Some(k);
                break;
            }
        }
        let k = found.expect("the flip is found");
        assert!(k - 200 < 6, "found after {} samples", k - 199);
        assert_eq!(w.reactivations(), 1);
        assert_eq!(w.reactivated_at(), &[k]);
        assert_eq!(w.relearned_rows(), 1);
        assert!(!w.watching());
        assert_eq!(g.counts(0, 0), &[0.0, 0.0]);
        assert_eq!(g.reward(0, 0), 1.0, "the initial reward of a new pair");
        assert!(g.m1() >= thr);
        // Learning again: updates go into the graph.
        w.update(k + 1, &mut g, &s0, 0, &s1, thr);
        assert_eq!(g.counts(0, 0), &[0.0, 1.0]);
        w.after(&g, true);
        assert_eq!(w.habituations(), 2);
    }

    #[test]
    fn rows_found_while_relearning_are_relearned_without_a_second_reactivation() {
        let (mut g, s0, s1) = learned_two_aspects();
        let thr = 0.001;
        let mut w = Watch::new(Relearn::Rows);
        w.after(&g, true);
        let mut k = 0;
        while !w.update(k, &mut g, &s0, 0, &s1, thr).reactivated {
            k += 1;
        }
        assert!(!w.watching());
        // Row (1, 0) changed too: it is counted into the graph and found.
        let mut found = false;
        for k in k + 1..k + 40 {
            let step = w.update(k, &mut g, &s1, 0, &s1, thr);
            assert!(!step.reactivated);
            if step.relearned == [(1, 0)] {
                found = true;
                break;
            }
        }
        assert!(found);
        assert_eq!((w.reactivations(), w.relearned_rows()), (1, 2));
        assert_eq!(g.counts(1, 0)[0], 0.0, "the stale counts are gone");
    }

    #[test]
    fn a_new_aspect_ends_the_watch_through_its_initial_reward() {
        let mut g = atg();
        let s0 = [1.0];
        for _ in 0..30 {
            g.update(&s0, 0, &s0);
            g.update(&s0, 1, &s0);
        }
        let mut w = Watch::new(Relearn::Rows);
        w.after(&g, true);
        g.ensure_aspects(2);
        w.update(0, &mut g, &[1.0, 0.0], 0, &[0.0, 1.0], 0.001);
        assert!(!w.watching());
        assert_eq!(w.reactivations(), 0);
        assert_eq!(g.counts(0, 0), &[30.0, 1.0]);
    }

    /// A graph of three aspects over three absolute actions, learned 30 times per row: action
    /// `a` leads to aspect `a` from every aspect.
    fn learned_three_aspects() -> (Atg, [[f64; 3]; 3]) {
        let mut g = Atg::new(3, &LearnerParams::default().validate().unwrap());
        let one = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for _ in 0..30 {
            for s in &one {
                for (a, t) in one.iter().enumerate() {
                    g.update(s, a, t);
                }
            }
        }
        (g, one)
    }

    #[test]
    fn under_action_a_change_relearns_the_whole_action_and_gives_unreachable_rows_back() {
        // The room's event in small: action 1 now leads to aspect 2, not 1, from everywhere,
        // so aspect 1 can no longer be reached.
        let (mut g, one) = learned_three_aspects();
        let thr = 0.001;
        let mut w = Watch::new(Relearn::Action);
        w.after(&g, true);
        let old_row_1 = g.row_state(1, 1);
        let mut k = 0;
        let step = loop {
            let step = w.update(k, &mut g, &one[0], 1, &one[2], thr);
            if step.reactivated {
                break step;
            }
            k += 1;
            assert!(k < 20, "the change is not found");
        };
        // The failing row, and the other rows of its action as suspects.
        assert_eq!(step.relearned, [(0, 1), (1, 1), (2, 1)]);
        assert!(
            step.restored.is_empty(),
            "aspect 1 is reachable by the old rows"
        );
        assert!((0..3).all(|s| g.total(s, 1) == 0.0 && g.reward(s, 1) == 1.0));
        // The rows not re-learned are held fixed while the learner re-learns.
        let held = g.counts(2, 0).to_vec();
        w.update(k + 1, &mut g, &one[2], 0, &one[0], thr);
        assert_eq!(g.counts(2, 0), held.as_slice());
        // Aspect 0's row of action 1 re-learned: aspect 1 is still reachable through the row of
        // aspect 2 (not visited yet, taken to lead where it led).
        let step = w.update(k + 2, &mut g, &one[0], 1, &one[2], thr);
        assert!(step.restored.is_empty());
        assert_eq!(g.counts(0, 1), &[0.0, 0.0, 1.0]);
        // Once aspect 2's row leads to 2, nothing leads to aspect 1: its row gets its old state
        // back (it cannot be learned), and the learner is habituated again.
        let step = w.update(k + 3, &mut g, &one[2], 1, &one[2], thr);
        assert_eq!(step.restored, [(1, 1)]);
        assert_eq!(g.row_state(1, 1), old_row_1);
        assert_eq!((w.restored_rows(), w.relearned_rows()), (1, 3));
        assert!(g.m1() < thr, "M1 {}", g.m1());
        w.after(&g, true);
        assert!(w.watching());
        assert_eq!(w.habituations(), 2);
    }

    #[test]
    fn under_action_a_change_no_single_thin_row_can_show_is_found_by_the_pooled_test() {
        // Each row learned from two visits: action a leads to aspect a.
        let mut g = Atg::new(3, &LearnerParams::default().validate().unwrap());
        let one = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for _ in 0..2 {
            for s in &one {
                for (a, t) in one.iter().enumerate() {
                    g.update(s, a, t);
                }
            }
        }
        let thr = 0.001;
        assert!(g.m1() < thr);
        for relearn in Relearn::ALL {
            let (mut g, mut w) = (g.clone(), Watch::new(relearn));
            w.after(&g, true);
            // Action 1 now leads to aspect 2 from every aspect, seen 20 times from each.
            let mut found = None;
            for k in 0..60u64 {
                let s = &one[(k % 3) as usize];
                if w.update(k, &mut g, s, 1, &one[2], thr).reactivated {
                    found = Some(k);
                    break;
                }
            }
            match relearn {
                // Each row's G is at most 13.4 (two counts against twenty): never found.
                Relearn::Rows => assert_eq!(found, None),
                // Together the three rows give up to 40.2, above the bound of 3 degrees of
                // freedom (about 31).
                Relearn::Action => {
                    let k = found.expect("not found by the pooled test");
                    assert!(
                        k >= 30,
                        "found after {k} samples, fewer than the evidence needs"
                    );
                    assert_eq!(g.total(0, 1), 0.0);
                }
            }
        }
        // The same outcomes as the model's are not found by either.
        let (mut g2, mut w) = (g.clone(), Watch::new(Relearn::Action));
        w.after(&g2, true);
        for k in 0..200u64 {
            let s = &one[(k % 3) as usize];
            assert!(!w.update(k, &mut g2, s, 1, &one[1], thr).reactivated);
        }
    }

    #[test]
    fn a_new_aspect_while_relearning_under_action_is_learned_as_usual() {
        let (mut g, one) = learned_three_aspects();
        let thr = 0.001;
        let mut w = Watch::new(Relearn::Action);
        w.after(&g, true);
        let mut k = 0;
        while !w.update(k, &mut g, &one[0], 1, &one[2], thr).reactivated {
            k += 1;
        }
        // A fourth aspect appears while the learner re-learns.
        g.ensure_aspects(4);
        let step = w.update(
            k + 1,
            &mut g,
            &[0.0, 0.0, 1.0, 0.0],
            0,
            &[0.0, 0.0, 0.0, 1.0],
            thr,
        );
        assert!(!step.reactivated);
        assert_eq!(g.counts(2, 0)[3], 0.0, "the held row stays fixed");
        w.update(
            k + 2,
            &mut g,
            &[0.0, 0.0, 0.0, 1.0],
            0,
            &[1.0, 0.0, 0.0, 0.0],
            thr,
        );
        assert_eq!(
            g.counts(3, 0),
            &[1.0, 0.0, 0.0, 0.0],
            "the new aspect's row learns"
        );
        assert!(g.m1() >= thr);
        // Its habituation starts a fresh watch over all four aspects.
        w.after(&g, true);
        assert!(w.watching());
    }

    #[test]
    fn under_action_what_leaves_the_window_joins_the_reference() {
        // Rows learned from one visit each; the learner then watches 100 agreeing outcomes of
        // row (0, 1) before action 1 flips to aspect 2.
        let mut g = Atg::new(3, &LearnerParams::default().validate().unwrap());
        let one = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for s in &one {
            for (a, t) in one.iter().enumerate() {
                g.update(s, a, t);
            }
        }
        let thr = 0.001;
        for relearn in Relearn::ALL {
            let (mut g, mut w) = (g.clone(), Watch::new(relearn));
            w.after(&g, true);
            for k in 0..100 {
                assert!(!w.update(k, &mut g, &one[0], 1, &one[1], thr).reactivated);
            }
            let found =
                (100..140u64).find(|&k| w.update(k, &mut g, &one[0], 1, &one[2], thr).reactivated);
            match relearn {
                // One count against a window of twenty: G at most 8.0, never found.
                Relearn::Rows => assert_eq!(found, None),
                // 81 counts of aspect 1 in the reference: found once the window holds 7 or 8
                // of aspect 2 (G 25.0 at 7, 29.0 at 8; the bound at one degree is 23.9).
                Relearn::Action => {
                    let k = found.expect("found");
                    assert!(
                        (6..=8).contains(&(k - 100)),
                        "found after {} observations",
                        k - 99
                    );
                }
            }
        }
    }

    #[test]
    fn under_rows_only_the_failing_row_is_relearned_and_the_rest_keeps_learning() {
        let (mut g, one) = learned_three_aspects();
        let thr = 0.001;
        let mut w = Watch::new(Relearn::Rows);
        w.after(&g, true);
        let mut k = 0;
        let step = loop {
            let step = w.update(k, &mut g, &one[0], 1, &one[2], thr);
            if step.reactivated {
                break step;
            }
            k += 1;
        };
        assert_eq!(step.relearned, [(0, 1)]);
        assert_eq!(g.total(1, 1), 30.0);
        let before = g.total(2, 0);
        w.update(k + 1, &mut g, &one[2], 0, &one[0], thr);
        assert_eq!(g.total(2, 0), before + 1.0);
    }

    #[test]
    fn the_relearning_rule_parses_its_names() {
        for r in Relearn::ALL {
            assert_eq!(r.name().parse::<Relearn>(), Ok(r));
        }
        assert_eq!(Relearn::default(), Relearn::Action);
        let e = "all".parse::<Relearn>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown watch re-learning rule `all`: expected one of rows, action"
        );
    }

    proptest! {
        #[test]
        fn a_held_row_is_untouched_and_a_learned_row_is_updated_as_by_update(
            prev in prop::collection::vec(0.0f64..1.0, 3),
            next in prop::collection::vec(0.0f64..1.0, 3),
            held in 0usize..3,
            action in 0usize..3,
        ) {
            let (g0, _) = learned_three_aspects();
            let (mut a, mut b) = (g0.clone(), g0.clone());
            a.update(&prev, action, &next);
            b.update_rows(&prev, action, &next, |s| s != held);
            prop_assert_eq!(b.row_state(held, action), g0.row_state(held, action));
            for s in (0..3).filter(|&s| s != held) {
                prop_assert_eq!(b.row_state(s, action), a.row_state(s, action));
            }
        }

        #[test]
        fn g_is_non_negative_symmetric_and_scale_free(
            a in prop::collection::vec(0.0f64..50.0, 1..6),
            b in prop::collection::vec(0.0f64..50.0, 1..6),
            c in 0.5f64..4.0,
        ) {
            let (g, df) = g_test(&a, &b);
            prop_assert!(g >= 0.0 && g.is_finite());
            let (h, dh) = g_test(&b, &a);
            prop_assert!((g - h).abs() <= 1e-9 * (1.0 + g));
            prop_assert_eq!(df, dh);
            // The same proportions in the window give no evidence.
            let scaled: Vec<f64> = a.iter().map(|x| x * c).collect();
            prop_assert!(g_test(&a, &scaled).0 <= 1e-9 * (1.0 + a.iter().sum::<f64>()));
        }

        #[test]
        fn a_window_drawn_like_the_model_is_rarely_flagged(
            p in 0.05f64..0.95, n in 3usize..200, seed in 0u64..1000,
        ) {
            // Model: 100 draws; window: n draws of the same Bernoulli(p) from a fixed stream.
            use rand::{RngExt, SeedableRng};
            let mut rng = crate::rng::ChaCha8Rng::seed_from_u64(seed);
            let mut draw = |m: usize| {
                let ones = (0..m).filter(|_| rng.random::<f64>() < p).count() as f64;
                vec![m as f64 - ones, ones]
            };
            let (model, window) = (draw(100), draw(n));
            prop_assert!(!disagrees(&model, &window), "{model:?} {window:?}");
        }
    }
}
