//! Exploration strategies: how the learner picks the next action from the graph and the current
//! belief (the paper's Algorithm 2 and the baselines it is compared with).
//!
//! A strategy only reads the [`Atg`] (counts, distributions, rewards), so stronger strategies
//! (predicted information gain, count bonuses, Thompson sampling) can be added here without
//! touching the graph: implement [`Strategy`], add a name to [`STRATEGY_NAMES`] and a case to
//! [`by_name`].
//!
//! Sampling is exact and deterministic: a strategy that samples draws exactly one `f64` in
//! `[0, 1)` with [`unit_f64`] (the top 53 bits of one `next_u64`) and walks the cumulative sum
//! of its weights with [`sample_index`], so the choice is a pure function of the weights and
//! that one draw.

use crate::atg::Atg;
use rand::Rng;

/// An exploration strategy.
pub trait Strategy: Send {
    /// The name [`by_name`] knows this strategy by.
    fn name(&self) -> &'static str;

    /// The next action (an index below `atg.n_actions()`, which must be at least 1), given the
    /// current belief over aspects (zero-padded or truncated to `atg.n_aspects()`).
    fn choose(&mut self, atg: &Atg, belief: &[f64], rng: &mut dyn Rng) -> usize;
}

/// The names [`by_name`] accepts.
pub const STRATEGY_NAMES: &[&str] = &["im", "random", "greedy", "pig", "count", "lookahead"];

/// The Dirichlet prior (pseudo-count per known aspect) of [`Pig`]'s and [`Lookahead`]'s
/// estimate of a row: the Laplace estimator.
pub const DIRICHLET_ALPHA: f64 = 1.0;
/// The weight of [`Count`]'s visit bonus `beta / sqrt(N + 1)`.
pub const COUNT_BETA: f64 = 1.0;
/// [`Lookahead`]'s default planning horizon (steps).
pub const DEFAULT_HORIZON: u32 = 3;
/// Most steps [`Lookahead`] may plan.
pub const MAX_HORIZON: u32 = 50;

/// Parameters of the strategies (validated with the learner's, see
/// [`crate::learner::LearnerParams`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StrategyOptions {
    /// The least weight [`Im`] gives an action (>= 0; 0 is Algorithm 2 as printed).
    pub weight_floor: f64,
    /// [`Lookahead`]'s planning horizon, in `1..=MAX_HORIZON` steps.
    pub horizon: u32,
}

impl Default for StrategyOptions {
    fn default() -> Self {
        StrategyOptions {
            weight_floor: 0.0,
            horizon: DEFAULT_HORIZON,
        }
    }
}

/// A strategy name that is not one of [`STRATEGY_NAMES`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown strategy `{0}`: expected one of im, random, greedy, pig, count, lookahead")]
pub struct UnknownStrategy(pub String);

/// The strategy called `name`, with `options`.
pub fn by_name(
    name: &str,
    options: &StrategyOptions,
) -> Result<Box<dyn Strategy>, UnknownStrategy> {
    match name {
        "im" => Ok(Box::new(Im {
            weight_floor: options.weight_floor,
        })),
        "random" => Ok(Box::new(Random)),
        "greedy" => Ok(Box::new(Greedy)),
        "pig" => Ok(Box::new(Pig)),
        "count" => Ok(Box::new(Count)),
        "lookahead" => Ok(Box::new(Lookahead {
            horizon: options.horizon.clamp(1, MAX_HORIZON),
        })),
        _ => Err(UnknownStrategy(name.to_string())),
    }
}

/// One uniform draw in `[0, 1)`: the top 53 bits of `rng.next_u64()` times `2^-53`.
pub fn unit_f64(rng: &mut dyn Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The index that the draw `u` in `[0, 1)` selects from non-negative `weights`.
///
/// With `total` the sum of the weights in index order, this is the first index whose
/// cumulative sum exceeds `u * total`; rounding that would run past the end falls back to the
/// last index with a positive weight, so a zero weight is never selected. All-zero (or empty)
/// weights select uniformly: `floor(u * n)`, clamped to `n - 1` (0 for empty weights).
pub fn sample_index(weights: &[f64], u: f64) -> usize {
    let total: f64 = weights.iter().sum();
    if total > 0.0 {
        let target = u * total;
        let mut cumulative = 0.0;
        let mut last_positive = 0;
        for (j, &w) in weights.iter().enumerate() {
            cumulative += w;
            if w > 0.0 {
                if target < cumulative {
                    return j;
                }
                last_positive = j;
            }
        }
        last_positive
    } else {
        uniform_index(weights.len(), u)
    }
}

/// `floor(u * n)` clamped to `n - 1` (0 when `n` is 0).
fn uniform_index(n: usize, u: f64) -> usize {
    ((u * n as f64) as usize).min(n.saturating_sub(1))
}

/// Algorithm 2's weight of every action: `sum_i belief[i] * R(s_i, a_j)` (summed in aspect
/// order), over the aspects the graph and the belief share.
pub fn weighted_rewards(atg: &Atg, belief: &[f64]) -> Vec<f64> {
    let n = atg.n_aspects().min(belief.len());
    (0..atg.n_actions())
        .map(|a| (0..n).map(|s| belief[s] * atg.reward(s, a)).sum())
        .collect()
}

/// Intrinsic motivation (Algorithm 2): samples an action with probability proportional to its
/// belief-weighted reward, raised to at least `weight_floor`; uniform when every weight is zero.
/// One draw per choice.
///
/// As printed (`weight_floor` 0), an action whose rows in the current belief have reward
/// exactly zero (fully learned deterministic rows, with certain beliefs) is never chosen, so the
/// learner can circle among the few actions that still carry reward while a row of another
/// aspect, reachable only through a zero-weight action, holds M1 above the threshold for ever
/// (the zero-weight trap). A floor keeps every action possible: with every weight at its floor
/// the choice is uniform, and actions whose reward exceeds the floor keep their proportions.
#[derive(Clone, Copy, Debug, Default)]
pub struct Im {
    pub weight_floor: f64,
}

impl Im {
    /// Algorithm 2's weights raised to the floor.
    pub fn weights(&self, atg: &Atg, belief: &[f64]) -> Vec<f64> {
        let mut w = weighted_rewards(atg, belief);
        if self.weight_floor > 0.0 {
            w.iter_mut().for_each(|x| *x = x.max(self.weight_floor));
        }
        w
    }
}

impl Strategy for Im {
    fn name(&self) -> &'static str {
        "im"
    }

    fn choose(&mut self, atg: &Atg, belief: &[f64], rng: &mut dyn Rng) -> usize {
        sample_index(&self.weights(atg, belief), unit_f64(rng))
    }
}

/// The baseline: a uniformly random action. One draw per choice.
#[derive(Clone, Copy, Debug, Default)]
pub struct Random;

impl Strategy for Random {
    fn name(&self) -> &'static str {
        "random"
    }

    fn choose(&mut self, atg: &Atg, _belief: &[f64], rng: &mut dyn Rng) -> usize {
        uniform_index(atg.n_actions(), unit_f64(rng))
    }
}

/// The greedy variant of Algorithm 2: the action with the largest belief-weighted reward
/// (lowest index on ties). Draws nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Greedy;

impl Strategy for Greedy {
    fn name(&self) -> &'static str {
        "greedy"
    }

    fn choose(&mut self, atg: &Atg, belief: &[f64], _rng: &mut dyn Rng) -> usize {
        let weights = weighted_rewards(atg, belief);
        let mut best = 0;
        for (j, &w) in weights.iter().enumerate() {
            if w > weights[best] {
                best = j;
            }
        }
        best
    }
}

/// The index of the largest of `scores`, ties (within `1e-12` of the largest, relatively)
/// broken uniformly by the draw `u`: the `floor(u * m)`-th of the `m` tied indices.
pub fn argmax_ties(scores: &[f64], u: f64) -> usize {
    let best = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let tol = 1e-12 * best.abs().max(f64::MIN_POSITIVE);
    let tied: Vec<usize> = (0..scores.len())
        .filter(|&j| scores[j] >= best - tol)
        .collect();
    tied.get(uniform_index(tied.len(), u)).copied().unwrap_or(0)
}

/// The predicted information gain of one more (unit) sample of row `(s, a)` (Little and
/// Sommer 2013): with `theta` the row's Dirichlet estimate `(c + alpha) / (N + n alpha)` over
/// the `n` known aspects, and `theta^{+t}` the estimate after one more outcome `t`,
/// `PIG = sum_t theta_t KL(theta^{+t} || theta)`. It falls like `(n - 1) / (2 N)` as a row
/// fills, whatever its outcomes, so it prefers the least-sampled rows.
pub fn predicted_information_gain(atg: &Atg, s: usize, a: usize) -> f64 {
    let counts = atg.counts(s, a);
    let n = counts.len() as f64;
    let total = atg.total(s, a) + n * DIRICHLET_ALPHA;
    // KL(theta^{+t} || theta): every outcome but t scales by total / (total + 1); t's becomes
    // (c_t + alpha + 1) / (total + 1).
    let shrink = total / (total + 1.0);
    let mut gain = 0.0;
    for (t, &ct) in counts.iter().enumerate() {
        let theta_t = (ct + DIRICHLET_ALPHA) / total;
        let mut kl = 0.0;
        for (u, &cu) in counts.iter().enumerate() {
            let theta_u = (cu + DIRICHLET_ALPHA) / total;
            let after = if u == t {
                (cu + DIRICHLET_ALPHA + 1.0) / (total + 1.0)
            } else {
                theta_u * shrink
            };
            kl += after * crate::math::ln(after / theta_u);
        }
        gain += theta_t * kl;
    }
    gain
}

/// Every action's belief-weighted predicted information gain, over the aspects the graph and
/// the belief share.
pub fn weighted_information_gain(atg: &Atg, belief: &[f64]) -> Vec<f64> {
    let n = atg.n_aspects().min(belief.len());
    (0..atg.n_actions())
        .map(|a| {
            (0..n)
                .filter(|&s| belief[s] > 0.0)
                .map(|s| belief[s] * predicted_information_gain(atg, s, a))
                .sum()
        })
        .collect()
}

/// Predicted information gain (Little and Sommer 2013): the action whose rows, weighted by the
/// belief, gain the most information from one more sample ([`predicted_information_gain`]);
/// ties broken by one draw. A graph without aspects gives every action the same gain.
#[derive(Clone, Copy, Debug, Default)]
pub struct Pig;

impl Strategy for Pig {
    fn name(&self) -> &'static str {
        "pig"
    }

    fn choose(&mut self, atg: &Atg, belief: &[f64], rng: &mut dyn Rng) -> usize {
        argmax_ties(&weighted_information_gain(atg, belief), unit_f64(rng))
    }
}

/// A visit-count bonus (UCB-style): the action maximizing Algorithm 2's belief-weighted
/// reward plus `COUNT_BETA / sqrt(N_a + 1)`, with `N_a = sum_s belief[s] total(s, a)` the
/// belief-weighted visits of the action's rows; ties broken by one draw.
#[derive(Clone, Copy, Debug, Default)]
pub struct Count;

impl Count {
    /// Every action's score.
    pub fn scores(atg: &Atg, belief: &[f64]) -> Vec<f64> {
        let n = atg.n_aspects().min(belief.len());
        weighted_rewards(atg, belief)
            .into_iter()
            .enumerate()
            .map(|(a, r)| {
                let visits: f64 = (0..n).map(|s| belief[s] * atg.total(s, a)).sum();
                r + COUNT_BETA / (visits + 1.0).sqrt()
            })
            .collect()
    }
}

impl Strategy for Count {
    fn name(&self) -> &'static str {
        "count"
    }

    fn choose(&mut self, atg: &Atg, belief: &[f64], rng: &mut dyn Rng) -> usize {
        argmax_ties(&Count::scores(atg, belief), unit_f64(rng))
    }
}

/// Plans `horizon` steps on the learned model: finite-horizon value iteration over the ATG with
/// the predicted information gain of a row as its immediate value and the row's estimated
/// `Pr(s'|s,a)` ([`Atg::distribution`]; uniform for an unvisited row) as its dynamics,
/// `Q_h(s, a) = PIG(s, a) + sum_t Pr(t|s,a) V_{h-1}(t)`, `V_h(s) = max_a Q_h(s, a)`,
/// `V_0 = 0`; the action maximizing `sum_s belief[s] Q_H(s, a)`, ties broken by one draw. So
/// it turns towards poorly known rows that are several actions away, which a one-step
/// strategy does not see (the paper's Section IV-B). With horizon 1 it is [`Pig`].
#[derive(Clone, Copy, Debug)]
pub struct Lookahead {
    pub horizon: u32,
}

impl Lookahead {
    /// `Q_H(s, a)`, `[s][a]`.
    pub fn q_values(&self, atg: &Atg) -> Vec<Vec<f64>> {
        let (n, na) = (atg.n_aspects(), atg.n_actions());
        let gain: Vec<Vec<f64>> = (0..n)
            .map(|s| {
                (0..na)
                    .map(|a| predicted_information_gain(atg, s, a))
                    .collect()
            })
            .collect();
        let dist: Vec<Vec<Vec<f64>>> = (0..n)
            .map(|s| (0..na).map(|a| atg.distribution(s, a)).collect())
            .collect();
        let mut v = vec![0.0; n];
        let mut q = gain.clone();
        for _ in 0..self.horizon {
            q = (0..n)
                .map(|s| {
                    (0..na)
                        .map(|a| {
                            let future: f64 = dist[s][a].iter().zip(&v).map(|(p, vt)| p * vt).sum();
                            gain[s][a] + future
                        })
                        .collect()
                })
                .collect();
            v = q
                .iter()
                .map(|row| row.iter().copied().fold(f64::NEG_INFINITY, f64::max))
                .collect();
        }
        q
    }
}

impl Strategy for Lookahead {
    fn name(&self) -> &'static str {
        "lookahead"
    }

    fn choose(&mut self, atg: &Atg, belief: &[f64], rng: &mut dyn Rng) -> usize {
        let q = self.q_values(atg);
        let n = atg.n_aspects().min(belief.len());
        let scores: Vec<f64> = (0..atg.n_actions())
            .map(|a| (0..n).map(|s| belief[s] * q[s][a]).sum())
            .collect();
        argmax_ties(&scores, unit_f64(rng))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::LearnerParams;
    use crate::rng::{Stream, stream_rng};

    /// Window 10 with the initial reward holding the whole window (`R = (10 - n) / 10` after
    /// `n` one-hot visits of a self-transition), beliefs as they come.
    fn window_exit() -> crate::learner::LearnerConfig {
        LearnerParams {
            window: 10.0,
            initial_exit: crate::atg::InitialExit::Window,
            belief_cut: 0.0,
            ..LearnerParams::default()
        }
        .validate()
        .expect("valid parameters")
    }

    /// One aspect, `visits[a]` one-hot self-transitions under action `a`, window 10: the
    /// entropy never changes, so `R(0, a) = (10 - visits[a]) / 10` for `visits[a] <= 10`.
    fn graph(visits: &[usize]) -> Atg {
        let config = window_exit();
        let mut atg = Atg::new(visits.len(), &config);
        atg.ensure_aspects(1);
        for (a, &n) in visits.iter().enumerate() {
            for _ in 0..n {
                atg.update(&[1.0], a, &[1.0]);
            }
        }
        atg
    }

    /// Pearson's chi-square statistic of `counts` against probabilities `p` (all positive).
    fn chi_square(counts: &[usize], p: &[f64]) -> f64 {
        let n: usize = counts.iter().sum();
        counts
            .iter()
            .zip(p)
            .map(|(&c, &p)| {
                let e = p * n as f64;
                (c as f64 - e).powi(2) / e
            })
            .sum()
    }

    fn frequencies(strategy: &mut dyn Strategy, atg: &Atg, belief: &[f64], n: usize) -> Vec<usize> {
        let mut rng = stream_rng(42, Stream::Learner, 0);
        let mut counts = vec![0; atg.n_actions()];
        for _ in 0..n {
            counts[strategy.choose(atg, belief, &mut rng)] += 1;
        }
        counts
    }

    #[test]
    fn im_samples_in_proportion_to_its_weights() {
        // Weights 1.0, 0.9, 0.8, 0.7, 0.6 and 0 (action 5 fully habituated).
        let atg = graph(&[0, 1, 2, 3, 4, 10]);
        let w = weighted_rewards(&atg, &[1.0]);
        assert!((w[3] - 0.7).abs() < 1e-12);
        assert_eq!(w[5], 0.0);
        let counts = frequencies(&mut Im::default(), &atg, &[1.0], 20_000);
        assert_eq!(counts[5], 0, "a zero weight is never sampled");
        let total: f64 = w.iter().sum();
        let p: Vec<f64> = w[..5].iter().map(|x| x / total).collect();
        // 4 degrees of freedom: the 0.999 quantile of chi-square is 18.467.
        let x2 = chi_square(&counts[..5], &p);
        assert!(x2 < 18.467, "chi-square {x2}, counts {counts:?}");
    }

    #[test]
    fn im_with_zero_weights_and_random_are_uniform() {
        let atg = graph(&[10, 10, 10, 10]);
        assert!(weighted_rewards(&atg, &[1.0]).iter().all(|&w| w == 0.0));
        // 3 degrees of freedom: the 0.999 quantile is 16.266.
        for strategy in [&mut Im::default() as &mut dyn Strategy, &mut Random] {
            let counts = frequencies(strategy, &atg, &[1.0], 8_000);
            let x2 = chi_square(&counts, &[0.25; 4]);
            assert!(
                x2 < 16.266,
                "{}: chi-square {x2}, counts {counts:?}",
                strategy.name()
            );
        }
    }

    #[test]
    fn greedy_takes_the_largest_weight_lowest_index_on_ties() {
        let atg = graph(&[3, 1, 1, 2]);
        let mut rng = stream_rng(0, Stream::Learner, 0);
        assert_eq!(Greedy.choose(&atg, &[1.0], &mut rng), 1);
        let atg = graph(&[10, 10]);
        assert_eq!(Greedy.choose(&atg, &[1.0], &mut rng), 0);
    }

    #[test]
    fn weights_are_belief_weighted_rewards() {
        let config = window_exit();
        let mut atg = Atg::new(2, &config);
        atg.ensure_aspects(2);
        // Visit (0, 0) five times: R(0, 0) = 0.5; everything else stays 1.
        for _ in 0..5 {
            atg.update(&[1.0, 0.0], 0, &[1.0, 0.0]);
        }
        let w = weighted_rewards(&atg, &[0.25, 0.75]);
        assert!((w[0] - (0.25 * 0.5 + 0.75)).abs() < 1e-12);
        assert!((w[1] - 1.0).abs() < 1e-12);
        // A belief longer than the graph is truncated, a shorter one zero-padded.
        assert_eq!(weighted_rewards(&atg, &[0.0, 0.0, 5.0]), vec![0.0, 0.0]);
        assert!((weighted_rewards(&atg, &[1.0])[0] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn sample_index_walks_the_cumulative_sum() {
        let w = [1.0, 0.0, 3.0];
        assert_eq!(sample_index(&w, 0.0), 0);
        assert_eq!(sample_index(&w, 0.2499), 0);
        assert_eq!(sample_index(&w, 0.25), 2);
        assert_eq!(sample_index(&w, 1.0 - f64::EPSILON / 2.0), 2);
        // Rounding past the end falls back to the last positive weight.
        assert_eq!(sample_index(&[1.0, 2.0, 0.0], 1.0), 1);
        assert_eq!(sample_index(&[0.0, 0.0, 0.0, 0.0], 0.5), 2);
        assert_eq!(sample_index(&[0.0, 0.0], 0.999), 1);
        assert_eq!(sample_index(&[], 0.5), 0);
    }

    #[test]
    fn unit_draws_are_in_range_and_use_one_word() {
        let mut a = stream_rng(5, Stream::Learner, 9);
        let mut b = stream_rng(5, Stream::Learner, 9);
        for _ in 0..1000 {
            let u = unit_f64(&mut a);
            assert!((0.0..1.0).contains(&u));
            assert_eq!(u, (b.next_u64() >> 11) as f64 / 9_007_199_254_740_992.0);
        }
    }

    /// The zero-weight trap and its remedy: as printed, a learned action is never chosen
    /// again; with a floor it is chosen at the floor's share, and actions above the floor keep
    /// their proportions.
    #[test]
    fn a_weight_floor_keeps_every_action_possible() {
        let atg = graph(&[3, 10, 10, 10]);
        let printed = Im::default();
        assert_eq!(
            printed.weights(&atg, &[1.0]),
            weighted_rewards(&atg, &[1.0])
        );
        let counts = frequencies(&mut Im::default(), &atg, &[1.0], 4_000);
        assert_eq!(
            &counts[1..],
            &[0, 0, 0],
            "the learned actions are trapped at 0"
        );
        let mut floored = Im { weight_floor: 0.1 };
        let w = floored.weights(&atg, &[1.0]);
        assert!(
            (w[0] - 0.7).abs() < 1e-12 && w[1..].iter().all(|&x| x == 0.1),
            "{w:?}"
        );
        let counts = frequencies(&mut floored, &atg, &[1.0], 20_000);
        let x2 = chi_square(&counts, &[0.7, 0.1, 0.1, 0.1]);
        assert!(x2 < 16.266, "chi-square {x2} for {counts:?}");
        let built = by_name(
            "im",
            &StrategyOptions {
                weight_floor: 0.1,
                ..StrategyOptions::default()
            },
        )
        .expect("im");
        assert_eq!(built.name(), "im");
    }

    /// A graph over `n` aspects with `rows[(s, a, t)] = c`: `c` one-hot transitions from `s`
    /// under `a` to `t`.
    fn counted(n: usize, n_actions: usize, rows: &[(usize, usize, usize, usize)]) -> Atg {
        let mut atg = Atg::new(n_actions, &window_exit());
        atg.ensure_aspects(n);
        let one_hot = |i: usize| {
            (0..n)
                .map(|j| f64::from(u8::from(i == j)))
                .collect::<Vec<_>>()
        };
        for &(s, a, t, c) in rows {
            for _ in 0..c {
                atg.update(&one_hot(s), a, &one_hot(t));
            }
        }
        atg
    }

    #[test]
    fn predicted_information_gain_is_the_expected_kl_of_one_more_sample() {
        // Two aspects, no counts: theta = (1/2, 1/2); one more outcome gives (2/3, 1/3), so
        // PIG = KL((2/3, 1/3) || (1/2, 1/2)) = 2/3 ln(4/3) + 1/3 ln(2/3).
        let atg = counted(2, 3, &[(0, 1, 0, 4), (0, 2, 1, 4), (0, 2, 0, 4)]);
        let want = 2.0 / 3.0 * (4.0f64 / 3.0).ln() + 1.0 / 3.0 * (2.0f64 / 3.0).ln();
        assert!((predicted_information_gain(&atg, 0, 0) - want).abs() < 1e-12);
        // Four one-hot counts: theta = (5/6, 1/6); by hand over both outcomes.
        let kl = |p: [f64; 2], q: [f64; 2]| p[0] * (p[0] / q[0]).ln() + p[1] * (p[1] / q[1]).ln();
        let th = [5.0 / 6.0, 1.0 / 6.0];
        let want = th[0] * kl([6.0 / 7.0, 1.0 / 7.0], th) + th[1] * kl([5.0 / 7.0, 2.0 / 7.0], th);
        assert!((predicted_information_gain(&atg, 0, 1) - want).abs() < 1e-12);
        // More samples, less gain; a split row of 8 gains less than a one-hot row of 4.
        let g: Vec<f64> = (0..3)
            .map(|a| predicted_information_gain(&atg, 0, a))
            .collect();
        assert!(g[0] > g[1] && g[1] > g[2], "{g:?}");
    }

    #[test]
    fn pig_takes_the_least_known_rows_under_the_belief() {
        let atg = counted(
            2,
            3,
            &[(0, 0, 0, 9), (0, 1, 0, 2), (0, 2, 1, 5), (1, 1, 1, 9)],
        );
        let mut rng = stream_rng(1, Stream::Learner, 0);
        assert_eq!(Pig.choose(&atg, &[1.0, 0.0], &mut rng), 1);
        // In aspect 1 only action 1 has been tried: actions 0 and 2 tie, broken by the draw.
        let picks: std::collections::BTreeSet<usize> = (0..64)
            .map(|_| Pig.choose(&atg, &[0.0, 1.0], &mut rng))
            .collect();
        assert_eq!(picks, [0, 2].into_iter().collect());
        // The belief weights the rows: half in each aspect prefers action 2 (5 + 0 samples)
        // over action 1 (2 + 9).
        let w = weighted_information_gain(&atg, &[0.5, 0.5]);
        assert!(w[2] > w[1] && w[2] > w[0], "{w:?}");
    }

    #[test]
    fn count_adds_a_visit_bonus_to_the_reward() {
        // One aspect, window 10: rewards (1, 0.6, 0) after 0, 4 and 10 visits.
        let atg = graph(&[0, 4, 10]);
        let s = Count::scores(&atg, &[1.0]);
        let want = [1.0 + 1.0, 0.6 + 1.0 / 5f64.sqrt(), 1.0 / 11f64.sqrt()];
        for (got, want) in s.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{s:?}");
        }
        let mut rng = stream_rng(2, Stream::Learner, 0);
        assert_eq!(Count.choose(&atg, &[1.0], &mut rng), 0);
        // Fully learned rows with zero reward: the bonus alone picks the least visited.
        let atg = graph(&[10, 12, 30]);
        assert_eq!(Count.choose(&atg, &[1.0], &mut rng), 0);
    }

    /// Aspect 0's action 0 leads (20 times seen) to aspect 1, whose rows are untried; its
    /// action 1 returns to aspect 0 (10 times seen). One step ahead, action 1's less-known row
    /// wins; planning two steps, action 0 leads to the unknown rows.
    #[test]
    fn lookahead_plans_towards_unknown_rows_out_of_one_steps_sight() {
        let atg = counted(
            3,
            2,
            &[(0, 0, 1, 20), (0, 1, 0, 10), (2, 0, 2, 50), (2, 1, 2, 50)],
        );
        let b = [1.0, 0.0, 0.0];
        let mut rng = stream_rng(3, Stream::Learner, 0);
        assert_eq!(Pig.choose(&atg, &b, &mut rng), 1);
        assert_eq!(Lookahead { horizon: 1 }.choose(&atg, &b, &mut rng), 1);
        for horizon in [2, 3, 10] {
            assert_eq!(
                Lookahead { horizon }.choose(&atg, &b, &mut rng),
                0,
                "H {horizon}"
            );
        }
        // Horizon 1 is one step of predicted information gain.
        let q = Lookahead { horizon: 1 }.q_values(&atg);
        for (a, &qa) in q[0].iter().enumerate() {
            assert_eq!(qa, predicted_information_gain(&atg, 0, a));
        }
        let built = by_name(
            "lookahead",
            &StrategyOptions {
                horizon: 7,
                ..StrategyOptions::default()
            },
        )
        .unwrap();
        assert_eq!(built.name(), "lookahead");
    }

    /// Every strategy is a pure function of (graph, belief, draws): the same stream gives the
    /// same choices, each choice uses at most one word of the stream (so the learner stream
    /// of the next decision is untouched), and an empty graph gives a valid action.
    #[test]
    fn every_strategy_is_deterministic_and_draws_at_most_one_word() {
        let atg = counted(
            3,
            4,
            &[(0, 0, 1, 3), (1, 2, 0, 2), (0, 3, 2, 1), (2, 1, 2, 4)],
        );
        let empty = Atg::new(4, &window_exit());
        for &name in STRATEGY_NAMES {
            let mut a = by_name(name, &StrategyOptions::default()).unwrap();
            let mut b = by_name(name, &StrategyOptions::default()).unwrap();
            let mut ra = stream_rng(7, Stream::Learner, 3);
            let mut rb = stream_rng(7, Stream::Learner, 3);
            let belief = [0.6, 0.3, 0.1];
            let xs: Vec<usize> = (0..20).map(|_| a.choose(&atg, &belief, &mut ra)).collect();
            let ys: Vec<usize> = (0..20).map(|_| b.choose(&atg, &belief, &mut rb)).collect();
            assert_eq!(xs, ys, "{name}");
            let mut one = stream_rng(7, Stream::Learner, 3);
            let _ = a.choose(&atg, &belief, &mut one);
            let mut skip = stream_rng(7, Stream::Learner, 3);
            let words = if name == "greedy" { 0 } else { 1 };
            for _ in 0..words {
                skip.next_u64();
            }
            assert_eq!(
                one.next_u64(),
                skip.next_u64(),
                "{name} draws {words} word(s)"
            );
            assert!(a.choose(&empty, &[], &mut ra) < 4, "{name}");
        }
    }

    #[test]
    fn strategies_by_name() {
        for &name in STRATEGY_NAMES {
            let options = StrategyOptions::default();
            assert_eq!(by_name(name, &options).expect("known").name(), name);
        }
        let err = by_name("curious", &StrategyOptions::default())
            .err()
            .expect("unknown");
        assert_eq!(err, UnknownStrategy("curious".into()));
        assert!(
            err.to_string()
                .contains("im, random, greedy, pig, count, lookahead")
        );
    }
}
