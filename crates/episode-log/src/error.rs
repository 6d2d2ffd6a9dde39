//! The crate's one error type.

use std::path::PathBuf;

use thiserror::Error;

/// Everything that can go wrong while writing, serving or reading back an episode log.
#[derive(Debug, Error)]
pub enum LogError {
    /// A setting of [`crate::McapLogConfig`] is out of range.
    #[error("MCAP log setting {field} = {value} is invalid: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is expected.
        reason: &'static str,
    },
    /// The output path has no file name (e.g. ends in `..`).
    #[error("MCAP log path {path} has no file name")]
    BadPath {
        /// The path given.
        path: PathBuf,
    },
    /// A file could not be created, written, synced, renamed or removed.
    #[error("cannot {action} {path}")]
    Io {
        /// What was attempted (`"create"`, `"flush"`, `"rename onto"`, ...).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP writer (or the live server) of the `foxglove` SDK failed.
    #[error("MCAP writer failed on {path}")]
    Foxglove {
        /// The `.partial` file being written (or the address served).
        path: PathBuf,
        /// The SDK's error.
        source: foxglove::FoxgloveError,
    },
    /// A record could not be encoded as JSON (the configuration metadata).
    #[error("cannot encode the {topic} record as JSON")]
    Json {
        /// The topic.
        topic: &'static str,
        /// The encoder's error.
        source: serde_json::Error,
    },
    /// A scene passed to [`crate::McapLogger::begin_episode`] is malformed.
    #[error("episode {episode}: invalid scene: {reason}")]
    InvalidScene {
        /// The episode whose scene it is.
        episode: u64,
        /// What is wrong, naming the body or geom.
        reason: String,
    },
    /// `step`/`end_episode` without an open episode.
    #[error("{call} called with no episode open (call begin_episode first)")]
    NoOpenEpisode {
        /// The method called.
        call: &'static str,
    },
    /// `begin_episode` while another episode is open.
    #[error("begin_episode({requested}) while episode {open} is still open")]
    EpisodeStillOpen {
        /// The open episode.
        open: u64,
        /// The episode asked for.
        requested: u64,
    },
    /// Episode indices must increase.
    #[error("episode {requested} does not follow episode {previous}: indices must increase")]
    EpisodeOrder {
        /// The last episode logged.
        previous: u64,
        /// The episode asked for.
        requested: u64,
    },
    /// `end_episode` with a summary of another episode.
    #[error("end_episode got the summary of episode {got} but episode {open} is open")]
    EpisodeMismatch {
        /// The open episode.
        open: u64,
        /// The summary's episode.
        got: u64,
    },
    /// Steps must come in order 0, 1, 2, ...
    #[error("episode {episode}: expected step {expected}, got step {got}")]
    StepOrder {
        /// The episode.
        episode: u64,
        /// The next step index.
        expected: usize,
        /// The index given.
        got: usize,
    },
    /// A pose list does not have one pose per body of the scene.
    #[error("episode {episode} step {t}: {got} body poses for a scene of {expected} bodies")]
    PoseCount {
        /// The episode.
        episode: u64,
        /// The step (`None`: the reset poses).
        t: StepLabel,
        /// Bodies in the scene.
        expected: usize,
        /// Poses given.
        got: usize,
    },
    /// A step's action or observation has another length than the episode's first step's.
    #[error(
        "episode {episode} step {t}: {got} {what} components, but its first step had {expected}"
    )]
    StepShape {
        /// The episode.
        episode: u64,
        /// The step.
        t: usize,
        /// `"action"` or `"observation"`.
        what: &'static str,
        /// Components at the first step.
        expected: usize,
        /// Components at this step.
        got: usize,
    },
    /// A logged episode got some steps, but not as many as its summary's length.
    #[error("episode {episode}: summary says length {length} but {logged} steps were logged")]
    LengthMismatch {
        /// The episode.
        episode: u64,
        /// The summary's length.
        length: usize,
        /// Steps passed to `step`.
        logged: usize,
    },
    /// The simulated clock left the range of u64 nanoseconds.
    #[error("simulated clock overflows u64 nanoseconds at episode {episode}")]
    ClockOverflow {
        /// The episode being stamped.
        episode: u64,
    },
    /// An earlier log cannot be continued.
    #[error("cannot continue the log {path}: {reason}")]
    Resume {
        /// The earlier log.
        path: PathBuf,
        /// Why, naming the record or channel.
        reason: String,
    },
    /// The WebSocket server (`train --live`, `replay`) could not start on an address.
    #[error("cannot serve the Foxglove WebSocket on {addr}{}", serve_hint(source))]
    Serve {
        /// The address asked for.
        addr: std::net::SocketAddr,
        /// The SDK's error.
        source: foxglove::FoxgloveError,
    },
    /// A log to replay is missing or is not a readable MCAP file.
    #[error("cannot replay {path}: {reason}")]
    Replay {
        /// The folder or file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A logged scene cannot be drawn ([`crate::render::render_scene`]).
    #[error("cannot draw the scene of {path}: {reason}")]
    Render {
        /// The log.
        path: PathBuf,
        /// What is missing, naming the episode, entity or frame.
        reason: String,
    },
    /// A logged episode asked for by number is past the last one in the log.
    #[error("{path} holds {episodes} logged episode(s), numbered 0 to {}", .episodes - 1)]
    NoSuchEpisode {
        /// The log.
        path: PathBuf,
        /// The logged episode asked for.
        episode: usize,
        /// Logged episodes in the log (at least 1).
        episodes: usize,
    },
    /// A message read back from a log does not decode as its schema.
    #[error("{path}: a {topic} message does not decode")]
    Decode {
        /// The log.
        path: PathBuf,
        /// The message's topic.
        topic: &'static str,
        /// The decoder's error.
        source: DecodeError,
    },
}

/// The protobuf decoder's error (that of every `foxglove` message type).
pub type DecodeError = <foxglove::messages::SceneUpdate as foxglove::Decode>::Error;

/// Which pose list a [`LogError::PoseCount`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepLabel {
    /// The poses after reset, before the first step.
    Reset,
    /// The poses after step `t`.
    Step(usize),
}

impl std::fmt::Display for StepLabel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StepLabel::Reset => write!(f, "reset"),
            StepLabel::Step(t) => write!(f, "{t}"),
        }
    }
}

/// Names the usual cause of a failed bind (the cause itself is the error's source).
fn serve_hint(e: &foxglove::FoxgloveError) -> &'static str {
    match e {
        foxglove::FoxgloveError::Bind(io) if io.kind() == std::io::ErrorKind::AddrInUse => {
            " (the port is in use: stop the other server or pick another port)"
        }
        _ => "",
    }
}
