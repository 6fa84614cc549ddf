//! Parameters: the keys of a configuration an operator may read and change from a ground station
//! (the MAVLink parameter protocol, `link::gcs`), declared once per program as a table beside its
//! configuration structs (`app::daemon_config::DAEMON_PARAMS`, `app::sitl::SITL_PARAMS`): a short
//! name (MAVLink holds 16 characters), a kind, a range, a unit, the configuration key it stands
//! for, a description, and a getter and setter on the configuration itself, so that the table
//! cannot drift from the structs (a test round-trips every entry through them).
//!
//! **Encoding.** Every parameter goes on the wire as MAV_PARAM_TYPE_REAL32. Integer and choice
//! parameters hold exact integers (all below 2^24, so an f32 carries them exactly); a value that
//! is not an integer is refused for them. No byte-wise encoding: a ground station needs no
//! capability bit to read them, and MAVProxy shows them as they are.
//!
//! **Persistence.** A program given `--params PATH` keeps the parameters set from a ground
//! station in a small TOML file, `NAME = value` per line, written whole and atomically (a
//! temporary file beside it, then a rename). Precedence: the configuration file, then the
//! parameters file, then `--set` (last wins: a `--set` of a parameter's key, or of a table
//! holding it, masks the persisted value).
use std::fmt::Write as _;

/// What values a parameter takes (all sent as REAL32).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Real,
    /// An integer (a bit mask, a count).
    Int,
    /// An index into these words (the value `i` stands for `words[i]`).
    Choice(&'static [&'static str]),
    /// 0 or 1.
    Flag,
}

/// When a change takes effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Apply {
    /// At once.
    Now,
    /// From the next control step outside EMERGENCY: gains and the law never change under a
    /// birotor flight in progress.
    OutsideEmergency,
    /// From the next time the vehicle is on the ground (WAITING, LANDED, TERMINATED): what flies
    /// or watches the vehicle (the role, the detector) does not change in flight.
    OnGround,
}

/// One parameter of a configuration `C`.
pub struct Param<C: 'static> {
    /// At most 16 characters, upper case, unique in its table.
    pub name: &'static str,
    pub kind: Kind,
    pub min: f64,
    pub max: f64,
    pub unit: &'static str,
    /// The configuration key it stands for (`stringify!` of the field path; see [`Param::key`]).
    pub path: &'static str,
    pub doc: &'static str,
    pub apply: Apply,
    pub get: fn(&C) -> f64,
    pub set: fn(&mut C, f64),
}

impl<C> std::fmt::Debug for Param<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Param")
            .field("name", &self.name)
            .field("key", &self.key())
            .finish()
    }
}

impl<C> Param<C> {
    /// The dotted configuration key, with an array index where there is one
    /// (`laws.pid.position_kp[0]`).
    pub fn key(&self) -> String {
        self.path.chars().filter(|c| !c.is_whitespace()).collect()
    }

    /// The key without its array index: what a `--set` names.
    pub fn table_key(&self) -> String {
        let k = self.key();
        match k.find('[') {
            Some(i) => k[..i].to_string(),
            None => k,
        }
    }

    /// Whether `v` is a value of this parameter (range and kind; not the configuration's
    /// cross-checks, which [`crate::config::Validate`] makes).
    pub fn check(&self, v: f64) -> Result<(), String> {
        if !v.is_finite() {
            return Err(format!("{} must be finite", self.name));
        }
        if !(self.min..=self.max).contains(&v) {
            return Err(format!(
                "{} out of range {}..{}",
                self.name,
                crate::config::show(self.min),
                crate::config::show(self.max)
            ));
        }
        if !matches!(self.kind, Kind::Real) && v.fract() != 0.0 {
            return Err(format!("{} must be an integer", self.name));
        }
        Ok(())
    }

    /// The value as sent (REAL32).
    pub fn wire(&self, cfg: &C) -> f32 {
        (self.get)(cfg) as f32
    }
}

/// The f64 a value received as an f32 stands for: the shortest decimal that reads back as that
/// f32 (0.3, not 0.30000001192...), so that a persisted file reads as typed; falls back to the
/// f32's exact value if that decimal would not round-trip.
pub fn from_wire(v: f32) -> f64 {
    let d: f64 = format!("{v}").parse().unwrap_or(f64::from(v));
    if d as f32 == v {
        d
    } else {
        f64::from(v)
    }
}

/// Find a parameter by name.
pub fn find<'t, C>(table: &'t [Param<C>], name: &str) -> Option<(usize, &'t Param<C>)> {
    table.iter().enumerate().find(|(_, p)| p.name == name)
}

/// Parse a parameters file: `NAME = number` pairs.
pub fn parse_file(text: &str) -> Result<Vec<(String, f64)>, String> {
    let t: toml::Table = text.parse().map_err(|e: toml::de::Error| e.to_string())?;
    let mut out = Vec::with_capacity(t.len());
    for (k, v) in t {
        let x = match v {
            toml::Value::Float(f) => f,
            toml::Value::Integer(i) => i as f64,
            other => return Err(format!("`{k}` must be a number, got {other}")),
        };
        out.push((k, x));
    }
    Ok(out)
}

/// Render a parameters file with the parameters whose bit is set in `mask` (bit i = entry i).
pub fn render_file<C>(program: &str, table: &[Param<C>], cfg: &C, mask: u128) -> String {
    let mut s = format!(
        "# {program} parameters set from a ground station (PARAM_SET), written by {program}.\n\
         # Precedence: the configuration file, then this file, then --set.\n"
    );
    for (i, p) in table.iter().enumerate() {
        if mask & (1u128 << i) != 0 {
            let v = (p.get)(cfg);
            let _ = match p.kind {
                Kind::Real => writeln!(s, "{} = {:?}", p.name, v),
                _ => writeln!(s, "{} = {}", p.name, v as i64),
            };
        }
    }
    s
}

/// Apply a parsed parameters file to `cfg`: each known name in range is set unless `masked` says
/// its key was given on the command line (which wins). Returns the mask of the entries set;
/// unknown names and bad values are errors naming them.
pub fn apply_file<C>(
    table: &[Param<C>],
    cfg: &mut C,
    entries: &[(String, f64)],
    masked: impl Fn(&Param<C>) -> bool,
) -> Result<u128, String> {
    let mut mask = 0u128;
    for (name, v) in entries {
        let Some((i, p)) = table.iter().enumerate().find(|(_, p)| p.name == name) else {
            return Err(format!("unknown parameter `{name}`"));
        };
        p.check(*v).map_err(|e| format!("`{name}`: {e}"))?;
        mask |= 1u128 << i;
        if !masked(p) {
            (p.set)(cfg, *v);
        }
    }
    Ok(mask)
}

/// Whether a `--set KEY=...` list names `p`'s key or a table holding it.
pub fn set_by_command_line<C>(p: &Param<C>, sets: &[String]) -> bool {
    let key = p.table_key();
    sets.iter().any(|s| {
        let k = s.split_once('=').map_or(s.as_str(), |(k, _)| k).trim();
        key == k || key.starts_with(&format!("{k}."))
    })
}

/// Write `text` to `path` atomically: a temporary file beside it, synced, then renamed over it.
pub fn write_atomically(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "params".into());
    let tmp = dir
        .unwrap_or(std::path::Path::new("."))
        .join(format!(".{name}.tmp{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

/// The table's own rules: names unique, at most 16 characters of `[A-Z0-9_]`, ranges ordered,
/// at most 128 entries (persistence masks are u128). For the tests of each table.
pub fn check_table<C>(table: &[Param<C>]) -> Result<(), String> {
    if table.len() > 128 {
        return Err(format!("{} entries, at most 128", table.len()));
    }
    for (i, p) in table.iter().enumerate() {
        if p.name.is_empty()
            || p.name.len() > 16
            || !p
                .name
                .bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_')
        {
            return Err(format!("bad name `{}`", p.name));
        }
        if table[..i].iter().any(|q| q.name == p.name) {
            return Err(format!("`{}` twice", p.name));
        }
        if !(p.min.is_finite() && p.max.is_finite() && p.min <= p.max) {
            return Err(format!("`{}`: bad range", p.name));
        }
        if !matches!(p.kind, Kind::Real) && p.max.abs().max(p.min.abs()) >= (1u32 << 24) as f64 {
            return Err(format!("`{}`: not exact in an f32", p.name));
        }
        if let Kind::Choice(w) = p.kind {
            if p.min != 0.0 || p.max != (w.len() - 1) as f64 {
                return Err(format!("`{}`: range must index its words", p.name));
            }
        }
    }
    Ok(())
}
