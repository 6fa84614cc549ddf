//! Vehicle parameters (SPEC §2), read from the vehicle file (`config/pelican.toml`).
use crate::config::{all_non_negative, all_positive, positive, KeyError, Validate};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    pub name: String,
    pub mass_kg: f64,
    pub gravity_m_s2: f64,
    /// Principal moments (Ix, Iy, Iz).
    pub inertia_kg_m2: [f64; 3],
    pub arm_length_m: f64,
    /// ρu: thrust = ρu·ω².
    pub thrust_coefficient_n_s2: f64,
    /// ρc: reaction torque = ρc·ω².
    pub torque_coefficient_n_m_s2: f64,
    pub max_rotor_speed_rad_s: f64,
    /// Fp, diagonal.
    pub translational_drag_n_s_m: [f64; 3],
    /// Fo, diagonal.
    pub rotational_drag_n_m_s: [f64; 3],
    pub esc: Esc,
}

/// Motor and ESC electrical model: what current a healthy motor draws at a given speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Esc {
    pub voltage_v: f64,
    pub no_load_current_a: f64,
    /// Electrical-to-shaft efficiency.
    pub efficiency: f64,
}

impl Vehicle {
    pub fn weight_n(&self) -> f64 {
        self.mass_kg * self.gravity_m_s2
    }

    /// Shaft power ρc·ω³ over efficiency and voltage, plus the no-load current.
    pub fn expected_current_a(&self, omega: f64) -> f64 {
        let w = omega.max(0.0);
        self.esc.no_load_current_a
            + self.torque_coefficient_n_m_s2 * w * w * w
                / (self.esc.efficiency * self.esc.voltage_v)
    }
}

impl Validate for Vehicle {
    fn validate(&self) -> Result<(), KeyError> {
        positive("mass_kg", self.mass_kg)?;
        positive("gravity_m_s2", self.gravity_m_s2)?;
        all_positive("inertia_kg_m2", &self.inertia_kg_m2)?;
        let [ix, iy, iz] = self.inertia_kg_m2;
        if ix + iy < iz || iy + iz < ix || ix + iz < iy {
            return Err(KeyError::new(
                "inertia_kg_m2",
                "violates the triangle inequality: no rigid body has these moments",
            ));
        }
        positive("arm_length_m", self.arm_length_m)?;
        positive("thrust_coefficient_n_s2", self.thrust_coefficient_n_s2)?;
        positive("torque_coefficient_n_m_s2", self.torque_coefficient_n_m_s2)?;
        positive("max_rotor_speed_rad_s", self.max_rotor_speed_rad_s)?;
        all_non_negative("translational_drag_n_s_m", &self.translational_drag_n_s_m)?;
        all_non_negative("rotational_drag_n_m_s", &self.rotational_drag_n_m_s)?;
        positive("esc.voltage_v", self.esc.voltage_v)?;
        crate::config::non_negative("esc.no_load_current_a", self.esc.no_load_current_a)?;
        positive("esc.efficiency", self.esc.efficiency)?;
        if self.esc.efficiency > 1.0 {
            return Err(KeyError::new("esc.efficiency", "must be at most 1"));
        }
        Ok(())
    }
}
