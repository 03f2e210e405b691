//! The shape of a validation failure: which key, and what is wrong with it.
//! Every config and profile section reports through this, so `config check`
//! can name the offending key path.

mod parse;

pub use parse::parse_toml;

/// A value that parsed but makes no sense, located by its dotted key path
/// (for example `compensation.kb_min`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct FieldError {
    pub key: String,
    pub message: String,
}

impl FieldError {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
        }
    }

    /// The same error one level deeper in the key tree.
    pub fn within(mut self, prefix: &str) -> Self {
        if !prefix.is_empty() {
            self.key = if self.key.is_empty() {
                prefix.to_string()
            } else {
                format!("{prefix}.{}", self.key)
            };
        }
        self
    }
}

/// Rejects NaN, infinities and values outside `[min, max]`.
pub fn check_range(key: &str, value: f64, min: f64, max: f64) -> Result<(), FieldError> {
    if !value.is_finite() {
        return Err(FieldError::new(key, "must be a finite number"));
    }
    if value < min || value > max {
        return Err(FieldError::new(
            key,
            format!("{value} is outside the allowed range {min} to {max}"),
        ));
    }
    Ok(())
}

/// Rejects NaN, infinities, zero and negative values.
pub fn check_positive(key: &str, value: f64) -> Result<(), FieldError> {
    if !value.is_finite() || value <= 0.0 {
        return Err(FieldError::new(
            key,
            format!("must be a positive number, got {value}"),
        ));
    }
    Ok(())
}

/// Rejects `low` unless it is strictly below `high`; the error is reported
/// on `low_key`.
pub fn check_below(low_key: &str, low: f64, high_key: &str, high: f64) -> Result<(), FieldError> {
    if low < high {
        Ok(())
    } else {
        Err(FieldError::new(
            low_key,
            format!("{low_key} ({low}) must be below {high_key} ({high})"),
        ))
    }
}

/// Checks a `[low, high]` pair of settings: each within `[min, max]` (as
/// [`check_range`]) and `low` strictly below `high` (as [`check_below`]).
pub fn check_interval(
    (low_key, low): (&str, f64),
    (high_key, high): (&str, f64),
    min: f64,
    max: f64,
) -> Result<(), FieldError> {
    check_range(low_key, low, min, max)?;
    check_range(high_key, high, min, max)?;
    check_below(low_key, low, high_key, high)
}
