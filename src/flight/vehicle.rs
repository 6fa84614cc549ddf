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
    /// How an autopilot's motor PWM maps to rotor speed (SERVO_OUTPUT_RAW, the monitor role and
    /// the ArduPilot bridge); none: PWM outputs are not understood.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pwm: Option<PwmMap>,
}

/// The motor-output map, ArduPilot's: throttle x = (pwm − min_us)/(max_us − min_us) in [0, 1]
/// gives thrust ∝ (1 − expo)·x + expo·x² (`MOT_THST_EXPO`), so ω/ω_max = √((1 − e)·x + e·x²).
/// expo = 1 is speed linear in PWM (PX4's `controls` convention), 0 thrust linear in PWM.
/// `MOT_SPIN_MIN` and voltage scaling are not modelled: set `min_us` where the rotor stops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PwmMap {
    pub min_us: f64,
    pub max_us: f64,
    pub thrust_expo: f64,
}

impl PwmMap {
    /// Rotor speed as a fraction of ω_max for a PWM width (clamped into [min_us, max_us]).
    pub fn speed_fraction(&self, pwm_us: f64) -> f64 {
        let x = ((pwm_us - self.min_us) / (self.max_us - self.min_us)).clamp(0.0, 1.0);
        let e = self.thrust_expo;
        ((1.0 - e) * x + e * x * x).max(0.0).sqrt()
    }

    /// The PWM width for a speed fraction s (clamped into [0, 1]): the root in [0, 1] of
    /// e·x² + (1 − e)·x − s² = 0.
    pub fn pwm_us(&self, fraction: f64) -> f64 {
        let s2 = fraction.clamp(0.0, 1.0).powi(2);
        let e = self.thrust_expo;
        let x = if e < 1e-9 {
            s2
        } else {
            let b = 1.0 - e;
            (-b + (b * b + 4.0 * e * s2).sqrt()) / (2.0 * e)
        };
        self.min_us + x.clamp(0.0, 1.0) * (self.max_us - self.min_us)
    }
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
        if let Some(p) = &self.pwm {
            positive("pwm.min_us", p.min_us)?;
            if !(p.max_us.is_finite() && p.max_us > p.min_us && p.max_us <= 3000.0) {
                return Err(KeyError::new(
                    "pwm.max_us",
                    "must be above pwm.min_us and at most 3000",
                ));
            }
            if !(0.0..=1.0).contains(&p.thrust_expo) {
                return Err(KeyError::new("pwm.thrust_expo", "must be within [0, 1]"));
            }
        }
        Ok(())
    }
}
