//! The offline simulator: scenarios, runs over the plant, and their report.
pub mod envelope;
pub mod plot;
pub mod report;
pub mod run;
pub mod scenario;
pub mod stability;
pub mod vehicle;
