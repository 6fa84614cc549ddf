//! The campaign stops making IMU samples once `Supervisor::listens_to_imu` says no (a fifth of a
//! realistic flight's cost): that must mean `on_imu` can change nothing for the rest of the
//! flight. Here a supervisor that hears wild IMU samples after the failure flies bit for bit like
//! its clone that hears none.
use birotor::flight::detector::{EscSample, ImuSample};
use birotor::flight::state::State;
use birotor::flight::supervisor::Mode;
use birotor::sim::campaign::{run::supervisor, spec::Spec};
use nalgebra::Vector3;
use std::path::Path;

#[test]
fn once_the_supervisor_stops_listening_imu_samples_change_nothing() {
    let spec = Spec::load(Path::new("config/campaign.toml"), &[]).expect("spec");
    let v = &spec.controller.vehicle;
    let w = (v.weight_n() / (4.0 * v.thrust_coefficient_n_s2)).sqrt();
    let amps = v.expected_current_a(w);
    let hover = State::at_rest(Vector3::new(0.0, 0.0, -10.0));
    let period_us = 1_000_000 / u64::from(spec.rates.control_hz);
    let mut sup = supervisor(&spec);
    let mut t = 0u64;
    assert!(sup.listens_to_imu(), "waiting for the first state");
    for _ in 0..50 {
        sup.step(t, &hover);
        t += period_us;
    }
    assert_eq!(sup.mode(), Mode::Nominal);
    assert!(sup.listens_to_imu(), "nominal flight");
    // Motor 2 stops: no speed and no current while commanded to hover.
    let mut steps = 0;
    while sup.listens_to_imu() {
        sup.on_esc(&EscSample {
            time_us: t,
            speed_rad_s: [w, 0.0, w, w],
            current_a: [amps, 0.0, amps, amps],
        });
        sup.step(t, &hover);
        t += period_us;
        steps += 1;
        assert!(steps < 100, "no detection in 1 s: {:?}", sup.mode());
    }
    assert_eq!(sup.mode(), Mode::Emergency);
    let mut deaf = sup.clone();
    for k in 0..300u64 {
        // A violent tumble the motion cue would judge, were it listening.
        let s = ImuSample {
            time_us: t,
            gyro: Vector3::new(5.0, -5.0, 30.0 + k as f64),
            accel: Vector3::new(20.0, -20.0, -40.0),
        };
        assert!(sup.on_imu(&s).1.is_empty());
        assert!(!sup.listens_to_imu());
        let (a, ea) = sup.step(t, &hover);
        let (b, eb) = deaf.step(t, &hover);
        assert_eq!(a.speeds.map(f64::to_bits), b.speeds.map(f64::to_bits));
        assert_eq!((a.armed, a.send), (b.armed, b.send));
        assert_eq!(format!("{ea:?}"), format!("{eb:?}"));
        t += period_us;
    }
}
