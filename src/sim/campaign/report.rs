//! `report.md` and its figures: outcome against the conditions at the failure, motor and kind
//! (`outcomes.png`); histograms of landing error, touchdown speed and detection latency
//! (`histograms.png`).
use super::run::Outcome;
use super::spec::Spec;
use super::summary::{Percentiles, Summary};
use super::table::Row;
use crate::flight::motor::Motor;
use crate::sim::plot::{ensure_font, FONT};
use anyhow::Result;
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::Path;

const CLASSES: [(Outcome, RGBColor); 4] = [
    (Outcome::Landed, RGBColor(44, 160, 44)),
    (Outcome::Crashed, RGBColor(255, 127, 14)),
    (Outcome::Terminated, RGBColor(214, 39, 40)),
    (Outcome::FlyAway, RGBColor(148, 103, 189)),
];

pub fn write(out: &Path, spec: &Spec, s: &Summary, rows: &[Row], worst: &[&Row]) -> Result<()> {
    std::fs::write(out.join("report.md"), markdown(spec, s, rows, worst))?;
    if !rows.is_empty() {
        ensure_font()?;
        outcomes_png(&out.join("outcomes.png"), rows)?;
        histograms_png(&out.join("histograms.png"), rows)?;
    }
    Ok(())
}

fn pct(p: &Option<Percentiles>, unit: &str) -> String {
    match p {
        Some(p) => format!(
            "{:.3} / {:.3} / {:.3} / {:.3} {unit} (n = {})",
            p.p50, p.p95, p.p99, p.max, p.n
        ),
        None => "—".into(),
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

fn markdown(spec: &Spec, s: &Summary, rows: &[Row], worst: &[&Row]) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "# Campaign `{}`\n\n{}\n", spec.name, spec.description);
    let _ = writeln!(
        m,
        "{} runs, seed {}, shard {}/{}; {:.1} s of wall time ({:.1} runs/s, {} jobs); {:.0} s of \
         vehicle time flown.\n",
        s.runs, s.seed, s.shard[0], s.shard[1], s.wall_s, s.runs_per_s, s.jobs, s.vehicle_s
    );
    let _ = writeln!(
        m,
        "**Success (landed / runs): {:.2} %**, 95 % Wilson interval {:.2}–{:.2} %.\n",
        100.0 * s.success_rate,
        100.0 * s.success_rate_ci95[0],
        100.0 * s.success_rate_ci95[1]
    );
    let _ = writeln!(m, "| outcome | runs |\n|---|---|");
    for (k, v) in [
        ("landed", s.landed),
        ("crashed", s.crashed),
        ("terminated", s.terminated),
        ("of which for tilt", s.terminated_by_tilt),
        ("fly-away", s.fly_aways),
        ("of which timeouts", s.timeouts),
        ("flying (no failure)", s.flying),
        ("missed detections", s.missed_detections),
        ("false alarms", s.false_alarms),
    ] {
        let _ = writeln!(m, "| {k} | {v} |");
    }
    if let Some(why) = s.terminations_line() {
        let _ = writeln!(m, "\nTerminated, by cause: {why}.");
    }
    let _ = writeln!(m, "\n| figure | p50 / p95 / p99 / max |\n|---|---|");
    let _ = writeln!(m, "| landing error | {} |", pct(&s.landing_error_m, "m"));
    let _ = writeln!(
        m,
        "| touchdown speed | {} |",
        pct(&s.touchdown_speed_m_s, "m/s")
    );
    let _ = writeln!(
        m,
        "| detection latency | {} |",
        pct(&s.detection_latency_ms, "ms")
    );
    let _ = writeln!(
        m,
        "| max tilt after the failure | {} |",
        pct(&s.max_tilt_deg, "°")
    );
    let _ = writeln!(
        m,
        "| altitude gain, max | {} |",
        s.altitude_gain_m_max
            .map(|x| format!("{x:.2} m"))
            .unwrap_or("—".into())
    );
    let partial = rows
        .iter()
        .filter(|r| r.inputs.kind.name() == "partial")
        .count();
    if s.degraded > 0 || partial > 0 {
        // Issue 10: partial failures reported separately.
        let esc: usize = s.escalated.iter().map(|(_, n)| n).sum();
        let _ = writeln!(
            m,
            "\n## Partial failures (DEGRADED)\n\n| figure | runs |\n|---|---|\n\
             | partial failures flown | {partial} |\n| judged damaged: DEGRADED | {} |\n\
             | of which landed as a quadrotor | {} |\n| of which escalated to birotor | {esc} |",
            s.degraded, s.degraded_landed
        );
        for (w, n) in &s.escalated {
            let _ = writeln!(m, "| escalated for {w} | {n} |");
        }
    }
    let _ = writeln!(
        m,
        "\n## By failure kind and motor\n\n| group | runs | landed | rate |\n|---|---|---|---|"
    );
    type Filter = Box<dyn Fn(&Row) -> bool>;
    let mut groups: Vec<(String, Filter)> = Vec::new();
    for k in ["off", "prop", "partial", "none"] {
        groups.push((
            format!("kind {k}"),
            Box::new(move |r: &Row| r.inputs.kind.name() == k),
        ));
    }
    for mo in Motor::ALL {
        groups.push((
            format!("motor {mo}"),
            Box::new(move |r: &Row| r.inputs.motor == mo.number()),
        ));
    }
    for (name, f) in &groups {
        let of: Vec<&Row> = rows.iter().filter(|r| f(r)).collect();
        if of.is_empty() {
            continue;
        }
        let l = of
            .iter()
            .filter(|r| r.result.outcome == Outcome::Landed)
            .count();
        let _ = writeln!(
            m,
            "| {name} | {} | {l} | {:.1} % |",
            of.len(),
            100.0 * l as f64 / of.len() as f64
        );
    }
    let _ = writeln!(
        m,
        "\n## The {} worst runs\n\nReplay any with `birotor sim --scenario worst/FILE.toml`.\n",
        worst.len()
    );
    let _ = writeln!(
        m,
        "| run | motor | kind | outcome | speed at failure (m/s) | tilt at failure (°) | \
         altitude (m) | climb (m/s) | detection (ms) | max tilt (°) | wind (m/s) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|"
    );
    let f = |x: Option<f64>| x.map(|v| format!("{v:.2}")).unwrap_or("—".into());
    for r in worst {
        let (i, x) = (&r.inputs, &r.result);
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.2} |",
            i.index,
            i.motor,
            i.kind.name(),
            x.outcome.name(),
            f(x.failure_speed_m_s),
            f(x.failure_tilt_deg),
            f(x.failure_altitude_m),
            f(x.failure_climb_m_s),
            f(x.detection_latency_ms),
            f(x.max_tilt_deg),
            i.wind_m_s
        );
    }
    let landed: Vec<&Row> = rows
        .iter()
        .filter(|r| r.result.outcome == Outcome::Landed)
        .collect();
    let lost: Vec<&Row> = rows
        .iter()
        .filter(|r| r.result.outcome != Outcome::Landed)
        .collect();
    let _ = writeln!(
        m,
        "\n## Conditions at the failure: landed against lost runs (means)\n\n\
         | | landed | lost | worst {} |\n|---|---|---|---|",
        worst.len()
    );
    type Get = fn(&Row) -> Option<f64>;
    let cols: [(&str, Get); 6] = [
        ("speed (m/s)", |r| r.result.failure_speed_m_s),
        ("tilt (°)", |r| r.result.failure_tilt_deg),
        ("altitude (m)", |r| r.result.failure_altitude_m),
        ("climb (m/s)", |r| r.result.failure_climb_m_s),
        ("detection latency (ms)", |r| r.result.detection_latency_ms),
        ("wind (m/s)", |r| Some(r.inputs.wind_m_s)),
    ];
    for (name, g) in cols {
        let _ = writeln!(
            m,
            "| {name} | {:.2} | {:.2} | {:.2} |",
            mean(landed.iter().filter_map(|r| g(r))),
            mean(lost.iter().filter_map(|r| g(r))),
            mean(worst.iter().filter_map(|r| g(r)))
        );
    }
    let _ = writeln!(
        m,
        "\nFigures: `outcomes.png` (outcome share against speed, tilt and altitude at the failure, \
         motor and kind), `histograms.png` (landing error, touchdown speed, detection latency)."
    );
    m
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// Stacked outcome shares per bin; `bin` maps a row to a bin index (None: left out).
fn stacked(
    area: &Area,
    title: &str,
    labels: &[String],
    rows: &[Row],
    bin: &dyn Fn(&Row) -> Option<usize>,
) -> Result<()> {
    let n = labels.len().max(1);
    let mut counts = vec![[0usize; 4]; n];
    for r in rows {
        if let Some(b) = bin(r) {
            if let Some(k) = CLASSES.iter().position(|(o, _)| *o == r.result.outcome) {
                counts[b.min(n - 1)][k] += 1;
            }
        }
    }
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 22))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-0.5..n as f64 - 0.5, 0.0..1.0)?;
    let labels = labels.to_vec();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&move |x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                labels.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc("share")
        .label_style((FONT, 14))
        .draw()?;
    for (b, c) in counts.iter().enumerate() {
        let total: usize = c.iter().sum();
        if total == 0 {
            continue;
        }
        let mut y0 = 0.0;
        for (k, (_, col)) in CLASSES.iter().enumerate() {
            let h = c[k] as f64 / total as f64;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(b as f64 - 0.4, y0), (b as f64 + 0.4, y0 + h)],
                col.filled(),
            )))?;
            y0 += h;
        }
    }
    Ok(())
}

fn binned(
    area: &Area,
    title: &str,
    rows: &[Row],
    get: fn(&Row) -> Option<f64>,
    bins: usize,
) -> Result<()> {
    let (lo, hi) = rows
        .iter()
        .filter_map(get)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if !(lo.is_finite() && hi > lo) {
        return stacked(area, title, &[String::from("all")], rows, &|_| Some(0));
    }
    let w = (hi - lo) / bins as f64;
    let labels: Vec<String> = (0..bins)
        .map(|i| format!("{:.1}", lo + (i as f64 + 0.5) * w))
        .collect();
    stacked(area, title, &labels, rows, &move |r| {
        get(r).map(|x| (((x - lo) / w) as usize).min(bins - 1))
    })
}

fn outcomes_png(path: &Path, rows: &[Row]) -> Result<()> {
    let root = BitMapBackend::new(path, (1500, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(850);
    let panels = top.split_evenly((2, 3));
    binned(
        &panels[0],
        "speed at the failure (m/s)",
        rows,
        |r| r.result.failure_speed_m_s,
        8,
    )?;
    binned(
        &panels[1],
        "tilt at the failure (°)",
        rows,
        |r| r.result.failure_tilt_deg,
        8,
    )?;
    binned(
        &panels[2],
        "altitude at the failure (m)",
        rows,
        |r| r.result.failure_altitude_m,
        8,
    )?;
    let motors: Vec<String> = Motor::ALL.iter().map(|m| format!("motor {m}")).collect();
    stacked(&panels[3], "failed motor", &motors, rows, &|r| {
        Motor::new(r.inputs.motor).ok().map(Motor::index)
    })?;
    let kinds = ["off", "prop", "partial"];
    let labels: Vec<String> = kinds.iter().map(|k| k.to_string()).collect();
    stacked(&panels[4], "failure kind", &labels, rows, &|r| {
        kinds.iter().position(|k| *k == r.inputs.kind.name())
    })?;
    binned(
        &panels[5],
        "climb rate at the failure (m/s)",
        rows,
        |r| r.result.failure_climb_m_s,
        8,
    )?;
    for (k, (o, c)) in CLASSES.iter().enumerate() {
        let x = 300 + 250 * k as i32;
        bottom.draw(&Rectangle::new([(x, 15), (x + 30, 35)], c.filled()))?;
        bottom.draw(&Text::new(o.name(), (x + 40, 15), (FONT, 20)))?;
    }
    root.present()?;
    Ok(())
}

fn histogram(area: &Area, title: &str, values: &[f64], bins: usize) -> Result<()> {
    let hi = values.iter().copied().fold(0.0f64, f64::max).max(1e-9);
    let lo = values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .min(0.0);
    let w = (hi - lo) / bins as f64;
    let mut c = vec![0usize; bins];
    for v in values {
        c[(((v - lo) / w) as usize).min(bins - 1)] += 1;
    }
    let top = c.iter().copied().max().unwrap_or(1).max(1) as f64;
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{title} (n = {})", values.len()), (FONT, 22))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0.0..top * 1.05)?;
    chart
        .configure_mesh()
        .y_desc("runs")
        .label_style((FONT, 14))
        .draw()?;
    chart.draw_series(c.iter().enumerate().map(|(i, n)| {
        let x0 = lo + i as f64 * w;
        Rectangle::new(
            [(x0, 0.0), (x0 + w * 0.95, *n as f64)],
            RGBColor(31, 119, 180).filled(),
        )
    }))?;
    Ok(())
}

fn histograms_png(path: &Path, rows: &[Row]) -> Result<()> {
    let root = BitMapBackend::new(path, (1500, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let p = root.split_evenly((1, 3));
    let v = |g: fn(&Row) -> Option<f64>| rows.iter().filter_map(g).collect::<Vec<f64>>();
    histogram(
        &p[0],
        "landing error (m)",
        &v(|r| r.result.landing_error_m),
        30,
    )?;
    histogram(
        &p[1],
        "touchdown speed (m/s)",
        &v(|r| r.result.touchdown_speed_m_s),
        30,
    )?;
    histogram(
        &p[2],
        "detection latency (ms)",
        &v(|r| r.result.detection_latency_ms),
        30,
    )?;
    root.present()?;
    Ok(())
}
