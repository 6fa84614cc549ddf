//! The mode logic flown over the plant without any network: nominal hover, failure, detection,
//! birotor flight, landing. Plant at 1 kHz, supervisor and ESC telemetry at 100 Hz.
#[path = "common/flight.rs"]
mod flight;

use birotor::flight::law::LawKind;
use birotor::flight::plant::MotorHealth;
use birotor::flight::state::State;
use birotor::flight::supervisor::{Event, Mode};
use flight::{chapter_law_config, config, delayed_landing, hover_start, Flight};
use nalgebra::{UnitQuaternion, Vector3};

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
        .any(|e| matches!(e, Event::Failure { off: Some(m), .. } if m.number() == 4)));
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
    let cfg = chapter_law_config(&["supervisor.law=\"pid\""]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(5.0);
    f.fail(2, MotorHealth::Off);
    f.run_until(5.1);
    assert_eq!(f.sup.flying_law(), Some(LawKind::Backstepping));
    assert!(f.plant.state().body_rates.z < 6.5);
    // The failure event names the law that flies the spin-up as well as the configured one.
    assert!(f.events.iter().any(|e| matches!(
        e,
        Event::Failure {
            law: LawKind::Pid,
            handover: Some(LawKind::Backstepping),
            ..
        }
    )));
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

/// Lost: motor 2's failure was detected first (so the loss is the delay's doing, not a missed
/// detection) and the flight ended terminated, not landed and not still flying. The termination
/// is the tilt limit or, with backstepping at D = 5-6, a healthy flying motor taken for failed:
/// without compensation the detector judges the speeds against the newest command while the
/// motors execute one D periods old, and the delay-driven oscillation makes them differ by half.
fn assert_lost(f: &Flight, what: &str) {
    let first = f.events.iter().find_map(|e| match e {
        Event::Failure { detection, .. } => Some(detection.motor.number()),
        _ => None,
    });
    assert_eq!(first, Some(2), "{what}: {:?}", f.events);
    assert_eq!(f.sup.mode(), Mode::Terminated, "{what}: {:?}", f.events);
}

#[test]
fn both_laws_fly_a_50_ms_round_trip_with_compensation() {
    // 5 control periods of round trip: lost without the predictor, landed with it. Detection
    // judges the motors against the command in effect, so the delay does not slow it down.
    for law in ["pid", "backstepping"] {
        assert_lost(&delayed_landing(law, 5, false), law);
        assert_landed(&delayed_landing(law, 5, true), 50.0);
    }
}

#[test]
fn the_readme_delay_envelope_holds() {
    // README "Transport delay" (the chapter's laws alone from the failure): without compensation
    // backstepping lands within 0.2 m up to D = 4 (40 ms of round trip) and the PID up to D = 1,
    // and neither does one period beyond (the PID at D = 2 does not land, at D = 3 it is
    // terminated); with compensation the PID lands within 0.2 m up to D = 5 (0.26 m at D = 6) and
    // backstepping up to D = 8 (the bench's last). The whole table: `cargo bench --bench
    // delay_envelope`.
    for (law, last_uncompensated, last_compensated) in [("pid", 1, 5), ("backstepping", 4, 8)] {
        for d in 0..=last_uncompensated {
            assert_landed(&delayed_landing(law, d, false), 50.0);
        }
        let beyond = delayed_landing(law, last_uncompensated + 1, false);
        let landed_close = beyond.sup.mode() == Mode::Landed
            && beyond
                .landing
                .is_some_and(|p| (beyond.plant.state().position - p).xy().norm() < 0.2);
        assert!(!landed_close, "{law} D = {}", last_uncompensated + 1);
        for d in 0..=last_compensated {
            assert_landed(&delayed_landing(law, d, true), 50.0);
        }
    }
}

#[test]
fn gains_and_the_law_reach_a_flight_in_progress_only_when_allowed() {
    // Backstepping flies the chapter's landing; mid-emergency the operator switches to the PID
    // with other position gains.
    let cfg = chapter_law_config(&[]);
    let fly = |allow: bool| {
        let mut f = Flight::new(&cfg, hover_start(6.0, Vector3::zeros()));
        f.run_until(3.0);
        f.fail(2, MotorHealth::Off);
        f.run_until(9.0);
        assert_eq!(f.sup.mode(), Mode::Emergency);
        assert_eq!(f.sup.flying_law(), Some(LawKind::Backstepping));
        let mut s = f.sup.config().clone();
        s.law = LawKind::Pid;
        s.pid_engage_spin_rad_s = 4.5; // the PID is stable from about 4 rad/s
        s.retune_in_emergency = allow;
        let mut laws = f.sup.laws().clone();
        laws.pid.position_kp = [0.8, 0.8, 2.0];
        let before = f.sup.last_command().speeds;
        assert_eq!(f.sup.retune(s, laws.clone()), allow);
        f.run_until(9.01);
        let after = f.sup.last_command().speeds;
        (f, before, after, laws)
    };
    let (mut kept, _, kept_after, _) = fly(false);
    assert_eq!(kept.sup.flying_law(), Some(LawKind::Backstepping));
    assert_eq!(kept.sup.config().law, LawKind::Backstepping, "waits");
    let (mut f, _, after, laws) = fly(true);
    // The spin is past the PID's engage spin: the PID flies at once, with the new gains.
    let r = f.plant.state().body_rates.z.abs();
    assert!(r > 4.5, "spin {r}");
    assert_eq!(f.sup.flying_law(), Some(LawKind::Pid));
    assert_eq!(f.sup.laws(), &laws);
    assert!(
        (after[0] - kept_after[0]).abs() > 1.0,
        "the new law commands otherwise: {after:?} vs {kept_after:?}"
    );
    for g in [&mut kept, &mut f] {
        g.max_tilt_after_failure = 0.0;
        g.run_until(60.0);
        // The switch is a step in collective (the two laws' altitude loops differ), not a tumble.
        let tilt = g.max_tilt_after_failure.to_degrees();
        assert!(tilt < 30.0, "tilted {tilt:.1}° after the retune");
        assert_eq!(g.sup.mode(), Mode::Landed, "events: {:?}", g.events);
        let miss = (g.plant.state().position - g.landing.expect("plan"))
            .xy()
            .norm();
        assert!(miss < 0.2, "landed {miss:.3} m from the planned point");
    }
}
