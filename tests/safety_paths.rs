//! The safety paths of the README ("Modes and policy", "Bad input", "Failure injection"), each
//! with a test that fails when the behaviour is removed: the stale-state ladder, termination on
//! tilt, a failure on the ground, FAILURE_TYPE_OK, injection by instance 0 and by bitmask, the
//! predictor, the drag-aware emergency plan, each motor's torque against the geometry, and the
//! detector under imperfect telemetry over many seeds. The network parts (lockstep re-send,
//! UNSUPPORTED, target filtering, tlog on signals) are in `tests/e2e/test_safety.py`.
#[path = "common/flight.rs"]
mod flight;

use birotor::flight::motor::Motor;
use birotor::flight::planner::{emergency_landing, Tail};
use birotor::flight::plant::{MotorHealth, Plant};
use birotor::flight::predictor::Predictor;
use birotor::flight::rotors::{invert_pair, invert_quad, Pair};
use birotor::flight::state::State;
use birotor::flight::supervisor::{Event, Mode, Termination};
use birotor::flight::vehicle::Vehicle;
use birotor::sim::vehicle::{Denied, SimVehicle, SitlScenario, VehicleEvents};
use flight::{config, hover_start, EscNoise, Flight};
use nalgebra::{UnitQuaternion, Vector3};
use std::path::Path;

/// Thrust (N) and body torque (N·m) of rotor speeds, from the README's geometry alone ("Motor 3
/// is front (+x_b), 1 rear, 2 left (−y_b), 4 right"; FRD, thrust along −z_b), not from
/// `rotors::wrench`: τ = r × F for each rotor, plus the rotor's drag reaction about z, positive
/// for 1 and 3 (the pair whose spin is positive, README "Frames and units").
fn geometry_wrench(v: &Vehicle, speeds: &[f64; 4]) -> (f64, Vector3<f64>) {
    let l = v.arm_length_m;
    let arms = [
        Vector3::new(-l, 0.0, 0.0),
        Vector3::new(0.0, -l, 0.0),
        Vector3::new(l, 0.0, 0.0),
        Vector3::new(0.0, l, 0.0),
    ];
    let reaction = [1.0, -1.0, 1.0, -1.0];
    let mut u = 0.0;
    let mut tau = Vector3::zeros();
    for i in 0..4 {
        let f = v.thrust_coefficient_n_s2 * speeds[i] * speeds[i];
        u += f;
        tau += arms[i].cross(&Vector3::new(0.0, 0.0, -f));
        tau.z += reaction[i] * v.torque_coefficient_n_m_s2 * speeds[i] * speeds[i];
    }
    (u, tau)
}

fn pelican() -> Vehicle {
    config(&[]).vehicle
}

#[test]
fn each_motor_torques_the_plant_as_the_geometry_says() {
    // One motor at a time from rest, one short plant step: the body rates' change over dt is
    // τ/I to first order (the gyroscopic terms start at zero rate), the vertical speed's is
    // g − u/m. 1e-3 relative covers the second-order terms over dt = 1e-4 s.
    let v = pelican();
    let inertia = Vector3::from(v.inertia_kg_m2);
    for i in 0..4 {
        let mut speeds = [0.0; 4];
        speeds[i] = 500.0;
        let mut p = Plant::new(
            v.clone(),
            State::at_rest(Vector3::new(0.0, 0.0, -5.0)),
            false,
        );
        let dt = 1e-4;
        p.step(&speeds, dt);
        let (u, tau) = geometry_wrench(&v, &speeds);
        let want = tau.component_div(&inertia);
        let got = p.state().body_rates / dt;
        assert!(
            (got - want).norm() <= 1e-3 * want.norm(),
            "motor {}: angular acceleration {got:?}, geometry says {want:?}",
            i + 1
        );
        let az = p.state().velocity.z / dt;
        let want_az = v.gravity_m_s2 - u / v.mass_kg;
        assert!(
            (az - want_az).abs() < 1e-3 * want_az.abs().max(1.0),
            "motor {}",
            i + 1
        );
    }
}

#[test]
fn the_inverses_give_the_asked_wrench_by_the_geometry() {
    let v = pelican();
    let w = v.weight_n();
    for (pair, axis) in [(Pair::Motors13, 1), (Pair::Motors24, 0)] {
        for tau in [-0.05, 0.0, 0.08] {
            let s = invert_pair(&v, pair, w, tau);
            assert!(!s.saturated);
            let (u, t) = geometry_wrench(&v, &s.speeds);
            assert!((u - w).abs() < 1e-9 * w, "{pair:?}: thrust {u}");
            assert!(
                (t[axis] - tau).abs() < 1e-9,
                "{pair:?}: torque {t:?} for {tau}"
            );
            assert!(t[1 - axis].abs() < 1e-9, "{pair:?}: off-axis torque {t:?}");
            for m in Motor::ALL {
                if !pair.is_active(m) {
                    assert_eq!(s.speeds[m.index()], 0.0, "{pair:?}: motor {m} must be off");
                }
            }
        }
    }
    let tau = Vector3::new(0.03, -0.02, 0.004);
    let q = invert_quad(&v, w, &tau);
    assert!(!q.saturated);
    let (u, t) = geometry_wrench(&v, &q.speeds);
    assert!((u - w).abs() < 1e-9 * w);
    assert!((t - tau).norm() < 1e-9, "quad torque {t:?} for {tau:?}");
}

/// Thrust of a command by the geometry, in units of the weight.
fn thrust_in_weights(v: &Vehicle, speeds: &[f64; 4]) -> f64 {
    geometry_wrench(v, speeds).0 / v.weight_n()
}

#[test]
fn stale_state_holds_hover_thrust_then_descends_in_nominal_flight() {
    // README: stale 100 ms, hover thrust with zero torque; after 2 s, 90 % of the weight.
    let cfg = config(&[]);
    let v = cfg.vehicle.clone();
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(3.0);
    assert_eq!(f.sup.mode(), Mode::Nominal);
    for (stale_s, want) in [(0.15, 1.0), (1.9, 1.0), (2.0, 0.9), (5.0, 0.9)] {
        let c = f.sup.stale_command(stale_s);
        assert!(c.send && c.armed, "{stale_s} s: {c:?}");
        let (_, tau) = geometry_wrench(&v, &c.speeds);
        assert!(
            (thrust_in_weights(&v, &c.speeds) - want).abs() < 1e-9,
            "{stale_s} s stale: thrust {} weights, want {want}",
            thrust_in_weights(&v, &c.speeds)
        );
        assert!(tau.norm() < 1e-9, "{stale_s} s stale: torque {tau:?}");
    }
}

#[test]
fn stale_state_in_emergency_flies_the_pair_open_loop_and_recovers() {
    let cfg = config(&[]);
    let v = cfg.vehicle.clone();
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(5.0);
    f.fail(2, MotorHealth::Off);
    f.run_until(10.0);
    assert_eq!(f.sup.mode(), Mode::Emergency);
    for (stale_s, want) in [(0.15, 1.0), (2.0, 0.9), (3.0, 0.9)] {
        let c = f.sup.stale_command(stale_s);
        assert!(c.send && c.armed);
        assert_eq!([c.speeds[1], c.speeds[3]], [0.0, 0.0], "only 1+3 turn");
        assert!(c.speeds[0] > 0.0 && (c.speeds[0] - c.speeds[2]).abs() < 1e-9);
        let got = thrust_in_weights(&v, &c.speeds);
        assert!(
            (got - want).abs() < 1e-9,
            "{stale_s} s stale: {got} weights"
        );
    }
    // 0.3 s without state (the shell sends the stale command each period), then the state
    // comes back: the law picks the landing up again and lands within the usual 0.2 m.
    let z0 = f.plant.state().position.z;
    for k in 1..=30 {
        let c = f.sup.stale_command(k as f64 * 0.01);
        for _ in 0..10 {
            f.plant.step(&c.speeds, 1e-3);
        }
        f.t_us += 10_000;
    }
    assert!(f.plant.state().position.z - z0 < 0.5, "fell during the gap");
    f.run_until(70.0);
    assert_eq!(f.sup.mode(), Mode::Landed, "{:?}", f.events);
    assert!(f.miss_m().unwrap() < 0.2, "miss {:?}", f.miss_m());
}

#[test]
fn nothing_turns_once_landed_even_when_stale() {
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(5.0);
    f.fail(2, MotorHealth::Off);
    f.run_until(60.0);
    assert_eq!(f.sup.mode(), Mode::Landed);
    for stale_s in [0.15, 3.0] {
        let c = f.sup.stale_command(stale_s);
        assert_eq!(c.speeds, [0.0; 4]);
        assert!(!c.armed);
    }
}

fn tilted(f: &Flight, deg: f64) -> State {
    let mut s = *f.plant.state();
    let yaw = s.euler().z;
    s.attitude = UnitQuaternion::from_euler_angles(deg.to_radians(), 0.0, yaw);
    s
}

#[test]
fn a_tilt_past_the_limit_terminates_and_just_under_does_not() {
    let cfg = config(&[]);
    let limit = cfg.supervisor.terminate_tilt_deg;
    for (deg, terminates) in [(limit - 1.0, false), (limit + 1.0, true)] {
        let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
        f.run_until(5.0);
        f.fail(2, MotorHealth::Off);
        f.run_until(8.0);
        assert_eq!(f.sup.mode(), Mode::Emergency);
        let s = tilted(&f, deg);
        let (cmd, ev) = f.sup.step(f.t_us, &s);
        if terminates {
            assert_eq!(f.sup.mode(), Mode::Terminated, "{deg}°");
            assert!(ev
                .iter()
                .any(|e| matches!(e, Event::Terminated(Termination::Tilt))));
            assert_eq!(cmd.speeds, [0.0; 4]);
            assert!(!cmd.armed && cmd.send);
            // And it stays so.
            let (cmd, _) = f.sup.step(f.t_us + 10_000, f.plant.state());
            assert_eq!((f.sup.mode(), cmd.speeds), (Mode::Terminated, [0.0; 4]));
        } else {
            assert_eq!(f.sup.mode(), Mode::Emergency, "{deg}°");
        }
    }
}

#[test]
fn a_failure_on_the_ground_keeps_the_motors_off() {
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(5.0);
    f.fail(2, MotorHealth::Off);
    f.run_until(60.0);
    assert_eq!(f.sup.mode(), Mode::Landed);
    let n = f.events.len();
    for m in [1, 3] {
        f.plant.set_health(m - 1, MotorHealth::Off);
    }
    for _ in 0..200 {
        f.tick();
        assert_eq!(f.sup.mode(), Mode::Landed, "{:?}", &f.events[n..]);
        let c = f.sup.last_command();
        assert_eq!(c.speeds, [0.0; 4]);
        assert!(!c.armed);
    }
    assert!(f.plant.on_ground());
}

#[test]
fn failure_type_ok_does_not_return_to_quadrotor_flight() {
    // The motor comes back (the SITL's FAILURE_TYPE_OK): the birotor landing goes on, motors
    // 2 and 4 stay off to the ground.
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.run_until(5.0);
    f.fail(2, MotorHealth::Off);
    f.run_until(6.0);
    assert_eq!(f.sup.mode(), Mode::Emergency);
    f.plant.set_health(1, MotorHealth::Ok);
    let n = f.events.len();
    while f.t_us < 60_000_000 && f.sup.mode() == Mode::Emergency {
        f.tick();
        let c = f.sup.last_command();
        assert_eq!([c.speeds[1], c.speeds[3]], [0.0, 0.0], "t = {} µs", f.t_us);
    }
    assert_eq!(f.sup.mode(), Mode::Landed, "{:?}", &f.events[n..]);
    assert!(!f.events[n..].contains(&Event::Mode(Mode::Nominal)));
}

fn sitl_vehicle() -> SimVehicle {
    let s = SitlScenario::load(Path::new("config/sitl-hover.toml"), &[]).expect("sitl-hover");
    SimVehicle::new(&s)
}

/// MAV_CMD_INJECT_FAILURE's parameters, decoded at the link and applied to the vehicle.
fn inject(
    v: &mut SimVehicle,
    unit: f32,
    kind: f32,
    instance: f32,
    mask: f32,
) -> Result<VehicleEvents, Denied> {
    birotor::link::convert::injection(unit, kind, instance, mask).map(|j| v.inject(j))
}

#[test]
fn injection_by_instance_zero_bitmask_and_ok() {
    use MotorHealth::*;
    let nan = f32::NAN;
    // param3 = 0: every motor.
    let mut v = sitl_vehicle();
    let ev = inject(&mut v, 101.0, 1.0, 0.0, nan).expect("instance 0");
    assert_eq!(ev.iter().count(), 4);
    assert_eq!(v.plant().health(), &[Off; 4]);
    // param3 = NaN: the bitmask in param4 (0b0101 = motors 1 and 3), propeller lost.
    let mut v = sitl_vehicle();
    inject(&mut v, 101.0, 4.0, nan, 5.0).expect("bitmask");
    assert_eq!(v.plant().health(), &[PropLost, Ok, PropLost, Ok]);
    // FAILURE_TYPE_OK on motor 1 restores it alone.
    inject(&mut v, 101.0, 0.0, 1.0, nan).expect("ok");
    assert_eq!(v.plant().health(), &[Ok, Ok, PropLost, Ok]);
    // A single motor by number.
    inject(&mut v, 101.0, 1.0, 4.0, nan).expect("motor 4");
    assert_eq!(v.plant().health(), &[Ok, Ok, PropLost, Off]);
    // Denied, and nothing changes: masks outside 1–15 or fractional, motors outside 1–4,
    // unknown failure types and units.
    let before = *v.plant().health();
    for (unit, kind, instance, mask) in [
        (101.0, 1.0, nan, 0.0),
        (101.0, 1.0, nan, 16.0),
        (101.0, 1.0, nan, 2.5),
        (101.0, 1.0, nan, nan),
        (101.0, 1.0, 5.0, nan),
        (101.0, 1.0, 1.5, nan),
        (101.0, 1.0, 7.0, nan),
        (101.0, 2.0, 1.0, nan),
        (100.0, 1.0, 1.0, nan),
        (105.0, 4.0, 0.0, nan),
    ] {
        assert!(
            inject(&mut v, unit, kind, instance, mask).is_err(),
            "{unit} {kind} {instance} {mask} was accepted"
        );
        assert_eq!(v.plant().health(), &before);
    }
}

#[test]
fn the_predictor_flies_the_commands_in_flight_oldest_first() {
    let v = pelican();
    let hover = (v.weight_n() / (4.0 * v.thrust_coefficient_n_s2)).sqrt();
    // Distinct commands, so that their order shows in the predicted attitude and position.
    let cmds = [
        [hover + 20.0, hover, hover - 20.0, hover],
        [hover, hover + 30.0, hover, hover - 10.0],
        [hover + 5.0, hover + 5.0, hover + 40.0, hover],
    ];
    let mut p = Predictor::new(&v, 3, 0.01, 1000.0);
    assert_eq!(p.delay_periods(), 3);
    for c in &cmds {
        p.record(c);
    }
    assert_eq!(p.in_effect(), Some(&cmds[0]));
    let measured = State {
        position: Vector3::new(1.0, -2.0, -4.0),
        velocity: Vector3::new(0.5, 0.2, -0.1),
        attitude: UnitQuaternion::from_euler_angles(0.05, -0.03, 0.4),
        body_rates: Vector3::new(0.2, -0.1, 3.0),
    };
    let mut model = Plant::new(v.clone(), measured, false);
    for c in &cmds {
        for _ in 0..10 {
            model.step(c, 1e-3);
        }
    }
    let got = p.predict(&measured);
    let want = model.state();
    assert!((got.position - want.position).norm() < 1e-12, "{got:?}");
    assert!((got.body_rates - want.body_rates).norm() < 1e-12, "{got:?}");
    assert!(got.attitude.angle_to(&want.attitude) < 1e-12, "{got:?}");
    // It differs from the measured state by a visible amount: the prediction does something.
    assert!((got.body_rates - measured.body_rates).norm() > 0.1);
    // The next command pushes out the oldest.
    p.record(&[hover; 4]);
    assert_eq!(p.in_effect(), Some(&cmds[1]));
    // Without a delay, nothing is predicted and nothing is in flight.
    let mut none = Predictor::new(&v, 0, 0.01, 1000.0);
    none.record(&cmds[0]);
    assert_eq!(none.predict(&measured), measured);
    assert_eq!(none.in_effect(), None);
}

#[test]
fn the_emergency_plan_starts_with_drag_and_ends_where_drag_stops_the_vehicle() {
    let cfg = config(&[]);
    let v = &cfg.vehicle;
    let limits = &cfg.supervisor.landing;
    let k = Vector3::from(v.translational_drag_n_s_m) / v.mass_kg;
    let p0 = Vector3::new(1.0, -1.0, -4.0);
    let v0 = Vector3::new(2.0, 0.0, 0.0);
    let traj = emergency_landing(0.0, p0, v0, 0.0, k, limits, true);
    let start = traj.eval(0.0);
    // At t = 0 the thrust supplies no horizontal force: a = −(Fp/m)·v.
    assert!((start.acceleration.xy() + k.xy().component_mul(&v0.xy())).norm() < 1e-12);
    assert_eq!((start.position, start.velocity), (p0, v0));
    // The horizontal force the thrust supplies stays within the limit all along.
    let end = traj.end_s();
    for i in 0..=2000 {
        let b = traj.eval(end * i as f64 / 2000.0);
        let force = (b.acceleration + k.component_mul(&b.velocity)).xy().norm();
        assert!(
            force <= limits.max_horizontal_accel_m_s2 + 1e-9,
            "{force} at {i}"
        );
        assert!(b.velocity.z.abs() <= limits.max_vertical_speed_m_s + 1e-9);
    }
    // The stop ends where drag alone would stop the vehicle, v·m/Fp = 2 m further north (the
    // stop is long enough for that: its half-duration is more than m/Fp = 1 s).
    let stop = &traj.segments()[0];
    assert!(stop.duration_s / 2.0 >= 1.0 / k.x);
    let stopped = stop.eval(stop.end_s());
    assert!((stopped.position.xy() - (p0 + v0 / k.x).xy()).norm() < 1e-9);
    assert!(stopped.velocity.norm() < 1e-12);
    // Then down to 0.5 m above the ground and a 0.3 m/s descent.
    assert!(matches!(traj.tail(), Tail::Ramp(r) if (r.z - 0.3).abs() < 1e-12));
    // (The cruise descent's legs in between: blend, cruise, blend; the last ends there.)
    let last = traj.segments().len() - 2;
    let approach = traj.segments()[last].eval(traj.segments()[last].end_s());
    assert!((approach.position.z + limits.approach_height_m).abs() < 1e-9);
}

#[test]
fn the_supervisor_plans_with_the_vehicles_drag() {
    // Propeller 3 lost at 2 m/s north: the planned landing is where drag stops the vehicle from
    // where the failure was detected, v·m/Fp ahead (2 m at 2 m/s), not v·t/2 as without drag.
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    f.sup.set_target(Vector3::new(30.0, 0.0, -4.0));
    f.run_until(6.0);
    f.fail(3, MotorHealth::PropLost);
    let mut at_plan = None;
    while f.landing.is_none() && f.t_us < 7_000_000 {
        at_plan = Some(*f.plant.state());
        f.tick();
    }
    assert!(f.landing.is_some(), "no plan within 1 s of the failure");
    let s = at_plan.unwrap();
    let k = cfg.vehicle.translational_drag_n_s_m[0] / cfg.vehicle.mass_kg;
    let want = s.position.xy() + s.velocity.xy() / k;
    let got = f.landing.unwrap().xy();
    assert!(
        (got - want).norm() < 1e-6,
        "planned {got:?}, drag says {want:?}"
    );
}

/// Nominal flight with 10 m steps, climbs and descents (as `tests/supervisor.rs`), on imperfect
/// ESC telemetry; then `fail` happens and is timed.
fn noisy_flight(seed: u64, fail: Option<(usize, MotorHealth)>, flags: bool) -> Flight {
    let cfg = config(&[]);
    let mut f = Flight::new(&cfg, hover_start(4.0, Vector3::zeros()));
    // 2 % rpm noise (1 σ), 0.3 A current noise, current sensors off by up to ±20 %, sample
    // times jittered by ±3 ms, 5 % of the samples lost. The rpm cue alarms below 50 % of the
    // expected speed and the current cue below 30 % of the expected load: a healthy motor is far
    // from both under this noise, so any alarm is the detector's fault.
    f.noise = Some(EscNoise::new(seed, 0.02, 0.3, 0.2, 3_000));
    f.flags = flags;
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
    if let Some((m, how)) = fail {
        f.run_until(34.0);
        f.fail(m, how);
        f.run_until(36.0);
    }
    f
}

#[test]
fn no_false_alarm_under_noisy_telemetry_over_many_seeds() {
    for seed in 0..24 {
        let f = noisy_flight(seed, None, true);
        assert_eq!(f.sup.mode(), Mode::Nominal, "seed {seed}: {:?}", f.events);
        assert!(
            f.events.iter().all(|e| !matches!(e, Event::Failure { .. })),
            "seed {seed}: {:?}",
            f.events
        );
    }
}

#[test]
fn the_same_noise_still_lets_failures_through_in_time() {
    // The no-alarm test above means something only if the detector still works on that noise.
    // Bounds: the README's 50 ms (motor off) and 150 ms (propeller), plus 20 ms: a lost sample
    // and 3 ms of jitter can delay a persistence by one 10 ms period each.
    for seed in 0..8 {
        for (motor, how, flags, bound_ms) in [
            (2, MotorHealth::Off, true, 70.0),
            (1, MotorHealth::Off, false, 70.0), // rpm collapse alone, no ESC flags
            (3, MotorHealth::PropLost, true, 170.0),
        ] {
            let f = noisy_flight(seed, Some((motor, how)), flags);
            let detected = f.events.iter().find_map(|e| match e {
                Event::Failure { detection, .. } => Some(*detection),
                _ => None,
            });
            let d = detected.unwrap_or_else(|| panic!("seed {seed} motor {motor}: not detected"));
            assert_eq!(usize::from(d.motor.number()), motor, "seed {seed}");
            let latency = (d.time_us as f64 - f.fail_at_us.unwrap() as f64) / 1000.0;
            assert!(
                latency <= bound_ms,
                "seed {seed} motor {motor} {how:?}: {latency} ms"
            );
        }
    }
}
