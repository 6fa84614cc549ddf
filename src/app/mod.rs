//! The imperative shell: command-line entry points. They own no control logic.
pub mod campaign;
pub mod cli;
pub mod config_cmd;
pub mod daemon;
pub mod daemon_config;
pub mod demo;
pub mod plot;
pub mod simulate;
pub mod sitl;
pub mod study;
pub mod vehicle_cmd;
pub mod wire;

/// The tokio runtime every networked program (daemon, sitl, demo) runs on: one thread, so each
/// program's loop is a single task and its timing depends on no scheduler between threads.
pub fn runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
}

/// `println!` that stops quietly when stdout is closed (`birotor demo | head`): what these
/// commands print is a report, and a reader that has seen enough is not an error.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($t)*);
    }};
}
pub(crate) use say;
