//! The [`Observer`] that writes a run's episodes to MCAP through the `episode_log` crate: every
//! episode's summary, the steps and body poses of every K-th, every iteration, and warnings
//! (diverged episodes) on `/log`. The resolved configuration is the `config` metadata record.

use std::collections::BTreeMap;
use std::path::Path;

use crate::checkpoint::ModelStamp;
use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::log_identity::{CONFIG_JSON_KEY, MODEL_HASH_KEY};
use episode_log::{
    EpisodeSummary, IterationSummary, LogError, McapLogConfig, McapLogStats, McapLogger, Scene,
    StepRecord,
};

use crate::task::Episode;
use crate::trainer::{EpisodeInfo, IterationReport, Observer};

/// An MCAP episode log being written.
pub struct LogObserver {
    logger: McapLogger,
    scene: Scene,
    path: std::path::PathBuf,
    bodies: usize,
    joints: usize,
}

fn log_err(path: &Path, source: LogError) -> TrainError {
    TrainError::Log {
        path: path.to_path_buf(),
        source,
    }
}

/// A setting added after logs were first written, at its default (the reach task's
/// `arm_joints` and `keyframe` unset, `compat` off; `log_primitives_only` off): left out of the
/// log's config record, so that the log of a run configured before they existed stays
/// byte-identical when it is resumed.
fn unset_new_setting(key: &str, v: &serde_json::Value) -> bool {
    match key {
        "arm_joints" | "keyframe" => v.is_null(),
        "compat" | "log_primitives_only" => *v == serde_json::Value::Bool(false),
        _ => false,
    }
}

/// The log's settings for `config`: the resolved configuration as the `config` metadata record,
/// without `threads` (results do not depend on it, and the log is the same for any count).
fn log_config(
    path: &Path,
    config: &TrainConfig,
    model: Option<&ModelStamp>,
    extra: &[(String, String)],
    dt: f64,
    start_ns: u64,
) -> Result<McapLogConfig, TrainError> {
    let mut cfg = McapLogConfig::new((dt * 1e9).round().max(1.0) as u64);
    cfg.log_every = config.run.log_every as u64;
    cfg.max_bytes = config.run.log_max_mib.map(|m| m.saturating_mul(1 << 20));
    cfg.step_every = config.run.log_step_every as u64;
    cfg.keep_observations = config.run.log_observations;
    cfg.joints_every = Some(config.run.log_joints_every as u64);
    cfg.start_time_ns = start_ns;
    // Every leaf by name (the flat form Foxglove's metadata panel shows), and the whole
    // configuration as JSON.
    let mut meta = BTreeMap::new();
    for (k, v) in config.leaves() {
        if k == "threads" || unset_new_setting(&k, &v) {
            continue;
        }
        let s = match v {
            serde_json::Value::String(s) => s,
            other => other.to_string(),
        };
        meta.insert(k, s);
    }
    let mut json = serde_json::to_value(config).map_err(|source| TrainError::Json {
        path: path.to_path_buf(),
        what: "configuration",
        source,
    })?;
    if let Some(run) = json.get_mut("run").and_then(|r| r.as_object_mut()) {
        run.remove("threads");
        run.retain(|k, v| !unset_new_setting(k, v));
    }
    if let Some(task) = json.get_mut("task").and_then(|t| t.as_object_mut()) {
        task.retain(|k, v| !unset_new_setting(k, v));
    }
    meta.insert(CONFIG_JSON_KEY.into(), json.to_string());
    // The model's hash: with the configuration, the run's identity (see crate::log_identity).
    if let Some(m) = model {
        meta.insert(MODEL_HASH_KEY.into(), m.fnv1a64.clone());
    }
    // What the task adds about itself (a user's arm: its actuators, holds and rewrites).
    for (k, v) in extra {
        meta.insert(k.clone(), v.clone());
    }
    cfg.metadata = meta;
    Ok(cfg)
}

impl LogObserver {
    /// Create the log at `path` (written as `<path>.partial` until [`LogObserver::finish`]);
    /// `start_ns` continues the clock of a resumed run. `model`: the stamp of a `--model`,
    /// recorded in the `config` record.
    pub fn create(
        path: &Path,
        config: &TrainConfig,
        model: Option<&ModelStamp>,
        extra: &[(String, String)],
        scene: Scene,
        dt: f64,
        start_ns: u64,
    ) -> Result<Self, TrainError> {
        let cfg = log_config(path, config, model, extra, dt, start_ns)?;
        let logger = McapLogger::create(path, cfg).map_err(|e| log_err(path, e))?;
        Ok(Self::with(logger, scene, path))
    }

    /// Continue the log `prev` of the run being resumed in a new log at `path` (see
    /// [`McapLogger::resume`]): the new file starts with everything `prev` holds, and
    /// `start_ns` is where the checkpoint's clock stood.
    pub fn resume(
        path: &Path,
        config: &TrainConfig,
        extra: &[(String, String)],
        scene: Scene,
        dt: f64,
        start_ns: u64,
        prev: &Path,
        end_last_chunk: bool,
    ) -> Result<Self, TrainError> {
        // The `config` record of `prev` (checked to be this run's) replaces this one.
        let cfg = log_config(path, config, None, extra, dt, start_ns)?;
        let logger =
            McapLogger::resume(path, cfg, prev, end_last_chunk).map_err(|e| log_err(prev, e))?;
        Ok(Self::with(logger, scene, path))
    }

    fn with(logger: McapLogger, scene: Scene, path: &Path) -> Self {
        let bodies = scene.bodies.len();
        let joints = scene.joints.len();
        LogObserver {
            logger,
            scene,
            path: path.to_path_buf(),
            bodies,
            joints,
        }
    }

    /// Serves the log's topics live on `addr` while training (see `episode_log::live`).
    pub fn serve_live(
        &self,
        opts: episode_log::LiveOptions,
    ) -> Result<episode_log::LiveServer, TrainError> {
        self.logger
            .serve_live(opts)
            .map_err(|e| log_err(&self.path, e))
    }

    /// Where the next episode would start (ns): a resumed run continues its log from there.
    pub fn now_ns(&self) -> u64 {
        self.logger.next_episode_ns()
    }

    /// End the current MCAP chunk (done after every update, so that chunking is deterministic).
    pub fn end_chunk(&mut self) -> Result<(), TrainError> {
        let path = self.path.clone();
        self.logger.end_chunk().map_err(|e| log_err(&path, e))
    }

    /// End the current chunk and sync the file; returns the length of its valid prefix (see
    /// [`McapLogger::sync_point`]).
    pub fn sync_point(&mut self) -> Result<u64, TrainError> {
        let path = self.path.clone();
        self.logger.sync_point().map_err(|e| log_err(&path, e))
    }

    /// The `.partial` file being written.
    pub fn partial_path(&self) -> &Path {
        self.logger.partial_path()
    }

    /// The log's folder was renamed to `dir`.
    pub fn relocate(&mut self, dir: &Path) {
        self.logger.relocate(dir);
        if let Some(name) = self.path.file_name() {
            self.path = dir.join(name);
        }
    }

    /// Write summary, indexes and footer and move the file into place.
    pub fn finish(self) -> Result<McapLogStats, TrainError> {
        let path = self.path.clone();
        self.logger.finish().map_err(|e| log_err(&path, e))
    }
}

impl Observer for LogObserver {
    fn episode(&mut self, info: &EpisodeInfo, ep: &Episode) -> Result<(), TrainError> {
        let path = self.path.clone();
        let trace = ep
            .trace
            .as_ref()
            .filter(|t| t.reset_poses.len() == self.bodies);
        let logged = self
            .logger
            .begin_episode(
                info.episode,
                &self.scene,
                trace.map(|t| t.reset_poses.as_slice()),
            )
            .map_err(|e| log_err(&path, e))?;
        if logged {
            if let Some(t) = trace {
                let a = t.actions.len() / ep.length.max(1);
                let nj = self.joints;
                let has_joints = nj > 0
                    && [&t.joint_positions, &t.joint_velocities, &t.joint_efforts]
                        .iter()
                        .all(|v| v.len() == ep.length * nj);
                let row = |s: usize| {
                    if has_joints {
                        s * nj..(s + 1) * nj
                    } else {
                        0..0
                    }
                };
                for s in 0..ep.length {
                    let poses = &t.poses[s * self.bodies..(s + 1) * self.bodies];
                    self.logger
                        .step(&StepRecord {
                            t: s,
                            observation: &t.observations[s * t.obs_dim..(s + 1) * t.obs_dim],
                            action: &t.actions[s * a..(s + 1) * a],
                            reward: t.rewards[s],
                            poses,
                            joint_positions: &t.joint_positions[row(s)],
                            joint_velocities: &t.joint_velocities[row(s)],
                            joint_efforts: &t.joint_efforts[row(s)],
                        })
                        .map_err(|e| log_err(&path, e))?;
                }
            }
        }
        self.logger
            .end_episode(&EpisodeSummary {
                episode: info.episode,
                iteration: info.iteration as u64,
                ret: ep.ret,
                length: ep.length,
                terminated: ep.terminated,
                truncated: ep.truncated,
                diverged: ep.diverged,
                active_pick: info.active,
            })
            .map_err(|e| log_err(&path, e))
    }

    fn iteration(&mut self, r: &IterationReport) -> Result<(), TrainError> {
        let path = self.path.clone();
        self.logger
            .log_iteration(&IterationSummary {
                iteration: r.iteration as u64,
                rollouts: r.rollouts as u64,
                eval_return: r.eval_return,
                grad_norm: r.gradient_norm,
                bq_variance: r.bq_variance,
            })
            .map_err(|e| log_err(&path, e))
    }

    fn warning(&mut self, _time_ns: u64, message: &str) {
        // A warning that cannot be written is not worth failing the run for; the run's summary
        // still counts diverged episodes.
        let _ = self.logger.warn(message);
    }
}
