//! Per-cycle latency of the real five-process pipeline, broken down by stage and by transport
//! hop, against the same run in `--mode inproc` and against raw iceoryx2 and Unix-socket round
//! trips (the transport bench's cases), all measured in the same bench run.
//!
//! The process set is started with `imsl run --mode processes` on the room world with the
//! simulated drivers (lockstep) and `IMSL_TIMING=1`, so every service appends a row per cycle
//! (input sent, input received, output published, on `CLOCK_MONOTONIC`) to its timing log in
//! the run folder. A hop is the input's publish stamp to its receive; a stage is the receive to
//! the publish of the output; the cycle is actuator state k to k+1. The in-process run calls
//! `run_inproc` in this process and times each cycle. Modes alternate, `REPEATS` runs each.
//! The CPU time of both modes' runs (all processes, user and system) is printed per cycle too.

#[allow(dead_code)]
#[path = "transport.rs"]
mod transport_bench;

use imsl_services::node::timing::{CycleTiming, Spread, TIMING_ENV, TimingLog, read_timing};
use imsl_services::run::config::LoopArgs;
use imsl_services::run::config::RunSpec;
use imsl_services::run::inproc::run_inproc;
use imsl_services::run::mode::Mode;
use imsl_transport::leftover_files;
use std::path::Path;
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};
use transport_bench::{Case, Res, fill_cost, run_case_sized, run_peer_if_asked};

/// Cycles per run; the first `WARMUP` of them are dropped.
const CYCLES: u64 = 300;
const WARMUP: u64 = 30;
/// Runs per mode.
const REPEATS: usize = 2;
const SEED: u64 = 0;

const STAGES: [(&str, &str); 5] = [
    ("camera", "camera render"),
    ("feature-extraction", "feature extraction"),
    ("aspect-inference", "aspect inference"),
    ("learner", "learner"),
    ("actuator", "actuator"),
];
/// The hop into each service, in the order of [`STAGES`].
const HOPS: [&str; 5] = [
    "actuator -> camera (state)",
    "camera -> features (frame)",
    "features -> aspects (features)",
    "aspects -> learner (belief)",
    "learner -> actuator (command)",
];

fn loop_args() -> LoopArgs {
    LoopArgs {
        max_actions: CYCLES,
        ..LoopArgs::default()
    }
}

/// Per-cycle figures of one process run: stage and hop times per service, cycle times.
#[derive(Default)]
struct ProcessFigures {
    stages: [Vec<u64>; 5],
    hops: [Vec<u64>; 5],
    cycles: Vec<u64>,
    /// CPU seconds of all processes of the runs (user and system).
    cpu: f64,
}

/// User plus system CPU seconds of this process (`RUSAGE_SELF`) or of its waited-for children
/// (`RUSAGE_CHILDREN`).
fn cpu_seconds(who: libc::c_int) -> f64 {
    // SAFETY: `usage` is a plain struct getrusage fills; `who` is one of the two constants.
    let usage = unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        assert_eq!(libc::getrusage(who, &mut usage), 0, "getrusage failed");
        usage
    };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(usage.ru_utime) + secs(usage.ru_stime)
}

fn steady(rows: Vec<CycleTiming>) -> Vec<CycleTiming> {
    // The last two cycles carry the end of the run; the first are warm-up.
    rows.into_iter()
        .filter(|r| r.k_in >= WARMUP && r.k_in + 2 < CYCLES)
        .collect()
}

fn run_processes(root: &Path, rep: usize, figures: &mut ProcessFigures) -> Res<()> {
    let out = root.join(format!("processes-{rep}"));
    let run = format!("bench-pipe-{}-{rep}", std::process::id());
    let cpu_before = cpu_seconds(libc::RUSAGE_CHILDREN);
    let status = Process::new(env!("CARGO_BIN_EXE_imsl"))
        .args(["run", "--quiet", "--mode", "processes", "--world", "room"])
        .args([
            "--seed",
            &SEED.to_string(),
            "--max-actions",
            &CYCLES.to_string(),
        ])
        .args(["--run", &run, "--out"])
        .arg(&out)
        .env(TIMING_ENV, "1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .status()?;
    figures.cpu += cpu_seconds(libc::RUSAGE_CHILDREN) - cpu_before;
    if !status.success() {
        return Err(format!("imsl run --mode processes failed: {status}").into());
    }
    let left = leftover_files(&run)?;
    if !left.is_empty() {
        return Err(format!("run {run} left files: {left:?}").into());
    }
    let dir = out.join(".imsl");
    for (i, (service, _)) in STAGES.iter().enumerate() {
        let rows = steady(read_timing(&TimingLog::path(&dir, service))?);
        if rows.is_empty() {
            return Err(format!("no timing rows from {service}").into());
        }
        figures.stages[i].extend(rows.iter().map(CycleTiming::stage_ns));
        figures.hops[i].extend(rows.iter().map(CycleTiming::hop_ns));
        if *service == "actuator" {
            figures
                .cycles
                .extend(rows.windows(2).map(|w| w[1].publish_ns - w[0].publish_ns));
        }
    }
    Ok(())
}

fn run_inproc_cycles(rep: usize, cycles: &mut Vec<u64>, cpu: &mut f64) -> Res<()> {
    let name = format!("bench-inproc-{}-{rep}", std::process::id());
    let run = RunSpec::from_args(&loop_args(), name, "im", SEED, Mode::Inproc, "sim", "sim")?
        .validate()?;
    let mut stamps = Vec::with_capacity(CYCLES as usize);
    let cpu_before = cpu_seconds(libc::RUSAGE_SELF);
    // On a pool thread, as `imsl run --mode inproc` runs it.
    rayon::scope(|_| run_inproc(&run, &mut |_| stamps.push(Instant::now())))?;
    *cpu += cpu_seconds(libc::RUSAGE_SELF) - cpu_before;
    let steady = &stamps[WARMUP as usize..stamps.len().saturating_sub(2)];
    cycles.extend(steady.windows(2).map(|w| (w[1] - w[0]).as_nanos() as u64));
    Ok(())
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

fn dur_ns(d: Duration) -> u64 {
    d.as_nanos() as u64
}

fn spread(v: &[u64]) -> Res<Spread> {
    Spread::of(v).ok_or_else(|| "no samples".into())
}

fn main() -> Res<()> {
    if let Some(peer) = run_peer_if_asked() {
        return peer;
    }
    imsl_transport::quiet_iceoryx2_logs();
    let root = std::env::temp_dir().join(format!("imsl-bench-pipeline-{}", std::process::id()));
    std::fs::create_dir_all(&root)?;

    // Round-trip baselines across two processes (the transport bench's cases), the frame cases
    // with the room's frames, the ones the pipeline's frame hop carries.
    let room = RunSpec::from_args(
        &loop_args(),
        "bench-layout".into(),
        "im",
        SEED,
        Mode::Inproc,
        "sim",
        "sim",
    )?
    .validate()?;
    let layout = imsl_sim::Renderer::new(&room.world).layout();
    let fill = dur_ns(fill_cost(layout)?);
    eprintln!(
        "frames {}x{} ({} bytes); writing one into a loan: {:.1} us",
        layout.width,
        layout.height,
        layout.len(),
        us(fill)
    );
    let baseline_cases = [
        Case::RawSmall,
        Case::ImslSmall,
        Case::UdsSmallPostcard,
        Case::ImslFrameHeader,
        Case::UdsFrameBytes,
        Case::UdsFramePostcard,
    ];
    let mut baselines = Vec::new();
    for case in baseline_cases {
        let (median, p99) = run_case_sized(case, layout)?;
        eprintln!(
            "baseline {:<44} median {:>8.1} us",
            case.name(),
            us(dur_ns(median))
        );
        baselines.push((case, dur_ns(median), dur_ns(p99)));
    }
    let base = |case: Case| {
        baselines
            .iter()
            .find(|b| b.0 == case)
            .map_or(1, |b| b.1.max(1))
    };

    let mut processes = ProcessFigures::default();
    let mut inproc = Vec::new();
    let mut inproc_cpu = 0.0;
    let started = Instant::now();
    for rep in 0..REPEATS {
        run_inproc_cycles(rep, &mut inproc, &mut inproc_cpu)?;
        eprintln!(
            "inproc run {rep} done ({:.0} s)",
            started.elapsed().as_secs_f64()
        );
        run_processes(&root, rep, &mut processes)?;
        eprintln!(
            "processes run {rep} done ({:.0} s)",
            started.elapsed().as_secs_f64()
        );
    }
    std::fs::remove_dir_all(&root)?;

    println!();
    println!(
        "Pipeline latency: room world, sim drivers, lockstep, {REPEATS} runs x {CYCLES} cycles per mode \
         (first {WARMUP} cycles and the last 2 dropped)"
    );
    println!(
        "{:<40} {:>11} {:>11}",
        "stage (input received -> output published)", "median us", "p99 us"
    );
    let mut sum_median = 0;
    for (i, (_, label)) in STAGES.iter().enumerate() {
        let s = spread(&processes.stages[i])?;
        sum_median += s.median_ns;
        println!(
            "{label:<40} {:>11.1} {:>11.1}",
            us(s.median_ns),
            us(s.p99_ns)
        );
    }
    let raw_small = base(Case::RawSmall);
    println!(
        "{:<40} {:>11} {:>11} {:>14}",
        "hop (published -> received)", "median us", "p99 us", "/ raw iox2 RTT"
    );
    let mut frame_hop = 1;
    for (i, label) in HOPS.iter().enumerate() {
        let s = spread(&processes.hops[i])?;
        sum_median += s.median_ns;
        if i == 1 {
            frame_hop = s.median_ns.max(1);
        }
        println!(
            "{label:<40} {:>11.1} {:>11.1} {:>13.2}x",
            us(s.median_ns),
            us(s.p99_ns),
            s.median_ns as f64 / raw_small as f64
        );
    }
    let cycle_p = spread(&processes.cycles)?;
    let cycle_i = spread(&inproc)?;
    println!("{:<40} {:>11} {:>11}", "whole cycle", "median us", "p99 us");
    println!(
        "{:<40} {:>11.1} {:>11.1}",
        "processes (5 processes, iceoryx2)",
        us(cycle_p.median_ns),
        us(cycle_p.p99_ns)
    );
    println!(
        "{:<40} {:>11.1} {:>11.1}",
        "inproc (1 process)",
        us(cycle_i.median_ns),
        us(cycle_i.p99_ns)
    );
    println!(
        "{:<40} {:>11.1}",
        "sum of stage and hop medians",
        us(sum_median)
    );
    println!(
        "{:<40} {:>11} {:>11} {:>14}",
        "baseline (round trip, two processes)", "median us", "p99 us", ""
    );
    for (case, median, p99) in &baselines {
        println!(
            "{:<40} {:>11.1} {:>11.1}",
            case.name(),
            us(*median),
            us(*p99)
        );
    }
    println!();
    println!(
        "overhead, processes cycle / inproc cycle (median):  {:.3}x (goal <= 1.10)",
        cycle_p.median_ns as f64 / cycle_i.median_ns as f64
    );
    // CPU time per cycle, whole runs (start-up included) in both modes: what the process set
    // costs in work, which a loaded machine disturbs far less than the cycle's wall time.
    let cycles = (REPEATS as u64 * CYCLES) as f64;
    println!(
        "CPU per cycle, processes / inproc (whole runs):    {:.3}x ({:.2} / {:.2} ms; goal for the cycle time <= 1.10)",
        processes.cpu / inproc_cpu,
        processes.cpu / cycles * 1e3,
        inproc_cpu / cycles * 1e3
    );
    let worst_small = [0usize, 2, 3, 4]
        .iter()
        .map(|&i| spread(&processes.hops[i]).map(|s| s.median_ns))
        .collect::<Res<Vec<_>>>()?
        .into_iter()
        .max()
        .unwrap_or(0);
    println!(
        "slowest small-message hop / raw iceoryx2 RTT:       {:.2}x (goal <= 2x)",
        worst_small as f64 / raw_small as f64
    );
    println!(
        "frame hop / raw iceoryx2 small RTT:                 {:.2}x",
        frame_hop as f64 / raw_small as f64
    );
    println!(
        "Unix socket postcard frame RTT / frame hop:         {:.1}x (goal >= 20x)",
        base(Case::UdsFramePostcard) as f64 / frame_hop as f64
    );
    println!(
        "Unix socket plain-copy frame RTT / frame hop:       {:.1}x",
        base(Case::UdsFrameBytes) as f64 / frame_hop as f64
    );
    // The socket round trips write every byte of the frame first; without that writing (the
    // camera renders into the loan in the pipeline) the socket costs this much more than the hop.
    println!(
        "(socket postcard RTT - frame writing) / frame hop:  {:.1}x ({}x{} frames, writing {:.1} us)",
        base(Case::UdsFramePostcard).saturating_sub(fill) as f64 / frame_hop as f64,
        layout.width,
        layout.height,
        us(fill)
    );
    Ok(())
}
