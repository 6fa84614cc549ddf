//! `cargo bench --bench flight_core`: one law step of each controller, and one whole 30 s
//! case-study run (plant at 1 kHz, law at 100 Hz; no CSV, no plotting).
use birotor::flight::law::{Law, LawKind};
use birotor::flight::reference::Reference;
use birotor::flight::rotors::Pair;
use birotor::flight::state::State;
use birotor::sim::run::{run, Sim};
use birotor::sim::scenario::Scenario;
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{UnitQuaternion, Vector3};
use std::hint::black_box;
use std::path::Path;

fn scenario() -> Scenario {
    match Scenario::load(Path::new("config/case-study.toml")) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

fn law_step(c: &mut Criterion) {
    let s = scenario();
    let state = State {
        position: Vector3::new(0.9, 1.4, -3.8),
        velocity: Vector3::new(-0.1, -0.15, 0.2),
        attitude: UnitQuaternion::from_euler_angles(0.01, -0.02, 1.0),
        body_rates: Vector3::new(0.1, -0.05, 6.9),
    };
    let r = Reference {
        position: Vector3::new(0.95, 1.45, -3.9),
        velocity: Vector3::new(-0.1, -0.1, 0.3),
        acceleration: Vector3::new(0.01, 0.01, 0.02),
    };
    for kind in [LawKind::Pid, LawKind::Backstepping] {
        let mut law = Law::new(kind, &s.laws, &s.vehicle, Pair::Motors13, 0.01);
        c.bench_function(&format!("law step/{}", kind.name()), |b| {
            b.iter(|| black_box(law.step(black_box(&state), black_box(&r))))
        });
    }
}

fn whole_run(c: &mut Criterion) {
    let s = scenario();
    for kind in [LawKind::Pid, LawKind::Backstepping] {
        c.bench_function(&format!("case study 30 s/{}", kind.name()), |b| {
            b.iter(|| {
                let mut sim = Sim::new(&s, kind);
                let mut acc = 0.0;
                for _ in 0..3000 {
                    acc += sim.step().speeds[0];
                }
                black_box(acc)
            })
        });
    }
    c.bench_function("case study 30 s with summary/pid", |b| {
        b.iter(|| black_box(run(&s, LawKind::Pid).summary.final_error_m))
    });
}

/// One 60 s emergency flight on the full realistic plant (1 kHz plant with motor lag, wind and
/// gusts; 100 Hz supervisor fed by the noisy, late estimate and noisy ESC telemetry): hover,
/// motor 2 off at t = 2 s, the landing from 40 m, cut at 60 s by the outcome's timeout before it
/// touches down (so the figure is always 60 s of flight; the run is then classed a timeout). No
/// steady wind and no mismatch: a fixed, representative flight.
fn realistic_flight(c: &mut Criterion) {
    use birotor::sim::campaign::{run::fly, sample::sample, spec::Spec};
    let mut spec = Spec::load(std::path::Path::new("config/campaign.toml"), &[]).expect("spec");
    spec.outcome.timeout_s = 58.0;
    let mut inp = sample(&spec, 1, 0);
    inp.start_m = [0.0, 0.0, -40.0];
    inp.setpoint_m = inp.start_m;
    inp.failure_after_s = 0.0;
    inp.motor = 2;
    inp.kind = birotor::sim::campaign::spec::FailKind::Off;
    inp.wind_m_s = 0.0;
    inp.gust_m_s = 0.5;
    inp.mismatch = Default::default();
    let r = fly(&spec, &inp);
    // The whole result (shortest round-trip floats): a speed-up must leave it bit-identical.
    eprintln!("realistic flight: {r:?}");
    c.bench_function("realistic emergency flight 60 s", |b| {
        b.iter(|| std::hint::black_box(fly(&spec, std::hint::black_box(&inp))))
    });
}

criterion_group!(benches, law_step, whole_run, realistic_flight);
criterion_main!(benches);
