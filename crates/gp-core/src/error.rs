//! The crate's single error type.

/// Everything that can go wrong in gp-core, with the facts needed to act on it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpError {
    /// A vector or matrix had the wrong size.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which argument.
        what: &'static str,
        /// The size the model needs.
        expected: usize,
        /// The size it was given.
        got: usize,
    },
    /// A parameter was out of its valid range (checked once, when a config or model is built).
    #[error("invalid parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name as the builder calls it.
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What the valid range is.
        reason: &'static str,
    },
    /// A value that must be finite was NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// The Gram matrix K + noise I stayed indefinite even after the largest allowed jitter.
    #[error(
        "kernel matrix with {points} points is not positive definite even with jitter {jitter:e} \
         (raise the observation noise or remove duplicate points)"
    )]
    NotPositiveDefinite {
        /// Number of points in the design when the factorisation failed.
        points: usize,
        /// Largest diagonal jitter that was tried.
        jitter: f64,
    },
    /// The Fisher information handed to a Fisher kernel could not be Cholesky-factored.
    #[error("Fisher information ({dim}x{dim}) is not symmetric positive definite")]
    FisherNotPositiveDefinite {
        /// Its size.
        dim: usize,
    },
    /// Marginal-likelihood fitting of the amplitude needs targets that are not all zero.
    #[error("cannot fit the kernel amplitude: all {count} target values are zero")]
    DegenerateTargets {
        /// Number of target values.
        count: usize,
    },
}

/// The size check of every model's inputs: `got` entries where `expected` are needed.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), GpError> {
    if got == expected {
        Ok(())
    } else {
        Err(GpError::DimensionMismatch {
            what,
            expected,
            got,
        })
    }
}

/// The value check of every model's inputs: no NaN or infinity among `values`.
pub(crate) fn check_finite<'a>(
    what: &'static str,
    values: impl IntoIterator<Item = &'a f64>,
) -> Result<(), GpError> {
    if values.into_iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(GpError::NonFinite { what })
    }
}

/// Both checks of an input vector: `expected` entries, every one finite.
pub(crate) fn check_vector(
    what: &'static str,
    values: &[f64],
    expected: usize,
) -> Result<(), GpError> {
    check_len(what, expected, values.len())?;
    check_finite(what, values)
}
