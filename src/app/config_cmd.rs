//! `birotor config show [NAME]` and `birotor config list`: the effective configuration, the
//! merged TOML after includes and `--set`, as a file a user can start from; and the built-in
//! (shipped) files. Loading is `config`'s; this maps each shipped file to its type for the check.
use crate::config::embedded::{self, Kind};
use crate::config::{self, ConfigError, Origin};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct ConfigArgs {
    #[command(subcommand)]
    pub command: ConfigCommand,
}

#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the effective configuration: includes resolved, `--set` applied, checked.
    Show(ShowArgs),
    /// List the built-in configuration files (and which a file in ./config overrides).
    List,
}

#[derive(Debug, Args)]
pub struct ShowArgs {
    /// A shipped file (`daemon`, `daemon.toml`: read as `config/daemon.toml`, the built-in copy
    /// when that is not on disk), or a path. Default: the daemon's.
    pub name: Option<String>,
    /// Override a key, as the programs' `--set` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

pub fn main(a: ConfigArgs) -> anyhow::Result<()> {
    let text = match a.command {
        ConfigCommand::Show(s) => show(s.name.as_deref(), &s.sets)?,
        ConfigCommand::List => list(),
    };
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        // `birotor config show | head`: the reader has what it wanted.
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}

/// The shipped file `name` names, with or without `.toml`.
fn shipped(name: &str) -> Option<&'static embedded::File> {
    embedded::get(name).or_else(|| embedded::get(&format!("{name}.toml")))
}

/// The effective configuration `name` names, as TOML text, after checking it as what it is (a
/// path that is not a shipped file's is checked as TOML only).
pub fn show(name: Option<&str>, sets: &[String]) -> Result<String, ConfigError> {
    let name = name.unwrap_or("daemon.toml");
    let (path, kind) = match shipped(name) {
        Some(f) => (Path::new(embedded::DIR).join(f.name), Some(f.kind)),
        None => (PathBuf::from(name), None),
    };
    let origin = Origin::find(&path);
    let table = config::load_origin(&origin, sets)?;
    if let Some(kind) = kind {
        check(kind, table.clone(), &path)?;
    }
    let from = match &origin {
        Origin::Disk(p) => p.display().to_string(),
        Origin::Embedded(n) => format!("the built-in {n}"),
    };
    let body = toml::to_string(&table).map_err(|e| ConfigError::Parse {
        path: path.clone(),
        message: e.to_string(),
    })?;
    Ok(format!(
        "# birotor config show {name}: {from}, includes resolved{}\n{body}",
        if sets.is_empty() {
            String::new()
        } else {
            format!(", --set {}", sets.join(" --set "))
        }
    ))
}

/// Parse `table` as the type of `kind` and validate it.
pub fn check(kind: Kind, table: toml::Table, path: &Path) -> Result<(), ConfigError> {
    use crate::app::daemon_config::DaemonConfig;
    use crate::flight::{
        detector::DetectorConfig, law::LawsConfig, quad::QuadGains, vehicle::Vehicle,
    };
    use crate::sim::{
        campaign::spec::Spec, plant_model::PlantModel, scenario::Scenario, vehicle::SitlScenario,
    };
    match kind {
        Kind::Scenario => config::parse::<Scenario>(table, path).map(drop),
        Kind::Daemon => config::parse::<DaemonConfig>(table, path).map(drop),
        Kind::Sitl => config::parse::<SitlScenario>(table, path).map(drop),
        Kind::Vehicle => config::parse::<Vehicle>(table, path).map(drop),
        Kind::Laws => config::parse::<LawsConfig>(table, path).map(drop),
        Kind::Quad => config::parse::<QuadGains>(table, path).map(drop),
        Kind::Detector => config::parse::<DetectorConfig>(table, path).map(drop),
        Kind::Plant => config::parse::<PlantModel>(table, path).map(drop),
        Kind::Campaign => config::parse::<Spec>(table, path).map(drop),
    }
}

/// One line per built-in file: its name, what it is, and whether a file on disk overrides it.
pub fn list() -> String {
    let width = embedded::FILES
        .iter()
        .map(|f| f.name.len())
        .max()
        .unwrap_or(0);
    embedded::FILES
        .iter()
        .map(|f| {
            let path = Path::new(embedded::DIR).join(f.name);
            let disk = match Origin::find(&path) {
                Origin::Disk(p) => format!("  ({} on disk overrides it)", p.display()),
                Origin::Embedded(_) => String::new(),
            };
            let line = format!("{:width$}  {:8}{disk}", f.name, f.kind.name());
            line.trim_end().to_string() + "\n"
        })
        .collect()
}
