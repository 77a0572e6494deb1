//! Supervising a process set: the supervisor (start, restart, stop), topic deadlines (health),
//! the sweep of dead runs, and systemd deployment.

pub mod clean;
pub mod deploy;
pub mod health;
pub mod supervisor;
