//! The handover envelope's grid and pass criteria, as a scenario's `envelope` table holds them
//! (the sweep over it is `envelope`).
use crate::config::{all_non_negative, positive, KeyError, Validate};
use crate::flight::motor::Motor;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Failed motors to try (each picks its pair).
    pub failed_motors: Vec<Motor>,
    /// Initial spin magnitude, signed by the pair.
    pub spins_rad_s: Vec<f64>,
    /// Initial body rate about a horizontal body axis: magnitudes and axis directions from x_b.
    pub rates_rad_s: Vec<f64>,
    pub rate_directions_deg: Vec<f64>,
    pub tilts_deg: Vec<f64>,
    pub tilt_directions_deg: Vec<f64>,
    pub speeds_m_s: Vec<f64>,
    pub speed_directions_deg: Vec<f64>,
    pub settle_tilt_deg: f64,
    pub settle_within_s: f64,
    pub landing_tolerance_m: f64,
    /// The sweep through the daemon's supervisor, recovery first (`birotor envelope --recovery`).
    #[serde(default)]
    pub recovery: Option<RecoveryGrid>,
}

/// Issue 9's realistic hand-over states, flown through the supervisor from the failure on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoveryGrid {
    /// Start altitude (m above the ground).
    pub altitude_m: f64,
    /// Tilt about a horizontal axis at each direction (from x_b), and body rates likewise.
    pub tilts_deg: Vec<f64>,
    pub rates_rad_s: Vec<f64>,
    pub directions_deg: Vec<f64>,
    /// Horizontal speeds along x and y, and vertical speeds (NED, + down).
    pub horizontal_speeds_m_s: Vec<f64>,
    pub vertical_speeds_m_s: Vec<f64>,
    /// A pass: landed, touchdown slower than this, within this of the start.
    pub max_touchdown_m_s: f64,
    pub fence_m: f64,
    pub timeout_s: f64,
}

impl Validate for Grid {
    fn validate(&self) -> Result<(), KeyError> {
        all_non_negative("spins_rad_s", &self.spins_rad_s)?;
        all_non_negative("rates_rad_s", &self.rates_rad_s)?;
        all_non_negative("tilts_deg", &self.tilts_deg)?;
        for &v in &self.speeds_m_s {
            crate::config::in_range("speeds_m_s", v, 0.0, crate::config::bounds::MAX_SPEED)?;
        }
        positive("settle_tilt_deg", self.settle_tilt_deg)?;
        crate::config::positive_duration("settle_within_s", self.settle_within_s)?;
        if let Some(r) = &self.recovery {
            positive("recovery.altitude_m", r.altitude_m)?;
            all_non_negative("recovery.tilts_deg", &r.tilts_deg)?;
            all_non_negative("recovery.rates_rad_s", &r.rates_rad_s)?;
            positive("recovery.max_touchdown_m_s", r.max_touchdown_m_s)?;
            positive("recovery.fence_m", r.fence_m)?;
            crate::config::positive_duration("recovery.timeout_s", r.timeout_s)?;
        }
        positive("landing_tolerance_m", self.landing_tolerance_m)
    }
}
