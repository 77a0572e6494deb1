//! The fast detector: an approximate response cube on a Gaussian pyramid proposes candidates,
//! and exact full-resolution responses, evaluated only around the candidates, decide.
//!
//! # Approximate stage (`f32`)
//! Level 0 is the image; level `l + 1` is level `l` blurred and decimated by two, its pixel `u`
//! centred on full-resolution position `2^l u + (2^l - 1) / 2`, so that the `reflect` borders
//! of every level fall on the image's. Every decimated level carries a Gaussian blur of `BETA`
//! of its own pixels, which keeps aliasing below 1% at its Nyquist frequency. Sigma `s` goes to
//! the coarsest level `l` where `s / 2^l >= SIGMA_EFF_MIN` (and the level is at least
//! `MIN_LEVEL_SIZE` pixels on each side). On level 0 the response uses the exact separable
//! kernels (in `f32`); on coarser levels it is `-(s / 2^l)^2 * lap9(G_t * level)` with
//! `t^2 = (s / 2^l)^2 - BETA^2 - 1/6`: the isotropic 9-point Laplacian equals the true one
//! after a Gaussian blur of variance 1/6 (to second order), so the blur is reduced by that much.
//! Measured against the exact cube, the approximate values are within about 3% of the plane's
//! largest value (a test checks 5%).
//!
//! Candidates are the spatial 3x3 maxima of each approximate sigma above
//! `(1 - THRESHOLD_MARGIN) * threshold` whose quadratically interpolated peak is at least
//! `1 - SCALE_MARGIN` times the neighbouring sigmas' values (bilinear, the largest over the
//! full-resolution 3x3 around the interpolated position). On the decimated levels a pixel that
//! a neighbour exceeds by at most `RIDGE_TOLERANCE` of its value counts as a maximum too (along
//! ridges the approximation reorders nearly equal values). Interpolation at a level's border uses the
//! level's `reflect` mirror. Where an image side is not a multiple of `2^l` pixels, level `l`
//! stops short of it and its values there are unreliable: its last pixels on that side need
//! only `EDGE_THRESHOLD` times the threshold, skip the scale test, and climb from the image's
//! edge too.
//!
//! # Exact stage (`f64`)
//! Exact responses come from an [`ExactCache`] per 64-pixel cell of candidates, computed only
//! where asked, with the reference's arithmetic (so they are bit-identical to the reference
//! cube). Level-1 candidates look for exact local maxima among all the full-resolution pixels
//! of their level pixel and the one-pixel ring around it (and climb from the largest one if it
//! is not a maximum; near-maxima look inside their level pixel only); others climb from their
//! interpolated position to a local maximum. A maximum is a peak if it passes the
//! threshold and the border rule and no exact value of the neighbouring sigmas in its 3x3
//! window is larger: precisely the reference's test. Plateaus of equal values contribute all
//! their maxima. Every peak found is therefore a peak of the reference cube.
//!
//! Sigmas are processed from the largest down. A peak that a blob of larger sigma surviving
//! pruning overlaps by more than `overlap` is dropped in the end whatever else is found (only
//! larger or equal sigmas can drop a blob, and a dropped blob drops nothing), so it is not
//! confirmed, and candidates well inside such a blob are not followed: this skips most of the
//! maxima along the edges of bright discs (balls), which lie inside the disc's own blob.
//!
//! What holds (tested): on a fixed corpus of 400 random scenes of Gaussian blobs and discs with
//! noise (sizes 96..220 x 96..180, min_sigma 1, 2 or 3), recall and precision against the
//! reference are at least 0.999 (measured: every scene equal, 2476 blobs; also 1200 of 1200 in
//! a longer run); on rendered balls and on scenes of long straight edges (292 blobs) the output
//! equals the reference's. This is measured, not proved: a ridge on which the approximation
//! errs by more than `RIDGE_TOLERANCE`, or a maximum that no candidate's climb reaches, is
//! missed (the blobs that a missed one would have pruned then appear as extras).

use super::exact::{ExactCache, ScaleKernels};
use super::filters::{
    decimate, decimation_half, gaussian_half, horizontal, laplacian9, log_pair, vertical,
};
use super::gray::GrayF32;
use super::prune::{Survivors, blob_overlap};
use super::{Blob, LogSpec, Peak, any_in_run, finish, in_excluded_border};
use rayon::prelude::*;
use std::collections::{BTreeMap, HashSet};

/// Blur of every decimated level, in its own pixels.
const BETA: f64 = 1.0;
/// A sigma is computed on the coarsest level where it spans at least this many level pixels.
const SIGMA_EFF_MIN: f64 = 1.5;
/// Levels narrower or lower than this are not used.
const MIN_LEVEL_SIZE: usize = 16;
/// Blur variance credited to the 9-point Laplacian.
const LAPLACIAN_VARIANCE: f64 = 1.0 / 6.0;
/// Approximate-stage kernels are truncated at this many sigmas.
const TRUNCATE: f64 = 3.0;
/// Candidates need an approximate value above `(1 - THRESHOLD_MARGIN) * threshold`.
const THRESHOLD_MARGIN: f64 = 0.25;
/// Candidates need an approximate peak of at least `1 - margin` times their scale neighbours;
/// `SCALE_MARGIN[l]` is the margin on level `l` (the last entry for coarser levels), from the
/// smallest ratios measured for true peaks (0.97 on level 0, 0.90 on level 1, 0.96 beyond).
const SCALE_MARGIN: [f64; 4] = [0.1, 0.15, 0.15, 0.1];
/// Side of the square cells (pixels) whose candidates share one cache of exact values.
const GROUP_CELL: usize = 64;
/// Most pixels of a plateau of equal responses explored around one maximum.
const PLATEAU_LIMIT: usize = 256;
/// Candidates on levels `1..=BLOCK_MAX_LEVEL` look for maxima among all the full-resolution
/// pixels of their level pixel and the one-pixel ring around them.
const BLOCK_MAX_LEVEL: usize = 1;
/// The block (level pixel and ring) and its border fit the fixed window of
/// [`BlobDetector::verify`].
const _: () = assert!((1 << BLOCK_MAX_LEVEL) + 4 <= 6);
/// Images of up to this many pixels keep their pyramid and scratch planes for the next one.
const KEEP_BUFFERS_MAX: usize = 4 << 20;
/// Per-thread row buffers and bookkeeping, in bytes per image column (generous).
const ROW_BYTES_SLACK: u64 = 4096;
/// Candidates on a side the level does not reach (see [`BlobDetector::candidates`]) need an
/// approximate value above `EDGE_THRESHOLD` times the threshold.
const EDGE_THRESHOLD: f64 = 0.5;
/// A pixel of a decimated level is a local maximum of the approximate response if no neighbour
/// exceeds it by more than this fraction of its value (the default of
/// [`BlobDetector::with_ridge_tolerance`]). On the decimated levels the approximation's error
/// (about 3% of the plane's peak values) reorders the nearly equal values along ridges, and an
/// exact maximum can lie under a level pixel that is not quite the largest (measured on the
/// random corpus: up to 2.9% below a neighbour, on level 1; on coarser levels along straight
/// edges). Level 0 uses the exact kernels and strict maxima. Costs about 30-50% more time on
/// rendered ball frames with the pipeline's parameters, where ball edges are ridges.
pub const RIDGE_TOLERANCE: f64 = 0.03;
/// Longest hill climb from a candidate (each step strictly increases the response).
const MAX_CLIMB: usize = 64;

/// How one sigma's approximate response is computed on its level.
#[derive(Clone, Debug)]
enum Method {
    /// Blur with these kernel halves, then the 9-point Laplacian times `factor`.
    Blur { taps: Vec<f32>, factor: f32 },
    /// Separable Gaussian and second-derivative kernel halves, times `factor`.
    Exact {
        k0: Vec<f32>,
        k2: Vec<f32>,
        factor: f32,
    },
}

#[derive(Clone, Debug)]
struct ScalePlan {
    level: usize,
    method: Method,
}

/// Everything that depends on the image size.
#[derive(Clone, Debug)]
struct Plan {
    width: usize,
    height: usize,
    /// Sizes of levels `0..=L`.
    sizes: Vec<(usize, usize)>,
    /// `decim[l]`: decimation halves from level `l` to `l + 1`.
    decim: Vec<Vec<f32>>,
    scales: Vec<ScalePlan>,
}

impl Plan {
    fn new(spec: &LogSpec, width: usize, height: usize) -> Self {
        let mut sizes = vec![(width, height)];
        while let Some(&(w, h)) = sizes.last() {
            if w / 2 < MIN_LEVEL_SIZE || h / 2 < MIN_LEVEL_SIZE {
                break;
            }
            sizes.push((w / 2, h / 2));
        }
        let max_level = sizes.len() - 1;
        let scales: Vec<ScalePlan> = spec
            .sigmas()
            .iter()
            .map(|&s| {
                let mut level = 0;
                while level < max_level && s / f64::from(1u32 << (level + 1)) >= SIGMA_EFF_MIN {
                    level += 1;
                }
                let eff = s / f64::from(1u32 << level);
                let factor = -(eff * eff) as f32;
                let method = if level == 0 {
                    let k = ScaleKernels::new(s);
                    Method::Exact {
                        k0: k.k0.iter().map(|&v| v as f32).collect(),
                        k2: k.k2.iter().map(|&v| v as f32).collect(),
                        factor,
                    }
                } else {
                    // eff >= SIGMA_EFF_MIN keeps the blur above 1 level pixel.
                    let t2 = eff * eff - BETA * BETA - LAPLACIAN_VARIANCE;
                    Method::Blur {
                        taps: gaussian_half(t2.sqrt(), TRUNCATE),
                        factor,
                    }
                };
                ScalePlan { level, method }
            })
            .collect();
        let levels_used = scales.iter().map(|p| p.level).max().unwrap_or(0);
        sizes.truncate(levels_used + 1);
        let decim = (0..levels_used)
            .map(|l| {
                // Level 0 is unblurred: reach 2 BETA level-0 pixels; later levels add blur to go
                // from BETA to 2 BETA of their own pixels.
                let sigma = if l == 0 {
                    2.0 * BETA
                } else {
                    BETA * 3f64.sqrt()
                };
                decimation_half(sigma, TRUNCATE)
            })
            .collect();
        Plan {
            width,
            height,
            sizes,
            decim,
            scales,
        }
    }
}

impl Plan {
    /// Values of the two scratch planes of the blurred levels.
    fn tmp_sizes(&self) -> (usize, usize) {
        let blur = self
            .scales
            .iter()
            .filter(|s| matches!(s.method, Method::Blur { .. }))
            .map(|s| self.sizes[s.level].0 * self.sizes[s.level].1)
            .max()
            .unwrap_or(0);
        (blur, blur)
    }

    /// Bytes the detector's planes take for this image size: pyramid levels, one response
    /// plane per sigma on its level, and the scratch planes.
    fn plane_bytes(&self) -> u64 {
        let levels: usize = self.sizes[1..].iter().map(|&(w, h)| w * h).sum();
        let planes: usize = self
            .scales
            .iter()
            .map(|s| self.sizes[s.level].0 * self.sizes[s.level].1)
            .sum();
        let (t0, t1) = self.tmp_sizes();
        4 * (levels + planes + t0 + t1) as u64
    }
}

/// A proposal: a sigma index and a full-resolution pixel to start climbing from.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    scale: usize,
    /// On fine levels, the full-resolution pixels `x0..x1, y0..y1` of the candidate's level
    /// pixel, all of which start a climb.
    block: Option<(usize, usize, usize, usize)>,
    /// Not a strict maximum of its level, only within `RIDGE_TOLERANCE` of one: only the
    /// maxima inside its block count (no ring, no climb).
    near: bool,
    x: usize,
    y: usize,
}

/// Reusable multi-scale LoG blob detector; keeps its pyramid and scratch buffers across frames
/// (they are resized when the image size changes).
///
/// Output: see the [module documentation](super): decreasing response, then `y`, `x`, sigma.
/// Results are deterministic and independent of the number of threads.
#[derive(Clone, Debug)]
pub struct BlobDetector {
    spec: LogSpec,
    exact: Vec<ScaleKernels>,
    plan: Option<Plan>,
    /// Levels `1..=L` (index 0 unused: level 0 is the image).
    levels: Vec<Vec<f32>>,
    /// Approximate responses, one plane per sigma, on the sigma's level.
    responses: Vec<Vec<f32>>,
    tmp: [Vec<f32>; 2],
    /// See [`RIDGE_TOLERANCE`].
    ridge_tolerance: f64,
}

impl BlobDetector {
    /// A detector for `spec`.
    pub fn new(spec: LogSpec) -> Self {
        let exact = spec
            .sigmas()
            .iter()
            .map(|&s| ScaleKernels::new(s))
            .collect();
        let n = spec.sigmas().len();
        BlobDetector {
            spec,
            exact,
            plan: None,
            levels: Vec::new(),
            responses: vec![Vec::new(); n],
            tmp: Default::default(),
            ridge_tolerance: RIDGE_TOLERANCE,
        }
    }

    /// The detector with candidates on decimated levels taken within `tolerance` (a fraction,
    /// clamped to [0, 0.5]) of a strict maximum; 0 takes strict maxima only: faster, and on
    /// random scenes with ridges it misses about 0.35% of the reference's blobs (none on
    /// rendered balls and markers, tested).
    pub fn with_ridge_tolerance(mut self, tolerance: f64) -> Self {
        self.ridge_tolerance = if tolerance.is_finite() {
            tolerance.clamp(0.0, 0.5)
        } else {
            RIDGE_TOLERANCE
        };
        self
    }

    /// The spec this detector was built with.
    pub fn spec(&self) -> &LogSpec {
        &self.spec
    }

    /// An upper estimate of the memory (bytes) that detecting blobs in a `width x height`
    /// image takes, besides the image itself: the planes, plus per-thread rows and the exact
    /// stage's caches.
    pub fn memory_bytes(spec: &LogSpec, width: u32, height: u32) -> u64 {
        let plan = Plan::new(spec, width.max(1) as usize, height.max(1) as usize);
        let pixels = u64::from(width) * u64::from(height);
        // The exact stage's caches and lists, measured at up to 3 bytes per pixel on dense
        // scenes (a tiled Hubble deep field), counted as 4.
        plan.plane_bytes() + 4 * pixels + ROW_BYTES_SLACK * u64::from(width)
    }

    /// The blobs of `img`, in the documented order.
    pub fn detect(&mut self, img: &GrayF32) -> Vec<Blob> {
        let peaks = self.peaks(img);
        finish(&self.spec, peaks)
    }

    /// The exact peaks of the response cube found via the approximate stage, before pruning
    /// (unordered, possibly with duplicates).
    pub(crate) fn peaks(&mut self, img: &GrayF32) -> Vec<Peak> {
        let (w, h) = (img.width() as usize, img.height() as usize);
        if self
            .plan
            .as_ref()
            .is_none_or(|p| p.width != w || p.height != h)
        {
            self.plan = Some(Plan::new(&self.spec, w, h));
        }
        let Some(plan) = self.plan.take() else {
            return Vec::new();
        };
        self.approximate(&plan, img);
        if w * h > KEEP_BUFFERS_MAX {
            // A large image: the pyramid and scratch planes are not needed past this point,
            // and keeping them for the next image would cost more memory than time.
            self.levels = Vec::new();
            self.tmp = Default::default();
        }
        let candidates = self.candidates(&plan);
        // Nearby candidates (of any sigma) share exact values: one cache per 64-pixel cell.
        let cells_x = w.div_ceil(GROUP_CELL);
        let cell_of = |c: &Candidate| (c.y / GROUP_CELL) * cells_x + c.x / GROUP_CELL;
        let n = self.exact.len();
        let mut per_scale: Vec<BTreeMap<usize, Vec<Candidate>>> = vec![BTreeMap::new(); n];
        for c in candidates {
            per_scale[c.scale].entry(cell_of(&c)).or_default().push(c);
        }
        let mut cells: BTreeMap<usize, Cell> = BTreeMap::new();
        let mut peaks: Vec<Peak> = Vec::new();
        let mut survivors = Survivors::new(&self.spec);
        // Largest sigma first: a peak that a surviving larger blob prunes cannot change the
        // output, so it need not be confirmed (nor, well inside such a blob, looked for).
        for (i, groups) in per_scale.into_iter().enumerate().rev() {
            let mut work: Vec<(usize, Cell, Vec<Candidate>)> = groups
                .into_iter()
                .map(|(key, group)| {
                    let state = cells
                        .remove(&key)
                        .unwrap_or_else(|| Cell::new(img, &self.exact));
                    let level = plan.scales[i].level;
                    let group = group
                        .into_iter()
                        .filter(|c| !covers(&survivors, c, level))
                        .collect();
                    (key, state, group)
                })
                .collect();
            let found: Vec<Vec<Peak>> = work
                .par_iter_mut()
                .map(|(_, state, group)| {
                    let mut out = Vec::new();
                    for c in group.iter() {
                        self.verify(state, &survivors, c, &mut out);
                    }
                    // The sums are the bulk of a cache: only the cells in progress keep them.
                    state.cache.forget_sums();
                    out
                })
                .collect();
            // Only the cells of this sigma keep their exact values, and only those of the
            // sigmas still to come: memory stays bounded by the candidates of about three
            // sigmas. (Forgotten values are recomputed, bit for bit, if needed again.)
            cells.clear();
            for (key, mut state, _) in work {
                state.cache.forget_above(i);
                cells.insert(key, state);
            }
            peaks.extend(found.into_iter().flatten());
            survivors.update(&peaks);
        }
        self.plan = Some(plan);
        peaks
    }

    /// Builds the pyramid and every sigma's approximate response plane.
    fn approximate(&mut self, plan: &Plan, img: &GrayF32) {
        let (t0, t1) = plan.tmp_sizes();
        self.tmp[0].resize(t0, 0.0);
        self.tmp[1].resize(t1, 0.0);
        self.levels.resize(plan.sizes.len(), Vec::new());
        for l in 1..plan.sizes.len() {
            let (pw, ph) = plan.sizes[l - 1];
            let (lw, lh) = plan.sizes[l];
            let (done, rest) = self.levels.split_at_mut(l);
            let src: &[f32] = if l == 1 { img.data() } else { &done[l - 1] };
            rest[0].resize(lw * lh, 0.0);
            decimate(src, pw, ph, &plan.decim[l - 1], &mut rest[0]);
        }
        for (i, sp) in plan.scales.iter().enumerate() {
            let (lw, lh) = plan.sizes[sp.level];
            let src: &[f32] = if sp.level == 0 {
                img.data()
            } else {
                &self.levels[sp.level]
            };
            let out = &mut self.responses[i];
            out.resize(lw * lh, 0.0);
            let [t0, t1] = &mut self.tmp;
            match &sp.method {
                Method::Blur { taps, factor } => {
                    vertical(src, lw, lh, taps, t0);
                    horizontal(t0, lw, lh, taps, t1);
                    laplacian9(t1, lw, lh, *factor, out);
                }
                Method::Exact { k0, k2, factor } => {
                    log_pair(src, (lw, lh), (k0, k2), *factor, out);
                }
            }
        }
    }

    /// The approximate value of sigma `j` at full-resolution position `(px, py)` (bilinear on
    /// its level, clamped to the level).
    fn sample(&self, plan: &Plan, j: usize, px: f64, py: f64) -> f64 {
        let l = plan.scales[j].level;
        let (lw, lh) = plan.sizes[l];
        let f = f64::from(1u32 << l);
        let off = (f - 1.0) / 2.0;
        let u = ((px - off) / f).clamp(0.0, (lw - 1) as f64);
        let v = ((py - off) / f).clamp(0.0, (lh - 1) as f64);
        // Non-negative after the clamp, so truncation is the floor.
        let (u0, v0) = (u as usize, v as usize);
        let (u1, v1) = ((u0 + 1).min(lw - 1), (v0 + 1).min(lh - 1));
        let (fu, fv) = (u - u0 as f64, v - v0 as f64);
        let r = &self.responses[j];
        let at = |x: usize, y: usize| f64::from(r[y * lw + x]);
        (at(u0, v0) * (1.0 - fu) + at(u1, v0) * fu) * (1.0 - fv)
            + (at(u0, v1) * (1.0 - fu) + at(u1, v1) * fu) * fv
    }

    /// Candidates of every sigma, in sigma then raster order.
    fn candidates(&self, plan: &Plan) -> Vec<Candidate> {
        let thr = (1.0 - THRESHOLD_MARGIN) * self.spec.threshold();
        let n = plan.scales.len();
        // Tasks of about 16k level pixels: (sigma index, first row, end row).
        let mut tasks = Vec::new();
        for (i, sp) in plan.scales.iter().enumerate() {
            let (lw, lh) = plan.sizes[sp.level];
            let rows = (16384 / lw).max(1);
            tasks.extend((0..lh).step_by(rows).map(|y0| (i, y0, (y0 + rows).min(lh))));
        }
        let per_task: Vec<Vec<Candidate>> = tasks
            .into_par_iter()
            .map(|(i, ya0, ya1)| {
                let l = plan.scales[i].level;
                let (lw, lh) = plan.sizes[l];
                let f = f64::from(1u32 << l);
                let off = (f - 1.0) / 2.0;
                let r = &self.responses[i];
                let mut out = Vec::new();
                let thr32 = thr as f32;
                // Sides whose last level pixel does not reach the image's last pixel (sizes not
                // divisible by 2^l): there the level's own `reflect` border falls up to 2^l - 1
                // pixels inside the image, so its values near that side are unreliable.
                let open_x = lw << l != plan.width;
                let open_y = lh << l != plan.height;
                let edge_thr = (EDGE_THRESHOLD * thr) as f32;
                let mut above = Vec::new();
                for (y, row) in r.chunks_exact(lw).enumerate().take(ya1).skip(ya0) {
                    let row_thr = if open_y && y + 1 == lh {
                        edge_thr
                    } else {
                        thr32
                    };
                    // Pixels above the threshold, skipping 16 at a time (a vectorizable test).
                    above.clear();
                    for (cx, chunk) in row.chunks(16).enumerate() {
                        if any_in_run(chunk, |u| u > row_thr) {
                            above.extend(
                                (0..chunk.len())
                                    .filter(|&k| chunk[k] > row_thr)
                                    .map(|k| cx * 16 + k),
                            );
                        }
                    }
                    if open_x && row[lw - 1] > edge_thr && row[lw - 1] <= row_thr {
                        above.push(lw - 1);
                    }
                    for &x in &above {
                        let v = row[x];
                        let (ya, yb) = (y.saturating_sub(1), (y + 1).min(lh - 1));
                        let (xa, xb) = (x.saturating_sub(1), (x + 1).min(lw - 1));
                        let lt = if l == 0 { 0.0 } else { self.ridge_tolerance };
                        let top = v + (lt * f64::from(v.abs())) as f32;
                        if (ya..=yb)
                            .any(|yy| r[yy * lw + xa..=yy * lw + xb].iter().any(|&u| u > top))
                        {
                            continue;
                        }
                        let near = (ya..=yb)
                            .any(|yy| r[yy * lw + xa..=yy * lw + xb].iter().any(|&u| u > v));
                        let v = f64::from(v);
                        // Quadratic interpolation of the peak along each axis; past a border
                        // the level's `reflect` mirror supplies the missing neighbour.
                        let refine = |a: f64, c: f64| -> (f64, f64) {
                            let den = a - 2.0 * v + c;
                            if den < 0.0 {
                                let d = (0.5 * (a - c) / den).clamp(-0.5, 0.5);
                                (d, -(c - a) * (c - a) / (8.0 * den))
                            } else {
                                (0.0, 0.0)
                            }
                        };
                        let at = |x: usize, y: usize| f64::from(r[y * lw + x]);
                        let (dx, gx) =
                            refine(at(x.saturating_sub(1), y), at((x + 1).min(lw - 1), y));
                        let (dy, gy) =
                            refine(at(x, y.saturating_sub(1)), at(x, (y + 1).min(lh - 1)));
                        let peak = v + gx + gy;
                        let px = (x as f64 + dx) * f + off;
                        let py = (y as f64 + dy) * f + off;
                        let (edge_x, edge_y) = (open_x && x + 1 == lw, open_y && y + 1 == lh);
                        if !(edge_x || edge_y) {
                            let mut nb = f64::NEG_INFINITY;
                            for j in [i.wrapping_sub(1), i + 1].into_iter().filter(|&j| j < n) {
                                for oy in [-1.0, 0.0, 1.0] {
                                    for ox in [-1.0, 0.0, 1.0] {
                                        nb = nb.max(self.sample(plan, j, px + ox, py + oy));
                                    }
                                }
                            }
                            if peak < (1.0 - SCALE_MARGIN[l.min(SCALE_MARGIN.len() - 1)]) * nb {
                                continue;
                            }
                        }
                        let block = (1..=BLOCK_MAX_LEVEL).contains(&l).then(|| {
                            let s = 1usize << l;
                            let (bx, by) =
                                ((x * s).min(plan.width - 1), (y * s).min(plan.height - 1));
                            // The level pixel's full-resolution pixels and a one-pixel ring:
                            // exact maxima a pixel outside it (on ridges of noise, say) merge
                            // into this level pixel's maximum.
                            let ring = usize::from(!near);
                            (
                                bx.saturating_sub(ring),
                                (bx + s + ring).min(plan.width),
                                by.saturating_sub(ring),
                                (by + s + ring).min(plan.height),
                            )
                        });
                        let (cx, cy) = (
                            px.round().clamp(0.0, (plan.width - 1) as f64) as usize,
                            py.round().clamp(0.0, (plan.height - 1) as f64) as usize,
                        );
                        out.push(Candidate {
                            scale: i,
                            block,
                            near,
                            x: cx,
                            y: cy,
                        });
                        // Near an unreliable side the maximum may lie on the image's edge,
                        // past the level's last pixel: climb from there too.
                        if (edge_x || edge_y) && block.is_none() {
                            let ex = if edge_x { plan.width - 1 } else { cx };
                            let ey = if edge_y { plan.height - 1 } else { cy };
                            out.push(Candidate {
                                scale: i,
                                block,
                                near,
                                x: ex,
                                y: ey,
                            });
                        }
                    }
                }
                out
            })
            .collect();
        per_task.concat()
    }

    /// Appends to `peaks` the exact peaks a candidate leads to: the local maxima of its
    /// full-resolution block (fine levels), or the one its climb reaches; plateaus of equal
    /// values contribute all their maxima.
    fn verify(&self, cell: &mut Cell, survivors: &Survivors, c: &Candidate, peaks: &mut Vec<Peak>) {
        let i = c.scale;
        let (w, h) = cell.cache.size();
        let Some((x0, x1, y0, y1)) = c.block else {
            if let Some(top) = climb(&mut cell.cache, (w, h), i, (c.x, c.y)) {
                self.check_top(cell, survivors, i, top, peaks);
            }
            return;
        };
        let cache = &mut cell.cache;
        // The block and a one-pixel border (clamped to the image), row by row.
        let (wx0, wx1, wy0, wy1) = (
            x0.saturating_sub(1),
            (x1 + 1).min(w),
            y0.saturating_sub(1),
            (y1 + 1).min(h),
        );
        let ww = wx1 - wx0;
        let mut win = [0.0f64; 36];
        for yy in wy0..wy1 {
            let vals = cache.row_values(i, yy, wx0, wx1);
            win[(yy - wy0) * ww..(yy - wy0 + 1) * ww].copy_from_slice(vals);
        }
        let at = |x: usize, y: usize| win[(y - wy0) * ww + (x - wx0)];
        let mut best: Option<(usize, usize, f64)> = None;
        let mut tops = Vec::new();
        for y in y0..y1 {
            for x in x0..x1 {
                let v = at(x, y);
                let is_max = (y.saturating_sub(1)..(y + 2).min(h))
                    .all(|yy| (x.saturating_sub(1)..(x + 2).min(w)).all(|xx| at(xx, yy) <= v));
                if is_max {
                    tops.push((x, y, v));
                }
                if best.is_none_or(|b| v > b.2) {
                    best = Some((x, y, v));
                }
            }
        }
        // A block whose largest value is not a maximum leads uphill out of the block.
        if let Some(b) = best
            && !c.near
            && !tops.iter().any(|t| (t.0, t.1) == (b.0, b.1))
            && let Some(top) = climb(cache, (w, h), i, (b.0, b.1))
            && !tops.iter().any(|t| (t.0, t.1) == (top.0, top.1))
        {
            tops.push(top);
        }
        for top in tops {
            self.check_top(cell, survivors, i, top, peaks);
        }
    }

    /// Appends the peaks of a local maximum `(x, y, v)` of sigma `i`: the maximum itself or, on
    /// a plateau of equal values, the plateau's maxima, if they pass the threshold, the border
    /// rule and the comparison with the neighbouring sigmas.
    fn check_top(
        &self,
        cell: &mut Cell,
        survivors: &Survivors,
        i: usize,
        (x, y, v): (usize, usize, f64),
        peaks: &mut Vec<Peak>,
    ) {
        // Written so that NaN fails too; a maximum already checked in this cell is done.
        if v.partial_cmp(&self.spec.threshold()) != Some(std::cmp::Ordering::Greater)
            || !cell.checked.insert((x, y, i))
            || survivors.kills(x as f64, y as f64, i)
        {
            return;
        }
        let cache = &mut cell.cache;
        let (w, h) = cache.size();
        let mut maxima = vec![(x, y)];
        if neighbourhood(cache, (w, h), i, (x, y)).any(|(p, u)| p != (x, y) && u == v) {
            // The plateau of pixels equal to `v` connected to the maximum, and its maxima.
            maxima.clear();
            let mut seen = vec![(x, y)];
            let mut queue = vec![(x, y)];
            while let Some(q) = queue.pop() {
                let mut is_max = true;
                for (p, u) in neighbourhood(cache, (w, h), i, q) {
                    is_max &= u <= v;
                    if u == v && seen.len() < PLATEAU_LIMIT && !seen.contains(&p) {
                        seen.push(p);
                        queue.push(p);
                    }
                }
                if is_max {
                    maxima.push(q);
                }
            }
        }
        let n = self.exact.len();
        let neighbours = [i.wrapping_sub(1), i + 1];
        let neighbours = neighbours.iter().copied().filter(|&j| j < n);
        for (x, y) in maxima {
            if in_excluded_border(x, y, w, h, self.spec.exclude_border()) {
                continue;
            }
            // The centre first: most tops that fail lose to a neighbouring sigma there.
            let beaten = neighbours.clone().any(|j| cache.value(j, x, y) > v)
                || neighbours
                    .clone()
                    .any(|j| neighbourhood(cache, (w, h), j, (x, y)).any(|(_, u)| u > v));
            if !beaten {
                peaks.push(Peak {
                    y: y as u32,
                    x: x as u32,
                    scale: i as u32,
                    response: v,
                });
            }
        }
    }
}

/// The exact stage's state for one 64-pixel cell of candidates, kept across sigmas.
struct Cell<'a> {
    cache: ExactCache<'a>,
    /// Local maxima `(x, y, sigma index)` already checked.
    checked: HashSet<(usize, usize, usize)>,
}

impl<'a> Cell<'a> {
    fn new(img: &'a GrayF32, kernels: &'a [ScaleKernels]) -> Self {
        Cell {
            cache: ExactCache::new(img, kernels),
            checked: HashSet::new(),
        }
    }
}

/// Whether one survivor of `s` drops every peak that candidate `c` (on `level`) looks for: its
/// block widened by a pixel, or the `2^level + 1` pixels around its start. (A climb could
/// still leave that area; the maximum it would reach is then another candidate's.)
fn covers(s: &Survivors, c: &Candidate, level: usize) -> bool {
    let m = if c.block.is_some() {
        1
    } else {
        (1usize << level) + 1
    };
    let (x0, x1, y0, y1) = c.block.unwrap_or((c.x, c.x + 1, c.y, c.y + 1));
    let (x0, x1) = (x0.saturating_sub(m) as f64, (x1 - 1 + m) as f64);
    let (y0, y1) = (y0.saturating_sub(m) as f64, (y1 - 1 + m) as f64);
    let Some(k) = s.killer(x0, y0, c.scale) else {
        return false;
    };
    // The region a survivor drops is a disc around it: the corners decide.
    let corner_killed = |x: f64, y: f64| {
        let (bx, by, j) = s.blobs[k];
        blob_overlap((by, bx, s.sigmas[j]), (y, x, s.sigmas[c.scale])) > s.overlap
    };
    corner_killed(x1, y0) && corner_killed(x0, y1) && corner_killed(x1, y1)
}

/// The pixels of the 3x3 neighbourhood of `(x, y)` inside a `w x h` image, with their exact
/// responses at sigma `j`.
fn neighbourhood(
    cache: &mut ExactCache,
    (w, h): (usize, usize),
    j: usize,
    (x, y): (usize, usize),
) -> impl Iterator<Item = ((usize, usize), f64)> {
    let (xa, xb) = (x.saturating_sub(1), (x + 2).min(w));
    let mut out = [((0, 0), 0.0); 9];
    let mut n = 0;
    for yy in y.saturating_sub(1)..(y + 2).min(h) {
        for (dx, &u) in cache.row_values(j, yy, xa, xb).iter().enumerate() {
            out[n] = ((xa + dx, yy), u);
            n += 1;
        }
    }
    out.into_iter().take(n)
}

/// Climbs from `start` to a local maximum of the exact response of sigma `j` (moving to the
/// largest neighbour while one is strictly larger); `None` after [`MAX_CLIMB`] steps.
fn climb(
    cache: &mut ExactCache,
    size: (usize, usize),
    j: usize,
    start: (usize, usize),
) -> Option<(usize, usize, f64)> {
    let (mut p, mut v) = (start, cache.value(j, start.0, start.1));
    for _ in 0..=MAX_CLIMB {
        let mut best = (p, v);
        for (q, u) in neighbourhood(cache, size, j, p) {
            if u > best.1 {
                best = (q, u);
            }
        }
        if best.0 == p {
            return Some((p.0, p.1, v));
        }
        (p, v) = best;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::super::LogParams;
    use super::super::reference::response_plane;
    use super::super::testutil::random_scene;
    use super::*;

    #[test]
    fn approximate_stage_tracks_the_exact_cube() {
        let spec = LogParams::default().validate().expect("valid");
        let mut det = BlobDetector::new(spec.clone());
        let (w, h) = (200usize, 160usize);
        for seed in 0..3 {
            let (img, _) = random_scene(seed, w as u32, h as u32, 8, (2.0, 20.0), 0.02);
            det.detect(&img);
            let plan = det.plan.clone().expect("planned");
            for (i, sp) in plan.scales.iter().enumerate() {
                let exact = response_plane(&img, &ScaleKernels::new(spec.sigmas()[i]));
                let max = exact.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
                let (lw, lh) = plan.sizes[sp.level];
                let f = f64::from(1u32 << sp.level);
                let off = (f - 1.0) / 2.0;
                // Compare each level pixel with the exact cube interpolated at its centre.
                let bilinear = |px: f64, py: f64| {
                    let (x0, y0) = (px as usize, py as usize);
                    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                    let (fx, fy) = (px - x0 as f64, py - y0 as f64);
                    let at = |x: usize, y: usize| exact[y * w + x];
                    (at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx) * (1.0 - fy)
                        + (at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx) * fy
                };
                let mut worst = 0.0f64;
                for v in 2..lh - 2 {
                    for u in 2..lw - 2 {
                        let e = bilinear(u as f64 * f + off, v as f64 * f + off);
                        worst = worst.max((e - f64::from(det.responses[i][v * lw + u])).abs());
                    }
                }
                assert!(
                    worst < 0.05 * max,
                    "sigma {}: error {worst} of {max}",
                    spec.sigmas()[i]
                );
            }
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let spec = LogParams {
            min_sigma: 2.0,
            ..Default::default()
        }
        .validate()
        .expect("valid");
        let (img, _) = random_scene(7, 300, 220, 10, (2.0, 20.0), 0.03);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| BlobDetector::new(spec.clone()).detect(&img))
        };
        let one = run(1);
        assert!(!one.is_empty());
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
    }

    #[test]
    fn a_detector_is_reusable_across_image_sizes() {
        let spec = LogParams::default().validate().expect("valid");
        let mut det = BlobDetector::new(spec.clone());
        let (a, _) = random_scene(1, 160, 120, 5, (2.0, 15.0), 0.02);
        let (b, _) = random_scene(2, 97, 131, 5, (2.0, 15.0), 0.02);
        let first = det.detect(&a);
        assert_eq!(det.detect(&b), BlobDetector::new(spec.clone()).detect(&b));
        assert_eq!(det.detect(&a), first);
    }
}
