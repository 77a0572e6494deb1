//! Bench of the RGB-D renderer alone: the CPU time of one frame of each built-in world (and the
//! room without sensor noise) for each row kernel, measured in the same run so the ratios see
//! the same machine load: the fused AVX-512 kernel (`RowKernel::Fused`, what `render_into`
//! uses on such a CPU), the compiler-vectorized passes (`RowKernel::Passes`) and the per-pixel
//! reference (`RowKernel::Reference`). Every kernel's frames are checked byte for byte against
//! the reference's.
//!
//! Times are thread CPU time (`CLOCK_THREAD_CPUTIME_ID`) on a one-thread pool, the best of
//! several batches (other load only ever adds time), plus the wall time of a frame on all cores.
//!
//! `cargo bench -p imsl-sim --bench render [-- FRAMES] [WORLD ...]` (default 60 frames per
//! batch; worlds `room`, `room, no sensor noise`, `turntable`, picked by the start of the name).

use imsl_sim::render::RowKernel;
use imsl_sim::{Renderer, World};
use rayon::ThreadPool;
use std::time::Instant;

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

/// The poses a batch cycles through: every action bin, nudged per frame.
fn poses(world: &World, frames: usize) -> Vec<(f64, u64)> {
    let actions = world.actions();
    (0..frames)
        .map(|n| (actions[n % actions.len()] + 0.001 * n as f64, n as u64))
        .collect()
}

/// Best per-frame CPU milliseconds over `batches` batches of `frames` frames on `pool`.
fn cpu_ms(renderer: &Renderer, kernel: RowKernel, pool: &ThreadPool, frames: usize) -> f64 {
    let world = renderer.world();
    let mut header = renderer.format();
    let mut payload = vec![0u8; renderer.layout().len()];
    let poses = poses(world, frames);
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let ms = pool.install(|| {
            let start = thread_cpu();
            for &(theta, k) in &poses {
                renderer.render_into_with(kernel, theta, 0, k, &mut header, &mut payload);
            }
            (thread_cpu() - start) / frames as f64 * 1e3
        });
        best = best.min(ms);
    }
    best
}

/// Best wall milliseconds per frame on all cores.
fn wall_ms(renderer: &Renderer, kernel: RowKernel, frames: usize) -> f64 {
    let mut header = renderer.format();
    let mut payload = vec![0u8; renderer.layout().len()];
    let poses = poses(renderer.world(), frames);
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        for &(theta, k) in &poses {
            renderer.render_into_with(kernel, theta, 0, k, &mut header, &mut payload);
        }
        best = best.min(start.elapsed().as_secs_f64() / frames as f64 * 1e3);
    }
    best
}

/// Panics unless every kernel renders the reference's bytes for the batch's poses.
fn check_identical(renderer: &Renderer, frames: usize) {
    let mut header = renderer.format();
    let mut reference = vec![0u8; renderer.layout().len()];
    let mut other = reference.clone();
    for (theta, k) in poses(renderer.world(), frames) {
        renderer.render_into_reference(theta, 0, k, &mut header, &mut reference);
        for kernel in [RowKernel::Passes, RowKernel::Fused] {
            renderer.render_into_with(kernel, theta, 0, k, &mut header, &mut other);
            assert!(
                other == reference,
                "{kernel:?} differs at theta {theta}, k {k}"
            );
        }
    }
}

fn quiet(text: &str) -> World {
    let t = text
        .replacen("rgb_std = 0.01", "rgb_std = 0.0", 1)
        .replacen("depth_std = 0.001", "depth_std = 0.0", 1);
    World::from_toml_str(&t).expect("built-in world without sensor noise")
}

fn main() {
    // `cargo bench` passes `--bench`; a plain number is the batch size, other words pick
    // worlds by the start of their label.
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames = args
        .iter()
        .find_map(|a| a.parse::<usize>().ok())
        .unwrap_or(60);
    let picked: Vec<&str> = args
        .iter()
        .filter(|a| !a.starts_with('-') && a.parse::<usize>().is_err())
        .map(String::as_str)
        .collect();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a thread pool");
    let worlds = [
        ("room", World::from_arg("room").expect("built-in room")),
        ("room, no sensor noise", quiet(imsl_sim::world::ROOM_TOML)),
        (
            "turntable",
            World::from_arg("turntable").expect("built-in turntable"),
        ),
    ];
    let fused = if RowKernel::best() == RowKernel::Fused {
        "fused"
    } else {
        "fused (no AVX-512 here: the passes)"
    };
    println!(
        "render: CPU ms per frame on one thread (best of 5 batches of {frames}); wall ms on {} threads",
        rayon::current_num_threads()
    );
    let worlds = worlds
        .iter()
        .filter(|(name, _)| picked.is_empty() || picked.iter().any(|p| name.starts_with(p)));
    for (name, world) in worlds {
        let renderer = Renderer::new(world);
        check_identical(&renderer, frames.min(22));
        let m = world.camera();
        let kernels = [
            (fused, RowKernel::Fused),
            ("passes", RowKernel::Passes),
            ("reference", RowKernel::Reference),
        ];
        let cpu: Vec<f64> = kernels
            .iter()
            .map(|&(_, k)| cpu_ms(&renderer, k, &one, frames))
            .collect();
        for ((label, kernel), ms) in kernels.iter().zip(&cpu) {
            println!(
                "{name} {}x{}, {label:<9}: {ms:>7.3} ms CPU, {:>7.3} ms wall",
                m.width,
                m.height,
                wall_ms(&renderer, *kernel, frames)
            );
        }
        println!(
            "{name}: fused {:.2}x faster than the reference, {:.2}x than the passes (CPU; identical bytes)",
            cpu[2] / cpu[0],
            cpu[1] / cpu[0]
        );
    }
}
