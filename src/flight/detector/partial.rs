//! Partial failures (issue 10): a damaged propeller that keeps a fraction k of its thrust.
//!
//! Two parts, both pure:
//!
//! - **The judgement at a detection** ([`PartialConfig::judge`]): when a full-loss cue (motion or
//!   ESC) names a motor, the newest ESC sample says at once whether the loss is partial: the motor
//!   still turns at its expected speed (not a stopped motor: an "off" one spins down, its speed
//!   falls) and draws clearly less than its healthy load current but clearly more than its no-load
//!   current (not a lost propeller). Only then, and only when the fraction left is within the band
//!   this vehicle can fly a quadrotor on, is the verdict "damaged"; anything else (no telemetry, a
//!   sample from before the failure, a spun-down motor, a no-load current) is the full loss it was
//!   detected as, decided on the same call: the partial logic never delays a full loss.
//! - **The effectiveness estimate** ([`Effectiveness`]) while DEGRADED: k̂ by exponentially
//!   weighted least squares on the fraction of thrust left, from two measurements of it: the ESC
//!   current's load fraction (the plant's current falls toward no-load with k), and the motion
//!   residual along the motor's full-loss signature (what the rotors were believed to do at full
//!   effectiveness minus what the body did: (1 − k) times the signature).
//!
//! The band's floor is derived from the vehicle's own numbers, not a shared constant: a rotor at
//! hover carries a quarter of the weight, W / (4 ρu ω_max²) of its maximum thrust (Pelican
//! 19.3 %, X450 24.5 %); the quadrotor can fly on a rotor that keeps `flyable_margin` times that.
use crate::config::{positive, KeyError, Validate};
use crate::flight::vehicle::Vehicle;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartialConfig {
    /// Damaged only if the motor turns at least this fraction of its expected speed.
    pub min_speed_ratio: f64,
    /// ...and draws less than this fraction of its expected load current (above no-load).
    pub max_load_fraction: f64,
    /// σ of one ESC current sample (A)...
    pub current_noise_a: f64,
    /// ...and judged only where the flyable floor's share of the expected load current is at
    /// least this many σ: a lost propeller's no-load current plus noise never reaches it.
    pub noise_sigmas: f64,
    /// The newest ESC sample is evidence only if it is at most this old at the detection (s).
    pub max_sample_age_s: f64,
    /// Flyable as a quadrotor if the fraction left is at least this times the hover fraction.
    pub flyable_margin: f64,
    /// The ESC evidence in the damaged band this long, with no full-loss cue: a detection of its
    /// own (`Cause::Damaged`), the slower path (s).
    pub cue_persistence_s: f64,
    /// Time constant of the estimate's exponential forgetting (s).
    pub forgetting_time_s: f64,
    /// One ESC load fraction's standard deviation besides the noise (as a fraction of thrust).
    pub current_sigma: f64,
    /// One motion residual's standard deviation along the signature (rad/s²).
    pub motion_sigma_rad_s2: f64,
    /// Motion residuals count only where the motor's signature is at least this (rad/s²).
    pub min_signature_rad_s2: f64,
    /// DEGRADED escalates to the birotor emergency when k̂ stays below the floor this long (s)...
    pub escalate_persistence_s: f64,
    /// ...or when the quadrotor's tilt exceeds this (deg): it cannot hold its attitude.
    pub escalate_tilt_deg: f64,
}

impl Validate for PartialConfig {
    fn validate(&self) -> Result<(), KeyError> {
        for (k, v) in [
            ("min_speed_ratio", self.min_speed_ratio),
            ("max_load_fraction", self.max_load_fraction),
        ] {
            positive(k, v)?;
            if v >= 1.0 {
                return Err(KeyError::new(k, "must be below 1"));
            }
        }
        positive("current_noise_a", self.current_noise_a)?;
        positive("noise_sigmas", self.noise_sigmas)?;
        crate::config::positive_duration("max_sample_age_s", self.max_sample_age_s)?;
        positive("flyable_margin", self.flyable_margin)?;
        if self.flyable_margin < 1.0 {
            return Err(KeyError::new("flyable_margin", "must be at least 1"));
        }
        crate::config::positive_duration("cue_persistence_s", self.cue_persistence_s)?;
        crate::config::positive_duration("forgetting_time_s", self.forgetting_time_s)?;
        positive("current_sigma", self.current_sigma)?;
        positive("motion_sigma_rad_s2", self.motion_sigma_rad_s2)?;
        positive("min_signature_rad_s2", self.min_signature_rad_s2)?;
        crate::config::positive_duration("escalate_persistence_s", self.escalate_persistence_s)?;
        positive("escalate_tilt_deg", self.escalate_tilt_deg)?;
        if self.escalate_tilt_deg >= 90.0 {
            return Err(KeyError::new("escalate_tilt_deg", "must be below 90"));
        }
        Ok(())
    }
}

/// One motor's newest ESC sample, against what a healthy motor would do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EscEvidence {
    /// Vehicle time of the sample (µs).
    pub time_us: u64,
    /// Measured over expected (lagged command) speed.
    pub speed_ratio: f64,
    /// Measured over expected load current at the measured speed, both above no-load.
    pub load_fraction: f64,
    /// The expected load current above no-load at the measured speed (A).
    pub load_a: f64,
}

/// The fraction of its maximum thrust a rotor needs at hover: a quarter of the weight.
pub fn hover_fraction(v: &Vehicle) -> f64 {
    v.weight_n() / (4.0 * v.thrust_coefficient_n_s2 * v.max_rotor_speed_rad_s.powi(2))
}

impl PartialConfig {
    /// The least fraction of thrust a rotor may keep for this vehicle to stay a quadrotor.
    pub fn floor(&self, v: &Vehicle) -> f64 {
        (self.flyable_margin * hover_fraction(v)).min(1.0)
    }

    /// A full-loss cue named a motor at `time_us`: is it a damaged propeller the quadrotor can
    /// fly on? The fraction of thrust left if so (the load fraction), None for a full loss.
    pub fn judge(&self, v: &Vehicle, ev: Option<&EscEvidence>, time_us: u64) -> Option<f64> {
        let e = ev?;
        let age_s = time_us.saturating_sub(e.time_us) as f64 * 1e-6;
        let fresh = age_s <= self.max_sample_age_s;
        let turning = e.speed_ratio >= self.min_speed_ratio;
        let floor = self.floor(v);
        let judged = floor * e.load_a >= self.noise_sigmas * self.current_noise_a;
        let k = e.load_fraction;
        let damaged = k < self.max_load_fraction && k >= floor;
        (fresh && turning && judged && damaged && k.is_finite()).then_some(k)
    }
}

/// k̂ of one damaged rotor: exponentially weighted least squares on θ = 1 − k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Effectiveness {
    cfg: PartialConfig,
    floor: f64,
    /// Σ λ φ²/σ² and Σ λ φ y/σ².
    sxx: f64,
    sxy: f64,
    last_us: u64,
    /// Since when k̂ has been below the floor.
    below_since_us: Option<u64>,
}

impl Effectiveness {
    /// Start from the judgement's fraction `k0` at `time_us`, weighted as one ESC sample.
    pub fn new(cfg: &PartialConfig, v: &Vehicle, k0: f64, time_us: u64) -> Self {
        let w = 1.0 / (cfg.current_sigma * cfg.current_sigma);
        Self {
            cfg: *cfg,
            floor: cfg.floor(v),
            sxx: w,
            sxy: w * (1.0 - k0),
            last_us: time_us,
            below_since_us: None,
        }
    }

    /// The estimated fraction of thrust left, in [0, 1].
    pub fn k(&self) -> f64 {
        (1.0 - self.sxy / self.sxx).clamp(0.0, 1.0)
    }

    /// The fraction below which the quadrotor cannot fly on this rotor.
    pub fn floor(&self) -> f64 {
        self.floor
    }

    fn forget(&mut self, time_us: u64) {
        if time_us > self.last_us {
            let dt = (time_us - self.last_us) as f64 * 1e-6;
            let l = (-dt / self.cfg.forgetting_time_s).exp();
            self.sxx *= l;
            self.sxy *= l;
            self.last_us = time_us;
        }
    }

    fn add(&mut self, phi: f64, y: f64, sigma: f64) {
        if phi.is_finite() && y.is_finite() {
            let w = 1.0 / (sigma * sigma);
            self.sxx += w * phi * phi;
            self.sxy += w * phi * y;
        }
    }

    /// An ESC sample of the motor: its load fraction measures k directly, to the current noise
    /// over the load.
    pub fn on_esc(&mut self, e: &EscEvidence) {
        if e.load_a.is_nan() || e.load_a <= 0.0 {
            return;
        }
        self.forget(e.time_us);
        let sigma = (self.cfg.current_noise_a / e.load_a).hypot(self.cfg.current_sigma);
        self.add(1.0, 1.0 - e.load_fraction, sigma);
    }

    /// A motion residual at `time_us`: the measured minus the full-effectiveness prediction along
    /// the motor's unit signature (`along`, rad/s²), and the signature's magnitude.
    pub fn on_motion(&mut self, time_us: u64, along: f64, signature: f64) {
        if signature < self.cfg.min_signature_rad_s2 {
            return;
        }
        self.forget(time_us);
        self.add(signature, along, self.cfg.motion_sigma_rad_s2);
    }

    /// Judge at a control step: true once the quadrotor must give up on this rotor (k̂ below the
    /// floor for the persistence, or the tilt past the limit).
    pub fn escalate(&mut self, time_us: u64, tilt_rad: f64) -> bool {
        if tilt_rad > self.cfg.escalate_tilt_deg.to_radians() {
            return true;
        }
        if self.k() >= self.floor {
            self.below_since_us = None;
            return false;
        }
        let since = *self.below_since_us.get_or_insert(time_us);
        time_us.saturating_sub(since) as f64 * 1e-6 >= self.cfg.escalate_persistence_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicle() -> Vehicle {
        Vehicle::pelican()
    }

    fn cfg() -> PartialConfig {
        let d: crate::flight::detector::DetectorConfig = crate::config::load(std::path::Path::new(
            concat!(env!("CARGO_MANIFEST_DIR"), "/config/detector.toml"),
        ))
        .expect("detector.toml");
        d.partial.expect("[partial]")
    }

    fn ev(speed_ratio: f64, load_fraction: f64) -> EscEvidence {
        EscEvidence {
            time_us: 1_000_000,
            speed_ratio,
            load_fraction,
            load_a: 6.0,
        }
    }

    #[test]
    fn the_pelican_hovers_on_a_fifth_of_a_rotor() {
        let h = hover_fraction(&vehicle());
        assert!((h - 0.193).abs() < 0.002, "{h}");
        cfg().validate().expect("valid");
    }

    #[test]
    fn only_a_turning_motor_with_a_reduced_load_is_damaged() {
        let (c, v) = (cfg(), vehicle());
        let t = 1_005_000;
        assert_eq!(c.judge(&v, Some(&ev(1.0, 0.4)), t), Some(0.4));
        // A lost propeller: no-load current.
        assert_eq!(c.judge(&v, Some(&ev(1.0, 0.02)), t), None);
        // A stopped motor: it spins down and draws nothing.
        assert_eq!(c.judge(&v, Some(&ev(0.6, -0.05)), t), None);
        assert_eq!(c.judge(&v, Some(&ev(0.7, 0.4)), t), None);
        // A healthy-looking sample (from before the failure): the full loss it was detected as.
        assert_eq!(c.judge(&v, Some(&ev(1.0, 1.0)), t), None);
        // Below the flyable floor, or no telemetry, or a stale sample.
        assert_eq!(c.judge(&v, Some(&ev(1.0, 0.1)), t), None);
        assert_eq!(c.judge(&v, None, t), None);
        assert_eq!(c.judge(&v, Some(&ev(1.0, 0.4)), t + 1_000_000), None);
    }

    #[test]
    fn the_estimate_follows_the_motion_and_escalates_below_the_floor() {
        let (c, v) = (cfg(), vehicle());
        let mut e = Effectiveness::new(&c, &v, 0.4, 0);
        assert!((e.k() - 0.4).abs() < 1e-12);
        // The rotor then loses the rest: the residual is the whole signature (19 rad/s²).
        let mut t = 0;
        let mut escalated_at = None;
        for _ in 0..200 {
            t += 10_000;
            e.on_motion(t, 19.0, 19.0);
            if e.escalate(t, 0.0) && escalated_at.is_none() {
                escalated_at = Some(t);
            }
        }
        assert!(e.k() < 0.05, "{}", e.k());
        let at = escalated_at.expect("escalated");
        // The prior (one ESC sample, weight 1/0.05² = 400, θ = 0.6) against motion samples of
        // weight (19/3)² = 40 each at θ = 1: θ passes 1 − 0.24 after 7 samples (70 ms); then
        // the persistence. Within 10 samples and the persistence.
        assert!(
            at <= 10_000 * 10 + (c.escalate_persistence_s * 1e6) as u64,
            "{at}"
        );
        // A steady 40 % is held.
        let mut e = Effectiveness::new(&c, &v, 0.35, 0);
        for k in 1..=300 {
            e.on_motion(k * 10_000, 0.6 * 19.0, 19.0);
            assert!(!e.escalate(k * 10_000, 0.1));
        }
        assert!((e.k() - 0.4).abs() < 0.01, "{}", e.k());
        assert!(e.escalate(3_010_000, 80f64.to_radians()));
    }
}
