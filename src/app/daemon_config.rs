//! The daemon's configuration file (`config/daemon.toml`).
use crate::config::{bounds, frequency, int_in_range, ConfigError, KeyError, Validate};
use crate::flight::detector::DetectorConfig;
use crate::flight::law::LawsConfig;
use crate::flight::quad::QuadGains;
use crate::flight::supervisor::{Supervisor, SupervisorConfig};
use crate::flight::vehicle::Vehicle;
use crate::link::SigningConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    pub link: Links,
    pub identity: Identity,
    pub rates: DaemonRates,
    pub vehicle: Vehicle,
    pub laws: LawsConfig,
    pub quad: QuadGains,
    pub detector: DetectorConfig,
    pub supervisor: SupervisorConfig,
    /// MAVLink 2 signing policy, used with `--signing-key`.
    #[serde(default)]
    pub signing: SigningConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Links {
    pub vehicle: String,
    pub gcs: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identity {
    pub system_id: u8,
    pub component_id: u8,
    pub vehicle_system_id: u8,
    pub vehicle_component_id: u8,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonRates {
    pub control_hz: u32,
    pub actuator_status_hz: f64,
    pub heartbeat_hz: f64,
    pub counters_hz: f64,
}

impl Validate for DaemonConfig {
    fn validate(&self) -> Result<(), KeyError> {
        int_in_range(
            "rates.control_hz",
            self.rates.control_hz.into(),
            1,
            bounds::MAX_CONTROL_HZ,
        )?;
        frequency("rates.actuator_status_hz", self.rates.actuator_status_hz)?;
        frequency("rates.heartbeat_hz", self.rates.heartbeat_hz)?;
        frequency("rates.counters_hz", self.rates.counters_hz)?;
        self.vehicle.validate().map_err(|e| e.within("vehicle"))?;
        self.laws.validate().map_err(|e| e.within("laws"))?;
        self.quad.validate().map_err(|e| e.within("quad"))?;
        self.detector.validate().map_err(|e| e.within("detector"))?;
        self.signing.validate().map_err(|e| e.within("signing"))?;
        self.supervisor
            .validate()
            .map_err(|e| e.within("supervisor"))
    }
}

impl DaemonConfig {
    pub fn load(path: &Path, sets: &[String]) -> Result<Self, ConfigError> {
        crate::config::load_with(path, sets)
    }

    pub fn period_s(&self) -> f64 {
        1.0 / f64::from(self.rates.control_hz)
    }

    pub fn supervisor(&self) -> Supervisor {
        Supervisor::new(
            self.supervisor.clone(),
            &self.vehicle,
            &self.laws,
            &self.quad,
            &self.detector,
            self.period_s(),
        )
    }
}
