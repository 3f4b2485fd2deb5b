use std::path::PathBuf;

/// Why a scenario file was refused. Each variant names the file; parse and validation errors name
/// the key as a dotted path (`robot.mass_kg`, `obstacles[0].radius_m`).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Read { file: PathBuf, source: std::io::Error },
    #[error("{file}: {}{message}", if key.is_empty() { String::new() } else { format!("key `{key}`: ") })]
    Parse { file: PathBuf, key: String, message: String },
    #[error("{file}: key `{key}`: {reason}")]
    Invalid { file: PathBuf, key: String, reason: String },
}

impl ConfigError {
    /// The dotted key the error is about (empty for I/O errors and for syntax errors before any key).
    pub fn key(&self) -> &str {
        match self {
            ConfigError::Read { .. } => "",
            ConfigError::Parse { key, .. } | ConfigError::Invalid { key, .. } => key,
        }
    }
}

/// Validation result of one section: on failure, the dotted key and the reason.
pub(crate) type Check = Result<(), (String, String)>;

fn fail(section: &str, key: &str, reason: String) -> Check {
    Err((format!("{section}.{key}"), reason))
}

/// `value` must be finite and strictly positive.
pub(crate) fn positive(section: &str, key: &str, value: f64) -> Check {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        fail(section, key, format!("must be a finite number > 0, got {value}"))
    }
}

/// A duration in a unit of `unit_ns` nanoseconds: positive, at least 1 ns once converted (the
/// processes count in ns; a value that rounds to 0 would divide by zero) and at most an hour
/// (larger ones would overflow the deadlines computed from them).
pub(crate) fn duration(section: &str, key: &str, value: f64, unit_ns: f64) -> Check {
    positive(section, key, value)?;
    let ns = value * unit_ns;
    if (1.0..=3.6e12).contains(&ns) {
        Ok(())
    } else {
        fail(section, key, format!("must be between 1 ns and one hour, got {value} ({ns} ns)"))
    }
}

/// A duration that may be zero: at most an hour once converted ([`duration`]).
pub(crate) fn short_duration(section: &str, key: &str, value: f64, unit_ns: f64) -> Check {
    non_negative(section, key, value)?;
    if value * unit_ns <= 3.6e12 {
        Ok(())
    } else {
        fail(section, key, format!("must be at most one hour, got {value}"))
    }
}

/// A rate [Hz] whose period is a duration ([`duration`]).
pub(crate) fn rate(section: &str, key: &str, hz: f64) -> Check {
    positive(section, key, hz)?;
    duration(section, key, 1.0 / hz, 1e9)
}

/// `value` must be finite and at least `min`.
pub(crate) fn at_least(section: &str, key: &str, value: f64, min: f64) -> Check {
    if value.is_finite() && value >= min {
        Ok(())
    } else {
        fail(section, key, format!("must be a finite number >= {min}, got {value}"))
    }
}

/// `value` must be finite (any sign).
pub(crate) fn finite(section: &str, key: &str, value: f64) -> Check {
    if value.is_finite() { Ok(()) } else { fail(section, key, format!("must be finite, got {value}")) }
}

/// `value` must be > 0; `inf` is allowed and means "no limit".
pub(crate) fn positive_or_inf(section: &str, key: &str, value: f64) -> Check {
    if value > 0.0 {
        Ok(())
    } else {
        fail(section, key, format!("must be > 0 (inf for no limit), got {value}"))
    }
}

/// `value` must be finite and >= 0.
pub(crate) fn non_negative(section: &str, key: &str, value: f64) -> Check {
    at_least(section, key, value, 0.0)
}

/// A relation between keys of one section that does not hold.
pub(crate) fn require(ok: bool, section: &str, key: &str, reason: impl FnOnce() -> String) -> Check {
    if ok { Ok(()) } else { fail(section, key, reason()) }
}
