//! Wind: a steady wind plus discrete 1-cosine gusts (the gust shape of MIL-F-8785C / CS-25.341),
//! each from a random horizontal direction, arriving at exponentially distributed intervals.
//! The plant feels it through its drag on the air-relative velocity.
use super::rng::Rng;
use crate::config::{non_negative, positive, KeyError, Validate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindModel {
    /// Steady horizontal wind speed.
    pub steady_m_s: f64,
    /// Direction the steady wind blows toward, clockwise from north.
    pub steady_toward_deg: f64,
    /// Peak speed of each gust.
    pub gust_m_s: f64,
    /// Duration of one gust (the 1-cosine's period).
    pub gust_duration_s: f64,
    /// Mean time from the end of one gust to the start of the next.
    pub gust_interval_s: f64,
}

impl Validate for WindModel {
    fn validate(&self) -> Result<(), KeyError> {
        non_negative("steady_m_s", self.steady_m_s)?;
        crate::config::finite("steady_toward_deg", &[self.steady_toward_deg])?;
        non_negative("gust_m_s", self.gust_m_s)?;
        positive("gust_duration_s", self.gust_duration_s)?;
        positive("gust_interval_s", self.gust_interval_s)
    }
}

/// The wind of one flight, evaluated at non-decreasing times.
#[derive(Debug, Clone)]
pub struct Wind {
    model: WindModel,
    steady: Vector3<f64>,
    rng: Rng,
    /// The current or next gust: start time and unit direction.
    gust_start_s: f64,
    gust_dir: Vector3<f64>,
}

impl Wind {
    pub fn new(model: WindModel, seed: u64) -> Self {
        let (s, c) = model.steady_toward_deg.to_radians().sin_cos();
        let mut rng = Rng::new(seed);
        let first = exponential(&mut rng, model.gust_interval_s);
        let dir = direction(&mut rng);
        Self {
            steady: Vector3::new(c, s, 0.0) * model.steady_m_s,
            model,
            rng,
            gust_start_s: first,
            gust_dir: dir,
        }
    }

    pub fn steady(&self) -> Vector3<f64> {
        self.steady
    }

    /// Air velocity (NED) at time `t_s`; `t_s` must not go backwards.
    pub fn at(&mut self, t_s: f64) -> Vector3<f64> {
        let t_len = self.model.gust_duration_s;
        while t_s >= self.gust_start_s + t_len {
            self.gust_start_s += t_len + exponential(&mut self.rng, self.model.gust_interval_s);
            self.gust_dir = direction(&mut self.rng);
        }
        let dt = t_s - self.gust_start_s;
        if self.model.gust_m_s == 0.0 || dt < 0.0 {
            return self.steady;
        }
        let g = 0.5 * self.model.gust_m_s * (1.0 - (std::f64::consts::TAU * dt / t_len).cos());
        self.steady + self.gust_dir * g
    }
}

fn exponential(rng: &mut Rng, mean: f64) -> f64 {
    -mean * (1.0 - rng.uniform()).ln()
}

fn direction(rng: &mut Rng) -> Vector3<f64> {
    let (s, c) = rng.range(0.0, std::f64::consts::TAU).sin_cos();
    Vector3::new(c, s, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::plant::Plant;
    use crate::flight::state::State;
    use crate::flight::vehicle::Vehicle;

    fn model(steady: f64, gust: f64) -> WindModel {
        WindModel {
            steady_m_s: steady,
            steady_toward_deg: 90.0,
            gust_m_s: gust,
            gust_duration_s: 2.0,
            gust_interval_s: 5.0,
        }
    }

    #[test]
    fn steady_wind_pushes_a_vehicle_at_rest_with_its_drag() {
        // At rest in a 3 m/s east wind, with no thrust: a = Fp·w/m east, g down.
        let v: Vehicle =
            crate::config::load(std::path::Path::new("config/pelican.toml")).expect("pelican");
        let mut w = Wind::new(model(3.0, 0.0), 1);
        let air = w.at(0.0);
        assert!((air - Vector3::new(0.0, 3.0, 0.0)).norm() < 1e-12, "{air}");
        let mut p = Plant::new(
            v.clone(),
            State::at_rest(Vector3::new(0.0, 0.0, -10.0)),
            false,
        );
        p.set_wind(air);
        // Short, so that the drag on the speed gained within the step is negligible (1e-5).
        let dt = 1e-5;
        p.step(&[0.0; 4], dt);
        let a = p.state().velocity / dt;
        let expect_e = v.translational_drag_n_s_m[1] * 3.0 / v.mass_kg; // 3 m/s²
        assert!((a.y - expect_e).abs() < 1e-3 * expect_e, "{a}");
        assert!(
            a.x.abs() < 1e-9 && (a.z - v.gravity_m_s2).abs() < 1e-3,
            "{a}"
        );
    }

    #[test]
    fn gusts_are_one_minus_cosine_bumps_up_to_their_peak() {
        let mut w = Wind::new(model(1.0, 1.5), 3);
        let mut peak = 0.0f64;
        let mut gusty = 0usize;
        let n = 100_000;
        for k in 0..n {
            let g = (w.at(k as f64 * 0.01) - w.steady()).norm();
            assert!(g <= 1.5 + 1e-12);
            peak = peak.max(g);
            gusty += usize::from(g > 1e-9);
        }
        assert!(peak > 1.49, "peak {peak}");
        // A 2 s gust every 2 + 5 s on average: gusty about 2/7 of the time (1000 s, ~140 gusts).
        let frac = gusty as f64 / n as f64;
        assert!((frac - 2.0 / 7.0).abs() < 0.06, "{frac}");
    }
}
