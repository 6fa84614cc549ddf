//! Backstepping law, chapter (2.15)–(2.20), SPEC §5: the planar part is designed along the one
//! horizontal direction the pair can push, β = [cos ψ, sin ψ] with ψ the pair frame's yaw.
use super::attitude::{AttitudeGains, AttitudeLoop, LawOutput, TiltLimits};
use super::filter::FilterConfig;
use super::reference::Reference;
use super::rotors::Pair;
use super::state::{euler_rates, State};
use super::vehicle::Vehicle;
use crate::config::{non_negative, KeyError, Validate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BacksteppingGains {
    pub k_upsilon: f64,
    pub k_alpha: f64,
    pub altitude_kp: f64,
    pub altitude_kd: f64,
    pub attitude: AttitudeGains,
    pub filter: FilterConfig,
}

impl Validate for BacksteppingGains {
    fn validate(&self) -> Result<(), KeyError> {
        non_negative("k_upsilon", self.k_upsilon)?;
        non_negative("k_alpha", self.k_alpha)?;
        non_negative("altitude_kp", self.altitude_kp)?;
        non_negative("altitude_kd", self.altitude_kd)?;
        self.attitude.validate().map_err(|e| e.within("attitude"))?;
        self.filter.validate().map_err(|e| e.within("filter"))
    }
}

#[derive(Debug, Clone)]
pub struct BacksteppingLaw {
    k_upsilon: f64,
    k_alpha: f64,
    kp_z: f64,
    kd_z: f64,
    pub(crate) inner: AttitudeLoop,
}

impl BacksteppingLaw {
    pub fn new(
        g: &BacksteppingGains,
        limits: &TiltLimits,
        vehicle: &Vehicle,
        pair: Pair,
        period_s: f64,
    ) -> Self {
        Self {
            k_upsilon: g.k_upsilon,
            k_alpha: g.k_alpha,
            kp_z: g.altitude_kp,
            kd_z: g.altitude_kd,
            inner: AttitudeLoop::new(pair, vehicle, g.attitude, &g.filter, limits, period_s),
        }
    }

    /// One step; `state` in the body frame.
    pub fn step(&mut self, state: &State, r: &Reference) -> LawOutput {
        let state = &self.inner.frame().state_in(state);
        let e = r.position - state.position;
        let de = r.velocity - state.velocity;
        let euler = state.euler();
        let psi_rate = euler_rates(&euler, &state.body_rates).z;
        let (s, c) = euler.z.sin_cos();
        let (kv, ka) = (self.k_upsilon, self.k_alpha);
        let along = e.x * c + e.y * s;
        // (2.19), (2.20), (2.17)
        let upsilon = kv * along;
        let alpha = (de.x * (kv + ka) + e.x) * c + (de.y * (kv + ka) + e.y) * s + kv * ka * along;
        let mu = Vector3::new(
            -psi_rate * s * upsilon + c * alpha,
            psi_rate * c * upsilon + s * alpha,
            // (2.15)
            r.acceleration.z + self.kd_z * de.z + self.kp_z * e.z,
        );
        self.inner.step(&mu, state)
    }
}
