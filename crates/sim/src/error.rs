//! The crate's one error type: every variant carries the facts a user needs to act on it.

use std::path::PathBuf;

/// Errors from loading models, stepping environments and running rollouts.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The MuJoCo library found at run time is not the version these bindings describe.
    #[error(
        "MuJoCo library version {found} (\"{found_string}\") does not match the bindings ({expected}); \
         install Debian's libmujoco-dev 2.2.2 or point MUJOCO_LIB_DIR / LD_LIBRARY_PATH at a 2.2.2 libmujoco.so"
    )]
    Version {
        expected: i32,
        found: i32,
        found_string: String,
    },
    /// The MJCF file could not be opened.
    #[error("cannot read MJCF file {}", path.display())]
    ModelFile {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// MuJoCo rejected the model (parse or compile error); `message` is MuJoCo's own text.
    #[error("MuJoCo could not load {origin}: {message}")]
    Xml { origin: String, message: String },
    /// The model loaded but is not a valid variant of the task (missing name, wrong size...).
    #[error("{origin} is not a valid {task} model: {reason}")]
    TaskModel {
        origin: String,
        task: &'static str,
        reason: String,
    },
    /// MuJoCo raised a fatal error (`mju_error`) inside an engine call; the data was left
    /// mid-computation and must be reset before reuse.
    #[error("MuJoCo engine error in {call}: {message}")]
    Engine { call: &'static str, message: String },
    /// `mj_makeData` returned NULL.
    #[error("MuJoCo could not allocate mjData for {origin}")]
    DataAlloc { origin: String },
    /// An action component was NaN or infinite.
    #[error("action component {index} is {value} at step {step} of the episode")]
    NonFiniteAction {
        step: usize,
        index: usize,
        value: f64,
    },
    /// An action, parameter or noise vector has the wrong length.
    #[error("{what} has length {found}, expected {expected}")]
    Dimension {
        what: &'static str,
        expected: usize,
        found: usize,
    },
    /// A rollout setting is invalid.
    #[error("invalid rollout setting {what}: {reason}")]
    Config { what: &'static str, reason: String },
    /// The rayon thread pool could not be built.
    #[error("cannot build a thread pool with {threads} threads: {message}")]
    ThreadPool { threads: usize, message: String },
}

/// Result alias of the crate.
pub type Result<T, E = SimError> = std::result::Result<T, E>;
