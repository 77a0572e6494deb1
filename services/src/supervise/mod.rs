//! Supervising a process set: the supervisor (start, restart, stop), topic deadlines (health),
//! the control channel of `imsl swap` and its driver check, the sweep of dead runs, and
//! systemd deployment.

pub mod clean;
pub mod control;
pub mod deploy;
pub mod health;
pub mod supervisor;
pub mod swap;
