//! The `imsl` subcommands: thin glue from parsed arguments to the libraries.

use crate::cli::{
    BlobsArgs, Command, Deploy, DevsimArgs, DevsimDevice, Experiment, LaunchArgs, Mode, RenderArgs,
    RunArgs, SystemdArgs,
};
use crate::report::finish::write_outputs;
use crate::report::monitor::Progress;
use crate::run::config::RunSpec;
use crate::run::inproc::run_inproc;
use crate::run::launch::Launch;
use anyhow::{Context, Result};
use imsl_common::perception::blobs::{
    BlobDetector, GrayF32, LogParams, exact_blob_log, exact_memory_bytes,
};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::process::ExitCode;
use std::time::Instant;

/// Runs one parsed command.
pub fn dispatch(command: Command) -> Result<ExitCode> {
    match command {
        Command::Run(args) => run(&args),
        Command::Blobs(args) => blobs(&args),
        Command::Render(args) => render(&args),
        Command::Experiment(Experiment::Table1(args)) => {
            print!("{}", crate::experiment::table1(&args)?);
            println!(
                "wrote {} (and table1.png, fig3_m1.png, fig3_m2.png, model_error.png)",
                args.out.join("table1.csv").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment(Experiment::Table2(args)) => {
            print!("{}", crate::experiment::table2(&args)?);
            println!(
                "wrote {} (and table2.png)",
                args.out.join("table2.csv").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment(Experiment::Alpha(args)) => {
            print!("{}", crate::experiment::alpha(&args)?);
            println!(
                "wrote {} (and compute.csv, alpha.png)",
                args.out.join("alpha.csv").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Node(args) => crate::node::entry::run_node(&args),
        Command::Latency(args) => crate::introspect::latency::latency(&args.run, args.seconds),
        Command::Launch(args) => launch(&args),
        Command::Deploy(Deploy::Systemd(args)) => deploy_systemd(&args),
        Command::Topics(args) => crate::introspect::topics(&args),
        Command::Echo(args) => crate::introspect::echo(&args),
        Command::Hz(args) => crate::introspect::hz(&args),
        Command::Status(args) => crate::introspect::status(&args),
        Command::Import(crate::cli::Import::Tum(args)) => crate::tools::import::tum_command(&args),
        Command::Devsim(args) => devsim(&args),
    }
}

/// Set by SIGINT or SIGTERM while `imsl devsim` runs.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn request_stop(_signal: libc::c_int) {
    STOP.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// `imsl devsim`: runs a device simulator on a pseudo-terminal until SIGINT or SIGTERM,
/// injecting the `--fault` schedule and the faults typed on standard input.
fn devsim(args: &DevsimArgs) -> Result<ExitCode> {
    use imsl_hw::devsim::serve::{
        AnySim, DeviceKind, FAULT_FORMS, ServeOptions, parse_fault, parse_timed_fault,
    };
    use std::io::{BufRead, Write};
    use std::sync::atomic::Ordering;
    use std::sync::mpsc::{self, RecvTimeoutError};
    use std::time::Duration;

    let kind = match args.device {
        DevsimDevice::Ptu => DeviceKind::Ptu,
        DevsimDevice::Grbl => DeviceKind::Grbl,
        DevsimDevice::Dynamixel => DeviceKind::Dynamixel,
        DevsimDevice::Kinect => {
            let Some(dir) = &args.dir else {
                anyhow::bail!("imsl devsim kinect DIR: give the folder to write the dump to");
            };
            crate::tools::devsim_kinect::command(dir, &args.world, args.frames, args.seed)?;
            return Ok(ExitCode::SUCCESS);
        }
    };
    if let Some(dir) = &args.dir {
        anyhow::bail!(
            "imsl devsim {}: unexpected argument {} (a folder is for kinect only)",
            kind.driver(),
            dir.display()
        );
    }
    let mut schedule = Vec::new();
    for f in &args.faults {
        schedule.push((parse_timed_fault(f).context("--fault")?, f.clone()));
    }
    schedule.sort_by_key(|(t, _)| t.after);
    let handler = request_stop as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
    let options = ServeOptions {
        link: args.link.clone(),
        dxl_id: args.id,
    };
    let sim = AnySim::spawn(kind, &options).context("starting the simulator")?;
    let target = std::fs::read_link(sim.path())
        .map(|t| format!(" (now {})", t.display()))
        .unwrap_or_default();
    let mut stdout = std::io::stdout();
    writeln!(
        stdout,
        "{} simulator on {}{target}; stop with Ctrl-C",
        kind.driver(),
        sim.path().display()
    )?;
    writeln!(stdout, "--actuator {}", sim.driver_name())?;
    writeln!(stdout, "type a fault to inject it: {FAULT_FORMS}")?;
    stdout.flush()?;

    let (lines_tx, lines) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if lines_tx.send(line).is_err() {
                break;
            }
        }
    });
    let start = Instant::now();
    let mut next = 0;
    let mut stdin_open = true;
    let result = (|| -> Result<()> {
        while !STOP.load(Ordering::SeqCst) {
            while let Some((timed, text)) = schedule.get(next)
                && start.elapsed() >= timed.after
            {
                sim.inject(timed.fault.clone())
                    .context("injecting a fault")?;
                writeln!(stdout, "injected {text}")?;
                stdout.flush()?;
                next += 1;
            }
            if !stdin_open {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
            match lines.recv_timeout(Duration::from_millis(50)) {
                Ok(line) if line.trim().is_empty() => {}
                Ok(line) => match parse_fault(&line) {
                    Ok(fault) => {
                        sim.inject(fault).context("injecting a fault")?;
                        writeln!(stdout, "injected {}", line.trim())?;
                        stdout.flush()?;
                    }
                    Err(e) => eprintln!("imsl devsim: {e}"),
                },
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => stdin_open = false,
            }
        }
        Ok(())
    })();
    sim.stop().context("stopping the simulator")?;
    result?;
    writeln!(stdout, "stopped")?;
    Ok(ExitCode::SUCCESS)
}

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

fn run(args: &RunArgs) -> Result<ExitCode> {
    let name = args.run.clone().unwrap_or_else(unique_run_name);
    if args.mode == Mode::Processes {
        let launch = Launch::from_run_args(args)?;
        return supervise(&launch, &name, args.quiet);
    }
    let mut spec = RunSpec::from_args(
        &args.common,
        name,
        &args.strategy,
        args.seed,
        args.mode,
        &args.camera,
        &args.actuator,
    )?;
    if let Ok(camera) = imsl_common::driver::DriverSpec::parse(&args.camera) {
        spec.clock =
            crate::node::freerun::ClockSpec::from_args(args.clock, args.fps, &camera, args.mode);
    }
    let mut run = spec.validate()?;
    run.record = args.record.clone();
    let line = ProgressLine::new(args.quiet);
    let result = run_inproc(&run, &mut |p| line.update(p))?;
    line.finish();
    let summary = write_outputs(
        &args.out,
        &run,
        &result.monitor,
        &result.learner,
        &result.bank,
        0,
    )?;
    print_summary(&summary, &args.out);
    Ok(ExitCode::SUCCESS)
}

fn print_summary(summary: &crate::report::outputs::Summary, out: &std::path::Path) {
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
fn launch(args: &LaunchArgs) -> Result<ExitCode> {
    let mut launch = Launch::load(&args.file)?;
    if let Some(out) = &args.out {
        launch.out = out.clone();
    }
    let name = launch
        .run_name(args.run.as_deref())
        .unwrap_or_else(unique_run_name);
    supervise(&launch, &name, args.quiet)
}

/// Runs `launch` as run `name` under the supervisor and writes its outputs.
fn supervise(launch: &Launch, name: &str, quiet: bool) -> Result<ExitCode> {
    let run = launch.run(name)?;
    let line = ProgressLine::new(quiet);
    let dir = launch.run_dir();
    let supervised = crate::supervise::supervisor::run_processes(
        &run,
        launch,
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
    let r = &supervised.result;
    let summary = write_outputs(
        &launch.out,
        &run,
        &r.monitor,
        &r.learner,
        &r.bank,
        supervised.restarts,
    )?;
    print_summary(&summary, &launch.out);
    Ok(if supervised.stopped.is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// `imsl deploy systemd FILE`.
fn deploy_systemd(args: &SystemdArgs) -> Result<ExitCode> {
    let launch = Launch::load(&args.file)?;
    let Some(name) = launch.run_name(args.run.as_deref()) else {
        anyhow::bail!(
            "{}: units need a fixed run name: give --run NAME or set run.name in the file",
            args.file.display()
        );
    };
    imsl_transport::validate_run_name(&name)?;
    let launch_path = std::fs::canonicalize(&args.file)
        .with_context(|| format!("resolving {}", args.file.display()))?;
    let exe = match &args.exe {
        Some(exe) => {
            std::path::absolute(exe).with_context(|| format!("resolving {}", exe.display()))?
        }
        None => std::env::current_exe().context("locating the imsl executable")?,
    };
    let units = crate::supervise::deploy::systemd_units(
        &launch,
        &name,
        &launch_path,
        &exe,
        args.user.as_deref(),
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    for unit in &units {
        let path = args.out.join(&unit.name);
        crate::report::outputs::write_text(&path, &unit.text)?;
        println!("wrote {}", path.display());
    }
    println!(
        "install: sudo cp {}/imsl-{name}* /etc/systemd/system/ && sudo systemctl daemon-reload \
         && sudo systemctl enable --now {}",
        args.out.display(),
        crate::supervise::deploy::target_name(&name)
    );
    Ok(ExitCode::SUCCESS)
}

fn blobs(args: &BlobsArgs) -> Result<ExitCode> {
    // One malloc arena for all threads: glibc reserves 64 MiB of address space for each
    // further arena, which would make the memory a large image takes depend on timing.
    #[cfg(target_env = "gnu")]
    // SAFETY: mallopt only tunes glibc's allocator, before any other thread allocates.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
    let params = LogParams {
        min_sigma: args.min_sigma,
        max_sigma: args.max_sigma,
        num_sigma: args.num_sigma,
        threshold: args.threshold,
        overlap: args.overlap,
        log_scale: args.log_scale,
        ..LogParams::default()
    };
    let spec = params.validate()?;
    // Refuse, before decoding, an image whose detection cannot fit in the memory there is.
    let info = GrayF32::probe(&args.image)?;
    let detection = if args.exact {
        exact_memory_bytes(&spec, info.width, info.height)
    } else {
        BlobDetector::memory_bytes(&spec, info.width, info.height)
    };
    let need = info.load_bytes().max(4 * info.pixels() + detection);
    if let Some((available, limit)) = crate::cli::memory::available(need) {
        anyhow::bail!(
            "image `{}` is {}x{} pixels: blob detection needs about {} of memory, but only {} \
             is available (the {limit})",
            args.image.display(),
            info.width,
            info.height,
            crate::cli::memory::human(need),
            crate::cli::memory::human(available),
        );
    }
    let image = GrayF32::load(&args.image)?;
    let mut detect = {
        let mut fast = (!args.exact).then(|| BlobDetector::new(spec.clone()));
        move || match &mut fast {
            Some(det) => det.detect(&image),
            None => exact_blob_log(&spec, &image),
        }
    };
    let mut times = Vec::with_capacity(args.repeat as usize);
    let mut blobs = Vec::new();
    for _ in 0..args.repeat {
        let start = Instant::now();
        blobs = detect();
        times.push(start.elapsed());
    }
    if args.repeat > 1 {
        times.sort();
        eprintln!(
            "detection ({}): median {:.2} ms, least {:.2} ms of {} runs, {} threads",
            if args.exact { "exact" } else { "fast" },
            times[times.len() / 2].as_secs_f64() * 1e3,
            times[0].as_secs_f64() * 1e3,
            args.repeat,
            rayon::current_num_threads()
        );
    }
    if args.json {
        let rows: Vec<_> = blobs
            .iter()
            .map(|b| {
                serde_json::json!({
                    "x": b.x, "y": b.y, "sigma": b.sigma, "radius": b.radius(), "response": b.response
                })
            })
            .collect();
        println!("{}", serde_json::to_string(&rows).context("encoding json")?);
    } else {
        println!(
            "{:>9} {:>9} {:>8} {:>8} {:>9}",
            "x", "y", "sigma", "radius", "response"
        );
        for b in &blobs {
            println!(
                "{:>9.2} {:>9.2} {:>8.3} {:>8.3} {:>9.4}",
                b.x,
                b.y,
                b.sigma,
                b.radius(),
                b.response
            );
        }
        eprintln!("{} blobs in {}", blobs.len(), args.image.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn render(args: &RenderArgs) -> Result<ExitCode> {
    use imsl_sim::render::{PoseArg, render_png};
    let text = crate::run::config::world_text(&args.world)?;
    let world = imsl_sim::world::World::from_toml_named(&text, &args.world)?;
    let pose = match (args.action, args.theta) {
        (Some(a), _) => PoseArg::Action(a),
        (None, Some(t)) => PoseArg::Theta(t),
        (None, None) => PoseArg::Theta(world.initial_theta()),
    };
    let header = render_png(
        &world,
        pose,
        args.seed,
        args.k,
        &args.out,
        args.depth.as_deref(),
    )?;
    println!(
        "rendered {} at theta {:.4} ({}x{}) to {}",
        world.name(),
        header.theta,
        header.width,
        header.height,
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
