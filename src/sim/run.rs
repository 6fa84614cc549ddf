//! One offline run: a birotor law at its control rate (zero-order hold) over the plant.
use super::scenario::Scenario;
use crate::flight::law::{Law, LawKind};
use crate::flight::planner::Trajectory;
use crate::flight::plant::{MotorHealth, Plant};
use crate::flight::rotors::Pair;
use serde::Serialize;

/// One control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub t: f64,
    pub position: [f64; 3],
    pub desired: [f64; 3],
    pub velocity: [f64; 3],
    pub euler: [f64; 3],
    pub body_rates: [f64; 3],
    pub speeds: [f64; 4],
    pub thrust_n: f64,
    pub tilt_raw: f64,
    pub tilt_desired: f64,
    pub tilt: f64,
    pub tilt_total: f64,
    pub saturated: bool,
}

impl Row {
    pub fn error(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| self.desired[i] - self.position[i])
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    pub scenario: String,
    pub controller: &'static str,
    pub pair: &'static str,
    pub duration_s: f64,
    pub max_abs_error_m: [f64; 3],
    pub rms_error_m: [f64; 3],
    pub max_attitude_error_deg: f64,
    pub motor_speed_min_rad_s: f64,
    pub motor_speed_max_rad_s: f64,
    pub saturated_fraction: f64,
    pub final_error_m: f64,
    pub mean_yaw_rate_last_5s_rad_s: f64,
    pub max_tilt_deg: f64,
    pub diverged: bool,
    /// Horizontal error at the end.
    pub final_horizontal_error_m: f64,
    /// First time after which the tilt stays below 5°.
    pub tilt_settled_s: Option<f64>,
    /// First ground contact, when the scenario has ground.
    pub touchdown: Option<Touchdown>,
}

#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Touchdown {
    pub t_s: f64,
    /// Horizontal distance from where the plan ends (the point above which it descends).
    pub horizontal_error_m: f64,
    /// Vertical speed at contact, + down.
    pub vertical_speed_m_s: f64,
}

#[derive(Debug, Clone)]
pub struct RunResult {
    pub law: LawKind,
    pub pair: Pair,
    pub rows: Vec<Row>,
    pub summary: Summary,
}

/// The run's moving parts, stepped one control period at a time.
pub struct Sim {
    pub plant: Plant,
    pub law: Law,
    pub trajectory: Trajectory,
    pair: Pair,
    ratio: usize,
    dt_plant: f64,
    dt_control: f64,
    k: u64,
}

impl Sim {
    pub fn new(s: &Scenario, kind: LawKind) -> Self {
        let pair = s.pair().pair;
        let initial = s.initial.state();
        let mut plant = Plant::new(s.vehicle.clone(), initial, s.ground);
        plant.set_health(s.failed_motor.index(), MotorHealth::Off);
        plant.set_health(s.failed_motor.opposite().index(), MotorHealth::Off);
        let dt_control = s.rates.control_period_s();
        Self {
            plant,
            law: Law::new(kind, &s.laws, &s.vehicle, pair, dt_control),
            trajectory: s.reference.trajectory(&initial, &s.vehicle),
            pair,
            ratio: s.rates.ratio(),
            dt_plant: s.rates.plant_period_s(),
            dt_control,
            k: 0,
        }
    }

    pub fn time_s(&self) -> f64 {
        self.k as f64 * self.dt_control
    }

    /// One law step on the current state, then the plant over one control period.
    pub fn step(&mut self) -> Row {
        let t = self.time_s();
        let r = self.trajectory.reference(t);
        let s = *self.plant.state();
        let out = self.law.step(&s, &r);
        let e = s.euler();
        let row = Row {
            t,
            position: s.position.into(),
            desired: r.position.into(),
            velocity: s.velocity.into(),
            euler: e.into(),
            body_rates: s.body_rates.into(),
            speeds: out.speeds,
            thrust_n: out.thrust_n,
            tilt_raw: out.tilt_raw,
            tilt_desired: out.tilt_desired,
            tilt: out.tilt,
            tilt_total: s.tilt(),
            saturated: out.saturated,
        };
        for _ in 0..self.ratio {
            self.plant.step(&out.speeds, self.dt_plant);
        }
        self.k += 1;
        row
    }
}

/// Run the scenario to its end or until it diverges.
pub fn run(s: &Scenario, kind: LawKind) -> RunResult {
    let mut sim = Sim::new(s, kind);
    let n = (s.duration_s * f64::from(s.rates.control_hz)).round() as usize;
    let mut rows = Vec::with_capacity(n + 1);
    let max_tilt = s.limits.max_tilt_deg.to_radians();
    let mut diverged = false;
    let mut touchdown = None;
    for _ in 0..=n {
        let row = sim.step();
        if let (None, true) = (touchdown, sim.plant.on_ground()) {
            let p = sim.plant.state().position;
            let goal = sim.trajectory.end().position;
            touchdown = Some(Touchdown {
                t_s: sim.time_s(),
                horizontal_error_m: (p - goal).xy().norm(),
                vertical_speed_m_s: sim.plant.touchdown_speed().unwrap_or(0.0),
            });
            rows.push(row);
            break;
        }
        let e = row.error();
        let err = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
        rows.push(row);
        if !(row.tilt_total <= max_tilt && err <= s.limits.max_position_error_m) {
            diverged = true;
            break;
        }
    }
    let mut summary = summarise(s, kind, sim.pair, &rows, diverged);
    summary.touchdown = touchdown;
    RunResult {
        law: kind,
        pair: sim.pair,
        rows,
        summary,
    }
}

pub fn summarise(s: &Scenario, kind: LawKind, pair: Pair, rows: &[Row], diverged: bool) -> Summary {
    let n = rows.len().max(1) as f64;
    let mut max_e = [0.0f64; 3];
    let mut sq = [0.0f64; 3];
    let mut max_att = 0.0f64;
    let (mut wmin, mut wmax) = (f64::INFINITY, 0.0f64);
    let mut sat = 0usize;
    let mut max_tilt = 0.0f64;
    let (a, b) = pair.motors();
    for r in rows {
        let e = r.error();
        for i in 0..3 {
            max_e[i] = max_e[i].max(e[i].abs());
            sq[i] += e[i] * e[i];
        }
        max_att = max_att.max((r.tilt_raw - r.tilt).abs());
        for i in [a.index(), b.index()] {
            wmin = wmin.min(r.speeds[i]);
            wmax = wmax.max(r.speeds[i]);
        }
        sat += usize::from(r.saturated);
        max_tilt = max_tilt.max(r.tilt_total);
    }
    let last_t = rows.last().map(|r| r.t).unwrap_or(0.0);
    let tail: Vec<&Row> = rows.iter().filter(|r| r.t >= last_t - 5.0).collect();
    let mean_wz = tail.iter().map(|r| r.body_rates[2]).sum::<f64>() / tail.len().max(1) as f64;
    let fe = rows.last().map(|r| r.error()).unwrap_or([0.0; 3]);
    let settled = rows
        .iter()
        .rposition(|r| r.tilt_total >= 5f64.to_radians())
        .map(|i| rows.get(i + 1).map(|r| r.t))
        .unwrap_or(Some(0.0));
    Summary {
        scenario: s.name.clone(),
        controller: kind.name(),
        pair: pair.label(),
        duration_s: last_t,
        max_abs_error_m: max_e,
        rms_error_m: sq.map(|x| (x / n).sqrt()),
        max_attitude_error_deg: max_att.to_degrees(),
        motor_speed_min_rad_s: if wmin.is_finite() { wmin } else { 0.0 },
        motor_speed_max_rad_s: wmax,
        saturated_fraction: sat as f64 / n,
        final_error_m: (fe[0] * fe[0] + fe[1] * fe[1] + fe[2] * fe[2]).sqrt(),
        mean_yaw_rate_last_5s_rad_s: mean_wz,
        max_tilt_deg: max_tilt.to_degrees(),
        diverged,
        final_horizontal_error_m: (fe[0] * fe[0] + fe[1] * fe[1]).sqrt(),
        tilt_settled_s: settled,
        touchdown: None,
    }
}
