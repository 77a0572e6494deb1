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
pub const STRATEGY_NAMES: &[&str] = &["im", "random", "greedy"];

/// Parameters of the strategies (validated with the learner's, see
/// [`crate::learner::LearnerParams`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StrategyOptions {
    /// The least weight [`Im`] gives an action (>= 0; 0 is Algorithm 2 as printed).
    pub weight_floor: f64,
}

/// A strategy name that is not one of [`STRATEGY_NAMES`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown strategy `{0}`: expected one of im, random, greedy")]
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
        let built = by_name("im", &StrategyOptions { weight_floor: 0.1 }).expect("im");
        assert_eq!(built.name(), "im");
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
        assert!(err.to_string().contains("im, random, greedy"));
    }
}
