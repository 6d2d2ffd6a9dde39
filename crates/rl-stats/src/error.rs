//! The crate's one error type.

/// Why a statistic could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    /// A sample that must hold at least one value is empty.
    #[error("{what}: the sample is empty")]
    Empty { what: &'static str },
    /// A value is NaN or infinite.
    #[error("{what}: value {value} is not finite")]
    NonFinite { what: &'static str, value: f64 },
    /// A parameter is out of its range.
    #[error("invalid {name} {value}: {reason}")]
    Invalid {
        name: &'static str,
        value: String,
        reason: &'static str,
    },
}

/// Checks a sample: non-empty, every value finite.
pub(crate) fn check(what: &'static str, x: &[f64]) -> Result<(), StatsError> {
    if x.is_empty() {
        return Err(StatsError::Empty { what });
    }
    if let Some(&value) = x.iter().find(|v| !v.is_finite()) {
        return Err(StatsError::NonFinite { what, value });
    }
    Ok(())
}
