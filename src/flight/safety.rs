//! The safety monitor of birotor flight (issue 9): whatever the laws do, the outcome is bounded.
//!
//! Two hard bounds hold at every measured state of an emergency: the vehicle never rises more
//! than `ceiling_m` above its altitude when the emergency began (judged on the apex it
//! would reach with the motors off now, h + v↑²/2g, so that cutting at the bound still keeps it),
//! and it never flies beyond `fence_radius_m` of the failure point. Reaching either switches the
//! motors off. Before that, non-convergence — the spin out of the laws' range, the altitude
//! rising, the tracking error past a bound, each for `persistence_s` — steps down a ladder:
//! re-plan from the current state, then an attitude-only descent at reduced thrust, then motors
//! off. So a fly-away (sustained climb or drift at full thrust) cannot persist: it is a rising
//! altitude or a growing distance, and both end the flight within the bounds.
use crate::config::{non_negative, positive, positive_duration, KeyError, Validate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Highest allowed rise above the altitude where the emergency began (stricter than issue
    /// 9's "the higher of the failure altitude and the plan": no plan may climb).
    pub ceiling_m: f64,
    /// Horizontal radius around the failure point.
    pub fence_radius_m: f64,
    /// The laws' stable spin range (|r|), judged once the chapter's law flies.
    pub spin_range_rad_s: [f64; 2],
    /// A climb faster than this counts as rising, when the vehicle is this far above its plan's
    /// reference (a plan that brakes a climb rises a little on purpose) or has no plan.
    pub rising_speed_m_s: f64,
    pub rising_margin_m: f64,
    /// Horizontal tracking error beyond this counts as diverging.
    pub tracking_error_m: f64,
    /// How long each non-convergence sign must last before the ladder steps down.
    pub persistence_s: f64,
    /// The fallback descent: thrust-axis level, descending at this speed.
    pub descent_speed_m_s: f64,
}

impl Validate for SafetyConfig {
    fn validate(&self) -> Result<(), KeyError> {
        positive("ceiling_m", self.ceiling_m)?;
        positive("fence_radius_m", self.fence_radius_m)?;
        let [lo, hi] = self.spin_range_rad_s;
        non_negative("spin_range_rad_s[0]", lo)?;
        if hi <= lo {
            return Err(KeyError::new(
                "spin_range_rad_s",
                "must be [low, high], low < high",
            ));
        }
        non_negative("rising_speed_m_s", self.rising_speed_m_s)?;
        non_negative("rising_margin_m", self.rising_margin_m)?;
        positive("tracking_error_m", self.tracking_error_m)?;
        positive_duration("persistence_s", self.persistence_s)?;
        positive("descent_speed_m_s", self.descent_speed_m_s)?;
        Ok(())
    }
}

/// Why the monitor acted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    Ceiling,
    Fence,
    Spin,
    Rising,
    Tracking,
}

impl Reason {
    pub fn name(self) -> &'static str {
        match self {
            Reason::Ceiling => "ceiling",
            Reason::Fence => "fence",
            Reason::Spin => "spin out of range",
            Reason::Rising => "rising",
            Reason::Tracking => "tracking error",
        }
    }
}

/// The rungs of the fallback ladder, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Rung {
    /// The plan flown as made (recovery, then the chapter's law).
    Plan,
    /// A new landing plan from the current state.
    Replan,
    /// Attitude-only descent at reduced thrust.
    Descent,
    /// Motors off.
    Cut,
}

impl Rung {
    pub fn name(self) -> &'static str {
        match self {
            Rung::Plan => "plan",
            Rung::Replan => "re-plan",
            Rung::Descent => "descent",
            Rung::Cut => "motors off",
        }
    }
}

/// What the monitor sees of one measured state.
#[derive(Debug, Clone, Copy)]
pub struct Observation {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    /// |spin| (rad/s).
    pub spin: f64,
    /// The chapter's law is flying (spin and tracking are judged only then).
    pub law_flying: bool,
    /// The reference position of this step, when a plan is flown.
    pub reference: Option<Vector3<f64>>,
}

#[derive(Debug, Clone)]
pub struct SafetyMonitor {
    cfg: SafetyConfig,
    gravity: f64,
    origin: Vector3<f64>,
    /// NED z of the ceiling (up is negative).
    ceiling_z: f64,
    rung: Rung,
    spin_s: f64,
    rising_s: f64,
    tracking_s: f64,
}

impl SafetyMonitor {
    /// At the failure: where it struck.
    pub fn new(cfg: &SafetyConfig, failure: &Vector3<f64>, gravity: f64) -> Self {
        Self {
            cfg: *cfg,
            gravity,
            origin: *failure,
            ceiling_z: failure.z - cfg.ceiling_m,
            rung: Rung::Plan,
            spin_s: 0.0,
            rising_s: 0.0,
            tracking_s: 0.0,
        }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.cfg
    }

    pub fn rung(&self) -> Rung {
        self.rung
    }

    /// One measured state, `dt` after the last: the rung stepped down to now, and why.
    pub fn check(&mut self, o: &Observation, dt: f64) -> Option<(Rung, Reason)> {
        if self.rung == Rung::Cut {
            return None;
        }
        let climb = (-o.velocity.z).max(0.0);
        let apex_z = o.position.z - climb * climb / (2.0 * self.gravity);
        if apex_z < self.ceiling_z {
            return Some(self.to(Rung::Cut, Reason::Ceiling));
        }
        if (o.position - self.origin).xy().norm() > self.cfg.fence_radius_m {
            return Some(self.to(Rung::Cut, Reason::Fence));
        }
        let [lo, hi] = self.cfg.spin_range_rad_s;
        let judged = o.law_flying && self.rung < Rung::Descent;
        let spin_out = judged && !(lo..=hi).contains(&o.spin);
        // Climbing counts when nothing asks for it: above the plan's reference (a plan that
        // brakes a climb rises a little on purpose), or with no plan.
        let rising = climb > self.cfg.rising_speed_m_s
            && o.reference
                .is_none_or(|r| o.position.z < r.z - self.cfg.rising_margin_m);
        let tracking = judged
            && o.reference
                .is_some_and(|r| (o.position - r).xy().norm() > self.cfg.tracking_error_m);
        let p = self.cfg.persistence_s - 1e-9;
        let mut why = None;
        for (on, timer, reason) in [
            (spin_out, &mut self.spin_s, Reason::Spin),
            (rising, &mut self.rising_s, Reason::Rising),
            (tracking, &mut self.tracking_s, Reason::Tracking),
        ] {
            *timer = if on { *timer + dt } else { 0.0 };
            if *timer >= p && why.is_none() {
                why = Some(reason);
            }
        }
        let reason = why?;
        let next = match self.rung {
            Rung::Plan => Rung::Replan,
            Rung::Replan => Rung::Descent,
            Rung::Descent | Rung::Cut => Rung::Cut,
        };
        Some(self.to(next, reason))
    }

    fn to(&mut self, rung: Rung, reason: Reason) -> (Rung, Reason) {
        self.rung = rung;
        self.spin_s = 0.0;
        self.rising_s = 0.0;
        self.tracking_s = 0.0;
        (rung, reason)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> SafetyConfig {
        SafetyConfig {
            ceiling_m: 1.0,
            fence_radius_m: 10.0,
            spin_range_rad_s: [3.0, 12.0],
            rising_speed_m_s: 0.2,
            rising_margin_m: 0.3,
            tracking_error_m: 3.0,
            persistence_s: 1.0,
            descent_speed_m_s: 0.7,
        }
    }

    fn obs(z: f64, vz: f64) -> Observation {
        Observation {
            position: Vector3::new(0.0, 0.0, z),
            velocity: Vector3::new(0.0, 0.0, vz),
            spin: 7.0,
            law_flying: true,
            reference: Some(Vector3::new(0.0, 0.0, z)),
        }
    }

    /// A climb at 3 m/s from 10 m: cut while the apex (h + v²/2g ≈ 0.46 m on) is still within
    /// the 1 m ceiling, long before 1 s of rising could step the ladder.
    #[test]
    fn a_climb_is_cut_before_its_apex_passes_the_ceiling() {
        let mut m = SafetyMonitor::new(&cfg(), &Vector3::new(0.0, 0.0, -10.0), 9.81);
        let mut z = -10.0;
        let mut cut = None;
        for k in 0..100 {
            z -= 3.0 * 0.01;
            if let Some(s) = m.check(&obs(z, -3.0), 0.01) {
                cut = Some((k, s));
                break;
            }
        }
        let (k, s) = cut.expect("cut");
        assert_eq!(s, (Rung::Cut, Reason::Ceiling));
        let apex = -z + 9.0 / (2.0 * 9.81) - 10.0;
        assert!(apex <= 1.0 + 0.03 && apex > 0.9, "apex {apex} at step {k}");
    }

    #[test]
    fn slow_rising_steps_down_the_ladder_once_per_persistence() {
        let mut m = SafetyMonitor::new(&cfg(), &Vector3::new(0.0, 0.0, -10.0), 9.81);
        let mut steps = vec![];
        for k in 0..250 {
            // 0.3 m/s up, starting 1.6 m below the failure altitude: the ceiling is far.
            let z = -8.4 - 0.003 * k as f64;
            // The plan holds 8 m: the vehicle rises from 0.4 m above it.
            let mut o = obs(z, -0.3);
            o.reference = Some(Vector3::new(0.0, 0.0, -8.0));
            if let Some(s) = m.check(&o, 0.01) {
                steps.push((k, s));
            }
        }
        assert_eq!(
            steps,
            vec![
                (99, (Rung::Replan, Reason::Rising)),
                (199, (Rung::Descent, Reason::Rising))
            ]
        );
    }

    /// A climb the plan asks for (braking an upward start) is not rising.
    #[test]
    fn a_climb_along_the_plan_is_not_rising() {
        let mut m = SafetyMonitor::new(&cfg(), &Vector3::new(0.0, 0.0, -10.0), 9.81);
        for k in 0..300 {
            let z = -8.0 - 0.003 * k as f64;
            assert_eq!(m.check(&obs(z, -0.3), 0.01), None, "step {k}");
        }
    }

    #[test]
    fn the_fence_cuts_and_spin_is_judged_only_under_the_law() {
        let mut m = SafetyMonitor::new(&cfg(), &Vector3::new(0.0, 0.0, -10.0), 9.81);
        let mut o = obs(-10.0, 0.0);
        o.spin = 20.0;
        o.law_flying = false;
        for _ in 0..200 {
            assert_eq!(m.check(&o, 0.01), None);
        }
        o.position.x = 10.5;
        assert_eq!(m.check(&o, 0.01), Some((Rung::Cut, Reason::Fence)));
        assert_eq!(m.check(&o, 0.01), None, "nothing after the cut");
    }
}
