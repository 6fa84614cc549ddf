//! `birotor campaign` and `birotor campaign merge`: the shell around `sim::campaign` (threads,
//! progress bar, files, shard selection from flags or a cluster's environment).
use super::say;
use crate::sim::campaign::replay::ReplayFile;
use crate::sim::campaign::spec::Spec;
use crate::sim::campaign::summary::{summarise, Summary};
use crate::sim::campaign::table::{self, Row};
use crate::sim::campaign::{report, run::Outcome, run_one, shard_indices, worst};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use rayon::prelude::*;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CampaignArgs {
    #[command(subcommand)]
    pub command: Option<CampaignCommand>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Debug, Subcommand)]
pub enum CampaignCommand {
    /// Merge shard outputs into one (rows in run-index order), with its summary and report.
    Merge(MergeArgs),
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Campaign spec (TOML).
    #[arg(long, default_value = "config/campaign.toml")]
    pub spec: PathBuf,
    /// Runs in the whole campaign (a shard flies its share of them).
    #[arg(long, default_value_t = 1000)]
    pub runs: u64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder: runs.parquet, summary.json, report.md, figures, worst/, spec.toml.
    #[arg(long, default_value = "out/campaign")]
    pub out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// This process's shard, 0-based: `I/K`. Without it, a Slurm job array's
    /// SLURM_ARRAY_TASK_ID − SLURM_ARRAY_TASK_MIN of SLURM_ARRAY_TASK_COUNT, or a Kubernetes
    /// Indexed Job's JOB_COMPLETION_INDEX of --shard-count; else the whole campaign.
    #[arg(long, value_name = "I/K")]
    pub shard: Option<String>,
    /// The shard count K when the index comes from JOB_COMPLETION_INDEX.
    #[arg(long)]
    pub shard_count: Option<u64>,
    /// How many worst runs to write as scenario files.
    #[arg(long, default_value_t = 20)]
    pub worst: usize,
    /// Override a spec key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// The vehicle file (e.g. config/x450.toml) in place of the controller configuration's.
    #[arg(long, value_name = "FILE")]
    pub vehicle: Option<std::path::PathBuf>,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Shard output folders.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 20)]
    pub worst: usize,
}

/// The shard of this process: the flag, else Slurm's array, else a Kubernetes Indexed Job.
pub fn resolve_shard(
    flag: Option<&str>,
    count_flag: Option<u64>,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<(u64, u64)> {
    let num = |name: &str| -> Result<Option<u64>> {
        env(name)
            .map(|v| {
                v.trim()
                    .parse::<u64>()
                    .with_context(|| format!("{name}={v} is not a number"))
            })
            .transpose()
    };
    let (i, k) = if let Some(s) = flag {
        let (i, k) = s
            .split_once('/')
            .with_context(|| format!("--shard {s}: expected I/K"))?;
        (
            i.trim().parse().with_context(|| format!("--shard {s}"))?,
            k.trim().parse().with_context(|| format!("--shard {s}"))?,
        )
    } else if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
        let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        let count = num("SLURM_ARRAY_TASK_COUNT")?
            .context("SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not")?;
        (
            id.checked_sub(min).context("SLURM_ARRAY_TASK_ID < MIN")?,
            count,
        )
    } else if let Some(i) = num("JOB_COMPLETION_INDEX")? {
        let k =
            count_flag.context("JOB_COMPLETION_INDEX is set: give the count with --shard-count")?;
        (i, k)
    } else {
        (0, 1)
    };
    if k == 0 || i >= k {
        bail!("shard {i}/{k}: need 0 <= I < K");
    }
    Ok((i, k))
}

pub fn main(a: CampaignArgs) -> Result<()> {
    match a.command {
        Some(CampaignCommand::Merge(m)) => merge(m),
        None => run(a.run),
    }
}

fn run(a: RunArgs) -> Result<()> {
    let mut sets: Vec<String> = a
        .vehicle
        .iter()
        .map(|v| super::cli::vehicle_set("controller.vehicle", v))
        .collect();
    sets.extend_from_slice(&a.sets);
    let spec = Spec::load(&a.spec, &sets)?;
    let (shard, count) = resolve_shard(a.shard.as_deref(), a.shard_count, &|k| {
        std::env::var(k).ok()
    })?;
    let jobs = a.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let indices: Vec<u64> = shard_indices(a.runs, shard, count).collect();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs).build()?;
    let bar = progress(indices.len() as u64);
    let landed = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let t0 = Instant::now();
    let rows: Vec<Row> = pool.install(|| {
        indices
            .par_iter()
            .map(|&i| {
                let r = run_one(&spec, a.seed, i);
                let l = landed.fetch_add(
                    usize::from(r.result.outcome == Outcome::Landed),
                    Ordering::Relaxed,
                ) + usize::from(r.result.outcome == Outcome::Landed);
                let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                if let Some(b) = &bar {
                    b.set_message(format!("landed {:.1} %", 100.0 * l as f64 / d as f64));
                    b.inc(1);
                }
                r
            })
            .collect()
    });
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let wall = t0.elapsed().as_secs_f64();
    let summary = summarise(&spec.name, a.seed, [shard, count], &rows, wall, jobs);
    write_out(&a.out, &spec, a.seed, &rows, &summary, a.worst)?;
    print_summary(&summary, &a.out);
    Ok(())
}

fn progress(n: u64) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let b = indicatif::ProgressBar::new(n);
    let style = indicatif::ProgressStyle::with_template(
        "{bar:40} {pos}/{len} runs  {per_sec}  ETA {eta}  {msg}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    b.set_style(style);
    Some(b)
}

/// Everything a campaign output folder holds.
pub fn write_out(
    out: &Path,
    spec: &Spec,
    seed: u64,
    rows: &[Row],
    summary: &Summary,
    n_worst: usize,
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join("spec.toml"), toml::to_string(spec)?)?;
    table::write(&out.join("runs.parquet"), rows)?;
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(summary)? + "\n",
    )?;
    let wdir = out.join("worst");
    if wdir.exists() {
        std::fs::remove_dir_all(&wdir)?;
    }
    std::fs::create_dir_all(&wdir)?;
    let worst = worst(rows, n_worst);
    for (k, r) in worst.iter().enumerate() {
        let f = ReplayFile::new(spec, seed, &r.inputs, &r.result);
        let head = format!(
            "# Campaign {} seed {} run {}: {} ({}). Replay: birotor sim --scenario THIS_FILE\n",
            spec.name,
            seed,
            r.inputs.index,
            r.result.outcome.name(),
            r.inputs.kind.name()
        );
        std::fs::write(
            wdir.join(format!("{k:02}-run{}.toml", r.inputs.index)),
            head + &f.to_toml()?,
        )?;
    }
    report::write(out, spec, summary, rows, &worst)?;
    Ok(())
}

fn print_summary(s: &Summary, out: &Path) {
    say!(
        "campaign {}: {} runs (shard {}/{}), seed {}, {:.1} s wall, {:.1} runs/s on {} jobs",
        s.spec,
        s.runs,
        s.shard[0],
        s.shard[1],
        s.seed,
        s.wall_s,
        s.runs_per_s,
        s.jobs
    );
    say!(
        "  landed {}  crashed {}  terminated {}  fly-aways {} (timeouts {})  flying {}",
        s.landed,
        s.crashed,
        s.terminated,
        s.fly_aways,
        s.timeouts,
        s.flying
    );
    if let Some(why) = s.terminations_line() {
        say!("  terminated by cause: {why}");
    }
    say!(
        "  success {:.2} % (95 % Wilson {:.2}-{:.2} %)  missed {}  false alarms {}",
        100.0 * s.success_rate,
        100.0 * s.success_rate_ci95[0],
        100.0 * s.success_rate_ci95[1],
        s.missed_detections,
        s.false_alarms
    );
    if s.degraded > 0 || s.by_kind.iter().any(|(k, _, _)| k == "partial") {
        let why: Vec<String> = s
            .escalated
            .iter()
            .map(|(w, n)| format!("{w} {n}"))
            .collect();
        say!(
            "  partial: DEGRADED {}  landed as a quadrotor {}  escalated to birotor {} ({})",
            s.degraded,
            s.degraded_landed,
            s.escalated.iter().map(|(_, n)| n).sum::<usize>(),
            if why.is_empty() {
                "none".to_string()
            } else {
                why.join(", ")
            }
        );
    }
    say!("wrote {}", out.display());
}

fn merge(m: MergeArgs) -> Result<()> {
    let mut rows = Vec::new();
    let mut spec: Option<Spec> = None;
    let mut seed = None;
    let mut wall = 0.0f64;
    let mut jobs = 0;
    for d in &m.dirs {
        let text = std::fs::read_to_string(d.join("spec.toml"))
            .with_context(|| format!("{}: spec.toml", d.display()))?;
        let s: Spec =
            toml::from_str(&text).with_context(|| format!("{}/spec.toml", d.display()))?;
        let sum: Summary = serde_json::from_str(
            &std::fs::read_to_string(d.join("summary.json"))
                .with_context(|| format!("{}: summary.json", d.display()))?,
        )?;
        match (&spec, seed) {
            (Some(s0), Some(seed0)) if *s0 != s || seed0 != sum.seed => {
                bail!(
                    "{}: another spec or seed than {}",
                    d.display(),
                    m.dirs[0].display()
                )
            }
            _ => {}
        }
        spec = Some(s);
        seed = Some(sum.seed);
        // Shards run side by side: the merged wall time is the longest shard's.
        wall = wall.max(sum.wall_s);
        jobs += sum.jobs;
        rows.extend(table::read(&d.join("runs.parquet"))?);
    }
    let (Some(spec), Some(seed)) = (spec, seed) else {
        bail!("nothing to merge");
    };
    rows.sort_by_key(|r| r.inputs.index);
    if let Some(w) = rows
        .windows(2)
        .find(|w| w[0].inputs.index == w[1].inputs.index)
    {
        bail!("run {} appears in two shards", w[0].inputs.index);
    }
    let summary = summarise(&spec.name, seed, [0, 1], &rows, wall, jobs);
    write_out(&m.out, &spec, seed, &rows, &summary, m.worst)?;
    print_summary(&summary, &m.out);
    Ok(())
}
