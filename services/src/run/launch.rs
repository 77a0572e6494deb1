//! Launch files: the process set of a run as TOML (the five services with their drivers, the
//! run's parameters, restart policies, CPU affinity, scheduling, topic deadlines), validated on
//! load into typed values. `imsl run` builds the same [`Launch`] from its arguments, so both go
//! through one supervisor.
//!
//! Relative paths in a launch file (a world file, `replay:FILE`, `out`) are relative to the
//! folder of the launch file, so a unit started from any working directory finds them.

use crate::cli::{Command, RunArgs, Service};
use crate::node::freerun::{ClockArg, ClockSpec};
use crate::run::config::{Run, RunSpec};
use imsl_common::driver::DriverSpec;
use imsl_common::learner::{LearnerParams, Reading};
use imsl_common::msg::Topic;
use imsl_common::perception::aspects::AspectParams;
use imsl_common::perception::features::FeatureParams;
use imsl_sim::world::World;
use imsl_transport::validate_run_name;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Highest CPU index an affinity list may name (the size of the kernel's default `cpu_set_t`).
pub const MAX_CPU: usize = 1023;
/// The exit status of a service that cannot run with the configuration it was given (a
/// required real-time priority that is not permitted): supervisors do not restart it
/// (`RestartPreventExitStatus=` in the systemd units), since a restart would fail the same way.
pub const EXIT_CONFIG: u8 = 78;
/// Restart policy of `imsl run`: on failure, 100 ms doubling up to 5 s, 20 restarts.
pub const DEFAULT_BACKOFF: Backoff = Backoff {
    initial: Duration::from_millis(100),
    max: Duration::from_secs(5),
    max_restarts: 20,
};
/// Deadline of every topic unless the launch file sets one: a cycle taking longer than this
/// counts as a stall.
pub const DEFAULT_DEADLINE: Duration = Duration::from_secs(10);
/// Shortest deadline a launch file may set.
const MIN_DEADLINE_MS: u64 = 10;
/// Longest backoff or deadline a launch file may set (one day).
const MAX_MS: u64 = 86_400_000;

/// A launch file that could not be read or is not valid.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// The file could not be read.
    #[error("cannot read launch file {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The text is not valid TOML or does not fit the schema.
    #[error("launch file {origin}: {key}: {message}")]
    Syntax {
        origin: String,
        key: String,
        message: String,
    },
    /// A value is out of range or inconsistent with another.
    #[error("launch file {origin}: {key} = {value}: expected {expected}")]
    Invalid {
        origin: String,
        key: String,
        value: String,
        expected: String,
    },
}

impl LaunchError {
    /// The key path the error is about (`services.camera.affinity`), empty for a read error.
    pub fn key(&self) -> &str {
        match self {
            LaunchError::Read { .. } => "",
            LaunchError::Syntax { key, .. } | LaunchError::Invalid { key, .. } => key,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The file as written.

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct LaunchToml {
    #[serde(default)]
    run: RunToml,
    #[serde(default)]
    defaults: PlacementToml,
    #[serde(default)]
    services: ServicesToml,
    #[serde(default)]
    health: HealthToml,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunToml {
    name: Option<String>,
    world: Option<String>,
    strategy: Option<String>,
    threshold: Option<f64>,
    seed: Option<u64>,
    max_actions: Option<u64>,
    reading: Option<String>,
    window: Option<f64>,
    initial_reward: Option<f64>,
    initial_exit: Option<String>,
    weight_floor: Option<f64>,
    belief_cut: Option<f64>,
    confirm_views: Option<u32>,
    pending_belief: Option<String>,
    out: Option<PathBuf>,
    clock: Option<ClockToml>,
    fps: Option<f64>,
}

/// `run.clock`: as `imsl run --clock`.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(rename_all = "lowercase")]
enum ClockToml {
    Auto,
    Lockstep,
    Free,
}

impl From<ClockToml> for ClockArg {
    fn from(c: ClockToml) -> ClockArg {
        match c {
            ClockToml::Auto => ClockArg::Auto,
            ClockToml::Lockstep => ClockArg::Lockstep,
            ClockToml::Free => ClockArg::Free,
        }
    }
}

/// Settings every service may have (`[defaults]` and each `[services.X]`).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlacementToml {
    restart: Option<RestartToml>,
    affinity: Option<Vec<i64>>,
    scheduling: Option<SchedulingToml>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ServiceToml {
    driver: Option<String>,
    restart: Option<RestartToml>,
    affinity: Option<Vec<i64>>,
    scheduling: Option<SchedulingToml>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ServicesToml {
    camera: Option<ServiceToml>,
    #[serde(rename = "feature-extraction", alias = "features")]
    feature_extraction: Option<ServiceToml>,
    #[serde(rename = "aspect-inference", alias = "aspects")]
    aspect_inference: Option<ServiceToml>,
    learner: Option<ServiceToml>,
    actuator: Option<ServiceToml>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum RestartPolicyToml {
    Never,
    OnFailure,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RestartToml {
    policy: RestartPolicyToml,
    initial_backoff_ms: Option<u64>,
    max_backoff_ms: Option<u64>,
    max_restarts: Option<u32>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SchedulingToml {
    policy: SchedPolicy,
    priority: i64,
    #[serde(default)]
    required: bool,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct HealthToml {
    deadline_ms: Option<u64>,
    #[serde(default)]
    deadlines: DeadlinesToml,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DeadlinesToml {
    actuator_state: Option<u64>,
    frame: Option<u64>,
    features: Option<u64>,
    belief: Option<u64>,
    command: Option<u64>,
}

// ---------------------------------------------------------------------------------------------
// The validated launch.

/// What the supervisor does when a service exits with a failure (or stops producing).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Restart {
    /// Leave it stopped (a stall is reported only).
    Never,
    /// Restart it after a backoff.
    OnFailure(Backoff),
}

/// Delays between restarts: `initial`, doubling per consecutive failure up to `max`; the run is
/// abandoned after `max_restarts` restarts of one service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Backoff {
    pub initial: Duration,
    pub max: Duration,
    pub max_restarts: u32,
}

impl Backoff {
    /// The delay before restart number `consecutive` (1 for the first after a healthy run).
    pub fn delay(&self, consecutive: u32) -> Duration {
        let doublings = consecutive.saturating_sub(1).min(31);
        self.initial
            .checked_mul(1u32 << doublings)
            .unwrap_or(self.max)
            .min(self.max)
    }
}

/// A real-time scheduling policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SchedPolicy {
    /// `SCHED_FIFO`.
    Fifo,
    /// `SCHED_RR`.
    Rr,
}

impl SchedPolicy {
    /// The name in launch files, systemd units and `--sched`.
    pub fn name(self) -> &'static str {
        match self {
            SchedPolicy::Fifo => "fifo",
            SchedPolicy::Rr => "rr",
        }
    }
}

/// Real-time scheduling of a service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Scheduling {
    pub policy: SchedPolicy,
    /// 1 (lowest) to 99.
    pub priority: u8,
    /// Whether the service refuses to run without it (else it warns and runs unprioritised).
    pub required: bool,
}

impl Scheduling {
    /// The `--sched` form: `fifo:20`, `rr:5:required`.
    pub fn arg(&self) -> String {
        let required = if self.required { ":required" } else { "" };
        format!("{}:{}{required}", self.policy.name(), self.priority)
    }

    /// Parses the `--sched` form.
    pub fn parse_arg(arg: &str) -> Result<Scheduling, String> {
        let expected = "POLICY:PRIORITY[:required] with POLICY fifo or rr and PRIORITY 1-99";
        let bad = || format!("--sched {arg}: expected {expected}");
        let mut parts = arg.split(':');
        let policy = match parts.next() {
            Some("fifo") => SchedPolicy::Fifo,
            Some("rr") => SchedPolicy::Rr,
            _ => return Err(bad()),
        };
        let priority = parts
            .next()
            .and_then(|p| p.parse::<u8>().ok())
            .filter(|p| (1..=99).contains(p))
            .ok_or_else(bad)?;
        let required = match parts.next() {
            None => false,
            Some("required") => true,
            Some(_) => return Err(bad()),
        };
        if parts.next().is_some() {
            return Err(bad());
        }
        Ok(Scheduling {
            policy,
            priority,
            required,
        })
    }
}

/// A set of CPU cores (sorted, unique, each at most [`MAX_CPU`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CpuSet(Vec<usize>);

impl CpuSet {
    /// The cores, ascending.
    pub fn cores(&self) -> &[usize] {
        &self.0
    }

    /// The `--cpus` form: `0,1`.
    pub fn arg(&self) -> String {
        let cores: Vec<String> = self.0.iter().map(|c| c.to_string()).collect();
        cores.join(",")
    }

    /// Parses the `--cpus` form.
    pub fn parse_arg(arg: &str) -> Result<CpuSet, String> {
        let values: Result<Vec<i64>, _> = arg.split(',').map(|c| c.trim().parse()).collect();
        let values = values.map_err(|_| {
            format!("--cpus {arg}: expected a comma-separated list of core numbers")
        })?;
        CpuSet::from_values(&values).map_err(|e| format!("--cpus {arg}: expected {e}"))
    }

    fn from_values(values: &[i64]) -> Result<CpuSet, String> {
        let expected = format!("a non-empty list of distinct core numbers 0-{MAX_CPU}");
        if values.is_empty() {
            return Err(expected);
        }
        let mut cores = Vec::with_capacity(values.len());
        for &v in values {
            match usize::try_from(v) {
                Ok(c) if c <= MAX_CPU && !cores.contains(&c) => cores.push(c),
                _ => return Err(expected),
            }
        }
        cores.sort_unstable();
        Ok(CpuSet(cores))
    }
}

/// How one service is run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServicePlan {
    pub service: Service,
    pub restart: Restart,
    pub affinity: Option<CpuSet>,
    pub scheduling: Option<Scheduling>,
}

/// Deadlines of the topics: a topic without a message for its deadline is a stall.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Health {
    deadlines: [Duration; 5],
}

impl Health {
    /// The same deadline on every topic.
    pub fn uniform(deadline: Duration) -> Health {
        Health {
            deadlines: [deadline; 5],
        }
    }

    /// The deadline of `topic`.
    pub fn deadline(&self, topic: Topic) -> Duration {
        self.deadlines[topic_index(topic)]
    }
}

/// A validated launch: the run's parameters and how each of its five services is run.
#[derive(Clone, Debug)]
pub struct Launch {
    /// Where it came from (the file, or `imsl run`), for messages.
    pub origin: String,
    /// The run name the file gives, if any.
    pub name: Option<String>,
    /// The world as named (built-in name or resolved file path) and its TOML text.
    pub world: String,
    pub world_toml: String,
    pub strategy: String,
    pub seed: u64,
    pub learner: LearnerParams,
    /// Aspect-inference parameters (`confirm_views` comes from the file or `imsl run`).
    pub aspects: AspectParams,
    /// Drivers (validated; replay paths resolved).
    pub camera: String,
    pub actuator: String,
    /// Output folder (resolved).
    pub out: PathBuf,
    /// Indexed like [`Service::ALL`].
    pub services: [ServicePlan; 5],
    pub health: Health,
    /// Lockstep, or free-running (`imsl run --clock/--fps`, a launch file's `run.clock` and
    /// `run.fps`; default `auto` at [`FILE_FPS`]).
    pub clock: ClockSpec,
    /// `imsl run --record FILE.mcap`: where the supervisor records every topic, if anywhere.
    pub record: Option<PathBuf>,
}

/// The frame rate of a free-running camera started from a launch file without `run.fps`.
pub const FILE_FPS: f64 = 30.0;

/// The clock `auto` picks for camera driver `camera` in the process set.
fn auto_clock(camera: &str, fps: f64, arg: ClockArg) -> ClockSpec {
    match imsl_common::driver::DriverSpec::parse(camera) {
        Ok(spec) => ClockSpec::from_args(arg, fps, &spec, crate::cli::Mode::Processes),
        Err(_) => ClockSpec::Lockstep,
    }
}

/// The position of `service` in [`Service::ALL`].
pub fn service_index(service: Service) -> usize {
    Service::ALL
        .iter()
        .position(|&s| s == service)
        .unwrap_or_default()
}

/// The position of `topic` in [`Topic::ALL`].
pub fn topic_index(topic: Topic) -> usize {
    Topic::ALL
        .iter()
        .position(|&t| t == topic)
        .unwrap_or_default()
}

/// The parameters `imsl run` uses when given none (its clap defaults, so both agree).
pub fn default_run_args() -> RunArgs {
    use clap::Parser;
    match crate::cli::Cli::try_parse_from(["imsl", "run"]).map(|c| c.command) {
        Ok(Command::Run(args)) => args,
        _ => unreachable!("`imsl run` parses without arguments"),
    }
}

impl Launch {
    /// Reads and validates a launch file.
    pub fn load(path: &Path) -> Result<Launch, LaunchError> {
        let text = std::fs::read_to_string(path).map_err(|source| LaunchError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let base = path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        Launch::parse(&text, &path.display().to_string(), &base)
    }

    /// Parses a launch file's text; errors name `origin`; relative paths are resolved against
    /// `base`.
    pub fn parse(text: &str, origin: &str, base: &Path) -> Result<Launch, LaunchError> {
        let file: LaunchToml =
            imsl_common::toml_keys::parse(text).map_err(|e| LaunchError::Syntax {
                origin: origin.to_string(),
                key: e.key,
                message: e.message,
            })?;
        Validator { origin, base }.launch(file)
    }

    /// The launch of `imsl run ARGS` (processes mode): its parameters, on-failure restarts with
    /// [`DEFAULT_BACKOFF`], no pinning, default scheduling and [`DEFAULT_DEADLINE`].
    pub fn from_run_args(args: &RunArgs) -> anyhow::Result<Launch> {
        let spec = RunSpec::from_args(
            &args.common,
            args.run.clone().unwrap_or_default(),
            &args.strategy,
            args.seed,
            crate::cli::Mode::Processes,
            &args.camera,
            &args.actuator,
        )?;
        Ok(Launch {
            origin: "imsl run".into(),
            name: args.run.clone(),
            world: spec.world,
            world_toml: spec.world_toml,
            strategy: spec.strategy,
            seed: spec.seed,
            learner: spec.learner,
            aspects: spec.aspects,
            camera: spec.camera,
            actuator: spec.actuator,
            out: args.out.clone(),
            services: Service::ALL.map(|service| ServicePlan {
                service,
                restart: Restart::OnFailure(DEFAULT_BACKOFF),
                affinity: None,
                scheduling: None,
            }),
            health: Health::uniform(DEFAULT_DEADLINE),
            clock: auto_clock(&args.camera, args.fps, args.clock),
            record: args.record.clone(),
        })
    }

    /// How `service` is run.
    pub fn plan(&self, service: Service) -> &ServicePlan {
        &self.services[service_index(service)]
    }

    /// The run name: `chosen` (a command-line override) or the file's; `None` if neither.
    pub fn run_name(&self, chosen: Option<&str>) -> Option<String> {
        chosen.map(str::to_string).or_else(|| self.name.clone())
    }

    /// The run folder of a run launched from this file (`<out>/.imsl`).
    pub fn run_dir(&self) -> PathBuf {
        self.out.join(".imsl")
    }

    /// The validated run named `name` (processes mode).
    pub fn run(&self, name: &str) -> anyhow::Result<Run> {
        validate_run_name(name)?;
        RunSpec {
            run: name.to_string(),
            world: self.world.clone(),
            world_toml: self.world_toml.clone(),
            strategy: self.strategy.clone(),
            seed: self.seed,
            mode: crate::cli::Mode::Processes,
            learner: self.learner,
            features: FeatureParams::default(),
            aspects: self.aspects.clone(),
            camera: self.camera.clone(),
            actuator: self.actuator.clone(),
            clock: self.clock,
        }
        .validate()
        .map(|mut run| {
            run.record = self.record.clone();
            run
        })
    }
}

/// What `imsl node` runs: the validated run, its run folder, where the learner writes the run's
/// outputs (if it does), and the placement of the service.
pub struct NodeSetup {
    pub run: Run,
    pub dir: PathBuf,
    /// `--out`, else the launch file's `run.out`; `None` for a supervised service.
    pub out: Option<PathBuf>,
    pub affinity: Option<CpuSet>,
    pub scheduling: Option<Scheduling>,
}

impl NodeSetup {
    /// From `imsl node` arguments: with `--launch FILE` the run comes from the launch file
    /// (named by `--run` or the file) and the folder defaults to the file's `<out>/.imsl`;
    /// without, from `--dir DIR/run.json` (whose name `--run` must match if given).
    pub fn resolve(args: &crate::cli::NodeArgs) -> anyhow::Result<NodeSetup> {
        use anyhow::{Context, bail};
        let (run, dir, out, mut affinity, mut scheduling) = match &args.launch {
            Some(file) => {
                let launch = Launch::load(file)?;
                let Some(name) = launch.run_name(args.run.as_deref()) else {
                    bail!(
                        "{}: the run needs a name: give --run NAME or set run.name in the file",
                        file.display()
                    );
                };
                let run = launch.run(&name)?;
                let dir = args.dir.clone().unwrap_or_else(|| launch.run_dir());
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating the run folder {}", dir.display()))?;
                let plan = launch.plan(args.service);
                let out = args.out.clone().unwrap_or_else(|| launch.out.clone());
                (run, dir, Some(out), plan.affinity.clone(), plan.scheduling)
            }
            None => {
                let Some(dir) = args.dir.clone() else {
                    bail!("give --dir RUN_DIR or --launch FILE");
                };
                let run = crate::node::entry::load_run(&dir)?;
                if let Some(name) = &args.run
                    && *name != run.spec.run
                {
                    bail!(
                        "--run {name}: the run folder {} belongs to run {}",
                        dir.display(),
                        run.spec.run
                    );
                }
                (run, dir, args.out.clone(), None, None)
            }
        };
        if let Some(cpus) = &args.cpus {
            affinity = Some(CpuSet::parse_arg(cpus).map_err(anyhow::Error::msg)?);
        }
        if let Some(sched) = &args.sched {
            scheduling = Some(Scheduling::parse_arg(sched).map_err(anyhow::Error::msg)?);
        }
        Ok(NodeSetup {
            run,
            dir,
            out,
            affinity,
            scheduling,
        })
    }

    /// Applies the affinity and scheduling to this process; a warning goes to `log`. `Err`: the
    /// service must not run (a required priority is not permitted, or no core is usable).
    pub fn apply_placement(
        &self,
        log: &mut dyn FnMut(&str),
    ) -> Result<(), crate::node::placement::PlacementError> {
        if let Some(cpus) = &self.affinity {
            crate::node::placement::apply_affinity(cpus)?;
        }
        if let Some(s) = &self.scheduling
            && let Some(warning) = crate::node::placement::apply_scheduling(s)?
        {
            log(&warning);
        }
        Ok(())
    }
}

struct Validator<'a> {
    origin: &'a str,
    base: &'a Path,
}

type R<T> = Result<T, LaunchError>;

impl Validator<'_> {
    fn invalid(&self, key: &str, value: impl std::fmt::Display, expected: &str) -> LaunchError {
        LaunchError::Invalid {
            origin: self.origin.to_string(),
            key: key.to_string(),
            value: imsl_common::toml_keys::compact_numbers(&value.to_string()),
            expected: expected.to_string(),
        }
    }

    fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() {
            path.to_path_buf()
        } else {
            self.base.join(path)
        }
    }

    fn positive(&self, key: &str, x: f64) -> R<f64> {
        if x.is_finite() && x > 0.0 {
            Ok(x)
        } else {
            Err(self.invalid(key, x, "a finite number > 0"))
        }
    }

    fn launch(&self, file: LaunchToml) -> R<Launch> {
        let defaults = default_run_args();
        let run = file.run;
        let name = match run.name {
            Some(n) => {
                validate_run_name(&n).map_err(|_| {
                    self.invalid(
                        "run.name",
                        format!("{n:?}"),
                        "1 to 64 characters from [A-Za-z0-9.-], starting with a letter or digit",
                    )
                })?;
                Some(n)
            }
            None => None,
        };
        let (world, world_toml, world_confirm_views) =
            self.world(run.world.as_deref().unwrap_or("room"))?;
        let strategy = run.strategy.unwrap_or(defaults.strategy);
        imsl_common::strategy::by_name(&strategy, &Default::default())
            .map_err(|_| self.invalid("run.strategy", &strategy, "im, random or greedy"))?;
        let reading_text = run.reading.unwrap_or(defaults.common.reading);
        let reading: Reading = reading_text.parse().map_err(|_| {
            self.invalid(
                "run.reading",
                &reading_text,
                "belief-weighted, visited or literal",
            )
        })?;
        let exit_text = run.initial_exit.unwrap_or(defaults.common.initial_exit);
        let initial_exit = exit_text.parse().map_err(|_| {
            self.invalid("run.initial_exit", &exit_text, "window, sample or replace")
        })?;
        let weight_floor = run.weight_floor.unwrap_or(defaults.common.weight_floor);
        if !(weight_floor.is_finite() && weight_floor >= 0.0) {
            return Err(self.invalid("run.weight_floor", weight_floor, "a finite number >= 0"));
        }
        let belief_cut = run.belief_cut.unwrap_or(defaults.common.belief_cut);
        if !(belief_cut.is_finite() && (0.0..0.5).contains(&belief_cut)) {
            return Err(self.invalid("run.belief_cut", belief_cut, "a number in [0, 0.5)"));
        }
        let max_actions = run.max_actions.unwrap_or(defaults.common.max_actions);
        if max_actions == 0 {
            return Err(self.invalid("run.max_actions", 0, "at least 1"));
        }
        let learner = LearnerParams {
            window: self.positive("run.window", run.window.unwrap_or(defaults.common.window))?,
            initial_reward: self.positive(
                "run.initial_reward",
                run.initial_reward.unwrap_or(defaults.common.initial_reward),
            )?,
            initial_exit,
            reading,
            weight_floor,
            belief_cut,
            threshold: self.positive(
                "run.threshold",
                run.threshold.unwrap_or(defaults.common.threshold),
            )?,
            max_actions: Some(max_actions),
        };
        let confirm_views = run
            .confirm_views
            .or(defaults.common.confirm_views)
            .or(world_confirm_views)
            .unwrap_or(AspectParams::default().confirm_views);
        if !(1..=1000).contains(&confirm_views) {
            return Err(self.invalid("run.confirm_views", confirm_views, "1 to 1000"));
        }
        let pending_text = run.pending_belief.unwrap_or(defaults.common.pending_belief);
        let pending_belief = pending_text.parse().map_err(|_| {
            self.invalid("run.pending_belief", &pending_text, "known or discounted")
        })?;
        let aspects = AspectParams {
            confirm_views,
            pending_belief,
            ..AspectParams::default()
        };
        let out = self.resolve(&run.out.unwrap_or(defaults.out));

        let default_placement = self.placement(
            "defaults",
            file.defaults.restart,
            file.defaults.affinity,
            file.defaults.scheduling,
            &ServicePlan {
                service: Service::Camera,
                restart: Restart::OnFailure(DEFAULT_BACKOFF),
                affinity: None,
                scheduling: None,
            },
        )?;
        let s = file.services;
        let sections = [
            s.camera,
            s.feature_extraction,
            s.aspect_inference,
            s.learner,
            s.actuator,
        ];
        let mut camera = "sim".to_string();
        let mut actuator = "sim".to_string();
        let mut services = Vec::with_capacity(5);
        for (service, section) in Service::ALL.into_iter().zip(sections) {
            let section = section.unwrap_or_default();
            let prefix = format!("services.{}", service.name());
            if let Some(driver) = section.driver {
                let key = format!("{prefix}.driver");
                let resolved = self.driver(&key, service, &driver)?;
                match service {
                    Service::Camera => camera = resolved,
                    _ => actuator = resolved,
                }
            }
            let mut plan = self.placement(
                &prefix,
                section.restart,
                section.affinity,
                section.scheduling,
                &default_placement,
            )?;
            plan.service = service;
            services.push(plan);
        }
        let services: [ServicePlan; 5] = match services.try_into() {
            Ok(s) => s,
            Err(_) => unreachable!("one plan per service"),
        };
        let health = self.health(file.health)?;
        let fps = match run.fps {
            None => FILE_FPS,
            Some(fps) if fps.is_finite() && fps > 0.0 && fps <= crate::node::freerun::MAX_FPS => {
                fps
            }
            Some(fps) => {
                return Err(self.invalid(
                    "run.fps",
                    fps,
                    &format!(
                        "a frame rate in (0, {}] frames per second",
                        crate::node::freerun::MAX_FPS
                    ),
                ));
            }
        };
        let clock_arg = run.clock.map_or(ClockArg::Auto, ClockArg::from);
        let clock = auto_clock(&camera, fps, clock_arg);
        Ok(Launch {
            origin: self.origin.to_string(),
            name,
            world,
            world_toml,
            strategy,
            seed: run.seed.unwrap_or(defaults.seed),
            learner,
            aspects,
            camera,
            actuator,
            out,
            services,
            health,
            clock,
            record: None,
        })
    }

    /// The world's name, its TOML text and its `[perception] confirm_views`.
    fn world(&self, arg: &str) -> R<(String, String, Option<u32>)> {
        let (named, text) = match imsl_sim::world::built_in(arg) {
            Some(text) => (arg.to_string(), text.to_string()),
            None => {
                let file = arg;
                let path = self.resolve(Path::new(file));
                let text = std::fs::read_to_string(&path).map_err(|e| {
                    self.invalid(
                        "run.world",
                        file,
                        &format!(
                            "{} or a readable world file ({}: {e})",
                            imsl_sim::world::BUILT_IN_NAMES,
                            path.display()
                        ),
                    )
                })?;
                (path.display().to_string(), text)
            }
        };
        let world = World::from_toml_named(&text, &named)
            .map_err(|e| self.invalid("run.world", arg, &format!("a valid world ({e})")))?;
        Ok((named, text, world.confirm_views()))
    }

    fn driver(&self, key: &str, service: Service, driver: &str) -> R<String> {
        let spec = DriverSpec::parse(driver)
            .map_err(|e| self.invalid(key, format!("{driver:?}"), &e.expected))?;
        let fits = match service {
            Service::Camera => spec.is_camera(),
            Service::Actuator => spec.is_actuator(),
            _ => {
                return Err(self.invalid(
                    key,
                    format!("{driver:?}"),
                    "no driver: only camera and actuator have drivers",
                ));
            }
        };
        if !fits {
            let expected = match service {
                Service::Camera => {
                    "a camera driver: sim, replay:FILE, freenect[:INDEX], openni2[:URI], realsense[:SERIAL]"
                }
                _ => {
                    "an actuator driver: sim, replay:FILE, ptu:DEV[@BAUD], grbl:DEV[@BAUD], dynamixel:DEV[@BAUD]"
                }
            };
            return Err(self.invalid(key, format!("{driver:?}"), expected));
        }
        Ok(match spec {
            DriverSpec::Replay(path) => format!("replay:{}", self.resolve(&path).display()),
            _ => driver.to_string(),
        })
    }

    fn placement(
        &self,
        prefix: &str,
        restart: Option<RestartToml>,
        affinity: Option<Vec<i64>>,
        scheduling: Option<SchedulingToml>,
        fallback: &ServicePlan,
    ) -> R<ServicePlan> {
        let restart = match restart {
            None => fallback.restart,
            Some(r) => self.restart(&format!("{prefix}.restart"), r)?,
        };
        let affinity = match affinity {
            None => fallback.affinity.clone(),
            Some(values) => Some(CpuSet::from_values(&values).map_err(|expected| {
                self.invalid(
                    &format!("{prefix}.affinity"),
                    format!("{values:?}"),
                    &expected,
                )
            })?),
        };
        let scheduling = match scheduling {
            None => fallback.scheduling,
            Some(s) => {
                let key = format!("{prefix}.scheduling.priority");
                let priority = u8::try_from(s.priority)
                    .ok()
                    .filter(|p| (1..=99).contains(p))
                    .ok_or_else(|| self.invalid(&key, s.priority, "1 to 99"))?;
                Some(Scheduling {
                    policy: s.policy,
                    priority,
                    required: s.required,
                })
            }
        };
        Ok(ServicePlan {
            service: fallback.service,
            restart,
            affinity,
            scheduling,
        })
    }

    fn restart(&self, key: &str, r: RestartToml) -> R<Restart> {
        if r.policy == RestartPolicyToml::Never {
            for (field, given) in [
                ("initial_backoff_ms", r.initial_backoff_ms.is_some()),
                ("max_backoff_ms", r.max_backoff_ms.is_some()),
                ("max_restarts", r.max_restarts.is_some()),
            ] {
                if given {
                    return Err(self.invalid(
                        &format!("{key}.{field}"),
                        "(set)",
                        "no value with policy = \"never\" (backoff applies to on-failure)",
                    ));
                }
            }
            return Ok(Restart::Never);
        }
        let ms = |field: &str, value: Option<u64>, default: Duration| -> R<Duration> {
            match value {
                None => Ok(default),
                Some(v) if v <= MAX_MS => Ok(Duration::from_millis(v)),
                Some(v) => Err(self.invalid(
                    &format!("{key}.{field}"),
                    v,
                    &format!("0 to {MAX_MS} milliseconds"),
                )),
            }
        };
        let initial = ms(
            "initial_backoff_ms",
            r.initial_backoff_ms,
            DEFAULT_BACKOFF.initial,
        )?;
        let max = ms(
            "max_backoff_ms",
            r.max_backoff_ms,
            DEFAULT_BACKOFF.max.max(initial),
        )?;
        if max < initial {
            return Err(self.invalid(
                &format!("{key}.max_backoff_ms"),
                max.as_millis(),
                &format!("at least initial_backoff_ms ({})", initial.as_millis()),
            ));
        }
        let max_restarts = r.max_restarts.unwrap_or(DEFAULT_BACKOFF.max_restarts);
        if max_restarts == 0 {
            return Err(self.invalid(
                &format!("{key}.max_restarts"),
                0,
                "at least 1 (use policy = \"never\" for no restarts)",
            ));
        }
        Ok(Restart::OnFailure(Backoff {
            initial,
            max,
            max_restarts,
        }))
    }

    fn health(&self, h: HealthToml) -> R<Health> {
        let deadline = |key: &str, ms: u64| -> R<Duration> {
            if (MIN_DEADLINE_MS..=MAX_MS).contains(&ms) {
                Ok(Duration::from_millis(ms))
            } else {
                Err(self.invalid(
                    key,
                    ms,
                    &format!("{MIN_DEADLINE_MS} to {MAX_MS} milliseconds"),
                ))
            }
        };
        let all = match h.deadline_ms {
            None => DEFAULT_DEADLINE,
            Some(ms) => deadline("health.deadline_ms", ms)?,
        };
        let d = h.deadlines;
        let given = [d.actuator_state, d.frame, d.features, d.belief, d.command];
        let mut deadlines = [all; 5];
        for (i, (topic, value)) in Topic::ALL.iter().zip(given).enumerate() {
            if let Some(ms) = value {
                deadlines[i] = deadline(&format!("health.deadlines.{}", topic.name()), ms)?;
            }
        }
        Ok(Health { deadlines })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> R<Launch> {
        Launch::parse(text, "test.toml", Path::new("/base"))
    }

    fn key_of(text: &str) -> String {
        let e = parse(text).expect_err("the launch file is invalid");
        let message = e.to_string();
        assert!(message.contains("test.toml"), "{message}");
        e.key().to_string()
    }

    #[test]
    fn a_huge_value_prints_in_exponent_form() {
        let e = parse("[run]\nthreshold = -1e308\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("run.threshold = -1e308: expected"), "{e}");
        let e = parse("[services.learner]\nrestart = { policy = \"on-failure\", initial_backoff_ms = 1e308 }\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("floating point `1e308`"), "{e}");
    }

    #[test]
    fn a_bad_driver_says_what_was_expected_once() {
        let e = parse("[services.actuator]\ndriver = \"ptu:\"\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "launch file test.toml: services.actuator.driver = \"ptu:\": expected DEVICE[@BAUD]"
        );
    }

    #[test]
    fn an_empty_file_is_the_default_run() {
        let l = parse("").unwrap();
        let d = default_run_args();
        assert_eq!(l.world, "room");
        assert_eq!(l.strategy, d.strategy);
        assert_eq!(l.learner.threshold, d.common.threshold);
        assert_eq!(l.learner.max_actions, Some(d.common.max_actions));
        assert_eq!(l.out, Path::new("/base").join(d.out));
        assert_eq!(l.camera, "sim");
        for plan in &l.services {
            assert_eq!(plan.restart, Restart::OnFailure(DEFAULT_BACKOFF));
            assert_eq!(plan.affinity, None);
        }
        assert_eq!(l.health.deadline(Topic::Frame), DEFAULT_DEADLINE);
    }

    #[test]
    fn services_inherit_defaults_and_override_them() {
        let l = parse(
            r#"
            [run]
            name = "rig-1"
            out = "/var/lib/imsl"
            [defaults]
            affinity = [1, 0]
            restart = { policy = "on-failure", initial_backoff_ms = 200, max_backoff_ms = 800, max_restarts = 3 }
            [services.camera]
            driver = "replay:session.mcap"
            scheduling = { policy = "fifo", priority = 20 }
            [services.features]
            affinity = [1]
            [services.actuator]
            driver = "ptu:/dev/ttyUSB0"
            restart = { policy = "never" }
            [health]
            deadline_ms = 2000
            deadlines = { actuator_state = 30000 }
            "#,
        )
        .unwrap();
        assert_eq!(l.name.as_deref(), Some("rig-1"));
        assert_eq!(l.out, Path::new("/var/lib/imsl"));
        assert_eq!(l.camera, "replay:/base/session.mcap");
        assert_eq!(l.actuator, "ptu:/dev/ttyUSB0");
        let cam = l.plan(Service::Camera);
        assert_eq!(cam.affinity.as_ref().unwrap().cores(), &[0, 1]);
        assert_eq!(
            cam.scheduling,
            Some(Scheduling {
                policy: SchedPolicy::Fifo,
                priority: 20,
                required: false
            })
        );
        let backoff = Backoff {
            initial: Duration::from_millis(200),
            max: Duration::from_millis(800),
            max_restarts: 3,
        };
        assert_eq!(cam.restart, Restart::OnFailure(backoff));
        let fe = l.plan(Service::FeatureExtraction);
        assert_eq!(fe.affinity.as_ref().unwrap().cores(), &[1]);
        assert_eq!(fe.scheduling, None);
        assert_eq!(l.plan(Service::Actuator).restart, Restart::Never);
        assert_eq!(l.health.deadline(Topic::Frame), Duration::from_secs(2));
        assert_eq!(
            l.health.deadline(Topic::ActuatorState),
            Duration::from_secs(30)
        );
        assert!(l.run("rig-1").is_ok());
    }

    #[test]
    fn bad_keys_and_values_name_the_key() {
        let cases = [
            ("[run]\nwrold = \"room\"", "run.wrold"),
            ("[run]\nthreshold = -1.0", "run.threshold"),
            ("[run]\nthreshold = \"high\"", "run.threshold"),
            ("[run]\nstrategy = \"clever\"", "run.strategy"),
            ("[run]\nreading = \"all\"", "run.reading"),
            ("[run]\nconfirm_views = 0", "run.confirm_views"),
            ("[run]\nmax_actions = 0", "run.max_actions"),
            ("[run]\nname = \"no spaces\"", "run.name"),
            ("[run]\nworld = \"missing.toml\"", "run.world"),
            (
                "[services.camera]\ndriver = \"ptu:/dev/ttyUSB0\"",
                "services.camera.driver",
            ),
            (
                "[services.actuator]\ndriver = \"warp:9\"",
                "services.actuator.driver",
            ),
            (
                "[services.learner]\ndriver = \"sim\"",
                "services.learner.driver",
            ),
            ("[services.camrea]\n", "services.camrea"),
            (
                "[services.camera]\naffinity = [0, 0]",
                "services.camera.affinity",
            ),
            (
                "[services.camera]\naffinity = [-1]",
                "services.camera.affinity",
            ),
            (
                "[services.camera]\naffinity = []",
                "services.camera.affinity",
            ),
            (
                "[services.camera]\nscheduling = { policy = \"fifo\", priority = 100 }",
                "services.camera.scheduling.priority",
            ),
            (
                "[services.camera]\nscheduling = { policy = \"idle\", priority = 1 }",
                "services.camera.scheduling.policy",
            ),
            (
                "[defaults]\nrestart = { policy = \"sometimes\" }",
                "defaults.restart.policy",
            ),
            (
                "[defaults]\nrestart = { policy = \"never\", max_restarts = 3 }",
                "defaults.restart.max_restarts",
            ),
            (
                "[services.learner]\nrestart = { policy = \"on-failure\", initial_backoff_ms = 900, max_backoff_ms = 10 }",
                "services.learner.restart.max_backoff_ms",
            ),
            (
                "[services.learner]\nrestart = { policy = \"on-failure\", max_restarts = 0 }",
                "services.learner.restart.max_restarts",
            ),
            (
                "[services.learner]\nrestart = { policy = \"on-failure\", backoff = 3 }",
                "services.learner.restart.backoff",
            ),
            ("[health]\ndeadline_ms = 1", "health.deadline_ms"),
            (
                "[health.deadlines]\nframes = 100",
                "health.deadlines.frames",
            ),
            ("[health.deadlines]\nframe = 0", "health.deadlines.frame"),
            ("[run]\nclock = \"fast\"", "run.clock"),
            ("[run]\nclock = 1", "run.clock"),
            ("[run]\nfps = 0.0", "run.fps"),
            ("[run]\nfps = -3.0", "run.fps"),
            ("[run]\nfps = 5000.0", "run.fps"),
            ("[run]\nfps = \"fast\"", "run.fps"),
        ];
        let wrong: Vec<String> = cases
            .iter()
            .filter_map(|(text, key)| {
                let got = key_of(text);
                (got != *key).then(|| format!("{text:?}: got {got}, expected {key}"))
            })
            .collect();
        assert!(wrong.is_empty(), "{wrong:#?}");
    }

    #[test]
    fn clock_and_fps_mean_what_imsl_run_clock_and_fps_mean() {
        let clock = |text: &str| parse(text).unwrap().clock;
        assert_eq!(clock(""), ClockSpec::Lockstep);
        assert_eq!(clock("[run]\nclock = \"auto\""), ClockSpec::Lockstep);
        assert_eq!(
            clock("[run]\nclock = \"lockstep\"\nfps = 60.0"),
            ClockSpec::Lockstep
        );
        assert_eq!(
            clock("[run]\nclock = \"free\""),
            ClockSpec::Free { fps: FILE_FPS }
        );
        assert_eq!(
            clock("[run]\nclock = \"free\"\nfps = 60"),
            ClockSpec::Free { fps: 60.0 }
        );
        // `auto` is free-running with a hardware camera, as with `imsl run`.
        assert_eq!(
            clock("[run]\nfps = 15\n[services.camera]\ndriver = \"freenect\""),
            ClockSpec::Free { fps: 15.0 }
        );
        // The clock reaches the run every service of the file validates (`imsl node`).
        let l = parse("[run]\nclock = \"free\"\nfps = 20").unwrap();
        let run = l.run("clock-test").unwrap();
        assert_eq!(
            run.pacing,
            crate::node::freerun::Pacing::Free {
                period_ns: 50_000_000
            }
        );
    }

    #[test]
    fn syntax_errors_give_the_line() {
        let e = parse("[run]\nseed = 1\nseed = 2\n").unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
    }

    #[test]
    fn backoff_doubles_up_to_the_maximum() {
        let b = Backoff {
            initial: Duration::from_millis(100),
            max: Duration::from_millis(500),
            max_restarts: 9,
        };
        let delays: Vec<u128> = (1..=5).map(|n| b.delay(n).as_millis()).collect();
        assert_eq!(delays, [100, 200, 400, 500, 500]);
        assert_eq!(b.delay(1000), b.max);
    }

    #[test]
    fn command_line_forms_round_trip() {
        let s = Scheduling::parse_arg("rr:5:required").unwrap();
        assert_eq!(Scheduling::parse_arg(&s.arg()).unwrap(), s);
        assert!(Scheduling::parse_arg("fifo:0").is_err());
        assert!(Scheduling::parse_arg("fifo:5:maybe").is_err());
        let c = CpuSet::parse_arg("3,1").unwrap();
        assert_eq!(c.arg(), "1,3");
        assert!(CpuSet::parse_arg("1,x").is_err());
    }

    #[test]
    fn the_example_launch_files_validate() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let launch = Launch::load(&path).unwrap_or_else(|e| panic!("{e}"));
                let name = launch.name.clone().expect("examples name their run");
                launch
                    .run(&name)
                    .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                seen += 1;
            }
        }
        assert!(seen >= 3, "expected the three example launch files");
    }
}
