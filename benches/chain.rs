//! Bench of the whole chain per action, as `--mode inproc` runs it (render, features, aspects,
//! learner, actuator, monitor), on one thread: prints actions per second and the per-stage
//! split for each row kernel of the renderer, measured in the same run so the ratios see the
//! same machine load: the fused AVX-512 kernel (`RowKernel::Fused`, what `render_into` uses
//! on such a CPU), the compiler-vectorized passes it replaced (`RowKernel::Passes`), and the
//! per-pixel reference (`RowKernel::Reference`). The frames are byte-identical, so the three
//! runs must give the same trace bit for bit (checked).
//!
//! Times are thread CPU time (`CLOCK_THREAD_CPUTIME_ID`), which other processes on a shared
//! machine disturb far less than wall time; wall time is printed too.
//!
//! `cargo bench -p imsl --bench chain [-- ACTIONS] [WORLD ...]` (default 600 actions per world
//! and renderer; worlds `room` and `turntable`, or world files, for example a copy of the room at
//! another resolution as a baseline).

use anyhow::{Context, Result, bail};
use imsl_common::driver::{CameraDriver, DriverFault};
use imsl_common::msg::FrameHeader;
use imsl_services::experiment::same_trace;
use imsl_services::report::monitor::TraceRow;
use imsl_services::run::config::LoopArgs;
use imsl_services::run::config::{Run, RunSpec};
use imsl_services::run::factory::actuator_driver;
use imsl_services::run::inproc::{Stage, StageHook, run_inproc_hooked};
use imsl_services::run::mode::Mode;
use imsl_services::run::replay::ReplayGuard;
use imsl_sim::Renderer;
use imsl_sim::render::RowKernel;
use std::time::Instant;

/// The simulated camera with a choice of renderer (the real `SimCamera` uses the fast one).
struct BenchCamera {
    renderer: Renderer,
    seed: u64,
    kernel: RowKernel,
}

impl CameraDriver for BenchCamera {
    fn describe(&self) -> String {
        "bench camera".into()
    }

    fn format(&self) -> FrameHeader {
        self.renderer.format()
    }

    fn capture(
        &mut self,
        k: u64,
        theta: f64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) -> Result<(), DriverFault> {
        self.renderer
            .render_into_with(self.kernel, theta, self.seed, k, header, payload);
        header.stamp.k = k;
        Ok(())
    }
}

/// CPU time of the calling thread, in seconds.
fn thread_cpu() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant Linux defines.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// The table's columns: the stages of a cycle, the monitor and the actuator's move as "rest".
const STAGES: [&str; 5] = ["render", "features", "aspects", "learner", "rest"];

/// The column of a stage.
fn column(stage: Stage) -> usize {
    match stage {
        Stage::Camera => 0,
        Stage::Features => 1,
        Stage::Aspects => 2,
        Stage::Learner => 3,
        Stage::Monitor | Stage::Actuator => 4,
    }
}

/// The stage hook that adds up thread CPU time per column and counts the learner's decisions.
#[derive(Default)]
struct CpuClock {
    cpu: [f64; 5],
    actions: u64,
}

impl StageHook for CpuClock {
    fn stage<R>(&mut self, stage: Stage, call: impl FnOnce() -> R) -> R {
        let start = thread_cpu();
        let out = call();
        self.cpu[column(stage)] += thread_cpu() - start;
        self.actions += u64::from(stage == Stage::Learner);
        out
    }
}

/// Per-stage CPU seconds, wall seconds and actions of one run.
struct Measured {
    cpu: [f64; 5],
    wall: f64,
    actions: u64,
    aspects: usize,
    trace: Vec<TraceRow>,
}

fn run_spec(world: &str, actions: u64, seed: u64) -> Result<Run> {
    let args = LoopArgs {
        world: world.to_string(),
        max_actions: actions,
        ..LoopArgs::default()
    };
    RunSpec::from_args(
        &args,
        format!("bench-{seed}"),
        "random",
        seed,
        Mode::Inproc,
        "sim",
        "sim",
    )?
    .validate()
}

/// The loop of `imsl_services::run::inproc::run_inproc` itself, with a CPU clock as its stage hook.
fn measure(run: &Run, kernel: RowKernel) -> Result<Measured> {
    let camera = Box::new(BenchCamera {
        renderer: Renderer::new(&run.world),
        seed: run.spec.seed,
        kernel,
    });
    let mut clock = CpuClock::default();
    let wall = Instant::now();
    let result = run_inproc_hooked(
        run,
        camera,
        actuator_driver(run, &ReplayGuard::default(), None)?,
        &mut |_| {},
        &mut clock,
    )?;
    Ok(Measured {
        cpu: clock.cpu,
        wall: wall.elapsed().as_secs_f64(),
        actions: clock.actions,
        aspects: result.bank.len(),
        trace: result.monitor.rows().to_vec(),
    })
}

fn report(label: &str, m: &Measured) -> f64 {
    let total: f64 = m.cpu.iter().sum();
    let per = |s: f64| s / m.actions as f64 * 1e3;
    let split: Vec<String> = STAGES
        .iter()
        .zip(m.cpu)
        .map(|(name, s)| format!("{name} {:.2}", per(s)))
        .collect();
    let rate = m.actions as f64 / total;
    println!(
        "{label:<28} {:>6} actions, {:>2} aspects: {rate:>6.0} actions/s per core (CPU; wall {:.0}/s); ms per action: {}",
        m.actions,
        m.aspects,
        m.actions as f64 / m.wall,
        split.join(", ")
    );
    rate
}

fn main() -> Result<()> {
    // `cargo bench` passes `--bench`; a plain number is the action budget.
    let args: Vec<String> = std::env::args().skip(1).collect();
    let actions = args
        .iter()
        .find_map(|a| a.parse::<u64>().ok())
        .unwrap_or(600);
    let mut worlds: Vec<&str> = args
        .iter()
        .filter(|a| !a.starts_with('-') && a.parse::<u64>().is_err())
        .map(String::as_str)
        .collect();
    if worlds.is_empty() {
        worlds = vec!["room", "turntable"];
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("a one-thread pool")?;
    println!("chain per action, random strategy, seed 0, {actions} actions, one thread");
    for world in worlds {
        let run = run_spec(world, actions, 0)?;
        let format = Renderer::new(&run.world).format();
        println!("{world}: {}x{} frames", format.width, format.height);
        let fused = pool.install(|| measure(&run, RowKernel::Fused))?;
        let passes = pool.install(|| measure(&run, RowKernel::Passes))?;
        let reference = pool.install(|| measure(&run, RowKernel::Reference))?;
        for (name, m) in [("fused", &fused), ("passes", &passes)] {
            if !same_trace(&m.trace, &reference.trace) || m.aspects != reference.aspects {
                bail!("{world}: the {name} and reference renderers led to different runs");
            }
        }
        let fused_kernel = if RowKernel::best() == RowKernel::Fused {
            "fused render"
        } else {
            "fused render (no AVX-512: passes)"
        };
        let a = report(&format!("{world}, {fused_kernel}"), &fused);
        let p = report(&format!("{world}, passes render"), &passes);
        let r = report(&format!("{world}, reference render"), &reference);
        println!(
            "{world}: fused render {:.1}x faster than the reference, {:.1}x than the passes; \
             chain {:.2}x / {:.2}x faster; identical traces",
            reference.cpu[0] / fused.cpu[0],
            passes.cpu[0] / fused.cpu[0],
            a / r,
            a / p
        );
    }
    Ok(())
}
