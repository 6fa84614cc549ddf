//! Motion cue: a failed rotor seen in the vehicle's own rotation (SPEC §9, "the failure's own
//! signature").
//!
//! Each control step the measured body rates are differenced into a mean angular acceleration
//! over the interval since the last state, and compared with the model's: the rotor map applied
//! to the speeds the motors were believed to turn at (the command in effect passed through the
//! believed motor lag, integrated over the interval), with the gyroscopic and rotational-drag
//! terms. A rotor that stops giving thrust leaves a residual along a known direction: its own
//! torque contribution, negated (1: +pitch, 3: −pitch, 2: −roll, 4: +roll, with a yaw part of the
//! opposite sign to its reaction torque). Per motor, a one-sided CUSUM of the residual projected
//! on that direction, less a drift, detects; the motor whose statistic crosses the threshold is
//! the one named, so the same test isolates.
//!
//! The model is uncertain in known ways, and the cue counts only the evidence that survives them:
//! the drift grows with the predicted rotor acceleration (the inertia, thrust and arm mismatch),
//! and the residual taken is the smallest over the predictions with the commands one period early
//! and late (the estimate's latency known to a period) and with motors faster than believed.
//!
//! Pure: no clocks, the time comes with each sample.
use crate::config::{positive, KeyError, Validate};
use crate::flight::plant::{LagStep, MotorDynamics};
use crate::flight::vehicle::Vehicle;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionCueConfig {
    /// The motors' believed lag behind their command.
    pub motor: MotorDynamics,
    /// Step of the believed motor lag's integration within a control interval (s).
    pub model_step_s: f64,
    /// CUSUM drift: residual along a motor's signature below this is taken as model error
    /// (rad/s²)...
    pub drift_rad_s2: f64,
    /// ...plus this fraction of the predicted rotor angular acceleration along it (the model's
    /// relative error: inertia, thrust and arm mismatch)...
    pub model_uncertainty: f64,
    /// The measurement's latency is known to this many control periods (0 or 1): the residual
    /// counts only as far as the prediction with the commands shifted that far either way
    /// also leaves it.
    pub timing_spread_periods: usize,
    /// The believed lag is known only to this factor (0 to 1): the residual counts only as far
    /// as motors with their time constants scaled by it also leave it (0: motors that follow
    /// their command at once; 1: no second hypothesis).
    pub fast_motor_factor: f64,
    /// CUSUM threshold on the accumulated excess (rad/s: a rate error).
    pub threshold_rad_s: f64,
    /// A motor is judged only while its full-loss signature is at least this (rad/s²); below,
    /// its statistic decays by the drift.
    pub min_signature_rad_s2: f64,
    /// A longer gap between measured states restarts the cue (s).
    pub max_gap_s: f64,
    /// The believed speeds start as a guess (the first command): no judgement until the lag
    /// model has run this long (s).
    pub warmup_s: f64,
    /// When an ESC cue detects first, the motion statistic's leader confirms it, or disagrees,
    /// if it is at least this fraction of the threshold.
    pub confirm_fraction: f64,
}

impl Validate for MotionCueConfig {
    fn validate(&self) -> Result<(), KeyError> {
        self.motor.validate().map_err(|e| e.within("motor"))?;
        crate::config::positive_duration("model_step_s", self.model_step_s)?;
        positive("drift_rad_s2", self.drift_rad_s2)?;
        crate::config::non_negative("model_uncertainty", self.model_uncertainty)?;
        crate::config::in_range("fast_motor_factor", self.fast_motor_factor, 0.0, 1.0)?;
        if self.timing_spread_periods > 1 {
            return Err(KeyError::new("timing_spread_periods", "must be 0 or 1"));
        }
        positive("threshold_rad_s", self.threshold_rad_s)?;
        crate::config::non_negative("min_signature_rad_s2", self.min_signature_rad_s2)?;
        crate::config::positive_duration("max_gap_s", self.max_gap_s)?;
        crate::config::duration("warmup_s", self.warmup_s)?;
        positive("confirm_fraction", self.confirm_fraction)?;
        if self.confirm_fraction > 1.0 {
            return Err(KeyError::new("confirm_fraction", "must be at most 1"));
        }
        if self.model_step_s > self.max_gap_s {
            return Err(KeyError::new(
                "model_step_s",
                "must be shorter than max_gap_s",
            ));
        }
        Ok(())
    }
}

/// What one interval gave, for tests and tuning.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Residual {
    /// Measured minus predicted mean angular acceleration (rad/s², FRD).
    pub residual: Vector3<f64>,
    /// Its projection on each motor's unit full-loss signature (rad/s²).
    pub along: [f64; 4],
    /// Each motor's full-loss signature magnitude (rad/s²).
    pub signature: [f64; 4],
}

/// How many hypotheses there are at most: the nominal one, one period early, one late (each
/// through the believed lag), and motors at their command at once.
const HYPOTHESES: usize = 4;

#[derive(Debug, Clone)]
pub struct MotionCue {
    cfg: MotionCueConfig,
    inertia: Vector3<f64>,
    drag: Vector3<f64>,
    /// Angular acceleration per unit ω² of each motor (rad/s² per rad²/s²).
    columns: [Vector3<f64>; 4],
    omega_max: f64,
    lag: Option<LagStep>,
    fast_lag: Option<LagStep>,
    /// Believed rotor speeds at the last state's time, per timing hypothesis (nominal first).
    speeds: Option<[[f64; 4]; HYPOTHESES]>,
    /// Vehicle time from which the residual is judged (the end of the warm-up).
    judge_from_us: Option<u64>,
    /// The command in effect from the last state's time on, and the one before it.
    commands: [[f64; 4]; 2],
    /// The last call's time, and the last measured state's time and body rates.
    last_call_us: Option<u64>,
    last: Option<(u64, Vector3<f64>)>,
    /// CUSUM statistics (rad/s).
    g: [f64; 4],
    last_residual: Option<Residual>,
}

impl MotionCue {
    pub fn new(cfg: &MotionCueConfig, v: &Vehicle) -> Self {
        let inertia = Vector3::from(v.inertia_kg_m2);
        let c = v.torque_coefficient_n_m_s2;
        // Torque of each motor per unit ω² (SPEC §2), over the inertia, from the vehicle's
        // geometry (on the chapter's "+": 1 −pitch, 3 +pitch, 2 +roll, 4 −roll).
        let columns = v.geometry().rotors.map(|r| {
            let lr = r.arm_m * v.thrust_coefficient_n_s2;
            let [tx, ty] = r.torque_dir();
            Vector3::new(lr * tx, lr * ty, c * r.spin.sign()).component_div(&inertia)
        });
        Self {
            cfg: cfg.clone(),
            inertia,
            drag: Vector3::from(v.rotational_drag_n_m_s),
            columns,
            omega_max: v.max_rotor_speed_rad_s,
            lag: None,
            fast_lag: None,
            speeds: None,
            judge_from_us: None,
            commands: [[0.0; 4]; 2],
            last_call_us: None,
            last: None,
            g: [0.0; 4],
            last_residual: None,
        }
    }

    /// The CUSUM statistics (rad/s), by motor index.
    pub fn statistics(&self) -> [f64; 4] {
        self.g
    }

    pub fn threshold_rad_s(&self) -> f64 {
        self.cfg.threshold_rad_s
    }

    pub fn confirm_fraction(&self) -> f64 {
        self.cfg.confirm_fraction
    }

    /// Each motor's angular acceleration per unit ω² (rad/s² per rad²/s²): the signatures' source.
    pub fn columns(&self) -> [Vector3<f64>; 4] {
        self.columns
    }

    /// Zero the statistics (another cue judges meanwhile; the rotor model keeps running).
    pub fn clear_statistics(&mut self) {
        self.g = [0.0; 4];
    }

    /// The last interval's residual (None before two states).
    pub fn last_residual(&self) -> Option<&Residual> {
        self.last_residual.as_ref()
    }

    /// The last interval's residual along motor index `i`'s unit full-loss signature at the
    /// nominal timing (rad/s²; a rotor keeping k of its thrust leaves (1 − k) of the signature),
    /// and the signature's magnitude. None before two states.
    pub fn signature_residual(&self, i: usize) -> Option<(f64, f64)> {
        let r = self.last_residual.as_ref()?;
        let col = self.columns.get(i)?;
        let n = col.norm();
        (n > 0.0).then(|| (-r.residual.dot(col) / n, r.signature[i]))
    }

    /// The motor index with the largest statistic, and that statistic.
    pub fn leader(&self) -> (usize, f64) {
        let mut best = (0, self.g[0]);
        for (i, &g) in self.g.iter().enumerate().skip(1) {
            if g > best.1 {
                best = (i, g);
            }
        }
        best
    }

    fn clamp(&self, c: &[f64; 4]) -> [f64; 4] {
        c.map(|c| c.clamp(0.0, self.omega_max))
    }

    /// Advance believed rotor speeds `w` by `dt` under the held command `cmd`; the mean ω² over
    /// the interval.
    fn advance(&mut self, w: &mut [f64; 4], cmd: &[f64; 4], dt: f64) -> [f64; 4] {
        let h = self.cfg.model_step_s;
        let n = ((dt / h).round() as usize).clamp(1, 1000);
        let step = dt / n as f64;
        let lag = match self.lag {
            Some(l) if l.dt == step => l,
            _ => self.cfg.motor.step_factors(step),
        };
        self.lag = Some(lag);
        let mut mean = [0.0; 4];
        for _ in 0..n {
            for i in 0..4 {
                let w0 = w[i];
                w[i] = lag.advance(w0, cmd[i], self.omega_max);
                // Trapezoid of ω² over the sub-step.
                mean[i] += 0.5 * (w0 * w0 + w[i] * w[i]) / n as f64;
            }
        }
        mean
    }

    /// As `advance`, for motors faster than believed (`fast_motor_factor`).
    fn advance_fast(&mut self, w: &mut [f64; 4], cmd: &[f64; 4], dt: f64) -> [f64; 4] {
        let f = self.cfg.fast_motor_factor;
        if f <= 0.0 {
            *w = *cmd;
            return cmd.map(|c| c * c);
        }
        let h = self.cfg.model_step_s;
        let n = ((dt / h).round() as usize).clamp(1, 1000);
        let step = dt / n as f64;
        let m = self.cfg.motor;
        let fast = MotorDynamics {
            rise_time_constant_s: m.rise_time_constant_s * f,
            fall_time_constant_s: m.fall_time_constant_s * f,
            max_acceleration_rad_s2: m.max_acceleration_rad_s2 / f,
        };
        let lag = match self.fast_lag {
            Some(l) if l.dt == step => l,
            _ => fast.step_factors(step),
        };
        self.fast_lag = Some(lag);
        let mut mean = [0.0; 4];
        for _ in 0..n {
            for i in 0..4 {
                let w0 = w[i];
                w[i] = lag.advance(w0, cmd[i], self.omega_max);
                mean[i] += 0.5 * (w0 * w0 + w[i] * w[i]) / n as f64;
            }
        }
        mean
    }

    fn rotor(&self, mean_w2: &[f64; 4]) -> Vector3<f64> {
        let mut a = Vector3::zeros();
        for (col, w2) in self.columns.iter().zip(mean_w2) {
            a += col * *w2;
        }
        a
    }

    /// A measured state at `time_us` (its body rates; None: this period's state was lost), and the
    /// command the motors execute from this state's time on. Returns the index of a motor whose
    /// statistic crossed the threshold.
    pub fn step(
        &mut self,
        time_us: u64,
        rates: Option<&Vector3<f64>>,
        in_effect: &[f64; 4],
    ) -> Option<usize> {
        let command = self.clamp(&in_effect.map(|c| if c.is_finite() { c } else { 0.0 }));
        let rates = rates.filter(|w| w.iter().all(|x| x.is_finite()));
        let (Some(mut speeds), Some(tp)) = (self.speeds, self.last_call_us) else {
            // The first call: the motors are taken at their command.
            self.speeds = Some([command; HYPOTHESES]);
            self.commands = [command; 2];
            self.judge_from_us = Some(time_us + (self.cfg.warmup_s * 1e6).round() as u64);
            self.last_call_us = Some(time_us);
            self.last = rates.map(|w| (time_us, *w));
            return None;
        };
        if time_us <= tp {
            return None;
        }
        self.last_call_us = Some(time_us);
        let dt = ((time_us - tp) as f64 * 1e-6).min(self.cfg.max_gap_s * 10.0);
        // The interval's command under each hypothesis: the nominal one (in effect since the last
        // state), then one period early (the measurement fresher than the compensation assumes:
        // the command just given), then one late.
        let [nominal, before] = self.commands;
        let hyp_cmds = [nominal, command, before, nominal];
        let mut rotors = [Vector3::zeros(); HYPOTHESES];
        let mut nominal_w2 = [0.0; 4];
        for h in 0..HYPOTHESES {
            let mut w = speeds[h];
            let mean = if h == 3 {
                self.advance_fast(&mut w, &nominal, dt)
            } else {
                self.advance(&mut w, &hyp_cmds[h], dt)
            };
            speeds[h] = w;
            rotors[h] = self.rotor(&mean);
            if h == 0 {
                nominal_w2 = mean;
            }
        }
        self.speeds = Some(speeds);
        self.commands = [command, nominal];
        // Without a measurement the interval cannot be judged; the motors still turned.
        let w1 = *rates?;
        let (t0, w0) = self.last.replace((time_us, w1))?;
        if t0 != tp || time_us - t0 > (self.cfg.max_gap_s * 1e6).round() as u64 {
            // Not the interval just modelled, or too long a gap to trust the model over.
            self.g = [0.0; 4];
            return None;
        }
        if self.judge_from_us.is_some_and(|t| time_us < t) {
            return None;
        }
        let i = &self.inertia;
        let w = (w0 + w1) * 0.5;
        let iw = i.component_mul(&w);
        // Gyroscopic and drag terms at the interval's mean rate.
        let other = (-w.cross(&iw) - self.drag.component_mul(&w)).component_div(i);
        let measured = (w1 - w0) / dt;
        let r = measured - other - rotors[0];
        let timing = if self.cfg.timing_spread_periods > 0 {
            &rotors[..3]
        } else {
            &rotors[..1]
        };
        let instant = if self.cfg.fast_motor_factor < 1.0 {
            &rotors[3..]
        } else {
            &rotors[..0]
        };
        let mut res = Residual {
            residual: r,
            ..Residual::default()
        };
        let mut fired: Option<usize> = None;
        let columns = self.columns;
        for (k, (col, w2)) in columns.iter().zip(nominal_w2).enumerate() {
            let s = -col * w2;
            let mag = s.norm();
            res.signature[k] = mag;
            let (x, drift) = if mag >= self.cfg.min_signature_rad_s2 && mag > 0.0 {
                let u = s / mag;
                // Evidence only where every timing hypothesis sees it.
                let x = timing
                    .iter()
                    .chain(instant)
                    .map(|a| (measured - other - a).dot(&u))
                    .fold(f64::INFINITY, f64::min);
                let drift =
                    self.cfg.drift_rad_s2 + self.cfg.model_uncertainty * rotors[0].dot(&u).abs();
                (x, drift)
            } else {
                (0.0, self.cfg.drift_rad_s2)
            };
            res.along[k] = x;
            self.g[k] = (self.g[k] + (x - drift) * dt).max(0.0);
            if self.g[k] >= self.cfg.threshold_rad_s
                && fired.is_none_or(|f: usize| self.g[k] > self.g[f])
            {
                fired = Some(k);
            }
        }
        self.last_residual = Some(res);
        fired
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::detector::DetectorConfig;
    use crate::flight::plant::{MotorHealth, Plant};
    use crate::flight::rotors::invert_quad;
    use crate::flight::state::State;
    use crate::sim::rng::Rng;
    use std::path::Path;

    fn vehicle() -> Vehicle {
        crate::config::load(Path::new("config/pelican.toml")).expect("pelican.toml")
    }

    fn config() -> MotionCueConfig {
        let d: DetectorConfig =
            crate::config::load(Path::new("config/detector.toml")).expect("detector.toml");
        d.motion.expect("detector.toml has a [motion] section")
    }

    /// The realistic plant's motors hovering open loop on the hover speeds at 1 kHz; the cue at
    /// 100 Hz on the body rates with the realistic white noise (0.015 rad/s).
    struct Rig {
        plant: Plant,
        cue: MotionCue,
        cmd: [f64; 4],
        rng: Rng,
        t_us: u64,
    }

    impl Rig {
        fn new(seed: u64) -> Self {
            let v = vehicle();
            let cmd = invert_quad(&v, v.weight_n(), &Vector3::zeros()).speeds;
            let mut plant = Plant::new(
                v.clone(),
                State::at_rest(Vector3::new(0.0, 0.0, -10.0)),
                false,
            );
            plant.set_motor_dynamics(Some(config().motor));
            plant.set_rotor_speeds(cmd);
            Self {
                plant,
                cue: MotionCue::new(&config(), &v),
                cmd,
                rng: Rng::new(seed),
                t_us: 0,
            }
        }

        /// Fly `seconds`; the first motor index the cue names, with its time.
        fn run(&mut self, seconds: f64) -> Option<(usize, u64)> {
            let mut first = None;
            for _ in 0..(seconds * 100.0).round() as u64 {
                let noise = Vector3::new(self.rng.normal(), self.rng.normal(), self.rng.normal());
                let rates = self.plant.state().body_rates + noise * 0.015;
                if let Some(k) = self.cue.step(self.t_us, Some(&rates), &self.cmd) {
                    first = first.or(Some((k, self.t_us)));
                }
                for _ in 0..10 {
                    self.plant.step(&self.cmd, 1e-3);
                }
                self.t_us += 10_000;
            }
            first
        }
    }

    #[test]
    fn the_shipped_section_is_valid() {
        config().validate().expect("valid");
    }

    #[test]
    fn hover_with_the_realistic_rate_noise_does_not_alarm() {
        // 60 s: 6,000 intervals of noise alone. The statistic stays well below the threshold.
        let mut rig = Rig::new(3);
        assert_eq!(rig.run(60.0), None);
        let (_, g) = rig.cue.leader();
        assert!(g < 0.8 * config().threshold_rad_s, "{g}");
    }

    #[test]
    fn a_lost_propeller_at_hover_is_named_within_two_intervals() {
        // A prop lost at hover: ≈ 19 rad/s² along its signature at once (SPEC §9), 0.16 rad/s
        // over the drift in one 10 ms interval against a 0.1 threshold. The sign names the motor.
        for k in 0..4 {
            let mut rig = Rig::new(10 + k as u64);
            assert_eq!(rig.run(1.0), None);
            let t_fail = rig.t_us;
            rig.plant.set_health(k, MotorHealth::PropLost);
            let (named, at) = rig.run(0.2).expect("detected");
            assert_eq!(named, k, "motor {} named {}", k + 1, named + 1);
            // The first state showing the loss comes one period after it.
            assert!(at - t_fail <= 20_000, "{} ms", (at - t_fail) / 1000);
        }
    }

    #[test]
    fn a_stopped_motor_is_named_as_it_spins_down() {
        // An off motor keeps lifting while it spins down (35 ms fall constant): the signature
        // builds up to 1 − e^(−2t/τ) of the full loss, 68 % after 20 ms.
        for k in 0..4 {
            let mut rig = Rig::new(20 + k as u64);
            assert_eq!(rig.run(1.0), None);
            let t_fail = rig.t_us;
            rig.plant.set_health(k, MotorHealth::Off);
            let (named, at) = rig.run(0.2).expect("detected");
            assert_eq!(named, k);
            assert!(at - t_fail <= 40_000, "{} ms", (at - t_fail) / 1000);
        }
    }

    #[test]
    fn a_latency_one_period_off_the_model_does_not_alarm_in_command_chatter() {
        // The pitch pair's commands alternate ±250 rad/s every two periods (the quad controller
        // on a noisy attitude estimate chatters so); the measured rates are one period
        // fresher than the model assumes. The shipped cue stays quiet; one without the timing
        // hypotheses and the model-uncertainty drift alarms on the same flight.
        let mut rig = Rig::new(5);
        let naive = MotionCueConfig {
            timing_spread_periods: 0,
            fast_motor_factor: 1.0,
            model_uncertainty: 0.0,
            ..config()
        };
        let mut naive = MotionCue::new(&naive, &vehicle());
        let hover = rig.cmd;
        let (mut shipped_fired, mut naive_fired) = (false, false);
        let mut previous = hover;
        for step in 0..3000u64 {
            let s = if step % 4 < 2 { 250.0 } else { -250.0 };
            let cmd = [hover[0] + s, hover[1], hover[2] - s, hover[3]];
            let rates = rig.plant.state().body_rates;
            // The cues are told `previous` is in effect; the plant flies `cmd` already.
            shipped_fired |= rig.cue.step(rig.t_us, Some(&rates), &previous).is_some();
            naive_fired |= naive.step(rig.t_us, Some(&rates), &previous).is_some();
            for _ in 0..10 {
                rig.plant.step(&cmd, 1e-3);
            }
            previous = cmd;
            rig.t_us += 10_000;
        }
        assert!(!shipped_fired);
        assert!(naive_fired);
    }

    #[test]
    fn a_lost_state_or_a_gap_restarts_the_differencing_without_alarm() {
        let mut rig = Rig::new(7);
        rig.run(1.0);
        let t = rig.t_us;
        // A lost state, then one 0.2 s later with the vehicle rotated meanwhile: not judged.
        assert_eq!(rig.cue.step(t, None, &rig.cmd), None);
        let spun = Vector3::new(2.0, -2.0, 1.0);
        assert_eq!(rig.cue.step(t + 200_000, Some(&spun), &rig.cmd), None);
        assert_eq!(rig.cue.statistics(), [0.0; 4]);
        // Non-finite rates count as none.
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(rig.cue.step(t + 210_000, Some(&nan), &rig.cmd), None);
    }
}
