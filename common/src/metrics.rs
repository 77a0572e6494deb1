//! Metrics of the learning core: the paper's M2 summary (min, median, max over aspects), the
//! entropy of a weight vector, and the total-variation distance between two distributions.

use serde::{Deserialize, Serialize};

/// Minimum, median and maximum of the paper's metric M2 (the residual reward of each aspect,
/// summed over actions) over all known aspects.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct M2Stats {
    pub min: f64,
    pub median: f64,
    pub max: f64,
}

impl M2Stats {
    /// Summarizes `values`. The median of an even number of values is the mean of the middle
    /// two; an empty slice gives all zeros. Values are ordered by [`f64::total_cmp`], so the
    /// result does not depend on the input order.
    pub fn of(values: &[f64]) -> M2Stats {
        if values.is_empty() {
            return M2Stats::default();
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        M2Stats {
            min: sorted[0],
            median,
            max: sorted[n - 1],
        }
    }
}

/// Natural-log entropy of the distribution proportional to the non-negative `weights`.
///
/// The weights are normalized by their sum (added in index order); zero weights contribute
/// nothing, and an all-zero (or empty) vector has entropy 0. The result lies in `[0, ln n]` for
/// `n` weights, up to rounding at the upper end.
pub fn entropy(weights: &[f64]) -> f64 {
    let total: f64 = weights.iter().sum();
    entropy_with_total(weights, total)
}

/// [`entropy`] with the sum of `weights` already known (it must be their sum in index order).
pub(crate) fn entropy_with_total(weights: &[f64], total: f64) -> f64 {
    if total <= 0.0 {
        return 0.0;
    }
    let mut h = 0.0;
    for &w in weights {
        if w > 0.0 {
            // p <= 1 because a floating-point sum of non-negative terms is at least each term,
            // so every term -p ln p is non-negative.
            let p = w / total;
            h -= p * crate::math::ln(p);
        }
    }
    h
}

/// Total-variation distance `0.5 * sum |p_i - q_i|` between two distributions; the shorter
/// vector is padded with zeros.
pub fn tv_distance(p: &[f64], q: &[f64]) -> f64 {
    let n = p.len().max(q.len());
    let at = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(0.0);
    0.5 * (0..n).map(|i| (at(p, i) - at(q, i)).abs()).sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn m2_stats_of_odd_even_and_empty() {
        assert_eq!(
            M2Stats::of(&[3.0, 1.0, 2.0]),
            M2Stats {
                min: 1.0,
                median: 2.0,
                max: 3.0
            }
        );
        assert_eq!(
            M2Stats::of(&[4.0, 1.0, 3.0, 2.0]),
            M2Stats {
                min: 1.0,
                median: 2.5,
                max: 4.0
            }
        );
        assert_eq!(M2Stats::of(&[]), M2Stats::default());
        assert_eq!(
            M2Stats::of(&[0.5]),
            M2Stats {
                min: 0.5,
                median: 0.5,
                max: 0.5
            }
        );
    }

    #[test]
    fn entropy_of_known_distributions() {
        assert_eq!(entropy(&[]), 0.0);
        assert_eq!(entropy(&[0.0, 0.0]), 0.0);
        assert_eq!(entropy(&[5.0, 0.0]), 0.0);
        assert!((entropy(&[1.0, 1.0]) - 2f64.ln()).abs() < 1e-15);
        // Unnormalized weights give the entropy of the normalized distribution.
        let h = entropy(&[3.0, 1.0]);
        let expected = -(0.75 * 0.75f64.ln() + 0.25 * 0.25f64.ln());
        assert!((h - expected).abs() < 1e-15);
    }

    #[test]
    fn tv_distance_pads_with_zeros() {
        assert_eq!(tv_distance(&[1.0, 0.0], &[0.0, 1.0]), 1.0);
        assert_eq!(tv_distance(&[0.5, 0.5], &[0.5, 0.5]), 0.0);
        assert_eq!(tv_distance(&[1.0], &[0.5, 0.5]), 0.5);
        assert_eq!(tv_distance(&[], &[0.25, 0.75]), 0.5);
    }

    proptest! {
        #[test]
        fn entropy_is_within_bounds(w in proptest::collection::vec(0.0f64..10.0, 1..20)) {
            let h = entropy(&w);
            prop_assert!(h >= 0.0);
            prop_assert!(h <= (w.len() as f64).ln() + 1e-12);
        }

        #[test]
        fn tv_is_a_bounded_symmetric_distance(
            a in proptest::collection::vec(0.0f64..1.0, 1..10),
            b in proptest::collection::vec(0.0f64..1.0, 1..10),
        ) {
            let norm = |v: &[f64]| {
                let s: f64 = v.iter().sum();
                if s > 0.0 { v.iter().map(|x| x / s).collect() } else { v.to_vec() }
            };
            let (p, q): (Vec<f64>, Vec<f64>) = (norm(&a), norm(&b));
            let d = tv_distance(&p, &q);
            prop_assert!((0.0..=1.0 + 1e-12).contains(&d));
            prop_assert_eq!(d, tv_distance(&q, &p));
            prop_assert_eq!(tv_distance(&p, &p), 0.0);
        }
    }
}
