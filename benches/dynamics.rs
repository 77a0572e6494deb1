//! Learning dynamics of the reward rule on a world's ground truth with perfect perception.
//!
//! This is an analysis tool, not the product loop: the learner sees a one-hot belief on the
//! true aspect of the simulated actuator's pose (aspects numbered in order of discovery, as
//! aspect inference numbers them), so thousands of runs take seconds and the effect of the
//! reward rule (reading, window, initial reward) and of the world's stochasticity (pan noise,
//! stuck moves) on Table I can be separated from perception.
//!
//! `cargo bench -p imsl-sim --bench dynamics -- [--world room] [--seeds 20]
//! [--thresholds 0.007,0.003,0.001] [--max-actions 100000] [--reading R] [--window W]
//! [--initial-reward X] [--initial-exit E] [--weight-floor F] [--noise-std S] [--p-stuck P]
//! [--belief-floor F] [--blame] [--sweep] [--rule-sweep]`
//!
//! Prints, per configuration, the median number of actions to reach each threshold for IM and
//! random and their ratio. `--sweep` runs the grid of readings and noise levels;
//! `--rule-sweep` the grid of the rule's open points (how the initial reward leaves a row, the
//! window, the weight floor) behind the defaults' table in docs/experiments.md.
//! `--belief-floor F` gives every other known aspect probability `F` before normalizing (the
//! real chain's Hough beliefs leave about 0.01 in all on the other aspects, see `belief_max` in
//! trace.csv). `--blame` also prints, summed over IM's runs, what held M1 while it was between
//! the two smallest thresholds: the share of those actions in which the largest reward was on a
//! row of the current aspect, and the mean belief mass that row had received so far.

use imsl_common::driver::ActuatorDriver as _;
use imsl_common::learner::{InitialExit, Learner, LearnerParams, Reading};
use imsl_common::rng::{Stream, stream_rng};
use imsl_sim::{AspectMap, SimActuator, Truth, World, tv_stats};
use rayon::prelude::*;
use std::collections::HashMap;
use std::process::ExitCode;

/// One learning configuration: the world's stochasticity and the reward rule.
#[derive(Clone, Debug)]
struct Setup {
    world: String,
    noise_std: Option<f64>,
    p_stuck: Option<f64>,
    reading: Reading,
    window: f64,
    initial_reward: f64,
    initial_exit: InitialExit,
    weight_floor: f64,
    belief_cut: f64,
    /// Probability mass given to every known aspect other than the true one (then normalized):
    /// models the small scores Hough inference leaves on the other aspects.
    floor: f64,
}

impl Setup {
    fn label(&self) -> String {
        let mut s = format!(
            "{} reading={} W={} R0={} exit={} weight-floor={}",
            self.world,
            self.reading,
            self.window,
            self.initial_reward,
            self.initial_exit,
            self.weight_floor
        );
        if let Some(n) = self.noise_std {
            s += &format!(" noise={n}");
        }
        if let Some(p) = self.p_stuck {
            s += &format!(" stuck={p}");
        }
        if self.floor > 0.0 {
            s += &format!(" floor={}", self.floor);
        }
        if self.belief_cut > 0.0 {
            s += &format!(" cut={}", self.belief_cut);
        }
        s
    }

    /// The world with the overrides applied (by editing the TOML, so validation still runs).
    fn world(&self) -> Result<World, String> {
        let base = World::from_arg(&self.world).map_err(|e| e.to_string())?;
        if self.noise_std.is_none() && self.p_stuck.is_none() {
            return Ok(base);
        }
        let text = match imsl_sim::world::built_in(&self.world) {
            Some(text) => text.to_string(),
            None => {
                std::fs::read_to_string(&self.world).map_err(|e| format!("{}: {e}", self.world))?
            }
        };
        let text: String = text
            .lines()
            .map(|l| {
                let key = l.split('=').next().unwrap_or("").trim();
                match (key, self.noise_std, self.p_stuck) {
                    ("noise_std", Some(n), _) => format!("noise_std = {n:?}"),
                    ("p_stuck", _, Some(p)) => format!("p_stuck = {p:?}"),
                    _ => l.to_string(),
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        World::from_toml_str(&text).map_err(|e| e.to_string())
    }
}

/// When M1 first fell below one threshold: actions taken and the model's mean TV distance
/// from the truth at that moment.
#[derive(Clone, Copy, Debug)]
struct Reached {
    actions: u64,
    tv_mean: f64,
}

/// What held M1 while it was between the two smallest thresholds, summed over actions.
#[derive(Clone, Copy, Debug, Default)]
struct Blame {
    /// Actions with M1 in that range.
    actions: u64,
    /// Of those, actions whose largest reward was on a row of the aspect just observed.
    on_current: u64,
    /// Sum over those actions of the belief mass the M1 row had received.
    mass: f64,
    /// Sum over those actions of the real visits (argmax observations) of the M1 row.
    visits: f64,
}

impl Blame {
    fn add(&mut self, o: &Blame) {
        self.actions += o.actions;
        self.on_current += o.on_current;
        self.mass += o.mass;
        self.visits += o.visits;
    }
}

/// M1's first fall below each threshold (None: not within the budget).
fn run(
    world: &World,
    truth: &Truth,
    setup: &Setup,
    strategy: &str,
    seed: u64,
    thresholds: &[f64],
    max_actions: u64,
) -> (Vec<Option<Reached>>, Blame) {
    let params = LearnerParams {
        window: setup.window,
        initial_reward: setup.initial_reward,
        initial_exit: setup.initial_exit,
        weight_floor: setup.weight_floor,
        belief_cut: setup.belief_cut,
        reading: setup.reading,
        threshold: thresholds.iter().copied().fold(f64::INFINITY, f64::min),
        max_actions: Some(max_actions),
        ..LearnerParams::default()
    };
    let config = params.validate().expect("valid learner parameters");
    let mut learner = Learner::new(world.actions().len(), config, strategy).expect("learner");
    let mut actuator = SimActuator::new(world, seed);
    let mut ids: HashMap<Option<usize>, usize> = HashMap::new();
    let mut reached: Vec<Option<Reached>> = vec![None; thresholds.len()];
    let mut map = AspectMap::new(truth.aspects().len());
    let mut sorted = thresholds.to_vec();
    sorted.sort_by(f64::total_cmp);
    let band = (sorted[0], sorted.get(1).copied().unwrap_or(f64::INFINITY));
    let mut blame = Blame::default();
    // Real visits per (aspect, action): the aspect observed before the action was taken.
    let mut visits: HashMap<(usize, usize), u64> = HashMap::new();
    let mut last: Option<(usize, usize)> = None;
    let mut k = 0u64;
    loop {
        let pose = actuator.pose();
        let next = ids.len();
        let true_aspect = truth.segment_aspect(pose);
        let id = *ids.entry(true_aspect).or_insert(next);
        if let Some(t) = true_aspect {
            map.observe(id, t);
        }
        let mut belief = vec![setup.floor; ids.len()];
        belief[id] = 1.0;
        let total: f64 = belief.iter().sum();
        belief.iter_mut().for_each(|p| *p /= total);
        let mut rng = stream_rng(seed, Stream::Learner, k);
        let d = learner
            .observe(k, &belief, false, &mut rng)
            .expect("observe");
        let taken = learner.actions_taken();
        if d.aspects > 0 && d.m1 >= band.0 && d.m1 < band.1 {
            let atg = learner.atg();
            let mut best = (0, 0, f64::NEG_INFINITY);
            for s in 0..atg.n_aspects() {
                for a in 0..atg.n_actions() {
                    if atg.reward(s, a) > best.2 {
                        best = (s, a, atg.reward(s, a));
                    }
                }
            }
            blame.actions += 1;
            blame.on_current += u64::from(best.0 == id);
            blame.mass += atg.total(best.0, best.1);
            blame.visits += visits.get(&(best.0, best.1)).copied().unwrap_or(0) as f64;
        }
        if let Some(prev) = last.take() {
            *visits.entry(prev).or_default() += 1;
        }
        for (r, &t) in reached.iter_mut().zip(thresholds) {
            if r.is_none() && d.aspects > 0 && d.m1 < t {
                let atg = learner.atg();
                let tv = tv_stats(
                    atg.n_aspects(),
                    atg.n_actions(),
                    |s, a| Some(atg.counts(s, a).to_vec()),
                    &map,
                    truth,
                );
                *r = Some(Reached {
                    actions: taken,
                    tv_mean: tv.mean,
                });
            }
        }
        let Some(a) = d.action else { break };
        last = Some((id, a));
        k += 1;
        actuator
            .execute(k, a as u32, world.actions()[a])
            .expect("sim execute");
    }
    (reached, blame)
}

fn median(mut v: Vec<u64>) -> f64 {
    v.sort_unstable();
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2] as f64
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2]) as f64
    }
}

/// Median over seeds per threshold; a run that missed a threshold counts as `max_actions`
/// and is reported with a `>` sign.
fn summarize(runs: &[Vec<Option<Reached>>], i: usize, max_actions: u64) -> String {
    let missed = runs.iter().filter(|r| r[i].is_none()).count();
    let m = median(actions(runs, i, max_actions));
    if missed * 2 >= runs.len() {
        format!(">{max_actions}")
    } else if missed > 0 {
        format!("{m:.0} ({missed} missed)")
    } else {
        format!("{m:.0}")
    }
}

/// Actions to threshold `i` per run, `max_actions` for a run that missed it.
fn actions(runs: &[Vec<Option<Reached>>], i: usize, max_actions: u64) -> Vec<u64> {
    runs.iter()
        .map(|r| r[i].map_or(max_actions, |x| x.actions))
        .collect()
}

/// Median TV mean over the runs that reached threshold `i`.
fn tv_median(runs: &[Vec<Option<Reached>>], i: usize) -> f64 {
    let mut v: Vec<f64> = runs
        .iter()
        .filter_map(|r| r[i].map(|x| x.tv_mean))
        .collect();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

fn evaluate(
    setup: &Setup,
    seeds: u64,
    thresholds: &[f64],
    max_actions: u64,
    show_blame: bool,
) -> Result<(), String> {
    let world = setup.world()?;
    let truth = Truth::new(&world);
    let mut cols = Vec::new();
    let mut medians = Vec::new();
    let mut blame = Blame::default();
    for strategy in ["im", "random"] {
        let results: Vec<(Vec<Option<Reached>>, Blame)> = (0..seeds)
            .into_par_iter()
            .map(|seed| {
                run(
                    &world,
                    &truth,
                    setup,
                    strategy,
                    seed,
                    thresholds,
                    max_actions,
                )
            })
            .collect();
        if strategy == "im" {
            results.iter().for_each(|(_, b)| blame.add(b));
        }
        let runs: Vec<Vec<Option<Reached>>> = results.into_iter().map(|(r, _)| r).collect();
        cols.push(
            (0..thresholds.len())
                .map(|i| {
                    format!(
                        "{} (tv {:.3})",
                        summarize(&runs, i, max_actions),
                        tv_median(&runs, i)
                    )
                })
                .collect::<Vec<_>>(),
        );
        medians.push(
            (0..thresholds.len())
                .map(|i| median(actions(&runs, i, max_actions)))
                .collect::<Vec<_>>(),
        );
    }
    println!("{}", setup.label());
    for (i, t) in thresholds.iter().enumerate() {
        println!(
            "  {t:<7} im {:>28}  random {:>28}  im/random {:.3}",
            cols[0][i],
            cols[1][i],
            medians[0][i] / medians[1][i]
        );
    }
    if show_blame && blame.actions > 0 {
        let n = blame.actions as f64;
        println!(
            "  im, M1 between the two smallest thresholds: {} actions over all seeds; the M1 row \
             was of the current aspect in {:.1}% of them, and had received {:.1} units of belief \
             mass from {:.1} real visits (means)",
            blame.actions,
            100.0 * blame.on_current as f64 / n,
            blame.mass / n,
            blame.visits / n
        );
    }
    Ok(())
}

fn value<T: std::str::FromStr>(args: &[String], name: &str) -> Result<Option<T>, String> {
    match args.iter().position(|a| a == name) {
        None => Ok(None),
        Some(i) => {
            let v = args
                .get(i + 1)
                .ok_or_else(|| format!("{name} needs a value"))?;
            v.parse()
                .map(Some)
                .map_err(|_| format!("{name}: cannot parse `{v}`"))
        }
    }
}

fn main_inner() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let seeds: u64 = value(&args, "--seeds")?.unwrap_or(20);
    let max_actions: u64 = value(&args, "--max-actions")?.unwrap_or(100_000);
    let thresholds: Vec<f64> = match value::<String>(&args, "--thresholds")? {
        None => vec![0.007, 0.003, 0.001],
        Some(s) => s
            .split(',')
            .map(|t| t.trim().parse().map_err(|_| format!("bad threshold `{t}`")))
            .collect::<Result<_, _>>()?,
    };
    let base = Setup {
        world: value(&args, "--world")?.unwrap_or_else(|| "room".to_string()),
        noise_std: value(&args, "--noise-std")?,
        p_stuck: value(&args, "--p-stuck")?,
        reading: value::<String>(&args, "--reading")?
            .map(|r| r.parse::<Reading>().map_err(|e| e.to_string()))
            .transpose()?
            .unwrap_or(Reading::BeliefWeighted),
        window: value(&args, "--window")?.unwrap_or(LearnerParams::default().window),
        initial_reward: value(&args, "--initial-reward")?
            .unwrap_or(LearnerParams::default().initial_reward),
        initial_exit: value::<String>(&args, "--initial-exit")?
            .map(|r| r.parse::<InitialExit>().map_err(|e| e.to_string()))
            .transpose()?
            .unwrap_or(LearnerParams::default().initial_exit),
        weight_floor: value(&args, "--weight-floor")?
            .unwrap_or(LearnerParams::default().weight_floor),
        belief_cut: value(&args, "--belief-cut")?.unwrap_or(LearnerParams::default().belief_cut),
        floor: value(&args, "--belief-floor")?.unwrap_or(0.0),
    };
    let blame = args.iter().any(|a| a == "--blame");
    let setups: Vec<Setup> = if args.iter().any(|a| a == "--sweep") {
        let mut v = Vec::new();
        for reading in Reading::ALL {
            for (noise, stuck) in [(None, None), (None, Some(0.0)), (Some(0.0), Some(0.0))] {
                v.push(Setup {
                    reading,
                    noise_std: noise,
                    p_stuck: stuck,
                    ..base.clone()
                });
            }
        }
        for window in [3.0, 30.0] {
            v.push(Setup {
                window,
                ..base.clone()
            });
        }
        v
    } else if args.iter().any(|a| a == "--rule-sweep") {
        let mut v = Vec::new();
        for initial_exit in InitialExit::ALL {
            for window in [3.0, 5.0, 10.0, 20.0] {
                for weight_floor in [0.0, 1e-4, 1e-3] {
                    v.push(Setup {
                        initial_exit,
                        window,
                        weight_floor,
                        ..base.clone()
                    });
                }
            }
        }
        v
    } else {
        vec![base]
    };
    println!(
        "learning dynamics on ground truth (one-hot beliefs), {seeds} seeds, median actions to \
         reach each threshold (budget {max_actions})"
    );
    for s in &setups {
        evaluate(s, seeds, &thresholds, max_actions, blame)?;
    }
    Ok(())
}

fn main() -> ExitCode {
    // `cargo bench` passes `--bench`; it is not one of ours and is ignored.
    match main_inner() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
