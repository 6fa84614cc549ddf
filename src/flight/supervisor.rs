//! The emergency controller's mode logic, as a pure state machine stepped in vehicle time.
//!
//! NOMINAL flies the quadrotor (or only watches, beside an autopilot); a detected motor failure
//! switches the opposite motor off and flies the surviving pair's birotor law along the emergency
//! landing plan to touchdown (LANDED, motors off). A failure of a flying motor in birotor flight,
//! or a tilt past the limit, terminates (all motors off).
use super::detector::{Cause, Detection, Detector, DetectorConfig, EscFlags, EscSample, Telemetry};
use super::law::{Law, LawKind, LawsConfig};
use super::motor::Motor;
use super::planner::{emergency_landing, Boundary, LandingLimits, Tail, Trajectory};
use super::predictor::Predictor;
use super::quad::{QuadController, QuadGains, QuadTarget};
use super::queue::Queue;
use super::reference::Reference;
use super::rotors::{invert_pair, invert_quad, Pair};
use super::state::State;
use super::vehicle::Vehicle;
use crate::config::{positive, KeyError, Validate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum NominalRole {
    /// The daemon flies the quadrotor (SITL, HIL).
    #[default]
    Fly,
    /// Beside an autopilot that flies nominally: no actuator output until a failure.
    Monitor,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// No valid state yet.
    #[default]
    Waiting,
    Nominal,
    Emergency,
    Landed,
    Terminated,
}

impl Mode {
    /// HEARTBEAT `custom_mode`.
    pub fn number(self) -> u32 {
        match self {
            Mode::Waiting => 0,
            Mode::Nominal => 1,
            Mode::Emergency => 2,
            Mode::Landed => 3,
            Mode::Terminated => 4,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Mode::Waiting => "WAITING",
            Mode::Nominal => "NOMINAL",
            Mode::Emergency => "EMERGENCY",
            Mode::Landed => "LANDED",
            Mode::Terminated => "TERMINATED",
        }
    }
}

/// Touchdown: slow and no descent progress for a while.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TouchdownConfig {
    pub max_vertical_speed_m_s: f64,
    pub hold_s: f64,
    /// Descent smaller than this counts as no progress.
    pub progress_m: f64,
}

/// What to do without fresh state (judged on the wall clock by the shell).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaleConfig {
    /// Report and hold hover thrust with zero torque after this long.
    pub report_after_s: f64,
    /// Then a slow open-loop descent after this long.
    pub descend_after_s: f64,
    /// Thrust during that descent, as a fraction of the weight.
    pub descent_thrust_fraction: f64,
}

/// Start in EMERGENCY with a named failed motor and an explicit reference (the case study over
/// the wire): legs from the first state's position, then a hold; no final descent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExplicitStart {
    pub failed_motor: Motor,
    pub legs: Vec<ExplicitLeg>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExplicitLeg {
    pub to_m: [f64; 3],
    pub duration_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    #[serde(default)]
    pub nominal: NominalRole,
    /// The birotor law to fly after a failure.
    pub law: LawKind,
    /// NED z of the ground under the vehicle.
    pub ground_z_m: f64,
    pub landing: LandingLimits,
    pub touchdown: TouchdownConfig,
    /// Tilt beyond which birotor flight is given up (all motors off).
    pub terminate_tilt_deg: f64,
    pub stale: StaleConfig,
    /// With `law = "pid"`: the PID is unstable at low spin (README "Stability"), so until the spin
    /// reaches this the handover is flown by backstepping, then the PID takes over. 0 = never.
    #[serde(default)]
    pub pid_engage_spin_rad_s: f64,
    /// Known round-trip transport delay (state out, command back) to compensate by predicting
    /// the state forward with the vehicle model; rounded to control periods. 0 = none.
    #[serde(default)]
    pub delay_compensation_ms: f64,
    #[serde(default)]
    pub start: Option<ExplicitStart>,
}

impl Validate for SupervisorConfig {
    fn validate(&self) -> Result<(), KeyError> {
        crate::config::finite("ground_z_m", &[self.ground_z_m])?;
        self.landing.validate().map_err(|e| e.within("landing"))?;
        positive(
            "touchdown.max_vertical_speed_m_s",
            self.touchdown.max_vertical_speed_m_s,
        )?;
        crate::config::positive_duration("touchdown.hold_s", self.touchdown.hold_s)?;
        positive("touchdown.progress_m", self.touchdown.progress_m)?;
        positive("terminate_tilt_deg", self.terminate_tilt_deg)?;
        crate::config::non_negative("pid_engage_spin_rad_s", self.pid_engage_spin_rad_s)?;
        crate::config::in_range(
            "delay_compensation_ms",
            self.delay_compensation_ms,
            0.0,
            crate::config::bounds::MAX_DELAY_S * 1e3,
        )?;
        crate::config::positive_duration("stale.report_after_s", self.stale.report_after_s)?;
        crate::config::duration("stale.descend_after_s", self.stale.descend_after_s)?;
        if self.stale.descend_after_s <= self.stale.report_after_s {
            return Err(KeyError::new(
                "stale.descend_after_s",
                "must be after stale.report_after_s",
            ));
        }
        positive(
            "stale.descent_thrust_fraction",
            self.stale.descent_thrust_fraction,
        )?;
        if let Some(s) = &self.start {
            for (i, l) in s.legs.iter().enumerate() {
                crate::config::finite(&format!("start.legs[{i}].to_m"), &l.to_m)?;
                crate::config::positive_duration(
                    &format!("start.legs[{i}].duration_s"),
                    l.duration_s,
                )?;
            }
        }
        Ok(())
    }
}

/// Something the ground station should hear about.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    Mode(Mode),
    /// A failure detected; `off` is the motor switched off with it (None if none was).
    Failure {
        detection: Detection,
        off: Option<Motor>,
        pair: Option<Pair>,
        /// The configured birotor law...
        law: LawKind,
        /// ...and, if another flies until it engages, that one.
        handover: Option<LawKind>,
    },
    /// The emergency landing plan: where it will touch down.
    Plan {
        landing: Vector3<f64>,
    },
    Terminated(Termination),
    /// The configured law took over from the hand-over law.
    Engaged(LawKind),
    Touchdown,
    Telemetry(Telemetry),
    /// A rung of the stale-state ladder was reached (see `Supervisor::stale`).
    Stale(StaleRung),
}

/// The stale-state ladder: fresh state, then hover thrust with zero torque, then a slow descent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub enum StaleRung {
    #[default]
    Fresh,
    Hover,
    Descent,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    FlyingMotorFailed(Motor),
    Tilt,
}

/// The events of one call, at most `MAX_EVENTS`; the capacity leaves room and a
/// `debug_assert` on every public call catches a miscount in the tests.
pub type Events = Queue<Event, 8>;

/// The most events one call can report. The detector reports at most one detection per call:
/// its failure, with a termination and a mode change (3), then a telemetry change (4). A control
/// step then adds at most: from WAITING, after a failure on the ground (1 + 1), the explicit
/// start's plan and mode (4) and a tilt termination with its mode (6); from NOMINAL, after the
/// failure and mode (2 + 1), the landing plan (4) and a tilt termination or a touchdown, each
/// with its mode (6); the hand-over's `Engaged` excludes both of those.
const MAX_EVENTS: usize = 6;

fn checked(ev: Events) -> Events {
    debug_assert!(
        ev.len() <= MAX_EVENTS && ev.dropped() == 0,
        "{} events ({} dropped): {ev:?}",
        ev.len(),
        ev.dropped()
    );
    ev
}

/// One answer to the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    pub speeds: [f64; 4],
    pub armed: bool,
    /// Whether to send it at all (nothing in monitor role before a failure, nor while waiting).
    pub send: bool,
    pub saturated: bool,
}

impl Command {
    /// Every motor off, disarmed, and said so.
    pub const OFF: Command = Command {
        speeds: [0.0; 4],
        armed: false,
        send: true,
        saturated: false,
    };
}

/// What the supervisor needs of the vehicle and its controllers, besides its own section.
#[derive(Debug, Clone)]
pub struct FlightConfig {
    pub vehicle: Vehicle,
    pub laws: LawsConfig,
    pub quad: QuadGains,
    pub detector: DetectorConfig,
    /// Control period (s).
    pub period_s: f64,
}

/// The supervisor's state; each variant owns what it needs, so no combination is impossible.
#[derive(Debug, Clone)]
// One per supervisor, moved only on a transition and once per emergency step.
#[allow(clippy::large_enum_variant)]
enum Phase {
    Waiting,
    Nominal,
    Emergency(Emergency),
    Landed,
    Terminated,
}

impl Phase {
    fn mode(&self) -> Mode {
        match self {
            Phase::Waiting => Mode::Waiting,
            Phase::Nominal => Mode::Nominal,
            Phase::Emergency(_) => Mode::Emergency,
            Phase::Landed => Mode::Landed,
            Phase::Terminated => Mode::Terminated,
        }
    }
}

/// Birotor flight after a failure.
#[derive(Debug, Clone)]
struct Emergency {
    pair: Pair,
    /// The law flying now.
    law: Law,
    /// Whether `law` is still the backstepping hand-over law of a PID configuration.
    handover: bool,
    /// None until the next state: the plan is made from where the vehicle is then.
    plan: Option<LandingPlan>,
}

#[derive(Debug, Clone)]
struct LandingPlan {
    t0_us: u64,
    trajectory: Trajectory,
    /// Lowest point so far and when it was reached, for touchdown.
    progress: Option<(f64, u64)>,
}

#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SupervisorConfig,
    vehicle: Vehicle,
    laws: LawsConfig,
    period_s: f64,
    phase: Phase,
    detector: Detector,
    quad: QuadController,
    target: Option<QuadTarget>,
    last: Command,
    last_time_us: Option<u64>,
    telemetry: Telemetry,
    detections: [Option<Detection>; 4],
    reference: Option<Vector3<f64>>,
    predictor: Predictor,
    /// The state the last step flew (measured, or coasted from one), before delay prediction.
    flown: Option<State>,
    stale: StaleRung,
}

impl Supervisor {
    pub fn new(cfg: SupervisorConfig, flight: &FlightConfig) -> Self {
        let FlightConfig {
            vehicle,
            laws,
            quad,
            detector,
            period_s,
        } = flight;
        let period_s = *period_s;
        Self {
            vehicle: vehicle.clone(),
            laws: laws.clone(),
            period_s,
            phase: Phase::Waiting,
            detector: Detector::new(detector, vehicle),
            quad: QuadController::new(quad, vehicle, period_s),
            target: None,
            last: Command::default(),
            last_time_us: None,
            telemetry: Telemetry::Waiting,
            detections: [None; 4],
            reference: None,
            predictor: Predictor::new(
                vehicle,
                (cfg.delay_compensation_ms / 1000.0 / period_s).round() as usize,
                period_s,
                1000.0,
            ),
            flown: None,
            stale: StaleRung::Fresh,
            cfg,
        }
    }

    /// Whether `stale_s` without fresh state is past `stale.report_after_s` (the ladder).
    pub fn is_stale(&self, stale_s: f64) -> bool {
        stale_s >= self.cfg.stale.report_after_s
    }

    /// The stale-state ladder's rung.
    pub fn stale_rung(&self) -> StaleRung {
        self.stale
    }

    /// Fresh state is back: leave the ladder. Whether it was on it.
    pub fn fresh(&mut self) -> bool {
        std::mem::take(&mut self.stale) != StaleRung::Fresh
    }

    /// One period on the stale-state ladder, `stale_s` (past `is_stale`) without fresh state:
    /// the rungs reached now, then the command (`stale_command`).
    pub fn stale(&mut self, stale_s: f64) -> (Command, Events) {
        let mut ev = Events::default();
        if self.stale == StaleRung::Fresh {
            self.stale = StaleRung::Hover;
            ev.push(Event::Stale(StaleRung::Hover));
        }
        if self.stale == StaleRung::Hover && stale_s >= self.cfg.stale.descend_after_s {
            self.stale = StaleRung::Descent;
            ev.push(Event::Stale(StaleRung::Descent));
        }
        (self.stale_command(stale_s), checked(ev))
    }

    pub fn mode(&self) -> Mode {
        self.phase.mode()
    }
    pub fn pair(&self) -> Option<Pair> {
        match &self.phase {
            Phase::Emergency(e) => Some(e.pair),
            _ => None,
        }
    }
    /// The law flying now (the hand-over law until the configured one engages).
    pub fn flying_law(&self) -> Option<LawKind> {
        match &self.phase {
            Phase::Emergency(e) => Some(e.law.kind()),
            _ => None,
        }
    }
    pub fn telemetry(&self) -> Telemetry {
        self.telemetry
    }
    pub fn detector_counters(&self) -> super::detector::DetectorCounters {
        self.detector.status().counters
    }
    pub fn detections(&self) -> &[Option<Detection>; 4] {
        &self.detections
    }
    pub fn last_command(&self) -> &Command {
        &self.last
    }

    /// A new position target for nominal flight (NED), keeping the current yaw target.
    pub fn set_target(&mut self, position: Vector3<f64>) {
        let yaw = self.target.map(|t| t.yaw).unwrap_or(0.0);
        self.target = Some(QuadTarget { position, yaw });
    }

    /// The reference position of the last step (nominal or birotor).
    pub fn reference(&self) -> Option<Vector3<f64>> {
        self.reference
    }

    /// The position nominal flight is holding or flying to.
    pub fn target(&self) -> Option<Vector3<f64>> {
        self.target.map(|t| t.position)
    }

    /// ESC_STATUS (or ESC_TELEMETRY_1_TO_4) arrived.
    pub fn on_esc(&mut self, s: &EscSample) -> Events {
        let mut ev = Events::default();
        // Judge the motors against what they are executing, not what was just sent.
        let cmd = *self.predictor.in_effect().unwrap_or(&self.last.speeds);
        let d = self.detector.update(&cmd, s);
        self.after_detector(d, &mut ev);
        checked(ev)
    }

    /// ESC_INFO arrived.
    pub fn on_esc_flags(&mut self, f: &EscFlags) -> Events {
        let mut ev = Events::default();
        let cmd = *self.predictor.in_effect().unwrap_or(&self.last.speeds);
        let d = self.detector.update_flags(&cmd, f);
        self.after_detector(d, &mut ev);
        checked(ev)
    }

    fn after_detector(&mut self, d: Option<Detection>, ev: &mut Events) {
        if let Some(d) = d {
            self.on_failure(d, ev);
        }
        let t = self.detector.telemetry();
        if t != self.telemetry {
            self.telemetry = t;
            ev.push(Event::Telemetry(t));
        }
    }

    /// Move to `next`, reporting a change of mode.
    fn enter(&mut self, next: Phase, ev: &mut Events) {
        let m = next.mode();
        let changed = m != self.phase.mode();
        self.phase = next;
        if changed {
            ev.push(Event::Mode(m));
        }
    }

    fn on_failure(&mut self, d: Detection, ev: &mut Events) {
        let idx = d.motor.index();
        if self.detections[idx].is_some() {
            return;
        }
        self.detections[idx] = Some(d);
        match &self.phase {
            Phase::Nominal => {
                let pair = Pair::surviving(d.motor);
                let handover = self.cfg.law == LawKind::Pid && self.cfg.pid_engage_spin_rad_s > 0.0;
                let first = if handover {
                    LawKind::Backstepping
                } else {
                    self.cfg.law
                };
                ev.push(Event::Failure {
                    detection: d,
                    off: Some(d.motor.opposite()),
                    pair: Some(pair),
                    law: self.cfg.law,
                    handover: handover.then_some(first),
                });
                let law = Law::new(first, &self.laws, &self.vehicle, pair, self.period_s);
                let e = Emergency {
                    pair,
                    law,
                    handover,
                    plan: None,
                };
                self.enter(Phase::Emergency(e), ev);
            }
            Phase::Emergency(e) => {
                let flying = e.pair.is_active(d.motor);
                ev.push(Event::Failure {
                    detection: d,
                    off: None,
                    pair: Some(e.pair),
                    law: self.cfg.law,
                    handover: None,
                });
                if flying {
                    self.terminate(Termination::FlyingMotorFailed(d.motor), ev);
                }
            }
            Phase::Waiting | Phase::Landed | Phase::Terminated => {
                // On the ground the motors stay off; just say so.
                ev.push(Event::Failure {
                    detection: d,
                    off: None,
                    pair: None,
                    law: self.cfg.law,
                    handover: None,
                });
            }
        }
    }

    fn terminate(&mut self, why: Termination, ev: &mut Events) {
        self.last = Command::OFF;
        ev.push(Event::Terminated(why));
        self.enter(Phase::Terminated, ev);
    }

    /// One control step on an accepted state at vehicle time `time_us`.
    pub fn step(&mut self, time_us: u64, state: &State) -> (Command, Events) {
        let mut ev = Events::default();
        if self.last_time_us.is_some_and(|t| time_us <= t) && self.mode() != Mode::Waiting {
            // Not newer than the last step: a re-sent state in lockstep, or a late one whose
            // period was already flown on a prediction. Answer the same again; a late
            // measurement still becomes the base of the next prediction.
            if self.last_time_us == Some(time_us) {
                self.flown = Some(*state);
            }
            return (self.last, ev);
        }
        self.fly(time_us, state, Some(state), &mut ev);
        (self.last, checked(ev))
    }

    /// A control step without a measurement (the state for this period was lost): fly the
    /// state predicted one period on from the last one flown, under the command in effect.
    /// Safety checks and touchdown are judged only on measured states, so missing data is
    /// never taken for a tumble. None when there is nothing to fly on.
    pub fn coast(&mut self, time_us: u64) -> Option<(Command, Events)> {
        if !matches!(self.mode(), Mode::Nominal | Mode::Emergency) {
            return None;
        }
        let last = self.last_time_us.filter(|&t| time_us > t)?;
        let from = self.flown?;
        let cmd = *self.predictor.in_effect().unwrap_or(&self.last.speeds);
        let dt = (time_us - last) as f64 * 1e-6;
        let state = self.predictor.propagate(&from, &cmd, dt);
        let mut ev = Events::default();
        self.fly(time_us, &state, None, &mut ev);
        Some((self.last, checked(ev)))
    }

    fn fly(&mut self, time_us: u64, state: &State, measured: Option<&State>, ev: &mut Events) {
        self.last_time_us = Some(time_us);
        self.flown = Some(*state);
        if let Some(d) = self.detector.tick(time_us) {
            self.on_failure(d, ev);
        }
        // The motion cue judges the vehicle against the commands it flies: only while this
        // supervisor flies the quadrotor (in monitor role the autopilot's outputs are not known).
        if matches!(self.phase, Phase::Nominal) && self.cfg.nominal == NominalRole::Fly {
            let cmd = *self.predictor.in_effect().unwrap_or(&self.last.speeds);
            let rates = measured.map(|m| &m.body_rates);
            if let Some(d) = self.detector.motion(time_us, rates, &cmd) {
                self.on_failure(d, ev);
            }
        }
        let t = self.detector.telemetry();
        if t != self.telemetry {
            self.telemetry = t;
            ev.push(Event::Telemetry(t));
        }
        if matches!(self.phase, Phase::Waiting) {
            self.start(time_us, state, ev);
        }
        // The laws fly the state predicted for when this command acts; safety checks and
        // touchdown use the measured one.
        let predicted = self.predictor.predict(state);
        let state = &predicted;
        let cmd = match std::mem::replace(&mut self.phase, Phase::Waiting) {
            Phase::Waiting => Command::default(),
            Phase::Nominal => {
                self.phase = Phase::Nominal;
                self.nominal(state)
            }
            Phase::Emergency(e) => {
                // Taken out for the step; `emergency` does not look at `self.phase`.
                let (next, cmd) = self.emergency(e, time_us, state, measured, ev);
                if next.mode() != Mode::Emergency {
                    ev.push(Event::Mode(next.mode()));
                }
                self.phase = next;
                cmd
            }
            p @ (Phase::Landed | Phase::Terminated) => {
                self.phase = p;
                Command::OFF
            }
        };
        self.predictor.record(&cmd.speeds);
        self.last = cmd;
    }

    fn start(&mut self, time_us: u64, state: &State, ev: &mut Events) {
        let yaw = state.euler().z;
        let target = self.target.map(|t| t.position).unwrap_or(state.position);
        self.target = Some(QuadTarget {
            position: target,
            yaw,
        });
        let Some(s) = self.cfg.start.clone() else {
            self.enter(Phase::Nominal, ev);
            return;
        };
        let pair = Pair::surviving(s.failed_motor);
        let law = Law::new(self.cfg.law, &self.laws, &self.vehicle, pair, self.period_s);
        let legs: Vec<(f64, Boundary)> = s
            .legs
            .iter()
            .map(|l| (l.duration_s, Boundary::rest(Vector3::from(l.to_m))))
            .collect();
        let trajectory = Trajectory::new(0.0, Boundary::rest(state.position), &legs, Tail::Hold);
        ev.push(Event::Plan {
            landing: trajectory.end().position,
        });
        self.detections[s.failed_motor.index()] = Some(Detection {
            motor: s.failed_motor,
            cause: Cause::Flag,
            time_us,
        });
        let e = Emergency {
            pair,
            law,
            handover: false,
            plan: Some(LandingPlan {
                t0_us: time_us,
                trajectory,
                progress: None,
            }),
        };
        self.enter(Phase::Emergency(e), ev);
    }

    fn nominal(&mut self, state: &State) -> Command {
        let target = self.target.unwrap_or(QuadTarget {
            position: state.position,
            yaw: 0.0,
        });
        let out = self.quad.step(state, &target);
        self.reference = Some(out.reference.position);
        Command {
            speeds: out.speeds,
            armed: true,
            send: self.cfg.nominal == NominalRole::Fly,
            saturated: out.saturated,
        }
    }

    /// One step of birotor flight: the next phase (still `Emergency`, or `Landed`/`Terminated`)
    /// and the command. Pushes every event but the change of mode.
    fn emergency(
        &mut self,
        mut e: Emergency,
        time_us: u64,
        state: &State,
        measured: Option<&State>,
        ev: &mut Events,
    ) -> (Phase, Command) {
        if measured.is_some_and(|m| m.tilt() > self.cfg.terminate_tilt_deg.to_radians()) {
            ev.push(Event::Terminated(Termination::Tilt));
            return (Phase::Terminated, Command::OFF);
        }
        let plan = e.plan.get_or_insert_with(|| {
            let drag = Vector3::from(self.vehicle.translational_drag_n_s_m) / self.vehicle.mass_kg;
            let trajectory = emergency_landing(
                0.0,
                state.position,
                state.velocity,
                self.cfg.ground_z_m,
                drag,
                &self.cfg.landing,
                true,
            );
            ev.push(Event::Plan {
                landing: Vector3::new(
                    trajectory.end().position.x,
                    trajectory.end().position.y,
                    self.cfg.ground_z_m,
                ),
            });
            LandingPlan {
                t0_us: time_us,
                trajectory,
                progress: None,
            }
        });
        let lead = self.predictor.delay_periods() as f64 * self.period_s;
        let t = time_us.saturating_sub(plan.t0_us) as f64 * 1e-6 + lead;
        let traj = &plan.trajectory;
        let r: Reference = traj.reference(t);
        let descending = matches!(traj.tail(), Tail::Ramp(_)) && t >= traj.end_s();
        let td = &self.cfg.touchdown;
        if descending && measured.is_some_and(|m| touched_down(td, &mut plan.progress, time_us, m))
        {
            ev.push(Event::Touchdown);
            return (Phase::Landed, Command::OFF);
        }
        if e.handover && state.body_rates.z.abs() >= self.cfg.pid_engage_spin_rad_s {
            e.handover = false;
            let mut pid = Law::new(
                LawKind::Pid,
                &self.laws,
                &self.vehicle,
                e.pair,
                self.period_s,
            );
            // Bumpless: the PID's θd filter starts where the hand-over law's is.
            if let Some((y, dy)) = e.law.attitude_loop().filter().state() {
                pid.attitude_loop().filter_mut().start_at(y, dy);
            }
            e.law = pid;
            ev.push(Event::Engaged(LawKind::Pid));
        }
        let out = e.law.step(state, &r);
        self.reference = Some(r.position);
        let cmd = Command {
            speeds: out.speeds,
            armed: true,
            send: true,
            saturated: out.saturated,
        };
        (Phase::Emergency(e), cmd)
    }

    /// What to send while no fresh state has come for `stale_s` of wall time: hover thrust with
    /// zero torque, then a slow open-loop descent; nothing once landed or terminated.
    pub fn stale_command(&mut self, stale_s: f64) -> Command {
        let s = &self.cfg.stale;
        let fraction = if stale_s >= s.descend_after_s {
            s.descent_thrust_fraction
        } else {
            1.0
        };
        let u = self.vehicle.weight_n() * fraction;
        let cmd = match &self.phase {
            Phase::Nominal if self.cfg.nominal == NominalRole::Fly => {
                let q = invert_quad(&self.vehicle, u, &Vector3::zeros());
                Command {
                    speeds: q.speeds,
                    armed: true,
                    send: true,
                    saturated: q.saturated,
                }
            }
            Phase::Emergency(e) => {
                let p = invert_pair(&self.vehicle, e.pair, u, 0.0);
                Command {
                    speeds: p.speeds,
                    armed: true,
                    send: true,
                    saturated: p.saturated,
                }
            }
            p => Command {
                send: !matches!(p, Phase::Waiting) && self.cfg.nominal == NominalRole::Fly,
                ..self.last
            },
        };
        self.last = cmd;
        cmd
    }
}

/// Touchdown: slow, and no descent progress for `hold_s`.
fn touched_down(
    td: &TouchdownConfig,
    progress: &mut Option<(f64, u64)>,
    time_us: u64,
    state: &State,
) -> bool {
    let z = state.position.z;
    match *progress {
        Some((z0, _)) if z > z0 + td.progress_m => *progress = Some((z, time_us)),
        None => *progress = Some((z, time_us)),
        _ => {}
    }
    let since = progress
        .map(|(_, t)| time_us.saturating_sub(t) as f64 * 1e-6)
        .unwrap_or(0.0);
    since >= td.hold_s && state.velocity.z.abs() < td.max_vertical_speed_m_s
}
