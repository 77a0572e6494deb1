//! A run's configuration: the parameters and their defaults ([`LoopArgs`], `DEFAULT_*`),
//! [`RunSpec`] (what `imsl run` writes to `run.json` for its services) and [`Run`], the
//! validated form every mode and service builds its stages from.

use crate::run::clock::{ClockError, ClockSpec, Pacing};
use crate::run::mode::Mode;
use anyhow::{Context, Result, bail};
use imsl_common::driver::DriverSpec;
use imsl_common::learner::{LearnerConfig, LearnerParams};
use imsl_common::perception::aspects::{AspectConfig, AspectParams};
use imsl_common::perception::features::{FeatureParams, FeatureSpec};
use imsl_common::strategy;
use imsl_sim::world::World;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The exploration strategy of a run given none.
pub const DEFAULT_STRATEGY: &str = "im";
/// The seed of a run given none.
pub const DEFAULT_SEED: u64 = 0;
/// The output folder of a run given none.
pub const DEFAULT_OUT: &str = "imsl-out";
/// The frame rate of a free-running camera given none on the command line.
pub const DEFAULT_FPS: f64 = 30.0;
/// The run folder's description of the run, written by `imsl run` for its services.
pub const RUN_FILE: &str = "run.json";

/// Parameters shared by every command that runs the learning loop (`imsl run`, the experiments;
/// `cli` gives them their command-line form).
#[derive(Clone, Debug, PartialEq)]
pub struct LoopArgs {
    /// World: `room` (the paper's), `room-noisy`, `turntable`, or a world file (TOML).
    pub world: String,
    /// Habituation threshold on the largest residual reward (M1).
    pub threshold: f64,
    /// Most actions to take before stopping without habituation.
    pub max_actions: u64,
    /// Moving-average window of the reward, in units of belief mass.
    pub window: f64,
    /// Initial (uniformly high) reward of every new (aspect, action) pair.
    pub initial_reward: f64,
    /// Which rows of Algorithm 1 receive reward samples: belief-weighted, visited or literal.
    pub reading: String,
    /// How the initial reward leaves a row: window, sample or replace.
    pub initial_exit: String,
    /// The least weight Algorithm 2 gives an action.
    pub weight_floor: f64,
    /// Belief entries below this are read as 0 by the learner.
    pub belief_cut: f64,
    /// Sightings of a novel constellation before it becomes an aspect; `None`: the world's
    /// `[perception] confirm_views`, else the aspect bank's default.
    pub confirm_views: Option<u32>,
    /// How a pending sighting's belief is published: discounted or known.
    pub pending_belief: String,
    /// The lookahead strategy's planning horizon (steps).
    pub horizon: u32,
    /// Keep the run going after habituation and watch the model (`--watch`).
    pub watch: bool,
    /// Which rows the watch re-learns when it re-activates: action or rows.
    pub watch_relearn: String,
}

impl Default for LoopArgs {
    /// The defaults of the command line and of launch files (tests and experiments override
    /// the fields they vary).
    fn default() -> Self {
        let learner = LearnerParams::default();
        LoopArgs {
            world: "room".into(),
            threshold: 0.001,
            max_actions: 100_000,
            window: learner.window,
            initial_reward: learner.initial_reward,
            reading: "belief-weighted".into(),
            initial_exit: learner.initial_exit.to_string(),
            weight_floor: learner.weight_floor,
            belief_cut: learner.belief_cut,
            confirm_views: None,
            pending_belief: AspectParams::default().pending_belief.to_string(),
            horizon: learner.horizon,
            watch: false,
            watch_relearn: learner.watch_relearn.to_string(),
        }
    }
}

/// Everything that determines a run, as written to `run.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// Name isolating the run's iceoryx2 services.
    pub run: String,
    /// The world as the user named it (`room`, `turntable` or a file).
    pub world: String,
    /// The world file's text, so every service reads the same world.
    pub world_toml: String,
    pub strategy: String,
    pub seed: u64,
    pub mode: Mode,
    pub learner: LearnerParams,
    pub features: FeatureParams,
    pub aspects: AspectParams,
    pub camera: String,
    pub actuator: String,
    /// Lockstep or free-running camera (absent in older run files: lockstep).
    #[serde(default)]
    pub clock: ClockSpec,
}

/// A validated run.
pub struct Run {
    pub spec: RunSpec,
    pub world: World,
    pub learner: LearnerConfig,
    pub features: FeatureSpec,
    pub aspects: AspectConfig,
    pub camera: DriverSpec,
    pub actuator: DriverSpec,
    pub pacing: Pacing,
    /// `--record FILE.mcap`: where to record every topic, if anywhere.
    pub record: Option<std::path::PathBuf>,
}

/// Reads a world argument: a built-in name or a file; returns its TOML text.
pub fn world_text(arg: &str) -> Result<String> {
    if let Some(text) = imsl_sim::world::built_in(arg) {
        return Ok(text.to_string());
    }
    let path = Path::new(arg);
    std::fs::read_to_string(path).with_context(|| {
        format!(
            "reading world file {} (or use a built-in world: {})",
            path.display(),
            imsl_sim::world::BUILT_IN_NAMES
        )
    })
}

/// Reads and validates the run folder's `run.json`.
pub fn load_run(dir: &Path) -> Result<Run> {
    let path = dir.join(RUN_FILE);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let spec: RunSpec =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    spec.validate()
        .with_context(|| format!("validating {}", path.display()))
}

impl RunSpec {
    /// A spec from the loop arguments shared by `run` and the experiments.
    pub fn from_args(
        args: &LoopArgs,
        run: String,
        strategy: &str,
        seed: u64,
        mode: Mode,
        camera: &str,
        actuator: &str,
    ) -> Result<RunSpec> {
        let reading = args
            .reading
            .parse()
            .map_err(|e| anyhow::anyhow!("--reading: {e}"))?;
        let initial_exit = args
            .initial_exit
            .parse()
            .map_err(|e| anyhow::anyhow!("--initial-exit: {e}"))?;
        let watch_relearn = args
            .watch_relearn
            .parse()
            .map_err(|e| anyhow::anyhow!("--watch-relearn: {e}"))?;
        let learner = LearnerParams {
            window: args.window,
            initial_reward: args.initial_reward,
            initial_exit,
            reading,
            weight_floor: args.weight_floor,
            belief_cut: args.belief_cut,
            threshold: args.threshold,
            max_actions: Some(args.max_actions),
            horizon: args.horizon,
            watch: args.watch,
            watch_relearn,
        };
        let world_toml = world_text(&args.world)?;
        // The world's own confirm_views, when no option gives one (a world that does not load
        // is reported by `validate`).
        let world_confirm_views = World::from_toml_named(&world_toml, &args.world)
            .ok()
            .and_then(|w| w.confirm_views());
        Ok(RunSpec {
            run,
            world: args.world.clone(),
            world_toml,
            strategy: strategy.to_string(),
            seed,
            mode,
            learner,
            features: FeatureParams::default(),
            aspects: AspectParams {
                confirm_views: args
                    .confirm_views
                    .or(world_confirm_views)
                    .unwrap_or(AspectParams::default().confirm_views),
                pending_belief: args
                    .pending_belief
                    .parse()
                    .map_err(|e| anyhow::anyhow!("--pending-belief: {e}"))?,
                ..AspectParams::default()
            },
            camera: camera.to_string(),
            actuator: actuator.to_string(),
            clock: ClockSpec::Lockstep,
        })
    }

    /// Validates every part of the spec.
    pub fn validate(self) -> Result<Run> {
        let world = World::from_toml_named(&self.world_toml, &self.world)?;
        let learner = self.learner.validate().context("learner parameters")?;
        strategy::by_name(&self.strategy, &learner.strategy_options()).context("--strategy")?;
        let mut features = self.features.clone();
        features.border_px = world.border_px();
        let features = features.validate().context("feature parameters")?;
        let aspects = self
            .aspects
            .clone()
            .validate()
            .context("aspect parameters")?;
        let camera = DriverSpec::parse(&self.camera).context("--camera")?;
        if !camera.is_camera() {
            bail!("--camera: driver '{}' is not a camera", self.camera);
        }
        let actuator = DriverSpec::parse(&self.actuator).context("--actuator")?;
        if !actuator.is_actuator() {
            bail!("--actuator: driver '{}' is not an actuator", self.actuator);
        }
        let pacing = self.clock.validate()?;
        if pacing.is_free() && self.mode == Mode::Inproc {
            return Err(ClockError::Inproc.into());
        }
        Ok(Run {
            pacing,
            spec: self,
            world,
            learner,
            features,
            aspects,
            camera,
            actuator,
            record: None,
        })
    }
}

/// The room with the sim drivers, strategy `im` and `seed`, for `actions` actions, as a
/// process-set run named `fake`: the fixture the services' unit tests run their loops on.
#[cfg(test)]
pub(crate) fn test_room(actions: u64, seed: u64) -> Run {
    let args = LoopArgs {
        max_actions: actions,
        ..LoopArgs::default()
    };
    RunSpec::from_args(
        &args,
        "fake".into(),
        "im",
        seed,
        Mode::Processes,
        "sim",
        "sim",
    )
    .unwrap()
    .validate()
    .unwrap()
}
