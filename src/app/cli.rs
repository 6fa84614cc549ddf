//! Command-line values checked by clap as they are parsed (a bad one exits with status 2 and a
//! message naming the option), with the same bounds as the configuration (`config::bounds`).
use crate::config::{bounds, show};

fn number(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| format!("`{s}` is not a number"))
}

fn within(s: &str, lo: f64, hi: f64, unit: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "must be a finite number in [{}, {}] {unit}, got {s}",
            show(lo),
            show(hi)
        ))
    }
}

/// `--speed`: a real-time factor.
pub fn speed_factor(s: &str) -> Result<f64, String> {
    within(s, bounds::MIN_SPEED, bounds::MAX_SPEED, "(times real time)")
}

/// `--delay-ms`: a transport delay each way.
pub fn delay_ms(s: &str) -> Result<f64, String> {
    within(s, 0.0, bounds::MAX_DELAY_S * 1e3, "ms")
}

/// `--duration-s`, `--hover-s`: vehicle time.
pub fn duration_s(s: &str) -> Result<f64, String> {
    within(s, 0.0, bounds::MAX_DURATION_S, "s")
}

/// `--spins`: a steady spin rate to linearise at (its magnitude divides a drag coefficient).
pub fn spin_rad_s(s: &str) -> Result<f64, String> {
    within(s, 1e-3, 1e3, "rad/s")
}

/// `--vehicle FILE`: the `--set` that swaps the vehicle include at `key` ("vehicle", or
/// "controller.vehicle" in a campaign spec) for FILE. A file on disk is named by its absolute
/// path; one that is not (a shipped `config/NAME` from another folder) by its name, which an
/// include resolves among the built-in files.
pub fn vehicle_set(key: &str, file: &std::path::Path) -> String {
    let name = match std::fs::canonicalize(file) {
        Ok(p) => p,
        Err(_) => file
            .file_name()
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| file.to_path_buf()),
    };
    let value = toml::Value::String(name.to_string_lossy().into_owned());
    format!("{key}.file={value}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_hold() {
        assert_eq!(speed_factor("2"), Ok(2.0));
        for bad in ["1e-300", "1e300", "nan", "inf", "-1", "0", "x"] {
            assert!(speed_factor(bad).is_err(), "{bad}");
        }
        assert_eq!(delay_ms("0"), Ok(0.0));
        assert!(delay_ms("-5").is_err() && delay_ms("1e300").is_err());
        assert!(duration_s("nan").is_err() && duration_s("1e8").is_err());
        assert!(spin_rad_s("0").is_err() && spin_rad_s("7").is_ok());
    }
}
