//! Action-space linear-Gaussian policy a = W φ(s) + σ ⊙ ε.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{check_finite, check_len, check_min_std, check_stds, PolicyError, Result};
use crate::{DEFAULT_MIN_STD, HALF_LN_2PI};

/// The deterministic linear controller a = W φ with W stored row-major
/// (`w[j * phi.len() + k]` = W_jk, j the action index, k the feature index).
///
/// This is the layout of [`LinearGaussian`]'s W block and of [`crate::ParameterGaussian`]'s
/// controller parameters w.
///
/// # Panics
/// If `w.len() != out.len() * phi.len()`.
pub fn linear_act(w: &[f64], phi: &[f64], out: &mut [f64]) {
    let f = phi.len();
    assert_eq!(
        w.len(),
        out.len() * f,
        "linear_act: w has length {}, expected act_dim {} x feat_dim {}",
        w.len(),
        out.len(),
        f
    );
    for (j, o) in out.iter_mut().enumerate() {
        let row = &w[j * f..(j + 1) * f];
        *o = row.iter().zip(phi).map(|(a, b)| a * b).sum();
    }
}

/// Action-space linear-Gaussian policy π(a | s) = N(W φ(s), diag σ²), sampled as
/// a = W φ(s) + σ ⊙ ε with ε ~ N(0, I).
///
/// Parameter vector θ (length `act_dim * feat_dim + act_dim`), in this fixed order:
/// - θ[j * feat_dim + k] = W_jk (W row-major, j < act_dim, k < feat_dim),
/// - θ[act_dim * feat_dim + j] = log σ_j.
///
/// Per-step score (ε the sampled, unclipped noise): ∂/∂W_jk = ε_j φ_k / σ_j,
/// ∂/∂log σ_j = ε_j² − 1. Per-state Fisher information: block-diagonal with
/// (φ φᵀ)/σ_j² for row j of W and 2 for each log σ_j.
///
/// σ is floored at `min_std` (default [`DEFAULT_MIN_STD`]) by [`LinearGaussian::set_params`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "LinearRepr", into = "LinearRepr")]
pub struct LinearGaussian {
    act_dim: usize,
    feat_dim: usize,
    /// W row-major.
    w: Vec<f64>,
    log_std: Vec<f64>,
    /// exp(log_std), cached.
    std: Vec<f64>,
    min_std: f64,
}

/// Serde form of [`LinearGaussian`] (validated on load).
#[derive(Serialize, Deserialize)]
struct LinearRepr {
    act_dim: usize,
    feat_dim: usize,
    /// W row-major, act_dim × feat_dim.
    w: Vec<f64>,
    log_std: Vec<f64>,
    min_std: f64,
}

impl From<LinearGaussian> for LinearRepr {
    fn from(p: LinearGaussian) -> Self {
        Self {
            act_dim: p.act_dim,
            feat_dim: p.feat_dim,
            w: p.w,
            log_std: p.log_std,
            min_std: p.min_std,
        }
    }
}

impl TryFrom<LinearRepr> for LinearGaussian {
    type Error = PolicyError;
    fn try_from(r: LinearRepr) -> Result<Self> {
        check_min_std(r.min_std)?;
        check_dims(r.act_dim, r.feat_dim)?;
        check_len("w", r.act_dim * r.feat_dim, r.w.len())?;
        check_len("log_std", r.act_dim, r.log_std.len())?;
        check_finite("w", &r.w)?;
        check_finite("log_std", &r.log_std)?;
        let std: Vec<f64> = r.log_std.iter().map(|l| l.exp()).collect();
        check_stds("std", &std, r.min_std)?;
        Ok(Self {
            act_dim: r.act_dim,
            feat_dim: r.feat_dim,
            w: r.w,
            log_std: r.log_std,
            std,
            min_std: r.min_std,
        })
    }
}

fn check_dims(act_dim: usize, feat_dim: usize) -> Result<()> {
    if act_dim == 0 {
        return Err(PolicyError::ZeroDimension { name: "act_dim" });
    }
    if feat_dim == 0 {
        return Err(PolicyError::ZeroDimension { name: "feat_dim" });
    }
    Ok(())
}

impl LinearGaussian {
    /// Builds the policy from W (act_dim × feat_dim) and per-action standard deviations σ
    /// (each finite and ≥ [`DEFAULT_MIN_STD`]).
    pub fn new(w: &DMatrix<f64>, std: &[f64]) -> Result<Self> {
        let (act_dim, feat_dim) = w.shape();
        check_dims(act_dim, feat_dim)?;
        check_len("std", act_dim, std.len())?;
        let mut flat = Vec::with_capacity(act_dim * feat_dim);
        for j in 0..act_dim {
            for k in 0..feat_dim {
                flat.push(w[(j, k)]);
            }
        }
        check_finite("w", &flat)?;
        check_stds("std", std, DEFAULT_MIN_STD)?;
        Ok(Self {
            act_dim,
            feat_dim,
            w: flat,
            log_std: std.iter().map(|s| s.ln()).collect(),
            std: std.to_vec(),
            min_std: DEFAULT_MIN_STD,
        })
    }

    /// W = 0 and σ_j = `init_std` for every action.
    pub fn zeros(act_dim: usize, feat_dim: usize, init_std: f64) -> Result<Self> {
        Self::new(&DMatrix::zeros(act_dim, feat_dim), &vec![init_std; act_dim])
    }

    /// Builds the policy from a flat θ in the documented order (log σ entries are floored at
    /// log min_std as in [`LinearGaussian::set_params`]).
    pub fn from_params(act_dim: usize, feat_dim: usize, theta: &[f64]) -> Result<Self> {
        let mut p = Self::zeros(act_dim, feat_dim, 1.0)?;
        p.set_params(theta)?;
        Ok(p)
    }

    /// Replaces the floor on σ. Errors if the floor is not finite and > 0, or if a current σ_j
    /// is below it.
    pub fn with_min_std(mut self, min_std: f64) -> Result<Self> {
        check_min_std(min_std)?;
        check_stds("std", &self.std, min_std)?;
        self.min_std = min_std;
        Ok(self)
    }

    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Feature dimension.
    pub fn feat_dim(&self) -> usize {
        self.feat_dim
    }

    /// Number of parameters, act_dim · feat_dim + act_dim.
    pub fn n_params(&self) -> usize {
        self.act_dim * (self.feat_dim + 1)
    }

    /// Index of log σ_j in θ.
    pub fn log_std_index(&self, j: usize) -> usize {
        self.act_dim * self.feat_dim + j
    }

    /// Floor on σ.
    pub fn min_std(&self) -> f64 {
        self.min_std
    }

    /// W row-major (`w[j * feat_dim + k]` = W_jk).
    pub fn w_row_major(&self) -> &[f64] {
        &self.w
    }

    /// W as a matrix (allocates).
    pub fn w(&self) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.act_dim, self.feat_dim, &self.w)
    }

    /// σ.
    pub fn std(&self) -> &[f64] {
        &self.std
    }

    /// log σ.
    pub fn log_std(&self) -> &[f64] {
        &self.log_std
    }

    /// θ = (vec_row_major W, log σ).
    pub fn params(&self) -> DVector<f64> {
        let mut out = DVector::zeros(self.n_params());
        self.params_into(out.as_mut_slice());
        out
    }

    /// Writes θ into `out` without allocating.
    ///
    /// # Panics
    /// If `out.len() != n_params()`.
    pub fn params_into(&self, out: &mut [f64]) {
        assert_eq!(
            out.len(),
            self.n_params(),
            "params_into: out has wrong length"
        );
        let nw = self.w.len();
        out[..nw].copy_from_slice(&self.w);
        out[nw..].copy_from_slice(&self.log_std);
    }

    /// Sets θ. Errors (leaving `self` unchanged) on a wrong length, a non-finite entry, or a
    /// log standard deviation whose exp overflows.
    /// Each log σ_j below ln(min_std) is raised to ln(min_std), so σ stays ≥ min_std after any
    /// update; then `params()` returns the floored value.
    pub fn set_params(&mut self, theta: &[f64]) -> Result<()> {
        check_len("theta", self.n_params(), theta.len())?;
        check_finite("theta", theta)?;
        let nw = self.w.len();
        for (j, &l) in theta[nw..].iter().enumerate() {
            if !l.exp().is_finite() {
                return Err(PolicyError::NonFinite {
                    name: "exp(theta log std)",
                    index: nw + j,
                    value: l.exp(),
                });
            }
        }
        self.w.copy_from_slice(&theta[..nw]);
        let floor = self.min_std.ln();
        for j in 0..self.act_dim {
            let l = theta[nw + j].max(floor);
            self.log_std[j] = l;
            self.std[j] = l.exp();
        }
        Ok(())
    }

    /// Mean action W φ into `out` (length act_dim).
    ///
    /// # Panics
    /// If `phi.len() != feat_dim` or `out.len() != act_dim`.
    pub fn mean_action(&self, phi: &[f64], out: &mut [f64]) {
        assert_eq!(
            phi.len(),
            self.feat_dim,
            "mean_action: phi has wrong length"
        );
        assert_eq!(out.len(), self.act_dim, "mean_action: out has wrong length");
        linear_act(&self.w, phi, out);
    }

    /// Samples ε ~ N(0, I) into `eps_out` and a = W φ + σ ⊙ ε into `action_out`.
    /// Keep `eps_out` (or the unclipped action) for the score: the environment may clip.
    ///
    /// # Panics
    /// If `phi.len() != feat_dim` or either output's length is not act_dim.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        phi: &[f64],
        rng: &mut R,
        action_out: &mut [f64],
        eps_out: &mut [f64],
    ) {
        assert_eq!(
            eps_out.len(),
            self.act_dim,
            "sample: eps_out has wrong length"
        );
        self.mean_action(phi, action_out);
        for j in 0..self.act_dim {
            let e: f64 = rng.sample(StandardNormal);
            eps_out[j] = e;
            action_out[j] += self.std[j] * e;
        }
    }

    /// Recovers ε = (a − W φ)/σ from an (unclipped) action.
    ///
    /// # Panics
    /// If a length differs from feat_dim / act_dim.
    pub fn eps_of(&self, phi: &[f64], action: &[f64], eps_out: &mut [f64]) {
        assert_eq!(
            action.len(),
            self.act_dim,
            "eps_of: action has wrong length"
        );
        self.mean_action(phi, eps_out);
        for j in 0..self.act_dim {
            eps_out[j] = (action[j] - eps_out[j]) / self.std[j];
        }
    }

    /// log π(a | s) = Σ_j [−½ ((a_j − (Wφ)_j)/σ_j)² − log σ_j − ½ log 2π]. No allocation.
    ///
    /// # Panics
    /// If `phi.len() != feat_dim` or `action.len() != act_dim`.
    pub fn log_prob(&self, phi: &[f64], action: &[f64]) -> f64 {
        assert_eq!(phi.len(), self.feat_dim, "log_prob: phi has wrong length");
        assert_eq!(
            action.len(),
            self.act_dim,
            "log_prob: action has wrong length"
        );
        let f = self.feat_dim;
        let mut lp = 0.0;
        for j in 0..self.act_dim {
            let mean: f64 = self.w[j * f..(j + 1) * f]
                .iter()
                .zip(phi)
                .map(|(a, b)| a * b)
                .sum();
            let z = (action[j] - mean) / self.std[j];
            lp += -0.5 * z * z - self.log_std[j] - HALF_LN_2PI;
        }
        lp
    }

    /// Adds the per-step score ∇_θ log π(a | s) to `grad_out`, with a = Wφ + σ ⊙ ε:
    /// ∂/∂W_jk = ε_j φ_k / σ_j, ∂/∂log σ_j = ε_j² − 1. Summing over steps gives the path score.
    ///
    /// # Panics
    /// If `phi.len() != feat_dim`, `eps.len() != act_dim` or `grad_out.len() != n_params()`.
    pub fn add_score(&self, phi: &[f64], eps: &[f64], grad_out: &mut [f64]) {
        assert_eq!(phi.len(), self.feat_dim, "add_score: phi has wrong length");
        assert_eq!(eps.len(), self.act_dim, "add_score: eps has wrong length");
        assert_eq!(
            grad_out.len(),
            self.n_params(),
            "add_score: grad_out has wrong length"
        );
        add_step_score(phi, eps, &self.std, grad_out);
    }

    /// Adds the per-step score for a given (unclipped) action, recovering ε on the fly.
    ///
    /// # Panics
    /// As [`LinearGaussian::add_score`].
    pub fn add_score_action(&self, phi: &[f64], action: &[f64], grad_out: &mut [f64]) {
        assert_eq!(
            phi.len(),
            self.feat_dim,
            "add_score_action: phi has wrong length"
        );
        assert_eq!(
            action.len(),
            self.act_dim,
            "add_score_action: action has wrong length"
        );
        assert_eq!(
            grad_out.len(),
            self.n_params(),
            "add_score_action: grad_out has wrong length"
        );
        let f = self.feat_dim;
        let nw = self.w.len();
        for j in 0..self.act_dim {
            let mean: f64 = self.w[j * f..(j + 1) * f]
                .iter()
                .zip(phi)
                .map(|(a, b)| a * b)
                .sum();
            let e = (action[j] - mean) / self.std[j];
            let c = e / self.std[j];
            for (g, p) in grad_out[j * f..(j + 1) * f].iter_mut().zip(phi) {
                *g += c * p;
            }
            grad_out[nw + j] += e * e - 1.0;
        }
    }

    /// Writes the Jacobian of the per-step score with respect to that step's noise ε into
    /// `jac_out` (n_params × act_dim): ∂u_{W_jk}/∂ε_j = φ_k/σ_j, ∂u_{log σ_j}/∂ε_j = 2 ε_j, all
    /// other entries 0. (With respect to the action a_j divide column j by σ_j.)
    ///
    /// # Panics
    /// If a length or the matrix shape is wrong.
    pub fn score_jacobian_eps(&self, phi: &[f64], eps: &[f64], jac_out: &mut DMatrix<f64>) {
        assert_eq!(
            phi.len(),
            self.feat_dim,
            "score_jacobian_eps: phi has wrong length"
        );
        assert_eq!(
            eps.len(),
            self.act_dim,
            "score_jacobian_eps: eps has wrong length"
        );
        assert_eq!(
            jac_out.shape(),
            (self.n_params(), self.act_dim),
            "score_jacobian_eps: jac_out has wrong shape"
        );
        jac_out.fill(0.0);
        let f = self.feat_dim;
        let nw = self.w.len();
        for j in 0..self.act_dim {
            for k in 0..f {
                jac_out[(j * f + k, j)] = phi[k] / self.std[j];
            }
            jac_out[(nw + j, j)] = 2.0 * eps[j];
        }
    }

    /// Adds the per-state Fisher information F(s) = E_a[u uᵀ | s] to `fisher_out`
    /// (n_params × n_params): block (φ φᵀ)/σ_j² on the W_j· rows/columns, 2 on each log σ_j
    /// diagonal entry, zero elsewhere. The path Fisher is the expectation of Σ_t F(s_t).
    ///
    /// # Panics
    /// If `phi.len() != feat_dim` or the matrix is not n_params × n_params.
    pub fn add_fisher(&self, phi: &[f64], fisher_out: &mut DMatrix<f64>) {
        assert_eq!(phi.len(), self.feat_dim, "add_fisher: phi has wrong length");
        let n = self.n_params();
        assert_eq!(
            fisher_out.shape(),
            (n, n),
            "add_fisher: fisher_out has wrong shape"
        );
        let f = self.feat_dim;
        let nw = self.w.len();
        for j in 0..self.act_dim {
            let inv_var = 1.0 / (self.std[j] * self.std[j]);
            let o = j * f;
            for c in 0..f {
                let pc = phi[c] * inv_var;
                for r in 0..f {
                    fisher_out[(o + r, o + c)] += phi[r] * pc;
                }
            }
            fisher_out[(nw + j, nw + j)] += 2.0;
        }
    }

    /// Adds only the diagonal of F(s) to `diag_out` (length n_params): φ_k²/σ_j² and 2.
    ///
    /// # Panics
    /// If a length is wrong.
    pub fn add_fisher_diag(&self, phi: &[f64], diag_out: &mut [f64]) {
        assert_eq!(
            phi.len(),
            self.feat_dim,
            "add_fisher_diag: phi has wrong length"
        );
        assert_eq!(
            diag_out.len(),
            self.n_params(),
            "add_fisher_diag: diag_out has wrong length"
        );
        let f = self.feat_dim;
        let nw = self.w.len();
        for j in 0..self.act_dim {
            let inv_var = 1.0 / (self.std[j] * self.std[j]);
            for k in 0..f {
                diag_out[j * f + k] += phi[k] * phi[k] * inv_var;
            }
            diag_out[nw + j] += 2.0;
        }
    }
}

/// Adds one step's score of a = Wφ + σ ⊙ ε to `grad_out` (θ = (W row-major, log σ)):
/// ∂/∂W_jk += ε_j φ_k / σ_j, ∂/∂log σ_j += ε_j² − 1. The one implementation of this formula:
/// [`LinearGaussian::add_score`] and the learner's [`crate::PolicyState::path_score`] call it.
pub(crate) fn add_step_score(phi: &[f64], eps: &[f64], std: &[f64], grad_out: &mut [f64]) {
    let f = phi.len();
    let nw = std.len() * f;
    for j in 0..std.len() {
        let c = eps[j] / std[j];
        for (g, p) in grad_out[j * f..(j + 1) * f].iter_mut().zip(phi) {
            *g += c * p;
        }
        grad_out[nw + j] += eps[j] * eps[j] - 1.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_close, fd_gradient, fd_jacobian, mc_check_score};
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// act_dim 2, feat_dim 3, distinct entries.
    fn example() -> LinearGaussian {
        let w = DMatrix::from_row_slice(2, 3, &[0.5, -1.0, 0.25, 2.0, 0.1, -0.7]);
        LinearGaussian::new(&w, &[0.6, 1.7]).unwrap()
    }

    const PHI: [f64; 3] = [0.9, -0.4, 1.0];

    #[test]
    fn construction_errors_carry_facts() {
        let w = DMatrix::zeros(2, 3);
        assert!(matches!(
            LinearGaussian::new(&w, &[1.0]),
            Err(PolicyError::LengthMismatch {
                name: "std",
                expected: 2,
                got: 1
            })
        ));
        assert!(matches!(
            LinearGaussian::new(&w, &[1.0, 0.0]),
            Err(PolicyError::NonPositiveStd { index: 1, .. })
        ));
        assert!(matches!(
            LinearGaussian::new(&w, &[1.0, 1e-5]),
            Err(PolicyError::BelowStdFloor { index: 1, .. })
        ));
        assert!(matches!(
            LinearGaussian::zeros(0, 3, 1.0),
            Err(PolicyError::ZeroDimension { name: "act_dim" })
        ));
        assert!(matches!(
            LinearGaussian::zeros(2, 0, 1.0),
            Err(PolicyError::ZeroDimension { name: "feat_dim" })
        ));
        let mut bad = w.clone();
        bad[(1, 2)] = f64::NAN;
        assert!(matches!(
            LinearGaussian::new(&bad, &[1.0, 1.0]),
            Err(PolicyError::NonFinite {
                name: "w",
                index: 5,
                ..
            })
        ));
        assert!(matches!(
            example().with_min_std(0.0),
            Err(PolicyError::InvalidMinStd { .. })
        ));
        assert!(
            example().with_min_std(0.7).is_err(),
            "σ_0 = 0.6 is below 0.7"
        );
        let mut p = example();
        let before = p.clone();
        let mut theta = p.params();
        theta[4] = f64::INFINITY;
        assert!(p.set_params(theta.as_slice()).is_err());
        assert!(p.set_params(&[0.0; 3]).is_err());
        let mut th = p.params();
        th[7] = 1000.0;
        assert!(matches!(
            p.set_params(th.as_slice()),
            Err(PolicyError::NonFinite { index: 7, .. })
        ));
        assert_eq!(p, before, "failed set_params must not change the policy");
    }

    #[test]
    fn parameter_layout_is_row_major_w_then_log_std() {
        let p = example();
        let th = p.params();
        assert_eq!(p.n_params(), 8);
        let w = p.w();
        for j in 0..2 {
            for k in 0..3 {
                assert_eq!(th[j * 3 + k], w[(j, k)]);
            }
            assert_eq!(th[p.log_std_index(j)], p.std()[j].ln());
        }
        assert_eq!(th[1], -1.0);
        assert_eq!(th[3], 2.0);
        let q = LinearGaussian::from_params(2, 3, th.as_slice()).unwrap();
        assert_eq!(q.w(), w);
        assert_close(q.std(), p.std(), 1e-15, "std");
    }

    #[test]
    fn mean_action_and_linear_act_match_matrix_product() {
        let p = example();
        let want = p.w() * DVector::from_row_slice(&PHI);
        let mut out = [0.0; 2];
        p.mean_action(&PHI, &mut out);
        assert_close(&out, want.as_slice(), 1e-15, "W phi");
    }

    #[test]
    fn sample_is_mean_plus_scaled_noise_and_seeded() {
        let p = example();
        let (mut a1, mut e1, mut a2, mut e2) = ([0.0; 2], [0.0; 2], [0.0; 2], [0.0; 2]);
        p.sample(&PHI, &mut ChaCha8Rng::seed_from_u64(5), &mut a1, &mut e1);
        p.sample(&PHI, &mut ChaCha8Rng::seed_from_u64(5), &mut a2, &mut e2);
        assert_eq!(a1, a2);
        assert_eq!(e1, e2);
        let mut mean = [0.0; 2];
        p.mean_action(&PHI, &mut mean);
        for j in 0..2 {
            assert!((a1[j] - (mean[j] + p.std()[j] * e1[j])).abs() < 1e-15);
        }
        let mut back = [0.0; 2];
        p.eps_of(&PHI, &a1, &mut back);
        assert_close(&back, &e1, 1e-12, "eps_of");
    }

    #[test]
    fn log_prob_is_sum_of_one_dimensional_gaussians() {
        let p = example();
        let a = [0.3, -2.0];
        let mut mean = [0.0; 2];
        p.mean_action(&PHI, &mut mean);
        let want: f64 = (0..2)
            .map(|j| {
                crate::GaussianBandit::new(mean[j], p.std()[j])
                    .unwrap()
                    .log_density(a[j])
            })
            .sum();
        assert!((p.log_prob(&PHI, &a) - want).abs() < 1e-12);
    }

    #[test]
    fn score_matches_finite_differences_of_log_prob() {
        let p = example();
        for a in [[0.3, -2.0], [1.5, 4.0], [-0.8, 0.0]] {
            let fd = fd_gradient(p.params().as_slice(), |th| {
                LinearGaussian::from_params(2, 3, th)
                    .unwrap()
                    .log_prob(&PHI, &a)
            });
            let mut eps = [0.0; 2];
            p.eps_of(&PHI, &a, &mut eps);
            let mut g = vec![0.0; 8];
            p.add_score(&PHI, &eps, &mut g);
            assert_close(&g, &fd, 1e-6, "linear score");
            let mut g2 = vec![0.0; 8];
            p.add_score_action(&PHI, &a, &mut g2);
            assert_close(&g2, &g, 1e-12, "add_score_action");
            // Accumulates: adding again doubles.
            p.add_score(&PHI, &eps, &mut g);
            assert_close(
                &g,
                &g2.iter().map(|v| 2.0 * v).collect::<Vec<_>>(),
                1e-12,
                "add",
            );
        }
    }

    #[test]
    fn score_jacobian_in_eps_matches_finite_differences() {
        let p = example();
        let eps = [0.4, -1.3];
        let fd = fd_jacobian(&eps, |e| {
            let mut g = vec![0.0; 8];
            p.add_score(&PHI, e, &mut g);
            g
        });
        let mut jac = DMatrix::from_element(8, 2, 7.0);
        p.score_jacobian_eps(&PHI, &eps, &mut jac);
        assert_close(jac.as_slice(), fd.as_slice(), 1e-6, "du/deps");
    }

    #[test]
    fn monte_carlo_mean_score_zero_and_fisher_per_state() {
        let p = example();
        let mut fisher = DMatrix::zeros(8, 8);
        p.add_fisher(&PHI, &mut fisher);
        let mut diag = vec![0.0; 8];
        p.add_fisher_diag(&PHI, &mut diag);
        assert_close(fisher.diagonal().as_slice(), &diag, 1e-15, "fisher diag");
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (mut a, mut e) = ([0.0; 2], [0.0; 2]);
        mc_check_score(
            100_000,
            &fisher,
            || {
                p.sample(&PHI, &mut rng, &mut a, &mut e);
                let mut g = DVector::zeros(8);
                p.add_score(&PHI, &e, g.as_mut_slice());
                g
            },
            "linear",
        );
    }

    #[test]
    fn set_params_floors_log_std() {
        let mut p = example().with_min_std(0.05).unwrap();
        let mut th = p.params();
        th[7] = -40.0;
        p.set_params(th.as_slice()).unwrap();
        assert!((p.std()[1] - 0.05).abs() < 1e-15);
        assert_eq!(p.params()[7], 0.05f64.ln());
    }

    #[test]
    fn serde_round_trip_and_corrupt_input() {
        let p = example();
        let s = serde_json::to_string(&p).unwrap();
        let q: LinearGaussian = serde_json::from_str(&s).unwrap();
        // serde_json without its `float_roundtrip` feature may parse the last bit differently, so
        // compare to 4 ulp here; bit-exact checkpoints need that feature (see the crate docs).
        assert_close(
            p.params().as_slice(),
            q.params().as_slice(),
            1e-15,
            "serde round trip",
        );
        assert_eq!(p.min_std(), q.min_std());
        let bad = r#"{"act_dim":2,"feat_dim":3,"w":[1,2,3],"log_std":[0,0],"min_std":0.001}"#;
        assert!(serde_json::from_str::<LinearGaussian>(bad).is_err());
        let bad = r#"{"act_dim":1,"feat_dim":1,"w":[1],"log_std":[-20],"min_std":0.001}"#;
        assert!(serde_json::from_str::<LinearGaussian>(bad).is_err());
    }

    fn policy_strategy() -> impl Strategy<Value = (usize, usize, Vec<f64>)> {
        (1usize..4, 1usize..5).prop_flat_map(|(a, f)| {
            (
                Just(a),
                Just(f),
                prop::collection::vec(-3.0f64..3.0, a * f + a),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn params_round_trip_and_finite_log_prob(
            (a, f, theta) in policy_strategy(), seed in any::<u64>()
        ) {
            let p = LinearGaussian::from_params(a, f, &theta).unwrap();
            let got = p.params();
            prop_assert_eq!(got.as_slice(), theta.as_slice());
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let phi: Vec<f64> = (0..f).map(|_| rng.random_range(-5.0..5.0)).collect();
            let (mut act, mut eps) = (vec![0.0; a], vec![0.0; a]);
            p.sample(&phi, &mut rng, &mut act, &mut eps);
            prop_assert!(p.log_prob(&phi, &act).is_finite());
            let mut g = vec![0.0; p.n_params()];
            p.add_score(&phi, &eps, &mut g);
            prop_assert!(g.iter().all(|v| v.is_finite()));
        }

        #[test]
        fn score_averages_to_zero_and_squares_to_fisher(
            (a, f, theta) in policy_strategy(), seed in any::<u64>()
        ) {
            let p = LinearGaussian::from_params(a, f, &theta).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let phi: Vec<f64> = (0..f).map(|_| rng.random_range(-2.0..2.0)).collect();
            let n = 10_000;
            let np = p.n_params();
            let (mut sum, mut sum_sq, mut u) = (vec![0.0; np], vec![0.0; np], vec![0.0; np]);
            let (mut act, mut eps) = (vec![0.0; a], vec![0.0; a]);
            for _ in 0..n {
                p.sample(&phi, &mut rng, &mut act, &mut eps);
                u.fill(0.0);
                p.add_score(&phi, &eps, &mut u);
                for i in 0..np {
                    sum[i] += u[i];
                    sum_sq[i] += u[i] * u[i];
                }
            }
            let mut fd = vec![0.0; np];
            p.add_fisher_diag(&phi, &mut fd);
            let nf = n as f64;
            for i in 0..np {
                // Var(u_i) = F_ii: the mean has standard error √(F_ii / n); allow 6 of them.
                let tol = 6.0 * (fd[i] / nf).sqrt() + 1e-12;
                let mean = sum[i] / nf;
                prop_assert!(mean.abs() <= tol, "E[u_{}] = {} tol {}", i, mean, tol);
                // u_i² is F_ii ε² (W entries, variance 2 F_ii²) or (ε² − 1)² (log σ, mean 2,
                // variance 56): 6 standard errors.
                let sd = if i < a * f { 2f64.sqrt() * fd[i] } else { 56f64.sqrt() };
                let tol = 6.0 * sd / nf.sqrt() + 1e-12;
                let second = sum_sq[i] / nf;
                prop_assert!((second - fd[i]).abs() <= tol, "E[u_{}^2] = {} vs {} tol {}", i, second, fd[i], tol);
            }
        }
    }
}
