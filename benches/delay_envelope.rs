//! `cargo bench --bench delay_envelope`: the transport-delay envelope of the supervisor over the
//! plant (no network): for each law, round trip D = 0..8 control periods (the command answering
//! state k acts from period k + D), with and without the predictor, the final mode, the landing
//! error against the plan, the detection latency and the largest tilt after the failure.
//! `tests/supervisor.rs` asserts the README's claims about it; this prints the whole table.
#[path = "../tests/common/flight.rs"]
mod flight;

fn main() {
    println!("law          D  comp  mode        miss (m)  detect (ms)  max tilt (deg)");
    for law in ["pid", "backstepping"] {
        for d in 0..=8 {
            for comp in [false, true] {
                let f = flight::delayed_landing(law, d, comp);
                let miss = f
                    .miss_m()
                    .filter(|_| f.sup.mode().name() == "LANDED")
                    .map_or("-".to_string(), |m| format!("{m:.3}"));
                let detect = match (f.detected_us, f.fail_at_us) {
                    (Some(d), Some(t)) => format!("{}", (d - t) / 1000),
                    _ => "-".to_string(),
                };
                println!(
                    "{law:<12} {d}  {:<5} {:<11} {miss:<9} {detect:<12} {:.1}",
                    comp,
                    f.sup.mode().name(),
                    f.max_tilt_after_failure.to_degrees()
                );
            }
        }
    }
}
