//! `birotor vehicle [FILE] [--plot PNG]`: the vehicle file's rotors (internal motor, the vehicle's
//! number, output channel, arm angle and length, propeller direction) and its top view.
use super::say;
use crate::flight::geometry::Spin;
use crate::flight::motor::Motor;
use crate::flight::vehicle::Vehicle;
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct VehicleArgs {
    /// Vehicle file (TOML).
    #[arg(default_value = "config/pelican.toml")]
    pub file: PathBuf,
    /// Draw it seen from above into this PNG.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
}

pub fn main(a: VehicleArgs) -> anyhow::Result<()> {
    let v: Vehicle = crate::config::load(&a.file)?;
    let g = v.geometry();
    say!("{} ({})", v.name, a.file.display());
    say!("internal  number  channel  angle[°]  arm[m]  spin");
    for m in Motor::ALL {
        let r = g.rotor(m);
        let spin = match r.spin {
            Spin::Ccw => "ccw",
            Spin::Cw => "cw",
        };
        say!(
            "{:>8}  {:>6}  {:>7}  {:>8.1}  {:>6.3}  {spin}",
            m.number(),
            r.number,
            r.channel,
            r.angle_deg,
            r.arm_m
        );
    }
    for p in [
        crate::flight::rotors::Pair::Motors13,
        crate::flight::rotors::Pair::Motors24,
    ] {
        let f = p.frame(&v);
        say!(
            "pair {} (internal): spin {:+}, controllable torque about the body's ({:.3}, {:.3})",
            p.label(),
            f.spin_sign(),
            f.torque_axis().x,
            f.torque_axis().y
        );
    }
    if let Some(png) = &a.plot {
        if let Some(d) = png.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d)?;
        }
        crate::sim::vehicle_plot::draw_vehicle(png, &v)?;
        say!("wrote {}", png.display());
    }
    Ok(())
}
