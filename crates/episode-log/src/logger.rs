//! The episode/clock protocol: which messages an episode produces and when they are stamped
//! (see the [crate docs](crate) for the clock), on top of a [`Sink`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{LogError, StepLabel};
use crate::messages;
use crate::scene::{finite, validate_scene, Pose, Scene};
use crate::sink::Sink;
use crate::ROOT_FRAME;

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
    /// Position of every joint of [`Scene::joints`] after the step (empty: no `/sim/joints`).
    pub joint_positions: &'a [f64],
    /// Velocity of every joint after the step.
    pub joint_velocities: &'a [f64],
    /// Effort (actuator force or torque) on every joint during the step.
    pub joint_efforts: &'a [f64],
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

/// How a log is laid out. A log resumed by [`McapLogger::resume`] keeps the format of the log
/// it continues, so that one file never mixes two.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogFormat {
    /// The first format: one `/rl/step` message (`step.Step`, observation included) per step,
    /// world-frame transforms and joint states after every step of a logged episode. Written
    /// only to continue logs of that format; such a log has no `log_format` record.
    PerStep,
    /// One `/rl/step` message (`steps.Steps`, packed arrays) per logged episode; transforms
    /// relative to the parent body (a body fixed to its parent sent once per episode);
    /// transforms and joint states every [`McapLogConfig::step_every`]-th step and at the last.
    Packed,
}

/// The default of [`McapLogConfig::step_every`]: poses and joints at every step. Chosen by
/// measurement (`docs/mcap.md`): a viewer holds a frame's last pose, and every 2nd step already
/// puts the bodies of a training reacher or arm7 tens of millimetres off at the 95th
/// percentile.
pub const DEFAULT_STEP_EVERY: u64 = 1;

/// The `scene` entry of the `log_format` record of a log that writes its scene once.
const SCENE_ONCE: &str = "once";

/// The joint-state rate `train` logs at unless told otherwise (`--log-joints-every`): every 2nd
/// step. Joint states are the largest topic of a log and are only plotted; at this rate the
/// reacher's log at `--log-every 1` goes under 4.4 MiB per 1000 episodes with every pose kept
/// (`docs/mcap.md`).
pub const DEFAULT_JOINTS_EVERY: u64 = 2;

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
    /// How the log is laid out ([`LogFormat::Packed`] by default).
    pub format: LogFormat,
    /// Transforms and joint states of a logged episode at every `step_every`-th step and at its
    /// last step (≥ 1; [`LogFormat::Packed`] only).
    pub step_every: u64,
    /// Joint states of a logged episode at every `joints_every`-th step and at its last, when
    /// not at the poses' rate (`None`: with the poses; [`LogFormat::Packed`] only). Joint
    /// states are the largest channel and are only plotted, while poses are drawn.
    pub joints_every: Option<u64>,
    /// Keep each step's observation in `/rl/step` ([`LogFormat::Packed`]; the joint states and
    /// transforms carry the state, so it is left out by default).
    pub keep_observations: bool,
    /// Write the scene (`/sim/scene`, meshes included) once, at the first logged episode, and
    /// again only if a later one brings a different scene ([`LogFormat::Packed`] only; on by
    /// default). Off: the scene of every logged episode, primitives only, as the logs written
    /// before meshes were drawn (they are continued that way).
    pub scene_once: bool,
    /// Soft cap on the file size: each time the file passes 1/2, 3/4, 7/8, ... of it, the
    /// steps of half as many episodes are logged from then on (`log_every` doubles), and a
    /// notice goes to `/log`. Episode summaries are always logged (they alone may pass the
    /// cap). `None`: no cap.
    pub max_bytes: Option<u64>,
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
            max_bytes: None,
            format: LogFormat::Packed,
            step_every: DEFAULT_STEP_EVERY,
            joints_every: None,
            keep_observations: false,
            scene_once: true,
        }
    }

    /// Whether the scene is written once per log ([`Self::scene_once`] in the
    /// [`LogFormat::Packed`] format).
    pub fn writes_scene_once(&self) -> bool {
        self.scene_once && self.format == LogFormat::Packed
    }

    /// The `log_format` metadata record of a [`LogFormat::Packed`] log (`None` for the first
    /// format, which has none).
    pub fn format_record(&self) -> Option<BTreeMap<String, String>> {
        (self.format == LogFormat::Packed).then(|| {
            let mut r = BTreeMap::from([
                ("format".to_string(), "2".to_string()),
                ("step_every".to_string(), self.step_every.to_string()),
                (
                    "observations".to_string(),
                    self.keep_observations.to_string(),
                ),
            ]);
            // Logs of the per-episode scene have no `scene` entry.
            if self.scene_once {
                r.insert("scene".to_string(), SCENE_ONCE.to_string());
            }
            // Only when it differs: a log without it has joint states with the poses.
            if self.joints_rate() != self.step_every {
                r.insert("joints_every".to_string(), self.joints_rate().to_string());
            }
            r
        })
    }

    /// Joint states at every this many steps (see [`Self::joints_every`]).
    pub fn joints_rate(&self) -> u64 {
        self.joints_every.unwrap_or(self.step_every)
    }

    /// Takes the format of a log from its `log_format` record (`None`: the first format).
    fn set_format(&mut self, record: Option<&BTreeMap<String, String>>) -> Result<(), String> {
        let Some(r) = record else {
            self.format = LogFormat::PerStep;
            self.scene_once = false;
            return Ok(());
        };
        let get = |k: &str| {
            r.get(k)
                .ok_or_else(|| format!("its {} record has no {k:?}", crate::FORMAT_METADATA))
        };
        if get("format")? != "2" {
            return Err(format!(
                "its {} record names format {:?}, which this version does not write",
                crate::FORMAT_METADATA,
                get("format")?
            ));
        }
        self.format = LogFormat::Packed;
        self.step_every = get("step_every")?
            .parse()
            .ok()
            .filter(|&k| k >= 1)
            .ok_or_else(|| format!("its step_every {:?} is not a count >= 1", r["step_every"]))?;
        self.joints_every = match r.get("joints_every") {
            None => None,
            Some(j) => Some(
                j.parse()
                    .ok()
                    .filter(|&k: &u64| k >= 1)
                    .ok_or_else(|| format!("its joints_every {j:?} is not a count >= 1"))?,
            ),
        };
        self.keep_observations = match get("observations")?.as_str() {
            "true" => true,
            "false" => false,
            other => return Err(format!("its observations {other:?} is not true or false")),
        };
        self.scene_once = match r.get("scene").map(String::as_str) {
            None => false,
            Some(SCENE_ONCE) => true,
            Some(other) => {
                return Err(format!(
                    "its scene {other:?} is not {SCENE_ONCE:?}, the one this version writes"
                ))
            }
        };
        Ok(())
    }

    /// Converts a step length in seconds to nanoseconds (rounded), for [`Self::new`].
    pub fn dt_ns_from_secs(dt_s: f64) -> Result<u64, LogError> {
        let ns = (dt_s * 1e9).round();
        if !(ns >= 1.0 && ns < u64::MAX as f64) {
            return Err(LogError::InvalidConfig {
                field: "step_dt",
                value: format!("{dt_s} s"),
                reason: "must be a finite duration of at least 1 ns",
            });
        }
        Ok(ns as u64)
    }

    fn validate(&self) -> Result<(), LogError> {
        if self.step_dt_ns == 0 {
            return Err(LogError::InvalidConfig {
                field: "step_dt_ns",
                value: "0".into(),
                reason: "must be > 0",
            });
        }
        if self.log_every == 0 {
            return Err(LogError::InvalidConfig {
                field: "log_every",
                value: "0".into(),
                reason: "must be >= 1",
            });
        }
        if self.step_every == 0 {
            return Err(LogError::InvalidConfig {
                field: "step_every",
                value: "0".into(),
                reason: "must be >= 1",
            });
        }
        if self.joints_every == Some(0) {
            return Err(LogError::InvalidConfig {
                field: "joints_every",
                value: "0".into(),
                reason: "must be >= 1",
            });
        }
        if self.max_bytes == Some(0) {
            return Err(LogError::InvalidConfig {
                field: "max_bytes",
                value: "0".into(),
                reason: "must be > 0",
            });
        }
        if !(self.plane_extent_m.is_finite() && self.plane_extent_m > 0.0) {
            return Err(LogError::InvalidConfig {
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

struct OpenEpisode {
    episode: u64,
    start_ns: u64,
    logged: bool,
    frames: messages::Frames,
    joints: Vec<String>,
    /// Last pose sent per frame in this episode.
    sent: Vec<Option<Pose>>,
    steps: usize,
    non_finite: usize,
    /// [`LogFormat::Packed`]: the episode's steps so far.
    packed: PackedSteps,
}

/// What a [`LogFormat::Packed`] episode collects for its one `/rl/step` message, and the state
/// of its last step when that step's poses were not due (written when the episode ends).
#[derive(Default)]
struct PackedSteps {
    action_dim: Option<usize>,
    observation_dim: Option<usize>,
    actions: Vec<f32>,
    rewards: Vec<f64>,
    observations: Vec<f32>,
    /// The latest step's poses (if finite), with its stamp, not written yet.
    pending: Option<(u64, Option<Vec<Pose>>)>,
    /// The latest step's joint values, with its stamp, not written yet.
    pending_joints: Option<(u64, [Vec<f64>; 3])>,
}

/// Writes one MCAP episode log. See the [crate docs](crate).
pub struct McapLogger {
    sink: Sink,
    cfg: McapLogConfig,
    /// Start of the next episode.
    cursor_ns: u64,
    open: Option<OpenEpisode>,
    last_episode: Option<u64>,
    episodes: u64,
    episodes_with_steps: u64,
    /// Steps are logged for episodes that are multiples of `log_every · stride`.
    stride: u64,
    /// Fractions of `max_bytes` passed so far (the next threshold is `1 − 2^−(passed+1)`).
    passed: u32,
    /// The latest scene written ([`McapLogConfig::writes_scene_once`]).
    scene_sent: Option<SentScene>,
}

/// A scene written to `/sim/scene`: its stamp, its encoding (for a live server started later)
/// and the [`Scene`] it was made of (`None` for a scene read back by [`McapLogger::resume`],
/// until a scene is found to encode the same).
struct SentScene {
    ns: u64,
    bytes: Vec<u8>,
    scene: Option<Scene>,
}

fn encode(msg: &impl foxglove::Encode) -> Vec<u8> {
    let mut buf = Vec::new();
    // Encoding into a Vec cannot fail (it grows as needed).
    let _ = msg.encode(&mut buf);
    buf
}

/// The most times the stride doubles (then every 2⁴⁰-th episode: practically none).
const MAX_DOUBLINGS: u32 = 40;

/// The `k`-th size threshold of a cap: `cap · (1 − 2^−(k+1))`.
fn threshold(cap: u64, k: u32) -> u64 {
    cap - (cap >> (k + 1).min(63))
}

impl McapLogger {
    /// Creates `<path>.partial` (truncating a stale one), writes the header, schemas, channels
    /// and the `config` metadata record. Nothing is created if the settings are invalid.
    pub fn create(path: impl AsRef<Path>, cfg: McapLogConfig) -> Result<Self, LogError> {
        cfg.validate()?;
        let sink = Sink::create(
            path.as_ref(),
            cfg.compress,
            &cfg.metadata,
            cfg.format_record().as_ref(),
            cfg.start_time_ns,
        )?;
        Ok(Self {
            sink,
            cursor_ns: cfg.start_time_ns,
            cfg,
            open: None,
            last_episode: None,
            episodes: 0,
            episodes_with_steps: 0,
            stride: 1,
            passed: 0,
            scene_sent: None,
        })
    }

    /// Thresholds of `max_bytes` the file has passed since the last check; doubles the stride
    /// for each. Checked after every episode summary, on the bytes written when it was
    /// written, so a log continued by [`Self::resume`] passes them at the same episodes.
    fn passed_thresholds(&mut self) -> Result<u32, LogError> {
        let Some(cap) = self.cfg.max_bytes else {
            return Ok(0);
        };
        let written = self.sink.written_len()?;
        let mut n = 0;
        while self.passed < MAX_DOUBLINGS && written >= threshold(cap, self.passed) {
            self.passed += 1;
            self.stride *= 2;
            n += 1;
        }
        Ok(n)
    }

    /// The `log_every` in force (the configured one, doubled each time the file passed a
    /// threshold of [`McapLogConfig::max_bytes`]).
    pub fn effective_log_every(&self) -> u64 {
        self.cfg.log_every.saturating_mul(self.stride)
    }

    /// Continues the log `prev` (a finished log, or one closed by
    /// [`crate::recover::close_prefix`]) in a new `<path>.partial`: its `config` metadata
    /// record and its messages are written again, chunk by chunk, so that the new file holds the
    /// same bytes an uninterrupted writer would have written up to there, and the log goes on as
    /// if it had never stopped. `cfg.start_time_ns` is where the next episode starts (the clock
    /// the checkpoint recorded); the `config` record of `prev` replaces `cfg.metadata`.
    ///
    /// `end_last_chunk`: whether the last chunk of `prev` ended at one of the writer's chunk
    /// boundaries ([`Self::end_chunk`]); `false` when it was cut short by [`Self::finish`]
    /// (a run stopped in the middle of an update), so that the messages that follow join it.
    ///
    /// `prev` is only read. Its channels must carry the schemas this version writes.
    pub fn resume(
        path: impl AsRef<Path>,
        mut cfg: McapLogConfig,
        prev: &Path,
        end_last_chunk: bool,
    ) -> Result<Self, LogError> {
        cfg.validate()?;
        let bad = |reason: String| LogError::Resume {
            path: prev.to_path_buf(),
            reason,
        };
        // The config and format records come first; read them before anything is created.
        let (mut meta, mut format) = (None, None);
        let first = crate::recover::read_log(prev, |item| {
            if let crate::recover::Item::Metadata(m) = item {
                if m.name == crate::CONFIG_METADATA && meta.is_none() {
                    meta = Some(m.metadata);
                } else if m.name == crate::FORMAT_METADATA && format.is_none() {
                    format = Some(m.metadata);
                }
            }
            Ok(())
        })?;
        let Some(meta) = meta else {
            return Err(bad("it has no config metadata record".into()));
        };
        cfg.metadata = meta;
        // The log goes on in its own format (a log of the first format has no format record).
        cfg.set_format(format.as_ref()).map_err(bad)?;
        let mut logger = Self::create(path, cfg)?;
        let schemas: Vec<(String, String, String, Vec<u8>)> = logger
            .sink
            .channel_schemas()
            .map(|(_, s, enc)| {
                (
                    enc.to_string(),
                    s.name.clone(),
                    s.encoding.clone(),
                    s.data.to_vec(),
                )
            })
            .collect();
        let topics = crate::sink::TOPICS;
        let (mut seen_config, mut seen_format) = (false, false);
        let mut ended = true;
        let sink = &mut logger.sink;
        let (mut episodes, mut with_steps) = (0u64, 0u64);
        let (cap, mut passed, mut stride) = (logger.cfg.max_bytes, 0u32, 1u64);
        let scene_once = logger.cfg.writes_scene_once();
        // A scene written once: an episode counts as logged when anything of its steps (a
        // scene, transforms, joints or its steps record) comes before its summary.
        let mut traced = false;
        let mut scene_sent = None;
        let end = crate::recover::read_log(prev, |item| {
            use crate::recover::Item;
            match item {
                Item::Metadata(m) => {
                    if m.name == crate::CONFIG_METADATA && !seen_config {
                        seen_config = true;
                    } else if m.name == crate::FORMAT_METADATA && !seen_format {
                        seen_format = true;
                    } else {
                        sink.write_metadata(&m.name, &m.metadata)?;
                    }
                }
                Item::Message {
                    channel,
                    log_time,
                    data,
                } => {
                    let i = topics
                        .iter()
                        .position(|t| *t == channel.topic)
                        .ok_or_else(|| bad(format!("it has a channel {:?}", channel.topic)))?;
                    let (enc, name, sch_enc, sch) = &schemas[i];
                    let same = channel.message_encoding == *enc
                        && channel
                            .schema
                            .as_ref()
                            .is_some_and(|(n, e, d)| n == name && e == sch_enc && d == sch);
                    if !same {
                        return Err(bad(format!(
                            "its channel {} does not carry the schema {name} this version writes",
                            channel.topic
                        )));
                    }
                    let topic = channel.topic.as_str();
                    episodes += u64::from(topic == crate::TOPIC_EPISODE);
                    if !scene_once {
                        with_steps += u64::from(topic == crate::TOPIC_SCENE);
                    } else if topic == crate::TOPIC_EPISODE {
                        with_steps += u64::from(std::mem::take(&mut traced));
                    } else {
                        traced |= [
                            crate::TOPIC_SCENE,
                            crate::TOPIC_TRANSFORMS,
                            crate::TOPIC_JOINTS,
                            crate::TOPIC_STEP,
                        ]
                        .contains(&topic);
                    }
                    if scene_once && topic == crate::TOPIC_SCENE {
                        scene_sent = Some(SentScene {
                            ns: log_time,
                            bytes: data.to_vec(),
                            scene: None,
                        });
                    }
                    sink.write_raw(i, log_time, data);
                    ended = false;
                    if channel.topic == crate::TOPIC_EPISODE {
                        // The cap's check, as end_episode made it (its notice is replayed).
                        if let Some(cap) = cap {
                            let written = sink.written_len()?;
                            while passed < MAX_DOUBLINGS && written >= threshold(cap, passed) {
                                passed += 1;
                                stride *= 2;
                            }
                        }
                    }
                }
                Item::ChunkEnd { last } => {
                    if !last || end_last_chunk {
                        sink.end_chunk()?;
                        ended = true;
                    }
                }
            }
            Ok(())
        })?;
        if end.data_len != first.data_len {
            return Err(bad("it changed while it was read".into()));
        }
        if logger.sink.last_ns() > logger.cursor_ns {
            return Err(bad(format!(
                "its last message is stamped {} ns, after {} ns where the run continues",
                logger.sink.last_ns(),
                logger.cursor_ns
            )));
        }
        if ended {
            // Everything is written up to the end of a chunk: the bytes must be those of `prev`.
            let written = logger.sink.written_len()?;
            if written != end.data_len {
                return Err(bad(format!(
                    "written again it has {written} bytes before its summary, not {}",
                    end.data_len
                )));
            }
        }
        logger.episodes = episodes;
        logger.episodes_with_steps = with_steps;
        logger.passed = passed;
        logger.stride = stride;
        logger.scene_sent = scene_sent;
        Ok(logger)
    }

    /// Serves this log's topics live on `addr` (Foxglove WebSocket protocol) until the returned
    /// server is stopped or dropped. What is written to the file does not change.
    pub fn serve_live(&self, opts: crate::LiveOptions) -> Result<crate::LiveServer, LogError> {
        let scene = self.scene_sent.as_ref().map(|s| (s.bytes.clone(), s.ns));
        crate::LiveServer::start(self.sink.context(), opts, "offbpg", scene)
    }

    /// The final path (written by [`Self::finish`]).
    pub fn path(&self) -> &Path {
        self.sink.path()
    }

    /// The file being written until [`Self::finish`].
    pub fn partial_path(&self) -> &Path {
        self.sink.partial_path()
    }

    /// Ends the current chunk (see [`Sink::end_chunk`]).
    pub fn end_chunk(&mut self) -> Result<(), LogError> {
        self.sink.end_chunk()
    }

    /// Ends the current chunk and syncs the file; returns the length of its valid prefix (see
    /// [`Sink::sync_point`]).
    pub fn sync_point(&mut self) -> Result<u64, LogError> {
        self.sink.sync_point()
    }

    /// The log's folder was renamed to `dir` (see [`Sink::relocate`]).
    pub fn relocate(&mut self, dir: &Path) {
        self.sink.relocate(dir)
    }

    /// The settings in force.
    pub fn config(&self) -> &McapLogConfig {
        &self.cfg
    }

    /// Whether the steps of `episode` are logged (`episode % log_every == 0`, with `log_every`
    /// as [`Self::effective_log_every`]). The trainer may
    /// skip converting the steps of other episodes: [`Self::step`] ignores them anyway.
    pub fn logs_steps(&self, episode: u64) -> bool {
        episode.is_multiple_of(self.effective_log_every())
    }

    /// Latest time stamped so far (simulated ns).
    pub fn now_ns(&self) -> u64 {
        self.sink.last_ns()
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
    ) -> Result<bool, LogError> {
        if let Some(o) = &self.open {
            return Err(LogError::EpisodeStillOpen {
                open: o.episode,
                requested: episode,
            });
        }
        if let Some(previous) = self.last_episode {
            if episode <= previous {
                return Err(LogError::EpisodeOrder {
                    previous,
                    requested: episode,
                });
            }
        }
        let logged = self.logs_steps(episode);
        let start_ns = self.cursor_ns;
        let mut frames = if logged {
            validate_scene(episode, scene)?
        } else {
            messages::Frames::default()
        };
        if self.cfg.format == LogFormat::PerStep {
            // The first format: world poses, every body at every change.
            frames.parents.iter_mut().for_each(|p| *p = None);
            frames.fixed.iter_mut().for_each(|f| *f = false);
        }
        if let (true, Some(p)) = (logged, reset_poses) {
            if p.len() != frames.names.len() {
                return Err(LogError::PoseCount {
                    episode,
                    t: StepLabel::Reset,
                    expected: frames.names.len(),
                    got: p.len(),
                });
            }
        }
        let mut open = OpenEpisode {
            episode,
            start_ns,
            logged,
            frames,
            joints: if logged {
                scene.joints.clone()
            } else {
                Vec::new()
            },
            sent: Vec::new(),
            steps: 0,
            non_finite: 0,
            packed: PackedSteps::default(),
        };
        if logged {
            self.write_scene(start_ns, &open.frames.names, scene);
            if let Some(poses) = reset_poses {
                if poses.iter().all(|p| finite(&p.pos) && finite(&p.quat)) {
                    let msg = messages::frame_transforms(
                        start_ns,
                        ROOT_FRAME,
                        &open.frames,
                        poses,
                        &mut open.sent,
                    );
                    self.sink.write(start_ns, &msg);
                } else {
                    open.non_finite += 1;
                }
            }
        }
        self.last_episode = Some(episode);
        self.open = Some(open);
        Ok(logged)
    }

    /// Writes the scene of a logged episode starting at `ns`: always in a log of the per-episode
    /// scene, else only if it differs from the latest one written.
    fn write_scene(&mut self, ns: u64, frames: &[String], scene: &Scene) {
        let extent = self.cfg.plane_extent_m;
        if !self.cfg.writes_scene_once() {
            let msg = messages::scene_update(ns, frames, &scene.geoms, None, extent);
            self.sink.write(ns, &msg);
            return;
        }
        let update =
            |at| messages::scene_update(at, frames, &scene.geoms, Some(&scene.meshes), extent);
        if let Some(sent) = &mut self.scene_sent {
            if sent.scene.as_ref() == Some(scene) {
                return;
            }
            // A scene read back from the log being continued: the same if it encodes the same.
            if sent.scene.is_none() && encode(&update(sent.ns)) == sent.bytes {
                sent.scene = Some(scene.clone());
                return;
            }
        }
        let msg = update(ns);
        self.sink.write(ns, &msg);
        self.scene_sent = Some(SentScene {
            ns,
            bytes: encode(&msg),
            scene: Some(scene.clone()),
        });
    }

    /// Logs step `record.t` of the open episode, or only counts it if the episode's steps are
    /// not logged. Steps must come in order 0, 1, 2, ... In the [`LogFormat::Packed`] format the
    /// action, reward (and observation, if kept) go into the episode's one `/rl/step` message,
    /// and joint states and transforms are written at every
    /// [`step_every`](McapLogConfig::step_every)-th step and at the episode's last.
    /// Non-finite numbers are written as they are (a step whose poses are not finite gets no
    /// transform) and reported once per episode on `/log`.
    pub fn step(&mut self, record: &StepRecord<'_>) -> Result<(), LogError> {
        let dt = self.cfg.step_dt_ns;
        let (format, step_every, joints_every, keep_obs) = (
            self.cfg.format,
            self.cfg.step_every,
            self.cfg.joints_rate(),
            self.cfg.keep_observations,
        );
        let o = self
            .open
            .as_mut()
            .ok_or(LogError::NoOpenEpisode { call: "step" })?;
        if record.t != o.steps {
            return Err(LogError::StepOrder {
                episode: o.episode,
                expected: o.steps,
                got: record.t,
            });
        }
        if !o.logged {
            o.steps += 1;
            return Ok(());
        }
        if record.poses.len() != o.frames.names.len() {
            return Err(LogError::PoseCount {
                episode: o.episode,
                t: StepLabel::Step(record.t),
                expected: o.frames.names.len(),
                got: record.poses.len(),
            });
        }
        let episode = o.episode;
        let ns = (record.t as u64 + 1)
            .checked_mul(dt)
            .and_then(|d| d.checked_add(o.start_ns))
            .ok_or(LogError::ClockOverflow { episode })?;
        if format == LogFormat::Packed {
            let p = &mut o.packed;
            for (what, dim, len) in [
                ("action", &mut p.action_dim, record.action.len()),
                (
                    "observation",
                    &mut p.observation_dim,
                    record.observation.len(),
                ),
            ] {
                let want = *dim.get_or_insert(len);
                if len != want {
                    return Err(LogError::StepShape {
                        episode,
                        t: record.t,
                        what,
                        expected: want,
                        got: len,
                    });
                }
            }
        }
        o.steps += 1;
        let poses_ok = record
            .poses
            .iter()
            .all(|p| finite(&p.pos) && finite(&p.quat));
        let values_ok =
            finite(record.observation) && finite(record.action) && record.reward.is_finite();
        if !(poses_ok && values_ok) {
            o.non_finite += 1;
        }
        let on_grid = |x: &f64| messages::grid(*x, messages::VALUE_RESOLUTION) as f32;
        let with_joints = !o.joints.is_empty() && !record.joint_positions.is_empty();
        if format == LogFormat::Packed {
            let p = &mut o.packed;
            p.actions.extend(record.action.iter().map(on_grid));
            p.rewards.push(record.reward);
            if keep_obs {
                p.observations
                    .extend(record.observation.iter().map(on_grid));
            }
            p.pending = Some((ns, poses_ok.then(|| record.poses.to_vec())));
            p.pending_joints = with_joints.then(|| {
                (
                    ns,
                    [
                        record.joint_positions.to_vec(),
                        record.joint_velocities.to_vec(),
                        record.joint_efforts.to_vec(),
                    ],
                )
            });
            let n = record.t as u64 + 1;
            // Joint states before poses at the same step, as the first format wrote them.
            Self::write_pending(
                &mut self.sink,
                o,
                n.is_multiple_of(joints_every),
                n.is_multiple_of(step_every),
            );
            return Ok(());
        }
        if with_joints {
            let msg = messages::joint_states(
                ns,
                &o.joints,
                record.joint_positions,
                record.joint_velocities,
                record.joint_efforts,
            );
            self.sink.write(ns, &msg);
        }
        if poses_ok {
            let msg =
                messages::frame_transforms(ns, ROOT_FRAME, &o.frames, record.poses, &mut o.sent);
            self.sink.write(ns, &msg);
        }
        let msg = messages::Step {
            episode,
            t: record.t as u64,
            observation: record.observation.iter().map(on_grid).collect(),
            action: record.action.iter().map(on_grid).collect(),
            reward: record.reward,
        };
        self.sink.write(ns, &msg);
        Ok(())
    }

    /// Writes the joint states and transforms of the latest step of a [`LogFormat::Packed`]
    /// episode if they are not written yet (`joints`, `poses`: which of the two).
    fn write_pending(sink: &mut Sink, o: &mut OpenEpisode, joints: bool, poses: bool) {
        if joints {
            if let Some((ns, [pos, vel, eff])) = o.packed.pending_joints.take() {
                let msg = messages::joint_states(ns, &o.joints, &pos, &vel, &eff);
                sink.write(ns, &msg);
            }
        }
        if poses {
            if let Some((ns, Some(p))) = o.packed.pending.take() {
                let msg = messages::frame_transforms(ns, ROOT_FRAME, &o.frames, &p, &mut o.sent);
                sink.write(ns, &msg);
            }
        }
    }

    /// Ends the steps of a [`LogFormat::Packed`] episode: its last step's poses, if not
    /// written yet, and its `/rl/step` message, stamped at its last step.
    fn close_packed(&mut self, o: &mut OpenEpisode) {
        if self.cfg.format != LogFormat::Packed || !o.logged || o.steps == 0 {
            return;
        }
        Self::write_pending(&mut self.sink, o, true, true);
        let p = std::mem::take(&mut o.packed);
        let ns = o.start_ns + o.steps as u64 * self.cfg.step_dt_ns;
        let msg = messages::Steps {
            episode: o.episode,
            length: o.steps as u64,
            dt_ns: self.cfg.step_dt_ns,
            action_dim: p.action_dim.unwrap_or(0) as u64,
            actions: messages::Packed(p.actions),
            rewards: messages::Packed(p.rewards),
            observation_dim: if self.cfg.keep_observations {
                p.observation_dim.unwrap_or(0) as u64
            } else {
                0
            },
            observations: messages::Packed(p.observations),
        };
        self.sink.write(ns, &msg);
    }

    /// Closes the open episode with its summary, stamped at `start + length·dt`, and advances the
    /// clock to the next episode's start. A logged episode must have received either all its
    /// steps or none (a record without a trace): anything in between is an error.
    pub fn end_episode(&mut self, summary: &EpisodeSummary) -> Result<(), LogError> {
        let o = self.open.as_ref().ok_or(LogError::NoOpenEpisode {
            call: "end_episode",
        })?;
        if summary.episode != o.episode {
            return Err(LogError::EpisodeMismatch {
                open: o.episode,
                got: summary.episode,
            });
        }
        if o.logged && o.steps > 0 && o.steps != summary.length {
            return Err(LogError::LengthMismatch {
                episode: o.episode,
                length: summary.length,
                logged: o.steps,
            });
        }
        let episode = o.episode;
        let overflow = LogError::ClockOverflow { episode };
        let end_ns = (summary.length as u64)
            .checked_mul(self.cfg.step_dt_ns)
            .and_then(|d| d.checked_add(o.start_ns))
            .ok_or(overflow)?;
        let next = end_ns
            .checked_add(self.cfg.episode_gap_ns)
            .ok_or(LogError::ClockOverflow { episode })?;
        let (logged, non_finite) = (o.logged, o.non_finite);
        if let Some(mut o) = self.open.take() {
            self.close_packed(&mut o);
        }
        let msg = messages::Episode {
            episode,
            iteration: summary.iteration,
            episode_return: summary.ret,
            length: summary.length as u64,
            terminated: summary.terminated,
            truncated: summary.truncated,
            diverged: summary.diverged,
            active_pick: summary.active_pick,
        };
        self.sink.write(end_ns, &msg);
        if non_finite > 0 || !summary.ret.is_finite() {
            let text = format!(
                "episode {episode}: non-finite values in {non_finite} step(s){}; written as they are (NaN), transforms skipped",
                if summary.ret.is_finite() { "" } else { " and in the return" }
            );
            self.log(LogLevel::Warning, &text)?;
        }
        self.open = None;
        self.cursor_ns = next;
        self.episodes += 1;
        self.episodes_with_steps += u64::from(logged);
        if self.passed_thresholds()? > 0 {
            let cap = self.cfg.max_bytes.unwrap_or(0);
            let text = format!(
                "the log passed {:.2} MiB of its {:.2} MiB cap: steps of every {}-th episode from episode {} on (summaries of all)",
                threshold(cap, self.passed - 1) as f64 / 1048576.0,
                cap as f64 / 1048576.0,
                self.effective_log_every(),
                episode + 1
            );
            self.log(LogLevel::Info, &text)?;
        }
        Ok(())
    }

    /// Logs a policy update on `/train/iteration`, stamped with the latest time so far.
    pub fn log_iteration(&mut self, it: &IterationSummary) -> Result<(), LogError> {
        let msg = messages::Iteration {
            iteration: it.iteration,
            rollouts: it.rollouts,
            eval_return: it.eval_return,
            grad_norm: it.grad_norm,
            bq_variance: it.bq_variance,
        };
        self.sink.write(self.sink.last_ns(), &msg);
        Ok(())
    }

    /// Writes `message` on `/log` (name `offbpg`), stamped with the latest time so far.
    pub fn log(&mut self, level: LogLevel, message: &str) -> Result<(), LogError> {
        let ns = self.sink.last_ns();
        let msg = foxglove::messages::Log {
            timestamp: Some(messages::timestamp(ns)),
            level: level as i32,
            message: message.to_string(),
            name: "offbpg".to_string(),
            file: String::new(),
            line: 0,
        };
        self.sink.write(ns, &msg);
        Ok(())
    }

    /// Shorthand for [`Self::log`] at [`LogLevel::Warning`].
    pub fn warn(&mut self, message: &str) -> Result<(), LogError> {
        self.log(LogLevel::Warning, message)
    }

    /// Writes an extra MCAP metadata record (the `config` record is written by [`Self::create`]).
    pub fn write_metadata(
        &mut self,
        name: &str,
        map: &BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        self.sink.write_metadata(name, map)
    }

    /// Writes the summary section, indexes and footer, flushes and syncs the file and renames it
    /// from `<path>.partial` to `<path>`. Call at an episode boundary; an episode still open is
    /// left without its summary and reported on `/log`. On error the partial file is removed.
    pub fn finish(mut self) -> Result<McapLogStats, LogError> {
        if let Some(mut o) = self.open.take() {
            self.close_packed(&mut o);
            let text = format!(
                "episode {} was not ended: the log stops after its step {}",
                o.episode, o.steps
            );
            self.log(LogLevel::Warning, &text)?;
        }
        let path = self.sink.path().to_path_buf();
        let s = self.sink.finish()?;
        Ok(McapLogStats {
            path,
            bytes: s.bytes,
            messages: s.messages,
            episodes: self.episodes,
            episodes_with_steps: self.episodes_with_steps,
            time_range_ns: s.time_range_ns,
        })
    }
}

impl std::fmt::Debug for McapLogger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapLogger")
            .field("path", &self.sink.path())
            .field("open_episode", &self.open_episode())
            .field("now_ns", &self.sink.last_ns())
            .finish_non_exhaustive()
    }
}
