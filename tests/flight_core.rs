//! The flight core against the physics: rotor map, affine model, conservation, the filter.
use birotor::config;
use birotor::flight::affine;
use birotor::flight::geometry::{FrameKind, FrameSpec, MotorOrder};
use birotor::flight::motor::Motor;
use birotor::flight::plant::{MotorHealth, Plant};
use birotor::flight::rotors::{invert_pair, invert_quad, wrench, Pair};
use birotor::flight::state::{euler_rates, State};
use birotor::flight::vehicle::Vehicle;
use nalgebra::{UnitQuaternion, Vector3};
use std::path::Path;

fn pelican() -> Vehicle {
    config::load(Path::new("config/pelican.toml")).expect("pelican.toml")
}

/// The Pelican on the chapter's "+", as an X in PX4's order, and as an X with every propeller
/// reversed: the map, its inverses and the affine model must hold on any geometry.
fn frames() -> Vec<Vehicle> {
    let mut out = vec![pelican()];
    for reversed in [false, true] {
        let mut v = pelican();
        v.frame = Some(FrameSpec {
            kind: Some(FrameKind::X),
            order: Some(MotorOrder::Px4),
            reversed,
            rotors: None,
        });
        v.resolve();
        out.push(v);
    }
    out
}

#[test]
fn pair_inversion_round_trips_through_the_rotor_map() {
    for v in frames() {
        for pair in [Pair::Motors13, Pair::Motors24] {
            let f = pair.frame(&v);
            for (u, tau) in [(12.26, 0.0), (10.0, 0.3), (14.0, -0.5), (8.0, 0.05)] {
                let inv = invert_pair(&v, pair, u, tau);
                assert!(!inv.saturated);
                let active = Motor::ALL.map(|m| pair.is_active(m));
                let (u2, t2) = wrench(&v, &inv.speeds, &active);
                // In the pair frame: the torque about its y axis, none about its x axis.
                let t2 = f.vector_in(&t2);
                assert!((u2 - u).abs() < 1e-9, "{pair:?} u {u2} vs {u}");
                assert!((t2.y - tau).abs() < 1e-9, "{pair:?} {t2:?} vs {tau}");
                assert!(t2.x.abs() < 1e-12, "{pair:?} {t2:?}");
                // The free yaw torque is (ρc/ρu)·u with the pair's sign (SPEC §3).
                let ratio = v.torque_coefficient_n_m_s2 / v.thrust_coefficient_n_s2;
                assert!((t2.z - f.spin_sign() * ratio * u).abs() < 1e-9);
            }
        }
    }
    // The spin sense follows the propellers: 1+3 spin positive on the chapter's "+" and on the
    // X in PX4's order, negative with every propeller reversed.
    let signs: Vec<f64> = frames()
        .iter()
        .map(|v| Pair::Motors13.frame(v).spin_sign())
        .collect();
    assert_eq!(signs, [1.0, 1.0, -1.0]);
    let v = pelican();
    // Hover in birotor mode: ω1 = ω3 = 583.6 rad/s (SPEC §2).
    let inv = invert_pair(&v, Pair::Motors13, v.weight_n(), 0.0);
    assert!((inv.speeds[0] - 583.6).abs() < 0.1 && (inv.speeds[2] - 583.6).abs() < 0.1);
}

#[test]
fn inversion_clamps_and_says_so() {
    let v = pelican();
    let inv = invert_pair(&v, Pair::Motors13, 5.0, 5.0);
    assert!(inv.saturated);
    assert_eq!(inv.speeds[0], 0.0);
    let inv = invert_pair(&v, Pair::Motors13, 100.0, 0.0);
    assert!(inv.saturated && inv.speeds[2] == v.max_rotor_speed_rad_s);
    let inv = invert_pair(&v, Pair::Motors24, f64::NAN, 0.0);
    assert!(inv.saturated && inv.speeds.iter().all(|w| *w == 0.0));
}

#[test]
fn quad_mixer_round_trips() {
    for v in frames() {
        let tau = Vector3::new(0.05, -0.08, 0.01);
        let q = invert_quad(&v, 13.0, &tau);
        assert!(!q.saturated);
        let (u, t) = wrench(&v, &q.speeds, &[true; 4]);
        assert!((u - 13.0).abs() < 1e-9 && (t - tau).norm() < 1e-9, "{t:?}");
    }
}

/// The controllable angle's (the pair frame's pitch) acceleration, by finite differences of the
/// drag-free plant.
fn plant_angle_accel(v: &Vehicle, s: &State, speeds: &[f64; 4], pair: Pair) -> f64 {
    let mut v = v.clone();
    v.translational_drag_n_s_m = [0.0; 3];
    v.rotational_drag_n_m_s = [0.0; 3];
    let h = 1e-4;
    let rate_at = |dt: f64| {
        let mut p = Plant::new(v.clone(), *s, false);
        if dt != 0.0 {
            // Integrate backwards or forwards by tiny RK4 steps.
            for _ in 0..10 {
                p.step(speeds, dt / 10.0);
            }
        }
        let st = pair.frame(&v).state_in(p.state());
        euler_rates(&st.euler(), &st.body_rates).y
    };
    (rate_at(h) - rate_at(-h)) / (2.0 * h)
}

#[test]
fn affine_model_matches_the_plant() {
    for v in frames() {
        let inertia = Vector3::from(v.inertia_kg_m2);
        for pair in [Pair::Motors13, Pair::Motors24] {
            let f = pair.frame(&v);
            for (att, w, u, tau) in [
                ([0.1, -0.2, 0.7], [0.3, -0.5, 7.0], 12.0, 0.2),
                ([-0.25, 0.15, -2.0], [-1.0, 0.8, -6.5], 11.0, -0.4),
                ([0.0, 0.0, 0.0], [0.0, 0.0, 3.0], 12.26, 0.0),
            ] {
                let s = State {
                    position: Vector3::zeros(),
                    velocity: Vector3::zeros(),
                    attitude: UnitQuaternion::from_euler_angles(att[0], att[1], att[2]),
                    body_rates: Vector3::from(w),
                };
                let speeds = invert_pair(&v, pair, u, tau).speeds;
                let active = Motor::ALL.map(|m| pair.is_active(m));
                let (u_real, torque) = wrench(&v, &speeds, &active);
                let ps = f.state_in(&s);
                let torque = f.vector_in(&torque);
                let e = ps.euler();
                let rates = euler_rates(&e, &ps.body_rates);
                let (a, b) = affine::model(&inertia, &e, &rates, &ps.body_rates, torque.z);
                let model = a + b * torque.y;
                let fd = plant_angle_accel(&v, &s, &speeds, pair);
                assert!((u_real - u).abs() < 1e-9);
                assert!(
                    (model - fd).abs() < 1e-4 * (1.0 + fd.abs()),
                    "{pair:?} model {model} vs finite difference {fd}"
                );
            }
        }
    }
}

#[test]
fn torque_free_rotation_conserves_angular_momentum() {
    let mut v = pelican();
    v.translational_drag_n_s_m = [0.0; 3];
    v.rotational_drag_n_m_s = [0.0; 3];
    let s = State {
        position: Vector3::zeros(),
        velocity: Vector3::zeros(),
        attitude: UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0),
        body_rates: Vector3::new(2.0, -1.5, 7.0),
    };
    let inertia = Vector3::from(v.inertia_kg_m2);
    let momentum = |s: &State| s.attitude * inertia.component_mul(&s.body_rates);
    let energy = |s: &State| 0.5 * s.body_rates.dot(&inertia.component_mul(&s.body_rates));
    let mut p = Plant::new(v, s, false);
    for i in 0..4 {
        p.set_health(i, MotorHealth::Off);
    }
    let (l0, e0) = (momentum(&s), energy(&s));
    for _ in 0..10_000 {
        p.step(&[0.0; 4], 1e-3);
    }
    let s1 = *p.state();
    let dl = (momentum(&s1) - l0).norm() / l0.norm();
    let de = (energy(&s1) - e0).abs() / e0;
    // RK4 at 1 kHz on rates of a few rad/s: errors ~ (ωh)^4 per step, far below 1e-9 over 10 s.
    assert!(
        dl < 1e-9 && de < 1e-9,
        "momentum drift {dl:e}, energy drift {de:e}"
    );
}

#[test]
fn failed_motors_give_no_thrust_and_no_torque() {
    let v = pelican();
    let mut p = Plant::new(
        v.clone(),
        State::at_rest(Vector3::new(0.0, 0.0, -10.0)),
        false,
    );
    p.set_health(0, MotorHealth::Off);
    p.set_health(1, MotorHealth::PropLost);
    p.set_health(2, MotorHealth::Off);
    p.set_health(3, MotorHealth::PropLost);
    p.step(&[600.0; 4], 0.01);
    // Free fall against linear drag: vz = (g·m/Fp)(1 − e^(−Fp·t/m)).
    let s = p.state();
    let k = v.translational_drag_n_s_m[2] / v.mass_kg;
    let exact = 9.81 / k * (1.0 - (-k * 0.01f64).exp());
    // One RK4 step of 10 ms: local error ≈ (k·h)⁵/120·g/k ≈ 2e-9 m/s.
    assert!(
        (s.velocity.z - exact).abs() < 1e-8,
        "{} vs {exact}",
        s.velocity.z
    );
    assert!(s.body_rates.norm() < 1e-12);
    assert_eq!(p.rotor_speeds(), &[0.0, 600.0, 0.0, 600.0]);
    assert_eq!(p.motor_current_a(1), v.esc.no_load_current_a);
}

#[test]
fn plant_clamps_and_counts_bad_commands() {
    let v = pelican();
    let mut p = Plant::new(v, State::at_rest(Vector3::new(0.0, 0.0, -10.0)), false);
    p.step(&[f64::NAN, -5.0, 2000.0, 500.0], 0.001);
    assert_eq!(p.rotor_speeds(), &[0.0, 0.0, 940.0, 500.0]);
    assert_eq!(p.counters().nan, 1);
    assert_eq!(p.counters().clamped, 2);
}

#[test]
fn ground_stops_a_falling_vehicle_and_records_touchdown() {
    let v = pelican();
    let mut p = Plant::new(v, State::at_rest(Vector3::new(0.0, 0.0, -0.2)), true);
    for _ in 0..1000 {
        p.step(&[0.0; 4], 0.001);
    }
    assert!(p.on_ground());
    assert_eq!(p.state().position.z, 0.0);
    let vz = p.touchdown_speed().expect("touched down");
    // Fall of 0.2 m against linear drag, integrated finely; contact is seen within one 1 ms step.
    let k = 5.0 / 1.25;
    let (mut z, mut w) = (0.0f64, 0.0f64);
    while z < 0.2 {
        w += (9.81 - k * w) * 1e-6;
        z += w * 1e-6;
    }
    assert!((vz - w).abs() < 0.01 * w, "touchdown speed {vz} vs {w}");
}
