//! Partial failures (issue 10): a damaged propeller that keeps 40 % of its thrust, struck in
//! hover and while moving, ends DEGRADED (a quadrotor) and landed; a full loss is judged and
//! flown exactly as with the partial path off (same detection time, same flight) unless its
//! ESC sample at the detection could not tell (from before the failure, or a small load's noise):
//! then the next samples reject it within `max_pending_total_s`, and the outcome is the same; a small
//! load's damage is judged on the samples after the detection.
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
            // At 6 A of load one sample tells, or the next: confirmed within one ESC period.
            let c = r.confirmation_latency_ms.expect("confirmed");
            assert!(c >= d && c <= d + 10.0, "{what}");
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

/// `a`, flown with the partial path, against `b`, without it: the same full loss. The one
/// difference allowed is a pending judgement (the detection's ESC sample could not tell: from
/// before the failure, or a small load's noise), flown DEGRADED until the next samples reject
/// it within `max_pending_total_s` (plus one ESC period): then the birotor emergency, and the same
/// outcome. Without that, the very same flight.
fn same(a: &RunResult, b: &RunResult, wait_ms: f64, what: &str) -> bool {
    assert!(!b.degraded, "{what}");
    assert_eq!(a.detection_latency_ms, b.detection_latency_ms, "{what}");
    if !a.degraded {
        assert_eq!(a, b, "{what}");
        return false;
    }
    assert_eq!(
        a.escalation, "evidence",
        "a full loss judged damaged: {what}"
    );
    assert_eq!(a.confirmation_latency_ms, None, "{what}");
    let d = a.detection_latency_ms.expect("detected");
    let e = a.emergency_latency_ms.expect("birotor");
    assert!(e - d <= wait_ms + 10.0, "{d} {e}: {what}");
    assert_eq!(a.outcome, b.outcome, "{what}");
    true
}

/// The longest a pending judgement waits (ms): `max_pending_total_s`.
fn wait_ms(s: &Spec) -> f64 {
    s.controller
        .detector
        .partial
        .expect("[partial]")
        .max_pending_total_s
        * 1000.0
}

#[test]
fn a_full_loss_waits_for_the_partial_path_only_on_an_undecided_sample() {
    let s = spec("config/campaign.toml");
    let off = without_partial(&s);
    let w = wait_ms(&s);
    let mut pending = 0;
    for kind in [FailKind::Off, FailKind::Prop] {
        for moving in [false, true] {
            for motor in 1..=4 {
                let i = inputs(&s, motor, kind, 0.0, moving);
                let what = format!("{kind:?} motor {motor} moving {moving}");
                let (a, b) = (fly(&s, &i), fly(&off, &i));
                assert!(a.detected, "{what}");
                pending += usize::from(same(&a, &b, w, &what));
            }
        }
    }
    // And sampled runs of the campaign (seed 3; the campaigns are judged on 424242 and 777),
    // on both vehicles.
    for file in ["config/campaign.toml", "config/campaign-x450.toml"] {
        let s = spec(file);
        let off = without_partial(&s);
        for k in 0..24 {
            let i = sample(&s, 3, k);
            let (a, b) = (fly(&s, &i), fly(&off, &i));
            pending += usize::from(same(&a, &b, w, &format!("{file} run {k}")));
        }
    }
    // About one full loss in ten waits (campaign.toml seed 11: 988 of 10,000); most fly as
    // before.
    assert!(pending <= 16, "{pending} of 56 pending");
}

#[test]
fn below_the_flyable_floor_it_is_the_birotor_emergency() {
    // 10 % left: below 1.25 × the Pelican's 19.3 % hover fraction, the quadrotor cannot fly it.
    let s = spec("config/campaign-partial.toml");
    let r = fly(&s, &inputs(&s, 2, FailKind::Partial, 0.1, false));
    assert!(r.detected, "{r:?}");
    // At most a pending judgement on a sample from before the failure, which the next rejects.
    if r.degraded {
        assert_eq!(r.escalation, "evidence", "{r:?}");
        let d = r.detection_latency_ms.expect("detected");
        let e = r.emergency_latency_ms.expect("birotor");
        assert!(e - d <= wait_ms(&s) + 10.0, "{r:?}");
    }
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

/// A pending judgement the samples do not settle is the full loss after `max_pending_s` of
/// samples that can tell (and `max_pending_total_s` at the most): the birotor emergency, landed
/// (campaign-partial.toml seed 5 run 2859, 32 % left, descending at 1.5 m/s).
#[test]
fn an_unsettled_judgement_is_a_full_loss_in_bounded_time() {
    let s = spec("config/campaign-partial.toml");
    let p = s.controller.detector.partial.expect("[partial]");
    let r = fly(&s, &sample(&s, 5, 2859));
    assert!(r.degraded && r.escalation == "evidence", "{r:?}");
    assert_eq!(r.outcome, Outcome::Landed, "{r:?}");
    let d = r.detection_latency_ms.expect("detected");
    let e = r.emergency_latency_ms.expect("birotor");
    // Judged at the first ESC sample or control step at or after the wait: within one period.
    assert!(
        e - d >= p.max_pending_s * 1e3 && e - d <= p.max_pending_total_s * 1e3 + 10.0,
        "{d} {e}"
    );
}

/// The motion cue sees a damaged propeller before the 100 Hz telemetry shows it: the named
/// motor's newest ESC sample may be from before the failure and read healthy. That sample
/// decides nothing; the next one does, and the vehicle stays a quadrotor and lands.
/// campaign-partial.toml seed 5, runs detected within 5-9 ms, level, climbing at 2.7 and
/// 2.6 m/s and descending at 0.9 m/s: with the detection's sample deciding, each was flown as a
/// birotor.
#[test]
fn a_damaged_propeller_seen_before_its_telemetry_stays_a_quadrotor() {
    let s = spec("config/campaign-partial.toml");
    for k in [30, 41, 102, 53] {
        let r = fly(&s, &sample(&s, 5, k));
        let what = format!("run {k}: {r:?}");
        assert!(r.degraded && r.escalation.is_empty(), "{what}");
        assert_eq!(r.outcome, Outcome::Landed, "{what}");
        let d = r.detection_latency_ms.expect("detected");
        assert!(d < 10.0, "{what}");
        // Confirmed on a later sample, within two ESC periods (one dropout).
        let c = r.confirmation_latency_ms.expect("confirmed");
        assert!(c > d && c <= d + 20.0, "{what}");
    }
}

/// While a judgement is open the quadrotor flies on as it was (with the sample's k̂); the stop
/// and the landing come with the confirmation. The stop's braking, begun at once, commanded the
/// damaged rotor of these descents to 0 (campaign-partial.toml seed 5 runs 93 and 132), where
/// its current tells nothing, and the judgement timed out into the birotor.
#[test]
fn an_open_judgement_flies_on_until_the_samples_settle_it() {
    let s = spec("config/campaign-partial.toml");
    for k in [93, 132] {
        let r = fly(&s, &sample(&s, 5, k));
        let what = format!("run {k}: {r:?}");
        assert!(r.failure_climb_m_s.expect("failed") < -1.0, "{what}");
        assert!(r.degraded && r.escalation.is_empty(), "{what}");
        assert_eq!(r.outcome, Outcome::Landed, "{what}");
        // Pending, then confirmed on the samples after the detection.
        let d = r.detection_latency_ms.expect("detected");
        let c = r.confirmation_latency_ms.expect("confirmed");
        assert!(c > d, "{what}");
    }
}

/// Samples of a rotor the quadrotor has commanded slow tell nothing and do not run the
/// judgement's clock: campaign-partial.toml seed 5 run 157 (a descent) is confirmed once its
/// load is back. With every sample on the clock (`max_pending_total_s` = `max_pending_s`) it
/// timed out into the birotor.
#[test]
fn samples_of_a_slowed_rotor_do_not_run_the_judgement_clock() {
    let s = spec("config/campaign-partial.toml");
    let mut wall = s.clone();
    let p = wall
        .controller
        .detector
        .partial
        .as_mut()
        .expect("[partial]");
    p.max_pending_total_s = p.max_pending_s;
    let i = sample(&s, 5, 157);
    let r = fly(&s, &i);
    assert!(r.degraded && r.escalation.is_empty(), "{r:?}");
    assert_eq!(r.outcome, Outcome::Landed, "{r:?}");
    let b = fly(&wall, &i);
    assert_eq!(b.escalation, "evidence", "{b:?}");
    assert_eq!(r.detection_latency_ms, b.detection_latency_ms);
}
