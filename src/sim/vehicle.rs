//! The simulated vehicle behind `birotor sitl`: the plant stepped one control period at a time
//! under a held command, scheduled and injected failures, the ESC model, touchdown. No I/O.
use super::scenario::{Initial, Rates};
use crate::config::{non_negative, ConfigError, KeyError, Validate};
use crate::flight::plant::{MotorHealth, Plant};
use crate::flight::state::State;
use crate::flight::vehicle::Vehicle;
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
    pub failed_motors: Vec<u8>,
    #[serde(default)]
    pub failures: Vec<ScheduledFailure>,
    pub vehicle: Vehicle,
    /// Realistic plant effects (`birotor sitl --plant config/realistic.toml`, or a `[plant]`
    /// table here); none: the ideal plant.
    #[serde(default)]
    pub plant: Option<PlantModel>,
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
}

impl FailureKind {
    pub fn health(self) -> MotorHealth {
        match self {
            FailureKind::Off => MotorHealth::Off,
            FailureKind::Prop => MotorHealth::PropLost,
            FailureKind::Ok => MotorHealth::Ok,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            FailureKind::Off => "off",
            FailureKind::Prop => "propeller lost",
            FailureKind::Ok => "ok",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledFailure {
    pub t_s: f64,
    pub motor: u8,
    pub kind: FailureKind,
}

impl Validate for SitlScenario {
    fn validate(&self) -> Result<(), KeyError> {
        self.rates.validate().map_err(|e| e.within("rates"))?;
        self.initial.validate().map_err(|e| e.within("initial"))?;
        crate::config::positive("telemetry.gcs_state_hz", self.telemetry.gcs_state_hz)?;
        crate::config::positive("telemetry.gcs_esc_hz", self.telemetry.gcs_esc_hz)?;
        crate::config::positive("telemetry.esc_info_hz", self.telemetry.esc_info_hz)?;
        if self.failed_motors.iter().any(|m| !(1..=4).contains(m)) {
            return Err(KeyError::new("failed_motors", "motors are numbered 1-4"));
        }
        for (i, f) in self.failures.iter().enumerate() {
            non_negative(&format!("failures[{i}].t_s"), f.t_s)?;
            if !(1..=4).contains(&f.motor) {
                return Err(KeyError::new(
                    format!("failures[{i}].motor"),
                    "motors are numbered 1-4",
                ));
            }
        }
        if let Some(p) = &self.plant {
            p.validate().map_err(|e| e.within("plant"))?;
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
        motor: u8,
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

/// Up to 8 events per call, without allocating.
#[derive(Debug, Clone, Default)]
pub struct VehicleEvents {
    items: [Option<VehicleEvent>; 8],
    len: usize,
}

impl VehicleEvents {
    fn push(&mut self, e: VehicleEvent) {
        if self.len < self.items.len() {
            self.items[self.len] = Some(e);
            self.len += 1;
        }
    }
    pub fn iter(&self) -> impl Iterator<Item = &VehicleEvent> {
        self.items[..self.len].iter().flatten()
    }
}

pub const FAILURE_UNIT_SYSTEM_MOTOR: f32 = 101.0;
pub const FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: f32 = 105.0;

pub struct SimVehicle {
    plant: Plant,
    t_us: u64,
    period_us: u64,
    ratio: usize,
    dt_plant: f64,
    schedule: Vec<ScheduledFailure>,
    next: usize,
    /// The state stream is cut (FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL).
    pub signal_cut: bool,
    was_on_ground: bool,
    /// ESC_INFO must go out now (a flag changed).
    pub flags_changed: bool,
    /// Realistic effects: the estimate sent instead of the truth, wind, ESC noise.
    estimator: Option<Estimator>,
    measured: State,
    wind: Option<Wind>,
    esc_noise: Option<(crate::sim::esc::EscModel, Rng)>,
    esc_reading: Option<EscReading>,
}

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
            plant.set_health(usize::from(m - 1), MotorHealth::Off);
        }
        let mut schedule = s.failures.clone();
        schedule.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        let was_on_ground = plant.on_ground();
        let seed = pm.seed;
        let measured = *plant.state();
        Self {
            estimator: pm
                .estimate
                .map(|m| Estimator::new(m, s.rates.plant_period_s(), seed)),
            measured,
            wind: pm.wind.map(|w| Wind::new(w, seed.wrapping_add(1))),
            esc_noise: pm.esc.map(|m| (m, Rng::new(seed.wrapping_add(2)))),
            esc_reading: None,
            plant,
            t_us: 0,
            period_us: 1_000_000 / u64::from(s.rates.control_hz),
            ratio: s.rates.ratio(),
            dt_plant: s.rates.plant_period_s(),
            schedule,
            next: 0,
            signal_cut: false,
            was_on_ground,
            flags_changed: true,
        }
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
            self.plant.step(command, self.dt_plant);
            if let Some(e) = self.estimator.as_mut() {
                e.record(self.plant.state());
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
            let mut r = self.exact_esc();
            if let Some((m, rng)) = self.esc_noise.as_mut() {
                for i in 0..4 {
                    r.speed_rad_s[i] =
                        (r.speed_rad_s[i] + m.rpm_noise_rad_s * rng.normal()).max(0.0);
                    r.current_a[i] = (r.current_a[i] + m.current_noise_a * rng.normal()).max(0.0);
                }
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

    fn set(&mut self, motor: u8, kind: FailureKind, ev: &mut VehicleEvents) {
        self.plant.set_health(usize::from(motor - 1), kind.health());
        self.flags_changed = true;
        ev.push(VehicleEvent::Failure {
            motor,
            kind,
            t_us: self.t_us,
        });
    }

    /// MAV_CMD_INJECT_FAILURE's parameters (SPEC §8). Instance 0 is every motor; NaN uses the
    /// bitmask in param4.
    pub fn inject(
        &mut self,
        unit: f32,
        kind: f32,
        instance: f32,
        mask: f32,
    ) -> Result<VehicleEvents, Denied> {
        let mut ev = VehicleEvents::default();
        if unit == FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL {
            match kind {
                1.0 => self.signal_cut = true,
                0.0 => self.signal_cut = false,
                _ => return Err(Denied::Type),
            }
            return Ok(ev);
        }
        if unit != FAILURE_UNIT_SYSTEM_MOTOR {
            return Err(Denied::Unit);
        }
        let kind = match kind {
            0.0 => FailureKind::Ok,
            1.0 => FailureKind::Off,
            4.0 => FailureKind::Prop,
            _ => return Err(Denied::Type),
        };
        let motors: u8 = if instance.is_nan() {
            if !(mask.is_finite() && (1.0..16.0).contains(&mask) && mask.fract() == 0.0) {
                return Err(Denied::Instance);
            }
            mask as u8
        } else if instance == 0.0 {
            0b1111
        } else if (1.0..=4.0).contains(&instance) && instance.fract() == 0.0 {
            1 << (instance as u8 - 1)
        } else {
            return Err(Denied::Instance);
        };
        for m in 0..4u8 {
            if motors & (1 << m) != 0 {
                self.set(m + 1, kind, &mut ev);
            }
        }
        Ok(ev)
    }

    /// ESC telemetry now (with the realistic plant's noise).
    pub fn esc(&self) -> EscReading {
        self.esc_reading.unwrap_or_else(|| self.exact_esc())
    }

    fn exact_esc(&self) -> EscReading {
        let h = self.plant.health();
        let v = self.plant.vehicle().esc.voltage_v;
        let generic = crate::link::dialect::EscFailureFlags::ESC_FAILURE_GENERIC.bits();
        EscReading {
            speed_rad_s: *self.plant.rotor_speeds(),
            voltage_v: [v; 4],
            current_a: [0, 1, 2, 3].map(|i| self.plant.motor_current_a(i)),
            failure_flags: [0, 1, 2, 3].map(|i| if h[i] == MotorHealth::Off { generic } else { 0 }),
            online: [0, 1, 2, 3].map(|i| h[i] != MotorHealth::Off),
        }
    }
}

/// What the four ESCs report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EscReading {
    pub speed_rad_s: [f64; 4],
    pub voltage_v: [f64; 4],
    pub current_a: [f64; 4],
    pub failure_flags: [u16; 4],
    pub online: [bool; 4],
}
