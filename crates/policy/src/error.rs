//! The crate's one error type.

use thiserror::Error;

/// Everything that can go wrong when a policy is built, re-parameterised or deserialised.
///
/// Hot-path methods on slices (sampling, scores, Fisher accumulation) do not return errors:
/// their slice lengths are fixed by construction and a mismatch is a programming error, so they
/// panic with a message naming the argument (documented under `# Panics`).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PolicyError {
    /// A standard deviation was zero, negative, or not finite.
    #[error("{name}[{index}] must be a finite standard deviation > 0, got {value}")]
    NonPositiveStd {
        /// Which quantity (e.g. `"sigma"`, `"std"`).
        name: &'static str,
        /// Index of the offending entry (0 for scalars).
        index: usize,
        /// The rejected value.
        value: f64,
    },
    /// A standard deviation is below the policy's configured floor `min_std`.
    #[error("{name}[{index}] = {value} is below the floor min_std = {min_std}")]
    BelowStdFloor {
        /// Which quantity.
        name: &'static str,
        /// Index of the offending entry.
        index: usize,
        /// The rejected value (a standard deviation, not its log).
        value: f64,
        /// The floor in force.
        min_std: f64,
    },
    /// A parameter (mean, weight, log standard deviation, ...) was NaN or infinite.
    #[error("{name}[{index}] must be finite, got {value}")]
    NonFinite {
        /// Which quantity (e.g. `"theta"`, `"mean"`).
        name: &'static str,
        /// Index of the offending entry.
        index: usize,
        /// The rejected value.
        value: f64,
    },
    /// A vector or matrix had the wrong length.
    #[error("{name} has length {got}, expected {expected}")]
    LengthMismatch {
        /// Which argument.
        name: &'static str,
        /// Length the policy needs.
        expected: usize,
        /// Length that was passed.
        got: usize,
    },
    /// A dimension (action, feature, parameter count) was zero.
    #[error("{name} must be at least 1, got 0")]
    ZeroDimension {
        /// Which dimension.
        name: &'static str,
    },
    /// The floor on the standard deviation must be finite and > 0.
    #[error("min_std must be finite and > 0, got {value}")]
    InvalidMinStd {
        /// The rejected floor.
        value: f64,
    },
    /// The estimated Fisher information could not be factorised, even with damping.
    #[error(
        "the {what} Fisher information ({dim}x{dim}) is not positive definite even with damping"
    )]
    FisherNotPositiveDefinite {
        /// Which Fisher.
        what: &'static str,
        /// Its size.
        dim: usize,
    },
    /// A name (exploration mode, ...) is not one this crate knows.
    #[error("unknown {what} `{name}` (known: {known})")]
    UnknownName {
        /// What kind of name.
        what: &'static str,
        /// The name given.
        name: String,
        /// The names that exist.
        known: &'static str,
    },
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, PolicyError>;

/// Checks that every entry is finite.
pub(crate) fn check_finite(name: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(PolicyError::NonFinite {
            name,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

/// Checks that `got == expected`.
pub(crate) fn check_len(name: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(PolicyError::LengthMismatch {
            name,
            expected,
            got,
        })
    }
}

/// Checks a floor on the standard deviation.
pub(crate) fn check_min_std(min_std: f64) -> Result<()> {
    if min_std.is_finite() && min_std > 0.0 {
        Ok(())
    } else {
        Err(PolicyError::InvalidMinStd { value: min_std })
    }
}

/// Checks that every standard deviation is finite, > 0 and at least `min_std`.
pub(crate) fn check_stds(name: &'static str, stds: &[f64], min_std: f64) -> Result<()> {
    for (index, &value) in stds.iter().enumerate() {
        if !(value.is_finite() && value > 0.0) {
            return Err(PolicyError::NonPositiveStd { name, index, value });
        }
        if value < min_std {
            return Err(PolicyError::BelowStdFloor {
                name,
                index,
                value,
                min_std,
            });
        }
    }
    Ok(())
}
