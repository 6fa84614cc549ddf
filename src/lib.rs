//! birotor: an emergency flight controller that flies a quadrotor which lost a propeller as a
//! spinning birotor to a safe landing.
//!
//! - [`flight`]: the deterministic core (plant, rotors, laws, planner).
//! - [`sim`]: the offline simulator and its report.
pub mod config;
pub mod flight;
pub mod link;
