//! The simulated vehicle behind `birotor sitl`: the plant stepped one control period at a time
//! under a held command, scheduled and injected failures, the ESC model, touchdown. No I/O.
use super::scenario::{Initial, Rates};
use crate::config::{ConfigError, KeyError, Validate};
use crate::flight::motor::Motor;
use crate::flight::plant::{MotorHealth, Plant};
use crate::flight::quad::{QuadController, QuadGains, QuadTarget};
use crate::flight::queue::Queue;
use crate::flight::state::State;
use crate::flight::vehicle::Vehicle;
use crate::sim::esc::{EscModel, EscReading};
use crate::sim::estimate::Estimator;
use crate::sim::plant_model::PlantModel;
use crate::sim::rng::Rng;
use crate::sim::wind::Wind;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SitlScenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub links: SitlLinks,
    pub rates: Rates,
    pub telemetry: Telemetry,
    #[serde(default = "yes")]
    pub ground: bool,
    pub initial: Initial,
    /// Motors already failed (stopped) at t = 0.
    #[serde(default)]
    pub failed_motors: Vec<Motor>,
    #[serde(default, deserialize_with = "scheduled_failures")]
    pub failures: Vec<ScheduledFailure>,
    /// What the vehicle does on its own when the controller's commands stop.
    pub failsafe: Failsafe,
    pub vehicle: Vehicle,
    /// MAVLink 2 signing policy, used with `--signing-key`.
    #[serde(default)]
    pub signing: crate::link::SigningConfig,
    /// Realistic plant effects (`birotor sitl --plant config/realistic.toml`, or a `[plant]`
    /// table here); none: the ideal plant.
    #[serde(default)]
    pub plant: Option<PlantModel>,
    /// The autopilot `birotor sitl --autopilot` flies with (`sim::autopilot`).
    #[serde(default)]
    pub autopilot: Option<crate::sim::autopilot::AutopilotConfig>,
}

/// The actuator-timeout failsafe of a real autopilot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Failsafe {
    /// No actuator command for this long (vehicle time; wall time while lockstep waits).
    pub actuator_timeout_s: f64,
    pub action: FailsafeAction,
    /// `land`: straight down at this speed at the position where it began...
    pub descent_speed_m_s: f64,
    /// ...flown by this quadrotor controller; motors off on the ground or past the tilt limit.
    pub max_tilt_deg: f64,
    pub quad: QuadGains,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeAction {
    /// All motors off at once.
    Off,
    /// Descend and land as a quadrotor (as PX4's and ArduPilot's failsafes do).
    Land,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SitlLinks {
    pub link: String,
    pub gcs: String,
}

/// Ground-station telemetry rates, in vehicle time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Telemetry {
    pub gcs_state_hz: f64,
    pub gcs_esc_hz: f64,
    pub esc_info_hz: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// The motor stops (FAILURE_TYPE_OFF).
    Off,
    /// The propeller is lost (FAILURE_TYPE_WRONG): the motor spins, no thrust.
    Prop,
    /// Cleared (FAILURE_TYPE_OK).
    Ok,
    /// A damaged propeller (FAILURE_TYPE_SLOW): it keeps the vehicle's partial fraction of its
    /// thrust (`SimVehicle::set_partial_fraction`, the SITL's SIM_PARTIAL_K), issue 10.
    Partial,
}

impl FailureKind {
    pub fn health(self) -> MotorHealth {
        match self {
            FailureKind::Off => MotorHealth::Off,
            FailureKind::Prop => MotorHealth::PropLost,
            FailureKind::Ok | FailureKind::Partial => MotorHealth::Ok,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            FailureKind::Off => "off",
            FailureKind::Prop => "propeller lost",
            FailureKind::Ok => "ok",
            FailureKind::Partial => "propeller damaged",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledFailure {
    pub t_s: f64,
    pub motor: Motor,
    pub kind: FailureKind,
}

/// `failures` as written, so that a bad motor number is reported with its index.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WrittenFailure {
    t_s: f64,
    motor: u8,
    kind: FailureKind,
}

fn scheduled_failures<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Vec<ScheduledFailure>, D::Error> {
    Vec::<WrittenFailure>::deserialize(d)?
        .into_iter()
        .enumerate()
        .map(|(i, w)| {
            let motor = Motor::new(w.motor)
                .map_err(|e| serde::de::Error::custom(format!("`failures[{i}].motor` {e}")))?;
            Ok(ScheduledFailure {
                t_s: w.t_s,
                motor,
                kind: w.kind,
            })
        })
        .collect()
}

impl Validate for SitlScenario {
    fn validate(&self) -> Result<(), KeyError> {
        self.rates.validate().map_err(|e| e.within("rates"))?;
        self.initial.validate().map_err(|e| e.within("initial"))?;
        crate::config::frequency("telemetry.gcs_state_hz", self.telemetry.gcs_state_hz)?;
        crate::config::frequency("telemetry.gcs_esc_hz", self.telemetry.gcs_esc_hz)?;
        crate::config::frequency("telemetry.esc_info_hz", self.telemetry.esc_info_hz)?;
        for (i, f) in self.failures.iter().enumerate() {
            crate::config::duration(&format!("failures[{i}].t_s"), f.t_s)?;
        }
        let f = &self.failsafe;
        crate::config::positive("failsafe.actuator_timeout_s", f.actuator_timeout_s)?;
        if f.actuator_timeout_s > 60.0 {
            return Err(KeyError::new(
                "failsafe.actuator_timeout_s",
                "must be at most 60 s",
            ));
        }
        crate::config::positive("failsafe.descent_speed_m_s", f.descent_speed_m_s)?;
        crate::config::positive("failsafe.max_tilt_deg", f.max_tilt_deg)?;
        f.quad.validate().map_err(|e| e.within("failsafe.quad"))?;
        self.signing.validate().map_err(|e| e.within("signing"))?;
        if let Some(p) = &self.plant {
            p.validate().map_err(|e| e.within("plant"))?;
        }
        if let Some(a) = &self.autopilot {
            a.validate().map_err(|e| e.within("autopilot"))?;
        }
        self.vehicle.validate().map_err(|e| e.within("vehicle"))
    }
}

impl SitlScenario {
    pub fn load(path: &Path, sets: &[String]) -> Result<Self, ConfigError> {
        crate::config::load_with(path, sets)
    }
}

/// What happened during a period, for the shell to report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VehicleEvent {
    Failure {
        motor: Motor,
        kind: FailureKind,
        t_us: u64,
    },
    Touchdown {
        t_us: u64,
        vertical_speed: f64,
        north: f64,
        east: f64,
    },
}

/// An injection the vehicle does not model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Denied {
    Unit,
    Type,
    Instance,
}

/// A failure injection (MAV_CMD_INJECT_FAILURE, as `link::convert::injection` decodes it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Injection {
    /// Cut (true) or restore (false) the state stream.
    Signal { cut: bool },
    /// Put every motor whose flag is set (by index) into `kind`.
    Motors {
        motors: [bool; 4],
        kind: FailureKind,
    },
}

/// Up to 8 events per call, without allocating. A scenario may schedule more failures at one
/// instant than fit: they all take effect, and the shell logs `dropped()`.
pub type VehicleEvents = Queue<VehicleEvent, 8>;

pub struct SimVehicle {
    plant: Plant,
    t_us: u64,
    period_us: u64,
    ratio: usize,
    dt_plant: f64,
    schedule: Vec<ScheduledFailure>,
    next: usize,
    /// Scheduled failures taken out while a ground station has the schedule off.
    held: Vec<ScheduledFailure>,
    /// The state stream is cut (FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL).
    pub signal_cut: bool,
    was_on_ground: bool,
    /// ESC_INFO must go out now (a flag changed).
    pub flags_changed: bool,
    failsafe: Failsafe,
    /// The failsafe's own controller and where it lands, once it has begun.
    landing: Option<(QuadController, QuadTarget)>,
    /// The failsafe gave up (on the ground, or tilted past its limit): motors off.
    disarmed: bool,
    /// Realistic effects: the estimate sent instead of the truth, wind, ESC noise.
    estimator: Option<Estimator>,
    measured: State,
    wind: Option<Wind>,
    esc_noise: Option<(EscModel, Rng)>,
    esc_reading: Option<EscReading>,
    /// The IMU samples the vehicle sends (HIGHRES_IMU), when the plant has one.
    imu: Option<crate::sim::imu::Imu>,
    /// What a propeller damaged by `FailureKind::Partial` keeps of its thrust.
    partial_fraction: f64,
}

/// A damaged propeller keeps this much of its thrust unless told otherwise (SIM_PARTIAL_K): the
/// middle of config/campaign-partial.toml's 30-50 %.
pub const DEFAULT_PARTIAL_FRACTION: f64 = 0.4;

impl SimVehicle {
    pub fn new(s: &SitlScenario) -> Self {
        let pm = s.plant.clone().unwrap_or_default();
        let truth = match pm.mismatch {
            Some(f) => f.apply(&s.vehicle),
            None => s.vehicle.clone(),
        };
        let mut plant = Plant::new(truth.clone(), s.initial.state(), s.ground);
        if let Some(d) = pm.motor {
            plant.set_motor_dynamics(Some(d));
            if !plant.on_ground() {
                // Start airborne at the hover speed, not from rest.
                let w = (truth.weight_n() / (4.0 * truth.thrust_coefficient_n_s2)).sqrt();
                plant.set_rotor_speeds([w; 4]);
            }
        }
        for &m in &s.failed_motors {
            plant.set_health(m.index(), MotorHealth::Off);
        }
        let mut schedule = s.failures.clone();
        schedule.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        let was_on_ground = plant.on_ground();
        let seed = pm.seed;
        let measured = *plant.state();
        Self {
            partial_fraction: DEFAULT_PARTIAL_FRACTION,
            estimator: pm
                .estimate
                .map(|m| Estimator::new(m, s.rates.plant_period_s(), seed)),
            measured,
            wind: pm.wind.map(|w| Wind::new(w, seed.wrapping_add(1))),
            esc_noise: pm.esc.map(|m| (m, Rng::new(seed.wrapping_add(2)))),
            esc_reading: None,
            imu: pm.imu.map(|m| {
                crate::sim::imu::Imu::new(m, s.rates.plant_period_s(), seed.wrapping_add(3))
            }),
            plant,
            t_us: 0,
            period_us: 1_000_000 / u64::from(s.rates.control_hz),
            ratio: s.rates.ratio(),
            dt_plant: s.rates.plant_period_s(),
            schedule,
            next: 0,
            held: Vec::new(),
            signal_cut: false,
            was_on_ground,
            flags_changed: true,
            failsafe: s.failsafe.clone(),
            landing: None,
            disarmed: false,
        }
    }

    pub fn failsafe_config(&self) -> &Failsafe {
        &self.failsafe
    }

    /// Whether the failsafe is flying the vehicle.
    pub fn in_failsafe(&self) -> bool {
        self.landing.is_some() || self.disarmed
    }

    /// The command the failsafe applies this period (call once per period while it is active).
    pub fn failsafe_command(&mut self) -> [f64; 4] {
        let state = *self.plant.state();
        let too_tilted = state.tilt() > self.failsafe.max_tilt_deg.to_radians();
        if self.failsafe.action == FailsafeAction::Off
            || self.disarmed
            || too_tilted
            || (self.landing.is_some() && self.plant.on_ground())
        {
            self.disarmed = true;
            self.landing = None;
            return [0.0; 4];
        }
        let (quad, target) = self.landing.get_or_insert_with(|| {
            let mut gains = self.failsafe.quad.clone();
            gains.max_speed_m_s = self.failsafe.descent_speed_m_s;
            let quad =
                QuadController::new(&gains, self.plant.vehicle(), self.period_us as f64 * 1e-6);
            // Straight down: 1 m below the ground, so it keeps descending until contact.
            let mut position = state.position;
            position.z = 1.0;
            let yaw = state.euler().z;
            (quad, QuadTarget { position, yaw })
        });
        quad.step(&state, target).speeds
    }

    /// The controller's commands are back: the failsafe ends (unless it has disarmed).
    pub fn end_failsafe(&mut self) {
        self.landing = None;
    }

    pub fn failsafe_disarmed(&self) -> bool {
        self.disarmed
    }

    pub fn time_us(&self) -> u64 {
        self.t_us
    }
    pub fn period_us(&self) -> u64 {
        self.period_us
    }
    pub fn state(&self) -> &State {
        self.plant.state()
    }
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
    /// The state the controller is sent: the truth, or the realistic plant's estimate of it.
    pub fn measured(&self) -> &State {
        &self.measured
    }

    /// Apply `command` (rad/s) over one control period; scheduled failures due now take effect
    /// first.
    pub fn advance(&mut self, command: &[f64; 4]) -> VehicleEvents {
        let mut ev = VehicleEvents::default();
        while let Some(f) = self.schedule.get(self.next) {
            if (f.t_s * 1e6) as u64 > self.t_us {
                break;
            }
            let f = *f;
            self.next += 1;
            self.set(f.motor, f.kind, &mut ev);
        }
        for j in 0..self.ratio {
            if let Some(w) = self.wind.as_mut() {
                self.plant
                    .set_wind(w.at(self.t_us as f64 * 1e-6 + j as f64 * self.dt_plant));
            }
            let before = *self.plant.state();
            self.plant.step(command, self.dt_plant);
            if let Some(e) = self.estimator.as_mut() {
                e.record(self.plant.state());
            }
            if let Some(m) = self.imu.as_mut() {
                let t = self.t_us + ((j + 1) as f64 * self.dt_plant * 1e6).round() as u64;
                m.record(t, &before, self.plant.state(), self.dt_plant);
            }
        }
        self.t_us += self.period_us;
        let dt = self.period_us as f64 * 1e-6;
        self.measured = match self.estimator.as_mut() {
            Some(e) => e.measure(self.plant.state(), dt),
            None => *self.plant.state(),
        };
        self.esc_reading = None;
        if self.esc_noise.is_some() {
            let mut r = EscReading::of(&self.plant);
            if let Some((m, rng)) = self.esc_noise.as_mut() {
                m.add_noise(&mut r, rng);
            }
            self.esc_reading = Some(r);
        }
        let on = self.plant.on_ground();
        if on && !self.was_on_ground {
            let p = self.plant.state().position;
            ev.push(VehicleEvent::Touchdown {
                t_us: self.t_us,
                vertical_speed: self.plant.touchdown_speed().unwrap_or(0.0),
                north: p.x,
                east: p.y,
            });
        }
        self.was_on_ground = on;
        ev
    }

    fn set(&mut self, motor: Motor, kind: FailureKind, ev: &mut VehicleEvents) {
        self.plant.set_health(motor.index(), kind.health());
        let k = match kind {
            FailureKind::Partial => self.partial_fraction,
            _ => 1.0,
        };
        self.plant.set_thrust_fraction(motor.index(), k);
        self.flags_changed = true;
        ev.push(VehicleEvent::Failure {
            motor,
            kind,
            t_us: self.t_us,
        });
    }

    /// Apply an injected failure (SPEC §8).
    pub fn inject(&mut self, injection: Injection) -> VehicleEvents {
        let mut ev = VehicleEvents::default();
        match injection {
            Injection::Signal { cut } => self.signal_cut = cut,
            Injection::Motors { motors, kind } => {
                for m in Motor::ALL {
                    if motors[m.index()] {
                        self.set(m, kind, &mut ev);
                    }
                }
            }
        }
        ev
    }

    // What a ground station may change while the vehicle flies (the SITL's parameters).

    /// The fraction of its thrust a propeller damaged from now on keeps (FailureKind::Partial),
    /// within [0, 1]; non-finite values are ignored.
    pub fn set_partial_fraction(&mut self, k: f64) {
        if k.is_finite() {
            self.partial_fraction = k.clamp(0.0, 1.0);
        }
    }

    /// Turn the failure schedule off (the failures not yet due are held back) or on again (those
    /// that fell due meanwhile never happen).
    pub fn set_schedule(&mut self, on: bool) {
        if on {
            let now = self.t_us;
            let held = std::mem::take(&mut self.held);
            self.schedule
                .extend(held.into_iter().filter(|f| (f.t_s * 1e6) as u64 > now));
        } else {
            let rest = self.schedule.split_off(self.next);
            self.held.extend(rest);
        }
    }

    /// Replace the wind (None: still air from now on).
    pub fn set_wind(&mut self, model: Option<crate::sim::wind::WindModel>, seed: u64) {
        self.wind = model.map(|w| Wind::new(w, seed.wrapping_add(1)));
        if self.wind.is_none() {
            self.plant.set_wind(nalgebra::Vector3::zeros());
        }
    }

    /// Replace the noise models of the estimate and of the ESC telemetry (the estimate's latency
    /// buffer starts again).
    pub fn set_noise(
        &mut self,
        estimate: Option<crate::sim::estimate::EstimateModel>,
        esc: Option<crate::sim::esc::EscModel>,
        dt_plant: f64,
        seed: u64,
    ) {
        self.estimator = estimate.map(|m| Estimator::new(m, dt_plant, seed));
        self.esc_noise = esc.map(|m| (m, Rng::new(seed.wrapping_add(2))));
    }

    /// The next IMU sample that has arrived by now (none without an IMU).
    pub fn take_imu(&mut self) -> Option<crate::flight::detector::ImuSample> {
        let t = self.t_us;
        self.imu.as_mut().and_then(|m| m.take(t))
    }

    /// ESC telemetry now (with the realistic plant's noise).
    pub fn esc(&self) -> EscReading {
        self.esc_reading
            .unwrap_or_else(|| EscReading::of(&self.plant))
    }
}
