//! `imsl blobs` as a user runs it: the default (fast) and `--exact` detectors on a PNG, the
//! same blobs as the library gives, bounded memory under an address-space limit, and one clear
//! error for an image that cannot fit.

mod support;

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::Output;
use std::time::Duration;
use support::{TempDir, imsl, run_to_end};

/// A `w x h` 8-bit gray PNG of bright Gaussian blobs on a dark background, written to `path`.
fn write_blob_png(path: &Path, w: u32, h: u32) {
    let mut img = image::GrayImage::from_pixel(w, h, image::Luma([12]));
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..(w as u64 * h as u64 / 15_000).max(4) {
        let (cx, cy) = (next() * f64::from(w), next() * f64::from(h));
        let sigma = 2.0 + 12.0 * next();
        let amp = 120.0 + 120.0 * next();
        let reach = (3.0 * sigma) as i64;
        for y in (cy as i64 - reach).max(0)..(cy as i64 + reach).min(i64::from(h)) {
            for x in (cx as i64 - reach).max(0)..(cx as i64 + reach).min(i64::from(w)) {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                let p = img.get_pixel_mut(x as u32, y as u32);
                let v = f64::from(p[0]) + amp * (-0.5 * d2 / (sigma * sigma)).exp();
                p[0] = v.min(255.0) as u8;
            }
        }
    }
    img.save(path).expect("write the test image");
}

/// `imsl blobs ARGS` with the address space limited to `limit` bytes (none if `None`).
fn blobs(args: &[&str], limit: Option<u64>) -> Output {
    let mut cmd = imsl();
    cmd.arg("blobs").args(args);
    if let Some(limit) = limit {
        // SAFETY: only an async-signal-safe system call between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                let lim = libc::rlimit {
                    rlim_cur: limit,
                    rlim_max: limit,
                };
                if libc::setrlimit(libc::RLIMIT_AS, &lim) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    run_to_end(&mut cmd, Duration::from_secs(120))
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Address space of `imsl blobs` on a tiny image (binary, libraries, threads), with room.
const BASE_BYTES: u64 = 64 << 20;

#[test]
fn blobs_are_exact_or_fast_within_bounded_memory_and_too_big_is_one_clear_error() {
    let dir = TempDir::new("blobs-cli");
    let png = dir.path().join("field.png");
    let (w, h) = (2000u32, 1500u32);
    write_blob_png(&png, w, h);
    let png_arg = png.to_str().expect("utf-8 path");
    let pixels = u64::from(w) * u64::from(h);

    // The default and --exact agree with the library's detectors.
    let fast = blobs(&[png_arg, "--json"], None);
    assert!(fast.status.success(), "{}", stderr(&fast));
    let exact = blobs(&[png_arg, "--json", "--exact"], None);
    assert!(exact.status.success(), "{}", stderr(&exact));
    let parse = |o: &Output| -> Vec<serde_json::Value> {
        serde_json::from_slice(&o.stdout).expect("a JSON array of blobs")
    };
    let (fb, eb) = (parse(&fast), parse(&exact));
    assert!(eb.len() > 120, "{} blobs", eb.len());
    let gray = imsl_common::perception::blobs::GrayF32::load(&png).expect("load");
    let spec = imsl_common::perception::blobs::LogParams::default()
        .validate()
        .expect("valid");
    let want = imsl_common::perception::blobs::exact_blob_log(&spec, &gray);
    assert_eq!(eb.len(), want.len());
    for (j, b) in eb.iter().zip(&want) {
        let field = |k: &str| j[k].as_f64().map(|v| v as f32);
        assert_eq!(
            (field("x"), field("y"), field("sigma"), field("response")),
            (Some(b.x), Some(b.y), Some(b.sigma), Some(b.response))
        );
    }
    let same = fb.iter().filter(|b| eb.contains(b)).count();
    assert!(
        same as f64 >= 0.999 * eb.len() as f64 && same as f64 >= 0.999 * fb.len() as f64,
        "fast {} and exact {} blobs share {same}",
        fb.len(),
        eb.len()
    );

    // At 18 bytes per pixel of address space both run, with the same blobs.
    let roomy = Some(BASE_BYTES + 18 * pixels);
    let limited = blobs(&[png_arg, "--json"], roomy);
    assert!(limited.status.success(), "{}", stderr(&limited));
    assert_eq!(parse(&limited), fb);
    let limited = blobs(&[png_arg, "--json", "--exact"], roomy);
    assert!(limited.status.success(), "{}", stderr(&limited));
    assert_eq!(parse(&limited), eb);
    // The exact detector needs no more than the image and a few rows: 8 bytes per pixel.
    let limited = blobs(
        &[png_arg, "--json", "--exact"],
        Some(BASE_BYTES + 8 * pixels),
    );
    assert!(limited.status.success(), "{}", stderr(&limited));

    // Below what the fast one needs: refused before decoding, in one line naming the file,
    // its size and the memory needed; no abort.
    let refused = blobs(&[png_arg, "--json"], Some(BASE_BYTES + 8 * pixels));
    let err = stderr(&refused);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("field.png")
            && err.contains("2000x1500")
            && err.contains("needs about")
            && err.contains("address-space limit"),
        "{err}"
    );
    assert!(refused.stdout.is_empty());
}
