//! Episode logs in MCAP for Foxglove and Lichtblick.
//!
//! The trainer hands the simulator's own pose and geom types ([`Pose`] is `sim::BodyPose`,
//! [`Geom`] is `sim::GeomInfo`) and the plain records below ([`Scene`], [`StepRecord`],
//! [`EpisodeSummary`], [`IterationSummary`]) to one [`McapLogger`]:
//!
//! ```text
//! create ─┬─ begin_episode(e, scene, reset poses) ── step(t = 0..n) ── end_episode(summary) ─┬─ finish
//!         └─ log_iteration / log / write_metadata at any point ──────────────────────────────┘
//! ```
//!
//! # Clock
//! One clock, simulated time in u64 nanoseconds, for every `log_time`, `publish_time` and payload
//! timestamp. Episodes are laid end to end: an episode starts at the clock's cursor (its reset
//! state, and the scene at the first logged episode, are stamped there), step `t` is stamped
//! `start + (t + 1)·dt`, the episode summary `start + length·dt`, and the next episode starts
//! `episode_gap_ns` later. Episodes whose steps are not logged (see `log_every`) still take
//! their place on the clock, so the timeline reads the same whatever `log_every` is. Iteration
//! summaries and log messages are stamped with the latest time written so far, so log times
//! never decrease.
//!
//! # Channels
//! | topic | schema (encoding `protobuf`, messages `protobuf`) | when |
//! |---|---|---|
//! | `/sim/transforms` | `foxglove.FrameTransforms` | reset, every `step_every`-th and the last step of a logged episode |
//! | `/sim/scene` | `foxglove.SceneUpdate` | start of the first logged episode (see [`McapLogConfig::scene_once`]) |
//! | `/sim/joints` | `foxglove.JointStates` | every `joints_every`-th and the last step of a logged episode (with the transforms if not set), if the scene names joints |
//! | `/rl/step` | `steps.Steps` | end of every logged episode: all its steps, packed |
//! | `/rl/episode` | `offbpg.Episode` | end of every episode |
//! | `/train/iteration` | `offbpg.Iteration` | every [`McapLogger::log_iteration`] |
//! | `/log` | `foxglove.Log` | warnings (and anything passed to [`McapLogger::log`]) |
//!
//! The resolved configuration goes into an MCAP metadata record named `config`; how the log is
//! laid out into one named `log_format` ([`LogFormat::Packed`]). Transforms are relative to
//! the parent body ([`Scene::parents`]); a body fixed to its parent ([`Scene::fixed`]) is sent
//! once per logged episode. A log without a `log_format` record is of the first format
//! ([`LogFormat::PerStep`]: world poses, one `step.Step` per step), and
//! [`McapLogger::resume`] continues it in that format.
//!
//! # Files
//! The log is written to `<path>.partial` in the same folder and renamed to `<path>` only when
//! [`McapLogger::finish`] succeeded (summary, indexes and footer written, data flushed and synced).
//! A logger dropped without `finish` (an error, a panic) removes its `.partial` file, unless a
//! [`McapLogger::sync_point`] was taken: then [`recover::close_prefix`] closes it at that point.
//! [`McapLogger::resume`] continues such a closed (or a finished) log in a new file that starts
//! with the same bytes, so that a run interrupted any number of times ends with the one log an
//! uninterrupted run writes.
//!
//! # Size
//! Values for viewing are rounded to a display grid ([`messages::POSE_RESOLUTION`],
//! [`messages::VALUE_RESOLUTION`]); [`McapLogConfig::max_bytes`] thins out the logged steps
//! as the file grows.
//!
//! # Modules
//! - [`sink`]: the file's lifecycle (`.partial`, schemas and channels, finish and rename);
//! - [`logger`]: the episode/clock protocol on top of it ([`McapLogger`]);
//! - [`scene`]: the bodies and geoms drawn, and their validation;
//! - [`messages`]: the payloads (the `foxglove` SDK's protobuf types, and ours derived with it);
//! - [`live`]: the same topics served over the Foxglove WebSocket protocol while training;
//! - [`replay`]: a finished log served over the same protocol, with playback control;
//! - [`render`]: a logged episode's scene drawn as SVG (front and top views), from the log alone;
//! - [`error`]: the crate's one error type, [`LogError`].

pub mod error;
pub mod live;
pub mod logger;
pub mod messages;
pub mod recover;
pub mod render;
pub mod replay;
pub mod scene;
pub mod sink;
#[cfg(test)]
mod tests;

pub use error::{LogError, StepLabel};
pub use live::{LiveOptions, LiveServer, LiveStats};
pub use logger::{
    EpisodeSummary, IterationSummary, LogFormat, LogLevel, McapLogConfig, McapLogStats, McapLogger,
    StepRecord, DEFAULT_JOINTS_EVERY, DEFAULT_STEP_EVERY,
};
pub use messages::foxglove_quat;
pub use render::{render_scene, RenderOptions, SceneImage};
pub use replay::{ReplayLog, ReplayOptions, ReplayServer};
pub use scene::{Geom, GeomKind, Mesh, Pose, Scene};
pub use sink::partial_path;

/// Topic of the body poses.
pub const TOPIC_TRANSFORMS: &str = "/sim/transforms";
/// Topic of the geometry.
pub const TOPIC_SCENE: &str = "/sim/scene";
/// Topic of the joint states.
pub const TOPIC_JOINTS: &str = "/sim/joints";
/// Topic of the per-step records.
pub const TOPIC_STEP: &str = "/rl/step";
/// Topic of the per-episode summaries.
pub const TOPIC_EPISODE: &str = "/rl/episode";
/// Topic of the per-iteration summaries.
pub const TOPIC_ITERATION: &str = "/train/iteration";
/// Topic of warnings.
pub const TOPIC_LOG: &str = "/log";
/// Name of the root frame every body transform hangs from.
pub const ROOT_FRAME: &str = "world";
/// Name of the metadata record holding the resolved configuration.
pub const CONFIG_METADATA: &str = "config";
/// Name of the metadata record that says how the log is written ([`LogFormat::Packed`]: keys
/// `format`, `step_every`, `observations`); a log without it is [`LogFormat::PerStep`].
pub const FORMAT_METADATA: &str = "log_format";
