//! The aspect model: model features with running-mean colours and Welford statistics of every
//! pairwise 3D distance.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::observation::Observation;
use super::params::AspectError;

/// Welford running mean and variance of one pairwise distance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairStats {
    n: u64,
    mean: f64,
    m2: f64,
}

impl PairStats {
    fn new(x: f64) -> Self {
        PairStats {
            n: 1,
            mean: x,
            m2: 0.0,
        }
    }

    fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }

    /// Observations of this distance so far.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// Mean distance (m).
    pub fn mean(&self) -> f64 {
        self.mean
    }

    /// Unbiased sample variance (m^2); 0 with fewer than two observations.
    pub fn sample_variance(&self) -> f64 {
        if self.n >= 2 {
            self.m2 / (self.n - 1) as f64
        } else {
            0.0
        }
    }

    /// The variance scoring uses: the sample variance, at least `floor`.
    pub fn variance(&self, floor: f64) -> f64 {
        self.sample_variance().max(floor)
    }
}

/// One feature of an aspect: its colour as a running mean of the matched observations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelFeature {
    n: u64,
    rgb: [f64; 3],
}

impl ModelFeature {
    /// Mean colour of the matched observations, channels in [0, 1].
    pub fn rgb(&self) -> [f64; 3] {
        self.rgb
    }

    /// Observations averaged into the colour.
    pub fn count(&self) -> u64 {
        self.n
    }

    fn push(&mut self, rgb: [f64; 3]) {
        self.n += 1;
        let n = self.n as f64;
        for (m, x) in self.rgb.iter_mut().zip(rgb) {
            *m += (x - *m) / n;
        }
    }
}

/// Index of pair `(i, j)`, `i < j`, in the upper-triangle table of an aspect of `m` features.
fn tri(m: usize, i: usize, j: usize) -> usize {
    debug_assert!(i < j && j < m);
    i * (2 * m - i - 1) / 2 + (j - i - 1)
}

/// An aspect: model features with rigid geometry (pairwise-distance statistics).
///
/// The empty aspect (no features) stands for observations without any feature with depth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "AspectRaw")]
pub struct Aspect {
    features: Vec<ModelFeature>,
    /// Upper triangle of the pair table, row by row (see [`tri`]).
    pairs: Vec<PairStats>,
    /// Observations this aspect was created from or refined with.
    observations: u64,
}

/// The unchecked form an [`Aspect`] is deserialized from.
#[derive(Deserialize)]
struct AspectRaw {
    features: Vec<ModelFeature>,
    pairs: Vec<PairStats>,
    observations: u64,
}

impl TryFrom<AspectRaw> for Aspect {
    type Error = AspectError;

    fn try_from(r: AspectRaw) -> Result<Self, AspectError> {
        let m = r.features.len();
        let want = m * m.saturating_sub(1) / 2;
        if r.pairs.len() != want {
            return Err(AspectError::Corrupt(format!(
                "{m} features need {want} pairs, found {}",
                r.pairs.len()
            )));
        }
        let colours_ok = r.features.iter().all(|f| {
            f.n >= 1
                && f.rgb
                    .iter()
                    .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
        });
        if !colours_ok {
            return Err(AspectError::Corrupt(
                "a feature colour is outside [0, 1] or has no observation".into(),
            ));
        }
        let pairs_ok = r
            .pairs
            .iter()
            .all(|p| p.n >= 1 && p.mean.is_finite() && p.m2.is_finite() && p.m2 >= 0.0);
        if !pairs_ok {
            return Err(AspectError::Corrupt(
                "a pair has no observation, or a non-finite or negative statistic".into(),
            ));
        }
        Ok(Aspect {
            features: r.features,
            pairs: r.pairs,
            observations: r.observations,
        })
    }
}

impl Aspect {
    /// The aspect an observation defines: its features, and every pair at its observed distance.
    pub(crate) fn from_observation(obs: &Observation) -> Aspect {
        let n = obs.len();
        let features = (0..n)
            .map(|a| ModelFeature {
                n: 1,
                rgb: obs.rgb(a),
            })
            .collect();
        let mut pairs = Vec::with_capacity(n * n.saturating_sub(1) / 2);
        for a in 0..n {
            for b in a + 1..n {
                pairs.push(PairStats::new(obs.dist(a, b)));
            }
        }
        Aspect {
            features,
            pairs,
            observations: 1,
        }
    }

    /// Refines colours and distances with an observation; `assignment[i]` is the observed
    /// feature (index into `obs`) matched to model feature `i`. Only matched features and pairs
    /// whose both ends are matched change.
    pub(crate) fn refine(&mut self, obs: &Observation, assignment: &[Option<usize>]) {
        let m = self.features.len();
        for (i, a) in assignment.iter().enumerate() {
            if let Some(a) = *a {
                self.features[i].push(obs.rgb(a));
            }
        }
        for i in 0..m {
            for j in i + 1..m {
                if let (Some(a), Some(b)) = (assignment[i], assignment[j]) {
                    self.pairs[tri(m, i, j)].push(obs.dist(a, b));
                }
            }
        }
        self.observations += 1;
    }

    /// Number of model features.
    pub fn len(&self) -> usize {
        self.features.len()
    }

    /// Whether this is the empty aspect.
    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }

    /// The model features.
    pub fn features(&self) -> &[ModelFeature] {
        &self.features
    }

    /// Statistics of the distance between model features `i` and `j` (in either order).
    pub fn pair(&self, i: usize, j: usize) -> Option<&PairStats> {
        let m = self.features.len();
        let (i, j) = if i < j { (i, j) } else { (j, i) };
        (i != j && j < m).then(|| &self.pairs[tri(m, i, j)])
    }

    /// Observations this aspect was created from or refined with.
    pub fn observations(&self) -> u64 {
        self.observations
    }

    /// The geometry for export: features with colours, and per pair the mean distance, the
    /// variance scoring uses (floored at `var_floor`), the sample variance and the count.
    pub fn geometry_json(&self, var_floor: f64) -> Value {
        let m = self.features.len();
        let features: Vec<Value> = self
            .features
            .iter()
            .enumerate()
            .map(|(i, f)| json!({ "index": i, "rgb": f.rgb, "count": f.n }))
            .collect();
        let mut pairs = Vec::with_capacity(self.pairs.len());
        for i in 0..m {
            for j in i + 1..m {
                let p = &self.pairs[tri(m, i, j)];
                pairs.push(json!({
                    "a": i,
                    "b": j,
                    "mean": p.mean,
                    "variance": p.variance(var_floor),
                    "sample_variance": p.sample_variance(),
                    "count": p.n,
                }));
            }
        }
        json!({ "observations": self.observations, "features": features, "pairs": pairs })
    }
}
