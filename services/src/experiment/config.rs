//! What each experiment is asked to do: plain types the experiments take (the command line's
//! clap types in `cli/` convert into them), so `experiment/` never imports the command line.

use super::timing::ComputeScope;
use crate::run::config::LoopArgs;
use std::path::PathBuf;

/// `imsl experiment table1`: Table I and Fig. 3 over strategies x seeds.
#[derive(Clone, Debug)]
pub struct Table1Config {
    pub common: LoopArgs,
    /// Number of seeds (0..N) per strategy.
    pub seeds: u64,
    /// Habituation thresholds the table counts the actions to.
    pub thresholds: Vec<f64>,
    pub strategies: Vec<String>,
    /// Run every other strategy for as many actions as random took with the same seed.
    pub same_actions: bool,
    /// Output folder for table1.csv and the plots.
    pub out: PathBuf,
}

/// `imsl experiment table2`: Table II and Fig. 5.
#[derive(Clone, Debug)]
pub struct Table2Config {
    pub common: LoopArgs,
    /// Number of seeds (0..N) per strategy.
    pub seeds: u64,
    /// Output folder for table2.csv and table2.png.
    pub out: PathBuf,
}

/// `imsl experiment strategies`: exploration strategies compared by model error.
#[derive(Clone, Debug)]
pub struct StrategiesConfig {
    pub common: LoopArgs,
    pub strategies: Vec<String>,
    /// Number of seeds (0..N) per strategy.
    pub seeds: u64,
    /// Runs at a time.
    pub jobs: usize,
    /// Output folder for strategies.csv and strategies.png.
    pub out: PathBuf,
}

/// `imsl experiment alpha`: Fig. 6.
#[derive(Clone, Debug)]
pub struct AlphaConfig {
    pub common: LoopArgs,
    /// Number of seeds (0..N); one timed run per strategy and seed.
    pub seeds: u64,
    /// The strategies timed: im and random (the crossover's pair) and any others.
    pub strategies: Vec<String>,
    /// Execution time of one action, milliseconds; `None`: the world actuator's default.
    pub execute_ms: Option<f64>,
    /// The alphas of the sweep, each in (0, 1].
    pub alphas: Vec<f64>,
    /// What counts as compute per decision.
    pub compute: ComputeScope,
    /// Runs at a time.
    pub jobs: usize,
    /// Output folder for alpha.csv, compute.csv and alpha.png.
    pub out: PathBuf,
}
