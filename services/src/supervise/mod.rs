//! Supervising a process set: the supervisor (start, restart, stop), topic deadlines (health),
//! and systemd deployment.

pub mod deploy;
pub mod health;
pub mod supervisor;
