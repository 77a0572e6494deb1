//! `imsl experiment strategies`: exploration strategies compared by model error against ground
//! truth, each (strategy, seed) one timed run of the real chain in-process.
//!
//! Every run goes to `--max-actions` with a threshold that never stops it: the threshold only
//! decides when a run stops, never which action is taken (see `table1`), so the actions until
//! habituation at `--threshold` are read off the same trace as the actions until the model's
//! total-variation error from the truth falls to 0.1 (max over pairs) and 0.05 (mean), counted
//! only once the model has evidence for every true (aspect, action) pair. The
//! compute per decision is the learner stage's wall time (model update and the strategy's
//! choice; `ComputeScope::Decision`), median over the run's decisions, so a planner's cost
//! shows beside the others'.

use super::config::StrategiesConfig;
use super::timing::{ComputeScope, run_timed};
use crate::experiment::{actions_to_threshold, band, fan_out, median, strategy_runs};
use crate::report::monitor::TraceRow;
use crate::report::outputs::write_text;
use crate::report::plot::{PALETTE, Panel, Series, plot_panels};
use anyhow::{Result, bail};
use std::fmt::Write as _;

/// Largest TV (max over pairs) a model must reach for `to_max_tv`.
pub const MAX_TV: f64 = 0.1;
/// Largest TV (mean over pairs) a model must reach for `to_mean_tv`.
pub const MEAN_TV: f64 = 0.05;
/// Threshold that never stops a run.
const NEVER: f64 = f64::MIN_POSITIVE;

/// One (strategy, seed) run's figures.
#[derive(Clone, Debug, PartialEq)]
pub struct StrategyRow {
    pub strategy: String,
    pub seed: u64,
    /// Actions before the first cycle whose model has max TV <= [`MAX_TV`].
    pub to_max_tv: Option<u64>,
    /// Actions before the first cycle whose model has mean TV <= [`MEAN_TV`].
    pub to_mean_tv: Option<u64>,
    /// Actions until M1 fell below the threshold (the run's length had it stopped there).
    pub to_habituate: Option<u64>,
    /// Aspects found by the end of the run.
    pub aspects: u32,
    /// Median learner-stage wall time per decision, milliseconds.
    pub compute_ms: f64,
}

/// One finished run: its figures and its trace (for the plot).
pub struct StrategyRun {
    pub row: StrategyRow,
    pub trace: Vec<TraceRow>,
    /// Per row, the fraction of the true pairs the model had evidence for.
    pub coverage: Vec<f64>,
}

/// Actions before the first row whose model has evidence for every true pair (full coverage)
/// and `value <= limit`. The trace's TV is over the pairs the model has data for, so
/// without the coverage a model that has seen one transition would count as exact.
pub fn actions_to_tv(
    rows: &[TraceRow],
    coverage: &[f64],
    value: impl Fn(&TraceRow) -> f64,
    limit: f64,
) -> Option<u64> {
    rows.iter()
        .zip(coverage)
        .position(|(r, &c)| c >= 1.0 && value(r) <= limit)
        .map(|i| i as u64)
}

/// Runs every (strategy, seed).
pub fn run_strategies(args: &StrategiesConfig) -> Result<Vec<StrategyRun>> {
    if args.strategies.is_empty() || args.seeds == 0 {
        bail!("strategies needs at least one strategy and one seed");
    }
    let threshold = args.common.threshold;
    let jobs = args
        .strategies
        .iter()
        .flat_map(|s| (0..args.seeds).map(move |seed| (s.clone(), seed)));
    let runs = strategy_runs("strategies", &args.common, jobs, |_, c| c.threshold = NEVER)?;
    if runs.iter().any(|r| !r.world.has_ground_truth()) {
        bail!(
            "--world {}: the strategies experiment needs a world with ground truth",
            args.common.world
        );
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs.max(1))
        .build()?;
    pool.install(|| {
        fan_out(&runs, |run| {
            let timed = run_timed(run)?;
            let trace = timed.result.monitor.rows().to_vec();
            let coverage = timed.result.monitor.coverage();
            let mut compute: Vec<f64> = timed.times.compute(ComputeScope::Decision);
            let row = StrategyRow {
                strategy: run.spec.strategy.clone(),
                seed: run.spec.seed,
                to_max_tv: actions_to_tv(&trace, coverage, |r| r.tv_max, MAX_TV),
                to_mean_tv: actions_to_tv(&trace, coverage, |r| r.tv_mean, MEAN_TV),
                to_habituate: actions_to_threshold(&trace, threshold, false),
                aspects: timed.result.bank.len() as u32,
                compute_ms: 1e3 * median(&mut compute),
            };
            let coverage = coverage.to_vec();
            Ok(StrategyRun {
                row,
                trace,
                coverage,
            })
        })
    })
}

/// `strategies.csv`: one row per (strategy, seed), empty fields where a run never got there.
pub fn strategies_csv(runs: &[StrategyRun]) -> String {
    let mut csv =
        String::from("strategy,seed,to_max_tv,to_mean_tv,to_habituate,aspects,compute_ms\n");
    let opt = |x: Option<u64>| x.map_or(String::new(), |n| n.to_string());
    for StrategyRun { row: r, .. } in runs {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{:.4}",
            r.strategy,
            r.seed,
            opt(r.to_max_tv),
            opt(r.to_mean_tv),
            opt(r.to_habituate),
            r.aspects,
            r.compute_ms
        );
    }
    csv
}

/// Median and range of `xs` where every run reached it; a run that never did counts as
/// infinite (so a median over runs half of which never got there is `inf`), and the count of
/// runs that got there is shown.
fn stat(xs: &[Option<u64>]) -> (f64, String) {
    let mut v: Vec<f64> = xs
        .iter()
        .map(|x| x.map_or(f64::INFINITY, |n| n as f64))
        .collect();
    let reached = xs.iter().filter(|x| x.is_some()).count();
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let med = median(&mut v);
    (
        med,
        format!("{med:.0} [{lo:.0}, {hi:.0}] {reached}/{}", xs.len()),
    )
}

/// One figure of a row, by name.
type Figure = fn(&StrategyRow) -> Option<u64>;

/// The printed table: per strategy the median, range and count reached of each figure, its
/// median's ratio to `im`'s (when `im` ran), the aspects and the compute per decision.
pub fn format_table(runs: &[StrategyRun], strategies: &[String]) -> String {
    let col = |s: &str, f: Figure| -> Vec<Option<u64>> {
        runs.iter()
            .filter(|r| r.row.strategy == s)
            .map(|r| f(&r.row))
            .collect()
    };
    let figures: [(&str, Figure); 3] = [
        ("to_max_tv", |r| r.to_max_tv),
        ("to_mean_tv", |r| r.to_mean_tv),
        ("to_habituate", |r| r.to_habituate),
    ];
    let base: Vec<f64> = figures
        .iter()
        .map(|(_, f)| stat(&col("im", *f)).0)
        .collect();
    let mut out = String::new();
    let _ = write!(out, "{:<10}", "strategy");
    for (name, _) in &figures {
        let _ = write!(
            out,
            " {:>26} {:>6}",
            format!("{name} med [min, max] n"),
            "/im"
        );
    }
    let _ = writeln!(out, " {:>8} {:>11}", "aspects", "compute_ms");
    for s in strategies {
        let _ = write!(out, "{s:<10}");
        for (i, (_, f)) in figures.iter().enumerate() {
            let (med, text) = stat(&col(s, *f));
            let ratio = if base[i].is_finite() && base[i] > 0.0 {
                format!("{:.2}", med / base[i])
            } else {
                "-".into()
            };
            let _ = write!(out, " {text:>26} {ratio:>6}");
        }
        let mut aspects: Vec<f64> = runs
            .iter()
            .filter(|r| &r.row.strategy == s)
            .map(|r| r.row.aspects as f64)
            .collect();
        let mut ms: Vec<f64> = runs
            .iter()
            .filter(|r| &r.row.strategy == s)
            .map(|r| r.row.compute_ms)
            .collect();
        let _ = writeln!(
            out,
            " {:>8.1} {:>11.3}",
            median(&mut aspects),
            median(&mut ms)
        );
    }
    out
}

/// A lighter shade of `c` (for the across-seed min/max lines).
fn light(c: plotters::style::RGBColor) -> plotters::style::RGBColor {
    let mix = |v: u8| ((v as u16 + 2 * 255) / 3) as u8;
    plotters::style::RGBColor(mix(c.0), mix(c.1), mix(c.2))
}

/// `strategies.png`: mean and max TV against actions, per strategy the median over seeds
/// and (thinner, same colour) the minimum and maximum.
fn plot(runs: &[StrategyRun], strategies: &[String], path: &std::path::Path) -> Result<()> {
    let panel = |title: &str, value: fn(&TraceRow) -> f64, limit: f64| {
        let mut series = Vec::new();
        for (i, s) in strategies.iter().enumerate() {
            let traces: Vec<&[TraceRow]> = runs
                .iter()
                .filter(|r| &r.row.strategy == s)
                .map(|r| r.trace.as_slice())
                .collect();
            let b = band(&traces, value);
            let colour = PALETTE[i % PALETTE.len()];
            series.push(Series {
                label: format!("{s} median ({} seeds)", traces.len()),
                colour,
                points: b.points(&b.median),
            });
            for (name, ys) in [("min", &b.min), ("max", &b.max)] {
                series.push(Series {
                    label: format!("{s} {name}"),
                    colour: light(colour),
                    points: b.points(ys),
                });
            }
        }
        Panel {
            title: title.into(),
            x_label: "actions".into(),
            y_label: "TV distance from the truth".into(),
            log_y: true,
            series,
            hline: Some((limit, format!("{limit}"))),
        }
    };
    plot_panels(
        path,
        &[
            panel(
                "Mean TV over (aspect, action) pairs",
                |r| r.tv_mean,
                MEAN_TV,
            ),
            panel("Max TV over (aspect, action) pairs", |r| r.tv_max, MAX_TV),
        ],
    )
}

/// Runs the experiment, writes `strategies.csv` and `strategies.png` under `--out`, and returns
/// the printed table.
pub fn strategies(args: &StrategiesConfig) -> Result<String> {
    let runs = run_strategies(args)?;
    std::fs::create_dir_all(&args.out)?;
    write_text(&args.out.join("strategies.csv"), &strategies_csv(&runs))?;
    plot(&runs, &args.strategies, &args.out.join("strategies.png"))?;
    let mut out = format!(
        "strategies on {} ({} seeds, {} actions each; compute: learner stage per decision)\n",
        args.common.world, args.seeds, args.common.max_actions
    );
    out.push_str(&format_table(&runs, &args.strategies));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::config::LoopArgs;

    /// A tiny experiment through the real chain: every strategy and seed has a CSV row with
    /// the contract's header, the figures are consistent with the traces, and the plot exists.
    #[test]
    fn a_tiny_strategies_experiment_writes_its_csv() {
        let dir = std::env::temp_dir().join(format!("imsl-strategies-{}", std::process::id()));
        let names: Vec<String> = ["im", "pig", "lookahead"].map(String::from).to_vec();
        let args = StrategiesConfig {
            common: LoopArgs {
                max_actions: 60,
                ..LoopArgs::default()
            },
            strategies: names.clone(),
            seeds: 2,
            jobs: 2,
            out: dir.clone(),
        };
        let table = strategies(&args).expect("experiment");
        assert!(table.contains("lookahead"), "{table}");
        let csv = std::fs::read_to_string(dir.join("strategies.csv")).unwrap();
        let mut lines = csv.lines();
        assert_eq!(
            lines.next(),
            Some("strategy,seed,to_max_tv,to_mean_tv,to_habituate,aspects,compute_ms")
        );
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), 6);
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(r.len(), 7, "{r:?}");
            assert_eq!(r[0], names[i / 2]);
            assert_eq!(r[1], (i % 2).to_string());
            for f in &r[2..5] {
                assert!(
                    f.is_empty() || f.parse::<u64>().is_ok_and(|n| n <= 60),
                    "{r:?}"
                );
            }
            assert!(r[5].parse::<u32>().unwrap() >= 1, "{r:?}");
            assert!(r[6].parse::<f64>().unwrap() >= 0.0, "{r:?}");
        }
        assert!(dir.join("strategies.png").exists());
        // The figures are read off the run's trace.
        let again = run_strategies(&args).expect("experiment");
        for run in &again {
            let r = &run.row;
            if let Some(n) = r.to_max_tv {
                assert!(run.trace[n as usize].tv_max <= MAX_TV);
                assert_eq!(run.coverage[n as usize], 1.0);
                assert!(
                    run.trace[..n as usize]
                        .iter()
                        .all(|t| t.tv_max.is_nan() || t.tv_max > MAX_TV)
                );
            }
            assert_eq!(run.trace.len(), 60, "runs go to --max-actions");
        }
        let first: Vec<_> = again.iter().map(|r| r.row.to_habituate).collect();
        let csv_hab: Vec<Option<u64>> = rows.iter().map(|r| r[4].parse().ok()).collect();
        assert_eq!(first, csv_hab, "deterministic");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn tv_figures_count_the_actions_before_the_first_row_at_the_limit() {
        let mut t = crate::experiment::tests::trace(&[1.0; 5]);
        for (i, r) in t.iter_mut().enumerate() {
            r.tv_max = [0.5, 0.2, 0.1, 0.3, 0.05][i];
        }
        let full = [1.0; 5];
        assert_eq!(actions_to_tv(&t, &full, |r| r.tv_max, 0.1), Some(2));
        assert_eq!(actions_to_tv(&t, &full, |r| r.tv_max, 0.01), None);
        // A model without evidence for every true pair does not count, however close.
        let partial = [1.0, 1.0, 0.9, 1.0, 1.0];
        assert_eq!(actions_to_tv(&t, &partial, |r| r.tv_max, 0.1), Some(4));
    }
}
