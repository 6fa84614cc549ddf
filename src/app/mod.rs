//! The imperative shell: command-line entry points. They own no control logic.
pub mod daemon_config;
pub mod simulate;
pub mod study;
