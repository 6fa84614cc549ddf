//! The chapter's case study reproduced (SPEC §6), its variants, the long hover with the shipped
//! defaults, the handover envelope and determinism.
#![allow(clippy::needless_range_loop)] // per-axis checks index several arrays
use birotor::flight::law::LawKind;
use birotor::flight::motor::Motor;
use birotor::sim::envelope;
use birotor::sim::report::write_csv;
use birotor::sim::run::{run, Summary};
use birotor::sim::scenario::Scenario;
use std::path::Path;

fn scenario(f: &str) -> Scenario {
    Scenario::load(Path::new(f)).unwrap_or_else(|e| panic!("{f}: {e}"))
}

/// Within ±10 % or ±2 mm of SPEC §6's figure, whichever is larger.
fn near(got: f64, want: f64) -> bool {
    (got - want).abs() <= (0.1 * want).max(0.002)
}

fn check_case(s: &Summary, want: [f64; 3], spin_sign: f64) {
    for i in 0..3 {
        assert!(
            near(s.max_abs_error_m[i], want[i]),
            "{} {} axis {i}: max |e| {} vs SPEC {}",
            s.scenario,
            s.controller,
            s.max_abs_error_m[i],
            want[i]
        );
    }
    assert!(!s.diverged);
    assert_eq!(s.saturated_fraction, 0.0, "no motor saturates");
    // README "The case study": steady spin ±6.99 rad/s, final error < 0.2 mm, motor speeds
    // 534–584 rad/s, controlled-angle error 0.83–0.89°; bounds are those figures' rounding.
    let spin = spin_sign * s.mean_yaw_rate_last_5s_rad_s;
    assert!((6.985..6.995).contains(&spin), "steady spin {spin}");
    assert!(s.final_error_m < 2e-4, "final error {}", s.final_error_m);
    assert!(
        s.motor_speed_min_rad_s >= 533.5 && s.motor_speed_max_rad_s < 584.5,
        "motor speeds {}–{} rad/s",
        s.motor_speed_min_rad_s,
        s.motor_speed_max_rad_s
    );
    assert!(
        (0.825..0.895).contains(&s.max_attitude_error_deg),
        "controlled-angle error {}°",
        s.max_attitude_error_deg
    );
}

#[test]
fn case_study_reproduces_the_spec_figures() {
    let s = scenario("config/case-study.toml");
    let pid = run(&s, LawKind::Pid).summary;
    let bs = run(&s, LawKind::Backstepping).summary;
    check_case(&pid, [0.032, 0.005, 0.061], 1.0);
    check_case(&bs, [0.152, 0.073, 0.102], 1.0);
}

#[test]
fn roll_pair_lands_as_well() {
    let s = scenario("config/case-study-roll.toml");
    check_case(&run(&s, LawKind::Pid).summary, [0.003, 0.013, 0.061], -1.0);
    check_case(
        &run(&s, LawKind::Backstepping).summary,
        [0.018, 0.170, 0.102],
        -1.0,
    );
}

#[test]
fn printed_fo_fails_and_says_so() {
    // Fo = diag{1,1,2} leaves a 0.27 rad/s spin (SPEC §2): both laws lose the landing.
    let s = scenario("config/case-study-printed-fo.toml");
    for law in [LawKind::Pid, LawKind::Backstepping] {
        let m = run(&s, law).summary;
        assert!(
            m.diverged,
            "{law:?} with the printed Fo was expected to diverge: {m:?}"
        );
        assert!(m.mean_yaw_rate_last_5s_rad_s < 1.0);
    }
}

#[test]
fn runs_are_bit_identical() {
    let s = scenario("config/case-study.toml");
    let dir = tempfile::tempdir().unwrap();
    for law in [LawKind::Pid, LawKind::Backstepping] {
        let a = dir.path().join("a.csv");
        let b = dir.path().join("b.csv");
        write_csv(&a, &run(&s, law)).unwrap();
        write_csv(&b, &run(&s, law)).unwrap();
        let (a, b) = (std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
        assert!(a.len() > 100_000);
        assert_eq!(a, b);
    }
}

#[test]
fn chapter_pid_gains_lose_a_long_hover() {
    // SPEC §7: not asymptotically stable; from a 1° upset the hover is lost well inside 300 s.
    let mut s = scenario("config/hover.toml");
    s.laws = scenario("config/case-study.toml").laws;
    let m = run(&s, LawKind::Pid).summary;
    assert!(m.diverged && m.duration_s < 100.0, "{m:?}");
}

#[test]
fn defaults_hold_a_300_s_spinning_hover() {
    for motor in [2u8, 1, 4, 3] {
        let mut s = scenario("config/hover.toml");
        s.failed_motor = Motor::new(motor).expect("motor 1-4");
        s.initial.body_rates_rad_s[2] = s.pair().spin_sign() * 6.99;
        for law in [LawKind::Pid, LawKind::Backstepping] {
            let r = run(&s, law);
            let m = &r.summary;
            assert!(
                !m.diverged && m.duration_s >= 300.0,
                "motor {motor} {law:?}: {m:?}"
            );
            assert!(
                m.max_tilt_deg < 5.0,
                "motor {motor} {law:?}: tilt {}",
                m.max_tilt_deg
            );
            let err = m.max_abs_error_m.iter().map(|e| e * e).sum::<f64>().sqrt();
            assert!(err < 0.1, "motor {motor} {law:?}: error {err}");
            // And it has settled: the last minute is quiet.
            let late = r
                .rows
                .iter()
                .filter(|x| x.t > 240.0)
                .map(|x| x.tilt_total)
                .fold(0.0, f64::max);
            assert!(
                late.to_degrees() < 0.5,
                "motor {motor} {law:?}: late tilt {}",
                late.to_degrees()
            );
        }
    }
}

#[test]
fn defaults_land_within_twice_the_chapter_gains_errors() {
    let chapter = scenario("config/case-study.toml");
    let mut defaults = chapter.clone();
    defaults.laws = scenario("config/hover.toml").laws;
    for law in [LawKind::Pid, LawKind::Backstepping] {
        let c = run(&chapter, law).summary;
        let d = run(&defaults, law).summary;
        assert!(!d.diverged && d.saturated_fraction == 0.0);
        for i in 0..3 {
            assert!(
                d.max_abs_error_m[i] <= 2.0 * c.max_abs_error_m[i],
                "{law:?} axis {i}: {} vs chapter {}",
                d.max_abs_error_m[i],
                c.max_abs_error_m[i]
            );
        }
    }
}

#[test]
fn defaults_keep_a_margin_on_628_rad_s_rotors() {
    let s = scenario("config/case-study-628.toml");
    for law in [LawKind::Pid, LawKind::Backstepping] {
        let m = run(&s, law).summary;
        assert!(!m.diverged && m.saturated_fraction == 0.0, "{law:?}: {m:?}");
        assert!(m.motor_speed_max_rad_s < 600.0);
    }
}

#[test]
fn backstepping_recovers_from_the_level_handover_envelope() {
    // The part of the envelope the README claims for the daemon's default law: spin 0 or 1 rad/s,
    // level, a 3 rad/s rate about the controllable axis or none, hovering or at 2 m/s in any
    // of four directions, on all four failures.
    let mut s = scenario("config/envelope.toml");
    let g = s.envelope.as_mut().unwrap();
    g.failed_motors = Motor::ALL.to_vec();
    g.tilts_deg = vec![0.0];
    g.speed_directions_deg = vec![0.0, 90.0, 180.0, 270.0];
    let grid = g.clone();
    let cases = envelope::sweep(&s);
    let mut checked = 0;
    for c in cases.iter().filter(|c| c.law == "backstepping") {
        // The controllable axis: pitch (90° from x_b) for 1+3, roll (0°) for 2+4.
        let ctl = if matches!(c.failed_motor.number(), 2 | 4) {
            90.0
        } else {
            0.0
        };
        if c.rate_rad_s > 0.0 && (c.rate_direction_deg - ctl).rem_euclid(180.0) != 0.0 {
            continue;
        }
        checked += 1;
        assert!(envelope::judge(&grid, &c.summary), "{c:?}");
        let td = c.summary.touchdown.unwrap();
        // README "Handover envelope": lands within 3 mm of the planned point (worst 3.0 mm; the
        // bound is that figure's rounding). The envelope's own pass criterion,
        // `landing_tolerance_m`, is 0.2 m: far looser than what these cases achieve.
        assert!(
            td.horizontal_error_m < 0.0035,
            "landed {} m from the plan: {c:?}",
            td.horizontal_error_m
        );
        assert!(
            td.vertical_speed_m_s < 0.5,
            "touchdown at {} m/s",
            td.vertical_speed_m_s
        );
    }
    assert_eq!(checked, 4 * 2 * (1 + 2) * (1 + 4));
}
