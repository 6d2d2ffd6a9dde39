//! The training loop (seed Algorithm 2 generalised to every estimator):
//! plan a batch → run its rollouts in parallel → estimate the gradient → update θ → evaluate the
//! mean policy on held-out start states → repeat until the budget or the threshold.
//!
//! Everything random comes from streams named by (seed, purpose, index), and each rollout is a
//! pure function of its spec, so results are bit-identical for any thread count. A stop request
//! (Ctrl-C) is honoured at the next episode boundary: episodes already started finish, the
//! outcomes of a partial batch are kept in the checkpoint, and [`Trainer::from_checkpoint`]
//! continues exactly where the interrupted run was, so an interrupted and resumed run ends
//! bit-identical to an uninterrupted one.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use crate::checkpoint::{
    Checkpoint, CurvePoint, TrainState, CHECKPOINT_FORMAT, CHECKPOINT_VERSION,
};
use crate::config::{Exploration, Method, TrainConfig};
use crate::error::TrainError;
use crate::estimator::{Estimate, Estimator, Needs, Outcome, PlanCtx, Planned, StateDims};
use crate::seeds::{stream_seed, Purpose};
use crate::task::{ActionNoise, Episode, EpisodeSpec, Task};
use crate::update;

/// Facts about one learning episode, for observers.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeInfo {
    /// Global learning-episode index.
    pub episode: u64,
    pub iteration: usize,
    pub active: bool,
    /// Log time of the episode's first step (ns).
    pub start_ns: u64,
    /// Simulated seconds per step.
    pub dt: f64,
}

/// Facts about one update, for observers.
#[derive(Debug, Clone, PartialEq)]
pub struct IterationReport {
    pub iteration: usize,
    pub rollouts: usize,
    pub budget: usize,
    pub env_steps: u64,
    pub eval_return: Option<f64>,
    pub bq_variance: Option<f64>,
    /// The posterior mean of the policy's return from the batch (Bayesian methods).
    pub bq_return: Option<f64>,
    pub gradient_norm: f64,
    /// Log time at the end of the batch (ns).
    pub time_ns: u64,
}

/// Receives progress; the binary draws bars, the MCAP logger writes records.
pub trait Observer {
    /// A learning episode finished (in batch order).
    fn episode(&mut self, _info: &EpisodeInfo, _episode: &Episode) -> Result<(), TrainError> {
        Ok(())
    }
    /// An update (and its evaluation) finished.
    fn iteration(&mut self, _report: &IterationReport) -> Result<(), TrainError> {
        Ok(())
    }
    /// Something the user should know (a diverged episode, ...), at log time `time_ns`.
    fn warning(&mut self, _time_ns: u64, _message: &str) {}
    /// An update finished and the run goes on: a point where the run may be checkpointed
    /// (`make` builds the checkpoint of the current state).
    fn checkpoint(&mut self, _make: &dyn Fn() -> Checkpoint) -> Result<(), TrainError> {
        Ok(())
    }
}

/// An observer that ignores everything.
pub struct NoObserver;
impl Observer for NoObserver {}

/// How a call to [`Trainer::run`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// Budget used up or threshold reached.
    Finished,
    /// Stopped on request; the checkpoint continues it.
    Interrupted,
}

/// End-of-run numbers (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub env: String,
    pub method: Method,
    pub exploration: Exploration,
    pub seed: u64,
    pub rollouts: usize,
    pub env_steps: u64,
    pub iterations: usize,
    pub eval_episodes: usize,
    pub eval_env_steps: u64,
    pub final_eval_return: Option<f64>,
    pub best_eval_return: Option<f64>,
    pub threshold: f64,
    pub rollouts_to_threshold: Option<usize>,
    pub reached: bool,
    pub budget: usize,
    pub diverged_episodes: usize,
    /// Evaluations that failed because an evaluation episode diverged.
    #[serde(default)]
    pub failed_evaluations: usize,
    pub active_picks: usize,
    pub finished: bool,
    pub wall_seconds: f64,
    /// Of `wall_seconds`, the method's own computation: its plans (the active picks), its
    /// estimates (the quadrature) and its updates. The rest that is not `eval_seconds` went to
    /// the learning rollouts and their log.
    #[serde(default)]
    pub method_seconds: f64,
    /// Of `wall_seconds`, the held-out evaluations.
    #[serde(default)]
    pub eval_seconds: f64,
    /// User arms: the returns of doing nothing and of the reference controller the derived
    /// threshold lies between.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<sim::arm::ReferenceScores>,
}

/// A training run on one task.
pub struct Trainer<'t> {
    config: TrainConfig,
    task: &'t dyn Task,
    estimator: Box<dyn Estimator>,
    state: TrainState,
    pool: rayon::ThreadPool,
    /// User arms: the reference scores the summary records (not part of the checkpoint: they
    /// follow from the task).
    reference: Option<sim::arm::ReferenceScores>,
    /// `--herd-starts`: the batch starts chosen so far (rebuilt on resume: they follow from the
    /// run seed).
    herd: Option<crate::starts::HerdedStarts>,
}

fn build_pool(threads: usize) -> Result<rayon::ThreadPool, TrainError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| TrainError::invalid("--threads", threads, e))
}

impl<'t> Trainer<'t> {
    /// A fresh run. The configuration is validated here.
    pub fn new(config: TrainConfig, task: &'t dyn Task) -> Result<Self, TrainError> {
        config.validate_numbers()?;
        let (a, f) = (task.action_dim(), task.feature_dim());
        crate::bounds::check_controller(config.method.get().policy(), a, f, &task.model_label())?;
        let policy = config.method.initial_policy(a, f, task.bias_feature());
        let estimator = config.method.build();
        let estimator_state = estimator.save_state()?;
        let pool = build_pool(config.run.threads)?;
        let run = &config.run;
        let herd = crate::starts::HerdedStarts::of(
            task,
            run.herd_window(),
            run.herd_lengthscale,
            run.seed,
        )?;
        Ok(Trainer {
            state: TrainState {
                iteration: 0,
                rollouts: 0,
                env_steps: 0,
                eval_episodes: 0,
                eval_env_steps: 0,
                policy,
                curve: Vec::new(),
                rollouts_to_threshold: None,
                pending: Vec::new(),
                estimator: estimator_state,
                clock_ns: 0,
                log_clock_ns: 0,
                diverged_episodes: 0,
                active_picks: 0,
                finished: false,
                wall_seconds: 0.0,
                method_seconds: 0.0,
                eval_seconds: 0.0,
                last_deep_eval: None,
                std_path: Vec::new(),
                momentum: Vec::new(),
            },
            config,
            task,
            estimator,
            pool,
            reference: None,
            herd,
        })
    }

    /// Continue a checkpointed run; `threads` may differ from the original run's.
    pub fn from_checkpoint(
        ckpt: Checkpoint,
        task: &'t dyn Task,
        threads: usize,
    ) -> Result<Self, TrainError> {
        let corrupt = |reason: String| TrainError::Corrupt {
            path: "checkpoint.json".into(),
            what: "checkpoint",
            reason,
        };
        crate::checkpoint_check::validate(&ckpt, task).map_err(corrupt)?;
        let mut config = ckpt.config;
        config.run.threads = threads;
        let mut t = Trainer::new(config, task)?;
        let p = &ckpt.state.policy;
        let expect = t.state.policy.clone();
        if p.action_dim != expect.action_dim
            || p.feature_dim != expect.feature_dim
            || p.mean.len() != expect.mean.len()
            || p.log_std.len() != expect.log_std.len()
            || p.normaliser.is_some() != expect.normaliser.is_some()
        {
            return Err(corrupt(format!(
                "policy shape {}x{} does not fit the task's {}x{}",
                p.action_dim, p.feature_dim, expect.action_dim, expect.feature_dim
            )));
        }
        if p.mean.iter().chain(&p.log_std).any(|v| !v.is_finite()) {
            return Err(corrupt("policy parameters are not finite".into()));
        }
        let dims = StateDims::of(p, task.horizon());
        t.estimator
            .load_state(ckpt.state.estimator.clone(), &dims)?;
        t.state = ckpt.state;
        Ok(t)
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The reference scores `summary.json` records (user arms).
    pub fn set_reference(&mut self, reference: Option<sim::arm::ReferenceScores>) {
        self.reference = reference;
    }

    pub fn state(&self) -> &TrainState {
        &self.state
    }

    /// Record where the episode log's clock stands (a resumed run continues from there).
    pub fn set_log_clock(&mut self, ns: u64) {
        self.state.log_clock_ns = ns;
    }

    /// The checkpoint of the current state.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            format: CHECKPOINT_FORMAT.into(),
            version: CHECKPOINT_VERSION,
            config: self.config.clone(),
            state: self.state.clone(),
            log: None,
            model: None,
        }
    }

    /// End-of-run numbers.
    pub fn summary(&self) -> Summary {
        let s = &self.state;
        let c = &self.config;
        Summary {
            env: c.task.env.clone(),
            method: c.method(),
            exploration: c.exploration(),
            seed: c.run.seed,
            rollouts: s.rollouts,
            env_steps: s.env_steps,
            iterations: s.iteration,
            eval_episodes: s.eval_episodes,
            eval_env_steps: s.eval_env_steps,
            final_eval_return: s
                .curve
                .iter()
                .rev()
                .find(|p| self.is_full(p))
                .map(|p| p.eval_return),
            // A diverged evaluation's return is that of truncated episodes: never the best.
            best_eval_return: s
                .curve
                .iter()
                .filter(|p| self.is_full(p) && p.eval_diverged == 0)
                .map(|p| p.eval_return)
                .reduce(f64::max),
            threshold: c.eval.threshold,
            rollouts_to_threshold: s.rollouts_to_threshold,
            reached: s.rollouts_to_threshold.is_some(),
            budget: c.run.budget,
            diverged_episodes: s.diverged_episodes,
            failed_evaluations: s.curve.iter().filter(|p| p.eval_diverged > 0).count(),
            active_picks: s.active_picks,
            finished: s.finished,
            wall_seconds: s.wall_seconds,
            method_seconds: s.method_seconds,
            eval_seconds: s.eval_seconds,
            reference: self.reference,
        }
    }

    /// Run until the budget, the threshold, or a stop request (checked between episodes).
    pub fn run(&mut self, obs: &mut dyn Observer, stop: &AtomicBool) -> Result<RunEnd, TrainError> {
        let started = Instant::now();
        let end = self.run_inner(obs, stop);
        self.state.wall_seconds += started.elapsed().as_secs_f64();
        end
    }

    fn run_inner(
        &mut self,
        obs: &mut dyn Observer,
        stop: &AtomicBool,
    ) -> Result<RunEnd, TrainError> {
        if self.state.curve.is_empty() {
            let (ret, starts, diverged) = self.timed_evaluation(false)?;
            self.record_eval(ret, starts, (None, None), diverged, obs);
            if self.threshold_stop() {
                self.state.finished = true;
            }
        }
        while !self.state.finished {
            let remaining = self.config.run.budget.saturating_sub(self.state.rollouts);
            let count = self.config.method.get().max_batch().min(remaining);
            let min_batch = self.config.method.get().min_batch();
            if count < min_batch {
                self.state.finished = true;
                break;
            }
            if stop.load(Ordering::SeqCst) {
                return Ok(RunEnd::Interrupted);
            }
            match self.iterate(count, obs, stop)? {
                RunEnd::Interrupted => return Ok(RunEnd::Interrupted),
                RunEnd::Finished => {}
            }
            if !self.state.finished {
                obs.checkpoint(&|| self.checkpoint())?;
            }
        }
        Ok(RunEnd::Finished)
    }

    fn threshold_stop(&self) -> bool {
        !self.config.eval.keep_going && self.state.rollouts_to_threshold.is_some()
    }

    /// The curve point is over the full held-out set (older checkpoints record 0: full).
    fn is_full(&self, p: &CurvePoint) -> bool {
        p.eval_starts == 0 || p.eval_starts >= self.config.eval.eval_episodes
    }

    fn record_eval(
        &mut self,
        eval_return: f64,
        eval_starts: usize,
        (bq_variance, bq_return): (Option<f64>, Option<f64>),
        eval_diverged: usize,
        obs: &mut dyn Observer,
    ) {
        let full = eval_starts >= self.config.eval.eval_episodes;
        let s = &mut self.state;
        s.curve.push(CurvePoint {
            rollouts: s.rollouts,
            env_steps: s.env_steps,
            eval_return,
            eval_starts,
            bq_variance,
            bq_return,
            diverged_episodes: s.diverged_episodes,
            eval_diverged,
        });
        if eval_diverged > 0 {
            obs.warning(
                s.clock_ns,
                &format!(
                    "evaluation after {} rollouts failed: {eval_diverged} of {eval_starts} episodes diverged (model {})",
                    s.rollouts,
                    self.task.model_label()
                ),
            );
            return;
        }
        // The threshold is judged on the full set only.
        if full && s.rollouts_to_threshold.is_none() && eval_return >= self.config.eval.threshold {
            s.rollouts_to_threshold = Some(s.rollouts);
        }
    }

    /// [`Self::evaluation`], its time added to `eval_seconds`.
    fn timed_evaluation(&mut self, last: bool) -> Result<(f64, usize, usize), TrainError> {
        let started = Instant::now();
        let r = self.evaluation(last);
        self.state.eval_seconds += started.elapsed().as_secs_f64();
        r
    }

    /// One scheduled evaluation on the held-out starts. Without a screen, the full set. With
    /// one, stages of `screen_episodes`, twice that, ... up to the full set, stopping at the
    /// first stage whose mean + `screen_z` standard errors is below the threshold (never when
    /// `last` is set). Returns the mean, how many starts it is over and how many of them
    /// diverged (a diverged episode ends the evaluation: it has failed).
    ///
    /// The stages only decide *whether* to go on: every threshold decision is the mean over
    /// the same full set of common starts, so a policy never passes on a small stage's luck.
    /// A policy that a stage wrongly turns away is evaluated again after the next update, so
    /// the screen can only delay a crossing, and z = 3 makes that rare (a one-sided 3σ event
    /// for a policy at the threshold).
    fn evaluation(&mut self, last: bool) -> Result<(f64, usize, usize), TrainError> {
        let full = self.config.eval.eval_episodes;
        let screen = self.config.eval.screen_episodes;
        if screen == 0 || screen >= full {
            let (r, diverged) = self.evaluate_range(0, full)?;
            return Ok((r.iter().sum::<f64>() / full as f64, full, diverged));
        }
        let (mut returns, mut diverged) = self.evaluate_range(0, screen)?;
        let thr = self.config.eval.threshold;
        let z = self.config.eval.screen_z;
        let gap_blocks = self
            .state
            .last_deep_eval
            .is_some_and(|r| self.state.rollouts < r + self.config.eval.screen_gap);
        loop {
            let n = returns.len();
            let (mean, se) = mean_se(&returns);
            // A diverged episode fails the evaluation whatever the rest would give.
            if n >= full || diverged > 0 {
                return Ok((mean, n, diverged));
            }
            if !last && (mean + z * se < thr || gap_blocks) {
                return Ok((mean, n, diverged));
            }
            self.state.last_deep_eval = Some(self.state.rollouts);
            let next = (2 * n).min(full);
            let (more, d) = self.evaluate_range(n, next)?;
            returns.extend(more);
            diverged += d;
        }
    }

    /// Mean return of the mean policy over the full held-out set.
    pub fn evaluate(&mut self) -> Result<f64, TrainError> {
        let n = self.config.eval.eval_episodes;
        let (r, _) = self.evaluate_range(0, n)?;
        Ok(r.iter().sum::<f64>() / n as f64)
    }

    /// Returns of the mean policy on held-out starts `from..to`, and how many of those
    /// episodes diverged; counted as evaluation episodes (never as learning rollouts).
    fn evaluate_range(&mut self, from: usize, to: usize) -> Result<(Vec<f64>, usize), TrainError> {
        let weights = self.state.policy.eval_controller();
        let specs: Vec<EpisodeSpec> = (from..to)
            .map(|i| EpisodeSpec {
                start_seed: stream_seed(0, Purpose::Eval, i as u64),
                weights: weights.clone(),
                class: self.state.policy.class,
                noise: None,
                record: false,
            })
            .collect();
        let task = self.task;
        let results: Vec<Result<Episode, TrainError>> = self
            .pool
            .install(|| specs.par_iter().map(|s| task.run(s)).collect());
        let mut out = Vec::with_capacity(to - from);
        let mut diverged = 0;
        for r in results {
            let ep = r?;
            out.push(ep.ret);
            diverged += usize::from(ep.diverged);
            self.state.eval_env_steps += ep.length as u64;
            self.state.eval_episodes += 1;
        }
        Ok((out, diverged))
    }

    /// The start seed of each slot of the next batch of `count`, before the plan chooses any:
    /// one of its own, the batch's first (shared starts), the herd's choice, or stratified.
    fn batch_starts(&mut self, count: usize) -> Result<Vec<u64>, TrainError> {
        let (seed, first) = (self.config.run.seed, self.state.rollouts as u64);
        if self.config.run.stratified_starts {
            return crate::starts::stratified_seeds(self.task, seed, first, count);
        }
        if let Some(herd) = &mut self.herd {
            let start = herd.seed_at(self.task, self.state.iteration)?;
            return Ok(vec![start; count]);
        }
        let (shared, block) = (self.config.run.shared_starts, self.config.run.start_block());
        Ok((0..count as u64)
            .map(|k| {
                let at = match (shared, block as u64) {
                    (false, _) => first + k,
                    (true, 0) => first,
                    (true, b) => first + k / b * b,
                };
                stream_seed(seed, Purpose::Start, at)
            })
            .collect())
    }

    /// The start seed of slot `slot`: the plan's choice, else its pair's first slot's start
    /// (paired starts), else the slot's own.
    fn start_seed(plan: &Planned, slot: usize, starts: &[u64]) -> u64 {
        plan.start_seed
            .unwrap_or_else(|| starts[plan.start_of.unwrap_or(slot)])
    }

    fn spec(&self, plan: &Planned, slot: usize, starts: &[u64], episode: u64) -> EpisodeSpec {
        let p = &self.state.policy;
        EpisodeSpec {
            start_seed: Self::start_seed(plan, slot, starts),
            weights: p.controller(&plan.weights),
            class: p.class,
            noise: plan
                .noise
                .clone()
                .map(|eps| ActionNoise { std: p.std(), eps }),
            record: episode.is_multiple_of(self.config.run.log_every as u64),
        }
    }

    fn outcome(&self, ep: &Episode, needs: Needs, start_seed: u64) -> Result<Outcome, TrainError> {
        let p = &self.state.policy;
        let f = p.feature_dim;
        let mut o = Outcome {
            ret: ep.ret,
            length: ep.length,
            terminated: ep.terminated,
            truncated: ep.truncated,
            diverged: ep.diverged,
            ..Outcome::default()
        };
        if needs.score || p.exploration == Exploration::Action {
            o.score = p.path_score(&ep.features, &ep.noise);
            o.fisher = policy::feature_gram(&ep.features, f);
        }
        // the feature normaliser's statistics (ars, --normalise-features)
        if p.normaliser.is_some() {
            let mut sum = vec![0.0; f];
            let mut sq = vec![0.0; f];
            for t in 0..ep.features.len() / f.max(1) {
                for k in 0..f {
                    let v = ep.features[t * f + k];
                    sum[k] += v;
                    sq[k] += v * v;
                }
            }
            o.feat_sum = sum;
            o.feat_sq = sq;
        }
        if needs.features {
            o.features = ep.features.clone();
        }
        if needs.start {
            o.start = crate::starts::start_of(self.task, start_seed)?;
        }
        Ok(o)
    }

    /// Run the slots `0..used` of `plan` that have no outcome yet, in parallel, and report each
    /// finished episode to `obs` in plan order. On an error or a stop request the outcomes so
    /// far become the checkpoint's pending ones.
    fn run_slots(
        &mut self,
        plan: &[Planned],
        used: usize,
        starts: &[u64],
        slots: &mut Vec<Option<Outcome>>,
        obs: &mut dyn Observer,
        stop: &AtomicBool,
    ) -> Result<RunEnd, TrainError> {
        let first = self.state.rollouts as u64;
        let needs = self.estimator.needs();
        let dt = self.task.dt();
        let todo: Vec<(usize, EpisodeSpec)> = (0..used)
            .filter(|i| slots[*i].is_none())
            .map(|i| (i, self.spec(&plan[i], i, starts, first + i as u64)))
            .collect();
        let task = self.task;
        let results: Vec<(usize, Option<Result<Episode, TrainError>>)> = self.pool.install(|| {
            todo.par_iter()
                .map(|(i, spec)| {
                    if stop.load(Ordering::SeqCst) {
                        (*i, None)
                    } else {
                        (*i, Some(task.run(spec)))
                    }
                })
                .collect()
        });
        let mut interrupted = false;
        let mut first_err = None;
        for (i, r) in results {
            match r {
                None => interrupted = true,
                // Episodes after one the stop skipped are run again on resume, so that the log
                // holds every batch in plan order, as an uninterrupted run writes it.
                Some(_) if interrupted => {}
                Some(Err(e)) => {
                    if first_err.is_none() {
                        first_err = Some(e);
                    }
                }
                Some(Ok(ep)) => {
                    let episode = first + i as u64;
                    let info = EpisodeInfo {
                        episode,
                        iteration: self.state.iteration,
                        active: plan[i].active,
                        start_ns: self.state.clock_ns,
                        dt,
                    };
                    if ep.diverged {
                        self.state.diverged_episodes += 1;
                        obs.warning(
                            self.state.clock_ns,
                            &format!(
                                "episode {episode} diverged at step {}: truncated and flagged, return {:.3} kept",
                                ep.length, ep.ret
                            ),
                        );
                    }
                    obs.episode(&info, &ep)?;
                    self.state.clock_ns += (ep.length as f64 * dt * 1e9).round() as u64;
                    slots[i] =
                        Some(self.outcome(&ep, needs, Self::start_seed(&plan[i], i, starts))?);
                }
            }
        }
        if let Some(e) = first_err {
            self.state.pending = keep_pending(std::mem::take(slots));
            return Err(e);
        }
        if interrupted {
            self.state.pending = keep_pending(std::mem::take(slots));
            return Ok(RunEnd::Interrupted);
        }
        Ok(RunEnd::Finished)
    }

    /// One iteration of at most `count` rollouts. The plan names all `count`; with
    /// `--stop-error` they run `--samples` at a time, and the iteration stops sampling at the
    /// first prefix whose posterior is sure of the gradient. The decision is a function of the
    /// prefix's outcomes alone, so a resumed iteration takes the same prefix.
    fn iterate(
        &mut self,
        count: usize,
        obs: &mut dyn Observer,
        stop: &AtomicBool,
    ) -> Result<RunEnd, TrainError> {
        let starts = self.batch_starts(count)?;
        let planning = Instant::now();
        let plan =
            self.estimator
                .plan(&ctx(&self.state, &self.config, self.task, count, &starts))?;
        self.state.method_seconds += planning.elapsed().as_secs_f64();
        let mut slots: Vec<Option<Outcome>> = vec![None; plan.len()];
        for (i, o) in std::mem::take(&mut self.state.pending) {
            if i < slots.len() {
                slots[i] = Some(o);
            }
        }
        let stop_error = self.config.method.get().stop_error();
        let chunk = self.config.batch().max(1);
        let mut used = match stop_error {
            Some(_) => chunk.min(plan.len()),
            None => plan.len(),
        };
        let (est, outcomes) = loop {
            if self.run_slots(&plan, used, &starts, &mut slots, obs, stop)? == RunEnd::Interrupted {
                return Ok(RunEnd::Interrupted);
            }
            // The last round (every batch without --stop-error) moves the outcomes out; a
            // round that may grow again copies its prefix, as the slots stay for the next.
            let outcomes: Vec<Outcome> = if used == slots.len() {
                std::mem::take(&mut slots)
                    .into_iter()
                    .map(|o| o.expect("all slots filled"))
                    .collect()
            } else {
                slots[..used]
                    .iter()
                    .map(|o| o.clone().expect("all slots filled"))
                    .collect()
            };
            let estimating = Instant::now();
            let est: Estimate = self.estimator.estimate(
                &ctx(&self.state, &self.config, self.task, used, &starts),
                &plan[..used],
                &outcomes,
            )?;
            self.state.method_seconds += estimating.elapsed().as_secs_f64();
            let sure = stop_error.is_some_and(|f| est.is_sure(f));
            if used == plan.len() || sure {
                break (est, outcomes);
            }
            used = (used + chunk).min(plan.len());
        };
        let plan = &plan[..used];
        if est.gradient.iter().any(|v| !v.is_finite()) {
            return Err(TrainError::NonFinite {
                what: "gradient estimate",
                iteration: self.state.iteration,
            });
        }
        // Saved before anything changes, so that a state that cannot be saved stops the run
        // before this update.
        let updating = Instant::now();
        let saved = self.estimator.save_state()?;
        let gradient_norm = est.gradient.iter().map(|v| v * v).sum::<f64>().sqrt();
        match self.config.method.update() {
            Some(u) => u.apply(
                &mut self.state.policy,
                &est,
                &mut self.state.std_path,
                &mut self.state.momentum,
            ),
            // The estimate is the step (ARS; its policy has no stds to floor).
            None => update::apply_direct(&mut self.state.policy, &est),
        }
        if let Some(norm) = self.state.policy.normaliser.as_mut() {
            for o in &outcomes {
                norm.add(o.length, &o.feat_sum, &o.feat_sq);
            }
        }
        self.state.method_seconds += updating.elapsed().as_secs_f64();
        self.state.estimator = saved;
        self.state.rollouts += outcomes.len();
        self.state.env_steps += outcomes.iter().map(|o| o.length as u64).sum::<u64>();
        self.state.active_picks += plan.iter().filter(|p| p.active).count();
        self.state.iteration += 1;
        let last = self.state.rollouts >= self.config.run.budget;
        let eval_return = if self
            .state
            .iteration
            .is_multiple_of(self.config.eval.eval_every)
            || last
        {
            let (r, starts, diverged) = self.timed_evaluation(last)?;
            self.record_eval(r, starts, (est.bq_variance, est.return_mean), diverged, obs);
            Some(r)
        } else {
            None
        };
        if last || self.threshold_stop() {
            self.state.finished = true;
        }
        obs.iteration(&IterationReport {
            iteration: self.state.iteration,
            rollouts: self.state.rollouts,
            budget: self.config.run.budget,
            env_steps: self.state.env_steps,
            eval_return,
            bq_variance: est.bq_variance,
            bq_return: est.return_mean,
            gradient_norm,
            time_ns: self.state.clock_ns,
        })?;
        Ok(RunEnd::Finished)
    }
}

/// Mean and standard error (0 for fewer than two values).
fn mean_se(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    if x.len() < 2 {
        return (m, 0.0);
    }
    let v = x.iter().map(|r| (r - m) * (r - m)).sum::<f64>() / (n - 1.0);
    (m, (v / n).sqrt())
}

fn ctx<'a>(
    state: &'a TrainState,
    config: &TrainConfig,
    task: &'a dyn Task,
    count: usize,
    start_seeds: &'a [u64],
) -> PlanCtx<'a> {
    PlanCtx {
        policy: &state.policy,
        iteration: state.iteration,
        count,
        first_episode: state.rollouts as u64,
        seed: config.run.seed,
        horizon: task.horizon(),
        start_seeds,
        task: Some(task),
        start_block: config.run.start_block(),
        shared_starts: config.run.shared_starts,
    }
}

fn keep_pending(slots: Vec<Option<Outcome>>) -> Vec<(usize, Outcome)> {
    slots
        .into_iter()
        .enumerate()
        .filter_map(|(i, o)| o.map(|o| (i, o)))
        .collect()
}
