//! `imsl experiment table2`: the paper's Table II and Fig. 5, the turntable with noise on. Both
//! strategies stop at habituation (no `--same-actions` here, as in the paper); per seed, the
//! actions to habituate, the number of aspects discovered and when the last one appeared (the
//! paper: aspects discovered late in the run delay habituation).

use super::config::Table2Config;
use super::{fan_out, median, seed_runs};
use crate::report::monitor::TraceRow;
use crate::report::outputs::write_text;
use crate::report::plot::{PALETTE, Panel, Series, plot_panels};
use crate::run::inproc::run_inproc;
use anyhow::{Context, Result, bail};
use std::fmt::Write as _;

/// The strategies of Table II.
pub const STRATEGIES: [&str; 2] = ["im", "random"];

/// One run of Table II.
#[derive(Clone, Debug, PartialEq)]
pub struct Table2Run {
    pub strategy: String,
    pub seed: u64,
    /// Actions taken (to habituation, or the `--max-actions` cap).
    pub actions: u64,
    pub aspects: u32,
    /// Actions taken when the last aspect appeared (0 if the first observation's aspect is the
    /// only one).
    pub last_new_aspect: u64,
    pub habituated: bool,
    /// M1 when the run ended.
    pub m1: f64,
    pub trace: Vec<TraceRow>,
}

/// Actions taken when the trace's aspect count last grew: row `i` is the observation after `i`
/// actions (and the action chosen on it).
pub fn last_new_aspect(trace: &[TraceRow]) -> u64 {
    let mut last = 0;
    for (i, w) in trace.windows(2).enumerate() {
        if w[1].aspects > w[0].aspects {
            last = i as u64 + 1;
        }
    }
    last
}

/// Runs both strategies over the seeds in parallel, each until habituation or the cap.
pub fn run_table2(args: &Table2Config) -> Result<Vec<Table2Run>> {
    if args.seeds == 0 {
        bail!("table2 needs at least one seed");
    }
    let runs = seed_runs("table2", &args.common, &STRATEGIES, args.seeds)?;
    fan_out(&runs, |run| {
        let result = run_inproc(run, &mut |_| {})?;
        let progress = result.monitor.progress();
        let trace = result.monitor.rows().to_vec();
        Ok(Table2Run {
            strategy: run.spec.strategy.clone(),
            seed: run.spec.seed,
            actions: progress.actions,
            aspects: result.bank.len() as u32,
            last_new_aspect: last_new_aspect(&trace),
            habituated: result.learner.habituated(),
            m1: progress.m1,
            trace,
        })
    })
}

/// `table2.csv`: one row per run.
pub fn table2_csv(runs: &[Table2Run]) -> String {
    let mut csv = String::from("strategy,seed,actions,aspects,last_new_aspect,habituated,m1\n");
    for r in runs {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{}",
            r.strategy, r.seed, r.actions, r.aspects, r.last_new_aspect, r.habituated, r.m1
        );
    }
    csv
}

/// The printed table, laid out as the paper's: a row per seed with actions, aspects and the
/// action of the last new aspect of both strategies, then the medians.
pub fn format_table2(runs: &[Table2Run]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>6}  {:>12} {:>12}  {:>12} {:>12}  {:>12} {:>12}  {:>9} {:>9}",
        "seed",
        "IM actions",
        "rnd actions",
        "IM aspects",
        "rnd aspects",
        "IM last new",
        "rnd last new",
        "IM hab.",
        "rnd hab."
    );
    let find = |s: &str, seed: u64| runs.iter().find(|r| r.strategy == s && r.seed == seed);
    let mut seeds: Vec<u64> = runs.iter().map(|r| r.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    let cell = |r: Option<&Table2Run>, f: &dyn Fn(&Table2Run) -> String| r.map_or("-".into(), f);
    for &seed in &seeds {
        let (im, rnd) = (find("im", seed), find("random", seed));
        let _ = writeln!(
            out,
            "{:>6}  {:>12} {:>12}  {:>12} {:>12}  {:>12} {:>12}  {:>9} {:>9}",
            seed,
            cell(im, &|r| r.actions.to_string()),
            cell(rnd, &|r| r.actions.to_string()),
            cell(im, &|r| r.aspects.to_string()),
            cell(rnd, &|r| r.aspects.to_string()),
            cell(im, &|r| r.last_new_aspect.to_string()),
            cell(rnd, &|r| r.last_new_aspect.to_string()),
            cell(im, &|r| r.habituated.to_string()),
            cell(rnd, &|r| r.habituated.to_string()),
        );
    }
    let med = |s: &str, f: &dyn Fn(&Table2Run) -> f64| {
        let mut xs: Vec<f64> = runs.iter().filter(|r| r.strategy == s).map(f).collect();
        median(&mut xs)
    };
    let hab = |s: &str| {
        let all = runs.iter().filter(|r| r.strategy == s).count();
        let yes = runs
            .iter()
            .filter(|r| r.strategy == s && r.habituated)
            .count();
        format!("{yes}/{all}")
    };
    let _ = writeln!(
        out,
        "{:>6}  {:>12.0} {:>12.0}  {:>12.1} {:>12.1}  {:>12.0} {:>12.0}  {:>9} {:>9}",
        "median",
        med("im", &|r| r.actions as f64),
        med("random", &|r| r.actions as f64),
        med("im", &|r| r.aspects as f64),
        med("random", &|r| r.aspects as f64),
        med("im", &|r| r.last_new_aspect as f64),
        med("random", &|r| r.last_new_aspect as f64),
        hab("im"),
        hab("random"),
    );
    out
}

/// One M2 line: its name, the value it plots, its colour.
type Stat = (
    &'static str,
    fn(&TraceRow) -> f64,
    plotters::style::RGBColor,
);

/// Fig. 5: M1, and min/median/max M2, against actions for seed 0 of both strategies (IM blue,
/// random green, the habituation threshold red).
pub fn fig5_panels(runs: &[Table2Run], threshold: f64, world: &str) -> Vec<Panel> {
    let seed0: Vec<&Table2Run> = runs.iter().filter(|r| r.seed == 0).collect();
    let line = |r: &Table2Run, f: fn(&TraceRow) -> f64| -> Vec<(f64, f64)> {
        r.trace
            .iter()
            .enumerate()
            .map(|(i, row)| ((i + 1) as f64, f(row)))
            .collect()
    };
    let colour = |s: &str| if s == "im" { PALETTE[0] } else { PALETTE[1] };
    let m1 = seed0
        .iter()
        .map(|r| Series {
            label: format!("{} ({} aspects)", r.strategy, r.aspects),
            colour: colour(&r.strategy),
            // A trace row holds M1 before its cycle's update: the curve ends on the final M1.
            points: {
                let mut points = line(r, |row| row.m1);
                points.push(((r.trace.len() + 1) as f64, r.m1));
                points
            },
        })
        .collect();
    let mut m2 = Vec::new();
    for r in &seed0 {
        let c = colour(&r.strategy);
        let faint = |v: u8| ((v as u16 + 255) / 2) as u8;
        let light = plotters::style::RGBColor(faint(c.0), faint(c.1), faint(c.2));
        let stats: [Stat; 3] = [
            ("max", |row| row.m2_max, light),
            ("median", |row| row.m2_median, c),
            ("min", |row| row.m2_min, light),
        ];
        for (name, f, colour) in stats {
            m2.push(Series {
                label: format!("{}: {name} over aspects", r.strategy),
                colour,
                points: line(r, f),
            });
        }
    }
    vec![
        Panel {
            title: format!(
                "Metric 1 on {world} (seed 0): largest residual reward; spikes are new aspects"
            ),
            x_label: "actions taken".into(),
            y_label: "M1 (reward, log scale)".into(),
            log_y: true,
            series: m1,
            hline: Some((threshold, format!("habituation threshold {threshold}"))),
        },
        Panel {
            title: format!(
                "Metric 2 on {world} (seed 0): residual reward per aspect, summed over actions"
            ),
            x_label: "actions taken".into(),
            y_label: "M2 (reward, log scale)".into(),
            log_y: true,
            series: m2,
            hline: None,
        },
    ]
}

/// Runs Table II, writes `table2.csv` and `table2.png` under `args.out`, returns the table.
pub fn table2(args: &Table2Config) -> Result<String> {
    let runs = run_table2(args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    write_text(&args.out.join("table2.csv"), &table2_csv(&runs))?;
    plot_panels(
        &args.out.join("table2.png"),
        &fig5_panels(&runs, args.common.threshold, &args.common.world),
    )?;
    Ok(format_table2(&runs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::config::LoopArgs;

    #[test]
    fn the_last_new_aspect_is_the_last_growth_of_the_count() {
        let rows = |counts: &[u32]| -> Vec<TraceRow> {
            counts
                .iter()
                .enumerate()
                .map(|(k, &aspects)| TraceRow {
                    k: k as u64,
                    action: 0,
                    theta: 0.0,
                    aspects,
                    m1: 1.0,
                    m2_min: 1.0,
                    m2_median: 1.0,
                    m2_max: 1.0,
                    tv_mean: f64::NAN,
                    tv_max: f64::NAN,
                    pose: 0.0,
                    belief_argmax: 0,
                    belief_max: 1.0,
                    true_aspect: -1,
                    fault: false,
                    watch: None,
                })
                .collect()
        };
        assert_eq!(last_new_aspect(&[]), 0);
        assert_eq!(last_new_aspect(&rows(&[1, 1, 1])), 0);
        // Row i is the observation after i actions: growth at rows 2 and 4.
        assert_eq!(last_new_aspect(&rows(&[1, 1, 2, 2, 3, 3])), 4);
        assert_eq!(last_new_aspect(&rows(&[1, 2])), 1);
    }

    /// A small run on the noisy turntable: every output is written and agrees with the runs.
    #[test]
    fn a_small_table2_run_writes_consistent_outputs() {
        let out = std::env::temp_dir().join(format!("imsl-table2-test-{}", std::process::id()));
        let args = Table2Config {
            common: LoopArgs {
                world: "turntable".into(),
                max_actions: 12,
                ..LoopArgs::default()
            },
            seeds: 2,
            out: out.clone(),
        };
        let runs = run_table2(&args).expect("table2 runs");
        assert_eq!(runs.len(), 4);
        for r in &runs {
            assert_eq!(r.actions, 12, "capped before habituation");
            assert!(!r.habituated);
            assert_eq!(r.trace.len() as u64, r.actions);
            assert!(r.aspects >= 1);
            // The final (stopping) cycle may still add an aspect after the last action.
            assert!(r.trace.last().is_some_and(|t| t.aspects <= r.aspects));
            assert!(r.last_new_aspect <= r.actions);
        }
        let csv = table2_csv(&runs);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "strategy,seed,actions,aspects,last_new_aspect,habituated,m1"
        );
        assert_eq!(lines.len(), 5);
        let first: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(
            first[..6],
            [
                "im",
                "0",
                "12",
                &runs[0].aspects.to_string(),
                &runs[0].last_new_aspect.to_string(),
                "false"
            ]
        );
        let table = format_table2(&runs);
        let rows: Vec<&str> = table.lines().collect();
        assert_eq!(rows.len(), 1 + 2 + 1, "{table}");
        assert!(
            rows[3].starts_with("median") && rows[3].contains("0/2"),
            "{table}"
        );
        let panels = fig5_panels(&runs, 0.001, "turntable");
        assert_eq!(panels.len(), 2);
        assert_eq!(panels[0].series.len(), 2);
        assert_eq!(panels[1].series.len(), 6);
        // The 12 trace rows and the final M1.
        assert_eq!(panels[0].series[0].points.len(), 13);

        let text = table2(&args).expect("table2");
        assert_eq!(text, table, "the runs are deterministic");
        assert_eq!(
            std::fs::read_to_string(out.join("table2.csv")).expect("csv"),
            csv
        );
        let png = std::fs::read(out.join("table2.png")).expect("png");
        assert_eq!(&png[1..4], b"PNG");
        let _ = std::fs::remove_dir_all(&out);
    }
}
