//! The README's demo matrix: every combination of law (pid, backstepping), failed motor (1–4) and
//! failure (motor off, propeller lost) flown by the real `birotor demo` (SITL and daemon on
//! loopback UDP, lockstep), asserting the figures the README gives for it.
use std::path::Path;
use std::process::Command;

#[derive(Debug, Clone)]
struct Run {
    law: &'static str,
    motor: u8,
    failure: &'static str,
    detection_ms: f64,
    landing_error_m: f64,
    touchdown_m_s: f64,
    max_tilt_deg: f64,
}

fn demo(out: &Path, law: &'static str, motor: u8, failure: &'static str) -> Run {
    let o = Command::new(env!("CARGO_BIN_EXE_birotor"))
        .args(["demo", "--law", law, "--motor", &motor.to_string()])
        .args(["--failure", failure, "--out"])
        .arg(out)
        .output()
        .expect("run birotor demo");
    let what = format!("demo --law {law} --motor {motor} --failure {failure}");
    assert!(
        o.status.success(),
        "{what}: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let j: serde_json::Value = serde_json::from_str(&text).expect("summary.json is JSON");
    let num = |k: &str| {
        j[k].as_f64()
            .unwrap_or_else(|| panic!("{what}: {k} missing in {text}"))
    };
    assert_eq!(j["final_mode"], "LANDED", "{what}: {text}");
    assert_eq!(j["law"], law, "{what}");
    Run {
        law,
        motor,
        failure,
        detection_ms: num("detection_latency_ms"),
        landing_error_m: num("landing_error_m"),
        touchdown_m_s: num("touchdown_speed_m_s"),
        max_tilt_deg: num("max_tilt_deg"),
    }
}

#[test]
fn every_law_motor_and_failure_lands_with_the_readme_figures() {
    let dir = tempfile::tempdir().unwrap();
    let mut runs = Vec::new();
    for law in ["pid", "backstepping"] {
        for motor in 1..=4u8 {
            for failure in ["off", "prop"] {
                let r = demo(dir.path(), law, motor, failure);
                // README: "detection 40 ms (off) or 110 ms (propeller)". Detection is judged once
                // per 10 ms control period in vehicle time, so the figure is exact in lockstep.
                let want = if failure == "off" { 40.0 } else { 110.0 };
                assert_eq!(r.detection_ms, want, "{r:?}");
                // README: "landing error 0.009–0.035 m" (figures rounded to the millimetre).
                assert!(
                    (0.0085..0.0355).contains(&r.landing_error_m),
                    "landing error: {r:?}"
                );
                // The touchdown bound every landing test uses.
                assert!(r.touchdown_m_s < 0.5, "touchdown: {r:?}");
                // Under the supervisor's 60° termination tilt (it did not terminate: LANDED).
                assert!(r.max_tilt_deg < 60.0, "{r:?}");
                runs.push(r);
            }
        }
    }
    // The vehicle is symmetric under a half turn about z: losing motor 3 is losing motor 1 seen
    // from behind, 4 is 2. The mirrored runs must agree (same plant, same law, mirrored), to well
    // under the landing tolerance.
    for a in &runs {
        if a.motor > 2 {
            continue;
        }
        let b = runs
            .iter()
            .find(|b| b.law == a.law && b.failure == a.failure && b.motor == a.motor + 2)
            .expect("mirror run");
        assert_eq!(a.detection_ms, b.detection_ms, "{a:?} vs {b:?}");
        assert!(
            (a.landing_error_m - b.landing_error_m).abs() < 1e-3,
            "{a:?} vs {b:?}"
        );
        assert!(
            (a.max_tilt_deg - b.max_tilt_deg).abs() < 0.5,
            "{a:?} vs {b:?}"
        );
    }
}
