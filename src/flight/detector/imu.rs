//! The motion cue at the IMU's rate (issue 10): the same test as [`super::motion`] — measured
//! angular acceleration against the rotor map's prediction from the believed rotor speeds, a CUSUM
//! per motor along its full-loss signature — on gyro samples (HIGHRES_IMU, 250 Hz to 1 kHz)
//! instead of the 100 Hz state's body rates.
//!
//! Why it is faster: the gyro arrives a few milliseconds after the motion, where the state
//! estimate arrives 0–20 ms late and only every 10 ms; the rate change of a lost rotor (≈ 19 rad/s²
//! at hover) passes the noise within a few samples.
//!
//! How: each sample's interval is predicted from the commands in effect (a short schedule of the
//! commands sent, each acting from its state's time plus a believed delay), through the believed
//! motor lag, piecewise where a command changes within the interval. Per hypothesis the residual
//! rate (measured rate change minus predicted, accumulated) is averaged over blocks of
//! `average_samples` samples, which divides the white gyro noise by √N; the CUSUM takes the change
//! of that average from block to block. Averaging the residual (not the rates) keeps the
//! prediction on exactly the kernel the measurement sees, so a command step flown by an instant
//! motor leaves nothing to find. As at the state rate, evidence counts only where every
//! hypothesis sees it: the command timing `timing_spread_s` early and late, and motors faster
//! than believed (instant at `fast_motor_factor = 0`); the drift grows with the predicted rotor
//! acceleration (the mismatch of inertia, thrust and arm).
//!
//! The fast-motor hypothesis has a price: a stopped motor whose command was falling (a
//! manoeuvre's start, or the quad's own limit cycle) looks, along its signature, like a healthy
//! fast one following the command down. The accelerometer tells them apart: a differential
//! command keeps the collective thrust, a stopped rotor takes its share with it. The thrust cue
//! ([`ThrustCueConfig`]) runs a CUSUM on the body-z specific force against the same believed
//! speeds' collective and the drag on a velocity carried on from the accelerometer between the
//! states; once it has seen thrust lost, the gyro's leader is named at a fraction of its
//! threshold if the runner-up is well behind.
//!
//! Pure: no clocks, the time comes with each sample.
use crate::config::{positive, KeyError, Validate};
use crate::flight::plant::{LagStep, MotorDynamics};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// One IMU sample in the body frame (FRD): gyro (rad/s) and specific force (m/s², what an
/// accelerometer reads: about (0, 0, −9.81) at rest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Vehicle time of the measurement (µs).
    pub time_us: u64,
    pub gyro: Vector3<f64>,
    pub accel: Vector3<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuCueConfig {
    /// Samples averaged into one block before differencing (1 to 32).
    pub average_samples: usize,
    /// CUSUM drift (rad/s²)...
    pub drift_rad_s2: f64,
    /// ...plus this fraction of the predicted rotor angular acceleration along the signature.
    pub model_uncertainty: f64,
    /// CUSUM threshold (rad/s of unexplained rate along a signature).
    pub threshold_rad_s: f64,
    /// From a state's time to the moment the command answering it acts on the motors (s), as
    /// the IMU's clock sees it: 0 in lockstep and in the campaign.
    pub command_delay_s: f64,
    /// The command timing is known to ± this (s): evidence counts only as far as the prediction
    /// with the commands that much earlier and later also leaves it.
    pub timing_spread_s: f64,
    /// As `[motion].fast_motor_factor`: motors with time constants scaled by this (0: instant)
    /// must also leave the evidence.
    pub fast_motor_factor: f64,
    /// A longer gap between samples restarts the statistics; no sample for this long (against
    /// the state's time) falls back to the state-rate cue (s).
    pub max_gap_s: f64,
    /// No judgement until samples have come for this long (s).
    pub warmup_s: f64,
    /// The rotors' effectiveness per axis (thrust × arm / inertia against the vehicle file's)
    /// is estimated online by least squares with this forgetting time (s; 0: not estimated, the
    /// model taken as it is).
    pub adaptation_time_s: f64,
    /// With the estimate, `model_uncertainty` per axis shrinks to this floor plus
    /// `adaptation_sigmas` standard errors of the estimate (never above `model_uncertainty`).
    pub min_model_uncertainty: f64,
    pub adaptation_sigmas: f64,
    /// The accelerometer's loss of thrust (absent: gyro only).
    #[serde(default)]
    pub thrust: Option<ThrustCueConfig>,
}

/// The loss of thrust on the accelerometer's body z: what a stopped rotor and a healthy one
/// commanded down fast cannot share (a differential command keeps the collective). It names no
/// motor; it lets the gyro's leader be named at a fraction of its threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrustCueConfig {
    /// CUSUM drift (m/s²) on the specific force's residual against its recent level...
    pub drift_m_s2: f64,
    /// ...plus this fraction of the predicted collective's change from that level.
    pub model_uncertainty: f64,
    /// CUSUM threshold (m/s of unexplained lost velocity along body z).
    pub threshold_m_s: f64,
    /// The recent level: the residual's mean over this window (s)...
    pub baseline_s: f64,
    /// ...ending this long before the newest block (s), so that a failure's onset is not in it.
    pub baseline_delay_s: f64,
    /// With the thrust lost, the gyro's leader is named at this fraction of its threshold...
    pub isolation_fraction: f64,
    /// ...if the runner-up is below this fraction of the leader.
    pub isolation_ratio: f64,
    /// The drag's velocity: the accelerometer integrated between states, pulled toward the
    /// estimate's velocity with this time constant (s; the estimate's noise is white).
    pub velocity_time_constant_s: f64,
}

impl Validate for ThrustCueConfig {
    fn validate(&self) -> Result<(), KeyError> {
        positive("drift_m_s2", self.drift_m_s2)?;
        crate::config::non_negative("model_uncertainty", self.model_uncertainty)?;
        positive("threshold_m_s", self.threshold_m_s)?;
        crate::config::positive_duration("baseline_s", self.baseline_s)?;
        crate::config::duration("baseline_delay_s", self.baseline_delay_s)?;
        crate::config::in_range("isolation_fraction", self.isolation_fraction, 0.0, 1.0)?;
        crate::config::in_range("isolation_ratio", self.isolation_ratio, 0.0, 1.0)?;
        crate::config::positive_duration(
            "velocity_time_constant_s",
            self.velocity_time_constant_s,
        )?;
        Ok(())
    }
}

impl Validate for ImuCueConfig {
    fn validate(&self) -> Result<(), KeyError> {
        if !(1..=32).contains(&self.average_samples) {
            return Err(KeyError::new("average_samples", "must be 1 to 32"));
        }
        positive("drift_rad_s2", self.drift_rad_s2)?;
        crate::config::non_negative("model_uncertainty", self.model_uncertainty)?;
        positive("threshold_rad_s", self.threshold_rad_s)?;
        crate::config::duration("command_delay_s", self.command_delay_s)?;
        crate::config::duration("timing_spread_s", self.timing_spread_s)?;
        crate::config::in_range("fast_motor_factor", self.fast_motor_factor, 0.0, 1.0)?;
        crate::config::positive_duration("max_gap_s", self.max_gap_s)?;
        crate::config::duration("warmup_s", self.warmup_s)?;
        crate::config::duration("adaptation_time_s", self.adaptation_time_s)?;
        crate::config::non_negative("min_model_uncertainty", self.min_model_uncertainty)?;
        crate::config::non_negative("adaptation_sigmas", self.adaptation_sigmas)?;
        if self.min_model_uncertainty > self.model_uncertainty {
            return Err(KeyError::new(
                "min_model_uncertainty",
                "must not exceed model_uncertainty",
            ));
        }
        if let Some(t) = &self.thrust {
            t.validate().map_err(|e| e.within("thrust"))?;
        }
        Ok(())
    }
}

/// Hypotheses: nominal timing, commands early, commands late (each through the believed lag),
/// and the fast motors at the nominal timing.
const H: usize = 4;
/// Commands remembered (a ring, oldest first): enough for `max_gap_s` plus the spread.
const SCHEDULE: usize = 16;

#[derive(Debug, Clone, Copy, Default)]
struct Block {
    /// Sums over the block's samples.
    residual: [Vector3<f64>; H],
    predicted: Vector3<f64>,
    /// The measured rate change and the unscaled nominal prediction (for the estimate).
    measured: Vector3<f64>,
    raw: Vector3<f64>,
    /// Specific force along body z, measured, and its rotor prediction per hypothesis (sums);
    /// the samples that had an accelerometer reading.
    force: f64,
    collective: [f64; H],
    forces: usize,
    time_us: f64,
    n: usize,
}

/// Blocks of residual specific force remembered for the thrust cue's baseline.
const RECENT: usize = 64;

/// A block's averages: time (µs), residual per hypothesis, nominal prediction, measured rate
/// change, unscaled nominal prediction.
type Averages = (
    f64,
    [Vector3<f64>; H],
    Vector3<f64>,
    Vector3<f64>,
    Vector3<f64>,
);

#[derive(Debug, Clone)]
pub struct ImuCue {
    cfg: ImuCueConfig,
    motor: MotorDynamics,
    fast: MotorDynamics,
    model_step_s: f64,
    min_signature: f64,
    omega_max: f64,
    inertia: Vector3<f64>,
    drag: Vector3<f64>,
    columns: [Vector3<f64>; 4],
    lag: Option<LagStep>,
    fast_lag: Option<LagStep>,
    /// Commands by the time they act from (µs, nominal timing), oldest first.
    schedule: [(u64, [f64; 4]); SCHEDULE],
    scheduled: usize,
    /// Believed rotor speeds at the last sample, per hypothesis.
    speeds: [[f64; 4]; H],
    last: Option<(u64, Vector3<f64>)>,
    first_gyro: Vector3<f64>,
    judge_from_us: u64,
    /// Accumulated since the (re)start: the gyroscopic and drag terms, and per hypothesis the
    /// rotors' predicted rate change.
    other: Vector3<f64>,
    predicted: [Vector3<f64>; H],
    block: Block,
    /// The previous block's averages: time, residual per hypothesis, nominal prediction,
    /// measured rate change, unscaled nominal prediction.
    previous: Option<Averages>,
    /// The unscaled nominal prediction accumulated since the (re)start.
    raw: Vector3<f64>,
    /// The effectiveness per axis and its least-squares sums (forgetting).
    gain: Vector3<f64>,
    sxx: Vector3<f64>,
    sxy: Vector3<f64>,
    syy: Vector3<f64>,
    s1: f64,
    g: [f64; 4],
    /// Collective specific force per unit Σω² (thrust coefficient / mass; m/s² per (rad/s)²).
    specific_thrust: f64,
    /// Per block (a ring, newest last): time (µs), measured body-z force minus the nominal
    /// prediction, the nominal prediction.
    recent: [(f64, f64, f64); RECENT],
    recent_n: usize,
    /// The thrust cue's statistic (m/s).
    thrust_g: f64,
    /// Translational drag over mass per NED axis (1/s) and gravity (m/s²).
    drag_per_mass: Vector3<f64>,
    gravity: f64,
    /// The velocity (NED) the drag acts on: the newest state's attitude, and the velocity
    /// propagated from the accelerometer, blended toward the states' (None before the first).
    attitude: UnitQuaternion<f64>,
    velocity: Option<(u64, Vector3<f64>)>,
    last_state_us: Option<u64>,
    /// Samples whose time did not advance, and non-finite ones.
    pub(super) rejected: u64,
}

impl ImuCue {
    /// `columns`: each motor's angular acceleration per unit ω² (the state-rate cue's).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &ImuCueConfig,
        motor: MotorDynamics,
        model_step_s: f64,
        min_signature: f64,
        omega_max: f64,
        inertia: Vector3<f64>,
        drag: Vector3<f64>,
        columns: [Vector3<f64>; 4],
        specific_thrust: f64,
        drag_per_mass: Vector3<f64>,
        gravity: f64,
    ) -> Self {
        let f = cfg.fast_motor_factor;
        let fast = MotorDynamics {
            rise_time_constant_s: motor.rise_time_constant_s * f.max(1e-9),
            fall_time_constant_s: motor.fall_time_constant_s * f.max(1e-9),
            max_acceleration_rad_s2: motor.max_acceleration_rad_s2 / f.max(1e-9),
        };
        Self {
            cfg: cfg.clone(),
            motor,
            fast,
            model_step_s,
            min_signature,
            omega_max,
            inertia,
            drag,
            columns,
            lag: None,
            fast_lag: None,
            schedule: [(0, [0.0; 4]); SCHEDULE],
            scheduled: 0,
            speeds: [[0.0; 4]; H],
            last: None,
            first_gyro: Vector3::zeros(),
            judge_from_us: 0,
            other: Vector3::zeros(),
            predicted: [Vector3::zeros(); H],
            block: Block::default(),
            previous: None,
            raw: Vector3::zeros(),
            gain: Vector3::repeat(1.0),
            sxx: Vector3::zeros(),
            sxy: Vector3::zeros(),
            syy: Vector3::zeros(),
            s1: 0.0,
            g: [0.0; 4],
            specific_thrust,
            recent: [(0.0, 0.0, 0.0); RECENT],
            recent_n: 0,
            thrust_g: 0.0,
            drag_per_mass,
            gravity,
            attitude: UnitQuaternion::identity(),
            velocity: None,
            last_state_us: None,
            rejected: 0,
        }
    }

    /// The estimated rotor effectiveness per axis (1: the vehicle file's).
    pub fn effectiveness(&self) -> Vector3<f64> {
        self.gain
    }

    /// The model's relative uncertainty per axis now.
    fn uncertainty(&self) -> Vector3<f64> {
        let prior = self.cfg.model_uncertainty;
        if self.cfg.adaptation_time_s <= 0.0 || self.s1 < 1.0 {
            return Vector3::repeat(prior);
        }
        Vector3::from_fn(|i, _| {
            if self.sxx[i] <= 0.0 {
                return prior;
            }
            let var = ((self.syy[i] - self.sxy[i] * self.sxy[i] / self.sxx[i]) / self.s1).max(0.0);
            let se = (var / self.sxx[i]).sqrt();
            (self.cfg.min_model_uncertainty + self.cfg.adaptation_sigmas * se).min(prior)
        })
    }

    /// One block's measured and predicted rate changes into the estimate.
    fn adapt(&mut self, span_s: f64, measured: &Vector3<f64>, raw: &Vector3<f64>) {
        let tau = self.cfg.adaptation_time_s;
        if tau <= 0.0 {
            return;
        }
        let l = (-span_s / tau).exp();
        self.sxx = self.sxx * l + raw.component_mul(raw);
        self.sxy = self.sxy * l + raw.component_mul(measured);
        self.syy = self.syy * l + measured.component_mul(measured);
        self.s1 = self.s1 * l + 1.0;
        let prior = self.cfg.model_uncertainty;
        for i in 0..3 {
            if self.sxx[i] > 0.0 {
                self.gain[i] = (self.sxy[i] / self.sxx[i]).clamp(1.0 - prior, 1.0 + prior);
            }
        }
    }

    pub fn statistics(&self) -> [f64; 4] {
        self.g
    }

    /// The vehicle's state (an estimate): the drag it flies in, which the accelerometer reads
    /// besides the thrust (descending at 1 m/s, the Pelican's 5 N·s/m is 4 m/s² along body z).
    /// Held until the next state; the wind is unknown and goes into the thrust cue's baseline.
    pub fn state(&mut self, time_us: u64, velocity: &Vector3<f64>, attitude: &UnitQuaternion<f64>) {
        if !velocity.iter().all(|v| v.is_finite()) || !attitude.coords.iter().all(|v| v.is_finite())
        {
            return;
        }
        let Some(c) = self.cfg.thrust.as_ref() else {
            return;
        };
        self.attitude = *attitude;
        let since = self
            .last_state_us
            .map(|t| time_us.saturating_sub(t) as f64 * 1e-6);
        self.last_state_us = Some(time_us);
        self.velocity = Some(match (self.velocity, since) {
            (Some((t, v)), Some(dt)) if dt > 0.0 && dt <= self.cfg.max_gap_s => {
                let a = 1.0 - (-dt / c.velocity_time_constant_s).exp();
                (t, v + (velocity - v) * a)
            }
            _ => (time_us, *velocity),
        });
    }

    /// The drag's body-z specific force now (m/s²), the velocity carried on by `accel` over
    /// [the last sample, `t_us`].
    fn drag_z(&mut self, t_us: u64, accel: &Vector3<f64>) -> f64 {
        let Some((t, v)) = self.velocity else {
            return 0.0;
        };
        let dt = t_us.saturating_sub(t) as f64 * 1e-6;
        let v = if dt > 0.0 && dt <= self.cfg.max_gap_s && accel.iter().all(|a| a.is_finite()) {
            v + (self.attitude * accel + Vector3::new(0.0, 0.0, self.gravity)) * dt
        } else {
            v
        };
        self.velocity = Some((t_us.max(t), v));
        let d = -self.drag_per_mass.component_mul(&v);
        self.attitude.inverse_transform_vector(&d).z
    }

    /// The thrust cue's statistic (m/s; 0 without the cue).
    pub fn thrust_statistic(&self) -> f64 {
        self.thrust_g
    }

    pub fn threshold_rad_s(&self) -> f64 {
        self.cfg.threshold_rad_s
    }

    /// Whether samples are coming: the last one within `max_gap_s` of `now_us`.
    pub fn fresh(&self, now_us: u64) -> bool {
        self.last.is_some_and(|(t, _)| {
            now_us.saturating_sub(t) <= (self.cfg.max_gap_s * 1e6).round() as u64
        })
    }

    /// Whether this cue judges at `now_us`: samples are coming and its warm-up is over (before,
    /// the state-rate cue judges).
    pub fn judging(&self, now_us: u64) -> bool {
        self.fresh(now_us) && now_us >= self.judge_from_us
    }

    /// The command answering the state at `state_us` (acting from `state_us` +
    /// `command_delay_s`).
    pub fn command(&mut self, state_us: u64, cmd: &[f64; 4]) {
        let from = state_us + (self.cfg.command_delay_s * 1e6).round() as u64;
        let cmd = cmd.map(|c| {
            if c.is_finite() {
                c.clamp(0.0, self.omega_max)
            } else {
                0.0
            }
        });
        if self.scheduled > 0 && self.schedule[self.scheduled - 1].0 >= from {
            // A repeated state (lockstep re-send): the newest answer replaces the entry.
            self.schedule[self.scheduled - 1] = (from, cmd);
            return;
        }
        if self.scheduled == SCHEDULE {
            self.schedule.copy_within(1.., 0);
            self.scheduled -= 1;
        }
        self.schedule[self.scheduled] = (from, cmd);
        self.scheduled += 1;
    }

    /// The command in effect at `t_us` with the schedule shifted by `shift_us`, and the time of
    /// the next change after `t_us` (None: none known).
    fn in_effect(&self, t_us: i64, shift_us: i64) -> ([f64; 4], Option<i64>) {
        let s = &self.schedule[..self.scheduled];
        // The latest entry acting at or before t; before the oldest, the oldest.
        let mut idx = 0;
        for (i, (from, _)) in s.iter().enumerate() {
            if *from as i64 + shift_us <= t_us {
                idx = i;
            } else {
                break;
            }
        }
        let next = s
            .get(idx + 1)
            .map(|(from, _)| *from as i64 + shift_us)
            .filter(|&n| n > t_us);
        (s[idx].1, next)
    }

    /// Advance speeds `w` over [a, b] (µs) under the schedule shifted by `shift_us`; the
    /// time-weighted mean ω².
    fn advance(&mut self, w: &mut [f64; 4], a: i64, b: i64, shift_us: i64, fast: bool) -> [f64; 4] {
        let mut mean = [0.0; 4];
        let total = (b - a) as f64;
        let mut t = a;
        while t < b {
            let (cmd, next) = self.in_effect(t, shift_us);
            let end = next.map_or(b, |n| n.min(b));
            let seg = (end - t) as f64 * 1e-6;
            let weight = (end - t) as f64 / total;
            if fast && self.cfg.fast_motor_factor <= 0.0 {
                *w = cmd;
                for (m, c) in mean.iter_mut().zip(cmd) {
                    *m += weight * c * c;
                }
            } else {
                let n = ((seg / self.model_step_s).round() as usize).clamp(1, 1000);
                let step = seg / n as f64;
                let cached = if fast { self.fast_lag } else { self.lag };
                let lag = match cached {
                    Some(l) if l.dt == step => l,
                    _ => {
                        let l = if fast { self.fast } else { self.motor }.step_factors(step);
                        if fast {
                            self.fast_lag = Some(l);
                        } else {
                            self.lag = Some(l);
                        }
                        l
                    }
                };
                for _ in 0..n {
                    for i in 0..4 {
                        let w0 = w[i];
                        w[i] = lag.advance(w0, cmd[i], self.omega_max);
                        mean[i] += weight * 0.5 * (w0 * w0 + w[i] * w[i]) / n as f64;
                    }
                }
            }
            t = end;
        }
        mean
    }

    fn rotor(&self, w2: &[f64; 4]) -> Vector3<f64> {
        let mut a = Vector3::zeros();
        for (c, w) in self.columns.iter().zip(w2) {
            a += c * *w;
        }
        a
    }

    fn restart(&mut self, t_us: u64, gyro: Vector3<f64>) {
        self.last = Some((t_us, gyro));
        self.first_gyro = gyro;
        self.other = Vector3::zeros();
        self.predicted = [Vector3::zeros(); H];
        self.block = Block::default();
        self.previous = None;
        self.raw = Vector3::zeros();
        self.g = [0.0; 4];
        self.recent_n = 0;
        self.thrust_g = 0.0;
    }

    /// One gyro sample; the index of a motor whose statistic crossed the threshold.
    pub fn sample(&mut self, s: &ImuSample) -> Option<usize> {
        if self.scheduled == 0 {
            // Nothing commanded yet: nothing to predict from.
            return None;
        }
        if !s.gyro.iter().all(|x| x.is_finite()) {
            self.rejected += 1;
            return None;
        }
        let t = s.time_us;
        let Some((tp, wp)) = self.last else {
            // The first sample: the motors are taken at their command.
            let (cmd, _) = self.in_effect(t as i64, 0);
            self.speeds = [cmd; H];
            self.judge_from_us = t + (self.cfg.warmup_s * 1e6).round() as u64;
            self.restart(t, s.gyro);
            return None;
        };
        if t <= tp {
            self.rejected += 1;
            return None;
        }
        let gap_us = (self.cfg.max_gap_s * 1e6).round() as u64;
        let spread = (self.cfg.timing_spread_s * 1e6).round() as i64;
        // The believed speeds follow the commands across any gap (capped: beyond the schedule
        // the oldest command is all there is).
        let a = (t - (t - tp).min(10 * gap_us)) as i64;
        let b = t as i64;
        let shifts = [0, -spread, spread, 0];
        let mut rotors = [Vector3::zeros(); H];
        let mut collective = [0.0; H];
        let drag_z = if self.cfg.thrust.is_some() {
            self.drag_z(t, &s.accel)
        } else {
            0.0
        };
        for (h, shift) in shifts.into_iter().enumerate() {
            let mut w = self.speeds[h];
            let mean = self.advance(&mut w, a, b, shift, h == 3);
            self.speeds[h] = w;
            rotors[h] = self.rotor(&mean);
            collective[h] = drag_z - self.specific_thrust * mean.iter().sum::<f64>();
        }
        if t - tp > gap_us {
            self.restart(t, s.gyro);
            return None;
        }
        let dt = (t - tp) as f64 * 1e-6;
        let i = &self.inertia;
        let w = (wp + s.gyro) * 0.5;
        let other = (-w.cross(&i.component_mul(&w)) - self.drag.component_mul(&w)).component_div(i);
        self.other += other * dt;
        self.last = Some((t, s.gyro));
        let measured = s.gyro - self.first_gyro - self.other;
        self.raw += rotors[0] * dt;
        for (h, r) in rotors.iter().enumerate() {
            self.predicted[h] += r.component_mul(&self.gain) * dt;
            self.block.residual[h] += measured - self.predicted[h];
        }
        self.block.predicted += self.predicted[0];
        self.block.measured += measured;
        self.block.raw += self.raw;
        if s.accel.z.is_finite() {
            self.block.force += s.accel.z;
            self.block.forces += 1;
        }
        for (c, p) in self.block.collective.iter_mut().zip(collective) {
            *c += p;
        }
        self.block.time_us += t as f64;
        self.block.n += 1;
        if self.block.n < self.cfg.average_samples {
            return None;
        }
        let b = std::mem::take(&mut self.block);
        let n = b.n as f64;
        let avg = b.residual.map(|r| r / n);
        let pred = b.predicted / n;
        let meas = b.measured / n;
        let raw = b.raw / n;
        let time = b.time_us / n;
        let collective = b.collective.map(|c| c / n);
        let thrust = if b.forces == b.n {
            self.thrust_block(time, b.force / n, &collective)
        } else {
            // A block without the accelerometer: its cue starts again.
            self.recent_n = 0;
            self.thrust_g = 0.0;
            None
        };
        let (t0, avg0, pred0, meas0, raw0) = self.previous.replace((time, avg, pred, meas, raw))?;
        let span = (time - t0) * 1e-6;
        // Learn only while nothing looks like a failure.
        let quiet = self.g.iter().all(|&g| g < 0.5 * self.cfg.threshold_rad_s);
        if quiet {
            self.adapt(span, &(meas - meas0), &(raw - raw0));
        }
        if t < self.judge_from_us {
            self.thrust_g = 0.0;
            return None;
        }
        if let Some((x, drift)) = thrust {
            self.thrust_g = (self.thrust_g + x - drift).max(0.0);
        }
        let mu = self.uncertainty();
        let w2 = self.speeds[0].map(|w| w * w);
        let mut fired: Option<usize> = None;
        for (k, (col, w2)) in self.columns.iter().zip(w2).enumerate() {
            let sig = -col * w2;
            let mag = sig.norm();
            let (x, drift) = if mag >= self.min_signature && mag > 0.0 {
                let u = sig / mag;
                let x = (0..H)
                    .map(|h| (avg[h] - avg0[h]).dot(&u))
                    .fold(f64::INFINITY, f64::min);
                // Per axis, so that errors of a pitch and a yaw prediction that cancel along
                // the signature still count.
                let rotor = (pred - pred0).abs().component_mul(&mu).dot(&u.abs());
                (x, self.cfg.drift_rad_s2 * span + rotor)
            } else {
                (0.0, self.cfg.drift_rad_s2 * span)
            };
            self.g[k] = (self.g[k] + x - drift).max(0.0);
            if self.g[k] >= self.cfg.threshold_rad_s
                && fired.is_none_or(|f: usize| self.g[k] > self.g[f])
            {
                fired = Some(k);
            }
        }
        fired.or_else(|| self.isolated())
    }

    /// With the thrust lost, the gyro's leader if it is clear enough.
    fn isolated(&self) -> Option<usize> {
        let c = self.cfg.thrust.as_ref()?;
        if self.thrust_g < c.threshold_m_s {
            return None;
        }
        let mut order = [0, 1, 2, 3];
        order.sort_by(|&a, &b| self.g[b].total_cmp(&self.g[a]));
        let (lead, second) = (self.g[order[0]], self.g[order[1]]);
        (lead >= c.isolation_fraction * self.cfg.threshold_rad_s
            && second < c.isolation_ratio * lead)
            .then_some(order[0])
    }

    /// One block into the thrust cue: its evidence (m/s, the least over the hypotheses) and drift,
    /// once the baseline window is filled.
    fn thrust_block(
        &mut self,
        time_us: f64,
        force: f64,
        collective: &[f64; H],
    ) -> Option<(f64, f64)> {
        let c = self.cfg.thrust?;
        let residual = collective.map(|p| force - p);
        if self.recent_n == RECENT {
            self.recent.copy_within(1.., 0);
            self.recent_n -= 1;
        }
        let span = self
            .recent_n
            .checked_sub(1)
            .map(|i| (time_us - self.recent[i].0) * 1e-6);
        self.recent[self.recent_n] = (time_us, residual[0], collective[0]);
        self.recent_n += 1;
        let span = span?;
        // The baseline: blocks from baseline_delay_s + baseline_s to baseline_delay_s ago.
        let newest = time_us;
        let (lo, hi) = (
            newest - (c.baseline_delay_s + c.baseline_s) * 1e6,
            newest - c.baseline_delay_s * 1e6,
        );
        // The residual's recent level: what the model leaves (the wind's drag, the mismatch)
        // changes slowly; a lost rotor, at once.
        let (mut sr, mut sp, mut k) = (0.0, 0.0, 0.0);
        for &(bt, r, p) in &self.recent[..self.recent_n] {
            if bt >= lo && bt <= hi {
                sr += r;
                sp += p;
                k += 1.0;
            }
        }
        let oldest = self.recent[0].0;
        if k < 1.0 || oldest > lo {
            return None;
        }
        let (base_r, base_p) = (sr / k, sp / k);
        // Lost thrust makes the body-z specific force less negative: a positive residual. The
        // hypotheses' residuals differ from the nominal's by their predictions only.
        let x = residual
            .iter()
            .map(|r| r - base_r)
            .fold(f64::INFINITY, f64::min);
        let drift = c.drift_m_s2 + c.model_uncertainty * (collective[0] - base_p).abs();
        Some((x * span, drift * span))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::detector::DetectorConfig;
    use crate::flight::plant::{MotorHealth, Plant};
    use crate::flight::rotors::invert_quad;
    use crate::flight::state::State;
    use crate::flight::vehicle::Vehicle;
    use crate::sim::rng::Rng;
    use std::path::Path;

    fn vehicle() -> Vehicle {
        crate::config::load(Path::new("config/pelican.toml")).expect("pelican.toml")
    }

    fn detector() -> DetectorConfig {
        crate::config::load(Path::new("config/detector.toml")).expect("detector.toml")
    }

    fn cue(cfg: &ImuCueConfig) -> ImuCue {
        let d = detector();
        let m = d.motion.expect("[motion]");
        let v = vehicle();
        let columns = crate::flight::detector::motion::MotionCue::new(&m, &v).columns();
        ImuCue::new(
            cfg,
            m.motor,
            m.model_step_s,
            m.min_signature_rad_s2,
            v.max_rotor_speed_rad_s,
            Vector3::from(v.inertia_kg_m2),
            Vector3::from(v.rotational_drag_n_m_s),
            columns,
            v.thrust_coefficient_n_s2 / v.mass_kg,
            Vector3::from(v.translational_drag_n_s_m) / v.mass_kg,
            v.gravity_m_s2,
        )
    }

    /// The plant at 1 kHz hovering open loop on the hover speeds, its motors with the believed
    /// lag's time constants scaled by `lag`; commands every 10 ms (each with the true state),
    /// gyro and accelerometer every 2 ms (500 Hz) with the realistic white noise (0.015 rad/s,
    /// 0.35 m/s²).
    struct Rig {
        plant: Plant,
        cue: ImuCue,
        cmd: [f64; 4],
        rng: Rng,
        t_us: u64,
        /// The thrust cue's statistic: its largest, and when it first reached its threshold.
        max_thrust: f64,
        thrust_at: Option<u64>,
    }

    impl Rig {
        fn new(seed: u64, lag: f64) -> Self {
            let v = vehicle();
            let cmd = invert_quad(&v, v.weight_n(), &Vector3::zeros()).speeds;
            let mut plant = Plant::new(v, State::at_rest(Vector3::new(0.0, 0.0, -10.0)), false);
            plant.set_motor_dynamics(detector().motion.map(|m| MotorDynamics {
                rise_time_constant_s: m.motor.rise_time_constant_s * lag,
                fall_time_constant_s: m.motor.fall_time_constant_s * lag,
                max_acceleration_rad_s2: m.motor.max_acceleration_rad_s2 / lag,
            }));
            plant.set_rotor_speeds(cmd);
            Self {
                plant,
                cue: cue(&detector().imu.expect("[imu]")),
                cmd,
                rng: Rng::new(seed),
                t_us: 0,
                max_thrust: 0.0,
                thrust_at: None,
            }
        }

        /// Fly `seconds` with `command(step)` each 10 ms; the first motor index named, and when.
        fn run(&mut self, seconds: f64, command: impl Fn(u64) -> [f64; 4]) -> Option<(usize, u64)> {
            let mut first = None;
            for _ in 0..(seconds * 1000.0).round() as u64 {
                if self.t_us.is_multiple_of(10_000) {
                    let st = *self.plant.state();
                    self.cue.state(self.t_us, &st.velocity, &st.attitude);
                    self.cmd = command(self.t_us / 10_000);
                    self.cue.command(self.t_us, &self.cmd);
                }
                let v0 = self.plant.state().velocity;
                self.plant.step(&self.cmd, 1e-3);
                self.t_us += 1000;
                if self.t_us.is_multiple_of(2000) {
                    let st = self.plant.state();
                    let a = (st.velocity - v0) / 1e-3 - Vector3::new(0.0, 0.0, 9.81);
                    let r = &mut self.rng;
                    let noise = Vector3::new(r.normal(), r.normal(), r.normal()) * 0.015;
                    let an = Vector3::new(r.normal(), r.normal(), r.normal()) * 0.35;
                    let s = ImuSample {
                        time_us: self.t_us,
                        gyro: st.body_rates + noise,
                        accel: st.attitude.inverse_transform_vector(&a) + an,
                    };
                    if let Some(k) = self.cue.sample(&s) {
                        first = first.or(Some((k, self.t_us)));
                    }
                    let g = self.cue.thrust_statistic();
                    self.max_thrust = self.max_thrust.max(g);
                    let th = self
                        .cue
                        .cfg
                        .thrust
                        .map_or(f64::INFINITY, |c| c.threshold_m_s);
                    if g >= th {
                        self.thrust_at = self.thrust_at.or(Some(self.t_us));
                    }
                }
            }
            first
        }
    }

    #[test]
    fn the_shipped_section_is_valid() {
        detector().imu.expect("[imu]").validate().expect("valid");
    }

    #[test]
    fn hover_with_the_realistic_gyro_noise_does_not_alarm() {
        // 60 s of noise alone, 15,000 blocks: the statistic stays below the threshold.
        let mut rig = Rig::new(3, 1.0);
        let hover = rig.cmd;
        assert_eq!(rig.run(60.0, |_| hover), None);
    }

    #[test]
    fn a_lost_propeller_at_hover_is_named_within_12_ms() {
        // ≈ 19 rad/s² along the signature at once (SPEC §9): past the threshold in ≈ 6 ms, plus
        // the block the sample falls in (4 ms) and one sample.
        for k in 0..4 {
            let mut rig = Rig::new(10 + k as u64, 1.0);
            let hover = rig.cmd;
            assert_eq!(rig.run(1.0, |_| hover), None);
            let t_fail = rig.t_us;
            rig.plant.set_health(k, MotorHealth::PropLost);
            let (named, at) = rig.run(0.2, |_| hover).expect("detected");
            assert_eq!(named, k, "motor {} named {}", k + 1, named + 1);
            assert!(at - t_fail <= 12_000, "{} ms", (at - t_fail) / 1000);
        }
    }

    #[test]
    fn a_stopped_motor_is_named_as_it_spins_down() {
        // The signature builds up as 1 − e^(−2t/τ) with τ = 35 ms: the rate residual is
        // ≈ 0.05 rad/s after 15 ms, ≈ 0.15 after 20 ms.
        for k in 0..4 {
            let mut rig = Rig::new(20 + k as u64, 1.0);
            let hover = rig.cmd;
            assert_eq!(rig.run(1.0, |_| hover), None);
            let t_fail = rig.t_us;
            rig.plant.set_health(k, MotorHealth::Off);
            let (named, at) = rig.run(0.2, |_| hover).expect("detected");
            assert_eq!(named, k);
            assert!(at - t_fail <= 30_000, "{} ms", (at - t_fail) / 1000);
        }
    }

    #[test]
    fn command_chatter_on_motors_up_to_the_fast_factor_does_not_alarm() {
        // The pitch pair's commands alternate ±250 rad/s every two periods (the quad controller
        // on a noisy estimate chatters so). Motors with the believed lag, and motors 1/0.6 as
        // fast, stay within the hypotheses (`fast_motor_factor` 0.6); motors twenty times as
        // fast (nearly the ideal plant's instant ones) lie outside them and alarm.
        let chatter = |hover: [f64; 4]| {
            move |step: u64| {
                let s = if step % 4 < 2 { 250.0 } else { -250.0 };
                [hover[0] + s, hover[1], hover[2] - s, hover[3]]
            }
        };
        for lag in [1.0, 0.6] {
            let mut rig = Rig::new(5, lag);
            let hover = rig.cmd;
            assert_eq!(rig.run(10.0, chatter(hover)), None, "lag x{lag}");
        }
        let mut rig = Rig::new(5, 0.05);
        let hover = rig.cmd;
        assert!(rig.run(10.0, chatter(hover)).is_some());
    }

    /// A stopped motor whose command was falling: at the failure, one period of the quad's limit
    /// cycle starts (motor k commanded 150 rad/s down and its opposite 150 up for 20 ms, then the
    /// reverse for 20 ms, then hover). The motor named and how long after, with and without the
    /// accelerometer's thrust cue.
    fn stopped_while_commanded_down(seed: u64, k: usize, thrust: bool) -> Option<(usize, u64)> {
        let mut rig = Rig::new(seed, 1.0);
        if !thrust {
            let mut cfg = detector().imu.expect("[imu]");
            cfg.thrust = None;
            rig.cue = cue(&cfg);
        }
        let hover = rig.cmd;
        assert_eq!(rig.run(1.5, |_| hover), None);
        let t_fail = rig.t_us;
        let first = t_fail / 10_000;
        rig.plant.set_health(k, MotorHealth::Off);
        let cycle = move |step: u64| {
            let d = match step - first {
                0 | 1 => -150.0,
                2 | 3 => 150.0,
                _ => 0.0,
            };
            let mut c = hover;
            c[k] += d;
            c[(k + 2) % 4] -= d;
            c
        };
        rig.run(0.2, cycle).map(|(m, at)| (m, at - t_fail))
    }

    #[test]
    fn the_lost_thrust_names_a_stopped_motor_a_falling_command_hid() {
        // Motors faster than believed (`fast_motor_factor`) would follow the falling command
        // toward the stopped motor's decay: the gyro alone cannot tell them apart for a while.
        // The collective can: the differential command keeps it, the stopped rotor does not
        // (at hover ≈ 2.45 m/s², a quarter of g).
        // Here (open loop, a single cycle) 34-38 ms with it, 38-42 without.
        let mut sooner = 0;
        for k in 0..4 {
            let (named, with) =
                stopped_while_commanded_down(30 + k as u64, k, true).expect("named");
            assert_eq!(named, k);
            assert!(with <= 40_000, "motor {}: {} ms", k + 1, with / 1000);
            let (named, without) =
                stopped_while_commanded_down(30 + k as u64, k, false).expect("named");
            assert_eq!(named, k);
            assert!(
                with <= without,
                "motor {}: {with} against {without} µs",
                k + 1
            );
            sooner += usize::from(with < without);
        }
        assert!(sooner >= 2, "sooner for {sooner} motors of 4");
    }

    #[test]
    fn the_thrust_of_a_stopped_motor_is_missed_within_25_ms() {
        // At hover a rotor carries a quarter of the weight (2.45 m/s² of specific force); off,
        // it spins down with the 35 ms fall time constant: the lost velocity passes the 7 mm/s
        // threshold (with the 0.5 m/s² drift) at the end of the fourth 4 ms block, 16 ms after
        // the failure; the noise (1 mm/s a block, about 2 by then) moves that by a block or two.
        for k in 0..4 {
            let mut rig = Rig::new(40 + k as u64, 1.0);
            let hover = rig.cmd;
            assert_eq!(rig.run(1.5, |_| hover), None);
            assert!(
                rig.thrust_at.is_none(),
                "before the failure: {}",
                rig.max_thrust
            );
            let t_fail = rig.t_us;
            rig.plant.set_health(k, MotorHealth::Off);
            rig.run(0.1, |_| hover);
            let at = rig.thrust_at.expect("seen") - t_fail;
            assert!(at <= 25_000, "motor {}: {} ms", k + 1, at / 1000);
        }
    }

    #[test]
    fn collective_steps_do_not_alarm() {
        // Climb and descent starts: all four commands 15 % up, then down, every 0.3 s, on
        // motors with the believed lag and on faster ones.
        for lag in [1.0, 0.6] {
            let mut rig = Rig::new(9, lag);
            let hover = rig.cmd;
            let steps = move |step: u64| {
                let f = match (step / 30) % 3 {
                    0 => 1.0,
                    1 => 1.15,
                    _ => 0.85,
                };
                hover.map(|w| w * f)
            };
            assert_eq!(rig.run(10.0, steps), None, "lag x{lag}");
            // The collective's changes are predicted: the thrust cue stays below half its
            // threshold.
            assert!(rig.max_thrust < 0.0035, "lag x{lag}: {}", rig.max_thrust);
        }
    }

    #[test]
    fn a_gap_restarts_and_bad_samples_are_refused() {
        let mut rig = Rig::new(7, 1.0);
        let hover = rig.cmd;
        rig.run(1.0, |_| hover);
        let t = rig.t_us;
        assert!(rig.cue.fresh(t));
        // 0.2 s later, rotated meanwhile: not judged, statistics restarted.
        let spun = ImuSample {
            time_us: t + 200_000,
            gyro: Vector3::new(2.0, -2.0, 1.0),
            accel: Vector3::zeros(),
        };
        assert_eq!(rig.cue.sample(&spun), None);
        assert_eq!(rig.cue.statistics(), [0.0; 4]);
        assert!(!rig.cue.fresh(t + 230_000));
        let before = rig.cue.rejected;
        let nan = ImuSample {
            gyro: Vector3::new(f64::NAN, 0.0, 0.0),
            ..spun
        };
        assert_eq!(rig.cue.sample(&nan), None);
        assert_eq!(rig.cue.sample(&spun), None);
        assert_eq!(rig.cue.rejected, before + 2);
    }
}
