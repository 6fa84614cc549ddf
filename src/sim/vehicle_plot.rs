//! The configured vehicle seen from above (issue 12): arms, rotors with the vehicle's own numbers,
//! output channels and internal motors, and each propeller's direction as an arrow.
use super::plot::{ensure_font, FONT};
use crate::flight::geometry::Spin;
use crate::flight::motor::Motor;
use crate::flight::vehicle::Vehicle;
use anyhow::{Context, Result};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

const SIZE: u32 = 900;

/// Writes the top view of `v` to `path` (PNG). Forward (+x_b) is up, right (+y_b) is right:
/// the view from above, so a counter-clockwise arrow is a counter-clockwise propeller.
pub fn draw_vehicle(path: &Path, v: &Vehicle) -> Result<()> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (SIZE, SIZE)).into_drawing_area();
    root.fill(&WHITE)?;
    let g = v.geometry();
    let reach = g.rotors.iter().map(|r| r.arm_m).fold(0.0, f64::max);
    let (cx, cy) = (f64::from(SIZE) / 2.0, f64::from(SIZE) / 2.0 + 30.0);
    let scale = 260.0 / reach;
    let at = |x: f64, y: f64| -> (i32, i32) {
        (
            (cx + scale * y).round() as i32,
            (cy - scale * x).round() as i32,
        )
    };
    let title = TextStyle::from((FONT, 30).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    root.draw(&Text::new(
        format!("{} seen from above", v.name),
        (SIZE as i32 / 2, 14),
        title,
    ))?;
    let small = TextStyle::from((FONT, 19).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    root.draw(&Text::new(
        "number = the vehicle's own; ch = output channel; int = internal motor; arrow = propeller direction"
            .to_string(),
        (SIZE as i32 / 2, 54),
        small.clone(),
    ))?;
    // Which way is forward, in a corner clear of any rotor.
    let nose = (80, 110);
    root.draw(&PathElement::new(
        vec![(nose.0, nose.1 + 90), (nose.0, nose.1 + 20)],
        BLACK.stroke_width(4),
    ))?;
    root.draw(&Polygon::new(
        vec![nose, (nose.0 - 14, nose.1 + 26), (nose.0 + 14, nose.1 + 26)],
        BLACK.filled(),
    ))?;
    root.draw(&Text::new(
        "front (+x)",
        (nose.0, nose.1 + 98),
        small.clone(),
    ))?;
    let prop_r = 0.36 * reach * scale;
    // Arms first, rotors over them.
    for r in &g.rotors {
        let (x, y) = (r.arm_m * r.dir[0], r.arm_m * r.dir[1]);
        root.draw(&PathElement::new(
            vec![at(0.0, 0.0), at(x, y)],
            RGBColor(90, 90, 90).stroke_width(10),
        ))?;
    }
    for m in Motor::ALL {
        let r = g.rotor(m);
        let c = at(r.arm_m * r.dir[0], r.arm_m * r.dir[1]);
        let colour = match r.spin {
            Spin::Ccw => RGBColor(31, 119, 180),
            Spin::Cw => RGBColor(214, 39, 40),
        };
        root.draw(&Circle::new(c, prop_r as i32, WHITE.filled()))?;
        root.draw(&Circle::new(c, prop_r as i32, colour.mix(0.12).filled()))?;
        root.draw(&Circle::new(c, prop_r as i32, colour.stroke_width(2)))?;
        // A 270° arc with its arrowhead: counter-clockwise on screen is counter-clockwise seen
        // from above (screen y grows downwards).
        let sense = match r.spin {
            Spin::Ccw => 1.0,
            Spin::Cw => -1.0,
        };
        let arc_r = prop_r * 0.78;
        let start = std::f64::consts::FRAC_PI_4;
        let sweep = 1.5 * std::f64::consts::PI;
        let pt = |a: f64| -> (i32, i32) {
            (
                (f64::from(c.0) + arc_r * a.cos()).round() as i32,
                (f64::from(c.1) - arc_r * a.sin()).round() as i32,
            )
        };
        let arc: Vec<(i32, i32)> = (0..=40)
            .map(|k| pt(start + sense * sweep * f64::from(k) / 40.0))
            .collect();
        root.draw(&PathElement::new(arc, colour.stroke_width(4)))?;
        let end = start + sense * sweep;
        let tip = pt(end + sense * 0.35);
        let (b1, b2) = (
            (
                (f64::from(c.0) + (arc_r - 14.0) * end.cos()).round() as i32,
                (f64::from(c.1) - (arc_r - 14.0) * end.sin()).round() as i32,
            ),
            (
                (f64::from(c.0) + (arc_r + 14.0) * end.cos()).round() as i32,
                (f64::from(c.1) - (arc_r + 14.0) * end.sin()).round() as i32,
            ),
        );
        root.draw(&Polygon::new(vec![tip, b1, b2], colour.filled()))?;
        let big = TextStyle::from((FONT, 54).into_font()).pos(Pos::new(HPos::Center, VPos::Center));
        root.draw(&Text::new(format!("{}", r.number), c, big))?;
        let spin = match r.spin {
            Spin::Ccw => "CCW",
            Spin::Cw => "CW",
        };
        root.draw(&Text::new(
            format!("ch {}  int {}  {spin}", r.channel, m.number()),
            (c.0, c.1 + prop_r as i32 + 8),
            small.clone(),
        ))?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_the_x450() {
        let v: Vehicle = crate::config::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/x450.toml"
        )))
        .expect("x450.toml");
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("x450.png");
        draw_vehicle(&p, &v).expect("drawn");
        assert!(std::fs::metadata(&p).expect("written").len() > 10_000);
    }
}
