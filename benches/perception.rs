//! Perception benches: the fast and exact LoG blob detectors against the plain reference on a
//! 640x480 frame, and frame feature extraction; prints one summary line with the speed ratios.
//! (`benches/blobs_vs_skimage.py` compares `imsl blobs` with scikit-image itself.)

use criterion::{Criterion, criterion_group};
use imsl_common::msg::{FeatureSet, FrameHeader, FrameRef, Stamp};
use imsl_common::perception::blobs::{
    BlobDetector, GrayF32, LogParams, LogSpec, exact_blob_log, reference_blob_log,
};
use imsl_common::perception::features::{FeatureExtractor, FeatureParams};
use std::hint::black_box;
use std::time::{Duration, Instant};

const W: u32 = 640;
const H: u32 = 480;

/// A 640x480 scene of 12 blobs (Gaussians and antialiased discs) of sigma 3..25 on a dark,
/// slightly noisy background; deterministic.
fn scene() -> GrayF32 {
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut data = vec![0.05f64; (W * H) as usize];
    for i in 0..12 {
        let sigma = 3.0 + 22.0 * i as f64 / 11.0;
        let (cx, cy) = (60.0 + (i % 4) as f64 * 170.0, 80.0 + (i / 4) as f64 * 160.0);
        let (cx, cy) = (cx + 20.0 * (next() - 0.5), cy + 20.0 * (next() - 0.5));
        let amp = 0.4 + 0.6 * next();
        let disc = i % 2 == 1;
        let r = sigma * std::f64::consts::SQRT_2;
        for y in 0..H {
            for x in 0..W {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                let v = if disc {
                    (r + 0.5 - d2.sqrt()).clamp(0.0, 1.0)
                } else {
                    (-0.5 * d2 / (sigma * sigma)).exp()
                };
                data[(y * W + x) as usize] += amp * v;
            }
        }
    }
    let data = data
        .into_iter()
        .map(|v| (v + 0.02 * (next() - 0.5)) as f32)
        .collect();
    GrayF32::new(W, H, data).expect("sizes agree")
}

fn spec() -> LogSpec {
    LogParams::default()
        .validate()
        .expect("default parameters are valid")
}

fn median_time(runs: usize, mut f: impl FnMut()) -> Duration {
    let mut t: Vec<Duration> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed()
        })
        .collect();
    t.sort();
    t[runs / 2]
}

fn bench_blobs(c: &mut Criterion) {
    let img = scene();
    let spec = spec();
    let mut det = BlobDetector::new(spec.clone());
    let fast = det.detect(&img);
    let reference = reference_blob_log(&spec, &img);
    assert_eq!(
        fast, reference,
        "fast and reference detectors disagree on the bench scene"
    );
    assert_eq!(
        exact_blob_log(&spec, &img),
        reference,
        "exact and reference detectors disagree on the bench scene"
    );
    let mut g = c.benchmark_group("blob_log_640x480");
    g.bench_function("fast_detect", |b| {
        b.iter(|| black_box(det.detect(black_box(&img))))
    });
    g.sample_size(10).measurement_time(Duration::from_secs(15));
    g.bench_function("reference", |b| {
        b.iter(|| black_box(reference_blob_log(&spec, black_box(&img))))
    });
    g.finish();

    let tf = median_time(51, || {
        black_box(det.detect(&img));
    });
    let te = median_time(11, || {
        black_box(exact_blob_log(&spec, &img));
    });
    let tr = median_time(3, || {
        black_box(reference_blob_log(&spec, &img));
    });
    println!(
        "blob_log 640x480, sigma 1..30 x10, {} blobs, {} threads: fast {:.2} ms, exact {:.1} ms, \
         reference {:.1} ms; reference / fast {:.0}x, reference / exact {:.1}x",
        fast.len(),
        rayon::current_num_threads(),
        tf.as_secs_f64() * 1e3,
        te.as_secs_f64() * 1e3,
        tr.as_secs_f64() * 1e3,
        tr.as_secs_f64() / tf.as_secs_f64(),
        tr.as_secs_f64() / te.as_secs_f64()
    );
}

/// A 640x480 RGB-D frame of 12 shaded coloured balls of radius 8..40 px on a dark background.
fn frame() -> (FrameHeader, Vec<u8>) {
    let header = FrameHeader {
        stamp: Stamp::new(1),
        width: W,
        height: H,
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
        depth_scale: 0.001,
        theta: 0.0,
        action: 0,
        _reserved: 0,
    };
    let mut payload = vec![0u8; header.layout().len()];
    let (rgb, depth) = header.layout().split_mut(&mut payload);
    for i in 0..(W * H) as usize {
        rgb[3 * i..3 * i + 3].copy_from_slice(&[14, 12, 16]);
        depth[2 * i..2 * i + 2].copy_from_slice(&4000u16.to_le_bytes());
    }
    let colours = [
        [230, 40, 30],
        [40, 210, 60],
        [40, 70, 235],
        [220, 210, 40],
        [200, 60, 210],
        [40, 200, 210],
    ];
    for i in 0..12 {
        let r = 8.0 + 32.0 * i as f64 / 11.0;
        let (cx, cy) = (70.0 + (i % 4) as f64 * 165.0, 85.0 + (i / 4) as f64 * 155.0);
        let c = colours[i % colours.len()];
        for y in 0..H {
            for x in 0..W {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                if d2 <= r * r {
                    let cos = (1.0 - d2 / (r * r)).sqrt();
                    let p = (y * W + x) as usize;
                    for k in 0..3 {
                        rgb[3 * p + k] = (f64::from(c[k]) * (0.6 + 0.4 * cos)) as u8;
                    }
                    depth[2 * p..2 * p + 2]
                        .copy_from_slice(&((2000.0 + 20.0 * r * (1.0 - cos)) as u16).to_le_bytes());
                }
            }
        }
    }
    (header, payload)
}

fn bench_features(c: &mut Criterion) {
    let (header, payload) = frame();
    let frame = FrameRef::new(&header, &payload);
    let mut ex = FeatureExtractor::new(
        FeatureParams::default()
            .validate()
            .expect("default parameters are valid"),
    );
    let mut out = Box::<FeatureSet>::default();
    ex.extract(&frame, &mut out).expect("valid frame");
    c.bench_function("features_640x480", |b| {
        b.iter(|| {
            ex.extract(black_box(&frame), &mut out)
                .expect("valid frame")
        })
    });
    let t = median_time(51, || ex.extract(&frame, &mut out).expect("valid frame"));
    println!(
        "features 640x480, 12 balls: {} features, {:.2} ms per frame",
        out.count,
        t.as_secs_f64() * 1e3
    );
}

criterion_group!(benches, bench_blobs, bench_features);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
