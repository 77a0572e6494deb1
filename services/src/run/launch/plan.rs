//! The validated launch: a run's parameters and, for each of its five services, how it is run
//! (restart policy with backoff, CPU affinity, real-time scheduling), plus the topics'
//! deadlines. A launch file becomes one in [`super::validate`]; `imsl run` builds one with
//! [`Launch::for_run`].

use crate::run::clock::ClockSpec;
use crate::run::config::{Run, RunSpec};
use crate::run::mode::Mode;
use crate::run::service::{Service, service_index};
use imsl_common::learner::LearnerParams;
use imsl_common::msg::Topic;
use imsl_common::perception::aspects::AspectParams;
use imsl_common::perception::features::FeatureParams;
use imsl_transport::validate_run_name;
use serde::Deserialize;
use std::path::PathBuf;
use std::time::Duration;

/// Highest CPU index an affinity list may name (the size of the kernel's default `cpu_set_t`).
pub const MAX_CPU: usize = 1023;
/// Restart policy of `imsl run`: on failure, 100 ms doubling up to 5 s, 20 restarts.
pub const DEFAULT_BACKOFF: Backoff = Backoff {
    initial: Duration::from_millis(100),
    max: Duration::from_secs(5),
    max_restarts: 20,
};
/// Deadline of every topic unless the launch file sets one: a cycle taking longer than this
/// counts as a stall.
pub const DEFAULT_DEADLINE: Duration = Duration::from_secs(10);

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

    /// Parses the text form of a core list, the one parser of `--cpus` and
    /// `IMSL_CPU_<SERVICE>`: core numbers and ranges, `0`, `0,2`, `1-3`, `0,2-3`, each core
    /// once. `Err` holds what was expected.
    pub fn parse_list(text: &str) -> Result<CpuSet, String> {
        let expected = || {
            format!(
                "a comma-separated list of distinct core numbers or ranges 0-{MAX_CPU} \
                 (like 0,2 or 1-3)"
            )
        };
        let mut values = Vec::new();
        for part in text.split(',').map(str::trim) {
            let (lo, hi) = match part.split_once('-') {
                Some((a, b)) => (a.trim().parse::<i64>(), b.trim().parse::<i64>()),
                None => (part.parse::<i64>(), part.parse::<i64>()),
            };
            let (Ok(lo), Ok(hi)) = (lo, hi) else {
                return Err(expected());
            };
            // Bounded before expanding, so a huge range allocates nothing.
            if lo > hi || hi > MAX_CPU as i64 {
                return Err(expected());
            }
            values.extend(lo..=hi);
        }
        CpuSet::from_values(&values).map_err(|_| expected())
    }

    /// Parses the `--cpus` form (as [`CpuSet::parse_list`]).
    pub fn parse_arg(arg: &str) -> Result<CpuSet, String> {
        CpuSet::parse_list(arg).map_err(|e| format!("--cpus {arg}: expected {e}"))
    }

    /// A set from a launch file's list; `Err` holds what was expected.
    pub fn from_values(values: &[i64]) -> Result<CpuSet, String> {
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

    /// A deadline per topic, indexed like [`Topic::ALL`].
    pub fn per_topic(deadlines: [Duration; 5]) -> Health {
        Health { deadlines }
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
    /// `[hosts.NAME]`: the hosts of a split run, sorted by name (empty: one host).
    pub hosts: Vec<HostPlan>,
    /// The host of each service, indexed like [`Service::ALL`] (with [`Launch::hosts`]).
    pub placement: Option<[String; 5]>,
}

/// One host of a run split over machines: its zenoh link and frame compression.
#[derive(Clone, Debug, PartialEq)]
pub struct HostPlan {
    pub name: String,
    /// Endpoints, TLS and user; the password stays in `password_file` until a bridge starts.
    pub link: imsl_bridge::LinkConfig,
    pub password_file: Option<PathBuf>,
    pub compress: imsl_bridge::Compress,
}

/// The service that reads `topic` (the ring's next stage).
pub fn consumer(topic: Topic) -> Service {
    match topic {
        Topic::ActuatorState => Service::Camera,
        Topic::Frame => Service::FeatureExtraction,
        Topic::Features => Service::AspectInference,
        Topic::Belief => Service::Learner,
        Topic::Command => Service::Actuator,
    }
}

/// The service that publishes `topic`.
pub fn producer(topic: Topic) -> Service {
    match topic {
        Topic::ActuatorState => Service::Actuator,
        Topic::Frame => Service::Camera,
        Topic::Features => Service::FeatureExtraction,
        Topic::Belief => Service::AspectInference,
        Topic::Command => Service::Learner,
    }
}

/// The frame rate of a free-running camera started from a launch file without `run.fps`.
pub const FILE_FPS: f64 = 30.0;

/// The position of `topic` in [`Topic::ALL`].
pub fn topic_index(topic: Topic) -> usize {
    Topic::ALL
        .iter()
        .position(|&t| t == topic)
        .unwrap_or_default()
}

impl Launch {
    /// The launch of a run given on the command line (`imsl run`, processes mode): `spec`'s
    /// parameters and clock, on-failure restarts with [`DEFAULT_BACKOFF`], no pinning, default
    /// scheduling and [`DEFAULT_DEADLINE`].
    pub fn for_run(
        spec: RunSpec,
        name: Option<String>,
        out: PathBuf,
        record: Option<PathBuf>,
    ) -> Launch {
        Launch {
            origin: "imsl run".into(),
            name,
            world: spec.world,
            world_toml: spec.world_toml,
            strategy: spec.strategy,
            seed: spec.seed,
            learner: spec.learner,
            aspects: spec.aspects,
            camera: spec.camera,
            actuator: spec.actuator,
            out,
            services: Service::ALL.map(|service| ServicePlan {
                service,
                restart: Restart::OnFailure(DEFAULT_BACKOFF),
                affinity: None,
                scheduling: None,
            }),
            health: Health::uniform(DEFAULT_DEADLINE),
            clock: spec.clock,
            record,
            hosts: Vec::new(),
            placement: None,
        }
    }

    /// The host `service` runs on (`None` in a run on one host).
    pub fn host_of(&self, service: Service) -> Option<&str> {
        self.placement
            .as_ref()
            .map(|p| p[service_index(service)].as_str())
    }

    /// The host named `name`.
    pub fn host(&self, name: &str) -> Option<&HostPlan> {
        self.hosts.iter().find(|h| h.name == name)
    }

    /// The services placed on host `name`, in pipeline order.
    pub fn services_on(&self, name: &str) -> Vec<Service> {
        Service::ALL
            .into_iter()
            .filter(|&s| self.host_of(s) == Some(name))
            .collect()
    }

    /// The host that runs the learner: it collects and writes the run's outputs.
    pub fn primary_host(&self) -> Option<&str> {
        self.host_of(Service::Learner)
    }

    /// Whether the supervisor of `host` (`None`: a run on one host) follows the cycles and
    /// writes the outputs: on one host it does, on a split run the primary host does.
    pub fn writes_outputs(&self, host: Option<&str>) -> bool {
        host.is_none() || host == self.primary_host()
    }

    /// The topics host `name`'s bridge carries: (produced here and read elsewhere, read here
    /// and produced elsewhere), in pipeline order.
    pub fn bridge_topics(&self, name: &str) -> (Vec<Topic>, Vec<Topic>) {
        let here = |s| self.host_of(s) == Some(name);
        let outbound = Topic::ALL
            .into_iter()
            .filter(|&t| here(producer(t)) && !here(consumer(t)))
            .collect();
        let inbound = Topic::ALL
            .into_iter()
            .filter(|&t| here(consumer(t)) && !here(producer(t)))
            .collect();
        (outbound, inbound)
    }

    /// The run folder of host `name` of a split run launched from this file
    /// (`<out>/.imsl-<host>`), or of a run on one host.
    pub fn host_run_dir(&self, host: Option<&str>) -> PathBuf {
        match host {
            Some(h) => self.out.join(format!(".imsl-{h}")),
            None => self.run_dir(),
        }
    }

    /// What host `host`'s bridge runs with in run `run`, keeping its state in `dir`; reads the
    /// host's password file.
    pub fn bridge_config(
        &self,
        run: &str,
        host: &str,
        dir: &std::path::Path,
    ) -> anyhow::Result<imsl_bridge::BridgeConfig> {
        let Some(plan) = self.host(host) else {
            let names: Vec<&str> = self.hosts.iter().map(|h| h.name.as_str()).collect();
            anyhow::bail!(
                "launch file {}: --host {host:?}: expected one of its hosts ({})",
                self.origin,
                if names.is_empty() {
                    "it has no [hosts]".to_string()
                } else {
                    names.join(", ")
                }
            );
        };
        let mut link = plan.link.clone();
        if let Some(path) = &plan.password_file {
            link.password = Some(read_password(path).map_err(|e| {
                anyhow::anyhow!(
                    "launch file {}: hosts.{host}.password_file = {}: expected {e}",
                    self.origin,
                    path.display()
                )
            })?);
        }
        let (outbound, inbound) = self.bridge_topics(host);
        Ok(imsl_bridge::BridgeConfig {
            run: run.to_string(),
            host: host.to_string(),
            domain: imsl_transport::host_domain(run, host),
            outbound,
            inbound,
            compress: plan.compress,
            link,
            dir: dir.to_path_buf(),
        })
    }

    /// The topics that exist in host `name`'s domain (`None`: every topic, one host).
    pub fn topics_on(&self, name: Option<&str>) -> Vec<Topic> {
        match name {
            None => Topic::ALL.to_vec(),
            Some(name) => Topic::ALL
                .into_iter()
                .filter(|&t| {
                    self.host_of(producer(t)) == Some(name)
                        || self.host_of(consumer(t)) == Some(name)
                })
                .collect(),
        }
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
            mode: Mode::Processes,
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

/// The password in `path`: its first line, not empty.
pub fn read_password(path: &std::path::Path) -> Result<String, String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("a readable password file ({e})"))?;
    let line = text.lines().next().unwrap_or("").trim().to_string();
    if line.is_empty() {
        return Err("a password file whose first line is the password".into());
    }
    Ok(line)
}
