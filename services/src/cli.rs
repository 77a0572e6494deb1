//! The `imsl` command line: argument definitions (clap) shared by `main` and the supervisor.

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
    /// Simulate a serial device (PTU, GRBL turntable, Dynamixel servo) on a pseudo-terminal
    /// until Ctrl-C, to try a hardware driver without hardware.
    Devsim(DevsimArgs),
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
}

#[derive(Clone, Debug, Args)]
pub struct DevsimArgs {
    /// The device to simulate.
    #[arg(value_enum)]
    pub device: DevsimDevice,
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
    /// long). Repeatable. The same FAULT forms typed on standard input are injected at once.
    #[arg(long = "fault", value_name = "SECONDS:FAULT")]
    pub faults: Vec<String>,
}

/// How the five stages are executed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Five OS processes over iceoryx2 shared memory, in lockstep.
    Processes,
    /// All five stages in one process (fast experiment sweeps).
    Inproc,
}

impl Mode {
    /// The name used in `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Processes => "processes",
            Mode::Inproc => "inproc",
        }
    }
}

/// Parameters shared by every command that runs the learning loop.
#[derive(Clone, Debug, Args)]
pub struct LoopArgs {
    /// World: `room`, `turntable`, or a world file (TOML).
    #[arg(long, default_value = "room")]
    pub world: String,
    /// Habituation threshold on the largest residual reward (M1).
    #[arg(long, default_value_t = 0.001)]
    pub threshold: f64,
    /// Most actions to take before stopping without habituation.
    #[arg(long, default_value_t = 100_000)]
    pub max_actions: u64,
    /// Moving-average window of the reward, in units of belief mass.
    #[arg(long, default_value_t = 10.0)]
    pub window: f64,
    /// Initial (uniformly high) reward of every new (aspect, action) pair.
    #[arg(long, default_value_t = 1.0)]
    pub initial_reward: f64,
    /// Which rows of Algorithm 1 receive reward samples: belief-weighted, visited or literal.
    #[arg(long, default_value = "belief-weighted")]
    pub reading: String,
}

#[derive(Clone, Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub common: LoopArgs,
    /// Exploration strategy: im, random or greedy.
    #[arg(long, default_value = "im")]
    pub strategy: String,
    /// Seed of every random stream of the run.
    #[arg(long, default_value_t = 0)]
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
    /// Output folder for summary.json, trace.csv, atg.json, atg.dot and metrics.png.
    #[arg(long, default_value = "imsl-out")]
    pub out: PathBuf,
    /// Name of the run: isolates its iceoryx2 services (`imsl/<run>/<topic>`). Default: unique.
    #[arg(long)]
    pub run: Option<String>,
    /// Print no progress line.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, Subcommand)]
pub enum Experiment {
    /// The paper's Table I: strategies x thresholds x seeds.
    Table1(Table1Args),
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
    /// Output folder for table1.csv and the plots.
    #[arg(long, default_value = "imsl-out/table1")]
    pub out: PathBuf,
}

#[derive(Clone, Debug, Args)]
pub struct RenderArgs {
    /// World: `room`, `turntable`, or a world file (TOML).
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
    /// Cycle whose noise to draw.
    #[arg(long, default_value_t = 0)]
    pub k: u64,
    /// Colour image to write (PNG).
    #[arg(long, default_value = "frame.png")]
    pub out: PathBuf,
    /// Depth image to write (16-bit PNG, millimetres).
    #[arg(long)]
    pub depth: Option<PathBuf>,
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
    /// Use the pipeline's fast pyramid detector instead of the exact reference (it can miss
    /// some blobs along long straight edges).
    #[arg(long)]
    pub fast: bool,
}

/// The five services of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, ValueEnum)]
pub enum Service {
    Camera,
    FeatureExtraction,
    AspectInference,
    Learner,
    Actuator,
}

impl Service {
    /// Every service, in pipeline order.
    pub const ALL: [Service; 5] = [
        Service::Camera,
        Service::FeatureExtraction,
        Service::AspectInference,
        Service::Learner,
        Service::Actuator,
    ];

    /// The service's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Service::Camera => "camera",
            Service::FeatureExtraction => "feature-extraction",
            Service::AspectInference => "aspect-inference",
            Service::Learner => "learner",
            Service::Actuator => "actuator",
        }
    }
}

#[derive(Clone, Debug, Args)]
pub struct NodeArgs {
    /// Which service to run.
    #[arg(value_enum)]
    pub service: Service,
    /// The run folder written by `imsl run` (holds run.json and the checkpoints).
    #[arg(long)]
    pub dir: PathBuf,
    /// Driver override for the camera or actuator service.
    #[arg(long)]
    pub driver: Option<String>,
}
