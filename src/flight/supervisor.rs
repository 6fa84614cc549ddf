//! The emergency controller's mode logic, as a pure state machine stepped in vehicle time.
//!
//! NOMINAL flies the quadrotor (or only watches, beside an autopilot); a detected motor failure
//! switches the opposite motor off and flies the surviving pair's birotor law along the emergency
//! landing plan to touchdown (LANDED, motors off). A failure of a flying motor in birotor flight,
//! or a tilt past the limit, terminates (all motors off).
use super::detector::partial::{Effectiveness, PartialConfig, Pending, Settled, Verdict};
use super::detector::{
    Cause, Detection, Detector, DetectorConfig, EscFlags, EscSample, ImuSample, Telemetry,
};
use super::law::{Law, LawKind, LawsConfig};
use super::motor::Motor;
use super::planner::{emergency_landing, Boundary, LandingLimits, Tail, Trajectory};
use super::predictor::Predictor;
use super::quad::{QuadController, QuadGains, QuadTarget};
use super::queue::Queue;
use super::recovery::{GainSchedule, Recovery, RecoveryConfig};
use super::reference::Reference;
use super::rotors::{invert_pair, invert_quad_effective, CollectiveLimits, Pair};
use super::safety::{Observation, Reason, Rung, SafetyConfig, SafetyMonitor};
use super::state::{euler_rates, State};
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
    /// A damaged propeller (issue 10): still a quadrotor, with that rotor's effectiveness
    /// re-estimated in the mixer, landing where it is.
    Degraded,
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
            Mode::Degraded => 5,
        }
    }
    /// The mode a HEARTBEAT `custom_mode` stands for.
    pub fn from_number(n: u32) -> Option<Mode> {
        Self::ALL.into_iter().find(|m| m.number() == n)
    }
    pub const ALL: [Mode; 6] = [
        Mode::Waiting,
        Mode::Nominal,
        Mode::Emergency,
        Mode::Landed,
        Mode::Terminated,
        Mode::Degraded,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Mode::Waiting => "WAITING",
            Mode::Nominal => "NOMINAL",
            Mode::Emergency => "EMERGENCY",
            Mode::Landed => "LANDED",
            Mode::Terminated => "TERMINATED",
            Mode::Degraded => "DEGRADED",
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
    /// The step the prediction integrates the vehicle model with (s; rounded to a whole number
    /// per control period).
    pub prediction_step_s: f64,
    #[serde(default)]
    pub start: Option<ExplicitStart>,
    /// From the failure state into the law's basin (issue 9); none: the law flies at once.
    #[serde(default)]
    pub recovery: Option<RecoveryConfig>,
    /// The bounded-outcome monitor of birotor flight (issue 9); none: no monitor.
    #[serde(default)]
    pub safety: Option<SafetyConfig>,
    /// New gains and law reach a birotor flight in progress (at the next state, bumpless);
    /// otherwise they wait for the emergency's end.
    pub retune_in_emergency: bool,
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
        crate::config::positive_duration("prediction_step_s", self.prediction_step_s)?;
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
        if let Some(r) = &self.recovery {
            r.validate().map_err(|e| e.within("recovery"))?;
        }
        if let Some(s) = &self.safety {
            s.validate().map_err(|e| e.within("safety"))?;
        }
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
    /// A detection judged a damaged propeller the quadrotor can fly on (DEGRADED): the fraction
    /// of thrust it keeps, as first estimated. `pending`: the one sample could not tell, the next
    /// ones judge (`Confirmed`, or `Escalated` with "evidence"); the quadrotor flies on meanwhile.
    Degraded {
        detection: Detection,
        effectiveness: f64,
        pending: bool,
    },
    /// A pending judgement settled: the propeller is damaged, keeping this fraction; the quadrotor
    /// stops and lands.
    Confirmed {
        motor: Motor,
        effectiveness: f64,
    },
    /// DEGRADED gave up on the damaged rotor: the birotor emergency follows (its `Failure`).
    Escalated {
        motor: Motor,
        /// k̂ then.
        effectiveness: f64,
        why: Escalation,
    },
    /// The emergency landing plan: where it will touch down.
    Plan {
        landing: Vector3<f64>,
    },
    Terminated(Termination),
    /// The configured law took over from the hand-over law.
    Engaged(LawKind),
    /// Recovery brought the vehicle into the law's basin; the law flies from here.
    Recovered {
        tilt_rad: f64,
        spin_rad_s: f64,
    },
    /// The safety monitor stepped down its ladder.
    Fallback {
        rung: Rung,
        reason: Reason,
    },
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

/// Why DEGRADED escalated to the birotor emergency.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Escalation {
    /// k̂ stayed below the flyable floor.
    Effectiveness,
    /// The tilt passed the limit: the quadrotor is not holding its attitude.
    Tilt,
    /// A full-loss cue named another motor.
    Failure(Motor),
    /// The ESC samples after a pending judgement's detection showed the full loss it was
    /// detected as.
    Evidence,
}

impl Escalation {
    pub fn name(self) -> &'static str {
        match self {
            Escalation::Effectiveness => "effectiveness",
            Escalation::Tilt => "tilt",
            Escalation::Failure(_) => "failure",
            Escalation::Evidence => "evidence",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    FlyingMotorFailed(Motor),
    Tilt,
    /// The safety monitor's last rung.
    Safety(Reason),
}

/// The events of one call, at most `MAX_EVENTS`; the capacity leaves room and a
/// `debug_assert` on every public call catches a miscount in the tests.
pub type Events = Queue<Event, 12>;

/// The most events one call can report. The detector reports at most one detection per call:
/// its failure, with a termination and a mode change (3), then a telemetry change (4). A control
/// step then adds at most: from WAITING, after a failure on the ground (1 + 1), the explicit
/// start's plan and mode (4) and a tilt termination with its mode (6); from NOMINAL, after the
/// failure and mode (2 + 1), the landing plan (4) and a tilt termination or a touchdown, each
/// with its mode (6); the hand-over's `Engaged` excludes both of those. Recovery adds at most a
/// `Recovered` and the monitor a `Fallback` (8); a re-plan's `Plan` replaces the first plan's.
const MAX_EVENTS: usize = 8;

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
    /// The pair's speeds, armed and sent.
    fn flying(p: &super::rotors::PairSpeeds) -> Command {
        Command {
            speeds: p.speeds,
            armed: true,
            send: true,
            saturated: p.saturated,
        }
    }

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
    /// Boxed: the control step takes the phase out and puts it back every period, and the
    /// birotor state is kilobytes (laws, recovery, plan): moved by value, its copies were 3 % of
    /// a realistic flight.
    Emergency(Box<Emergency>),
    Landed,
    Terminated,
    Degraded(Degraded),
}

/// Quadrotor flight on a damaged rotor.
#[derive(Debug, Clone)]
struct Degraded {
    motor: Motor,
    estimate: Effectiveness,
    /// The last motion residual fed to the estimate (not fed twice).
    fed: Option<Vector3<f64>>,
    /// The quadrotor has been told to stop where it is (the first step once the damage is settled).
    stopped: bool,
    /// Whether the ESC samples have settled that the propeller is damaged, not lost.
    judgement: Judgement,
}

#[derive(Debug, Clone, Copy)]
enum Judgement {
    Confirmed,
    /// Flown on as it was (k̂ in the mixer, no stop yet) while the next samples settle it
    /// (`[partial]`'s `max_pending_s` and `max_pending_total_s`).
    Pending(Pending),
}

impl Degraded {
    /// A pending judgement after `settled` (its newest sample's, or `Open`) at `time_us`: a
    /// confirmation ends it, and an open one times out into the full loss.
    fn settle(&mut self, settled: Settled, cfg: Option<&PartialConfig>, time_us: u64) -> Settled {
        let (Judgement::Pending(p), Some(cfg)) = (&self.judgement, cfg) else {
            return Settled::Open;
        };
        let s = match settled {
            Settled::Open => p.timed_out(cfg, time_us),
            s => s,
        };
        if let Settled::Damaged(k) = s {
            self.judgement = Judgement::Confirmed;
            self.estimate.restart(k, time_us);
        }
        s
    }
}

impl Phase {
    fn mode(&self) -> Mode {
        match self {
            Phase::Waiting => Mode::Waiting,
            Phase::Nominal => Mode::Nominal,
            Phase::Degraded(_) => Mode::Degraded,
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
    stage: Stage,
    /// None until the first state after the failure (or without a configured monitor).
    safety: Option<SafetyMonitor>,
}

/// Where birotor flight is: recovering into the law's basin, flying the law along the landing
/// plan, or the monitor's attitude-only descent.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
enum Stage {
    Recovering(Recovery),
    Law {
        /// The law flying now.
        law: Law,
        /// Whether `law` is still the backstepping hand-over law of a PID configuration.
        handover: bool,
        /// None until the next state: the plan is made from where the vehicle is then.
        plan: Option<LandingPlan>,
    },
    /// Primary-axis flight along the landing plan (the recovery controller's own landing).
    Primary {
        recovery: Recovery,
        plan: Option<LandingPlan>,
    },
    Descent {
        recovery: Recovery,
        progress: Option<(f64, u64)>,
    },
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
    /// The operator's landing in NOMINAL (`land_now`), once commanded.
    quad_landing: Option<QuadLanding>,
    /// The recovery's gains for each pair (1+3, 2+4), when a recovery is configured.
    schedules: Option<[GainSchedule; 2]>,
    /// Monitor role: the autopilot's reported motor outputs (core time, rad/s), newest and the
    /// one before it (`on_outputs`).
    outputs: [Option<(u64, [f64; 4])>; 2],
    /// The partial-failure judgement (the detector file's `[partial]`); None: none.
    partial: Option<PartialConfig>,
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
                1.0 / cfg.prediction_step_s,
            ),
            flown: None,
            stale: StaleRung::Fresh,
            quad_landing: None,
            outputs: [None; 2],
            partial: detector.partial,
            schedules: cfg.recovery.as_ref().map(|r| {
                [Pair::Motors13, Pair::Motors24].map(|p| GainSchedule::new(r, vehicle, p, period_s))
            }),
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
            Phase::Emergency(e) => match &e.stage {
                Stage::Law { law, .. } => Some(law.kind()),
                Stage::Recovering(_) | Stage::Primary { .. } | Stage::Descent { .. } => None,
            },
            _ => None,
        }
    }
    pub fn telemetry(&self) -> Telemetry {
        self.telemetry
    }
    pub fn detector_counters(&self) -> super::detector::DetectorCounters {
        self.detector.status().counters
    }
    /// The judging motion cue's statistics (for traces and tuning).
    pub fn motion_statistics(&self) -> Option<[f64; 4]> {
        self.detector.motion_statistics()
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

    /// Monitor role: the autopilot's motor outputs at core time `time_us` (rad/s, from its
    /// SERVO_OUTPUT_RAW), driving the motors from then on. In NOMINAL they, not this
    /// supervisor's unsent quadrotor commands, are what the detector and the predictor judge the
    /// vehicle against. Older or repeated reports are ignored.
    pub fn on_outputs(&mut self, time_us: u64, speeds: [f64; 4]) {
        if self.outputs[0].is_some_and(|(t, _)| time_us <= t) {
            return;
        }
        self.outputs = [Some((time_us, speeds)), self.outputs[0]];
    }

    /// Whether the autopilot's outputs stand in for this supervisor's commands: monitor role,
    /// NOMINAL, and reported.
    fn watching_outputs(&self) -> bool {
        matches!(self.phase, Phase::Nominal) && self.outputs_fresh()
    }

    /// Monitor role, and an output reported for this control period or the one before (the
    /// autopilot should stream SERVO_OUTPUT_RAW every period; older reports are not trusted to
    /// judge the motors by).
    fn outputs_fresh(&self) -> bool {
        let now = self.last_time_us.unwrap_or(0);
        let window = (2.0 * self.period_s * 1e6).round() as u64;
        self.cfg.nominal == NominalRole::Monitor
            && self.outputs[0].is_some_and(|(t, _)| t + window >= now)
    }

    /// The command the motors execute: in the monitor role the autopilot's fresh output
    /// reported before `before_us` (None: the newest; in EMERGENCY this shows whether the
    /// override is in effect), else the oldest of ours still in flight or the last sent.
    fn executing(&self, before_us: Option<u64>) -> [f64; 4] {
        if self.outputs_fresh() {
            let pick = self
                .outputs
                .iter()
                .flatten()
                .find(|(t, _)| before_us.is_none_or(|b| *t < b));
            if let Some((_, s)) = pick {
                return *s;
            }
        }
        *self.predictor.in_effect().unwrap_or(&self.last.speeds)
    }

    /// ESC_STATUS (or ESC_TELEMETRY_1_TO_4) arrived.
    pub fn on_esc(&mut self, s: &EscSample) -> Events {
        let mut ev = Events::default();
        // Judge the motors against what they are executing, not what was just sent.
        let cmd = self.executing(None);
        let d = self.detector.update(&cmd, s);
        let mut settled = Settled::Open;
        if let Phase::Degraded(g) = &mut self.phase {
            if let Some(e) = self.detector.evidence(g.motor.index()) {
                if e.time_us == s.time_us {
                    g.estimate.on_esc(e);
                    if let (Judgement::Pending(p), Some(cfg)) = (&mut g.judgement, &self.partial) {
                        settled = p.on_esc(cfg, &self.vehicle, e);
                    }
                }
            }
            settled = g.settle(settled, self.partial.as_ref(), s.time_us);
            if let Settled::Damaged(k) = settled {
                ev.push(Event::Confirmed {
                    motor: g.motor,
                    effectiveness: k,
                });
            }
        }
        if settled == Settled::Full {
            self.escalate(Escalation::Evidence, s.time_us, &mut ev);
        }
        self.after_detector(d, &mut ev);
        checked(ev)
    }

    /// An IMU sample arrived (HIGHRES_IMU): the motion cue at the IMU's rate, while this
    /// supervisor flies the quadrotor (as the state-rate cue). A full loss named here is acted on
    /// at once, between control steps: the answer is a command to send now (the failed motor and
    /// its opposite off, the surviving pair on the command it had), which the next step's law
    /// then supersedes. Waiting for that step cost the detection 2-12 ms.
    pub fn on_imu(&mut self, s: &ImuSample) -> (Option<Command>, Events) {
        let mut ev = Events::default();
        let mut now = None;
        if self.judges_imu() {
            if let Some(d) = self.detector.on_imu(s) {
                let was = self.phase.mode();
                self.on_failure(d, &mut ev);
                if was != Mode::Emergency && self.phase.mode() == Mode::Emergency {
                    now = Some(self.cut(d.motor));
                }
            }
        }
        (now, checked(ev))
    }

    /// The failed motor and its opposite off at once, the other pair as it was: the command in
    /// effect from now until the next control step (the delay compensation flies it too, and the
    /// ESC cues judge the pair against it).
    fn cut(&mut self, failed: Motor) -> Command {
        let mut cmd = self.last;
        cmd.speeds[failed.index()] = 0.0;
        cmd.speeds[failed.opposite().index()] = 0.0;
        self.predictor.amend(&cmd.speeds);
        self.last = cmd;
        cmd
    }

    /// The IMU cue judges the quadrotor this supervisor flies itself: nominal or degraded.
    fn judges_imu(&self) -> bool {
        matches!(self.phase, Phase::Nominal | Phase::Degraded(_))
            && self.cfg.nominal == NominalRole::Fly
    }

    /// False once `on_imu` can have no effect for the rest of the flight: it judges the
    /// quadrotor's flight only (nominal or degraded, in the flying role), and that flight, once
    /// left for the birotor or the ground, never resumes. A simulator may then stop making IMU
    /// samples.
    pub fn listens_to_imu(&self) -> bool {
        (matches!(self.phase, Phase::Waiting) && self.cfg.nominal == NominalRole::Fly)
            || self.judges_imu()
    }

    /// ESC_INFO arrived.
    pub fn on_esc_flags(&mut self, f: &EscFlags) -> Events {
        let mut ev = Events::default();
        let cmd = self.executing(None);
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
                let (k0, judgement) = match self.judge_partial(&d) {
                    Verdict::Damaged(k) => (k, Judgement::Confirmed),
                    Verdict::Pending(p) => (p.k(), Judgement::Pending(p)),
                    Verdict::Full => return self.birotor(d, ev),
                };
                let estimate = Effectiveness::new(
                    self.partial.as_ref().expect("judged"),
                    &self.vehicle,
                    k0,
                    d.time_us,
                );
                let mut e = [1.0; 4];
                e[idx] = k0;
                self.quad.set_effectiveness(e);
                ev.push(Event::Degraded {
                    detection: d,
                    effectiveness: k0,
                    pending: matches!(judgement, Judgement::Pending(_)),
                });
                let g = Degraded {
                    motor: d.motor,
                    estimate,
                    fed: None,
                    stopped: false,
                    judgement,
                };
                self.enter(Phase::Degraded(g), ev);
            }
            Phase::Degraded(g) => {
                // Another motor lost in full: the birotor emergency without it (its opposite
                // off; the damaged rotor flies in the pair if it is not that opposite).
                let (motor, k) = (g.motor, g.estimate.k());
                ev.push(Event::Escalated {
                    motor,
                    effectiveness: k,
                    why: Escalation::Failure(d.motor),
                });
                self.quad_landing = None;
                self.birotor(d, ev);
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

    /// A full loss of `d.motor`: its opposite off, the birotor emergency with the other pair.
    fn birotor(&mut self, d: Detection, ev: &mut Events) {
        let pair = Pair::surviving(d.motor);
        let (first, handover) = self.first_law();
        ev.push(Event::Failure {
            detection: d,
            off: Some(d.motor.opposite()),
            pair: Some(pair),
            law: self.cfg.law,
            handover: handover.then_some(first),
        });
        let stage = match self.recovery(pair) {
            Some(r) => Stage::Recovering(r),
            None => Stage::Law {
                law: Law::new(first, &self.laws, &self.vehicle, pair, self.period_s),
                handover,
                plan: None,
            },
        };
        let e = Emergency {
            pair,
            stage,
            safety: None,
        };
        self.enter(Phase::Emergency(Box::new(e)), ev);
    }

    /// A damaged propeller the quadrotor can fly on? Judged on the detection's own call from the
    /// newest ESC sample, or pending on the next ones where one cannot tell (`Verdict::Pending`).
    /// Only for the motion and current cues (a flag or a collapsed speed is a full loss), and only
    /// while this supervisor flies the quadrotor itself.
    fn judge_partial(&self, d: &Detection) -> Verdict {
        let Some(p) = self.partial.as_ref() else {
            return Verdict::Full;
        };
        let cue = matches!(
            d.cause,
            Cause::Motion | Cause::CurrentCollapse | Cause::Damaged
        );
        if !cue || self.cfg.nominal != NominalRole::Fly {
            return Verdict::Full;
        }
        p.verdict(
            &self.vehicle,
            self.detector.evidence(d.motor.index()),
            d.time_us,
            self.lost_fraction(d.motor, p),
        )
    }

    /// The newest motion residual along `motor`'s full-loss signature over that signature: the
    /// fraction of its thrust the body's motion says is gone (1: a full loss). None without a
    /// residual, or where the signature is too small to tell.
    fn lost_fraction(&self, motor: Motor, p: &PartialConfig) -> Option<f64> {
        let (along, sig) = self
            .detector
            .motion_cue()?
            .signature_residual(motor.index())?;
        (sig >= p.min_signature_rad_s2).then(|| along / sig)
    }

    /// One DEGRADED step's judgement before the flight: feed the motion residual to k̂, and
    /// escalate to the birotor emergency (this same step) when the quadrotor must give up on
    /// the rotor; otherwise the mixer takes the new k̂.
    fn degraded_judgement(&mut self, time_us: u64, measured: Option<&State>, ev: &mut Events) {
        let Phase::Degraded(g) = &mut self.phase else {
            return;
        };
        let i = g.motor.index();
        if measured.is_some() {
            if let Some(c) = self.detector.motion_cue() {
                if let (Some(r), Some((along, sig))) = (c.last_residual(), c.signature_residual(i))
                {
                    if g.fed != Some(r.residual) {
                        g.fed = Some(r.residual);
                        g.estimate.on_motion(time_us, along, sig);
                    }
                }
            }
        }
        let tilt = measured.map_or(0.0, |m| m.tilt());
        let k = g.estimate.k();
        if g.settle(Settled::Open, self.partial.as_ref(), time_us) == Settled::Full {
            return self.escalate(Escalation::Evidence, time_us, ev);
        }
        if g.estimate.escalate(time_us, tilt) {
            let why = if k >= g.estimate.floor() {
                Escalation::Tilt
            } else {
                Escalation::Effectiveness
            };
            return self.escalate(why, time_us, ev);
        }
        let mut e = [1.0; 4];
        e[i] = k;
        self.quad.set_effectiveness(e);
    }

    /// DEGRADED gives up on the damaged rotor at `time_us`: the birotor emergency without it.
    fn escalate(&mut self, why: Escalation, time_us: u64, ev: &mut Events) {
        let Phase::Degraded(g) = &self.phase else {
            return;
        };
        let (motor, k) = (g.motor, g.estimate.k());
        ev.push(Event::Escalated {
            motor,
            effectiveness: k,
            why,
        });
        self.quad_landing = None;
        let cause = self.detections[motor.index()].map_or(Cause::Motion, |d| d.cause);
        self.birotor(
            Detection {
                motor,
                cause,
                time_us,
            },
            ev,
        );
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
        if !matches!(
            self.mode(),
            Mode::Nominal | Mode::Degraded | Mode::Emergency
        ) {
            return None;
        }
        let last = self.last_time_us.filter(|&t| time_us > t)?;
        let from = self.flown?;
        let cmd = self.executing(None);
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
        // The motion cue judges the vehicle against the commands that fly it: this supervisor's
        // own in the fly role, the autopilot's reported outputs in the monitor role.
        if matches!(self.phase, Phase::Nominal | Phase::Degraded(_))
            && (self.cfg.nominal == NominalRole::Fly || self.watching_outputs())
        {
            let cmd = self.executing(Some(time_us));
            if let Some(m) = measured {
                self.detector.state(time_us, m);
            }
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
        self.degraded_judgement(time_us, measured, ev);
        // The laws fly the state predicted for when this command acts; safety checks and
        // touchdown use the measured one.
        let predicted = self.predictor.predict(state);
        let state = &predicted;
        let cmd = match std::mem::replace(&mut self.phase, Phase::Waiting) {
            Phase::Waiting => Command::default(),
            Phase::Nominal => {
                self.phase = Phase::Nominal;
                if self.quad_landing_step(time_us, state, measured, ev) {
                    Command::OFF
                } else {
                    self.nominal(state)
                }
            }
            Phase::Degraded(mut g) => {
                // Once the damage is settled: stop where it is and land as a quadrotor (the
                // operator's landing, issue 9's). Not while a judgement is open: the stop's
                // braking commands the rotor on one side slow (a descent's damaged rotor at 0
                // for 130 ms, campaign-partial.toml seed 5 run 340), and a rotor at no load
                // cannot be judged.
                if !g.stopped && matches!(g.judgement, Judgement::Confirmed) {
                    g.stopped = true;
                    self.quad.stop(state);
                    self.quad_landing = Some(QuadLanding::default());
                }
                self.phase = Phase::Degraded(g);
                if self.quad_landing_step(time_us, state, measured, ev) {
                    Command::OFF
                } else {
                    self.nominal(state)
                }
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
        // Beside an autopilot, what flies is its output, not the unsent command.
        let flying = if self.watching_outputs() {
            self.executing(None)
        } else {
            cmd.speeds
        };
        self.predictor.record(&flying);
        self.detector.command(time_us, &flying);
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
            stage: Stage::Law {
                law,
                handover: false,
                plan: Some(LandingPlan {
                    t0_us: time_us,
                    trajectory,
                    progress: None,
                }),
            },
            safety: None,
        };
        self.enter(Phase::Emergency(Box::new(e)), ev);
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

    /// A fresh recovery controller for `pair`, when one is configured.
    fn recovery(&self, pair: Pair) -> Option<Recovery> {
        let (cfg, [pitch, roll]) = (self.cfg.recovery.as_ref()?, self.schedules.as_ref()?);
        let gains = match pair {
            Pair::Motors13 => pitch,
            Pair::Motors24 => roll,
        };
        Some(Recovery::new(
            cfg,
            &self.collective(),
            &self.vehicle,
            gains,
            self.period_s,
        ))
    }

    /// The pair's collective limits (unbounded when the laws set none).
    fn collective(&self) -> CollectiveLimits {
        self.laws.limits.collective.unwrap_or(CollectiveLimits {
            floor_fraction: 0.0,
            ceiling_fraction: f64::INFINITY,
        })
    }

    /// The law of a PID configuration starts as backstepping until the spin engages the PID.
    fn first_law(&self) -> (LawKind, bool) {
        let handover = self.cfg.law == LawKind::Pid && self.cfg.pid_engage_spin_rad_s > 0.0;
        let first = if handover {
            LawKind::Backstepping
        } else {
            self.cfg.law
        };
        (first, handover)
    }

    /// One step of birotor flight: the next phase (still `Emergency`, or `Landed`/`Terminated`)
    /// and the command. Pushes every event but the change of mode.
    fn emergency(
        &mut self,
        mut e: Box<Emergency>,
        time_us: u64,
        state: &State,
        measured: Option<&State>,
        ev: &mut Events,
    ) -> (Phase, Command) {
        if measured.is_some_and(|m| m.tilt() > self.cfg.terminate_tilt_deg.to_radians()) {
            ev.push(Event::Terminated(Termination::Tilt));
            return (Phase::Terminated, Command::OFF);
        }
        if let (Some(cfg), Some(m)) = (&self.cfg.safety, measured) {
            let g = self.vehicle.gravity_m_s2;
            let monitor = e
                .safety
                .get_or_insert_with(|| SafetyMonitor::new(cfg, &m.position, g));
            let obs = Observation {
                position: m.position,
                velocity: m.velocity,
                spin: m.body_rates.z.abs(),
                law_flying: matches!(e.stage, Stage::Law { .. } | Stage::Primary { .. }),
                reference: self.reference,
            };
            if let Some((rung, reason)) = monitor.check(&obs, self.period_s) {
                ev.push(Event::Fallback { rung, reason });
                match rung {
                    Rung::Plan => {}
                    Rung::Cut => {
                        ev.push(Event::Terminated(Termination::Safety(reason)));
                        return (Phase::Terminated, Command::OFF);
                    }
                    Rung::Replan => match &mut e.stage {
                        Stage::Law { plan, .. } | Stage::Primary { plan, .. } => *plan = None,
                        Stage::Recovering(_) | Stage::Descent { .. } => {}
                    },
                    Rung::Descent => {
                        let speed = monitor.config().descent_speed_m_s;
                        let fresh = self.recovery(e.pair);
                        let mut recovery = match (&e.stage, fresh) {
                            (Stage::Recovering(r), _) | (Stage::Primary { recovery: r, .. }, _) => {
                                r.clone()
                            }
                            (_, Some(r)) => r,
                            (_, None) => {
                                ev.push(Event::Terminated(Termination::Safety(reason)));
                                return (Phase::Terminated, Command::OFF);
                            }
                        };
                        recovery.set_descent_speed(speed);
                        e.stage = Stage::Descent {
                            recovery,
                            progress: None,
                        };
                    }
                }
            }
        }
        let cmd = match &mut e.stage {
            Stage::Recovering(rec) => {
                let out = rec.step(state);
                self.reference = None;
                if out.ready && rec.flies_landing() {
                    ev.push(Event::Recovered {
                        tilt_rad: state.tilt(),
                        spin_rad_s: state.body_rates.z,
                    });
                    e.stage = Stage::Primary {
                        recovery: rec.clone(),
                        plan: None,
                    };
                } else if out.ready {
                    let (first, handover) = self.first_law();
                    let mut law = Law::new(first, &self.laws, &self.vehicle, e.pair, self.period_s);
                    // Bumpless: the law's desired angle starts where the vehicle is.
                    // (the controllable angle: the pair frame's pitch)
                    let inner = law.attitude_loop();
                    let st = inner.frame().state_in(state);
                    let euler = st.euler();
                    let rates = euler_rates(&euler, &st.body_rates);
                    inner.filter_mut().start_at(euler.y, rates.y);
                    ev.push(Event::Recovered {
                        tilt_rad: state.tilt(),
                        spin_rad_s: state.body_rates.z,
                    });
                    e.stage = Stage::Law {
                        law,
                        handover,
                        plan: None,
                    };
                }
                Command::flying(&out.speeds)
            }
            Stage::Descent { recovery, progress } => {
                let out = recovery.step(state);
                self.reference = None;
                let td = &self.cfg.touchdown;
                // Only near the ground: a descent stalled in the air is not a touchdown.
                let near = |m: &State| {
                    self.cfg.ground_z_m - m.position.z <= self.cfg.landing.approach_height_m
                };
                if measured.is_some_and(|m| near(m) && touched_down(td, progress, time_us, m)) {
                    ev.push(Event::Touchdown);
                    return (Phase::Landed, Command::OFF);
                }
                Command::flying(&out.speeds)
            }
            Stage::Primary { recovery, plan } => {
                let Some(r) = self.follow(plan, time_us, state, measured, ev) else {
                    return (Phase::Landed, Command::OFF);
                };
                let out = recovery.track(state, &r);
                self.reference = Some(r.position);
                Command::flying(&out.speeds)
            }
            Stage::Law {
                law,
                handover,
                plan,
            } => {
                let Some(r) = self.follow(plan, time_us, state, measured, ev) else {
                    return (Phase::Landed, Command::OFF);
                };
                if *handover && state.body_rates.z.abs() >= self.cfg.pid_engage_spin_rad_s {
                    *handover = false;
                    let mut pid = Law::new(
                        LawKind::Pid,
                        &self.laws,
                        &self.vehicle,
                        e.pair,
                        self.period_s,
                    );
                    // Bumpless: the PID's θd filter starts where the hand-over law's is.
                    if let Some((y, dy)) = law.attitude_loop().filter().state() {
                        pid.attitude_loop().filter_mut().start_at(y, dy);
                    }
                    *law = pid;
                    ev.push(Event::Engaged(LawKind::Pid));
                }
                let out = law.step(state, &r);
                self.reference = Some(r.position);
                Command {
                    speeds: out.speeds,
                    armed: true,
                    send: true,
                    saturated: out.saturated,
                }
            }
        };
        (Phase::Emergency(e), cmd)
    }

    /// The landing plan's reference for this step (the plan made now if there is none yet), or
    /// None once its final descent has touched down (LANDED).
    fn follow(
        &mut self,
        plan: &mut Option<LandingPlan>,
        time_us: u64,
        state: &State,
        measured: Option<&State>,
        ev: &mut Events,
    ) -> Option<Reference> {
        let plan = plan.get_or_insert_with(|| {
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
            return None;
        }
        Some(r)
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
            Phase::Nominal | Phase::Degraded(_) if self.cfg.nominal == NominalRole::Fly => {
                let e = self.quad.effectiveness();
                let q = invert_quad_effective(&self.vehicle, u, &Vector3::zeros(), &e);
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

    // The operator's entry points (issue 11): commands and parameters from a ground station.

    /// Land now, at the current position. In NOMINAL as a quadrotor: the target descends from
    /// where the vehicle is at `landing.descent_speed_m_s` and on below the ground, and the
    /// touchdown rule ends it (LANDED, motors off). In EMERGENCY the landing is re-planned from
    /// the next state. Anywhere else there is nothing to land; in the monitor role an autopilot
    /// flies NOMINAL, and lands it.
    pub fn land_now(&mut self) -> LandNow {
        match &mut self.phase {
            Phase::Nominal if self.cfg.nominal == NominalRole::Monitor => LandNow::Monitoring,
            Phase::Nominal | Phase::Degraded(_) => {
                if self.quad_landing.is_none() {
                    self.quad_landing = Some(QuadLanding::default());
                }
                LandNow::Quad
            }
            Phase::Emergency(e) => {
                // A plan being flown is made again; recovery and the monitor's descent already
                // end in a landing.
                if let Stage::Law { plan, .. } | Stage::Primary { plan, .. } = &mut e.stage {
                    *plan = None;
                }
                LandNow::Replanned
            }
            _ => LandNow::NotFlying,
        }
    }

    /// Whether an operator's landing is under way in NOMINAL.
    pub fn quad_landing(&self) -> bool {
        self.quad_landing.is_some() && matches!(self.mode(), Mode::Nominal | Mode::Degraded)
    }

    /// DEGRADED: the damaged motor and its estimated effectiveness k̂.
    pub fn effectiveness(&self) -> Option<(Motor, f64)> {
        match &self.phase {
            Phase::Degraded(g) => Some((g.motor, g.estimate.k())),
            _ => None,
        }
    }

    /// One NOMINAL step of the operator's landing, if there is one: moves the target; true once
    /// touched down (then LANDED, with its events).
    fn quad_landing_step(
        &mut self,
        time_us: u64,
        state: &State,
        measured: Option<&State>,
        ev: &mut Events,
    ) -> bool {
        let Some(l) = self.quad_landing.as_mut() else {
            return false;
        };
        let (t0, from) = *l.start.get_or_insert((time_us, state.position));
        let t = time_us.saturating_sub(t0) as f64 * 1e-6;
        // NED: down is +z. The target goes on below the ground, as the emergency plan's ramp
        // does, so that the vehicle settles on the ground rather than hovering over it.
        let z = from.z + self.cfg.landing.descent_speed_m_s * t;
        let yaw = self.target.map(|t| t.yaw).unwrap_or(0.0);
        self.target = Some(QuadTarget {
            position: Vector3::new(from.x, from.y, z),
            yaw,
        });
        let below = z >= self.cfg.ground_z_m;
        let td = &self.cfg.touchdown;
        if below && measured.is_some_and(|m| touched_down(td, &mut l.progress, time_us, m)) {
            self.quad_landing = None;
            ev.push(Event::Touchdown);
            self.enter(Phase::Landed, ev);
            return true;
        }
        false
    }

    /// Cut every motor now, on the operator's word (MAV_CMD_DO_FLIGHTTERMINATION): TERMINATED.
    pub fn terminate_by_operator(&mut self) -> Events {
        let mut ev = Events::default();
        self.last = Command::OFF;
        self.quad_landing = None;
        self.enter(Phase::Terminated, &mut ev);
        checked(ev)
    }

    /// A rehearsed failure (MAV_CMD_INJECT_FAILURE to this component): in NOMINAL, act as if
    /// `motor` had been detected failed at the last step's time (its opposite off, birotor flight
    /// to a landing); the motor itself is only commanded, never touched. None elsewhere.
    pub fn rehearse_failure(&mut self, motor: Motor) -> Option<Events> {
        if self.mode() != Mode::Nominal {
            return None;
        }
        let mut ev = Events::default();
        let d = Detection {
            motor,
            cause: Cause::Flag,
            time_us: self.last_time_us.unwrap_or(0),
        };
        self.quad_landing = None;
        self.on_failure(d, &mut ev);
        Some(checked(ev))
    }

    /// New gains, law and limits (parameters): refused (false) in EMERGENCY, where the flying
    /// law and its plan stay as they are; otherwise the next failure flies them.
    pub fn retune(&mut self, cfg: SupervisorConfig, laws: LawsConfig) -> bool {
        if self.mode() == Mode::Emergency && !cfg.retune_in_emergency {
            return false;
        }
        self.cfg = cfg;
        self.laws = laws;
        self.retune_flight();
        true
    }

    /// A birotor flight in progress takes the new gains (`retune_in_emergency`): the flying law
    /// is made again with them, of the configured kind (or still backstepping while a PID
    /// configuration spins up), its θd filter started where the old one's is; the primary-axis
    /// landing takes the new tracking gains. The plan stays: landing limits shape the next one.
    fn retune_flight(&mut self) {
        let (first, handover) = self.first_law();
        let spin = self.flown.map_or(0.0, |s| s.body_rates.z.abs());
        let Self {
            phase,
            cfg,
            laws,
            vehicle,
            period_s,
            ..
        } = self;
        let Phase::Emergency(e) = phase else {
            return;
        };
        match &mut e.stage {
            Stage::Law {
                law,
                handover: spinning_up,
                ..
            } => {
                let (kind, still) = if handover && spin >= cfg.pid_engage_spin_rad_s {
                    (LawKind::Pid, false)
                } else {
                    (first, handover)
                };
                let mut new = Law::new(kind, laws, vehicle, e.pair, *period_s);
                if let Some((y, dy)) = law.attitude_loop().filter().state() {
                    new.attitude_loop().filter_mut().start_at(y, dy);
                }
                *law = new;
                *spinning_up = still;
            }
            Stage::Recovering(recovery)
            | Stage::Primary { recovery, .. }
            | Stage::Descent { recovery, .. } => {
                if let Some(t) = cfg.recovery.and_then(|r| r.landing) {
                    recovery.set_landing_gains(t);
                }
            }
        }
    }

    /// The section the supervisor flies by, and the gains (what `retune` last gave it).
    pub fn config(&self) -> &SupervisorConfig {
        &self.cfg
    }
    pub fn laws(&self) -> &LawsConfig {
        &self.laws
    }

    /// New detector thresholds: only on the ground (WAITING, LANDED, TERMINATED), since a new
    /// detector starts its persistences and telemetry watch afresh.
    pub fn retune_detector(&mut self, detector: &DetectorConfig) -> bool {
        if !matches!(self.mode(), Mode::Waiting | Mode::Landed | Mode::Terminated) {
            return false;
        }
        self.detector = Detector::new(detector, &self.vehicle);
        self.partial = detector.partial;
        self.telemetry = self.detector.telemetry();
        true
    }
}

/// What `Supervisor::land_now` did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LandNow {
    /// NOMINAL: a quadrotor descent at the current position.
    Quad,
    /// EMERGENCY: the landing plan is made again from the next state.
    Replanned,
    /// Waiting, landed or terminated: nothing to do.
    NotFlying,
    /// NOMINAL in the monitor role: the autopilot flies, and lands, the vehicle.
    Monitoring,
}

/// The operator's quadrotor landing: where and when it started (the first step after the
/// command), and the touchdown rule's progress.
#[derive(Debug, Clone, Copy, Default)]
struct QuadLanding {
    start: Option<(u64, Vector3<f64>)>,
    progress: Option<(f64, u64)>,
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
