//! Vehicle parameters (SPEC §2), read from the vehicle file (`config/pelican.toml`).
use super::geometry::{FrameSpec, Geometry};
use crate::config::{all_non_negative, all_positive, positive, KeyError, Validate};
use serde::{Deserialize, Serialize};

/// The vehicle file as written; `Vehicle` is it with the geometry resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct VehicleFile {
    name: String,
    mass_kg: f64,
    gravity_m_s2: f64,
    inertia_kg_m2: [f64; 3],
    arm_length_m: f64,
    thrust_coefficient_n_s2: f64,
    torque_coefficient_n_m_s2: f64,
    max_rotor_speed_rad_s: f64,
    translational_drag_n_s_m: [f64; 3],
    rotational_drag_n_m_s: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    frame: Option<FrameSpec>,
    esc: Esc,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pwm: Option<PwmMap>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "VehicleFile", into = "VehicleFile")]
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
    /// `[frame]`: none is the chapter's "+" and numbering (`flight::geometry`).
    pub frame: Option<FrameSpec>,
    pub esc: Esc,
    /// How an autopilot's motor PWM maps to rotor speed (SERVO_OUTPUT_RAW, the monitor role and
    /// the ArduPilot bridge); none: PWM outputs are not understood.
    pub pwm: Option<PwmMap>,
    /// `frame` resolved; after changing `frame` or `arm_length_m` call `resolve`.
    geometry: Result<Geometry, KeyError>,
}

impl From<VehicleFile> for Vehicle {
    fn from(f: VehicleFile) -> Self {
        let mut v = Vehicle {
            name: f.name,
            mass_kg: f.mass_kg,
            gravity_m_s2: f.gravity_m_s2,
            inertia_kg_m2: f.inertia_kg_m2,
            arm_length_m: f.arm_length_m,
            thrust_coefficient_n_s2: f.thrust_coefficient_n_s2,
            torque_coefficient_n_m_s2: f.torque_coefficient_n_m_s2,
            max_rotor_speed_rad_s: f.max_rotor_speed_rad_s,
            translational_drag_n_s_m: f.translational_drag_n_s_m,
            rotational_drag_n_m_s: f.rotational_drag_n_m_s,
            frame: f.frame,
            esc: f.esc,
            pwm: f.pwm,
            geometry: Ok(Geometry::chapter(f.arm_length_m)),
        };
        v.resolve();
        v
    }
}

impl From<Vehicle> for VehicleFile {
    fn from(v: Vehicle) -> Self {
        VehicleFile {
            name: v.name,
            mass_kg: v.mass_kg,
            gravity_m_s2: v.gravity_m_s2,
            inertia_kg_m2: v.inertia_kg_m2,
            arm_length_m: v.arm_length_m,
            thrust_coefficient_n_s2: v.thrust_coefficient_n_s2,
            torque_coefficient_n_m_s2: v.torque_coefficient_n_m_s2,
            max_rotor_speed_rad_s: v.max_rotor_speed_rad_s,
            translational_drag_n_s_m: v.translational_drag_n_s_m,
            rotational_drag_n_m_s: v.rotational_drag_n_m_s,
            frame: v.frame,
            esc: v.esc,
            pwm: v.pwm,
        }
    }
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
    /// Where the rotors are and what they are called. A vehicle whose `[frame]` is invalid never
    /// passes `validate`; until it is checked it answers with the chapter's "+".
    pub fn geometry(&self) -> &Geometry {
        static CHAPTER: std::sync::OnceLock<Geometry> = std::sync::OnceLock::new();
        match &self.geometry {
            Ok(g) => g,
            Err(_) => CHAPTER.get_or_init(|| Geometry::chapter(0.21)),
        }
    }

    /// Re-resolve the geometry after a change of `frame` or `arm_length_m`.
    pub fn resolve(&mut self) {
        self.geometry = Geometry::resolve(self.frame.as_ref(), self.arm_length_m);
    }

    /// Every arm scaled by `k` (the plant-versus-controller mismatch).
    pub fn scale_arms(&mut self, k: f64) {
        self.arm_length_m *= k;
        if let Some(list) = self.frame.as_mut().and_then(|f| f.rotors.as_mut()) {
            for r in list {
                if let Some(a) = r.arm_length_m.as_mut() {
                    *a *= k;
                }
            }
        }
        self.resolve();
    }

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
        if let Err(e) = &self.geometry {
            return Err(e.clone());
        }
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

#[cfg(test)]
impl Vehicle {
    /// `config/pelican.toml`: the unit tests' vehicle (one loader for all of them).
    pub(crate) fn pelican() -> Self {
        crate::config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/pelican.toml"
        )))
        .expect("config/pelican.toml")
    }
}
