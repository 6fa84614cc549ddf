//! The vehicle's rigid-body state, as every part of the core sees it.
use nalgebra::{UnitQuaternion, Vector3};

/// NED position and velocity, body→NED attitude, FRD body rates. SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub attitude: UnitQuaternion<f64>,
    pub body_rates: Vector3<f64>,
}

impl State {
    pub fn at_rest(position: Vector3<f64>) -> Self {
        Self {
            position,
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
        }
    }

    /// ZYX Euler angles (φ, θ, ψ).
    pub fn euler(&self) -> Vector3<f64> {
        let (r, p, y) = self.attitude.euler_angles();
        Vector3::new(r, p, y)
    }

    /// Angle between body z and NED z.
    pub fn tilt(&self) -> f64 {
        let r = self.attitude.to_rotation_matrix();
        r[(2, 2)].clamp(-1.0, 1.0).acos()
    }

    pub fn is_finite(&self) -> bool {
        self.position.iter().all(|v| v.is_finite())
            && self.velocity.iter().all(|v| v.is_finite())
            && self.attitude.coords.iter().all(|v| v.is_finite())
            && self.body_rates.iter().all(|v| v.is_finite())
    }
}

/// Euler-angle rates η̇ = Q⁻¹(φ,θ)·ω for ZYX angles.
pub fn euler_rates(euler: &Vector3<f64>, w: &Vector3<f64>) -> Vector3<f64> {
    let (sf, cf) = euler.x.sin_cos();
    let (st, ct) = euler.y.sin_cos();
    let tt = st / ct;
    Vector3::new(
        w.x + sf * tt * w.y + cf * tt * w.z,
        cf * w.y - sf * w.z,
        (sf * w.y + cf * w.z) / ct,
    )
}
