//! The life of a run folder: lock it, start or resume, checkpoint after every update, and end
//! consistently whatever stops the run. `train` runs one folder with [`train_folder`];
//! `compare` runs many checkpointed runs with [`resume_or_start`] and [`run_to_end`].
//!
//! - The folder is locked for the whole run ([`crate::run_lock`]); a second process is refused.
//! - After every update the episode log is synced and `checkpoint.json` rewritten atomically,
//!   recording the log's valid length ([`crate::durable`]), at most once per
//!   [`CHECKPOINT_INTERVAL`] after the first. A run killed at any moment resumes from that
//!   checkpoint; the resumed run first closes the log there, then continues it in the same
//!   `episodes.mcap` (one log per run, as if it had never stopped).
//! - SIGINT, SIGTERM and SIGHUP stop at the next episode boundary ([`signals`]).
//! - `--force` on a folder with results builds the new run beside it and swaps it in after the
//!   first update (or at the end, if that comes first).
//! - On an error the last checkpoint and the log up to it are kept, the log is closed at that
//!   checkpoint, and no temporary file remains.
//!
//! What the user sees goes through a [`Reporter`]: the library never prints.

pub mod signals;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use crate::checkpoint::{Checkpoint, LogMark, ModelStamp};
use crate::checkpoint_check;
use crate::config::TrainConfig;
use crate::durable;
use crate::error::TrainError;
use crate::log_observer::LogObserver;
use crate::run_dir::{self, CHECKPOINT, CONFIG, CURVE, EPISODES, SUMMARY};
use crate::run_lock::RunLock;
use crate::sim_task::SimTask;
use crate::task::{Episode, Task};
use crate::trainer::{EpisodeInfo, IterationReport, Observer, RunEnd, Summary, Trainer};

/// Least time between two checkpoints after the first update. A checkpoint syncs the log and
/// writes `checkpoint.json` durably (two `fsync`s, tens of milliseconds on a slow disk), so
/// doing it after every update would dominate short updates; a killed run loses at most this
/// much work, which a resume redoes identically.
pub const CHECKPOINT_INTERVAL: Duration = Duration::from_secs(1);

/// Warnings reported one by one before the rest go only to the log's `/log` topic.
pub const MAX_REPORTED_WARNINGS: usize = 20;

/// What the user is told while a run goes on (the binary draws and prints it).
pub trait Reporter {
    /// The run starts with `done` of `budget` rollouts behind it.
    fn start(&mut self, budget: u64, done: u64);
    /// An update finished: learning rollouts so far and a short status.
    fn progress(&mut self, rollouts: u64, status: &str);
    /// Something to warn about (a diverged episode, a missing log, ...).
    fn warning(&mut self, line: &str);
    /// A line of results.
    fn result(&mut self, line: &str);
    /// The run's progress is over (before the end-of-run lines).
    fn finish(&mut self);
}

/// How a `train` run starts.
#[derive(Debug, Clone)]
pub enum Start {
    /// A new run of `config` in `dir`; with `force`, results already in `dir` are replaced
    /// once the new run has checkpointed.
    New {
        config: Box<TrainConfig>,
        dir: PathBuf,
        force: bool,
    },
    /// Continue the run in `dir` on `threads` (default: the run's own count).
    Resume {
        dir: PathBuf,
        threads: Option<usize>,
    },
}

/// How a `train` run ended.
#[derive(Debug, Clone)]
pub struct Ended {
    pub end: RunEnd,
    pub summary: Summary,
    /// The folder holding the results.
    pub dir: PathBuf,
    /// The finished episode log.
    pub log: episode_log::McapLogStats,
    /// The last evaluation's return, None if there was none, and whether it diverged.
    pub final_eval: Option<(f64, bool)>,
    /// Evaluations in the curve (every one failed when `summary.failed_evaluations` equals it).
    pub evaluations: usize,
    /// The model the run trained on, for messages.
    pub model_label: String,
}

/// Run (or resume) the `train` run of `start`, with its log also served live on `live`.
/// `Ok(None)`: a resumed run that had already finished (nothing done).
pub fn train_folder(
    start: Start,
    live: Option<episode_log::LiveOptions>,
    stop: &AtomicBool,
    rep: &mut dyn Reporter,
) -> Result<Option<Ended>, TrainError> {
    // The lock comes first: nothing below may read a folder another process is writing.
    let (dir, _lock, config, ckpt, write_dir, threads, resuming) = match start {
        Start::Resume { dir, threads } => {
            if let Some(t) = threads {
                crate::bounds::check_threads(t)?;
            }
            let lock = RunLock::acquire(&dir)?;
            let Some((config, ckpt)) = read_resumable(&dir, rep)? else {
                return Ok(None);
            };
            let threads = threads.unwrap_or_else(default_threads);
            (dir.clone(), lock, config, ckpt, dir, threads, true)
        }
        Start::New { config, dir, force } => {
            let lock = RunLock::acquire(&dir)?;
            let has_results = dir.is_dir()
                && std::fs::read_dir(&dir)
                    .map_err(|e| TrainError::io("cannot read folder", &dir, e))?
                    .next()
                    .is_some();
            if has_results && !force {
                return Err(TrainError::OutputExists { path: dir });
            }
            let write_dir = if has_results {
                durable::staging_dir(&dir)?
            } else {
                dir.clone()
            };
            let threads = config.run.threads;
            (dir, lock, *config, None, write_dir, threads, false)
        }
    };
    let model = stamp(&config)?;
    // Load the model before creating anything: a bad --model must leave no output behind.
    let task = SimTask::from_settings(&config.task)?;
    for line in task.arm_report() {
        rep.result(&line);
    }
    let reference = task.reference_scores()?;
    if let Some(s) = &reference {
        rep.result(&format!(
            "reference controller {:.3}, doing nothing {:.3} (mean over starts 0..{}): derived threshold {:.3}; targets: {} of {} joint-angle draws rejected (in collision or below the floor)",
            s.reference_return, s.zero_return, s.starts, s.threshold, s.rejected_draws, s.target_draws
        ));
    }
    let mut previous = None;
    // A new run that fails before its first checkpoint has nothing to resume: what it created
    // goes (the folder, or the files it wrote into an empty one).
    let fresh = ckpt.is_none() && !write_dir.join(CHECKPOINT).exists();
    let created = !write_dir.exists();
    let mut trainer = match ckpt {
        Some(c) => {
            let t = Trainer::from_checkpoint(c.clone(), &task, threads)?;
            // Everything is checked: close the log where the checkpoint left it, and set it
            // aside for the new log to continue.
            let c = durable::recover_log(&dir, &c)?;
            previous = durable::set_aside(&dir, &c)?;
            if previous.is_none() && c.state.rollouts > 0 {
                rep.warning(&format!(
                    "{} is missing: the log of the resumed run starts at rollout {}",
                    dir.join(EPISODES).display(),
                    c.state.rollouts
                ));
            }
            t
        }
        None => {
            let mut config = config.clone();
            config.run.threads = threads;
            let t = Trainer::new(config.clone(), &task)?;
            durable::remove_stale_staging(&dir)?;
            std::fs::create_dir_all(&write_dir)
                .map_err(|e| TrainError::io("cannot create folder", &write_dir, e))?;
            if resuming {
                durable::remove_leftovers(&write_dir)?;
            }
            run_dir::write_json(&write_dir.join(CONFIG), &config)?;
            t
        }
    };
    trainer.set_reference(reference);
    let swap = (write_dir != dir).then(|| (write_dir.clone(), dir.clone()));
    let outcome = train_in(
        &mut trainer,
        &task,
        rep,
        stop,
        write_dir,
        swap.clone(),
        previous,
        model,
        live,
    );
    match outcome {
        Ok((end, log)) => {
            let curve = &trainer.state().curve;
            Ok(Some(Ended {
                end,
                summary: trainer.summary(),
                dir,
                log,
                final_eval: curve.last().map(|p| (p.eval_return, p.eval_diverged > 0)),
                evaluations: curve.len(),
                model_label: task.model_label(),
            }))
        }
        Err(e) => {
            // A --force run that never swapped in leaves the old result as it was.
            if let Some((staged, _)) = &swap {
                if staged.exists() {
                    let _ = std::fs::remove_dir_all(staged);
                }
            } else if fresh && !resuming && !dir.join(CHECKPOINT).exists() {
                if created {
                    let _ = std::fs::remove_dir_all(&dir);
                } else {
                    for f in [CONFIG, EPISODES] {
                        let _ = std::fs::remove_file(dir.join(f));
                    }
                    let _ = durable::remove_leftovers(&dir);
                }
            }
            Err(e)
        }
    }
}

/// All cores (results do not depend on it).
pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// The run in `dir` to resume: its configuration and checkpoint, every part checked before
/// anything is written. `Ok(None)`: the run has already finished (reported).
fn read_resumable(
    dir: &Path,
    rep: &mut dyn Reporter,
) -> Result<Option<(TrainConfig, Option<Checkpoint>)>, TrainError> {
    if !dir.is_dir() {
        return Err(TrainError::NotARun {
            path: dir.to_path_buf(),
            reason: "no such run folder".into(),
        });
    }
    let config: TrainConfig = run_dir::read_json(&dir.join(CONFIG), "training config")?;
    config.validate().map_err(|e| TrainError::Corrupt {
        path: dir.join(CONFIG),
        what: "training config",
        reason: e.to_string(),
    })?;
    if !dir.join(CHECKPOINT).exists() {
        // Killed before its first checkpoint: nothing was trained, start from the config.
        if dir.join(EPISODES).exists() {
            return Err(TrainError::NotARun {
                path: dir.to_path_buf(),
                reason: format!(
                    "{CHECKPOINT} is missing but {EPISODES} exists: the folder is not a run this \
                     program wrote"
                ),
            });
        }
        return Ok(Some((config, None)));
    }
    let ckpt = read_checkpoint(dir, &config)?;
    if ckpt.state.finished {
        rep.result(&format!(
            "{} has already finished; nothing to resume",
            dir.display()
        ));
        return Ok(None);
    }
    check_log(dir, &ckpt)?;
    Ok(Some((config, Some(ckpt))))
}

/// The checkpoint of the run in `dir` whose `config.json` holds `config`: it must be of this
/// run and written on the model the configuration names, as it is now.
fn read_checkpoint(dir: &Path, config: &TrainConfig) -> Result<Checkpoint, TrainError> {
    let path = dir.join(CHECKPOINT);
    let ckpt: Checkpoint = run_dir::read_json(&path, "checkpoint")?;
    checkpoint_check::belongs_to(&ckpt, config, &path)?;
    checkpoint_check::check_model(&ckpt, config).map_err(|reason| TrainError::Corrupt {
        path: path.clone(),
        what: "checkpoint of this run",
        reason,
    })?;
    Ok(ckpt)
}

/// The checkpoint of the finished (or stopped) run in `dir` and its task, checked as
/// `--resume` checks them: `config.json`, the checkpoint's fit to it, the model's hash, and
/// every length and counter against the task ([`checkpoint_check::validate`]). Only reads.
pub fn read_checked(dir: &Path) -> Result<(Checkpoint, SimTask), TrainError> {
    if !dir.is_dir() {
        return Err(TrainError::io(
            "read run folder",
            dir,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder"),
        ));
    }
    let config: TrainConfig = run_dir::read_json(&dir.join(CONFIG), "training config")?;
    config.validate().map_err(|e| TrainError::Corrupt {
        path: dir.join(CONFIG),
        what: "training config",
        reason: e.to_string(),
    })?;
    let ckpt = read_checkpoint(dir, &config)?;
    let task = SimTask::load(
        &config.task.env,
        config.task.model.as_deref(),
        &config.task.features,
        config.task.reward_timing,
        &config.task.tip_site,
    )?;
    checkpoint_check::validate(&ckpt, &task).map_err(|reason| TrainError::Corrupt {
        path: dir.join(CHECKPOINT),
        what: "checkpoint of this run",
        reason,
    })?;
    Ok((ckpt, task))
}

/// Check, before anything is written, that the log the checkpoint of a run in `dir` continues
/// is there as the checkpoint's mark describes it and is this run's own
/// ([`crate::log_identity`]). A log that is missing altogether is not an error: the resumed
/// run starts a new one from the checkpoint (with a warning), as it does when a finished
/// `episodes.mcap` was deleted; the checkpoint, not the log, is the run's state.
fn check_log(dir: &Path, ckpt: &Checkpoint) -> Result<(), TrainError> {
    let Some(mark) = &ckpt.log else {
        return Ok(());
    };
    if !durable::is_segment_name(&mark.segment) {
        // recover_log refuses it by name.
        return Ok(());
    }
    let whole = dir.join(&mark.segment);
    let partial = episode_log::partial_path(&whole).unwrap_or_else(|| whole.clone());
    let file = match (mark.bytes, partial.is_file(), whole.is_file()) {
        (_, false, false) => return Ok(()),
        (None, true, false) => {
            return Err(TrainError::Corrupt {
                path: dir.join(CHECKPOINT),
                what: "checkpoint of this run",
                reason: format!(
                    "its log mark says {} was finished (bytes null), but only the unfinished {} is there",
                    mark.segment,
                    partial.display()
                ),
            })
        }
        (Some(_), true, _) => partial,
        _ => whole,
    };
    crate::log_identity::check_log_is_own(&file, ckpt).map_err(|reason| TrainError::Corrupt {
        path: file,
        what: "episode log of this run",
        reason,
    })
}

fn stamp(config: &TrainConfig) -> Result<Option<ModelStamp>, TrainError> {
    config
        .task
        .model
        .as_deref()
        .map(|m| ModelStamp::of_file(m).map_err(|e| TrainError::io("cannot read --model", m, e)))
        .transpose()
}

/// Episode log, progress and periodic checkpoints.
struct Progress<'a> {
    rep: &'a mut dyn Reporter,
    log: &'a mut LogObserver,
    /// Where the run's files are written (a staging folder until a `--force` run swaps in).
    dir: PathBuf,
    /// The `--force` swap still to do: (staging folder, final folder).
    swap: Option<(PathBuf, PathBuf)>,
    model: Option<ModelStamp>,
    /// The earlier log a resumed run continues, removed by the first checkpoint.
    previous: bool,
    /// The last checkpoint written to disk.
    last: Option<Checkpoint>,
    warnings: usize,
    saved_at: Instant,
    /// The iteration the run (or this resumed part of it) started at.
    first_iteration: usize,
}

impl Progress<'_> {
    /// Sync the log and write `ckpt` with the log's mark.
    fn save(&mut self, mut ckpt: Checkpoint) -> Result<(), TrainError> {
        let bytes = self.log.sync_point()?;
        ckpt.state.log_clock_ns = self.log.now_ns();
        ckpt.log = Some(LogMark {
            segment: EPISODES.into(),
            bytes: Some(bytes),
        });
        ckpt.model = self.model.clone();
        run_dir::write_json(&self.dir.join(CHECKPOINT), &ckpt)?;
        if std::mem::take(&mut self.previous) {
            durable::drop_previous(&self.dir)?;
        }
        self.last = Some(ckpt);
        self.saved_at = Instant::now();
        Ok(())
    }

    /// Put a staged `--force` run in place of the old result.
    fn swap_in(&mut self) -> Result<(), TrainError> {
        if let Some((staged, dir)) = self.swap.take() {
            durable::swap_in(&staged, &dir)?;
            self.log.relocate(&dir);
            self.dir = dir;
        }
        Ok(())
    }
}

impl Observer for Progress<'_> {
    fn episode(&mut self, info: &EpisodeInfo, ep: &Episode) -> Result<(), TrainError> {
        self.log.episode(info, ep)
    }

    fn iteration(&mut self, r: &IterationReport) -> Result<(), TrainError> {
        let mut msg = String::new();
        if let Some(e) = r.eval_return {
            msg.push_str(&format!("eval {e:.2}"));
        }
        if let Some(j) = r.bq_return {
            msg.push_str(&format!("  BQ return {j:.2}"));
        }
        if let Some(v) = r.bq_variance {
            msg.push_str(&format!("  BQ var {v:.3e}"));
        }
        self.rep.progress(r.rollouts as u64, &msg);
        self.log.iteration(r)
    }

    fn warning(&mut self, t: u64, message: &str) {
        self.log.warning(t, message);
        self.warnings += 1;
        match self.warnings {
            n if n <= MAX_REPORTED_WARNINGS => self.rep.warning(message),
            n if n == MAX_REPORTED_WARNINGS + 1 => self.rep.warning(&format!(
                "more than {MAX_REPORTED_WARNINGS} warnings; the rest are only in the log's /log topic"
            )),
            _ => {}
        }
    }

    fn checkpoint(&mut self, make: &dyn Fn() -> Checkpoint) -> Result<(), TrainError> {
        self.log.end_chunk()?;
        // The first update is always checkpointed (a --force run swaps in then); later ones
        // when CHECKPOINT_INTERVAL has passed.
        let due = self.swap.is_some()
            || self.saved_at.elapsed() >= CHECKPOINT_INTERVAL
            || self
                .last
                .as_ref()
                .is_some_and(|c| c.state.iteration == self.first_iteration);
        if due {
            self.save(make())?;
            self.swap_in()?;
        }
        Ok(())
    }
}

/// Run the trainer with its log in `dir`, checkpointing after every update, and write the final
/// files. On error, the log is closed at the last checkpoint.
#[allow(clippy::too_many_arguments)]
fn train_in(
    trainer: &mut Trainer<'_>,
    task: &SimTask,
    rep: &mut dyn Reporter,
    stop: &AtomicBool,
    dir: PathBuf,
    swap: Option<(PathBuf, PathBuf)>,
    previous: Option<(Checkpoint, PathBuf, bool)>,
    model: Option<ModelStamp>,
    live: Option<episode_log::LiveOptions>,
) -> Result<(RunEnd, episode_log::McapLogStats), TrainError> {
    let config = trainer.config().clone();
    let start_ns = trainer.state().log_clock_ns;
    let path = dir.join(EPISODES);
    let (mut log, last) = match &previous {
        Some((ckpt, prev, whole)) => {
            match LogObserver::resume(
                &path,
                &config,
                &task.log_metadata(),
                task.scene(!config.run.log_primitives_only),
                task.dt(),
                start_ns,
                prev,
                *whole,
            ) {
                Ok(log) => (log, Some(ckpt.clone())),
                Err(e) => {
                    // Leave the folder as the checkpoint on disk describes it.
                    if let Err(r) = durable::recover_log(&dir, ckpt) {
                        rep.warning(&r.to_string());
                    }
                    return Err(e);
                }
            }
        }
        None => (
            LogObserver::create(
                &path,
                &config,
                model.as_ref(),
                &task.log_metadata(),
                task.scene(!config.run.log_primitives_only),
                task.dt(),
                start_ns,
            )?,
            None,
        ),
    };
    let server = match live {
        Some(opts) => {
            let server = log.serve_live(opts)?;
            rep.result(&format!(
                "live: serving ws://{} (Foxglove or Lichtblick: Open connection)",
                server.addr()
            ));
            Some(server)
        }
        None => None,
    };
    rep.start(config.run.budget as u64, trainer.state().rollouts as u64);
    let mut obs = Progress {
        rep: &mut *rep,
        log: &mut log,
        dir,
        swap,
        model,
        previous: previous.is_some(),
        last,
        warnings: 0,
        saved_at: Instant::now(),
        first_iteration: trainer.state().iteration,
    };
    // The first checkpoint: a run killed from here on can be resumed. A resumed run already
    // has one, naming the log it continues, until its first update.
    let first = if obs.previous {
        Ok(())
    } else {
        obs.save(trainer.checkpoint())
    };
    let result = first
        .and_then(|()| trainer.run(&mut obs, stop))
        .and_then(|end| {
            // A resumed run stopped before its first update: checkpoint the continued log before
            // finishing it, so that the earlier log can go.
            if obs.previous {
                obs.save(trainer.checkpoint())?;
            }
            Ok(end)
        });
    let (dir, swap, last, warnings) = (obs.dir, obs.swap, obs.last, obs.warnings);
    rep.finish();
    if let Some(server) = server {
        let live = server.stop();
        let mut line = format!(
            "live: {} messages handed to the server, {} dropped (the server fell behind)",
            live.relayed, live.dropped
        );
        if live.refused > 0 {
            line.push_str(&format!(
                "; {} clients beyond --live-max-clients received nothing",
                live.refused
            ));
        }
        if live.dropped > 0 {
            rep.warning(&line);
        } else {
            rep.result(&line);
        }
    }
    if warnings > MAX_REPORTED_WARNINGS {
        rep.warning(&format!(
            "{warnings} warnings in all (see the log's /log topic)"
        ));
    }
    let end = match result {
        Ok(end) => end,
        Err(e) => {
            // Keep the last checkpoint and close the log where it says.
            drop(log);
            if let Some(c) = &last {
                if let Err(r) = durable::recover_log(&dir, c) {
                    rep.warning(&format!("{r} (`--resume` closes the log instead)"));
                }
            }
            return Err(e);
        }
    };
    trainer.set_log_clock(log.now_ns());
    let stats = match log.finish() {
        Ok(s) => s,
        Err(e) => {
            if let Some(c) = &last {
                let _ = durable::recover_log(&dir, c);
            }
            return Err(e);
        }
    };
    let mut ckpt = trainer.checkpoint();
    ckpt.log = Some(LogMark {
        segment: EPISODES.into(),
        bytes: None,
    });
    ckpt.model = last.and_then(|c| c.model);
    run_dir::write_json(&dir.join(CHECKPOINT), &ckpt)?;
    run_dir::write_atomic(
        &dir.join(CURVE),
        run_dir::curve_csv(&trainer.state().curve).as_bytes(),
    )?;
    run_dir::write_json(&dir.join(SUMMARY), &trainer.summary())?;
    if let Some((staged, dir)) = swap {
        durable::swap_in(&staged, &dir)?;
    }
    Ok((end, stats))
}

/// One of many runs kept in a checkpoint file of its own (`compare`'s runs): the trainer of
/// `config` on one thread, continued from the checkpoint at `path` if there is one (it must be
/// of this run), fresh otherwise.
pub fn resume_or_start<'t>(
    config: &TrainConfig,
    task: &'t dyn Task,
    path: &Path,
) -> Result<Trainer<'t>, TrainError> {
    let mut config = config.clone();
    config.run.threads = 1;
    if path.exists() {
        let ckpt: Checkpoint = run_dir::read_json(path, "checkpoint")?;
        checkpoint_check::belongs_to(&ckpt, &config, path)?;
        Trainer::from_checkpoint(ckpt, task, 1)
    } else {
        Trainer::new(config, task)
    }
}

/// Run `trainer` (no log) until it finishes, or until `stop`, when its checkpoint is written to
/// `path`. `Ok(true)`: finished; the caller saves the result, then [`drop_checkpoint`].
pub fn run_to_end(
    trainer: &mut Trainer<'_>,
    path: &Path,
    stop: &AtomicBool,
) -> Result<bool, TrainError> {
    match trainer.run(&mut crate::trainer::NoObserver, stop)? {
        RunEnd::Interrupted => {
            run_dir::write_json(path, &trainer.checkpoint())?;
            Ok(false)
        }
        RunEnd::Finished => Ok(true),
    }
}

/// Remove the checkpoint of a finished run whose result is saved.
pub fn drop_checkpoint(path: &Path) -> Result<(), TrainError> {
    if path.exists() {
        std::fs::remove_file(path).map_err(|e| TrainError::io("remove", path, e))?;
    }
    Ok(())
}
