//! Scenario files: vehicle, laws, rates, failure, initial state and reference of one offline run.
use crate::config::{finite, positive, ConfigError, KeyError, Validate};
use crate::flight::law::LawsConfig;
use crate::flight::motor::Motor;
use crate::flight::planner::{emergency_landing, Boundary, LandingLimits, Tail, Trajectory};
use crate::flight::rotors::{Pair, PairFrame};
use crate::flight::state::State;
use crate::flight::vehicle::Vehicle;
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub duration_s: f64,
    pub rates: Rates,
    /// The motor that has failed; its opposite is switched off too.
    pub failed_motor: Motor,
    pub initial: Initial,
    pub reference: ReferenceConfig,
    #[serde(default)]
    pub limits: RunLimits,
    /// Flat ground at z = 0.
    #[serde(default)]
    pub ground: bool,
    pub vehicle: Vehicle,
    pub laws: LawsConfig,
    /// The handover envelope to sweep (`birotor envelope`).
    #[serde(default)]
    pub envelope: Option<super::envelope_grid::Grid>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rates {
    pub plant_hz: u32,
    pub control_hz: u32,
}

impl Rates {
    /// Plant steps per control period.
    pub fn ratio(&self) -> usize {
        (self.plant_hz / self.control_hz) as usize
    }
    pub fn control_period_s(&self) -> f64 {
        1.0 / f64::from(self.control_hz)
    }
    pub fn plant_period_s(&self) -> f64 {
        1.0 / f64::from(self.plant_hz)
    }
}

impl Validate for Rates {
    fn validate(&self) -> Result<(), KeyError> {
        crate::config::int_in_range(
            "plant_hz",
            self.plant_hz.into(),
            1,
            crate::config::bounds::MAX_PLANT_HZ,
        )?;
        crate::config::int_in_range(
            "control_hz",
            self.control_hz.into(),
            1,
            crate::config::bounds::MAX_CONTROL_HZ,
        )?;
        if !self.plant_hz.is_multiple_of(self.control_hz) {
            return Err(KeyError::new(
                "control_hz",
                format!(
                    "must be a divisor of plant_hz = {}, got {}",
                    self.plant_hz, self.control_hz
                ),
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    pub position_m: [f64; 3],
    #[serde(default)]
    pub velocity_m_s: [f64; 3],
    /// ZYX Euler angles (roll, pitch, yaw).
    #[serde(default)]
    pub attitude_deg: [f64; 3],
    #[serde(default)]
    pub body_rates_rad_s: [f64; 3],
}

impl Initial {
    pub fn state(&self) -> State {
        let [r, p, y] = self.attitude_deg.map(f64::to_radians);
        State {
            position: Vector3::from(self.position_m),
            velocity: Vector3::from(self.velocity_m_s),
            attitude: UnitQuaternion::from_euler_angles(r, p, y),
            body_rates: Vector3::from(self.body_rates_rad_s),
        }
    }
}

impl Validate for Initial {
    fn validate(&self) -> Result<(), KeyError> {
        finite("position_m", &self.position_m)?;
        finite("velocity_m_s", &self.velocity_m_s)?;
        finite("attitude_deg", &self.attitude_deg)?;
        finite("body_rates_rad_s", &self.body_rates_rad_s)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Leg {
    pub to_m: [f64; 3],
    pub duration_s: f64,
}

/// What the vehicle is asked to follow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ReferenceConfig {
    /// Rest-to-rest 7th-order legs from the initial position, then a hold.
    Legs { legs: Vec<Leg> },
    /// Hold the initial position.
    Hold,
    /// The daemon's emergency plan from the initial position and velocity.
    Emergency {
        ground_z_m: f64,
        landing: LandingLimits,
        /// Go on into the final descent (needs `ground = true` to end anywhere).
        descend: bool,
    },
}

impl ReferenceConfig {
    pub fn trajectory(&self, initial: &State, vehicle: &Vehicle) -> Trajectory {
        match self {
            ReferenceConfig::Legs { legs } => {
                let legs: Vec<(f64, Boundary)> = legs
                    .iter()
                    .map(|l| (l.duration_s, Boundary::rest(Vector3::from(l.to_m))))
                    .collect();
                Trajectory::new(0.0, Boundary::rest(initial.position), &legs, Tail::Hold)
            }
            ReferenceConfig::Hold => Trajectory::hold(initial.position),
            ReferenceConfig::Emergency {
                ground_z_m,
                landing,
                descend,
            } => {
                let drag = Vector3::from(vehicle.translational_drag_n_s_m) / vehicle.mass_kg;
                emergency_landing(
                    0.0,
                    initial.position,
                    initial.velocity,
                    *ground_z_m,
                    drag,
                    landing,
                    *descend,
                )
            }
        }
    }
}

impl Validate for ReferenceConfig {
    fn validate(&self) -> Result<(), KeyError> {
        match self {
            ReferenceConfig::Legs { legs } => {
                for (i, l) in legs.iter().enumerate() {
                    finite(&format!("legs[{i}].to_m"), &l.to_m)?;
                    crate::config::positive_duration(
                        &format!("legs[{i}].duration_s"),
                        l.duration_s,
                    )?;
                }
                Ok(())
            }
            ReferenceConfig::Hold => Ok(()),
            ReferenceConfig::Emergency {
                ground_z_m,
                landing,
                ..
            } => {
                finite("ground_z_m", &[*ground_z_m])?;
                landing.validate().map_err(|e| e.within("landing"))
            }
        }
    }
}

/// When a run counts as lost, which also stops it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunLimits {
    pub max_tilt_deg: f64,
    pub max_position_error_m: f64,
}

impl Default for RunLimits {
    fn default() -> Self {
        Self {
            max_tilt_deg: 30.0,
            max_position_error_m: 5.0,
        }
    }
}

impl Validate for Scenario {
    fn validate(&self) -> Result<(), KeyError> {
        crate::config::positive_duration("duration_s", self.duration_s)?;
        self.rates.validate().map_err(|e| e.within("rates"))?;
        self.initial.validate().map_err(|e| e.within("initial"))?;
        self.reference
            .validate()
            .map_err(|e| e.within("reference"))?;
        positive("limits.max_tilt_deg", self.limits.max_tilt_deg)?;
        positive(
            "limits.max_position_error_m",
            self.limits.max_position_error_m,
        )?;
        self.vehicle.validate().map_err(|e| e.within("vehicle"))?;
        if let Some(g) = &self.envelope {
            g.validate().map_err(|e| e.within("envelope"))?;
        }
        self.laws.validate().map_err(|e| e.within("laws"))
    }
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        crate::config::load(path)
    }

    /// Load with `dotted.key=value` overrides.
    pub fn load_with(path: &Path, sets: &[String]) -> Result<Self, ConfigError> {
        crate::config::load_with(path, sets)
    }

    /// The pair left flying, on this scenario's vehicle.
    pub fn pair(&self) -> PairFrame {
        Pair::surviving(self.failed_motor).frame(&self.vehicle)
    }
}
