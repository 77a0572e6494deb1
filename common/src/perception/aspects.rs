//! Aspects (rigid constellations of coloured 3D features) and their generalized Hough scoring:
//! the belief `P(s_i | z)` over known aspects and the novelty rule that creates new ones.
//!
//! # Model (paper, section II-A)
//! An [`Aspect`] is a set of model features with rigid geometry. Each model feature has a colour
//! (running mean of the matched observations); each pair of model features has the empirical
//! mean and variance of their 3D distance (Welford), refined as matched observations accumulate.
//! Scoring uses `max(sample variance, distance_var_floor)`, so a fresh aspect (one observation,
//! sample variance 0) is not infinitely sharp. Distances make the model invariant to the camera's
//! rotation and translation by construction.
//!
//! # Observation
//! Only features with finite `xyz` (depth) and finite colour take part; the others are ignored
//! entirely (not only for geometry), so a flickering depth reading cannot add colour-only
//! features. Colours are clamped to [0, 1]. Beyond `max_features`, the strongest LoG responses
//! are kept. An observation with no usable feature is the *empty constellation*: it is treated
//! exactly like any other, and its aspect is the aspect with zero features. The empty aspect
//! explains an empty observation perfectly (likelihood 1) and pays the extra-feature penalty for
//! every observed feature; a non-empty aspect pays the missing-feature penalty for each of its
//! features when nothing is seen. So the empty aspect is created by the novelty rule like any
//! other (by the first empty observation), and at most once.
//!
//! # Colour
//! Colours are compared by chromaticity `c = (rgb + e/3) / (r + g + b + e)` and log brightness
//! `ln(r + g + b + e)`, `e = 0.01` (regularizes near-black colours):
//! `d_c^2 = |c_o - c_m|^2 / chroma_tol^2 + (ln b_o - ln b_m)^2 / brightness_tol^2`.
//! A uniform brightness change moves only the loose second term. A model and an observed feature
//! may correspond only if `d_c <= colour_gate`.
//!
//! # Generalized Hough transform
//! For aspect `s_i` with model features `M` and the observed features `O`:
//! 1. a *correspondence* `i->a` is a hypothesis that model feature `i` is observed feature `a`;
//!    only colour-gated correspondences exist. Every pair of correspondences `(i->a, j->b)`,
//!    `i != j`, `a != b`, whose normalized distance error `z = (d_ab - mean_ij) / sd_ij` lies
//!    within `distance_gate` is a vote of weight `exp(-z^2/2)`, accumulated on both
//!    correspondences (the Hough accumulator);
//! 2. from each of the `max_seeds` accumulator peaks an assignment grows greedily: the open
//!    correspondence with the most vote mass (accumulator plus consistency with the matches so
//!    far) is added, where "open" means both features unused and every pair it forms with the
//!    matches so far within the gate. Each model and observed feature is used at most once, and
//!    every matched pair is consistent;
//! 3. the assignment with the highest likelihood wins (the empty assignment is a candidate):
//!    `ln L_i = -(mean z^2 over matched pairs + mean d_c^2 over matched features) / 2
//!             + missing * ln(miss_penalty) + extra * ln(extra_penalty)`.
//!
//! Means rather than sums keep a perfect match at likelihood 1 and a well-calibrated match at
//! about `exp(-1/2)` whatever the constellation size; features that do not fit are gated out and
//! pay the missing and extra penalties instead.
//!
//! Cost per aspect of `m` features against `n` observed features: colour gating `O(m n)`,
//! voting `O(C^2)` over the `C <= m n` colour-compatible correspondences (the pair weight table
//! is kept for growth up to 1024 correspondences, 8 MiB, and recomputed beyond), and
//! `max_seeds` growths of `O(m C)` each. Measured by
//! `common/benches/aspects.rs` (30 observed features, 100 aspects, one core of a loaded shared
//! machine): about 0.75-1.7 ms per observation for aspects of 2-5 features in 5 colours
//! (3.2 M instructions; 10.6 M for the next two cases), 2.5-5 ms for aspects of 6-10 features or only 2 colours, and
//! about 0.4-0.6 s in the pathological case of 100 single-coloured 30-feature aspects
//! (`C = 900`). `max_features` bounds `n` and therefore the size of new aspects.
//!
//! # Belief and novelty
//! With a uniform prior, `P(s_i | z) = L_i / (sum_j L_j + L_novel)`, where the explicit novelty
//! hypothesis has likelihood `novelty_likelihood`. If every known aspect has `P(s_i | z) < beta`
//! (always so for an empty bank: the first observation is the first candidate) a new aspect is
//! created from the observation. The published belief [`Inference::probs`] is then recomputed
//! over the known aspects including the new one (which matches the observation perfectly),
//! without the novelty term: `L_i / sum_j L_j`. Without creation it is the same normalization
//! over the known aspects. If the novelty rule did not fire and the published posterior of one
//! aspect exceeds `refine_threshold` (> 0.5, so the winner is unique), that aspect's matched
//! colours and matched pair distances are refined with the observation.
//!
//! # Confirmation (beyond the paper)
//! A novel observation is a *sighting*. With `confirm_views = 1` (the paper's rule) it creates
//! the aspect at once. With `confirm_views = c > 1` (default 3) it is matched against the
//! pending [`Candidate`]s by the novelty rule applied to each candidate alone; the best fitting
//! one is refined and counts one more sighting, or a new candidate is recorded (at most
//! [`MAX_CANDIDATES`], the oldest forgotten). A candidate becomes an aspect at its `c`-th
//! sighting; until then the sighting is published as the belief over the known aspects (so a
//! known aspect plus a stray or minus a missed feature is that aspect) and refines nothing. The
//! first aspect of an empty bank is created at once. Why: no rule on a single view can tell a
//! flickering background blob on the turntable (face 1 plus a distractor) from a ball entering
//! the room's view (aspect {1, 2} plus ball 3), which have the same structure; only persistence
//! does. Real aspects are seen again and again, one-off combinations of noise are not: on the
//! turntable with distractors flickering independently every frame (`dwell = 1`), 300 random
//! actions gave 26-38 aspects (seeds 0-3) instead of 141, and the room keeps exactly its 6.
//!
//! # Calibration of the defaults
//! A perfect match has `L = 1`, a noisy but correct one `L = exp(-(mean z^2 + mean d_c^2) / 2)`.
//! With one aspect competing against novelty, an aspect is kept (not novel) when
//! `L >= L_novel * beta / (1 - beta)`: with `beta = 0.25` and `novelty_likelihood = 0.05`, when
//! `mean z^2 + mean d_c^2 <= 8.2`. A constellation with one feature more or less than a known
//! aspect scores at most `L = 0.005` (`extra_penalty`, `miss_penalty`), a posterior of at most
//! `0.005 / 0.055 < beta`: a feature entering or leaving the view is a new aspect (once
//! confirmed). Penalties at or above `L_novel * beta / (1 - beta)` would instead let such views
//! count as the known aspect, and merge the room's neighbouring aspects, which differ by one
//! ball.
//! Refinement only uses observations inside the gates, so the sample variance is slightly
//! truncated; `distance_var_floor` bounds it from below.
//!
//! # Ambiguity
//! Repeated colours and equal distances are resolved by the rest of the geometry: the assignment
//! must be consistent over all matched pairs. An observation that fits several aspects equally
//! well (for example a red-green pair that two known constellations share, with the rest of both
//! out of view) splits the belief evenly between them; the novelty rule then decides whether it is
//! a new aspect. Constellations that no colour and distance can tell apart (same colours, same
//! distances within noise) are one aspect (perceptual aliasing): the second one is recognized as
//! the first and never created.
//!
//! Everything is deterministic: fixed iteration orders, total orders for every sort, no hash
//! maps.

mod hough;
mod model;
mod observation;
mod params;
#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::msg::Feature;
pub use hough::Support;
use hough::{Scored, Scratch};
pub use model::{Aspect, ModelFeature, PairStats};
use observation::Observation;
pub use params::{AspectConfig, AspectError, AspectParams};

/// The result of scoring one observation against the bank, without changing it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scores {
    /// Per known aspect, its support.
    pub supports: Vec<Support>,
    /// `P(s_i | z)` with the novelty hypothesis in the normalization.
    pub posteriors: Vec<f64>,
    /// `P(novel | z)`; `posteriors` and `novelty` sum to 1.
    pub novelty: f64,
    /// `P(s_i | z)` over the known aspects only (sums to 1; empty for an empty bank).
    pub probs: Vec<f64>,
    /// Features of the observation that took part (finite depth and colour, capped).
    pub observed: usize,
}

impl Scores {
    /// Whether the novelty rule fires: every known aspect has `P(s_i | z) < beta`.
    pub fn is_novel(&self, beta: f64) -> bool {
        self.posteriors.iter().all(|&p| p < beta)
    }
}

/// The outcome of [`AspectBank::infer`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Inference {
    /// The published belief over the aspects known after this observation; sums to 1.
    pub probs: Vec<f64>,
    /// Index of the aspect created from this observation, if any.
    pub created: Option<usize>,
    /// Index of the aspect refined with this observation, if any.
    pub refined: Option<usize>,
    /// `P(s_i | z)` over the aspects known before this observation, with the novelty term: the
    /// quantities the novelty rule compared with `beta`.
    pub posteriors: Vec<f64>,
    /// `P(novel | z)` of the same normalization.
    pub novelty: f64,
    /// Whether the novelty rule fired but the bank was full (`max_aspects`).
    pub bank_full: bool,
    /// Per aspect of `probs`, its support (diagnostics: likelihoods and assignments).
    pub supports: Vec<Support>,
    /// Features of the observation that took part (finite depth and colour, capped).
    pub observed: usize,
}

/// The known aspects and the rules that score, create and refine them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "BankRaw")]
pub struct AspectBank {
    config: AspectConfig,
    aspects: Vec<Aspect>,
    /// Novel constellations seen fewer than `confirm_views` times, oldest first.
    #[serde(default)]
    candidates: Vec<Candidate>,
}

/// A novel constellation not yet confirmed as an aspect.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Its geometry, refined with every sighting.
    pub aspect: Aspect,
    /// Sightings so far.
    pub views: u32,
}

/// Most pending candidates kept; beyond, the oldest is forgotten.
pub const MAX_CANDIDATES: usize = 64;

/// The unchecked form an [`AspectBank`] is deserialized from.
#[derive(Deserialize)]
struct BankRaw {
    config: AspectConfig,
    aspects: Vec<Aspect>,
    #[serde(default)]
    candidates: Vec<Candidate>,
}

impl TryFrom<BankRaw> for AspectBank {
    type Error = AspectError;

    fn try_from(r: BankRaw) -> Result<Self, AspectError> {
        if r.aspects.len() > r.config.params.max_aspects {
            return Err(AspectError::Corrupt(format!(
                "{} aspects exceed max_aspects = {}",
                r.aspects.len(),
                r.config.params.max_aspects
            )));
        }
        if r.candidates.len() > MAX_CANDIDATES {
            return Err(AspectError::Corrupt(format!(
                "{} pending candidates exceed {MAX_CANDIDATES}",
                r.candidates.len()
            )));
        }
        Ok(AspectBank {
            config: r.config,
            aspects: r.aspects,
            candidates: r.candidates,
        })
    }
}

/// Normalizes log-likelihoods (log-sum-exp) into probabilities.
fn normalize(logs: &[f64]) -> Vec<f64> {
    let max = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return vec![1.0 / logs.len() as f64; logs.len()];
    }
    let w: Vec<f64> = logs.iter().map(|&l| crate::math::exp(l - max)).collect();
    let total: f64 = w.iter().sum();
    w.into_iter().map(|x| x / total).collect()
}

impl AspectBank {
    /// An empty bank.
    pub fn new(config: AspectConfig) -> Self {
        AspectBank {
            config,
            aspects: Vec::new(),
            candidates: Vec::new(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &AspectConfig {
        &self.config
    }

    /// Number of known aspects.
    pub fn len(&self) -> usize {
        self.aspects.len()
    }

    /// Whether no aspect is known yet.
    pub fn is_empty(&self) -> bool {
        self.aspects.is_empty()
    }

    /// The known aspects, in creation order (the index is the aspect's id).
    pub fn aspects(&self) -> &[Aspect] {
        &self.aspects
    }

    /// The novel constellations not yet confirmed, oldest first.
    pub fn candidates(&self) -> &[Candidate] {
        &self.candidates
    }

    /// Aspect `i`'s geometry for export (features with colours, pair means and variances), or
    /// `None` if there is no aspect `i`.
    pub fn geometry_json(&self, i: usize) -> Option<Value> {
        let floor = self.config.params.distance_var_floor;
        self.aspects.get(i).map(|a| a.geometry_json(floor))
    }

    fn score_all(&self, obs: &Observation) -> Vec<Scored> {
        let mut scratch = Scratch::default();
        self.aspects
            .iter()
            .map(|a| hough::score(a, obs, &self.config, &mut scratch))
            .collect()
    }

    fn scores_of(&self, scored: &[Scored], observed: usize) -> Scores {
        let mut logs: Vec<f64> = scored.iter().map(|s| s.support.log_likelihood).collect();
        let probs = if logs.is_empty() {
            Vec::new()
        } else {
            normalize(&logs)
        };
        logs.push(self.config.ln_novelty);
        let mut posteriors = normalize(&logs);
        let novelty = posteriors.pop().unwrap_or(1.0);
        Scores {
            supports: scored.iter().map(|s| s.support.clone()).collect(),
            posteriors,
            novelty,
            probs,
            observed,
        }
    }

    /// Scores an observation against every known aspect, without changing the bank.
    pub fn score(&self, features: &[Feature]) -> Scores {
        let obs = Observation::new(features, &self.config);
        let scored = self.score_all(&obs);
        self.scores_of(&scored, obs.len())
    }

    /// Records a sighting of a novel observation: the aspect to create now, if any. Without
    /// confirmation (or for the first aspect of an empty bank) that is the observation itself;
    /// otherwise the observation is one more sighting of the pending candidate it fits best (by
    /// the novelty rule applied to that candidate alone), or a new candidate, and a candidate
    /// becomes the aspect at its `confirm_views`-th sighting.
    fn sighting(&mut self, obs: &Observation) -> Option<Aspect> {
        let confirm = self.config.params.confirm_views;
        if confirm <= 1 || self.aspects.is_empty() {
            return Some(Aspect::from_observation(obs));
        }
        let beta = self.config.params.beta;
        let ln_novel = self.config.ln_novelty;
        let mut scratch = Scratch::default();
        let mut best: Option<(usize, Scored)> = None;
        for (i, c) in self.candidates.iter().enumerate() {
            let s = hough::score(&c.aspect, obs, &self.config, &mut scratch);
            let fits = normalize(&[s.support.log_likelihood, ln_novel])[0] >= beta;
            if fits
                && best
                    .as_ref()
                    .is_none_or(|(_, b)| s.support.log_likelihood > b.support.log_likelihood)
            {
                best = Some((i, s));
            }
        }
        let Some((i, s)) = best else {
            if self.candidates.len() >= MAX_CANDIDATES {
                self.candidates.remove(0);
            }
            self.candidates.push(Candidate {
                aspect: Aspect::from_observation(obs),
                views: 1,
            });
            return None;
        };
        let c = &mut self.candidates[i];
        c.aspect.refine(obs, &s.local);
        c.views += 1;
        (c.views >= confirm).then(|| self.candidates.remove(i).aspect)
    }

    /// Infers the belief over aspects for one frame's features, creating an aspect when the
    /// novelty rule fires and refining a clear winner otherwise (see the module documentation).
    pub fn infer(&mut self, features: &[Feature]) -> Inference {
        let obs = Observation::new(features, &self.config);
        let mut scored = self.score_all(&obs);
        let scores = self.scores_of(&scored, obs.len());
        let novel = scores.is_novel(self.config.params.beta);
        let bank_full = novel && self.aspects.len() >= self.config.params.max_aspects;
        let mut created = None;
        let mut refined = None;
        if novel
            && !bank_full
            && let Some(aspect) = self.sighting(&obs)
        {
            scored.push(hough::score(
                &aspect,
                &obs,
                &self.config,
                &mut Scratch::default(),
            ));
            self.aspects.push(aspect);
            created = Some(self.aspects.len() - 1);
        }
        let logs: Vec<f64> = scored.iter().map(|s| s.support.log_likelihood).collect();
        let probs = normalize(&logs);
        if !novel {
            let winner = (0..probs.len()).find(|&i| probs[i] > self.config.params.refine_threshold);
            if let Some(i) = winner {
                self.aspects[i].refine(&obs, &scored[i].local);
                refined = Some(i);
            }
        }
        Inference {
            probs,
            created,
            refined,
            posteriors: scores.posteriors,
            novelty: scores.novelty,
            bank_full,
            supports: scored.into_iter().map(|s| s.support).collect(),
            observed: obs.len(),
        }
    }
}
