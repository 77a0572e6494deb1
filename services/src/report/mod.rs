//! What a run reports: the monitor (trace rows, evaluation against ground truth), the output
//! files (summary.json, trace.csv, atg.json, atg.dot) and the plots.

pub mod finish;
pub mod monitor;
pub mod outputs;
pub mod plot;
