//! The `imsl` command line: its argument types (clap; only here), here in `mod.rs`, and the glue
//! from parsed arguments to the libraries ([`commands`] dispatches; [`run`], [`deploy`] and
//! [`tools`] hold the longer commands).

pub mod commands;
pub mod deploy;
pub mod memory;
pub mod run;
pub mod tools;

use crate::experiment::config::{AlphaConfig, StrategiesConfig, Table1Config, Table2Config};
use crate::experiment::timing::ComputeScope;
use crate::run::clock::ClockArg;
use crate::run::config::{DEFAULT_FPS, DEFAULT_OUT, DEFAULT_SEED, DEFAULT_STRATEGY, LoopArgs};
use crate::run::mode::Mode;
use crate::run::service::Service;
use clap::builder::PossibleValue;
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// imsl: intrinsically motivated structure learning of Aspect Transition Graphs.
#[derive(Debug, Parser)]
#[command(name = "imsl", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the learning loop (the main job): camera, features, aspects, learner, actuator.
    Run(RunArgs),
    /// Reproduce the paper's experiments.
    #[command(subcommand)]
    Experiment(Experiment),
    /// Render one simulated RGB-D frame of a world.
    Render(RenderArgs),
    /// Detect multi-scale LoG blobs in an image (scikit-image `blob_log` semantics).
    Blobs(BlobsArgs),
    /// Run one service of a run's process set (started by `imsl run`, by hand or a supervisor).
    Node(NodeArgs),
    /// Per-hop and end-to-end latency of a running run, from its message timestamps.
    Latency(LatencyArgs),
    /// Start the process set of a launch file (TOML) and supervise it.
    Launch(LaunchArgs),
    /// Run the zenoh bridge of one host of a split run by hand (`imsl launch --host` starts
    /// it on its own).
    Bridge(BridgeArgs),
    /// Write deployment files for a launch file.
    #[command(subcommand)]
    Deploy(Deploy),
    /// List the topics of a run (or of every run) with their publishers and subscribers.
    Topics(TopicsArgs),
    /// Print a topic's messages as one-line summaries (a read-only observer).
    Echo(EchoArgs),
    /// Measure a topic's message rate over a sliding window (a read-only observer).
    Hz(HzArgs),
    /// Show a supervised run: processes, cycle, aspects, M1, restarts and topic health (without
    /// --run, every live run on this machine).
    Status(StatusArgs),
    /// Replace the camera or actuator driver of a live supervised run at a cycle boundary
    /// (the other services run on).
    Swap(SwapArgs),
    /// Remove what dead runs left in shared memory (every command also does this first).
    Clean,
    /// Convert a dataset into a replayable recording (MCAP).
    #[command(subcommand)]
    Import(Import),
    /// Simulate a serial device (PTU, GRBL turntable, Dynamixel servo) on a pseudo-terminal
    /// until Ctrl-C, to try a hardware driver without hardware.
    Devsim(DevsimArgs),
}

#[derive(Clone, Debug, Args)]
pub struct LaunchArgs {
    /// The launch file (TOML): see launch/ for examples.
    pub file: PathBuf,
    /// Run name, overriding the file's `run.name` (default: the file's, else unique).
    #[arg(long)]
    pub run: Option<String>,
    /// Output folder, overriding the file's `run.out`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print no progress line.
    #[arg(long)]
    pub quiet: bool,
    /// Start only the services the file places on this `[hosts.NAME]`, and its zenoh bridge.
    #[arg(long)]
    pub host: Option<String>,
}

#[derive(Clone, Debug, Args)]
pub struct BridgeArgs {
    /// The launch file with the `[hosts.NAME]` tables.
    pub file: PathBuf,
    /// The host whose bridge this is.
    #[arg(long)]
    pub host: String,
    /// Run name, overriding the file's `run.name`.
    #[arg(long)]
    pub run: Option<String>,
    /// The folder the bridge keeps its link state in (default: the host's run folder).
    #[arg(long)]
    pub dir: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum Deploy {
    /// systemd units: one per service plus imsl-<run>.target.
    Systemd(SystemdArgs),
}

#[derive(Clone, Debug, Args)]
pub struct SystemdArgs {
    /// The launch file the units start the services from.
    pub file: PathBuf,
    /// Folder to write the units to.
    #[arg(long, default_value = ".")]
    pub out: PathBuf,
    /// Run name, overriding the file's `run.name` (one of the two is required).
    #[arg(long)]
    pub run: Option<String>,
    /// The imsl executable the units run (default: this one).
    #[arg(long)]
    pub exe: Option<PathBuf>,
    /// User the services run as (default: systemd's, root).
    #[arg(long)]
    pub user: Option<String>,
}

#[derive(Clone, Debug, Args)]
pub struct TopicsArgs {
    /// The run (default: every run found).
    #[arg(long)]
    pub run: Option<String>,
}

#[derive(Clone, Debug, Args)]
pub struct EchoArgs {
    /// actuator_state, frame, features, belief or command.
    pub topic: String,
    /// The run.
    #[arg(long)]
    pub run: String,
    /// Stop after this many messages.
    #[arg(long)]
    pub count: Option<u64>,
    /// Give up when no message arrives for this many seconds.
    #[arg(long)]
    pub timeout: Option<f64>,
}

#[derive(Clone, Debug, Args)]
pub struct HzArgs {
    /// actuator_state, frame, features, belief or command.
    pub topic: String,
    /// The run.
    #[arg(long)]
    pub run: String,
    /// Messages in the sliding window.
    #[arg(long, default_value_t = 100)]
    pub window: usize,
    /// Stop after this many reports (one a second).
    #[arg(long)]
    pub count: Option<u64>,
    /// Give up when no message arrives for this many seconds.
    #[arg(long)]
    pub timeout: Option<f64>,
}

#[derive(Clone, Debug, Args)]
pub struct StatusArgs {
    /// The run (default: list every live run).
    #[arg(long)]
    pub run: Option<String>,
    /// The run folder (default: the one its supervisor registered).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Print the status as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Debug, Args)]
pub struct SwapArgs {
    /// The run (started by `imsl run --mode processes` or `imsl launch`).
    #[arg(long)]
    pub run: String,
    /// camera or actuator.
    #[arg(value_enum, hide_possible_values = true)]
    pub service: Service,
    /// The new driver, as --camera or --actuator take it: sim, replay:FILE.mcap, ptu:DEVICE,
    /// freenect, ...
    pub driver: String,
}

#[derive(Debug, Subcommand)]
pub enum Import {
    /// A TUM RGB-D dataset folder (rgb.txt, depth.txt, rgb/, depth/) into a camera recording.
    Tum(TumArgs),
}

#[derive(Clone, Debug, Args)]
pub struct TumArgs {
    /// The dataset folder.
    pub dir: PathBuf,
    /// The recording to write.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// Intrinsics: `auto` (by the folder name, freiburg1/2/3, else `default`), `default` (the
    /// TUM ROS default 525, 525, 319.5, 239.5), `fr1`, `fr2`, `fr3`, or `FX,FY,CX,CY`.
    #[arg(long, default_value = "auto")]
    pub intrinsics: String,
    /// Largest colour/depth time difference of an associated pair, in seconds.
    #[arg(long, default_value_t = 0.02)]
    pub max_difference: f64,
    /// Import at most this many frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
}

/// A device `imsl devsim` can simulate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DevsimDevice {
    /// FLIR / Directed Perception PTU-D46/E46 pan-tilt unit (ASCII protocol).
    Ptu,
    /// GRBL 1.1 stepper turntable.
    Grbl,
    /// Dynamixel X-series servo (Protocol 2.0).
    Dynamixel,
    /// Kinect v1: writes a fakenect dump of a rendered world into DIR (for Debian's fakenect
    /// library and `--camera freenect`) and exits.
    Kinect,
}

#[derive(Clone, Debug, Args)]
pub struct DevsimArgs {
    /// The device to simulate.
    #[arg(value_enum)]
    pub device: DevsimDevice,
    /// The folder of the fakenect dump (kinect only).
    pub dir: Option<PathBuf>,
    /// The world the dump shows: room, turntable or a world file (kinect only).
    #[arg(long, default_value = "room")]
    pub world: String,
    /// Frames in the dump, rendered at the world's actions in turn (kinect only).
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// Seed of the rendering noise (kinect only).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Publish the port at this path (a symbolic link to the pseudo-terminal, kept across a
    /// simulated unplug); default a fresh temporary path.
    #[arg(long)]
    pub link: Option<PathBuf>,
    /// The servo's ID (dynamixel only; default 1).
    #[arg(long)]
    pub id: Option<u8>,
    /// Inject a fault SECONDS after the start: SECONDS:FAULT with FAULT one of drop=N (swallow
    /// the next N replies), corrupt=N (corrupt the next N replies), limit (the next move hits
    /// a limit or an obstruction), unplug=SECONDS (the port vanishes and comes back after that
    /// long), refuse=CODE (GRBL: every move is answered error:CODE until refuse=off).
    /// Repeatable. The same FAULT forms typed on standard input are injected at once.
    #[arg(long = "fault", value_name = "SECONDS:FAULT")]
    pub faults: Vec<String>,
}

/// The command-line form of [`LoopArgs`] (the parameters shared by every command that runs the
/// learning loop); its defaults are `LoopArgs::default()`'s.
#[derive(Clone, Debug, Args)]
struct LoopArgsCli {
    /// World: `room` (the paper's), `room-noisy`, `turntable`, `turntable-relative`, or a world
    /// file (TOML).
    #[arg(long, default_value_t = LoopArgs::default().world)]
    world: String,
    /// Habituation threshold on the largest residual reward (M1).
    #[arg(long, default_value_t = LoopArgs::default().threshold)]
    threshold: f64,
    /// Most actions to take before stopping without habituation.
    #[arg(long, default_value_t = LoopArgs::default().max_actions)]
    max_actions: u64,
    /// Moving-average window of the reward, in units of belief mass.
    #[arg(long, default_value_t = LoopArgs::default().window)]
    window: f64,
    /// Initial (uniformly high) reward of every new (aspect, action) pair.
    #[arg(long, default_value_t = LoopArgs::default().initial_reward)]
    initial_reward: f64,
    /// Which rows of Algorithm 1 receive reward samples: belief-weighted, visited or literal.
    #[arg(long, default_value_t = LoopArgs::default().reading)]
    reading: String,
    /// How the initial reward leaves a row: window (one sample with the whole window's weight),
    /// sample (one sample of weight 1) or replace (the first real sample replaces it).
    #[arg(long, default_value_t = LoopArgs::default().initial_exit)]
    initial_exit: String,
    /// The least weight Algorithm 2 gives an action (0: as printed, an action of zero reward is
    /// never chosen again).
    #[arg(long, default_value_t = LoopArgs::default().weight_floor)]
    weight_floor: f64,
    /// Belief entries below this are read as 0 by the learner (perception's noise floor; 0
    /// takes beliefs as they come).
    #[arg(long, default_value_t = LoopArgs::default().belief_cut)]
    belief_cut: f64,
    /// Sightings of a novel constellation before it becomes an aspect (1 creates aspects at
    /// once, the paper's rule; more keeps one-off noisy views from becoming aspects). Default:
    /// the world's `[perception] confirm_views` (room 1), else 3.
    #[arg(long)]
    confirm_views: Option<u32>,
    /// How a pending sighting's belief is published: discounted (the known aspects' posterior
    /// against the novelty hypothesis, summing below 1) or known (normalized over them).
    #[arg(long, default_value_t = LoopArgs::default().pending_belief)]
    pending_belief: String,
    /// The lookahead strategy's planning horizon (steps, 1 to 50).
    #[arg(long, default_value_t = LoopArgs::default().horizon)]
    horizon: u32,
    /// Keep running after habituation and watch the model: the robot keeps acting with its
    /// strategy, tests the outcomes of each row against the learned Pr(s'|s,a) (a G-test), and
    /// re-activates (learns the disagreeing rows again) when they differ. The run ends at
    /// --max-actions or a signal.
    #[arg(long)]
    watch: bool,
    /// Which rows the watch re-learns when it re-activates: action (the rows the test finds and
    /// every other row of their actions, except rows that can no longer be reached) or rows
    /// (only the rows the test finds).
    #[arg(long, default_value_t = LoopArgs::default().watch_relearn)]
    watch_relearn: String,
}

impl From<LoopArgsCli> for LoopArgs {
    fn from(c: LoopArgsCli) -> LoopArgs {
        LoopArgs {
            world: c.world,
            threshold: c.threshold,
            max_actions: c.max_actions,
            window: c.window,
            initial_reward: c.initial_reward,
            reading: c.reading,
            initial_exit: c.initial_exit,
            weight_floor: c.weight_floor,
            belief_cut: c.belief_cut,
            confirm_views: c.confirm_views,
            pending_belief: c.pending_belief,
            horizon: c.horizon,
            watch: c.watch,
            watch_relearn: c.watch_relearn,
        }
    }
}

impl From<LoopArgs> for LoopArgsCli {
    fn from(a: LoopArgs) -> LoopArgsCli {
        LoopArgsCli {
            world: a.world,
            threshold: a.threshold,
            max_actions: a.max_actions,
            window: a.window,
            initial_reward: a.initial_reward,
            reading: a.reading,
            initial_exit: a.initial_exit,
            weight_floor: a.weight_floor,
            belief_cut: a.belief_cut,
            confirm_views: a.confirm_views,
            pending_belief: a.pending_belief,
            horizon: a.horizon,
            watch: a.watch,
            watch_relearn: a.watch_relearn,
        }
    }
}

// `LoopArgs` is a plain type of the run's configuration; these let commands flatten it.
impl clap::FromArgMatches for LoopArgs {
    fn from_arg_matches(matches: &clap::ArgMatches) -> Result<Self, clap::Error> {
        LoopArgsCli::from_arg_matches(matches).map(LoopArgs::from)
    }

    fn update_from_arg_matches(&mut self, matches: &clap::ArgMatches) -> Result<(), clap::Error> {
        let mut cli = LoopArgsCli::from(self.clone());
        cli.update_from_arg_matches(matches)?;
        *self = cli.into();
        Ok(())
    }
}

impl Args for LoopArgs {
    fn augment_args(cmd: clap::Command) -> clap::Command {
        LoopArgsCli::augment_args(cmd)
    }

    fn augment_args_for_update(cmd: clap::Command) -> clap::Command {
        LoopArgsCli::augment_args_for_update(cmd)
    }
}

#[derive(Clone, Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub common: LoopArgs,
    /// Exploration strategy: im, random, greedy, pig, count or lookahead.
    #[arg(long, default_value = DEFAULT_STRATEGY)]
    pub strategy: String,
    /// Seed of every random stream of the run.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Execution mode.
    #[arg(long, value_enum, default_value_t = Mode::Processes)]
    pub mode: Mode,
    /// Camera driver: sim, replay:FILE.mcap, freenect[:INDEX], openni2[:URI], realsense[:SERIAL].
    #[arg(long, default_value = "sim")]
    pub camera: String,
    /// Actuator driver: sim, replay:FILE.mcap, ptu:DEV[@BAUD], grbl:DEV[@BAUD], dynamixel:DEV[@BAUD].
    #[arg(long, default_value = "sim")]
    pub actuator: String,
    /// Camera pacing: lockstep (one frame per actuator state; bit-reproducible), free (the
    /// camera captures --fps frames per second and each cycle uses the first frame taken after
    /// the actuator reported its pose; not bit-reproducible, frames depend on timing), or auto
    /// (free with a hardware camera, lockstep otherwise).
    #[arg(long, value_enum, default_value_t = ClockArg::Auto)]
    pub clock: ClockArg,
    /// Frames per second of a free-running camera.
    #[arg(long, default_value_t = DEFAULT_FPS)]
    pub fps: f64,
    /// Output folder for summary.json, trace.csv, atg.json, atg.dot and metrics.png.
    #[arg(long, default_value = DEFAULT_OUT)]
    pub out: PathBuf,
    /// Name of the run: isolates its iceoryx2 services (`imsl/<run>/<topic>`). Default: unique.
    #[arg(long)]
    pub run: Option<String>,
    /// Print no progress line.
    #[arg(long)]
    pub quiet: bool,
    /// Record every topic, the camera intrinsics and the run description to this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum Experiment {
    /// The paper's Table I and Fig. 3: strategies x thresholds x seeds.
    Table1(Table1Args),
    /// The paper's Table II and Fig. 5: the turntable with noise, both strategies to
    /// habituation over seeds.
    Table2(Table2Args),
    /// The paper's Fig. 6: measured compute per decision against execution time per action;
    /// log M1 against wall time for a sweep of alpha = execute / (compute + execute).
    Alpha(AlphaArgs),
    /// Exploration strategies compared by model error against ground truth: actions until
    /// max TV <= 0.1, mean TV <= 0.05 and habituation, aspects, compute per decision.
    Strategies(StrategiesArgs),
}

#[derive(Clone, Debug, Args)]
#[command(mut_arg("world", |a| a.default_value("turntable-relative")))]
#[command(mut_arg("max_actions", |a| a.default_value("2000")))]
pub struct StrategiesArgs {
    #[command(flatten)]
    pub common: LoopArgs,
    /// Strategies, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "im,random,greedy,pig,count,lookahead"
    )]
    pub strategies: Vec<String>,
    /// Number of seeds (0..N) per strategy.
    #[arg(long, default_value_t = 20)]
    pub seeds: u64,
    /// Runs at a time (each run's compute per decision is measured while the others run).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Output folder for strategies.csv and strategies.png.
    #[arg(long, default_value = "imsl-out/strategies")]
    pub out: PathBuf,
}

impl From<StrategiesArgs> for StrategiesConfig {
    fn from(a: StrategiesArgs) -> StrategiesConfig {
        StrategiesConfig {
            common: a.common,
            strategies: a.strategies,
            seeds: a.seeds,
            jobs: a.jobs,
            out: a.out,
        }
    }
}

#[derive(Clone, Debug, Args)]
pub struct Table1Args {
    #[command(flatten)]
    pub common: LoopArgs,
    /// Number of seeds (0..N) per strategy.
    #[arg(long, default_value_t = 20)]
    pub seeds: u64,
    /// Habituation thresholds, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0.007,0.003,0.001")]
    pub thresholds: Vec<f64>,
    /// Strategies, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "im,random")]
    pub strategies: Vec<String>,
    /// Run every other strategy for as many actions as random took with the same seed
    /// (continuing past habituation, as the paper did for its figures); the table still counts
    /// the actions to each threshold.
    #[arg(long)]
    pub same_actions: bool,
    /// Output folder for table1.csv and the plots.
    #[arg(long, default_value = "imsl-out/table1")]
    pub out: PathBuf,
}

#[derive(Clone, Debug, Args)]
#[command(mut_arg("world", |a| a.default_value("turntable")))]
pub struct Table2Args {
    #[command(flatten)]
    pub common: LoopArgs,
    /// Number of seeds (0..N) per strategy.
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// Output folder for table2.csv and table2.png.
    #[arg(long, default_value = "imsl-out/table2")]
    pub out: PathBuf,
}

#[derive(Clone, Debug, Args)]
pub struct AlphaArgs {
    #[command(flatten)]
    pub common: LoopArgs,
    /// Number of seeds (0..N); one timed run per strategy and seed.
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Strategies, comma-separated: im and random (whose crossover alpha is reported) and any
    /// others (each at its measured compute per decision).
    #[arg(long, value_delimiter = ',', default_value = "im,random")]
    pub strategies: Vec<String>,
    /// Execution time of one action, milliseconds. Default from the world's actuator: 300 for
    /// the room's pan head (a PTU slews the mean random move of ~19 degrees in ~0.15 s, then
    /// settles ~0.1 s and takes one 30 Hz frame), 2000 for the turntable (a quarter turn at a
    /// gentle 60 deg/s so the object does not slide, plus settling and a frame).
    #[arg(long)]
    pub execute_ms: Option<f64>,
    /// The alphas of the sweep, each in (0, 1], comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.5,0.2,0.1,0.05,0.02,0.01"
    )]
    pub alphas: Vec<f64>,
    /// What counts as compute per decision: chain (feature extraction + aspect inference +
    /// learner; the render and actuator stand in for the camera and the motion) or decision
    /// (the learner alone, the paper's notion where random needs no compute).
    #[arg(long, value_enum, default_value_t = ComputeScope::Chain)]
    pub compute: ComputeScope,
    /// Runs at a time (1 by default: parallel runs share cores and caches and inflate the
    /// measured compute).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Output folder for alpha.csv, compute.csv and alpha.png.
    #[arg(long, default_value = "imsl-out/alpha")]
    pub out: PathBuf,
}

#[derive(Clone, Debug, Args)]
pub struct RenderArgs {
    /// World: `room` (the paper's), `room-noisy`, `turntable`, or a world file (TOML).
    #[arg(long, default_value = "room")]
    pub world: String,
    /// Action index of the pose (default: the world's initial pose).
    #[arg(long, conflicts_with = "theta")]
    pub action: Option<usize>,
    /// Pose in radians (pan angle or turntable angle).
    #[arg(long)]
    pub theta: Option<f64>,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Cycle whose noise to draw (in the base scene, before any of the world's `[[events]]`).
    #[arg(long, default_value_t = 0)]
    pub k: u64,
    /// Render the frame of cycle K: the scene in force at cycle K (every `[[events]]` entry with
    /// `at <= K` applied) with that cycle's noise, as the simulated camera of a run renders it.
    /// Default: the base scene.
    #[arg(long, value_name = "K", conflicts_with = "k")]
    pub cycle: Option<u64>,
    /// Colour image to write (PNG).
    #[arg(long, default_value = "frame.png")]
    pub out: PathBuf,
    /// Depth image to write (16-bit PNG, millimetres).
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Also write the frame with the blobs feature extraction finds (PNG); those of the aspect
    /// a fresh aspect bank believes in are green, the others red.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
}

#[derive(Clone, Debug, Args)]
pub struct BlobsArgs {
    /// Image file (PNG or JPEG).
    pub image: PathBuf,
    /// Smallest Gaussian standard deviation (pixels).
    #[arg(long, default_value_t = 1.0)]
    pub min_sigma: f64,
    /// Largest Gaussian standard deviation (pixels).
    #[arg(long, default_value_t = 30.0)]
    pub max_sigma: f64,
    /// Number of scales between min and max sigma.
    #[arg(long, default_value_t = 10)]
    pub num_sigma: usize,
    /// Absolute lower bound of scale-space maxima.
    #[arg(long, default_value_t = 0.1)]
    pub threshold: f64,
    /// Overlap fraction above which the smaller of two blobs is dropped.
    #[arg(long, default_value_t = 0.5)]
    pub overlap: f64,
    /// Space the scales logarithmically instead of linearly.
    #[arg(long)]
    pub log_scale: bool,
    /// Print a JSON array of {x, y, sigma, radius, response}.
    #[arg(long)]
    pub json: bool,
    /// Use the pipeline's fast pyramid detector (the default; it can miss a blob where the
    /// definition has maxima a few pixels apart, e.g. along long straight edges).
    #[arg(long, conflicts_with = "exact")]
    pub fast: bool,
    /// Give exactly the blobs of the definition (the reference's, bit for bit), about 10x
    /// slower than the default.
    #[arg(long)]
    pub exact: bool,
    /// Run the detection this many times and print its median and least time on stderr.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=10000))]
    pub repeat: u32,
    /// Also write the image with each blob drawn as a circle of radius sqrt(2)*sigma (PNG).
    #[arg(long)]
    pub overlay: Option<PathBuf>,
}

#[derive(Clone, Debug, Args)]
pub struct NodeArgs {
    /// Which service to run.
    #[arg(value_enum)]
    pub service: Service,
    /// The run folder (holds the checkpoints; with no --launch, also the run.json written by
    /// `imsl run`). Default with --launch: the launch file's `<out>/.imsl`.
    #[arg(long, required_unless_present = "launch")]
    pub dir: Option<PathBuf>,
    /// The run to join (default: the launch file's `run.name`, or run.json's).
    #[arg(long)]
    pub run: Option<String>,
    /// The run's launch file: parameters, driver, affinity and scheduling of the service.
    #[arg(long)]
    pub launch: Option<PathBuf>,
    /// Driver override for the camera or actuator service.
    #[arg(long)]
    pub driver: Option<String>,
    /// CPU cores to pin the service to (`0,1`), overriding the launch file.
    #[arg(long)]
    pub cpus: Option<String>,
    /// Real-time scheduling (`fifo:20`, `rr:5:required`), overriding the launch file.
    #[arg(long)]
    pub sched: Option<String>,
    /// Where the learner writes the run's outputs (summary.json, trace.csv, atg.json, atg.dot,
    /// metrics.png), overriding the launch file's `run.out`. With --dir and no --launch the
    /// learner writes none unless this is given (a supervisor writes them).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The host of a split run this service runs on (`[hosts.NAME]`): its iceoryx2 domain.
    #[arg(long)]
    pub host: Option<String>,
}

#[derive(Clone, Debug, Args)]
pub struct LatencyArgs {
    /// Name of the running run (the `--run` it was started with).
    #[arg(long)]
    pub run: String,
    /// How long to observe, in seconds; 0 observes until Ctrl-C or the end of the run.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
}

// The run's domain enums as command-line values (their names are the contract's).
impl ValueEnum for Mode {
    fn value_variants<'a>() -> &'a [Self] {
        &[Mode::Processes, Mode::Inproc]
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        let help = match self {
            Mode::Processes => "Five OS processes over iceoryx2 shared memory, in lockstep",
            Mode::Inproc => "All five stages in one process (fast experiment sweeps)",
        };
        Some(PossibleValue::new(self.name()).help(help))
    }
}

impl ValueEnum for Service {
    fn value_variants<'a>() -> &'a [Self] {
        &Service::ALL
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()))
    }
}

impl ValueEnum for ComputeScope {
    fn value_variants<'a>() -> &'a [Self] {
        &[ComputeScope::Chain, ComputeScope::Decision]
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        let help = match self {
            ComputeScope::Chain => {
                "Everything the robot's computer does from a frame to the command: feature \
                 extraction, aspect inference and the learner (the simulated render and actuator \
                 stand in for the camera and the motion, so they are not compute)"
            }
            ComputeScope::Decision => {
                "Only the learner's step (model update and the strategy's choice), the paper's \
                 notion in which random exploration needs no computation"
            }
        };
        Some(PossibleValue::new(self.name()).help(help))
    }
}

impl From<Table1Args> for Table1Config {
    fn from(a: Table1Args) -> Table1Config {
        Table1Config {
            common: a.common,
            seeds: a.seeds,
            thresholds: a.thresholds,
            strategies: a.strategies,
            same_actions: a.same_actions,
            out: a.out,
        }
    }
}

impl From<Table2Args> for Table2Config {
    fn from(a: Table2Args) -> Table2Config {
        Table2Config {
            common: a.common,
            seeds: a.seeds,
            out: a.out,
        }
    }
}

impl From<AlphaArgs> for AlphaConfig {
    fn from(a: AlphaArgs) -> AlphaConfig {
        AlphaConfig {
            common: a.common,
            seeds: a.seeds,
            strategies: a.strategies,
            execute_ms: a.execute_ms,
            alphas: a.alphas,
            compute: a.compute,
            jobs: a.jobs,
            out: a.out,
        }
    }
}

impl ValueEnum for ClockArg {
    fn value_variants<'a>() -> &'a [Self] {
        &[ClockArg::Auto, ClockArg::Lockstep, ClockArg::Free]
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(match self {
            ClockArg::Auto => PossibleValue::new("auto")
                .help("Free-running with a hardware camera, lockstep otherwise"),
            ClockArg::Lockstep => PossibleValue::new("lockstep"),
            ClockArg::Free => PossibleValue::new("free"),
        })
    }
}

#[cfg(test)]
mod loop_args_tests {
    use super::LoopArgs;

    /// The defaults tests and experiments build on are the command line's.
    #[test]
    fn loop_args_default_is_the_command_lines() {
        let d = LoopArgs::default();
        assert_eq!(d.world, "room");
        assert_eq!(d.threshold, 0.001);
        assert_eq!(d.max_actions, 100_000);
        assert_eq!(d.window, 20.0);
        assert_eq!(d.initial_reward, 1.0);
        assert_eq!(d.reading, "belief-weighted");
        assert_eq!(d.confirm_views, None);
    }
}
