//! The reference a law or the quadrotor controller tracks: desired position, velocity and
//! acceleration (NED), as the planner produces it.
use nalgebra::Vector3;

/// Desired position, velocity and acceleration (NED).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub acceleration: Vector3<f64>,
}

impl Reference {
    pub fn hold(position: Vector3<f64>) -> Self {
        Self {
            position,
            ..Default::default()
        }
    }
}
