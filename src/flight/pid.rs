//! PID-based (feedback-linearising) law, chapter (2.6)–(2.14), SPEC §4.
use super::attitude::{AttitudeGains, AttitudeLoop, LawOutput, TiltLimits};
use super::filter::FilterConfig;
use super::reference::Reference;
use super::rotors::Pair;
use super::state::State;
use super::vehicle::Vehicle;
use crate::config::{all_non_negative, KeyError, Validate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Kp, diagonal (x, y, z).
    pub position_kp: [f64; 3],
    /// Kd, diagonal.
    pub position_kd: [f64; 3],
    pub attitude: AttitudeGains,
    pub filter: FilterConfig,
}

impl Validate for PidGains {
    fn validate(&self) -> Result<(), KeyError> {
        all_non_negative("position_kp", &self.position_kp)?;
        all_non_negative("position_kd", &self.position_kd)?;
        self.attitude.validate().map_err(|e| e.within("attitude"))?;
        self.filter.validate().map_err(|e| e.within("filter"))
    }
}

#[derive(Debug, Clone)]
pub struct PidLaw {
    kp: Vector3<f64>,
    kd: Vector3<f64>,
    pub(crate) inner: AttitudeLoop,
}

impl PidLaw {
    pub fn new(
        g: &PidGains,
        limits: &TiltLimits,
        vehicle: &Vehicle,
        pair: Pair,
        period_s: f64,
    ) -> Self {
        Self {
            kp: Vector3::from(g.position_kp),
            kd: Vector3::from(g.position_kd),
            inner: AttitudeLoop::new(pair, vehicle, g.attitude, &g.filter, limits, period_s),
        }
    }

    /// One step; `state` in the body frame.
    pub fn step(&mut self, state: &State, r: &Reference) -> LawOutput {
        let state = &self.inner.frame().state_in(state);
        // (2.12): μ = p̈d + Kp·ep + Kd·ėp
        let e = r.position - state.position;
        let de = r.velocity - state.velocity;
        let mu = r.acceleration + self.kp.component_mul(&e) + self.kd.component_mul(&de);
        self.inner.step(&mu, state)
    }
}
