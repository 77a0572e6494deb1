//! What scoring and the aspect model compare: the usable features of one frame with their
//! pairwise distances ([`Observation`]), and colours in their brightness-robust comparison form
//! ([`Colour`]).

use super::params::AspectConfig;
use crate::msg::Feature;

/// Regularizer of chromaticity and brightness (same units as `r + g + b`): keeps near-black
/// colours from producing arbitrary chromaticities, and their log brightness finite.
pub(crate) const COLOUR_EPS: f64 = 0.01;

/// A colour as it is compared: chromaticity and log brightness.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Colour {
    /// `(rgb + eps/3) / (r + g + b + eps)`; sums to 1.
    pub chroma: [f64; 3],
    /// `ln(r + g + b + eps)`.
    pub ln_brightness: f64,
}

impl Colour {
    /// The comparison form of a colour with channels in [0, 1].
    pub fn of(rgb: [f64; 3]) -> Colour {
        let s = rgb[0] + rgb[1] + rgb[2] + COLOUR_EPS;
        let e = COLOUR_EPS / 3.0;
        Colour {
            chroma: [(rgb[0] + e) / s, (rgb[1] + e) / s, (rgb[2] + e) / s],
            ln_brightness: crate::math::ln(s),
        }
    }

    /// Squared normalized colour distance: chromaticity distance over `chroma_tol` plus log
    /// brightness ratio over `brightness_tol`, each squared. A uniform brightness scaling moves
    /// only the second (loose) term, up to the small regularizer.
    pub fn d2(&self, other: &Colour, config: &AspectConfig) -> f64 {
        let dc = (0..3)
            .map(|c| (self.chroma[c] - other.chroma[c]).powi(2))
            .sum::<f64>();
        let db = (self.ln_brightness - other.ln_brightness).powi(2);
        dc / config.chroma_var + db / config.brightness_var
    }
}

/// The usable part of one frame's features: those with depth and a finite colour, at most
/// `max_features` of them, with their pairwise distances.
#[derive(Clone, Debug)]
pub(crate) struct Observation {
    /// Index of each kept feature in the input slice.
    source: Vec<usize>,
    rgb: Vec<[f64; 3]>,
    pub(super) colour: Vec<Colour>,
    /// Full `n x n` distance matrix (m), row-major.
    dist: Vec<f64>,
}

impl Observation {
    /// Keeps the features with finite `xyz` and `rgb` (colour clamped to [0, 1]); beyond
    /// `max_features`, those with the strongest responses (NaN counts as weakest, ties by
    /// index), in input order.
    pub fn new(features: &[Feature], config: &AspectConfig) -> Observation {
        let mut keep: Vec<usize> = (0..features.len())
            .filter(|&i| {
                let f = &features[i];
                f.xyz.iter().all(|v| v.is_finite()) && f.rgb.iter().all(|v| v.is_finite())
            })
            .collect();
        let max = config.params.max_features;
        if keep.len() > max {
            let strength = |i: usize| {
                let r = features[i].response;
                if r.is_nan() { f32::NEG_INFINITY } else { r }
            };
            keep.sort_by(|&a, &b| strength(b).total_cmp(&strength(a)).then(a.cmp(&b)));
            keep.truncate(max);
            keep.sort_unstable();
        }
        let n = keep.len();
        let xyz: Vec<[f64; 3]> = keep
            .iter()
            .map(|&i| features[i].xyz.map(f64::from))
            .collect();
        let rgb: Vec<[f64; 3]> = keep
            .iter()
            .map(|&i| features[i].rgb.map(|c| f64::from(c).clamp(0.0, 1.0)))
            .collect();
        let colour = rgb.iter().map(|&c| Colour::of(c)).collect();
        let mut dist = vec![0.0; n * n];
        for a in 0..n {
            for b in a + 1..n {
                let d = (0..3)
                    .map(|c| (xyz[a][c] - xyz[b][c]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                dist[a * n + b] = d;
                dist[b * n + a] = d;
            }
        }
        Observation {
            source: keep,
            rgb,
            colour,
            dist,
        }
    }

    /// Number of kept features.
    pub fn len(&self) -> usize {
        self.source.len()
    }

    /// Distance between kept features `a` and `b` (m).
    pub fn dist(&self, a: usize, b: usize) -> f64 {
        self.dist[a * self.len() + b]
    }

    /// Colour of kept feature `a`.
    pub fn rgb(&self, a: usize) -> [f64; 3] {
        self.rgb[a]
    }

    /// Index in the input slice of kept feature `a`.
    pub fn source(&self, a: usize) -> usize {
        self.source[a]
    }
}
