//! Policy-gradient estimators behind one trait, so that new ones (`off-bpg-se`,
//! rollout reuse) plug in as new files.
//!
//! An iteration is: [`Estimator::plan`] names the episodes of the batch (their exploration
//! noise), the trainer runs them (in parallel), then [`Estimator::estimate`] turns the outcomes
//! into a gradient. A plan may depend on the policy and on earlier batches but never on the
//! returns of its own batch: Bayesian-quadrature variance does not depend on returns, so
//! Off-BPG picks all M samples of an iteration before any is run.
//!
//! Every estimator works on the batch's standardised returns (baseline and scale)
//! and returns the gradient as Σ c_i u_i in θ coordinates together with G⁻¹ g.

pub mod ars;
pub mod bpg;
pub mod bq;
pub mod cmaes;
pub mod design;
pub mod mc;
pub mod method;
pub mod registry;
pub mod reuse;
pub mod sampler;
pub mod se;

use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::bounds::{self, MAX_SAMPLES};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::seeds::{stream, stream_seed, Purpose};
use crate::stats::standardise;
use crate::task::NoiseSeq;
use crate::vocab::Exploration;
use policy::ControllerClass;
use policy::FisherOp;
use policy::PolicyState;

/// The batch of a gradient method: its size and where the exploration noise enters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatchSettings {
    /// Rollouts per update (M).
    pub samples: usize,
    /// Where exploration noise enters.
    pub exploration: Exploration,
    /// Controller class of the batch's controllers (`--policy`: linear, tanh-servo,
    /// gain-schedule:K, mlp:H); classes other than linear need parameter exploration.
    pub policy: ControllerClass,
    /// Run the batch as mirrored pairs ε, −ε, each pair from one start state of its own
    /// (absent in configs written before it existed: off).
    #[serde(default)]
    pub paired_starts: bool,
    /// Controllers act on normalised features, each shifted and scaled by the running mean
    /// and std of every learning step seen so far (ARS V2's normaliser; the weights and
    /// their exploration live in the normalised units). Linear controllers in parameter
    /// exploration only (absent in configs written before it existed: off).
    #[serde(default)]
    pub normalise_features: bool,
}

impl BatchSettings {
    /// `samples` rollouts per update in parameter exploration, of the task's class.
    pub fn of_task(samples: usize, d: &EnvDefaults) -> Self {
        BatchSettings {
            samples,
            exploration: Exploration::Parameter,
            policy: d.policy,
            paired_starts: false,
            normalise_features: false,
        }
    }

    /// At least two rollouts (the batch is its own baseline), at most [`MAX_SAMPLES`].
    pub fn validate(&self) -> Result<(), TrainError> {
        if self.samples == 1 {
            return Err(TrainError::invalid(
                "--samples",
                1,
                "a baseline needs at least 2 rollouts per update",
            ));
        }
        bounds::count("--samples", self.samples, 1, MAX_SAMPLES)?;
        if !self.policy.is_linear() && self.exploration != Exploration::Parameter {
            return Err(TrainError::invalid(
                "--policy",
                self.policy,
                "controller classes other than linear need parameter exploration",
            ));
        }
        if self.paired_starts && self.exploration != Exploration::Parameter {
            return Err(TrainError::invalid(
                "--paired-starts",
                self.exploration.name(),
                "mirrored pairs are pairs of controllers: they need parameter exploration",
            ));
        }
        match self.normaliser_conflict(0) {
            Some(e) if self.normalise_features => Err(e),
            _ => Ok(()),
        }
    }

    /// Why a feature normaliser cannot run with this batch and `reuse` past rollouts, if it
    /// cannot: it folds into linear controllers' weights, which must keep their meaning.
    pub fn normaliser_conflict(&self, reuse: usize) -> Option<TrainError> {
        let (value, reason) = if self.exploration != Exploration::Parameter {
            (
                self.exploration.name().to_string(),
                "the normaliser is folded into the controller's weights: it needs parameter exploration",
            )
        } else if !self.policy.is_linear() {
            (
                self.policy.to_string(),
                "the normaliser folds into linear controllers only",
            )
        } else if reuse > 0 {
            (
                format!("with --reuse {reuse}"),
                "the normaliser changes what a past rollout's weights mean: add --reuse 0 or \
                 --normalise-features=false",
            )
        } else {
            return None;
        };
        Some(TrainError::invalid("--normalise-features", value, reason))
    }

    /// Refuse anything but parameter exploration (methods whose samples are controllers).
    pub fn parameter_only(&self, method: &'static str) -> Result<(), TrainError> {
        if self.exploration != Exploration::Parameter {
            return Err(TrainError::Unsupported {
                method: method.into(),
                exploration: self.exploration.name().into(),
            });
        }
        Ok(())
    }
}

/// The flags of [`BatchSettings`] (`train` and `compare`).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Batch")]
pub struct BatchArgs {
    /// Rollouts per policy update, M (off-bpg, bpg, mc, off-bpg-se) [default: per task and
    /// method, 5; on the reacher off-bpg-se 3 at thresholds up to −5 and bpg 6 above; on
    /// arm7 off-bpg and bpg 7, on a user's arm (reach) off-bpg 7].
    #[arg(long, value_name = "M")]
    pub samples: Option<usize>,
    /// Where exploration noise enters: parameter (w ~ N(m, s²) per episode) or action
    /// (a = Wφ + σ ⊙ ε per step; off-bpg, bpg, mc) [default: parameter].
    #[arg(long, value_name = "parameter|action")]
    pub exploration: Option<Exploration>,
    /// Controller class on the features: linear (a = W φ), diagonal-servo (each joint's
    /// action from its own error, its own velocity and a bias: 3 weights per joint, on
    /// joint-servo or jacobian-transpose features), tanh-servo (b·tanh(W φ / b)),
    /// gain-schedule:K (servo gains scheduled by K RBFs in time, ProMP-style), mlp:H (servo
    /// plus a tanh layer of H units); all but linear need parameter exploration (ars is
    /// linear) [default: diagonal-servo on the reacher and the arms, linear on the pendulum].
    #[arg(long, value_name = "CLASS")]
    pub policy: Option<ControllerClass>,
    /// Run each batch as mirrored pairs ε, −ε, both of a pair from one start state and each
    /// pair from its own: the start's effect on the return cancels out of the gradient's mean
    /// block, without tying the batch to one start as --shared-starts does (with it, every
    /// pair starts from the batch's one start; off-bpg, bpg, mc; parameter exploration,
    /// without --reuse).
    #[arg(long)]
    pub paired_starts: bool,
    /// Normalise the controller's features by the running mean and std of every learning
    /// step so far, as ARS does (the mean and stds are then in normalised units; raw
    /// features such as the pendulum's differ in scale by an order of magnitude); off-bpg,
    /// bpg, mc, off-bpg-se and cma-es; linear controllers in parameter exploration, without
    /// --reuse; =false turns it off [default: per task and method, on for off-bpg, bpg, mc
    /// and cma-es on the pendulum].
    #[arg(long, value_name = "BOOL", num_args = 0..=1, require_equals = true,
          default_missing_value = "true")]
    pub normalise_features: Option<bool>,
}

/// One planned episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Planned {
    /// Exploration coordinates: ε of the parameters (w = m + s ⊙ ε), ARS's signed direction,
    /// or (action exploration) the chosen noise sequence; empty for seeded action noise.
    pub eps: Vec<f64>,
    /// Raw controller weights (before any normaliser).
    pub weights: Vec<f64>,
    /// Action noise (action exploration only).
    pub noise: Option<NoiseSeq>,
    /// Chosen by the active sampler rather than drawn from the policy.
    pub active: bool,
    /// Start from the start state of the batch's episode with this index (the first of a
    /// mirrored pair); None: the episode's own start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_of: Option<usize>,
    /// Start from the start state of this seed, chosen by the plan (`--start-pool`); None:
    /// the start the trainer gives the slot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_seed: Option<u64>,
}

/// What the estimators keep of one episode (also stored for an interrupted batch).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    pub ret: f64,
    pub length: usize,
    pub terminated: bool,
    pub truncated: bool,
    pub diverged: bool,
    /// Path score ∇_θ log p(x; θ) (action exploration).
    pub score: Vec<f64>,
    /// Σ_t φ_t φ_tᵀ, row-major (action exploration).
    pub fisher: Vec<f64>,
    /// Per-feature Σ_t φ_t and Σ_t φ_t² (ARS's normaliser).
    pub feat_sum: Vec<f64>,
    pub feat_sq: Vec<f64>,
    /// Features of every step (kept only when an estimator asks, e.g. to predict scores).
    pub features: Vec<f64>,
    /// The episode's start state as a vector (kept only when an estimator models the start).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub start: Vec<f64>,
}

/// Which per-episode statistics an estimator needs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Needs {
    pub score: bool,
    pub features: bool,
    /// The start state's vector ([`Outcome::start`]).
    pub start: bool,
}

/// A gradient estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// E[∇η | D] in θ coordinates, or for a `direct` estimator the step itself.
    pub gradient: Vec<f64>,
    /// G⁻¹ g (None when there is no Fisher metric).
    pub natural: Option<Vec<f64>>,
    /// The BQ variance of the gradient (Bayesian estimators).
    pub bq_variance: Option<f64>,
    /// The posterior's expected squared error of the gradient in the Fisher metric,
    /// E[|∇η − g|²_{G⁻¹} | D], in the units of g (Bayesian estimators; used by `natural-bq`).
    pub error_sq: Option<f64>,
    /// The posterior mean of the policy's expected return, in the task's return units
    /// (Bayesian estimators): the batch's returns corrected for where the design put its
    /// samples ([`bq::return_mean`]).
    pub return_mean: Option<f64>,
    /// `gradient` is already the update (ARS).
    pub direct: bool,
}

impl Estimate {
    /// The posterior is sure of the gradient to within `fraction`: its expected squared error
    /// is at most `fraction` times the squared norm, e ≤ f gᵀG⁻¹g, both in the Fisher metric
    /// (false without a posterior or a metric, and for a zero gradient).
    pub fn is_sure(&self, fraction: f64) -> bool {
        let (Some(e), Some(q)) = (self.error_sq, self.fisher_norm_sq()) else {
            return false;
        };
        e.is_finite() && q.is_finite() && q > 0.0 && e <= fraction * q
    }

    /// The squared Fisher norm of the gradient, gᵀG⁻¹g (None without a metric).
    pub fn fisher_norm_sq(&self) -> Option<f64> {
        let nat = self.natural.as_ref()?;
        Some(self.gradient.iter().zip(nat).map(|(a, b)| a * b).sum())
    }
}

/// The context of one plan.
#[derive(Clone, Copy)]
pub struct PlanCtx<'a> {
    pub policy: &'a PolicyState,
    pub iteration: usize,
    /// Episodes in this batch.
    pub count: usize,
    /// Global index of the batch's first learning episode.
    pub first_episode: u64,
    pub seed: u64,
    /// Maximum episode length.
    pub horizon: usize,
    /// The start seed of each slot of the batch, as the trainer would run it without a
    /// [`Planned::start_seed`] (shared, stratified or one of its own); empty where unknown.
    pub start_seeds: &'a [u64],
    /// The task, for the start states of candidate seeds (None where unknown).
    pub task: Option<&'a dyn crate::task::Task>,
    /// Blocks of this many consecutive episodes share a start (`--start-block`), and the
    /// estimators centre each block's returns on its own mean (0: no blocks).
    pub start_block: usize,
    /// The episodes of a batch share one start (`--shared-starts`): rollouts reused from past
    /// batches, each from another start, enter centred on their own batch's mean.
    pub shared_starts: bool,
}

impl std::fmt::Debug for PlanCtx<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlanCtx")
            .field("iteration", &self.iteration)
            .field("count", &self.count)
            .field("first_episode", &self.first_episode)
            .field("seed", &self.seed)
            .field("horizon", &self.horizon)
            .field("start_seeds", &self.start_seeds)
            .field("start_block", &self.start_block)
            .field("shared_starts", &self.shared_starts)
            .field("task", &self.task.map(|t| t.name().to_string()))
            .finish_non_exhaustive()
    }
}

/// A policy-gradient estimator.
pub trait Estimator: Send {
    /// The method's command-line name.
    fn name(&self) -> &'static str;
    /// Per-episode statistics needed by `estimate`.
    fn needs(&self) -> Needs;
    /// The episodes of the next batch.
    fn plan(&mut self, ctx: &PlanCtx<'_>) -> Result<Vec<Planned>, TrainError>;
    /// The gradient from the batch's outcomes (same order as the plan).
    fn estimate(
        &mut self,
        ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
    ) -> Result<Estimate, TrainError>;
    /// State carried between iterations, for the checkpoint. Fails rather than save a state
    /// that could not be restored exactly (a non-finite number has no JSON form).
    fn save_state(&self) -> Result<EstimatorState, TrainError> {
        Ok(EstimatorState::Stateless)
    }
    /// Restore what `save_state` gave. A state of another estimator, or one that does not fit
    /// `dims`, is an error: the estimator is never reset to its initial state instead.
    fn load_state(&mut self, state: EstimatorState, _dims: &StateDims) -> Result<(), TrainError> {
        match state {
            EstimatorState::Stateless => Ok(()),
            other => Err(wrong_kind(self.name(), "stateless", &other)),
        }
    }
}

/// What an estimator carries from one update to the next, as saved in the checkpoint
/// (`"kind"` names the variant, the variant's fields sit beside it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum EstimatorState {
    /// Nothing (`mc`, `ars`).
    Stateless,
    /// `bpg` / `off-bpg` without reuse: the features of the last batch.
    LastBatch(bpg::LastBatch),
    /// `bpg` / `off-bpg` with `--reuse`: the window of past rollouts.
    Reuse(reuse::Memory),
    /// `off-bpg-se`: the reuse window and the last hyperparameters.
    Se(se::SeState),
    /// `cma-es`: step size, evolution paths and covariance matrix.
    CmaEs(cmaes::CmaState),
}

/// The sizes a saved state must fit: those of the policy and the task it continues on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateDims {
    /// Controller weights (the length of every stored weight vector and length-scale list).
    pub n_weights: usize,
    /// Features per step.
    pub feature_dim: usize,
    /// Maximum episode length.
    pub horizon: usize,
}

impl StateDims {
    /// The sizes of `policy` with episodes of at most `horizon` steps.
    pub fn of(policy: &PolicyState, horizon: usize) -> Self {
        StateDims {
            n_weights: policy.n_weights(),
            feature_dim: policy.feature_dim,
            horizon,
        }
    }
}

impl EstimatorState {
    /// The variant's name, as written in the checkpoint.
    pub fn kind(&self) -> &'static str {
        match self {
            EstimatorState::Stateless => "stateless",
            EstimatorState::LastBatch(_) => "last-batch",
            EstimatorState::Reuse(_) => "reuse",
            EstimatorState::Se(_) => "se",
            EstimatorState::CmaEs(_) => "cma-es",
        }
    }

    /// Every number is finite (JSON cannot hold the others, so they would not survive a save).
    pub fn check_finite(&self) -> Result<(), String> {
        match self {
            EstimatorState::Stateless => Ok(()),
            EstimatorState::LastBatch(b) => b
                .features
                .iter()
                .enumerate()
                .try_for_each(|(i, v)| finite(&format!("features of episode {i}"), v)),
            EstimatorState::Reuse(m) => m.check_finite(),
            EstimatorState::Se(s) => s.check_finite(),
            EstimatorState::CmaEs(s) => s.check_finite(),
        }
    }
}

/// `v` holds only finite numbers.
pub(crate) fn finite(what: &str, v: &[f64]) -> Result<(), String> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(format!("{what}[{i}] is not finite")),
        None => Ok(()),
    }
}

/// The error for a saved state of the wrong kind: names the kind the estimator keeps and the
/// kind found.
pub(crate) fn wrong_kind(
    method: &'static str,
    keeps: &'static str,
    found: &EstimatorState,
) -> TrainError {
    TrainError::EstimatorState {
        method,
        reason: format!(
            "it keeps `{keeps}` state but was given `{}` state",
            found.kind()
        ),
    }
}

/// A state problem of `method` as the crate's error.
pub(crate) fn state_error(method: &'static str, reason: String) -> TrainError {
    TrainError::EstimatorState { method, reason }
}

/// `Estimator::save_state` for a state that must be finite to be saved.
pub(crate) fn save_checked(
    method: &'static str,
    state: EstimatorState,
) -> Result<EstimatorState, TrainError> {
    state
        .check_finite()
        .map_err(|reason| state_error(method, reason))?;
    Ok(state)
}

/// Passive exploration drawn from the policy: ε ~ N(0, I) per episode (parameter space) or a
/// seeded action-noise stream per episode (action space).
pub(crate) fn passive_plan(ctx: &PlanCtx<'_>) -> Vec<Planned> {
    let p = ctx.policy;
    (0..ctx.count)
        .map(|i| {
            let ep = ctx.first_episode + i as u64;
            match p.exploration {
                Exploration::Parameter => {
                    let mut rng = stream(ctx.seed, Purpose::Explore, ep);
                    let eps: Vec<f64> = (0..p.n_weights())
                        .map(|_| StandardNormal.sample(&mut rng))
                        .collect();
                    let weights = parameter_weights(p, &eps, &p.std());
                    Planned {
                        eps,
                        weights,
                        noise: None,
                        active: false,
                        start_of: None,
                        start_seed: None,
                    }
                }
                Exploration::Action => Planned {
                    eps: Vec::new(),
                    weights: p.mean.clone(),
                    noise: Some(NoiseSeq::Seeded(stream_seed(
                        ctx.seed,
                        Purpose::Explore,
                        ep,
                    ))),
                    active: false,
                    start_of: None,
                    start_seed: None,
                },
            }
        })
        .collect()
}

/// Raw weights w = m + s ⊙ ε for the exploration coordinates ε (before any normaliser).
fn parameter_weights(p: &PolicyState, eps: &[f64], std: &[f64]) -> Vec<f64> {
    p.mean
        .iter()
        .zip(eps)
        .zip(std)
        .map(|((m, e), s)| m + s * e)
        .collect()
}

/// The plan for actively picked ε vectors (parameter exploration): w = m + s ⊙ ε.
pub(crate) fn active_parameter_plan(p: &PolicyState, picks: Vec<Vec<f64>>) -> Vec<Planned> {
    let std = p.std();
    picks
        .into_iter()
        .map(|eps| Planned {
            weights: parameter_weights(p, &eps, &std),
            eps,
            noise: None,
            active: true,
            start_of: None,
            start_seed: None,
        })
        .collect()
}

/// Make `plan` a batch of mirrored pairs on common starts (`--paired-starts`): the second
/// episode of each pair runs −ε of the first, and both start from the first's start state. An
/// odd batch ends with an unpaired episode on its own start. Draws of a passive plan at the
/// second places are replaced (their stream is still read, so the first places are the draws
/// an unpaired batch makes).
pub(crate) fn pair_up(p: &PolicyState, plan: &mut [Planned]) {
    let std = p.std();
    for i in (1..plan.len()).step_by(2) {
        let eps: Vec<f64> = plan[i - 1].eps.iter().map(|e| -e).collect();
        plan[i].weights = parameter_weights(p, &eps, &std);
        plan[i].eps = eps;
    }
    mark_pairs(plan);
}

/// Mark the places 2k and 2k + 1 of `plan` as a pair on the start of place 2k (a plan already
/// made of mirrored pairs).
pub(crate) fn mark_pairs(plan: &mut [Planned]) {
    let whole = plan.len() - plan.len() % 2;
    for (i, planned) in plan.iter_mut().enumerate().take(whole) {
        planned.start_of = Some(i - i % 2);
    }
}

/// A gp-core error as the crate's error.
pub(crate) fn gp(e: gp_core::GpError) -> TrainError {
    TrainError::Gp(e)
}

/// θ-space scores, whitened scores and the Fisher operator of a batch.
pub(crate) struct ScoreBatch {
    pub u: Vec<Vec<f64>>,
    pub uw: Vec<Vec<f64>>,
    pub op: FisherOp,
}

pub(crate) fn score_batch(
    policy: &PolicyState,
    plan: &[Planned],
    outcomes: &[Outcome],
    damping: f64,
) -> Result<ScoreBatch, TrainError> {
    match policy.exploration {
        Exploration::Parameter => {
            let s = policy.std();
            let u = plan
                .iter()
                .map(|p| policy::parameter_score(&p.eps, &s))
                .collect();
            let uw = plan
                .iter()
                .map(|p| policy::parameter_whitened(&p.eps))
                .collect();
            Ok(ScoreBatch {
                u,
                uw,
                op: FisherOp::parameter(&s),
            })
        }
        Exploration::Action => {
            let op = FisherOp::action(
                policy,
                outcomes.iter().map(|o| (o.fisher.as_slice(), o.length)),
                damping,
            )?;
            let u: Vec<Vec<f64>> = outcomes.iter().map(|o| o.score.clone()).collect();
            let uw = u.iter().map(|x| op.whiten(x)).collect();
            Ok(ScoreBatch { u, uw, op })
        }
    }
}

/// g = Σ c_i u_i, with G⁻¹ g.
pub(crate) fn combine(
    batch: &ScoreBatch,
    c: &[f64],
    bq_variance: Option<f64>,
    error_sq: Option<f64>,
) -> Estimate {
    let dim = batch.u.first().map_or(0, Vec::len);
    let mut g = vec![0.0; dim];
    for (ci, ui) in c.iter().zip(&batch.u) {
        for (gk, uk) in g.iter_mut().zip(ui) {
            *gk += ci * uk;
        }
    }
    let natural = batch.op.solve(&g);
    Estimate {
        gradient: g,
        natural: Some(natural),
        bq_variance,
        error_sq,
        return_mean: None,
        direct: false,
    }
}

/// Standardised returns of a batch: centred on the batch's mean, or with blocks of shared
/// starts (`block` ≥ 2) on each block's own, so that what a block's start adds to all of its
/// returns does not enter the estimate; then scaled to unit standard deviation.
pub(crate) fn batch_returns(outcomes: &[Outcome], block: usize) -> Vec<f64> {
    let mut r: Vec<f64> = outcomes.iter().map(|o| o.ret).collect();
    if block >= 2 {
        for chunk in r.chunks_mut(block) {
            let m = chunk.iter().sum::<f64>() / chunk.len() as f64;
            chunk.iter_mut().for_each(|v| *v -= m);
        }
    }
    standardise(&r)
}

/// Damping of the action-space Fisher used by the estimators (relative to its mean diagonal).
pub(crate) const ACTION_DAMPING: f64 = 1e-3;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Method, TrainConfig};

    #[test]
    fn blocks_of_shared_starts_centre_their_returns_on_their_own_mean() {
        let o = |r: f64| Outcome {
            ret: r,
            ..Outcome::default()
        };
        // two blocks whose starts differ by 100: within each, the same spread
        let batch: Vec<Outcome> = [1.0, 2.0, 3.0, 101.0, 102.0, 103.0].map(o).to_vec();
        let r = batch_returns(&batch, 3);
        assert_eq!(&r[..3], &r[3..], "{r:?}");
        assert!(r[0] < 0.0 && r[1].abs() < 1e-12 && r[2] > 0.0, "{r:?}");
        let sd = (r.iter().map(|v| v * v).sum::<f64>() / 6.0).sqrt();
        assert!((sd - 1.0).abs() < 1e-12, "{sd}");
        // without blocks the start's offset is most of the spread
        let whole = batch_returns(&batch, 0);
        assert!(whole[3] > 0.0 && whole[2] < 0.0, "{whole:?}");
        // a last, shorter block is centred on its own
        let r = batch_returns(&batch[..5], 3);
        assert!((r[3] + r[4]).abs() < 1e-12, "{r:?}");
    }

    const DIMS: StateDims = StateDims {
        n_weights: 3,
        feature_dim: 3,
        horizon: 10,
    };

    fn config(method: Method, reuse: usize) -> TrainConfig {
        let mut c = TrainConfig::defaults("pendulum", method).unwrap();
        // the pendulum's feature normaliser and bpg's passive design have tests of their own
        // (tests/loop.rs, resolve, mc), and --reuse excludes the design
        c.set_if_applies("normalise_features", false);
        c.set_if_applies(
            "passive_design",
            crate::estimator::design::PassiveDesign::Random,
        );
        // Each method takes the settings it has.
        let flags = serde_json::json!({
            "exploration": "parameter", "reuse": reuse, "samples": 4, "ars_directions": 2,
            "ars_top": 2, "sampler_starts": 2, "sampler_steps": 5,
        });
        c.overlay(flags.as_object().unwrap(), false).unwrap();
        c.validate().unwrap();
        c
    }

    fn reuse_of(c: &TrainConfig) -> usize {
        c.leaves()
            .get("reuse")
            .and_then(|v| v.as_u64())
            .unwrap_or(0) as usize
    }

    fn policy(c: &TrainConfig) -> PolicyState {
        c.method.initial_policy(1, 3, None)
    }

    fn ctx<'a>(p: &'a PolicyState, iteration: usize, count: usize) -> PlanCtx<'a> {
        PlanCtx {
            policy: p,
            iteration,
            count,
            first_episode: (iteration * count) as u64,
            seed: 7,
            horizon: DIMS.horizon,
            start_seeds: &[],
            start_block: 0,
            shared_starts: false,
            task: None,
        }
    }

    /// A deterministic stand-in for a rollout: the return of a quadratic bowl at the weights.
    fn outcomes(plan: &[Planned]) -> Vec<Outcome> {
        plan.iter()
            .map(|p| Outcome {
                ret: -p
                    .weights
                    .iter()
                    .enumerate()
                    .map(|(k, w)| (w - 0.3 * k as f64).powi(2))
                    .sum::<f64>(),
                length: 1,
                feat_sum: vec![1.0, 0.5, -0.5],
                feat_sq: vec![1.0, 0.25, 0.25],
                ..Outcome::default()
            })
            .collect()
    }

    /// Run `updates` plan/estimate rounds, stepping the mean a little along each estimate.
    fn advance(e: &mut dyn Estimator, p: &mut PolicyState, from: usize, updates: usize) {
        for it in from..from + updates {
            let plan = e.plan(&ctx(p, it, 4)).unwrap();
            let est = e.estimate(&ctx(p, it, 4), &plan, &outcomes(&plan)).unwrap();
            for (m, g) in p.mean.iter_mut().zip(&est.gradient) {
                *m += 0.01 * g;
            }
        }
    }

    /// The next plan and estimate, the facts a restored estimator must reproduce.
    fn next(e: &mut dyn Estimator, p: &PolicyState, it: usize) -> (Vec<Planned>, Estimate) {
        let plan = e.plan(&ctx(p, it, 4)).unwrap();
        let est = e.estimate(&ctx(p, it, 4), &plan, &outcomes(&plan)).unwrap();
        (plan, est)
    }

    fn every_estimator() -> Vec<TrainConfig> {
        vec![
            config(Method::OffBpg, 0),
            config(Method::OffBpg, 5),
            config(Method::Bpg, 0),
            config(Method::Bpg, 5),
            config(Method::Mc, 0),
            config(Method::Ars, 0),
            config(Method::OffBpgSe, 5),
        ]
    }

    /// A paired-starts config of `method` with BQ model `bq` (where it has one).
    fn paired(method: Method, bq: u8) -> TrainConfig {
        let mut c = config(method, 0);
        c.set("paired_starts", true).unwrap();
        c.set_if_applies("bq_model", bq);
        c.validate().unwrap();
        c
    }

    #[test]
    fn paired_starts_cancel_what_a_pair_shares_from_the_mean_block() {
        // The start state adds the same amount to both returns of a pair. With mirrored
        // pairs the quadrature weights of a pair are equal, so the mean block sees only the
        // pair's difference: adding any offset per pair leaves its direction unchanged (the
        // standardisation of the returns rescales it). Without pairs it does not.
        let offsets = [3.0, -2.0, 0.5, 1.7, -0.9, 2.2];
        let mean_block = |c: &TrainConfig, shift: bool| -> Vec<f64> {
            let p = policy(c);
            let mut e = c.method.build();
            let cx = ctx(&p, 2, 6);
            let plan = e.plan(&cx).unwrap();
            let mut out = outcomes(&plan);
            if shift {
                for (i, o) in out.iter_mut().enumerate() {
                    o.ret += offsets[i / 2];
                }
            }
            let g = e.estimate(&cx, &plan, &out).unwrap().gradient;
            let m = &g[..p.n_weights()];
            let norm = m.iter().map(|x| x * x).sum::<f64>().sqrt();
            m.iter().map(|x| x / norm).collect()
        };
        let cases = [
            paired(Method::Bpg, 1),
            paired(Method::Bpg, 2),
            paired(Method::OffBpg, 1),
            paired(Method::OffBpg, 2),
            paired(Method::Mc, 1),
        ];
        for c in &cases {
            let name = c.method.method();
            let p = policy(c);
            let plan = c.method.build().plan(&ctx(&p, 2, 6)).unwrap();
            for k in 0..3 {
                let (a, b) = (&plan[2 * k], &plan[2 * k + 1]);
                assert!(a.eps.iter().zip(&b.eps).all(|(x, y)| x == &-y), "{name:?}");
                assert_eq!((a.start_of, b.start_of), (Some(2 * k), Some(2 * k)));
            }
            let (plain, shifted) = (mean_block(c, false), mean_block(c, true));
            for (x, y) in plain.iter().zip(&shifted) {
                assert!(
                    (x - y).abs() < 1e-9,
                    "{name:?}: {plain:?} against {shifted:?}"
                );
            }
        }
        // the same offsets move the unpaired estimate
        let c = config(Method::Bpg, 0);
        let (plain, shifted) = (mean_block(&c, false), mean_block(&c, true));
        let moved = plain
            .iter()
            .zip(&shifted)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(moved > 1e-3, "unpaired: {moved}");
    }

    #[test]
    fn three_level_picks_reach_the_plan_with_their_mirrors() {
        let mut c = paired(Method::OffBpg, 1);
        c.set("pick_shape", "three-level").unwrap();
        c.validate().unwrap();
        let p = policy(&c);
        let plan = c.method.build().plan(&ctx(&p, 0, 5)).unwrap();
        let n = p.n_weights();
        let r = c.leaves()["trust_region"].as_f64().unwrap();
        let level = r * (n as f64 / n.div_ceil(2) as f64).sqrt();
        for (i, pl) in plan.iter().enumerate() {
            assert_eq!(pl.eps.iter().filter(|e| **e != 0.0).count(), n.div_ceil(2));
            assert!(pl
                .eps
                .iter()
                .all(|e| *e == 0.0 || (e.abs() - level).abs() < 1e-12));
            if i % 2 == 1 {
                assert!(pl.eps.iter().zip(&plan[i - 1].eps).all(|(x, y)| x == &-y));
            }
        }
        // an odd batch ends with an unpaired pick on its own start
        assert_eq!(plan[4].start_of, None);
        c.set("random_radii", true).unwrap();
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--random-radii"));
        let mut c = config(Method::OffBpg, 0);
        c.set("pick_shape", "three-level").unwrap();
        c.set("exploration", Exploration::Action).unwrap();
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--pick-shape"));
    }

    #[test]
    fn paired_starts_need_parameter_exploration_and_one_batch() {
        let mut c = paired(Method::OffBpg, 1);
        c.set("reuse", 5).unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("--reuse"));
        let mut c = paired(Method::Mc, 1);
        c.set("exploration", Exploration::Action).unwrap();
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--paired-starts"));
        let mut c = config(Method::OffBpgSe, 5);
        c.set("paired_starts", true).unwrap();
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--paired-starts"));
    }

    #[test]
    fn a_saved_state_round_trips_through_json_and_restores_bit_identical_behaviour() {
        for c in every_estimator() {
            let mut p = policy(&c);
            let mut a = c.method.build();
            advance(a.as_mut(), &mut p, 0, 3);
            let saved = a.save_state().unwrap();
            let text = serde_json::to_string_pretty(&saved).unwrap();
            let back: EstimatorState = serde_json::from_str(&text).unwrap();
            assert_eq!(back, saved, "{}", c.method);
            let mut b = c.method.build();
            b.load_state(back, &DIMS).unwrap();
            assert_eq!(b.save_state().unwrap(), saved, "{}", c.method);
            let (pa, ea) = next(a.as_mut(), &p, 3);
            let (pb, eb) = next(b.as_mut(), &p, 3);
            assert_eq!(pa, pb, "{}: plans differ after a restore", c.method);
            assert_eq!(ea, eb, "{}: estimates differ after a restore", c.method);
            if reuse_of(&c) > 0 {
                // the state matters: a fresh estimator does not reproduce the run
                let mut fresh = c.method.build();
                let (pf, ef) = next(fresh.as_mut(), &p, 3);
                assert!(
                    pf != pa || ef != ea,
                    "{}: the state had no effect",
                    c.method
                );
            }
        }
    }

    #[test]
    fn a_state_of_another_estimator_is_refused_naming_both_kinds() {
        let states = [
            EstimatorState::Stateless,
            EstimatorState::LastBatch(bpg::LastBatch::default()),
            EstimatorState::Reuse(reuse::Memory::default()),
            EstimatorState::Se(se::SeState::default()),
        ];
        for c in every_estimator() {
            let own = c.method.build().save_state().unwrap();
            for s in &states {
                let mut e = c.method.build();
                let r = e.load_state(s.clone(), &DIMS);
                if s.kind() == own.kind() {
                    r.unwrap();
                    continue;
                }
                let err = r.unwrap_err();
                assert!(
                    matches!(err, TrainError::EstimatorState { .. }),
                    "{}: {err}",
                    c.method
                );
                let msg = err.to_string();
                assert!(msg.contains(c.method.name()), "{msg}");
                assert!(msg.contains(&format!("`{}`", own.kind())), "{msg}");
                assert!(msg.contains(&format!("`{}`", s.kind())), "{msg}");
            }
        }
    }

    #[test]
    fn a_state_of_the_wrong_size_is_refused() {
        let past = |w: Vec<f64>| reuse::Past {
            weights: w,
            ret: 1.0,
            episode: 0,
            centre: 0.0,
        };
        let window = |w: Vec<f64>| reuse::Memory {
            entries: vec![past(vec![0.0; 3]), past(w)],
        };
        let cases = [
            (
                config(Method::OffBpg, 5),
                EstimatorState::Reuse(window(vec![0.0; 2])),
                "reuse entry 1 weights has 2 entries, expected 3",
            ),
            (
                config(Method::Bpg, 1),
                EstimatorState::Reuse(reuse::Memory {
                    entries: vec![past(vec![0.0; 3]); 5],
                }),
                "more than its capacity 4",
            ),
            (
                config(Method::OffBpg, 0),
                EstimatorState::LastBatch(bpg::LastBatch {
                    features: vec![vec![0.0; 6], vec![0.0; 7]],
                    past: Default::default(),
                }),
                "features of episode 1 have 7 entries",
            ),
            (
                config(Method::Bpg, 0),
                EstimatorState::LastBatch(bpg::LastBatch {
                    features: vec![vec![0.0; 33]],
                    past: Default::default(),
                }),
                "within the horizon 10",
            ),
            (
                config(Method::OffBpgSe, 5),
                EstimatorState::Se(se::SeState {
                    lengthscales: vec![1.0; 4],
                    ..se::SeState::default()
                }),
                "lengthscales has 4 entries, expected 3",
            ),
            (
                config(Method::OffBpgSe, 5),
                EstimatorState::Se(se::SeState {
                    memory: window(vec![0.0; 4]),
                    ..se::SeState::default()
                }),
                "reuse entry 1 weights has 4 entries",
            ),
            (
                config(Method::OffBpgSe, 5),
                EstimatorState::Se(se::SeState {
                    lengthscales: vec![1.0, 0.0, 1.0],
                    ..se::SeState::default()
                }),
                "lengthscales must be positive",
            ),
        ];
        for (c, state, want) in cases {
            let mut e = c.method.build();
            let before = e.save_state().unwrap();
            let err = e.load_state(state, &DIMS).unwrap_err();
            assert!(matches!(err, TrainError::EstimatorState { .. }), "{err}");
            assert!(err.to_string().contains(want), "{}: {err}", c.method);
            assert_eq!(
                e.save_state().unwrap(),
                before,
                "a refused state changed nothing"
            );
        }
    }

    #[test]
    fn a_non_finite_state_cannot_be_saved_and_null_is_no_state() {
        let nan = EstimatorState::Reuse(reuse::Memory {
            entries: vec![reuse::Past {
                weights: vec![0.0, f64::NAN, 0.0],
                ret: 1.0,
                episode: 0,
                centre: 0.0,
            }],
        });
        let err = save_checked("off-bpg", nan).unwrap_err();
        assert!(
            err.to_string().contains("weights[1] is not finite"),
            "{err}"
        );
        // JSON keeps the kind beside the fields, and nothing parses as a default state
        let s = serde_json::to_value(EstimatorState::Se(se::SeState::default())).unwrap();
        assert_eq!(s["kind"], "se");
        assert!(s["memory"]["entries"].is_array());
        for bad in ["null", "{}", r#"{"entries": []}"#, r#"{"kind": "other"}"#] {
            assert!(
                serde_json::from_str::<EstimatorState>(bad).is_err(),
                "{bad}"
            );
        }
    }
}
