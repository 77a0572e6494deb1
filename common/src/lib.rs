//! Pure imsl libraries: the message protocol, the ATG learning core, perception and metrics.
//!
//! Nothing in this crate touches iceoryx2, a clock or a global RNG: every random draw comes
//! from an RNG passed in (see [`rng`]), and time, where needed, arrives inside messages.

pub mod atg;
pub mod driver;
pub mod learner;
pub mod math;
pub mod metrics;
pub mod msg;
pub mod perception;
pub mod pipeline;
pub mod rng;
pub mod simd;
pub mod snapshot;
pub mod strategy;
pub mod toml_keys;
pub mod watch;
