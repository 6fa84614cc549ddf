//! The scenario sampler: every input of run `index` from (campaign seed, index) alone.
use super::spec::{FailKind, Range, Spec};
use crate::flight::motor::Motor;
use crate::sim::mismatch::Factors;
use crate::sim::rng::Rng;
use serde::{Deserialize, Serialize};

/// Everything a run depends on besides the spec.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunInputs {
    pub index: u64,
    /// Start hover point, NED (m).
    pub start_m: [f64; 3],
    pub heading_deg: f64,
    /// Nominal set point, NED (m).
    pub setpoint_m: [f64; 3],
    /// Failure time after the set point is given (s).
    pub failure_after_s: f64,
    /// Failed motor's number, 1–4 (0: none), as runs.parquet and worst/*.toml store it.
    pub motor: u8,
    pub kind: FailKind,
    /// Thrust the failed propeller keeps (partial; 0 otherwise).
    pub thrust_fraction: f64,
    pub wind_m_s: f64,
    pub wind_toward_deg: f64,
    pub gust_m_s: f64,
    pub latency_s: f64,
    /// Seed of the estimate noise, ESC noise, gusts (and the nominal spec's set points).
    pub noise_seed: u64,
    pub mismatch: Factors,
}

impl RunInputs {
    /// The motor that fails in this run, if any.
    pub fn failed_motor(&self) -> Option<Motor> {
        match self.kind {
            FailKind::None => None,
            _ => Motor::new(self.motor).ok(),
        }
    }
}

fn draw(r: &mut Rng, x: &Range) -> f64 {
    r.range(x[0], x[1])
}

/// A point uniform in a disc.
fn disc(r: &mut Rng, radius: f64) -> (f64, f64) {
    let rho = radius * r.uniform().sqrt();
    let (s, c) = r.range(0.0, std::f64::consts::TAU).sin_cos();
    (rho * c, rho * s)
}

/// The inputs of run `index` of the campaign seeded `seed`. The draws come in a fixed order
/// from a stream of their own, so run k is the same whatever else is run.
pub fn sample(spec: &Spec, seed: u64, index: u64) -> RunInputs {
    let s = &spec.sampler;
    let mut r = Rng::stream(seed, index);
    let (n, e) = disc(&mut r, s.start_radius_m);
    let alt = draw(&mut r, &s.start_altitude_m);
    let heading_deg = draw(&mut r, &s.heading_deg);
    let (dn, de) = disc(&mut r, s.setpoint_radius_m);
    let sp_alt = draw(&mut r, &s.setpoint_altitude_m);
    let failure_after_s = draw(&mut r, &s.failure_after_setpoint_s);
    let motor = s.motors[r.index(s.motors.len())].number();
    let total: f64 = s.failures.iter().map(|f| f.weight).sum();
    let pick = r.uniform() * total;
    let mut acc = 0.0;
    let mut choice = s.failures.last();
    for f in &s.failures {
        acc += f.weight;
        if pick < acc {
            choice = Some(f);
            break;
        }
    }
    let tf = r.uniform();
    let (motor, kind, thrust_fraction) = match choice {
        None => (0, FailKind::None, 0.0),
        Some(f) if f.kind == FailKind::Partial => {
            let [lo, hi] = f.thrust_fraction;
            (motor, f.kind, lo + (hi - lo) * tf)
        }
        Some(f) => (motor, f.kind, 0.0),
    };
    let wind_m_s = draw(&mut r, &s.wind_m_s);
    let wind_toward_deg = draw(&mut r, &s.wind_toward_deg);
    let gust_m_s = draw(&mut r, &s.gust_m_s);
    let latency_s = draw(&mut r, &s.latency_s);
    // 63 bits: TOML integers (the worst-case files) are signed.
    let noise_seed = r.next_u64() >> 1;
    let b = s.mismatch.as_array();
    let f = b.map(|h| 1.0 + h * (2.0 * r.uniform() - 1.0));
    RunInputs {
        index,
        start_m: [n, e, -alt],
        heading_deg,
        setpoint_m: [n + dn, e + de, -sp_alt],
        failure_after_s,
        motor,
        kind,
        thrust_fraction,
        wind_m_s,
        wind_toward_deg,
        gust_m_s,
        latency_s,
        noise_seed,
        mismatch: Factors::from_array(f),
    }
}
