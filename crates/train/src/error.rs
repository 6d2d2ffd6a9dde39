//! The crate's one error type: every variant carries the facts a user needs (flag, value, file).
//!
//! Errors of the other crates are wrapped, never flattened into text: their message is reached
//! through [`std::error::Error::source`], and no variant repeats its cause in its own message.

use std::borrow::Cow;
use std::path::PathBuf;

/// Everything that can go wrong while configuring, training or checkpointing.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration value is out of range or inconsistent with another one.
    #[error("invalid value for {flag}: {value} ({reason})")]
    InvalidConfig {
        flag: Cow<'static, str>,
        value: String,
        reason: String,
    },
    /// The environment name is not one we know.
    #[error("unknown environment `{name}` (known: {known})")]
    UnknownEnv { name: String, known: String },
    /// The method name is not one we know.
    #[error("unknown method `{name}` (known: {known})")]
    UnknownMethod { name: String, known: String },
    /// A flag sets a setting the method does not have.
    #[error("{flag} does not apply to method {method}")]
    NotApplicable { flag: String, method: &'static str },
    /// The method cannot run in the chosen exploration mode.
    #[error("method `{method}` does not support --exploration {exploration}")]
    Unsupported { method: String, exploration: String },
    /// A file could not be read or written.
    #[error("{action} {}", path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A JSON file (checkpoint, config) could not be parsed or written.
    #[error("{} is not a valid {what}", path.display())]
    Json {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: serde_json::Error,
    },
    /// A JSON file parsed but does not fit this run (wrong format, wrong policy shape).
    #[error("{} is not a valid {what}: {reason}", path.display())]
    Corrupt {
        path: PathBuf,
        what: &'static str,
        reason: String,
    },
    /// The saved state of an estimator does not fit it.
    #[error("the saved state of estimator `{method}` does not fit it: {reason}")]
    EstimatorState {
        method: &'static str,
        reason: String,
    },
    /// A folder given to resume is not a run this program can continue.
    #[error("cannot resume {}: {reason}", path.display())]
    NotARun { path: PathBuf, reason: String },
    /// The output folder already holds results.
    #[error("output folder {} already exists (pass --force to overwrite it, or --resume to continue it)", path.display())]
    OutputExists { path: PathBuf },
    /// Another process holds the run folder's lock.
    #[error("run folder {path} is in use by another offbpg process{}; wait for it to finish or stop it", pid.map(|p| format!(" (PID {p})")).unwrap_or_default())]
    Locked { path: PathBuf, pid: Option<u32> },
    /// The simulator failed (model loading, a NaN action, ...).
    #[error("simulation failed")]
    Sim(#[from] sim::SimError),
    /// The Gaussian-process core failed (a Cholesky factor that could not be repaired, ...).
    #[error("Gaussian-process computation failed")]
    Gp(#[from] gp_core::GpError),
    /// The policy maths failed (an indefinite estimated Fisher, a bad parameter, ...).
    #[error("policy computation failed")]
    Policy(#[from] policy::PolicyError),
    /// The numbers of an iteration are not finite (a diverged estimate); carries where.
    #[error("non-finite {what} at iteration {iteration}")]
    NonFinite {
        what: &'static str,
        iteration: usize,
    },
    /// An estimator's own Gram matrix stayed indefinite even with jitter.
    #[error("Gram matrix of {points} samples is not positive definite")]
    NotPositiveDefinite { points: usize },
    /// An estimator was asked for something its inputs cannot give.
    #[error("estimator `{method}`: {reason}")]
    Estimator {
        method: &'static str,
        reason: &'static str,
    },
    /// A closed-form test task produced a non-finite action.
    #[error("non-finite action {value}")]
    NonFiniteAction { value: f64 },
    /// Vectors that must agree in size do not (a programming error, never a divergence).
    #[error("{what} has length {got}, expected {expected}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// The episode logger failed.
    #[error("episode log {path}")]
    Log {
        path: PathBuf,
        #[source]
        source: episode_log::LogError,
    },
}

impl TrainError {
    pub(crate) fn invalid(
        flag: impl Into<Cow<'static, str>>,
        value: impl ToString,
        reason: impl ToString,
    ) -> Self {
        TrainError::InvalidConfig {
            flag: flag.into(),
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
            source,
        }
    }
}
