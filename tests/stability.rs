//! README "Stability": the linearised sampled closed loop about the spinning hover (the same
//! computation as `birotor stability`), against the README's table: growth rates at the steady
//! spin (to the README's three decimals), the stable spin ranges of the sweep (which justify
//! `pid_engage_spin_rad_s`), and the chapter PID losing the long hover when the table says.
use birotor::flight::law::LawKind;
use birotor::flight::motor::Motor;
use birotor::sim::run::run;
use birotor::sim::scenario::Scenario;
use birotor::sim::stability::{linearise, steady_spin};
use std::path::Path;

fn hover(motor: u8, chapter_gains: bool) -> Scenario {
    let mut s = Scenario::load(Path::new("config/hover.toml")).expect("hover.toml");
    if chapter_gains {
        s.laws = Scenario::load(Path::new("config/case-study.toml"))
            .expect("case-study.toml")
            .laws;
    }
    s.failed_motor = Motor::new(motor).expect("motor 1-4");
    s.initial.body_rates_rad_s[2] = steady_spin(&s);
    s
}

/// Growth rate (1/s) of the dominant mode with the spin made `w` by scaling Fo_z, as the
/// `birotor stability` sweep does.
fn growth_at(s: &Scenario, law: LawKind, w: f64) -> f64 {
    let mut t = s.clone();
    t.vehicle.rotational_drag_n_m_s[2] *= steady_spin(s).abs() / w;
    linearise(&t, law).growth_rate_per_s
}

const SWEEP: [f64; 9] = [3.0, 4.0, 5.0, 5.5, 6.0, 7.0, 8.0, 10.0, 12.0];

#[test]
fn growth_rates_at_the_steady_spin_match_the_table() {
    use LawKind::*;
    // (law, motor failed, chapter gains, README figure); motor 2 lost flies 1+3, motor 1 lost 2+4.
    for (law, motor, chapter, want) in [
        (Pid, 2, true, 0.151),
        (Pid, 1, true, 0.239),
        (Backstepping, 2, true, -0.117),
        (Backstepping, 1, true, -0.117),
        (Pid, 2, false, -0.124),
        (Pid, 1, false, -0.124),
    ] {
        let s = hover(motor, chapter);
        let got = linearise(&s, law).growth_rate_per_s;
        assert!(
            (got - want).abs() <= 0.0005 + 1e-9,
            "{law:?} motor {motor} chapter {chapter}: growth {got:+.4} /s, README {want:+.3}"
        );
    }
}

#[test]
fn default_pid_is_stable_from_4_to_12_rad_s_and_unstable_at_3() {
    // The justification of `pid_engage_spin_rad_s` (6.5 rad/s, inside the stable range with a
    // margin) and of flying the spin-up with backstepping.
    for motor in [2, 1] {
        let s = hover(motor, false);
        for w in SWEEP {
            let g = growth_at(&s, LawKind::Pid, w);
            if w < 4.0 {
                assert!(
                    g > 0.0,
                    "motor {motor} spin {w}: growth {g:+.4} should be > 0"
                );
            } else {
                assert!(
                    g < 0.0,
                    "motor {motor} spin {w}: growth {g:+.4} should be < 0"
                );
            }
        }
    }
}

#[test]
fn backstepping_is_stable_over_the_whole_sweep() {
    for motor in [2, 1] {
        let s = hover(motor, false);
        for w in SWEEP {
            let g = growth_at(&s, LawKind::Backstepping, w);
            assert!(g < 0.0, "motor {motor} spin {w}: growth {g:+.4}");
        }
    }
}

#[test]
fn chapter_pid_is_unstable_over_the_sweep_but_one_dip() {
    // 2+4: no stable spin; 1+3: none but an isolated dip at 5 rad/s (−0.014).
    for motor in [2, 1] {
        let s = hover(motor, true);
        for w in SWEEP {
            let g = growth_at(&s, LawKind::Pid, w);
            if motor == 2 && w == 5.0 {
                assert!(
                    (g + 0.014).abs() <= 0.0005 + 1e-9,
                    "1+3 at 5 rad/s: {g:+.4}"
                );
            } else {
                assert!(g > 0.0, "motor {motor} spin {w}: growth {g:+.4}");
            }
        }
    }
}

#[test]
fn chapter_pid_loses_the_300_s_hover_when_the_table_says() {
    // README: lost at t = 21 s (1+3) and t = 19.4 s (2+4), tilt past 30°; figures to the
    // second. (2+4 was lost at 20 s when it flew its own roll copy of the law; in the pair
    // frame, issue 12, the same 1° upset lies along another direction of the pair.)
    for (motor, lost_at) in [(2, 21.0), (1, 19.4)] {
        let m = run(&hover(motor, true), LawKind::Pid).summary;
        assert!(m.diverged, "motor {motor}: {m:?}");
        assert!(
            (m.duration_s - lost_at).abs() <= 0.5,
            "motor {motor}: lost at {} s, README {lost_at} s",
            m.duration_s
        );
    }
}
