//! Second-order state-variable filter `y'' = ωn²(r − y) − 2ζωn·y'` (SPEC §4.3), discretised
//! exactly for an input held over each control period. Gives the desired angle and its two
//! derivatives.
use crate::config::{positive, KeyError, Validate};
use nalgebra::{Matrix2, Matrix3, Vector2};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterConfig {
    pub omega_n_rad_s: f64,
    pub zeta: f64,
}

impl Validate for FilterConfig {
    fn validate(&self) -> Result<(), KeyError> {
        positive("omega_n_rad_s", self.omega_n_rad_s)?;
        positive("zeta", self.zeta)
    }
}

#[derive(Debug, Clone)]
pub struct Filter {
    ad: Matrix2<f64>,
    bd: Vector2<f64>,
    wn2: f64,
    two_zeta_wn: f64,
    x: Vector2<f64>,
    started: bool,
}

/// (y, ẏ, ÿ) of the filter at the current period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    pub y: f64,
    pub dy: f64,
    pub ddy: f64,
}

impl Filter {
    pub fn new(cfg: &FilterConfig, period_s: f64) -> Self {
        let wn = cfg.omega_n_rad_s;
        let m = Matrix3::new(
            0.0,
            1.0,
            0.0,
            -wn * wn,
            -2.0 * cfg.zeta * wn,
            wn * wn,
            0.0,
            0.0,
            0.0,
        ) * period_s;
        let e = expm3(&m);
        Self {
            ad: Matrix2::new(e[(0, 0)], e[(0, 1)], e[(1, 0)], e[(1, 1)]),
            bd: Vector2::new(e[(0, 2)], e[(1, 2)]),
            wn2: wn * wn,
            two_zeta_wn: 2.0 * cfg.zeta * wn,
            x: Vector2::zeros(),
            started: false,
        }
    }

    /// Output for input `r` this period, then advance the state over the period with `r` held.
    /// The first call starts the filter at rest on its input.
    pub fn step(&mut self, r: f64) -> Filtered {
        if !self.started {
            self.x = Vector2::new(r, 0.0);
            self.started = true;
        }
        let out = Filtered {
            y: self.x.x,
            dy: self.x.y,
            ddy: self.wn2 * (r - self.x.x) - self.two_zeta_wn * self.x.y,
        };
        self.x = self.ad * self.x + self.bd * r;
        out
    }

    /// (y, ẏ) held now; `None` before the first step.
    pub fn state(&self) -> Option<(f64, f64)> {
        self.started.then_some((self.x.x, self.x.y))
    }

    pub fn reset(&mut self) {
        self.started = false;
    }

    /// Start from a given output and rate instead of at rest (used at a handover).
    pub fn start_at(&mut self, y: f64, dy: f64) {
        self.x = Vector2::new(y, dy);
        self.started = true;
    }
}

/// Matrix exponential by scaling and squaring with a Taylor series.
fn expm3(a: &Matrix3<f64>) -> Matrix3<f64> {
    let norm = a.abs().row_sum().max();
    let mut s = 0;
    while norm / f64::from(1u32 << s) > 0.5 {
        s += 1;
    }
    let b = a / f64::from(1u32 << s);
    let mut term = Matrix3::identity();
    let mut sum = Matrix3::identity();
    for k in 1..20 {
        term = term * b / k as f64;
        sum += term;
    }
    for _ in 0..s {
        sum = sum * sum;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> FilterConfig {
        FilterConfig {
            omega_n_rad_s: 20.0,
            zeta: 1.0,
        }
    }

    #[test]
    fn steady_state_follows_a_constant_input() {
        let mut f = Filter::new(&cfg(), 0.01);
        f.step(0.0);
        let mut last = f.step(0.3);
        for _ in 0..200 {
            last = f.step(0.3);
        }
        assert!((last.y - 0.3).abs() < 1e-9);
        assert!(last.dy.abs() < 1e-8 && last.ddy.abs() < 1e-6);
    }

    #[test]
    fn step_response_matches_the_critically_damped_solution() {
        // y(t) = 1 − (1 + ωn t) e^{−ωn t} for a unit step, sampled exactly.
        let mut f = Filter::new(&cfg(), 0.01);
        f.step(0.0);
        let mut max = 0.0f64;
        for k in 1..100 {
            let out = f.step(1.0);
            let t = (k - 1) as f64 * 0.01;
            let exact = 1.0 - (1.0 + 20.0 * t) * (-20.0 * t).exp();
            let dexact = 400.0 * t * (-20.0 * t).exp();
            assert!(
                (out.y - exact).abs() < 1e-12,
                "k={k} y={} exact={exact}",
                out.y
            );
            assert!((out.dy - dexact).abs() < 1e-9);
            max = max.max(out.y);
        }
        assert!(max <= 1.0 + 1e-12, "critically damped: no overshoot");
    }

    #[test]
    fn derivative_outputs_are_consistent() {
        // ẏ integrates ÿ, y integrates ẏ, to the discretisation's order.
        let mut f = Filter::new(&cfg(), 0.001);
        let mut prev = f.step(0.0);
        for k in 0..500 {
            let r = (k as f64 * 0.01).sin();
            let out = f.step(r);
            assert!(((out.y - prev.y) / 0.001 - 0.5 * (out.dy + prev.dy)).abs() < 1e-3);
            prev = out;
        }
    }
}
