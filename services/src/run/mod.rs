//! A run: its configuration (parameters and defaults, `run.json`, launch files, the clock),
//! its services, its folder's status files, the factory of its stages and drivers, the
//! in-process mode, recording and replay, live driver swaps, and the time base messages are stamped with.

pub mod clock;
pub mod config;
pub mod factory;
#[cfg(test)]
mod fault_tests;
pub mod inproc;
pub mod launch;
pub mod mode;
pub mod record;
pub mod replay;
pub mod service;
pub mod status;
pub mod swap;
pub mod timebase;
