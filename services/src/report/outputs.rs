//! The files `imsl run --out DIR` writes: summary.json, trace.csv, atg.json, atg.dot and
//! metrics.png. Each file is written to a temporary name and renamed into place.

use crate::report::monitor::TraceRow;
use anyhow::{Context, Result};
use imsl_common::snapshot::write_atomic;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// The contents of `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub strategy: String,
    pub world: String,
    pub seed: u64,
    pub threshold: f64,
    pub mode: String,
    /// Actions taken.
    pub actions: u64,
    pub habituated: bool,
    /// Aspects discovered.
    pub aspects: u32,
    /// Final M1 (largest residual reward).
    pub m1: f64,
    /// Final model error against ground truth, where the world has it.
    pub tv_mean: Option<f64>,
    pub tv_max: Option<f64>,
    /// The reward reading of Algorithm 1, the smoothing window, how the initial reward leaves
    /// a row, and Algorithm 2's weight floor.
    pub reading: String,
    pub window: f64,
    pub initial_exit: String,
    pub weight_floor: f64,
    pub belief_cut: f64,
    /// How aspect inference published pending sightings.
    pub pending_belief: String,
    /// Restarts of crashed or killed services during the run.
    pub restarts: u64,
    /// `--watch` runs only: times the learner habituated, and the cycles at which the watch's
    /// test re-activated it (their count is `reactivations`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub habituations: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reactivations: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reactivated_at: Option<Vec<u64>>,
    /// Supervised runs whose drivers `imsl swap` replaced: each swap (absent without swaps).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub swaps: Vec<crate::run::swap::SwapRecord>,
}

/// Writes `value` as pretty JSON to `path`, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).context("encoding json")?;
    text.push('\n');
    write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

/// Formats a float for CSV: shortest round-trip form, empty for NaN.
fn num(x: f64) -> String {
    if x.is_nan() {
        String::new()
    } else {
        format!("{x}")
    }
}

/// The header of `trace.csv`.
pub const TRACE_HEADER: &str = "k,action,theta,aspects,m1,m2_min,m2_median,m2_max,tv_mean,tv_max,pose,belief_argmax,belief_max,true_aspect,fault";

/// The CSV text of a trace.
pub fn trace_csv(rows: &[TraceRow]) -> String {
    let mut out = String::with_capacity(64 * (rows.len() + 1));
    out.push_str(TRACE_HEADER);
    out.push('\n');
    for r in rows {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.k,
            r.action,
            num(r.theta),
            r.aspects,
            num(r.m1),
            num(r.m2_min),
            num(r.m2_median),
            num(r.m2_max),
            num(r.tv_mean),
            num(r.tv_max),
            num(r.pose),
            r.belief_argmax,
            num(r.belief_max),
            r.true_aspect,
            u8::from(r.fault)
        );
    }
    out
}

/// Writes `trace.csv`.
pub fn write_trace(path: &Path, rows: &[TraceRow]) -> Result<()> {
    write_atomic(path, trace_csv(rows).as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Writes a text file atomically.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}
