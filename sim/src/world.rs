//! World files: the TOML schema of a simulated world, its validation into [`World`], and the
//! built-in `room`, `room-noisy` and `turntable` worlds (embedded from `worlds/*.toml`).
//!
//! A file is parsed with serde (`deny_unknown_fields` everywhere), then checked once; every
//! error names the key path (`balls[2].radius`), the value found and what was expected. Code
//! behind a [`World`] does not re-check anything. Units: metres, radians, colours in [0, 1].
//! See [`crate::geom`] for the frames.

use crate::geom::{CameraModel, CameraPose, Vec3, rotate_z};
use serde::Deserialize;
use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::fmt::{self, Display};
use std::path::{Path, PathBuf};

mod events;
pub use events::{EventChange, EventTarget, WorldEvent, scene_at};

/// The built-in room world (the paper's simulated experiment, Fig. 2: field of view and
/// occlusion, minimal noise).
pub const ROOM_TOML: &str = include_str!("../../worlds/room.toml");
/// The built-in noisy room (stuck moves and pan noise; the robustness world).
pub const ROOM_NOISY_TOML: &str = include_str!("../../worlds/room-noisy.toml");
/// The built-in turntable world (the paper's real experiment, Fig. 4).
pub const TURNTABLE_TOML: &str = include_str!("../../worlds/turntable.toml");

/// The built-in turntable whose actions turn the cube from where it stands (`[actuator] mode =
/// "relative"`), so opposite faces are two or more actions apart.
pub const TURNTABLE_RELATIVE_TOML: &str = include_str!("../../worlds/turntable-relative.toml");

/// The built-in worlds: name and TOML text.
pub const BUILT_IN: [(&str, &str); 4] = [
    ("room", ROOM_TOML),
    ("room-noisy", ROOM_NOISY_TOML),
    ("turntable", TURNTABLE_TOML),
    ("turntable-relative", TURNTABLE_RELATIVE_TOML),
];

/// The names of the built-in worlds, for messages.
pub const BUILT_IN_NAMES: &str = "room, room-noisy, turntable, turntable-relative";

/// The TOML text of the built-in world called `name`, if there is one.
pub fn built_in(name: &str) -> Option<&'static str> {
    BUILT_IN.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Metres per depth unit of every simulated frame (millimetres).
pub const DEPTH_SCALE: f64 = 0.001;
/// Largest depth a `u16` millimetre value can carry (metres).
pub const MAX_DEPTH_M: f64 = 65.535;
/// Most spheres (balls plus distractors) a world may hold.
pub const MAX_SPHERES: usize = 64;
/// Most actions a world may define.
pub const MAX_ACTIONS: usize = 64;

/// A world file that could not be read or is not a valid world.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The file could not be read.
    #[error("cannot read world file {}: {source}{hint}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
        /// Extra advice (empty or starting with a separator).
        hint: String,
    },
    /// The text is not valid TOML or does not fit the schema.
    #[error("world {origin}: {key}: {message}")]
    Syntax {
        origin: String,
        key: String,
        message: String,
    },
    /// A value is out of range or inconsistent with another.
    #[error("world {origin}: {key} = {value}: expected {expected}")]
    Invalid {
        origin: String,
        key: String,
        value: String,
        expected: String,
    },
}

impl WorldError {
    /// The key path the error is about (`balls[2].radius`), empty for the whole file.
    pub fn key(&self) -> &str {
        match self {
            WorldError::Read { .. } => "",
            WorldError::Syntax { key, .. } | WorldError::Invalid { key, .. } => key,
        }
    }
}

/// Which kind of world this is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorldKind {
    /// Coloured balls in a room; the action pans the camera.
    Room,
    /// A marked cube on a turntable; the action rotates the turntable.
    Turntable,
}

/// Sensor noise of the simulated RGB-D camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorNoise {
    /// Standard deviation of additive noise on each colour channel (in [0, 1] units).
    pub rgb_std: f64,
    /// Standard deviation of depth noise at 1 m (metres); it grows with the square of depth.
    pub depth_std: f64,
}

/// The camera: intrinsics, mounting and range.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSpec {
    pub model: CameraModel,
    /// The point of the (vertical) pan axis the head turns about, in the world frame; with a
    /// zero `offset` also the optical centre.
    pub position: Vec3,
    /// The optical centre relative to `position` in the head frame at pose 0 (x along `yaw`,
    /// y to its left, z up). It turns with the pan, so a camera off the pan axis moves as it
    /// pans (as on a real pan-tilt or tilt-pan-tilt head) and nearer balls pass in front of
    /// farther ones.
    pub offset: Vec3,
    /// Heading at pose 0 (radians, counter-clockwise from the world x axis).
    pub yaw: f64,
    /// Downward tilt (radians).
    pub tilt: f64,
    /// Returns nearer than this (metres) read as no depth.
    pub min_range: f64,
    /// Returns farther than this (metres) read as no depth.
    pub max_range: f64,
    /// Perception's edge margin and the ground truth's "in view" margin (pixels).
    pub border_px: u32,
    pub noise: SensorNoise,
}

/// How the actuated degree of freedom moves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Motion {
    /// A pan head: the pose is clamped to its mechanical limits `[min, max]`.
    Pan { min: f64, max: f64 },
    /// A turntable: the pose wraps into `[0, 2 pi)`.
    Rotation,
}

/// The actuator: its action bins and noise model.
#[derive(Clone, Debug, PartialEq)]
pub struct ActuatorModel {
    /// Action bins: the commanded pose of each action index (radians, strictly increasing).
    pub actions: Vec<f64>,
    /// Pose before the first command.
    pub initial: f64,
    /// Standard deviation of the Gaussian error of the pose reached (radians).
    pub noise_std: f64,
    /// Probability that a command does not move the actuator at all.
    pub p_stuck: f64,
    pub motion: Motion,
    /// Whether an action's value is the pose to take or a turn from the pose it stands at.
    pub mode: ActuatorMode,
}

/// What an action's value means (`[actuator] mode`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActuatorMode {
    /// The value is the pose to take (the paper's worlds).
    #[default]
    Absolute,
    /// The value is a turn from the current pose: clamped at a pan head's limits, wrapped for a
    /// turntable.
    Relative,
}

impl ActuatorModel {
    /// The pose the device can really take nearest to `theta`: clamped to the pan limits, or
    /// wrapped into `[0, 2 pi)` for a turntable.
    pub fn limit(&self, theta: f64) -> f64 {
        match self.motion {
            Motion::Pan { min, max } => theta.clamp(min, max),
            Motion::Rotation => {
                let w = theta.rem_euclid(TAU);
                // rem_euclid can round up to exactly TAU for tiny negative inputs.
                if w >= TAU { 0.0 } else { w }
            }
        }
    }

    /// The pose reached from `previous` for `command`: unchanged when `stuck`, otherwise
    /// `limit(target + noise_std * normal)` where `normal` is a standard normal draw and the
    /// target is [`ActuatorModel::target`].
    pub fn settle(&self, previous: f64, command: f64, stuck: bool, normal: f64) -> f64 {
        if stuck {
            previous
        } else {
            self.limit(self.target(previous, command) + self.noise_std * normal)
        }
    }

    /// The pose a command aims at from `previous`: `command` itself in absolute mode,
    /// `previous + command` in relative mode (before noise and limits).
    pub fn target(&self, previous: f64, command: f64) -> f64 {
        match self.mode {
            ActuatorMode::Absolute => command,
            ActuatorMode::Relative => previous + command,
        }
    }
}

/// The point light and ambient term.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    pub position: Vec3,
    /// Diffuse intensity of the point light (no distance falloff).
    pub intensity: f64,
    /// Ambient intensity.
    pub ambient: f64,
}

/// The room: an axis-aligned box whose inside is rendered (floor, walls, ceiling).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoomBox {
    pub min: Vec3,
    pub max: Vec3,
    pub wall_color: [f64; 3],
    pub floor_color: [f64; 3],
    pub ceiling_color: [f64; 3],
}

impl RoomBox {
    /// Whether `p` lies strictly inside the box.
    pub fn contains(&self, p: Vec3) -> bool {
        p.x > self.min.x
            && p.x < self.max.x
            && p.y > self.min.y
            && p.y < self.max.y
            && p.z > self.min.z
            && p.z < self.max.z
    }
}

/// A coloured ball (a feature of the room).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ball {
    pub position: Vec3,
    pub radius: f64,
    pub color: [f64; 3],
}

/// A coloured disc marker on a cube face (a feature of the turntable world).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Marker {
    /// Position on the face from its centre (metres): `u` to the right seen from outside the
    /// face, `v` up.
    pub u: f64,
    pub v: f64,
    pub radius: f64,
    pub color: [f64; 3],
}

/// The cube on the turntable. At turntable angle 0 face `i` has its outward normal at azimuth
/// `pi - i pi/2` (face 0 faces -x, face 1 +y, face 2 +x, face 3 -y), so face `i` faces the -x
/// direction at angle `i pi/2`; a positive angle turns the cube counter-clockwise seen from
/// above, about the vertical axis through its centre.
#[derive(Clone, Debug, PartialEq)]
pub struct Cube {
    /// Edge length (metres).
    pub size: f64,
    pub center: Vec3,
    pub color: [f64; 3],
    /// A face counts as visible (for the ground truth) while the angle between its outward
    /// normal and the direction from its centre to the camera is below this (radians).
    pub max_view_angle: f64,
    /// The markers of the four side faces.
    pub faces: [Vec<Marker>; 4],
}

impl Cube {
    /// Outward normal of side face `face` at turntable angle 0.
    pub fn face_normal0(face: usize) -> Vec3 {
        let az = PI - face as f64 * FRAC_PI_2;
        Vec3::new(az.cos(), az.sin(), 0.0)
    }

    /// Right-hand direction on side face `face` (seen from outside) at turntable angle 0.
    pub fn face_right0(face: usize) -> Vec3 {
        (-Cube::face_normal0(face)).cross(&Vec3::new(0.0, 0.0, 1.0))
    }

    /// Number of markers on all faces.
    pub fn marker_count(&self) -> usize {
        self.faces.iter().map(Vec::len).sum()
    }

    /// Iterates over `(feature index, face, marker)` for every marker, faces in order.
    pub fn markers(&self) -> impl Iterator<Item = (usize, usize, &Marker)> {
        self.faces
            .iter()
            .enumerate()
            .flat_map(|(f, ms)| ms.iter().map(move |m| (f, m)))
            .enumerate()
            .map(|(i, (f, m))| (i, f, m))
    }

    /// World position of a marker centre at turntable angle `rotation`.
    pub fn marker_position(&self, face: usize, marker: &Marker, rotation: f64) -> Vec3 {
        let local = Cube::face_normal0(face) * (self.size / 2.0)
            + Cube::face_right0(face) * marker.u
            + Vec3::new(0.0, 0.0, marker.v);
        self.center + rotate_z(&local, rotation)
    }

    /// World position of the centre of side face `face` at turntable angle `rotation`.
    pub fn face_center(&self, face: usize, rotation: f64) -> Vec3 {
        self.center + rotate_z(&(Cube::face_normal0(face) * (self.size / 2.0)), rotation)
    }
}

/// The turntable's platform: a cylinder standing on the floor below the cube.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Platform {
    pub radius: f64,
    pub height: f64,
    pub color: [f64; 3],
}

/// Background distractor blobs: spheres placed per run, each present during episodes.
///
/// Time is split, per distractor, into blocks of `dwell` control cycles starting at a
/// per-run, per-distractor phase; a distractor is present throughout a block with probability
/// `p_visible`, independently per block. Presence is a pure function of the run's seed, the
/// distractor and the cycle, so a restarted camera renders frame `k` without history. A visible
/// episode lasts `dwell / (1 - p_visible)` cycles on average and an absence `dwell / p_visible`;
/// `dwell = 1` is an independent draw per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Distractors {
    pub count: usize,
    /// Radius range (metres).
    pub radius: [f64; 2],
    /// Box the centres are drawn from (world frame).
    pub region_min: Vec3,
    pub region_max: Vec3,
    /// Palette the colours are drawn from.
    pub colors: Vec<[f64; 3]>,
    /// Probability that a distractor is present in a given block (the long-run fraction of
    /// frames it is shown in).
    pub p_visible: f64,
    /// Block length in control cycles (at least 1).
    pub dwell: u64,
}

/// Global lighting changes: brightness
/// `max(0, 1 + amplitude sin(2 pi k / period + phase) + jitter_std N(0, 1))` at cycle `k`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    pub amplitude: f64,
    /// Period of the "time of day" cycle, in control cycles.
    pub period: f64,
    pub phase: f64,
    /// Per-frame jitter of the brightness.
    pub jitter_std: f64,
}

/// Scene noise beyond the sensor: distractors and lighting. Disabled means no distractors and
/// constant brightness 1.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneNoise {
    pub enabled: bool,
    pub distractors: Distractors,
    pub lighting: Lighting,
}

/// What the world contains besides the room box.
#[derive(Clone, Debug, PartialEq)]
pub enum Scene {
    /// Balls; the features are the balls in order.
    Room { balls: Vec<Ball> },
    /// A cube on a turntable; the features are the markers, faces in order.
    Turntable {
        cube: Cube,
        platform: Option<Platform>,
    },
}

/// A validated world.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    name: String,
    camera: CameraSpec,
    actuator: ActuatorModel,
    light: Light,
    room: RoomBox,
    scene: Scene,
    noise: SceneNoise,
    confirm_views: Option<u32>,
    /// `[[events]]`, ordered by `at` (see [`World::at_cycle`]).
    events: Vec<WorldEvent>,
    /// Base-world indices of the scene's features after an event removed some (`None`: the
    /// identity).
    feature_ids: Option<Vec<usize>>,
}

impl World {
    /// A built-in world ([`BUILT_IN`]) or a world file at path `arg`.
    pub fn from_arg(arg: &str) -> Result<World, WorldError> {
        match built_in(arg) {
            Some(text) => World::parse(text, &format!("built-in {arg}")),
            None => World::load_with_hint(
                Path::new(arg),
                &format!(" (expected one of {BUILT_IN_NAMES} or the path of a world file)"),
            ),
        }
    }

    /// The world file at `path`.
    pub fn load(path: &Path) -> Result<World, WorldError> {
        World::load_with_hint(path, "")
    }

    fn load_with_hint(path: &Path, hint: &str) -> Result<World, WorldError> {
        let text = std::fs::read_to_string(path).map_err(|source| WorldError::Read {
            path: path.to_path_buf(),
            source,
            hint: hint.to_string(),
        })?;
        World::parse(&text, &path.display().to_string())
    }

    /// A world from TOML text (errors name the origin `<string>`).
    pub fn from_toml_str(text: &str) -> Result<World, WorldError> {
        World::parse(text, "<string>")
    }

    /// Parses a world file's text; errors name `origin` (the file it came from).
    pub fn from_toml_named(text: &str, origin: &str) -> Result<World, WorldError> {
        World::parse(text, origin)
    }

    fn parse(text: &str, origin: &str) -> Result<World, WorldError> {
        let file: WorldFile =
            imsl_common::toml_keys::parse(text).map_err(|e| WorldError::Syntax {
                origin: origin.to_string(),
                key: e.key,
                message: e.message,
            })?;
        Validator { origin }.world(file)
    }

    /// The world's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Room or turntable.
    pub fn kind(&self) -> WorldKind {
        match self.scene {
            Scene::Room { .. } => WorldKind::Room,
            Scene::Turntable { .. } => WorldKind::Turntable,
        }
    }

    /// The action bins: the commanded pose of each action index (radians).
    pub fn actions(&self) -> &[f64] {
        &self.actuator.actions
    }

    /// The pose before the first command (radians).
    pub fn initial_theta(&self) -> f64 {
        self.actuator.initial
    }

    /// Pinhole intrinsics and resolution of the frames.
    pub fn camera(&self) -> CameraModel {
        self.camera.model
    }

    /// Metres per depth unit of the frames (0.001: millimetres).
    pub fn depth_scale(&self) -> f64 {
        DEPTH_SCALE
    }

    /// Perception's edge margin in pixels, also the ground truth's "in view" margin.
    pub fn border_px(&self) -> u32 {
        self.camera.border_px
    }

    /// `[perception] confirm_views`: the sightings of a novel constellation before it becomes
    /// an aspect that this world is meant to be run with, if its file says (a run's
    /// `--confirm-views` overrides it).
    pub fn confirm_views(&self) -> Option<u32> {
        self.confirm_views
    }

    /// Whether [`crate::truth::Truth`] describes this world. Both kinds have a noise-free
    /// geometric truth; for a turntable with scene noise it ignores distractors and lighting.
    pub fn has_ground_truth(&self) -> bool {
        matches!(self.kind(), WorldKind::Room | WorldKind::Turntable)
    }

    /// The camera's full description.
    pub fn camera_spec(&self) -> &CameraSpec {
        &self.camera
    }

    /// The actuator's bins and noise model.
    pub fn actuator(&self) -> &ActuatorModel {
        &self.actuator
    }

    /// The point light.
    pub fn light(&self) -> &Light {
        &self.light
    }

    /// The room box.
    pub fn room(&self) -> &RoomBox {
        &self.room
    }

    /// Balls or cube.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Distractors and lighting changes.
    pub fn scene_noise(&self) -> &SceneNoise {
        &self.noise
    }

    /// The camera pose at actuator pose `theta`: panned by `theta` about the vertical axis
    /// through `camera.position` in a room, fixed for a turntable. The optical centre is
    /// `position + Rz(yaw) offset`, exactly `position` for a camera on the axis.
    pub fn camera_pose(&self, theta: f64) -> CameraPose {
        let yaw = match self.scene {
            Scene::Room { .. } => self.camera.yaw + theta,
            Scene::Turntable { .. } => self.camera.yaw,
        };
        let origin = if self.camera.offset == Vec3::zeros() {
            self.camera.position
        } else {
            self.camera.position + rotate_z(&self.camera.offset, yaw)
        };
        CameraPose::yaw_tilt(origin, yaw, self.camera.tilt)
    }

    /// The turntable angle at actuator pose `theta` (0 in a room).
    pub fn object_rotation(&self, theta: f64) -> f64 {
        match self.scene {
            Scene::Room { .. } => 0.0,
            Scene::Turntable { .. } => theta,
        }
    }

    /// Number of features (balls or markers).
    pub fn feature_count(&self) -> usize {
        match &self.scene {
            Scene::Room { balls } => balls.len(),
            Scene::Turntable { cube, .. } => cube.marker_count(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The file schema (private: only the validated World leaves this module).

fn d_width() -> u32 {
    640
}
fn d_height() -> u32 {
    480
}
fn d_focal() -> f64 {
    525.0
}
fn d_min_range() -> f64 {
    0.4
}
fn d_max_range() -> f64 {
    8.0
}
fn d_border() -> i64 {
    48
}
fn d_rgb_std() -> f64 {
    0.01
}
fn d_depth_std() -> f64 {
    0.001
}
fn d_pan_noise() -> f64 {
    0.03
}
fn d_p_stuck() -> f64 {
    0.05
}
fn d_intensity() -> f64 {
    0.8
}
fn d_ambient() -> f64 {
    0.2
}
fn d_wall() -> [f64; 3] {
    [0.12, 0.12, 0.12]
}
fn d_floor() -> [f64; 3] {
    [0.09, 0.09, 0.09]
}
fn d_cube_color() -> [f64; 3] {
    [0.1, 0.1, 0.1]
}
fn d_platform_color() -> [f64; 3] {
    [0.16, 0.16, 0.16]
}
fn d_view_angle() -> f64 {
    1.2
}
fn d_true() -> bool {
    true
}
fn d_period() -> f64 {
    500.0
}
fn d_dwell() -> i64 {
    1
}

/// Longest distractor block, in control cycles.
pub const MAX_DWELL: u64 = 1_000_000_000;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    name: String,
    kind: String,
    camera: CameraFile,
    actuator: ActuatorFile,
    light: LightFile,
    room: RoomFile,
    #[serde(default)]
    balls: Option<Vec<BallFile>>,
    #[serde(default)]
    cube: Option<CubeFile>,
    #[serde(default)]
    turntable: Option<PlatformFile>,
    #[serde(default)]
    noise: Option<NoiseFile>,
    #[serde(default)]
    perception: Option<PerceptionFile>,
    #[serde(default)]
    events: Option<Vec<events::EventFile>>,
}

/// `[perception]`: how this world is meant to be perceived (a run's options override it).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PerceptionFile {
    confirm_views: Option<i64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    #[serde(default = "d_width")]
    width: u32,
    #[serde(default = "d_height")]
    height: u32,
    #[serde(default = "d_focal")]
    fx: f64,
    #[serde(default = "d_focal")]
    fy: f64,
    cx: Option<f64>,
    cy: Option<f64>,
    position: [f64; 3],
    #[serde(default)]
    offset: [f64; 3],
    #[serde(default)]
    yaw: f64,
    #[serde(default)]
    tilt: f64,
    #[serde(default = "d_min_range")]
    min_range: f64,
    #[serde(default = "d_max_range")]
    max_range: f64,
    #[serde(default = "d_border")]
    border_px: i64,
    #[serde(default)]
    noise: SensorNoiseFile,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SensorNoiseFile {
    #[serde(default = "d_rgb_std")]
    rgb_std: f64,
    #[serde(default = "d_depth_std")]
    depth_std: f64,
}

impl Default for SensorNoiseFile {
    fn default() -> Self {
        SensorNoiseFile {
            rgb_std: d_rgb_std(),
            depth_std: d_depth_std(),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ActuatorFile {
    actions: Vec<f64>,
    initial: Option<f64>,
    #[serde(default = "d_pan_noise")]
    noise_std: f64,
    #[serde(default = "d_p_stuck")]
    p_stuck: f64,
    limits: Option<[f64; 2]>,
    #[serde(default)]
    mode: ActuatorMode,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LightFile {
    position: [f64; 3],
    #[serde(default = "d_intensity")]
    intensity: f64,
    #[serde(default = "d_ambient")]
    ambient: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RoomFile {
    min: [f64; 3],
    max: [f64; 3],
    #[serde(default = "d_wall")]
    wall_color: [f64; 3],
    #[serde(default = "d_floor")]
    floor_color: [f64; 3],
    ceiling_color: Option<[f64; 3]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BallFile {
    position: [f64; 3],
    radius: f64,
    color: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CubeFile {
    size: f64,
    center: [f64; 3],
    #[serde(default = "d_cube_color")]
    color: [f64; 3],
    #[serde(default = "d_view_angle")]
    max_view_angle: f64,
    faces: Vec<FaceFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FaceFile {
    markers: Vec<MarkerFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MarkerFile {
    position: [f64; 2],
    radius: f64,
    color: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PlatformFile {
    radius: f64,
    height: f64,
    #[serde(default = "d_platform_color")]
    color: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NoiseFile {
    #[serde(default = "d_true")]
    enabled: bool,
    #[serde(default)]
    distractors: Option<DistractorsFile>,
    #[serde(default)]
    lighting: Option<LightingFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DistractorsFile {
    count: i64,
    radius: [f64; 2],
    region_min: [f64; 3],
    region_max: [f64; 3],
    colors: Vec<[f64; 3]>,
    p_visible: f64,
    #[serde(default = "d_dwell")]
    dwell: i64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LightingFile {
    #[serde(default)]
    amplitude: f64,
    #[serde(default = "d_period")]
    period: f64,
    #[serde(default)]
    phase: f64,
    #[serde(default)]
    jitter_std: f64,
}

// ---------------------------------------------------------------------------------------------
// Validation.

/// Formats a float array as TOML writes it.
struct Arr<'a>(&'a [f64]);

impl Display for Arr<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[")?;
        for (i, x) in self.0.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(f, "{x}")?;
        }
        write!(f, "]")
    }
}

struct Validator<'a> {
    origin: &'a str,
}

type R<T> = Result<T, WorldError>;

impl Validator<'_> {
    fn bad(
        &self,
        key: impl Into<String>,
        value: impl Display,
        expected: impl Display,
    ) -> WorldError {
        WorldError::Invalid {
            origin: self.origin.to_string(),
            key: key.into(),
            value: imsl_common::toml_keys::compact_numbers(&value.to_string()),
            expected: expected.to_string(),
        }
    }

    /// A finite number in `[lo, hi]`.
    fn range(&self, key: &str, x: f64, lo: f64, hi: f64, what: &str) -> R<f64> {
        if x.is_finite() && x >= lo && x <= hi {
            Ok(x)
        } else {
            Err(self.bad(key, x, format!("{what} in [{lo}, {hi}]")))
        }
    }

    /// A finite number in `(lo, hi]`.
    fn positive(&self, key: &str, x: f64, hi: f64, what: &str) -> R<f64> {
        if x.is_finite() && x > 0.0 && x <= hi {
            Ok(x)
        } else {
            Err(self.bad(key, x, format!("{what} greater than 0 and at most {hi}")))
        }
    }

    fn point(&self, key: &str, p: [f64; 3]) -> R<Vec3> {
        if p.iter().all(|x| x.is_finite()) {
            Ok(Vec3::from(p))
        } else {
            Err(self.bad(key, Arr(&p), "three finite coordinates (metres)"))
        }
    }

    fn color(&self, key: &str, c: [f64; 3]) -> R<[f64; 3]> {
        if c.iter().all(|x| x.is_finite() && (0.0..=1.0).contains(x)) {
            Ok(c)
        } else {
            Err(self.bad(key, Arr(&c), "an RGB colour with each channel in [0, 1]"))
        }
    }

    fn inside_room(&self, key: &str, p: Vec3, room: &RoomBox) -> R<()> {
        if room.contains(p) {
            Ok(())
        } else {
            Err(self.bad(
                key,
                Arr(&[p.x, p.y, p.z]),
                format!(
                    "a point inside the room box {} .. {}",
                    Arr(&[room.min.x, room.min.y, room.min.z]),
                    Arr(&[room.max.x, room.max.y, room.max.z])
                ),
            ))
        }
    }

    fn world(&self, f: WorldFile) -> R<World> {
        if f.name.trim().is_empty() {
            return Err(self.bad("name", format!("{:?}", f.name), "a non-empty name"));
        }
        let kind = match f.kind.as_str() {
            "room" => WorldKind::Room,
            "turntable" => WorldKind::Turntable,
            other => {
                return Err(self.bad("kind", format!("{other:?}"), "\"room\" or \"turntable\""));
            }
        };
        let room = self.room(&f.room)?;
        let camera = self.camera(&f.camera, &room)?;
        let actuator = self.actuator(&f.actuator, kind)?;
        let light = self.light(&f.light, &room)?;
        let scene = match kind {
            WorldKind::Room => {
                for (present, key) in [
                    (f.cube.is_some(), "cube"),
                    (f.turntable.is_some(), "turntable"),
                ] {
                    if present {
                        return Err(self.bad(key, "a table", "no such table in a room world"));
                    }
                }
                let balls = f.balls.as_deref().unwrap_or_default();
                Scene::Room {
                    balls: self.balls(balls, &room, &camera)?,
                }
            }
            WorldKind::Turntable => {
                if f.balls.is_some() {
                    return Err(self.bad("balls", "a list", "no balls in a turntable world"));
                }
                let Some(cube) = f.cube.as_ref() else {
                    return Err(self.bad("cube", "nothing", "a [cube] table in a turntable world"));
                };
                let cube = self.cube(cube, &room, &camera)?;
                let platform = match &f.turntable {
                    Some(p) => Some(self.platform(p, &cube, &room)?),
                    None => None,
                };
                Scene::Turntable { cube, platform }
            }
        };
        let noise = self.noise(f.noise.as_ref(), &room)?;
        let spheres = match &scene {
            Scene::Room { balls } => balls.len(),
            Scene::Turntable { .. } => 0,
        } + noise.distractors.count;
        if spheres > MAX_SPHERES {
            return Err(self.bad(
                "noise.distractors.count",
                noise.distractors.count,
                format!("at most {MAX_SPHERES} balls and distractors together"),
            ));
        }
        let confirm_views = match f.perception.as_ref().and_then(|p| p.confirm_views) {
            Some(n) if (1..=1000).contains(&n) => Some(n as u32),
            Some(n) => {
                return Err(self.bad("perception.confirm_views", n, "sightings from 1 to 1000"));
            }
            None => None,
        };
        let events = events::validate(
            f.events.as_deref().unwrap_or_default(),
            self.origin,
            &scene,
            &room,
            (camera.position, camera.min_range + camera.offset.norm()),
        )?;
        Ok(World {
            name: f.name,
            camera,
            actuator,
            light,
            room,
            scene,
            noise,
            confirm_views,
            events,
            feature_ids: None,
        })
    }

    fn room(&self, r: &RoomFile) -> R<RoomBox> {
        let min = self.point("room.min", r.min)?;
        let max = self.point("room.max", r.max)?;
        if !(min.x < max.x && min.y < max.y && min.z < max.z) {
            return Err(self.bad(
                "room.max",
                Arr(&r.max),
                "each coordinate greater than room.min's",
            ));
        }
        let wall_color = self.color("room.wall_color", r.wall_color)?;
        Ok(RoomBox {
            min,
            max,
            wall_color,
            floor_color: self.color("room.floor_color", r.floor_color)?,
            ceiling_color: self
                .color("room.ceiling_color", r.ceiling_color.unwrap_or(wall_color))?,
        })
    }

    fn camera(&self, c: &CameraFile, room: &RoomBox) -> R<CameraSpec> {
        if !(16..=8192).contains(&c.width) {
            return Err(self.bad(
                "camera.width",
                c.width,
                "an image width in [16, 8192] pixels",
            ));
        }
        if !(16..=8192).contains(&c.height) {
            return Err(self.bad(
                "camera.height",
                c.height,
                "an image height in [16, 8192] pixels",
            ));
        }
        let (w, h) = (f64::from(c.width), f64::from(c.height));
        let fx = self.positive("camera.fx", c.fx, 1e5, "a focal length in pixels")?;
        let fy = self.positive("camera.fy", c.fy, 1e5, "a focal length in pixels")?;
        let cx = self.range(
            "camera.cx",
            c.cx.unwrap_or((w - 1.0) / 2.0),
            0.0,
            w,
            "a pixel column",
        )?;
        let cy = self.range(
            "camera.cy",
            c.cy.unwrap_or((h - 1.0) / 2.0),
            0.0,
            h,
            "a pixel row",
        )?;
        let position = self.point("camera.position", c.position)?;
        self.inside_room("camera.position", position, room)?;
        let offset = self.point("camera.offset", c.offset)?;
        // Every optical centre the head can reach lies in this square around the axis.
        let reach = offset.xy().norm();
        let corners = [
            Vec3::new(-reach, -reach, offset.z),
            Vec3::new(reach, reach, offset.z),
        ];
        if reach > 2.0 || corners.iter().any(|c| !room.contains(position + c)) {
            return Err(self.bad(
                "camera.offset",
                Arr(&c.offset),
                "an optical centre at most 2 m from the pan axis and inside the room box at \
                 every pan",
            ));
        }
        let yaw = self.range("camera.yaw", c.yaw, -TAU, TAU, "an angle (radians)")?;
        let tilt = self.range("camera.tilt", c.tilt, -1.5, 1.5, "a tilt (radians)")?;
        let min_range = self.range("camera.min_range", c.min_range, 0.0, 10.0, "metres")?;
        let max_range = self.range("camera.max_range", c.max_range, 0.0, MAX_DEPTH_M, "metres")?;
        if max_range <= min_range {
            return Err(self.bad("camera.max_range", max_range, "more than camera.min_range"));
        }
        let max_border = i64::from(c.width.min(c.height) / 2 - 1);
        if !(0..=max_border).contains(&c.border_px) {
            return Err(self.bad(
                "camera.border_px",
                c.border_px,
                format!("a margin in [0, {max_border}] pixels"),
            ));
        }
        let noise = SensorNoise {
            rgb_std: self.range("camera.noise.rgb_std", c.noise.rgb_std, 0.0, 0.5, "a std")?,
            depth_std: self.range(
                "camera.noise.depth_std",
                c.noise.depth_std,
                0.0,
                0.1,
                "a depth std at 1 m (metres)",
            )?,
        };
        Ok(CameraSpec {
            model: CameraModel {
                width: c.width,
                height: c.height,
                fx,
                fy,
                cx,
                cy,
            },
            position,
            offset,
            yaw,
            tilt,
            min_range,
            max_range,
            border_px: c.border_px as u32,
            noise,
        })
    }

    fn actuator(&self, a: &ActuatorFile, kind: WorldKind) -> R<ActuatorModel> {
        if a.actions.is_empty() || a.actions.len() > MAX_ACTIONS {
            return Err(self.bad(
                "actuator.actions",
                Arr(&a.actions),
                format!("between 1 and {MAX_ACTIONS} action bins"),
            ));
        }
        for (i, &x) in a.actions.iter().enumerate() {
            if !x.is_finite() {
                return Err(self.bad(format!("actuator.actions[{i}]"), x, "a finite angle"));
            }
            if i > 0 && x <= a.actions[i - 1] {
                return Err(self.bad(
                    format!("actuator.actions[{i}]"),
                    x,
                    format!(
                        "more than the previous bin {} (strictly increasing)",
                        a.actions[i - 1]
                    ),
                ));
            }
        }
        let noise_std = self.range(
            "actuator.noise_std",
            a.noise_std,
            0.0,
            1.0,
            "a std (radians)",
        )?;
        let p_stuck = self.range("actuator.p_stuck", a.p_stuck, 0.0, 0.99, "a probability")?;
        let initial = a.initial.unwrap_or(match a.mode {
            ActuatorMode::Absolute => a.actions[0],
            ActuatorMode::Relative => 0.0,
        });
        let motion = match kind {
            WorldKind::Room => {
                let Some(lim) = a.limits else {
                    return Err(self.bad(
                        "actuator.limits",
                        "nothing",
                        "the pan head's mechanical limits [min, max] (radians)",
                    ));
                };
                if !(lim[0].is_finite() && lim[1].is_finite() && lim[0] < lim[1]) {
                    return Err(self.bad(
                        "actuator.limits",
                        Arr(&lim),
                        "finite [min, max], min < max",
                    ));
                }
                let within = format!("a pan within actuator.limits {}", Arr(&lim));
                let span = lim[1] - lim[0];
                let (a_lo, a_hi, a_what) = match a.mode {
                    ActuatorMode::Absolute => (lim[0], lim[1], within.clone()),
                    ActuatorMode::Relative => (
                        -span,
                        span,
                        format!("a relative pan within the span {span} of actuator.limits"),
                    ),
                };
                for (i, &x) in a.actions.iter().enumerate() {
                    self.range(&format!("actuator.actions[{i}]"), x, a_lo, a_hi, &a_what)?;
                }
                self.range("actuator.initial", initial, lim[0], lim[1], &within)?;
                Motion::Pan {
                    min: lim[0],
                    max: lim[1],
                }
            }
            WorldKind::Turntable => {
                if let Some(lim) = a.limits {
                    return Err(self.bad(
                        "actuator.limits",
                        Arr(&lim),
                        "no limits: a turntable turns freely",
                    ));
                }
                let (what, range) = match a.mode {
                    ActuatorMode::Absolute => {
                        ("an absolute turntable angle in [0, 2 pi)", 0.0..TAU)
                    }
                    ActuatorMode::Relative => {
                        ("a relative turn in (-2 pi, 2 pi)", -TAU + f64::EPSILON..TAU)
                    }
                };
                for (i, &x) in a.actions.iter().enumerate() {
                    if !range.contains(&x) {
                        return Err(self.bad(format!("actuator.actions[{i}]"), x, what));
                    }
                }
                if !(0.0..TAU).contains(&initial) {
                    return Err(self.bad("actuator.initial", initial, what));
                }
                Motion::Rotation
            }
        };
        Ok(ActuatorModel {
            actions: a.actions.clone(),
            initial,
            noise_std,
            p_stuck,
            motion,
            mode: a.mode,
        })
    }

    fn light(&self, l: &LightFile, room: &RoomBox) -> R<Light> {
        let position = self.point("light.position", l.position)?;
        self.inside_room("light.position", position, room)?;
        Ok(Light {
            position,
            intensity: self.range("light.intensity", l.intensity, 0.0, 10.0, "an intensity")?,
            ambient: self.range("light.ambient", l.ambient, 0.0, 1.0, "an ambient intensity")?,
        })
    }

    fn balls(&self, files: &[BallFile], room: &RoomBox, camera: &CameraSpec) -> R<Vec<Ball>> {
        if files.is_empty() {
            return Err(self.bad(
                "balls",
                "[]",
                "at least one [[balls]] entry in a room world",
            ));
        }
        let mut balls: Vec<Ball> = Vec::with_capacity(files.len());
        for (i, b) in files.iter().enumerate() {
            let key = |k: &str| format!("balls[{i}].{k}");
            let position = self.point(&key("position"), b.position)?;
            let radius = self.positive(&key("radius"), b.radius, 2.0, "a radius in metres")?;
            let color = self.color(&key("color"), b.color)?;
            let r = Vec3::new(radius, radius, radius);
            if !(room.contains(position - r) && room.contains(position + r)) {
                self.inside_room(&key("position"), position, room)?;
                return Err(self.bad(key("radius"), radius, "a ball that fits inside the room"));
            }
            // The optical centre stays within |offset| of camera.position.
            let reach = camera.offset.norm();
            if (position - camera.position).norm() <= radius + camera.min_range + reach {
                return Err(self.bad(
                    key("position"),
                    Arr(&b.position),
                    "a ball farther from the camera than its radius plus camera.min_range \
                     at every pan",
                ));
            }
            if let Some(j) = balls
                .iter()
                .position(|o| (o.position - position).norm() <= o.radius + radius)
            {
                return Err(self.bad(
                    key("position"),
                    Arr(&b.position),
                    format!("a ball that does not touch balls[{j}]"),
                ));
            }
            balls.push(Ball {
                position,
                radius,
                color,
            });
        }
        Ok(balls)
    }

    fn cube(&self, c: &CubeFile, room: &RoomBox, camera: &CameraSpec) -> R<Cube> {
        let size = self.positive("cube.size", c.size, 5.0, "an edge length in metres")?;
        let center = self.point("cube.center", c.center)?;
        let half = size / 2.0;
        // The cube sweeps a cylinder of radius half*sqrt(2) as it turns.
        let sweep = half * std::f64::consts::SQRT_2;
        let s = Vec3::new(sweep, sweep, half);
        if !(room.contains(center - s) && room.contains(center + s)) {
            self.inside_room("cube.center", center, room)?;
            return Err(self.bad(
                "cube.size",
                size,
                "a cube that fits inside the room as it turns",
            ));
        }
        let d = camera.position - center;
        if d.x.hypot(d.y) <= sweep + camera.min_range && d.z.abs() <= half + camera.min_range {
            return Err(self.bad(
                "camera.position",
                Arr(&[camera.position.x, camera.position.y, camera.position.z]),
                "a camera outside the volume the turning cube sweeps (plus camera.min_range)",
            ));
        }
        let color = self.color("cube.color", c.color)?;
        let max_view_angle = self.positive(
            "cube.max_view_angle",
            c.max_view_angle,
            FRAC_PI_2,
            "an angle in radians",
        )?;
        if c.faces.len() != 4 {
            return Err(self.bad(
                "cube.faces",
                c.faces.len(),
                "exactly 4 [[cube.faces]] entries",
            ));
        }
        let mut faces: [Vec<Marker>; 4] = Default::default();
        for (fi, face) in c.faces.iter().enumerate() {
            if face.markers.is_empty() || face.markers.len() > 8 {
                return Err(self.bad(
                    format!("cube.faces[{fi}].markers"),
                    face.markers.len(),
                    "between 1 and 8 markers",
                ));
            }
            for (mi, m) in face.markers.iter().enumerate() {
                let key = |k: &str| format!("cube.faces[{fi}].markers[{mi}].{k}");
                let radius = self.positive(&key("radius"), m.radius, half, "a radius in metres")?;
                let [u, v] = m.position;
                if !(u.is_finite() && v.is_finite())
                    || u.abs() + radius > half
                    || v.abs() + radius > half
                {
                    return Err(self.bad(
                        key("position"),
                        Arr(&m.position),
                        format!(
                            "a disc of radius {radius} inside the face: |u| and |v| at most {}",
                            half - radius
                        ),
                    ));
                }
                let color = self.color(&key("color"), m.color)?;
                if let Some(j) = faces[fi]
                    .iter()
                    .position(|o| (o.u - u).hypot(o.v - v) <= o.radius + radius)
                {
                    return Err(self.bad(
                        key("position"),
                        Arr(&m.position),
                        format!("a marker that does not touch cube.faces[{fi}].markers[{j}]"),
                    ));
                }
                faces[fi].push(Marker {
                    u,
                    v,
                    radius,
                    color,
                });
            }
        }
        Ok(Cube {
            size,
            center,
            color,
            max_view_angle,
            faces,
        })
    }

    fn platform(&self, p: &PlatformFile, cube: &Cube, room: &RoomBox) -> R<Platform> {
        let radius = self.positive("turntable.radius", p.radius, 5.0, "a radius in metres")?;
        let height = self.positive("turntable.height", p.height, 5.0, "a height in metres")?;
        let top = room.min.z + height;
        let bottom = cube.center.z - cube.size / 2.0;
        if bottom < top - 1e-9 {
            return Err(self.bad(
                "turntable.height",
                height,
                format!("a platform top (floor + height) at or below the cube's bottom {bottom} m"),
            ));
        }
        Ok(Platform {
            radius,
            height,
            color: self.color("turntable.color", p.color)?,
        })
    }

    fn noise(&self, n: Option<&NoiseFile>, room: &RoomBox) -> R<SceneNoise> {
        let none = Distractors {
            count: 0,
            radius: [0.0, 0.0],
            region_min: Vec3::zeros(),
            region_max: Vec3::zeros(),
            colors: Vec::new(),
            p_visible: 0.0,
            dwell: 1,
        };
        let steady = Lighting {
            amplitude: 0.0,
            period: d_period(),
            phase: 0.0,
            jitter_std: 0.0,
        };
        let Some(n) = n else {
            return Ok(SceneNoise {
                enabled: false,
                distractors: none,
                lighting: steady,
            });
        };
        let distractors = match &n.distractors {
            None => none,
            Some(d) => {
                let k = |s: &str| format!("noise.distractors.{s}");
                if !(0..=MAX_SPHERES as i64).contains(&d.count) {
                    return Err(self.bad(k("count"), d.count, format!("in [0, {MAX_SPHERES}]")));
                }
                let [r0, r1] = d.radius;
                if !(r0.is_finite() && r1.is_finite() && r0 > 0.0 && r0 <= r1 && r1 <= 2.0) {
                    return Err(self.bad(
                        k("radius"),
                        Arr(&d.radius),
                        "[min, max] with 0 < min <= max <= 2 (metres)",
                    ));
                }
                let region_min = self.point(&k("region_min"), d.region_min)?;
                let region_max = self.point(&k("region_max"), d.region_max)?;
                self.inside_room(&k("region_min"), region_min, room)?;
                self.inside_room(&k("region_max"), region_max, room)?;
                if !(region_min.x <= region_max.x
                    && region_min.y <= region_max.y
                    && region_min.z <= region_max.z)
                {
                    return Err(self.bad(
                        k("region_max"),
                        Arr(&d.region_max),
                        "each coordinate at least noise.distractors.region_min's",
                    ));
                }
                if d.count > 0 && d.colors.is_empty() {
                    return Err(self.bad(k("colors"), "[]", "at least one colour"));
                }
                if !(1..=MAX_DWELL as i64).contains(&d.dwell) {
                    return Err(self.bad(
                        k("dwell"),
                        d.dwell,
                        format!("a block length in control cycles in [1, {MAX_DWELL}]"),
                    ));
                }
                let mut colors = Vec::with_capacity(d.colors.len());
                for (i, c) in d.colors.iter().enumerate() {
                    colors.push(self.color(&format!("noise.distractors.colors[{i}]"), *c)?);
                }
                Distractors {
                    count: d.count as usize,
                    radius: d.radius,
                    region_min,
                    region_max,
                    colors,
                    p_visible: self.range(
                        &k("p_visible"),
                        d.p_visible,
                        0.0,
                        1.0,
                        "a probability",
                    )?,
                    dwell: d.dwell as u64,
                }
            }
        };
        let lighting = match &n.lighting {
            None => steady,
            Some(l) => Lighting {
                amplitude: self.range(
                    "noise.lighting.amplitude",
                    l.amplitude,
                    0.0,
                    0.95,
                    "a relative amplitude",
                )?,
                period: self.positive(
                    "noise.lighting.period",
                    l.period,
                    1e9,
                    "a period in cycles",
                )?,
                phase: self.range(
                    "noise.lighting.phase",
                    l.phase,
                    -TAU,
                    TAU,
                    "a phase (radians)",
                )?,
                jitter_std: self.range(
                    "noise.lighting.jitter_std",
                    l.jitter_std,
                    0.0,
                    0.5,
                    "a std",
                )?,
            },
        };
        Ok(SceneNoise {
            enabled: n.enabled,
            distractors,
            lighting,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err_of(text: &str) -> WorldError {
        match World::from_toml_str(text) {
            Ok(_) => panic!("expected an error"),
            Err(e) => e,
        }
    }

    /// The built-in noisy room (whose file has every key of a room) with `from` replaced by
    /// `to` (which must occur).
    fn room_with(from: &str, to: &str) -> String {
        assert!(
            ROOM_NOISY_TOML.contains(from),
            "room-noisy.toml lacks {from:?}"
        );
        ROOM_NOISY_TOML.replacen(from, to, 1)
    }

    /// The built-in paper's room with `from` replaced by `to` (which must occur).
    fn paper_room_with(from: &str, to: &str) -> String {
        assert!(ROOM_TOML.contains(from), "room.toml lacks {from:?}");
        ROOM_TOML.replacen(from, to, 1)
    }

    #[test]
    fn built_in_worlds_load() {
        let room = World::from_arg("room").unwrap();
        assert_eq!(room.name(), "room");
        assert_eq!(room.kind(), WorldKind::Room);
        assert_eq!(room.actions().len(), 11);
        for (i, a) in room.actions().iter().enumerate() {
            assert!((a - (-0.8 + 0.1 * i as f64)).abs() < 1e-12);
        }
        assert_eq!(room.camera().width, 320);
        assert_eq!(room.depth_scale(), 0.001);
        assert_eq!(room.border_px(), 24);
        assert!(room.has_ground_truth());
        // The paper's room: minimal noise, the camera off the pan axis.
        assert_eq!(room.actuator().p_stuck, 0.0);
        assert_eq!(room.actuator().noise_std, 0.005);
        assert_eq!(room.camera_spec().offset, Vec3::new(0.2, 0.0, 0.0));
        // The noisy room: the former built-in room, camera on the axis.
        let noisy = World::from_arg("room-noisy").unwrap();
        assert_eq!(noisy.name(), "room-noisy");
        assert_eq!(noisy.actions(), room.actions());
        assert_eq!(
            (noisy.actuator().p_stuck, noisy.actuator().noise_std),
            (0.05, 0.03)
        );
        assert_eq!(noisy.camera_spec().offset, Vec3::zeros());
        // Aspects at first sighting in the paper's room; the others leave it to the run.
        assert_eq!(room.confirm_views(), Some(1));
        assert_eq!(noisy.confirm_views(), None);
        let e = err_of(&paper_room_with("confirm_views = 1", "confirm_views = 0"));
        assert_eq!(e.key(), "perception.confirm_views", "{e}");
        let e = err_of(&paper_room_with("confirm_views = 1", "confirm = 1"));
        assert!(e.to_string().contains("confirm"), "{e}");
        assert_eq!(
            noisy.camera_pose(0.4).origin(),
            noisy.camera_spec().position
        );
        for (name, text) in BUILT_IN {
            assert_eq!(built_in(name), Some(text));
            assert!(BUILT_IN_NAMES.contains(name));
            assert_eq!(World::from_arg(name).unwrap().name(), name);
        }
        assert_eq!(built_in("cave"), None);
        let tt = World::from_arg("turntable").unwrap();
        assert_eq!(tt.kind(), WorldKind::Turntable);
        assert_eq!(tt.actions().len(), 8);
        for (i, a) in tt.actions().iter().enumerate() {
            assert!((a - i as f64 * std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        }
        let Scene::Turntable { cube, .. } = tt.scene() else {
            panic!("not a turntable")
        };
        for face in &cube.faces {
            assert!((2..=4).contains(&face.len()));
        }
        assert!(tt.scene_noise().enabled);
    }

    #[test]
    fn loads_from_a_path_and_names_missing_files() {
        let dir = std::env::temp_dir().join(format!("imsl-sim-world-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.toml");
        std::fs::write(&path, ROOM_TOML).unwrap();
        let w = World::from_arg(path.to_str().unwrap()).unwrap();
        assert_eq!(w, World::from_arg("room").unwrap());
        assert_eq!(World::load(&path).unwrap(), w);
        let missing = dir.join("missing.toml");
        let e = World::from_arg(missing.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("missing.toml") && e.contains("room, room-noisy"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unknown_keys_are_errors_naming_the_key() {
        let e = err_of(&room_with("[light]\n", "[light]\nbrightness = 3\n"));
        let s = e.to_string();
        assert_eq!(e.key(), "light.brightness", "{s}");
        assert!(s.contains("brightness") && s.contains("line"), "{s}");
        let e = err_of(&format!(
            "{ROOM_TOML}\n[[balls]]\nposition = [1.0, 0.0, 1.0]\nradius = 0.1\ncolor = [1, 0, 0]\nshine = 1\n"
        ));
        assert!(e.key().starts_with("balls["), "{e}");
        assert!(e.to_string().contains("shine"), "{e}");
        let e = err_of(&format!("{ROOM_TOML}\nextra = 1\n"));
        assert!(e.to_string().contains("extra"), "{e}");
    }

    #[test]
    fn bad_types_name_the_key_path() {
        let e = err_of(&room_with("radius = 0.08", "radius = \"big\""));
        assert!(
            e.key().starts_with("balls[") && e.key().ends_with("].radius"),
            "{e}"
        );
        let e = err_of(&room_with("width = 320", "width = -3"));
        assert_eq!(e.key(), "camera.width", "{e}");
        let e = err_of(&room_with("limits = [-0.9, 0.3]", "limits = [-0.9]"));
        assert_eq!(e.key(), "actuator.limits", "{e}");
    }

    #[test]
    fn out_of_range_values_name_key_value_and_expectation() {
        let e = err_of(&room_with("radius = 0.08", "radius = -0.08"));
        let s = e.to_string();
        assert!(e.key().ends_with("].radius"), "{s}");
        assert!(s.contains("-0.08") && s.contains("greater than 0"), "{s}");
        let e = err_of(&room_with("p_stuck = 0.05", "p_stuck = 1.5"));
        assert_eq!(e.key(), "actuator.p_stuck");
        assert!(e.to_string().contains("1.5") && e.to_string().contains("probability"));
        let e = err_of(&room_with("limits = [-0.9, 0.3]", "limits = [-0.5, 0.3]"));
        assert_eq!(e.key(), "actuator.actions[0]", "{e}");
        let e = err_of(&room_with("kind = \"room\"", "kind = \"cave\""));
        assert_eq!(e.key(), "kind");
        let e = err_of(&room_with(
            "color = [1.0, 0.1, 0.1]",
            "color = [1.0, 0.1, 1.1]",
        ));
        assert!(e.key().ends_with("].color"), "{e}");
        let e = err_of(&room_with("border_px = 24", "border_px = 400"));
        assert_eq!(e.key(), "camera.border_px");
    }

    #[test]
    fn inconsistent_worlds_are_rejected() {
        // Two balls that touch.
        let e = err_of(&format!(
            "{ROOM_TOML}\n[[balls]]\nposition = [1.0, 0.0, 1.0]\nradius = 0.1\ncolor = [1, 0, 0]\n\
             [[balls]]\nposition = [1.1, 0.0, 1.0]\nradius = 0.1\ncolor = [1, 0, 0]\n"
        ));
        assert!(e.to_string().contains("does not touch"), "{e}");
        // A turntable table in a room world.
        let e = err_of(&format!(
            "{ROOM_TOML}\n[turntable]\nradius = 0.2\nheight = 0.05\n"
        ));
        assert_eq!(e.key(), "turntable");
        // A turntable world with pan limits.
        assert!(TURNTABLE_TOML.contains("p_stuck"));
        let e = err_of(&TURNTABLE_TOML.replacen("p_stuck", "limits = [0.0, 1.0]\np_stuck", 1));
        assert_eq!(e.key(), "actuator.limits");
        // A marker that sticks out of its face.
        let from = "{ position = [-0.06, 0.05], radius = 0.025";
        assert!(TURNTABLE_TOML.contains(from));
        let e =
            err_of(&TURNTABLE_TOML.replacen(from, "{ position = [-0.11, 0.05], radius = 0.025", 1));
        assert_eq!(e.key(), "cube.faces[0].markers[0].position", "{e}");
        assert!(e.to_string().contains("-0.11"), "{e}");
    }

    #[test]
    fn distractor_episodes_are_validated_with_key_paths() {
        let tt = World::from_arg("turntable").unwrap();
        let d = &tt.scene_noise().distractors;
        assert!(
            d.dwell > 1,
            "the built-in turntable has persistent distractors"
        );
        // `dwell` is optional: without it every frame draws afresh (the per-frame flicker).
        let line = format!("dwell = {}\n", d.dwell);
        assert!(TURNTABLE_TOML.contains(&line));
        let flicker = World::from_toml_str(&TURNTABLE_TOML.replacen(&line, "", 1)).unwrap();
        assert_eq!(flicker.scene_noise().distractors.dwell, 1);
        assert_eq!(flicker.scene_noise().distractors.p_visible, d.p_visible);
        for bad in ["0", "-5", "1000000001"] {
            let e = err_of(&TURNTABLE_TOML.replacen(&line, &format!("dwell = {bad}\n"), 1));
            assert_eq!(e.key(), "noise.distractors.dwell", "{e}");
            assert!(
                e.to_string().contains(bad) && e.to_string().contains("[1, "),
                "{e}"
            );
        }
        let e = err_of(&TURNTABLE_TOML.replacen(&line, "dwell = 2.5\n", 1));
        assert_eq!(e.key(), "noise.distractors.dwell", "{e}");
        let e = err_of(&TURNTABLE_TOML.replacen(&line, "dwell = \"long\"\n", 1));
        assert_eq!(e.key(), "noise.distractors.dwell", "{e}");
        let p = format!("p_visible = {}\n", d.p_visible);
        assert!(TURNTABLE_TOML.contains(&p));
        let e = err_of(&TURNTABLE_TOML.replacen(&p, "p_visible = 1.5\n", 1));
        assert_eq!(e.key(), "noise.distractors.p_visible", "{e}");
    }

    /// `[actuator] mode`: absolute by default (every other built-in world), relative turns
    /// from the pose the platform stands at, wrapped for a turntable and clamped for a pan head;
    /// relative turns are validated as turns.
    #[test]
    fn relative_actuators_turn_from_where_they_stand() {
        use std::f64::consts::PI;
        for (name, _) in BUILT_IN {
            let w = World::from_arg(name).unwrap();
            let want = if name == "turntable-relative" {
                ActuatorMode::Relative
            } else {
                ActuatorMode::Absolute
            };
            assert_eq!(w.actuator().mode, want, "{name}");
        }
        let tt = World::from_arg("turntable-relative").unwrap();
        let a = tt.actuator();
        assert_eq!(a.actions.len(), 5);
        assert_eq!((a.initial, a.motion), (0.0, Motion::Rotation));
        assert!((a.settle(3.0 * PI / 2.0, PI, false, 0.0) - PI / 2.0).abs() < 1e-12);
        assert!((a.settle(0.1, -PI / 2.0, false, 0.0) - (0.1 + 1.5 * PI)).abs() < 1e-12);
        assert!(
            (a.settle(1.0, PI / 4.0, false, 1.0) - (1.0 + PI / 4.0 + a.noise_std)).abs() < 1e-12
        );
        assert_eq!(a.settle(1.0, PI / 4.0, true, 1.0), 1.0);
        // A relative pan head clamps at its limits.
        let text = paper_room_with("[actuator]", "[actuator]\nmode = \"relative\"");
        let room = World::from_toml_str(&text).unwrap();
        let p = room.actuator();
        let Motion::Pan { min, max } = p.motion else {
            panic!("a pan head")
        };
        assert_eq!(p.settle(max - 0.05, 0.3, false, 0.0), max);
        assert_eq!(p.settle(min + 0.05, -0.3, false, 0.0), min);
        // Turns out of range and unknown modes name the key.
        let e = err_of(&TURNTABLE_RELATIVE_TOML.replacen("3.141592653589793,", "7.0,", 1));
        assert_eq!(e.key(), "actuator.actions[4]", "{e}");
        assert!(e.to_string().contains("relative turn"), "{e}");
        let e = err_of(&TURNTABLE_RELATIVE_TOML.replacen(
            "mode = \"relative\"\n",
            "mode = \"sideways\"\n",
            1,
        ));
        assert_eq!(e.key(), "actuator.mode", "{e}");
        let e = err_of(&TURNTABLE_TOML.replacen("0.0,\n    0.78", "-0.5,\n    0.78", 1));
        assert_eq!(
            e.key(),
            "actuator.actions[0]",
            "absolute angles stay checked: {e}"
        );
    }

    /// The camera turns about the pan axis through `camera.position`: its optical centre
    /// stays `|offset|` from it, ahead of it in the direction it looks.
    #[test]
    fn an_offset_camera_moves_on_a_circle_about_the_pan_axis() {
        let room = World::from_arg("room").unwrap();
        let axis = room.camera_spec().position;
        for theta in [-0.85, -0.3, 0.0, 0.25] {
            let pose = room.camera_pose(theta);
            let r = pose.origin() - axis;
            assert!((r.norm() - 0.2).abs() < 1e-12);
            assert!((r.normalize() - pose.forward().xy().normalize().push(0.0)).norm() < 1e-12);
        }
        let e = err_of(&paper_room_with(
            "offset = [0.2, 0.0, 0.0]",
            "offset = [0.2, 0.0]",
        ));
        assert_eq!(e.key(), "camera.offset", "{e}");
        let e = err_of(&paper_room_with(
            "offset = [0.2, 0.0, 0.0]",
            "offset = [9.0, 0.0, 0.0]",
        ));
        assert_eq!(e.key(), "camera.offset", "{e}");
        assert!(e.to_string().contains("inside the room box"), "{e}");
        // A ball the moving camera would come too near.
        let e = err_of(&paper_room_with(
            "position = [0.605, -0.415, 1.134]",
            "position = [0.45, -0.2, 1.2]",
        ));
        assert_eq!(e.key(), "balls[0].position", "{e}");
        assert!(e.to_string().contains("at every pan"), "{e}");
    }

    #[test]
    fn actuator_limits_clamp_and_wrap() {
        let room = World::from_arg("room-noisy").unwrap();
        let a = room.actuator();
        assert_eq!(a.limit(5.0), 0.3);
        assert_eq!(a.limit(-5.0), -0.9);
        assert_eq!(a.settle(0.1, -0.2, true, 3.0), 0.1);
        assert!((a.settle(0.1, -0.2, false, 1.0) - (-0.2 + a.noise_std)).abs() < 1e-15);
        let tt = World::from_arg("turntable").unwrap();
        let a = tt.actuator();
        assert!((a.limit(-0.1) - (TAU - 0.1)).abs() < 1e-12);
        assert!((a.limit(TAU + 0.2) - 0.2).abs() < 1e-12);
        assert!(a.limit(-1e-18) < TAU);
    }

    #[test]
    fn cube_face_frames_are_consistent() {
        for f in 0..4 {
            let n = Cube::face_normal0(f);
            let r = Cube::face_right0(f);
            assert!(n.dot(&r).abs() < 1e-12 && (r.norm() - 1.0).abs() < 1e-12);
            // Rotating by f * pi/2 brings face f to face -x.
            let turned = rotate_z(&n, f as f64 * FRAC_PI_2);
            assert!((turned - Vec3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        }
        // Seen from -x (looking +x), "right" is -y.
        assert!((Cube::face_right0(0) - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(64))]

            /// Replacing any number of the built-in files by an arbitrary value never panics:
            /// it loads or fails with an error that names a key.
            #[test]
            fn edited_worlds_load_or_name_a_key(which in 0usize..600, value in prop_oneof![
                Just("-1".to_string()), Just("1e9".to_string()), Just("nan".to_string()),
                Just("\"x\"".to_string()), Just("[]".to_string()), Just("0".to_string()),
                (-10.0f64..10.0).prop_map(|x| format!("{x:?}")),
            ]) {
                let base = [TURNTABLE_TOML, ROOM_TOML, ROOM_NOISY_TOML][which % 3];
                let spots: Vec<(usize, usize)> = base
                    .match_indices(|c: char| c.is_ascii_digit())
                    .map(|(i, _)| i)
                    .filter(|&i| i == 0 || !base.as_bytes()[i - 1].is_ascii_alphanumeric() && base.as_bytes()[i - 1] != b'.')
                    .map(|i| {
                        let end = base[i..].find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == '-')).map_or(base.len(), |e| i + e);
                        (i, end)
                    })
                    .collect();
                let (start, end) = spots[(which / 3) % spots.len()];
                let text = format!("{}{}{}", &base[..start], value, &base[end..]);
                match World::from_toml_str(&text) {
                    Ok(w) => prop_assert!(!w.actions().is_empty()),
                    Err(e) => {
                        let msg = e.to_string();
                        prop_assert!(!e.key().is_empty() && msg.contains(e.key()), "{}", msg);
                    }
                }
            }

            /// The actuator's pose limit keeps every finite pose inside its range.
            #[test]
            fn limits_keep_poses_in_range(theta in -100.0f64..100.0) {
                let room = World::from_arg("room").unwrap();
                let p = room.actuator().limit(theta);
                prop_assert!((-0.85..=0.25).contains(&p));
                let tt = World::from_arg("turntable").unwrap();
                let p = tt.actuator().limit(theta);
                prop_assert!((0.0..TAU).contains(&p));
                prop_assert!(((p - theta) / TAU - ((p - theta) / TAU).round()).abs() < 1e-9);
            }
        }
    }
}
