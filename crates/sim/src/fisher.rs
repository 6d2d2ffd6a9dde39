//! Trajectory-level scores and Fisher information from episode records (design notes §3–4).
//!
//! For a path x = (s_0, a_0, …, s_T) the score u(x) = ∇_θ log p(x; θ) = Σ_t ∇_θ log π(a_t | s_t; θ)
//! needs only the policy: the dynamics cancel. Here:
//!
//! - **action space** ([`LinearGaussian`], θ = (W, log σ)): u is summed over the recorded
//!   features φ(s_t) and the recorded, *unclipped* actions a_t (ε recovered from a_t at the given
//!   θ, so a score can be re-evaluated at a new θ for the same paths). The Fisher estimate is the
//!   average over paths of Σ_t F(s_t), F(s) the per-state analytic Fisher, plus damping·I;
//! - **parameter space** ([`ParameterGaussian`], θ = (m, log s)): u depends only on the sampled
//!   controller parameters w kept in each record, and G = diag(1/s², 2) is analytic.
//!
//! [`PathScore`] hands precomputed path scores to gp-core's Fisher kernels (x = u itself).

use gp_core::ScoreMap;
use nalgebra::{DMatrix, DVector};
use policy::{LinearGaussian, ParameterGaussian};

use crate::error::{Result, SimError};
use crate::rollout::EpisodeRecord;

fn check_action_record(policy: &LinearGaussian, rec: &EpisodeRecord) -> Result<()> {
    if rec.features.ncols() != policy.feat_dim() {
        return Err(SimError::Dimension {
            what: "episode features (columns) vs policy feat_dim",
            expected: policy.feat_dim(),
            found: rec.features.ncols(),
        });
    }
    if rec.actions.ncols() != policy.act_dim() {
        return Err(SimError::Dimension {
            what: "episode actions (columns) vs policy act_dim",
            expected: policy.act_dim(),
            found: rec.actions.ncols(),
        });
    }
    Ok(())
}

/// Path score u(x) = Σ_t ∇_θ log π(a_t | s_t) of one action-space episode, in the policy's θ
/// layout (W row-major, then log σ).
pub fn path_score(policy: &LinearGaussian, rec: &EpisodeRecord) -> Result<DVector<f64>> {
    check_action_record(policy, rec)?;
    let mut u = DVector::zeros(policy.n_params());
    let mut phi = vec![0.0; policy.feat_dim()];
    let mut a = vec![0.0; policy.act_dim()];
    for t in 0..rec.length {
        for (k, p) in phi.iter_mut().enumerate() {
            *p = rec.features[(t, k)];
        }
        for (j, x) in a.iter_mut().enumerate() {
            *x = rec.actions[(t, j)];
        }
        policy.add_score_action(&phi, &a, u.as_mut_slice());
    }
    Ok(u)
}

/// Path scores of many episodes as the columns of an n_params × M matrix (Z = [u_1 … u_M]).
pub fn path_scores(policy: &LinearGaussian, recs: &[EpisodeRecord]) -> Result<DMatrix<f64>> {
    let mut z = DMatrix::zeros(policy.n_params(), recs.len());
    for (i, r) in recs.iter().enumerate() {
        z.set_column(i, &path_score(policy, r)?);
    }
    Ok(z)
}

/// Σ_t F(s_t) of one episode (the path's analytic conditional Fisher information).
pub fn path_fisher(policy: &LinearGaussian, rec: &EpisodeRecord) -> Result<DMatrix<f64>> {
    check_action_record(policy, rec)?;
    let n = policy.n_params();
    let mut g = DMatrix::zeros(n, n);
    let mut phi = vec![0.0; policy.feat_dim()];
    for t in 0..rec.length {
        for (k, p) in phi.iter_mut().enumerate() {
            *p = rec.features[(t, k)];
        }
        policy.add_fisher(&phi, &mut g);
    }
    Ok(g)
}

/// Fisher estimate G ≈ (1/M) Σ_i Σ_t F(s_t^i) + damping·I from M action-space episodes.
/// `damping` ≥ 0 keeps G positive definite when some feature never varies.
pub fn action_fisher(
    policy: &LinearGaussian,
    recs: &[EpisodeRecord],
    damping: f64,
) -> Result<DMatrix<f64>> {
    if recs.is_empty() {
        return Err(SimError::Config {
            what: "fisher",
            reason: "needs at least one episode".into(),
        });
    }
    if !(damping >= 0.0 && damping.is_finite()) {
        return Err(SimError::Config {
            what: "damping",
            reason: format!("must be finite and >= 0, got {damping}"),
        });
    }
    let n = policy.n_params();
    let mut g = DMatrix::zeros(n, n);
    for r in recs {
        g += path_fisher(policy, r)?;
    }
    g /= recs.len() as f64;
    for i in 0..n {
        g[(i, i)] += damping;
    }
    Ok(g)
}

/// The controller parameters w a parameter-space episode ran with.
fn params_of(rec: &EpisodeRecord) -> Result<&DVector<f64>> {
    rec.params.as_ref().ok_or_else(|| SimError::Config {
        what: "episode record",
        reason: format!(
            "episode {} has no sampled parameters (it was not a parameter-space episode)",
            rec.episode
        ),
    })
}

/// Score u(w) = ∇_θ log N(w; m, diag s²) of one parameter-space episode.
pub fn parameter_score(policy: &ParameterGaussian, rec: &EpisodeRecord) -> Result<DVector<f64>> {
    let w = params_of(rec)?;
    if w.len() != policy.dim() {
        return Err(SimError::Dimension {
            what: "episode parameters vs search distribution dim",
            expected: policy.dim(),
            found: w.len(),
        });
    }
    Ok(policy.score(w.as_slice()))
}

/// Parameter-space scores as the columns of a 2·dim × M matrix.
pub fn parameter_scores(
    policy: &ParameterGaussian,
    recs: &[EpisodeRecord],
) -> Result<DMatrix<f64>> {
    let mut z = DMatrix::zeros(policy.n_params(), recs.len());
    for (i, r) in recs.iter().enumerate() {
        z.set_column(i, &parameter_score(policy, r)?);
    }
    Ok(z)
}

/// The analytic Fisher information of parameter-space exploration, diag(1/s², 2).
pub fn parameter_fisher(policy: &ParameterGaussian) -> DMatrix<f64> {
    policy.fisher()
}

/// A gp-core [`ScoreMap`] whose inputs are precomputed path scores: x = u(path), so
/// `score(x) = x`, `∂u/∂x = I`, and G is the given (estimated) Fisher information. This is how
/// action-space paths, whose scores are only known after the rollout, enter the Fisher kernels.
#[derive(Debug, Clone, PartialEq)]
pub struct PathScore {
    fisher: DMatrix<f64>,
}

impl PathScore {
    /// With the Fisher information `fisher` (square, e.g. from [`action_fisher`]).
    pub fn new(fisher: DMatrix<f64>) -> Result<Self> {
        if fisher.nrows() != fisher.ncols() || fisher.nrows() == 0 {
            return Err(SimError::Dimension {
                what: "Fisher matrix (square)",
                expected: fisher.nrows(),
                found: fisher.ncols(),
            });
        }
        Ok(PathScore { fisher })
    }
}

impl ScoreMap for PathScore {
    fn input_dim(&self) -> usize {
        self.fisher.nrows()
    }
    fn param_dim(&self) -> usize {
        self.fisher.nrows()
    }
    fn score(&self, x: &[f64], out: &mut [f64]) {
        out.copy_from_slice(x);
    }
    fn score_jacobian(&self, _x: &[f64], out: &mut DMatrix<f64>) {
        out.fill_with_identity();
    }
    fn fisher(&self) -> DMatrix<f64> {
        self.fisher.clone()
    }
}
