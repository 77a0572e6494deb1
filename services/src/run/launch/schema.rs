//! The launch file as written: its TOML schema (`deny_unknown_fields` everywhere, so a misspelt
//! key is an error naming it). Every value is optional here; [`super::validate`] fills in the
//! defaults and checks the ranges.

use crate::run::clock::ClockArg;
use crate::run::launch::plan::SchedPolicy;
use serde::Deserialize;
use std::path::PathBuf;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchToml {
    #[serde(default)]
    pub run: RunToml,
    #[serde(default)]
    pub defaults: PlacementToml,
    #[serde(default)]
    pub services: ServicesToml,
    #[serde(default)]
    pub health: HealthToml,
    /// `[hosts.NAME]`: the hosts of a run split over machines, joined by zenoh.
    #[serde(default)]
    pub hosts: std::collections::BTreeMap<String, HostToml>,
}

/// `[hosts.NAME]`: one host's zenoh link.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostToml {
    pub listen: Option<Vec<String>>,
    pub connect: Option<Vec<String>>,
    pub tls: Option<TlsToml>,
    pub user: Option<String>,
    pub password_file: Option<PathBuf>,
    pub compress: Option<String>,
}

/// `[hosts.NAME.tls]`: PEM files of mutual TLS.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsToml {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunToml {
    pub name: Option<String>,
    pub world: Option<String>,
    pub strategy: Option<String>,
    pub threshold: Option<f64>,
    pub seed: Option<u64>,
    pub max_actions: Option<u64>,
    pub reading: Option<String>,
    pub window: Option<f64>,
    pub initial_reward: Option<f64>,
    pub initial_exit: Option<String>,
    pub weight_floor: Option<f64>,
    pub belief_cut: Option<f64>,
    pub confirm_views: Option<u32>,
    pub pending_belief: Option<String>,
    pub horizon: Option<u32>,
    pub out: Option<PathBuf>,
    pub clock: Option<ClockToml>,
    pub fps: Option<f64>,
}

/// `run.clock`: as `imsl run --clock`.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockToml {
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
pub struct PlacementToml {
    pub restart: Option<RestartToml>,
    pub affinity: Option<Vec<i64>>,
    pub scheduling: Option<SchedulingToml>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceToml {
    pub driver: Option<String>,
    /// The `[hosts.NAME]` the service runs on.
    pub host: Option<String>,
    pub restart: Option<RestartToml>,
    pub affinity: Option<Vec<i64>>,
    pub scheduling: Option<SchedulingToml>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServicesToml {
    pub camera: Option<ServiceToml>,
    #[serde(rename = "feature-extraction", alias = "features")]
    pub feature_extraction: Option<ServiceToml>,
    #[serde(rename = "aspect-inference", alias = "aspects")]
    pub aspect_inference: Option<ServiceToml>,
    pub learner: Option<ServiceToml>,
    pub actuator: Option<ServiceToml>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicyToml {
    Never,
    OnFailure,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RestartToml {
    pub policy: RestartPolicyToml,
    pub initial_backoff_ms: Option<u64>,
    pub max_backoff_ms: Option<u64>,
    pub max_restarts: Option<u32>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SchedulingToml {
    pub policy: SchedPolicy,
    pub priority: i64,
    #[serde(default)]
    pub required: bool,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HealthToml {
    pub deadline_ms: Option<u64>,
    #[serde(default)]
    pub deadlines: DeadlinesToml,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeadlinesToml {
    pub actuator_state: Option<u64>,
    pub frame: Option<u64>,
    pub features: Option<u64>,
    pub belief: Option<u64>,
    pub command: Option<u64>,
}
