//! The vehicle's IMU as the emergency controller receives it (HIGHRES_IMU): gyro and specific
//! force sampled from the plant's truth at `rate_hz`, with white noise and a random-walk bias per
//! axis, arriving `latency_s` after the measurement. The one IMU synthesis: the campaign and the
//! SITL both use it.
use super::estimate::Channel;
use super::rng::Rng;
use crate::config::{non_negative, positive, KeyError, Validate};
use crate::flight::detector::ImuSample;
use crate::flight::state::State;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

const G: f64 = 9.81;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuModel {
    /// Samples per second (vehicle time); a divisor of the plant rate is sampled exactly.
    pub rate_hz: f64,
    /// From the measurement to its arrival at the controller (s).
    pub latency_s: f64,
    /// rad/s, rad/s/√s.
    pub gyro: Channel,
    /// m/s², m/s²/√s.
    pub accel: Channel,
}

impl Validate for ImuModel {
    fn validate(&self) -> Result<(), KeyError> {
        positive("rate_hz", self.rate_hz)?;
        non_negative("latency_s", self.latency_s)?;
        for (k, c) in [("gyro", self.gyro), ("accel", self.accel)] {
            non_negative(&format!("{k}.noise"), c.noise)?;
            non_negative(&format!("{k}.bias_walk"), c.bias_walk)?;
        }
        Ok(())
    }
}

/// Samples the plant after each of its steps and hands the samples out as they arrive.
#[derive(Debug, Clone)]
pub struct Imu {
    model: ImuModel,
    rng: Rng,
    /// Plant steps per sample, and the steps since the last sample.
    every: u64,
    steps: u64,
    latency_us: u64,
    bias: [Vector3<f64>; 2],
    /// Samples measured, not yet arrived (oldest first).
    pending: VecDeque<ImuSample>,
}

impl Imu {
    /// `dt_plant`: the spacing of `record` calls.
    pub fn new(model: ImuModel, dt_plant: f64, seed: u64) -> Self {
        let every = ((1.0 / model.rate_hz / dt_plant).round() as u64).max(1);
        let latency_us = (model.latency_s * 1e6).round() as u64;
        Self {
            model,
            rng: Rng::new(seed),
            every,
            steps: 0,
            latency_us,
            bias: [Vector3::zeros(); 2],
            pending: VecDeque::with_capacity((latency_us / 100 + 8) as usize),
        }
    }

    /// The sample period actually used (s), for `dt_plant` spacing.
    pub fn period_s(&self, dt_plant: f64) -> f64 {
        self.every as f64 * dt_plant
    }

    fn noisy(&mut self, i: usize, c: Channel, dt: f64) -> Vector3<f64> {
        let rng = &mut self.rng;
        let step = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * c.bias_walk * dt.sqrt();
        let white = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * c.noise;
        self.bias[i] += step;
        self.bias[i] + white
    }

    /// After a plant step of `dt` from `before` to `after`, ending at vehicle time `t_us`.
    pub fn record(&mut self, t_us: u64, before: &State, after: &State, dt: f64) {
        self.steps += 1;
        if self.steps < self.every {
            return;
        }
        self.steps = 0;
        let period = self.every as f64 * dt;
        // The step's mean acceleration less gravity, in the body: what an accelerometer reads.
        let a = (after.velocity - before.velocity) / dt - Vector3::new(0.0, 0.0, G);
        let f = after.attitude.inverse_transform_vector(&a);
        let m = self.model;
        let gyro = after.body_rates + self.noisy(0, m.gyro, period);
        let accel = f + self.noisy(1, m.accel, period);
        self.pending.push_back(ImuSample {
            time_us: t_us,
            gyro,
            accel,
        });
    }

    /// The next sample that has arrived by `now_us`.
    pub fn take(&mut self, now_us: u64) -> Option<ImuSample> {
        if self
            .pending
            .front()
            .is_some_and(|s| s.time_us + self.latency_us <= now_us)
        {
            self.pending.pop_front()
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn model(noise: f64) -> ImuModel {
        ImuModel {
            rate_hz: 500.0,
            latency_s: 0.002,
            gyro: Channel {
                noise,
                bias_walk: 0.0,
            },
            accel: Channel {
                noise: 0.0,
                bias_walk: 0.0,
            },
        }
    }

    #[test]
    fn samples_at_the_rate_after_the_latency_with_the_sigma() {
        let mut imu = Imu::new(model(0.015), 1e-3, 4);
        let s = State::at_rest(Vector3::zeros());
        let (mut n, mut s2) = (0u64, 0.0);
        let mut got = Vec::new();
        for k in 1..=40_000u64 {
            imu.record(k * 1000, &s, &s, 1e-3);
            while let Some(x) = imu.take(k * 1000) {
                // Arrives 2 ms after it was measured, never before.
                assert!(k * 1000 >= x.time_us + 2000);
                got.push(x.time_us);
                n += 1;
                s2 += x.gyro.x * x.gyro.x;
            }
        }
        // 500 Hz from a 1 kHz plant: every second step; the last one still in flight.
        assert_eq!(got.len(), 19_999);
        assert!(got.windows(2).all(|w| w[1] - w[0] == 2000));
        let sd = (s2 / n as f64).sqrt();
        // The sd's relative standard error is 1/√(2n) = 0.5 %: 3 % is six of them.
        assert!((sd - 0.015).abs() < 0.015 * 0.03, "{sd}");
    }

    #[test]
    fn the_accelerometer_reads_the_specific_force_in_the_body() {
        // At rest, level: −g along body z. Pitched 90° nose up (FRD), gravity lies along body x.
        let mut imu = Imu::new(model(0.0), 1e-3, 1);
        let level = State::at_rest(Vector3::zeros());
        imu.record(1000, &level, &level, 1e-3);
        imu.record(2000, &level, &level, 1e-3);
        let a = imu.take(10_000).expect("sample").accel;
        assert!((a - Vector3::new(0.0, 0.0, -G)).norm() < 1e-12, "{a}");
        let mut up = level;
        up.attitude = UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0);
        imu.record(3000, &up, &up, 1e-3);
        imu.record(4000, &up, &up, 1e-3);
        let a = imu.take(10_000).expect("sample").accel;
        assert!((a - Vector3::new(G, 0.0, 0.0)).norm() < 1e-9, "{a}");
    }
}
