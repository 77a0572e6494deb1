//! One service process (`imsl node SERVICE`): its setup and entry, its ports (the loops' port
//! traits, their timed implementations over the transport, the replay guard's wrapper), the
//! five receive-step-publish loops (lockstep and free-running), checkpoints, per-cycle timing,
//! the outputs a deployed learner writes, systemd notification, and CPU
//! placement.

pub mod checkpoint;
pub mod entry;
pub mod freerun;
pub mod guarded;
pub mod loops;
pub mod outputs;
pub mod placement;
pub mod ports;
pub mod sd_notify;
pub mod setup;
pub mod timed;
pub mod timing;
