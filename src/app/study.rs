//! `birotor stability` and `birotor envelope`: the studies behind the shipped default gains.
use super::say;
use crate::flight::law::LawKind;
use crate::flight::motor::Motor;
use crate::sim::scenario::Scenario;
use crate::sim::{envelope, run, stability};
use anyhow::Context as _;
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct StabilityArgs {
    /// Hover scenario (its position, vehicle and laws).
    #[arg(long, default_value = "config/hover.toml")]
    pub scenario: PathBuf,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// The vehicle file (e.g. config/x450.toml) in place of the configuration's own.
    #[arg(long, value_name = "FILE")]
    pub vehicle: Option<PathBuf>,
    /// Spin rates (rad/s) for the sweep; each is made the steady spin by scaling Fo_z.
    #[arg(long, value_delimiter = ',', default_value = "3,4,5,5.5,6,7,8,10,12",
          value_parser = super::cli::spin_rad_s)]
    pub spins: Vec<f64>,
    /// Skip the nonlinear hover.
    #[arg(long)]
    pub no_hover: bool,
}

/// `sets` with `--vehicle` first (so that a `--set vehicle.KEY` still applies on top).
fn with_vehicle(sets: &[String], vehicle: &Option<PathBuf>) -> Vec<String> {
    let mut out: Vec<String> = vehicle
        .iter()
        .map(|v| super::cli::vehicle_set("vehicle", v))
        .collect();
    out.extend_from_slice(sets);
    out
}

pub fn stability_main(a: StabilityArgs) -> anyhow::Result<()> {
    for motor in [Motor::ALL[1], Motor::ALL[0]] {
        let mut s = Scenario::load_with(&a.scenario, &with_vehicle(&a.sets, &a.vehicle))?;
        s.failed_motor = motor;
        let spin = stability::steady_spin(&s);
        s.initial.body_rates_rad_s[2] = spin;
        say!(
            "== motors {} flying, steady spin {spin:.2} rad/s",
            s.pair().label()
        );
        for law in [LawKind::Pid, LawKind::Backstepping] {
            let l = stability::linearise(&s, law);
            let hover = if a.no_hover {
                String::new()
            } else {
                let r = run::run(&s, law);
                format!(
                    "  | {:.0} s hover: max tilt after 10 s {:.2}°, final error {:.4} m{}",
                    r.summary.duration_s,
                    r.rows
                        .iter()
                        .filter(|x| x.t >= 10.0)
                        .map(|x| x.tilt_total)
                        .fold(0.0, f64::max)
                        .to_degrees(),
                    r.summary.final_error_m,
                    if r.summary.diverged { ", DIVERGED" } else { "" }
                )
            };
            say!(
                "{:<13} |λ|max {:.5}  growth {:+.4} 1/s  mode {:.2} rad/s{hover}",
                law.name(),
                l.spectral_radius,
                l.growth_rate_per_s,
                l.frequency_rad_s
            );
            let sweep: Vec<String> = a
                .spins
                .iter()
                .map(|&w| {
                    let mut t = s.clone();
                    t.vehicle.rotational_drag_n_m_s[2] *= spin.abs() / w;
                    let l = stability::linearise(&t, law);
                    format!("{w}:{:+.3}", l.growth_rate_per_s)
                })
                .collect();
            say!(
                "              growth rate by spin [rad/s:1/s]  {}",
                sweep.join("  ")
            );
        }
    }
    Ok(())
}

#[derive(Debug, Args)]
pub struct EnvelopeArgs {
    /// Laws file to fly.
    #[arg(long, default_value = "config/envelope.toml")]
    pub scenario: PathBuf,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// The vehicle file (e.g. config/x450.toml) in place of the configuration's own.
    #[arg(long, value_name = "FILE")]
    pub vehicle: Option<PathBuf>,
    /// Print every case, not only the worst per law and pair.
    #[arg(long)]
    pub all: bool,
    /// Sweep the scenario's `envelope.recovery` grid through this daemon configuration's
    /// supervisor (recovery, then its landing or a chapter law) instead of the laws alone.
    #[arg(long, value_name = "DAEMON_CONFIG")]
    pub recovery: Option<PathBuf>,
}

pub fn envelope_main(a: EnvelopeArgs) -> anyhow::Result<()> {
    let s = Scenario::load_with(&a.scenario, &with_vehicle(&a.sets, &a.vehicle))?;
    if let Some(path) = &a.recovery {
        let grid = s
            .envelope
            .as_ref()
            .and_then(|g| g.recovery.clone())
            .context("the scenario has no [envelope.recovery] table")?;
        let cfg =
            crate::app::daemon_config::DaemonConfig::load(path, &with_vehicle(&[], &a.vehicle))?;
        let chapter = |law: crate::flight::law::LawKind| {
            let mut c = cfg.clone();
            c.supervisor.law = law;
            if let Some(r) = c.supervisor.recovery.as_mut() {
                r.landing = None;
            }
            c
        };
        let (pid, bs) = (
            chapter(crate::flight::law::LawKind::Pid),
            chapter(crate::flight::law::LawKind::Backstepping),
        );
        let primary = || cfg.supervisor();
        let with_pid = || pid.supervisor();
        let with_bs = || bs.supervisor();
        let landings: [(
            &'static str,
            &dyn Fn() -> crate::flight::supervisor::Supervisor,
        ); 3] = [
            ("primary axis", &primary),
            ("backstepping", &with_bs),
            ("pid", &with_pid),
        ];
        let motors = s
            .envelope
            .as_ref()
            .map(|g| g.failed_motors.clone())
            .unwrap_or_default();
        let cases = crate::sim::recovery_envelope::sweep(
            &grid,
            &cfg.vehicle,
            &motors,
            &landings,
            cfg.period_s(),
        );
        print!("{}", crate::sim::recovery_envelope::table(&cases));
        if a.all {
            print!("{}", crate::sim::recovery_envelope::failures(&cases));
        }
        return Ok(());
    }
    let report = envelope::sweep(&s);
    print!("{}", envelope::table(&report, a.all));
    Ok(())
}
