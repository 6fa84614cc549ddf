//! Issue 9's envelope: realistic hand-over states (tilted, tumbling, moving) flown through the
//! daemon's supervisor from the failure on — recovery, then its landing — on the ideal plant.
use super::envelope_grid::RecoveryGrid;
use crate::flight::motor::Motor;
use crate::flight::plant::{MotorHealth, Plant};
use crate::flight::state::State;
use crate::flight::supervisor::{Mode, Supervisor};
use crate::flight::vehicle::Vehicle;
use nalgebra::{UnitQuaternion, Vector3};
use std::fmt::Write as _;

/// One start and what became of it.
#[derive(Debug, Clone)]
pub struct Case {
    pub landing: &'static str,
    pub failed_motor: Motor,
    pub tilt_deg: f64,
    pub rate_rad_s: f64,
    pub horizontal_m_s: f64,
    pub vertical_m_s: f64,
    pub mode: Mode,
    pub touchdown_m_s: Option<f64>,
    pub distance_m: f64,
    pub passed: bool,
}

/// Every combination of the grid for each landing (`make` builds its supervisor) and motor.
pub fn sweep(
    g: &RecoveryGrid,
    vehicle: &Vehicle,
    motors: &[Motor],
    landings: &[(&'static str, &dyn Fn() -> Supervisor)],
    period_s: f64,
) -> Vec<Case> {
    let mut starts = vec![];
    let dirs = |mags: &[f64]| -> Vec<(f64, f64)> {
        let mut v = vec![];
        for &m in mags {
            if m == 0.0 {
                v.push((0.0, 0.0));
            } else {
                v.extend(g.directions_deg.iter().map(|&d| (m, d)));
            }
        }
        v
    };
    for tilt in dirs(&g.tilts_deg) {
        for rate in dirs(&g.rates_rad_s) {
            for hv in dirs(&g.horizontal_speeds_m_s) {
                for &vz in &g.vertical_speeds_m_s {
                    starts.push((tilt, rate, hv, vz));
                }
            }
        }
    }
    let mut out = vec![];
    for &(name, make) in landings {
        for &motor in motors {
            for &((tilt, tdir), (rate, rdir), (h, hdir), vz) in &starts {
                let (ts, tc) = tdir.to_radians().sin_cos();
                let (rs, rc) = rdir.to_radians().sin_cos();
                let (hs, hc) = hdir.to_radians().sin_cos();
                let t = tilt.to_radians();
                let start = State {
                    position: Vector3::new(0.0, 0.0, -g.altitude_m),
                    velocity: Vector3::new(h * hc, h * hs, vz),
                    attitude: UnitQuaternion::from_euler_angles(t * tc, t * ts, 0.0),
                    body_rates: Vector3::new(rate * rc, rate * rs, 0.0),
                };
                out.push(fly(
                    g,
                    vehicle,
                    motor,
                    start,
                    name,
                    make(),
                    period_s,
                    tilt,
                    rate,
                    h,
                    vz,
                ));
            }
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn fly(
    g: &RecoveryGrid,
    vehicle: &Vehicle,
    motor: Motor,
    start: State,
    landing: &'static str,
    mut sup: Supervisor,
    period_s: f64,
    tilt_deg: f64,
    rate_rad_s: f64,
    horizontal_m_s: f64,
    vertical_m_s: f64,
) -> Case {
    let hover = (vehicle.weight_n() / (4.0 * vehicle.thrust_coefficient_n_s2)).sqrt();
    let mut plant = Plant::new(vehicle.clone(), start, true);
    plant.set_rotor_speeds([hover; 4]);
    plant.set_health(motor.index(), MotorHealth::Off);
    sup.set_target(start.position);
    let period_us = (period_s * 1e6).round() as u64;
    let steps = 10;
    let dt = period_s / steps as f64;
    let mut t_us = 0u64;
    let (mut cmd, _) = sup.step(t_us, &start);
    let _ = sup.rehearse_failure(motor);
    while (t_us as f64) * 1e-6 < g.timeout_s && plant.first_contact().is_none() {
        if matches!(sup.mode(), Mode::Landed | Mode::Terminated) {
            break;
        }
        for _ in 0..steps {
            plant.step(&cmd.speeds, dt);
        }
        t_us += period_us;
        cmd = sup.step(t_us, plant.state()).0;
    }
    // A termination in the air falls: the contact it makes is not a landing.
    while sup.mode() == Mode::Terminated && plant.first_contact().is_none() && t_us < 200_000_000 {
        plant.step(&[0.0; 4], dt);
        t_us += (dt * 1e6) as u64;
    }
    let contact = plant.first_contact().copied();
    let touchdown = contact.map(|c| c.velocity.z);
    let distance = contact
        .map(|c| c.position.xy().norm())
        .unwrap_or_else(|| plant.state().position.xy().norm());
    let passed = sup.mode() != Mode::Terminated
        && touchdown.is_some_and(|v| v < g.max_touchdown_m_s)
        && distance < g.fence_m;
    Case {
        landing,
        failed_motor: motor,
        tilt_deg,
        rate_rad_s,
        horizontal_m_s,
        vertical_m_s,
        mode: sup.mode(),
        touchdown_m_s: touchdown,
        distance_m: distance,
        passed,
    }
}

/// The failed cases, one line each.
pub fn failures(cases: &[Case]) -> String {
    let mut s = String::new();
    for c in cases.iter().filter(|c| !c.passed) {
        let _ = writeln!(
            s,
            "{} motor {}: tilt {}° rate {} rad/s h {} v {} m/s: {} touchdown {:?} at {:.1} m",
            c.landing,
            c.failed_motor,
            c.tilt_deg,
            c.rate_rad_s,
            c.horizontal_m_s,
            c.vertical_m_s,
            c.mode.name(),
            c.touchdown_m_s.map(|v| (v * 100.0).round() / 100.0),
            c.distance_m
        );
    }
    s
}

/// Which starts a row of the table counts.
type Class = fn(&Case) -> bool;

/// Passed / cases per landing and motor, by start class.
pub fn table(cases: &[Case]) -> String {
    let mut s = String::new();
    let classes: [(&str, Class); 5] = [
        ("all starts", |_| true),
        ("level, no rate", |c| {
            c.tilt_deg == 0.0 && c.rate_rad_s == 0.0
        }),
        ("tilted 30°", |c| c.tilt_deg > 0.0),
        ("3 rad/s about x or y", |c| c.rate_rad_s > 0.0),
        ("3 m/s horizontal", |c| c.horizontal_m_s > 0.0),
    ];
    let mut keys: Vec<(&str, Motor)> = vec![];
    for c in cases {
        if !keys.contains(&(c.landing, c.failed_motor)) {
            keys.push((c.landing, c.failed_motor));
        }
    }
    let _ = write!(s, "| start |");
    for (l, m) in &keys {
        let _ = write!(s, " {l}, motor {m} |");
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "|---|{}", "---|".repeat(keys.len()));
    for (name, f) in classes {
        let _ = write!(s, "| {name} |");
        for (l, m) in &keys {
            let sel: Vec<&Case> = cases
                .iter()
                .filter(|c| c.landing == *l && c.failed_motor == *m && f(c))
                .collect();
            let ok = sel.iter().filter(|c| c.passed).count();
            let _ = write!(s, " {ok}/{} |", sel.len());
        }
        let _ = writeln!(s);
    }
    s
}
