//! Issue 13 without a network: the daemon's supervisor in the monitor role beside the SITL's
//! autopilot (`sim::autopilot`) over the plant, the autopilot's outputs reported through the PWM
//! map as `birotor sitl --autopilot` sends them (SERVO_OUTPUT_RAW before each period is flown,
//! the state after it), the daemon's commands driving the motors once it sends them.
use birotor::app::daemon_config::DaemonConfig;
use birotor::flight::detector::{Cause, EscSample};
use birotor::flight::motor::Motor;
use birotor::flight::plant::{MotorHealth, Plant};
use birotor::flight::state::State;
use birotor::flight::supervisor::{Event, Mode, Supervisor};
use birotor::link::convert::{servo_output_raw_from_speeds, speeds_from_servo_output_raw};
use birotor::sim::autopilot::Autopilot;
use birotor::sim::esc::EscReading;
use birotor::sim::vehicle::SitlScenario;
use nalgebra::Vector3;
use std::path::Path;

const PERIOD_US: u64 = 10_000;

struct Rig {
    plant: Plant,
    ap: Autopilot,
    sup: Supervisor,
    cfg: DaemonConfig,
    t_us: u64,
    /// Report the autopilot's outputs to the supervisor.
    outputs: bool,
    /// The daemon's last command sent (it drives the motors from the next period on).
    override_cmd: Option<[f64; 4]>,
    detection: Option<(Motor, Cause, u64)>,
    landing: Option<Vector3<f64>>,
    failures: usize,
}

impl Rig {
    fn new(setpoints: &str, outputs: bool) -> Self {
        let sets = vec![format!("autopilot.setpoints={setpoints}")];
        let scn = SitlScenario::load(Path::new("config/sitl-hover.toml"), &sets).expect("scenario");
        let cfg = DaemonConfig::load(
            Path::new("config/daemon.toml"),
            &["supervisor.nominal=\"monitor\"".to_string()],
        )
        .expect("daemon.toml");
        let mut plant = Plant::new(scn.vehicle.clone(), scn.initial.state(), true);
        let v = &scn.vehicle;
        plant.set_rotor_speeds([(v.weight_n() / (4.0 * v.thrust_coefficient_n_s2)).sqrt(); 4]);
        let ap = Autopilot::new(scn.autopilot.as_ref().expect("[autopilot]"), v, 0.01);
        Self {
            plant,
            ap,
            sup: cfg.supervisor(),
            cfg,
            t_us: 0,
            outputs,
            override_cmd: None,
            detection: None,
            landing: None,
            failures: 0,
        }
    }

    fn period(&mut self) {
        let v = &self.cfg.vehicle;
        let state: State = *self.plant.state();
        let (mixer, _) = self.ap.step(self.t_us, &state);
        let out = self.override_cmd.unwrap_or(mixer);
        if self.outputs {
            // Through SERVO_OUTPUT_RAW and back: 1 µs of PWM, as the daemon hears it.
            let map = v.pwm.expect("[pwm]");
            let m = servo_output_raw_from_speeds(self.t_us, &out, &map, v.max_rotor_speed_rad_s);
            let (_, heard) = speeds_from_servo_output_raw(&m, &map, v.max_rotor_speed_rad_s)
                .expect("valid outputs");
            self.sup.on_outputs(self.t_us, heard);
        }
        for _ in 0..10 {
            self.plant.step(&out, 1e-3);
        }
        self.t_us += PERIOD_US;
        let (cmd, ev) = self.sup.step(self.t_us, self.plant.state());
        self.events(ev.iter().copied());
        if cmd.send {
            self.override_cmd = Some(cmd.speeds);
        }
        let esc = EscReading::of(&self.plant);
        let ev = self.sup.on_esc(&EscSample {
            time_us: self.t_us,
            speed_rad_s: esc.speed_rad_s,
            current_a: esc.current_a,
        });
        self.events(ev.iter().copied());
    }

    fn events(&mut self, ev: impl Iterator<Item = Event>) {
        for e in ev {
            match e {
                Event::Failure { detection: d, .. } => {
                    self.failures += 1;
                    self.detection.get_or_insert((d.motor, d.cause, d.time_us));
                }
                Event::Plan { landing } => self.landing = Some(landing),
                _ => {}
            }
        }
    }

    fn fly_until(&mut self, t_s: f64) {
        while (self.t_us as f64) < t_s * 1e6 {
            self.period();
        }
    }

    fn speed(&self) -> f64 {
        self.plant.state().velocity.norm()
    }
}

const LEG: &str = "[{ t_s = 1.0, position_m = [30.0, 0.0, -4.0] }]";

/// Flies the leg, fails `motor` at 2 m/s, returns the failure time.
fn fail_while_moving(r: &mut Rig, motor: usize, health: MotorHealth) -> u64 {
    r.fly_until(1.0);
    while r.speed() < 2.0 {
        r.period();
        assert!(r.t_us < 10_000_000, "never reached 2 m/s");
    }
    assert_eq!(r.detection, None, "alarm before the failure");
    assert_eq!(r.override_cmd, None, "a command before the failure");
    r.plant.set_health(motor, health);
    r.t_us
}

#[test]
fn the_autopilots_outputs_give_the_motion_cue_and_the_emergency_lands() {
    for (motor, health) in [(1, MotorHealth::Off), (2, MotorHealth::PropLost)] {
        let mut r = Rig::new(LEG, true);
        let fail_us = fail_while_moving(&mut r, motor, health);
        r.fly_until(fail_us as f64 * 1e-6 + 0.1);
        let (m, cause, t) = r.detection.expect("detected");
        assert_eq!(m.index(), motor);
        // The first state after the failure shows it (README "Modes and policy": 10 ms).
        assert_eq!(
            (cause, t - fail_us),
            (Cause::Motion, PERIOD_US),
            "motor {}",
            motor + 1
        );
        while !matches!(r.sup.mode(), Mode::Landed | Mode::Terminated) {
            r.period();
            assert!(r.t_us < 60_000_000, "not landed in 60 s");
        }
        assert_eq!(r.sup.mode(), Mode::Landed);
        let (p, plan) = (r.plant.state().position, r.landing.expect("a plan"));
        // The fly role's bar (tests/supervisor.rs): within 0.2 m of the plan.
        assert!((p - plan).xy().norm() < 0.2, "{p} vs {plan}");
        assert_eq!(r.failures, 1, "one failure, no second alarm");
    }
}

#[test]
fn without_the_outputs_the_monitor_role_has_no_motion_cue_and_waits_for_the_escs() {
    // The same failure with no SERVO_OUTPUT_RAW: the daemon cannot judge the motion against
    // unknown commands, and the ESC's rpm cue (30 ms persistence) finds it later.
    let mut r = Rig::new(LEG, false);
    let fail_us = fail_while_moving(&mut r, 1, MotorHealth::Off);
    r.fly_until(fail_us as f64 * 1e-6 + 0.2);
    let (m, cause, t) = r.detection.expect("detected by the ESCs");
    assert_eq!(m.index(), 1);
    assert_ne!(cause, Cause::Motion);
    assert!(t - fail_us > PERIOD_US, "{}", t - fail_us);
}

#[test]
fn no_false_alarm_in_aggressive_nominal_flight_flown_by_the_autopilot() {
    // tests/e2e/test_flight.py's manoeuvres: 10 m steps, climbs and descents of up to 6 m, each
    // given 8 s (at 3 m/s the longest, 11.7 m, takes about 5 s).
    let legs = "[{ t_s = 1.0, position_m = [10.0, 0.0, -4.0] }, \
                { t_s = 9.0, position_m = [10.0, 10.0, -10.0] }, \
                { t_s = 17.0, position_m = [0.0, 10.0, -4.0] }, \
                { t_s = 25.0, position_m = [0.0, 0.0, -9.0] }, \
                { t_s = 33.0, position_m = [-10.0, 0.0, -3.0] }, \
                { t_s = 41.0, position_m = [0.0, 0.0, -4.0] }]";
    let mut r = Rig::new(legs, true);
    let mut top_speed: f64 = 0.0;
    while r.t_us < 49_000_000 {
        r.period();
        top_speed = top_speed.max(r.speed());
    }
    assert_eq!(r.detection, None);
    assert_eq!(r.override_cmd, None, "nothing sent");
    assert_eq!(r.sup.mode(), Mode::Nominal);
    // It did fly them: at the speed limit, and back home.
    assert!(top_speed > 2.9, "{top_speed}");
    assert!(r.plant.state().position.norm() - 4.0 < 0.3);
}
