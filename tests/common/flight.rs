//! The supervisor flown over the plant without any network (plant at 1 kHz, supervisor and ESC
//! telemetry at 100 Hz), shared by `tests/supervisor.rs`, `tests/safety_paths.rs` and the
//! `delay_envelope` bench. Optionally the ESC telemetry is made imperfect (`EscNoise`): an
//! independent model of what real ESCs report, not the detector's own.
#![allow(dead_code)] // each user takes what it needs
use birotor::app::daemon_config::DaemonConfig;
use birotor::flight::detector::{EscFlags, EscSample};
use birotor::flight::plant::{MotorHealth, Plant};
use birotor::flight::state::State;
use birotor::flight::supervisor::{Event, Supervisor};
use birotor::sim::delay::DelayLine;
use birotor::sim::esc::EscReading;
use nalgebra::{UnitQuaternion, Vector3};
use std::path::Path;

/// A small deterministic generator (xorshift64*), so that every seed replays exactly.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [-1, 1).
    pub fn symmetric(&mut self) -> f64 {
        2.0 * self.uniform() - 1.0
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// How imperfect the ESC telemetry is.
#[derive(Debug, Clone)]
pub struct EscNoise {
    pub rng: Rng,
    /// Relative rpm noise, 1 σ.
    pub rpm_sigma: f64,
    /// Current noise, 1 σ (A).
    pub current_sigma_a: f64,
    /// Per-motor gain of the current sensor, drawn once in [1 − g, 1 + g].
    pub current_gain: [f64; 4],
    /// Each sample's vehicle time is off by up to this much either way (µs).
    pub jitter_us: u64,
    /// Probability that a sample is lost.
    pub drop: f64,
}

impl EscNoise {
    pub fn new(seed: u64, rpm_sigma: f64, current_sigma_a: f64, gain: f64, jitter_us: u64) -> Self {
        let mut rng = Rng::new(seed);
        let current_gain = [0; 4].map(|_| 1.0 + gain * rng.symmetric());
        Self {
            rng,
            rpm_sigma,
            current_sigma_a,
            current_gain,
            jitter_us,
            drop: 0.05,
        }
    }
}

pub struct Flight {
    pub plant: Plant,
    pub sup: Supervisor,
    pub t_us: u64,
    pub events: Vec<Event>,
    pub fail_at_us: Option<u64>,
    pub detected_us: Option<u64>,
    pub landing: Option<Vector3<f64>>,
    pub max_tilt_after_failure: f64,
    pub min_z_after_failure: f64,
    /// Round-trip transport delay in control periods: the command answering state k acts from
    /// period k + delay.
    pub delay: usize,
    /// Commands on their way to the motors, released `delay` periods after they were sent.
    pub in_flight: DelayLine<u64, [f64; 4]>,
    pub noise: Option<EscNoise>,
    /// Whether ESC_INFO (failure and online bits) is sent at all.
    pub flags: bool,
    /// The last ESC sample's time, so that jittered samples never go backwards.
    last_esc_us: u64,
}

pub fn config(sets: &[&str]) -> DaemonConfig {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    DaemonConfig::load(Path::new("config/daemon.toml"), &sets).expect("daemon.toml")
}

/// The daemon's configuration with the chapter's law flying from the failure on: no recovery and
/// no safety monitor (issue 9), as the README's delay envelope and hand-over figures measure it.
pub fn chapter_law_config(sets: &[&str]) -> DaemonConfig {
    let mut cfg = config(sets);
    cfg.supervisor.recovery = None;
    cfg.supervisor.safety = None;
    cfg
}

pub fn hover_start(altitude: f64, velocity: Vector3<f64>) -> State {
    State {
        position: Vector3::new(0.0, 0.0, -altitude),
        velocity,
        attitude: UnitQuaternion::identity(),
        body_rates: Vector3::zeros(),
    }
}

impl Flight {
    pub fn new(cfg: &DaemonConfig, start: State) -> Self {
        Self {
            plant: Plant::new(cfg.vehicle.clone(), start, true),
            sup: cfg.supervisor(),
            t_us: 0,
            events: Vec::new(),
            fail_at_us: None,
            detected_us: None,
            landing: None,
            max_tilt_after_failure: 0.0,
            min_z_after_failure: f64::INFINITY,
            delay: 0,
            in_flight: DelayLine::default(),
            noise: None,
            flags: true,
            last_esc_us: 0,
        }
    }

    fn esc(&mut self) -> Option<(EscSample, EscFlags)> {
        let exact = EscReading::of(&self.plant);
        let mut s = exact.sample(self.t_us);
        if let Some(n) = self.noise.as_mut() {
            if n.rng.uniform() < n.drop {
                return None;
            }
            let no_load = self.plant.vehicle().esc.no_load_current_a;
            let j = n.jitter_us as f64 * n.rng.symmetric();
            s.time_us = ((self.t_us as f64 + j).max(0.0) as u64).max(self.last_esc_us);
            for i in 0..4 {
                s.speed_rad_s[i] =
                    (s.speed_rad_s[i] * (1.0 + n.rpm_sigma * n.rng.normal())).max(0.0);
                let load = (s.current_a[i] - no_load).max(0.0) * n.current_gain[i];
                let c = no_load + load + n.current_sigma_a * n.rng.normal();
                // An ESC reports current at 10 mA resolution and never below zero.
                s.current_a[i] = (c.max(0.0) * 100.0).round() / 100.0;
            }
        }
        self.last_esc_us = s.time_us;
        Some((s, exact.flags(s.time_us)))
    }

    pub fn tick(&mut self) {
        let mut evs: Vec<Event> = Vec::new();
        if let Some((s, f)) = self.esc() {
            evs.extend(self.sup.on_esc(&s).iter().copied());
            if self.flags {
                evs.extend(self.sup.on_esc_flags(&f).iter().copied());
            }
        }
        let state = *self.plant.state();
        let (cmd, ev) = self.sup.step(self.t_us, &state);
        evs.extend(ev.iter().copied());
        for e in &evs {
            match e {
                Event::Failure { detection, .. } if self.detected_us.is_none() => {
                    self.detected_us = Some(detection.time_us)
                }
                Event::Plan { landing } => self.landing = Some(*landing),
                _ => {}
            }
        }
        self.events.extend(evs);
        if self.fail_at_us.is_some() {
            self.max_tilt_after_failure = self.max_tilt_after_failure.max(state.tilt());
            self.min_z_after_failure = self.min_z_after_failure.min(-state.position.z);
        }
        // Period k's command acts from period k + delay; before the first has arrived, the motors
        // run the first command sent.
        let period = self.t_us / 10_000;
        self.in_flight.push(period + self.delay as u64, cmd.speeds);
        let applied = match self.in_flight.latest_due(period) {
            Some(c) => c,
            None => self.in_flight.front().copied().unwrap_or(cmd.speeds),
        };
        for _ in 0..10 {
            self.plant.step(&applied, 1e-3);
        }
        self.t_us += 10_000;
    }

    pub fn run_until(&mut self, t_s: f64) {
        while (self.t_us as f64) < t_s * 1e6 {
            self.tick();
        }
    }

    pub fn fail(&mut self, motor: usize, how: MotorHealth) {
        self.plant.set_health(motor - 1, how);
        self.fail_at_us = Some(self.t_us);
    }

    /// Landing error against the planned point (m), once landed.
    pub fn miss_m(&self) -> Option<f64> {
        let p = self.plant.state().position;
        self.landing.map(|l| (p - l).xy().norm())
    }
}

/// Hover 5 s, motor 2 off, fly to the ground, with `delay_periods` of round trip, compensated
/// or not.
pub fn delayed_landing(law: &str, delay_periods: usize, compensate: bool) -> Flight {
    let comp = if compensate {
        delay_periods as f64 * 10.0
    } else {
        0.0
    };
    let cfg = chapter_law_config(&[
        &format!("supervisor.law=\"{law}\""),
        &format!("supervisor.delay_compensation_ms={comp}"),
    ]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.delay = delay_periods;
    f.run_until(5.0);
    f.fail(2, MotorHealth::Off);
    f.run_until(60.0);
    f
}
