//! Tests of the blob detectors against the definition and against each other.

use super::reference::reference_peaks;
use super::testutil::{Shape, has_match, random_scene, render};
use super::*;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

/// The three detectors on `img`, checked to agree exactly; returns the blobs.
fn detect_both(spec: &LogSpec, img: &GrayF32) -> Vec<Blob> {
    let reference = reference_blob_log(spec, img);
    assert_eq!(
        exact_blob_log(spec, img),
        reference,
        "exact and reference detectors disagree"
    );
    let fast = BlobDetector::new(spec.clone()).detect(img);
    assert_eq!(fast, reference, "fast and reference detectors disagree");
    reference
}

/// A spec with sigmas close enough together (9% apart) to measure sigma within 10%.
fn fine_spec() -> LogSpec {
    LogParams {
        min_sigma: 1.0,
        max_sigma: 30.0,
        num_sigma: 40,
        log_scale: true,
        ..Default::default()
    }
    .validate()
    .expect("valid")
}

#[test]
fn parameters_are_validated_with_clear_errors() {
    let bad = [
        (
            LogParams {
                min_sigma: 0.0,
                ..Default::default()
            },
            "min_sigma",
            "(0, 1000]",
        ),
        (
            LogParams {
                min_sigma: f64::NAN,
                ..Default::default()
            },
            "min_sigma",
            "(0, 1000]",
        ),
        (
            LogParams {
                max_sigma: 0.5,
                ..Default::default()
            },
            "max_sigma",
            "[min_sigma = 1",
        ),
        (
            LogParams {
                max_sigma: 5000.0,
                ..Default::default()
            },
            "max_sigma",
            "1000]",
        ),
        (
            LogParams {
                num_sigma: 0,
                ..Default::default()
            },
            "num_sigma",
            "[1, 256]",
        ),
        (
            LogParams {
                threshold: 0.0,
                ..Default::default()
            },
            "threshold",
            "> 0",
        ),
        (
            LogParams {
                threshold: f64::INFINITY,
                ..Default::default()
            },
            "threshold",
            "> 0",
        ),
        (
            LogParams {
                overlap: 1.5,
                ..Default::default()
            },
            "overlap",
            "[0, 1]",
        ),
    ];
    for (params, name, range) in bad {
        let e = params.validate().expect_err(name).to_string();
        assert!(e.contains(&format!("`{name}`")) && e.contains(range), "{e}");
    }
}

#[test]
fn a_huge_parameter_prints_in_exponent_form() {
    let e = LogParams {
        min_sigma: 1e308,
        ..Default::default()
    }
    .validate()
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "invalid blob parameter `min_sigma` = 1e308: expected a number in (0, 1000]"
    );
}

#[test]
fn sigmas_follow_numpy_linspace_and_logspace() {
    let lin = LogParams::default().validate().expect("valid");
    let want = [
        1.0,
        4.222222222222222,
        7.444444444444445,
        10.666666666666668,
        13.88888888888889,
    ];
    for (a, b) in lin.sigmas().iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    assert_eq!(lin.sigmas().len(), 10);
    assert_eq!(lin.sigmas()[9], 30.0);
    let log = LogParams {
        log_scale: true,
        max_sigma: 100.0,
        num_sigma: 3,
        ..Default::default()
    }
    .validate()
    .expect("valid");
    for (a, b) in log.sigmas().iter().zip([1.0, 10.0, 100.0]) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    let one = LogParams {
        num_sigma: 1,
        min_sigma: 2.5,
        ..Default::default()
    }
    .validate()
    .expect("valid");
    assert_eq!(one.sigmas(), &[2.5]);
}

#[test]
fn parameters_deserialize_with_defaults_and_reject_unknown_keys() {
    let p: LogParams =
        serde_json::from_str(r#"{"max_sigma": 12.0, "exclude_border": 3}"#).expect("parses");
    assert_eq!(
        p,
        LogParams {
            max_sigma: 12.0,
            exclude_border: 3,
            ..Default::default()
        }
    );
    let e = serde_json::from_str::<LogParams>(r#"{"sigma_max": 12.0}"#).expect_err("unknown key");
    assert!(e.to_string().contains("sigma_max"), "{e}");
}

#[test]
fn gaussian_blobs_of_known_sigma_are_found() {
    let spec = fine_spec();
    for (sigma, near_edge) in [
        (2.0, false),
        (4.0, false),
        (4.0, true),
        (8.0, false),
        (12.0, true),
        (24.0, false),
    ] {
        let size = (8.0 * sigma + 24.0) as u32;
        // Centred, or 2.5 sigma from the left edge (reflect borders mirror the blob there).
        let (x, y) = if near_edge {
            (2.5 * sigma + 0.3, size as f64 / 2.0 - 0.2)
        } else {
            (size as f64 / 2.0 + 0.3, size as f64 / 2.0 - 0.2)
        };
        let img = render(
            size,
            size,
            0.0,
            &[Shape::Gauss {
                x,
                y,
                sigma,
                amp: 1.0,
            }],
        );
        let blobs = if sigma <= 12.0 {
            detect_both(&spec, &img)
        } else {
            BlobDetector::new(spec.clone()).detect(&img)
        };
        let truth = Blob {
            x: x as f32,
            y: y as f32,
            sigma: sigma as f32,
            response: 0.0,
        };
        assert!(
            has_match(&blobs, &truth, 1.0, 0.1),
            "sigma {sigma} at ({x}, {y}): {blobs:?}"
        );
        if !near_edge {
            assert!(
                has_match(&blobs[..1], &truth, 1.0, 0.1),
                "sigma {sigma}: strongest is {:?}",
                blobs[0]
            );
        }
    }
}

#[test]
fn discs_are_found_at_sigma_r_over_sqrt2() {
    let spec = fine_spec();
    for r in [4.0, 8.0, 15.0, 25.0] {
        let size = (5.0 * r + 30.0) as u32;
        let c = size as f64 / 2.0 + 0.4;
        let img = render(
            size,
            size,
            0.1,
            &[Shape::Disc {
                x: c,
                y: c,
                r,
                amp: 0.8,
            }],
        );
        let blobs = if r <= 15.0 {
            detect_both(&spec, &img)
        } else {
            BlobDetector::new(spec.clone()).detect(&img)
        };
        let want = r / std::f64::consts::SQRT_2;
        let top = blobs.first().expect("a blob");
        assert!(
            (top.x as f64 - c).abs() <= 1.0 && (top.y as f64 - c).abs() <= 1.0,
            "r {r}: {top:?}"
        );
        assert!(
            (top.sigma as f64 - want).abs() <= 0.1 * want,
            "r {r}: {top:?} vs sigma {want}"
        );
    }
}

#[test]
fn overlapping_blobs_keep_the_larger_one() {
    let spec = LogParams {
        max_sigma: 16.0,
        num_sigma: 16,
        ..Default::default()
    }
    .validate()
    .expect("valid");
    // A small bright spot on the flank of a large blob: both are peaks of the cube.
    let shapes = [
        Shape::Gauss {
            x: 60.0,
            y: 60.0,
            sigma: 10.0,
            amp: 0.6,
        },
        Shape::Gauss {
            x: 66.0,
            y: 60.0,
            sigma: 2.0,
            amp: 0.6,
        },
    ];
    let img = render(120, 120, 0.0, &shapes);
    let peaks = reference_peaks(&spec, &img);
    let is_small = |s: f64| s < 4.0;
    let is_large = |s: f64| s > 8.0;
    assert!(
        peaks
            .iter()
            .any(|p| is_small(spec.sigmas()[p.scale as usize]) && p.x.abs_diff(66) <= 1)
    );
    assert!(
        peaks
            .iter()
            .any(|p| is_large(spec.sigmas()[p.scale as usize]))
    );
    let blobs = detect_both(&spec, &img);
    assert!(blobs.iter().any(|b| is_large(b.sigma as f64)));
    assert!(
        !blobs
            .iter()
            .any(|b| is_small(b.sigma as f64) && (b.x - 66.0).abs() <= 1.0),
        "{blobs:?}"
    );
    // With overlap 1 nothing is pruned.
    let keep_all = LogParams {
        overlap: 1.0,
        ..spec.params().clone()
    }
    .validate()
    .expect("valid");
    let blobs = detect_both(&keep_all, &img);
    assert!(
        blobs
            .iter()
            .any(|b| is_small(b.sigma as f64) && (b.x - 66.0).abs() <= 1.0),
        "{blobs:?}"
    );
}

#[test]
fn the_threshold_is_absolute_and_strict() {
    let img = render(
        80,
        80,
        0.0,
        &[Shape::Gauss {
            x: 40.0,
            y: 40.0,
            sigma: 4.0,
            amp: 0.5,
        }],
    );
    let low = LogParams {
        threshold: 0.01,
        ..Default::default()
    }
    .validate()
    .expect("valid");
    let top = detect_both(&low, &img)[0];
    let response = f64::from(top.response);
    let below = LogParams {
        threshold: response * (1.0 - 1e-4),
        ..Default::default()
    }
    .validate()
    .expect("valid");
    assert!(has_match(&detect_both(&below, &img), &top, 0.0, 0.0));
    let above = LogParams {
        threshold: response * (1.0 + 1e-4),
        ..Default::default()
    }
    .validate()
    .expect("valid");
    assert!(!has_match(&detect_both(&above, &img), &top, 0.0, 0.0));
    // Halving the contrast halves the response: the same blob needs half the threshold.
    let dim = render(
        80,
        80,
        0.0,
        &[Shape::Gauss {
            x: 40.0,
            y: 40.0,
            sigma: 4.0,
            amp: 0.25,
        }],
    );
    let half = LogParams {
        threshold: response * 0.5 * (1.0 - 1e-4),
        ..Default::default()
    }
    .validate()
    .expect("valid");
    assert!(has_match(&detect_both(&half, &dim), &top, 0.0, 0.0));
    assert!(!has_match(&detect_both(&below, &dim), &top, 0.0, 0.0));
}

#[test]
fn exclude_border_drops_peaks_near_the_edges() {
    let shapes = [
        Shape::Gauss {
            x: 7.0,
            y: 30.0,
            sigma: 2.5,
            amp: 0.8,
        },
        Shape::Gauss {
            x: 52.0,
            y: 55.0,
            sigma: 2.5,
            amp: 0.8,
        },
    ];
    let img = render(60, 62, 0.0, &shapes);
    let spec = |b: u32| {
        LogParams {
            max_sigma: 8.0,
            exclude_border: b,
            ..Default::default()
        }
        .validate()
        .expect("valid")
    };
    let all = detect_both(&spec(0), &img);
    let left = *all.iter().find(|b| b.x < 20.0).expect("left blob");
    let right = *all.iter().find(|b| b.x > 40.0).expect("right blob");
    // A peak at column x survives a border of x and goes with x + 1 (scikit-image's rule).
    let bx = left.x as u32;
    assert!(has_match(&detect_both(&spec(bx), &img), &left, 0.0, 0.0));
    assert!(!has_match(
        &detect_both(&spec(bx + 1), &img),
        &left,
        0.0,
        0.0
    ));
    // On the far side a peak at row y survives a border of height - 1 - y.
    let by = 62 - 1 - right.y as u32;
    assert!(has_match(&detect_both(&spec(by), &img), &right, 0.0, 0.0));
    assert!(!has_match(
        &detect_both(&spec(by + 1), &img),
        &right,
        0.0,
        0.0
    ));
}

#[test]
fn blobs_come_in_the_documented_order() {
    let (img, _) = random_scene(3, 200, 150, 8, (2.0, 12.0), 0.02);
    let blobs = detect_both(&LogParams::default().validate().expect("valid"), &img);
    assert!(blobs.len() > 3);
    for pair in blobs.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let key = |b: Blob| {
            (
                std::cmp::Reverse(b.response.to_bits()),
                b.y.to_bits(),
                b.x.to_bits(),
                b.sigma.to_bits(),
            )
        };
        assert!(
            a.response > b.response || (a.response == b.response && key(a) <= key(b)),
            "{a:?} before {b:?}"
        );
        assert!(a.response > 0.0);
    }
}

/// Scenes of many thin-edged bright rectangles and discs: long straight edges give LoG ridges,
/// whose maxima lie a few pixels apart.
fn ridge_scene(seed: u64) -> GrayF32 {
    let (img, _) = random_scene(seed + 500, 320, 240, 4, (14.0, 35.0), 0.02);
    let mut data = img.data().to_vec();
    let (x0, y0) = (
        20 + (seed as usize * 37) % 150,
        30 + (seed as usize * 53) % 100,
    );
    for y in y0..y0 + 70 {
        for x in x0..x0 + 110 {
            data[y * 320 + x] += 0.6;
        }
    }
    GrayF32::new(320, 240, data).expect("sizes agree")
}

#[test]
fn along_ridges_fast_finds_only_true_peaks_and_nearly_all_blobs() {
    let (mut blobs, mut exact, mut near) = (0, 0, 0);
    for (k, params) in [
        LogParams::default(),
        LogParams {
            min_sigma: 3.0,
            threshold: 0.15,
            ..Default::default()
        },
    ]
    .into_iter()
    .enumerate()
    {
        let spec = params.validate().expect("valid");
        let mut det = BlobDetector::new(spec.clone());
        for seed in 0..4u64 {
            let img = ridge_scene(seed + 10 * k as u64);
            let reference = reference_peaks(&spec, &img);
            assert_eq!(
                exact_blob_log(&spec, &img),
                finish(&spec, reference.clone()),
                "exact and reference detectors disagree on ridges"
            );
            let fast = det.peaks(&img);
            // Every peak the fast detector reports is a peak of the exact cube, bit for bit.
            for p in &fast {
                assert!(reference.contains(p), "not a reference peak: {p:?}");
            }
            let rb = finish(&spec, reference);
            let fb = finish(&spec, fast);
            blobs += rb.len();
            exact += rb.iter().filter(|b| fb.contains(b)).count();
            near += rb.iter().filter(|b| has_match(&fb, b, 1.0, 0.1)).count();
        }
    }
    println!("ridge scenes: {blobs} reference blobs, {exact} found exactly, {near} within 1 px");
    // Measured: 292 of 292 found exactly (267 before level-1 candidates took near-maxima too).
    assert!(blobs > 250, "{blobs}");
    assert!(exact as f64 >= 0.99 * blobs as f64, "{exact} of {blobs}");
}

/// Shaded balls with hard edges on a dark background, as the simulator renders them, seen
/// through the pipeline's default blob parameters.
fn ball_scene(seed: u64) -> GrayF32 {
    let (w, h) = (640u32, 480u32);
    let (img, shapes) = random_scene(seed, w, h, 12, (6.0, 28.0), 0.0);
    let mut data = vec![0.06f32; (w * h) as usize];
    for s in shapes {
        let (cx, cy, r, amp) = match s {
            Shape::Gauss { x, y, sigma, amp }
            | Shape::Disc {
                x,
                y,
                r: sigma,
                amp,
            } => (x, y, sigma * 1.2, amp),
        };
        for y in 0..h {
            for x in 0..w {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                if d2 <= r * r {
                    let shade = 0.6 + 0.4 * (1.0 - d2 / (r * r)).sqrt();
                    // Quantized to 8 bits, like a rendered frame.
                    data[(y * w + x) as usize] = ((amp * shade * 255.0).round() / 255.0) as f32;
                }
            }
        }
    }
    let noise = img.data().iter().map(|v| v - 0.05);
    let data = data.iter().zip(noise).map(|(a, n)| a + n).collect();
    GrayF32::new(w, h, data).expect("sizes agree")
}

#[test]
fn on_rendered_balls_fast_equals_reference() {
    let spec = crate::perception::features::FeatureParams::default()
        .log
        .validate()
        .expect("valid");
    // With the ridge tolerance (the default) and with strict maxima (the pipeline's).
    let mut det = BlobDetector::new(spec.clone());
    let mut strict = BlobDetector::new(spec.clone()).with_ridge_tolerance(0.0);
    for seed in 0..3 {
        let img = ball_scene(seed);
        let reference = reference_blob_log(&spec, &img);
        assert!(reference.len() >= 8, "{reference:?}");
        assert_eq!(det.detect(&img), reference, "seed {seed}");
        assert_eq!(strict.detect(&img), reference, "seed {seed}, strict maxima");
    }
}

proptest! {
    #![proptest_config(Config {
        cases: 8,
        rng_seed: RngSeed::Fixed(20261221),
        failure_persistence: None,
        ..Config::default()
    })]

    /// The exact detector gives the reference's blobs bit for bit on scenes of blobs, discs and
    /// ridges, with noise, any sigmas and borders, including images above 1 and below 0.
    #[test]
    fn exact_equals_the_reference_bit_for_bit(
        seed in 0u64..1_000_000,
        w in 40u32..200,
        h in 30u32..160,
        n in 1usize..12,
        noise in 0.0f64..0.2,
        min_sigma in prop::sample::select(vec![0.5, 1.0, 2.0, 3.0]),
        num_sigma in 1usize..14,
        log_scale in any::<bool>(),
        threshold in prop::sample::select(vec![0.02, 0.05, 0.1, 0.2]),
        exclude_border in 0u32..4,
        gain in prop::sample::select(vec![1.0f32, -1.0, 3.0]),
    ) {
        let spec = LogParams {
            min_sigma,
            max_sigma: 25.0,
            num_sigma,
            threshold,
            log_scale,
            exclude_border,
            ..Default::default()
        }
        .validate()
        .expect("valid");
        let (img, _) = random_scene(seed, w, h, n, (1.0, 20.0), noise);
        let img = GrayF32::new(w, h, img.data().iter().map(|&v| gain * v).collect()).expect("sizes");
        prop_assert_eq!(exact_blob_log(&spec, &img), reference_blob_log(&spec, &img));
    }
}

/// The random scenes of the fast detector's corpus and property: Gaussian blobs and discs with
/// noise, at sizes that the pyramid's levels do not divide (odd, or not multiples of 8).
fn corpus_scene(
    seed: u64,
    w: u32,
    h: u32,
    n: usize,
    noise: f64,
    min_sigma: f64,
) -> (LogSpec, GrayF32) {
    let spec = LogParams {
        min_sigma,
        ..Default::default()
    }
    .validate()
    .expect("valid");
    (spec, random_scene(seed, w, h, n, (2.0, 22.0), noise).0)
}

#[test]
fn fast_has_the_reference_blobs_on_a_corpus_of_random_scenes() {
    use rand::{RngExt, SeedableRng};
    // A fixed corpus of 400 scenes, drawn from a seeded generator.
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(7);
    let (mut refs, mut found, mut fasts, mut true_fast, mut equal) = (0, 0, 0, 0, 0);
    let scenes = 400;
    for _ in 0..scenes {
        let seed = rng.random_range(0u64..1_000_000);
        let w = rng.random_range(96u32..220);
        let h = rng.random_range(96u32..180);
        let n = rng.random_range(2usize..9);
        let noise = rng.random_range(0.0f64..0.03);
        let min_sigma = [1.0, 2.0, 3.0][rng.random_range(0..3)];
        let (spec, img) = corpus_scene(seed, w, h, n, noise, min_sigma);
        let reference = reference_blob_log(&spec, &img);
        let fast = BlobDetector::new(spec).detect(&img);
        refs += reference.len();
        fasts += fast.len();
        found += reference.iter().filter(|b| fast.contains(b)).count();
        true_fast += fast.iter().filter(|b| reference.contains(b)).count();
        equal += usize::from(fast == reference);
    }
    let recall = found as f64 / refs as f64;
    let precision = true_fast as f64 / fasts as f64;
    println!(
        "corpus: {scenes} scenes, {equal} equal; {refs} reference blobs, {found} found exactly \
         (recall {recall:.5}); {fasts} fast blobs, {true_fast} exact (precision {precision:.5})"
    );
    // Measured: all 400 scenes equal (and 1200 of 1200 in a longer run).
    assert!(refs > 2000, "{refs}");
    assert!(recall >= 0.999, "recall {recall}");
    assert!(precision >= 0.999, "precision {precision}");
}

proptest! {
    #![proptest_config(Config {
        cases: 24,
        rng_seed: RngSeed::Fixed(20261223),
        failure_persistence: None,
        ..Config::default()
    })]

    /// On scenes of Gaussian blobs and discs the fast detector gives the reference's blobs.
    #[test]
    fn fast_equals_the_reference_on_random_scenes(
        seed in 0u64..1_000_000,
        w in 96u32..220,
        h in 96u32..180,
        n in 2usize..9,
        noise in 0.0f64..0.03,
        min_sigma in prop::sample::select(vec![1.0, 2.0, 3.0]),
    ) {
        let (spec, img) = corpus_scene(seed, w, h, n, noise, min_sigma);
        let reference = reference_blob_log(&spec, &img);
        prop_assert_eq!(BlobDetector::new(spec).detect(&img), reference);
    }
}

#[test]
fn tiny_and_non_finite_images_do_not_panic() {
    let spec = LogParams::default().validate().expect("valid");
    for (w, h) in [(1u32, 1u32), (3, 2), (17, 5), (2, 40)] {
        let data = (0..w * h).map(|i| ((i * 37) % 11) as f32 / 10.0).collect();
        let img = GrayF32::new(w, h, data).expect("sizes agree");
        detect_both(&spec, &img);
    }
    let (img, _) = random_scene(5, 64, 48, 3, (2.0, 8.0), 0.0);
    let mut data = img.into_data();
    data[100] = f32::NAN;
    data[200] = f32::INFINITY;
    data[300] = f32::NEG_INFINITY;
    let img = GrayF32::new(64, 48, data).expect("sizes agree");
    let mut det = BlobDetector::new(spec.clone());
    let first = det.detect(&img);
    assert_eq!(det.detect(&img).len(), first.len());
    assert_eq!(exact_blob_log(&spec, &img), reference_blob_log(&spec, &img));
}
