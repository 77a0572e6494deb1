//! The same results on every CPU: the `imsl` binary under qemu's user-mode emulation of a
//! Nehalem (no AVX, AVX2 or FMA: the portable code paths, and glibc's math built without FMA)
//! and of a Haswell (AVX2 and FMA, no AVX-512) gives, byte for byte, the `trace.csv` and
//! `atg.json` of a short in-process room run, and the blobs of `imsl blobs` (default and
//! `--exact`), of this machine's CPU. Needs `qemu-x86_64` (Debian's qemu-user, which
//! `scripts/test` installs).

mod support;

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;
use support::{TempDir, run_to_end};

/// Emulated CPU models and the actions of their room runs (seed 3). Before `common::math`, the
/// Nehalem run's `atg.json` differed from 268 actions on (glibc's exp and log without FMA);
/// Haswell (FMA, AVX2 instead of AVX-512) was already identical and gets a shorter run.
const CPUS: [(&str, &str); 2] = [("Nehalem", "300"), ("Haswell", "100")];
const SEED: &str = "3";

/// `imsl ARGS`, natively or under `qemu-x86_64 -cpu CPU`.
fn imsl_on(cpu: Option<&str>, args: &[&str]) -> Output {
    let exe = env!("CARGO_BIN_EXE_imsl");
    let mut cmd = match cpu {
        None => Command::new(exe),
        Some(cpu) => {
            let mut c = Command::new("qemu-x86_64");
            c.args(["-cpu", cpu, exe]);
            c
        }
    };
    cmd.args(args);
    let out = run_to_end(&mut cmd, Duration::from_secs(600));
    assert!(
        out.status.success(),
        "imsl {args:?} on {}: {}",
        cpu.unwrap_or("this CPU"),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn runs_and_blobs_are_bit_identical_on_emulated_older_cpus() {
    let dir = TempDir::new("cross-cpu");
    // A small scene for `imsl blobs`: bright discs and Gaussians, 8-bit gray.
    let png = dir.path().join("scene.png");
    let mut img = image::GrayImage::from_pixel(240, 180, image::Luma([10]));
    for (i, (cx, cy, s)) in [(50.0, 60.0, 4.0), (150.0, 90.0, 9.0), (200.0, 40.0, 2.5)]
        .into_iter()
        .enumerate()
    {
        for (x, y, p) in img.enumerate_pixels_mut() {
            let d2 = (f64::from(x) - cx).powi(2) + (f64::from(y) - cy).powi(2);
            let v = if i == 1 {
                if d2.sqrt() < s * 1.4 { 200.0 } else { 0.0 }
            } else {
                220.0 * (-0.5 * d2 / (s * s)).exp()
            };
            p[0] = (f64::from(p[0]) + v).min(255.0) as u8;
        }
    }
    img.save(&png).expect("write the scene");
    let png = png.to_str().expect("utf-8 path");

    let run = |cpu: Option<&str>, actions: &str| {
        let out = dir
            .path()
            .join(format!("{}-{actions}", cpu.unwrap_or("native")));
        let out_s = out.to_str().expect("utf-8 path").to_owned();
        imsl_on(
            cpu,
            &[
                "run",
                "--mode",
                "inproc",
                "--world",
                "room",
                "--seed",
                SEED,
                "--max-actions",
                actions,
                "--out",
                &out_s,
            ],
        );
        (read(&out.join("trace.csv")), read(&out.join("atg.json")))
    };
    let blobs = |cpu: Option<&str>| {
        (
            imsl_on(cpu, &["blobs", png, "--json"]).stdout,
            imsl_on(cpu, &["blobs", png, "--json", "--exact"]).stdout,
        )
    };
    let native_blobs = blobs(None);
    assert!(native_blobs.1.len() > 20, "the scene has blobs");
    for (cpu, actions) in CPUS {
        let native = run(None, actions);
        let (trace, atg) = run(Some(cpu), actions);
        assert!(trace == native.0, "trace.csv differs under -cpu {cpu}");
        assert!(atg == native.1, "atg.json differs under -cpu {cpu}");
        assert!(
            blobs(Some(cpu)) == native_blobs,
            "blobs differ under -cpu {cpu}"
        );
    }
}
