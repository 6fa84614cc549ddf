//! `birotor sim`: run a scenario offline with one or both laws and write the report.
use super::say;
use crate::flight::law::LawKind;
use crate::sim::{report, run, scenario::Scenario};
use clap::{Args, ValueEnum};
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Controllers {
    Pid,
    Backstepping,
    Both,
}

impl Controllers {
    pub fn kinds(self) -> Vec<LawKind> {
        match self {
            Controllers::Pid => vec![LawKind::Pid],
            Controllers::Backstepping => vec![LawKind::Backstepping],
            Controllers::Both => vec![LawKind::Pid, LawKind::Backstepping],
        }
    }
}

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Scenario file (TOML).
    #[arg(long, default_value = "config/case-study.toml")]
    pub scenario: PathBuf,
    #[arg(long, value_enum, default_value = "both")]
    pub controller: Controllers,
    /// Output folder: <controller>/timeseries.csv, <controller>/summary.json, *.png.
    #[arg(long, default_value = "out/case-study")]
    pub out: PathBuf,
    /// Override a scenario key, e.g. `--set laws.pid.position_kp=[3,3,3]` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// The vehicle file (e.g. config/x450.toml) in place of the configuration's own.
    #[arg(long, value_name = "FILE")]
    pub vehicle: Option<PathBuf>,
}

pub fn main(args: SimArgs) -> anyhow::Result<()> {
    if crate::sim::campaign::replay::ReplayFile::is_one(&args.scenario) {
        return replay(&args);
    }
    let mut sets = args.sets.clone();
    if let Some(v) = &args.vehicle {
        sets.insert(0, super::cli::vehicle_set("vehicle", v));
    }
    let scenario = Scenario::load_with(&args.scenario, &sets)?;
    tracing::info!(scenario = %scenario.name, pair = scenario.pair().label(), "running");
    let runs: Vec<_> = args
        .controller
        .kinds()
        .into_iter()
        .map(|k| run::run(&scenario, k))
        .collect();
    report::write_all(&args.out, &runs)?;
    say!(
        "{} ({}), motors {} flying",
        scenario.name,
        scenario.description,
        scenario.pair().label()
    );
    print!("{}", report::table(&runs));
    for r in runs.iter().filter(|r| r.summary.diverged) {
        say!(
            "{} DIVERGED at t = {:.2} s (tilt above {}° or error above {} m)",
            r.law.name(),
            r.summary.duration_s,
            scenario.limits.max_tilt_deg,
            scenario.limits.max_position_error_m
        );
    }
    say!("wrote {}", args.out.display());
    Ok(())
}

/// A campaign's worst-case file: fly the run again, check it is the recorded one, write the flight.
fn replay(args: &SimArgs) -> anyhow::Result<()> {
    use crate::sim::campaign::replay::ReplayFile;
    let f = ReplayFile::load(&args.scenario, &args.sets)?;
    let (r, same, trace) = f.replay();
    std::fs::create_dir_all(&args.out)?;
    std::fs::write(args.out.join("flight.csv"), ReplayFile::csv(&trace))?;
    std::fs::write(
        args.out.join("result.json"),
        serde_json::to_string_pretty(&r)? + "\n",
    )?;
    let run = &f.campaign_run;
    say!(
        "campaign {} run {}: motor {} {} at {:.2} s after the set point: {}",
        run.spec.name,
        run.inputs.index,
        run.inputs.motor,
        run.inputs.kind.name(),
        run.inputs.failure_after_s,
        r.outcome.name()
    );
    say!(
        "  {}",
        if same {
            "identical to the campaign's result"
        } else {
            "DIFFERS from the campaign's result"
        }
    );
    say!("wrote {}", args.out.display());
    if !same {
        anyhow::bail!("the replay differs from the recorded run");
    }
    Ok(())
}
