//! What a run reports: the monitor (trace rows, evaluation against ground truth), the output
//! files (summary.json, trace.csv, atg.json, atg.dot), the plots and the blob overlays.

pub mod finish;
pub mod monitor;
pub mod outputs;
pub mod overlay;
pub mod plot;
