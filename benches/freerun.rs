//! Frame-to-command latency of the real five-process pipeline running free (`imsl run --clock
//! free`): from the capture start of the frame a cycle used to the publish of that cycle's
//! command, median and p99, without load and under a concurrent CPU load (busy threads in this
//! bench process), unpinned and with the services pinned to cores (`IMSL_CPU_<SERVICE>`).
//!
//! Each case is one run on the room world with the simulated drivers and `IMSL_TIMING=1`; the
//! capture time is feature extraction's input stamp of cycle k (the free camera stamps frames
//! with their capture start) and the command time is the learner's publish stamp of cycle k,
//! both on `CLOCK_MONOTONIC`. The goal checked and printed: p99 within 2x the median.
//!
//! The real-time cases start the same run from a launch file (`imsl launch`, `run.clock =
//! "free"`) whose services run `SCHED_FIFO` at priority [`RT_PRIORITY`] (`[defaults]
//! scheduling`), unpinned and pinned, under the same load; the load average is printed with
//! each case, since other users of the machine load it too.
//!
//! The deployed case starts the five services by hand (`imsl node SERVICE --launch FILE`, as
//! systemd does), so the learner writes the run's outputs itself every 10 s; it runs
//! [`DEPLOYED_CYCLES`] cycles so that periodic writes fall among the steady cycles, and the
//! table's max column shows whether such a write makes a slow cycle. `cargo bench -p imsl
//! --bench freerun -- WORD` runs only the cases whose label contains WORD (and the baseline).

use imsl_services::node::placement::apply_affinity;
use imsl_services::node::timing::{Spread, TIMING_ENV, TimingLog, read_timing};
use imsl_services::run::launch::plan::CpuSet;
use imsl_services::run::service::Service;
use imsl_transport::leftover_files;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command as Process, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// Cycles per run; the first `WARMUP` and the last two are dropped.
const CYCLES: u64 = 300;
/// Cycles of the deployed case: about 30 s at 30 fps, two or three periodic output writes.
const DEPLOYED_CYCLES: u64 = 900;
const WARMUP: u64 = 20;
const FPS: &str = "30";
/// Busy threads of the concurrent load.
const LOAD_THREADS: usize = 2;
/// `SCHED_FIFO` priority of the real-time cases.
const RT_PRIORITY: u8 = 10;

/// How the services are placed.
#[derive(Clone, Copy)]
enum Placement {
    Unpinned,
    /// Camera and actuator on core 0, feature extraction, aspect inference and learner (the
    /// frame-to-command chain) on core 1.
    Pinned,
}

#[derive(Clone, Copy)]
enum Load {
    None,
    /// Busy threads free to run on any core.
    Anywhere,
    /// Busy threads confined to core 0 (a deployment that keeps other work off the chain's core).
    Core0,
}

struct Case {
    label: &'static str,
    placement: Placement,
    load: Load,
    /// The services run `SCHED_FIFO` (started from a launch file).
    realtime: bool,
    /// The services are started by hand from a launch file, without a supervisor.
    deployed: bool,
}

const CASES: [Case; 7] = [
    Case {
        label: "no load, unpinned (baseline)",
        placement: Placement::Unpinned,
        load: Load::None,
        realtime: false,
        deployed: false,
    },
    Case {
        label: "load, unpinned",
        placement: Placement::Unpinned,
        load: Load::Anywhere,
        realtime: false,
        deployed: false,
    },
    Case {
        label: "load, services pinned",
        placement: Placement::Pinned,
        load: Load::Anywhere,
        realtime: false,
        deployed: false,
    },
    Case {
        label: "load on core 0, services pinned",
        placement: Placement::Pinned,
        load: Load::Core0,
        realtime: false,
        deployed: false,
    },
    Case {
        label: "load, unpinned, SCHED_FIFO",
        placement: Placement::Unpinned,
        load: Load::Anywhere,
        realtime: true,
        deployed: false,
    },
    Case {
        label: "load, pinned, SCHED_FIFO",
        placement: Placement::Pinned,
        load: Load::Anywhere,
        realtime: true,
        deployed: false,
    },
    Case {
        label: "no load, deployed (no supervisor)",
        placement: Placement::Unpinned,
        load: Load::None,
        realtime: false,
        deployed: true,
    },
];

/// The five services of a run, in pipeline order.
fn services() -> [&'static str; 5] {
    Service::ALL.map(Service::name)
}

/// Runs the five services of launch file `file` by hand until all have ended.
fn run_deployed(file: &Path, run: &str) -> Res<std::process::ExitStatus> {
    let mut children = Vec::new();
    for service in services() {
        let child = Process::new(env!("CARGO_BIN_EXE_imsl"))
            .args(["node", service, "--run", run, "--launch"])
            .arg(file)
            .env(TIMING_ENV, "1")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?;
        children.push(child);
    }
    let mut worst = None;
    for mut child in children {
        let status = child.wait()?;
        if !status.success() || worst.is_none() {
            worst = Some(status);
        }
    }
    imsl_transport::cleanup_run(run)?;
    worst.ok_or_else(|| "no service ran".into())
}

/// The 1-minute load average.
fn loadavg() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

/// Busy threads that spin until dropped.
struct Busy {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Busy {
    fn start(load: Load) -> Busy {
        let stop = Arc::new(AtomicBool::new(false));
        let n = match load {
            Load::None => 0,
            Load::Anywhere | Load::Core0 => LOAD_THREADS,
        };
        let threads = (0..n)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    if matches!(load, Load::Core0) {
                        let core0 = CpuSet::parse_list("0").expect("core 0");
                        apply_affinity(&core0).expect("pin a load thread");
                    }
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        for _ in 0..10_000 {
                            x = std::hint::black_box(x.wrapping_mul(6364136223846793005) + 1);
                        }
                    }
                })
            })
            .collect();
        Busy { stop, threads }
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Frame-to-command latency of every steady cycle of one free run.
fn run_case(root: &Path, i: usize, case: &Case, cores: usize) -> Res<(Vec<u64>, u64)> {
    let out = root.join(format!("case-{i}"));
    let run = format!("bench-free-{}-{i}", std::process::id());
    let cycles = if case.deployed {
        DEPLOYED_CYCLES
    } else {
        CYCLES
    };
    let mut cmd = Process::new(env!("CARGO_BIN_EXE_imsl"));
    if case.deployed {
        let file = root.join(format!("case-{i}.toml"));
        std::fs::write(
            &file,
            format!(
                "[run]\nname = \"{run}\"\nworld = \"room\"\nmax_actions = {cycles}\n\
                 clock = \"free\"\nfps = {FPS}\nout = \"{}\"\n",
                out.display()
            ),
        )?;
        let status = run_deployed(&file, &run)?;
        if !status.success() {
            return Err(format!("{}: a service failed: {status}", case.label).into());
        }
        return timing_of(&out, &run, cycles);
    }
    if case.realtime {
        // The same run as `imsl run` below, from a launch file, every service SCHED_FIFO.
        let file = root.join(format!("case-{i}.toml"));
        std::fs::write(
            &file,
            format!(
                "[run]\nworld = \"room\"\nmax_actions = {CYCLES}\nclock = \"free\"\n\
                 fps = {FPS}\n[defaults]\n\
                 scheduling = {{ policy = \"fifo\", priority = {RT_PRIORITY} }}\n"
            ),
        )?;
        cmd.args(["launch", "--quiet"])
            .arg(&file)
            .args(["--run", &run, "--out"])
            .arg(&out);
    } else {
        cmd.args(["run", "--quiet", "--world", "room", "--clock", "free"])
            .args(["--fps", FPS, "--max-actions", &CYCLES.to_string()])
            .args(["--run", &run, "--out"])
            .arg(&out);
    }
    cmd.env(TIMING_ENV, "1")
        .stdin(Stdio::null())
        .stdout(Stdio::null());
    if matches!(case.placement, Placement::Pinned) {
        let chain = if cores > 1 { "1" } else { "0" };
        for (service, core) in [
            ("CAMERA", "0"),
            ("ACTUATOR", "0"),
            ("FEATURE_EXTRACTION", chain),
            ("ASPECT_INFERENCE", chain),
            ("LEARNER", chain),
        ] {
            cmd.env(format!("IMSL_CPU_{service}"), core);
        }
    }
    let busy = Busy::start(case.load);
    let status = cmd.status()?;
    drop(busy);
    if !status.success() {
        return Err(format!("{}: the run failed: {status}", case.label).into());
    }
    timing_of(&out, &run, cycles)
}

/// The frame-to-command latencies of the steady cycles of a finished run with output folder
/// `out`, and its mean cycle time.
fn timing_of(out: &Path, run: &str, cycles: u64) -> Res<(Vec<u64>, u64)> {
    let left = leftover_files(run)?;
    if !left.is_empty() {
        return Err(format!("run {run} left files: {left:?}").into());
    }
    let dir = out.join(".imsl");
    let captures: BTreeMap<u64, u64> = read_timing(&TimingLog::path(&dir, "feature-extraction"))?
        .iter()
        .map(|r| (r.k_in, r.sent_ns))
        .collect();
    let commands = read_timing(&TimingLog::path(&dir, "learner"))?;
    let steady = |k: u64| k >= WARMUP && k + 2 < cycles;
    let latencies: Vec<u64> = commands
        .iter()
        .filter(|r| steady(r.k_out))
        .filter_map(|r| Some(r.publish_ns.saturating_sub(*captures.get(&r.k_out)?)))
        .collect();
    let actuator = read_timing(&TimingLog::path(&dir, "actuator"))?;
    let cycle_ns = match (actuator.first(), actuator.last()) {
        (Some(a), Some(b)) if b.k_out > a.k_out => {
            (b.publish_ns - a.publish_ns) / (b.k_out - a.k_out)
        }
        _ => 0,
    };
    Ok((latencies, cycle_ns))
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

fn main() -> Res<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let root = std::env::temp_dir().join(format!("imsl-bench-freerun-{}", std::process::id()));
    std::fs::create_dir_all(&root)?;
    // Words on the command line pick cases by label (the baseline always runs).
    let words: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let mut results = Vec::new();
    for (i, case) in CASES.iter().enumerate() {
        if i > 0 && !words.is_empty() && !words.iter().any(|w| case.label.contains(w.as_str())) {
            continue;
        }
        let before = loadavg();
        let (latencies, cycle_ns) = run_case(&root, i, case, cores)?;
        let load = (before + loadavg()) / 2.0;
        let s = Spread::of(&latencies).ok_or("no steady cycles")?;
        let max = latencies.iter().copied().max().unwrap_or(0);
        eprintln!(
            "{:<34} median {:>7.2} ms  p99 {:>7.2} ms  max {:>7.2} ms  load average {load:.1}",
            case.label,
            ms(s.median_ns),
            ms(s.p99_ns),
            ms(max)
        );
        results.push((case.label, s, max, cycle_ns, load));
    }
    std::fs::remove_dir_all(&root)?;
    let base = results[0].1.median_ns.max(1) as f64;
    println!();
    println!(
        "Frame-to-command latency, free-running room world at {FPS} fps, sim drivers, {CYCLES} \
         cycles per case ({DEPLOYED_CYCLES} deployed; first {WARMUP} and last 2 dropped), \
         {cores} cores, load = \
         {LOAD_THREADS} busy threads"
    );
    println!(
        "{:<34} {:>10} {:>10} {:>9} {:>9} {:>12} {:>10} {:>6} {:>9}",
        "case",
        "median ms",
        "p99 ms",
        "max ms",
        "p99/med",
        "vs baseline",
        "cycle ms",
        "goal",
        "load avg"
    );
    for (label, s, max, cycle_ns, load) in &results {
        let ratio = s.p99_ns as f64 / s.median_ns.max(1) as f64;
        println!(
            "{:<34} {:>10.2} {:>10.2} {:>9.2} {:>8.1}x {:>11.2}x {:>10.1} {:>6} {:>9.1}",
            label,
            ms(s.median_ns),
            ms(s.p99_ns),
            ms(*max),
            ratio,
            s.median_ns as f64 / base,
            ms(*cycle_ns),
            if ratio <= 2.0 { "met" } else { "missed" },
            load
        );
    }
    Ok(())
}
