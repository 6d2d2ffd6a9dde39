//! The crate's one error type: every variant carries the facts a user needs (flag, value, file).

use std::path::PathBuf;

/// Everything that can go wrong while configuring, training, checkpointing or comparing.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration value is out of range or inconsistent with another one.
    #[error("invalid value for {flag}: {value} ({reason})")]
    InvalidConfig {
        flag: &'static str,
        value: String,
        reason: String,
    },
    /// The environment name is not one we know.
    #[error("unknown environment `{name}` (known: {known})")]
    UnknownEnv { name: String, known: String },
    /// The method name is not one we know.
    #[error("unknown method `{name}` (known: {known})")]
    UnknownMethod { name: String, known: String },
    /// The method cannot run in the chosen exploration mode.
    #[error("method `{method}` does not support --exploration {exploration}")]
    Unsupported { method: String, exploration: String },
    /// A file could not be read or written.
    /// The OS error is part of the message (and not also a `source`), so `{:#}` chains print it
    /// once; the other variants flatten their causes into text the same way.
    #[error("{action} {path}: {err}")]
    Io {
        action: &'static str,
        path: PathBuf,
        err: std::io::Error,
    },
    /// A JSON file (checkpoint, config) is malformed or does not match this run.
    #[error("{path} is not a valid {what}: {reason}")]
    Corrupt {
        path: PathBuf,
        what: &'static str,
        reason: String,
    },
    /// The output folder already holds results.
    #[error("output folder {path} already exists (pass --force to overwrite it, or --resume to continue it)")]
    OutputExists { path: PathBuf },
    /// The simulator failed (model loading, a NaN action, ...).
    #[error("simulation failed: {0}")]
    Sim(String),
    /// The Gaussian-process core failed (a Cholesky factor that could not be repaired, ...).
    #[error("Gaussian-process computation failed: {0}")]
    Gp(String),
    /// The numbers of an iteration are not finite (a diverged estimate); carries where.
    #[error("non-finite {what} at iteration {iteration}")]
    NonFinite {
        what: &'static str,
        iteration: usize,
    },
    /// The episode logger failed.
    #[error("episode log {path}")]
    Log {
        path: PathBuf,
        #[source]
        source: episode_log::LogError,
    },
    /// Plotting failed.
    #[error("plot {path}: {reason}")]
    Plot { path: PathBuf, reason: String },
}

impl TrainError {
    pub(crate) fn invalid(flag: &'static str, value: impl ToString, reason: impl ToString) -> Self {
        TrainError::InvalidConfig {
            flag,
            value: value.to_string(),
            reason: reason.to_string(),
        }
    }

    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
        source: std::io::Error,
    ) -> Self {
        TrainError::Io {
            action,
            path: path.into(),
            err: source,
        }
    }
}
