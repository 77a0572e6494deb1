//! `imsl experiment table1`: the paper's Table I and Fig. 3, strategies x thresholds x seeds,
//! run through the real chain in-process (seeds in parallel with rayon, each run
//! deterministic), and the model error against ground truth across seeds.
//!
//! The threshold only decides when a run stops, never which action is taken, so one run per
//! (strategy, seed) at the smallest threshold yields every larger threshold too: a run with
//! threshold `T` is exactly the prefix of that run up to the first cycle whose M1 is below `T`.

use super::config::Table1Config;
use crate::experiment::{band, fan_out, median, strategy_runs};
use crate::report::monitor::TraceRow;
use crate::report::outputs::write_text;
use crate::report::plot::{PALETTE, Panel, Series, plot_panels};
use crate::run::inproc::run_inproc;
use anyhow::{Context, Result, bail};
use plotters::style::RGBColor;
use std::fmt::Write as _;

/// One cell of Table I: a (threshold, strategy, seed) run.
#[derive(Clone, Debug, PartialEq)]
pub struct Table1Row {
    pub threshold: f64,
    pub strategy: String,
    pub seed: u64,
    pub actions: u64,
    pub aspects: u32,
    pub habituated: bool,
    pub tv_mean: f64,
    pub tv_max: f64,
}

/// The rows of one finished run for each threshold (all at least the run's own threshold).
pub fn rows_for_thresholds(
    rows: &[TraceRow],
    final_actions: u64,
    final_aspects: u32,
    habituated: bool,
    thresholds: &[f64],
    strategy: &str,
    seed: u64,
) -> Vec<Table1Row> {
    thresholds
        .iter()
        .map(|&t| {
            // The learner stops at the first cycle whose M1 is below the threshold; the rows
            // before it are the actions taken.
            let cut = rows.iter().position(|r| r.m1 < t);
            let (actions, aspects, hab, tv) = match cut {
                Some(i) => (i as u64, rows[i].aspects, true, rows.get(i)),
                None => (final_actions, final_aspects, habituated, rows.last()),
            };
            Table1Row {
                threshold: t,
                strategy: strategy.to_string(),
                seed,
                actions,
                aspects,
                habituated: hab,
                tv_mean: tv.map_or(f64::NAN, |r| r.tv_mean),
                tv_max: tv.map_or(f64::NAN, |r| r.tv_max),
            }
        })
        .collect()
}

/// The paper's Table I (simulated room): median actions to each threshold, per strategy.
pub const PAPER_TABLE1: [(f64, &str, u64); 6] = [
    (0.007, "im", 476),
    (0.007, "random", 6924),
    (0.003, "im", 1037),
    (0.003, "random", 17261),
    (0.001, "im", 1509),
    (0.001, "random", 32800),
];

/// The paper's median actions for `threshold` and `strategy`, if its Table I has them.
pub fn paper_actions(threshold: f64, strategy: &str) -> Option<u64> {
    PAPER_TABLE1
        .iter()
        .find(|&&(t, s, _)| t == threshold && s == strategy)
        .map(|&(_, _, n)| n)
}

/// The printed table: per threshold and strategy, the median and range of actions, aspects,
/// the ratio of each strategy's median actions to the first strategy's, and the paper's
/// median beside ours (with ours / the paper's) where its Table I has that cell.
pub fn format_table(rows: &[Table1Row], thresholds: &[f64], strategies: &[String]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>9}  {:<8} {:>6} {:>9} {:>17} {:>8} {:>11} {:>8} {:>8} {:>7} {:>8}",
        "threshold",
        "strategy",
        "runs",
        "actions",
        "[min, max]",
        "aspects",
        "habituated",
        "tv_mean",
        "ratio",
        "paper",
        "/paper"
    );
    for &t in thresholds {
        let mut base = f64::NAN;
        for (i, s) in strategies.iter().enumerate() {
            let cell: Vec<&Table1Row> = rows
                .iter()
                .filter(|r| r.threshold == t && &r.strategy == s)
                .collect();
            let mut actions: Vec<f64> = cell.iter().map(|r| r.actions as f64).collect();
            let mut aspects: Vec<f64> = cell.iter().map(|r| r.aspects as f64).collect();
            let mut tv: Vec<f64> = cell
                .iter()
                .map(|r| r.tv_mean)
                .filter(|v| v.is_finite())
                .collect();
            let lo = actions.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = actions.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let med = median(&mut actions);
            if i == 0 {
                base = med;
            }
            let hab = cell.iter().filter(|r| r.habituated).count();
            let (paper, vs_paper) = match paper_actions(t, s) {
                Some(n) => (n.to_string(), format!("{:.2}", med / n as f64)),
                None => ("-".to_string(), "-".to_string()),
            };
            let _ = writeln!(
                out,
                "{:>9} {:<8} {:>6} {:>9.0} {:>17} {:>8.1} {:>11} {:>8.4} {:>8.3} {:>7} {:>8}",
                t,
                s,
                cell.len(),
                med,
                format!("[{lo:.0}, {hi:.0}]"),
                median(&mut aspects),
                format!("{hab}/{}", cell.len()),
                median(&mut tv),
                med / base,
                paper,
                vs_paper
            );
        }
    }
    out
}

/// Threshold that never stops a run: with `--same-actions` IM runs on past habituation.
const NEVER: f64 = f64::MIN_POSITIVE;

/// The baseline strategy `--same-actions` pairs the others with.
const BASELINE: &str = "random";

/// One finished run of the experiment.
pub struct Table1Run {
    pub strategy: String,
    pub seed: u64,
    pub trace: Vec<TraceRow>,
    pub rows: Vec<Table1Row>,
    /// M1 after the run's last update. A trace row holds M1 before its cycle's update, so the
    /// value that stopped a habituated run is in no row; Fig. 3a ends each run on it.
    pub final_m1: f64,
}

/// Runs `jobs` (strategy, seed, action cap) in parallel, each at `threshold`.
fn run_jobs(
    args: &Table1Config,
    jobs: &[(String, u64, u64)],
    threshold: f64,
) -> Result<Vec<Table1Run>> {
    // Validate every job's configuration before spending time on any of them.
    let runs = strategy_runs(
        "table1",
        &args.common,
        jobs.iter().map(|(s, seed, _)| (s.clone(), *seed)),
        |i, c| {
            c.threshold = threshold;
            c.max_actions = jobs[i].2;
        },
    )?;
    fan_out(&runs, |run| {
        let result = run_inproc(run, &mut |_| {})?;
        let progress = result.monitor.progress().clone();
        let trace = result.monitor.rows().to_vec();
        let rows = rows_for_thresholds(
            &trace,
            progress.actions,
            result.bank.len() as u32,
            result.learner.habituated(),
            &args.thresholds,
            &run.spec.strategy,
            run.spec.seed,
        );
        Ok(Table1Run {
            final_m1: result.learner.atg().m1(),
            strategy: run.spec.strategy.clone(),
            seed: run.spec.seed,
            trace,
            rows,
        })
    })
}

/// Runs every (strategy, seed) of Table I. Runs stop at habituation at the smallest threshold
/// (or at `--max-actions`); with `--same-actions` every strategy other than random runs as many
/// actions as random did with the same seed (paired), continuing past its habituation, as the
/// paper did for its figures. The table cuts each run at its first crossing of each threshold
/// either way, so `--same-actions` changes only the traces (plots), never the table.
pub fn run_table1(args: &Table1Config) -> Result<Vec<Table1Run>> {
    if args.thresholds.is_empty() || args.strategies.is_empty() || args.seeds == 0 {
        bail!("table1 needs at least one threshold, one strategy and one seed");
    }
    if let Some(t) = args
        .thresholds
        .iter()
        .find(|t| !(t.is_finite() && **t > 0.0))
    {
        bail!("--thresholds: {t} is not a finite number > 0");
    }
    let min_t = args
        .thresholds
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let cap = args.common.max_actions;
    let jobs = |pred: &dyn Fn(&str) -> bool| -> Vec<(String, u64, u64)> {
        args.strategies
            .iter()
            .filter(|s| pred(s))
            .flat_map(|s| (0..args.seeds).map(move |seed| (s.clone(), seed, cap)))
            .collect()
    };
    if !args.same_actions {
        return run_jobs(args, &jobs(&|_| true), min_t);
    }
    if !args.strategies.iter().any(|s| s == BASELINE) {
        bail!("--same-actions needs the baseline strategy `{BASELINE}` in --strategies");
    }
    let mut runs = run_jobs(args, &jobs(&|s| s == BASELINE), min_t)?;
    let paired: Vec<(String, u64, u64)> = jobs(&|s| s != BASELINE)
        .into_iter()
        .map(|(s, seed, _)| {
            let n = runs
                .iter()
                .find(|r| r.seed == seed)
                .map_or(cap, |r| r.trace.len() as u64);
            (s, seed, n.max(1))
        })
        .collect();
    runs.extend(run_jobs(args, &paired, NEVER)?);
    // Keep the order of --strategies.
    runs.sort_by_key(|r| {
        let i = args.strategies.iter().position(|s| *s == r.strategy);
        (i, r.seed)
    });
    Ok(runs)
}

/// `table1.csv`: one row per (threshold, strategy, seed); `run_actions` is the length of the
/// whole run (longer than `actions` when `--same-actions` ran IM past habituation).
pub fn table1_csv(runs: &[Table1Run]) -> String {
    let mut csv = String::from(
        "threshold,strategy,seed,actions,aspects,habituated,tv_mean,tv_max,run_actions\n",
    );
    for run in runs {
        for r in &run.rows {
            let _ = writeln!(
                csv,
                "{},{},{},{},{},{},{},{},{}",
                r.threshold,
                r.strategy,
                r.seed,
                r.actions,
                r.aspects,
                r.habituated,
                r.tv_mean,
                r.tv_max,
                run.trace.len()
            );
        }
    }
    csv
}

/// One line of a statistics panel: its name, the value it plots, its colour.
type Stat = (&'static str, fn(&TraceRow) -> f64, RGBColor);

/// A lighter shade of `c` (for the across-seed min/max lines).
fn light(c: RGBColor) -> RGBColor {
    let mix = |v: u8| ((v as u16 + 2 * 255) / 3) as u8;
    RGBColor(mix(c.0), mix(c.1), mix(c.2))
}

/// The traces of one strategy.
fn traces_of<'a>(runs: &'a [Table1Run], strategy: &str) -> Vec<&'a [TraceRow]> {
    runs.iter()
        .filter(|r| r.strategy == strategy)
        .map(|r| r.trace.as_slice())
        .collect()
}

/// Fig. 3a: M1 against actions, per strategy the median over seeds and (lighter) the
/// minimum and maximum over seeds, with the habituation threshold.
pub fn fig3_m1_panel(runs: &[Table1Run], strategies: &[String], threshold: f64) -> Panel {
    let mut series = Vec::new();
    for (i, s) in strategies.iter().enumerate() {
        // Each run's trace with a last row holding its final M1.
        let ended: Vec<Vec<TraceRow>> = runs
            .iter()
            .filter(|r| &r.strategy == s)
            .map(|r| {
                let mut t = r.trace.clone();
                if let Some(last) = t.last().cloned()
                    && last.m1 != r.final_m1
                {
                    t.push(TraceRow {
                        k: last.k + 1,
                        m1: r.final_m1,
                        ..last
                    });
                }
                t
            })
            .collect();
        let traces: Vec<&[TraceRow]> = ended.iter().map(Vec::as_slice).collect();
        let b = band(&traces, |r| r.m1);
        let colour = PALETTE[i % PALETTE.len()];
        let n = traces.len();
        series.push(Series {
            label: format!("{s}: median over {n} seeds"),
            colour,
            points: b.points(&b.median),
        });
        if n > 1 {
            series.push(Series {
                label: format!("{s}: min and max over seeds"),
                colour: light(colour),
                points: b.points(&b.min),
            });
            series.push(Series {
                label: String::new(),
                colour: light(colour),
                points: b.points(&b.max),
            });
        }
    }
    Panel {
        title: "Metric 1: largest residual reward M1 = max over (aspect, action) of R".into(),
        x_label: "actions taken".into(),
        y_label: "M1 (reward, log scale)".into(),
        log_y: true,
        series,
        hline: Some((threshold, format!("habituation threshold {threshold}"))),
    }
}

/// Fig. 3b: M2 (the residual reward of an aspect, summed over actions) against actions: its
/// minimum, median and maximum over aspects, each the median over seeds.
pub fn fig3_m2_panel(runs: &[Table1Run], strategies: &[String]) -> Panel {
    let mut series = Vec::new();
    for (i, s) in strategies.iter().enumerate() {
        let traces = traces_of(runs, s);
        let colour = PALETTE[i % PALETTE.len()];
        let stats: [Stat; 3] = [
            ("max", |r| r.m2_max, light(colour)),
            ("median", |r| r.m2_median, colour),
            ("min", |r| r.m2_min, light(light(colour))),
        ];
        for (name, f, c) in stats {
            let b = band(&traces, f);
            series.push(Series {
                label: format!("{s}: {name} over aspects"),
                colour: c,
                points: b.points(&b.median),
            });
        }
    }
    let n = runs.iter().map(|r| r.seed).max().map_or(0, |m| m + 1);
    Panel {
        title: format!(
            "Metric 2: residual reward per aspect M2 = sum over actions of R (median of {n} seeds)"
        ),
        x_label: "actions taken".into(),
        y_label: "M2 (reward, log scale)".into(),
        log_y: true,
        series,
        hline: None,
    }
}

/// The model error against ground truth: mean and max total-variation distance of the learned
/// Pr(s'|s,a) from the simulator's, each the median over seeds.
pub fn model_error_panel(runs: &[Table1Run], strategies: &[String]) -> Panel {
    let mut series = Vec::new();
    for (i, s) in strategies.iter().enumerate() {
        let traces = traces_of(runs, s);
        let colour = PALETTE[i % PALETTE.len()];
        let mean = band(&traces, |r| r.tv_mean);
        let max = band(&traces, |r| r.tv_max);
        series.push(Series {
            label: format!("{s}: mean over (aspect, action) pairs"),
            colour,
            points: mean.points(&mean.median),
        });
        series.push(Series {
            label: format!("{s}: max over pairs"),
            colour: light(colour),
            points: max.points(&max.median),
        });
    }
    Panel {
        title: "Model error: TV distance of learned Pr(s'|s,a) from the truth (median of seeds)"
            .into(),
        x_label: "actions taken".into(),
        y_label: "total-variation distance".into(),
        log_y: false,
        series,
        hline: None,
    }
}

/// Runs Table I and writes `table1.csv`, `table1.png` (seed 0), `fig3_m1.png`, `fig3_m2.png`
/// and `model_error.png` (across seeds) under `args.out`; returns the printed table.
pub fn table1(args: &Table1Config) -> Result<String> {
    let runs = run_table1(args)?;
    let min_t = args
        .thresholds
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    write_text(&args.out.join("table1.csv"), &table1_csv(&runs))?;
    let seed0: Vec<&Table1Run> = runs.iter().filter(|r| r.seed == 0).collect();
    let series = |f: &dyn Fn(&TraceRow) -> f64| -> Vec<Series> {
        seed0
            .iter()
            .enumerate()
            .map(|(i, run)| Series {
                label: run.strategy.clone(),
                colour: PALETTE[i % PALETTE.len()],
                points: run
                    .trace
                    .iter()
                    .enumerate()
                    .map(|(j, r)| ((j + 1) as f64, f(r)))
                    .collect(),
            })
            .collect()
    };
    plot_panels(
        &args.out.join("table1.png"),
        &[
            Panel {
                title: "M1 against actions (seed 0)".into(),
                x_label: "actions".into(),
                y_label: "M1".into(),
                log_y: true,
                series: series(&|r| r.m1),
                hline: Some((min_t, format!("threshold {min_t}"))),
            },
            Panel {
                title: "Median M2 against actions (seed 0)".into(),
                x_label: "actions".into(),
                y_label: "median M2".into(),
                log_y: true,
                series: series(&|r| r.m2_median),
                hline: None,
            },
        ],
    )?;
    plot_panels(
        &args.out.join("fig3_m1.png"),
        &[fig3_m1_panel(&runs, &args.strategies, min_t)],
    )?;
    plot_panels(
        &args.out.join("fig3_m2.png"),
        &[fig3_m2_panel(&runs, &args.strategies)],
    )?;
    plot_panels(
        &args.out.join("model_error.png"),
        &[model_error_panel(&runs, &args.strategies)],
    )?;
    let rows: Vec<Table1Row> = runs.iter().flat_map(|r| r.rows.iter().cloned()).collect();
    Ok(format_table(&rows, &args.thresholds, &args.strategies))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::same_trace;

    fn row(k: u64, m1: f64, aspects: u32) -> TraceRow {
        TraceRow {
            k,
            action: 0,
            theta: 0.0,
            aspects,
            m1,
            m2_min: m1,
            m2_median: m1,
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

    /// A run at the smallest threshold contains every larger threshold's run as a prefix: the
    /// larger threshold stops at the first cycle whose M1 is below it.
    #[test]
    fn thresholds_cut_one_run_at_the_first_crossing() {
        let rows: Vec<_> = [1.0, 0.5, 0.2, 0.3, 0.05, 0.02]
            .iter()
            .enumerate()
            .map(|(k, m1)| row(k as u64, *m1, 2 + k as u32))
            .collect();
        // The run itself stopped at cycle 6 (M1 below 0.01) after 6 actions with 9 aspects.
        let cut = rows_for_thresholds(&rows, 6, 9, true, &[0.25, 0.1, 0.01], "im", 3);
        assert_eq!(cut[0].actions, 2);
        assert_eq!(cut[0].aspects, 4);
        assert!(cut[0].habituated);
        assert_eq!(cut[0].tv_mean, 2.0);
        assert_eq!(cut[1].actions, 4);
        assert_eq!(
            (cut[2].actions, cut[2].aspects, cut[2].habituated),
            (6, 9, true)
        );
        assert!(cut.iter().all(|r| r.strategy == "im" && r.seed == 3));
        // A run that ran out of budget has not habituated at a threshold it never crossed.
        let out = rows_for_thresholds(&rows, 6, 9, false, &[0.001], "random", 0);
        assert_eq!((out[0].actions, out[0].habituated), (6, false));
    }

    #[test]
    fn the_table_reports_medians_and_ratios() {
        let mk = |strategy: &str, seed, actions| Table1Row {
            threshold: 0.01,
            strategy: strategy.into(),
            seed,
            actions,
            aspects: 6,
            habituated: true,
            tv_mean: 0.1,
            tv_max: 0.2,
        };
        let rows = vec![
            mk("im", 0, 100),
            mk("im", 1, 300),
            mk("random", 0, 1000),
            mk("random", 1, 2000),
        ];
        let text = format_table(&rows, &[0.01], &["im".into(), "random".into()]);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3, "{text}");
        assert!(
            lines[1].contains("200") && lines[1].contains("[100, 300]"),
            "{text}"
        );
        assert!(
            lines[2].contains("1500") && lines[2].contains("7.500"),
            "{text}"
        );
        // 0.01 is not one of the paper's thresholds: no paper figure.
        assert!(lines[1].trim_end().ends_with("-        -"), "{text}");
    }

    #[test]
    fn the_table_prints_the_papers_figures_beside_ours() {
        let rows: Vec<Table1Row> = [("im", 952), ("random", 6924)]
            .into_iter()
            .map(|(strategy, actions)| Table1Row {
                threshold: 0.007,
                strategy: strategy.into(),
                seed: 0,
                actions,
                aspects: 6,
                habituated: true,
                tv_mean: 0.01,
                tv_max: 0.02,
            })
            .collect();
        let text = format_table(&rows, &[0.007], &["im".into(), "random".into()]);
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            lines[0].contains("paper") && lines[0].contains("/paper"),
            "{text}"
        );
        assert!(lines[1].trim_end().ends_with("476     2.00"), "{text}");
        assert!(lines[2].trim_end().ends_with("6924     1.00"), "{text}");
        assert_eq!(paper_actions(0.001, "random"), Some(32800));
        assert_eq!(paper_actions(0.001, "greedy"), None);
    }

    fn small_args(out: &std::path::Path, same_actions: bool, cap: u64) -> Table1Config {
        Table1Config {
            common: crate::run::config::LoopArgs {
                // The former room: IM tries every pair within 100 actions there (in the paper's
                // room two aspects are the outcome of one bin each, and it takes 186).
                world: "room-noisy".into(),
                max_actions: cap,
                // With a short window M1 falls below 1 soon after every pair was tried.
                window: 2.0,
                ..crate::run::config::LoopArgs::default()
            },
            seeds: 1,
            thresholds: vec![1.0],
            strategies: vec!["im".into(), "random".into()],
            same_actions,
            out: out.to_path_buf(),
        }
    }

    /// `--same-actions`: IM runs as many actions as random did with its seed, past its own
    /// habituation, and the table still counts the actions to each threshold; the run that
    /// stopped at habituation is a prefix of the longer one.
    #[test]
    fn same_actions_runs_im_on_past_habituation() {
        let out = std::env::temp_dir().join(format!("imsl-t1-same-{}", std::process::id()));
        let plain = run_table1(&small_args(&out, false, 120)).expect("table1");
        // Random cannot reach 0.001 within 100 actions: it runs all 100, and IM with it.
        let same_args = Table1Config {
            thresholds: vec![1.0, 0.001],
            ..small_args(&out, true, 100)
        };
        let same = run_table1(&same_args).expect("table1 --same-actions");
        let get = |runs: &[Table1Run], s: &str| {
            runs.iter()
                .find(|r| r.strategy == s)
                .expect("run")
                .trace
                .clone()
        };
        let (im_plain, im_same) = (get(&plain, "im"), get(&same, "im"));
        let random = get(&same, "random");
        assert_eq!(random.len(), 100);
        assert_eq!(im_same.len(), random.len());
        assert!(im_plain.len() < 100, "IM habituated at {}", im_plain.len());
        assert!(same_trace(&im_same[..im_plain.len()], &im_plain));
        // The same actions, aspects and habituation at the threshold (the model error differs:
        // the stopped run has no row for its final update).
        let cells = |runs: &[Table1Run]| {
            let r = &runs.iter().find(|r| r.strategy == "im").expect("im").rows[0];
            (r.threshold, r.actions, r.aspects, r.habituated)
        };
        assert_eq!(cells(&plain), cells(&same));
        assert_eq!(cells(&plain), (1.0, im_plain.len() as u64, 6, true));
        // The CSV: one row per threshold and run, run_actions the length of the run.
        let csv = table1_csv(&same);
        let lines: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
        assert_eq!(
            lines[0],
            [
                "threshold",
                "strategy",
                "seed",
                "actions",
                "aspects",
                "habituated",
                "tv_mean",
                "tv_max",
                "run_actions"
            ]
        );
        // Two thresholds x two runs.
        assert_eq!(lines.len(), 5);
        assert_eq!(
            lines[1][..6],
            ["1", "im", "0", &im_plain.len().to_string(), "6", "true"]
        );
        assert_eq!(lines[1][8], "100");
        assert_eq!(
            lines[2][..6],
            ["0.001", "im", "0", "100", lines[2][4], "false"]
        );
        assert_eq!(
            lines[4][..6],
            ["0.001", "random", "0", "100", lines[4][4], "false"]
        );
        assert!(
            run_table1(&Table1Config {
                strategies: vec!["im".into()],
                ..small_args(&out, true, 10)
            })
            .is_err()
        );
    }

    fn run(strategy: &str, seed: u64, m1: &[f64]) -> Table1Run {
        let trace: Vec<TraceRow> = m1
            .iter()
            .enumerate()
            .map(|(k, m)| row(k as u64, *m, 3))
            .collect();
        Table1Run {
            strategy: strategy.into(),
            seed,
            rows: rows_for_thresholds(&trace, m1.len() as u64, 3, false, &[0.1], strategy, seed),
            trace,
            final_m1: *m1.last().expect("a value"),
        }
    }

    /// The Fig. 3 panels are the across-seed statistics of the traces.
    #[test]
    fn fig3_panels_show_the_seed_statistics() {
        let runs = vec![
            run("im", 0, &[1.0, 0.5, 0.05]),
            run("im", 1, &[1.0, 0.3]),
            run("im", 2, &[0.9, 0.2, 0.1, 0.01]),
            run("random", 0, &[1.0, 0.9]),
        ];
        let strategies = vec!["im".to_string(), "random".to_string()];
        let m1 = fig3_m1_panel(&runs, &strategies, 0.1);
        // IM: median, min, max; random (one seed): its line alone.
        assert_eq!(m1.series.len(), 4);
        assert_eq!(m1.series[0].label, "im: median over 3 seeds");
        assert_eq!(
            m1.series[0].points,
            vec![(1.0, 1.0), (2.0, 0.3), (3.0, 0.1), (4.0, 0.05)]
        );
        assert_eq!(m1.series[1].points[1], (2.0, 0.2));
        assert_eq!(m1.series[2].points[3], (4.0, 0.3));
        assert_eq!(m1.series[3].points, vec![(1.0, 1.0), (2.0, 0.9)]);
        assert_eq!(m1.hline.as_ref().map(|h| h.0), Some(0.1));
        // A run's curve ends on the M1 that stopped it, which no trace row holds.
        let mut stopped = run("im", 0, &[1.0, 0.5]);
        stopped.final_m1 = 0.001;
        let ended = fig3_m1_panel(&[stopped], &["im".to_string()], 0.1);
        assert_eq!(
            ended.series[0].points,
            vec![(1.0, 1.0), (2.0, 0.5), (3.0, 0.001)]
        );
        let m2 = fig3_m2_panel(&runs, &strategies);
        assert_eq!(m2.series.len(), 6);
        // The test rows have m2_max = m1: the median over seeds of the max line is M1's.
        assert_eq!(m2.series[0].points, m1.series[0].points);
        let err = model_error_panel(&runs, &strategies);
        assert_eq!(err.series.len(), 4);
        // tv_mean of the test rows is k: the median over seeds after action 3 is 2.
        assert_eq!(err.series[0].points[2], (3.0, 2.0));
        let out = std::env::temp_dir().join(format!("imsl-fig3-{}.png", std::process::id()));
        plot_panels(&out, &[m1, m2, err]).expect("plot");
        let png = std::fs::read(&out).expect("png");
        assert_eq!(&png[1..4], b"PNG");
        let _ = std::fs::remove_file(&out);
    }
}
