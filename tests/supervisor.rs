//! The mode logic flown over the plant without any network: nominal hover, failure, detection,
//! birotor flight, landing. Plant at 1 kHz, supervisor and ESC telemetry at 100 Hz.
use birotor::app::daemon_config::DaemonConfig;
use birotor::flight::detector::{EscFlags, EscSample};
use birotor::flight::law::LawKind;
use birotor::flight::plant::{MotorHealth, Plant};
use birotor::flight::state::State;
use birotor::flight::supervisor::{Event, Mode, Supervisor};
use nalgebra::{UnitQuaternion, Vector3};
use std::path::Path;

struct Flight {
    plant: Plant,
    sup: Supervisor,
    t_us: u64,
    events: Vec<Event>,
    fail_at_us: Option<u64>,
    detected_us: Option<u64>,
    landing: Option<Vector3<f64>>,
    max_tilt_after_failure: f64,
    min_z_after_failure: f64,
    /// Round-trip transport delay in control periods: the command answering state k acts from
    /// period k + delay.
    delay: usize,
    in_flight: std::collections::VecDeque<[f64; 4]>,
}

fn config(sets: &[&str]) -> DaemonConfig {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    DaemonConfig::load(Path::new("config/daemon.toml"), &sets).expect("daemon.toml")
}

impl Flight {
    fn new(cfg: &DaemonConfig, start: State) -> Self {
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
            in_flight: std::collections::VecDeque::new(),
        }
    }

    fn esc(&self) -> (EscSample, EscFlags) {
        let h = self.plant.health();
        let s = EscSample {
            time_us: self.t_us,
            speed_rad_s: *self.plant.rotor_speeds(),
            current_a: [0, 1, 2, 3].map(|i| self.plant.motor_current_a(i)),
        };
        let f = EscFlags {
            time_us: self.t_us,
            failure_flags: [0, 1, 2, 3].map(|i| u16::from(h[i] == MotorHealth::Off)),
            online: [0, 1, 2, 3].map(|i| h[i] != MotorHealth::Off),
        };
        (s, f)
    }

    fn tick(&mut self) {
        let (s, f) = self.esc();
        let mut evs: Vec<Event> = self.sup.on_esc(&s).iter().copied().collect();
        evs.extend(self.sup.on_esc_flags(&f).iter().copied());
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
        self.in_flight.push_back(cmd.speeds);
        let applied = if self.in_flight.len() > self.delay {
            self.in_flight.pop_front().unwrap_or(cmd.speeds)
        } else {
            self.in_flight[0]
        };
        for _ in 0..10 {
            self.plant.step(&applied, 1e-3);
        }
        self.t_us += 10_000;
    }

    fn run_until(&mut self, t_s: f64) {
        while (self.t_us as f64) < t_s * 1e6 {
            self.tick();
        }
    }

    fn fail(&mut self, motor: usize, how: MotorHealth) {
        self.plant.set_health(motor - 1, how);
        self.fail_at_us = Some(self.t_us);
    }
}

fn hover_start(altitude: f64, velocity: Vector3<f64>) -> State {
    State {
        position: Vector3::new(0.0, 0.0, -altitude),
        velocity,
        attitude: UnitQuaternion::identity(),
        body_rates: Vector3::zeros(),
    }
}

fn assert_landed(f: &Flight, detect_ms: f64) {
    assert_eq!(f.sup.mode(), Mode::Landed, "events: {:?}", f.events);
    let latency = (f.detected_us.unwrap() - f.fail_at_us.unwrap()) as f64 / 1000.0;
    assert!(latency <= detect_ms, "detection took {latency} ms");
    let planned = f.landing.expect("a landing plan");
    let p = f.plant.state().position;
    let miss = (p - planned).xy().norm();
    assert!(miss < 0.2, "landed {miss:.3} m from the planned point");
    let td = f.plant.touchdown_speed().expect("touched down");
    assert!(td < 0.5, "touchdown at {td} m/s");
    assert!(
        f.plant.rotor_speeds().iter().all(|w| *w == 0.0),
        "motors off once landed"
    );
}

#[test]
fn motor_off_in_hover_is_detected_and_landed() {
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(5.0);
    assert_eq!(f.sup.mode(), Mode::Nominal);
    f.fail(2, MotorHealth::Off);
    f.run_until(60.0);
    assert_landed(&f, 50.0);
    assert!(f
        .events
        .iter()
        .any(|e| matches!(e, Event::Failure { off: Some(4), .. })));
}

#[test]
fn propeller_lost_at_speed_is_detected_and_landed() {
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.sup.set_target(Vector3::new(30.0, 0.0, -4.0));
    f.run_until(6.0);
    let v = f.plant.state().velocity;
    assert!(v.x > 1.9, "flying at {} m/s", v.x);
    f.fail(3, MotorHealth::PropLost);
    f.run_until(60.0);
    assert_landed(&f, 150.0);
}

#[test]
fn the_pid_takes_over_once_the_spin_has_built_up() {
    // Configured for the PID, the handover is flown by backstepping until 6.5 rad/s of spin.
    let cfg = config(&["supervisor.law=\"pid\""]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(5.0);
    f.fail(2, MotorHealth::Off);
    f.run_until(5.1);
    assert_eq!(f.sup.flying_law(), Some(LawKind::Backstepping));
    assert!(f.plant.state().body_rates.z < 6.5);
    f.run_until(60.0);
    assert!(f
        .events
        .iter()
        .any(|e| matches!(e, Event::Engaged(LawKind::Pid))));
    assert_landed(&f, 50.0);
}

#[test]
fn a_flying_motor_failing_in_birotor_flight_terminates() {
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(2.0);
    f.fail(2, MotorHealth::Off);
    f.run_until(4.0);
    assert_eq!(f.sup.mode(), Mode::Emergency);
    f.plant.set_health(0, MotorHealth::Off);
    f.run_until(4.5);
    assert_eq!(f.sup.mode(), Mode::Terminated);
    assert!(f.sup.last_command().speeds.iter().all(|w| *w == 0.0));
}

#[test]
fn no_false_alarm_in_aggressive_nominal_flight() {
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    for (i, p) in [
        [10.0, 0.0, -8.0],
        [-5.0, 8.0, -2.0],
        [0.0, 0.0, -6.0],
        [6.0, -6.0, -1.5],
    ]
    .iter()
    .enumerate()
    {
        f.sup.set_target(Vector3::from(*p));
        f.run_until(8.0 * (i + 1) as f64);
    }
    assert_eq!(f.sup.mode(), Mode::Nominal, "events: {:?}", f.events);
    assert!(f.events.iter().all(|e| !matches!(e, Event::Failure { .. })));
}

#[test]
fn an_explicit_start_flies_the_case_study() {
    let cfg = config(&[
        "supervisor.law=\"pid\"",
        "laws.file=\"laws-chapter.toml\"",
        "supervisor.start={failed_motor=2,legs=[{to_m=[0.0,0.0,-0.5],duration_s=20.0}]}",
    ]);
    let start = State {
        position: Vector3::new(1.0, 1.5, -4.0),
        velocity: Vector3::zeros(),
        attitude: UnitQuaternion::identity(),
        body_rates: Vector3::new(0.0, 0.0, 3.0),
    };
    let mut f = Flight::new(&cfg, start);
    for m in [1, 3] {
        f.plant.set_health(m, MotorHealth::Off);
    }
    f.run_until(30.0);
    assert_eq!(f.sup.mode(), Mode::Emergency);
    let p = f.plant.state().position;
    assert!((p - Vector3::new(0.0, 0.0, -0.5)).norm() < 0.01, "{p:?}");
}

fn delayed_landing(law: &str, delay_periods: usize, compensate: bool) -> Flight {
    let comp = if compensate {
        delay_periods as f64 * 10.0
    } else {
        0.0
    };
    let cfg = config(&[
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

#[test]
fn both_laws_fly_a_60_ms_round_trip_with_compensation() {
    // 6 control periods of round trip: lost without the predictor, landed with it.
    for law in ["pid", "backstepping"] {
        let f = delayed_landing(law, 6, false);
        assert_ne!(f.sup.mode(), Mode::Landed, "{law} without compensation");
        let f = delayed_landing(law, 6, true);
        assert_landed(&f, 100.0);
    }
}

#[test]
#[ignore = "exploration: prints the delay envelope"]
fn delay_envelope() {
    for law in ["pid", "backstepping"] {
        for d in 0..=8 {
            for comp in [false, true] {
                let f = delayed_landing(law, d, comp);
                let p = f.plant.state().position;
                let miss = f.landing.map(|l| (p - l).xy().norm());
                println!(
                    "{law} delay {d} comp {comp}: {:?} miss {miss:?} tilt {:.1}",
                    f.sup.mode(),
                    f.max_tilt_after_failure.to_degrees()
                );
            }
        }
    }
}
