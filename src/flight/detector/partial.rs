//! Partial failures (issue 10): a damaged propeller that keeps a fraction k of its thrust.
//!
//! Two parts, both pure:
//!
//! - **The judgement at a detection** ([`PartialConfig::verdict`]): when a full-loss cue (motion
//!   or ESC) names a motor, its newest ESC sample is judged: the motor still turns at its
//!   expected speed (not a stopped motor: an "off" one spins down, its speed falls) and draws
//!   clearly less than its healthy load current but clearly more than its no-load current (not a
//!   lost propeller). Only then, and only when the fraction left is within the band this vehicle
//!   can fly a quadrotor on, is the verdict "damaged". Where the sample settles the opposite (no
//!   telemetry, a spun-down motor, a no-load current at a load that tells) it is the full loss it
//!   was detected as, on the same call. Where it settles neither ([`Pending`]: a load too small
//!   for one sample to tell the damage from a lost propeller's noise, or a healthy-looking sample
//!   from before the failure the motion cue saw first) the samples taken after the detection
//!   judge, within `max_pending_s` of samples that can tell and `max_pending_total_s` in all,
//!   flown as DEGRADED meanwhile. A lost propeller waits there for one sample as a rule.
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
    /// A sample in the band but below the gate is the start of a pending judgement where the
    /// flyable floor's share of the expected load is at least this many σ (below it the next
    /// samples could not settle it in time either)...
    pub pending_sigmas: f64,
    /// ...which the following samples confirm (their mean current `noise_sigmas` σ of the mean
    /// above no-load, their mean fraction in the band) or reject (their mean fraction this many
    /// σ of the mean below the floor, a spun-down motor, or no decision within...
    pub reject_sigmas: f64,
    /// ...this long on samples that can tell (the floor's share of their load `pending_sigmas`
    /// above no-load; the others neither count nor run this clock): a full loss then) (s)...
    pub max_pending_s: f64,
    /// ...and a full loss this long after the detection in any case (s).
    pub max_pending_total_s: f64,
    /// A healthy-looking sample at the detection waits for the next one (it predates the failure
    /// the motion cue saw first) unless the motion residual along the motor's signature is
    /// already at least this fraction of a full loss's: then the full loss at once.
    pub full_loss_residual: f64,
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
        positive("pending_sigmas", self.pending_sigmas)?;
        positive("reject_sigmas", self.reject_sigmas)?;
        crate::config::positive_duration("max_pending_s", self.max_pending_s)?;
        crate::config::positive_duration("max_pending_total_s", self.max_pending_total_s)?;
        if self.max_pending_total_s < self.max_pending_s {
            return Err(KeyError::new(
                "max_pending_total_s",
                "must be at least max_pending_s",
            ));
        }
        positive("flyable_margin", self.flyable_margin)?;
        positive("full_loss_residual", self.full_loss_residual)?;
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
        self.in_band(v, ev?, time_us, self.noise_sigmas)
    }

    /// The sample's fraction if it is fresh, from a turning motor, within the band, and the
    /// floor's share of its load at least `sigmas` of the current noise.
    fn in_band(&self, v: &Vehicle, e: &EscEvidence, time_us: u64, sigmas: f64) -> Option<f64> {
        let age_s = time_us.saturating_sub(e.time_us) as f64 * 1e-6;
        let fresh = age_s <= self.max_sample_age_s;
        let turning = e.speed_ratio >= self.min_speed_ratio;
        let floor = self.floor(v);
        let judged = floor * e.load_a >= sigmas * self.current_noise_a;
        let k = e.load_fraction;
        let damaged = k < self.max_load_fraction && k >= floor;
        (fresh && turning && judged && damaged && k.is_finite()).then_some(k)
    }

    /// The judgement at a detection: [`judge`](Self::judge)'s verdict, or, where this one sample
    /// cannot tell, a pending judgement that the samples taken after the detection settle. One
    /// cannot tell where the load is too small for the current to tell a damaged propeller from a
    /// lost one's noise (a sample in the band, or below the floor by less than `reject_sigmas`),
    /// and where the sample reads healthy: it predates the failure that the motion cue saw (the
    /// cue is faster than the 100 Hz telemetry), or the cue named a healthy motor, whose next
    /// sample reads healthy again and is the full loss. Pending only where the floor's share of
    /// the load is `pending_sigmas` above no-load: a lost propeller's first sample after the
    /// detection, at no-load, is then that far below the floor.
    /// `motion`: the newest motion residual along the motor's signature over the signature (the
    /// fraction of thrust lost, 1 for a full loss), if there is one.
    pub fn verdict(
        &self,
        v: &Vehicle,
        ev: Option<&EscEvidence>,
        time_us: u64,
        motion: Option<f64>,
    ) -> Verdict {
        let Some(e) = ev else {
            return Verdict::Full;
        };
        if let Some(k) = self.in_band(v, e, time_us, self.noise_sigmas) {
            return Verdict::Damaged(k);
        }
        match self.undecided(v, e, time_us, motion) {
            Some(k0) => Verdict::Pending(Pending {
                detected_us: time_us,
                last_us: time_us,
                judged_us: 0,
                k0,
                n: 0,
                current_a: 0.0,
                load_a: 0.0,
            }),
            None => Verdict::Full,
        }
    }

    /// The fraction to fly on while the next samples settle a judgement this sample leaves open:
    /// its own in the band, the floor below it, and a healthy-looking sample's 1 (the motor as it
    /// was flown before the detection). None where the sample settles it: a full loss.
    fn undecided(
        &self,
        v: &Vehicle,
        e: &EscEvidence,
        time_us: u64,
        motion: Option<f64>,
    ) -> Option<f64> {
        let age_s = time_us.saturating_sub(e.time_us) as f64 * 1e-6;
        let fresh = age_s <= self.max_sample_age_s;
        let turning = e.speed_ratio >= self.min_speed_ratio;
        let floor = self.floor(v);
        let judged = floor * e.load_a >= self.pending_sigmas * self.current_noise_a;
        let k = e.load_fraction;
        if !(fresh && turning && judged && k.is_finite()) {
            return None;
        }
        if k >= self.max_load_fraction {
            let full = motion.is_some_and(|m| m >= self.full_loss_residual);
            (!full).then_some(1.0)
        } else if k >= floor {
            Some(k)
        } else if (k - floor) * e.load_a >= -self.reject_sigmas * self.current_noise_a {
            Some(floor)
        } else {
            None
        }
    }
}

/// What a detection is, judged on its own call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// A damaged propeller keeping this fraction of its thrust: DEGRADED.
    Damaged(f64),
    /// Undecided by the one sample (a small load, or a sample from before the failure): DEGRADED
    /// while the next samples settle it (at most `max_pending_total_s`).
    Pending(Pending),
    /// The full loss it was detected as: the birotor emergency.
    Full,
}

/// The ESC samples of a pending judgement taken after its detection: their sums of the load
/// current above no-load and of the expected load.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pending {
    detected_us: u64,
    /// The newest sample seen (the detection's time to start with).
    last_us: u64,
    /// The time covered by samples that can tell (µs).
    judged_us: u64,
    /// The fraction the detection's sample read: the mixer's k̂ until the samples say more.
    k0: f64,
    n: u32,
    current_a: f64,
    load_a: f64,
}

/// A pending judgement after a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Settled {
    Damaged(f64),
    Open,
    Full,
}

impl Pending {
    /// The mean fraction of thrust left so far (the detection's sample's before any other).
    pub fn k(&self) -> f64 {
        if self.n == 0 {
            self.k0
        } else {
            self.current_a / self.load_a
        }
    }

    /// An ESC sample of the motor: each one taken after the detection counts once (one at or
    /// before it, or one already seen, changes nothing). One whose load is too small to tell (the
    /// floor's share below `pending_sigmas`: a rotor the quadrotor has commanded slow, braking a
    /// descent) is left out of the sums, which it would only dilute, and out of the clock.
    pub fn on_esc(&mut self, cfg: &PartialConfig, v: &Vehicle, e: &EscEvidence) -> Settled {
        if e.time_us <= self.last_us {
            return self.timed_out(cfg, e.time_us);
        }
        if !(e.load_fraction.is_finite() && e.load_a.is_finite() && e.load_a > 0.0) {
            return self.timed_out(cfg, e.time_us);
        }
        if e.speed_ratio < cfg.min_speed_ratio {
            return Settled::Full;
        }
        let dt = e.time_us - self.last_us;
        self.last_us = e.time_us;
        let floor = cfg.floor(v);
        if floor * e.load_a < cfg.pending_sigmas * cfg.current_noise_a {
            return self.timed_out(cfg, e.time_us);
        }
        self.judged_us += dt;
        self.n += 1;
        self.current_a += e.load_fraction * e.load_a;
        self.load_a += e.load_a;
        // The mean's σ is the sample's over √n; in sums, the sum's is √n times the sample's.
        let sigma = cfg.current_noise_a * f64::from(self.n).sqrt();
        let k = self.k();
        if self.current_a - floor * self.load_a < -cfg.reject_sigmas * sigma
            || k >= cfg.max_load_fraction
        {
            Settled::Full
        } else if self.current_a >= cfg.noise_sigmas * sigma && k >= floor {
            Settled::Damaged(k)
        } else {
            self.timed_out(cfg, e.time_us)
        }
    }

    /// Open until `max_pending_s` of samples that can tell, or `max_pending_total_s` after the
    /// detection; a full loss from then.
    pub fn timed_out(&self, cfg: &PartialConfig, time_us: u64) -> Settled {
        let waited = time_us.saturating_sub(self.detected_us) as f64 * 1e-6;
        let judged = self.judged_us as f64 * 1e-6;
        if judged >= cfg.max_pending_s || waited >= cfg.max_pending_total_s {
            Settled::Full
        } else {
            Settled::Open
        }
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

    /// Start again from `k` at `time_us` (a pending judgement's confirmed fraction: the samples
    /// after the detection, not the one it was opened on, which may predate the failure).
    pub fn restart(&mut self, k: f64, time_us: u64) {
        let w = 1.0 / (self.cfg.current_sigma * self.cfg.current_sigma);
        self.sxx = w;
        self.sxy = w * (1.0 - k);
        self.last_us = time_us;
        self.below_since_us = None;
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

    fn at(time_us: u64, load_fraction: f64, load_a: f64) -> EscEvidence {
        EscEvidence {
            time_us,
            speed_ratio: 1.0,
            load_fraction,
            load_a,
        }
    }

    #[test]
    fn a_small_load_is_judged_on_the_next_samples() {
        let (c, v) = (cfg(), vehicle());
        // 2.2 A of load (a descent's rotor): the floor's share is 0.53 A, 2.6 σ of the 0.2 A
        // noise; below the 5 σ gate, above the pending one.
        let l = 2.2;
        let t0 = 1_000_000;
        let first = at(t0 - 3_000, 0.4, l);
        assert_eq!(c.judge(&v, Some(&first), t0), None);
        let Verdict::Pending(p) = c.verdict(&v, Some(&first), t0, None) else {
            panic!("pending");
        };
        assert!((p.k() - 0.4).abs() < 1e-12);
        // Only the samples after the detection count: the one it was opened on may predate the
        // failure. A damaged propeller keeping 40 %: 0.88 A, 4.4 σ, then the two samples' sum
        // 8.8 σ against 5 × √2 = 7.1 σ. Each sample counts once (twice would be 8.8 σ at once).
        let mut d = p;
        let s1 = at(t0 + 7_000, 0.4, l);
        assert_eq!(d.on_esc(&c, &v, &s1), Settled::Open);
        assert_eq!(d.on_esc(&c, &v, &s1), Settled::Open);
        assert_eq!(d.on_esc(&c, &v, &first), Settled::Open);
        assert_eq!(
            d.on_esc(&c, &v, &at(t0 + 17_000, 0.4, l)),
            Settled::Damaged(0.4)
        );
        // A lost propeller: no-load, 2.6 σ below the floor's 0.53 A, past the 1.5 σ to reject.
        let mut lost = p;
        assert_eq!(lost.on_esc(&c, &v, &at(t0 + 7_000, 0.0, l)), Settled::Full);
        // The detection's sample a healthy rotor's, read low on noise (0.68), then the lost
        // propeller's noise (0.2: 0.44 A) and no-load: never damaged (with the detection's
        // sample counted, 1.5 + 0.44 A would have been 6.9 σ of two samples' 1.4 σ: 43 %, the
        // X450's campaign.toml seed 424242 run 2510, flown DEGRADED into a 111° tilt).
        let Verdict::Pending(mut healthy) = c.verdict(&v, Some(&at(t0 - 3_000, 0.68, l)), t0, None)
        else {
            panic!("pending");
        };
        assert_eq!(
            healthy.on_esc(&c, &v, &at(t0 + 7_000, 0.2, l)),
            Settled::Open
        );
        assert_eq!(
            healthy.on_esc(&c, &v, &at(t0 + 17_000, 0.0, l)),
            Settled::Full
        );
        // A spun-down motor is a full loss.
        let mut off = p;
        let mut slow = at(t0 + 7_000, 0.3, l);
        slow.speed_ratio = 0.5;
        assert_eq!(off.on_esc(&c, &v, &slow), Settled::Full);
        // Undecided (in between, 0.2): open until max_pending_s of such samples, then full.
        let mut open = p;
        let judged = (c.max_pending_s * 1e6) as u64;
        let mut t = t0 + 7_000;
        while t - t0 < judged {
            assert_eq!(open.on_esc(&c, &v, &at(t, 0.2, l)), Settled::Open, "{t}");
            t += 10_000;
        }
        assert_eq!(open.on_esc(&c, &v, &at(t, 0.2, l)), Settled::Full);
        // A rotor commanded slow (0.3 A of load) tells nothing: its samples neither count nor
        // run that clock, until max_pending_total_s after the detection.
        let mut slow = p;
        let total = t0 + (c.max_pending_total_s * 1e6) as u64;
        let mut t = t0 + 7_000;
        while t < total {
            assert_eq!(slow.on_esc(&c, &v, &at(t, 0.0, 0.3)), Settled::Open, "{t}");
            t += 10_000;
        }
        assert_eq!(slow.timed_out(&c, total - 1), Settled::Open);
        assert_eq!(slow.timed_out(&c, total), Settled::Full);
        // ...and the damage is judged once the load is back.
        let mut back = p;
        assert_eq!(
            back.on_esc(&c, &v, &at(t0 + 7_000, 0.0, 0.3)),
            Settled::Open
        );
        assert!(matches!(
            back.on_esc(&c, &v, &at(t0 + 17_000, 0.4, 6.0)),
            Settled::Damaged(_)
        ));
        // Where even the floor's share is below the pending gate the next samples could not
        // settle it in time: the full loss at once. No telemetry: full.
        let tiny = c.pending_sigmas * c.current_noise_a / c.floor(&v) * 0.9;
        assert_eq!(
            c.verdict(&v, Some(&at(t0, 0.5, tiny)), t0, None),
            Verdict::Full
        );
        assert_eq!(c.verdict(&v, None, t0, None), Verdict::Full);
        // A healthy-looking sample predates the failure the motion cue saw: flown as it was (1)
        // until the next one. A lost propeller's is at no-load, a healthy motor's (a wrong
        // isolation) healthy again: both the full loss; a damaged one's is judged as above.
        let Verdict::Pending(h) = c.verdict(&v, Some(&at(t0 - 8_000, 0.95, l)), t0, None) else {
            panic!("pending");
        };
        assert_eq!(h.k(), 1.0);
        // Unless the body's motion already shows a full loss (its residual the whole signature);
        // a partial's, 1 - k of it, waits.
        let early = at(t0 - 8_000, 0.95, l);
        assert_eq!(c.verdict(&v, Some(&early), t0, Some(1.0)), Verdict::Full);
        assert!(matches!(
            c.verdict(&v, Some(&early), t0, Some(0.6)),
            Verdict::Pending(_)
        ));
        let (mut lost, mut healthy, mut d) = (h, h, h);
        assert_eq!(lost.on_esc(&c, &v, &at(t0 + 2_000, 0.0, l)), Settled::Full);
        assert_eq!(
            healthy.on_esc(&c, &v, &at(t0 + 2_000, 0.97, l)),
            Settled::Full
        );
        let Settled::Damaged(k) = d.on_esc(&c, &v, &at(t0 + 2_000, 0.4, 6.0)) else {
            panic!("damaged");
        };
        assert!((k - 0.4).abs() < 1e-12, "{k}");
        // Below the floor within the noise (0.1 of 2.2 A is 1.4 σ under the floor's 0.53 A):
        // flown on the floor until the next samples; 2 σ under it is the full loss at once.
        let Verdict::Pending(b) = c.verdict(&v, Some(&at(t0, 0.11, l)), t0, None) else {
            panic!("pending");
        };
        assert_eq!(b.k(), c.floor(&v));
        let two_under = c.floor(&v) - 2.0 * c.current_noise_a / l;
        assert_eq!(
            c.verdict(&v, Some(&at(t0, two_under, l)), t0, None),
            Verdict::Full
        );
        // A large load is judged at once, as before.
        assert_eq!(
            c.verdict(&v, Some(&at(t0, 0.4, 6.0)), t0, None),
            Verdict::Damaged(0.4)
        );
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
