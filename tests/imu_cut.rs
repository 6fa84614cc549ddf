//! A full loss named by the IMU cue is acted on at once, between control steps (issue 10): the
//! supervisor answers the detecting sample with the failed motor and its opposite off and the
//! surviving pair as it was, and the next step's law takes over from there.
use birotor::flight::detector::ImuSample;
use birotor::flight::state::State;
use birotor::flight::supervisor::{Event, Mode};
use birotor::sim::campaign::{run::supervisor, spec::Spec};
use nalgebra::Vector3;
use std::path::Path;

#[test]
fn a_lost_propeller_named_between_steps_cuts_its_pair_at_once() {
    let spec = Spec::load(Path::new("config/campaign-no-esc.toml"), &[]).expect("spec");
    let v = spec.controller.vehicle.clone();
    let g = v.gravity_m_s2;
    let hover = State::at_rest(Vector3::new(0.0, 0.0, -10.0));
    let period_us = 1_000_000 / u64::from(spec.rates.control_hz);
    let mut sup = supervisor(&spec);
    // Motor 2 (index 1) loses its propeller at 1.5 s: its thrust, a quarter of the weight, is
    // gone at once: −roll at thrust × arm / inertia (SPEC §9), the specific force a quarter of g
    // less.
    let fail_us = 1_500_000u64;
    let roll = v.weight_n() / 4.0 * v.arm_length_m / v.inertia_kg_m2[0];
    let sample = |t: u64| {
        let since = t.saturating_sub(fail_us) as f64 * 1e-6;
        let lost = if t > fail_us { g / 4.0 } else { 0.0 };
        ImuSample {
            time_us: t,
            gyro: Vector3::new(-roll * since, 0.0, 0.0),
            accel: Vector3::new(0.0, 0.0, -g + lost),
        }
    };
    let mut t = 0u64;
    let mut cut = None;
    'flight: for _ in 0..200 {
        let (last, _) = sup.step(t, &hover);
        // Five 500 Hz samples within the period, each handed over as it arrives.
        for k in 1..=5u64 {
            let ts = t + k * period_us / 5;
            let (now, ev) = sup.on_imu(&sample(ts));
            if let Some(c) = now {
                let named = ev.iter().find_map(|e| match e {
                    Event::Failure { detection, off, .. } => Some((detection.motor, *off)),
                    _ => None,
                });
                cut = Some((ts, last, c, named));
                break 'flight;
            }
            assert!(ev.is_empty(), "{ev:?} at {ts} µs without a command");
        }
        t += period_us;
    }
    let (at, last, c, named) = cut.expect("named between the steps");
    let (motor, off) = named.expect("a failure event with the cut");
    assert_eq!(motor.number(), 2);
    assert_eq!(off.map(|m| m.number()), Some(4));
    assert_eq!(sup.mode(), Mode::Emergency);
    // 19 rad/s² and a quarter of g: named within 12 ms of the loss (the gyro alone: ≈ 10 ms).
    assert!(
        at > fail_us && at - fail_us <= 12_000,
        "{} µs",
        at - fail_us
    );
    assert_eq!(c.speeds[1], 0.0);
    assert_eq!(c.speeds[3], 0.0);
    assert_eq!([c.speeds[0], c.speeds[2]], [last.speeds[0], last.speeds[2]]);
    assert!(
        last.speeds[0] > 300.0,
        "the pair was flying: {:?}",
        last.speeds
    );
    assert!(c.armed && c.send);
    // The cut is the command in effect until the next step, which the law answers.
    assert_eq!(sup.last_command().speeds, c.speeds);
    // A second sample names nothing new and sends nothing more.
    let (again, ev) = sup.on_imu(&sample(at + 2000));
    assert!(again.is_none() && ev.is_empty());
}
