//! Parameters of aspect inference: the user-facing [`AspectParams`], validated once into
//! [`AspectConfig`], and the [`AspectError`] that names a bad field.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::msg::{MAX_ASPECTS, MAX_FEATURES};

/// Errors of aspect inference.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum AspectError {
    /// A parameter is out of range; names the field, the value and what was expected.
    #[error("aspect parameter `{field}` = {value}: expected {expected}")]
    InvalidParam {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    /// A checkpointed aspect is inconsistent (for example a pair table of the wrong length).
    #[error("checkpointed aspect is inconsistent: {0}")]
    Corrupt(String),
}

/// Tunable parameters of the aspect bank, as they appear in configuration files.
///
/// Distances are in metres, variances in square metres; the gates are in standard deviations
/// of the respective normalized distance (see the module documentation of
/// [`crate::perception::aspects`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AspectParams {
    /// Novelty threshold `beta` of the paper (section II-A): a new aspect is created when every
    /// known aspect has `P(s_i | z) < beta`. In (0, 1).
    pub beta: f64,
    /// Likelihood of the novelty hypothesis ("this observation is an aspect not yet known"),
    /// on the scale where a perfect match of a known aspect has likelihood 1. In (0, 1].
    pub novelty_likelihood: f64,
    /// The winning aspect's statistics are refined with the observation when its published
    /// posterior exceeds this. In (0.5, 1], so at most one aspect can qualify.
    pub refine_threshold: f64,
    /// Floor of every pairwise-distance variance (m^2), so a fresh aspect is not infinitely sharp.
    pub distance_var_floor: f64,
    /// A correspondence is consistent only if every matched pair lies within this many standard
    /// deviations of the model's mean distance.
    pub distance_gate: f64,
    /// Chromaticity tolerance: one standard deviation of the Euclidean distance between
    /// chromaticities `rgb / (r + g + b)`.
    pub chroma_tol: f64,
    /// Brightness tolerance: one standard deviation of the natural log of the ratio of
    /// brightnesses `r + g + b` (loose, so lighting changes do not change the aspect).
    pub brightness_tol: f64,
    /// A model and an observed feature may correspond only if their normalized colour distance is
    /// at most this.
    pub colour_gate: f64,
    /// Likelihood factor per model feature the observation does not show. In (0, 1].
    pub miss_penalty: f64,
    /// Likelihood factor per observed feature the aspect does not explain. In (0, 1].
    pub extra_penalty: f64,
    /// Number of Hough peaks (strongest correspondences) each aspect's assignment search
    /// starts from. At least 1.
    pub max_seeds: usize,
    /// Most features (with depth) an observation keeps; the strongest LoG responses are kept.
    /// In 1..=`MAX_FEATURES`.
    pub max_features: usize,
    /// Most aspects the bank holds; once full, no aspect is created. In 1..=`MAX_ASPECTS`.
    pub max_aspects: usize,
    /// A novel constellation becomes an aspect at its `confirm_views`-th sighting; until then it
    /// is a pending candidate and each sighting is attributed to the known aspects. 1 creates an
    /// aspect at the first sighting (the paper's rule). In 1..=1000. The first aspect of an
    /// empty bank is always created at once.
    pub confirm_views: u32,
}

impl Default for AspectParams {
    fn default() -> Self {
        AspectParams {
            beta: 0.25,
            novelty_likelihood: 0.05,
            refine_threshold: 0.9,
            distance_var_floor: 4e-4,
            distance_gate: 3.0,
            chroma_tol: 0.04,
            brightness_tol: 1.0,
            colour_gate: 3.0,
            miss_penalty: 0.005,
            extra_penalty: 0.005,
            max_seeds: 8,
            max_features: 32,
            max_aspects: MAX_ASPECTS,
            confirm_views: 3,
        }
    }
}

/// Validated parameters. Serializes as its [`AspectParams`] and re-validates on deserialization.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "AspectParams", into = "AspectParams")]
pub struct AspectConfig {
    pub(crate) params: AspectParams,
    /// `distance_gate^2`.
    pub(crate) distance_gate2: f64,
    /// `colour_gate^2`.
    pub(crate) colour_gate2: f64,
    /// `chroma_tol^2`.
    pub(crate) chroma_var: f64,
    /// `brightness_tol^2`.
    pub(crate) brightness_var: f64,
    /// `ln miss_penalty`.
    pub(crate) ln_miss: f64,
    /// `ln extra_penalty`.
    pub(crate) ln_extra: f64,
    /// `ln novelty_likelihood`.
    pub(crate) ln_novelty: f64,
}

impl AspectConfig {
    /// The parameters this configuration was validated from.
    pub fn params(&self) -> &AspectParams {
        &self.params
    }
}

impl From<AspectConfig> for AspectParams {
    fn from(c: AspectConfig) -> Self {
        c.params
    }
}

impl TryFrom<AspectParams> for AspectConfig {
    type Error = AspectError;

    fn try_from(p: AspectParams) -> Result<Self, AspectError> {
        p.validate()
    }
}

// The expected-range messages below spell these values out.
const _: () = assert!(MAX_FEATURES == 256 && MAX_ASPECTS == 512);

fn invalid(
    field: &'static str,
    value: impl std::fmt::Debug,
    expected: &'static str,
) -> AspectError {
    AspectError::InvalidParam {
        field,
        // Debug, not Display: a float prints as 1e308, not with 309 digits.
        value: format!("{value:?}"),
        expected,
    }
}

/// Checks `lo < v < hi` (bounds open or closed as flagged).
fn check_range(
    field: &'static str,
    v: f64,
    (lo, lo_closed): (f64, bool),
    (hi, hi_closed): (f64, bool),
    expected: &'static str,
) -> Result<(), AspectError> {
    let above = if lo_closed { v >= lo } else { v > lo };
    let below = if hi_closed { v <= hi } else { v < hi };
    if v.is_finite() && above && below {
        Ok(())
    } else {
        Err(invalid(field, v, expected))
    }
}

impl AspectParams {
    /// Validates the parameters once; the bank relies on the result without re-checking.
    pub fn validate(&self) -> Result<AspectConfig, AspectError> {
        let inf = f64::INFINITY;
        check_range(
            "beta",
            self.beta,
            (0.0, false),
            (1.0, false),
            "a number in (0, 1)",
        )?;
        check_range(
            "novelty_likelihood",
            self.novelty_likelihood,
            (0.0, false),
            (1.0, true),
            "a number in (0, 1]",
        )?;
        check_range(
            "refine_threshold",
            self.refine_threshold,
            (0.5, false),
            (1.0, true),
            "a number in (0.5, 1]",
        )?;
        check_range(
            "distance_var_floor",
            self.distance_var_floor,
            (0.0, false),
            (inf, false),
            "a positive finite variance in m^2",
        )?;
        for (field, v) in [
            ("distance_gate", self.distance_gate),
            ("chroma_tol", self.chroma_tol),
            ("brightness_tol", self.brightness_tol),
            ("colour_gate", self.colour_gate),
        ] {
            check_range(
                field,
                v,
                (0.0, false),
                (inf, false),
                "a positive finite number",
            )?;
            // Squares divide and are compared with; they must neither underflow nor overflow.
            let sq = v * v;
            if !(sq.is_finite() && sq >= f64::MIN_POSITIVE) {
                return Err(invalid(field, v, "a number whose square is a normal f64"));
            }
        }
        check_range(
            "miss_penalty",
            self.miss_penalty,
            (0.0, false),
            (1.0, true),
            "a number in (0, 1]",
        )?;
        check_range(
            "extra_penalty",
            self.extra_penalty,
            (0.0, false),
            (1.0, true),
            "a number in (0, 1]",
        )?;
        if self.max_seeds == 0 {
            return Err(invalid("max_seeds", self.max_seeds, "at least 1"));
        }
        if !(1..=MAX_FEATURES).contains(&self.max_features) {
            return Err(invalid(
                "max_features",
                self.max_features,
                "an integer in 1..=MAX_FEATURES (256)",
            ));
        }
        if !(1..=MAX_ASPECTS).contains(&self.max_aspects) {
            return Err(invalid(
                "max_aspects",
                self.max_aspects,
                "an integer in 1..=MAX_ASPECTS (512)",
            ));
        }
        if !(1..=1000).contains(&self.confirm_views) {
            return Err(invalid(
                "confirm_views",
                self.confirm_views,
                "an integer in 1..=1000",
            ));
        }
        Ok(AspectConfig {
            params: self.clone(),
            distance_gate2: self.distance_gate * self.distance_gate,
            colour_gate2: self.colour_gate * self.colour_gate,
            chroma_var: self.chroma_tol * self.chroma_tol,
            brightness_var: self.brightness_tol * self.brightness_tol,
            ln_miss: crate::math::ln(self.miss_penalty),
            ln_extra: crate::math::ln(self.extra_penalty),
            ln_novelty: crate::math::ln(self.novelty_likelihood),
        })
    }
}
