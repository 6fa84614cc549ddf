//! PNG figures of the offline simulator's report: position errors, 3D path, rotor speeds.
//!
//! Drawn with `plotters` on the bitmap backend. Text uses an embedded DejaVu Sans so the
//! figures render the same on a machine without system fonts or fontconfig.

use std::ops::Range;
use std::path::Path;
use std::sync::OnceLock;

use anyhow::{bail, Context, Result};
use plotters::coord::cartesian::Cartesian3d;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

/// One controller run's series, one entry per control period.
pub struct RunSeries<'a> {
    /// Run name shown in legends, e.g. "pid", "backstepping".
    pub label: &'a str,
    /// Time, s.
    pub t: &'a [f64],
    /// NED position, m (x north, y east, z down).
    pub position: &'a [[f64; 3]],
    /// NED reference position, m.
    pub desired: &'a [[f64; 3]],
    /// Rotor speeds, rad/s, motors 1..4.
    pub speeds: &'a [[f64; 4]],
    /// Which motors are flying; the others are not plotted at all.
    pub active: [bool; 4],
}

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 900;
pub(crate) const FONT: &str = "sans-serif";
const LINE_WIDTH: u32 = 2;

static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Run colours (matplotlib "tab10"), cycled when there are more runs.
const RUN_COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Motor colours, fixed per motor index so ω1 looks the same in every panel.
const MOTOR_COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
];

/// Writes out_dir/errors.png, out_dir/path3d.png, out_dir/motors.png, overlaying every run.
///
/// With no runs nothing is written. Non-finite samples are left out (curves break there);
/// series of unequal lengths are truncated to the shortest.
pub fn draw_all(out_dir: &Path, runs: &[RunSeries]) -> Result<()> {
    if runs.is_empty() {
        return Ok(());
    }
    ensure_font()?;
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("creating figure directory {}", out_dir.display()))?;
    draw_errors(&out_dir.join("errors.png"), runs).context("drawing errors.png")?;
    draw_path3d(&out_dir.join("path3d.png"), runs).context("drawing path3d.png")?;
    draw_motors(&out_dir.join("motors.png"), runs).context("drawing motors.png")?;
    Ok(())
}

/// Registers the embedded font once per process; plotters' font table is global.
pub(crate) fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok =
        *REGISTERED.get_or_init(|| register_font(FONT, FontStyle::Normal, DEJAVU_SANS).is_ok());
    if !ok {
        bail!("embedded DejaVuSans.ttf could not be parsed");
    }
    Ok(())
}

/// Running min/max over finite values.
#[derive(Clone, Copy)]
struct Span {
    lo: f64,
    hi: f64,
}

impl Span {
    fn new() -> Self {
        Span {
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
        }
    }

    fn add(&mut self, v: f64) {
        if v.is_finite() {
            self.lo = self.lo.min(v);
            self.hi = self.hi.max(v);
        }
    }

    /// Axis range with a 5 % margin; a degenerate span gets a fixed pad so the axis stays valid.
    fn padded(self) -> Range<f64> {
        self.range(0.05)
    }

    /// Axis range without margin (time axes), still padded when degenerate.
    fn tight(self) -> Range<f64> {
        self.range(0.0)
    }

    fn range(self, margin: f64) -> Range<f64> {
        if self.lo > self.hi {
            return -1.0..1.0;
        }
        let span = self.hi - self.lo;
        if !span.is_finite() {
            return -1.0..1.0;
        }
        let mag = self.lo.abs().max(self.hi.abs());
        if span <= 1e-9 * mag.max(1.0) {
            let pad = (0.1 * mag).max(0.1);
            return (self.lo - pad)..(self.hi + pad);
        }
        let pad = margin * span;
        (self.lo - pad)..(self.hi + pad)
    }
}

/// Splits a sampled curve at missing samples so gaps stay gaps instead of being bridged.
fn segments<P>(samples: impl IntoIterator<Item = Option<P>>) -> Vec<Vec<P>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for s in samples {
        match s {
            Some(p) => cur.push(p),
            None if !cur.is_empty() => out.push(std::mem::take(&mut cur)),
            None => {}
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// The sample of a segment whose samples all coincide: drawn as a line it would be invisible,
/// so it becomes a dot.
fn as_point<P: PartialEq>(seg: &[P]) -> Option<&P> {
    let first = seg.first()?;
    seg.iter().all(|p| p == first).then_some(first)
}

fn finite2(a: f64, b: f64) -> Option<(f64, f64)> {
    (a.is_finite() && b.is_finite()).then_some((a, b))
}

/// plotters' tick format, minus the "-0.0" that rounding noise around zero produces.
fn tick(v: &f64) -> String {
    let s = RangedCoordf64::format(v);
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

fn run_color(i: usize) -> RGBColor {
    RUN_COLORS[i % RUN_COLORS.len()]
}

/// Samples usable for the position plots.
fn pos_len(run: &RunSeries) -> usize {
    run.t.len().min(run.position.len()).min(run.desired.len())
}

/// Samples usable for the rotor-speed plot.
fn speed_len(run: &RunSeries) -> usize {
    run.t.len().min(run.speeds.len())
}

/// Draws curve segments (single samples as dots) plus, if labelled, one legend entry.
fn draw_segments<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    segs: Vec<Vec<CT::From>>,
    style: ShapeStyle,
    label: Option<String>,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: CoordTranslate,
    CT::From: Clone + PartialEq + 'static,
{
    if let Some(label) = label {
        // An empty series carries the legend entry, so it shows even when all samples are NaN.
        chart
            .draw_series(LineSeries::new(std::iter::empty::<CT::From>(), style))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    let dots: Vec<CT::From> = segs.iter().filter_map(|s| as_point(s).cloned()).collect();
    chart.draw_series(dots.into_iter().map(|p| Circle::new(p, 3, style.filled())))?;
    for seg in segs.into_iter().filter(|s| as_point(s).is_none()) {
        chart.draw_series(LineSeries::new(seg, style))?;
    }
    Ok(())
}

fn draw_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: CoordTranslate,
{
    chart
        .configure_series_labels()
        .position(pos)
        .margin(12)
        .legend_area_size(32)
        .label_font((FONT, 18))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()?;
    Ok(())
}

fn titled<'a>(
    root: &DrawingArea<BitMapBackend<'a>, Shift>,
    title: &str,
) -> Result<DrawingArea<BitMapBackend<'a>, Shift>> {
    root.fill(&WHITE)?;
    Ok(root.titled(title, (FONT, 26))?)
}

/// One panel against time with the figures' shared mesh; only the bottom one labels t.
fn time_panel<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    t_range: &Range<f64>,
    y_range: &Range<f64>,
    y_desc: &str,
    last: bool,
) -> Result<ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>> {
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .margin_right(30)
        .x_label_area_size(if last { 55 } else { 30 })
        .y_label_area_size(95)
        .build_cartesian_2d(t_range.clone(), y_range.clone())?;
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(y_desc)
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 20))
        .bold_line_style(BLACK.mix(0.15))
        .light_line_style(BLACK.mix(0.04))
        .max_light_lines(4)
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .x_labels(12)
        .y_labels(8);
    if last {
        mesh.x_desc("t [s]");
    }
    mesh.draw()?;
    Ok(chart)
}

fn draw_errors(path: &Path, runs: &[RunSeries]) -> Result<()> {
    let root = BitMapBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
    let body = titled(&root, "Position error  e = desired − position")?;

    let mut t_span = Span::new();
    for run in runs {
        run.t[..pos_len(run)].iter().for_each(|&t| t_span.add(t));
    }
    let t_range = t_span.tight();

    let panels = body.split_evenly((3, 1));
    for (axis, area) in panels.iter().enumerate() {
        let last = axis == 2;
        let err = |run: &RunSeries, j: usize| run.desired[j][axis] - run.position[j][axis];

        let mut e_span = Span::new();
        for run in runs {
            (0..pos_len(run)).for_each(|j| e_span.add(err(run, j)));
        }
        let e_range = e_span.padded();

        let y_desc = format!("e_{} [m]", ["x", "y", "z"][axis]);
        let mut chart = time_panel(area, &t_range, &e_range, &y_desc, last)?;

        if e_range.start < 0.0 && e_range.end > 0.0 {
            chart.draw_series(LineSeries::new(
                [(t_range.start, 0.0), (t_range.end, 0.0)],
                BLACK.mix(0.5).stroke_width(1),
            ))?;
        }

        for (i, run) in runs.iter().enumerate() {
            let segs = segments((0..pos_len(run)).map(|j| finite2(run.t[j], err(run, j))));
            let style = run_color(i).stroke_width(LINE_WIDTH);
            // One legend for the figure: the top panel's.
            let label = (axis == 0).then(|| run.label.to_string());
            draw_segments(&mut chart, segs, style, label)?;
        }
        if axis == 0 {
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    root.present()?;
    Ok(())
}

/// NED sample to plot coordinates (north, altitude, east): plotters' 3D y axis is vertical.
fn ned_to_plot(p: &[f64; 3]) -> Option<(f64, f64, f64)> {
    let q = (p[0], -p[2], p[1]);
    (q.0.is_finite() && q.1.is_finite() && q.2.is_finite()).then_some(q)
}

fn draw_path3d(path: &Path, runs: &[RunSeries]) -> Result<()> {
    let root = BitMapBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
    let body = titled(&root, "Flight path")?;

    let (mut north, mut alt, mut east) = (Span::new(), Span::new(), Span::new());
    for run in runs {
        let n = pos_len(run);
        for p in run.position[..n].iter().chain(&run.desired[..n]) {
            if let Some((x, y, z)) = ned_to_plot(p) {
                north.add(x);
                alt.add(y);
                east.add(z);
            }
        }
    }
    let (xr, yr, zr) = (north.padded(), alt.padded(), east.padded());

    let mut chart = ChartBuilder::on(&body).margin(20).build_cartesian_3d(
        xr.clone(),
        yr.clone(),
        zr.clone(),
    )?;
    // Fixed view: the axis-title placement below relies on which edges carry the ticks.
    chart.with_projection(|mut pb| {
        pb.yaw = 0.6;
        pb.pitch = 0.3;
        pb.scale = 0.8;
        pb.into_matrix()
    });
    chart
        .configure_axes()
        .label_style((FONT, 15))
        .bold_grid_style(BLACK.mix(0.12))
        .light_grid_style(BLACK.mix(0.03))
        .max_light_lines(2)
        .x_formatter(&tick)
        .y_formatter(&tick)
        .z_formatter(&tick)
        .x_labels(6)
        .y_labels(6)
        .z_labels(6)
        .draw()?;
    draw_axis_titles(&mut chart, &xr, &yr, &zr)?;

    for (i, run) in runs.iter().enumerate() {
        let n = pos_len(run);
        let same_ref = i > 0 && run.desired[..n] == runs[0].desired[..pos_len(&runs[0])];
        if same_ref {
            continue;
        }
        let style = BLACK.stroke_width(LINE_WIDTH);
        if i == 0 {
            chart
                .draw_series(LineSeries::new(
                    std::iter::empty::<(f64, f64, f64)>(),
                    style,
                ))?
                .label("reference")
                .legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 4, style)
                });
        }
        for seg in segments(run.desired[..n].iter().map(ned_to_plot)) {
            if let Some(&p) = as_point(&seg) {
                chart.draw_series(std::iter::once(Circle::new(p, 3, style.filled())))?;
            } else {
                chart.draw_series(DashedLineSeries::new(seg, 8, 6, style))?;
            }
        }
    }
    for (i, run) in runs.iter().enumerate() {
        let segs = segments(run.position[..pos_len(run)].iter().map(ned_to_plot));
        let style = run_color(i).stroke_width(LINE_WIDTH);
        draw_segments(&mut chart, segs, style, Some(run.label.to_string()))?;
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()?;
    Ok(())
}

/// Axis titles for the 3D chart, anchored at the middle of the edges that carry tick labels
/// under the fixed projection (plotters has no 3D axis descriptions).
fn draw_axis_titles<'a, DB>(
    chart: &mut ChartContext<'a, DB, Cartesian3d<RangedCoordf64, RangedCoordf64, RangedCoordf64>>,
    xr: &Range<f64>,
    yr: &Range<f64>,
    zr: &Range<f64>,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
{
    let mid = |r: &Range<f64>| 0.5 * (r.start + r.end);
    let style = TextStyle::from((FONT, 20)).color(&BLACK);
    let titles = [
        ("North [m]", (mid(xr), yr.start, zr.end), (0, 45)),
        ("East [m]", (xr.end, yr.start, mid(zr)), (40, 40)),
        ("Altitude [m]", (xr.start, mid(yr), zr.end), (-100, 0)),
    ];
    for (text, at, offset) in titles {
        let pos = style.pos(Pos::new(HPos::Center, VPos::Center));
        chart
            .plotting_area()
            .draw(&(EmptyElement::at(at) + Text::new(text, offset, pos)))?;
    }
    Ok(())
}

fn draw_motors(path: &Path, runs: &[RunSeries]) -> Result<()> {
    // Keep panels readable when many runs are compared.
    let n_runs = u32::try_from(runs.len()).unwrap_or(u32::MAX);
    let height = HEIGHT.max(n_runs.saturating_mul(280).saturating_add(60));
    let root = BitMapBackend::new(path, (WIDTH, height)).into_drawing_area();
    let body = titled(&root, "Rotor speeds")?;

    let (mut t_span, mut w_span) = (Span::new(), Span::new());
    for run in runs {
        for j in 0..speed_len(run) {
            t_span.add(run.t[j]);
            for m in (0..4).filter(|&m| run.active[m]) {
                w_span.add(run.speeds[j][m]);
            }
        }
    }
    // Shared ranges so the runs compare at a glance.
    let (t_range, w_range) = (t_span.tight(), w_span.padded());

    let panels = body.split_evenly((runs.len(), 1));
    for (i, (run, area)) in runs.iter().zip(panels.iter()).enumerate() {
        let last = i + 1 == runs.len();
        let mut chart = time_panel(area, &t_range, &w_range, "ω [rad/s]", last)?;

        let n = speed_len(run);
        for m in (0..4).filter(|&m| run.active[m]) {
            let segs = segments((0..n).map(|j| finite2(run.t[j], run.speeds[j][m])));
            let style = MOTOR_COLORS[m].stroke_width(LINE_WIDTH);
            let label = format!("{} ω{}", run.label, m + 1);
            draw_segments(&mut chart, segs, style, Some(label))?;
        }
        if run.active.iter().any(|&a| a) {
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Owned {
        label: String,
        t: Vec<f64>,
        position: Vec<[f64; 3]>,
        desired: Vec<[f64; 3]>,
        speeds: Vec<[f64; 4]>,
        active: [bool; 4],
    }

    impl Owned {
        fn series(&self) -> RunSeries<'_> {
            RunSeries {
                label: &self.label,
                t: &self.t,
                position: &self.position,
                desired: &self.desired,
                speeds: &self.speeds,
                active: self.active,
            }
        }
    }

    /// A descending spiral reference, tracked with a decaying oscillating error.
    fn synthetic(label: &str, n: usize, gain: f64, active: [bool; 4]) -> Owned {
        let dt = 0.01;
        let t: Vec<f64> = (0..n).map(|k| k as f64 * dt).collect();
        let desired: Vec<[f64; 3]> = t
            .iter()
            .map(|&t| {
                [
                    2.0 * (0.5 * t).sin(),
                    2.0 * (1.0 - (0.5 * t).cos()),
                    -5.0 + 0.5 * t,
                ]
            })
            .collect();
        let position = desired
            .iter()
            .zip(&t)
            .map(|(d, &t)| {
                let e = gain * (-0.8 * t).exp();
                [
                    d[0] - e * (3.0 * t).cos(),
                    d[1] - e * (3.0 * t).sin(),
                    d[2] + 0.5 * e,
                ]
            })
            .collect();
        let speeds = t
            .iter()
            .map(|&t| {
                let w = 600.0 + 80.0 * gain * (-0.8 * t).exp() * (5.0 * t).sin();
                [w, 0.0, w + 20.0, 0.0]
            })
            .collect();
        Owned {
            label: label.to_string(),
            t,
            position,
            desired,
            speeds,
            active,
        }
    }

    fn two_runs(n: usize) -> Vec<Owned> {
        let a = synthetic("pid", n, 1.0, [true, false, true, false]);
        let mut b = synthetic("backstepping", n, 0.4, [true, false, true, false]);
        b.position[n / 3][0] = f64::NAN;
        b.speeds[n / 2][2] = f64::NAN;
        vec![a, b]
    }

    fn assert_pngs(dir: &Path) {
        for name in ["errors.png", "path3d.png", "motors.png"] {
            let bytes = std::fs::read(dir.join(name)).unwrap();
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name} is not a PNG");
            assert!(bytes.len() > 5_000, "{name} is only {} bytes", bytes.len());
        }
    }

    #[test]
    fn draws_two_runs_with_nan() {
        let owned = two_runs(400);
        let runs: Vec<_> = owned.iter().map(Owned::series).collect();
        let dir = tempfile::tempdir().unwrap();
        draw_all(dir.path(), &runs).unwrap();
        assert_pngs(dir.path());
        // For eyeballing the figures: BIROTOR_PLOT_DIR=/tmp/plotcheck cargo test ...
        if let Some(out) = std::env::var_os("BIROTOR_PLOT_DIR") {
            draw_all(Path::new(&out), &runs).unwrap();
        }
    }

    #[test]
    fn empty_slice_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        draw_all(dir.path(), &[]).unwrap();
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn degenerate_series_do_not_panic() {
        let constant = Owned {
            label: "constant".into(),
            t: vec![0.0, 1.0, 2.0],
            position: vec![[1.0, 2.0, -3.0]; 3],
            desired: vec![[1.0, 2.0, -3.0]; 3],
            speeds: vec![[500.0; 4]; 3],
            active: [true; 4],
        };
        let single = Owned {
            label: "single".into(),
            t: vec![0.5],
            position: vec![[0.0, 0.0, -1.0]],
            desired: vec![[0.1, 0.0, -1.0]],
            speeds: vec![[400.0, 0.0, 400.0, 0.0]],
            active: [true, false, true, false],
        };
        let all_nan = Owned {
            label: "nan".into(),
            t: vec![f64::NAN; 4],
            position: vec![[f64::NAN; 3]; 4],
            desired: vec![[f64::NAN; 3]; 4],
            speeds: vec![[f64::NAN; 4]; 4],
            active: [false; 4],
        };
        let ragged = Owned {
            label: "ragged".into(),
            t: vec![0.0, 1.0, 2.0, 3.0],
            position: vec![[0.0, 0.0, -1.0]; 2],
            desired: vec![[0.0, 0.0, -1.0]; 3],
            speeds: vec![],
            active: [true; 4],
        };
        let sets = [
            vec![&constant],
            vec![&single],
            vec![&all_nan],
            vec![&ragged],
            vec![&constant, &single, &all_nan, &ragged],
        ];
        for set in sets {
            let runs: Vec<_> = set.iter().map(|o| o.series()).collect();
            let dir = tempfile::tempdir().unwrap();
            draw_all(dir.path(), &runs).unwrap();
            for name in ["errors.png", "path3d.png", "motors.png"] {
                assert!(dir.path().join(name).is_file());
            }
            if let Some(out) = std::env::var_os("BIROTOR_PLOT_DIR") {
                let sub = Path::new(&out).join(format!("degenerate-{}", runs.len()));
                draw_all(&sub, &runs).unwrap();
            }
        }
    }

    #[test]
    fn large_runs_draw_quickly() {
        let owned = two_runs(3000);
        let runs: Vec<_> = owned.iter().map(Owned::series).collect();
        let dir = tempfile::tempdir().unwrap();
        let start = std::time::Instant::now();
        draw_all(dir.path(), &runs).unwrap();
        let took = start.elapsed();
        assert_pngs(dir.path());
        // Generous bound: debug builds on a shared machine; release is far faster.
        assert!(took.as_secs_f64() < 10.0, "took {took:?}");
    }

    #[test]
    fn span_pads_degenerate_ranges() {
        let mut s = Span::new();
        assert_eq!(s.padded(), -1.0..1.0);
        s.add(f64::NAN);
        s.add(2.0);
        let r = s.padded();
        assert!(r.start < 2.0 && r.end > 2.0);
        s.add(4.0);
        assert_eq!(s.tight(), 2.0..4.0);
    }

    #[test]
    fn segments_split_at_gaps() {
        let segs = segments([Some(1), None, None, Some(2), Some(3), None]);
        assert_eq!(segs, vec![vec![1], vec![2, 3]]);
    }
}
