//! `imsl experiment alpha`: the paper's run-time comparison (Section III-D, Fig. 6). Is the
//! compute IM spends per decision worth the actions it saves, given how long an action takes?
//!
//! The learning runs are one run per (strategy, seed) through the real in-process chain, timed
//! around every stage call (`timing`): each gives its M1 trace against actions and its measured
//! compute time per control decision. Everything else is arithmetic over those runs:
//!
//! - `E` is the execution time of one action (`--execute-ms`), `C_s` the measured compute per
//!   decision of strategy `s` (median over its decisions), `N_s` its actions to the threshold
//!   (median over seeds).
//! - alpha is the paper's `E / (C_IM + E)`, the share of an IM action's time spent executing.
//!   The sweep holds the robot (`E`) fixed and varies IM's compute: at alpha, one IM action
//!   takes `E / alpha` (compute `E (1 - alpha) / alpha`), one random action `C_random + E`, so
//!   IM reaches the threshold after `N_IM E / alpha` seconds and random after
//!   `N_random (C_random + E)`.
//! - The crossover alpha is where these are equal, `N_IM E / (N_random (C_random + E))`; IM
//!   reaches the threshold sooner for every alpha above it and later below it. With
//!   `C_random = 0` it is `N_IM / N_random`, the paper's "about 1/20".
//! - The measured alpha is `E / (C_IM + E)` with this implementation's measured compute; IM
//!   pays off where it is above the crossover, i.e. on a robot whose action takes longer than
//!   `(N_IM C_IM - N_random C_random) / (N_random - N_IM)`.

use super::config::AlphaConfig;
use super::timing::{ComputeScope, StageTimes, run_timed};
use super::{actions_to_threshold, fan_out, median, seed_runs};
use crate::report::monitor::TraceRow;
use crate::report::outputs::write_text;
use crate::report::plot::{Panel, Series, plot_panels_log_x};
use anyhow::{Context, Result, bail};
use imsl_sim::world::WorldKind;
use plotters::style::RGBColor;
use std::fmt::Write as _;

/// Default execution time of one pan-head move (room world), in milliseconds: a pan-tilt unit
/// such as the FLIR PTU-D46 slews the room's mean random move (a third of the 1 rad range,
/// about 19 degrees) in about 0.15 s at its typical 120 deg/s with acceleration ramps, then
/// needs about 0.1 s to settle and one 30 Hz RGB-D frame (33 ms) taken after it settled.
pub const PAN_HEAD_EXECUTE_MS: f64 = 300.0;

/// Default execution time of one turntable move, in milliseconds: the mean random move of
/// the eight pi/4 bins is a quarter turn, which a stepper turntable carrying a loose object
/// turns in about 1.5 s at a gentle 60 deg/s (so the object does not slide), plus settling and
/// a frame.
pub const TURNTABLE_EXECUTE_MS: f64 = 2000.0;

/// The strategies the experiment compares: IM and its baseline.
pub const STRATEGIES: [&str; 2] = ["im", "random"];

/// The default execution time per action for a world's actuator, in milliseconds.
pub fn default_execute_ms(kind: WorldKind) -> f64 {
    match kind {
        WorldKind::Room => PAN_HEAD_EXECUTE_MS,
        WorldKind::Turntable => TURNTABLE_EXECUTE_MS,
    }
}

/// Seconds one IM action takes at `alpha` on a robot whose action executes in `execute_s`.
pub fn im_seconds_per_action(alpha: f64, execute_s: f64) -> f64 {
    execute_s / alpha
}

/// The crossover alpha: where IM's time to threshold `n_im * E / alpha` equals random's
/// `n_random * (C_random + E)`; IM is faster above it. A strategy that never reached the
/// threshold has `n` infinite: the crossover is then 0 when only random did not reach it (IM
/// faster at any alpha), infinite when only IM did not, and NaN when neither did.
pub fn crossover_alpha(n_im: f64, n_random: f64, compute_random_s: f64, execute_s: f64) -> f64 {
    n_im * execute_s / (n_random * (compute_random_s + execute_s))
}

/// The alpha of a robot whose action executes in `execute_s` when IM computes `compute_im_s`
/// per decision: `E / (C_IM + E)`.
pub fn measured_alpha(compute_im_s: f64, execute_s: f64) -> f64 {
    execute_s / (compute_im_s + execute_s)
}

/// Whether IM pays off for a given execution time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BreakEven {
    /// IM reaches the threshold sooner whenever an action takes longer than this (seconds).
    Above(f64),
    /// IM is sooner at any execution time (its fewer actions need less compute in total).
    Always,
    /// IM never is: it needs at least as many actions as random.
    Never,
    /// A strategy did not reach the threshold in every seed's median.
    Undefined,
}

/// The execution time above which IM reaches the threshold sooner than random, from
/// `n_im (C_IM + E) < n_random (C_random + E)`.
pub fn break_even(n_im: f64, n_random: f64, compute_im_s: f64, compute_random_s: f64) -> BreakEven {
    if !(n_im.is_finite() || n_random.is_finite()) || n_im.is_nan() || n_random.is_nan() {
        return BreakEven::Undefined;
    }
    if n_im >= n_random {
        return BreakEven::Never;
    }
    if !n_random.is_finite() {
        return BreakEven::Always;
    }
    let e = (n_im * compute_im_s - n_random * compute_random_s) / (n_random - n_im);
    if e > 0.0 {
        BreakEven::Above(e)
    } else {
        BreakEven::Always
    }
}

/// One learning run of the experiment.
pub struct AlphaRun {
    pub strategy: String,
    pub seed: u64,
    pub trace: Vec<TraceRow>,
    pub times: StageTimes,
    /// Actions before M1 first fell below the threshold (`None`: never, within the cap).
    pub actions: Option<u64>,
}

/// One strategy's figures over its runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cost {
    /// Median over seeds of the actions to the threshold (infinite for a run that never got
    /// there, so the median is infinite when half the runs or more did not).
    pub actions: f64,
    /// Median compute per decision over all decisions of all its runs, in seconds.
    pub compute_s: f64,
}

/// The figures of `strategy` over `runs` under `scope`.
pub fn cost(runs: &[AlphaRun], strategy: &str, scope: ComputeScope) -> Cost {
    let mine = || runs.iter().filter(|r| r.strategy == strategy);
    let mut actions: Vec<f64> = mine()
        .map(|r| r.actions.map_or(f64::INFINITY, |n| n as f64))
        .collect();
    let mut compute: Vec<f64> = mine().flat_map(|r| r.times.compute(scope)).collect();
    Cost {
        actions: median(&mut actions),
        compute_s: median(&mut compute),
    }
}

/// Runs one timed learning run per (strategy, seed), `args.jobs` at a time.
pub fn run_alpha(args: &AlphaConfig) -> Result<Vec<AlphaRun>> {
    if args.seeds == 0 || args.jobs == 0 {
        bail!("alpha needs at least one seed and one job");
    }
    for s in STRATEGIES {
        if !args.strategies.iter().any(|x| x == s) {
            bail!("--strategies must include {s} (the crossover compares im with random)");
        }
    }
    let names: Vec<&str> = args.strategies.iter().map(String::as_str).collect();
    let runs = seed_runs("alpha", &args.common, &names, args.seeds)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs)
        .build()
        .context("starting the worker threads")?;
    let threshold = args.common.threshold;
    pool.install(|| {
        fan_out(&runs, |run| {
            let timed = run_timed(run)?;
            let trace = timed.result.monitor.rows().to_vec();
            let habituated = timed.result.learner.habituated();
            Ok(AlphaRun {
                strategy: run.spec.strategy.clone(),
                seed: run.spec.seed,
                actions: actions_to_threshold(&trace, threshold, habituated),
                trace,
                times: timed.times,
            })
        })
    })
}

/// What the experiment concludes from its runs.
#[derive(Clone, Debug, PartialEq)]
pub struct AlphaReport {
    pub execute_s: f64,
    pub scope: ComputeScope,
    pub im: Cost,
    pub random: Cost,
    pub crossover: f64,
    pub measured: f64,
    pub break_even: BreakEven,
}

impl AlphaReport {
    /// The conclusions from the runs' costs.
    pub fn new(im: Cost, random: Cost, execute_s: f64, scope: ComputeScope) -> Self {
        AlphaReport {
            execute_s,
            scope,
            im,
            random,
            crossover: crossover_alpha(im.actions, random.actions, random.compute_s, execute_s),
            measured: measured_alpha(im.compute_s, execute_s),
            break_even: break_even(im.actions, random.actions, im.compute_s, random.compute_s),
        }
    }
}

/// `alpha.csv`: per alpha (the sweep, then the measured alpha) and run, the time to threshold.
pub fn alpha_csv(runs: &[AlphaRun], report: &AlphaReport, alphas: &[f64]) -> String {
    let mut csv = String::from(
        "alpha,strategy,seed,source,actions_to_threshold,compute_ms,execute_ms,seconds_per_action,seconds_to_threshold\n",
    );
    let e = report.execute_s;
    let points = alphas
        .iter()
        .map(|a| (*a, "sweep"))
        .chain(std::iter::once((report.measured, "measured")));
    for (alpha, source) in points {
        for run in runs {
            // The sweep's alpha is IM's; every other strategy runs at its measured compute.
            let per_action = match run.strategy.as_str() {
                "im" => im_seconds_per_action(alpha, e),
                "random" => report.random.compute_s + e,
                other => cost(runs, other, report.scope).compute_s + e,
            };
            let n = run.actions.map_or(f64::INFINITY, |n| n as f64);
            let _ = writeln!(
                csv,
                "{},{},{},{},{},{},{},{},{}",
                alpha,
                run.strategy,
                run.seed,
                source,
                run.actions.map_or("inf".to_string(), |n| n.to_string()),
                (per_action - e) * 1e3,
                e * 1e3,
                per_action,
                n * per_action
            );
        }
    }
    csv
}

/// `compute.csv`: per run, the median time per decision of every stage, in milliseconds, and
/// the compute per decision under the chosen scope (median and mean).
pub fn compute_csv(runs: &[AlphaRun], scope: ComputeScope) -> String {
    let mut csv = String::from(
        "strategy,seed,decisions,camera_ms,features_ms,aspects_ms,learner_ms,scope,compute_ms,compute_ms_mean\n",
    );
    let ms = |xs: &[f64]| median(&mut xs.to_vec()) * 1e3;
    for r in runs {
        let t = &r.times;
        let compute = t.compute(scope);
        let mean = compute.iter().sum::<f64>() / compute.len().max(1) as f64;
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{}",
            r.strategy,
            r.seed,
            t.learner.len(),
            ms(&t.camera),
            ms(&t.features),
            ms(&t.aspects),
            ms(&t.learner),
            scope.name(),
            ms(&compute),
            mean * 1e3
        );
    }
    csv
}

/// Colours of the IM curves, one per alpha (random is green, as in the paper).
const IM_COLOURS: [RGBColor; 8] = [
    RGBColor(8, 48, 107),
    RGBColor(31, 119, 180),
    RGBColor(107, 174, 214),
    RGBColor(148, 103, 189),
    RGBColor(214, 39, 40),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];
const RANDOM_COLOUR: RGBColor = RGBColor(44, 160, 44);
/// Colours of the other strategies' curves.
const OTHER_COLOURS: [RGBColor; 4] = [
    RGBColor(0, 0, 0),
    RGBColor(188, 189, 34),
    RGBColor(127, 127, 127),
    RGBColor(23, 190, 207),
];

/// Milliseconds of `s` seconds, with three decimals below 1 ms.
fn fmt_ms(s: f64) -> String {
    let ms = s * 1e3;
    if ms < 1.0 {
        format!("{ms:.3}")
    } else {
        format!("{ms:.1}")
    }
}

/// Fig. 6: log M1 against wall time (seed 0), random once and IM once per alpha and at the
/// measured alpha.
pub fn alpha_panel(
    runs: &[AlphaRun],
    report: &AlphaReport,
    alphas: &[f64],
    world: &str,
    threshold: f64,
) -> Panel {
    let e = report.execute_s;
    let curve = |trace: &[TraceRow], per_action: f64| -> Vec<(f64, f64)> {
        trace
            .iter()
            .enumerate()
            .map(|(i, r)| ((i + 1) as f64 * per_action, r.m1))
            .collect()
    };
    let seed0 = |s: &str| runs.iter().find(|r| r.strategy == s && r.seed == 0);
    let mut series = Vec::new();
    if let Some(r) = seed0("random") {
        series.push(Series {
            label: format!(
                "random: {} ms compute + {:.0} ms execute per action",
                fmt_ms(report.random.compute_s),
                e * 1e3
            ),
            colour: RANDOM_COLOUR,
            points: curve(&r.trace, report.random.compute_s + e),
        });
    }
    if let Some(r) = seed0("im") {
        let measured = std::iter::once((report.measured, true));
        for (i, (alpha, is_measured)) in alphas
            .iter()
            .map(|a| (*a, false))
            .chain(measured)
            .enumerate()
        {
            let per_action = im_seconds_per_action(alpha, e);
            let label = if is_measured {
                format!(
                    "IM, measured alpha {alpha:.6} ({} ms compute)",
                    fmt_ms(report.im.compute_s)
                )
            } else {
                format!(
                    "IM, alpha {alpha} ({:.0} ms compute)",
                    (per_action - e) * 1e3
                )
            };
            series.push(Series {
                label,
                colour: IM_COLOURS[i % IM_COLOURS.len()],
                points: curve(&r.trace, per_action),
            });
        }
    }
    // Every other strategy once, at its measured compute.
    let mut k = 0;
    for r in runs.iter().filter(|r| r.seed == 0) {
        if STRATEGIES.contains(&r.strategy.as_str()) {
            continue;
        }
        let c = cost(runs, &r.strategy, report.scope);
        series.push(Series {
            label: format!(
                "{}: {} ms compute + {:.0} ms execute per action",
                r.strategy,
                fmt_ms(c.compute_s),
                e * 1e3
            ),
            colour: OTHER_COLOURS[k % OTHER_COLOURS.len()],
            points: curve(&r.trace, c.compute_s + e),
        });
        k += 1;
    }
    Panel {
        title: format!(
            "M1 against wall time, {world} seed 0: {:.0} ms/action, crossover alpha {:.4}",
            e * 1e3,
            report.crossover
        ),
        x_label: "wall time (s, log scale); alpha = execute / (compute + execute) of one IM action"
            .into(),
        y_label: "M1, largest residual reward (log scale)".into(),
        log_y: true,
        series,
        hline: Some((threshold, format!("habituation threshold {threshold}"))),
    }
}

fn describe_cost(name: &str, runs: &[AlphaRun], c: &Cost) -> String {
    let n = runs.iter().filter(|r| r.strategy == name).count();
    let reached = runs
        .iter()
        .filter(|r| r.strategy == name && r.actions.is_some())
        .count();
    format!(
        "{name:<8} {n:>5} {:>9} {:>22} {:>14.3}",
        format!("{reached}/{n}"),
        if c.actions.is_finite() {
            format!("{:.0}", c.actions)
        } else {
            "not reached".into()
        },
        c.compute_s * 1e3
    )
}

/// The printed report.
pub fn format_report(
    runs: &[AlphaRun],
    report: &AlphaReport,
    alphas: &[f64],
    execute_note: &str,
) -> String {
    let mut out = String::new();
    let e = report.execute_s;
    let _ = writeln!(
        out,
        "{:<8} {:>5} {:>9} {:>22} {:>14}",
        "strategy", "runs", "reached", "actions to threshold", "compute ms"
    );
    let _ = writeln!(out, "{}", describe_cost("im", runs, &report.im));
    let _ = writeln!(out, "{}", describe_cost("random", runs, &report.random));
    let mut others: Vec<&str> = Vec::new();
    for r in runs {
        if !STRATEGIES.contains(&r.strategy.as_str()) && !others.contains(&r.strategy.as_str()) {
            others.push(&r.strategy);
        }
    }
    for s in others {
        let c = cost(runs, s, report.scope);
        let _ = writeln!(out, "{}", describe_cost(s, runs, &c));
    }
    let _ = writeln!(
        out,
        "compute per decision: {} (median over decisions); execute per action: {:.0} ms ({execute_note})",
        match report.scope {
            ComputeScope::Chain => "feature extraction + aspect inference + learner",
            ComputeScope::Decision => "learner only",
        },
        e * 1e3
    );
    let _ = writeln!(
        out,
        "{:>10} {:>16} {:>14} {:>16} {:>10}",
        "alpha", "IM compute ms", "IM s", "random s", "IM/random"
    );
    let t_random = report.random.actions * (report.random.compute_s + e);
    for (alpha, tag) in alphas
        .iter()
        .map(|a| (*a, ""))
        .chain(std::iter::once((report.measured, " (measured)")))
    {
        let per = im_seconds_per_action(alpha, e);
        let t_im = report.im.actions * per;
        let _ = writeln!(
            out,
            "{:>10.6} {:>16.3} {:>14.1} {:>16.1} {:>10.3}{tag}",
            alpha,
            (per - e) * 1e3,
            t_im,
            t_random,
            t_im / t_random
        );
    }
    let _ = writeln!(out, "crossover alpha: {:.4}", report.crossover);
    let _ = writeln!(
        out,
        "  (IM reaches the threshold sooner than random when alpha = execute/(compute+execute) is above it)"
    );
    let _ = writeln!(
        out,
        "measured alpha: {:.6} (IM compute {:.3} ms + execute {:.0} ms per action)",
        report.measured,
        report.im.compute_s * 1e3,
        e * 1e3
    );
    let verdict = match report.break_even {
        BreakEven::Above(s) => {
            format!("IM pays off on a robot whose action takes longer than {:.3} ms", s * 1e3)
        }
        BreakEven::Always => {
            "IM pays off on a robot whose action takes longer than 0 ms (at any execution time: its fewer actions need less compute in total than random's)".into()
        }
        BreakEven::Never => {
            "IM does not pay off at any execution time: it needs at least as many actions as random".into()
        }
        BreakEven::Undefined => {
            "IM's pay-off is undefined: neither strategy reached the threshold (raise --max-actions or the threshold)".into()
        }
    };
    let _ = writeln!(out, "{verdict}");
    out
}

/// Runs the experiment, writes `alpha.csv`, `compute.csv` and `alpha.png` under `args.out`,
/// and returns the printed report.
pub fn alpha(args: &AlphaConfig) -> Result<String> {
    if let Some(a) = args
        .alphas
        .iter()
        .find(|a| !(a.is_finite() && **a > 0.0 && **a <= 1.0))
    {
        bail!("--alphas: {a} is not in (0, 1]");
    }
    if let Some(e) = args.execute_ms
        && !(e.is_finite() && e > 0.0)
    {
        bail!("--execute-ms: {e} is not a finite number of milliseconds > 0");
    }
    let runs = run_alpha(args)?;
    let world = crate::run::config::world_text(&args.common.world).and_then(|t| {
        Ok(imsl_sim::world::World::from_toml_named(
            &t,
            &args.common.world,
        )?)
    })?;
    let (execute_ms, note) = match args.execute_ms {
        Some(ms) => (ms, "--execute-ms".to_string()),
        None => {
            let kind = world.kind();
            let what = match kind {
                WorldKind::Room => "pan head",
                WorldKind::Turntable => "turntable",
            };
            (default_execute_ms(kind), format!("default for a {what}"))
        }
    };
    let report = AlphaReport::new(
        cost(&runs, "im", args.compute),
        cost(&runs, "random", args.compute),
        execute_ms * 1e-3,
        args.compute,
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    write_text(
        &args.out.join("alpha.csv"),
        &alpha_csv(&runs, &report, &args.alphas),
    )?;
    write_text(
        &args.out.join("compute.csv"),
        &compute_csv(&runs, args.compute),
    )?;
    plot_panels_log_x(
        &args.out.join("alpha.png"),
        &[alpha_panel(
            &runs,
            &report,
            &args.alphas,
            world.name(),
            args.common.threshold,
        )],
    )?;
    Ok(format_report(&runs, &report, &args.alphas, &note))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::tests::trace;
    use crate::run::config::LoopArgs;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
    }

    /// Hand-computed: IM takes 100 actions, random 2000; random computes 1 ms per decision,
    /// IM 50 ms; an action executes in 300 ms.
    #[test]
    fn crossover_and_break_even_by_hand() {
        let (n_im, n_r, c_im, c_r, e) = (100.0, 2000.0, 0.050, 0.001, 0.300);
        // alpha* = 100 * 0.3 / (2000 * 0.301) = 30 / 602.
        let a = crossover_alpha(n_im, n_r, c_r, e);
        assert!(close(a, 30.0 / 602.0), "{a}");
        // At alpha*, both reach the threshold at the same time: 2000 * 0.301 = 602 s.
        assert!(close(n_im * im_seconds_per_action(a, e), 602.0));
        assert!(close(n_r * (c_r + e), 602.0));
        // Random's compute 0: the paper's N_IM / N_random = 1/20.
        assert!(close(crossover_alpha(n_im, n_r, 0.0, e), 0.05));
        // Measured alpha: 0.3 / 0.35.
        assert!(close(measured_alpha(c_im, e), 0.3 / 0.35));
        // Break-even execution time: (100 * 0.05 - 2000 * 0.001) / 1900 = 3 / 1900 s.
        match break_even(n_im, n_r, c_im, c_r) {
            BreakEven::Above(s) => assert!(close(s, 3.0 / 1900.0), "{s}"),
            other => panic!("{other:?}"),
        }
        // At that execution time the measured alpha is exactly the crossover.
        let e_star = 3.0 / 1900.0;
        assert!(close(
            measured_alpha(c_im, e_star),
            crossover_alpha(n_im, n_r, c_r, e_star)
        ));
    }

    #[test]
    fn break_even_edge_cases() {
        // IM computes no more than random per action: it pays off at any execution time.
        assert_eq!(break_even(100.0, 2000.0, 0.010, 0.010), BreakEven::Always);
        assert_eq!(break_even(2000.0, 2000.0, 0.0, 0.0), BreakEven::Never);
        assert_eq!(break_even(10.0, f64::INFINITY, 1.0, 0.0), BreakEven::Always);
        assert_eq!(break_even(f64::INFINITY, 10.0, 1.0, 0.0), BreakEven::Never);
        assert_eq!(
            break_even(f64::INFINITY, f64::INFINITY, 1.0, 0.0),
            BreakEven::Undefined
        );
        assert_eq!(crossover_alpha(10.0, f64::INFINITY, 0.0, 0.3), 0.0);
        assert!(crossover_alpha(f64::INFINITY, f64::INFINITY, 0.0, 0.3).is_nan());
    }

    fn synthetic(strategy: &str, seed: u64, m1: &[f64], compute_s: f64) -> AlphaRun {
        let n = m1.len() + 1;
        let trace = trace(m1);
        AlphaRun {
            strategy: strategy.into(),
            seed,
            actions: actions_to_threshold(&trace, 0.1, false),
            trace,
            times: StageTimes {
                camera: vec![1.0; n],
                features: vec![compute_s * 0.75; n],
                aspects: vec![compute_s * 0.25; n],
                learner: vec![0.0; n],
            },
        }
    }

    /// The CSV rows are the runs' actions times the per-action time of each alpha.
    #[test]
    fn csv_rows_follow_from_the_runs() {
        let runs = vec![
            synthetic("im", 0, &[1.0, 0.5, 0.05], 0.008),
            synthetic("random", 0, &[1.0, 0.9, 0.8, 0.5, 0.2, 0.01], 0.004),
        ];
        let im = cost(&runs, "im", ComputeScope::Chain);
        let random = cost(&runs, "random", ComputeScope::Chain);
        assert_eq!(im.actions, 2.0);
        assert_eq!(random.actions, 5.0);
        assert!(close(im.compute_s, 0.008));
        assert_eq!(cost(&runs, "im", ComputeScope::Decision).compute_s, 0.0);
        let report = AlphaReport::new(im, random, 0.2, ComputeScope::Chain);
        // 2 * 0.2 / (5 * 0.204)
        assert!(close(report.crossover, 0.4 / 1.02));
        let csv = alpha_csv(&runs, &report, &[0.5, 0.1]);
        let lines: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
        assert_eq!(
            lines[0],
            [
                "alpha",
                "strategy",
                "seed",
                "source",
                "actions_to_threshold",
                "compute_ms",
                "execute_ms",
                "seconds_per_action",
                "seconds_to_threshold"
            ]
        );
        // Two sweep alphas and the measured one, two runs each.
        assert_eq!(lines.len(), 1 + 3 * 2);
        let num = |s: &str| s.parse::<f64>().expect("number");
        let im_half = &lines[1];
        assert_eq!((im_half[0], im_half[1], im_half[3]), ("0.5", "im", "sweep"));
        assert_eq!(im_half[4], "2");
        assert!(
            close(num(im_half[5]), 200.0),
            "IM compute at alpha 1/2 is E"
        );
        assert!(close(num(im_half[8]), 2.0 * 0.4));
        let random_tenth = &lines[4];
        assert_eq!((random_tenth[0], random_tenth[1]), ("0.1", "random"));
        assert!(close(num(random_tenth[8]), 5.0 * 0.204));
        let measured = &lines[5];
        assert_eq!(measured[3], "measured");
        assert!(close(num(measured[0]), 0.2 / 0.208));
        assert!(close(num(measured[5]), 8.0));
        assert!(close(num(measured[8]), 2.0 * 0.208));
        let text = format_report(&runs, &report, &[0.5, 0.1], "test");
        assert!(
            text.contains(&format!("crossover alpha: {:.4}", 0.4 / 1.02)),
            "{text}"
        );
        // Break-even: (2 * 0.008 - 5 * 0.004) / 3 < 0, so IM pays off at any execution time.
        assert!(text.contains("longer than 0 ms"), "{text}");
        let compute = compute_csv(&runs, ComputeScope::Chain);
        let row: Vec<&str> = compute.lines().nth(1).expect("a row").split(',').collect();
        assert_eq!((row[0], row[2], row[7]), ("im", "4", "chain"));
        assert!(close(num(row[8]), 8.0) && close(num(row[9]), 8.0));
    }

    /// A small real run: both strategies through the timed chain, files written and consistent.
    #[test]
    fn a_small_alpha_experiment_writes_consistent_files() {
        let out = std::env::temp_dir().join(format!("imsl-alpha-test-{}", std::process::id()));
        let args = AlphaConfig {
            common: LoopArgs {
                // The former room, whose six aspects IM reaches within the cap (in the paper's
                // room two aspects are the outcome of one bin each).
                world: "room-noisy".into(),
                // M1 falls below 1 once every (aspect, action) pair has been tried.
                threshold: 1.0,
                max_actions: 120,
                window: 2.0,
                ..LoopArgs::default()
            },
            seeds: 1,
            strategies: ["im", "random", "lookahead"].map(String::from).to_vec(),
            execute_ms: None,
            alphas: vec![0.5, 0.05],
            compute: ComputeScope::Chain,
            jobs: 2,
            out: out.clone(),
        };
        let text = alpha(&args).expect("alpha experiment");
        assert!(text.contains("crossover alpha: "), "{text}");
        assert!(text.contains("default for a pan head"), "{text}");
        assert!(
            text.contains("lookahead"),
            "the planner's compute is reported: {text}"
        );
        let csv = std::fs::read_to_string(out.join("alpha.csv")).expect("alpha.csv");
        let rows: Vec<Vec<String>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(String::from).collect())
            .collect();
        assert_eq!(rows.len(), 3 * 3);
        for r in &rows {
            assert_eq!(r[6], "300");
            let per: f64 = r[7].parse().expect("seconds per action");
            if r[4] == "inf" {
                assert_eq!(r[8], "inf");
            } else {
                let n: f64 = r[4].parse().expect("actions");
                assert!(close(r[8].parse::<f64>().expect("seconds"), n * per));
            }
        }
        // IM visits every pair within the cap on this world.
        assert!(rows.iter().any(|r| r[1] == "im" && r[4] != "inf"), "{csv}");
        let compute = std::fs::read_to_string(out.join("compute.csv")).expect("compute.csv");
        assert_eq!(compute.lines().count(), 4);
        let bad = AlphaConfig {
            strategies: vec!["im".into(), "pig".into()],
            ..args.clone()
        };
        let e = run_alpha(&bad).err().expect("random is required");
        assert!(e.to_string().contains("must include random"), "{e}");
        let png = std::fs::read(out.join("alpha.png")).expect("alpha.png");
        assert_eq!(&png[1..4], b"PNG");
        let _ = std::fs::remove_dir_all(&out);
    }
}
