//! Launch files: the process set of a run as TOML (the five services with their drivers, the
//! run's parameters, restart policies, CPU affinity, scheduling, topic deadlines), validated on
//! load into typed values. `imsl run` builds the same [`Launch`] from its arguments, so both go
//! through one supervisor.
//!
//! Relative paths in a launch file (a world file, `replay:FILE`, `out`) are relative to the
//! folder of the launch file, so a unit started from any working directory finds them.
//!
//! - [`schema`]: the file as written (TOML types).
//! - [`validate`]: text to a [`plan::Launch`], errors naming file and key.
//! - [`plan`]: the validated launch the supervisor, `imsl node` and `imsl deploy` use.
//! - `fuzz` (tests): mutated example files give a plan or an error, never a panic.

#[cfg(test)]
mod fuzz;
pub mod plan;
pub mod schema;
pub mod validate;
