//! The offline simulator: scenarios, runs over the plant, and their report.
pub mod campaign;
pub mod delay;
pub mod envelope;
pub mod envelope_grid;
pub mod esc;
pub mod estimate;
pub mod mismatch;
pub mod plant_model;
pub mod plot;
pub mod recovery_envelope;
pub mod report;
pub mod rng;
pub mod run;
pub mod scenario;
pub mod stability;
pub mod vehicle;
pub mod wind;
