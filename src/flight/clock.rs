//! Vehicle time you can trust: which incoming states and ESC samples to adopt, by their stamps.
//!
//! The laws fly in vehicle time (SPEC §8), so one state stamped far in the future must not be
//! adopted: it would make every later, genuine state look old. A state more than a bound ahead
//! of the newest accepted one is rejected and counted. A clock that jumps *consistently* (an
//! autopilot reboot, a real time step: several consecutive states, continuous among themselves)
//! is re-synchronised instead.
//!
//! Internally the core runs on a continuous, never-decreasing time: vehicle time plus an offset
//! that changes only at a re-synchronisation, by exactly what keeps the core's time one control
//! period after the last accepted state. So the detector's persistences, the emergency plan and
//! touchdown keep running across a reboot with nothing to re-anchor by hand.
use crate::config::{positive, KeyError, Validate};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockConfig {
    /// A state stamped more than this ahead of the newest accepted one is rejected (s). In real
    /// time the wall time elapsed since that state is added (the vehicle's clock runs on).
    pub future_bound_s: f64,
    /// This many consecutive rejected states, continuous among themselves, re-synchronise.
    pub resync_states: u32,
    /// "Continuous": each at most this much after the previous one, and later than it (s).
    pub resync_max_gap_s: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        Self {
            future_bound_s: 0.05,
            resync_states: 3,
            resync_max_gap_s: 0.05,
        }
    }
}

impl Validate for ClockConfig {
    fn validate(&self) -> Result<(), KeyError> {
        positive("future_bound_s", self.future_bound_s)?;
        if self.future_bound_s > 10.0 {
            return Err(KeyError::new("future_bound_s", "must be at most 10 s"));
        }
        if !(2..=100).contains(&self.resync_states) {
            return Err(KeyError::new("resync_states", "must be 2 to 100"));
        }
        positive("resync_max_gap_s", self.resync_max_gap_s)?;
        if self.resync_max_gap_s > 1.0 {
            return Err(KeyError::new("resync_max_gap_s", "must be at most 1 s"));
        }
        Ok(())
    }
}

/// What to do with one incoming state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Newer than the newest accepted: fly it, at this core time (µs).
    Accept(u64),
    /// The newest accepted state again (same stamp, same content): a lockstep re-send.
    Resend,
    /// Stamped at or before the newest accepted, and not a re-send.
    Old,
    /// Stamped too far ahead.
    Future,
    /// Rejected states that were continuous among themselves: the clock jumped. Fly it at this
    /// core time (one control period after the last accepted state).
    Resync { core_us: u64, jump_us: i64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClockCounters {
    pub old: u64,
    pub future: u64,
    pub resend: u64,
    pub resync: u64,
    pub esc_future: u64,
    pub esc_old: u64,
}

#[derive(Debug, Clone)]
pub struct VehicleClock {
    cfg: ClockConfig,
    period_us: u64,
    bound_us: u64,
    max_gap_us: u64,
    /// Vehicle time of the newest accepted state, and a fingerprint of its content.
    newest: Option<(u64, u64)>,
    /// Core time = vehicle time + offset.
    offset: i128,
    /// The run of consecutive rejected states: (vehicle time of the last, how many).
    run: Option<(u64, u32)>,
    counters: ClockCounters,
}

impl VehicleClock {
    pub fn new(cfg: &ClockConfig, period_s: f64) -> Self {
        Self {
            cfg: *cfg,
            period_us: micros(period_s),
            bound_us: micros(cfg.future_bound_s),
            max_gap_us: micros(cfg.resync_max_gap_s),
            newest: None,
            offset: 0,
            run: None,
            counters: ClockCounters::default(),
        }
    }

    pub fn counters(&self) -> ClockCounters {
        self.counters
    }

    /// Vehicle time of the newest accepted state.
    pub fn newest_us(&self) -> Option<u64> {
        self.newest.map(|(t, _)| t)
    }

    /// Judge a state stamped `t_us` whose content hashes to `fingerprint`. `wall_elapsed_s`: wall
    /// time since the newest accepted state, in real time only (None in lockstep or sped up,
    /// where only vehicle time counts).
    pub fn judge(&mut self, t_us: u64, fingerprint: u64, wall_elapsed_s: Option<f64>) -> Verdict {
        let Some((newest, print)) = self.newest else {
            self.adopt(t_us, fingerprint);
            return Verdict::Accept(self.core(t_us));
        };
        if t_us == newest && fingerprint == print {
            self.counters.resend += 1;
            return Verdict::Resend;
        }
        let ahead = self.bound_us.saturating_add(
            wall_elapsed_s
                .filter(|w| w.is_finite() && *w > 0.0)
                .map_or(0, |w| micros(w.min(1e6))),
        );
        let verdict = if t_us <= newest {
            Verdict::Old
        } else if t_us - newest > ahead {
            Verdict::Future
        } else {
            self.adopt(t_us, fingerprint);
            return Verdict::Accept(self.core(t_us));
        };
        // Rejected: does it continue a run of rejected states?
        let n = match self.run {
            Some((last, n)) if t_us > last && t_us - last <= self.max_gap_us => n + 1,
            _ => 1,
        };
        self.run = Some((t_us, n));
        if n >= self.cfg.resync_states {
            let core_newest = self.core(newest);
            let core_us = core_newest.saturating_add(self.period_us);
            self.offset = i128::from(core_us) - i128::from(t_us);
            self.adopt(t_us, fingerprint);
            self.counters.resync += 1;
            let jump = i128::from(t_us) - i128::from(newest);
            return Verdict::Resync {
                core_us,
                jump_us: jump.clamp(i64::MIN.into(), i64::MAX.into()) as i64,
            };
        }
        match verdict {
            Verdict::Old => self.counters.old += 1,
            _ => self.counters.future += 1,
        }
        verdict
    }

    /// Judge an ESC sample's stamp: its core time, or None (rejected and counted) if it is ahead
    /// of the newest accepted state by more than the bound, or before the core's time origin.
    /// Older samples are passed on: the detector counts those that do not advance.
    pub fn esc(&mut self, t_us: u64, wall_elapsed_s: Option<f64>) -> Option<u64> {
        if let Some((newest, _)) = self.newest {
            let ahead = self.bound_us.saturating_add(
                wall_elapsed_s
                    .filter(|w| w.is_finite() && *w > 0.0)
                    .map_or(0, |w| micros(w.min(1e6))),
            );
            if t_us > newest && t_us - newest > ahead {
                self.counters.esc_future += 1;
                return None;
            }
        }
        let core = i128::from(t_us) + self.offset;
        if core < 0 {
            self.counters.esc_old += 1;
            return None;
        }
        Some(core.min(i128::from(u64::MAX)) as u64)
    }

    /// Core time → vehicle time (for reports to the ground station).
    pub fn vehicle_us(&self, core_us: u64) -> u64 {
        (i128::from(core_us) - self.offset).clamp(0, i128::from(u64::MAX)) as u64
    }

    fn adopt(&mut self, t_us: u64, fingerprint: u64) {
        self.newest = Some((t_us, fingerprint));
        self.run = None;
    }

    fn core(&self, t_us: u64) -> u64 {
        (i128::from(t_us) + self.offset).clamp(0, i128::from(u64::MAX)) as u64
    }
}

fn micros(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e6).round().min(u64::MAX as f64) as u64
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 10_000;

    fn clock() -> VehicleClock {
        VehicleClock::new(&ClockConfig::default(), 0.01)
    }

    #[test]
    fn one_future_stamp_is_rejected_and_the_next_genuine_state_flies() {
        let mut c = clock();
        assert_eq!(c.judge(5 * T, 1, None), Verdict::Accept(5 * T));
        assert_eq!(c.judge(5 * T + 1_000_000_000, 2, None), Verdict::Future);
        assert_eq!(c.judge(6 * T, 3, None), Verdict::Accept(6 * T));
        assert_eq!(c.counters().future, 1);
        // 5 periods ahead is inside the 50 ms bound; 6 are not.
        assert_eq!(c.judge(11 * T, 4, None), Verdict::Accept(11 * T));
        assert_eq!(c.judge(17 * T, 5, None), Verdict::Future);
    }

    #[test]
    fn real_time_adds_the_wall_time_elapsed() {
        let mut c = clock();
        c.judge(T, 1, None);
        // After a 0.5 s cut, the vehicle's clock has run on by as much.
        assert_eq!(c.judge(51 * T, 2, Some(0.5)), Verdict::Accept(51 * T));
        assert_eq!(c.judge(151 * T, 3, Some(0.5)), Verdict::Future);
    }

    #[test]
    fn a_resend_is_answered_and_not_counted_as_old() {
        let mut c = clock();
        c.judge(T, 7, None);
        assert_eq!(c.judge(T, 7, None), Verdict::Resend);
        assert_eq!(c.judge(T, 8, None), Verdict::Old);
        assert_eq!(c.counters().resend, 1);
        assert_eq!(c.counters().old, 1);
    }

    #[test]
    fn a_reboot_resynchronises_after_three_continuous_states_and_core_time_runs_on() {
        let mut c = clock();
        for k in 1..=500 {
            c.judge(k * T, k, None);
        }
        // The vehicle reboots: its clock restarts near 0.
        assert_eq!(c.judge(T, 1000, None), Verdict::Old);
        assert_eq!(c.judge(2 * T, 1001, None), Verdict::Old);
        match c.judge(3 * T, 1002, None) {
            Verdict::Resync { core_us, jump_us } => {
                assert_eq!(core_us, 501 * T);
                assert_eq!(jump_us, -497 * T as i64);
            }
            v => panic!("{v:?}"),
        }
        assert_eq!(c.judge(4 * T, 1003, None), Verdict::Accept(502 * T));
        assert_eq!(c.vehicle_us(502 * T), 4 * T);
        let n = c.counters();
        assert_eq!((n.old, n.resync), (2, 1));
    }

    #[test]
    fn scattered_bad_stamps_never_resynchronise() {
        let mut c = clock();
        c.judge(100 * T, 1, None);
        // Far apart from each other, or going backwards: not a consistent clock.
        for (i, t) in [1_000 * T, 3 * T, 2_000 * T, 2 * T, 5_000 * T]
            .into_iter()
            .enumerate()
        {
            let v = c.judge(t, 10 + i as u64, None);
            assert!(matches!(v, Verdict::Old | Verdict::Future), "{v:?}");
        }
        // A genuine state between two bad ones breaks a run.
        c.judge(50_000 * T, 20, None);
        c.judge(50_001 * T, 21, None);
        assert_eq!(c.judge(101 * T, 22, None), Verdict::Accept(101 * T));
        assert!(matches!(c.judge(50_002 * T, 23, None), Verdict::Future));
        assert_eq!(c.counters().resync, 0);
    }

    #[test]
    fn a_forward_jump_resynchronises_too() {
        let mut c = clock();
        c.judge(T, 1, None);
        let far = 1_000_000 * T;
        assert_eq!(c.judge(far, 2, None), Verdict::Future);
        assert_eq!(c.judge(far + T, 3, None), Verdict::Future);
        assert!(matches!(
            c.judge(far + 2 * T, 4, None),
            Verdict::Resync { core_us, .. } if core_us == 2 * T
        ));
    }

    #[test]
    fn esc_samples_are_bounded_like_states_and_mapped_to_core_time() {
        let mut c = clock();
        c.judge(100 * T, 1, None);
        assert_eq!(c.esc(100 * T, None), Some(100 * T));
        assert_eq!(c.esc(100 * T + 1_000_000_000, None), None);
        assert_eq!(c.counters().esc_future, 1);
        // Extreme stamps never overflow.
        assert_eq!(c.esc(u64::MAX, None), None);
        assert_eq!(c.judge(u64::MAX, 9, Some(f64::INFINITY)), Verdict::Future);
    }
}
