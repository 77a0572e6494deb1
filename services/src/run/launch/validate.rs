//! Reading a launch file: TOML text to a validated [`Launch`], every error one line naming the
//! file, the key, the value and what was expected.

use crate::run::clock::{ClockArg, for_camera};
use crate::run::config::{DEFAULT_OUT, DEFAULT_SEED, DEFAULT_STRATEGY, LoopArgs};
use crate::run::launch::plan::{
    Backoff, CpuSet, DEFAULT_BACKOFF, DEFAULT_DEADLINE, FILE_FPS, Health, Launch, Restart,
    Scheduling, ServicePlan,
};
use crate::run::launch::plan::{HostPlan, read_password};
use crate::run::launch::schema::{
    HealthToml, HostToml, LaunchToml, RestartPolicyToml, RestartToml, SchedulingToml,
};
use crate::run::mode::Mode;
use crate::run::service::Service;
use imsl_bridge::{Compress, LinkConfig, TlsFiles};
use imsl_common::driver::DriverSpec;
use imsl_common::learner::{LearnerParams, Reading};
use imsl_common::msg::Topic;
use imsl_common::perception::aspects::AspectParams;
use imsl_sim::world::World;
use imsl_transport::{validate_host_name, validate_run_name};
use std::path::{Path, PathBuf};
use std::time::Duration;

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

impl Launch {
    /// Whether a launch file's text has a `[run]` table (one without it runs the defaults,
    /// which is valid but rarely what was meant).
    pub fn has_run_table(text: &str) -> bool {
        text.lines().any(|l| {
            let l = l.trim_start();
            l.starts_with("[run]") || l.starts_with("run.") || l.starts_with("run =")
        })
    }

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
        let defaults = LoopArgs::default();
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
        let strategy = run.strategy.unwrap_or_else(|| DEFAULT_STRATEGY.to_string());
        imsl_common::strategy::by_name(&strategy, &Default::default()).map_err(|_| {
            self.invalid(
                "run.strategy",
                &strategy,
                "im, random, greedy, pig, count or lookahead",
            )
        })?;
        let reading_text = run.reading.unwrap_or(defaults.reading);
        let reading: Reading = reading_text.parse().map_err(|_| {
            self.invalid(
                "run.reading",
                &reading_text,
                "belief-weighted, visited or literal",
            )
        })?;
        let exit_text = run.initial_exit.unwrap_or(defaults.initial_exit);
        let initial_exit = exit_text.parse().map_err(|_| {
            self.invalid("run.initial_exit", &exit_text, "window, sample or replace")
        })?;
        let weight_floor = run.weight_floor.unwrap_or(defaults.weight_floor);
        if !(weight_floor.is_finite() && weight_floor >= 0.0) {
            return Err(self.invalid("run.weight_floor", weight_floor, "a finite number >= 0"));
        }
        let belief_cut = run.belief_cut.unwrap_or(defaults.belief_cut);
        if !(belief_cut.is_finite() && (0.0..0.5).contains(&belief_cut)) {
            return Err(self.invalid("run.belief_cut", belief_cut, "a number in [0, 0.5)"));
        }
        let horizon = run.horizon.unwrap_or(defaults.horizon);
        if !(1..=imsl_common::strategy::MAX_HORIZON).contains(&horizon) {
            return Err(self.invalid("run.horizon", horizon, "1 to 50 steps"));
        }
        let max_actions = run.max_actions.unwrap_or(defaults.max_actions);
        if max_actions == 0 {
            return Err(self.invalid("run.max_actions", 0, "at least 1"));
        }
        let learner = LearnerParams {
            window: self.positive("run.window", run.window.unwrap_or(defaults.window))?,
            initial_reward: self.positive(
                "run.initial_reward",
                run.initial_reward.unwrap_or(defaults.initial_reward),
            )?,
            initial_exit,
            reading,
            weight_floor,
            belief_cut,
            threshold: self
                .positive("run.threshold", run.threshold.unwrap_or(defaults.threshold))?,
            max_actions: Some(max_actions),
            horizon,
            watch: defaults.watch,
            watch_relearn: LearnerParams::default().watch_relearn,
        };
        let confirm_views = run
            .confirm_views
            .or(defaults.confirm_views)
            .or(world_confirm_views)
            .unwrap_or(AspectParams::default().confirm_views);
        if !(1..=1000).contains(&confirm_views) {
            return Err(self.invalid("run.confirm_views", confirm_views, "1 to 1000"));
        }
        let pending_text = run.pending_belief.unwrap_or(defaults.pending_belief);
        let pending_belief = pending_text.parse().map_err(|_| {
            self.invalid("run.pending_belief", &pending_text, "known or discounted")
        })?;
        let aspects = AspectParams {
            confirm_views,
            pending_belief,
            ..AspectParams::default()
        };
        let out = self.resolve(&run.out.unwrap_or_else(|| PathBuf::from(DEFAULT_OUT)));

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
        let mut placed: Vec<Option<String>> = Vec::with_capacity(5);
        for (service, section) in Service::ALL.into_iter().zip(sections) {
            let section = section.unwrap_or_default();
            let prefix = format!("services.{}", service.name());
            placed.push(section.host);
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
        let (hosts, placement) = self.hosts(file.hosts, placed)?;
        let fps = match run.fps {
            None => FILE_FPS,
            Some(fps) if fps.is_finite() && fps > 0.0 && fps <= crate::run::clock::MAX_FPS => fps,
            Some(fps) => {
                return Err(self.invalid(
                    "run.fps",
                    fps,
                    &format!(
                        "a frame rate in (0, {}] frames per second",
                        crate::run::clock::MAX_FPS
                    ),
                ));
            }
        };
        let clock_arg = run.clock.map_or(ClockArg::Auto, ClockArg::from);
        let clock = for_camera(clock_arg, fps, &camera, Mode::Processes);
        Ok(Launch {
            origin: self.origin.to_string(),
            name,
            world,
            world_toml,
            strategy,
            seed: run.seed.unwrap_or(DEFAULT_SEED),
            learner,
            aspects,
            camera,
            actuator,
            out,
            services,
            health,
            clock,
            record: None,
            hosts,
            placement,
        })
    }

    /// `[hosts.NAME]` and `services.SERVICE.host`: with hosts, every service names one of them.
    fn hosts(
        &self,
        tables: std::collections::BTreeMap<String, HostToml>,
        placed: Vec<Option<String>>,
    ) -> R<(Vec<HostPlan>, Option<[String; 5]>)> {
        if tables.is_empty() {
            if let Some((service, Some(host))) = Service::ALL
                .into_iter()
                .zip(&placed)
                .find(|(_, h)| h.is_some())
            {
                return Err(self.invalid(
                    &format!("services.{}.host", service.name()),
                    format!("{host:?}"),
                    "a host defined by a [hosts.NAME] table (the file has none)",
                ));
            }
            return Ok((Vec::new(), None));
        }
        let mut hosts = Vec::new();
        for (name, t) in tables {
            let key = format!("hosts.{name}");
            validate_host_name(&name).map_err(|_| {
                self.invalid(
                    &key,
                    format!("{name:?}"),
                    "a host name of 1 to 32 characters from [A-Za-z0-9-], starting with a letter or digit",
                )
            })?;
            let tls = t.tls.map(|tls| TlsFiles {
                ca: self.resolve(&tls.ca),
                cert: self.resolve(&tls.cert),
                key: self.resolve(&tls.key),
            });
            if let Some(tls) = &tls {
                for (field, path) in [("ca", &tls.ca), ("cert", &tls.cert), ("key", &tls.key)] {
                    if !path.is_file() {
                        return Err(self.invalid(
                            &format!("{key}.tls.{field}"),
                            path.display(),
                            "a readable PEM file",
                        ));
                    }
                }
            }
            let password_file = t.password_file.map(|p| self.resolve(&p));
            let password = match &password_file {
                Some(path) => Some(read_password(path).map_err(|e| {
                    self.invalid(&format!("{key}.password_file"), path.display(), &e)
                })?),
                None => None,
            };
            let link = LinkConfig {
                listen: t.listen.unwrap_or_default(),
                connect: t.connect.unwrap_or_default(),
                tls,
                user: t.user,
                password,
            };
            if link.listen.is_empty() && link.connect.is_empty() {
                return Err(self.invalid(
                    &format!("{key}.listen"),
                    "[]",
                    "at least one endpoint to listen on or connect to",
                ));
            }
            link.check().map_err(|(field, expected)| {
                let value = match field.as_str() {
                    "listen" => format!("{:?}", link.listen),
                    "connect" => format!("{:?}", link.connect),
                    _ => format!("{:?}", link.user),
                };
                self.invalid(&format!("{key}.{field}"), value, &expected)
            })?;
            let compress = match t.compress {
                None => Compress::None,
                Some(c) => c
                    .parse()
                    .map_err(|e: String| self.invalid(&format!("{key}.compress"), &c, &e))?,
            };
            hosts.push(HostPlan {
                name,
                link: LinkConfig {
                    password: None,
                    ..link
                },
                password_file,
                compress,
            });
        }
        let names: Vec<&str> = hosts.iter().map(|h| h.name.as_str()).collect();
        let mut placement = Vec::with_capacity(5);
        for (service, host) in Service::ALL.into_iter().zip(placed) {
            let key = format!("services.{}.host", service.name());
            match host {
                Some(h) if names.contains(&h.as_str()) => placement.push(h),
                Some(h) => {
                    return Err(self.invalid(
                        &key,
                        format!("{h:?}"),
                        &format!("one of the hosts {}", names.join(", ")),
                    ));
                }
                None => {
                    return Err(self.invalid(
                        &key,
                        "(missing)",
                        &format!(
                            "a host for every service when [hosts] is given: one of {}",
                            names.join(", ")
                        ),
                    ));
                }
            }
        }
        let placement: [String; 5] = match placement.try_into() {
            Ok(p) => p,
            Err(_) => unreachable!("one host per service"),
        };
        Ok((hosts, Some(placement)))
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
        Ok(Health::per_topic(deadlines))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::clock::ClockSpec;
    use crate::run::launch::plan::SchedPolicy;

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
        let d = LoopArgs::default();
        assert_eq!(l.world, "room");
        assert_eq!(l.strategy, DEFAULT_STRATEGY);
        assert_eq!(l.learner.threshold, d.threshold);
        assert_eq!(l.learner.max_actions, Some(d.max_actions));
        assert_eq!(l.out, Path::new("/base").join(DEFAULT_OUT));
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
        assert_keys(&cases);
    }

    /// Each launch file text is refused naming its key.
    fn assert_keys<T: AsRef<str>>(cases: &[(T, &str)]) {
        let wrong: Vec<String> = cases
            .iter()
            .filter_map(|(text, key)| {
                let got = key_of(text.as_ref());
                (got != *key).then(|| format!("{:?}: got {got}, expected {key}", text.as_ref()))
            })
            .collect();
        assert!(wrong.is_empty(), "{wrong:#?}");
    }

    #[test]
    fn bad_hosts_name_the_key() {
        let all = "[services.camera]\nhost = \"a\"\n[services.actuator]\nhost = \"a\"\n\
                   [services.feature-extraction]\nhost = \"a\"\n[services.aspect-inference]\n\
                   host = \"a\"\n[services.learner]\nhost = \"a\"\n";
        let with = |host: &str| format!("{host}\n{all}");
        let cases = [
            (
                "[services.camera]\nhost = \"a\"".to_string(),
                "services.camera.host",
            ),
            (with("[hosts.a]\nlisten = []"), "hosts.a.listen"),
            (
                with("[hosts.a]\nlisten = [\"udp/127.0.0.1:1\"]"),
                "hosts.a.listen",
            ),
            (
                with("[hosts.a]\nlisten = [\"tcp/10.0.0.1:7447\"]"),
                "hosts.a.listen",
            ),
            (
                with("[hosts.a]\nconnect = [\"tls/127.0.0.1:7447\"]"),
                "hosts.a.connect",
            ),
            (
                with("[hosts.a]\nlisten = [\"tcp/127.0.0.1:1\"]\ncompress = \"zip\""),
                "hosts.a.compress",
            ),
            (
                with("[hosts.a]\nlisten = [\"tcp/127.0.0.1:1\"]\npassword_file = \"nope\""),
                "hosts.a.password_file",
            ),
            (
                with(
                    "[hosts.a]\nlisten = [\"tcp/127.0.0.1:1\"]\ntls = { ca = \"x\", cert = \"y\", key = \"z\" }",
                ),
                "hosts.a.tls.ca",
            ),
            (
                with("[hosts.a]\nlisten = [\"tcp/127.0.0.1:1\"]\nport = 3"),
                "hosts.a.port",
            ),
            (
                with("[hosts.a_b]\nlisten = [\"tcp/127.0.0.1:1\"]"),
                "hosts.a_b",
            ),
            (
                "[hosts.a]\nlisten = [\"tcp/127.0.0.1:1\"]\n[services.camera]\nhost = \"b\""
                    .to_string(),
                "services.camera.host",
            ),
        ];
        assert_keys(&cases);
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
            crate::run::clock::Pacing::Free {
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
