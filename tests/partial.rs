//! Partial failures (issue 10): a damaged propeller that keeps 40 % of its thrust, struck in
//! hover and while moving, ends DEGRADED (a quadrotor) and landed; a full loss is judged and
//! flown exactly as with the partial path off (same detection time, same flight) unless its
//! noise opened a pending judgement (none in the runs flown here; `config/detector.toml`'s
//! `pending_sigmas`); a small load's damage is judged on the samples after the detection.
use birotor::flight::supervisor::Mode;
use birotor::sim::campaign::run::{fly, Outcome, RunResult};
use birotor::sim::campaign::sample::{sample, RunInputs};
use birotor::sim::campaign::spec::{FailKind, Spec};
use birotor::sim::mismatch::Factors;
use std::path::Path;

fn spec(file: &str) -> Spec {
    Spec::load(Path::new(file), &[]).unwrap_or_else(|e| panic!("{file}: {e}"))
}

/// A run of `spec` with motor `motor` failing `kind`: hovering at 10 m, or 3 s into a 20 m
/// flight north (at the quad's 3 m/s cruise by then).
fn inputs(spec: &Spec, motor: u8, kind: FailKind, k: f64, moving: bool) -> RunInputs {
    let mut i = sample(spec, 1, u64::from(motor));
    i.start_m = [0.0, 0.0, -10.0];
    i.heading_deg = 0.0;
    i.setpoint_m = if moving {
        [20.0, 0.0, -10.0]
    } else {
        [0.0, 0.0, -10.0]
    };
    i.failure_after_s = if moving { 3.0 } else { 1.0 };
    i.motor = motor;
    i.kind = kind;
    i.thrust_fraction = k;
    i.wind_m_s = 1.0;
    i.gust_m_s = 0.0;
    i.latency_s = 0.01;
    i.mismatch = Factors::default();
    i
}

#[test]
fn degraded_is_mode_5_and_critical() {
    assert_eq!(Mode::Degraded.number(), 5);
    assert_eq!(Mode::from_number(5), Some(Mode::Degraded));
    assert!(Mode::ALL.contains(&Mode::Degraded));
    assert_eq!(Mode::Degraded.name(), "DEGRADED");
}

#[test]
fn a_40_percent_partial_in_hover_and_moving_ends_degraded_and_landed() {
    let s = spec("config/campaign-partial.toml");
    for moving in [false, true] {
        for motor in 1..=4 {
            let r = fly(&s, &inputs(&s, motor, FailKind::Partial, 0.4, moving));
            let what = format!("motor {motor}, moving {moving}: {r:?}");
            assert!(r.degraded, "not DEGRADED: {what}");
            assert_eq!(r.escalation, "", "escalated: {what}");
            assert_eq!(r.outcome, Outcome::Landed, "{what}");
            assert!(r.detected && !r.false_alarm, "{what}");
            // The motion cue sees 60 % of a full loss's 19 rad/s² within a few tens of ms.
            let d = r.detection_latency_ms.expect("detected");
            assert!(d < 100.0, "{what}");
            // A quadrotor's landing where it is: the braking from 3 m/s at the quad's 2 m/s²
            // is 2.3 m; the hold, 1 m of wind drift at most.
            let limit = if moving { 4.0 } else { 1.0 };
            assert!(r.max_distance_m.expect("failed") < limit, "{what}");
            // It stays a quadrotor within its own 30° limit (plus the failure's transient).
            assert!(r.max_tilt_deg.expect("failed") < 40.0, "{what}");
            assert!(r.touchdown_speed_m_s.expect("landed") < 1.0, "{what}");
        }
    }
}

/// The same run with the `[partial]` section removed from the detector file.
fn without_partial(s: &Spec) -> Spec {
    let mut s = s.clone();
    assert!(
        s.controller.detector.partial.is_some(),
        "shipped with [partial]"
    );
    s.controller.detector.partial = None;
    s
}

fn same(a: &RunResult, b: &RunResult, what: &str) {
    assert!(
        !a.degraded && !b.degraded,
        "a full loss judged damaged: {what}"
    );
    assert_eq!(a.detection_latency_ms, b.detection_latency_ms, "{what}");
    assert_eq!(a, b, "{what}");
}

#[test]
fn a_full_loss_is_not_delayed_by_the_partial_path() {
    let s = spec("config/campaign.toml");
    let off = without_partial(&s);
    for kind in [FailKind::Off, FailKind::Prop] {
        for moving in [false, true] {
            for motor in 1..=4 {
                let i = inputs(&s, motor, kind, 0.0, moving);
                let what = format!("{kind:?} motor {motor} moving {moving}");
                let (a, b) = (fly(&s, &i), fly(&off, &i));
                assert!(a.detected, "{what}");
                same(&a, &b, &what);
            }
        }
    }
    // And sampled runs of the campaign (seed 3; the campaigns are judged on 424242 and 777),
    // on both vehicles: every one flies exactly as without the partial path.
    for file in ["config/campaign.toml", "config/campaign-x450.toml"] {
        let s = spec(file);
        let off = without_partial(&s);
        for k in 0..24 {
            let i = sample(&s, 3, k);
            let (a, b) = (fly(&s, &i), fly(&off, &i));
            same(&a, &b, &format!("{file} run {k}"));
        }
    }
}

#[test]
fn below_the_flyable_floor_it_is_the_birotor_emergency() {
    // 10 % left: below 1.25 × the Pelican's 19.3 % hover fraction, the quadrotor cannot fly it.
    let s = spec("config/campaign-partial.toml");
    let r = fly(&s, &inputs(&s, 2, FailKind::Partial, 0.1, false));
    assert!(r.detected && !r.degraded, "{r:?}");
    assert_eq!(r.outcome, Outcome::Landed, "{r:?}");
}

#[test]
fn the_slower_path_names_a_damaged_propeller_no_full_loss_cue_sees() {
    use birotor::flight::detector::{Cause, Detector, DetectorConfig, EscSample};
    use birotor::flight::vehicle::Vehicle;
    let v: Vehicle = birotor::config::load(Path::new("config/pelican.toml")).expect("pelican");
    let cfg: DetectorConfig =
        birotor::config::load(Path::new("config/detector.toml")).expect("detector.toml");
    let persistence = cfg.partial.expect("[partial]").cue_persistence_s;
    let hover = (v.weight_n() / (4.0 * v.thrust_coefficient_n_s2)).sqrt();
    let i0 = v.esc.no_load_current_a;
    let load = v.expected_current_a(hover) - i0;
    // ESC samples at 100 Hz for 2 s of hover: motor 2 draws `fraction` of its load.
    let run = |fraction: f64| {
        let mut det = Detector::new(&cfg, &v);
        let cmd = [hover; 4];
        for k in 1..=200u64 {
            let mut current = [i0 + 0.9 * load; 4];
            current[1] = i0 + fraction * load;
            let s = EscSample {
                time_us: k * 10_000,
                speed_rad_s: [hover; 4],
                current_a: current,
            };
            if let Some(d) = det.update(&cmd, &s) {
                return Some((d, k * 10_000));
            }
        }
        None
    };
    // 45 % of the load (of the thrust): named after the persistence, as damaged.
    let (d, t) = run(0.45).expect("named");
    assert_eq!((d.motor.number(), d.cause), (2, Cause::Damaged));
    let after = t as f64 * 1e-6 - 0.01;
    assert!(
        after >= persistence && after <= persistence + 0.02,
        "{after}"
    );
    // A healthy motor 10 % below the model's current (the campaign's torque mismatch): nothing.
    assert!(run(0.9).is_none());
    // A lost propeller's no-load current is the current cue's, a full loss.
    let (d, _) = run(0.0).expect("named");
    assert_eq!(d.cause, Cause::CurrentCollapse);
}

/// Descents of campaign-partial.toml (seed 5): the rotor's load is too small for one ESC sample
/// to tell the damaged propeller from a lost one's noise. Judged on the next samples, they stay a
/// quadrotor and land; judged on the one sample (the pending gate at the 5 σ one: no pending),
/// they were flown as a birotor.
#[test]
fn a_damaged_propeller_at_a_small_load_is_judged_on_the_next_samples() {
    let s = spec("config/campaign-partial.toml");
    let mut one = s.clone();
    let p = one.controller.detector.partial.as_mut().expect("[partial]");
    p.pending_sigmas = p.noise_sigmas;
    for k in [5, 17] {
        let i = sample(&s, 5, k);
        let r = fly(&s, &i);
        let what = format!("run {k}: {r:?}");
        assert!(r.failure_climb_m_s.expect("failed") < -1.0, "{what}");
        assert!(r.degraded && r.escalation.is_empty(), "{what}");
        assert_eq!(r.outcome, Outcome::Landed, "{what}");
        assert_eq!(r.emergency_latency_ms, None, "{what}");
        let b = fly(&one, &i);
        assert!(
            !b.degraded && b.emergency_latency_ms.is_some(),
            "run {k}: {b:?}"
        );
        // The same detection; only the judgement differs.
        assert_eq!(r.detection_latency_ms, b.detection_latency_ms, "run {k}");
    }
}

/// A pending judgement the samples do not settle is the full loss after `max_pending_s`: the
/// birotor emergency, landed (campaign-partial.toml seed 5 run 1615, 36 % left, descending).
#[test]
fn an_unsettled_judgement_is_a_full_loss_in_bounded_time() {
    let s = spec("config/campaign-partial.toml");
    let wait_ms = s
        .controller
        .detector
        .partial
        .expect("[partial]")
        .max_pending_s
        * 1000.0;
    let r = fly(&s, &sample(&s, 5, 1615));
    assert!(r.degraded && r.escalation == "evidence", "{r:?}");
    assert_eq!(r.outcome, Outcome::Landed, "{r:?}");
    let d = r.detection_latency_ms.expect("detected");
    let e = r.emergency_latency_ms.expect("birotor");
    // Judged at the first ESC sample or control step at or after the wait: within one period.
    assert!(e - d >= wait_ms && e - d <= wait_ms + 10.0, "{d} {e}");
}
