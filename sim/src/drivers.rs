//! The simulated camera and actuator behind the `imsl_common::driver` traits.
//!
//! [`SimCamera`] renders the world at the pose the actuator reported for cycle `k`, with the
//! scene in force at `k` (a world's `[[events]]`: one renderer per scene);
//! [`SimActuator`] holds the current pose and moves it with the world's noise model, drawing
//! from `stream_rng(seed, Stream::Actuator, k)`, so a restarted actuator given the same pose
//! (see [`SimActuator::set_pose`]) reproduces its predecessor exactly.

use crate::render::Renderer;
use crate::world::{ActuatorModel, Motion, World};
use imsl_common::driver::{ActuatorDriver, CameraDriver, DriverFault};
use imsl_common::msg::{Fault, FrameHeader};
use imsl_common::rng::{Stream, standard_normal, stream_rng};
use rand::RngExt;

/// The simulated RGB-D camera of a world.
#[derive(Clone, Debug)]
pub struct SimCamera {
    renderer: Renderer,
    /// The renderers of the scenes after events: `(first cycle, renderer)`, by cycle.
    later: Vec<(u64, Renderer)>,
    seed: u64,
}

impl SimCamera {
    /// A camera rendering `world`, with sensor and scene noise drawn for run `seed`.
    pub fn new(world: &World, seed: u64) -> SimCamera {
        let mut epochs = world.epochs().into_iter();
        let first = epochs.next().map_or_else(|| world.clone(), |(_, w)| w);
        SimCamera {
            renderer: Renderer::new(&first),
            later: epochs.map(|(at, w)| (at, Renderer::new(&w))).collect(),
            seed,
        }
    }

    /// The renderer behind this camera (of the world's first scene).
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// The renderer of the scene in force at cycle `k`.
    pub fn renderer_at(&self, k: u64) -> &Renderer {
        let i = self.later.partition_point(|(at, _)| *at <= k);
        match i {
            0 => &self.renderer,
            i => &self.later[i - 1].1,
        }
    }
}

impl CameraDriver for SimCamera {
    fn describe(&self) -> String {
        let m = self.renderer.world().camera();
        format!(
            "sim camera ({}, {}x{})",
            self.renderer.world().name(),
            m.width,
            m.height
        )
    }

    fn format(&self) -> FrameHeader {
        self.renderer.format()
    }

    /// Renders frame `k` at pose `theta` and sets the header's size, intrinsics, depth scale,
    /// `theta` and `stamp.k` (its other stamp fields and the action are the caller's).
    fn capture(
        &mut self,
        k: u64,
        theta: f64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) -> Result<(), DriverFault> {
        let renderer = self.renderer_at(k);
        let need = renderer.layout().len();
        if payload.len() < need {
            return Err(DriverFault::new(
                Fault::Device,
                format!(
                    "frame buffer of {} bytes, the sim camera needs {need}",
                    payload.len()
                ),
            ));
        }
        if !theta.is_finite() {
            return Err(DriverFault::new(
                Fault::Device,
                format!("pose {theta} is not finite"),
            ));
        }
        renderer.render_into(theta, self.seed, k, header, payload);
        header.stamp.k = k;
        Ok(())
    }
}

/// The simulated pan head or turntable of a world.
#[derive(Clone, Debug)]
pub struct SimActuator {
    model: ActuatorModel,
    world: String,
    seed: u64,
    pose: f64,
}

impl SimActuator {
    /// An actuator at the world's initial pose, with noise drawn for run `seed`.
    pub fn new(world: &World, seed: u64) -> SimActuator {
        SimActuator {
            model: world.actuator().clone(),
            world: world.name().to_string(),
            seed,
            pose: world.initial_theta(),
        }
    }

    /// The current pose (radians).
    pub fn pose(&self) -> f64 {
        self.pose
    }

    /// Puts the actuator at `theta` (clamped to the pan limits or wrapped for a turntable),
    /// e.g. to restore the pose a replaced actuator process had reached.
    pub fn set_pose(&mut self, theta: f64) -> Result<(), DriverFault> {
        if !theta.is_finite() {
            return Err(DriverFault::new(
                Fault::Limit,
                format!("pose {theta} is not finite"),
            ));
        }
        self.pose = self.model.limit(theta);
        Ok(())
    }

    /// The noise model.
    pub fn model(&self) -> &ActuatorModel {
        &self.model
    }
}

impl ActuatorDriver for SimActuator {
    fn describe(&self) -> String {
        let m = &self.model;
        let motion = match m.motion {
            Motion::Pan { min, max } => format!("pan head, limits [{min}, {max}] rad"),
            Motion::Rotation => "turntable".to_string(),
        };
        format!(
            "sim actuator ({}: {motion}, noise {} rad, p_stuck {})",
            self.world, m.noise_std, m.p_stuck
        )
    }

    fn pose(&mut self) -> Result<f64, DriverFault> {
        Ok(self.pose)
    }

    /// Moves towards `theta` for command `k`: with probability `p_stuck` the pose does not
    /// change, otherwise it becomes `limit(theta + noise_std N(0, 1))`. The draws (a uniform,
    /// then a normal) come from `stream_rng(seed, Stream::Actuator, k)`. The action index is not
    /// needed: `theta` is the command.
    fn execute(&mut self, k: u64, _action: u32, theta: f64) -> Result<f64, DriverFault> {
        if !theta.is_finite() {
            return Err(DriverFault::new(
                Fault::Limit,
                format!("commanded pose {theta} is not finite"),
            ));
        }
        let mut rng = stream_rng(self.seed, Stream::Actuator, k);
        let stuck = rng.random::<f64>() < self.model.p_stuck;
        let normal = standard_normal(&mut rng);
        self.pose = self.model.settle(self.pose, theta, stuck, normal);
        Ok(self.pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use imsl_common::msg::FrameRef;

    #[test]
    fn actuator_is_reproducible_per_k_and_restorable() {
        let world = World::from_arg("room").unwrap();
        let mut a = SimActuator::new(&world, 3);
        assert_eq!(a.pose(), world.initial_theta());
        let path: Vec<f64> = (0..50)
            .map(|k| a.execute(k, 0, world.actions()[(k % 11) as usize]).unwrap())
            .collect();
        // A fresh actuator restored to the pose after step 24 continues identically.
        let mut b = SimActuator::new(&world, 3);
        b.set_pose(path[24]).unwrap();
        for k in 25..50 {
            assert_eq!(
                b.execute(k, 0, world.actions()[(k % 11) as usize]).unwrap(),
                path[k as usize]
            );
        }
        assert_eq!(ActuatorDriver::pose(&mut b).unwrap(), path[49]);
        // Another seed moves differently.
        let mut c = SimActuator::new(&world, 4);
        let other: Vec<f64> = (0..50)
            .map(|k| c.execute(k, 0, world.actions()[(k % 11) as usize]).unwrap())
            .collect();
        assert_ne!(path, other);
        assert!(a.execute(0, 0, f64::NAN).is_err());
        assert!(a.set_pose(f64::INFINITY).is_err());
    }

    /// The paper's room has minimal noise: no move sticks, and the residual error is 0.005 rad.
    #[test]
    fn the_paper_rooms_head_never_sticks() {
        let world = World::from_arg("room").unwrap();
        let mut a = SimActuator::new(&world, 9);
        let n = 20_000;
        let mut errs = Vec::new();
        for k in 0..n {
            a.set_pose(-0.5).unwrap();
            let got = a.execute(k, 5, -0.3).unwrap();
            assert_ne!(got, -0.5, "a stuck move");
            errs.push(got + 0.3);
        }
        let sd = (errs.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt();
        assert!((sd - 0.005).abs() < 0.0002, "pan noise {sd}");
    }

    #[test]
    fn actuator_noise_sticks_and_clamps() {
        let world = World::from_arg("room-noisy").unwrap();
        let mut a = SimActuator::new(&world, 9);
        let n = 20_000;
        let (mut stuck, mut errs) = (0usize, Vec::new());
        for k in 0..n {
            a.set_pose(-0.5).unwrap();
            let got = a.execute(k, 5, -0.3).unwrap();
            if got == -0.5 {
                stuck += 1;
            } else {
                errs.push(got + 0.3);
            }
        }
        let p = stuck as f64 / n as f64;
        assert!((p - 0.05).abs() < 0.006, "stuck rate {p}");
        let sd = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        assert!((sd - 0.03).abs() < 0.002, "pan noise {sd}");
        // Commands beyond the limits clamp.
        for k in 0..200 {
            let got = a.execute(k, 0, 2.0).unwrap();
            assert!(got <= 0.3);
        }
        assert!(a.describe().contains("pan head"));
    }

    #[test]
    fn camera_renders_at_the_reported_pose() {
        let world = World::from_arg("room").unwrap();
        let mut cam = SimCamera::new(&world, 1);
        let mut header = cam.format();
        assert_eq!((header.width, header.height), (320, 240));
        let mut payload = vec![0u8; header.layout().len()];
        cam.capture(4, -0.3, &mut header, &mut payload).unwrap();
        assert_eq!(header.stamp.k, 4);
        assert_eq!(header.theta, -0.3);
        let (h2, p2) = crate::render::render_frame(&world, -0.3, 1, 4);
        assert!(payload == p2);
        assert_eq!(
            FrameRef::new(&h2, &p2).depth_raw(10, 10),
            FrameRef::new(&header, &payload).depth_raw(10, 10)
        );
        let mut short = vec![0u8; 10];
        assert!(cam.capture(0, 0.0, &mut header, &mut short).is_err());
        assert!(cam.describe().contains("room"));
    }
}
