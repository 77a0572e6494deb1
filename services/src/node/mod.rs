//! One service process (`imsl node SERVICE`): its ports, the five receive-step-publish loops
//! (lockstep and free-running), per-cycle timing and the clock, the outputs a deployed learner
//! writes, systemd notification, and CPU placement.

pub mod affinity;
pub mod clock;
pub mod entry;
pub mod freerun;
pub mod loops;
pub mod outputs;
pub mod placement;
pub mod ports;
pub mod sd_notify;
pub mod timing;
