//! Ground truth of a world, for evaluation only (nothing in the control loop reads it): the
//! true aspects, the aspect of a pose, and the exact transition matrix Pr(s'|s,a).
//!
//! An aspect is the set of features in view, from noise-free geometry:
//! - room: a ball is in view when its centre is in front of the camera and projects at least
//!   `border_px` inside every image edge, and at least [`MIN_VISIBLE`] of its silhouette is not
//!   hidden by nearer balls ([`visible_fraction`]: rays through the silhouette, intersected with
//!   every ball as the renderer intersects them, so the truth and the rendered frame agree on
//!   what hides what);
//! - turntable: a marker is in view when its face is visible (the angle between the face's
//!   outward normal and the direction from the face centre to the camera is below
//!   `cube.max_view_angle`) and its centre projects at least `border_px` inside the edges.
//!   Distractors and lighting are ignored.
//!
//! The aspects are found by scanning the reachable poses (the pan limits, or a full turn) in
//! steps of [`SCAN_STEP`] radians and locating every change by bisection to 1e-12 rad; they are
//! numbered in order of first appearance. Feature sets that only exist on pose intervals
//! narrower than the scan step may be missed (their probability is negligible).
//!
//! Transitions: a command for action `a` leaves the pose unchanged with probability `p_stuck`
//! (so the aspect stays `s`); otherwise the pose is `limit(theta_a + e)`, `e ~ N(0, sigma^2)`,
//! where `limit` clamps to the pan limits (the mass beyond a limit lands on the limit pose) or
//! wraps a turntable angle. So `Pr(s'|s,a) = p_stuck [s' = s] + (1 - p_stuck) P(aspect(limit(
//! theta_a + e)) = s')`, integrated exactly over the aspect intervals with [`erfc`].
//!
//! Relative actions (`[actuator] mode = "relative"`): the pose reached is `limit(theta + d_a +
//! e)` from the pose `theta` the platform stands at, so the outcome depends on where within an
//! aspect it stands, and an aspect-level `Pr(s'|s,a)` needs a distribution of `theta` within
//! `s`. The truth takes the stationary distribution of the pose: with `noise_std > 0`, uniform
//! over the aspect's intervals (for a turntable this is exact: every relative action, stuck or
//! not, is a translation of the circle convolved with a Gaussian, which keeps the uniform
//! distribution, so the long-run pose is uniform whatever the strategy; for a pan head, where
//! clamping piles mass at the limits, it is an approximation); with `noise_std = 0`, uniform
//! over the finitely many poses the actions reach from the initial pose (`theta_0 + sum of
//! turns`, wrapped or clamped), within the aspect, which for a turntable is again exact. The
//! uniform case integrates in closed form: for `theta` uniform on `[lo, hi)` and a target
//! interval `[A, B)`, `P = (H(B - d - lo) - H(B - d - hi) - H(A - d - lo) + H(A - d - hi)) /
//! (hi - lo)` with `H(x) = x Phi(x / sigma) + sigma phi(x / sigma)`, the antiderivative of the
//! normal CDF ([`Truth::transition`] is what a learner's counts converge to when the pose is in
//! its stationary regime; a run's first actions, from the initial pose, are not).
//!
//! Boundary poses: a feature exactly `border_px` from an edge (or a face exactly at the view
//! angle) counts as in view, so [`Truth::aspect_of`] is defined everywhere; under Gaussian
//! noise such poses have probability zero and do not affect the matrix. With `noise_std = 0`
//! the commanded pose itself decides, by the same convention.

use crate::geom::{CameraModel, Vec3, rotate_z, unit_or_zero};
use crate::world::{ActuatorMode, Motion, Scene, World};
use std::collections::HashMap;
use std::f64::consts::{SQRT_2, TAU};

/// Step of the pose scan that finds aspect boundaries (radians).
pub const SCAN_STEP: f64 = 1e-4;
/// A ball counts as in view when at least this fraction of its silhouette is unoccluded.
pub const MIN_VISIBLE: f64 = 0.5;
/// Rays cast through a ball's silhouette to measure its unoccluded fraction.
pub const OCCLUSION_RAYS: usize = 256;
/// Number of full turns added on each side when integrating wrapped turntable noise
/// (`noise_std <= 1` rad, so the mass beyond is below 1e-30).
const WRAPS: i32 = 3;
/// Most distinct poses noise-free relative actions may reach before they count as dense.
const MAX_REACHABLE: usize = 100_000;

/// The complementary error function, `erfc(x) = 1 - erf(x)`, with relative error below
/// 1.2e-7 for every `x` (the Chebyshev fit of Numerical Recipes, section 6.2).
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// The error function, absolute error below 1.2e-7.
pub fn erf(x: f64) -> f64 {
    1.0 - erfc(x)
}

/// The standard normal distribution function.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x / SQRT_2)
}

/// A true aspect: the features in view.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TrueAspect {
    /// A readable name (`balls 0 1 2`, `faces 0+1`).
    pub label: String,
    /// Feature indices in view, ascending (balls, or markers with faces in order).
    pub features: Vec<usize>,
}

/// A pose interval `[lo, hi)` over which one aspect is in view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    pub lo: f64,
    pub hi: f64,
    pub aspect: usize,
}

/// The ground truth of a world.
#[derive(Clone, Debug)]
pub struct Truth {
    world: World,
    aspects: Vec<TrueAspect>,
    index: HashMap<Vec<usize>, usize>,
    segments: Vec<Segment>,
    /// Pr(s' | a) of a move that is not stuck, `[a][s']`.
    moves: Vec<Vec<f64>>,
    /// Pr(s' | s, a), `[s][a][s']`.
    matrix: Vec<Vec<Vec<f64>>>,
}

impl Truth {
    /// The ground truth of `world`.
    pub fn new(world: &World) -> Truth {
        Truth::with_known(world, &[])
    }

    /// The ground truth of `world` whose aspects start with `known` (in that order, whether or
    /// not this world shows them), then those it shows that `known` lacks: the truths of a
    /// world's scenes before and after an event share their aspect numbers this way.
    pub fn with_known(world: &World, known: &[TrueAspect]) -> Truth {
        let world = world.clone();
        let (lo, hi) = match world.actuator().motion {
            Motion::Pan { min, max } => (min, max),
            Motion::Rotation => (0.0, TAU),
        };
        let mut aspects = known.to_vec();
        let mut index: HashMap<Vec<usize>, usize> = known
            .iter()
            .enumerate()
            .map(|(i, a)| (a.features.clone(), i))
            .collect();
        let mut intern = |set: Vec<usize>, aspects: &mut Vec<TrueAspect>| -> usize {
            *index.entry(set.clone()).or_insert_with(|| {
                aspects.push(TrueAspect {
                    label: label_of(&world, &set),
                    features: set,
                });
                aspects.len() - 1
            })
        };
        let mut segments: Vec<Segment> = Vec::new();
        let steps = ((hi - lo) / SCAN_STEP).ceil() as usize;
        let mut start = lo;
        let mut current = view_ids(&world, lo);
        for n in 1..=steps {
            let theta = if n == steps {
                hi
            } else {
                lo + n as f64 * SCAN_STEP
            };
            let set = view_ids(&world, theta);
            if set != current {
                // Bisect between the previous scan pose and this one.
                let (mut a, mut b) = (lo + (n - 1) as f64 * SCAN_STEP, theta);
                while b - a > 1e-12 {
                    let m = 0.5 * (a + b);
                    if view_ids(&world, m) == current {
                        a = m
                    } else {
                        b = m
                    }
                }
                let aspect = intern(current, &mut aspects);
                segments.push(Segment {
                    lo: start,
                    hi: b,
                    aspect,
                });
                start = b;
                current = set;
            }
        }
        let aspect = intern(current, &mut aspects);
        segments.push(Segment {
            lo: start,
            hi,
            aspect,
        });
        // A turntable's first and last segments may be one interval across angle 0; they
        // integrate the same either way.
        let mut truth = Truth {
            world,
            aspects,
            index,
            segments,
            moves: Vec::new(),
            matrix: Vec::new(),
        };
        if truth.world.actuator().mode == ActuatorMode::Relative {
            truth.relative_rows();
            return truth;
        }
        truth.moves = (0..truth.world.actions().len())
            .map(|a| truth.move_row(a))
            .collect();
        let p_stuck = truth.world.actuator().p_stuck;
        truth.matrix = (0..truth.aspects.len())
            .map(|s| {
                truth
                    .moves
                    .iter()
                    .map(|row| {
                        let mut r: Vec<f64> = row.iter().map(|p| (1.0 - p_stuck) * p).collect();
                        r[s] += p_stuck;
                        r
                    })
                    .collect()
            })
            .collect();
        truth
    }

    /// Pr(s' | a) for a move that is not stuck.
    fn move_row(&self, a: usize) -> Vec<f64> {
        let act = self.world.actuator();
        let target = act.actions[a];
        let mut row = vec![0.0; self.aspects.len()];
        let sigma = act.noise_std;
        if sigma == 0.0 {
            if let Some(s) = self.aspect_of(act.limit(target)) {
                row[s] = 1.0;
            }
            return row;
        }
        let cdf = |x: f64| normal_cdf((x - target) / sigma);
        match act.motion {
            Motion::Pan { .. } => {
                // Mass beyond a limit is clamped onto the limit, which lies in the first or
                // last segment: extend those to infinity.
                let last = self.segments.len() - 1;
                for (i, g) in self.segments.iter().enumerate() {
                    let lo = if i == 0 { 0.0 } else { cdf(g.lo) };
                    let hi = if i == last { 1.0 } else { cdf(g.hi) };
                    row[g.aspect] += hi - lo;
                }
            }
            Motion::Rotation => {
                for n in -WRAPS..=WRAPS {
                    let shift = f64::from(n) * TAU;
                    for g in &self.segments {
                        row[g.aspect] += cdf(g.hi + shift) - cdf(g.lo + shift);
                    }
                }
            }
        }
        row
    }

    /// Relative actions: `matrix` from the stationary pose distribution within each aspect (see
    /// the module comment) and `moves[a]` the moving row averaged over the whole pose range.
    fn relative_rows(&mut self) {
        let act = self.world.actuator().clone();
        let n = self.aspects.len();
        let n_actions = act.actions.len();
        // moving[s][a][s'] and the weight of each aspect under the stationary distribution.
        let mut moving = vec![vec![vec![0.0; n]; n_actions]; n];
        let mut weight = vec![0.0; n];
        if act.noise_std == 0.0 {
            for theta in self.reachable_poses() {
                let Some(s) = self.segment_aspect(theta) else {
                    continue;
                };
                weight[s] += 1.0;
                for (a, &d) in act.actions.iter().enumerate() {
                    if let Some(t) = self.segment_aspect(act.limit(theta + d)) {
                        moving[s][a][t] += 1.0;
                    }
                }
            }
        } else {
            for g in &self.segments {
                weight[g.aspect] += g.hi - g.lo;
                for (a, &d) in act.actions.iter().enumerate() {
                    let row = &mut moving[g.aspect][a];
                    self.uniform_move(g.lo, g.hi, d, act.noise_std, row);
                }
            }
        }
        for s in 0..n {
            if weight[s] > 0.0 {
                moving[s].iter_mut().flatten().for_each(|p| *p /= weight[s]);
            }
        }
        let total: f64 = weight.iter().sum();
        self.moves = (0..n_actions)
            .map(|a| {
                (0..n)
                    .map(|t| (0..n).map(|s| weight[s] / total * moving[s][a][t]).sum())
                    .collect()
            })
            .collect();
        let p_stuck = act.p_stuck;
        self.matrix = moving
            .into_iter()
            .enumerate()
            .map(|(s, rows)| {
                rows.into_iter()
                    .map(|row| {
                        // Cancellation in the closed form leaves |p| < 1e-14 where no mass
                        // lands; such entries are zero.
                        let mut r: Vec<f64> =
                            row.iter().map(|p| (1.0 - p_stuck) * p.max(0.0)).collect();
                        r[s] += p_stuck;
                        r
                    })
                    .collect()
            })
            .collect();
    }

    /// Adds to `row` the mass, times `hi - lo`, of `limit(theta + d + e)` per aspect for
    /// `theta` uniform on `[lo, hi)` and `e ~ N(0, sigma^2)`, `sigma > 0`.
    fn uniform_move(&self, lo: f64, hi: f64, d: f64, sigma: f64, row: &mut [f64]) {
        let h = |x: f64| {
            let z = x / sigma;
            x * normal_cdf(z) + sigma * (-0.5 * z * z).exp() / (TAU.sqrt())
        };
        // The mass of the target interval [a, b) (either end may be infinite).
        let mass = |a: f64, b: f64| {
            let upper = if b == f64::INFINITY {
                hi - lo
            } else {
                h(b - d - lo) - h(b - d - hi)
            };
            let lower = if a == f64::NEG_INFINITY {
                0.0
            } else {
                h(a - d - lo) - h(a - d - hi)
            };
            upper - lower
        };
        match self.world.actuator().motion {
            Motion::Pan { .. } => {
                let last = self.segments.len() - 1;
                for (i, g) in self.segments.iter().enumerate() {
                    let a = if i == 0 { f64::NEG_INFINITY } else { g.lo };
                    let b = if i == last { f64::INFINITY } else { g.hi };
                    row[g.aspect] += mass(a, b);
                }
            }
            Motion::Rotation => {
                for k in -WRAPS..=WRAPS {
                    let shift = f64::from(k) * TAU;
                    for g in &self.segments {
                        row[g.aspect] += mass(g.lo + shift, g.hi + shift);
                    }
                }
            }
        }
    }

    /// The poses noise-free relative actions reach from the initial pose (wrapped or clamped),
    /// found breadth first and told apart to 1e-9 rad; at most [`MAX_REACHABLE`] of them
    /// (beyond that the turns are taken as incommensurate, and the poses as dense: a uniform
    /// grid of that many poses over the range stands for them).
    fn reachable_poses(&self) -> Vec<f64> {
        let act = self.world.actuator();
        let key = |t: f64| (t * 1e9).round() as i64;
        let mut seen: HashMap<i64, ()> = HashMap::new();
        let mut poses = vec![act.initial];
        seen.insert(key(act.initial), ());
        let mut i = 0;
        while i < poses.len() {
            if poses.len() > MAX_REACHABLE {
                let (lo, hi) = match act.motion {
                    Motion::Pan { min, max } => (min, max),
                    Motion::Rotation => (0.0, TAU),
                };
                let step = (hi - lo) / MAX_REACHABLE as f64;
                return (0..MAX_REACHABLE)
                    .map(|j| lo + (j as f64 + 0.5) * step)
                    .collect();
            }
            let theta = poses[i];
            for &d in &act.actions {
                let next = act.limit(theta + d);
                if seen.insert(key(next), ()).is_none() {
                    poses.push(next);
                }
            }
            i += 1;
        }
        poses
    }

    /// The true aspects, in order of first appearance along the pose range.
    pub fn aspects(&self) -> &[TrueAspect] {
        &self.aspects
    }

    /// The pose intervals of the aspects over the reachable range (pan limits, or `[0, 2 pi)`).
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// The aspect in view at pose `theta` (wrapped for a turntable), or `None` if `theta` is
    /// not finite or shows a feature set that no reachable pose shows.
    pub fn aspect_of(&self, theta: f64) -> Option<usize> {
        if !theta.is_finite() {
            return None;
        }
        let theta = match self.world.actuator().motion {
            Motion::Pan { .. } => theta,
            Motion::Rotation => self.world.actuator().limit(theta),
        };
        self.index.get(&view_ids(&self.world, theta)).copied()
    }

    /// The aspect of the segment holding pose `theta` (clamped to the pan limits, or wrapped
    /// for a turntable): [`Truth::aspect_of`] by a binary search over the scanned segments, which
    /// agrees with it everywhere but within 1e-12 rad of a boundary. For analysis loops that
    /// call it millions of times (the dynamics bench); `None` if `theta` is not finite.
    pub fn segment_aspect(&self, theta: f64) -> Option<usize> {
        if !theta.is_finite() {
            return None;
        }
        let theta = self.world.actuator().limit(theta);
        let i = self.segments.partition_point(|g| g.hi <= theta);
        self.segments
            .get(i.min(self.segments.len() - 1))
            .map(|g| g.aspect)
    }

    /// The true Pr(s' | s, a) over the true aspects; empty if `s` or `a` is out of range.
    pub fn transition(&self, s: usize, a: usize) -> &[f64] {
        self.matrix
            .get(s)
            .and_then(|r| r.get(a))
            .map_or(&[], Vec::as_slice)
    }

    /// Pr(s' | a) of a command that does move (not stuck); empty if `a` is out of range.
    pub fn move_distribution(&self, a: usize) -> &[f64] {
        self.moves.get(a).map_or(&[], Vec::as_slice)
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.moves.len()
    }
}

/// The base-world indices ([`World::feature_id`]) of the features in view at `theta`.
fn view_ids(world: &World, theta: f64) -> Vec<usize> {
    let mut set = features_in_view(world, theta);
    for i in &mut set {
        *i = world.feature_id(*i);
    }
    set
}

/// The feature indices in view at actuator pose `theta`, ascending.
pub fn features_in_view(world: &World, theta: f64) -> Vec<usize> {
    let pose = world.camera_pose(theta);
    let model: CameraModel = world.camera();
    let border = f64::from(world.border_px());
    let in_view = |p: Vec3| {
        pose.project(&model, &p)
            .is_some_and(|uv| model.inside(uv.x, uv.y, border))
    };
    match world.scene() {
        Scene::Room { balls } => (0..balls.len())
            .filter(|&i| {
                in_view(balls[i].position)
                    && visible_fraction(balls, i, &pose.origin()) >= MIN_VISIBLE
            })
            .collect(),
        Scene::Turntable { cube, .. } => {
            let rotation = world.object_rotation(theta);
            let cos_max = cube.max_view_angle.cos();
            let visible: Vec<bool> = (0..4)
                .map(|f| {
                    let n = rotate_z(&crate::world::Cube::face_normal0(f), rotation);
                    let to_cam = unit_or_zero(&(pose.origin() - cube.face_center(f, rotation)));
                    n.dot(&to_cam) >= cos_max
                })
                .collect();
            cube.markers()
                .filter(|&(_, f, m)| visible[f] && in_view(cube.marker_position(f, m, rotation)))
                .map(|(i, _, _)| i)
                .collect()
        }
    }
}

/// The fraction of ball `i`'s silhouette, seen from `origin`, that no other ball hides: of
/// [`OCCLUSION_RAYS`] rays from `origin` spread evenly over the solid angle the ball subtends
/// (a sunflower pattern, equal areas), the share whose nearest hit is ball `i`. Rays are
/// intersected with the spheres exactly as the renderer casts its pixel rays. 1 when no other
/// ball's silhouette overlaps ball `i`'s (checked first, so unoccluded balls cost no rays); 0 if
/// `origin` is inside the ball.
pub fn visible_fraction(balls: &[crate::world::Ball], i: usize, origin: &Vec3) -> f64 {
    let b = &balls[i];
    let to = b.position - origin;
    let d = to.norm();
    if d <= b.radius {
        return 0.0;
    }
    let axis = to * (1.0 / d);
    let half = (b.radius / d).asin();
    // Balls whose silhouettes overlap this one's (angle between centres below the sum of the
    // half-angles).
    let rivals: Vec<&crate::world::Ball> = balls
        .iter()
        .enumerate()
        .filter(|&(j, o)| {
            let v = o.position - origin;
            let dj = v.norm();
            j != i
                && (dj <= o.radius
                    || axis.dot(&(v * (1.0 / dj))).clamp(-1.0, 1.0).acos()
                        < half + (o.radius / dj).asin())
        })
        .map(|(_, o)| o)
        .collect();
    if rivals.is_empty() {
        return 1.0;
    }
    // An orthonormal frame around the axis.
    let helper = if axis.z.abs() < 0.9 {
        Vec3::z()
    } else {
        Vec3::x()
    };
    let e1 = unit_or_zero(&axis.cross(&helper));
    let e2 = axis.cross(&e1);
    let hit = |c: &Vec3, r: f64, w: &Vec3| -> Option<f64> {
        let oc = origin - c;
        let bq = w.dot(&oc);
        let disc = bq * bq - (oc.dot(&oc) - r * r);
        (disc >= 0.0)
            .then(|| -bq - disc.sqrt())
            .filter(|&t| t > 0.0)
    };
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let cos_half = half.cos();
    let mut visible = 0usize;
    for k in 0..OCCLUSION_RAYS {
        // Equal solid angles: cos(theta) uniform over [cos(half), 1].
        let u = (k as f64 + 0.5) / OCCLUSION_RAYS as f64;
        let cos_t = 1.0 - u * (1.0 - cos_half);
        let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
        let (sp, cp) = (k as f64 * golden).sin_cos();
        let w = axis * cos_t + (e1 * cp + e2 * sp) * sin_t;
        let Some(t) = hit(&b.position, b.radius, &w) else {
            continue;
        };
        if rivals
            .iter()
            .all(|o| hit(&o.position, o.radius, &w).is_none_or(|to| to >= t))
        {
            visible += 1;
        }
    }
    visible as f64 / OCCLUSION_RAYS as f64
}

/// A readable name for a feature set.
fn label_of(world: &World, set: &[usize]) -> String {
    if set.is_empty() {
        return "nothing".to_string();
    }
    let list = |xs: &[usize], sep: &str| {
        xs.iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join(sep)
    };
    match world.scene() {
        Scene::Room { .. } => format!("balls {}", list(set, " ")),
        Scene::Turntable { cube, .. } => {
            let mut faces: Vec<usize> = cube
                .markers()
                .filter(|(i, _, _)| set.contains(&world.feature_id(*i)))
                .map(|(_, f, _)| f)
                .collect();
            faces.dedup();
            let complete = cube
                .markers()
                .all(|(i, f, _)| !faces.contains(&f) || set.contains(&world.feature_id(i)));
            let word = if faces.len() == 1 { "face" } else { "faces" };
            let mut label = format!("{word} {}", list(&faces, "+"));
            if !complete {
                label.push_str(&format!(" (markers {})", list(set, " ")));
            }
            label
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::SimActuator;
    use imsl_common::driver::ActuatorDriver;

    #[test]
    fn erf_matches_reference_values() {
        let cases = [
            (0.1, 0.112_462_916_018_284_9),
            (0.5, 0.520_499_877_813_046_5),
            (1.0, 0.842_700_792_949_714_9),
            (1.5, 0.966_105_146_475_310_8),
            (2.0, 0.995_322_265_018_952_7),
            (3.0, 0.999_977_909_503_001_4),
        ];
        for (x, want) in cases {
            assert!(
                (erf(x) - want).abs() < 1.5e-7,
                "erf({x}) = {} vs {want}",
                erf(x)
            );
            assert!((erf(-x) + want).abs() < 1.5e-7);
        }
        assert!(erf(0.0).abs() < 1.5e-7);
        for (x, want) in [
            (3.0, 2.209_049_699_858_544e-5),
            (4.0, 1.541_725_790_028_002e-8),
            (5.0, 1.537_459_794_428_035e-12),
        ] {
            assert!(
                ((erfc(x) - want) / want).abs() < 1.2e-7,
                "erfc({x}) = {} vs {want}",
                erfc(x)
            );
        }
        // Monotone and bounded on a fine grid.
        let mut prev = erfc(-6.0);
        for i in -599..=600 {
            let e = erfc(f64::from(i) / 100.0);
            assert!(e <= prev + 1e-15 && (0.0..=2.0).contains(&e));
            prev = e;
        }
        assert!((normal_cdf(1.959_963_984_540_054) - 0.975).abs() < 1e-7);
    }

    #[test]
    fn the_paper_room_has_six_aspects_over_the_bins_and_one_stochastic_bin() {
        let world = World::from_arg("room").unwrap();
        let truth = Truth::new(&world);
        assert_eq!(truth.aspects().len(), 6, "{:?}", truth.aspects());
        assert_eq!(truth.segments().len(), 6, "each aspect is one pan interval");
        for a in truth.aspects() {
            assert!(a.features.len() >= 2, "{a:?}");
        }
        // Every aspect is the likely outcome of some action, and every segment holds a bin.
        for s in 0..6 {
            let best = (0..truth.n_actions())
                .map(|a| truth.move_distribution(a)[s])
                .fold(0.0, f64::max);
            assert!(best > 0.8, "aspect {s} reached with at most {best}");
        }
        // Minimal noise: every bin lies at least 5 sigma inside its segment, except bin -0.7,
        // one sigma before ball 2 leaves the view.
        let sigma = world.actuator().noise_std;
        for (a, &theta) in world.actions().iter().enumerate() {
            let margin = truth
                .segments()
                .iter()
                .flat_map(|g| [g.lo, g.hi])
                .filter(|b| *b > -0.85 && *b < 0.25)
                .map(|b| (b - theta).abs())
                .fold(f64::INFINITY, f64::min);
            let row = truth.move_distribution(a);
            if a == 1 {
                assert!(
                    (margin - sigma).abs() < 0.1 * sigma,
                    "bin {theta}: {margin}"
                );
                let (p0, p1) = (row[0], row[1]);
                assert!(
                    (p0 - 0.84).abs() < 0.01 && (p1 - 0.16).abs() < 0.01,
                    "{row:?}"
                );
            } else {
                assert!(
                    margin > 5.0 * sigma,
                    "bin {theta} is {margin} from a boundary"
                );
                assert!(row.iter().any(|&p| p > 1.0 - 1e-7), "{row:?}");
            }
        }
        // One boundary is an occlusion: ball 1 leaves the aspect while its centre stays in the
        // image, hidden behind the near ball 0.
        let Scene::Room { balls } = world.scene() else {
            panic!("not a room")
        };
        let occlusions: Vec<f64> = truth
            .segments()
            .windows(2)
            .filter(|w| {
                let (before, after) = (
                    &truth.aspects()[w[0].aspect].features,
                    &truth.aspects()[w[1].aspect].features,
                );
                before.contains(&1) && !after.contains(&1)
            })
            .map(|w| w[0].hi)
            .collect();
        assert_eq!(occlusions.len(), 1, "{occlusions:?}");
        let at = occlusions[0] + 0.01;
        let pose = world.camera_pose(at);
        let uv = pose.project(&world.camera(), &balls[1].position).unwrap();
        assert!(world.camera().inside(uv.x, uv.y, 24.0), "{uv:?}");
        assert!(visible_fraction(balls, 1, &pose.origin()) < MIN_VISIBLE);
        // Ball 1 stays hidden from there to where it leaves the image.
        for n in 0..=40 {
            let theta = occlusions[0] + 1e-6 + (0.25 - occlusions[0]) * f64::from(n) / 40.0;
            assert!(!features_in_view(&world, theta).contains(&1), "pan {theta}");
        }
    }

    #[test]
    fn segment_lookup_agrees_with_the_direct_aspect() {
        for name in ["room", "room-noisy", "turntable"] {
            let world = World::from_arg(name).unwrap();
            let truth = Truth::new(&world);
            for n in 0..=2000 {
                let theta = -1.0 + 7.5 * f64::from(n) / 2000.0;
                let direct = truth.aspect_of(world.actuator().limit(theta));
                assert_eq!(truth.segment_aspect(theta), direct, "{name} at {theta}");
            }
            assert_eq!(truth.segment_aspect(f64::NAN), None);
        }
    }

    #[test]
    fn room_segments_are_the_ones_worlds_room_toml_lists() {
        // The table in the comment of worlds/room.toml (rounded to 1e-3 rad).
        let listed: [(f64, f64, &[usize]); 6] = [
            (-0.850, -0.695, &[0, 1, 2]),
            (-0.695, -0.553, &[0, 1]),
            (-0.553, -0.472, &[0, 1, 3]),
            (-0.472, -0.353, &[0, 3]),
            (-0.353, -0.247, &[0, 3, 4]),
            (-0.247, 0.250, &[3, 4]),
        ];
        let truth = Truth::new(&World::from_arg("room").unwrap());
        assert_eq!(truth.segments().len(), listed.len());
        for (g, (lo, hi, balls)) in truth.segments().iter().zip(listed) {
            assert!(
                (g.lo - lo).abs() <= 1e-3 && (g.hi - hi).abs() <= 1e-3,
                "{g:?}"
            );
            assert_eq!(truth.aspects()[g.aspect].features, balls, "{g:?}");
        }
    }

    /// At every bin of the paper's room (and 3 sigma either side), each visible ball is a clean
    /// blob: 6..30 px in radius, its silhouette at least 4 px from every other visible one or at
    /// at least half uncovered by it, and a hidden ball at most 15% visible.
    #[test]
    fn room_balls_at_the_bins_are_clean_blobs() {
        let world = World::from_arg("room").unwrap();
        let Scene::Room { balls } = world.scene() else {
            panic!("not a room")
        };
        let m = world.camera();
        let sigma = world.actuator().noise_std;
        for &bin in world.actions() {
            for theta in [bin - 3.0 * sigma, bin, bin + 3.0 * sigma] {
                let pose = world.camera_pose(theta);
                let seen = features_in_view(&world, theta);
                let disc = |i: usize| {
                    let c = pose.to_camera(&balls[i].position);
                    let uv = m.project(&c).unwrap();
                    (uv.x, uv.y, m.fx * balls[i].radius / c.z)
                };
                for &i in &seen {
                    let r = disc(i).2;
                    assert!((6.0..=30.0).contains(&r), "ball {i} radius {r} at {theta}");
                    for &j in seen.iter().filter(|&&j| j > i) {
                        let (a, b) = (disc(i), disc(j));
                        let gap = (a.0 - b.0).hypot(a.1 - b.1) - a.2 - b.2;
                        // Apart, or the farther one mostly uncovered.
                        let covered = [i, j]
                            .map(|k| visible_fraction(balls, k, &pose.origin()))
                            .into_iter()
                            .fold(1.0, f64::min);
                        assert!(
                            gap > 4.0 || covered >= MIN_VISIBLE,
                            "balls {i}, {j} {gap} px apart, {covered} visible, at {theta}"
                        );
                    }
                }
                for i in (0..balls.len()).filter(|i| !seen.contains(i)) {
                    let c = pose.to_camera(&balls[i].position);
                    let inside = m
                        .project(&c)
                        .is_some_and(|uv| m.inside(uv.x, uv.y, f64::from(world.border_px())));
                    if inside {
                        let f = visible_fraction(balls, i, &pose.origin());
                        assert!(f <= 0.15, "ball {i} {f} visible at {theta}");
                    }
                }
            }
        }
        // Colours repeat, and the two three-ball aspects on the right show the same colours at
        // nearly equal distances.
        let d = |i: usize, j: usize| (balls[i].position - balls[j].position).norm();
        assert_eq!(balls[2].color, balls[3].color);
        assert_eq!(balls[0].color, balls[4].color);
        assert!((d(0, 2) - d(0, 3)).abs() < 0.2);
    }

    /// Two balls seen from the origin: a near one sliding sideways across a far one. The
    /// visible fraction follows the overlap of their angular discs.
    #[test]
    fn visible_fraction_is_the_uncovered_share_of_the_silhouette() {
        use crate::world::Ball;
        let ball = |x: f64, y: f64, r: f64| Ball {
            position: Vec3::new(x, y, 0.0),
            radius: r,
            color: [1.0, 0.0, 0.0],
        };
        let origin = Vec3::zeros();
        // Far ball: angular radius asin(0.1 / 5) = 0.020; near ball asin(0.1 / 2) = 0.050.
        let (a_far, a_near) = ((0.1f64 / 5.0).asin(), (0.1f64 / 2.0).asin());
        // The area of overlap of two discs of radii r1, r2 with centres d apart.
        let lens = |r1: f64, r2: f64, d: f64| -> f64 {
            if d >= r1 + r2 {
                return 0.0;
            }
            if d <= (r1 - r2).abs() {
                return std::f64::consts::PI * r1.min(r2).powi(2);
            }
            let a1 = ((d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1)).acos();
            let a2 = ((d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2)).acos();
            r1 * r1 * (a1 - a1.sin() * a1.cos()) + r2 * r2 * (a2 - a2.sin() * a2.cos())
        };
        for n in 0..=30 {
            // Angle between the two centres, from 0 (behind) to past the sum of the radii.
            let sep = 0.08 * f64::from(n) / 30.0;
            let balls = [
                ball(5.0, 0.0, 0.1),
                ball(2.0 * sep.cos(), 2.0 * sep.sin(), 0.1),
            ];
            let f = visible_fraction(&balls, 0, &origin);
            let want = 1.0 - lens(a_far, a_near, sep) / (std::f64::consts::PI * a_far * a_far);
            assert!((f - want).abs() < 0.02, "separation {sep}: {f} vs {want}");
            // The near ball is never hidden by the far one.
            assert_eq!(visible_fraction(&balls, 1, &origin), 1.0);
        }
        // Inside a ball nothing is visible of it.
        assert_eq!(visible_fraction(&[ball(0.0, 0.0, 0.5)], 0, &origin), 0.0);
    }

    /// The renderer and the ground truth agree on occlusion: through the pans where the near
    /// ball 0 of the paper's room covers the far ball 1, the share of ball 1's pixels that the
    /// rendered frame shows is its visible fraction.
    #[test]
    fn rendered_pixels_of_an_occluded_ball_match_its_visible_fraction() {
        let quiet = |text: &str| {
            World::from_toml_str(
                &text
                    .replacen("rgb_std = 0.01", "rgb_std = 0.0", 1)
                    .replacen("depth_std = 0.001", "depth_std = 0.0", 1),
            )
            .unwrap()
        };
        let world = quiet(crate::world::ROOM_TOML);
        // The same room without ball 0.
        let entry = "[[balls]]\nposition = [0.605, -0.415, 1.134]\nradius = 0.05\n\
                     color = [1.0, 0.1, 0.1]\n";
        assert!(crate::world::ROOM_TOML.contains(entry));
        let bare = quiet(&crate::world::ROOM_TOML.replacen(entry, "", 1));
        let Scene::Room { balls } = world.scene() else {
            panic!("not a room")
        };
        let far = balls[1];
        // Pixels near ball 1's image whose depth is that of its front surface.
        let pixels = |w: &World, theta: f64| -> usize {
            let (h, payload) = crate::render::render_frame(w, theta, 0, 0);
            let frame = imsl_common::msg::FrameRef::new(&h, &payload);
            let c = w.camera_pose(theta).to_camera(&far.position);
            let uv = w.camera().project(&c).unwrap();
            let reach = w.camera().fx * far.radius / c.z + 2.0;
            let (lo, hi) = ((c.z - far.radius) * 1000.0, c.z * 1000.0 + 1.0);
            let mut n = 0;
            for j in 0..h.height {
                for i in 0..h.width {
                    let near = (f64::from(i) - uv.x).hypot(f64::from(j) - uv.y) <= reach;
                    let z = f64::from(frame.depth_raw(i, j));
                    n += usize::from(near && z >= lo && z <= hi);
                }
            }
            n
        };
        let mut partial = 0;
        for n in 0..=20 {
            let theta = -0.6 + 0.01 * f64::from(n);
            let f = visible_fraction(balls, 1, &world.camera_pose(theta).origin());
            let whole = pixels(&bare, theta);
            assert!(whole > 80, "ball 1 covers {whole} pixels at {theta}");
            let shown = pixels(&world, theta) as f64 / whole as f64;
            assert!(
                (shown - f).abs() < 0.08,
                "pan {theta}: rendered {shown}, truth {f}"
            );
            partial += usize::from(f > 0.1 && f < 0.9);
        }
        assert!(partial >= 3, "the sweep crosses the partial occlusion");
    }

    /// Perception sees what the truth says at every bin of the paper's room: the blobs of the
    /// rendered frame (three sensor-noise seeds) are the balls of the true aspect, no more.
    #[test]
    fn perceived_blobs_at_the_bins_are_the_true_aspect() {
        use imsl_common::msg::{FeatureSet, FrameRef};
        use imsl_common::perception::features::{FeatureExtractor, FeatureParams};
        let world = World::from_arg("room").unwrap();
        let Scene::Room { balls } = world.scene() else {
            panic!("not a room")
        };
        let params = FeatureParams {
            border_px: world.border_px(),
            ..FeatureParams::default()
        };
        let mut extractor = FeatureExtractor::new(params.validate().unwrap());
        for &theta in world.actions() {
            let pose = world.camera_pose(theta);
            let want = features_in_view(&world, theta);
            for seed in 0..3 {
                let (h, payload) = crate::render::render_frame(&world, theta, seed, 1);
                let mut out = FeatureSet::default();
                extractor
                    .extract(&FrameRef::new(&h, &payload), &mut out)
                    .unwrap();
                // Each blob is the ball whose projected centre is nearest, within its radius.
                let mut got: Vec<usize> = out
                    .features()
                    .iter()
                    .map(|f| {
                        let (i, d, r) = (0..balls.len())
                            .filter_map(|i| {
                                let c = pose.to_camera(&balls[i].position);
                                let uv = world.camera().project(&c)?;
                                let d = (uv.x - f64::from(f.x)).hypot(uv.y - f64::from(f.y));
                                Some((i, d, world.camera().fx * balls[i].radius / c.z))
                            })
                            .min_by(|a, b| a.1.total_cmp(&b.1))
                            .unwrap();
                        assert!(d < r, "blob {f:?} is {d} px from ball {i} at {theta}");
                        i
                    })
                    .collect();
                got.sort_unstable();
                assert_eq!(got, want, "pan {theta}, seed {seed}");
            }
        }
    }

    #[test]
    fn the_noisy_room_has_exactly_six_aspects_of_at_least_two_balls() {
        let world = World::from_arg("room-noisy").unwrap();
        let truth = Truth::new(&world);
        assert_eq!(truth.aspects().len(), 6, "{:?}", truth.aspects());
        assert_eq!(truth.segments().len(), 6, "each aspect is one pan interval");
        for a in truth.aspects() {
            assert!(a.features.len() >= 2, "{a:?}");
        }
        // Every aspect is the likely outcome of some action.
        for s in 0..6 {
            let best = (0..truth.n_actions())
                .map(|a| truth.move_distribution(a)[s])
                .fold(0.0, f64::max);
            assert!(best > 0.5, "aspect {s} reached with at most {best}");
        }
        // Every aspect interval is wide compared with the pan noise.
        for g in truth.segments() {
            assert!(g.hi - g.lo > 0.15, "{g:?}");
        }
        for (a, &theta) in world.actions().iter().enumerate() {
            assert!(truth.aspect_of(theta).is_some(), "action {a}");
        }
    }

    #[test]
    fn noisy_room_segments_are_the_ones_worlds_room_noisy_toml_lists() {
        // The table in the comment of worlds/room-noisy.toml (rounded to 1e-3 rad).
        let listed: [(f64, f64, &[usize]); 6] = [
            (-0.900, -0.619, &[0, 1]),
            (-0.619, -0.429, &[0, 1, 2]),
            (-0.429, -0.232, &[1, 2]),
            (-0.232, -0.035, &[1, 2, 3]),
            (-0.035, 0.120, &[2, 3]),
            (0.120, 0.300, &[2, 3, 4]),
        ];
        let truth = Truth::new(&World::from_arg("room-noisy").unwrap());
        assert_eq!(truth.segments().len(), listed.len());
        for (g, (lo, hi, balls)) in truth.segments().iter().zip(listed) {
            assert!(
                (g.lo - lo).abs() <= 1e-3 && (g.hi - hi).abs() <= 1e-3,
                "{g:?}"
            );
            assert_eq!(truth.aspects()[g.aspect].features, balls, "{g:?}");
        }
    }

    #[test]
    fn noisy_room_balls_are_well_sized_apart_and_unoccluded() {
        let world = World::from_arg("room-noisy").unwrap();
        let Scene::Room { balls } = world.scene() else {
            panic!("not a room")
        };
        let m = world.camera();
        let (lo, hi) = (-0.9, 0.3);
        for n in 0..=240 {
            let theta = lo + (hi - lo) * f64::from(n) / 240.0;
            let pose = world.camera_pose(theta);
            let discs: Vec<(f64, f64, f64)> = balls
                .iter()
                .filter_map(|b| {
                    let c = pose.to_camera(&b.position);
                    let uv = m.project(&c)?;
                    Some((uv.x, uv.y, m.fx * b.radius / c.z))
                })
                .collect();
            for &i in &features_in_view(&world, theta) {
                let r = discs[i].2;
                assert!(
                    (6.0..=17.5).contains(&r),
                    "ball {i} radius {r} px at pan {theta}"
                );
            }
            for i in 0..discs.len() {
                for j in i + 1..discs.len() {
                    let (a, b) = (discs[i], discs[j]);
                    let gap = (a.0 - b.0).hypot(a.1 - b.1) - a.2 - b.2;
                    assert!(
                        gap > 10.0,
                        "balls {i} and {j} {gap} px apart at pan {theta}"
                    );
                }
            }
        }
        // Some pairs are nearly equally far apart, and colours repeat.
        let d = |i: usize, j: usize| (balls[i].position - balls[j].position).norm();
        assert!((d(0, 1) - d(2, 3)).abs() < 0.05 && (d(1, 2) - d(0, 1)).abs() < 0.05);
        assert_eq!(balls[0].color, balls[3].color);
    }

    #[test]
    fn transition_rows_are_distributions_with_the_stuck_mass() {
        for name in ["room", "turntable"] {
            let world = World::from_arg(name).unwrap();
            let truth = Truth::new(&world);
            let p_stuck = world.actuator().p_stuck;
            let n = truth.aspects().len();
            for s in 0..n {
                for a in 0..truth.n_actions() {
                    let row = truth.transition(s, a);
                    assert_eq!(row.len(), n);
                    let sum: f64 = row.iter().sum();
                    assert!(
                        (sum - 1.0).abs() < 1e-12,
                        "{name} row ({s},{a}) sums to {sum}"
                    );
                    assert!(row.iter().all(|&p| p >= 0.0));
                    assert!(row[s] >= p_stuck - 1e-12);
                }
            }
            assert!(truth.transition(n, 0).is_empty());
            assert!(truth.transition(0, truth.n_actions()).is_empty());
        }
    }

    #[test]
    fn exact_room_matrix_matches_a_monte_carlo_estimate() {
        // 40 000 simulated commands per (s, a) pair through SimActuator and aspect_of; with
        // this many samples one binomial standard deviation is at most 0.0025, and we allow
        // 0.012 (about 5 sigma) per entry.
        monte_carlo_check("room-noisy", 40_000, 0.012);
        // The paper's room tests occlusion for every pose (rays through the silhouettes), so it
        // takes fewer samples: its one stochastic row (0.84 / 0.16) has a standard deviation of
        // 0.0058 at 4 000, and we allow 0.03 (about 5 sigma).
        monte_carlo_check("room", 4_000, 0.03);
    }

    #[test]
    fn exact_turntable_matrix_matches_a_monte_carlo_estimate() {
        monte_carlo_check("turntable", 20_000, 0.015);
    }

    fn monte_carlo_check(name: &str, samples: u64, tol: f64) {
        let world = World::from_arg(name).unwrap();
        let truth = Truth::new(&world);
        let n = truth.aspects().len();
        // A pose inside each aspect: the middle of its widest interval.
        let home: Vec<f64> = (0..n)
            .map(|s| {
                let g = truth
                    .segments()
                    .iter()
                    .filter(|g| g.aspect == s)
                    .max_by(|a, b| (a.hi - a.lo).total_cmp(&(b.hi - b.lo)))
                    .unwrap();
                0.5 * (g.lo + g.hi)
            })
            .collect();
        let mut act = SimActuator::new(&world, 11);
        let mut k = 0u64;
        for (s, &start) in home.iter().enumerate() {
            assert_eq!(truth.aspect_of(start), Some(s));
            for a in 0..truth.n_actions() {
                let mut counts = vec![0u64; n];
                for _ in 0..samples {
                    act.set_pose(start).unwrap();
                    let theta = act.execute(k, a as u32, world.actions()[a]).unwrap();
                    k += 1;
                    counts[truth
                        .aspect_of(theta)
                        .expect("a reachable pose has an aspect")] += 1;
                }
                let row = truth.transition(s, a);
                for t in 0..n {
                    let est = counts[t] as f64 / samples as f64;
                    assert!(
                        (est - row[t]).abs() <= tol,
                        "{name}: Pr({t}|{s},{a}) exact {} vs Monte Carlo {est}",
                        row[t]
                    );
                }
            }
        }
    }

    /// Relative actions: a long run of the simulated actuator under uniformly random actions
    /// (its pose in the stationary regime) counts true aspect transitions, which must match
    /// the truth's pose-averaged rows; the outcome of a turn depends on where in the aspect
    /// the cube stands, so rows are stochastic even where an absolute action's are not.
    #[test]
    fn relative_turntable_matrix_matches_a_long_random_walk() {
        // A turntable whose turns err by 0.05 rad (the built-in one turns exactly).
        let text = crate::world::TURNTABLE_RELATIVE_TOML.replacen(
            "noise_std = 0.0\n",
            "noise_std = 0.05\n",
            1,
        );
        assert_ne!(text, crate::world::TURNTABLE_RELATIVE_TOML);
        let world = World::from_toml_str(&text).unwrap();
        let truth = Truth::new(&world);
        assert_eq!(truth.aspects().len(), 8);
        let counts = random_walk_counts(&world, &truth, 400_000, 5);
        let mut worst = 0.0f64;
        for (s, rows) in counts.iter().enumerate() {
            for (a, c) in rows.iter().enumerate() {
                let total: u64 = c.iter().sum();
                assert!(total > 5_000, "({s}, {a}) seen {total} times");
                let row = truth.transition(s, a);
                assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                for t in 0..c.len() {
                    let est = c[t] as f64 / total as f64;
                    worst = worst.max((est - row[t]).abs());
                }
            }
        }
        // At most ~16 000 samples a row: one standard deviation is at most 0.008 at 5 000.
        assert!(worst < 0.03, "largest error {worst}");
        // An eighth turn from a face-on aspect (1.03 rad wide) lands on the face pair beside it
        // (0.54 rad wide) or beyond it on either face, depending on where within the face-on
        // aspect the cube stands.
        let s = truth.aspect_of(0.0).unwrap();
        let row = truth.transition(s, 2);
        assert_eq!(row.iter().filter(|&&p| p > 0.2).count(), 3, "{row:?}");
        assert!(
            row[s] > 0.2,
            "the turn may stay in the face-on aspect: {row:?}"
        );
        // The marginal move rows are distributions.
        for a in 0..truth.n_actions() {
            assert!((truth.move_distribution(a).iter().sum::<f64>() - 1.0).abs() < 1e-9);
        }
    }

    /// Noise-free relative turns of pi/4 multiples from 0 (the built-in world's) stay on the
    /// aspect centres: the truth's rows are one-hot and the walk never leaves them.
    #[test]
    fn noise_free_relative_turns_stay_on_their_poses() {
        let world = World::from_arg("turntable-relative").unwrap();
        assert_eq!(
            (world.actuator().noise_std, world.actuator().p_stuck),
            (0.0, 0.0)
        );
        let truth = Truth::new(&world);
        let counts = random_walk_counts(&world, &truth, 20_000, 1);
        for (s, rows) in counts.iter().enumerate() {
            for (a, c) in rows.iter().enumerate() {
                let row = truth.transition(s, a);
                let t = row.iter().position(|&p| p == 1.0).expect("one-hot");
                let total: u64 = c.iter().sum();
                assert!(total > 0 && c[t] == total, "({s}, {a}): {c:?} vs {row:?}");
            }
        }
    }

    /// `[s][a][s']` counts of true-aspect transitions along a walk of `steps` uniformly random
    /// actions of the simulated actuator.
    fn random_walk_counts(
        world: &World,
        truth: &Truth,
        steps: u64,
        seed: u64,
    ) -> Vec<Vec<Vec<u64>>> {
        use rand::RngExt;
        let n = truth.aspects().len();
        let na = truth.n_actions();
        let mut counts = vec![vec![vec![0u64; n]; na]; n];
        let mut act = SimActuator::new(world, seed);
        let mut rng = imsl_common::rng::stream_rng(seed, imsl_common::rng::Stream::Learner, 0);
        let mut s = truth.segment_aspect(act.pose()).unwrap();
        for k in 0..steps {
            let a = rng.random_range(0..na);
            let theta = act.execute(k, a as u32, world.actions()[a]).unwrap();
            let t = truth.segment_aspect(theta).unwrap();
            counts[s][a][t] += 1;
            s = t;
        }
        counts
    }

    #[test]
    fn the_turntable_has_exactly_its_face_and_face_pair_aspects() {
        let world = World::from_arg("turntable").unwrap();
        let Scene::Turntable { cube, .. } = world.scene() else {
            panic!("not a turntable")
        };
        let truth = Truth::new(&world);
        let face_markers = |faces: &[usize]| -> Vec<usize> {
            cube.markers()
                .filter(|(_, f, _)| faces.contains(f))
                .map(|(i, _, _)| i)
                .collect()
        };
        let mut want: Vec<Vec<usize>> = Vec::new();
        for f in 0..4 {
            want.push(face_markers(&[f]));
            want.push(face_markers(&[f, (f + 1) % 4]));
        }
        let mut got: Vec<Vec<usize>> = truth.aspects().iter().map(|a| a.features.clone()).collect();
        got.sort();
        want.sort();
        assert_eq!(got, want, "{:?}", truth.aspects());
        // Head-on and 45-degree bins show one and two faces.
        for (a, &theta) in world.actions().iter().enumerate() {
            let s = truth.aspect_of(theta).unwrap();
            let label = &truth.aspects()[s].label;
            if a % 2 == 0 {
                assert_eq!(label, &format!("face {}", a / 2));
            } else {
                let (f, g) = (a / 2, (a / 2 + 1) % 4);
                assert_eq!(label, &format!("faces {}+{}", f.min(g), f.max(g)));
            }
        }
        // Wrapping: a pose just below 2 pi is face 0's.
        assert_eq!(truth.aspect_of(TAU - 0.01), truth.aspect_of(0.0));
        assert_eq!(truth.aspect_of(-0.01), truth.aspect_of(0.0));
    }

    #[test]
    fn noise_free_actuators_give_deterministic_rows() {
        let text = crate::world::ROOM_NOISY_TOML
            .replacen("noise_std = 0.03", "noise_std = 0.0", 1)
            .replacen("p_stuck = 0.05", "p_stuck = 0.0", 1);
        let world = World::from_toml_str(&text).unwrap();
        let truth = Truth::new(&world);
        for (a, &theta) in world.actions().iter().enumerate() {
            let s = truth.aspect_of(theta).unwrap();
            let row = truth.transition(0, a);
            assert_eq!(row[s], 1.0);
            assert_eq!(row.iter().sum::<f64>(), 1.0);
        }
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #[test]
            fn erf_is_odd_bounded_and_monotone(x in -8.0f64..8.0, dx in 0.0f64..1.0) {
                prop_assert!((erf(x) + erf(-x)).abs() < 3e-7);
                prop_assert!((0.0..=2.0).contains(&erfc(x)));
                prop_assert!(erfc(x + dx) <= erfc(x) + 1e-15);
                prop_assert!((normal_cdf(x) + normal_cdf(-x) - 1.0).abs() < 3e-7);
            }
        }
    }
}
