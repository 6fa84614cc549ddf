//! A campaign spec file (`config/campaign*.toml`): the controller (the daemon's own file), the
//! plant, the distributions every run is drawn from, and the outcome rules. A spec is frozen once
//! published: a new distribution is a new file.
use crate::app::daemon_config::DaemonConfig;
use crate::config::{non_negative, positive, ConfigError, KeyError, Validate};
use crate::flight::motor::Motor;
use crate::sim::plant_model::PlantModel;
use crate::sim::scenario::Rates;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub rates: Rates,
    /// The emergency controller exactly as the daemon runs it.
    pub controller: DaemonConfig,
    /// The plant's effects; the sampler below draws the per-run values of wind, latency and
    /// mismatch, the rest (motor lag, noise levels, ESC) is as written here.
    pub plant: PlantModel,
    pub sampler: Sampler,
    pub outcome: OutcomeRules,
}

/// A closed range [lo, hi] drawn uniformly.
pub type Range = [f64; 2];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailKind {
    /// The motor stops (and spins down with the plant's fall time constant).
    Off,
    /// The propeller is lost: the motor spins at its command, no thrust.
    Prop,
    /// A damaged propeller keeps a fraction of its thrust.
    Partial,
    /// No failure (the nominal spec).
    None,
}

impl FailKind {
    pub fn name(self) -> &'static str {
        match self {
            FailKind::Off => "off",
            FailKind::Prop => "prop",
            FailKind::Partial => "partial",
            FailKind::None => "none",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FailureChoice {
    pub kind: FailKind,
    pub weight: f64,
    /// Thrust the damaged propeller keeps (partial only).
    #[serde(default)]
    pub thrust_fraction: Range,
}

/// ± relative half-widths of the mismatch factors (0.15: uniform in [0.85, 1.15]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct MismatchBounds {
    pub mass: f64,
    pub inertia: f64,
    pub thrust: f64,
    pub torque: f64,
    pub arm: f64,
    pub translational_drag: f64,
    pub rotational_drag: f64,
}

impl MismatchBounds {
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
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sampler {
    /// Hover this long before the set point is given (the start transient dies out).
    pub settle_s: f64,
    /// Start: horizontal position uniform in a disc of this radius, altitude in this range.
    pub start_radius_m: f64,
    pub start_altitude_m: Range,
    pub heading_deg: Range,
    /// The nominal set point: horizontal offset uniform in this disc, altitude in this range...
    pub setpoint_radius_m: f64,
    pub setpoint_altitude_m: Range,
    /// ...flown at most this fast vertically (the set point's altitude moves at this rate).
    pub max_climb_m_s: f64,
    /// The failure strikes this long after the set point is given.
    pub failure_after_setpoint_s: Range,
    /// Motors drawn uniformly.
    pub motors: Vec<Motor>,
    /// Failure kinds by weight; empty: no failure (then `nominal` says how long to fly).
    pub failures: Vec<FailureChoice>,
    /// Steady wind speed and the direction it blows toward.
    pub wind_m_s: Range,
    pub wind_toward_deg: Range,
    /// Peak gust speed.
    pub gust_m_s: Range,
    /// The estimate's latency (the controller compensates the plant file's nominal latency).
    pub latency_s: Range,
    pub mismatch: MismatchBounds,
    #[serde(default)]
    pub nominal: Option<NominalFlight>,
}

/// Flight without failure: a new set point every `step_interval_s` on the edge of the set-point
/// disc (the quad's largest step), for `duration_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NominalFlight {
    pub duration_s: f64,
    pub step_interval_s: f64,
}

/// The outcome rules (issue 8, fixed: terminated, fly-away, crashed, landed, in that order).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutcomeRules {
    /// Fly-away: higher than this above the true altitude at the failure...
    pub fly_away_rise_m: f64,
    /// ...or farther than this horizontally from the failure point...
    pub fly_away_distance_m: f64,
    /// ...or no touchdown this long after the failure (also a timeout).
    pub timeout_s: f64,
    /// Landed: first contact at most this fast vertically, horizontally, and this tilted.
    pub landed_vertical_speed_m_s: f64,
    pub landed_horizontal_speed_m_s: f64,
    pub landed_tilt_deg: f64,
}

fn range(key: &str, r: &Range) -> Result<(), KeyError> {
    crate::config::finite(key, r)?;
    if r[0] > r[1] {
        return Err(KeyError::new(
            key,
            format!("must be [lo, hi] with lo <= hi, got {r:?}"),
        ));
    }
    Ok(())
}

impl Validate for Sampler {
    fn validate(&self) -> Result<(), KeyError> {
        non_negative("settle_s", self.settle_s)?;
        non_negative("start_radius_m", self.start_radius_m)?;
        range("start_altitude_m", &self.start_altitude_m)?;
        if self.start_altitude_m[0] <= 0.0 {
            return Err(KeyError::new(
                "start_altitude_m",
                "must start above the ground",
            ));
        }
        range("heading_deg", &self.heading_deg)?;
        non_negative("setpoint_radius_m", self.setpoint_radius_m)?;
        range("setpoint_altitude_m", &self.setpoint_altitude_m)?;
        positive("max_climb_m_s", self.max_climb_m_s)?;
        range("failure_after_setpoint_s", &self.failure_after_setpoint_s)?;
        non_negative("failure_after_setpoint_s", self.failure_after_setpoint_s[0])?;
        if self.motors.is_empty() {
            return Err(KeyError::new("motors", "must list motors numbered 1-4"));
        }
        for (i, f) in self.failures.iter().enumerate() {
            positive(&format!("failures[{i}].weight"), f.weight)?;
            if f.kind == FailKind::None {
                return Err(KeyError::new(
                    format!("failures[{i}].kind"),
                    "\"none\" is written as an empty list",
                ));
            }
            range(
                &format!("failures[{i}].thrust_fraction"),
                &f.thrust_fraction,
            )?;
            if f.thrust_fraction[0] < 0.0 || f.thrust_fraction[1] > 1.0 {
                return Err(KeyError::new(
                    format!("failures[{i}].thrust_fraction"),
                    "must lie within [0, 1]",
                ));
            }
        }
        if self.failures.is_empty() && self.nominal.is_none() {
            return Err(KeyError::new(
                "nominal",
                "a spec without failures needs [sampler.nominal]",
            ));
        }
        if let Some(n) = &self.nominal {
            positive("nominal.duration_s", n.duration_s)?;
            positive("nominal.step_interval_s", n.step_interval_s)?;
        }
        range("wind_m_s", &self.wind_m_s)?;
        non_negative("wind_m_s", self.wind_m_s[0])?;
        range("wind_toward_deg", &self.wind_toward_deg)?;
        range("gust_m_s", &self.gust_m_s)?;
        non_negative("gust_m_s", self.gust_m_s[0])?;
        range("latency_s", &self.latency_s)?;
        non_negative("latency_s", self.latency_s[0])?;
        for (k, v) in crate::sim::mismatch::Factors::NAMES
            .iter()
            .zip(self.mismatch.as_array())
        {
            non_negative(&format!("mismatch.{k}"), v)?;
            if v >= 1.0 {
                return Err(KeyError::new(format!("mismatch.{k}"), "must be below 1"));
            }
        }
        Ok(())
    }
}

impl Validate for OutcomeRules {
    fn validate(&self) -> Result<(), KeyError> {
        positive("fly_away_rise_m", self.fly_away_rise_m)?;
        positive("fly_away_distance_m", self.fly_away_distance_m)?;
        positive("timeout_s", self.timeout_s)?;
        positive("landed_vertical_speed_m_s", self.landed_vertical_speed_m_s)?;
        positive(
            "landed_horizontal_speed_m_s",
            self.landed_horizontal_speed_m_s,
        )?;
        positive("landed_tilt_deg", self.landed_tilt_deg)
    }
}

impl Validate for Spec {
    fn validate(&self) -> Result<(), KeyError> {
        self.rates.validate().map_err(|e| e.within("rates"))?;
        if self.rates.control_hz != self.controller.rates.control_hz {
            return Err(KeyError::new(
                "rates.control_hz",
                "must equal the controller's rates.control_hz",
            ));
        }
        self.controller
            .validate()
            .map_err(|e| e.within("controller"))?;
        self.plant.validate().map_err(|e| e.within("plant"))?;
        self.sampler.validate().map_err(|e| e.within("sampler"))?;
        self.outcome.validate().map_err(|e| e.within("outcome"))
    }
}

impl Spec {
    pub fn load(path: &Path, sets: &[String]) -> Result<Self, ConfigError> {
        crate::config::load_with(path, sets)
    }

    /// The controller's delay compensation: the plant file's nominal estimate latency.
    pub fn nominal_latency_s(&self) -> f64 {
        self.plant.estimate.map(|e| e.latency_s).unwrap_or(0.0)
    }
}
