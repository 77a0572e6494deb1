//! Writing a finished (or interrupted) run's outputs, shared by both modes.

use crate::report::monitor::{Monitor, TraceRow};
use crate::report::outputs::{Summary, write_json, write_text, write_trace};
use crate::report::plot::{PALETTE, Panel, Series, plot_panels};
use crate::run::config::Run;
use anyhow::{Context, Result};
use imsl_common::learner::Learner;
use imsl_common::perception::aspects::AspectBank;
use std::path::Path;

/// What a finished (or interrupted) run leaves behind, in either mode.
pub struct RunResult {
    pub monitor: Monitor,
    pub learner: Learner,
    pub bank: AspectBank,
}

/// Writes summary.json, trace.csv, atg.json, atg.dot and metrics.png under `out`.
pub fn write_outputs(
    out: &Path,
    run: &Run,
    monitor: &Monitor,
    learner: &Learner,
    bank: &AspectBank,
    restarts: u64,
) -> Result<Summary> {
    let actions = monitor.progress().actions;
    write_outputs_from(out, run, (monitor.rows(), actions), learner, bank, restarts)
}

/// [`write_outputs`] from a monitor's trace rows and action count (a copy of them, as a writer
/// thread holds).
pub fn write_outputs_from(
    out: &Path,
    run: &Run,
    (rows, actions): (&[TraceRow], u64),
    learner: &Learner,
    bank: &AspectBank,
    restarts: u64,
) -> Result<Summary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let last = rows.last();
    let summary = Summary {
        strategy: run.spec.strategy.clone(),
        world: run.world.name().to_string(),
        seed: run.spec.seed,
        threshold: run.learner.threshold(),
        mode: run.spec.mode.name().to_string(),
        actions,
        habituated: learner.habituated(),
        aspects: bank.len() as u32,
        m1: learner.atg().m1(),
        tv_mean: last.map(|r| r.tv_mean).filter(|v| v.is_finite()),
        tv_max: last.map(|r| r.tv_max).filter(|v| v.is_finite()),
        reading: run.learner.reading().to_string(),
        window: run.learner.window(),
        initial_exit: run.learner.initial_exit().to_string(),
        weight_floor: run.learner.weight_floor(),
        belief_cut: run.learner.belief_cut(),
        pending_belief: run.spec.aspects.pending_belief.to_string(),
        restarts,
        habituations: learner.watch().map(|w| w.habituations()),
        reactivations: learner.watch().map(|w| w.reactivations()),
        reactivated_at: learner.watch().map(|w| w.reactivated_at().to_vec()),
        swaps: Vec::new(),
    };
    write_json(&out.join("summary.json"), &summary)?;
    write_trace(&out.join("trace.csv"), rows)?;
    let thetas = run.world.actions();
    // An interrupted run may stop between aspect inference creating an aspect and the learner
    // seeing it: the exported graph covers every aspect the bank knows.
    let mut atg = learner.atg().clone();
    atg.ensure_aspects(bank.len());
    let geometry = (0..atg.n_aspects())
        .map(|i| bank.geometry_json(i).unwrap_or(serde_json::Value::Null))
        .collect();
    let export = atg
        .export(thetas, geometry)
        .context("exporting the graph")?;
    write_json(&out.join("atg.json"), &export)?;
    write_text(&out.join("atg.dot"), &atg.to_dot(thetas))?;
    plot_metrics(&out.join("metrics.png"), rows, run)?;
    Ok(summary)
}

/// The paper's Fig. 3 for one run: M1, and min/median/max M2, against actions (plus the model
/// error against ground truth where the world has it).
pub fn plot_metrics(path: &Path, rows: &[TraceRow], run: &Run) -> Result<()> {
    let line = |label: &str, colour, f: &dyn Fn(&TraceRow) -> f64| Series {
        label: label.to_string(),
        colour,
        points: rows
            .iter()
            .enumerate()
            .map(|(i, r)| ((i + 1) as f64, f(r)))
            .collect(),
    };
    let title = format!(
        "{} on {}, seed {}",
        run.spec.strategy,
        run.world.name(),
        run.spec.seed
    );
    let mut panels = vec![
        Panel {
            title: format!("M1 (largest residual reward): {title}"),
            x_label: "actions".into(),
            y_label: "M1".into(),
            log_y: true,
            series: vec![line("M1", PALETTE[0], &|r| r.m1)],
            hline: Some((run.learner.threshold(), "threshold".into())),
        },
        Panel {
            title: "M2 (residual reward per aspect): min, median, max".into(),
            x_label: "actions".into(),
            y_label: "M2".into(),
            log_y: true,
            series: vec![
                line("min", PALETTE[1], &|r| r.m2_min),
                line("median", PALETTE[0], &|r| r.m2_median),
                line("max", PALETTE[3], &|r| r.m2_max),
            ],
            hline: None,
        },
    ];
    if rows.iter().any(|r| r.tv_mean.is_finite()) {
        panels.push(Panel {
            title: "Model error: total-variation distance to the true Pr(s'|s,a)".into(),
            x_label: "actions".into(),
            y_label: "TV".into(),
            log_y: false,
            series: vec![
                line("mean over pairs", PALETTE[0], &|r| r.tv_mean),
                line("max over pairs", PALETTE[2], &|r| r.tv_max),
            ],
            hline: None,
        });
    }
    plot_panels(path, &panels)
}
