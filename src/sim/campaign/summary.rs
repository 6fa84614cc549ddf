//! `summary.json`: outcome counts, the success rate with its Wilson interval, and percentiles (by
//! nearest rank) of the figures over the runs where they exist.
use super::run::Outcome;
use super::table::Row;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    pub n: usize,
    pub p50: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
}

/// Nearest rank: the smallest value with at least p % of the values at or below it.
pub fn nearest_rank(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    let rank = ((p / 100.0) * n as f64).ceil() as usize;
    sorted[rank.clamp(1, n) - 1]
}

pub fn percentiles(values: impl Iterator<Item = f64>) -> Option<Percentiles> {
    let mut v: Vec<f64> = values.collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(Percentiles {
        n: v.len(),
        p50: nearest_rank(&v, 50.0),
        p95: nearest_rank(&v, 95.0),
        p99: nearest_rank(&v, 99.0),
        max: v[v.len() - 1],
    })
}

/// Wilson score interval for k successes in n at 95 %.
pub fn wilson(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z / d * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    [(c - h).max(0.0), (c + h).min(1.0)]
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub spec: String,
    pub runs: usize,
    pub seed: u64,
    /// [shard index, shard count] this output covers ([0, 1]: all, or a merge).
    pub shard: [u64; 2],
    pub landed: usize,
    pub crashed: usize,
    pub terminated: usize,
    pub fly_aways: usize,
    pub timeouts: usize,
    /// Runs without a failure that ended without contact (the nominal spec).
    pub flying: usize,
    pub missed_detections: usize,
    pub false_alarms: usize,
    pub success_rate: f64,
    pub success_rate_ci95: [f64; 2],
    pub landing_error_m: Option<Percentiles>,
    pub touchdown_speed_m_s: Option<Percentiles>,
    pub detection_latency_ms: Option<Percentiles>,
    pub max_tilt_deg: Option<Percentiles>,
    pub altitude_gain_m_max: Option<f64>,
    /// Terminations for tilt (the rest: a flying motor detected as failed).
    pub terminated_by_tilt: usize,
    /// Terminated runs per cause (the rows' `termination`: "tilt", "motor", or the safety
    /// monitor's reason: "ceiling", "fence", ...), most frequent first.
    #[serde(default)]
    pub terminations: Vec<(String, usize)>,
    /// Per failure kind: runs and landed.
    pub by_kind: Vec<(String, usize, usize)>,
    /// Partial failures (issue 10): runs judged a damaged propeller (DEGRADED)...
    #[serde(default)]
    pub degraded: usize,
    /// ...of which landed as a quadrotor (never escalated)...
    #[serde(default)]
    pub degraded_landed: usize,
    /// ...and escalated to the birotor emergency, by reason.
    #[serde(default)]
    pub escalated: Vec<(String, usize)>,
    /// Vehicle time flown, in all.
    pub vehicle_s: f64,
    pub wall_s: f64,
    pub runs_per_s: f64,
    pub jobs: usize,
}

impl Summary {
    /// The terminations by cause as one line ("ceiling 12, fence 3"); None without any.
    pub fn terminations_line(&self) -> Option<String> {
        (!self.terminations.is_empty()).then(|| {
            let why: Vec<String> = self
                .terminations
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            why.join(", ")
        })
    }
}

pub fn summarise(
    spec: &str,
    seed: u64,
    shard: [u64; 2],
    rows: &[Row],
    wall_s: f64,
    jobs: usize,
) -> Summary {
    let count = |o: Outcome| rows.iter().filter(|r| r.result.outcome == o).count();
    let n = rows.len();
    let landed = count(Outcome::Landed);
    let mut kinds: Vec<String> = rows
        .iter()
        .map(|r| r.inputs.kind.name().to_string())
        .collect();
    kinds.sort();
    kinds.dedup();
    let by_kind = kinds
        .into_iter()
        .map(|k| {
            let of: Vec<&Row> = rows.iter().filter(|r| r.inputs.kind.name() == k).collect();
            let l = of
                .iter()
                .filter(|r| r.result.outcome == Outcome::Landed)
                .count();
            (k, of.len(), l)
        })
        .collect();
    let mut terminations: Vec<(String, usize)> = Vec::new();
    for r in rows
        .iter()
        .filter(|r| r.result.outcome == Outcome::Terminated)
    {
        let why = if r.result.termination.is_empty() {
            "unknown"
        } else {
            r.result.termination.as_str()
        };
        match terminations.iter_mut().find(|(k, _)| k == why) {
            Some((_, n)) => *n += 1,
            None => terminations.push((why.to_string(), 1)),
        }
    }
    terminations.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    Summary {
        spec: spec.to_string(),
        runs: n,
        seed,
        shard,
        landed,
        crashed: count(Outcome::Crashed),
        terminated: count(Outcome::Terminated),
        fly_aways: count(Outcome::FlyAway),
        timeouts: rows.iter().filter(|r| r.result.timeout).count(),
        flying: count(Outcome::Flying),
        missed_detections: rows.iter().filter(|r| r.result.missed).count(),
        false_alarms: rows.iter().filter(|r| r.result.false_alarm).count(),
        success_rate: if n == 0 {
            0.0
        } else {
            landed as f64 / n as f64
        },
        success_rate_ci95: wilson(landed, n),
        landing_error_m: percentiles(rows.iter().filter_map(|r| r.result.landing_error_m)),
        touchdown_speed_m_s: percentiles(rows.iter().filter_map(|r| r.result.touchdown_speed_m_s)),
        detection_latency_ms: percentiles(
            rows.iter().filter_map(|r| r.result.detection_latency_ms),
        ),
        max_tilt_deg: percentiles(rows.iter().filter_map(|r| r.result.max_tilt_deg)),
        altitude_gain_m_max: rows
            .iter()
            .filter_map(|r| r.result.altitude_gain_m)
            .reduce(f64::max),
        terminated_by_tilt: rows.iter().filter(|r| r.result.terminated_by_tilt).count(),
        terminations,
        by_kind,
        degraded: rows.iter().filter(|r| r.result.degraded).count(),
        degraded_landed: rows
            .iter()
            .filter(|r| {
                r.result.degraded
                    && r.result.escalation.is_empty()
                    && r.result.outcome == Outcome::Landed
            })
            .count(),
        escalated: {
            let mut why: Vec<String> = rows
                .iter()
                .filter(|r| r.result.degraded && !r.result.escalation.is_empty())
                .map(|r| r.result.escalation.clone())
                .collect();
            why.sort();
            let mut out: Vec<(String, usize)> = Vec::new();
            for w in why {
                match out.last_mut() {
                    Some((k, n)) if *k == w => *n += 1,
                    _ => out.push((w, 1)),
                }
            }
            out
        },
        vehicle_s: rows.iter().map(|r| r.result.flight_s).sum(),
        wall_s,
        runs_per_s: if wall_s > 0.0 { n as f64 / wall_s } else { 0.0 },
        jobs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(nearest_rank(&v, 50.0), 10.0);
        assert_eq!(nearest_rank(&v, 95.0), 19.0);
        assert_eq!(nearest_rank(&v, 99.0), 20.0);
        assert_eq!(nearest_rank(&[3.0], 50.0), 3.0);
    }

    #[test]
    fn wilson_interval_matches_the_textbook() {
        // 8 of 10: Wilson 95 % is [0.490, 0.943] (e.g. Newcombe 1998, table I method 3).
        let [lo, hi] = wilson(8, 10);
        assert!(
            (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
            "{lo} {hi}"
        );
        let [lo, hi] = wilson(0, 10);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 1e-3, "{hi}");
    }
}
