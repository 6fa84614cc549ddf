//! Model mismatch: the plant's vehicle is the controller's, each parameter scaled by a factor.
use crate::config::{positive, KeyError, Validate};
use crate::flight::vehicle::Vehicle;
use serde::{Deserialize, Serialize};

/// Plant value = controller value × factor. 1 everywhere is no mismatch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Factors {
    pub mass: f64,
    /// All three principal moments alike (keeps the triangle inequality).
    pub inertia: f64,
    /// ρu.
    pub thrust: f64,
    /// ρc.
    pub torque: f64,
    pub arm: f64,
    pub translational_drag: f64,
    pub rotational_drag: f64,
}

impl Default for Factors {
    fn default() -> Self {
        Self {
            mass: 1.0,
            inertia: 1.0,
            thrust: 1.0,
            torque: 1.0,
            arm: 1.0,
            translational_drag: 1.0,
            rotational_drag: 1.0,
        }
    }
}

impl Factors {
    pub fn as_array(&self) -> [f64; 7] {
        [
            self.mass,
            self.inertia,
            self.thrust,
            self.torque,
            self.arm,
            self.translational_drag,
            self.rotational_drag,
        ]
    }
    pub const NAMES: [&'static str; 7] = [
        "mass",
        "inertia",
        "thrust",
        "torque",
        "arm",
        "translational_drag",
        "rotational_drag",
    ];
    pub fn from_array(a: [f64; 7]) -> Self {
        Self {
            mass: a[0],
            inertia: a[1],
            thrust: a[2],
            torque: a[3],
            arm: a[4],
            translational_drag: a[5],
            rotational_drag: a[6],
        }
    }

    /// The plant's vehicle.
    pub fn apply(&self, v: &Vehicle) -> Vehicle {
        let mut p = v.clone();
        p.mass_kg *= self.mass;
        p.inertia_kg_m2 = v.inertia_kg_m2.map(|i| i * self.inertia);
        p.thrust_coefficient_n_s2 *= self.thrust;
        p.torque_coefficient_n_m_s2 *= self.torque;
        p.scale_arms(self.arm);
        p.translational_drag_n_s_m = v
            .translational_drag_n_s_m
            .map(|d| d * self.translational_drag);
        p.rotational_drag_n_m_s = v.rotational_drag_n_m_s.map(|d| d * self.rotational_drag);
        p
    }
}

impl Validate for Factors {
    fn validate(&self) -> Result<(), KeyError> {
        for (k, v) in Self::NAMES.iter().zip(self.as_array()) {
            positive(k, v)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::plant::Plant;
    use crate::flight::state::State;
    use nalgebra::Vector3;

    fn pelican() -> Vehicle {
        Vehicle::pelican()
    }

    #[test]
    fn a_heavier_plant_sinks_on_the_controllers_hover_speed() {
        // The controller's hover speed holds its own model aloft; 10 % more mass in the plant
        // leaves 1/11 of the weight unbalanced: a = g·0.1/1.1 down, minus drag.
        let v = pelican();
        let f = Factors {
            mass: 1.1,
            ..Factors::default()
        };
        let w = (v.weight_n() / (4.0 * v.thrust_coefficient_n_s2)).sqrt();
        let mut p = Plant::new(
            f.apply(&v),
            State::at_rest(Vector3::new(0.0, 0.0, -10.0)),
            false,
        );
        // A short step, so that the drag on the speed gained is negligible (relative 1e-5).
        p.step(&[w; 4], 1e-5);
        let a = p.state().velocity.z / 1e-5;
        let expect = v.gravity_m_s2 * 0.1 / 1.1;
        assert!((a - expect).abs() < 1e-3 * expect, "{a} vs {expect}");
        assert_eq!(Factors::default().apply(&v), v);
    }
}
