//! The inner loop both birotor laws share: the desired tilt and thrust from a commanded
//! acceleration, the θd filter, exact feedback linearisation of the controllable angle and the
//! propeller-speed inversion of the pair; with its gains and tilt limits. It works in the pair
//! frame (`rotors::PairFrame`): the state it is given is already turned into it, and the
//! controllable angle is that frame's pitch.
use super::affine;
use super::filter::{Filter, FilterConfig};
use super::rotors::{allocate_pair, invert_pair, CollectiveLimits, Pair, PairFrame};
use super::state::{euler_rates, State};
use super::vehicle::Vehicle;
use crate::config::{non_negative, positive, KeyError, Validate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Inner-loop PD gains on the controllable angle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeGains {
    pub kp: f64,
    pub kd: f64,
}

impl Validate for AttitudeGains {
    fn validate(&self) -> Result<(), KeyError> {
        positive("kp", self.kp)?;
        positive("kd", self.kd)
    }
}

/// Limits both laws apply to what they command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltLimits {
    /// Largest desired tilt of the controllable angle.
    pub max_tilt_deg: f64,
    /// Smallest commanded upward specific force, as a fraction of g (keeps θd defined when μz → g).
    pub min_lift_fraction: f64,
    /// The pair's collective limits with torque priority (issue 9); none: the chapter's plain
    /// inversion, clamped per motor.
    #[serde(default)]
    pub collective: Option<CollectiveLimits>,
}

impl Validate for TiltLimits {
    fn validate(&self) -> Result<(), KeyError> {
        if let Some(c) = &self.collective {
            c.validate().map_err(|e| e.within("collective"))?;
        }
        positive("max_tilt_deg", self.max_tilt_deg)?;
        if self.max_tilt_deg >= 90.0 {
            return Err(KeyError::new("max_tilt_deg", "must be below 90"));
        }
        non_negative("min_lift_fraction", self.min_lift_fraction)?;
        if self.min_lift_fraction >= 1.0 {
            return Err(KeyError::new("min_lift_fraction", "must be below 1"));
        }
        Ok(())
    }
}

/// One law step's result and what it computed on the way.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawOutput {
    /// Rotor speed commands (rad/s); the inactive pair is 0.
    pub speeds: [f64; 4],
    pub thrust_n: f64,
    /// The controllable torque (about the pair frame's y axis).
    pub torque_n_m: f64,
    /// Desired controllable angle before and after the filter.
    pub tilt_raw: f64,
    pub tilt_desired: f64,
    /// Measured controllable angle.
    pub tilt: f64,
    /// An active motor's command was clamped to [0, ω_max].
    pub saturated: bool,
}

/// The inner loop: desired angle and thrust from μ, filter, PD, feedback linearisation, inversion.
#[derive(Debug, Clone)]
pub struct AttitudeLoop {
    frame: PairFrame,
    vehicle: Vehicle,
    inertia: Vector3<f64>,
    gains: AttitudeGains,
    filter: Filter,
    max_tilt: f64,
    min_lift: f64,
    collective: Option<CollectiveLimits>,
}

impl AttitudeLoop {
    pub fn new(
        pair: Pair,
        vehicle: &Vehicle,
        gains: AttitudeGains,
        filter: &FilterConfig,
        limits: &TiltLimits,
        period_s: f64,
    ) -> Self {
        Self {
            frame: pair.frame(vehicle),
            vehicle: vehicle.clone(),
            inertia: Vector3::from(vehicle.inertia_kg_m2),
            gains,
            filter: Filter::new(filter, period_s),
            max_tilt: limits.max_tilt_deg.to_radians(),
            min_lift: limits.min_lift_fraction * vehicle.gravity_m_s2,
            collective: limits.collective,
        }
    }

    pub fn pair(&self) -> Pair {
        self.frame.pair
    }

    pub fn frame(&self) -> &PairFrame {
        &self.frame
    }

    pub fn filter(&self) -> &Filter {
        &self.filter
    }

    pub fn filter_mut(&mut self) -> &mut Filter {
        &mut self.filter
    }

    /// Thrust and raw desired angle that realise the commanded acceleration `mu` (SPEC §4.2, §4.7).
    pub fn thrust_and_tilt(&self, mu: &Vector3<f64>, psi: f64) -> (f64, f64) {
        let m = self.vehicle.mass_kg;
        let g = self.vehicle.gravity_m_s2;
        let down = (mu.z - g).min(-self.min_lift);
        let u = m * (mu.x * mu.x + mu.y * mu.y + down * down).sqrt();
        let (s, c) = psi.sin_cos();
        let tilt = ((mu.x * c + mu.y * s) / down).atan();
        (u, tilt.clamp(-self.max_tilt, self.max_tilt))
    }

    /// One step from μ; `state` in the pair frame (`PairFrame::state_in`).
    pub fn step(&mut self, mu: &Vector3<f64>, state: &State) -> LawOutput {
        let euler = state.euler();
        let rates = euler_rates(&euler, &state.body_rates);
        let axis = 1;
        let (u, tilt_raw) = self.thrust_and_tilt(mu, euler.z);
        let d = self.filter.step(tilt_raw);
        let e = d.y - euler[axis];
        let de = d.dy - rates[axis];
        let v = d.ddy + self.gains.kd * de + self.gains.kp * e;
        let ratio = self.vehicle.torque_coefficient_n_m_s2 / self.vehicle.thrust_coefficient_n_s2;
        let tau_psi = self.frame.spin_sign() * ratio * u;
        let (a, b) = affine::model(&self.inertia, &euler, &rates, &state.body_rates, tau_psi);
        let tau = (v - a) / b;
        let (inv, u, tau) = match &self.collective {
            Some(c) => allocate_pair(&self.vehicle, self.frame.pair, u, tau, c),
            None => (invert_pair(&self.vehicle, self.frame.pair, u, tau), u, tau),
        };
        LawOutput {
            speeds: inv.speeds,
            thrust_n: u,
            torque_n_m: tau,
            tilt_raw,
            tilt_desired: d.y,
            tilt: euler[axis],
            saturated: inv.saturated,
        }
    }
}
