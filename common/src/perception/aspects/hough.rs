//! Generalized Hough scoring of one aspect against one observation: pair votes into a
//! correspondence accumulator, consistent assignments grown from its peaks, and the support
//! (log-likelihood) of the best one.

use serde::Serialize;

use super::model::Aspect;
use super::observation::{Colour, Observation};
use super::params::AspectConfig;

/// How well one aspect is supported by one observation: the best consistent assignment found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Support {
    /// Natural log of the likelihood `P(z | s_i)` up to a constant shared by all hypotheses;
    /// 0 for a perfect match.
    pub log_likelihood: f64,
    /// Model features matched to observed features.
    pub matched: usize,
    /// Model features the observation does not show.
    pub missing: usize,
    /// Observed features (with depth) the aspect does not explain.
    pub extra: usize,
    /// Mean squared normalized distance error over matched pairs (0 with fewer than two matches).
    pub mean_distance_z2: f64,
    /// Mean squared normalized colour distance over matched features (0 without matches).
    pub mean_colour_d2: f64,
    /// Per model feature, the index in the input feature slice it was matched to.
    pub assignment: Vec<Option<usize>>,
}

/// A support together with its assignment in observation-local indices (for refinement).
#[derive(Clone, Debug)]
pub(crate) struct Scored {
    pub support: Support,
    pub local: Vec<Option<usize>>,
}

/// The evaluation of an assignment.
struct Eval {
    log_likelihood: f64,
    matched: usize,
    mean_z2: f64,
    mean_c2: f64,
}

/// The aspect's per-call view: model colours, and pair means and reciprocal floored variances
/// as full symmetric `m x m` tables (no index arithmetic in the voting loop).
struct ModelView {
    m: usize,
    colour: Vec<Colour>,
    mean: Vec<f64>,
    inv_var: Vec<f64>,
}

impl ModelView {
    fn new(aspect: &Aspect, config: &AspectConfig) -> ModelView {
        let m = aspect.len();
        let colour = aspect
            .features()
            .iter()
            .map(|f| Colour::of(f.rgb()))
            .collect();
        let mut mean = vec![0.0; m * m];
        let mut inv_var = vec![0.0; m * m];
        let floor = config.params.distance_var_floor;
        for i in 0..m {
            for j in i + 1..m {
                // Pairs exist for every i < j of a validated aspect.
                if let Some(p) = aspect.pair(i, j) {
                    let w = 1.0 / p.variance(floor);
                    mean[i * m + j] = p.mean();
                    mean[j * m + i] = p.mean();
                    inv_var[i * m + j] = w;
                    inv_var[j * m + i] = w;
                }
            }
        }
        ModelView {
            m,
            colour,
            mean,
            inv_var,
        }
    }

    /// Squared normalized error of observed distance `d` for model pair `(i, j)`, `i != j`.
    fn z2(&self, i: usize, j: usize, d: f64) -> f64 {
        let k = i * self.m + j;
        (d - self.mean[k]).powi(2) * self.inv_var[k]
    }
}

/// Marks a pair of correspondences that cannot both hold.
const INCONSISTENT: f64 = -1.0;

/// Most cells whose pair weight table is kept (8 MiB); beyond, growth recomputes weights.
const TABLE_CELLS: usize = 1024;

/// A colour-compatible correspondence hypothesis: model feature `i` is observed feature `a`.
#[derive(Clone, Copy, Debug)]
struct Cell {
    i: usize,
    a: usize,
    /// Squared normalized colour distance of the two.
    c2: f64,
}

/// Scores `aspect` against `obs`.
///
/// 1. Colour gate: model feature `i` and observed feature `a` may correspond (a *cell*) when
///    their colour distance is within `colour_gate`.
/// 2. Voting: every pair of cells `(i->a, j->b)`, `i != j`, `a != b`, whose normalized distance
///    error `z` (of `d_ab` against model pair `(i, j)`) is within `distance_gate` is a vote of
///    weight `exp(-z^2 / 2)` for both; the table of these pair weights is kept.
/// 3. Peaks: from each of the `max_seeds` cells with the most votes, an assignment grows
///    greedily, adding the open cell with the most vote mass (consistency with the assignment
///    so far plus its accumulator); a cell is open while its model and observed features are
///    unused and it is consistent with every match so far.
/// 4. The best assignment by log-likelihood wins; the empty assignment is always a candidate.
///
/// Steps 3-4 are a bounded search, not an exhaustive one: on a test corpus of 20000 scene-like
/// instances it finds the exhaustive best in all but one (log-likelihood 0.12 below it).
pub(crate) fn score(
    aspect: &Aspect,
    obs: &Observation,
    config: &AspectConfig,
    scratch: &mut Scratch,
) -> Scored {
    score_with_table_limit(aspect, obs, config, scratch, TABLE_CELLS)
}

/// [`score`], keeping the pair weight table only up to `table_cells` cells.
pub(crate) fn score_with_table_limit(
    aspect: &Aspect,
    obs: &Observation,
    config: &AspectConfig,
    scratch: &mut Scratch,
    table_cells: usize,
) -> Scored {
    let view = ModelView::new(aspect, config);
    let (m, n) = (view.m, obs.len());
    let gate2 = config.distance_gate2;
    let Scratch {
        cells,
        weight,
        acc,
        rank,
        grower,
    } = scratch;

    // Colour gate, cells in (i, a) order.
    cells.clear();
    for i in 0..m {
        for a in 0..n {
            let c2 = view.colour[i].d2(&obs.colour[a], config);
            if c2 <= config.colour_gate2 {
                cells.push(Cell { i, a, c2 });
            }
        }
    }
    let nc = cells.len();

    // Hough voting: the accumulator, and the pair weight table unless it would be too large.
    let table = nc <= table_cells;
    weight.clear();
    if table {
        weight.resize(nc * nc, INCONSISTENT);
    }
    acc.clear();
    acc.resize(nc, 0.0);
    // Cells are sorted by model feature: start each row at the next model feature's block.
    let mut block_end = 0;
    for (c, x) in cells.iter().enumerate() {
        if block_end <= c {
            block_end = c + cells[c..].iter().take_while(|y| y.i == x.i).count();
        }
        for (d, y) in cells.iter().enumerate().skip(block_end) {
            if x.a == y.a {
                continue;
            }
            let z2 = view.z2(x.i, y.i, obs.dist(x.a, y.a));
            if z2 <= gate2 {
                let w = crate::math::exp(-0.5 * z2);
                if table {
                    weight[c * nc + d] = w;
                    weight[d * nc + c] = w;
                }
                acc[c] += w;
                acc[d] += w;
            }
        }
    }

    // Cells strongest first, in a fixed total order: seeds, and the tie-break of growth.
    rank.clear();
    rank.extend(0..nc);
    rank.sort_unstable_by(|&c, &d| {
        acc[d]
            .total_cmp(&acc[c])
            .then(cells[c].c2.total_cmp(&cells[d].c2))
            .then((cells[c].i, cells[c].a).cmp(&(cells[d].i, cells[d].a)))
    });

    // The empty assignment, then the growths from the seeds.
    let mut best_cells: Vec<Option<usize>> = vec![None; m];
    let mut best = evaluate(&best_cells, &view, obs, cells, config);
    let mut current: Vec<Option<usize>> = Vec::with_capacity(m);
    let space = Space {
        view: &view,
        obs,
        cells,
        weight: table.then_some(&weight[..]),
        acc,
        rank,
        gate2,
    };
    for &seed in rank.iter().take(config.params.max_seeds) {
        grower.grow(seed, &space, &mut current);
        let cand = evaluate(&current, &view, obs, cells, config);
        if cand.log_likelihood > best.log_likelihood {
            best = cand;
            best_cells.clone_from(&current);
        }
    }

    let local: Vec<Option<usize>> = best_cells.iter().map(|c| c.map(|c| cells[c].a)).collect();
    let support = Support {
        log_likelihood: best.log_likelihood,
        matched: best.matched,
        missing: m - best.matched,
        extra: n - best.matched,
        mean_distance_z2: best.mean_z2,
        mean_colour_d2: best.mean_c2,
        assignment: local.iter().map(|a| a.map(|a| obs.source(a))).collect(),
    };
    Scored { support, local }
}

/// The correspondence space of one aspect and one observation, with its Hough votes.
struct Space<'a> {
    view: &'a ModelView,
    obs: &'a Observation,
    cells: &'a [Cell],
    /// Pair weights `weight[c * cells + d]`, [`INCONSISTENT`] where `c` and `d` exclude each
    /// other; `None` when there are more than [`TABLE_CELLS`] cells.
    weight: Option<&'a [f64]>,
    /// Hough accumulator per cell.
    acc: &'a [f64],
    /// Cells strongest first.
    rank: &'a [usize],
    gate2: f64,
}

impl Space<'_> {
    /// The pair weight of cells `c` and `d`, recomputed when no table is kept.
    fn pair_weight(&self, c: usize, d: usize) -> f64 {
        let (x, y) = (&self.cells[c], &self.cells[d]);
        if x.i == y.i || x.a == y.a {
            return INCONSISTENT;
        }
        let z2 = self.view.z2(x.i, y.i, self.obs.dist(x.a, y.a));
        if z2 <= self.gate2 {
            crate::math::exp(-0.5 * z2)
        } else {
            INCONSISTENT
        }
    }
}

/// Buffers reused across the aspects scored against one observation.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    cells: Vec<Cell>,
    weight: Vec<f64>,
    acc: Vec<f64>,
    rank: Vec<usize>,
    grower: Grower,
}

/// Scratch state of greedy assignment growth.
#[derive(Debug, Default)]
struct Grower {
    /// Consistency mass of each open cell with the assignment so far.
    cons: Vec<f64>,
    /// Whether a cell is still open (both features unused, consistent with every match).
    open: Vec<bool>,
}

impl Grower {
    /// Grows an assignment from cell `seed` into `of_model`: the matched cell of each model
    /// feature.
    fn grow(&mut self, seed: usize, space: &Space, of_model: &mut Vec<Option<usize>>) {
        let nc = space.cells.len();
        self.cons.clear();
        self.cons.resize(nc, 0.0);
        self.open.clear();
        self.open.resize(nc, true);
        of_model.clear();
        of_model.resize(space.view.m, None);
        let mut next = Some(seed);
        while let Some(c) = next {
            of_model[space.cells[c].i] = Some(c);
            self.open[c] = false;
            for d in 0..nc {
                if !self.open[d] {
                    continue;
                }
                let w = match space.weight {
                    Some(table) => table[c * nc + d],
                    None => space.pair_weight(c, d),
                };
                if w < 0.0 {
                    self.open[d] = false;
                } else {
                    self.cons[d] += w;
                }
            }
            // The open cell with the most vote mass; ties by rank.
            next = None;
            let mut best = f64::NEG_INFINITY;
            for &d in space.rank {
                if self.open[d] && self.cons[d] + space.acc[d] > best {
                    best = self.cons[d] + space.acc[d];
                    next = Some(d);
                }
            }
        }
    }
}

/// Log-likelihood of an assignment given as the matched cell of each model feature (see the
/// module documentation for the model).
fn evaluate(
    cell_of_model: &[Option<usize>],
    view: &ModelView,
    obs: &Observation,
    cells: &[Cell],
    config: &AspectConfig,
) -> Eval {
    let (m, n) = (view.m, obs.len());
    let mut matched = 0;
    let mut sum_c2 = 0.0;
    let mut sum_z2 = 0.0;
    let mut pairs = 0usize;
    for (i, c) in cell_of_model.iter().enumerate() {
        let Some(c) = *c else { continue };
        let a = cells[c].a;
        matched += 1;
        sum_c2 += cells[c].c2;
        for (j, d) in cell_of_model.iter().enumerate().skip(i + 1) {
            if let Some(d) = *d {
                sum_z2 += view.z2(i, j, obs.dist(a, cells[d].a));
                pairs += 1;
            }
        }
    }
    let mean_z2 = if pairs > 0 {
        sum_z2 / pairs as f64
    } else {
        0.0
    };
    let mean_c2 = if matched > 0 {
        sum_c2 / matched as f64
    } else {
        0.0
    };
    let log_likelihood = -0.5 * (mean_z2 + mean_c2)
        + (m - matched) as f64 * config.ln_miss
        + (n - matched) as f64 * config.ln_extra;
    Eval {
        log_likelihood,
        matched,
        mean_z2,
        mean_c2,
    }
}
