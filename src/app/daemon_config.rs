//! The daemon's configuration file (`config/daemon.toml`).
use crate::config::{bounds, frequency, int_in_range, positive, ConfigError, KeyError, Validate};
use crate::flight::clock::ClockConfig;
use crate::flight::detector::DetectorConfig;
use crate::flight::law::LawsConfig;
use crate::flight::quad::QuadGains;
use crate::flight::supervisor::{FlightConfig, Supervisor, SupervisorConfig};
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
    /// Which vehicle stamps to trust (flight::clock).
    pub clock: ClockConfig,
    /// Who may command the daemon from the ground-station link.
    pub gcs: GcsAuthority,
    /// Where nominal-flight set-points may lead.
    pub geofence: Geofence,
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
    /// The vehicle link locks to the first address that sends valid state; another address is
    /// taken only after the locked one has been silent this long (s, wall time).
    pub vehicle_release_s: f64,
}

/// The MAVLink system ids whose commands and set-points are obeyed: a list, or "any".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Systems {
    Any(AnyWord),
    Ids(Vec<u8>),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AnyWord {
    #[serde(rename = "any")]
    Any,
}

impl Systems {
    pub fn allows(&self, system: u32) -> bool {
        match self {
            Systems::Any(_) => true,
            Systems::Ids(ids) => ids.iter().any(|&i| u32::from(i) == system),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GcsAuthority {
    pub systems: Systems,
}

/// Nominal set-points must stay inside this fence around the first position seen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geofence {
    pub radius_m: f64,
    /// Above `supervisor.ground_z_m`.
    pub min_altitude_m: f64,
    pub max_altitude_m: f64,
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
            .map_err(|e| e.within("supervisor"))?;
        self.clock.validate().map_err(|e| e.within("clock"))?;
        let stale = &self.supervisor.stale;
        if !(self.link.vehicle_release_s.is_finite()
            && self.link.vehicle_release_s >= stale.report_after_s
            && self.link.vehicle_release_s <= stale.descend_after_s)
        {
            return Err(KeyError::new(
                "link.vehicle_release_s",
                "must lie between supervisor.stale.report_after_s and descend_after_s",
            ));
        }
        if matches!(&self.gcs.systems, Systems::Ids(ids) if ids.is_empty()) {
            return Err(KeyError::new(
                "gcs.systems",
                "must list at least one system id, or be \"any\"",
            ));
        }
        let f = &self.geofence;
        positive("geofence.radius_m", f.radius_m)?;
        crate::config::non_negative("geofence.min_altitude_m", f.min_altitude_m)?;
        if !(f.max_altitude_m.is_finite() && f.max_altitude_m > f.min_altitude_m) {
            return Err(KeyError::new(
                "geofence.max_altitude_m",
                "must be finite and above geofence.min_altitude_m",
            ));
        }
        Ok(())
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
        let flight = FlightConfig {
            vehicle: self.vehicle.clone(),
            laws: self.laws.clone(),
            quad: self.quad.clone(),
            detector: self.detector.clone(),
            period_s: self.period_s(),
        };
        Supervisor::new(self.supervisor.clone(), &flight)
    }
}
