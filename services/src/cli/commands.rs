//! The `imsl` subcommands: [`dispatch`] hands each parsed command to its glue (here for the
//! image commands `blobs` and `render`; in `run`, `deploy` and `tools` for the others) or to
//! the library function that does it.

use crate::cli::{BlobsArgs, Command, Deploy, Experiment, Import, RenderArgs};
use crate::cli::{deploy, run, tools};
use crate::experiment::config::{AlphaConfig, StrategiesConfig, Table1Config, Table2Config};
use crate::node::setup::NodeOptions;
use crate::report::overlay::{self, Mark};
use anyhow::{Context, Result};
use imsl_common::msg::{FeatureSet, FrameHeader};
use imsl_common::perception::aspects::{AspectBank, AspectParams};
use imsl_common::perception::blobs::{
    BlobDetector, GrayF32, LogParams, exact_blob_log, exact_memory_bytes,
};
use imsl_common::perception::features::{FeatureExtractor, FeatureParams};
use imsl_common::pipeline::FeatureStage;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

/// Runs one parsed command.
pub fn dispatch(command: Command) -> Result<ExitCode> {
    match command {
        Command::Run(args) => run::run(&args),
        Command::Blobs(args) => blobs(&args),
        Command::Render(args) => render(&args),
        Command::Experiment(Experiment::Table1(args)) => {
            let args = Table1Config::from(args);
            print!("{}", crate::experiment::table1(&args)?);
            println!(
                "wrote {} (and table1.png, fig3_m1.png, fig3_m2.png, model_error.png)",
                args.out.join("table1.csv").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment(Experiment::Table2(args)) => {
            let args = Table2Config::from(args);
            print!("{}", crate::experiment::table2(&args)?);
            println!(
                "wrote {} (and table2.png)",
                args.out.join("table2.csv").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment(Experiment::Strategies(args)) => {
            let args = StrategiesConfig::from(args);
            print!("{}", crate::experiment::strategies(&args)?);
            println!(
                "wrote {} (and strategies.png)",
                args.out.join("strategies.csv").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Experiment(Experiment::Alpha(args)) => {
            let args = AlphaConfig::from(args);
            print!("{}", crate::experiment::alpha(&args)?);
            println!(
                "wrote {} (and compute.csv, alpha.png)",
                args.out.join("alpha.csv").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Node(args) => crate::node::entry::run_node(&NodeOptions {
            service: args.service,
            dir: args.dir,
            run: args.run,
            launch: args.launch,
            driver: args.driver,
            cpus: args.cpus,
            sched: args.sched,
            out: args.out,
            host: args.host,
        }),
        Command::Latency(args) => crate::introspect::latency::latency(&args.run, args.seconds),
        Command::Launch(args) => run::launch(&args),
        Command::Bridge(args) => run::bridge(&args),
        Command::Deploy(Deploy::Systemd(args)) => deploy::deploy_systemd(&args),
        Command::Topics(args) => crate::introspect::topics(args.run.as_deref()),
        Command::Echo(args) => {
            crate::introspect::echo(&args.run, &args.topic, args.count, args.timeout)
        }
        Command::Hz(args) => crate::introspect::hz(
            &args.run,
            &args.topic,
            args.window,
            args.count,
            args.timeout,
        ),
        Command::Status(args) => match &args.run {
            Some(run) => crate::introspect::status(run, args.dir.as_deref(), args.json),
            None => crate::introspect::status_all(args.json),
        },
        Command::Swap(args) => {
            let swap =
                crate::supervise::control::request_swap(&args.run, args.service, &args.driver)?;
            println!("run {}: {}", args.run, swap.line());
            Ok(ExitCode::SUCCESS)
        }
        Command::Clean => crate::supervise::clean::clean(),
        Command::Import(Import::Tum(args)) => tools::import_tum(&args),
        Command::Devsim(args) => tools::devsim(&args),
    }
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
    // The overlay holds the image once more, as 8-bit RGB.
    let overlay = if args.overlay.is_some() {
        3 * info.pixels()
    } else {
        0
    };
    let need = info.load_bytes().max(4 * info.pixels() + detection) + overlay;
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
    if let Some(out) = &args.overlay {
        let mut canvas = image::open(&args.image)
            .with_context(|| format!("reading image {} for the overlay", args.image.display()))?
            .to_rgb8();
        let marks: Vec<Mark> = blobs
            .iter()
            .map(|b| Mark {
                x: b.x,
                y: b.y,
                radius: b.radius(),
                colour: overlay::BLOB,
            })
            .collect();
        overlay::draw_marks(&mut canvas, &marks);
        save_overlay(&canvas, out)?;
        eprintln!("wrote the overlay to {}", out.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn render(args: &RenderArgs) -> Result<ExitCode> {
    use imsl_sim::render::{PoseArg, render_png};
    let text = crate::run::config::world_text(&args.world)?;
    let base = imsl_sim::world::World::from_toml_named(&text, &args.world)?;
    // The scene of a cycle, or the base scene.
    let (world, k) = match args.cycle {
        Some(cycle) => (base.at_cycle(cycle), cycle),
        None => (base, args.k),
    };
    let pose = match (args.action, args.theta) {
        (Some(a), _) => PoseArg::Action(a),
        (None, Some(t)) => PoseArg::Theta(t),
        (None, None) => PoseArg::Theta(world.initial_theta()),
    };
    let header = render_png(&world, pose, args.seed, k, &args.out, args.depth.as_deref())?;
    println!(
        "rendered {} at theta {:.4} ({}x{}) to {}",
        world.name(),
        header.theta,
        header.width,
        header.height,
        args.out.display()
    );
    if let Some(out) = &args.overlay {
        render_overlay(&world, &header, args.seed, out)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Writes the frame `header` describes with the blobs of the real feature extraction, those
/// matched to the aspect a fresh aspect bank believes in green, and prints that aspect and its
/// belief `P(s|z)`.
fn render_overlay(
    world: &imsl_sim::world::World,
    header: &FrameHeader,
    seed: u64,
    out: &Path,
) -> Result<()> {
    // The same frame again: rendering is deterministic in the world, pose, seed and cycle.
    let (mut frame, payload) =
        imsl_sim::render::render_frame(world, header.theta, seed, header.stamp.k);
    frame.action = header.action;
    // The feature and aspect parameters of a run on this world (`RunSpec::validate`).
    let spec = FeatureParams {
        border_px: world.border_px(),
        ..FeatureParams::default()
    }
    .validate()
    .context("feature parameters")?;
    let mut features = Box::<FeatureSet>::default();
    FeatureStage::new(FeatureExtractor::new(spec)).step(&frame, &payload, &mut features)?;
    let config = AspectParams::default()
        .validate()
        .context("aspect parameters")?;
    let inference = AspectBank::new(config).infer(features.features());
    let believed = (0..inference.probs.len())
        .max_by(|&a, &b| inference.probs[a].total_cmp(&inference.probs[b]));
    let mut marks: Vec<Mark> = features
        .features()
        .iter()
        .map(|f| Mark {
            x: f.x,
            y: f.y,
            radius: std::f32::consts::SQRT_2 * f.sigma,
            colour: overlay::BLOB,
        })
        .collect();
    if let Some(s) = believed {
        for &i in inference.supports[s].assignment.iter().flatten() {
            marks[i].colour = overlay::ASPECT;
        }
    }
    let (rgb, _) = frame.layout().split(&payload);
    let mut canvas = image::RgbImage::from_raw(frame.width, frame.height, rgb.to_vec())
        .context("the rendered frame has the wrong size")?;
    overlay::draw_marks(&mut canvas, &marks);
    save_overlay(&canvas, out)?;
    match believed {
        Some(s) => println!(
            "believed aspect {s} with P(s|z) {:.4} ({} of {} blobs matched), overlay in {}",
            inference.probs[s],
            inference.supports[s].matched,
            marks.len(),
            out.display()
        ),
        None => println!(
            "no aspect believed ({} blobs), overlay in {}",
            marks.len(),
            out.display()
        ),
    }
    Ok(())
}

fn save_overlay(canvas: &image::RgbImage, out: &Path) -> Result<()> {
    canvas
        .save_with_format(out, image::ImageFormat::Png)
        .with_context(|| format!("writing overlay {}", out.display()))
}
