//! Writing a run out: `timeseries.csv`, `summary.json`, the figures and a terminal table.
use super::plot::{draw_all, RunSeries};
use super::run::{RunResult, Summary};
use crate::flight::motor::Motor;
use anyhow::Context;
use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;

pub const CSV_HEADER: &str = "t,x,y,z,x_d,y_d,z_d,vx,vy,vz,phi,theta,psi,p,q,r,w1,w2,w3,w4,thrust,tilt_raw,tilt_d,tilt,saturated";

pub fn write_csv(path: &Path, run: &RunResult) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "{CSV_HEADER}")?;
    let mut line = String::with_capacity(512);
    for r in &run.rows {
        line.clear();
        write!(line, "{}", r.t)?;
        for v in r
            .position
            .iter()
            .chain(&r.desired)
            .chain(&r.velocity)
            .chain(&r.euler)
            .chain(&r.body_rates)
            .chain(&r.speeds)
            .chain(&[r.thrust_n, r.tilt_raw, r.tilt_desired, r.tilt])
        {
            write!(line, ",{v}")?;
        }
        write!(line, ",{}", u8::from(r.saturated))?;
        writeln!(w, "{line}")?;
    }
    w.flush()?;
    Ok(())
}

pub fn write_summary(path: &Path, s: &Summary) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(s)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

/// Everything for a set of runs of one scenario under `out`.
pub fn write_all(out: &Path, runs: &[RunResult]) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for run in runs {
        let dir = out.join(run.law.name());
        std::fs::create_dir_all(&dir)?;
        write_csv(&dir.join("timeseries.csv"), run)?;
        write_summary(&dir.join("summary.json"), &run.summary)?;
    }
    let series: Vec<_> = runs.iter().map(Series::of).collect();
    let views: Vec<RunSeries> = runs
        .iter()
        .zip(&series)
        .map(|(run, s)| RunSeries {
            label: run.law.name(),
            t: &s.t,
            position: &s.position,
            desired: &s.desired,
            speeds: &s.speeds,
            active: Motor::ALL.map(|m| run.pair.is_active(m)),
        })
        .collect();
    draw_all(out, &views)
}

struct Series {
    t: Vec<f64>,
    position: Vec<[f64; 3]>,
    desired: Vec<[f64; 3]>,
    speeds: Vec<[f64; 4]>,
}

impl Series {
    fn of(run: &RunResult) -> Self {
        Self {
            t: run.rows.iter().map(|r| r.t).collect(),
            position: run.rows.iter().map(|r| r.position).collect(),
            desired: run.rows.iter().map(|r| r.desired).collect(),
            speeds: run.rows.iter().map(|r| r.speeds).collect(),
        }
    }
}

/// A short table for the terminal.
pub fn table(runs: &[RunResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<13} {:>4} {:>21} {:>7} {:>13} {:>6} {:>8} {:>7} {:>6} diverged",
        "controller",
        "pair",
        "max|e| x,y,z [m]",
        "att[°]",
        "ω range [r/s]",
        "sat",
        "final[m]",
        "spin",
        "tilt°",
    );
    for r in runs {
        let m = &r.summary;
        let _ = writeln!(
            s,
            "{:<13} {:>4} {:>6.3},{:>6.3},{:>6.3}  {:>7.2} {:>6.0}-{:<6.0} {:>6.3} {:>8.4} {:>7.2} {:>6.2} {}",
            m.controller,
            m.pair,
            m.max_abs_error_m[0],
            m.max_abs_error_m[1],
            m.max_abs_error_m[2],
            m.max_attitude_error_deg,
            m.motor_speed_min_rad_s,
            m.motor_speed_max_rad_s,
            m.saturated_fraction,
            m.final_error_m,
            m.mean_yaw_rate_last_5s_rad_s,
            m.max_tilt_deg,
            m.diverged
        );
    }
    s
}
