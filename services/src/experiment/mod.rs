//! `imsl experiment`: the paper's experiments (Table I and Fig. 3, Table II and Fig. 5, the
//! run-time comparison of Fig. 6), each one command running the real chain in-process, and the
//! statistics across seeds they share.

pub mod alpha;
pub mod config;
pub mod strategies;
pub mod table1;
pub mod table2;
pub mod timing;

pub use alpha::alpha;
pub use strategies::strategies;
pub use table1::table1;
pub use table2::table2;

use crate::report::monitor::TraceRow;
pub use crate::report::monitor::same_trace;
use crate::run::config::LoopArgs;
use crate::run::config::{Run, RunSpec};
use crate::run::mode::Mode;
use anyhow::{Context, Result};
use rayon::prelude::*;

/// The validated in-process runs of `experiment`, one per (strategy, seed) of `jobs`, each
/// named `<experiment>-<strategy>-<seed>`, with `common`'s parameters as `adjust` (given the
/// job's index) leaves them. Every configuration is checked before any run starts.
pub fn strategy_runs(
    experiment: &str,
    common: &LoopArgs,
    jobs: impl IntoIterator<Item = (String, u64)>,
    adjust: impl Fn(usize, &mut LoopArgs),
) -> Result<Vec<Run>> {
    jobs.into_iter()
        .enumerate()
        .map(|(i, (s, seed))| {
            let name = format!("{experiment}-{s}-{seed}");
            let mut c = common.clone();
            adjust(i, &mut c);
            RunSpec::from_args(&c, name, &s, seed, Mode::Inproc, "sim", "sim")?.validate()
        })
        .collect()
}

/// [`strategy_runs`] for every (strategy, seed) of `strategies` x `0..seeds`, strategies outer,
/// all with `common`'s parameters.
pub fn seed_runs(
    experiment: &str,
    common: &LoopArgs,
    strategies: &[&str],
    seeds: u64,
) -> Result<Vec<Run>> {
    let jobs = strategies
        .iter()
        .flat_map(|s| (0..seeds).map(move |seed| (s.to_string(), seed)));
    strategy_runs(experiment, common, jobs, |_, _| {})
}

/// Runs `each` over `runs` in parallel on rayon's current pool. The results come in the order
/// of `runs` whatever the scheduling; the first failed run (in that order) is the error, naming
/// its strategy and seed.
pub fn fan_out<T: Send>(runs: &[Run], each: impl Fn(&Run) -> Result<T> + Sync) -> Result<Vec<T>> {
    let results: Vec<Result<T>> = runs.par_iter().map(&each).collect();
    results
        .into_iter()
        .zip(runs)
        .map(|(r, run)| {
            r.with_context(|| format!("strategy {}, seed {}", run.spec.strategy, run.spec.seed))
        })
        .collect()
}

/// The median of `xs` (NaN when empty); sorts `xs`.
pub fn median(xs: &mut [f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    }
}

/// Actions taken before the first cycle whose M1 is below `threshold`: the length of the run
/// the learner would have stopped at that threshold. A run that stopped at that very threshold
/// (`habituated`) has no row for its final cycle, so its length counts. `None` if M1 never
/// dropped below the threshold.
pub fn actions_to_threshold(rows: &[TraceRow], threshold: f64, habituated: bool) -> Option<u64> {
    rows.iter()
        .position(|r| r.m1 < threshold)
        .map(|i| i as u64)
        .or(habituated.then_some(rows.len() as u64))
}

/// Minimum, median and maximum across runs of one value per action.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Band {
    /// Action counts `1..=n` (the x of every point).
    pub actions: Vec<f64>,
    pub min: Vec<f64>,
    pub median: Vec<f64>,
    pub max: Vec<f64>,
}

impl Band {
    /// Points `(actions, y)` of one of the three lines.
    pub fn points(&self, ys: &[f64]) -> Vec<(f64, f64)> {
        self.actions
            .iter()
            .copied()
            .zip(ys.iter().copied())
            .collect()
    }
}

/// The across-run band of `value` after each action, over the longest of `traces`.
///
/// A run that stopped earlier (habituated, or at its action cap) keeps its final value: its
/// model no longer changes. Non-finite values are left out of a point's statistics.
pub fn band(traces: &[&[TraceRow]], value: impl Fn(&TraceRow) -> f64) -> Band {
    let n = traces.iter().map(|t| t.len()).max().unwrap_or(0);
    let mut out = Band::default();
    let mut column = Vec::with_capacity(traces.len());
    for i in 0..n {
        column.clear();
        column.extend(
            traces
                .iter()
                .filter_map(|t| t.get(i).or(t.last()))
                .map(&value)
                .filter(|v| v.is_finite()),
        );
        out.actions.push((i + 1) as f64);
        out.min
            .push(column.iter().copied().fold(f64::INFINITY, f64::min));
        out.max
            .push(column.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        out.median.push(median(&mut column));
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A trace row with the given M1 (M2 statistics derived from it) and TV distance.
    pub(crate) fn row(k: u64, m1: f64, aspects: u32) -> TraceRow {
        TraceRow {
            k,
            action: 0,
            theta: 0.0,
            aspects,
            m1,
            m2_min: m1 / 4.0,
            m2_median: m1 / 2.0,
            m2_max: m1,
            tv_mean: k as f64,
            tv_max: k as f64,
            pose: 0.0,
            belief_argmax: 0,
            belief_max: 1.0,
            true_aspect: 0,
            fault: false,
            watch: None,
        }
    }

    pub(crate) fn trace(m1: &[f64]) -> Vec<TraceRow> {
        m1.iter()
            .enumerate()
            .map(|(k, m)| row(k as u64, *m, 1))
            .collect()
    }

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }

    #[test]
    fn threshold_is_reached_before_the_first_row_below_it() {
        let t = trace(&[1.0, 0.5, 0.05, 0.2, 0.01]);
        assert_eq!(actions_to_threshold(&t, 0.1, false), Some(2));
        assert_eq!(actions_to_threshold(&t, 0.02, false), Some(4));
        assert_eq!(actions_to_threshold(&t, 0.001, false), None);
        // The run stopped at 0.001 after its five actions.
        assert_eq!(actions_to_threshold(&t, 0.001, true), Some(5));
    }

    /// Shorter runs carry their last value; the band is taken over what is there.
    #[test]
    fn band_carries_finished_runs_forward() {
        let a = trace(&[1.0, 0.5, 0.25]);
        let b = trace(&[0.8]);
        let c = trace(&[0.6, 0.1]);
        let band = band(&[&a, &b, &c], |r| r.m1);
        assert_eq!(band.actions, vec![1.0, 2.0, 3.0]);
        assert_eq!(band.min, vec![0.6, 0.1, 0.1]);
        assert_eq!(band.median, vec![0.8, 0.5, 0.25]);
        assert_eq!(band.max, vec![1.0, 0.8, 0.8]);
        assert_eq!(band.points(&band.max)[2], (3.0, 0.8));
    }
}
