//! Episode logs in MCAP for Foxglove and Lichtblick.
//!
//! The logger knows nothing about the simulator: the trainer converts its records into the
//! plain types below ([`Scene`], [`Pose`], [`StepRecord`], [`EpisodeSummary`],
//! [`IterationSummary`]) and drives one [`McapLogger`]:
//!
//! ```text
//! create ─┬─ begin_episode(e, scene, reset poses) ── step(t = 0..n) ── end_episode(summary) ─┬─ finish
//!         └─ log_iteration / log / write_metadata at any point ──────────────────────────────┘
//! ```
//!
//! # Clock
//! One clock, simulated time in u64 nanoseconds, for every `log_time`, `publish_time` and payload
//! timestamp. Episodes are laid end to end: an episode starts at the clock's cursor (its reset
//! state and its scene are stamped there), step `t` is stamped `start + (t + 1)·dt`, the episode
//! summary `start + length·dt`, and the next episode starts `episode_gap_ns` later. Episodes whose
//! steps are not logged (see `log_every`) still take their place on the clock, so the timeline
//! reads the same whatever `log_every` is. Iteration summaries and log messages are stamped with
//! the latest time written so far, so log times never decrease.
//!
//! # Channels
//! | topic | schema (encoding `jsonschema`, messages `json`) | when |
//! |---|---|---|
//! | `/sim/transforms` | `foxglove.FrameTransforms` | reset and every step of a logged episode |
//! | `/sim/scene` | `foxglove.SceneUpdate` | start of every logged episode |
//! | `/rl/step` | `offbpg.Step` | every step of a logged episode |
//! | `/rl/episode` | `offbpg.Episode` | end of every episode |
//! | `/train/iteration` | `offbpg.Iteration` | every [`McapLogger::log_iteration`] |
//! | `/log` | `foxglove.Log` | warnings (and anything passed to [`McapLogger::log`]) |
//!
//! The resolved configuration goes into an MCAP metadata record named `config`.
//!
//! # Files
//! The log is written to `<path>.partial` in the same folder and renamed to `<path>` only when
//! [`McapLogger::finish`] succeeded (summary, indexes and footer written, data flushed and synced).
//! A logger dropped without `finish` (an error, a panic) removes its `.partial` file.

mod messages;
pub mod schemas;
#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use serde::Serialize;
use thiserror::Error;

pub use messages::foxglove_quat;

/// Topic of the body poses.
pub const TOPIC_TRANSFORMS: &str = "/sim/transforms";
/// Topic of the geometry.
pub const TOPIC_SCENE: &str = "/sim/scene";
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

/// Everything that can go wrong while writing an episode log.
#[derive(Debug, Error)]
pub enum McapLogError {
    /// A setting of [`McapLogConfig`] is out of range.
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
    /// The MCAP writer failed.
    #[error("MCAP writer failed on {path}")]
    Mcap {
        /// The `.partial` file being written.
        path: PathBuf,
        /// The writer's error.
        source: mcap::McapError,
    },
    /// A payload could not be encoded as JSON.
    #[error("cannot encode a {topic} message as JSON")]
    Json {
        /// The topic.
        topic: &'static str,
        /// The encoder's error.
        source: serde_json::Error,
    },
    /// A scene passed to [`McapLogger::begin_episode`] is malformed.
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
}

/// Which pose list a [`McapLogError::PoseCount`] is about.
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

/// Geometry kinds, as MuJoCo's `mjtGeom` (heightfields and meshes are not drawn).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GeomKind {
    /// `size = (half-x, half-y, grid spacing)`; a zero half-size means infinite.
    Plane,
    /// `size[0]` = radius.
    Sphere,
    /// `size[0]` = radius, `size[1]` = half-length of the cylindrical part, along local z.
    Capsule,
    /// `size` = the three semi-axes.
    Ellipsoid,
    /// `size[0]` = radius, `size[1]` = half-length, along local z.
    Cylinder,
    /// `size` = the three half-edges.
    Box,
}

/// One MuJoCo geom, in MuJoCo's conventions.
#[derive(Clone, Debug, PartialEq)]
pub struct Geom {
    /// Geom name (may be empty).
    pub name: String,
    /// Index into [`Scene::bodies`] of the body the geom is attached to.
    pub body: usize,
    /// Shape.
    pub kind: GeomKind,
    /// MuJoCo size: half-sizes, radii and half-lengths (see [`GeomKind`]).
    pub size: [f64; 3],
    /// Position in the body frame (`geom_pos`).
    pub pos: [f64; 3],
    /// Orientation in the body frame, MuJoCo order (w, x, y, z) (`geom_quat`).
    pub quat: [f64; 4],
    /// Colour, components in [0, 1] (`geom_rgba`).
    pub rgba: [f64; 4],
}

/// What a model looks like: its bodies (frames) and the geoms attached to them.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Scene {
    /// Body names in MuJoCo order; index 0 is normally `world`. A body named `world` is the
    /// root frame and gets no transform; an empty name is logged as `body<i>`.
    pub bodies: Vec<String>,
    /// Geoms to draw.
    pub geoms: Vec<Geom>,
}

/// A body's pose in the world frame, MuJoCo conventions (`xpos`, `xquat` as (w, x, y, z)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position.
    pub pos: [f64; 3],
    /// Orientation (w, x, y, z).
    pub quat: [f64; 4],
}

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose {
        pos: [0.0; 3],
        quat: [1.0, 0.0, 0.0, 0.0],
    };
}

/// One environment step, borrowed from the trainer's episode record.
#[derive(Clone, Copy, Debug)]
pub struct StepRecord<'a> {
    /// Step index within the episode, 0-based.
    pub t: usize,
    /// The observation the action was chosen on.
    pub observation: &'a [f64],
    /// The action applied.
    pub action: &'a [f64],
    /// The reward received.
    pub reward: f64,
    /// World pose of every body of the episode's [`Scene`] after the step, in scene order.
    pub poses: &'a [Pose],
}

/// Summary of one learning rollout (logged for every episode).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeSummary {
    /// Global episode index (the one rollouts derive their randomness from).
    pub episode: u64,
    /// Training iteration the episode belongs to.
    pub iteration: u64,
    /// Undiscounted return.
    pub ret: f64,
    /// Steps taken.
    pub length: usize,
    /// Ended by the task's termination condition.
    pub terminated: bool,
    /// Ended by the horizon or by divergence.
    pub truncated: bool,
    /// The simulation went unstable.
    pub diverged: bool,
    /// Chosen by active sampling rather than drawn from the policy.
    pub active_pick: bool,
}

/// Summary of one policy update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IterationSummary {
    /// Iteration index.
    pub iteration: u64,
    /// Learning rollouts used so far.
    pub rollouts: u64,
    /// Evaluation return of the mean policy, if evaluated at this iteration.
    pub eval_return: Option<f64>,
    /// Norm of the gradient estimate.
    pub grad_norm: f64,
    /// Bayesian-quadrature posterior variance, for the BQ methods.
    pub bq_variance: Option<f64>,
}

/// Severity of a `/log` message (Foxglove's `LogLevel` values).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogLevel {
    /// 1
    Debug = 1,
    /// 2
    Info = 2,
    /// 3
    Warning = 3,
    /// 4
    Error = 4,
}

/// Settings of a log, validated by [`McapLogger::create`].
#[derive(Clone, Debug, PartialEq)]
pub struct McapLogConfig {
    /// Simulated time per environment step (reacher: 2 × 0.01 s = 20 ms), > 0.
    pub step_dt_ns: u64,
    /// Log steps (transforms, `/rl/step`, scene) of episodes whose index is a multiple of this
    /// (≥ 1); episode summaries are always logged.
    pub log_every: u64,
    /// Simulated time between one episode's last step and the next episode's reset.
    pub episode_gap_ns: u64,
    /// Clock value of the first episode's start (lets a resumed run continue the clock).
    pub start_time_ns: u64,
    /// Edge length used to draw infinite planes (metres, > 0).
    pub plane_extent_m: f64,
    /// Resolved configuration, written as the `config` metadata record.
    pub metadata: BTreeMap<String, String>,
    /// zstd chunk compression (on by default).
    pub compress: bool,
}

impl McapLogConfig {
    /// Defaults for a step of `step_dt_ns`: every episode logged, 200 ms between episodes,
    /// clock starting at 0, 10 m planes, compressed, no metadata.
    pub fn new(step_dt_ns: u64) -> Self {
        Self {
            step_dt_ns,
            log_every: 1,
            episode_gap_ns: 200_000_000,
            start_time_ns: 0,
            plane_extent_m: 10.0,
            metadata: BTreeMap::new(),
            compress: true,
        }
    }

    /// Converts a step length in seconds to nanoseconds (rounded), for [`Self::new`].
    pub fn dt_ns_from_secs(dt_s: f64) -> Result<u64, McapLogError> {
        let ns = (dt_s * 1e9).round();
        if !(ns >= 1.0 && ns < u64::MAX as f64) {
            return Err(McapLogError::InvalidConfig {
                field: "step_dt",
                value: format!("{dt_s} s"),
                reason: "must be a finite duration of at least 1 ns",
            });
        }
        Ok(ns as u64)
    }

    fn validate(&self) -> Result<(), McapLogError> {
        if self.step_dt_ns == 0 {
            return Err(McapLogError::InvalidConfig {
                field: "step_dt_ns",
                value: "0".into(),
                reason: "must be > 0",
            });
        }
        if self.log_every == 0 {
            return Err(McapLogError::InvalidConfig {
                field: "log_every",
                value: "0".into(),
                reason: "must be >= 1",
            });
        }
        if !(self.plane_extent_m.is_finite() && self.plane_extent_m > 0.0) {
            return Err(McapLogError::InvalidConfig {
                field: "plane_extent_m",
                value: self.plane_extent_m.to_string(),
                reason: "must be finite and > 0",
            });
        }
        Ok(())
    }
}

/// What [`McapLogger::finish`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct McapLogStats {
    /// The final file.
    pub path: PathBuf,
    /// Its size.
    pub bytes: u64,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Episodes ended, and how many of them had their steps logged.
    pub episodes: u64,
    /// Episodes whose steps were logged.
    pub episodes_with_steps: u64,
    /// Log time of the first and last message (0, 0 if none).
    pub time_range_ns: (u64, u64),
}

#[derive(Clone, Copy, Debug)]
struct Channel {
    id: u16,
    topic: &'static str,
    seq: u32,
    count: u64,
}

struct Channels {
    transforms: Channel,
    scene: Channel,
    step: Channel,
    episode: Channel,
    iteration: Channel,
    log: Channel,
}

impl Channels {
    fn all(&self) -> [&Channel; 6] {
        [
            &self.transforms,
            &self.scene,
            &self.step,
            &self.episode,
            &self.iteration,
            &self.log,
        ]
    }
}

struct OpenEpisode {
    episode: u64,
    start_ns: u64,
    logged: bool,
    frames: Vec<String>,
    steps: usize,
    non_finite: usize,
}

/// Writes one MCAP episode log. See the [module docs](self).
pub struct McapLogger {
    writer: Option<Writer<BufWriter<File>>>,
    partial: PathBuf,
    path: PathBuf,
    cfg: McapLogConfig,
    ch: Channels,
    buf: Vec<u8>,
    /// Start of the next episode.
    cursor_ns: u64,
    /// Latest time stamped so far.
    last_ns: u64,
    first_ns: Option<u64>,
    open: Option<OpenEpisode>,
    last_episode: Option<u64>,
    episodes: u64,
    episodes_with_steps: u64,
}

/// `<path>.partial`, next to `path`.
pub fn partial_path(path: &Path) -> Option<PathBuf> {
    let name = path.file_name()?;
    let mut partial = name.to_os_string();
    partial.push(".partial");
    Some(path.with_file_name(partial))
}

fn frame_name(i: usize, name: &str) -> String {
    if name.is_empty() {
        format!("body{i}")
    } else {
        name.to_string()
    }
}

fn finite(xs: &[f64]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

fn validate_scene(episode: u64, scene: &Scene) -> Result<Vec<String>, McapLogError> {
    let bad = |reason: String| McapLogError::InvalidScene { episode, reason };
    let frames: Vec<String> = scene
        .bodies
        .iter()
        .enumerate()
        .map(|(i, n)| frame_name(i, n))
        .collect();
    let mut seen = std::collections::BTreeSet::new();
    for f in &frames {
        if !seen.insert(f.as_str()) {
            return Err(bad(format!("body name {f:?} appears twice")));
        }
    }
    for (i, g) in scene.geoms.iter().enumerate() {
        let label = if g.name.is_empty() {
            format!("geom {i}")
        } else {
            format!("geom {i} ({:?})", g.name)
        };
        if g.body >= frames.len() {
            return Err(bad(format!(
                "{label} is attached to body {} but the scene has {} bodies",
                g.body,
                frames.len()
            )));
        }
        if !finite(&g.size) || g.size.iter().any(|&s| s < 0.0) {
            return Err(bad(format!(
                "{label} has size {:?}; sizes must be finite and >= 0",
                g.size
            )));
        }
        if !finite(&g.pos) || !finite(&g.quat) || !finite(&g.rgba) {
            return Err(bad(format!("{label} has a non-finite pos, quat or rgba")));
        }
        let n2: f64 = g.quat.iter().map(|q| q * q).sum();
        if (n2 - 1.0).abs() > 1e-6 {
            return Err(bad(format!(
                "{label} has quaternion {:?} (w,x,y,z) of norm {}; expected a unit quaternion",
                g.quat,
                n2.sqrt()
            )));
        }
    }
    Ok(frames)
}

impl McapLogger {
    /// Creates `<path>.partial` (truncating a stale one), writes the header, schemas, channels
    /// and the `config` metadata record. Nothing is created if the settings are invalid.
    pub fn create(path: impl AsRef<Path>, cfg: McapLogConfig) -> Result<Self, McapLogError> {
        let path = path.as_ref().to_path_buf();
        cfg.validate()?;
        let partial =
            partial_path(&path).ok_or_else(|| McapLogError::BadPath { path: path.clone() })?;
        let file = File::create(&partial).map_err(|source| McapLogError::Io {
            action: "create",
            path: partial.clone(),
            source,
        })?;
        let opts = WriteOptions::new()
            .compression(cfg.compress.then_some(mcap::Compression::Zstd))
            // Single-threaded compression: the trainer owns the cores, and the bytes are then
            // the same on every machine.
            .compression_threads(0)
            .library(concat!("offbpg-train ", env!("CARGO_PKG_VERSION")));
        let mcap_err = |source| McapLogError::Mcap {
            path: partial.clone(),
            source,
        };
        let setup = || {
            let mut writer = opts.create(BufWriter::new(file)).map_err(mcap_err)?;
            let channel = |w: &mut Writer<_>, topic: &'static str, schema: serde_json::Value| {
                let name = schema["title"].as_str().unwrap_or(topic).to_string();
                let data = serde_json::to_vec(&schema)
                    .map_err(|source| McapLogError::Json { topic, source })?;
                let sid = w.add_schema(&name, "jsonschema", &data).map_err(mcap_err)?;
                let id = w
                    .add_channel(sid, topic, "json", &BTreeMap::new())
                    .map_err(mcap_err)?;
                Ok::<_, McapLogError>(Channel {
                    id,
                    topic,
                    seq: 0,
                    count: 0,
                })
            };
            let ch = Channels {
                transforms: channel(&mut writer, TOPIC_TRANSFORMS, schemas::frame_transforms())?,
                scene: channel(&mut writer, TOPIC_SCENE, schemas::scene_update())?,
                step: channel(&mut writer, TOPIC_STEP, schemas::step())?,
                episode: channel(&mut writer, TOPIC_EPISODE, schemas::episode())?,
                iteration: channel(&mut writer, TOPIC_ITERATION, schemas::iteration())?,
                log: channel(&mut writer, TOPIC_LOG, schemas::log())?,
            };
            writer
                .write_metadata(&Metadata {
                    name: CONFIG_METADATA.to_string(),
                    metadata: cfg.metadata.clone(),
                })
                .map_err(mcap_err)?;
            Ok::<_, McapLogError>((writer, ch))
        };
        let (writer, ch) = match setup() {
            Ok(x) => x,
            Err(e) => {
                // The writer (if any) was dropped inside `setup`; discard what it left.
                let _ = std::fs::remove_file(&partial);
                return Err(e);
            }
        };
        Ok(Self {
            writer: Some(writer),
            partial,
            path,
            cursor_ns: cfg.start_time_ns,
            last_ns: cfg.start_time_ns,
            cfg,
            ch,
            buf: Vec::with_capacity(4096),
            first_ns: None,
            open: None,
            last_episode: None,
            episodes: 0,
            episodes_with_steps: 0,
        })
    }

    /// The final path (written by [`Self::finish`]).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file being written until [`Self::finish`].
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }

    /// The settings in force.
    pub fn config(&self) -> &McapLogConfig {
        &self.cfg
    }

    /// Whether the steps of `episode` are logged (`episode % log_every == 0`). The trainer may
    /// skip converting the steps of other episodes: [`Self::step`] ignores them anyway.
    pub fn logs_steps(&self, episode: u64) -> bool {
        episode.is_multiple_of(self.cfg.log_every)
    }

    /// Latest time stamped so far (simulated ns).
    pub fn now_ns(&self) -> u64 {
        self.last_ns
    }

    /// Where the next episode will start (simulated ns): the last episode's end plus the gap.
    /// A resumed run passes this as [`McapLogConfig::start_time_ns`] of its new log to continue
    /// the timeline.
    pub fn next_episode_ns(&self) -> u64 {
        self.cursor_ns
    }

    /// Index of the open episode, if any.
    pub fn open_episode(&self) -> Option<u64> {
        self.open.as_ref().map(|o| o.episode)
    }

    /// Opens `episode` at the clock's cursor. For a logged episode, writes the scene and, if
    /// given, the reset poses (one per body of `scene`). Returns whether its steps are logged.
    pub fn begin_episode(
        &mut self,
        episode: u64,
        scene: &Scene,
        reset_poses: Option<&[Pose]>,
    ) -> Result<bool, McapLogError> {
        if let Some(o) = &self.open {
            return Err(McapLogError::EpisodeStillOpen {
                open: o.episode,
                requested: episode,
            });
        }
        if let Some(previous) = self.last_episode {
            if episode <= previous {
                return Err(McapLogError::EpisodeOrder {
                    previous,
                    requested: episode,
                });
            }
        }
        let logged = self.logs_steps(episode);
        let start_ns = self.cursor_ns;
        let frames = if logged {
            validate_scene(episode, scene)?
        } else {
            Vec::new()
        };
        if let (true, Some(p)) = (logged, reset_poses) {
            if p.len() != frames.len() {
                return Err(McapLogError::PoseCount {
                    episode,
                    t: StepLabel::Reset,
                    expected: frames.len(),
                    got: p.len(),
                });
            }
        }
        let mut open = OpenEpisode {
            episode,
            start_ns,
            logged,
            frames,
            steps: 0,
            non_finite: 0,
        };
        if logged {
            let msg = messages::SceneUpdate::new(
                start_ns,
                &open.frames,
                &scene.geoms,
                self.cfg.plane_extent_m,
            );
            self.write_json(Which::Scene, start_ns, &msg)?;
            if let Some(poses) = reset_poses {
                if poses.iter().all(|p| finite(&p.pos) && finite(&p.quat)) {
                    let msg =
                        messages::FrameTransforms::new(start_ns, ROOT_FRAME, &open.frames, poses);
                    self.write_json(Which::Transforms, start_ns, &msg)?;
                } else {
                    open.non_finite += 1;
                }
            }
        }
        self.last_episode = Some(episode);
        self.open = Some(open);
        Ok(logged)
    }

    /// Logs step `record.t` of the open episode (transforms and `/rl/step`), or only counts it
    /// if the episode's steps are not logged. Steps must come in order 0, 1, 2, ...
    /// Non-finite numbers are written as JSON `null` (a step whose poses are not finite gets no
    /// transform) and reported once per episode on `/log`.
    pub fn step(&mut self, record: &StepRecord<'_>) -> Result<(), McapLogError> {
        let dt = self.cfg.step_dt_ns;
        let o = self
            .open
            .as_mut()
            .ok_or(McapLogError::NoOpenEpisode { call: "step" })?;
        if record.t != o.steps {
            return Err(McapLogError::StepOrder {
                episode: o.episode,
                expected: o.steps,
                got: record.t,
            });
        }
        o.steps += 1;
        if !o.logged {
            return Ok(());
        }
        if record.poses.len() != o.frames.len() {
            return Err(McapLogError::PoseCount {
                episode: o.episode,
                t: StepLabel::Step(record.t),
                expected: o.frames.len(),
                got: record.poses.len(),
            });
        }
        let episode = o.episode;
        let ns = (record.t as u64 + 1)
            .checked_mul(dt)
            .and_then(|d| d.checked_add(o.start_ns))
            .ok_or(McapLogError::ClockOverflow { episode })?;
        let poses_ok = record
            .poses
            .iter()
            .all(|p| finite(&p.pos) && finite(&p.quat));
        let values_ok =
            finite(record.observation) && finite(record.action) && record.reward.is_finite();
        if !(poses_ok && values_ok) {
            o.non_finite += 1;
        }
        // Temporarily take the frames out to borrow them alongside `self`.
        let frames = std::mem::take(&mut o.frames);
        let result = (|| {
            if poses_ok {
                let msg = messages::FrameTransforms::new(ns, ROOT_FRAME, &frames, record.poses);
                self.write_json(Which::Transforms, ns, &msg)?;
            }
            let msg = messages::Step {
                episode,
                t: record.t,
                observation: record.observation,
                action: record.action,
                reward: record.reward,
            };
            self.write_json(Which::Step, ns, &msg)
        })();
        if let Some(o) = self.open.as_mut() {
            o.frames = frames;
        }
        result
    }

    /// Closes the open episode with its summary, stamped at `start + length·dt`, and advances the
    /// clock to the next episode's start. A logged episode must have received either all its
    /// steps or none (a record without a trace): anything in between is an error.
    pub fn end_episode(&mut self, summary: &EpisodeSummary) -> Result<(), McapLogError> {
        let o = self.open.as_ref().ok_or(McapLogError::NoOpenEpisode {
            call: "end_episode",
        })?;
        if summary.episode != o.episode {
            return Err(McapLogError::EpisodeMismatch {
                open: o.episode,
                got: summary.episode,
            });
        }
        if o.logged && o.steps > 0 && o.steps != summary.length {
            return Err(McapLogError::LengthMismatch {
                episode: o.episode,
                length: summary.length,
                logged: o.steps,
            });
        }
        let episode = o.episode;
        let overflow = McapLogError::ClockOverflow { episode };
        let end_ns = (summary.length as u64)
            .checked_mul(self.cfg.step_dt_ns)
            .and_then(|d| d.checked_add(o.start_ns))
            .ok_or(overflow)?;
        let next = end_ns
            .checked_add(self.cfg.episode_gap_ns)
            .ok_or(McapLogError::ClockOverflow { episode })?;
        let (logged, non_finite) = (o.logged, o.non_finite);
        let msg = messages::Episode {
            episode,
            iteration: summary.iteration,
            ret: summary.ret,
            length: summary.length,
            terminated: summary.terminated,
            truncated: summary.truncated,
            diverged: summary.diverged,
            active_pick: summary.active_pick,
        };
        self.write_json(Which::Episode, end_ns, &msg)?;
        if non_finite > 0 || !summary.ret.is_finite() {
            let text = format!(
                "episode {episode}: non-finite values in {non_finite} step(s){}; written as null, transforms skipped",
                if summary.ret.is_finite() { "" } else { " and in the return" }
            );
            self.log(LogLevel::Warning, &text)?;
        }
        self.open = None;
        self.cursor_ns = next;
        self.episodes += 1;
        self.episodes_with_steps += u64::from(logged);
        Ok(())
    }

    /// Logs a policy update on `/train/iteration`, stamped with the latest time so far.
    pub fn log_iteration(&mut self, it: &IterationSummary) -> Result<(), McapLogError> {
        let msg = messages::Iteration {
            iteration: it.iteration,
            rollouts: it.rollouts,
            eval_return: it.eval_return,
            grad_norm: it.grad_norm,
            bq_variance: it.bq_variance,
        };
        self.write_json(Which::Iteration, self.last_ns, &msg)
    }

    /// Writes `message` on `/log` (name `offbpg`), stamped with the latest time so far.
    pub fn log(&mut self, level: LogLevel, message: &str) -> Result<(), McapLogError> {
        let ns = self.last_ns;
        let msg = messages::Log {
            timestamp: messages::Time::from_ns(ns),
            level: level as u8,
            message,
            name: "offbpg",
            file: "",
            line: 0,
        };
        self.write_json(Which::Log, ns, &msg)
    }

    /// Shorthand for [`Self::log`] at [`LogLevel::Warning`].
    pub fn warn(&mut self, message: &str) -> Result<(), McapLogError> {
        self.log(LogLevel::Warning, message)
    }

    /// Writes an extra MCAP metadata record (the `config` record is written by [`Self::create`]).
    pub fn write_metadata(
        &mut self,
        name: &str,
        map: &BTreeMap<String, String>,
    ) -> Result<(), McapLogError> {
        let w = self
            .writer
            .as_mut()
            .expect("writer present until finish or drop");
        w.write_metadata(&Metadata {
            name: name.to_string(),
            metadata: map.clone(),
        })
        .map_err(|source| McapLogError::Mcap {
            path: self.partial.clone(),
            source,
        })
    }

    /// Writes the summary section, indexes and footer, flushes and syncs the file and renames it
    /// from `<path>.partial` to `<path>`. Call at an episode boundary; an episode still open is
    /// left without its summary and reported on `/log`. On error the partial file is removed.
    pub fn finish(mut self) -> Result<McapLogStats, McapLogError> {
        if let Some(o) = self.open.take() {
            let text = format!(
                "episode {} was not ended: the log stops after its step {}",
                o.episode, o.steps
            );
            self.log(LogLevel::Warning, &text)?;
        }
        let mut writer = self
            .writer
            .take()
            .expect("writer present until finish or drop");
        let partial = self.partial.clone();
        let io = |action, source| McapLogError::Io {
            action,
            path: partial.clone(),
            source,
        };
        let result = (|| {
            writer.finish().map_err(|source| McapLogError::Mcap {
                path: partial.clone(),
                source,
            })?;
            let file = writer
                .into_inner()
                .into_inner()
                .map_err(|e| io("flush", e.into_error()))?;
            file.sync_all().map_err(|e| io("sync", e))?;
            let bytes = file.metadata().map_err(|e| io("stat", e))?.len();
            drop(file);
            std::fs::rename(&partial, &self.path).map_err(|source| McapLogError::Io {
                action: "rename onto",
                path: self.path.clone(),
                source,
            })?;
            Ok(bytes)
        })();
        let bytes = match result {
            Ok(b) => b,
            Err(e) => {
                let _ = std::fs::remove_file(&partial);
                return Err(e);
            }
        };
        let messages = self
            .ch
            .all()
            .iter()
            .map(|c| (c.topic.to_string(), c.count))
            .collect();
        Ok(McapLogStats {
            path: self.path.clone(),
            bytes,
            messages,
            episodes: self.episodes,
            episodes_with_steps: self.episodes_with_steps,
            time_range_ns: self.first_ns.map_or((0, 0), |f| (f, self.last_ns)),
        })
    }

    fn write_json<T: Serialize>(
        &mut self,
        which: Which,
        ns: u64,
        msg: &T,
    ) -> Result<(), McapLogError> {
        let ch = match which {
            Which::Transforms => &mut self.ch.transforms,
            Which::Scene => &mut self.ch.scene,
            Which::Step => &mut self.ch.step,
            Which::Episode => &mut self.ch.episode,
            Which::Iteration => &mut self.ch.iteration,
            Which::Log => &mut self.ch.log,
        };
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg).map_err(|source| McapLogError::Json {
            topic: ch.topic,
            source,
        })?;
        let header = MessageHeader {
            channel_id: ch.id,
            sequence: ch.seq,
            log_time: ns,
            publish_time: ns,
        };
        let w = self
            .writer
            .as_mut()
            .expect("writer present until finish or drop");
        w.write_to_known_channel(&header, &self.buf)
            .map_err(|source| McapLogError::Mcap {
                path: self.partial.clone(),
                source,
            })?;
        ch.seq = ch.seq.wrapping_add(1);
        ch.count += 1;
        self.first_ns.get_or_insert(ns);
        self.last_ns = self.last_ns.max(ns);
        Ok(())
    }
}

impl std::fmt::Debug for McapLogger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapLogger")
            .field("path", &self.path)
            .field("open_episode", &self.open_episode())
            .field("now_ns", &self.last_ns)
            .finish_non_exhaustive()
    }
}

#[derive(Clone, Copy)]
enum Which {
    Transforms,
    Scene,
    Step,
    Episode,
    Iteration,
    Log,
}

impl Drop for McapLogger {
    /// Not finished: discard the half-written `.partial` file.
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            // `into_inner` hands back the stream without writing a summary.
            let mut inner = w.into_inner();
            let _ = inner.flush();
            drop(inner);
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}
