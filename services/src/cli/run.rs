//! `imsl run` and `imsl launch`: a run in process (`--mode inproc`) or as a supervised process
//! set, its progress line, and the summary printed at the end.

use crate::cli::{BridgeArgs, LaunchArgs, RunArgs};
use crate::report::finish::write_outputs;
use crate::report::monitor::Progress;
use crate::report::outputs::Summary;
use crate::run::clock::for_camera;
use crate::run::config::RunSpec;
use crate::run::inproc::run_inproc_to_end;
use crate::run::launch::plan::Launch;
use crate::run::mode::Mode;
use crate::run::status::EXIT_CONFIG;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::process::ExitCode;
use std::time::Instant;

/// A unique run name: the process id and a counter, so parallel runs never share services.
pub fn unique_run_name() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    format!(
        "r{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A progress line on stderr: cycle, aspects, M1 and the cycle rate.
pub struct ProgressLine {
    bar: Option<ProgressBar>,
    start: Instant,
}

impl ProgressLine {
    pub fn new(quiet: bool) -> Self {
        let bar = (!quiet).then(|| {
            let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr_with_hz(10));
            bar.set_style(ProgressStyle::with_template("{spinner} {msg}").expect("valid template"));
            bar
        });
        ProgressLine {
            bar,
            start: Instant::now(),
        }
    }

    pub fn update(&self, p: &Progress) {
        if let Some(bar) = &self.bar {
            let secs = self.start.elapsed().as_secs_f64().max(1e-9);
            bar.set_message(format!(
                "actions {:>6}  aspects {:>3}  M1 {:.5}  {:.0} cycles/s",
                p.actions,
                p.aspects,
                p.m1,
                p.actions as f64 / secs
            ));
            bar.tick();
        }
    }

    /// Prints a log line above the progress line.
    pub fn log(&self, message: &str) {
        match &self.bar {
            Some(bar) => bar.suspend(|| eprintln!("imsl: {message}")),
            None => eprintln!("imsl: {message}"),
        }
    }

    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }
}

pub fn run(args: &RunArgs) -> Result<ExitCode> {
    let name = args.run.clone().unwrap_or_else(unique_run_name);
    let mut spec = RunSpec::from_args(
        &args.common,
        name.clone(),
        &args.strategy,
        args.seed,
        args.mode,
        &args.camera,
        &args.actuator,
    )?;
    spec.clock = for_camera(args.clock, args.fps, &args.camera, args.mode);
    if args.mode == Mode::Processes {
        let launch = Launch::for_run(
            spec,
            args.run.clone(),
            args.out.clone(),
            args.record.clone(),
        );
        return supervise(&launch, &name, args.quiet, None);
    }
    let mut run = spec.validate()?;
    run.record = args.record.clone();
    let line = ProgressLine::new(args.quiet);
    // On a thread of rayon's pool, so the stages' parallel loops start on the calling thread
    // instead of handing their work over and sleeping (see `node::entry::run_node`).
    let ended = rayon::scope(|_| run_inproc_to_end(&run, &mut |p| line.update(p)))?;
    line.finish();
    if ended.error.is_some() {
        eprintln!("imsl: the run failed; writing the outputs of its finished cycles");
    }
    let result = &ended.result;
    let summary = write_outputs(
        &args.out,
        &run,
        &result.monitor,
        &result.learner,
        &result.bank,
        0,
    )?;
    print_summary(&summary, &args.out);
    match ended.error {
        Some(e) => Err(e),
        None => Ok(ExitCode::SUCCESS),
    }
}

fn print_summary(summary: &Summary, out: &std::path::Path) {
    println!(
        "{} on {}: {} actions, {} aspects, M1 {:.6}, {} (outputs in {})",
        summary.strategy,
        summary.world,
        summary.actions,
        summary.aspects,
        summary.m1,
        if summary.habituated {
            "habituated"
        } else {
            "not habituated"
        },
        out.display()
    );
}

/// `imsl launch FILE`.
pub fn launch(args: &LaunchArgs) -> Result<ExitCode> {
    let mut launch = Launch::load(&args.file)?;
    if let Ok(text) = std::fs::read_to_string(&args.file)
        && !Launch::has_run_table(&text)
    {
        eprintln!(
            "imsl: warning: launch file {} has no [run] table: running the defaults (world {}, {})",
            args.file.display(),
            launch.world,
            match launch.learner.max_actions {
                Some(n) => format!("up to {n} actions"),
                None => "no action limit: until habituation".to_string(),
            }
        );
    }
    if let Some(out) = &args.out {
        launch.out = out.clone();
    }
    let host = match &args.host {
        Some(h) => {
            if launch.host(h).is_none() {
                let names: Vec<&str> = launch.hosts.iter().map(|h| h.name.as_str()).collect();
                eprintln!(
                    "imsl: error: launch file {}: --host {h:?}: expected one of its hosts ({})",
                    args.file.display(),
                    if names.is_empty() {
                        "it has no [hosts]".to_string()
                    } else {
                        names.join(", ")
                    }
                );
                return Ok(ExitCode::from(EXIT_CONFIG));
            }
            Some(h.as_str())
        }
        None if !launch.hosts.is_empty() => {
            eprintln!(
                "imsl: error: launch file {} places its services on hosts: start each with --host NAME",
                args.file.display()
            );
            return Ok(ExitCode::from(EXIT_CONFIG));
        }
        None => None,
    };
    // A split run needs one name on every host: the file's or --run.
    let name = match (host, launch.run_name(args.run.as_deref())) {
        (_, Some(name)) => name,
        (Some(_), None) => {
            eprintln!(
                "imsl: error: launch file {}: run.name: a run split over hosts needs a name every host shares (run.name or --run)",
                args.file.display()
            );
            return Ok(ExitCode::from(EXIT_CONFIG));
        }
        (None, None) => unique_run_name(),
    };
    supervise(&launch, &name, args.quiet, host)
}

/// `imsl bridge FILE --host NAME`: one host's zenoh bridge, by hand.
pub fn bridge(args: &BridgeArgs) -> Result<ExitCode> {
    let launch = Launch::load(&args.file)?;
    let Some(name) = launch.run_name(args.run.as_deref()) else {
        anyhow::bail!(
            "launch file {}: run.name: the bridge needs the run's name (run.name or --run)",
            args.file.display()
        );
    };
    let dir = args
        .dir
        .clone()
        .unwrap_or_else(|| launch.host_run_dir(Some(&args.host)));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let config = launch.bridge_config(&name, &args.host, &dir)?;
    match imsl_bridge::run_bridge(&config) {
        Ok(()) => Ok(ExitCode::SUCCESS),
        Err(e) if e.is_interrupted() => Ok(ExitCode::SUCCESS),
        Err(e) if e.is_config() => {
            // The supervisor ends the run on this status instead of restarting the bridge.
            eprintln!("imsl bridge {}: error: {e}", args.host);
            Ok(ExitCode::from(EXIT_CONFIG))
        }
        Err(e) => Err(e.into()),
    }
}

/// Runs `launch` as run `name` (on host `host` of a split run) under the supervisor and writes
/// its outputs (on the primary host of a split run, the one with the learner).
fn supervise(launch: &Launch, name: &str, quiet: bool, host: Option<&str>) -> Result<ExitCode> {
    let run = launch.run(name)?;
    // A driver that cannot open, or cores this machine lacks, fail every service start the
    // same way: say so once, before any starts, as the configuration error it is.
    let env = |var: &str| std::env::var_os(var).map(|v| v.to_string_lossy().into_owned());
    if let Err(e) = check_cpu_env(launch, env)
        .and_then(|()| check_cores(launch))
        .and_then(|()| crate::run::factory::check_drivers(&run))
    {
        eprintln!("imsl: error: {e:#}");
        return Ok(ExitCode::from(EXIT_CONFIG));
    }
    if !quiet {
        eprintln!("imsl: run {name} (follow it with `imsl status --run {name}`)");
    }
    let primary = launch.writes_outputs(host);
    let line = ProgressLine::new(quiet || !primary);
    let dir = launch.host_run_dir(host);
    let supervised = crate::supervise::supervisor::run_processes(
        &run,
        launch,
        host,
        &dir,
        &mut |p| line.update(p),
        &mut |m| line.log(m),
    )?;
    line.finish();
    if supervised.interrupted {
        eprintln!("imsl: interrupted; writing the outputs so far");
    }
    if let Some(why) = &supervised.stopped {
        eprintln!("imsl: stopped: {why}; writing the outputs so far");
    }
    if supervised.error.is_some() {
        eprintln!("imsl: the run failed; writing the outputs of its finished cycles");
    }
    if !primary {
        eprintln!(
            "imsl: host {} of run {name} ended; host {} writes the outputs",
            host.unwrap_or_default(),
            launch.primary_host().unwrap_or_default()
        );
        return ended(supervised.error, supervised.fatal.is_some(), || {
            supervised.stopped.is_some()
        });
    }
    let r = &supervised.result;
    let mut summary = write_outputs(
        &launch.out,
        &run,
        &r.monitor,
        &r.learner,
        &r.bank,
        supervised.restarts,
    )?;
    if !supervised.swaps.is_empty() {
        // The driver swaps join the summary (a run without swaps keeps the summary it had).
        summary.swaps = supervised.swaps.clone();
        crate::report::outputs::write_json(&launch.out.join("summary.json"), &summary)?;
    }
    print_summary(&summary, &launch.out);
    ended(supervised.error, supervised.fatal.is_some(), || {
        supervised.stopped.is_some()
    })
}

/// The exit status of a run whose outputs are written: a configuration error (a service
/// exited with [`EXIT_CONFIG`]) is reported on one line with that status, any other error as
/// the command's error; a run stopped by a service whose policy is `never` exits with 1.
fn ended(
    error: Option<anyhow::Error>,
    config_error: bool,
    stopped: impl FnOnce() -> bool,
) -> Result<ExitCode> {
    match error {
        Some(e) if config_error => {
            eprintln!("imsl: error: {e:#}");
            Ok(ExitCode::from(EXIT_CONFIG))
        }
        Some(e) => Err(e),
        None if stopped() => Ok(ExitCode::from(1)),
        None => Ok(ExitCode::SUCCESS),
    }
}

/// The cores this process may run on (its affinity mask: online cores not excluded by a
/// cgroup or a parent's pinning).
fn allowed_cores() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: reads this thread's affinity into a valid set of the size given.
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Vec::new();
    }
    // SAFETY: reads bits of a valid set, below its size in bits.
    (0..libc::CPU_SETSIZE as usize)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect()
}

/// Every `IMSL_CPU_<SERVICE>` set in the environment (`env` looks a variable up) is a core list
/// of cores this machine has: each service would otherwise fail its every start the same way.
fn check_cpu_env(launch: &Launch, env: impl Fn(&str) -> Option<String>) -> Result<()> {
    let allowed = allowed_cores();
    for plan in &launch.services {
        let var = crate::node::placement::cpu_env_var(plan.service.name());
        let Some(value) = env(&var) else { continue };
        let (cpus, _) = crate::node::placement::choose_affinity(&var, Some(&value), None)
            .map_err(anyhow::Error::msg)?;
        let Some(cpus) = cpus else { continue };
        if let Some(c) = cpus
            .cores()
            .iter()
            .find(|c| !allowed.is_empty() && !allowed.contains(c))
        {
            let have: Vec<String> = allowed.iter().map(usize::to_string).collect();
            anyhow::bail!(
                "{var}={value:?}: expected cores of this machine ({}); it has no core {c}",
                have.join(", ")
            );
        }
    }
    Ok(())
}

/// Every core a service of `launch` is pinned to exists on this machine (checked where the
/// services start, not where a launch file is read: `imsl deploy` may write units for another
/// machine).
fn check_cores(launch: &Launch) -> Result<()> {
    let allowed = allowed_cores();
    if allowed.is_empty() {
        return Ok(());
    }
    let pinned: Vec<_> = launch.services.iter().map(|p| &p.affinity).collect();
    let same = pinned.windows(2).all(|w| w[0] == w[1]);
    for plan in &launch.services {
        let Some(cpus) = &plan.affinity else { continue };
        let missing: Vec<usize> = cpus
            .cores()
            .iter()
            .copied()
            .filter(|c| !allowed.contains(c))
            .collect();
        if missing.is_empty() {
            continue;
        }
        let key = if same {
            "defaults.affinity".to_string()
        } else {
            format!("services.{}.affinity", plan.service.name())
        };
        let have: Vec<String> = allowed.iter().map(usize::to_string).collect();
        anyhow::bail!(
            "launch file {}: {key} = {:?}: expected cores of this machine ({}); it has no core {}",
            launch.origin,
            cpus.cores(),
            have.join(", "),
            missing
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn launch(text: &str) -> Launch {
        Launch::parse(text, "test.toml", std::path::Path::new(".")).expect("valid launch file")
    }

    #[test]
    fn a_bad_cpu_variable_is_an_error_naming_it_before_any_start() {
        let l = launch("[run]\nname = \"x\"\n");
        let bad = |var: &str| (var == "IMSL_CPU_LEARNER").then(|| "3-1".to_string());
        let e = check_cpu_env(&l, bad)
            .expect_err("a reversed range")
            .to_string();
        assert!(e.starts_with("IMSL_CPU_LEARNER=\"3-1\": expected"), "{e}");
        let absent = |var: &str| (var == "IMSL_CPU_CAMERA").then(|| "100000".to_string());
        assert!(check_cpu_env(&l, absent).is_err());
        assert!(check_cpu_env(&l, |_| None).is_ok());
        if let Some(&core) = allowed_cores().first() {
            let good = move |var: &str| (var == "IMSL_CPU_ACTUATOR").then(|| core.to_string());
            assert!(check_cpu_env(&l, good).is_ok());
        }
    }

    #[test]
    fn cores_the_machine_lacks_are_an_error_naming_the_file_and_key() {
        assert!(check_cores(&launch("[run]\nmax_actions = 3\n")).is_ok());
        let first = allowed_cores()[0];
        let ok = format!("[services.camera]\naffinity = [{first}]\n");
        assert!(check_cores(&launch(&ok)).is_ok());
        let e = check_cores(&launch("[services.camera]\naffinity = [1023]\n"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("launch file test.toml: services.camera.affinity = [1023]: expected cores of this machine")
                && e.ends_with("it has no core 1023"),
            "{e}"
        );
        let e = check_cores(&launch("[defaults]\naffinity = [1023]\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("defaults.affinity = [1023]"), "{e}");
    }

    #[test]
    fn a_launch_file_without_a_run_table_is_noticed() {
        assert!(!Launch::has_run_table(""));
        assert!(!Launch::has_run_table(
            "[services.camera]\naffinity = [0]\n"
        ));
        assert!(Launch::has_run_table("[run]\nmax_actions = 3\n"));
        assert!(Launch::has_run_table("run.max_actions = 3\n"));
    }
}
