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
pub mod mc;
pub mod registry;
pub mod reuse;
pub mod se;

use rand_distr::{Distribution, StandardNormal};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::TrainError;
use crate::seeds::{stream, stream_seed, Purpose};
use crate::stats::standardise;
use crate::task::NoiseSeq;
use crate::vocab::Exploration;
use policy::FisherOp;
use policy::PolicyState;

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
}

/// Which per-episode statistics an estimator needs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Needs {
    pub score: bool,
    pub feature_stats: bool,
    pub features: bool,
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
    /// `gradient` is already the update (ARS).
    pub direct: bool,
}

/// The context of one plan.
#[derive(Debug, Clone, Copy)]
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
    /// State carried between iterations, for the checkpoint.
    fn save_state(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
    /// Restore what `save_state` gave.
    fn load_state(&mut self, _state: &serde_json::Value) -> Result<(), String> {
        Ok(())
    }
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
        })
        .collect()
}

/// A gp-core error as the crate's error.
pub(crate) fn gp(e: gp_core::GpError) -> TrainError {
    TrainError::Gp(e)
}

/// `Estimator::save_state` for state kept as one serialisable value.
pub(crate) fn save_json<T: Serialize>(state: &T) -> serde_json::Value {
    serde_json::to_value(state).unwrap_or(serde_json::Value::Null)
}

/// `Estimator::load_state` for state kept as one serialisable value: null restores the default.
pub(crate) fn load_json<T: DeserializeOwned + Default>(
    state: &serde_json::Value,
) -> Result<T, String> {
    if state.is_null() {
        return Ok(T::default());
    }
    serde_json::from_value(state.clone()).map_err(|e| e.to_string())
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
pub(crate) fn combine(batch: &ScoreBatch, c: &[f64], bq_variance: Option<f64>) -> Estimate {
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
        direct: false,
    }
}

/// Standardised returns of a batch.
pub(crate) fn batch_returns(outcomes: &[Outcome]) -> Vec<f64> {
    standardise(&outcomes.iter().map(|o| o.ret).collect::<Vec<_>>())
}

/// Damping of the action-space Fisher used by the estimators (relative to its mean diagonal).
pub(crate) const ACTION_DAMPING: f64 = 1e-3;
