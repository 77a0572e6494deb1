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

/// The CSV text of a trace. A `--watch` run's trace (its rows carry [`TraceRow::watch`]) has
/// one more, last column, `watch`; every other trace is as before.
pub fn trace_csv(rows: &[TraceRow]) -> String {
    let watching = rows.first().is_some_and(|r| r.watch.is_some());
    let mut out = String::with_capacity(64 * (rows.len() + 1));
    out.push_str(TRACE_HEADER);
    if watching {
        out.push_str(",watch");
    }
    out.push('\n');
    for r in rows {
        let _ = write!(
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
        if watching {
            let _ = write!(out, ",{}", r.watch.unwrap_or_default());
        }
        out.push('\n');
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::monitor::WatchMark;

    fn row(k: u64, watch: Option<WatchMark>) -> TraceRow {
        TraceRow {
            k,
            action: 1,
            theta: -0.7,
            aspects: 2,
            m1: 0.5,
            m2_min: 0.25,
            m2_median: 0.5,
            m2_max: 1.0,
            tv_mean: f64::NAN,
            tv_max: f64::NAN,
            pose: -0.7,
            belief_argmax: 1,
            belief_max: 1.0,
            true_aspect: -1,
            fault: false,
            watch,
        }
    }

    #[test]
    fn only_a_watching_runs_trace_has_the_watch_column() {
        // A run without --watch: the contract's columns, as before.
        let plain = trace_csv(&[row(0, None), row(1, None)]);
        assert_eq!(
            plain,
            format!(
                "{TRACE_HEADER}\n0,1,-0.7,2,0.5,0.25,0.5,1,,,-0.7,1,1,-1,0\n1,1,-0.7,2,0.5,0.25,0.5,1,,,-0.7,1,1,-1,0\n"
            )
        );
        let marks = [
            WatchMark::default(),
            WatchMark {
                reactivated: true,
                ..WatchMark::default()
            },
            WatchMark {
                relearned: true,
                restored: true,
                habituated: true,
                ..WatchMark::default()
            },
        ];
        let rows: Vec<TraceRow> = (0..3).map(|k| row(k, Some(marks[k as usize]))).collect();
        let text = trace_csv(&rows);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], format!("{TRACE_HEADER},watch"));
        let last: Vec<&str> = lines[1..]
            .iter()
            .map(|l| l.rsplit(',').next().unwrap())
            .collect();
        assert_eq!(last, ["", "reactivated", "relearned+restored+habituated"]);
        assert!(lines.iter().all(|l| l.split(',').count() == 16));
    }
}
