//! `birotor campaign`: Monte Carlo over sampled failures on the realistic plant. The pure part:
//! spec, sampler, one run, the table, the summary, the report; `app::campaign` is the shell.
pub mod replay;
pub mod report;
pub mod run;
pub mod sample;
pub mod spec;
pub mod summary;
pub mod table;

use spec::Spec;
use table::Row;

/// Run `index` of the campaign: sample, fly, time it.
pub fn run_one(spec: &Spec, seed: u64, index: u64) -> Row {
    let t0 = std::time::Instant::now();
    let inputs = sample::sample(spec, seed, index);
    let result = run::fly(spec, &inputs);
    Row {
        inputs,
        result,
        wall_us: t0.elapsed().as_micros() as u64,
    }
}

/// The run indices of shard `shard` of `count`: every `count`-th index from `shard` (so shards
/// have the same mix whatever the run count).
pub fn shard_indices(runs: u64, shard: u64, count: u64) -> impl Iterator<Item = u64> {
    (shard..runs).step_by(count.max(1) as usize)
}

/// How bad a run is, for the worst-cases list: fly-away, crash, termination, then landings;
/// within a class by the figure that makes it bad. Larger is worse.
pub fn badness(r: &Row) -> (u8, f64) {
    use run::Outcome::*;
    let x = &r.result;
    match x.outcome {
        FlyAway => (
            4,
            x.max_distance_m.unwrap_or(0.0) + x.altitude_gain_m.unwrap_or(0.0),
        ),
        Crashed => (3, x.contact_vertical_speed_m_s.unwrap_or(0.0)),
        Terminated => (2, x.max_tilt_deg.unwrap_or(0.0)),
        Landed | Flying => (
            1,
            x.touchdown_speed_m_s.unwrap_or(0.0) + x.landing_error_m.unwrap_or(0.0),
        ),
    }
}

/// The `n` worst runs, worst first (ties by index).
pub fn worst(rows: &[Row], n: usize) -> Vec<&Row> {
    let mut v: Vec<&Row> = rows.iter().collect();
    v.sort_by(|a, b| {
        let (ca, xa) = badness(a);
        let (cb, xb) = badness(b);
        cb.cmp(&ca)
            .then(xb.total_cmp(&xa))
            .then(a.inputs.index.cmp(&b.inputs.index))
    });
    v.truncate(n);
    v
}
