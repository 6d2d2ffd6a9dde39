//! The checkpoint as a validated document: before a run continues from `checkpoint.json`, every
//! vector length, index and counter is checked against the task and the configuration, so that
//! no content of the file can make the run panic, allocate without bound, or continue silently
//! from a state that no run could have reached.
//!
//! A checkpoint also carries a [`ModelStamp`] of the user's MJCF (`--model`): its absolute path
//! and a hash of its bytes and of every file it `<include>`s. Resuming on a model that changed
//! since is refused.

use policy::PolicyState;

pub use crate::checkpoint::{fnv1a64, ModelStamp};
use crate::checkpoint::{
    Checkpoint, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, OLDEST_CHECKPOINT_VERSION,
};
use crate::config::{Exploration, TrainConfig};
use crate::durable::is_segment_name;
use crate::estimator::{EstimatorState, Outcome, StateDims};
use crate::task::Task;

/// Largest counter a checkpoint may hold (exact in a JSON double, far from any overflow).
pub const MAX_COUNT: u64 = 1 << 53;

/// Check that the checkpoint at `path` belongs to the run configured by `config` (the thread
/// count aside, which is the resuming process's choice).
pub fn belongs_to(
    ckpt: &Checkpoint,
    config: &TrainConfig,
    path: &std::path::Path,
) -> Result<(), crate::error::TrainError> {
    if !ckpt.config.same_run(config) {
        return Err(crate::error::TrainError::Corrupt {
            path: path.to_path_buf(),
            what: "checkpoint of this run",
            reason: "its configuration differs from the run's config.json".into(),
        });
    }
    Ok(())
}

/// Check that the model of `config` is the one the checkpoint was written on.
pub fn check_model(ckpt: &Checkpoint, config: &TrainConfig) -> Result<(), String> {
    let Some(model) = &config.task.model else {
        return match &ckpt.model {
            None => Ok(()),
            Some(m) => Err(format!(
                "it was written on the model {} but the configuration has the built-in model",
                m.path.display()
            )),
        };
    };
    let stamp = ckpt.model.as_ref().ok_or_else(|| {
        format!(
            "it records no hash of the model {}, so the model cannot be checked",
            model.display()
        )
    })?;
    if &stamp.path != model {
        return Err(format!(
            "it was written on the model {} but the configuration names {}",
            stamp.path.display(),
            model.display()
        ));
    }
    let now = ModelStamp::of_file(model)
        .map_err(|e| format!("cannot read the model {}: {e}", model.display()))?;
    if now.fnv1a64 != stamp.fnv1a64 {
        return Err(format!(
            "the model {} changed since the run started (hash {} then, {} now); start a new run on it",
            model.display(),
            stamp.fnv1a64,
            now.fnv1a64
        ));
    }
    Ok(())
}

fn len_is(what: &str, v: &[f64], want: usize) -> Result<(), String> {
    if v.len() != want {
        return Err(format!("{what} has {} entries, expected {want}", v.len()));
    }
    finite(what, v)
}

fn finite(what: &str, v: &[f64]) -> Result<(), String> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!("{what}[{i}] is not finite"));
    }
    Ok(())
}

fn count(what: &str, v: u64) -> Result<(), String> {
    if v > MAX_COUNT {
        return Err(format!("{what} = {v} is out of range (at most 2^53)"));
    }
    Ok(())
}

/// The policy a fresh run of `config` on `task` starts from (its shape is what a checkpoint's
/// policy must have).
fn expected_policy(config: &TrainConfig, task: &dyn Task) -> PolicyState {
    config
        .method
        .initial_policy(task.action_dim(), task.feature_dim(), task.bias_feature())
}

fn check_policy(p: &PolicyState, config: &TrainConfig, task: &dyn Task) -> Result<(), String> {
    let e = expected_policy(config, task);
    if p.exploration != e.exploration
        || p.action_dim != e.action_dim
        || p.feature_dim != e.feature_dim
    {
        return Err(format!(
            "policy shape {}x{} ({} exploration) does not fit the task's {}x{} ({} exploration)",
            p.action_dim, p.feature_dim, p.exploration, e.action_dim, e.feature_dim, e.exploration
        ));
    }
    len_is("policy.mean", &p.mean, e.mean.len())?;
    len_is("policy.log_std", &p.log_std, e.log_std.len())?;
    match (&p.normaliser, &e.normaliser) {
        (None, None) => {}
        (Some(n), Some(want)) => {
            len_is("policy.normaliser.sum", &n.sum, want.sum.len())?;
            len_is("policy.normaliser.sum_sq", &n.sum_sq, want.sum_sq.len())?;
            if !(n.count.is_finite() && n.count >= 0.0) {
                return Err(format!(
                    "policy.normaliser.count {} is not a count",
                    n.count
                ));
            }
            if let Some(k) = n.sum_sq.iter().position(|&q| q < 0.0) {
                return Err(format!(
                    "policy.normaliser.sum_sq[{k}] is negative ({}), not a sum of squares",
                    crate::bounds::shown(n.sum_sq[k])
                ));
            }
            // Cauchy–Schwarz: (Σx)² ≤ n Σx² for the n steps summed (with rounding room).
            if let Some(k) = (0..n.sum.len())
                .find(|&k| n.sum[k] * n.sum[k] > n.count * n.sum_sq[k] * (1.0 + 1e-9) + 1e-9)
            {
                return Err(format!(
                    "policy.normaliser.sum[{k}]² exceeds count × sum_sq[{k}]: no {} steps have these sums",
                    crate::bounds::shown(n.count)
                ));
            }
            if n.bias != want.bias {
                return Err(format!(
                    "policy.normaliser.bias is {:?}, the task's constant feature is {:?}",
                    n.bias, want.bias
                ));
            }
        }
        (Some(_), None) => {
            let m = config.method();
            return Err(format!(
                "policy has a feature normaliser, which {m} uses only with --normalise-features"
            ));
        }
        (None, Some(_)) => {
            return Err(format!(
                "policy has no feature normaliser, which this run's {} needs",
                config.method()
            ))
        }
    }
    Ok(())
}

fn check_outcome(
    i: usize,
    o: &Outcome,
    config: &TrainConfig,
    task: &dyn Task,
) -> Result<(), String> {
    let (a, f, h) = (task.action_dim(), task.feature_dim(), task.horizon());
    let what = |field: &str| format!("pending outcome {i}: {field}");
    if o.length > h {
        return Err(format!(
            "{} {} exceeds the horizon {h}",
            what("length"),
            o.length
        ));
    }
    if !o.ret.is_finite() {
        return Err(format!("{} is not finite", what("return")));
    }
    let optional = |field: &str, v: &[f64], want: usize| {
        if v.is_empty() {
            Ok(())
        } else {
            len_is(&what(field), v, want)
        }
    };
    // Only action exploration keeps path scores and feature Gram matrices.
    let (score_len, fisher_len) = match config.exploration() {
        Exploration::Action => (a * f + a, f * f),
        Exploration::Parameter => (0, 0),
    };
    optional("score", &o.score, score_len)?;
    optional("fisher", &o.fisher, fisher_len)?;
    optional("feat_sum", &o.feat_sum, f)?;
    optional("feat_sq", &o.feat_sq, f)?;
    if o.features.len() > h * f || !o.features.len().is_multiple_of(f.max(1)) {
        return Err(format!(
            "{} has {} entries, not a whole number of steps of {f} features within the horizon",
            what("features"),
            o.features.len()
        ));
    }
    finite(&what("features"), &o.features)?;
    // What the estimators index without checking: the score and feature sums they need.
    if config.exploration() == Exploration::Action && (o.score.is_empty() || o.fisher.is_empty()) {
        return Err(format!("{} and fisher are missing", what("score")));
    }
    if config.method.get().normalises_features() && (o.feat_sum.is_empty() || o.feat_sq.is_empty())
    {
        return Err(format!("{} and feat_sq are missing", what("feat_sum")));
    }
    Ok(())
}

/// The estimator state against the method of `config` (the estimator it builds must keep that
/// kind of state) and the sizes of `task`: lengths, capacity of the reuse window, finiteness.
fn check_estimator(
    state: &EstimatorState,
    config: &TrainConfig,
    task: &dyn Task,
) -> Result<(), String> {
    let dims = StateDims {
        n_weights: config
            .method
            .get()
            .policy()
            .n_weights(task.action_dim(), task.feature_dim()),
        feature_dim: task.feature_dim(),
        horizon: task.horizon(),
    };
    config
        .method
        .build()
        .load_state(state.clone(), &dims)
        .map_err(|e| e.to_string())
}

/// The counters against each other and the curve, as the loop keeps them: every update uses
/// between one and a batch of rollouts; the curve has the evaluation before the first update,
/// one every `eval_every` updates and at most one more at the budget's end; each evaluation
/// runs between the screen's and the full set's episodes; ars's normaliser has counted every
/// learning step.
fn check_counters(c: &TrainConfig, s: &crate::checkpoint::TrainState) -> Result<(), String> {
    let batch = c.method.get().max_batch() as u64;
    if s.rollouts as u64 > s.iteration as u64 * batch {
        return Err(format!(
            "rollouts {} exceed iteration {} × batch {batch} (an update uses at most a batch)",
            s.rollouts, s.iteration
        ));
    }
    let n = s.curve.len();
    if n == 0 {
        if s.iteration > 0 || s.eval_episodes > 0 {
            return Err("the curve is empty but updates or evaluations were made".into());
        }
    } else {
        let every = c.eval.eval_every.max(1);
        let base = 1 + s.iteration / every;
        let extra = !s.iteration.is_multiple_of(every) && s.iteration > 0;
        if n != base && !(extra && n == base + 1) {
            return Err(format!(
                "the curve has {n} evaluations, but {} updates with one every {every} make {base}{}",
                s.iteration,
                if extra {
                    format!(" or {}", base + 1)
                } else {
                    String::new()
                }
            ));
        }
        if s.curve[0].rollouts != 0 {
            return Err("the curve's first evaluation is not at 0 rollouts".into());
        }
        let full = c.eval.eval_episodes as u64;
        // With a screen of k < full starts, an evaluation runs its first stage at least.
        let least = match c.eval.screen_episodes as u64 {
            0 => full,
            k => k.min(full),
        };
        let (lo, hi) = (n as u64 * least, n as u64 * full);
        if (s.eval_episodes as u64) < lo || s.eval_episodes as u64 > hi {
            return Err(format!(
                "eval_episodes {} do not fit {n} evaluations of at most {full} episodes",
                s.eval_episodes
            ));
        }
    }
    if let Some(norm) = &s.policy.normaliser {
        if norm.count != s.env_steps as f64 {
            return Err(format!(
                "policy.normaliser.count {} is not env_steps {} (it counts every learning step)",
                crate::bounds::shown(norm.count),
                s.env_steps
            ));
        }
    }
    Ok(())
}

/// Check a checkpoint against the run it claims to continue: its format, the policy's shape,
/// the pending outcomes, the estimator state and every counter and invariant. The error says
/// what is wrong; the caller names the file.
pub fn validate(ckpt: &Checkpoint, task: &dyn Task) -> Result<(), String> {
    if ckpt.format != CHECKPOINT_FORMAT
        || !(OLDEST_CHECKPOINT_VERSION..=CHECKPOINT_VERSION).contains(&ckpt.version)
    {
        return Err(format!(
            "format {} v{} is not {CHECKPOINT_FORMAT} v{OLDEST_CHECKPOINT_VERSION} to v{CHECKPOINT_VERSION}",
            ckpt.format, ckpt.version
        ));
    }
    // --threads is the resuming process's choice, not the checkpoint's.
    let mut config = ckpt.config.clone();
    config.run.threads = 1;
    let c = &config;
    let s = &ckpt.state;
    c.validate_numbers()
        .map_err(|e| format!("its configuration: {e}"))?;
    crate::bounds::check_controller(
        c.method.get().policy(),
        task.action_dim(),
        task.feature_dim(),
        &task.model_label(),
    )
    .map_err(|e| format!("its configuration: {e}"))?;
    check_policy(&s.policy, c, task)?;
    if !s.std_path.is_empty() {
        len_is("std_path", &s.std_path, s.policy.mean.len())?;
    }
    if !s.momentum.is_empty() {
        len_is("momentum", &s.momentum, 2 * s.policy.theta().len())?;
    }
    for (what, v) in [
        ("iteration", s.iteration as u64),
        ("rollouts", s.rollouts as u64),
        ("env_steps", s.env_steps),
        ("eval_episodes", s.eval_episodes as u64),
        ("eval_env_steps", s.eval_env_steps),
        ("clock_ns", s.clock_ns),
        ("log_clock_ns", s.log_clock_ns),
        ("diverged_episodes", s.diverged_episodes as u64),
        ("active_picks", s.active_picks as u64),
    ] {
        count(what, v)?;
    }
    if s.rollouts > c.run.budget {
        return Err(format!(
            "rollouts {} exceed the budget {}",
            s.rollouts, c.run.budget
        ));
    }
    if s.iteration > s.rollouts {
        return Err(format!(
            "iteration {} exceeds rollouts {} (every update uses at least one rollout)",
            s.iteration, s.rollouts
        ));
    }
    let h = task.horizon() as u64;
    if s.env_steps > s.rollouts as u64 * h {
        return Err(format!(
            "env_steps {} exceed rollouts {} × horizon {h}",
            s.env_steps, s.rollouts
        ));
    }
    if s.eval_env_steps > s.eval_episodes as u64 * h {
        return Err(format!(
            "eval_env_steps {} exceed eval_episodes {} × horizon {h}",
            s.eval_env_steps, s.eval_episodes
        ));
    }
    if s.active_picks > s.rollouts || s.diverged_episodes > s.rollouts + s.pending.len() {
        return Err("active_picks or diverged_episodes exceed the rollouts".into());
    }
    if let Some(r) = s.rollouts_to_threshold {
        if r > s.rollouts {
            return Err(format!(
                "rollouts_to_threshold {r} exceeds rollouts {}",
                s.rollouts
            ));
        }
    }
    let mut last = 0;
    for (i, p) in s.curve.iter().enumerate() {
        if p.rollouts < last || p.rollouts > s.rollouts || p.env_steps > s.env_steps {
            return Err(format!(
                "curve point {i} (rollouts {}) is out of order or beyond the run",
                p.rollouts
            ));
        }
        last = p.rollouts;
        if !p.eval_return.is_finite()
            || p.bq_variance.is_some_and(|v| !v.is_finite())
            || p.bq_return.is_some_and(|v| !v.is_finite())
        {
            return Err(format!("curve point {i} is not finite"));
        }
    }
    if s.iteration > 0 && s.curve.is_empty() {
        return Err("the curve is empty after updates".into());
    }
    check_counters(c, s)?;
    let batch = c.method.get().max_batch();
    let mut prev = None;
    for (k, (i, o)) in s.pending.iter().enumerate() {
        if *i >= batch || prev.is_some_and(|p| p >= *i) {
            return Err(format!(
                "pending outcome {k} has position {i}, not increasing within the batch of {batch}"
            ));
        }
        prev = Some(*i);
        check_outcome(*i, o, c, task)?;
    }
    if s.finished && !s.pending.is_empty() {
        return Err("a finished run has a pending batch".into());
    }
    for (name, v) in [
        ("wall_seconds", s.wall_seconds),
        ("method_seconds", s.method_seconds),
        ("eval_seconds", s.eval_seconds),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(format!("{name} {v} is not a duration"));
        }
    }
    check_estimator(&s.estimator, c, task)?;
    if let Some(mark) = &ckpt.log {
        if !is_segment_name(&mark.segment) {
            return Err(format!(
                "log segment {:?} is not a log file name of the run folder",
                mark.segment
            ));
        }
    }
    Ok(())
}
