//! Pruning of overlapping blobs: scikit-image's `_blob_overlap` and `_compute_disk_overlap`,
//! applied in a fixed, documented order.

use super::{LogSpec, Peak, sort_peaks};
use std::f64::consts::{PI, SQRT_2};

/// Fraction of the smaller disc's area covered by the other, for discs of radii `r1`, `r2` whose
/// centres are `d` apart (scikit-image's `_compute_disk_overlap`).
fn disk_overlap(d: f64, r1: f64, r2: f64) -> f64 {
    let ratio1 = ((d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1)).clamp(-1.0, 1.0);
    let acos1 = ratio1.acos();
    let ratio2 = ((d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2)).clamp(-1.0, 1.0);
    let acos2 = ratio2.acos();
    let a = -d + r2 + r1;
    let b = d - r2 + r1;
    let c = d + r2 - r1;
    let e = d + r2 + r1;
    let area = r1 * r1 * acos1 + r2 * r2 * acos2 - 0.5 * (a * b * c * e).abs().sqrt();
    area / (PI * r1.min(r2).powi(2))
}

/// Overlap fraction of two blobs `(y, x, sigma)` (scikit-image's `_blob_overlap` in 2-D):
/// coordinates are divided by `sqrt(2)` times the larger sigma so the larger disc has radius 1.
pub(crate) fn blob_overlap(b1: (f64, f64, f64), b2: (f64, f64, f64)) -> f64 {
    let (s1, s2) = (b1.2, b2.2);
    if s1 == 0.0 && s2 == 0.0 {
        return 0.0;
    }
    let (max_sigma, r1, r2) = if s1 > s2 {
        (s1, 1.0, s2 / s1)
    } else {
        (s2, s1 / s2, 1.0)
    };
    let scale = max_sigma * SQRT_2;
    let (y1, x1) = (b1.0 / scale, b1.1 / scale);
    let (y2, x2) = (b2.0 / scale, b2.1 / scale);
    let d = ((y2 - y1).powi(2) + (x2 - x1).powi(2)).sqrt();
    if d > r1 + r2 {
        return 0.0;
    }
    if d <= (r1 - r2).abs() {
        return 1.0;
    }
    disk_overlap(d, r1, r2)
}

/// Which of `peaks` (in output order: decreasing response, then `y`, `x`, scale) survive
/// pruning with overlap fraction `overlap`.
///
/// Blobs are visited by decreasing sigma; among equal sigmas, later in output order first. Each
/// surviving blob drops every not yet visited blob whose overlap with it exceeds `overlap`. For a
/// single overlapping pair this is exactly scikit-image's rule (the smaller sigma goes; with
/// equal sigmas the one earlier in response order goes).
pub(crate) fn prune(peaks: &[Peak], sigmas: &[f64], overlap: f64) -> Vec<bool> {
    let n = peaks.len();
    let mut keep = vec![true; n];
    let sigma = |i: usize| sigmas[peaks[i].scale as usize];
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| sigma(b).total_cmp(&sigma(a)).then(b.cmp(&a)));
    let max_r = (0..n).map(|i| sigma(i) * SQRT_2).fold(0.0f64, f64::max);
    // Bucket the blobs on a grid of cell size 2 * max radius, so each blob meets only the
    // blobs of its own and the adjacent cells (no pair farther apart can overlap).
    let cell = (2.0 * max_r).max(1.0);
    let key = |i: usize| {
        (
            (peaks[i].x as f64 / cell) as i64,
            (peaks[i].y as f64 / cell) as i64,
        )
    };
    // The grid as blob indices sorted by cell: a cell is a run of equal keys.
    let mut grid: Vec<((i64, i64), usize)> = (0..n).map(|i| (key(i), i)).collect();
    grid.sort_unstable();
    let cell_of = |k: (i64, i64)| {
        let a = grid.partition_point(|e| e.0 < k);
        let b = a + grid[a..].partition_point(|e| e.0 == k);
        &grid[a..b]
    };
    let mut rank = vec![0usize; n];
    for (r, &i) in order.iter().enumerate() {
        rank[i] = r;
    }
    let blob = |i: usize| (peaks[i].y as f64, peaks[i].x as f64, sigma(i));
    for &a in &order {
        if !keep[a] {
            continue;
        }
        let (cx, cy) = key(a);
        for gx in cx - 1..=cx + 1 {
            for gy in cy - 1..=cy + 1 {
                for &(_, b) in cell_of((gx, gy)) {
                    if rank[b] > rank[a] && keep[b] && blob_overlap(blob(a), blob(b)) > overlap {
                        keep[b] = false;
                    }
                }
            }
        }
    }
    keep
}

/// The blobs of the sigmas processed so far that survive pruning among themselves. They
/// survive the final pruning too (only blobs of larger or equal sigma can drop a blob), and any
/// smaller blob they overlap by more than `overlap` is dropped.
pub(crate) struct Survivors<'s> {
    pub(crate) sigmas: &'s [f64],
    pub(crate) overlap: f64,
    /// `(x, y, sigma index)`, in output order.
    pub(crate) blobs: Vec<(f64, f64, usize)>,
    /// `(x, index into blobs)`, by increasing `x`.
    by_x: Vec<(f64, usize)>,
    /// The largest sigma among `blobs`.
    max_sigma: f64,
}

impl<'s> Survivors<'s> {
    pub(crate) fn new(spec: &'s LogSpec) -> Self {
        Survivors {
            sigmas: spec.sigmas(),
            overlap: spec.overlap(),
            blobs: Vec::new(),
            by_x: Vec::new(),
            max_sigma: 0.0,
        }
    }

    /// Recomputes the survivors among `peaks` (all the peaks of the sigmas processed so far).
    pub(crate) fn update(&mut self, peaks: &[Peak]) {
        let mut sorted = peaks.to_vec();
        sort_peaks(&mut sorted);
        let keep = prune(&sorted, self.sigmas, self.overlap);
        self.blobs = sorted
            .iter()
            .zip(keep)
            .filter(|(_, k)| *k)
            .map(|(p, _)| (f64::from(p.x), f64::from(p.y), p.scale as usize))
            .collect();
        self.by_x = self
            .blobs
            .iter()
            .enumerate()
            .map(|(k, b)| (b.0, k))
            .collect();
        self.by_x
            .sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        self.max_sigma = self
            .blobs
            .iter()
            .map(|b| self.sigmas[b.2])
            .fold(0.0, f64::max);
    }

    /// The first survivor (in output order), if any, that drops a blob of sigma `i` at
    /// `(x, y)`.
    pub(crate) fn killer(&self, x: f64, y: f64, i: usize) -> Option<usize> {
        let si = self.sigmas[i];
        // No survivor farther than this along x can reach the blob (a pixel of slack).
        let reach_max = std::f64::consts::SQRT_2 * (si + self.max_sigma) + 1.0;
        let a = self.by_x.partition_point(|e| e.0 < x - reach_max);
        self.by_x[a..]
            .iter()
            .take_while(|e| e.0 <= x + reach_max)
            .map(|&(_, k)| k)
            .filter(|&k| {
                let (bx, by, j) = self.blobs[k];
                let sj = self.sigmas[j];
                let reach = std::f64::consts::SQRT_2 * (si + sj);
                sj > si
                    && (bx - x).powi(2) + (by - y).powi(2) < reach * reach
                    && blob_overlap((by, bx, sj), (y, x, si)) > self.overlap
            })
            .min()
    }

    /// Whether a blob of sigma `i` at `(x, y)` would be dropped.
    pub(crate) fn kills(&self, x: f64, y: f64, i: usize) -> bool {
        self.killer(x, y, i).is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn peak(y: u32, x: u32, scale: u32, response: f64) -> Peak {
        Peak {
            y,
            x,
            scale,
            response,
        }
    }

    #[test]
    fn overlap_fraction_matches_geometry() {
        // Disjoint, contained, and half-way cases.
        assert_eq!(blob_overlap((0.0, 0.0, 2.0), (0.0, 100.0, 2.0)), 0.0);
        assert_eq!(blob_overlap((0.0, 0.0, 10.0), (1.0, 1.0, 2.0)), 1.0);
        // Two unit discs (sigma = 1/sqrt(2)) one radius apart: lens area / pi.
        let s = 1.0 / SQRT_2;
        let f = blob_overlap((0.0, 0.0, s), (0.0, 1.0, s));
        let lens = 2.0 * (0.5f64).acos() - 0.5 * (3.0f64).sqrt();
        assert!((f - lens / PI).abs() < 1e-12, "{f}");
        // Symmetric in its arguments.
        let g = blob_overlap((0.0, 1.0, 3.0), (2.0, 4.0, 2.0));
        assert_eq!(g, blob_overlap((2.0, 4.0, 2.0), (0.0, 1.0, 3.0)));
        assert!(g > 0.0 && g < 1.0);
    }

    #[test]
    fn smaller_blob_is_dropped_and_equal_sigmas_drop_the_stronger() {
        let sigmas = [2.0, 4.0];
        // A large and a small blob at nearly the same place: the small one goes.
        let peaks = [peak(10, 10, 0, 0.9), peak(11, 10, 1, 0.5)];
        assert_eq!(prune(&peaks, &sigmas, 0.5), vec![false, true]);
        // Equal sigmas, one pixel apart: scikit-image drops the first (stronger) of the pair.
        let peaks = [peak(10, 10, 0, 0.9), peak(10, 11, 0, 0.5)];
        assert_eq!(prune(&peaks, &sigmas, 0.5), vec![false, true]);
        // overlap = 1 never prunes, overlap = 0 prunes any overlap.
        assert_eq!(prune(&peaks, &sigmas, 1.0), vec![true, true]);
        let apart = [peak(10, 10, 0, 0.9), peak(10, 15, 0, 0.5)];
        assert_eq!(prune(&apart, &sigmas, 0.5), vec![true, true]);
        assert_eq!(prune(&apart, &sigmas, 0.0), vec![false, true]);
    }

    #[test]
    fn chains_are_resolved_largest_first() {
        // A (sigma 8) overlaps B (sigma 4); B overlaps C (sigma 2); A does not reach C.
        let sigmas = [2.0, 4.0, 8.0];
        let peaks = [
            peak(50, 50, 2, 0.9),
            peak(50, 59, 1, 0.8),
            peak(50, 63, 0, 0.7),
        ];
        assert!(blob_overlap((50.0, 50.0, 8.0), (50.0, 63.0, 2.0)) <= 0.5);
        assert!(blob_overlap((50.0, 59.0, 4.0), (50.0, 63.0, 2.0)) > 0.5);
        assert_eq!(prune(&peaks, &sigmas, 0.5), vec![true, false, true]);
    }

    #[test]
    fn far_apart_blobs_in_distant_cells_are_independent() {
        let sigmas = [1.0, 30.0];
        let mut peaks = vec![peak(0, 0, 1, 1.0)];
        for i in 0..50 {
            peaks.push(peak(200 + 3 * i, 400, 0, 0.5));
        }
        let keep = prune(&peaks, &sigmas, 0.5);
        assert!(keep.iter().all(|&k| k));
    }
}
