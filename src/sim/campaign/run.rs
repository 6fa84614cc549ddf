//! One campaign run: the daemon's pure core (supervisor, laws, planner, detector) flown over the
//! realistic plant, fed by the simulated estimate and ESC telemetry, without any network.
//! Deterministic: the result depends only on the spec and the run's inputs.
use super::sample::RunInputs;
use super::spec::{FailKind, Spec};
use crate::app::daemon_config::DaemonConfig;
use crate::flight::motor::Motor;
use crate::flight::plant::{MotorHealth, Plant};
use crate::flight::state::State;
use crate::flight::supervisor::{Event, Mode, Supervisor, Termination};
use crate::sim::esc::{EscModel, Escs};
use crate::sim::estimate::Estimator;
use crate::sim::imu::Imu;
use crate::sim::rng::Rng;
use crate::sim::wind::{Wind, WindModel};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Terminated,
    FlyAway,
    Crashed,
    Landed,
    /// No failure was flown (the nominal spec) and the flight ended without contact.
    Flying,
}

impl Outcome {
    pub const ALL: [Outcome; 5] = [
        Outcome::Landed,
        Outcome::Crashed,
        Outcome::Terminated,
        Outcome::FlyAway,
        Outcome::Flying,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Terminated => "terminated",
            Outcome::FlyAway => "fly_away",
            Outcome::Crashed => "crashed",
            Outcome::Landed => "landed",
            Outcome::Flying => "flying",
        }
    }
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|o| o.name() == s)
    }
}

/// What one run measured. Figures that do not exist for a run are None.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub outcome: Outcome,
    /// No touchdown within the timeout after the failure (a fly-away too).
    pub timeout: bool,
    /// The failed motor was detected after the failure.
    pub detected: bool,
    /// A failure existed and was never detected.
    pub missed: bool,
    /// A detection before the failure, or of another motor (nominal spec: any detection).
    pub false_alarm: bool,
    pub detection_latency_ms: Option<f64>,
    /// True speed, tilt and altitude at the failure instant.
    pub failure_speed_m_s: Option<f64>,
    pub failure_tilt_deg: Option<f64>,
    pub failure_altitude_m: Option<f64>,
    pub failure_climb_m_s: Option<f64>,
    /// Largest true tilt after the failure.
    pub max_tilt_deg: Option<f64>,
    /// Highest true altitude after the failure minus the altitude at the failure.
    pub altitude_gain_m: Option<f64>,
    /// Largest horizontal distance from the failure point.
    pub max_distance_m: Option<f64>,
    /// First contact: vertical and horizontal speed, tilt, horizontal miss of the first plan.
    pub contact_vertical_speed_m_s: Option<f64>,
    pub contact_horizontal_speed_m_s: Option<f64>,
    pub contact_tilt_deg: Option<f64>,
    pub contact_miss_m: Option<f64>,
    /// Landed runs only: the landing error and touchdown speed of the figures.
    pub landing_error_m: Option<f64>,
    pub touchdown_speed_m_s: Option<f64>,
    /// Vehicle time flown.
    pub flight_s: f64,
    pub terminated_by_tilt: bool,
    /// Why the flight was terminated: "tilt", "motor", or the safety monitor's reason; "" if not.
    pub termination: String,
    /// The lowest rung of the safety monitor's ladder reached: 0 the plan, 1 re-plan, 2 descent,
    /// 3 motors off.
    pub fallback_rung: u64,
    /// Recovery handed over to the law: tilt then, and vehicle time from the detection.
    pub handover_tilt_deg: Option<f64>,
    pub handover_s: Option<f64>,
    /// The detection was judged a damaged propeller: DEGRADED, a quadrotor (issue 10).
    #[serde(default)]
    pub degraded: bool,
    /// Why DEGRADED escalated to the birotor emergency ("effectiveness", "tilt", "failure",
    /// "evidence"); "" if it did not (or never was DEGRADED).
    #[serde(default)]
    pub escalation: String,
    /// Vehicle time from the failure to the birotor emergency (the detection's own time unless
    /// DEGRADED came first); None if it never came.
    #[serde(default)]
    pub emergency_latency_ms: Option<f64>,
    /// Vehicle time from the failure to the verdict "damaged" (the detection's own time, or a
    /// pending judgement's confirmation); None if it never came.
    #[serde(default)]
    pub confirmation_latency_ms: Option<f64>,
}

/// The simulated ESC telemetry of a spec (exact at the control rate on the ideal plant).
fn esc_model(spec: &Spec) -> EscModel {
    spec.plant
        .esc
        .unwrap_or_else(|| EscModel::exact(f64::from(spec.rates.control_hz)))
}

thread_local! {
    /// The last fresh supervisor built on this thread, and the configuration it was built from.
    /// Building one solves the recovery's LQR gains (3 % of a realistic flight), and a campaign
    /// builds the same one for every run; a clone of a fresh one is that fresh one.
    static FRESH: RefCell<Option<(DaemonConfig, Supervisor)>> = const { RefCell::new(None) };
}

/// The supervisor of a run: the daemon's, its delay compensation set from the nominal latency.
pub fn supervisor(spec: &Spec) -> Supervisor {
    let mut c = spec.controller.clone();
    c.supervisor.delay_compensation_ms = spec.nominal_latency_s() * 1000.0;
    FRESH.with_borrow_mut(|fresh| match fresh {
        Some((built_from, s)) if *built_from == c => s.clone(),
        _ => {
            let s = c.supervisor();
            *fresh = Some((c, s.clone()));
            s
        }
    })
}

/// Sub-seeds of the noise seed, one per random process.
fn sub_seed(seed: u64, k: u64) -> u64 {
    Rng::stream(seed, k).next_u64()
}

/// One control period of a traced run (the replay writes them as CSV).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    pub t_s: f64,
    pub truth: State,
    pub estimate: State,
    pub command: [f64; 4],
    pub speeds: [f64; 4],
    pub mode: Mode,
    /// The judging motion cue's statistics after the step (rad/s), zeros without one.
    pub motion: [f64; 4],
}

/// What a run records from the supervisor's events.
struct Log {
    /// The run's failure: the motor, and when it strikes (µs).
    failed: Option<Motor>,
    fail_us: u64,
    /// When the controller could first act on the right detection (µs).
    detection_us: Option<u64>,
    false_alarm: bool,
    plan: Option<Vector3<f64>>,
    terminated: bool,
    terminated_by_tilt: bool,
    termination: String,
    fallback_rung: u64,
    /// Tilt at the hand-over (deg) and the control step it came in (µs).
    handover: Option<(f64, u64)>,
    degraded: bool,
    escalation: String,
    /// When the birotor emergency started (as `detection_us`).
    emergency_us: Option<u64>,
    confirmed_us: Option<u64>,
}

impl Log {
    fn new(failed: Option<Motor>, fail_us: u64) -> Self {
        Self {
            failed,
            fail_us,
            detection_us: None,
            false_alarm: false,
            plan: None,
            terminated: false,
            terminated_by_tilt: false,
            termination: String::new(),
            fallback_rung: 0,
            handover: None,
            degraded: false,
            escalation: String::new(),
            emergency_us: None,
            confirmed_us: None,
        }
    }

    /// `known_us`: when the controller can act on the events: the control step for the ESC cues
    /// (0: the step's own time), the arrival of the detecting sample for the IMU's (acted on at
    /// once). `t_us`: the control period's start.
    fn on(&mut self, evs: &crate::flight::supervisor::Events, known_us: u64, t_us: u64) {
        for e in evs.iter() {
            match e {
                Event::Failure { detection, .. } | Event::Degraded { detection, .. } => {
                    self.degraded |= matches!(e, Event::Degraded { .. });
                    let right =
                        self.failed == Some(detection.motor) && detection.time_us >= self.fail_us;
                    if right {
                        let at = detection.time_us.max(known_us);
                        self.detection_us.get_or_insert(at);
                        if matches!(e, Event::Failure { off: Some(_), .. }) {
                            self.emergency_us.get_or_insert(at);
                        }
                        if matches!(e, Event::Degraded { pending: false, .. }) {
                            self.confirmed_us.get_or_insert(at);
                        }
                    } else {
                        self.false_alarm = true;
                    }
                }
                Event::Escalated { why, .. } => {
                    self.escalation = why.name().to_string();
                }
                Event::Confirmed { motor, .. } if self.failed == Some(*motor) => {
                    self.confirmed_us.get_or_insert(known_us.max(t_us));
                }
                Event::Plan { landing } => {
                    self.plan.get_or_insert(*landing);
                }
                Event::Terminated(why) => {
                    self.terminated = true;
                    self.terminated_by_tilt = matches!(why, Termination::Tilt);
                    self.termination = match why {
                        Termination::Tilt => "tilt".to_string(),
                        Termination::FlyingMotorFailed(_) => "motor".to_string(),
                        Termination::Safety(r) => r.name().to_string(),
                    };
                }
                Event::Fallback { rung, .. } => {
                    self.fallback_rung = self.fallback_rung.max(*rung as u64);
                }
                Event::Recovered { tilt_rad, .. } => {
                    self.handover.get_or_insert((tilt_rad.to_degrees(), t_us));
                }
                _ => {}
            }
        }
    }
}

pub fn fly(spec: &Spec, inp: &RunInputs) -> RunResult {
    fly_traced(spec, inp, None)
}

pub fn fly_traced(
    spec: &Spec,
    inp: &RunInputs,
    mut trace: Option<&mut Vec<TracePoint>>,
) -> RunResult {
    let ctrl = &spec.controller.vehicle;
    let plant_vehicle = inp.mismatch.apply(ctrl);
    let start = State {
        position: Vector3::from(inp.start_m),
        velocity: Vector3::zeros(),
        attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, inp.heading_deg.to_radians()),
        body_rates: Vector3::zeros(),
    };
    let hover = (plant_vehicle.weight_n() / (4.0 * plant_vehicle.thrust_coefficient_n_s2)).sqrt();
    let mut plant = Plant::new(plant_vehicle, start, true);
    plant.set_motor_dynamics(spec.plant.motor);
    plant.set_rotor_speeds([hover; 4]);
    let dt_plant = spec.rates.plant_period_s();
    let dt_control = spec.rates.control_period_s();
    let ratio = spec.rates.ratio();
    let period_us = 1_000_000 / u64::from(spec.rates.control_hz);
    // The plant steps' start times within a control period (µs), and the period's end.
    let offsets_us: Vec<u64> = (0..=ratio)
        .map(|j| (j as f64 * dt_plant * 1e6).round() as u64)
        .collect();
    let mut estimator = spec.plant.estimate.map(|m| {
        let mut m = m;
        m.latency_s = inp.latency_s;
        Estimator::new(m, dt_plant, sub_seed(inp.noise_seed, 1))
    });
    let mut escs = Escs::new(esc_model(spec), sub_seed(inp.noise_seed, 2));
    let mut imu = spec
        .plant
        .imu
        .map(|m| Imu::new(m, dt_plant, sub_seed(inp.noise_seed, 5)));
    let mut wind = spec.plant.wind.map(|w| {
        Wind::new(
            WindModel {
                steady_m_s: inp.wind_m_s,
                steady_toward_deg: inp.wind_toward_deg,
                gust_m_s: inp.gust_m_s,
                ..w
            },
            sub_seed(inp.noise_seed, 3),
        )
    });
    let mut setpoints = Rng::new(sub_seed(inp.noise_seed, 4));
    let mut sup = supervisor(spec);
    sup.set_target(start.position);

    let s = &spec.sampler;
    let rules = &spec.outcome;
    let setpoint_us = (s.settle_s * 1e6).round() as u64;
    let failed = inp.failed_motor();
    let failing = failed.is_some();
    let fail_us = setpoint_us + (inp.failure_after_s * 1e6).round() as u64;
    let end_us = match (&s.nominal, failing) {
        (Some(n), false) => setpoint_us + (n.duration_s * 1e6).round() as u64,
        _ => fail_us + (rules.timeout_s * 1e6).round() as u64,
    };
    let mut goal = Vector3::from(inp.setpoint_m);
    let mut next_step_us = setpoint_us;
    let mut target_z = start.position.z;

    let mut fail_state: Option<State> = None;
    let mut log = Log::new(failed, fail_us);
    let mut max_tilt = 0.0f64;
    let mut max_alt = f64::NEG_INFINITY;
    let mut max_dist = 0.0f64;
    let mut fly_away = false;
    let mut t_us = 0u64;

    while t_us < end_us {
        // The nominal set point: horizontal at once, the altitude at the climb limit.
        if t_us >= setpoint_us {
            if let (Some(n), false) = (&s.nominal, failing) {
                if t_us >= next_step_us {
                    next_step_us += (n.step_interval_s * 1e6).round() as u64;
                    let (sn, cs) = setpoints.range(0.0, std::f64::consts::TAU).sin_cos();
                    let r = s.setpoint_radius_m;
                    let alt = setpoints.range(s.setpoint_altitude_m[0], s.setpoint_altitude_m[1]);
                    goal = Vector3::new(goal.x + r * cs, goal.y + r * sn, -alt);
                }
            }
            let dz = (goal.z - target_z)
                .clamp(-s.max_climb_m_s * dt_control, s.max_climb_m_s * dt_control);
            target_z += dz;
            if sup.mode() == Mode::Nominal {
                sup.set_target(Vector3::new(goal.x, goal.y, target_z));
            }
        }
        let truth = *plant.state();
        let (sample, flags) = escs.poll(t_us, &plant);
        if let Some(x) = sample {
            log.on(&sup.on_esc(&x), 0, t_us);
        }
        if let Some(f) = flags {
            log.on(&sup.on_esc_flags(&f), 0, t_us);
        }
        // Samples that arrived by now (a cut answering one is superseded by this step's command).
        while let Some(s) = imu.as_mut().and_then(|m| m.take(t_us)) {
            log.on(&sup.on_imu(&s).1, t_us, t_us);
        }
        let est = match estimator.as_mut() {
            Some(e) => e.measure(&truth, dt_control),
            None => truth,
        };
        let (mut cmd, ev) = sup.step(t_us, &est);
        log.on(&ev, 0, t_us);
        if let Some(tr) = trace.as_mut() {
            tr.push(TracePoint {
                t_s: t_us as f64 * 1e-6,
                truth,
                estimate: est,
                command: cmd.speeds,
                speeds: *plant.rotor_speeds(),
                mode: sup.mode(),
                motion: sup.motion_statistics().unwrap_or_default(),
            });
        }
        if log.terminated && !plant.on_ground() {
            break;
        }
        // The IMU feeds the nominal flight's motion cue only: once the supervisor will never
        // listen again, its samples are no longer made (its noise is a stream of its own, so
        // nothing else changes; a fifth of a realistic flight's cost).
        if imu.is_some() && !sup.listens_to_imu() {
            imu = None;
        }
        for (j, (&at_us, &next_us)) in offsets_us.iter().zip(&offsets_us[1..]).enumerate() {
            // The failure strikes at its own instant, on the plant's step (not the control
            // period's: that would put it up to one period later than `fail_us`, which the
            // detection latency is measured from).
            let step_us = t_us + at_us;
            // The IMU samples arriving within the period, each as it arrives: a full loss named
            // by one is acted on from this plant step (the failed pair cut).
            if j > 0 {
                while let Some(s) = imu.as_mut().and_then(|m| m.take(step_us)) {
                    let (now, ev) = sup.on_imu(&s);
                    log.on(&ev, step_us, t_us);
                    if let Some(c) = now {
                        cmd = c;
                    }
                }
            }
            if let (Some(m), None, true) = (failed, fail_state, step_us >= fail_us) {
                let i = m.index();
                match inp.kind {
                    FailKind::Off => plant.set_health(i, MotorHealth::Off),
                    FailKind::Prop => plant.set_health(i, MotorHealth::PropLost),
                    FailKind::Partial => plant.set_thrust_fraction(i, inp.thrust_fraction),
                    FailKind::None => {}
                }
                let st = *plant.state();
                max_alt = -st.position.z;
                fail_state = Some(st);
            }
            if let Some(w) = wind.as_mut() {
                let t = t_us as f64 * 1e-6 + j as f64 * dt_plant;
                plant.set_wind(w.at(t));
            }
            let before = imu.is_some().then(|| *plant.state());
            plant.step(&cmd.speeds, dt_plant);
            if let Some(e) = estimator.as_mut() {
                e.record(plant.state());
            }
            if let (Some(m), Some(before)) = (imu.as_mut(), before) {
                m.record(t_us + next_us, &before, plant.state(), dt_plant);
            }
        }
        t_us += period_us;
        let st = plant.state();
        if let Some(f) = &fail_state {
            max_tilt = max_tilt.max(st.tilt());
            max_alt = max_alt.max(-st.position.z);
            let d = (st.position - f.position).xy().norm();
            max_dist = max_dist.max(d);
            if -st.position.z > -f.position.z + rules.fly_away_rise_m
                || d > rules.fly_away_distance_m
            {
                fly_away = true;
            }
        }
        if plant.first_contact().is_some() {
            break;
        }
    }

    let contact = plant.first_contact().copied();
    let timeout = failing && contact.is_none() && !log.terminated && t_us >= end_us;
    let outcome = if log.terminated && contact.is_none() {
        Outcome::Terminated
    } else if fly_away || timeout {
        Outcome::FlyAway
    } else if let Some(c) = contact {
        let vz = c.velocity.z;
        let vh = c.velocity.xy().norm();
        if vz <= rules.landed_vertical_speed_m_s
            && vh <= rules.landed_horizontal_speed_m_s
            && c.tilt() <= rules.landed_tilt_deg.to_radians()
        {
            Outcome::Landed
        } else {
            Outcome::Crashed
        }
    } else {
        Outcome::Flying
    };
    let miss = match (contact, log.plan) {
        (Some(c), Some(p)) => Some((c.position - p).xy().norm()),
        _ => None,
    };
    let landed = outcome == Outcome::Landed;
    let detected = log.detection_us.is_some();
    RunResult {
        outcome,
        timeout,
        detected,
        missed: failing && !detected,
        false_alarm: log.false_alarm,
        detection_latency_ms: log.detection_us.map(|d| (d - fail_us) as f64 / 1000.0),
        failure_speed_m_s: fail_state.map(|f| f.velocity.norm()),
        failure_tilt_deg: fail_state.map(|f| f.tilt().to_degrees()),
        failure_altitude_m: fail_state.map(|f| -f.position.z),
        failure_climb_m_s: fail_state.map(|f| -f.velocity.z),
        max_tilt_deg: fail_state.map(|_| max_tilt.to_degrees()),
        altitude_gain_m: fail_state.map(|f| max_alt + f.position.z),
        max_distance_m: fail_state.map(|_| max_dist),
        contact_vertical_speed_m_s: contact.map(|c| c.velocity.z),
        contact_horizontal_speed_m_s: contact.map(|c| c.velocity.xy().norm()),
        contact_tilt_deg: contact.map(|c| c.tilt().to_degrees()),
        contact_miss_m: miss,
        landing_error_m: if landed { miss } else { None },
        touchdown_speed_m_s: if landed {
            contact.map(|c| c.velocity.z)
        } else {
            None
        },
        flight_s: t_us as f64 * 1e-6,
        terminated_by_tilt: log.terminated_by_tilt,
        termination: log.termination,
        fallback_rung: log.fallback_rung,
        handover_tilt_deg: log.handover.map(|h| h.0),
        handover_s: match (log.handover, log.detection_us) {
            (Some((_, t)), Some(d)) => Some(t.saturating_sub(d) as f64 * 1e-6),
            _ => None,
        },
        degraded: log.degraded,
        escalation: log.escalation,
        emergency_latency_ms: log
            .emergency_us
            .map(|d| d.saturating_sub(fail_us) as f64 / 1000.0),
        confirmation_latency_ms: log
            .confirmed_us
            .map(|d| d.saturating_sub(fail_us) as f64 / 1000.0),
    }
}
