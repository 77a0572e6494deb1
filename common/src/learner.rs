//! The learner: the paper's Algorithm 3 as a pure state machine over beliefs, with its
//! validated parameters and its checkpoints.
//!
//! Each control cycle `k` the learner observes the belief over aspects that followed its last
//! command, counts the transition into its [`Atg`] (Algorithm 1), recomputes the habituation
//! test `M1 < threshold`, and, unless habituated or out of budget, picks the next action with
//! its [`Strategy`] (Algorithm 2). [`Learner::observe`] is a pure function of the learner's
//! state, its inputs and the RNG passed in.
//!
//! ```
//! use imsl_common::learner::{Learner, LearnerParams};
//! use imsl_common::rng::{Stream, stream_rng};
//!
//! let config = LearnerParams { threshold: 0.01, ..LearnerParams::default() }.validate()?;
//! let mut learner = Learner::new(3, config, "im")?;
//! // A deterministic toy world with two aspects: action `a` moves from aspect `s` to
//! // `(s + a) % 2`, and perception is certain.
//! let (mut aspect, mut k) = (0, 0);
//! loop {
//!     let mut belief = vec![0.0; 2];
//!     belief[aspect] = 1.0;
//!     let mut rng = stream_rng(7, Stream::Learner, k);
//!     let decision = learner.observe(k, &belief, false, &mut rng)?;
//!     let Some(action) = decision.action else { break };
//!     aspect = (aspect + action) % 2;
//!     k += 1;
//! }
//! // Nothing is surprising in a deterministic world: every reward decays to zero.
//! assert!(learner.habituated());
//! assert!(learner.atg().m1() < 0.01);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::atg::{Atg, AtgConfig, AtgData};
pub use crate::atg::{InitialExit, Reading};
use crate::metrics::M2Stats;
use crate::snapshot::{self, SnapshotError};
use crate::strategy::{self, Strategy, UnknownStrategy};
use crate::watch::{self, Relearn, Watch};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// The learner's parameters as a user gives them (configuration files, command line); turn
/// them into a [`LearnerConfig`] with [`LearnerParams::validate`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerParams {
    /// Moving-average window of the rewards, in units of belief mass (with certain beliefs, the
    /// number of visits of a pair); > 0. Default 20 (docs/experiments.md: the window whose
    /// figures match the paper's Table I best on the paper's room).
    pub window: f64,
    /// The uniformly high reward every new (aspect, action) pair starts with; > 0. Default 1.
    pub initial_reward: f64,
    /// How the initial reward leaves a row (see [`InitialExit`]). Default `replace` (the one
    /// reading under which a row can settle within the paper's 7 visits per row).
    pub initial_exit: InitialExit,
    /// Which rows receive reward samples (see [`Reading`]). Default `belief-weighted`.
    pub reading: Reading,
    /// The least weight Algorithm 2 gives an action (see [`crate::strategy::Im`]); >= 0.
    /// 0 is the algorithm as printed, in which an action whose belief-weighted reward is
    /// exactly zero is never chosen again (the zero-weight trap: on the paper's room 3-7 of 20
    /// ground-truth IM runs never habituate). Default 0.001.
    pub weight_floor: f64,
    /// Belief entries below this are read as 0 (and the rest renormalized) before Algorithms 1
    /// and 2 see the belief (see [`LearnerConfig::clean_belief`]); in [0, 0.5). 0 takes the
    /// belief as it comes. Default 0.05 (above the Hough posterior's ~1% tail, far below a
    /// genuinely split belief).
    pub belief_cut: f64,
    /// Habituation threshold: the learner stops while `M1 < threshold`; > 0. Default 0.001.
    pub threshold: f64,
    /// Most actions to take, or no limit. Default none.
    pub max_actions: Option<u64>,
    /// The `lookahead` strategy's planning horizon (steps), in `1..=MAX_HORIZON`. Default 3.
    pub horizon: u32,
    /// Keep acting after habituation and watch the model (see [`crate::watch`]): the learner
    /// re-activates when outcomes disagree with it. Default false (stop at habituation).
    pub watch: bool,
    /// Which rows the watch re-learns when it re-activates (see [`Relearn`]). Default
    /// `action` (docs/experiments.md, "Re-activation": the rule that re-habituates with the
    /// new truth on `worlds/room-moved.toml`).
    pub watch_relearn: Relearn,
}

impl Default for LearnerParams {
    fn default() -> Self {
        LearnerParams {
            window: 20.0,
            initial_reward: 1.0,
            initial_exit: InitialExit::Replace,
            reading: Reading::BeliefWeighted,
            weight_floor: 0.001,
            belief_cut: 0.05,
            threshold: 0.001,
            max_actions: None,
            horizon: strategy::DEFAULT_HORIZON,
            watch: false,
            watch_relearn: Relearn::Action,
        }
    }
}

/// A learner parameter out of range.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("learner parameter `{field}` is {value}: expected {expected}")]
pub struct ParamError {
    /// The parameter's name, as in [`LearnerParams`].
    pub field: &'static str,
    /// The value given.
    pub value: String,
    /// What was expected.
    pub expected: &'static str,
}

impl LearnerParams {
    /// Checks every parameter once; the result is what the learning core runs on.
    pub fn validate(self) -> Result<LearnerConfig, ParamError> {
        let positive = |field: &'static str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(x)
            } else {
                Err(ParamError {
                    field,
                    value: format!("{x:?}"),
                    expected: "a finite number > 0",
                })
            }
        };
        if !(self.weight_floor.is_finite() && self.weight_floor >= 0.0) {
            return Err(ParamError {
                field: "weight_floor",
                value: self.weight_floor.to_string(),
                expected: "a finite number >= 0",
            });
        }
        if !(self.belief_cut.is_finite() && (0.0..0.5).contains(&self.belief_cut)) {
            return Err(ParamError {
                field: "belief_cut",
                value: self.belief_cut.to_string(),
                expected: "a number in [0, 0.5)",
            });
        }
        if !(1..=strategy::MAX_HORIZON).contains(&self.horizon) {
            return Err(ParamError {
                field: "horizon",
                value: self.horizon.to_string(),
                expected: "a number of steps in 1..=50",
            });
        }
        let config = LearnerConfig {
            horizon: self.horizon,
            window: positive("window", self.window)?,
            initial_reward: positive("initial_reward", self.initial_reward)?,
            initial_exit: self.initial_exit,
            reading: self.reading,
            weight_floor: self.weight_floor,
            belief_cut: self.belief_cut,
            threshold: positive("threshold", self.threshold)?,
            max_actions: self.max_actions,
            watch: self.watch,
            watch_relearn: self.watch_relearn,
        };
        if self.max_actions == Some(0) {
            return Err(ParamError {
                field: "max_actions",
                value: "0".into(),
                expected: "a positive number of actions, or none for no limit",
            });
        }
        Ok(config)
    }
}

/// Validated learner parameters (see [`LearnerParams`] for their meaning). Deserializing one
/// validates it again, so a loaded checkpoint cannot smuggle in bad values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "LearnerParams", into = "LearnerParams")]
pub struct LearnerConfig {
    window: f64,
    initial_reward: f64,
    initial_exit: InitialExit,
    reading: Reading,
    weight_floor: f64,
    belief_cut: f64,
    threshold: f64,
    max_actions: Option<u64>,
    horizon: u32,
    watch: bool,
    watch_relearn: Relearn,
}

impl LearnerConfig {
    pub fn belief_cut(&self) -> f64 {
        self.belief_cut
    }

    /// The belief as the learner reads it: entries below [`LearnerConfig::belief_cut`] become
    /// 0 and the rest is renormalized to the original total (summed in index order). With a cut
    /// of 0, or when the cut would remove every entry, the belief is returned unchanged.
    ///
    /// A Hough posterior leaves a small tail (about 0.5-1% in the built-in room) on aspects that
    /// differ from the view by one feature; counted as evidence, it makes every row of the
    /// graph slightly stochastic with outcomes the world does not have. The cut reads that tail
    /// as perception's noise floor; genuinely ambiguous beliefs (well above the cut) are kept.
    pub fn clean_belief<'b>(&self, belief: &'b [f64]) -> std::borrow::Cow<'b, [f64]> {
        let cut = self.belief_cut;
        if cut <= 0.0 {
            return belief.into();
        }
        let total: f64 = belief.iter().sum();
        // Beliefs are checked finite and >= 0, so the kept mass is >= 0.
        let kept: f64 = belief.iter().filter(|&&p| p >= cut).sum();
        if kept <= 0.0 {
            return belief.into();
        }
        let scale = total / kept;
        belief
            .iter()
            .map(|&p| if p >= cut { p * scale } else { 0.0 })
            .collect::<Vec<f64>>()
            .into()
    }

    pub fn window(&self) -> f64 {
        self.window
    }
    pub fn initial_reward(&self) -> f64 {
        self.initial_reward
    }
    pub fn initial_exit(&self) -> InitialExit {
        self.initial_exit
    }
    pub fn reading(&self) -> Reading {
        self.reading
    }
    pub fn weight_floor(&self) -> f64 {
        self.weight_floor
    }
    /// The options the exploration strategy is built with.
    pub fn strategy_options(&self) -> strategy::StrategyOptions {
        strategy::StrategyOptions {
            weight_floor: self.weight_floor,
            horizon: self.horizon,
        }
    }
    pub fn threshold(&self) -> f64 {
        self.threshold
    }
    pub fn max_actions(&self) -> Option<u64> {
        self.max_actions
    }
    /// The `lookahead` strategy's planning horizon.
    pub fn horizon(&self) -> u32 {
        self.horizon
    }
    /// Whether the learner watches its model after habituation ([`crate::watch`]).
    pub fn watch(&self) -> bool {
        self.watch
    }
    /// Which rows the watch re-learns when it re-activates.
    pub fn watch_relearn(&self) -> Relearn {
        self.watch_relearn
    }
}

impl From<&LearnerConfig> for AtgConfig {
    fn from(c: &LearnerConfig) -> AtgConfig {
        AtgConfig {
            window: c.window,
            initial_reward: c.initial_reward,
            initial_exit: c.initial_exit,
            reading: c.reading,
        }
    }
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerParams::default()
            .validate()
            .expect("the default parameters are valid")
    }
}

impl From<LearnerConfig> for LearnerParams {
    fn from(c: LearnerConfig) -> Self {
        LearnerParams {
            window: c.window,
            initial_reward: c.initial_reward,
            initial_exit: c.initial_exit,
            reading: c.reading,
            weight_floor: c.weight_floor,
            belief_cut: c.belief_cut,
            threshold: c.threshold,
            max_actions: c.max_actions,
            horizon: c.horizon,
            watch: c.watch,
            watch_relearn: c.watch_relearn,
        }
    }
}

impl TryFrom<LearnerParams> for LearnerConfig {
    type Error = ParamError;

    fn try_from(p: LearnerParams) -> Result<Self, Self::Error> {
        p.validate()
    }
}

/// Why [`Learner::new`] could not build a learner.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    UnknownStrategy(#[from] UnknownStrategy),
    #[error("a learner needs at least one action, got 0")]
    NoActions,
}

/// Why [`Learner::observe`] rejected an observation (the learner's state is unchanged).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ObserveError {
    #[error("belief of cycle {k}: entry {index} is {value}, expected a finite probability >= 0")]
    InvalidBelief { k: u64, index: usize, value: f64 },
    #[error("cycle {k} is not after the last observed cycle {last_k}")]
    StaleCycle { k: u64, last_k: u64 },
}

/// The learner's answer to one observation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Decision {
    /// The cycle observed.
    pub k: u64,
    /// The next action, or none when habituated or out of budget.
    pub action: Option<usize>,
    /// `M1 < threshold` after this observation (never with no aspects known).
    pub habituated: bool,
    /// The action budget is used up (no action was chosen for that reason).
    pub budget_exhausted: bool,
    /// Whether this observation updated the graph (not the first, not after a fault, not
    /// after a cycle without an action).
    pub updated: bool,
    /// Metric M1 after the update.
    pub m1: f64,
    /// Metric M2 over aspects after the update.
    pub m2: M2Stats,
    /// Aspects known.
    pub aspects: usize,
}

/// Everything a learner knows; what a checkpoint holds.
#[derive(Clone, Debug, PartialEq, Serialize)]
struct LearnerState {
    config: LearnerConfig,
    strategy: String,
    atg: Atg,
    last_k: Option<u64>,
    prev_belief: Option<Vec<f64>>,
    last_action: Option<usize>,
    actions_taken: u64,
    updates: u64,
    faults: u64,
    habituated: bool,
    /// The watch of a learner with [`LearnerConfig::watch`].
    watch: Option<Watch>,
}

/// [`LearnerState`] as read back, before its checks (same fields, same order). Checking
/// outside serde keeps the messages, which postcard drops from custom errors.
#[derive(Deserialize)]
struct LearnerData {
    config: LearnerParams,
    strategy: String,
    atg: AtgData,
    last_k: Option<u64>,
    prev_belief: Option<Vec<f64>>,
    last_action: Option<usize>,
    actions_taken: u64,
    updates: u64,
    faults: u64,
    habituated: bool,
    watch: Option<Watch>,
}

impl LearnerData {
    /// The learner this data describes, or what is inconsistent in it.
    fn into_learner(self) -> Result<Learner, String> {
        let config = self.config.validate().map_err(|e| e.to_string())?;
        let strategy = strategy::by_name(&self.strategy, &config.strategy_options())
            .map_err(|e| e.to_string())?;
        let atg = Atg::from_data(self.atg)?;
        if atg.n_actions() == 0 {
            return Err("learner has no actions".into());
        }
        if atg.window() != config.window
            || atg.initial_reward() != config.initial_reward
            || atg.initial_exit() != config.initial_exit
            || atg.reading() != config.reading
        {
            return Err("learner's graph parameters differ from its configuration".into());
        }
        if let Some(a) = self.last_action
            && a >= atg.n_actions()
        {
            return Err(format!(
                "learner's last action {a} is outside {} actions",
                atg.n_actions()
            ));
        }
        if let Some(b) = &self.prev_belief
            && (b.len() > atg.n_aspects() || b.iter().any(|p| !(p.is_finite() && *p >= 0.0)))
        {
            return Err("learner's previous belief is not a valid belief over its aspects".into());
        }
        Ok(Learner {
            state: LearnerState {
                config,
                strategy: self.strategy,
                atg,
                last_k: self.last_k,
                prev_belief: self.prev_belief,
                last_action: self.last_action,
                actions_taken: self.actions_taken,
                updates: self.updates,
                faults: self.faults,
                habituated: self.habituated,
                watch: self.watch,
            },
            strategy,
        })
    }
}

/// Algorithm 3: the intrinsically motivated learner.
pub struct Learner {
    state: LearnerState,
    /// Re-created from `state.strategy` on load; the built-in strategies are stateless.
    strategy: Box<dyn Strategy>,
}

impl Clone for Learner {
    fn clone(&self) -> Self {
        // The built-in strategies are stateless and the name was checked when the learner was
        // made, so re-creating the strategy by name cannot fail.
        let options = self.state.config.strategy_options();
        let strategy = strategy::by_name(&self.state.strategy, &options)
            .unwrap_or_else(|_| Box::new(strategy::Random));
        Learner {
            state: self.state.clone(),
            strategy,
        }
    }
}

/// The kind tag of learner snapshots.
pub const SNAPSHOT_KIND: &str = "learner";

impl Learner {
    /// A learner over `n_actions` actions (at least 1) that explores with the strategy called
    /// `strategy_name` (one of [`strategy::STRATEGY_NAMES`]).
    pub fn new(
        n_actions: usize,
        config: LearnerConfig,
        strategy_name: &str,
    ) -> Result<Learner, LearnerError> {
        if n_actions == 0 {
            return Err(LearnerError::NoActions);
        }
        let strategy = strategy::by_name(strategy_name, &config.strategy_options())?;
        Ok(Learner {
            state: LearnerState {
                config,
                strategy: strategy.name().to_string(),
                atg: Atg::new(n_actions, &config),
                last_k: None,
                prev_belief: None,
                last_action: None,
                actions_taken: 0,
                updates: 0,
                faults: 0,
                habituated: false,
                watch: config.watch.then(|| Watch::new(config.watch_relearn)),
            },
            strategy,
        })
    }

    /// One cycle of Algorithm 3: observes `belief` (over aspects; the graph grows to its length)
    /// for cycle `k` and decides the next action.
    ///
    /// - The first observation, one whose action faulted on the device (`fault`: the learner
    ///   does not count a failed action), and one after a cycle that chose no action do not
    ///   update the graph; in every case `belief` becomes the previous belief.
    /// - Otherwise the transition from the previous belief under the last action is counted
    ///   ([`Atg::update`]).
    /// - Habituation (`M1 < threshold`, with at least one aspect known) is recomputed every
    ///   cycle, so a rise of M1 re-activates the learner: in particular a new aspect (a changed
    ///   world) arrives with the high initial reward.
    /// - Unless habituated or out of budget, the strategy picks the next action from the
    ///   current belief, drawing from `rng` only then.
    ///
    /// `k` must exceed the last observed cycle ([`Learner::last_k`]), so a duplicate message
    /// after a restart is rejected rather than counted twice. On error nothing changes.
    pub fn observe(
        &mut self,
        k: u64,
        belief: &[f64],
        fault: bool,
        rng: &mut dyn Rng,
    ) -> Result<Decision, ObserveError> {
        if let Some(last_k) = self.state.last_k
            && k <= last_k
        {
            return Err(ObserveError::StaleCycle { k, last_k });
        }
        if let Some((index, &value)) = belief
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.is_finite() && **p >= 0.0))
        {
            return Err(ObserveError::InvalidBelief { k, index, value });
        }
        let st = &mut self.state;
        let cleaned = st.config.clean_belief(belief);
        let belief = &*cleaned;
        st.atg.ensure_aspects(belief.len());
        let mut updated = false;
        if fault {
            st.faults += 1;
        } else if let (Some(prev), Some(action)) = (&st.prev_belief, st.last_action) {
            let threshold = st.config.threshold;
            watch::count(
                st.watch.as_mut(),
                k,
                &mut st.atg,
                prev,
                action,
                belief,
                threshold,
            );
            st.updates += 1;
            updated = true;
        }
        st.prev_belief = Some(belief.to_vec());
        st.last_k = Some(k);
        let m1 = st.atg.m1();
        let habituated = watch::is_habituated(&st.atg, st.config.threshold);
        if let Some(w) = st.watch.as_mut() {
            w.after(&st.atg, habituated);
        }
        let budget_exhausted = st.config.max_actions.is_some_and(|m| st.actions_taken >= m);
        // A watching learner keeps acting after habituation, with the same strategy.
        let action = if (habituated && st.watch.is_none()) || budget_exhausted {
            None
        } else {
            st.actions_taken += 1;
            Some(self.strategy.choose(&st.atg, belief, rng))
        };
        st.last_action = action;
        st.habituated = habituated;
        Ok(Decision {
            k,
            action,
            habituated,
            budget_exhausted,
            updated,
            m1,
            m2: M2Stats::of(&st.atg.m2()),
            aspects: st.atg.n_aspects(),
        })
    }

    /// The watch, if the learner has one ([`LearnerConfig::watch`]).
    pub fn watch(&self) -> Option<&Watch> {
        self.state.watch.as_ref()
    }

    /// The learned graph.
    pub fn atg(&self) -> &Atg {
        &self.state.atg
    }

    /// The validated parameters.
    pub fn config(&self) -> &LearnerConfig {
        &self.state.config
    }

    /// The exploration strategy's name.
    pub fn strategy_name(&self) -> &str {
        &self.state.strategy
    }

    /// The last cycle observed, if any: a shell skips messages with `k <= last_k()`.
    pub fn last_k(&self) -> Option<u64> {
        self.state.last_k
    }

    /// The action chosen at the last observation, if one was (the command of cycle
    /// `last_k()`, which a restarted shell may have to resend).
    pub fn last_action(&self) -> Option<usize> {
        self.state.last_action
    }

    /// The belief of the last observation.
    pub fn previous_belief(&self) -> Option<&[f64]> {
        self.state.prev_belief.as_deref()
    }

    /// Actions chosen so far (including ones that later faulted).
    pub fn actions_taken(&self) -> u64 {
        self.state.actions_taken
    }

    /// Observations that updated the graph.
    pub fn updates(&self) -> u64 {
        self.state.updates
    }

    /// Observations flagged as faulted (not counted).
    pub fn faults(&self) -> u64 {
        self.state.faults
    }

    /// Whether the last observation found the learner habituated.
    pub fn habituated(&self) -> bool {
        self.state.habituated
    }

    /// The learner as a framed snapshot (kind [`SNAPSHOT_KIND`]).
    pub fn to_bytes(&self) -> Result<Vec<u8>, SnapshotError> {
        snapshot::encode(SNAPSHOT_KIND, self)
    }

    /// A learner from [`Learner::to_bytes`] output.
    pub fn from_bytes(bytes: &[u8]) -> Result<Learner, SnapshotError> {
        snapshot::decode::<LearnerData>(SNAPSHOT_KIND, bytes)?
            .into_learner()
            .map_err(|detail| SnapshotError::Corrupt { detail })
    }

    /// Checkpoints the learner to `path` atomically (see [`snapshot::write_atomic`]).
    pub fn save(&self, path: &Path) -> Result<(), SnapshotError> {
        snapshot::save(path, SNAPSHOT_KIND, self)
    }

    /// Loads a learner checkpoint written by [`Learner::save`].
    pub fn load(path: &Path) -> Result<Learner, SnapshotError> {
        Learner::from_bytes(&snapshot::read(path)?).map_err(|e| e.with_path(path))
    }
}

impl fmt::Debug for Learner {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Learner")
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

/// Learners are equal when their states are (the strategy is determined by its name).
impl PartialEq for Learner {
    fn eq(&self, other: &Self) -> bool {
        self.state == other.state
    }
}

impl Serialize for Learner {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.state.serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for Learner {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        LearnerData::deserialize(deserializer)?
            .into_learner()
            .map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream_rng};
    use proptest::prelude::*;

    fn config(f: impl FnOnce(&mut LearnerParams)) -> LearnerConfig {
        let mut p = LearnerParams::default();
        f(&mut p);
        p.validate().expect("valid parameters")
    }

    fn one_hot(n: usize, i: usize) -> Vec<f64> {
        let mut v = vec![0.0; n];
        v[i] = 1.0;
        v
    }

    /// Runs `learner` in a deterministic world (`next = (3 s + a + 1) % n`, perception certain)
    /// until it stops or `limit` cycles pass; returns the decisions.
    fn run_deterministic(learner: &mut Learner, n: usize, seed: u64, limit: u64) -> Vec<Decision> {
        let mut s = 0;
        let mut decisions = Vec::new();
        let first = learner.last_k().map_or(0, |k| k + 1);
        for k in first..first + limit {
            let mut rng = stream_rng(seed, Stream::Learner, k);
            let d = learner
                .observe(k, &one_hot(n, s), false, &mut rng)
                .expect("valid observation");
            let action = d.action;
            decisions.push(d);
            match action {
                Some(a) => s = (3 * s + a + 1) % n,
                None => break,
            }
        }
        decisions
    }

    #[test]
    fn deterministic_world_habituates_under_every_strategy_and_reading() {
        for threshold in [0.1, 1e-3, 1e-9] {
            for &strategy in strategy::STRATEGY_NAMES {
                for reading in Reading::ALL {
                    let c = config(|p| {
                        p.threshold = threshold;
                        p.reading = reading;
                    });
                    let mut learner = Learner::new(3, c, strategy).expect("learner");
                    let decisions = run_deterministic(&mut learner, 4, 1, 20_000);
                    let last = decisions.last().expect("decisions");
                    assert!(
                        last.habituated && last.action.is_none(),
                        "{strategy}/{reading}/{threshold}: not habituated after {} cycles, m1 {}",
                        decisions.len(),
                        last.m1
                    );
                    let atg = learner.atg();
                    for s in 0..4 {
                        for a in 0..3 {
                            assert!(atg.reward(s, a) < threshold);
                        }
                    }
                    assert_eq!(learner.actions_taken(), decisions.len() as u64 - 1);
                }
            }
        }
    }

    #[test]
    fn first_and_faulted_observations_do_not_update() {
        let mut learner = Learner::new(2, LearnerConfig::default(), "random").expect("learner");
        let mut rng = stream_rng(0, Stream::Learner, 0);
        let d = learner
            .observe(0, &[1.0], false, &mut rng)
            .expect("observe");
        assert!(!d.updated && d.action.is_some() && d.aspects == 1);
        assert_eq!(learner.atg().total(0, 0) + learner.atg().total(0, 1), 0.0);

        let d = learner
            .observe(1, &[0.0, 1.0], true, &mut rng)
            .expect("observe");
        assert!(!d.updated);
        assert_eq!(learner.faults(), 1);
        assert_eq!(learner.previous_belief(), Some(&[0.0, 1.0][..]));
        for a in 0..2 {
            assert_eq!(learner.atg().total(0, a), 0.0);
        }

        let action = d.action.expect("action");
        learner
            .observe(2, &[1.0, 0.0], false, &mut rng)
            .expect("observe");
        // Counted from the faulted cycle's belief (aspect 1) to aspect 0.
        assert_eq!(learner.atg().counts(1, action), &[1.0, 0.0]);
        assert_eq!(learner.updates(), 1);
        assert_eq!(learner.actions_taken(), 3);
    }

    #[test]
    fn budget_stops_the_learner_after_counting_the_last_action() {
        let c = config(|p| p.max_actions = Some(3));
        let mut learner = Learner::new(2, c, "im").expect("learner");
        let decisions = run_deterministic(&mut learner, 3, 0, 100);
        assert_eq!(decisions.len(), 4);
        let last = decisions.last().expect("decision");
        assert!(last.budget_exhausted && !last.habituated && last.action.is_none());
        assert!(last.updated);
        assert_eq!(learner.updates(), 3);
        // A cycle without an action is not counted as a transition.
        let mut rng = stream_rng(0, Stream::Learner, 9);
        let d = learner
            .observe(9, &[1.0, 0.0, 0.0], false, &mut rng)
            .expect("observe");
        assert!(!d.updated && d.budget_exhausted);
    }

    #[test]
    fn a_new_aspect_reactivates_a_habituated_learner() {
        let c = config(|p| p.threshold = 0.01);
        let mut learner = Learner::new(2, c, "im").expect("learner");
        let decisions = run_deterministic(&mut learner, 2, 3, 10_000);
        assert!(decisions.last().expect("decision").habituated);
        let k = learner.last_k().expect("observed") + 1;
        let mut rng = stream_rng(3, Stream::Learner, k);
        let d = learner
            .observe(k, &[0.0, 0.0, 1.0], false, &mut rng)
            .expect("observe");
        assert!(!d.habituated && d.action.is_some());
        assert_eq!((d.aspects, d.m1), (3, 1.0));
        assert_eq!(d.m2.max, 2.0);
    }

    #[test]
    fn bad_observations_are_rejected_without_changing_state() {
        let mut learner = Learner::new(2, LearnerConfig::default(), "im").expect("learner");
        let mut rng = stream_rng(0, Stream::Learner, 0);
        learner
            .observe(5, &[1.0], false, &mut rng)
            .expect("observe");
        let before = learner.to_bytes().expect("encode");
        assert_eq!(
            learner.observe(5, &[1.0], false, &mut rng),
            Err(ObserveError::StaleCycle { k: 5, last_k: 5 })
        );
        let err = learner
            .observe(6, &[0.5, f64::NAN], false, &mut rng)
            .expect_err("NaN");
        assert!(matches!(
            err,
            ObserveError::InvalidBelief { k: 6, index: 1, .. }
        ));
        assert!(err.to_string().contains("entry 1 is NaN"));
        assert!(learner.observe(6, &[-0.1], false, &mut rng).is_err());
        assert_eq!(learner.to_bytes().expect("encode"), before);
        assert_eq!(learner.last_k(), Some(5));
    }

    #[test]
    fn construction_errors() {
        assert_eq!(
            Learner::new(0, LearnerConfig::default(), "im").err(),
            Some(LearnerError::NoActions)
        );
        let err = Learner::new(2, LearnerConfig::default(), "lazy").expect_err("error");
        assert!(err.to_string().contains("`lazy`"));
    }

    #[test]
    fn params_validation_names_the_field() {
        type Spoil = fn(&mut LearnerParams);
        let cases: [(&str, Spoil); 10] = [
            ("window", |p| p.window = 0.0),
            ("window", |p| p.window = f64::NAN),
            ("initial_reward", |p| p.initial_reward = -1.0),
            ("threshold", |p| p.threshold = 0.0),
            ("threshold", |p| p.threshold = f64::INFINITY),
            ("max_actions", |p| p.max_actions = Some(0)),
            ("weight_floor", |p| p.weight_floor = -0.1),
            ("weight_floor", |p| p.weight_floor = f64::NAN),
            ("belief_cut", |p| p.belief_cut = 0.5),
            ("belief_cut", |p| p.belief_cut = -0.01),
        ];
        for (field, spoil) in cases {
            let mut p = LearnerParams::default();
            spoil(&mut p);
            let err = p.validate().expect_err("invalid");
            assert_eq!(err.field, field);
            let msg = err.to_string();
            assert!(
                msg.contains(&format!("`{field}`")) && msg.contains("expected"),
                "{msg}"
            );
        }
        let err = LearnerParams {
            window: -2.5,
            ..LearnerParams::default()
        }
        .validate()
        .expect_err("invalid");
        assert_eq!(
            err.to_string(),
            "learner parameter `window` is -2.5: expected a finite number > 0"
        );
        let c = LearnerParams::default().validate().expect("defaults");
        assert_eq!(c, LearnerConfig::default());
        assert_eq!(
            (c.window(), c.threshold(), c.max_actions()),
            (20.0, 0.001, None)
        );
        assert_eq!(c.initial_exit(), InitialExit::Replace);
        assert_eq!((c.weight_floor(), c.belief_cut()), (0.001, 0.05));
        assert_eq!(c.strategy_options().weight_floor, 0.001);
    }

    /// The cut drops the Hough posterior's small tail and renormalizes to the original total;
    /// a cut of 0, or one that would drop everything, changes nothing.
    #[test]
    fn belief_cut_reads_small_entries_as_zero() {
        let cut = config(|p| p.belief_cut = 0.05);
        let b = [0.006, 0.988, 0.006];
        let out = cut.clean_belief(&b);
        assert_eq!(out[0], 0.0);
        assert_eq!(out[2], 0.0);
        assert!((out[1] - 1.0).abs() < 1e-12, "{out:?}");
        let split = [0.5, 0.46, 0.04];
        let out = cut.clean_belief(&split);
        assert!(
            (out.iter().sum::<f64>() - 1.0).abs() < 1e-12 && out[2] == 0.0,
            "{out:?}"
        );
        assert!((out[0] / out[1] - 0.5 / 0.46).abs() < 1e-12, "{out:?}");
        // A pending sighting's belief summing below 1 keeps its total.
        let low = [0.09, 0.002];
        let out = cut.clean_belief(&low);
        assert!((out[0] - 0.092).abs() < 1e-12 && out[1] == 0.0, "{out:?}");
        let tiny = [0.01, 0.02];
        assert_eq!(&*cut.clean_belief(&tiny), &tiny);
        let none = config(|p| p.belief_cut = 0.0);
        assert_eq!(&*none.clean_belief(&b), &b);
    }

    #[test]
    fn params_read_from_json_with_defaults_and_kebab_case() {
        let p: LearnerParams =
            serde_json::from_str(r#"{"reading": "literal", "max_actions": 50}"#).expect("json");
        assert_eq!(p.reading, Reading::Literal);
        assert_eq!(p.max_actions, Some(50));
        assert_eq!(p.window, 20.0);
        assert!(serde_json::from_str::<LearnerParams>(r#"{"windw": 3}"#).is_err());
        // A configuration read back is validated again.
        assert!(serde_json::from_str::<LearnerConfig>(r#"{"threshold": -1}"#).is_err());
    }

    #[test]
    fn snapshot_round_trip_is_exact_and_continues_identically() {
        for reading in Reading::ALL {
            let c = config(|p| p.reading = reading);
            let mut learner = Learner::new(3, c, "im").expect("learner");
            // Split beliefs so every part of the state is exercised.
            let mut rng_world = stream_rng(11, Stream::World, 0);
            let mut belief = |n: usize| -> Vec<f64> {
                let raw: Vec<f64> = (0..n).map(|_| strategy::unit_f64(&mut rng_world)).collect();
                let s: f64 = raw.iter().sum();
                raw.iter().map(|x| x / s).collect()
            };
            let beliefs: Vec<Vec<f64>> = (0..80).map(|i| belief(1 + (i / 10).min(4))).collect();
            let step = |l: &mut Learner, k: usize| {
                let mut rng = stream_rng(2, Stream::Learner, k as u64);
                l.observe(k as u64, &beliefs[k], k % 13 == 12, &mut rng)
                    .expect("observe")
            };
            for k in 0..40 {
                step(&mut learner, k);
            }
            let bytes = learner.to_bytes().expect("encode");
            let mut restored = Learner::from_bytes(&bytes).expect("decode");
            assert_eq!(restored, learner);
            assert_eq!(restored.to_bytes().expect("encode"), bytes);
            for k in 40..80 {
                assert_eq!(step(&mut restored, k), step(&mut learner, k));
            }
            assert_eq!(
                restored.to_bytes().expect("encode"),
                learner.to_bytes().expect("encode")
            );
        }
    }

    #[test]
    fn a_watching_learner_round_trips_while_it_relearns() {
        // Three aspects, action a leads to aspect a; from cycle 1500 action 1 leads to aspect 2.
        let c = config(|p| p.watch = true);
        let mut learner = Learner::new(3, c, "im").expect("learner");
        let one_hot = |s: usize| {
            let mut b = vec![0.0; 3];
            b[s] = 1.0;
            b
        };
        let outcome = |k: u64, a: usize| if k >= 1500 && a == 1 { 2 } else { a };
        let step = |l: &mut Learner, k: u64| {
            let belief = one_hot(l.last_action().map_or(0, |a| outcome(k, a)));
            let mut rng = stream_rng(5, Stream::Learner, k);
            l.observe(k, &belief, false, &mut rng).expect("observe")
        };
        let mut k = 0;
        while learner.watch().unwrap().reactivations() == 0 {
            step(&mut learner, k);
            k += 1;
            assert!(
                k < 20_000,
                "no re-activation: {:?} {:?}",
                learner.watch(),
                (0..3)
                    .map(|s| learner.atg().counts(s, 1).to_vec())
                    .collect::<Vec<_>>()
            );
        }
        assert!(learner.watch().unwrap().reactivated_at()[0] >= 1500);
        assert!(!learner.habituated());
        let bytes = learner.to_bytes().expect("encode");
        let mut restored = Learner::from_bytes(&bytes).expect("decode");
        assert_eq!(restored, learner);
        for k in k..k + 300 {
            assert_eq!(step(&mut restored, k), step(&mut learner, k));
        }
        assert_eq!(restored, learner);
        assert!(learner.habituated(), "re-habituated within 300 cycles");
        assert_eq!(learner.watch().unwrap().habituations(), 2);
        // Under `action` every row of action 1 was re-learned: those of aspects 0 and 2 now
        // lead to aspect 2; aspect 1 cannot be reached any more, so its row got its old state
        // back.
        for s in [0, 2] {
            assert_eq!(learner.atg().distribution(s, 1), one_hot(2), "row ({s}, 1)");
        }
        assert_eq!(learner.atg().distribution(1, 1), one_hot(1));
        assert_eq!(learner.watch().unwrap().restored_rows(), 1);
    }

    #[test]
    fn save_and_load_through_a_file() {
        let dir = std::env::temp_dir().join(format!("imsl-learner-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("learner.snap");
        let mut learner = Learner::new(2, LearnerConfig::default(), "greedy").expect("learner");
        run_deterministic(&mut learner, 3, 0, 25);
        learner.save(&path).expect("save");
        let loaded = Learner::load(&path).expect("load");
        assert_eq!(loaded, learner);
        assert_eq!(loaded.strategy_name(), "greedy");
        let err = Learner::load(&dir.join("missing.snap")).expect_err("missing");
        assert!(err.to_string().contains("missing.snap"));
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn inconsistent_snapshots_are_rejected() {
        let learner = Learner::new(2, LearnerConfig::default(), "im").expect("learner");
        let mut state = learner.state.clone();
        state.strategy = "nope".into();
        let bytes = snapshot::encode(SNAPSHOT_KIND, &state).expect("encode");
        let err = Learner::from_bytes(&bytes).expect_err("unknown strategy");
        assert!(err.to_string().contains("`nope`"), "{err}");

        let mut state = learner.state.clone();
        state.last_action = Some(7);
        let bytes = snapshot::encode(SNAPSHOT_KIND, &state).expect("encode");
        let err = Learner::from_bytes(&bytes).expect_err("bad action");
        assert!(err.to_string().contains("last action 7"), "{err}");

        let mut state = learner.state.clone();
        state.prev_belief = Some(vec![1.0, 0.0]);
        let bytes = snapshot::encode(SNAPSHOT_KIND, &state).expect("encode");
        let err = Learner::from_bytes(&bytes).expect_err("belief beyond the aspects");
        assert!(matches!(err, SnapshotError::Corrupt { .. }), "{err}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        #[test]
        fn observe_is_a_pure_function_of_state_inputs_and_rng(
            beliefs in proptest::collection::vec(proptest::collection::vec(0.0f64..1.0, 0..5), 1..30),
            faults in proptest::collection::vec(any::<bool>(), 30),
            seed in any::<u64>(),
        ) {
            let mut a = Learner::new(3, LearnerConfig::default(), "im").expect("learner");
            let mut b = Learner::new(3, LearnerConfig::default(), "im").expect("learner");
            for (k, belief) in beliefs.iter().enumerate() {
                let k = k as u64;
                let da = a.observe(k, belief, faults[k as usize], &mut stream_rng(seed, Stream::Learner, k));
                let db = b.observe(k, belief, faults[k as usize], &mut stream_rng(seed, Stream::Learner, k));
                prop_assert_eq!(da, db);
            }
            prop_assert_eq!(a.to_bytes().expect("encode"), b.to_bytes().expect("encode"));
        }
    }
}
