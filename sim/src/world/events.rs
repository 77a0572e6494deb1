//! World events: `[[events]]` entries that move or remove a ball (room) or a marker
//! (turntable) at a control cycle, their validation, and the scene in force at a cycle.
//!
//! The scene at cycle `k` is a pure function of the base scene and the events: every event with
//! `at <= k` applied, in order of `at` (events of one cycle in file order). So a restarted
//! camera renders frame `k` from nothing but `k`, and ground truth is the truth of that scene.
//! A removed feature keeps its index: [`World::feature_id`] maps the features of a changed scene
//! back to the indices of the base world, so true aspects (sets of feature indices) mean the
//! same before and after an event.

use super::{Arr, Ball, Marker, RoomBox, Scene, World, WorldError};
use crate::geom::Vec3;
use serde::Deserialize;

/// One `[[events]]` entry as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct EventFile {
    at: i64,
    ball: Option<i64>,
    face: Option<i64>,
    marker: Option<i64>,
    position: Option<Vec<f64>>,
    remove: Option<bool>,
}

/// What an event acts on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EventTarget {
    /// Ball `i` of a room (its index in `[[balls]]`).
    Ball(usize),
    /// Marker `marker` of face `face` of a turntable's cube.
    Marker { face: usize, marker: usize },
}

/// What an event does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EventChange {
    /// Moved there: a ball's centre (world frame), or a marker's `[u, v, 0]` on its face.
    Move(Vec3),
    /// Taken out of the scene.
    Remove,
}

/// A validated world event.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldEvent {
    /// The first control cycle whose frame shows the change.
    pub at: u64,
    pub target: EventTarget,
    pub change: EventChange,
}

impl World {
    /// The world's events, in the order they apply (by `at`, file order within a cycle).
    pub fn events(&self) -> &[WorldEvent] {
        &self.events
    }

    /// The index in the base world of feature `i` of this world's scene (the same index unless
    /// an event removed an earlier feature).
    pub fn feature_id(&self, i: usize) -> usize {
        self.feature_ids.as_ref().map_or(i, |ids| ids[i])
    }

    /// The world as it stands at cycle `k`: the base scene with every event with `at <= k`
    /// applied, and no events left.
    pub fn at_cycle(&self, k: u64) -> World {
        let (scene, ids) = scene_at(&self.scene, &self.events, k);
        World {
            scene,
            feature_ids: ids,
            events: Vec::new(),
            ..self.clone()
        }
    }

    /// The distinct scenes of a run: `(first cycle, world at that cycle)`, the first from cycle
    /// 0, then one from each later `at`. A world without events has one epoch, itself.
    pub fn epochs(&self) -> Vec<(u64, World)> {
        if self.events.is_empty() {
            return vec![(0, self.clone())];
        }
        let mut starts = vec![0u64];
        starts.extend(self.events.iter().map(|e| e.at).filter(|&at| at > 0));
        starts.dedup();
        starts
            .into_iter()
            .map(|at| (at, self.at_cycle(at)))
            .collect()
    }
}

/// The scene with every event with `at <= k` applied, and the base indices of its features
/// (`None` when no feature was removed). Events must be ordered by `at`.
pub fn scene_at(base: &Scene, events: &[WorldEvent], k: u64) -> (Scene, Option<Vec<usize>>) {
    let active = events.iter().take_while(|e| e.at <= k);
    match base {
        Scene::Room { balls } => {
            let mut slots: Vec<Option<Ball>> = balls.iter().copied().map(Some).collect();
            for e in active {
                if let EventTarget::Ball(i) = e.target {
                    match e.change {
                        EventChange::Move(p) => {
                            if let Some(b) = slots[i].as_mut() {
                                b.position = p;
                            }
                        }
                        EventChange::Remove => slots[i] = None,
                    }
                }
            }
            let ids = removed_ids(slots.iter().map(Option::is_some));
            let balls = slots.into_iter().flatten().collect();
            (Scene::Room { balls }, ids)
        }
        Scene::Turntable { cube, platform } => {
            let mut faces: Vec<Vec<Option<Marker>>> = cube
                .faces
                .iter()
                .map(|ms| ms.iter().copied().map(Some).collect())
                .collect();
            for e in active {
                if let EventTarget::Marker { face, marker } = e.target {
                    match e.change {
                        EventChange::Move(p) => {
                            if let Some(m) = faces[face][marker].as_mut() {
                                m.u = p.x;
                                m.v = p.y;
                            }
                        }
                        EventChange::Remove => faces[face][marker] = None,
                    }
                }
            }
            let ids = removed_ids(faces.iter().flatten().map(Option::is_some));
            let mut cube = cube.clone();
            for (dst, src) in cube.faces.iter_mut().zip(faces) {
                *dst = src.into_iter().flatten().collect();
            }
            (
                Scene::Turntable {
                    cube,
                    platform: *platform,
                },
                ids,
            )
        }
    }
}

/// The indices of the present features, or `None` if all are present.
fn removed_ids(present: impl Iterator<Item = bool>) -> Option<Vec<usize>> {
    let present: Vec<bool> = present.collect();
    if present.iter().all(|&p| p) {
        return None;
    }
    Some((0..present.len()).filter(|&i| present[i]).collect())
}

/// Checks the `[[events]]` of a world whose scene, room and camera position are validated;
/// returns them ordered by `at` (stable). Errors name `events[i].KEY`.
pub(super) fn validate(
    files: &[EventFile],
    origin: &str,
    scene: &Scene,
    room: &RoomBox,
    camera_reach: (Vec3, f64),
) -> Result<Vec<WorldEvent>, WorldError> {
    let bad = |key: String, value: &dyn std::fmt::Display, expected: &str| WorldError::Invalid {
        origin: origin.to_string(),
        key,
        value: imsl_common::toml_keys::compact_numbers(&value.to_string()),
        expected: expected.to_string(),
    };
    let mut events = Vec::with_capacity(files.len());
    for (i, f) in files.iter().enumerate() {
        let key = |k: &str| format!("events[{i}].{k}");
        if f.at < 0 {
            return Err(bad(key("at"), &f.at, "a control cycle >= 0"));
        }
        let target = match scene {
            Scene::Room { balls } => {
                for (present, k) in [(f.face.is_some(), "face"), (f.marker.is_some(), "marker")] {
                    if present {
                        return Err(bad(key(k), &"a value", "no such key in a room (use ball)"));
                    }
                }
                let Some(b) = f.ball else {
                    return Err(bad(
                        key("ball"),
                        &"nothing",
                        "the index of a [[balls]] entry",
                    ));
                };
                if b < 0 || b as usize >= balls.len() {
                    let want = format!("a ball index from 0 to {}", balls.len() - 1);
                    return Err(bad(key("ball"), &b, &want));
                }
                EventTarget::Ball(b as usize)
            }
            Scene::Turntable { cube, .. } => {
                if f.ball.is_some() {
                    return Err(bad(
                        key("ball"),
                        &"a value",
                        "no such key on a turntable (use face and marker)",
                    ));
                }
                let (Some(face), Some(marker)) = (f.face, f.marker) else {
                    let k = if f.face.is_none() { "face" } else { "marker" };
                    return Err(bad(
                        key(k),
                        &"nothing",
                        "both face and marker on a turntable",
                    ));
                };
                if !(0..4).contains(&face) {
                    return Err(bad(key("face"), &face, "a face index from 0 to 3"));
                }
                let n = cube.faces[face as usize].len() as i64;
                if marker < 0 || marker >= n {
                    let want = format!("a marker index of faces[{face}], from 0 to {}", n - 1);
                    return Err(bad(key("marker"), &marker, &want));
                }
                EventTarget::Marker {
                    face: face as usize,
                    marker: marker as usize,
                }
            }
        };
        let change = match (&f.position, f.remove) {
            (Some(_), Some(_)) | (None, None) => {
                return Err(bad(
                    key("position"),
                    &"position and remove both or neither given",
                    "exactly one of position = [...] or remove = true",
                ));
            }
            (None, Some(false)) => {
                return Err(bad(key("remove"), &false, "remove = true (or position)"));
            }
            (None, Some(true)) => EventChange::Remove,
            (Some(p), None) => {
                let dims = match target {
                    EventTarget::Ball(_) => 3,
                    EventTarget::Marker { .. } => 2,
                };
                if p.len() != dims || !p.iter().all(|x| x.is_finite()) {
                    let want = if dims == 3 {
                        "three finite coordinates [x, y, z] (metres)"
                    } else {
                        "two finite coordinates [u, v] on the face (metres)"
                    };
                    return Err(bad(key("position"), &Arr(p), want));
                }
                EventChange::Move(Vec3::new(p[0], p[1], p.get(2).copied().unwrap_or(0.0)))
            }
        };
        events.push((
            i,
            WorldEvent {
                at: f.at as u64,
                target,
                change,
            },
        ));
    }
    events.sort_by_key(|(_, e)| e.at);
    // Each event must leave a valid scene: apply them in order and check what moved.
    for n in 0..events.len() {
        let (i, e) = events[n];
        let key = |k: &str| format!("events[{i}].{k}");
        let before: Vec<WorldEvent> = events[..n].iter().map(|(_, e)| *e).collect();
        let (now, ids) = scene_at(scene, &before, u64::MAX);
        let id = |j: usize| ids.as_ref().map_or(j, |ids| ids[j]);
        match (e.target, &now) {
            (EventTarget::Ball(b), Scene::Room { balls }) => {
                let Some(here) = (0..balls.len()).find(|&j| id(j) == b) else {
                    return Err(bad(key("ball"), &b, "a ball no earlier event removed"));
                };
                let EventChange::Move(p) = e.change else {
                    continue;
                };
                let r = balls[here].radius;
                let rv = Vec3::new(r, r, r);
                if !(room.contains(p - rv) && room.contains(p + rv)) {
                    return Err(bad(
                        key("position"),
                        &Arr(&[p.x, p.y, p.z]),
                        "a position where the ball fits inside the room",
                    ));
                }
                let (cam, reach) = camera_reach;
                if (p - cam).norm() <= r + reach {
                    return Err(bad(
                        key("position"),
                        &Arr(&[p.x, p.y, p.z]),
                        "a ball farther from the camera than its radius plus camera.min_range \
                         at every pan",
                    ));
                }
                if let Some(j) = (0..balls.len())
                    .find(|&j| j != here && (balls[j].position - p).norm() <= balls[j].radius + r)
                {
                    let want = format!("a position where the ball does not touch balls[{}]", id(j));
                    return Err(bad(key("position"), &Arr(&[p.x, p.y, p.z]), &want));
                }
            }
            (EventTarget::Marker { face, marker }, Scene::Turntable { .. }) => {
                let Scene::Turntable { cube: base, .. } = scene else {
                    continue;
                };
                let gone = ids.as_ref().is_some_and(|ids| {
                    let global = base.faces[..face].iter().map(Vec::len).sum::<usize>() + marker;
                    !ids.contains(&global)
                });
                if gone {
                    return Err(bad(
                        key("marker"),
                        &marker,
                        "a marker no earlier event removed",
                    ));
                }
                if let EventChange::Move(p) = e.change {
                    let half = base.size / 2.0;
                    let r = base.faces[face][marker].radius;
                    if p.x.abs() + r > half || p.y.abs() + r > half {
                        let want = format!(
                            "a position where the marker fits on the face (|u|, |v| + radius <= {half})"
                        );
                        return Err(bad(key("position"), &Arr(&[p.x, p.y]), &want));
                    }
                }
            }
            _ => {}
        }
    }
    Ok(events.into_iter().map(|(_, e)| e).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::truth::Truth;
    use crate::world::{ROOM_TOML, TURNTABLE_TOML, WorldKind};

    fn room_with_events(events: &str) -> Result<World, WorldError> {
        World::from_toml_str(&format!("{ROOM_TOML}\n{events}"))
    }

    fn key_of(events: &str) -> String {
        match room_with_events(events) {
            Ok(_) => panic!("expected an error for {events}"),
            Err(e) => {
                let text = e.to_string();
                assert!(!text.contains('\n'), "one line: {text}");
                e.key().to_string()
            }
        }
    }

    const MOVE_2: &str = "[[events]]\nat = 30\nball = 2\nposition = [1.6068, -2.4807, 1.8231]\n";
    const REMOVE_4: &str = "[[events]]\nat = 10\nball = 4\nremove = true\n";

    #[test]
    fn the_scene_at_a_cycle_applies_every_event_up_to_it() {
        let w = room_with_events(&format!("{MOVE_2}{REMOVE_4}")).unwrap();
        // Ordered by `at`, not by file order.
        assert_eq!(
            w.events().iter().map(|e| e.at).collect::<Vec<_>>(),
            [10, 30]
        );
        let Scene::Room { balls: base } = w.scene() else {
            panic!()
        };
        for k in [0, 9] {
            assert_eq!(w.at_cycle(k).scene(), w.scene(), "cycle {k}");
            assert_eq!(w.at_cycle(k).feature_id(4), 4);
        }
        for k in [10, 29] {
            let Scene::Room { balls } = w.at_cycle(k).at_cycle(k).scene().clone() else {
                panic!()
            };
            assert_eq!(balls.len(), 4);
            assert_eq!(&balls[..], &base[..4]);
        }
        for k in [30, 1000, u64::MAX] {
            let now = w.at_cycle(k);
            let Scene::Room { balls } = now.scene() else {
                panic!()
            };
            assert_eq!(balls.len(), 4);
            assert_eq!(balls[2].position, Vec3::new(1.6068, -2.4807, 1.8231));
            assert_eq!(balls[2].radius, base[2].radius);
            assert_eq!(
                (0..4).map(|i| now.feature_id(i)).collect::<Vec<_>>(),
                [0, 1, 2, 3]
            );
            assert!(now.events().is_empty());
        }
        let epochs = w.epochs();
        assert_eq!(
            epochs.iter().map(|(at, _)| *at).collect::<Vec<_>>(),
            [0, 10, 30]
        );
        assert_eq!(epochs[2].1, w.at_cycle(30));
        // A world without events is its one epoch.
        let room = World::from_arg("room").unwrap();
        assert_eq!(room.epochs(), vec![(0, room.clone())]);
        assert_eq!(room.at_cycle(5), room);
    }

    #[test]
    fn events_of_one_cycle_apply_together_and_at_zero_changes_the_first_scene() {
        let w = room_with_events(
            "[[events]]\nat = 0\nball = 4\nremove = true\n\
             [[events]]\nat = 0\nball = 3\nremove = true\n",
        )
        .unwrap();
        let epochs = w.epochs();
        assert_eq!(epochs.len(), 1);
        let Scene::Room { balls } = epochs[0].1.scene() else {
            panic!()
        };
        assert_eq!(balls.len(), 3);
    }

    #[test]
    fn the_truth_of_a_later_scene_keeps_the_base_feature_indices() {
        let w = room_with_events(REMOVE_4).unwrap();
        let after = Truth::new(&w.at_cycle(10));
        assert!(after.aspects().iter().all(|a| !a.features.contains(&4)));
        assert!(after.aspects().iter().any(|a| a.features == [0, 3]));
        // The moved ball shifts the boundary of balls 0 1 2 past pan bin -0.7.
        let m = room_with_events(MOVE_2).unwrap();
        let (before, after) = (Truth::new(&m), Truth::new(&m.at_cycle(30)));
        let bin = 1; // -0.7
        let label = |t: &Truth, s: usize| t.aspects()[s].label.clone();
        let top = |t: &Truth| {
            let row = t.move_distribution(bin);
            let s = (0..row.len())
                .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                .unwrap();
            (label(t, s), row[s])
        };
        let (l0, p0) = top(&before);
        let (l1, p1) = top(&after);
        assert_eq!(l0, "balls 0 1 2");
        assert!((p0 - 0.84).abs() < 0.02, "{p0}");
        assert_eq!(l1, "balls 0 1");
        assert!(p1 > 0.999_999, "{p1}");
        let names = |t: &Truth| {
            let mut v: Vec<String> = t.aspects().iter().map(|a| a.label.clone()).collect();
            v.sort();
            v
        };
        assert_eq!(names(&before), names(&after), "no aspect created or lost");
    }

    #[test]
    fn turntable_markers_move_and_go() {
        let text = format!(
            "{TURNTABLE_TOML}\n[[events]]\nat = 5\nface = 1\nmarker = 0\nremove = true\n\
             [[events]]\nat = 7\nface = 2\nmarker = 1\nposition = [0.0, 0.0]\n"
        );
        let w = World::from_toml_str(&text).unwrap();
        assert_eq!(w.kind(), WorldKind::Turntable);
        let n = w.feature_count();
        let later = w.at_cycle(7);
        assert_eq!(later.feature_count(), n - 1);
        let Scene::Turntable { cube, .. } = w.scene() else {
            panic!()
        };
        let first_of_face1 = cube.faces[0].len();
        assert_eq!(later.feature_id(first_of_face1), first_of_face1 + 1);
        let Scene::Turntable { cube: moved, .. } = later.scene() else {
            panic!()
        };
        assert_eq!((moved.faces[2][1].u, moved.faces[2][1].v), (0.0, 0.0));
    }

    #[test]
    fn each_bad_event_is_an_error_naming_the_key_and_the_event() {
        let cases: [(&str, &str); 12] = [
            (
                "[[events]]\nat = -1\nball = 0\nremove = true\n",
                "events[0].at",
            ),
            (
                "[[events]]\nat = 1\nball = 5\nremove = true\n",
                "events[0].ball",
            ),
            (
                "[[events]]\nat = 1\nball = -1\nremove = true\n",
                "events[0].ball",
            ),
            ("[[events]]\nat = 1\nremove = true\n", "events[0].ball"),
            ("[[events]]\nat = 1\nball = 0\n", "events[0].position"),
            (
                "[[events]]\nat = 1\nball = 0\nremove = true\nposition = [1.0, 1.0, 1.0]\n",
                "events[0].position",
            ),
            (
                "[[events]]\nat = 1\nball = 0\nremove = false\n",
                "events[0].remove",
            ),
            (
                "[[events]]\nat = 1\nball = 0\nposition = [1.0, 1.0]\n",
                "events[0].position",
            ),
            (
                "[[events]]\nat = 1\nball = 0\nposition = [90.0, 1.0, 1.0]\n",
                "events[0].position",
            ),
            (
                "[[events]]\nat = 1\nball = 0\nposition = [2.568, 0.236, 0.9]\n",
                "events[0].position",
            ),
            (
                "[[events]]\nat = 1\nball = 0\nface = 1\nremove = true\n",
                "events[0].face",
            ),
            (
                "[[events]]\nat = 2\nball = 0\nremove = true\n[[events]]\nat = 3\nball = 0\nposition = [1.0, 1.0, 1.0]\n",
                "events[1].ball",
            ),
        ];
        for (events, key) in cases {
            assert_eq!(key_of(events), key, "{events}");
        }
        // Unknown keys name the key path.
        let k = key_of("[[events]]\nat = 1\nball = 0\nremove = true\ncolour = 1\n");
        assert!(k.starts_with("events"), "{k}");
        // Turntables take face and marker, not ball.
        for (events, key) in [
            (
                "[[events]]\nat = 1\nball = 0\nremove = true\n",
                "events[0].ball",
            ),
            (
                "[[events]]\nat = 1\nface = 4\nmarker = 0\nremove = true\n",
                "events[0].face",
            ),
            (
                "[[events]]\nat = 1\nface = 0\nmarker = 99\nremove = true\n",
                "events[0].marker",
            ),
            (
                "[[events]]\nat = 1\nface = 0\nremove = true\n",
                "events[0].marker",
            ),
            (
                "[[events]]\nat = 1\nface = 0\nmarker = 0\nposition = [0.0, 0.0, 0.0]\n",
                "events[0].position",
            ),
            (
                "[[events]]\nat = 1\nface = 0\nmarker = 0\nposition = [5.0, 0.0]\n",
                "events[0].position",
            ),
        ] {
            let e = World::from_toml_str(&format!("{TURNTABLE_TOML}\n{events}")).unwrap_err();
            assert_eq!(e.key(), key, "{events}: {e}");
        }
    }
}
