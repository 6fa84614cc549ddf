//! The realistic plant's description (`config/realistic.toml`): which effects are on and how
//! strong. Every effect is optional; none set is the ideal plant.
use super::esc::EscModel;
use super::estimate::EstimateModel;
use super::imu::ImuModel;
use super::mismatch::Factors;
use super::wind::WindModel;
use crate::config::{ConfigError, KeyError, Validate};
use crate::flight::plant::MotorDynamics;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PlantModel {
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub motor: Option<MotorDynamics>,
    #[serde(default)]
    pub estimate: Option<EstimateModel>,
    #[serde(default)]
    pub wind: Option<WindModel>,
    #[serde(default)]
    pub mismatch: Option<Factors>,
    #[serde(default)]
    pub esc: Option<EscModel>,
    /// The IMU samples the vehicle sends (HIGHRES_IMU); absent: none.
    #[serde(default)]
    pub imu: Option<ImuModel>,
    /// Seed of the noise and gusts where nothing else chooses one (the SITL).
    #[serde(default)]
    pub seed: u64,
}

impl Validate for PlantModel {
    fn validate(&self) -> Result<(), KeyError> {
        if let Some(m) = &self.motor {
            m.validate().map_err(|e| e.within("motor"))?;
        }
        if let Some(m) = &self.estimate {
            m.validate().map_err(|e| e.within("estimate"))?;
        }
        if let Some(m) = &self.wind {
            m.validate().map_err(|e| e.within("wind"))?;
        }
        if let Some(m) = &self.mismatch {
            m.validate().map_err(|e| e.within("mismatch"))?;
        }
        if let Some(m) = &self.esc {
            m.validate().map_err(|e| e.within("esc"))?;
        }
        if let Some(m) = &self.imu {
            m.validate().map_err(|e| e.within("imu"))?;
        }
        Ok(())
    }
}

impl PlantModel {
    pub fn load(path: &Path, sets: &[String]) -> Result<Self, ConfigError> {
        crate::config::load_with(path, sets)
    }

    pub fn is_ideal(&self) -> bool {
        self.motor.is_none()
            && self.estimate.is_none()
            && self.wind.is_none()
            && self.mismatch.is_none()
            && self.esc.is_none()
            && self.imu.is_none()
    }
}
