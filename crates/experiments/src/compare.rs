//! `compare`: many (method, seed) runs of one task, in parallel, optionally split into shards
//! that run anywhere (a Slurm job array) and are merged afterwards, and their aggregation into
//! `compare.csv` (one row per run), `curves.csv`, `compare.md` and `stats.json` (robust
//! statistics with bootstrap CIs, [`crate::compare_stats`]), `learning_curves.svg`,
//! `profile.svg` and `profile.csv` ([`crate::compare_plot`]).
//!
//! A comparison is defined by its [`CompareSpec`]: the task, every run's [`TrainConfig`] in a
//! fixed order (methods × seeds), and the settings of the statistics and plots. A folder holds
//! the runs of one [`Shard`] of it (`config.json` = spec + shard; the whole comparison is shard
//! 0/1): run `i` belongs to shard `K/N` when `i mod N = K`. Every finished run is saved as
//! `runs/<method>-seed<seed>.json` the moment it ends; a run stopped by SIGINT/SIGTERM saves
//! the trainer's checkpoint as `runs/<method>-seed<seed>.checkpoint.json`, and `--resume`
//! continues it bit-identically (finished runs are read back, not rerun). A run killed without
//! warning (SIGKILL, node failure) has no checkpoint and simply starts again, with the same
//! result since every run is deterministic.
//!
//! Each run is single-threaded, so results do not depend on the thread count, and the
//! outputs are a function of the spec and the runs only: merging the part folders of all
//! shards gives byte-identical files to one process running everything.

use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use serde::{Deserialize, Serialize};

use crate::error::ExperimentError;
use train::config::{Method, TrainConfig};
use train::run_dir;
use train::task::Task;
use train::trainer::{CurvePoint, Summary};

pub use crate::compare_plot::{curves, curves_svg, profile_csv, profile_svg, PlotSettings};
pub use crate::compare_stats::{compare_md, stats_report, StatsReport};

/// `format` of a comparison's `config.json`.
pub const FORMAT: &str = "offbpg-compare";
/// Version of that format.
pub const VERSION: u32 = 1;

/// Result files written by a whole comparison or a merge.
pub const OUTPUTS: [&str; 8] = [
    "compare.csv",
    "seeds.json",
    "compare.md",
    "stats.json",
    "learning_curves.svg",
    "profile.svg",
    "profile.csv",
    "curves.csv",
];

/// Folder of the per-run files inside a comparison folder.
pub const RUNS: &str = "runs";

/// Shard `index` of `count`: the runs `i` with `i mod count = index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// The whole comparison (0/1).
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Whether run `i` (in spec order) belongs to this shard.
    pub fn holds(&self, i: usize) -> bool {
        i % self.count == self.index
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = ExperimentError;
    /// `K/N` with 0 ≤ K < N.
    fn from_str(s: &str) -> Result<Self, ExperimentError> {
        let bad = |reason: &str| ExperimentError::invalid("--shard", s, reason);
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| bad("expected K/N, e.g. 0/4"))?;
        let index: usize = k
            .trim()
            .parse()
            .map_err(|_| bad("K is not a whole number"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| bad("N is not a whole number"))?;
        if count == 0 {
            return Err(bad("N must be at least 1"));
        }
        if index >= count {
            return Err(bad("K must lie in 0..N-1 (shards are numbered from 0)"));
        }
        Ok(Shard { index, count })
    }
}

/// Everything the results of a comparison depend on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompareSpec {
    pub format: String,
    pub version: u32,
    pub env: String,
    /// The command that defines the comparison (without output, shard and thread flags), for
    /// `compare.md`.
    pub command: String,
    /// Method the others are compared against (ratio of medians, P(improvement), U test).
    pub reference: Option<Method>,
    pub bootstrap: rl_stats::Bootstrap,
    pub plot: PlotSettings,
    /// Every run of the comparison, methods × seeds, in this order.
    pub runs: Vec<TrainConfig>,
}

impl CompareSpec {
    /// Same comparison: everything but the recorded command line.
    pub fn same_comparison(&self, other: &CompareSpec) -> bool {
        let mut a = self.clone();
        a.command = other.command.clone();
        a == *other
    }

    /// The largest budget of any run.
    pub fn budget(&self) -> usize {
        self.runs.iter().map(|c| c.run.budget).max().unwrap_or(0)
    }

    /// The threshold (the same for every run).
    pub fn threshold(&self) -> f64 {
        self.runs
            .first()
            .map(|c| c.eval.threshold)
            .unwrap_or(f64::NAN)
    }

    /// Methods in the order they first appear.
    pub fn methods(&self) -> Vec<Method> {
        let mut m: Vec<Method> = Vec::new();
        for c in &self.runs {
            if !m.contains(&c.method()) {
                m.push(c.method());
            }
        }
        m
    }

    /// Checks what a spec read from a file must satisfy.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT || self.version != VERSION {
            return Err(format!(
                "format {} v{} is not {FORMAT} v{VERSION}",
                self.format, self.version
            ));
        }
        if self.runs.is_empty() {
            return Err("no runs".into());
        }
        for (i, a) in self.runs.iter().enumerate() {
            if self.runs[..i]
                .iter()
                .any(|b| b.method() == a.method() && b.run.seed == a.run.seed)
            {
                return Err(format!("run {} is listed twice", run_id(a)));
            }
            if a.task.env != self.env || a.eval.threshold != self.threshold() {
                return Err(format!(
                    "run {} has another task or threshold than the first run",
                    run_id(a)
                ));
            }
        }
        if let Some(r) = self.reference {
            if !self.methods().contains(&r) {
                return Err(format!("reference method {r} has no runs"));
            }
        }
        self.bootstrap.validate().map_err(|e| e.to_string())
    }
}

/// `config.json` of a comparison folder: the spec and the shard the folder holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FolderConfig {
    pub shard: Shard,
    #[serde(flatten)]
    pub spec: CompareSpec,
}

/// One finished run, as saved in `runs/<id>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub config: TrainConfig,
    pub summary: Summary,
    pub curve: Vec<CurvePoint>,
}

/// One finished run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    pub method: Method,
    pub seed: u64,
    pub summary: Summary,
    pub curve: Vec<CurvePoint>,
    pub interrupted: bool,
}

impl RunResult {
    /// Rollouts to threshold, or the budget if never reached (the `compare.csv` column).
    pub fn rollouts_or_budget(&self) -> usize {
        self.summary
            .rollouts_to_threshold
            .unwrap_or(self.summary.budget)
    }

    /// The value of the run in the statistics: rollouts to threshold, or
    /// `rl_stats::censor_level(budget)` = budget + 1 if never reached (censored).
    pub fn stat_value(&self, budget: usize) -> f64 {
        match self.summary.rollouts_to_threshold {
            Some(r) if self.summary.reached => r as f64,
            _ => rl_stats::censor_level(budget),
        }
    }

    /// Where the run's learning ended: when it reached the threshold, else its last
    /// evaluation.
    pub fn end_rollouts(&self) -> usize {
        self.summary.rollouts_to_threshold.unwrap_or_else(|| {
            self.curve
                .last()
                .map(|p| p.rollouts)
                .unwrap_or(self.summary.rollouts)
        })
    }

    fn from_record(r: RunRecord) -> RunResult {
        RunResult {
            method: r.config.method(),
            seed: r.config.run.seed,
            summary: r.summary,
            curve: r.curve,
            interrupted: false,
        }
    }
}

/// File stem of a run: `<method>-seed<seed>`.
pub fn run_id(c: &TrainConfig) -> String {
    format!("{}-seed{}", c.method(), c.run.seed)
}

fn record_path(dir: &Path, c: &TrainConfig) -> PathBuf {
    dir.join(RUNS).join(format!("{}.json", run_id(c)))
}

fn checkpoint_path(dir: &Path, c: &TrainConfig) -> PathBuf {
    dir.join(RUNS)
        .join(format!("{}.checkpoint.json", run_id(c)))
}

/// Reads `dir/config.json`.
pub fn read_folder_config(dir: &Path) -> Result<FolderConfig, ExperimentError> {
    let path = dir.join(run_dir::CONFIG);
    let cfg: FolderConfig = run_dir::read_json(&path, "comparison config")?;
    cfg.spec
        .validate()
        .map_err(|reason| ExperimentError::Corrupt {
            path: path.clone(),
            what: "comparison config",
            reason,
        })?;
    if cfg.shard.count == 0 || cfg.shard.index >= cfg.shard.count {
        return Err(ExperimentError::Corrupt {
            path,
            what: "comparison config",
            reason: format!("shard {} is not K/N with K < N", cfg.shard),
        });
    }
    Ok(cfg)
}

/// Makes `dir` ready for the runs of `cfg`. New folder: refuses one with results unless
/// `force` (which removes the results, the config and the per-run files), then writes
/// `config.json`. `resume`: the folder must hold the same comparison and shard.
pub fn open_folder(
    dir: &Path,
    cfg: &FolderConfig,
    resume: bool,
    force: bool,
) -> Result<(), ExperimentError> {
    if resume {
        let old = read_folder_config(dir)?;
        if old.shard != cfg.shard || !old.spec.same_comparison(&cfg.spec) {
            return Err(ExperimentError::Corrupt {
                path: dir.join(run_dir::CONFIG),
                what: "comparison to resume",
                reason: format!(
                    "it holds shard {} of another comparison or shard than this command \
                     (shard {}); rerun with the flags it was started with",
                    old.shard, cfg.shard
                ),
            });
        }
    } else {
        let non_empty = dir.is_dir()
            && fs::read_dir(dir)
                .map_err(|e| ExperimentError::io("read folder", dir, e))?
                .next()
                .is_some();
        // Refuses results without --force, and a path that is not a folder.
        run_dir::prepare(dir, force, &[])?;
        if non_empty {
            // --force: an empty folder takes the old one's place in one step, so that no file
            // of the old folder stays (its results, its runs, or anything else in it).
            train::durable::remove_stale_staging(dir)?;
            let staged = train::durable::staging_dir(dir)?;
            if staged.exists() {
                fs::remove_dir_all(&staged)
                    .map_err(|e| ExperimentError::io("remove", &staged, e))?;
            }
            fs::create_dir_all(&staged)
                .map_err(|e| ExperimentError::io("create folder", &staged, e))?;
            train::durable::swap_in(&staged, dir)?;
        }
    }
    let runs = dir.join(RUNS);
    fs::create_dir_all(&runs).map_err(|e| ExperimentError::io("create folder", &runs, e))?;
    Ok(run_dir::write_json(&dir.join(run_dir::CONFIG), cfg)?)
}

/// How [`run_folder`] ended.
#[derive(Debug, Clone, PartialEq)]
pub struct FolderRun {
    /// Finished runs of the shard, in spec order (those read back included).
    pub results: Vec<RunResult>,
    /// Runs of the shard that did not finish (stopped, or never started because of the stop).
    pub unfinished: usize,
    /// Runs read back from an earlier, interrupted invocation.
    pub reused: usize,
}

/// Runs (or reads back, or resumes) every run of `cfg.shard` into `dir`, over a pool of
/// `threads`, each run on one thread; `done` is called after each finished run.
pub fn run_folder(
    dir: &Path,
    cfg: &FolderConfig,
    task: &dyn Task,
    threads: usize,
    done: &(dyn Fn(&RunResult) + Sync),
    stop: &AtomicBool,
) -> Result<FolderRun, ExperimentError> {
    let held: Vec<&TrainConfig> = cfg
        .spec
        .runs
        .iter()
        .enumerate()
        .filter(|(i, _)| cfg.shard.holds(*i))
        .map(|(_, c)| c)
        .collect();
    // (result, reused)
    type One = Option<(RunResult, bool)>;
    let one = |c: &TrainConfig| -> Result<One, ExperimentError> {
        let rec = record_path(dir, c);
        if rec.exists() {
            let r = read_record(&rec, c)?;
            done(&r);
            return Ok(Some((r, true)));
        }
        if stop.load(Ordering::SeqCst) {
            return Ok(None);
        }
        let ck = checkpoint_path(dir, c);
        let mut t = train::run::resume_or_start(c, task, &ck)?;
        if !train::run::run_to_end(&mut t, &ck, stop)? {
            return Ok(None);
        }
        let record = RunRecord {
            config: c.clone(),
            summary: t.summary(),
            curve: t.state().curve.clone(),
        };
        run_dir::write_json(&rec, &record)?;
        train::run::drop_checkpoint(&ck)?;
        let r = RunResult::from_record(record);
        done(&r);
        Ok(Some((r, false)))
    };
    // Plain threads, not a rayon pool: a rayon worker that waits for the trainer's own pool
    // steals other runs meanwhile, so more than `threads` runs would be in flight at once and
    // a run's `wall_seconds` would hold the runs it stole.
    let workers = match threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .min(held.len())
    .max(1);
    let next = AtomicUsize::new(0);
    let mut taken: Vec<(usize, Result<One, ExperimentError>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::SeqCst);
                        let Some(&c) = held.get(i) else { break mine };
                        mine.push((i, one(c)));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    // In spec order, as the shard lists them.
    taken.sort_by_key(|(i, _)| *i);
    let out = taken.into_iter().map(|(_, r)| r);
    let mut results = Vec::new();
    let mut unfinished = 0;
    let mut reused = 0;
    for r in out {
        match r? {
            Some((r, again)) => {
                reused += again as usize;
                results.push(r);
            }
            None => unfinished += 1,
        }
    }
    Ok(FolderRun {
        results,
        unfinished,
        reused,
    })
}

fn read_record(path: &Path, c: &TrainConfig) -> Result<RunResult, ExperimentError> {
    let r: RunRecord = run_dir::read_json(path, "finished run")?;
    let corrupt = |reason: String| ExperimentError::Corrupt {
        path: path.to_path_buf(),
        what: "finished run of this comparison",
        reason,
    };
    if !r.config.same_run(c) {
        return Err(corrupt("its configuration differs from config.json".into()));
    }
    check_record(&r).map_err(corrupt)?;
    Ok(RunResult::from_record(r))
}

/// What a finished run's summary and curve must satisfy, as the training loop writes them: the
/// run's own task, method, seed, budget and threshold; finished; counts within the budget;
/// `reached` exactly when there is a `rollouts_to_threshold`, which is an evaluation of the
/// curve at or above the threshold; the curve from 0 rollouts on, in order, finite.
pub fn check_record(r: &RunRecord) -> Result<(), String> {
    let (s, c) = (&r.summary, &r.config);
    if s.env != c.task.env || s.method != c.method() || s.seed != c.run.seed {
        return Err(format!(
            "its summary is of {} {} seed {}, its configuration of {} {} seed {}",
            s.env,
            s.method,
            s.seed,
            c.task.env,
            c.method(),
            c.run.seed
        ));
    }
    if s.budget != c.run.budget || s.threshold.to_bits() != c.eval.threshold.to_bits() {
        return Err(format!(
            "its summary's budget {} or threshold {} is not its configuration's ({}, {})",
            s.budget, s.threshold, c.run.budget, c.eval.threshold
        ));
    }
    if !s.finished {
        return Err("its summary says the run has not finished (finished: false)".into());
    }
    if s.rollouts > s.budget || s.iterations > s.rollouts {
        return Err(format!(
            "its summary counts {} rollouts in {} updates, beyond the budget {} or fewer rollouts than updates",
            s.rollouts, s.iterations, s.budget
        ));
    }
    if s.reached != s.rollouts_to_threshold.is_some() {
        return Err(format!(
            "its summary says reached: {} with rollouts_to_threshold {:?}",
            s.reached, s.rollouts_to_threshold
        ));
    }
    let mut last = 0;
    for (i, p) in r.curve.iter().enumerate() {
        if (i == 0 && p.rollouts != 0) || p.rollouts < last || p.rollouts > s.rollouts {
            return Err(format!(
                "its curve point {i} (rollouts {}) is out of order or beyond the run's {} rollouts",
                p.rollouts, s.rollouts
            ));
        }
        if !p.eval_return.is_finite() {
            return Err(format!("its curve point {i} is not finite"));
        }
        last = p.rollouts;
    }
    if r.curve.is_empty() {
        return Err("its curve is empty (every run evaluates before its first update)".into());
    }
    if let Some(t) = s.rollouts_to_threshold {
        let full = c.eval.eval_episodes;
        let crossed = r.curve.iter().any(|p| {
            p.rollouts == t
                && p.eval_diverged == 0
                && (p.eval_starts == 0 || p.eval_starts >= full)
                && p.eval_return >= c.eval.threshold
        });
        if t > s.rollouts || !crossed {
            return Err(format!(
                "its rollouts_to_threshold {t} is no evaluation of its curve at or above the threshold {} within its {} rollouts",
                c.eval.threshold, s.rollouts
            ));
        }
    }
    Ok(())
}

/// Reads the part folders of a sharded comparison and checks that they fit together: one
/// comparison (the same spec), every run present exactly once and finished. Returns the spec
/// (with the first part's command) and all runs in spec order.
pub fn load_parts(parts: &[PathBuf]) -> Result<(CompareSpec, Vec<RunResult>), ExperimentError> {
    let first = parts
        .first()
        .ok_or_else(|| ExperimentError::Merge("no part folders given".into()))?;
    let base = read_folder_config(first)?;
    let mut cfgs = Vec::new();
    for p in parts {
        let c = read_folder_config(p)?;
        if !c.spec.same_comparison(&base.spec) {
            return Err(ExperimentError::Merge(format!(
                "{} holds another comparison than {} (config.json differs: task, runs, \
                 statistics or plot settings)",
                p.display(),
                first.display()
            )));
        }
        cfgs.push(c);
    }
    let spec = base.spec;
    let mut owner: Vec<Option<usize>> = vec![None; spec.runs.len()];
    let mut results: Vec<Option<RunResult>> = vec![None; spec.runs.len()];
    for (k, (p, c)) in parts.iter().zip(&cfgs).enumerate() {
        for (i, run) in spec.runs.iter().enumerate() {
            if !c.shard.holds(i) {
                continue;
            }
            if let Some(j) = owner[i] {
                return Err(ExperimentError::Merge(format!(
                    "run {} is in two parts: {} (shard {}) and {} (shard {})",
                    run_id(run),
                    parts[j].display(),
                    cfgs[j].shard,
                    p.display(),
                    c.shard
                )));
            }
            owner[i] = Some(k);
            let rec = record_path(p, run);
            if !rec.exists() {
                return Err(ExperimentError::Merge(format!(
                    "run {} of shard {} has not finished: {} is missing (resume that shard \
                     with --resume)",
                    run_id(run),
                    c.shard,
                    rec.display()
                )));
            }
            results[i] = Some(read_record(&rec, run)?);
        }
    }
    let missing: Vec<String> = spec
        .runs
        .iter()
        .zip(&owner)
        .filter(|(_, o)| o.is_none())
        .map(|(r, _)| run_id(r))
        .collect();
    if !missing.is_empty() {
        let counts: Vec<String> = cfgs.iter().map(|c| c.shard.to_string()).collect();
        return Err(ExperimentError::Merge(format!(
            "{} of {} runs are in none of the parts (a shard is missing; parts given: {}): {}",
            missing.len(),
            spec.runs.len(),
            counts.join(", "),
            missing.join(", ")
        )));
    }
    Ok((
        spec,
        results.into_iter().map(|r| r.expect("owned")).collect(),
    ))
}

/// Writes every result file of a comparison ([`OUTPUTS`]) into `dir` from its spec and all
/// its runs (in spec order); returns the Markdown table.
pub fn write_outputs(
    dir: &Path,
    spec: &CompareSpec,
    results: &[RunResult],
) -> Result<String, ExperimentError> {
    let report = stats_report(spec, results)?;
    let md = compare_md(&report, spec, results);
    run_dir::write_atomic(&dir.join("compare.csv"), compare_csv(results).as_bytes())?;
    run_dir::write_atomic(&dir.join("curves.csv"), curves_csv(results).as_bytes())?;
    run_dir::write_atomic(&dir.join("compare.md"), md.as_bytes())?;
    run_dir::write_json(&dir.join("stats.json"), &report)?;
    let runs_per_method = results.len() / spec.methods().len().max(1);
    curves_svg(
        results,
        &dir.join("learning_curves.svg"),
        &format!(
            "{}: evaluation return, {} runs per method",
            spec.env, runs_per_method
        ),
        spec.threshold(),
        &spec.plot,
    )?;
    profile_svg(
        results,
        spec.budget(),
        &dir.join("profile.svg"),
        &format!(
            "{}: share of runs at return ≥ {} within r rollouts",
            spec.env,
            spec.threshold()
        ),
        &spec.plot,
    )?;
    run_dir::write_atomic(
        &dir.join("profile.csv"),
        profile_csv(results, spec.budget(), &spec.plot)?.as_bytes(),
    )?;
    Ok(md)
}

/// `compare.csv`: `method,seed,rollouts_to_threshold,reached,final_eval_return,rollouts`
/// (one row per run; rollouts_to_threshold is the budget for runs that never reached it).
pub fn compare_csv(results: &[RunResult]) -> String {
    let mut s =
        String::from("method,seed,rollouts_to_threshold,reached,final_eval_return,rollouts\n");
    for r in results {
        s.push_str(&format!(
            "{},{},{},{},{},{}\n",
            r.method,
            r.seed,
            r.rollouts_or_budget(),
            r.summary.reached,
            r.summary
                .final_eval_return
                .map(|v| v.to_string())
                .unwrap_or_default(),
            r.summary.rollouts
        ));
    }
    s
}

/// `curves.csv`: every evaluation of every run,
/// `method,seed,rollouts,env_steps,eval_return,bq_variance,eval_starts` (`eval_starts`: the
/// held-out starts the return is over, the full set or the screen).
pub fn curves_csv(results: &[RunResult]) -> String {
    let mut s =
        String::from("method,seed,rollouts,env_steps,eval_return,bq_variance,eval_starts\n");
    for r in results {
        for p in &r.curve {
            s.push_str(&format!(
                "{},{},{},{},{},{},{}\n",
                r.method,
                r.seed,
                p.rollouts,
                p.env_steps,
                p.eval_return,
                p.bq_variance.map(|v| v.to_string()).unwrap_or_default(),
                p.eval_starts
            ));
        }
    }
    s
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use train::config::Exploration;

    pub(crate) fn result(
        method: Method,
        seed: u64,
        rtt: Option<usize>,
        budget: usize,
    ) -> RunResult {
        RunResult {
            method,
            seed,
            summary: Summary {
                env: "pendulum".into(),
                method,
                exploration: Exploration::Parameter,
                seed,
                rollouts: rtt.unwrap_or(budget),
                env_steps: 0,
                iterations: 0,
                eval_episodes: 0,
                eval_env_steps: 0,
                final_eval_return: Some(1.0),
                best_eval_return: Some(1.0),
                threshold: 950.0,
                rollouts_to_threshold: rtt,
                reached: rtt.is_some(),
                budget,
                diverged_episodes: 0,
                failed_evaluations: 0,
                active_picks: 0,
                finished: true,
                wall_seconds: 0.0,
                method_seconds: 0.0,
                eval_seconds: 0.0,
                reference: None,
            },
            curve: vec![
                CurvePoint {
                    rollouts: 0,
                    env_steps: 0,
                    eval_return: 0.0,
                    eval_starts: 0,
                    bq_variance: None,
                    bq_return: None,
                    diverged_episodes: 0,
                    eval_diverged: 0,
                },
                CurvePoint {
                    rollouts: rtt.unwrap_or(budget),
                    env_steps: 0,
                    eval_return: 1.0,
                    eval_starts: 0,
                    bq_variance: None,
                    bq_return: None,
                    diverged_episodes: 0,
                    eval_diverged: 0,
                },
            ],
            interrupted: false,
        }
    }

    #[test]
    fn shards_parse_and_partition_the_runs() {
        let s: Shard = "1/3".parse().unwrap();
        assert_eq!(s, Shard { index: 1, count: 3 });
        assert_eq!(s.to_string(), "1/3");
        for bad in ["3/3", "1", "a/2", "0/0", "-1/2"] {
            let e = bad.parse::<Shard>().unwrap_err().to_string();
            assert!(e.contains("--shard") && e.contains(bad), "{e}");
        }
        // every run in exactly one shard
        for n in 1..5 {
            for i in 0..11 {
                let owners = (0..n)
                    .filter(|&k| Shard { index: k, count: n }.holds(i))
                    .count();
                assert_eq!(owners, 1);
            }
        }
    }

    /// A run record as `compare` writes it, for `config`: reached at 40 of a budget of 60.
    fn record() -> RunRecord {
        let mut config = TrainConfig::defaults("pendulum", Method::Mc).unwrap();
        config.run.budget = 60;
        let mut r = result(Method::Mc, config.run.seed, Some(40), 60);
        r.summary.threshold = config.eval.threshold;
        r.summary.rollouts = 40;
        r.curve[1].eval_return = config.eval.threshold;
        RunRecord {
            config,
            summary: r.summary,
            curve: r.curve,
        }
    }

    #[test]
    fn run_records_that_no_run_could_write_are_refused_and_none_panics() {
        let good = record();
        check_record(&good).unwrap();
        type Edit = fn(&mut RunRecord);
        let bad: [(&str, Edit); 7] = [
            ("rollouts_to_threshold", |r| {
                r.summary.rollouts_to_threshold = Some(1_000_000)
            }),
            ("reached", |r| r.summary.rollouts_to_threshold = None),
            ("finished", |r| r.summary.finished = false),
            ("budget", |r| r.summary.rollouts = 61),
            ("curve", |r| r.curve.clear()),
            ("curve point 0", |r| r.curve[0].rollouts = 5),
            ("threshold", |r| r.curve[1].eval_return = -1e9),
        ];
        for (want, edit) in bad {
            let mut r = good.clone();
            edit(&mut r);
            let e = check_record(&r).unwrap_err();
            assert!(e.contains(want), "{want}: {e}");
        }
        // mutations of the file's text: each parses and is refused, or is a record that fits;
        // never a panic
        let text = serde_json::to_string(&good).unwrap();
        let bytes = text.as_bytes();
        let digits: Vec<usize> = (0..bytes.len())
            .filter(|&i| bytes[i].is_ascii_digit())
            .collect();
        let mut rng: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = |n: usize| {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng % n as u64) as usize
        };
        let (mut parsed, mut refused) = (0, 0);
        for _ in 0..2000 {
            let mut m = bytes.to_vec();
            let i = digits[next(digits.len())];
            let v = ["0", "9", "18446744073709551615", "1e308", "-1", "null"][next(6)];
            let end = (i..m.len())
                .find(|&j| !(m[j].is_ascii_digit() || b".e-+".contains(&m[j])))
                .unwrap_or(m.len());
            m.splice(i..end, v.bytes());
            if let Ok(r) = serde_json::from_slice::<RunRecord>(&m) {
                parsed += 1;
                refused += usize::from(check_record(&r).is_err());
            }
        }
        assert!(
            parsed > 100 && refused > 0,
            "{parsed} parsed, {refused} refused"
        );
    }

    #[test]
    fn csv_rows_count_unreached_runs_as_budget() {
        let rs = vec![
            result(Method::Bpg, 0, Some(40), 100),
            result(Method::Bpg, 2, None, 100),
        ];
        let csv = compare_csv(&rs);
        assert!(csv.lines().nth(1).unwrap().starts_with("bpg,0,40,true,"));
        assert!(csv.lines().nth(2).unwrap().starts_with("bpg,2,100,false,"));
        assert_eq!(rs[1].stat_value(100), 101.0);
        assert_eq!(rs[0].stat_value(100), 40.0);
        assert_eq!((rs[0].end_rollouts(), rs[1].end_rollouts()), (40, 100));
    }
}
