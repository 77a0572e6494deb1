//! The Aspect Transition Graph: belief-weighted transition counts `counts[s][a][s']` and the
//! intrinsic reward of every (aspect, action) pair, updated by the paper's Algorithm 1.
//!
//! Rows are indexed by (aspect `s`, action `a`); each holds one count per known aspect `s'`, the
//! cached total and entropy of those counts, and a [`Smoother`] whose moving average of entropy
//! changes is the reward `R(s, a)`. Which rows receive reward samples is the documented
//! [`Reading`] of Algorithm 1; the counts are the same under every reading.

use crate::metrics;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::fmt::{self, Write as _};
use std::str::FromStr;

/// Which rows of the taken action receive a reward sample in one update (Algorithm 1).
///
/// The counts are updated identically under every reading: for all `s_i`, `s_j`,
/// `counts[s_i][a][s_j] += prev_belief[i] * belief[j]`. The readings differ only in how the
/// entropy changes feed the reward smoothers:
///
/// - [`Reading::BeliefWeighted`] (`belief-weighted`, the default): every row `s_i` with
///   `prev_belief[i] > 0` receives one sample per step, its entropy change `dH_i` over the whole
///   step, weighted by `prev_belief[i]`. With one-hot beliefs this is the text's "one update of
///   the visited pair"; with split beliefs each row learns in proportion to how likely it was.
/// - [`Reading::Visited`] (`visited`): only the most likely previous aspect
///   (`argmax prev_belief`, ties to the lowest index) receives `(dH, 1)`; no row does when the
///   previous belief is all zero.
/// - [`Reading::Literal`] (`literal`): the pseudo-code as printed. Inside the loop over `s_j`,
///   after adding column `j` to row `i`, the row receives `(dH of that single addition, 1)`,
///   for every known `i` and `j` (additions of zero give `dH = 0` samples, so a row with zero
///   previous belief receives `n` zero samples whenever its action is taken). Zero samples
///   dilute the average, so this reading habituates fastest, also on rows never visited.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Reading {
    Visited,
    #[default]
    BeliefWeighted,
    Literal,
}

impl Reading {
    /// Every reading, in the order of [`Reading::NAMES`].
    pub const ALL: [Reading; 3] = [Reading::Visited, Reading::BeliefWeighted, Reading::Literal];
    /// The names [`Reading`] parses and displays.
    pub const NAMES: [&'static str; 3] = ["visited", "belief-weighted", "literal"];

    /// The kebab-case name of this reading.
    pub fn name(self) -> &'static str {
        match self {
            Reading::Visited => "visited",
            Reading::BeliefWeighted => "belief-weighted",
            Reading::Literal => "literal",
        }
    }
}

impl fmt::Display for Reading {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A reading name that is not one of [`Reading::NAMES`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown reading `{0}`: expected one of visited, belief-weighted, literal")]
pub struct UnknownReading(pub String);

impl FromStr for Reading {
    type Err = UnknownReading;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Reading::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| UnknownReading(s.to_string()))
    }
}

/// How the initial reward of a new (aspect, action) row leaves its moving average (the paper
/// only says the rewards are "initialized as a uniformly high value").
///
/// - [`InitialExit::Window`] (`window`): the initial reward is one sample with the whole
///   window's weight `W`; real samples push it out gradually, so after `n < W` units of belief
///   mass the reward is at least `(W - n) R0 / W` and a row needs `W` visits before it can
///   fall below any threshold.
/// - [`InitialExit::Sample`] (`sample`): the initial reward is one sample of weight 1 (one visit's
///   worth): the reward is `|R0 + sum dH| / (n + 1)` until the window holds `W` real units, then
///   the moving average of real samples.
/// - [`InitialExit::Replace`] (`replace`): the initial reward is one sample of weight 1 that the
///   row's first unit of real belief mass replaces: every real sample of weight `w` takes `w`
///   off it (so with certain beliefs the first visit removes it, while the small shares a split
///   belief leaks into rows that were not visited barely touch it); from then on the reward is
///   the moving average of the real samples alone (over fewer than `W` units until the window
///   has filled).
///   The update that gives a row its first counts creates its distribution rather than changing
///   one, so its sample is 0 (under the other options it is the entropy of that first evidence,
///   which is above 0 when the belief is split).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitialExit {
    #[default]
    Window,
    Sample,
    Replace,
}

impl InitialExit {
    /// Every option, in the order of [`InitialExit::NAMES`].
    pub const ALL: [InitialExit; 3] = [
        InitialExit::Window,
        InitialExit::Sample,
        InitialExit::Replace,
    ];
    /// The names [`InitialExit`] parses and displays.
    pub const NAMES: [&'static str; 3] = ["window", "sample", "replace"];

    /// The kebab-case name of this option.
    pub fn name(self) -> &'static str {
        match self {
            InitialExit::Window => "window",
            InitialExit::Sample => "sample",
            InitialExit::Replace => "replace",
        }
    }
}

impl fmt::Display for InitialExit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not one of [`InitialExit::NAMES`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown initial-reward exit `{0}`: expected one of window, sample, replace")]
pub struct UnknownInitialExit(pub String);

impl FromStr for InitialExit {
    type Err = UnknownInitialExit;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        InitialExit::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| UnknownInitialExit(s.to_string()))
    }
}

/// The moving average of entropy changes over the last `W` units of belief mass, whose
/// magnitude is the reward of one (aspect, action) pair.
///
/// It keeps a queue of samples `(dH, w)`, oldest first. At creation it holds one sample, the
/// initial reward, so every new pair starts with the uniformly high reward: `(initial_reward,
/// W)`, or `(initial_reward, min(1, W))` under [`InitialExit::Sample`] and
/// [`InitialExit::Replace`]. Pushing `(dH, w)` with `w > 0` first takes `w` off the initial
/// sample under [`InitialExit::Replace`] (dropping it once its weight is used up), then appends
/// the sample and trims weight from the front (dropping whole samples, or reducing the weight of
/// the oldest remaining one) until the total weight is at most `W` again.
/// The reward is `|sum w dH / sum w|`. With one-hot beliefs (`w = 1`) this is the plain moving
/// average of the last `W` visits; split beliefs contribute in proportion to their weight.
///
/// To bound memory when many tiny weights arrive, a queue longer than
/// `max(MIN_SMOOTHER_CAPACITY, ceil(W) + 1)` samples (256 for the default window) merges the adjacent pair with the smallest combined weight
/// (oldest on ties) into one sample (combined weight, weighted mean). Merging keeps `sum w` and
/// `sum w dH`, so the reward is unchanged when it happens; later, trimming into a merged sample
/// removes its mean rather than its oldest part, an error of at most that sample's share of the
/// window. It never happens with unit weights, whose queue holds at most `ceil(W) + 1` samples. Every operation is a deterministic sequence of floating-point operations, and sums
/// are recomputed from the queue in order (no running sums that drift).
#[derive(Clone, Debug, PartialEq)]
pub struct Smoother {
    samples: VecDeque<(f64, f64)>,
    reward: f64,
    /// The front sample is (what is left of) the initial reward.
    initial: bool,
}

impl Smoother {
    /// A smoother holding the initial reward as `exit` describes.
    fn new(window: f64, initial_reward: f64, exit: InitialExit) -> Smoother {
        let mut samples = VecDeque::with_capacity(4);
        let weight = match exit {
            InitialExit::Window => window,
            InitialExit::Sample | InitialExit::Replace => window.min(1.0),
        };
        samples.push_back((initial_reward, weight));
        let reward = Self::average(&samples);
        Smoother {
            samples,
            reward,
            initial: true,
        }
    }

    /// Whether the smoother still holds (part of) its initial reward.
    pub fn holds_initial(&self) -> bool {
        self.initial
    }

    /// The most samples a smoother of window `window` keeps before merging its oldest two.
    fn capacity(window: f64) -> usize {
        // `as usize` saturates for huge windows.
        (window.ceil() as usize)
            .saturating_add(1)
            .max(MIN_SMOOTHER_CAPACITY)
    }

    /// `|sum w x / sum w|` over `samples`, summed in queue order.
    fn average(samples: &VecDeque<(f64, f64)>) -> f64 {
        let (mut sw, mut swx) = (0.0, 0.0);
        for &(x, w) in samples {
            sw += w;
            swx += w * x;
        }
        (swx / sw).abs()
    }

    /// Adds the sample `(dh, w)` (ignored unless `w > 0`) and trims the window back to `window`;
    /// under [`InitialExit::Replace`] the sample first takes its weight off the initial reward.
    fn push(&mut self, dh: f64, w: f64, window: f64, exit: InitialExit) {
        if w <= 0.0 {
            return;
        }
        if self.initial
            && exit == InitialExit::Replace
            && let Some(front) = self.samples.front_mut()
        {
            if front.1 <= w {
                self.samples.pop_front();
                self.initial = false;
            } else {
                front.1 -= w;
            }
        }
        self.samples.push_back((dh, w));
        let total: f64 = self.samples.iter().map(|&(_, w)| w).sum();
        let mut excess = total - window;
        while excess > 0.0 {
            let len = self.samples.len();
            let Some(front) = self.samples.front_mut() else {
                break;
            };
            if front.1 <= excess && len > 1 {
                excess -= front.1;
                self.samples.pop_front();
                self.initial = false;
            } else {
                // front.1 > excess here (or it is the only sample, whose weight exceeds the
                // window), so the remaining weight stays positive.
                front.1 -= excess;
                break;
            }
        }
        if self.samples.len() > Self::capacity(window) {
            self.merge_lightest_pair();
        }
        self.reward = Self::average(&self.samples);
    }

    /// Merges the adjacent pair of samples with the smallest combined weight (the oldest such
    /// pair on ties) into one with their combined weight and weighted mean.
    fn merge_lightest_pair(&mut self) {
        let mut best: Option<(usize, f64)> = None;
        for i in 0..self.samples.len().saturating_sub(1) {
            let w = self.samples[i].1 + self.samples[i + 1].1;
            if best.is_none_or(|(_, b)| w < b) {
                best = Some((i, w));
            }
        }
        if let Some((i, w)) = best {
            // A merged initial reward is no longer the initial reward alone.
            if i == 0 {
                self.initial = false;
            }
            let (x0, w0) = self.samples[i];
            let (x1, w1) = self.samples[i + 1];
            self.samples[i] = ((w0 * x0 + w1 * x1) / w, w);
            self.samples.remove(i + 1);
        }
    }

    /// The reward: the magnitude of the moving average.
    pub fn reward(&self) -> f64 {
        self.reward
    }

    /// The samples `(dH, weight)`, oldest first.
    pub fn samples(&self) -> impl ExactSizeIterator<Item = (f64, f64)> + '_ {
        self.samples.iter().copied()
    }
}

/// The fewest samples a [`Smoother`] keeps before merging (at 16 bytes a sample, this bounds
/// a row's smoother, and so checkpoint size, at 4 KiB for windows up to 255).
pub const MIN_SMOOTHER_CAPACITY: usize = 256;

/// One (aspect, action) row of the graph.
#[derive(Clone, Debug, PartialEq)]
struct Row {
    /// Belief-weighted counts, one per known aspect.
    counts: Vec<f64>,
    /// Sum of `counts` in index order (always recomputed, never accumulated).
    total: f64,
    /// Entropy of `counts` (always recomputed from them).
    entropy: f64,
    smoother: Smoother,
}

impl Row {
    fn new(n_aspects: usize, window: f64, initial_reward: f64, exit: InitialExit) -> Row {
        Row {
            counts: vec![0.0; n_aspects],
            total: 0.0,
            entropy: 0.0,
            smoother: Smoother::new(window, initial_reward, exit),
        }
    }

    /// Recomputes the cached total and entropy from the counts.
    fn refresh(&mut self) {
        self.total = self.counts.iter().sum();
        self.entropy = metrics::entropy_with_total(&self.counts, self.total);
    }
}

/// What one [`Atg::update`] did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct UpdateReport {
    /// The action whose rows were updated.
    pub action: usize,
    /// Per aspect `s_i`: the entropy change `H_k - H_{k-1}` of row `(s_i, action)` over the whole
    /// step (0 for rows with zero previous belief, whose counts do not change). Under
    /// [`Reading::Literal`] the samples are
    /// the per-addition changes, which sum to this value up to rounding.
    pub dh: Vec<f64>,
    /// Number of reward samples pushed into the smoothers.
    pub samples: usize,
}

/// An Aspect Transition Graph over `n_actions` actions and a growing set of aspects.
#[derive(Clone, Debug, PartialEq)]
pub struct Atg {
    n_actions: usize,
    n_aspects: usize,
    window: f64,
    initial_reward: f64,
    initial_exit: InitialExit,
    reading: Reading,
    /// Row `(s, a)` is `rows[s * n_actions + a]`.
    rows: Vec<Row>,
}

/// `x ln x` with `0 ln 0 = 0`.
fn xlnx(x: f64) -> f64 {
    if x > 0.0 { x * crate::math::ln(x) } else { 0.0 }
}

/// Entropy of a row from its total `t` and `s = sum c ln c`: `ln t - s / t`, clamped at 0.
fn entropy_from_sums(t: f64, s: f64) -> f64 {
    if t > 0.0 {
        (crate::math::ln(t) - s / t).max(0.0)
    } else {
        0.0
    }
}

/// What a graph needs of the learner's configuration: the reward's moving-average window, the
/// initial reward of a new (aspect, action) pair and how it leaves a row, and which rows receive
/// reward samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AtgConfig {
    pub window: f64,
    pub initial_reward: f64,
    pub initial_exit: InitialExit,
    pub reading: Reading,
}

impl Atg {
    /// An empty graph (no aspects yet) over `n_actions` actions, with the window, initial reward
    /// (and how it leaves a row) and reading of `config` (a validated learner configuration
    /// converts into one).
    pub fn new(n_actions: usize, config: impl Into<AtgConfig>) -> Atg {
        let config = config.into();
        Atg {
            n_actions,
            n_aspects: 0,
            window: config.window,
            initial_reward: config.initial_reward,
            initial_exit: config.initial_exit,
            reading: config.reading,
            rows: Vec::new(),
        }
    }

    /// Grows the graph to at least `n` aspects: existing rows get zero counts for the new
    /// columns, and every new (aspect, action) row starts with no counts and the reward
    /// `initial_reward`. Does nothing when `n <= n_aspects()`.
    pub fn ensure_aspects(&mut self, n: usize) {
        if n <= self.n_aspects {
            return;
        }
        for row in &mut self.rows {
            row.counts.resize(n, 0.0);
        }
        let (window, initial, exit) = (self.window, self.initial_reward, self.initial_exit);
        self.rows.extend(
            (0..(n - self.n_aspects) * self.n_actions).map(|_| Row::new(n, window, initial, exit)),
        );
        self.n_aspects = n;
    }

    /// Number of known aspects.
    pub fn n_aspects(&self) -> usize {
        self.n_aspects
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// The reading this graph updates its rewards with.
    pub fn reading(&self) -> Reading {
        self.reading
    }

    /// The moving-average window, in units of belief mass.
    pub fn window(&self) -> f64 {
        self.window
    }

    /// The reward every new (aspect, action) pair starts with.
    pub fn initial_reward(&self) -> f64 {
        self.initial_reward
    }

    /// How the initial reward leaves a row.
    pub fn initial_exit(&self) -> InitialExit {
        self.initial_exit
    }

    fn row(&self, s: usize, a: usize) -> &Row {
        assert!(
            s < self.n_aspects && a < self.n_actions,
            "row ({s}, {a}) outside {} aspects x {} actions",
            self.n_aspects,
            self.n_actions
        );
        &self.rows[s * self.n_actions + a]
    }

    /// The counts of row `(s, a)`, one per known aspect.
    ///
    /// # Panics
    /// If `s >= n_aspects()` or `a >= n_actions()` (as do the other per-row accessors).
    pub fn counts(&self, s: usize, a: usize) -> &[f64] {
        &self.row(s, a).counts
    }

    /// The sum of the counts of row `(s, a)`: the belief mass observed leaving `s` under `a`.
    pub fn total(&self, s: usize, a: usize) -> f64 {
        self.row(s, a).total
    }

    /// The estimated `Pr(s' | s, a)`: the counts normalized by their total.
    ///
    /// A row without counts has no evidence; its distribution is defined as uniform over the
    /// known aspects (while its [`Atg::entropy`] is 0, see there).
    pub fn distribution(&self, s: usize, a: usize) -> Vec<f64> {
        let row = self.row(s, a);
        if row.total > 0.0 {
            row.counts.iter().map(|c| c / row.total).collect()
        } else {
            vec![1.0 / self.n_aspects as f64; self.n_aspects]
        }
    }

    /// The entropy (natural log) of `Pr(s' | s, a)`.
    ///
    /// A row without counts has entropy 0, not the `ln n` of its uniform [`Atg::distribution`]:
    /// entropy here measures the spread of the evidence gathered, and there is none yet. (Taking
    /// `ln n` would make the first evidence look like a large spurious drop of entropy.) So
    /// first evidence with a single outcome also has entropy 0, and surprise begins when a
    /// second outcome appears.
    pub fn entropy(&self, s: usize, a: usize) -> f64 {
        self.row(s, a).entropy
    }

    /// The intrinsic reward `R(s, a)`: the magnitude of the moving average of entropy changes.
    pub fn reward(&self, s: usize, a: usize) -> f64 {
        self.row(s, a).smoother.reward()
    }

    /// The reward smoother of row `(s, a)`.
    pub fn smoother(&self, s: usize, a: usize) -> &Smoother {
        &self.row(s, a).smoother
    }

    /// Makes row `(s, a)` a row to learn again (the watch's re-activation,
    /// [`crate::watch`], which passes no counts): its counts become `counts` (zero-padded or
    /// cut to the known aspects)
    /// and its reward the initial reward of a new pair, as Algorithm 1 starts every pair whose
    /// outcome is unknown.
    ///
    /// # Panics
    /// If `s >= n_aspects()` or `a >= n_actions()`.
    pub fn relearn_row(&mut self, s: usize, a: usize, counts: &[f64]) {
        let _ = self.row(s, a);
        let (n, window, initial, exit) = (
            self.n_aspects,
            self.window,
            self.initial_reward,
            self.initial_exit,
        );
        let row = &mut self.rows[s * self.n_actions + a];
        row.counts = (0..n)
            .map(|j| counts.get(j).copied().unwrap_or(0.0))
            .collect();
        row.refresh();
        row.smoother = Smoother::new(window, initial, exit);
    }

    /// The whole state of row `(s, a)` (counts and reward smoother), to put back later with
    /// [`Atg::restore_row`].
    ///
    /// # Panics
    /// If `s >= n_aspects()` or `a >= n_actions()`.
    pub fn row_state(&self, s: usize, a: usize) -> RowState {
        let row = self.row(s, a);
        RowState(RowData {
            counts: row.counts.clone(),
            samples: row.smoother.samples.clone(),
            initial: row.smoother.initial,
        })
    }

    /// Puts back a state [`Atg::row_state`] took of row `(s, a)`: its counts (zero-padded to
    /// the aspects known now) and its reward smoother, as they were.
    ///
    /// # Panics
    /// If `s >= n_aspects()` or `a >= n_actions()`.
    pub fn restore_row(&mut self, s: usize, a: usize, state: &RowState) {
        let _ = self.row(s, a);
        let n = self.n_aspects;
        let row = &mut self.rows[s * self.n_actions + a];
        let d = &state.0;
        row.counts = (0..n)
            .map(|j| d.counts.get(j).copied().unwrap_or(0.0))
            .collect();
        row.refresh();
        row.smoother = Smoother {
            samples: d.samples.clone(),
            reward: Smoother::average(&d.samples),
            initial: d.initial,
        };
    }

    /// Algorithm 1: counts the transition from `prev_belief` under `action` to `belief` and
    /// updates the rewards of the action's rows according to the graph's [`Reading`].
    ///
    /// Both beliefs are over aspects; a shorter vector is zero-padded, and the graph grows to
    /// the longer one's length (as [`Atg::ensure_aspects`]). For all `s_i`, `s_j`:
    /// `counts[s_i][action][s_j] += prev_belief[i] * belief[j]`. The entropy change of a row is
    /// `dH = H_k - H_{k-1}`, its entropy after the update minus before, as the paper's text
    /// defines `Delta H_k`; line 7 of the printed Algorithm 1 reads `H_{k+1} - H_k`, an index
    /// slip, since line 3 computes `H_{k-1}` and line 6 `H_k`.
    ///
    /// Beliefs must be finite and non-negative ([`crate::learner::Learner`] checks this).
    ///
    /// # Panics
    /// If `action >= n_actions()`.
    pub fn update(&mut self, prev_belief: &[f64], action: usize, belief: &[f64]) -> UpdateReport {
        self.update_rows(prev_belief, action, belief, |_| true)
    }

    /// [`Atg::update`] restricted to the rows `(s, action)` with `learn(s)`: the other rows are
    /// held fixed (no counts, no reward samples; their entries of the report are 0). The
    /// watch re-learns some rows while holding the rest ([`crate::watch::Relearn::Action`]).
    ///
    /// # Panics
    /// If `action >= n_actions()`.
    pub fn update_rows(
        &mut self,
        prev_belief: &[f64],
        action: usize,
        belief: &[f64],
        learn: impl Fn(usize) -> bool,
    ) -> UpdateReport {
        assert!(
            action < self.n_actions,
            "action {action} outside {} actions",
            self.n_actions
        );
        self.ensure_aspects(prev_belief.len().max(belief.len()));
        let n = self.n_aspects;
        let at = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(0.0);
        let mut report = UpdateReport {
            action,
            dh: vec![0.0; n],
            samples: 0,
        };
        // Under `Visited` only the most likely previous aspect (lowest index on ties) is rewarded.
        let visited = match self.reading {
            Reading::Visited => {
                let mut best: Option<(usize, f64)> = None;
                for (i, &p) in prev_belief.iter().enumerate() {
                    if p > 0.0 && best.is_none_or(|(_, b)| p > b) {
                        best = Some((i, p));
                    }
                }
                best.map(|(i, _)| i)
            }
            _ => None,
        };
        let (window, reading, n_actions) = (self.window, self.reading, self.n_actions);
        let exit = self.initial_exit;
        for i in 0..n {
            if !learn(i) {
                continue;
            }
            let p = at(prev_belief, i);
            if p <= 0.0 {
                // The row gains p * belief[j] = 0 everywhere, so its counts are unchanged. As
                // printed, Algorithm 1 still visits it: under `Literal` each of its `n` inner
                // iterations pushes a zero entropy change; the other readings give no sample.
                if reading == Reading::Literal {
                    let row = &mut self.rows[i * n_actions + action];
                    for _ in 0..n {
                        row.smoother.push(0.0, 1.0, window, exit);
                    }
                    report.samples += n;
                }
                continue;
            }
            let row = &mut self.rows[i * n_actions + action];
            let h_before = row.entropy;
            // Under `Replace` the update that gives a row its first counts creates its
            // distribution rather than changing one: its sample is 0 whatever the spread of the
            // belief (the other options keep the jump from the empty row's entropy 0).
            let born = exit == InitialExit::Replace && row.total <= 0.0;
            match reading {
                Reading::BeliefWeighted | Reading::Visited => {
                    for (j, c) in row.counts.iter_mut().enumerate() {
                        *c += p * at(belief, j);
                    }
                    row.refresh();
                    let dh = if born { 0.0 } else { row.entropy - h_before };
                    report.dh[i] = dh;
                    let rewarded = match reading {
                        Reading::BeliefWeighted => Some(p),
                        _ => (visited == Some(i)).then_some(1.0),
                    };
                    if let Some(w) = rewarded {
                        row.smoother.push(dh, w, window, exit);
                        report.samples += 1;
                    }
                }
                Reading::Literal => {
                    // Entropy after each single addition, from running sums t = sum c and
                    // s = sum c ln c (exact enough, and O(1) per addition).
                    let mut t = row.total;
                    let mut s: f64 = row.counts.iter().map(|&c| xlnx(c)).sum();
                    let mut h_prev = entropy_from_sums(t, s);
                    for j in 0..n {
                        let delta = p * at(belief, j);
                        let dh = if delta > 0.0 {
                            let old = row.counts[j];
                            let new = old + delta;
                            row.counts[j] = new;
                            s += xlnx(new) - xlnx(old);
                            t += delta;
                            let h = entropy_from_sums(t, s);
                            let dh = h - h_prev;
                            h_prev = h;
                            dh
                        } else {
                            0.0
                        };
                        row.smoother.push(dh, 1.0, window, exit);
                        report.samples += 1;
                    }
                    row.refresh();
                    report.dh[i] = row.entropy - h_before;
                }
            }
        }
        report
    }

    /// Metric M1: the largest reward over all (aspect, action) pairs; 0 without aspects.
    pub fn m1(&self) -> f64 {
        self.rows
            .iter()
            .map(|r| r.smoother.reward())
            .fold(0.0, f64::max)
    }

    /// Metric M2 per aspect: the sum over actions of `R(s, a)`, the residual reward of `s`.
    pub fn m2(&self) -> Vec<f64> {
        self.rows
            .chunks(self.n_actions.max(1))
            .take(self.n_aspects)
            .map(|rows| rows.iter().map(|r| r.smoother.reward()).sum())
            .collect()
    }

    /// The learned graph for `atg.json`: the action values `thetas` (one per action) and one
    /// geometry value per aspect (`aspect_geometry`, as the aspect bank describes them).
    ///
    /// Call [`Atg::ensure_aspects`] first if the aspect bank knows more aspects than the graph.
    pub fn export(
        &self,
        thetas: &[f64],
        aspect_geometry: Vec<serde_json::Value>,
    ) -> Result<AtgExport, ExportError> {
        if thetas.len() != self.n_actions {
            return Err(ExportError::Thetas {
                found: thetas.len(),
                expected: self.n_actions,
            });
        }
        if aspect_geometry.len() != self.n_aspects {
            return Err(ExportError::Geometry {
                found: aspect_geometry.len(),
                expected: self.n_aspects,
            });
        }
        let aspects = aspect_geometry
            .into_iter()
            .enumerate()
            .map(|(id, geometry)| AspectExport { id, geometry })
            .collect();
        let mut transitions = Vec::with_capacity(self.rows.len());
        for s in 0..self.n_aspects {
            for (a, &theta) in thetas.iter().enumerate() {
                let row = self.row(s, a);
                transitions.push(TransitionExport {
                    aspect: s,
                    action: a,
                    theta,
                    counts: row.counts.clone(),
                    distribution: self.distribution(s, a),
                    entropy: row.entropy,
                    reward: row.smoother.reward(),
                });
            }
        }
        Ok(AtgExport {
            actions: thetas.to_vec(),
            aspects,
            transitions,
        })
    }

    /// The graph in Graphviz `dot` syntax: one node `s<i>` per aspect, and an edge per
    /// `(s, a, s')` with counts above zero and probability at least 0.05, labelled with the
    /// action's theta (`thetas[a]`, or `a<index>` where `thetas` has no entry) and the
    /// probability, and coloured by action (hue `a / n_actions`).
    pub fn to_dot(&self, thetas: &[f64]) -> String {
        let mut out = String::from("digraph atg {\n  rankdir=LR;\n  node [shape=circle];\n");
        for s in 0..self.n_aspects {
            let _ = writeln!(out, "  s{s} [label=\"s{s}\"];");
        }
        for s in 0..self.n_aspects {
            for a in 0..self.n_actions {
                let row = self.row(s, a);
                if row.total <= 0.0 {
                    continue;
                }
                let hue = a as f64 / self.n_actions as f64;
                let action = match thetas.get(a) {
                    Some(theta) => format!("θ={theta:.3}"),
                    None => format!("a{a}"),
                };
                for (t, &c) in row.counts.iter().enumerate() {
                    let p = c / row.total;
                    if c > 0.0 && p >= 0.05 {
                        let _ = writeln!(
                            out,
                            "  s{s} -> s{t} [label=\"{action} p={p:.2}\", color=\"{hue:.3} 0.8 0.8\", \
                             fontcolor=\"{hue:.3} 0.8 0.6\"];"
                        );
                    }
                }
            }
        }
        out.push_str("}\n");
        out
    }
}

/// Why [`Atg::export`] could not describe the graph.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ExportError {
    #[error("ATG export: {found} action values given, expected one per action ({expected})")]
    Thetas { found: usize, expected: usize },
    #[error("ATG export: {found} aspect geometries given, expected one per aspect ({expected})")]
    Geometry { found: usize, expected: usize },
}

/// The learned graph as `atg.json` holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AtgExport {
    /// The action values (theta of each action bin), indexed by action.
    pub actions: Vec<f64>,
    pub aspects: Vec<AspectExport>,
    /// One entry per (aspect, action), aspect-major.
    pub transitions: Vec<TransitionExport>,
}

/// One aspect of [`AtgExport`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AspectExport {
    pub id: usize,
    pub geometry: serde_json::Value,
}

/// One (aspect, action) pair of [`AtgExport`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransitionExport {
    pub aspect: usize,
    pub action: usize,
    pub theta: f64,
    pub counts: Vec<f64>,
    /// `Pr(s' | aspect, action)`; uniform where there are no counts.
    pub distribution: Vec<f64>,
    pub entropy: f64,
    pub reward: f64,
}

// Serialization: the counts and smoother samples are stored; cached totals, entropies and
// rewards are recomputed on load by the same code that maintains them, so a round trip is
// bit-identical. Loading checks every invariant the methods rely on.

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct RowData {
    counts: Vec<f64>,
    samples: VecDeque<(f64, f64)>,
    initial: bool,
}

/// One row's saved state ([`Atg::row_state`], [`Atg::restore_row`]): its counts and its
/// reward smoother's samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RowState(RowData);

impl RowState {
    /// The row's counts when the state was taken.
    pub fn counts(&self) -> &[f64] {
        &self.0.counts
    }
}

/// The serialized form of an [`Atg`]; [`Atg::from_data`] checks it.
#[derive(Serialize, Deserialize)]
pub(crate) struct AtgData {
    n_actions: usize,
    n_aspects: usize,
    window: f64,
    initial_reward: f64,
    initial_exit: InitialExit,
    reading: Reading,
    rows: Vec<RowData>,
}

impl Serialize for Atg {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        // A borrowed mirror of `AtgData` would avoid the copy; checkpoints are rare enough.
        AtgData {
            n_actions: self.n_actions,
            n_aspects: self.n_aspects,
            window: self.window,
            initial_reward: self.initial_reward,
            initial_exit: self.initial_exit,
            reading: self.reading,
            rows: self
                .rows
                .iter()
                .map(|r| RowData {
                    counts: r.counts.clone(),
                    samples: r.smoother.samples.clone(),
                    initial: r.smoother.initial,
                })
                .collect(),
        }
        .serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for Atg {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let data = AtgData::deserialize(deserializer)?;
        Atg::from_data(data).map_err(serde::de::Error::custom)
    }
}

impl Atg {
    /// The graph `d` describes, with its caches recomputed, or what is inconsistent in it.
    pub(crate) fn from_data(d: AtgData) -> Result<Atg, String> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(d.window) || !positive(d.initial_reward) {
            return Err(format!(
                "ATG window {} and initial reward {} must be positive",
                d.window, d.initial_reward
            ));
        }
        let expected_rows = d
            .n_aspects
            .checked_mul(d.n_actions)
            .ok_or("ATG dimensions overflow")?;
        if d.rows.len() != expected_rows {
            return Err(format!(
                "ATG has {} rows, expected {} aspects x {} actions",
                d.rows.len(),
                d.n_aspects,
                d.n_actions
            ));
        }
        let mut rows = Vec::with_capacity(d.rows.len());
        for (index, r) in d.rows.into_iter().enumerate() {
            if r.counts.len() != d.n_aspects
                || r.counts.iter().any(|c| !(c.is_finite() && *c >= 0.0))
            {
                return Err(format!(
                    "ATG row {index}: expected {} finite non-negative counts",
                    d.n_aspects
                ));
            }
            if r.samples.is_empty()
                || r.samples
                    .iter()
                    .any(|&(x, w)| !x.is_finite() || !positive(w))
            {
                return Err(format!(
                    "ATG row {index}: expected reward samples with finite values and positive weights"
                ));
            }

            let reward = Smoother::average(&r.samples);
            let mut row = Row {
                counts: r.counts,
                total: 0.0,
                entropy: 0.0,
                smoother: Smoother {
                    samples: r.samples,
                    reward,
                    initial: r.initial,
                },
            };
            row.refresh();
            rows.push(row);
        }
        Ok(Atg {
            n_actions: d.n_actions,
            n_aspects: d.n_aspects,
            window: d.window,
            initial_reward: d.initial_reward,
            initial_exit: d.initial_exit,
            reading: d.reading,
            rows,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::{LearnerConfig, LearnerParams};
    use proptest::prelude::*;

    /// The rule the hand-computed examples were worked out for: the initial reward with the
    /// whole window's weight, beliefs as they come.
    fn config(window: f64, reading: Reading) -> LearnerConfig {
        config_exit(window, reading, InitialExit::Window)
    }

    fn config_exit(window: f64, reading: Reading, initial_exit: InitialExit) -> LearnerConfig {
        LearnerParams {
            window,
            reading,
            initial_exit,
            belief_cut: 0.0,
            ..LearnerParams::default()
        }
        .validate()
        .expect("valid parameters")
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    /// Entropy of (0.75, 0.25).
    fn h_3_1() -> f64 {
        -(0.75 * 0.75f64.ln() + 0.25 * 0.25f64.ln())
    }

    #[test]
    fn hand_computed_two_aspect_example() {
        // Two aspects, two actions, window 2, initial reward 1, belief-weighted reading.
        let mut atg = Atg::new(2, &config(2.0, Reading::BeliefWeighted));
        atg.ensure_aspects(2);

        // Step 1: certainly in s0, action 0, certainly in s0 again.
        let r = atg.update(&[1.0, 0.0], 0, &[1.0, 0.0]);
        assert_eq!(atg.counts(0, 0), &[1.0, 0.0]);
        assert_eq!(atg.entropy(0, 0), 0.0);
        assert_eq!(r.dh, vec![0.0, 0.0]);
        assert_eq!(r.samples, 1);
        // Samples (1, 2) + (0, 1) trimmed to (1, 1), (0, 1): R = 0.5.
        assert!(close(atg.reward(0, 0), 0.5));
        assert_eq!(atg.reward(1, 0), 1.0);

        // Step 2: split previous belief, split outcome.
        let r = atg.update(&[0.5, 0.5], 0, &[0.25, 0.75]);
        // Row 0 gains 0.5 * (0.25, 0.75); row 1 the same.
        assert!(close(atg.counts(0, 0)[0], 1.125) && close(atg.counts(0, 0)[1], 0.375));
        assert!(close(atg.counts(1, 0)[0], 0.125) && close(atg.counts(1, 0)[1], 0.375));
        assert!(close(atg.total(0, 0), 1.5) && close(atg.total(1, 0), 0.5));
        // Both rows are now (0.75, 0.25) and (0.25, 0.75): the same entropy.
        let h = h_3_1();
        assert!(close(atg.entropy(0, 0), h) && close(atg.entropy(1, 0), h));
        assert!(close(r.dh[0], h) && close(r.dh[1], h));
        assert_eq!(r.samples, 2);
        // Row 0: (1, 1), (0, 1), (h, 0.5) trimmed to (1, 0.5), (0, 1), (h, 0.5).
        assert!(close(atg.reward(0, 0), (0.5 + 0.5 * h) / 2.0));
        // Row 1: (1, 2), (h, 0.5) trimmed to (1, 1.5), (h, 0.5).
        assert!(close(atg.reward(1, 0), (1.5 + 0.5 * h) / 2.0));
        // Action 1 untouched.
        for s in 0..2 {
            assert_eq!(atg.counts(s, 1), &[0.0, 0.0]);
            assert_eq!(atg.reward(s, 1), 1.0);
        }
        assert!(close(atg.m1(), 1.0));
        let m2 = atg.m2();
        assert!(close(m2[0], (0.5 + 0.5 * h) / 2.0 + 1.0));
        assert!(close(m2[1], (1.5 + 0.5 * h) / 2.0 + 1.0));
        let d = atg.distribution(0, 0);
        assert!(close(d[0], 0.75) && close(d[1], 0.25));
    }

    #[test]
    fn hand_computed_literal_example() {
        let mut atg = Atg::new(1, &config(4.0, Reading::Literal));
        atg.ensure_aspects(2);
        // Row 0 gains 0.5 in column 0 (H stays 0), then 0.5 in column 1 (H becomes ln 2).
        let r = atg.update(&[1.0, 0.0], 0, &[0.5, 0.5]);
        assert_eq!(r.samples, 4);
        let samples: Vec<_> = atg.smoother(0, 0).samples().collect();
        assert_eq!(samples.len(), 3);
        assert_eq!(samples[0], (1.0, 2.0));
        assert!(close(samples[1].0, 0.0) && samples[1].1 == 1.0);
        assert!(close(samples[2].0, 2f64.ln()) && samples[2].1 == 1.0);
        assert!(close(atg.reward(0, 0), (2.0 + 2f64.ln()) / 4.0));
        assert!(close(r.dh[0], 2f64.ln()));
        // Row 1 had zero previous belief: as printed, it still receives two zero samples.
        let samples1: Vec<_> = atg.smoother(1, 0).samples().collect();
        assert_eq!(samples1, vec![(1.0, 2.0), (0.0, 1.0), (0.0, 1.0)]);
        assert!(close(atg.reward(1, 0), 0.5));
        // Second step: outcome certainly s0. Row 0 gains 1 in column 0: (1.5, 0.5) from
        // (0.5, 0.5), then a zero addition for column 1 (dH = 0).
        atg.update(&[1.0, 0.0], 0, &[1.0, 0.0]);
        let dh = h_3_1() - 2f64.ln();
        // Window 4 now holds (0, 1), (ln 2, 1), (dh, 1), (0, 1).
        assert!(close(atg.reward(0, 0), (2f64.ln() + dh).abs() / 4.0));
    }

    #[test]
    fn visited_rewards_only_the_most_likely_row() {
        let mut atg = Atg::new(1, &config(10.0, Reading::Visited));
        let r = atg.update(&[0.4, 0.4, 0.2], 0, &[0.0, 1.0, 0.0]);
        // Ties go to the lowest index: only row 0 receives a sample, of weight 1.
        assert_eq!(r.samples, 1);
        let last = atg.smoother(0, 0).samples().last().expect("samples");
        assert_eq!(last, (0.0, 1.0));
        assert_eq!(atg.smoother(1, 0).samples().len(), 1);
        assert_eq!(atg.smoother(2, 0).samples().len(), 1);
        // The counts are belief-weighted all the same.
        assert_eq!(atg.counts(1, 0), &[0.0, 0.4, 0.0]);
        assert_eq!(atg.counts(2, 0), &[0.0, 0.2, 0.0]);
        // An all-zero previous belief rewards nobody.
        let r = atg.update(&[0.0, 0.0, 0.0], 0, &[1.0, 0.0, 0.0]);
        assert_eq!(r.samples, 0);
    }

    #[test]
    fn split_belief_updates_both_rows_in_proportion() {
        let mut atg = Atg::new(2, &config(10.0, Reading::BeliefWeighted));
        atg.ensure_aspects(3);
        atg.update(&[0.3, 0.7], 1, &[0.0, 0.0, 1.0]);
        assert_eq!(atg.counts(0, 1), &[0.0, 0.0, 0.3]);
        assert_eq!(atg.counts(1, 1), &[0.0, 0.0, 0.7]);
        assert_eq!(atg.counts(2, 1), &[0.0, 0.0, 0.0]);
        let s0: Vec<_> = atg.smoother(0, 1).samples().collect();
        let s1: Vec<_> = atg.smoother(1, 1).samples().collect();
        assert_eq!(s0, vec![(1.0, 9.7), (0.0, 0.3)]);
        assert_eq!(s1, vec![(1.0, 10.0 - 0.7), (0.0, 0.7)]);
        assert!(close(atg.reward(0, 1), 0.97));
        assert!(close(atg.reward(1, 1), 0.93));
    }

    #[test]
    fn one_hot_smoother_is_the_moving_average_of_the_last_visits() {
        let mut s = Smoother::new(3.0, 1.0, InitialExit::Window);
        let xs = [0.5, -0.2, 0.1, 0.3, -0.4];
        for (n, &x) in xs.iter().enumerate() {
            s.push(x, 1.0, 3.0, InitialExit::Window);
            let start = (n + 1).saturating_sub(3);
            let recent = &xs[start..=n];
            let initial = 3.0 - recent.len() as f64;
            let expected = (initial + recent.iter().sum::<f64>()) / 3.0;
            assert!(
                close(s.reward(), expected.abs()),
                "after {n}: {}",
                s.reward()
            );
            assert!(s.samples().len() <= 4);
        }
    }

    #[test]
    fn fractional_window_keeps_part_of_the_oldest_sample() {
        let mut s = Smoother::new(2.5, 1.0, InitialExit::Window);
        for x in [0.2, 0.4, 0.6] {
            s.push(x, 1.0, 2.5, InitialExit::Window);
        }
        let samples: Vec<_> = s.samples().collect();
        assert_eq!(samples, vec![(0.2, 0.5), (0.4, 1.0), (0.6, 1.0)]);
        assert!(close(s.reward(), (0.1 + 0.4 + 0.6) / 2.5));
        // A sample heavier than the window replaces everything.
        s.push(-0.3, 7.0, 2.5, InitialExit::Window);
        assert_eq!(s.samples().collect::<Vec<_>>(), vec![(-0.3, 2.5)]);
        assert!(close(s.reward(), 0.3));
        // Non-positive weights are ignored.
        s.push(5.0, 0.0, 2.5, InitialExit::Window);
        assert_eq!(s.samples().len(), 1);
    }

    #[test]
    fn tiny_weights_are_merged_without_changing_the_reward() {
        let mut s = Smoother::new(10.0, 1.0, InitialExit::Window);
        let x = |i: usize| ((i % 7) as f64 - 3.0) * 0.01;
        let cap = MIN_SMOOTHER_CAPACITY;
        // Fill the queue to its capacity: the initial sample plus cap - 1 tiny ones.
        for i in 0..cap - 1 {
            s.push(x(i), 1e-6, 10.0, InitialExit::Window);
        }
        assert_eq!(s.samples().len(), cap);
        // The next push merges; the reward must equal the unmerged window's.
        let mut unmerged = s.samples.clone();
        unmerged.push_back((x(cap - 1), 1e-6));
        unmerged[0].1 -= 1e-6;
        s.push(x(cap - 1), 1e-6, 10.0, InitialExit::Window);
        assert_eq!(s.samples().len(), cap);
        let expected = Smoother::average(&unmerged);
        assert!(
            (s.reward() - expected).abs() < 1e-15,
            "{} vs {expected}",
            s.reward()
        );
        // Long runs stay bounded; the heavy front sample is never merged, so while trimming
        // only reaches it the reward is the exact moving average.
        let mut exact = VecDeque::from([(1.0, 10.0 - cap as f64 * 1e-6)]);
        exact.extend((0..cap).map(|i| (x(i), 1e-6)));
        for i in cap..3000 {
            s.push(x(i), 1e-6, 10.0, InitialExit::Window);
            exact.push_back((x(i), 1e-6));
            exact[0].1 -= 1e-6;
        }
        assert!(s.samples().len() <= cap);
        let diff = (s.reward() - Smoother::average(&exact)).abs();
        assert!(diff < 1e-12, "{diff}");
    }

    #[test]
    fn a_window_of_tiny_weights_stays_close_to_the_exact_average() {
        // Weights 1e-3 and window 10: the exact window holds the last 10 000 samples, the
        // smoother at most 256 merged ones, each about 1/256 of the window.
        let mut s = Smoother::new(10.0, 1.0, InitialExit::Window);
        let x = |i: usize| (i % 7) as f64 / 6.0;
        let n = 25_000;
        for i in 0..n {
            s.push(x(i), 1e-3, 10.0, InitialExit::Window);
        }
        assert!(s.samples().len() <= MIN_SMOOTHER_CAPACITY);
        let exact = (n - 10_000..n).map(x).sum::<f64>() / 10_000.0;
        let w: f64 = s.samples().map(|(_, w)| w).sum();
        assert!((w - 10.0).abs() < 1e-9);
        assert!(
            (s.reward() - exact).abs() < 1e-3,
            "{} vs {exact}",
            s.reward()
        );
    }

    #[test]
    fn new_aspects_start_with_the_high_reward() {
        let mut atg = Atg::new(3, &config(10.0, Reading::BeliefWeighted));
        assert_eq!(atg.m1(), 0.0);
        assert!(atg.m2().is_empty());
        atg.update(&[1.0], 2, &[1.0]);
        atg.ensure_aspects(4);
        assert_eq!(atg.n_aspects(), 4);
        assert_eq!(atg.counts(0, 2), &[1.0, 0.0, 0.0, 0.0]);
        for s in 1..4 {
            for a in 0..3 {
                assert_eq!(atg.reward(s, a), 1.0);
                assert_eq!(atg.total(s, a), 0.0);
                assert_eq!(atg.entropy(s, a), 0.0);
                assert_eq!(atg.distribution(s, a), vec![0.25; 4]);
            }
        }
        // Shrinking is not a thing.
        atg.ensure_aspects(2);
        assert_eq!(atg.n_aspects(), 4);
        // A longer belief grows the graph.
        atg.update(&[0.0, 1.0], 0, &[0.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(atg.n_aspects(), 5);
        assert_eq!(atg.counts(1, 0)[4], 1.0);
    }

    #[test]
    fn readings_parse_and_display_in_kebab_case() {
        for (r, name) in Reading::ALL.iter().zip(Reading::NAMES) {
            assert_eq!(r.to_string(), name);
            assert_eq!(name.parse::<Reading>(), Ok(*r));
            assert_eq!(
                serde_json::to_string(r).expect("json"),
                format!("\"{name}\"")
            );
        }
        let err = "BeliefWeighted".parse::<Reading>().expect_err("bad name");
        assert!(err.to_string().contains("`BeliefWeighted`"));
        assert_eq!(Reading::default(), Reading::BeliefWeighted);
    }

    #[test]
    fn export_and_dot_describe_the_graph() {
        let mut atg = Atg::new(2, &config(10.0, Reading::BeliefWeighted));
        atg.update(&[1.0, 0.0], 1, &[0.0, 1.0]);
        atg.update(&[1.0, 0.0], 1, &[0.98, 0.02]);
        let geometry = vec![serde_json::json!({"n": 3}), serde_json::json!(null)];
        let e = atg.export(&[-0.5, 0.5], geometry).expect("export");
        assert_eq!(e.actions, vec![-0.5, 0.5]);
        assert_eq!(e.aspects.len(), 2);
        assert_eq!(e.transitions.len(), 4);
        let t = &e.transitions[1];
        assert_eq!((t.aspect, t.action, t.theta), (0, 1, 0.5));
        assert_eq!(t.counts, vec![0.98, 1.02]);
        assert_eq!(t.reward, atg.reward(0, 1));
        let json = serde_json::to_value(&e).expect("json");
        assert_eq!(json["transitions"][1]["distribution"][1], 0.51);
        assert_eq!(
            atg.export(&[0.0], vec![]),
            Err(ExportError::Thetas {
                found: 1,
                expected: 2
            })
        );
        assert!(matches!(
            atg.export(&[0.0, 1.0], vec![]),
            Err(ExportError::Geometry { found: 0, .. })
        ));

        let dot = atg.to_dot(&[-0.5, 0.5]);
        assert!(dot.starts_with("digraph atg {"));
        assert!(dot.contains("s1 [label=\"s1\"]"));
        assert!(dot.contains("s0 -> s0 [label=\"θ=0.500 p=0.49\""));
        assert!(dot.contains("s0 -> s1 [label=\"θ=0.500 p=0.51\""));
        assert_eq!(dot.matches("->").count(), 2);
        // Rare outcomes (p < 0.05) get no edge.
        atg.update(&[0.0, 1.0], 0, &[0.01, 0.99]);
        let dot = atg.to_dot(&[-0.5, 0.5]);
        assert!(dot.contains("s1 -> s1"));
        assert!(!dot.contains("s1 -> s0"));
    }

    #[test]
    fn serde_round_trip_is_exact_and_validated() {
        let mut atg = Atg::new(2, &config(3.0, Reading::Literal));
        atg.update(&[0.6, 0.4], 0, &[0.1, 0.2, 0.7]);
        atg.update(&[0.1, 0.2, 0.7], 1, &[0.5, 0.5]);
        let bytes = postcard::to_allocvec(&atg).expect("encode");
        let back: Atg = postcard::from_bytes(&bytes).expect("decode");
        assert_eq!(back, atg);
        assert_eq!(postcard::to_allocvec(&back).expect("encode"), bytes);

        let mut bad = AtgData::deserialize(&mut postcard::Deserializer::from_bytes(&bytes))
            .expect("decode data");
        bad.rows.pop();
        assert!(Atg::from_data(bad).expect_err("row count").contains("rows"));
    }

    /// `sample`: the initial reward is one visit's worth, averaged with the real samples until
    /// the window holds `W` of them; `replace`: the first unit of real mass replaces it.
    #[test]
    fn initial_reward_exits() {
        let self_loop = |exit: InitialExit| {
            let mut atg = Atg::new(1, &config_exit(3.0, Reading::BeliefWeighted, exit));
            atg.ensure_aspects(1);
            let mut r = vec![atg.reward(0, 0)];
            for _ in 0..4 {
                atg.update(&[1.0], 0, &[1.0]);
                r.push(atg.reward(0, 0));
            }
            (r, atg.smoother(0, 0).holds_initial())
        };
        let (w, held) = self_loop(InitialExit::Window);
        assert!(
            close(w[1], 2.0 / 3.0) && close(w[2], 1.0 / 3.0) && w[3] == 0.0,
            "{w:?}"
        );
        assert!(!held);
        let (s, held) = self_loop(InitialExit::Sample);
        assert!(
            close(s[1], 0.5) && close(s[2], 1.0 / 3.0) && s[3] == 0.0,
            "{s:?}"
        );
        assert!(!held);
        let (r, held) = self_loop(InitialExit::Replace);
        assert_eq!(r, vec![1.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(!held);

        // Under `replace` a split belief takes its share off the initial reward, and the
        // update that creates a row's distribution samples 0, not that distribution's entropy.
        let mut atg = Atg::new(
            1,
            &config_exit(10.0, Reading::BeliefWeighted, InitialExit::Replace),
        );
        atg.ensure_aspects(2);
        atg.update(&[0.7, 0.3], 0, &[0.5, 0.5]);
        assert!(
            atg.entropy(1, 0) > 0.6,
            "row (1, 0) has a split distribution"
        );
        assert!(close(atg.reward(1, 0), 0.7), "{}", atg.reward(1, 0));
        assert!(atg.smoother(1, 0).holds_initial());
        assert!(close(atg.reward(0, 0), 0.3), "{}", atg.reward(0, 0));
        atg.update(&[0.0, 1.0], 0, &[0.5, 0.5]);
        assert!(!atg.smoother(1, 0).holds_initial());
        assert!(atg.smoother(1, 0).samples().all(|(_, w)| w > 0.0));
        // The same step under `window` keeps the initial reward's 10 units nearly whole.
        let mut atg = Atg::new(
            1,
            &config_exit(10.0, Reading::BeliefWeighted, InitialExit::Window),
        );
        atg.ensure_aspects(2);
        atg.update(&[0.7, 0.3], 0, &[0.5, 0.5]);
        assert!(atg.reward(1, 0) > 0.9, "{}", atg.reward(1, 0));
    }

    #[test]
    fn initial_exits_parse_display_and_survive_a_round_trip() {
        for (exit, name) in InitialExit::ALL.into_iter().zip(InitialExit::NAMES) {
            assert_eq!(exit.to_string(), name);
            assert_eq!(name.parse::<InitialExit>(), Ok(exit));
        }
        let err = "sudden".parse::<InitialExit>().expect_err("unknown");
        assert!(err.to_string().contains("window, sample, replace"), "{err}");
        let mut atg = Atg::new(
            2,
            &config_exit(5.0, Reading::BeliefWeighted, InitialExit::Replace),
        );
        atg.update(&[0.6, 0.4], 0, &[0.1, 0.2, 0.7]);
        let bytes = postcard::to_allocvec(&atg).expect("encode");
        let back: Atg = postcard::from_bytes(&bytes).expect("decode");
        assert_eq!(back, atg);
        assert_eq!(back.initial_exit(), InitialExit::Replace);
        // Row (0, 0) received 0.6 of its unit: what is left of the initial reward is kept.
        assert!(back.smoother(0, 0).holds_initial());
        assert!(close(back.reward(0, 0), 0.4), "{}", back.reward(0, 0));
    }

    /// A random step: a previous belief, an action, and a belief, over up to 6 aspects.
    fn step() -> impl Strategy<Value = (Vec<f64>, usize, Vec<f64>)> {
        let belief =
            proptest::collection::vec(prop_oneof![Just(0.0), 0.0f64..1.0, Just(1.0)], 0..6);
        (belief.clone(), 0usize..3, belief)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn updates_keep_the_graph_well_formed(
            steps in proptest::collection::vec(step(), 1..25),
            reading in proptest::sample::select(Reading::ALL.to_vec()),
            window in 0.5f64..20.0,
        ) {
            let mut atg = Atg::new(3, &config(window, reading));
            for (prev, a, next) in steps {
                let before: Vec<Vec<f64>> = (0..atg.n_aspects())
                    .flat_map(|s| (0..3).map(move |a| (s, a)))
                    .map(|(s, a)| atg.counts(s, a).to_vec())
                    .collect();
                let old_n = atg.n_aspects();
                atg.update(&prev, a, &next);
                let n = atg.n_aspects();
                let bound = atg.initial_reward().max((n.max(1) as f64).ln()) + 1e-12;
                for s in 0..n {
                    for b in 0..3 {
                        let d = atg.distribution(s, b);
                        prop_assert!((d.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                        let h = atg.entropy(s, b);
                        prop_assert!(h >= 0.0 && h <= (n as f64).ln() + 1e-12);
                        let r = atg.reward(s, b);
                        prop_assert!(r.is_finite() && r >= 0.0 && r <= bound);
                        let w: f64 = atg.smoother(s, b).samples().map(|(_, w)| w).sum();
                        prop_assert!((w - window).abs() < 1e-9 * window.max(1.0));
                        if s < old_n {
                            let old = &before[s * 3 + b];
                            for (j, &c) in atg.counts(s, b).iter().enumerate() {
                                prop_assert!(c >= old.get(j).copied().unwrap_or(0.0));
                            }
                        }
                    }
                }
            }
        }
    }
}
