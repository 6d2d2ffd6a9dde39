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

    /// Sets θ. Errors (leaving `self` unchanged) on a wrong length or a non-finite entry.
    /// Each log σ_j below ln(min_std) is raised to ln(min_std), so σ stays ≥ min_std after any
    /// update; then `params()` returns the floored value.
    pub fn set_params(&mut self, theta: &[f64]) -> Result<()> {
        check_len("theta", self.n_params(), theta.len())?;
        check_finite("theta", theta)?;
        let nw = self.w.len();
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
        let f = self.feat_dim;
        let nw = self.w.len();
        for j in 0..self.act_dim {
            let c = eps[j] / self.std[j];
            for (g, p) in grad_out[j * f..(j + 1) * f].iter_mut().zip(phi) {
                *g += c * p;
            }
            grad_out[nw + j] += eps[j] * eps[j] - 1.0;
        }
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
