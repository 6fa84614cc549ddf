//! The handover envelope: the birotor law takes over from quadrotor flight with little spin, a
//! tumble rate and a tilt from the dead motor's torque, and maybe some speed. Each case is a run of
//! the base scenario from a different initial state; it passes if the tilt is back under the
//! settle limit in time and the vehicle touches down near the planned point.
use super::envelope_grid::Grid;
use super::run::{run, Summary};
use super::scenario::Scenario;
use crate::flight::law::LawKind;
use crate::flight::motor::Motor;
use serde::Serialize;
use std::fmt::Write as _;

#[derive(Debug, Clone, Serialize)]
pub struct Case {
    pub law: &'static str,
    pub failed_motor: Motor,
    pub spin_rad_s: f64,
    pub rate_rad_s: f64,
    pub rate_direction_deg: f64,
    pub tilt_deg: f64,
    pub tilt_direction_deg: f64,
    pub speed_m_s: f64,
    pub speed_direction_deg: f64,
    pub summary: Summary,
    pub passed: bool,
}

/// Every combination of the grid, for both laws.
pub fn sweep(base: &Scenario) -> Vec<Case> {
    let Some(g) = &base.envelope else {
        return Vec::new();
    };
    let mut cases = Vec::new();
    for law in [LawKind::Pid, LawKind::Backstepping] {
        for &motor in &g.failed_motors {
            for &spin in &g.spins_rad_s {
                for (rate, rdir) in pairs(&g.rates_rad_s, &g.rate_directions_deg) {
                    for (tilt, tdir) in pairs(&g.tilts_deg, &g.tilt_directions_deg) {
                        for (speed, sdir) in pairs(&g.speeds_m_s, &g.speed_directions_deg) {
                            let mut s = base.clone();
                            s.failed_motor = motor;
                            let sign = s.pair().spin_sign();
                            let (rs, rc) = rdir.to_radians().sin_cos();
                            s.initial.body_rates_rad_s = [rate * rc, rate * rs, sign * spin];
                            // Tilt about the horizontal axis at `tdir`, as roll/pitch components.
                            let (ts, tc) = tdir.to_radians().sin_cos();
                            s.initial.attitude_deg = [tilt * tc, tilt * ts, 0.0];
                            let (ss, sc) = sdir.to_radians().sin_cos();
                            s.initial.velocity_m_s = [speed * sc, speed * ss, 0.0];
                            let summary = run(&s, law).summary;
                            let passed = judge(g, &summary);
                            cases.push(Case {
                                law: law.name(),
                                failed_motor: motor,
                                spin_rad_s: spin,
                                rate_rad_s: rate,
                                rate_direction_deg: rdir,
                                tilt_deg: tilt,
                                tilt_direction_deg: tdir,
                                speed_m_s: speed,
                                speed_direction_deg: sdir,
                                summary,
                                passed,
                            });
                        }
                    }
                }
            }
        }
    }
    cases
}

pub fn judge(g: &Grid, s: &Summary) -> bool {
    let settled = s.tilt_settled_s.is_some_and(|t| t <= g.settle_within_s);
    let landed = s
        .touchdown
        .is_some_and(|t| t.horizontal_error_m <= g.landing_tolerance_m);
    !s.diverged && settled && landed
}

/// Magnitude 0 once, every other magnitude in every direction.
fn pairs(mags: &[f64], dirs: &[f64]) -> Vec<(f64, f64)> {
    let mut v = Vec::new();
    for &m in mags {
        if m == 0.0 {
            v.push((0.0, 0.0));
        } else {
            v.extend(dirs.iter().map(|&d| (m, d)));
        }
    }
    v
}

pub fn table(cases: &[Case], all: bool) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<13} {:>5} {:>6} {:>6} {:>8} {:>8} {:>9} {:>10} {:>9} worst case",
        "law",
        "motor",
        "cases",
        "passed",
        "settle s",
        "tilt° max",
        "land err m",
        "td speed",
        "max |e| m",
    );
    for law in ["pid", "backstepping"] {
        let mut motors: Vec<Motor> = cases.iter().map(|c| c.failed_motor).collect();
        motors.sort_unstable();
        motors.dedup();
        for m in motors {
            let set: Vec<&Case> = cases
                .iter()
                .filter(|c| c.law == law && c.failed_motor == m)
                .collect();
            if set.is_empty() {
                continue;
            }
            let passed = set.iter().filter(|c| c.passed).count();
            let settle = set
                .iter()
                .map(|c| c.summary.tilt_settled_s.unwrap_or(f64::INFINITY))
                .fold(0.0, f64::max);
            let tilt = set
                .iter()
                .map(|c| c.summary.max_tilt_deg)
                .fold(0.0, f64::max);
            let land = set
                .iter()
                .map(|c| {
                    c.summary
                        .touchdown
                        .map_or(f64::INFINITY, |t| t.horizontal_error_m)
                })
                .fold(0.0, f64::max);
            let td = set
                .iter()
                .map(|c| {
                    c.summary
                        .touchdown
                        .map_or(f64::INFINITY, |t| t.vertical_speed_m_s)
                })
                .fold(0.0, f64::max);
            let err = set
                .iter()
                .map(|c| {
                    c.summary
                        .max_abs_error_m
                        .iter()
                        .copied()
                        .fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            let worst = set
                .iter()
                .max_by(|a, b| score(a).total_cmp(&score(b)))
                .map(|c| describe(c))
                .unwrap_or_default();
            let _ = writeln!(
                out,
                "{law:<13} {m:>5} {:>6} {passed:>6} {settle:>8.2} {tilt:>8.1} {land:>10.3} {td:>9.2} {err:>9.3} {worst}",
                set.len()
            );
        }
    }
    if all {
        for c in cases {
            let _ = writeln!(
                out,
                "{} {}",
                if c.passed { "pass" } else { "FAIL" },
                describe(c)
            );
        }
    }
    out
}

fn score(c: &Case) -> f64 {
    let s = &c.summary;
    let land = s.touchdown.map_or(10.0, |t| t.horizontal_error_m);
    f64::from(u8::from(!c.passed)) * 100.0 + s.tilt_settled_s.unwrap_or(10.0) + land
}

fn describe(c: &Case) -> String {
    let s = &c.summary;
    format!(
        "{} motor {} spin {} rate {}@{}° tilt {}@{}° speed {}@{}°: settle {} land {}{}",
        c.law,
        c.failed_motor,
        c.spin_rad_s,
        c.rate_rad_s,
        c.rate_direction_deg,
        c.tilt_deg,
        c.tilt_direction_deg,
        c.speed_m_s,
        c.speed_direction_deg,
        s.tilt_settled_s
            .map_or("never".into(), |t| format!("{t:.2}s")),
        s.touchdown
            .map_or("none".into(), |t| format!("{:.3}m", t.horizontal_error_m)),
        if s.diverged { " DIVERGED" } else { "" }
    )
}
