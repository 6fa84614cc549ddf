//! The imperative shell: command-line entry points. They own no control logic.
pub mod campaign;
pub mod cli;
pub mod daemon;
pub mod daemon_config;
pub mod demo;
pub mod simulate;
pub mod sitl;
pub mod study;
pub mod wire;
