//! A run: its configuration (`run.json`, launch files), its folder's status files, the
//! in-process mode, recording and replay.

pub mod config;
#[cfg(test)]
mod fault_tests;
pub mod inproc;
pub mod launch;
#[cfg(test)]
mod launch_fuzz;
pub mod record;
pub mod replay;
pub mod status;
