//! The ground truth of a world over a run: one [`Truth`] per scene its `[[events]]` create,
//! all numbering the true aspects alike, and the one in force at a cycle.

use crate::truth::{TrueAspect, Truth};
use crate::world::World;

/// The truths of a world's epochs ([`World::epochs`]), sharing one aspect numbering.
#[derive(Clone, Debug)]
pub struct TruthTimeline {
    /// `(first cycle, truth)`, ordered by cycle, the first from cycle 0.
    epochs: Vec<(u64, Truth)>,
}

impl TruthTimeline {
    /// The truths of `world`'s scenes. Every truth lists the aspects of all scenes, in order of
    /// first appearance over the run (a world without events gives exactly [`Truth::new`]).
    pub fn new(world: &World) -> TruthTimeline {
        let scenes = world.epochs();
        if scenes.len() == 1 {
            return TruthTimeline {
                epochs: vec![(0, Truth::new(&scenes[0].1))],
            };
        }
        let mut union: Vec<TrueAspect> = Vec::new();
        for (_, w) in &scenes {
            union = Truth::with_known(w, &union).aspects().to_vec();
        }
        TruthTimeline {
            epochs: scenes
                .iter()
                .map(|(at, w)| (*at, Truth::with_known(w, &union)))
                .collect(),
        }
    }

    /// The truth in force at cycle `k` (the scene of every event with `at <= k`).
    pub fn at(&self, k: u64) -> &Truth {
        let i = self.epochs.partition_point(|(at, _)| *at <= k);
        &self.epochs[i.saturating_sub(1)].1
    }

    /// The truth of the first scene.
    pub fn first(&self) -> &Truth {
        &self.epochs[0].1
    }

    /// Every epoch: `(first cycle, truth)`.
    pub fn epochs(&self) -> &[(u64, Truth)] {
        &self.epochs
    }

    /// Number of true aspects over the run (the same in every epoch's truth).
    pub fn n_aspects(&self) -> usize {
        self.epochs[0].1.aspects().len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_truth_follows_the_events_with_one_numbering() {
        let room = World::from_arg("room").unwrap();
        let plain = TruthTimeline::new(&room);
        assert_eq!(plain.epochs().len(), 1);
        assert_eq!(plain.at(1_000_000).aspects(), Truth::new(&room).aspects());
        let text = format!(
            "{}\n[[events]]\nat = 100\nball = 4\nremove = true\n",
            crate::world::ROOM_TOML
        );
        let w = World::from_toml_str(&text).unwrap();
        let t = TruthTimeline::new(&w);
        assert_eq!(t.epochs().len(), 2);
        assert_eq!(t.at(99).aspects(), t.at(100).aspects());
        assert_eq!(t.n_aspects(), t.first().aspects().len());
        // Before the event, pan -0.3 shows balls 0 3 4; after it, balls 0 3, in both numbered
        // as the first scene numbered them.
        let label = |k: u64| {
            t.at(k).aspects()[t.at(k).aspect_of(-0.3).unwrap()]
                .label
                .clone()
        };
        assert_eq!(label(99), "balls 0 3 4");
        assert_eq!(label(100), "balls 0 3");
        let before = Truth::new(&room);
        let i03 = before
            .aspects()
            .iter()
            .position(|a| a.label == "balls 0 3")
            .unwrap();
        assert_eq!(t.at(100).aspect_of(-0.3), Some(i03));
    }

    #[test]
    fn the_camera_renders_the_scene_in_force() {
        use crate::drivers::SimCamera;
        use imsl_common::driver::CameraDriver;
        let text = format!(
            "{}\n[[events]]\nat = 3\nball = 4\nremove = true\n",
            crate::world::ROOM_TOML
        );
        let w = World::from_toml_str(&text).unwrap();
        let mut cam = SimCamera::new(&w, 1);
        let frame = |cam: &mut SimCamera, k: u64| {
            let mut h = cam.format();
            let mut p = vec![0u8; h.layout().len()];
            cam.capture(k, -0.3, &mut h, &mut p).unwrap();
            p
        };
        let room = World::from_arg("room").unwrap();
        assert!(frame(&mut cam, 2) == crate::render::render_frame(&room, -0.3, 1, 2).1);
        let after = crate::render::render_frame(&w.at_cycle(3), -0.3, 1, 3).1;
        assert!(frame(&mut cam, 3) == after);
        assert!(after != crate::render::render_frame(&room, -0.3, 1, 3).1);
    }
}
