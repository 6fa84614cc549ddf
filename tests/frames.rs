//! Issue 12: any quadrotor. The "+" case study flown by the Pelican built as an X, the X450's
//! spinning hover and case study, and the demo on the X450 in PX4's, ArduPilot's and
//! Betaflight's motor orders, with the right rotors stopped on the right numbers.
use birotor::flight::law::LawKind;
use birotor::flight::motor::Motor;
use birotor::sim::run::run;
use birotor::sim::scenario::Scenario;
use std::path::Path;
use std::process::Command;

fn scenario(f: &str) -> Scenario {
    Scenario::load(Path::new(f)).unwrap_or_else(|e| panic!("{f}: {e}"))
}

#[test]
fn the_pelican_as_an_x_flies_the_plus_case_study_to_a_nanometre() {
    // Same rotors where they sat (yaw turned back by the 45° arm offset): the laws run in the
    // pair frame, the same frame in both, so only rounding separates the two trajectories.
    let plus = scenario("config/case-study.toml");
    let x = scenario("config/case-study-x.toml");
    assert_ne!(plus.vehicle.geometry(), x.vehicle.geometry());
    for law in [LawKind::Pid, LawKind::Backstepping] {
        let (a, b) = (run(&plus, law), run(&x, law));
        assert_eq!(a.rows.len(), b.rows.len());
        assert!(a.rows.len() > 1000);
        let worst = a
            .rows
            .iter()
            .zip(&b.rows)
            .flat_map(|(p, q)| (0..3).map(move |i| (p.position[i] - q.position[i]).abs()))
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "{law:?}: trajectories differ by {worst} m");
        assert_eq!(a.summary.diverged, b.summary.diverged);
    }
}

fn x450(f: &str) -> Scenario {
    let mut s = scenario(f);
    s.vehicle = scenario("config/hover-x450.toml").vehicle;
    s.laws = scenario("config/hover-x450.toml").laws;
    s
}

#[test]
fn the_x450_holds_a_300_s_spinning_hover_on_all_four_failures() {
    for motor in [2u8, 1, 4, 3] {
        let mut s = scenario("config/hover-x450.toml");
        s.failed_motor = Motor::new(motor).expect("motor 1-4");
        // Its steady spin (x450.toml: 7.0 rad/s), with the pair's sign.
        s.initial.body_rates_rad_s[2] = s.pair().spin_sign() * 6.99;
        for law in [LawKind::Pid, LawKind::Backstepping] {
            let r = run(&s, law);
            let m = &r.summary;
            assert!(
                !m.diverged && m.duration_s >= 300.0,
                "motor {motor} {law:?}: {m:?}"
            );
            // The bounds of tests/case_study.rs's Pelican hover.
            assert!(m.max_tilt_deg < 5.0, "motor {motor} {law:?}: {m:?}");
            let late = r
                .rows
                .iter()
                .filter(|x| x.t > 240.0)
                .map(|x| x.tilt_total)
                .fold(0.0, f64::max);
            assert!(
                late.to_degrees() < 0.5,
                "motor {motor} {law:?}: late {late}"
            );
        }
    }
}

#[test]
fn the_x450_lands_the_case_study_trajectory_on_both_pairs() {
    for f in ["config/case-study.toml", "config/case-study-roll.toml"] {
        let s = x450(f);
        for law in [LawKind::Pid, LawKind::Backstepping] {
            let m = run(&s, law).summary;
            assert!(!m.diverged, "{f} {law:?}: {m:?}");
            assert_eq!(m.saturated_fraction, 0.0, "{f} {law:?}");
            // Within the Pelican's chapter-gain errors (SPEC §6: 0.152, 0.170, 0.102 m at most).
            for e in m.max_abs_error_m {
                assert!(e < 0.17, "{f} {law:?}: {m:?}");
            }
            assert!(m.final_error_m < 1e-3, "{f} {law:?}: {m:?}");
        }
    }
}

/// `birotor demo` on the X450 in `order`, every propeller `reversed` or not (a vehicle file
/// beside the output that includes config/x450.toml and sets both); its summary.json.
fn demo(dir: &Path, order: &str, reversed: bool, motor: u8, failure: &str) -> serde_json::Value {
    let vehicle = dir.join(format!("x450-{order}-{reversed}.toml"));
    let base = std::fs::canonicalize("config/x450.toml").expect("config/x450.toml");
    let text = format!(
        "file = {:?}\n[frame]\norder = {order:?}\nreversed = {reversed}\n",
        base.to_string_lossy()
    );
    std::fs::write(&vehicle, text).expect("write vehicle");
    let out = dir.join(format!("{order}-{reversed}-{motor}-{failure}"));
    let m = motor.to_string();
    let o = Command::new(env!("CARGO_BIN_EXE_birotor"))
        .args(["demo", "--motor", &m, "--failure", failure, "--vehicle"])
        .arg(&vehicle)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run birotor demo");
    let text = std::fs::read_to_string(out.join("summary.json"))
        .unwrap_or_else(|e| panic!("{order} {motor} {failure}: no summary ({e}): {o:?}"));
    serde_json::from_str(&text).expect("summary.json")
}

#[test]
fn the_x450_demo_lands_every_failure_in_every_motor_order_and_spin_sense() {
    // Opposite motors in each autopilot's own numbering, from its documentation (not from the
    // code): PX4 quad_x.toml and ArduPilot MOTOR_FRAME_TYPE_X: 1 front-right / 2 rear-left,
    // 3 front-left / 4 rear-right; ArduPilot MOTOR_FRAME_TYPE_BF_X (Betaflight): 1 rear-right /
    // 4 front-left, 2 front-right / 3 rear-left.
    let opposite = |order: &str, m: u8| -> u8 {
        match (order, m) {
            ("betaflight", m) => 5 - m,
            (_, 1) => 2,
            (_, 2) => 1,
            (_, 3) => 4,
            (_, _) => 3,
        }
    };
    let dir = tempfile::tempdir().unwrap();
    // And PX4's order with every propeller reversed: the birotor spins the other way.
    for (order, reversed) in [
        ("px4", false),
        ("ardupilot", false),
        ("betaflight", false),
        ("px4", true),
    ] {
        for motor in 1..=4u8 {
            for failure in ["off", "prop"] {
                let j = demo(dir.path(), order, reversed, motor, failure);
                let what = format!("{order} reversed {reversed} motor {motor} {failure}: {j}");
                assert_eq!(j["final_mode"], "LANDED", "{what}");
                assert_eq!(j["detected_motor"], motor, "{what}");
                let mut want = [motor, opposite(order, motor)];
                want.sort_unstable();
                assert_eq!(j["stopped_motors"], serde_json::json!(want), "{what}");
                // The bounds of tests/demo_matrix.rs: detection in the first control period,
                // touchdown under 0.5 m/s, under the 60° termination tilt; the landing within
                // 0.1 m of the plan (measured 21 mm on the X450).
                assert_eq!(j["detection_latency_ms"], 10.0, "{what}");
                assert!(j["touchdown_speed_m_s"].as_f64().unwrap() < 0.5, "{what}");
                assert!(j["max_tilt_deg"].as_f64().unwrap() < 60.0, "{what}");
                assert!(j["landing_error_m"].as_f64().unwrap() < 0.1, "{what}");
            }
        }
    }
}
