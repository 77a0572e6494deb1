//! Tests of aspect inference on synthetic features: recognition under rigid motion, noise and
//! lighting; creation when features enter or leave; ambiguity; the novelty rule; refinement;
//! checkpoint round trips; parameter validation.

use proptest::prelude::*;
use rand::RngExt;

use super::hough::{Scratch, score_with_table_limit};
use super::observation::{Colour, Observation};
use super::*;
use crate::rng::{ChaCha8Rng, Stream, standard_normal, stream_rng};

const PALETTE: [[f32; 3]; 7] = [
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [1.0, 1.0, 0.0],
    [0.0, 1.0, 1.0],
    [1.0, 0.0, 1.0],
    [1.0, 0.5, 0.0],
];

/// A rendered-looking version of a palette colour: less saturated, not fully bright.
fn shade(c: [f32; 3]) -> [f32; 3] {
    c.map(|v| 0.1 + 0.75 * v)
}

#[derive(Clone, Copy, Debug)]
struct Ball {
    pos: [f64; 3],
    rgb: [f32; 3],
}

fn feature(xyz: [f64; 3], rgb: [f32; 3]) -> Feature {
    Feature {
        x: 0.0,
        y: 0.0,
        sigma: 3.0,
        response: 1.0,
        rgb,
        xyz: xyz.map(|v| v as f32),
    }
}

/// The paper's rule: an aspect at the first sighting of a novel constellation.
fn paper() -> AspectParams {
    AspectParams {
        confirm_views: 1,
        ..Default::default()
    }
}

fn bank() -> AspectBank {
    AspectBank::new(paper().validate().expect("defaults are valid"))
}

fn rng(seed: u64) -> ChaCha8Rng {
    stream_rng(seed, Stream::World, 0)
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f64>().sqrt()
}

/// A uniformly random rotation matrix (from a normalized Gaussian quaternion).
fn random_rotation(rng: &mut ChaCha8Rng) -> [[f64; 3]; 3] {
    let q: [f64; 4] = std::array::from_fn(|_| standard_normal(rng));
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
    let [w, x, y, z] = q.map(|v| v / norm);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// How a view distorts the balls it shows.
#[derive(Clone, Copy)]
struct ViewNoise {
    xyz_sd: f64,
    rgb_sd: f64,
    brightness: (f64, f64),
}

const NOISY: ViewNoise = ViewNoise {
    xyz_sd: 0.003,
    rgb_sd: 0.01,
    brightness: (0.5, 1.0),
};

/// The features of `balls[subset]` seen by a camera at a random pose: rigid motion, noise,
/// a brightness scaling and a shuffled order.
fn view(balls: &[Ball], subset: &[usize], rng: &mut ChaCha8Rng, noise: ViewNoise) -> Vec<Feature> {
    let r = random_rotation(rng);
    let t: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
    let scale = rng.random_range(noise.brightness.0..=noise.brightness.1);
    let mut out: Vec<Feature> = subset
        .iter()
        .map(|&i| {
            let p = balls[i].pos;
            let xyz: [f64; 3] = std::array::from_fn(|row| {
                (0..3).map(|c| r[row][c] * p[c]).sum::<f64>()
                    + t[row]
                    + noise.xyz_sd * standard_normal(rng)
            });
            let rgb = balls[i].rgb.map(|c| {
                ((f64::from(c) + noise.rgb_sd * standard_normal(rng)) * scale).clamp(0.0, 1.0)
                    as f32
            });
            let mut f = feature(xyz, rgb);
            f.response = rng.random_range(0.5..1.0);
            f
        })
        .collect();
    for i in (1..out.len()).rev() {
        let j = rng.random_range(0..=i);
        out.swap(i, j);
    }
    out
}

/// A room of `n` balls with colours from the first `colours` palette entries (so colours
/// repeat), rejecting layouts where two pairs of the same colours have distances within
/// `margin` of each other: then no two distinct subsets of two or more balls are confusable.
fn scene(rng: &mut ChaCha8Rng, n: usize, colours: usize, margin: f64) -> Vec<Ball> {
    'retry: loop {
        let mut balls: Vec<Ball> = Vec::with_capacity(n);
        while balls.len() < n {
            let pos = [
                rng.random_range(-2.0..2.0),
                rng.random_range(-0.6..0.6),
                rng.random_range(-2.0..2.0),
            ];
            if balls.iter().all(|b| dist(b.pos, pos) > 0.3) {
                let rgb = shade(PALETTE[rng.random_range(0..colours)]);
                balls.push(Ball { pos, rgb });
            }
        }
        let mut pairs = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                let (ca, cb) = (balls[a].rgb, balls[b].rgb);
                let key = if ca <= cb { (ca, cb) } else { (cb, ca) };
                pairs.push((key, dist(balls[a].pos, balls[b].pos)));
            }
        }
        for (p, &(kp, dp)) in pairs.iter().enumerate() {
            for &(kq, dq) in &pairs[p + 1..] {
                if kp == kq && (dp - dq).abs() < margin {
                    continue 'retry;
                }
            }
        }
        return balls;
    }
}

/// `count` distinct subsets of `0..n`, each of 2 to 5 balls, in a canonical (sorted) form.
fn subsets(rng: &mut ChaCha8Rng, n: usize, count: usize) -> Vec<Vec<usize>> {
    let mut out: Vec<Vec<usize>> = Vec::new();
    while out.len() < count {
        let size = rng.random_range(2..=5usize.min(n));
        let mut s: Vec<usize> = Vec::new();
        while s.len() < size {
            let i = rng.random_range(0..n);
            if !s.contains(&i) {
                s.push(i);
            }
        }
        s.sort_unstable();
        if !out.contains(&s) {
            out.push(s);
        }
    }
    out
}

fn argmax(p: &[f64]) -> usize {
    (0..p.len()).fold(0, |best, i| if p[i] > p[best] { i } else { best })
}

fn assert_normalized(p: &[f64]) {
    let total: f64 = p.iter().sum();
    assert!((total - 1.0).abs() < 1e-12, "sum {total} of {p:?}");
    assert!(p.iter().all(|&x| (0.0..=1.0).contains(&x)), "{p:?}");
}

/// Exhaustive search over every consistent assignment: an independent reference for the
/// Hough peak search.
struct Exhaustive<'a> {
    aspect: &'a Aspect,
    obs: Observation,
    config: &'a AspectConfig,
    colour: Vec<Colour>,
    obs_colour: Vec<Colour>,
}

impl Exhaustive<'_> {
    fn z2(&self, i: usize, j: usize, a: usize, b: usize) -> f64 {
        let p = self.aspect.pair(i, j).expect("pair exists");
        (self.obs.dist(a, b) - p.mean()).powi(2) / p.variance(self.config.params.distance_var_floor)
    }

    fn c2(&self, i: usize, a: usize) -> f64 {
        self.colour[i].d2(&self.obs_colour[a], self.config)
    }

    /// Whether `i -> a` may join the assignment of model features `0..i`.
    fn allowed(&self, i: usize, a: usize, assign: &[Option<usize>]) -> bool {
        self.c2(i, a) <= self.config.colour_gate2
            && assign[..i].iter().enumerate().all(|(j, b)| match *b {
                Some(b) => b != a && self.z2(j, i, b, a) <= self.config.distance_gate2,
                None => true,
            })
    }

    fn log_likelihood(&self, assign: &[Option<usize>]) -> f64 {
        let (m, n) = (assign.len(), self.obs.len());
        let (mut k, mut sz, mut pairs, mut sc) = (0, 0.0, 0, 0.0);
        for (i, a) in assign.iter().enumerate() {
            let Some(a) = *a else { continue };
            k += 1;
            sc += self.c2(i, a);
            for (j, b) in assign.iter().enumerate().skip(i + 1) {
                if let Some(b) = *b {
                    sz += self.z2(i, j, a, b);
                    pairs += 1;
                }
            }
        }
        let mz = if pairs > 0 { sz / pairs as f64 } else { 0.0 };
        let mc = if k > 0 { sc / k as f64 } else { 0.0 };
        -0.5 * (mz + mc)
            + (m - k) as f64 * self.config.ln_miss
            + (n - k) as f64 * self.config.ln_extra
    }

    fn best_from(&self, i: usize, assign: &mut [Option<usize>]) -> f64 {
        if i == assign.len() {
            return self.log_likelihood(assign);
        }
        assign[i] = None;
        let mut best = self.best_from(i + 1, assign);
        for a in 0..self.obs.len() {
            if self.allowed(i, a, assign) {
                assign[i] = Some(a);
                best = best.max(self.best_from(i + 1, assign));
            }
        }
        assign[i] = None;
        best
    }
}

/// The best log-likelihood of `aspect` over every consistent assignment to `features`.
fn exhaustive_log_likelihood(aspect: &Aspect, features: &[Feature], config: &AspectConfig) -> f64 {
    let obs = Observation::new(features, config);
    let colour = aspect
        .features()
        .iter()
        .map(|f| Colour::of(f.rgb()))
        .collect();
    let obs_colour = (0..obs.len()).map(|a| Colour::of(obs.rgb(a))).collect();
    let search = Exhaustive {
        aspect,
        obs,
        config,
        colour,
        obs_colour,
    };
    search.best_from(0, &mut vec![None; aspect.len()])
}

#[test]
fn first_observation_creates_the_first_aspect() {
    let mut b = bank();
    let balls = [
        Ball {
            pos: [0.0, 0.0, 2.0],
            rgb: shade(PALETTE[0]),
        },
        Ball {
            pos: [0.5, 0.0, 2.0],
            rgb: shade(PALETTE[1]),
        },
        Ball {
            pos: [0.0, 0.7, 2.5],
            rgb: shade(PALETTE[2]),
        },
    ];
    let inf = b.infer(&view(&balls, &[0, 1, 2], &mut rng(1), NOISY));
    assert_eq!(inf.created, Some(0));
    assert_eq!(inf.probs, vec![1.0]);
    assert!(inf.posteriors.is_empty());
    assert_eq!(inf.novelty, 1.0);
    assert_eq!(b.len(), 1);
    assert_eq!(b.aspects()[0].len(), 3);
    assert_eq!(
        inf.supports[0].log_likelihood, 0.0,
        "the new aspect matches its observation"
    );
}

#[test]
fn features_entering_or_leaving_create_new_aspects() {
    let mut r = rng(2);
    let balls = scene(&mut r, 5, 7, 0.15);
    let mut b = bank();
    let full = [0, 1, 2, 3];
    let entered = [0, 1, 2, 3, 4];
    let left = [0, 1, 2];
    assert_eq!(
        b.infer(&view(&balls, &full, &mut r, NOISY)).created,
        Some(0)
    );
    assert_eq!(
        b.infer(&view(&balls, &entered, &mut r, NOISY)).created,
        Some(1)
    );
    assert_eq!(
        b.infer(&view(&balls, &left, &mut r, NOISY)).created,
        Some(2)
    );
    // Each is recognized afterwards, and none is created again.
    for _ in 0..10 {
        for (id, s) in [(0, &full[..]), (1, &entered[..]), (2, &left[..])] {
            let inf = b.infer(&view(&balls, s, &mut r, NOISY));
            assert_eq!(inf.created, None);
            assert!(inf.probs[id] > 0.95, "aspect {id}: {:?}", inf.probs);
        }
    }
    assert_eq!(b.len(), 3);
}

#[test]
fn brightness_scaling_does_not_change_the_aspect() {
    let mut r = rng(3);
    let balls = scene(&mut r, 4, 7, 0.15);
    let mut b = bank();
    let exact = ViewNoise {
        xyz_sd: 0.0,
        rgb_sd: 0.0,
        brightness: (1.0, 1.0),
    };
    b.infer(&view(&balls, &[0, 1, 2, 3], &mut r, exact));
    b.infer(&view(&balls, &[0, 1, 2], &mut r, exact));
    for k in 0..40 {
        let s = 0.3 + 0.7 * f64::from(k) / 39.0;
        let dim = ViewNoise {
            xyz_sd: 0.003,
            rgb_sd: 0.0,
            brightness: (s, s),
        };
        let inf = b.infer(&view(&balls, &[0, 1, 2, 3], &mut r, dim));
        assert_eq!(inf.created, None, "brightness {s}");
        assert!(inf.probs[0] > 0.95, "brightness {s}: {:?}", inf.probs);
    }
    assert_eq!(b.len(), 2);
}

#[test]
fn a_different_colour_is_a_different_aspect() {
    let mut r = rng(4);
    let balls = scene(&mut r, 3, 3, 0.15);
    let mut recoloured = balls.clone();
    recoloured[0].rgb = shade(PALETTE[6]);
    if recoloured[0].rgb == balls[0].rgb {
        recoloured[0].rgb = shade(PALETTE[4]);
    }
    let mut b = bank();
    b.infer(&view(&balls, &[0, 1, 2], &mut r, NOISY));
    assert_eq!(
        b.infer(&view(&recoloured, &[0, 1, 2], &mut r, NOISY))
            .created,
        Some(1)
    );
}

#[test]
fn repeated_colours_with_equal_distances_are_told_apart_by_the_rest() {
    // Two reds at the same distance from a green; a blue breaks the tie differently in each
    // constellation. Both share the red-green distance 1.0 m.
    let red = shade(PALETTE[0]);
    let green = shade(PALETTE[1]);
    let blue = shade(PALETTE[2]);
    let a = [
        Ball {
            pos: [0.0, 0.0, 0.0],
            rgb: green,
        },
        Ball {
            pos: [1.0, 0.0, 0.0],
            rgb: red,
        },
        Ball {
            pos: [0.0, 0.8, 0.0],
            rgb: blue,
        },
    ];
    let b_ = [
        Ball {
            pos: [0.0, 0.0, 0.0],
            rgb: green,
        },
        Ball {
            pos: [-1.0, 0.0, 0.0],
            rgb: red,
        },
        Ball {
            pos: [0.0, 0.0, 1.6],
            rgb: blue,
        },
    ];
    let mut r = rng(5);
    let mut b = bank();
    assert_eq!(
        b.infer(&view(&a, &[0, 1, 2], &mut r, NOISY)).created,
        Some(0)
    );
    assert_eq!(
        b.infer(&view(&b_, &[0, 1, 2], &mut r, NOISY)).created,
        Some(1)
    );
    for _ in 0..20 {
        let inf = b.infer(&view(&a, &[0, 1, 2], &mut r, NOISY));
        assert!(inf.created.is_none() && inf.probs[0] > 0.95, "{inf:?}");
        let inf = b.infer(&view(&b_, &[0, 1, 2], &mut r, NOISY));
        assert!(inf.created.is_none() && inf.probs[1] > 0.95, "{inf:?}");
    }
}

#[test]
fn a_shared_pair_alone_splits_the_belief_evenly_then_is_novel() {
    // Two constellations share the exact red-green pair; seeing only that pair supports both
    // equally: the belief over the known aspects splits, and the novelty rule creates the pair.
    let red = [0.8, 0.1, 0.1];
    let green = [0.1, 0.8, 0.1];
    let blue = [0.1, 0.1, 0.8];
    let rg = [
        feature([0.0, 0.0, 2.0], red),
        feature([0.6, 0.0, 2.0], green),
    ];
    let with = |p: [f64; 3]| {
        let mut v = rg.to_vec();
        v.push(feature(p, blue));
        v
    };
    let mut b = bank();
    b.infer(&with([0.0, 0.5, 2.0]));
    b.infer(&with([0.0, -0.9, 2.4]));
    assert_eq!(b.len(), 2);
    let s = b.score(&rg);
    assert_eq!(s.supports[0].log_likelihood, s.supports[1].log_likelihood);
    assert_eq!(s.probs, vec![0.5, 0.5]);
    assert_eq!((s.supports[0].matched, s.supports[0].missing), (2, 1));
    assert!(s.is_novel(b.config().params().beta));
    let inf = b.infer(&rg);
    assert_eq!(inf.created, Some(2));
    assert!(inf.probs[2] > 0.99, "{:?}", inf.probs);
    assert!((inf.probs[0] - inf.probs[1]).abs() < 1e-15);
}

#[test]
fn indistinguishable_constellations_are_one_aspect() {
    // Two different red-green pairs at the same distance: perceptual aliasing, one aspect.
    let red = shade(PALETTE[0]);
    let green = shade(PALETTE[1]);
    let balls = [
        Ball {
            pos: [0.0, 0.0, 0.0],
            rgb: red,
        },
        Ball {
            pos: [0.7, 0.0, 0.0],
            rgb: green,
        },
        Ball {
            pos: [3.0, 1.0, 0.0],
            rgb: red,
        },
        Ball {
            pos: [3.0, 1.0, 0.7],
            rgb: green,
        },
    ];
    let mut r = rng(6);
    let mut b = bank();
    b.infer(&view(&balls, &[0, 1], &mut r, NOISY));
    for _ in 0..10 {
        let inf = b.infer(&view(&balls, &[2, 3], &mut r, NOISY));
        assert_eq!(inf.created, None);
        assert_eq!(inf.probs, vec![1.0]);
    }
    assert_eq!(b.len(), 1);
}

#[test]
fn assignment_follows_geometry_under_repeated_colours() {
    let red = shade(PALETTE[0]);
    let green = shade(PALETTE[1]);
    let balls = [
        Ball {
            pos: [0.0, 0.0, 0.0],
            rgb: green,
        },
        Ball {
            pos: [0.5, 0.0, 0.0],
            rgb: red,
        },
        Ball {
            pos: [0.0, 1.2, 0.0],
            rgb: red,
        },
        Ball {
            pos: [0.9, 0.9, 0.3],
            rgb: red,
        },
    ];
    let mut r = rng(7);
    let mut b = bank();
    // Learn in the canonical order, so model feature i is ball i.
    let canonical: Vec<Feature> = balls
        .iter()
        .map(|ball| feature(ball.pos, ball.rgb))
        .collect();
    b.infer(&canonical);
    for _ in 0..50 {
        let rot = random_rotation(&mut r);
        let mut order: Vec<usize> = (0..balls.len()).collect();
        for i in (1..order.len()).rev() {
            order.swap(i, r.random_range(0..=i));
        }
        let feats: Vec<Feature> = order
            .iter()
            .map(|&i| {
                let p = balls[i].pos;
                let xyz = std::array::from_fn(|row| {
                    (0..3).map(|c| rot[row][c] * p[c]).sum::<f64>()
                        + 0.003 * standard_normal(&mut r)
                });
                feature(xyz, balls[i].rgb)
            })
            .collect();
        let s = b.score(&feats);
        let assignment = &s.supports[0].assignment;
        for (model, obs) in assignment.iter().enumerate() {
            let obs = obs.expect("every ball is matched");
            assert_eq!(
                order[obs], model,
                "model feature {model} matched to ball {}",
                order[obs]
            );
        }
    }
}

#[test]
fn empty_observations_are_the_empty_aspect() {
    let mut b = bank();
    let no_depth = [Feature {
        xyz: [f32::NAN; 3],
        rgb: [0.5, 0.2, 0.2],
        ..Default::default()
    }];
    let inf = b.infer(&[]);
    assert_eq!((inf.created, inf.observed), (Some(0), 0));
    assert!(b.aspects()[0].is_empty());
    // Features without depth are ignored entirely: still the empty constellation.
    let inf = b.infer(&no_depth);
    assert_eq!(inf.created, None);
    assert_eq!(inf.probs, vec![1.0]);
    assert_eq!(inf.refined, Some(0));
    let mut r = rng(8);
    let balls = scene(&mut r, 3, 7, 0.15);
    assert_eq!(
        b.infer(&view(&balls, &[0, 1], &mut r, NOISY)).created,
        Some(1)
    );
    let inf = b.infer(&no_depth);
    assert_eq!(inf.created, None);
    assert!(inf.probs[0] > 0.99, "{:?}", inf.probs);
    let inf = b.infer(&view(&balls, &[0, 1], &mut r, NOISY));
    assert!(inf.created.is_none() && inf.probs[1] > 0.99);
    assert_eq!(b.len(), 2);
}

#[test]
fn refinement_moves_means_towards_observations() {
    let red = [0.8, 0.1, 0.1];
    let green = [0.1, 0.8, 0.1];
    let at = |d: f64, g: [f32; 3]| [feature([0.0, 0.0, 2.0], red), feature([d, 0.0, 2.0], g)];
    let mut b = bank();
    b.infer(&at(0.5, green));
    let inf = b.infer(&at(0.52, [0.12, 0.76, 0.1]));
    assert_eq!(inf.refined, Some(0));
    let p = b.aspects()[0].pair(0, 1).expect("pair");
    assert_eq!(p.count(), 2);
    assert!((p.mean() - 0.51).abs() < 1e-6, "{}", p.mean());
    assert!(
        (p.sample_variance() - 2e-4).abs() < 1e-8,
        "{}",
        p.sample_variance()
    );
    let g = b.aspects()[0].features()[1].rgb();
    assert!(
        (g[0] - 0.11).abs() < 1e-6 && (g[1] - 0.78).abs() < 1e-6,
        "{g:?}"
    );
    // Repeated observations at 0.53 pull the mean further towards it.
    let mut last = (p.mean() - 0.53).abs();
    for _ in 0..5 {
        b.infer(&at(0.53, green));
        let now = (b.aspects()[0].pair(0, 1).expect("pair").mean() - 0.53).abs();
        assert!(now < last);
        last = now;
    }
}

#[test]
fn refinement_touches_only_matched_pairs() {
    // Without a missing-feature penalty a partial view still wins clearly and refines.
    let params = AspectParams {
        miss_penalty: 1.0,
        ..paper()
    };
    let mut b = AspectBank::new(params.validate().expect("valid"));
    let full = [
        feature([0.0, 0.0, 2.0], [0.8, 0.1, 0.1]),
        feature([0.5, 0.0, 2.0], [0.1, 0.8, 0.1]),
        feature([0.0, 0.5, 2.0], [0.1, 0.1, 0.8]),
    ];
    b.infer(&full);
    let inf = b.infer(&full[..2]);
    assert_eq!((inf.created, inf.refined), (None, Some(0)));
    let a = &b.aspects()[0];
    assert_eq!(a.pair(0, 1).map(PairStats::count), Some(2));
    assert_eq!(a.pair(0, 2).map(PairStats::count), Some(1));
    assert_eq!(a.pair(1, 2).map(PairStats::count), Some(1));
    assert_eq!(a.features()[2].count(), 1);
    assert_eq!(a.observations(), 2);
}

#[test]
fn a_full_bank_reports_instead_of_creating() {
    let params = AspectParams {
        max_aspects: 1,
        ..paper()
    };
    let mut b = AspectBank::new(params.validate().expect("valid"));
    b.infer(&[feature([0.0, 0.0, 1.0], [0.8, 0.1, 0.1])]);
    let inf = b.infer(&[feature([0.0, 0.0, 1.0], [0.1, 0.1, 0.8])]);
    assert!(inf.bank_full);
    assert_eq!((inf.created, inf.refined), (None, None));
    assert_eq!(inf.probs, vec![1.0]);
    assert_eq!(b.len(), 1);
}

#[test]
fn max_features_keeps_the_strongest() {
    let params = AspectParams {
        max_features: 2,
        ..paper()
    };
    let b = AspectBank::new(params.validate().expect("valid"));
    let mut feats: Vec<Feature> = (0..4)
        .map(|i| feature([f64::from(i), 0.0, 2.0], [0.5, 0.5, 0.1]))
        .collect();
    feats[0].response = 0.1;
    feats[1].response = 0.9;
    feats[2].response = f32::NAN;
    feats[3].response = 0.5;
    let obs = Observation::new(&feats, b.config());
    assert_eq!((obs.len(), obs.source(0), obs.source(1)), (2, 1, 3));
}

#[test]
fn geometry_json_lists_features_and_pairs() {
    let mut b = bank();
    b.infer(&[
        feature([0.0, 0.0, 2.0], [0.8, 0.1, 0.1]),
        feature([0.3, 0.4, 2.0], [0.1, 0.8, 0.1]),
    ]);
    let g = b.geometry_json(0).expect("aspect 0");
    assert_eq!(g["features"].as_array().map(Vec::len), Some(2));
    let pair = &g["pairs"][0];
    assert_eq!((pair["a"].as_u64(), pair["b"].as_u64()), (Some(0), Some(1)));
    let mean = pair["mean"].as_f64().expect("mean");
    assert!((mean - 0.5).abs() < 1e-6);
    assert_eq!(pair["variance"].as_f64(), Some(4e-4));
    assert_eq!(pair["count"].as_u64(), Some(1));
    assert!(b.geometry_json(1).is_none());
}

#[test]
fn checkpoints_round_trip_bit_identically() {
    let mut r = rng(9);
    let balls = scene(&mut r, 7, 4, 0.15);
    let mut b = bank();
    for s in subsets(&mut r, 7, 4).iter().cycle().take(20) {
        b.infer(&view(&balls, s, &mut r, NOISY));
    }
    let bytes = postcard::to_stdvec(&b).expect("serialize");
    let mut back: AspectBank = postcard::from_bytes(&bytes).expect("deserialize");
    assert_eq!(back, b);
    assert_eq!(postcard::to_stdvec(&back).expect("serialize"), bytes);
    let probe = view(&balls, &[0, 1, 2], &mut r, NOISY);
    let (x, y) = (b.infer(&probe), back.infer(&probe));
    assert_eq!(x, y);
    assert_eq!(
        postcard::to_stdvec(&back).expect("serialize"),
        postcard::to_stdvec(&b).unwrap()
    );
}

#[test]
fn corrupt_checkpoints_are_rejected() {
    let mut b = bank();
    b.infer(&[
        feature([0.0, 0.0, 2.0], [0.8, 0.1, 0.1]),
        feature([0.5, 0.0, 2.0], [0.1, 0.8, 0.1]),
    ]);
    let mut json = serde_json::to_value(&b).expect("json");
    json["aspects"][0]["pairs"] = serde_json::json!([]);
    let err = serde_json::from_value::<AspectBank>(json).expect_err("pair table too short");
    assert!(err.to_string().contains("need 1 pairs"), "{err}");
    let mut json = serde_json::to_value(&b).expect("json");
    json["config"]["beta"] = serde_json::json!(2.0);
    let err = serde_json::from_value::<AspectBank>(json).expect_err("bad beta");
    assert!(err.to_string().contains("beta"), "{err}");
}

#[test]
fn invalid_params_name_the_field() {
    type Edit = fn(&mut AspectParams);
    let cases: [(&str, Edit); 17] = [
        ("beta", |p| p.beta = 1.0),
        ("beta", |p| p.beta = f64::NAN),
        ("novelty_likelihood", |p| p.novelty_likelihood = 0.0),
        ("refine_threshold", |p| p.refine_threshold = 0.5),
        ("distance_var_floor", |p| p.distance_var_floor = -1.0),
        ("distance_gate", |p| p.distance_gate = 0.0),
        ("distance_gate", |p| p.distance_gate = 1e200),
        ("chroma_tol", |p| p.chroma_tol = f64::INFINITY),
        ("chroma_tol", |p| p.chroma_tol = 1e-200),
        ("brightness_tol", |p| p.brightness_tol = -0.1),
        ("colour_gate", |p| p.colour_gate = 0.0),
        ("miss_penalty", |p| p.miss_penalty = 1.5),
        ("extra_penalty", |p| p.extra_penalty = 0.0),
        ("max_seeds", |p| p.max_seeds = 0),
        ("max_features", |p| p.max_features = 257),
        ("max_aspects", |p| p.max_aspects = 0),
        ("confirm_views", |p| p.confirm_views = 0),
    ];
    for (field, edit) in cases {
        let mut p = AspectParams::default();
        edit(&mut p);
        let err = p.validate().expect_err(field);
        assert!(
            matches!(&err, AspectError::InvalidParam { field: f, .. } if *f == field),
            "{field}: {err}"
        );
        assert!(err.to_string().contains(field), "{err}");
    }
    let unknown = serde_json::from_str::<AspectParams>(r#"{"beta": 0.3, "bta": 1}"#);
    assert!(
        unknown
            .expect_err("unknown key")
            .to_string()
            .contains("bta")
    );
    let partial: AspectParams = serde_json::from_str(r#"{"beta": 0.3}"#).expect("defaults fill in");
    assert_eq!(
        partial,
        AspectParams {
            beta: 0.3,
            ..Default::default()
        }
    );
}

#[test]
fn inference_is_deterministic() {
    let run = || {
        let mut r = rng(10);
        let balls = scene(&mut r, 8, 5, 0.15);
        let subs = subsets(&mut r, 8, 6);
        let mut b = bank();
        let mut out = Vec::new();
        for k in 0..40 {
            let s = &subs[k % subs.len()];
            out.push(b.infer(&view(&balls, s, &mut r, NOISY)));
        }
        (b, out)
    };
    assert_eq!(run(), run());
}

fn arb_features() -> impl Strategy<Value = Vec<Feature>> {
    let coord = prop_oneof![
        8 => -3.0f32..3.0,
        1 => Just(f32::NAN),
        1 => prop::num::f32::ANY,
    ];
    let chan = prop_oneof![8 => 0.0f32..1.0, 1 => prop::num::f32::ANY];
    let f = (
        prop::array::uniform3(coord),
        prop::array::uniform3(chan),
        prop::num::f32::ANY,
    )
        .prop_map(|(xyz, rgb, response)| Feature {
            xyz,
            rgb,
            response,
            ..Default::default()
        });
    prop::collection::vec(f, 0..12)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// N distinct subsets of a room of 6-8 balls (repeated colours), viewed under random poses,
    /// noise and lighting in random order, yield exactly N aspects, one per subset.
    #[test]
    fn subsets_of_a_scene_map_one_to_one(seed in any::<u64>()) {
        let mut r = rng(seed);
        let n_balls = r.random_range(6..=8usize);
        let balls = scene(&mut r, n_balls, 5, 0.15);
        let count = r.random_range(3..=8usize);
        let subs = subsets(&mut r, n_balls, count);
        let mut schedule: Vec<usize> = (0..count).chain((0..40).map(|k| k % count)).collect();
        for i in (1..schedule.len()).rev() {
            schedule.swap(i, r.random_range(0..=i));
        }
        let mut b = bank();
        let mut aspect_of: Vec<Option<usize>> = vec![None; count];
        for &s in &schedule {
            let inf = b.infer(&view(&balls, &subs[s], &mut r, NOISY));
            assert_normalized(&inf.probs);
            match aspect_of[s] {
                None => {
                    prop_assert_eq!(inf.created, Some(b.len() - 1), "subset {:?}", &subs[s]);
                    aspect_of[s] = inf.created;
                }
                Some(id) => {
                    prop_assert_eq!(inf.created, None, "subset {:?}", &subs[s]);
                    prop_assert_eq!(argmax(&inf.probs), id);
                    prop_assert!(inf.probs[id] > 0.95, "{:?}", inf.probs);
                }
            }
        }
        prop_assert_eq!(b.len(), count);
    }

    /// A constellation seen under random rigid motions, noise and lighting is recognized as the
    /// same aspect among others of the same room, and never creates a new one.
    #[test]
    fn a_constellation_under_rigid_motion_is_recognized(seed in any::<u64>(), size in 1..=6usize) {
        let mut r = rng(seed);
        let balls = scene(&mut r, 8, 7, 0.15);
        let mut b = bank();
        for s in subsets(&mut r, 8, 3) {
            b.infer(&view(&balls, &s, &mut r, NOISY));
        }
        let target: Vec<usize> = (8 - size..8).collect();
        let created = b.infer(&view(&balls, &target, &mut r, NOISY)).created;
        let id = match created {
            Some(id) => id,
            // The target happened to be one of the subsets learned first.
            None => argmax(&b.score(&view(&balls, &target, &mut r, NOISY)).probs),
        };
        let len = b.len();
        for _ in 0..15 {
            let inf = b.infer(&view(&balls, &target, &mut r, NOISY));
            prop_assert_eq!(inf.created, None);
            prop_assert!(inf.probs[id] > 0.95, "{:?}", inf);
            prop_assert!(inf.posteriors[id] >= b.config().params().beta);
        }
        prop_assert_eq!(b.len(), len);
    }

    /// The novelty rule fires exactly when every known aspect has a posterior below beta, and
    /// every belief is a distribution.
    #[test]
    fn novelty_rule_and_normalization(
        seed in any::<u64>(),
        junk in prop::collection::vec(arb_features(), 1..6),
        beta in 0.05f64..0.9,
    ) {
        let params = AspectParams { beta, ..paper() };
        let mut b = AspectBank::new(params.validate().expect("valid"));
        let mut r = rng(seed);
        let balls = scene(&mut r, 6, 3, 0.0);
        let mut inputs: Vec<Vec<Feature>> = subsets(&mut r, 6, 4)
            .iter()
            .flat_map(|s| [view(&balls, s, &mut r, NOISY), view(&balls, s, &mut r, NOISY)])
            .collect();
        inputs.extend(junk);
        for feats in &inputs {
            let before = b.score(feats);
            let len = b.len();
            let inf = b.infer(feats);
            prop_assert_eq!(&inf.posteriors, &before.posteriors);
            prop_assert_eq!(inf.created.is_some(), before.is_novel(beta));
            prop_assert_eq!(b.len(), len + usize::from(inf.created.is_some()));
            prop_assert_eq!(inf.probs.len(), b.len());
            prop_assert_eq!(inf.supports.len(), b.len());
            assert_normalized(&inf.probs);
            let mut with_novelty = inf.posteriors.clone();
            with_novelty.push(inf.novelty);
            assert_normalized(&with_novelty);
        }
    }

    /// Growth gives the same result whether the pair weight table is kept or recomputed.
    #[test]
    fn weight_table_and_recomputation_agree(seed in any::<u64>()) {
        let mut r = rng(seed);
        let balls = scene(&mut r, 8, 2, 0.0);
        let subs = subsets(&mut r, 8, 2);
        let mut b = bank();
        b.infer(&view(&balls, &subs[0], &mut r, NOISY));
        let feats = view(&balls, &subs[1], &mut r, NOISY);
        let obs = Observation::new(&feats, b.config());
        let aspect = &b.aspects()[0];
        let mut scratch = Scratch::default();
        let kept = score_with_table_limit(aspect, &obs, b.config(), &mut scratch, usize::MAX);
        let recomputed = score_with_table_limit(aspect, &obs, b.config(), &mut scratch, 0);
        prop_assert_eq!(&kept.support, &recomputed.support);
        prop_assert_eq!(kept.local, recomputed.local);
    }

    /// The order of the input features does not matter.
    #[test]
    fn input_order_does_not_matter(seed in any::<u64>()) {
        let mut r = rng(seed);
        let balls = scene(&mut r, 6, 4, 0.0);
        let mut b = bank();
        for s in subsets(&mut r, 6, 3) {
            b.infer(&view(&balls, &s, &mut r, NOISY));
        }
        let feats = view(&balls, &[0, 1, 2, 3], &mut r, NOISY);
        let mut reversed = feats.clone();
        reversed.reverse();
        let (x, y) = (b.score(&feats), b.score(&reversed));
        for (sx, sy) in x.supports.iter().zip(&y.supports) {
            prop_assert!((sx.log_likelihood - sy.log_likelihood).abs() < 1e-9);
        }
    }
}

/// With the default confirmation, a one-off variant of a known constellation (one feature
/// more) is attributed to the known aspect and never created, while a constellation seen
/// `confirm_views` times becomes an aspect at that sighting; checkpoints keep the candidates.
#[test]
fn novel_constellations_become_aspects_once_confirmed() {
    let params = AspectParams {
        pending_belief: PendingBelief::Known,
        ..AspectParams::default()
    };
    assert_eq!(params.confirm_views, 3);
    let mut b = AspectBank::new(params.validate().expect("valid"));
    let mut r = rng(41);
    let balls = scene(&mut r, 7, 7, 0.0);
    let first = b.infer(&view(&balls, &[0, 1, 2], &mut r, NOISY));
    assert_eq!(
        first.created,
        Some(0),
        "the first aspect of an empty bank is immediate"
    );
    // One sighting of the known constellation plus a stray feature: still aspect 0.
    let variant = b.infer(&view(&balls, &[0, 1, 2, 6], &mut r, NOISY));
    assert_eq!((variant.created, b.len()), (None, 1));
    assert_eq!(variant.probs, vec![1.0]);
    assert_eq!(b.candidates().len(), 1);
    // A different constellation: pending twice, an aspect at the third sighting.
    for views in 1..=3u32 {
        let inf = b.infer(&view(&balls, &[3, 4, 5], &mut r, NOISY));
        if views < 3 {
            assert_eq!(inf.created, None, "sighting {views}");
            assert!(b.candidates().iter().any(|c| c.views == views));
            let json = serde_json::to_string(&b).expect("serializes");
            let back: AspectBank = serde_json::from_str(&json).expect("round trip");
            let views = |b: &AspectBank| b.candidates().iter().map(|c| c.views).collect::<Vec<_>>();
            assert_eq!(views(&back), views(&b));
        } else {
            assert_eq!(inf.created, Some(1));
            assert!((inf.probs[1] - 1.0).abs() < 1e-6, "{:?}", inf.probs);
        }
    }
    assert_eq!(b.len(), 2);
    // The known constellations are recognized at once.
    assert_eq!(
        b.infer(&view(&balls, &[3, 4, 5], &mut r, NOISY)).created,
        None
    );
    assert!(b.infer(&view(&balls, &[0, 1, 2], &mut r, NOISY)).probs[0] > 0.99);
}

/// Under `pending_belief = discounted` (the default) a pending sighting is little evidence for
/// the known aspect it resembles: its belief is that aspect's posterior against the novelty
/// hypothesis, summing to `1 - novelty` (below `beta`), and a confirmed or known view is
/// certain again.
#[test]
fn pending_sightings_are_discounted_by_their_novelty() {
    let params = AspectParams::default();
    assert_eq!(params.pending_belief, PendingBelief::Discounted);
    let beta = params.beta;
    let mut b = AspectBank::new(params.validate().expect("valid"));
    let mut r = rng(41);
    let balls = scene(&mut r, 7, 7, 0.0);
    assert_eq!(
        b.infer(&view(&balls, &[0, 1, 2], &mut r, NOISY)).created,
        Some(0)
    );
    for views in 1..=3u32 {
        let inf = b.infer(&view(&balls, &[3, 4, 5], &mut r, NOISY));
        if views < 3 {
            assert_eq!(inf.created, None);
            assert_eq!(inf.probs, inf.posteriors);
            let total: f64 = inf.probs.iter().sum();
            assert!((total + inf.novelty - 1.0).abs() < 1e-9, "{inf:?}");
            assert!(total < beta, "{inf:?}");
        } else {
            assert_eq!(inf.created, Some(1));
            assert!((inf.probs.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        }
    }
    let known = b.infer(&view(&balls, &[0, 1, 2], &mut r, NOISY));
    assert!((known.probs.iter().sum::<f64>() - 1.0).abs() < 1e-9 && known.probs[0] > 0.99);
    assert_eq!(
        "discounted".parse::<PendingBelief>(),
        Ok(PendingBelief::Discounted)
    );
    assert_eq!(PendingBelief::Known.to_string(), "known");
    assert!("maybe".parse::<PendingBelief>().is_err());
}

/// The Hough peak search finds the best consistent assignment on scene-like instances (a
/// learned subset against another overlapping subset plus distractors of random colours) in
/// all but a few of a fixed corpus of 20000. Growth from the `max_seeds` strongest cells is a
/// bounded search: a two-feature match whose mirror (the same pair, features swapped) is
/// closer in colour can lose when no seed of the mirror is among the strongest cells. Measured:
/// 1 instance of 20000 (seed 19445, log-likelihood 0.12 below the best). A random-seed
/// property would fail about one run in a hundred at 256 cases, so the corpus is fixed.
#[test]
fn hough_search_matches_exhaustive_search_on_a_fixed_corpus() {
    const INSTANCES: u64 = 20_000;
    let (mut misses, mut worst) = (0u64, 0.0f64);
    for seed in 0..INSTANCES {
        let mut r = rng(seed);
        let balls = scene(&mut r, 7, 3, 0.0);
        let subs = subsets(&mut r, 7, 2);
        let mut b = bank();
        b.infer(&view(&balls, &subs[0], &mut r, NOISY));
        let mut feats = view(&balls, &subs[1], &mut r, NOISY);
        for _ in 0..r.random_range(0..4) {
            let p: [f64; 3] = std::array::from_fn(|_| r.random_range(-2.0..2.0));
            feats.push(feature(p, shade(PALETTE[r.random_range(0..3)])));
        }
        let found = b.score(&feats).supports[0].log_likelihood;
        let best = exhaustive_log_likelihood(&b.aspects()[0], &feats, b.config());
        assert!(
            found <= best + 1e-9,
            "seed {seed}: hough {found} above exhaustive {best}"
        );
        if best - found > 1e-9 {
            misses += 1;
            worst = worst.max(best - found);
        }
    }
    eprintln!("hough search: best assignment missed in {misses} of {INSTANCES}, worst gap {worst}");
    assert!(
        misses <= 2,
        "{misses} of {INSTANCES} instances below the exhaustive best"
    );
    assert!(worst < 0.5, "worst log-likelihood gap {worst}");
}
