//! The deterministic flight core: no I/O, no clocks, no globals.
pub mod affine;
pub mod backstepping;
pub mod clock;
pub mod detector;
pub mod filter;
pub mod law;
pub mod motor;
pub mod pid;
pub mod planner;
pub mod plant;
pub mod predictor;
pub mod quad;
pub mod queue;
pub mod rotors;
pub mod state;
pub mod supervisor;
pub mod vehicle;
