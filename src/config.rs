//! Configuration files: TOML through serde, unknown keys rejected, values checked.
//!
//! A file may pull another in with `file = "other.toml"` inside a table and override any of its
//! keys beside it; the merged table is then parsed strictly, so an unknown key anywhere is an error
//! that names it.
//!
//! The shipped files are compiled in ([`embedded`]): a default path `config/NAME` that is not on
//! disk reads the built-in copy, so the programs work from any folder.
pub mod embedded;
pub mod params;

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: `{key}` {message}")]
    Invalid {
        path: PathBuf,
        key: String,
        message: String,
    },
}

/// An error about one key, before the file it came from is known.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyError {
    pub key: String,
    pub message: String,
}

impl KeyError {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
        }
    }
    pub fn within(self, prefix: &str) -> Self {
        Self {
            key: format!("{prefix}.{}", self.key),
            message: self.message,
        }
    }
    pub fn at(self, path: &Path) -> ConfigError {
        ConfigError::Invalid {
            path: path.to_path_buf(),
            key: self.key,
            message: self.message,
        }
    }
}

/// Range checks shared by every config type.
pub fn positive(key: &str, v: f64) -> Result<(), KeyError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("must be a finite number > 0, got {v}"),
        ))
    }
}

pub fn non_negative(key: &str, v: f64) -> Result<(), KeyError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("must be a finite number >= 0, got {v}"),
        ))
    }
}

/// A number as people write it: plain near 1, in exponent notation when very large or small.
pub fn show(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e7).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// `lo <= v <= hi` and finite (NaN fails).
pub fn in_range(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), KeyError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!(
                "must be a finite number in [{}, {}], got {}",
                show(lo),
                show(hi),
                show(v)
            ),
        ))
    }
}

/// `lo <= v <= hi`, for counts and integer rates.
pub fn int_in_range(key: &str, v: u64, lo: u64, hi: u64) -> Result<(), KeyError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(KeyError::new(
            key,
            format!("must be in {lo}..={hi}, got {v}"),
        ))
    }
}

/// Bounds shared by every frequency, speed and time in the configuration and on the command
/// line: wide enough for any real use, narrow enough that no timer, `Duration` or step count
/// derived from them can overflow, vanish or run for ever.
pub mod bounds {
    /// Frequencies of timers and telemetry (Hz).
    pub const MIN_HZ: f64 = 0.01;
    pub const MAX_HZ: f64 = 1000.0;
    /// Control loops (Hz); integer rates.
    pub const MAX_CONTROL_HZ: u64 = 1000;
    pub const MAX_PLANT_HZ: u64 = 100_000;
    /// Speeds (m/s) and speed factors.
    pub const MIN_SPEED: f64 = 1e-3;
    pub const MAX_SPEED: f64 = 1e4;
    /// Transport delays and delay compensation (s).
    pub const MAX_DELAY_S: f64 = 10.0;
    /// Durations and times (s): about 116 days.
    pub const MAX_DURATION_S: f64 = 1e7;
}

/// A frequency in [`bounds::MIN_HZ`], [`bounds::MAX_HZ`].
pub fn frequency(key: &str, hz: f64) -> Result<(), KeyError> {
    in_range(key, hz, bounds::MIN_HZ, bounds::MAX_HZ)
}

/// A time or duration in [0, [`bounds::MAX_DURATION_S`]].
pub fn duration(key: &str, s: f64) -> Result<(), KeyError> {
    in_range(key, s, 0.0, bounds::MAX_DURATION_S)
}

/// A duration in (0, [`bounds::MAX_DURATION_S`]].
pub fn positive_duration(key: &str, s: f64) -> Result<(), KeyError> {
    positive(key, s)?;
    duration(key, s)
}

/// A speed in [[`bounds::MIN_SPEED`], [`bounds::MAX_SPEED`]].
pub fn speed(key: &str, v: f64) -> Result<(), KeyError> {
    in_range(key, v, bounds::MIN_SPEED, bounds::MAX_SPEED)
}

pub fn finite(key: &str, v: &[f64]) -> Result<(), KeyError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(KeyError::new(key, format!("must be finite, got {v:?}")))
    }
}

pub fn all_positive(key: &str, v: &[f64]) -> Result<(), KeyError> {
    v.iter().try_for_each(|&x| positive(key, x))
}

pub fn all_non_negative(key: &str, v: &[f64]) -> Result<(), KeyError> {
    v.iter().try_for_each(|&x| non_negative(key, x))
}

pub trait Validate {
    fn validate(&self) -> Result<(), KeyError>;
}

/// Where a configuration file's text comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// A file on disk (whatever is at the path: the file rules of [`read_text`] apply).
    Disk(PathBuf),
    /// A shipped file compiled into the binary, by its name in [`embedded::DIR`].
    Embedded(&'static str),
}

impl Origin {
    /// `path` itself if anything is there; else, for a default path `config/NAME` naming a
    /// shipped file, the built-in copy. Any other missing path stays on disk, to fail naming it.
    pub fn find(path: &Path) -> Origin {
        let missing = matches!(
            std::fs::symlink_metadata(path),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound
        );
        let shipped = || {
            let mut parts = path
                .components()
                .filter(|c| !matches!(c, std::path::Component::CurDir));
            match (parts.next(), parts.next(), parts.next()) {
                (
                    Some(std::path::Component::Normal(dir)),
                    Some(std::path::Component::Normal(name)),
                    None,
                ) if dir == embedded::DIR => embedded::get(name.to_str()?),
                _ => None,
            }
        };
        match shipped().filter(|_| missing) {
            Some(f) => Origin::Embedded(f.name),
            None => Origin::Disk(path.to_path_buf()),
        }
    }

    /// The path messages name: the file's, or `config/NAME` for a built-in one.
    pub fn path(&self) -> PathBuf {
        match self {
            Origin::Disk(p) => p.clone(),
            Origin::Embedded(name) => Path::new(embedded::DIR).join(name),
        }
    }

    fn text(&self) -> Result<std::borrow::Cow<'static, str>, ConfigError> {
        match self {
            Origin::Disk(p) => read_text(p).map(Into::into),
            Origin::Embedded(name) => {
                embedded::get(name)
                    .map(|f| f.text.into())
                    .ok_or_else(|| ConfigError::Parse {
                        path: self.path(),
                        message: "not a built-in configuration file".into(),
                    })
            }
        }
    }

    /// The file a `file = "name"` include in this one names: beside it on disk; among the
    /// built-in files for a built-in one (an absolute path is on disk for both).
    fn include(&self, name: &str) -> Result<Origin, ConfigError> {
        let target = Path::new(name);
        match self {
            Origin::Disk(p) => Ok(Origin::Disk(
                p.parent().unwrap_or(Path::new(".")).join(target),
            )),
            Origin::Embedded(_) if target.is_absolute() => Ok(Origin::Disk(target.into())),
            Origin::Embedded(_) => {
                let mut parts = target
                    .components()
                    .filter(|c| !matches!(c, std::path::Component::CurDir));
                let file = match (parts.next(), parts.next()) {
                    (Some(std::path::Component::Normal(n)), None) => {
                        n.to_str().and_then(embedded::get)
                    }
                    _ => None,
                };
                file.map(|f| Origin::Embedded(f.name))
                    .ok_or_else(|| ConfigError::Parse {
                        path: Path::new(embedded::DIR).join(target),
                        message: "not a built-in configuration file (an include in a built-in \
                                  file names another built-in one: `birotor config list`)"
                            .into(),
                    })
            }
        }
    }
}

/// Read a TOML file into a table, resolving `file = "..."` includes (see [`load_table_with`]).
pub fn load_table(path: &Path) -> Result<toml::Table, ConfigError> {
    load_table_with(path, &[])
}

/// The effective configuration at `path` (on disk, or the built-in copy of a default path not on
/// disk, see [`Origin::find`]): the merged table after `--set` overrides and includes.
pub fn load_table_with(path: &Path, sets: &[String]) -> Result<toml::Table, ConfigError> {
    let origin = Origin::find(path);
    if let Origin::Embedded(name) = origin {
        tracing::info!(
            "{} is not on disk: using the built-in {name} (`birotor config show {name}` prints it)",
            path.display()
        );
    }
    load_origin(&origin, sets)
}

/// The merged table of one file: the overrides act as if written in it (so `laws.file=x.toml`
/// swaps an include), then its includes are resolved.
pub fn load_origin(origin: &Origin, sets: &[String]) -> Result<toml::Table, ConfigError> {
    let mut table = read_raw(origin, 0)?;
    for s in sets {
        set(&mut table, s).map_err(|message| ConfigError::Parse {
            path: origin.path(),
            message: format!("--set {s}: {message}"),
        })?;
    }
    resolve_includes(&mut table, origin, 0)?;
    Ok(table)
}

fn load_table_depth(origin: &Origin, depth: usize) -> Result<toml::Table, ConfigError> {
    let mut table = read_raw(origin, depth)?;
    resolve_includes(&mut table, origin, depth)?;
    Ok(table)
}

/// Largest configuration file read.
pub const MAX_FILE_BYTES: u64 = 1 << 20;

/// The text of a configuration file: only a regular file of at most [`MAX_FILE_BYTES`], so a
/// device (`/dev/urandom`), a FIFO or a directory is refused rather than read for ever.
pub fn read_text(path: &Path) -> Result<String, ConfigError> {
    use std::io::Read;
    let io = |source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    };
    let refuse = |message: String| ConfigError::Parse {
        path: path.to_path_buf(),
        message,
    };
    // Checked before opening: opening a FIFO blocks until someone writes to it.
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(refuse("not a regular file".into()));
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(refuse(format!(
            "{} bytes, larger than the {MAX_FILE_BYTES}-byte limit for a configuration file",
            meta.len()
        )));
    }
    let file = std::fs::File::open(path).map_err(io)?;
    let mut bytes = Vec::new();
    // The file may have grown since: never read more than the limit.
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(refuse(format!(
            "larger than the {MAX_FILE_BYTES}-byte limit for a configuration file"
        )));
    }
    String::from_utf8(bytes).map_err(|_| refuse("not UTF-8 text".into()))
}

fn read_raw(origin: &Origin, depth: usize) -> Result<toml::Table, ConfigError> {
    if depth > 8 {
        return Err(ConfigError::Parse {
            path: origin.path(),
            message: "`file` includes nest deeper than 8 levels".into(),
        });
    }
    let text = origin.text()?;
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            path: origin.path(),
            message: e.to_string(),
        })?;
    Ok(table)
}

fn resolve_includes(
    table: &mut toml::Table,
    origin: &Origin,
    depth: usize,
) -> Result<(), ConfigError> {
    // Inner includes first, so that what this file writes (included or not) overrides its base.
    for (_, v) in table.iter_mut() {
        if let toml::Value::Table(t) = v {
            resolve_includes(t, origin, depth)?;
        }
    }
    if let Some(v) = table.remove("file") {
        let Some(name) = v.as_str() else {
            return Err(ConfigError::Invalid {
                path: origin.path(),
                key: "file".into(),
                message: "must be a string path".into(),
            });
        };
        let base = load_table_depth(&origin.include(name)?, depth + 1)?;
        let overrides = std::mem::replace(table, base);
        merge(table, overrides);
    }
    Ok(())
}

/// Overlay `over` onto `base`, table by table.
pub fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Parse a merged table strictly and validate it.
pub fn parse<T: DeserializeOwned + Validate>(
    table: toml::Table,
    path: &Path,
) -> Result<T, ConfigError> {
    let value: T = toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
    value.validate().map_err(|e| e.at(path))?;
    Ok(value)
}

pub fn load<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigError> {
    parse(load_table(path)?, path)
}

/// Load with `dotted.key=value` overrides (value in TOML syntax; a bare word is a string).
pub fn load_with<T: DeserializeOwned + Validate>(
    path: &Path,
    sets: &[String],
) -> Result<T, ConfigError> {
    parse(load_table_with(path, sets)?, path)
}

/// Apply one `dotted.key=value` override to a table.
pub fn set(table: &mut toml::Table, assignment: &str) -> Result<(), String> {
    let (key, value) = assignment
        .split_once('=')
        .ok_or_else(|| "expected key=value".to_string())?;
    let value: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or(toml::Value::String(value.to_string())),
        Err(_) => toml::Value::String(value.to_string()),
    };
    let mut parts: Vec<&str> = key.trim().split('.').collect();
    let last = parts.pop().filter(|k| !k.is_empty()).ok_or("empty key")?;
    let mut t = table;
    for p in parts {
        t = t
            .entry(p)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| format!("`{p}` is not a table"))?;
    }
    t.insert(last.to_string(), value);
    Ok(())
}
