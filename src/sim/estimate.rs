//! The state estimate the controller receives: the truth some time ago, plus white noise and a
//! slowly wandering (random-walk) bias on every channel.
use super::rng::Rng;
use crate::config::{non_negative, KeyError, Validate};
use crate::flight::state::State;
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// One channel: per-axis white noise (σ) and a bias that walks by `bias_walk`·√s (σ per √s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Channel {
    pub noise: f64,
    pub bias_walk: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimateModel {
    /// m, m/√s.
    pub position: Channel,
    /// m/s, m/s/√s.
    pub velocity: Channel,
    /// Degrees (a small rotation about each body axis), °/√s.
    pub attitude_deg: Channel,
    /// Body rates: rad/s, rad/s/√s.
    pub body_rates: Channel,
    /// Age of the estimate when it arrives (rounded to plant steps).
    pub latency_s: f64,
}

impl Validate for EstimateModel {
    fn validate(&self) -> Result<(), KeyError> {
        for (k, c) in [
            ("position", self.position),
            ("velocity", self.velocity),
            ("attitude_deg", self.attitude_deg),
            ("body_rates", self.body_rates),
        ] {
            non_negative(&format!("{k}.noise"), c.noise)?;
            non_negative(&format!("{k}.bias_walk"), c.bias_walk)?;
        }
        non_negative("latency_s", self.latency_s)
    }
}

/// Keeps the recent truth and makes estimates from it.
#[derive(Debug, Clone)]
pub struct Estimator {
    model: EstimateModel,
    rng: Rng,
    history: VecDeque<State>,
    delay_steps: usize,
    bias: [Vector3<f64>; 4],
}

impl Estimator {
    /// `dt_plant`: the spacing of `record` calls.
    pub fn new(model: EstimateModel, dt_plant: f64, seed: u64) -> Self {
        let delay_steps = (model.latency_s / dt_plant).round() as usize;
        Self {
            model,
            rng: Rng::new(seed),
            history: VecDeque::with_capacity(delay_steps + 2),
            delay_steps,
            bias: [Vector3::zeros(); 4],
        }
    }

    /// The latency actually applied (s), for `dt_plant` spacing.
    pub fn delay_steps(&self) -> usize {
        self.delay_steps
    }

    /// The true state after a plant step.
    pub fn record(&mut self, truth: &State) {
        self.history.push_back(*truth);
        while self.history.len() > self.delay_steps + 1 {
            self.history.pop_front();
        }
    }

    fn noisy(&mut self, i: usize, c: Channel, dt: f64) -> Vector3<f64> {
        let walk = c.bias_walk * dt.sqrt();
        let rng = &mut self.rng;
        let step = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * walk;
        let white = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * c.noise;
        self.bias[i] += step;
        self.bias[i] + white
    }

    /// The estimate now; `dt` is the time since the previous one (for the bias walk). Before
    /// the history has filled, the oldest truth recorded.
    pub fn measure(&mut self, now: &State, dt: f64) -> State {
        let truth = self.history.front().copied().unwrap_or(*now);
        let m = self.model;
        let dp = self.noisy(0, m.position, dt);
        let dv = self.noisy(1, m.velocity, dt);
        let da = self.noisy(2, m.attitude_deg, dt).map(f64::to_radians);
        let dw = self.noisy(3, m.body_rates, dt);
        State {
            position: truth.position + dp,
            velocity: truth.velocity + dv,
            attitude: truth.attitude * UnitQuaternion::from_scaled_axis(da),
            body_rates: truth.body_rates + dw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(noise: f64, walk: f64, latency_s: f64) -> EstimateModel {
        let c = Channel {
            noise,
            bias_walk: walk,
        };
        EstimateModel {
            position: c,
            velocity: c,
            attitude_deg: c,
            body_rates: c,
            latency_s,
        }
    }

    #[test]
    fn white_noise_has_the_configured_sigma() {
        let mut e = Estimator::new(model(0.02, 0.0, 0.0), 1e-3, 9);
        let truth = State::at_rest(Vector3::new(1.0, 2.0, -3.0));
        e.record(&truth);
        let n = 50_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = e.measure(&truth, 0.01).position.x - 1.0;
            s += x;
            s2 += x * x;
        }
        let mean = s / n as f64;
        let sd = (s2 / n as f64 - mean * mean).sqrt();
        // σ/√n = 0.09 mm for the mean; the sd's relative standard error is 1/√(2n) = 0.3 %.
        assert!(mean.abs() < 5e-4, "{mean}");
        assert!((sd - 0.02).abs() < 0.02 * 0.015, "{sd}");
    }

    #[test]
    fn the_bias_walks_with_the_square_root_of_time() {
        // 400 independent estimators, 100 s each at 100 Hz: the bias's spread is walk·√100.
        let walk = 0.01;
        let truth = State::at_rest(Vector3::zeros());
        let finals: Vec<f64> = (0..400)
            .map(|seed| {
                let mut e = Estimator::new(model(0.0, walk, 0.0), 1e-3, seed);
                e.record(&truth);
                let mut x = 0.0;
                for _ in 0..10_000 {
                    x = e.measure(&truth, 0.01).body_rates.y;
                }
                x
            })
            .collect();
        let sd = (finals.iter().map(|x| x * x).sum::<f64>() / 400.0).sqrt();
        // Expected 0.1; the sd of 400 draws is within ±10 % at about 3σ (1/√800 = 3.5 %).
        assert!((sd - 0.1).abs() < 0.01, "{sd}");
    }

    #[test]
    fn latency_delivers_the_state_of_that_long_ago() {
        let mut e = Estimator::new(model(0.0, 0.0, 0.015), 1e-3, 1);
        assert_eq!(e.delay_steps(), 15);
        let mut last = State::at_rest(Vector3::zeros());
        for k in 0..100 {
            last = State::at_rest(Vector3::new(k as f64, 0.0, 0.0));
            e.record(&last);
        }
        let m = e.measure(&last, 0.01);
        assert_eq!(m.position.x, 99.0 - 15.0);
    }
}
