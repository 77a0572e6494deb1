//! Simulated imsl worlds, the RGB-D renderer, ground truth, and the simulated drivers.
//!
//! - [`world`]: world files (TOML) validated into [`World`]; the built-in `room` and `turntable`.
//! - [`render`]: the ray-casting RGB-D renderer and PNG output.
//! - [`drivers`]: [`SimCamera`] and [`SimActuator`] behind the `imsl_common::driver` traits.
//! - [`truth`]: noise-free aspects of a pose and the exact Pr(s'|s,a) (evaluation only).
//! - [`timeline`]: the truth in force at each cycle of a world with `[[events]]`.
//! - [`eval`]: mapping learned aspects to true ones and the total-variation error of a model.
//!
//! Nothing here reads a clock or a global RNG: every draw comes from
//! `imsl_common::rng::stream_rng(seed, stream, k)`.

pub mod drivers;
pub mod eval;
pub mod geom;
pub mod render;
pub mod timeline;
pub mod truth;
pub mod world;

pub use drivers::{SimActuator, SimCamera};
pub use eval::{AspectMap, TvStats, tv_stats};
pub use geom::{CameraModel, CameraPose, Vec3};
pub use render::{PoseArg, RenderError, Renderer, render_frame, render_png, write_png};
pub use timeline::TruthTimeline;
pub use truth::{TrueAspect, Truth};
pub use world::{World, WorldError, WorldKind};
