//! birotor: an emergency flight controller that flies a quadrotor which lost a propeller as a
//! spinning birotor to a safe landing.
//!
//! - [`flight`]: the deterministic core (plant, rotors, laws, planner, detector, supervisor).
//! - [`sim`]: the offline simulator and its report.
//! - [`link`]: the MAVLink edge (UDP, codec, tlog, unit conversion).
//! - [`config`]: the file loader and validators, and the shipped files built in.
//! - [`app`]: the command-line shell.
pub mod app;
pub mod config;
pub mod flight;
pub mod link;
pub mod sim;
