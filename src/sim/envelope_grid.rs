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
        positive("landing_tolerance_m", self.landing_tolerance_m)
    }
}
