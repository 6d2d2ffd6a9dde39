//! Parameter-space Gaussian exploration (PGPE-style).

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{check_finite, check_len, check_min_std, check_stds, PolicyError, Result};
use crate::{DEFAULT_MIN_STD, HALF_LN_2PI};

/// Search distribution over controller parameters: w ~ N(m, diag s²), drawn once per episode;
/// the episode then runs the deterministic controller a = W(w) φ(s) ([`linear_act`], W(w) the
/// row-major reshaping of w, the same layout as [`crate::LinearGaussian`]'s W block).
///
/// Parameter vector θ (length 2·dim), in this fixed order: `θ[i] = m_i`, `θ[dim + i] = log s_i`.
///
/// With ε = (w − m)/s: score u_m = (w − m)/s² = ε/s, u_log s = (w − m)²/s² − 1 = ε² − 1;
/// Fisher information G = diag(1/s², 2) (independent of the dynamics). The natural gradient
/// G⁻¹ g is a cheap elementwise product.
///
/// s is floored at `min_std` (default [`DEFAULT_MIN_STD`]) by [`ParameterGaussian::set_params`],
/// so it stays strictly positive after any update.
///
/// [`linear_act`]: crate::linear_act
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ParameterRepr", into = "ParameterRepr")]
pub struct ParameterGaussian {
    mean: Vec<f64>,
    log_std: Vec<f64>,
    /// exp(log_std), cached.
    std: Vec<f64>,
    min_std: f64,
}

/// Serde form of [`ParameterGaussian`] (validated on load).
#[derive(Serialize, Deserialize)]
struct ParameterRepr {
    mean: Vec<f64>,
    log_std: Vec<f64>,
    min_std: f64,
}

impl From<ParameterGaussian> for ParameterRepr {
    fn from(p: ParameterGaussian) -> Self {
        Self {
            mean: p.mean,
            log_std: p.log_std,
            min_std: p.min_std,
        }
    }
}

impl TryFrom<ParameterRepr> for ParameterGaussian {
    type Error = PolicyError;
    fn try_from(r: ParameterRepr) -> Result<Self> {
        check_min_std(r.min_std)?;
        if r.mean.is_empty() {
            return Err(PolicyError::ZeroDimension { name: "dim" });
        }
        check_len("log_std", r.mean.len(), r.log_std.len())?;
        check_finite("mean", &r.mean)?;
        check_finite("log_std", &r.log_std)?;
        let std: Vec<f64> = r.log_std.iter().map(|l| l.exp()).collect();
        check_stds("std", &std, r.min_std)?;
        Ok(Self {
            mean: r.mean,
            log_std: r.log_std,
            std,
            min_std: r.min_std,
        })
    }
}

impl ParameterGaussian {
    /// Builds N(mean, diag std²); every std finite and ≥ [`DEFAULT_MIN_STD`].
    pub fn new(mean: &[f64], std: &[f64]) -> Result<Self> {
        if mean.is_empty() {
            return Err(PolicyError::ZeroDimension { name: "dim" });
        }
        check_len("std", mean.len(), std.len())?;
        check_finite("mean", mean)?;
        check_stds("std", std, DEFAULT_MIN_STD)?;
        Ok(Self {
            mean: mean.to_vec(),
            log_std: std.iter().map(|s| s.ln()).collect(),
            std: std.to_vec(),
            min_std: DEFAULT_MIN_STD,
        })
    }

    /// The same standard deviation `std` for every coordinate.
    pub fn isotropic(mean: &[f64], std: f64) -> Result<Self> {
        Self::new(mean, &vec![std; mean.len()])
    }

    /// Builds from a flat θ = (m, log s) (log s floored as in [`ParameterGaussian::set_params`]).
    pub fn from_params(theta: &[f64]) -> Result<Self> {
        if theta.is_empty() || !theta.len().is_multiple_of(2) {
            return Err(PolicyError::LengthMismatch {
                name: "theta",
                expected: 2 * (theta.len() / 2).max(1),
                got: theta.len(),
            });
        }
        let mut p = Self::isotropic(&vec![0.0; theta.len() / 2], 1.0)?;
        p.set_params(theta)?;
        Ok(p)
    }

    /// Replaces the floor on s. Errors if the floor is not finite and > 0, or if a current s_i is
    /// below it.
    pub fn with_min_std(mut self, min_std: f64) -> Result<Self> {
        check_min_std(min_std)?;
        check_stds("std", &self.std, min_std)?;
        self.min_std = min_std;
        Ok(self)
    }

    /// Dimension of w.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Number of parameters, 2·dim.
    pub fn n_params(&self) -> usize {
        2 * self.mean.len()
    }

    /// Floor on s.
    pub fn min_std(&self) -> f64 {
        self.min_std
    }

    /// Mean m.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Standard deviations s.
    pub fn std(&self) -> &[f64] {
        &self.std
    }

    /// log s.
    pub fn log_std(&self) -> &[f64] {
        &self.log_std
    }

    /// θ = (m, log s).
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
        let d = self.dim();
        out[..d].copy_from_slice(&self.mean);
        out[d..].copy_from_slice(&self.log_std);
    }

    /// Sets θ = (m, log s). Errors (leaving `self` unchanged) on a wrong length, a non-finite
    /// entry, or a log s_i whose exp overflows. Each log s_i below ln(min_std) is raised to
    /// ln(min_std), so s stays ≥ min_std after any update; then `params()` returns the floored
    /// value.
    pub fn set_params(&mut self, theta: &[f64]) -> Result<()> {
        check_len("theta", self.n_params(), theta.len())?;
        check_finite("theta", theta)?;
        let d = self.dim();
        for (j, &l) in theta[d..].iter().enumerate() {
            if !l.exp().is_finite() {
                return Err(PolicyError::NonFinite {
                    name: "exp(theta log std)",
                    index: d + j,
                    value: l.exp(),
                });
            }
        }
        self.mean.copy_from_slice(&theta[..d]);
        let floor = self.min_std.ln();
        for i in 0..d {
            let l = theta[d + i].max(floor);
            self.log_std[i] = l;
            self.std[i] = l.exp();
        }
        Ok(())
    }

    /// Draws w ~ N(m, diag s²).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> DVector<f64> {
        let mut w = DVector::zeros(self.dim());
        for i in 0..self.dim() {
            let e: f64 = rng.sample(StandardNormal);
            w[i] = self.mean[i] + self.std[i] * e;
        }
        w
    }

    /// Draws ε ~ N(0, I) into `eps_out` and w = m + s ⊙ ε into `w_out`.
    ///
    /// # Panics
    /// If an output's length differs from dim.
    pub fn sample_into<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        w_out: &mut [f64],
        eps_out: &mut [f64],
    ) {
        assert_eq!(
            w_out.len(),
            self.dim(),
            "sample_into: w_out has wrong length"
        );
        assert_eq!(
            eps_out.len(),
            self.dim(),
            "sample_into: eps_out has wrong length"
        );
        for i in 0..self.dim() {
            let e: f64 = rng.sample(StandardNormal);
            eps_out[i] = e;
            w_out[i] = self.mean[i] + self.std[i] * e;
        }
    }

    /// ε = (w − m)/s.
    ///
    /// # Panics
    /// If `w.len() != dim`.
    pub fn eps_of(&self, w: &[f64]) -> DVector<f64> {
        assert_eq!(w.len(), self.dim(), "eps_of: w has wrong length");
        DVector::from_iterator(
            self.dim(),
            (0..self.dim()).map(|i| (w[i] - self.mean[i]) / self.std[i]),
        )
    }

    /// w = m + s ⊙ ε.
    ///
    /// # Panics
    /// If `eps.len() != dim`.
    pub fn w_of(&self, eps: &[f64]) -> DVector<f64> {
        assert_eq!(eps.len(), self.dim(), "w_of: eps has wrong length");
        DVector::from_iterator(
            self.dim(),
            (0..self.dim()).map(|i| self.mean[i] + self.std[i] * eps[i]),
        )
    }

    /// log N(w; m, diag s²).
    ///
    /// # Panics
    /// If `w.len() != dim`.
    pub fn log_density(&self, w: &[f64]) -> f64 {
        assert_eq!(w.len(), self.dim(), "log_density: w has wrong length");
        (0..self.dim())
            .map(|i| {
                let z = (w[i] - self.mean[i]) / self.std[i];
                -0.5 * z * z - self.log_std[i] - HALF_LN_2PI
            })
            .sum()
    }

    /// Score u(w) = ((w − m)/s², (w − m)²/s² − 1) into `out` (length 2·dim), no allocation.
    ///
    /// # Panics
    /// If a length is wrong.
    pub fn score_into(&self, w: &[f64], out: &mut [f64]) {
        assert_eq!(w.len(), self.dim(), "score_into: w has wrong length");
        assert_eq!(
            out.len(),
            self.n_params(),
            "score_into: out has wrong length"
        );
        let d = self.dim();
        for i in 0..d {
            let e = (w[i] - self.mean[i]) / self.std[i];
            out[i] = e / self.std[i];
            out[d + i] = e * e - 1.0;
        }
    }

    /// Score u(w) = ∇_θ log N(w; m, diag s²).
    pub fn score(&self, w: &[f64]) -> DVector<f64> {
        let mut out = DVector::zeros(self.n_params());
        self.score_into(w, out.as_mut_slice());
        out
    }

    /// Score as a function of ε (w = m + s ⊙ ε): (ε/s, ε² − 1), written into `out`
    /// (length 2·dim), no allocation.
    ///
    /// # Panics
    /// If a length is wrong.
    pub fn score_of_eps_into(&self, eps: &[f64], out: &mut [f64]) {
        assert_eq!(eps.len(), self.dim(), "score_of_eps: eps has wrong length");
        assert_eq!(
            out.len(),
            self.n_params(),
            "score_of_eps: out has wrong length"
        );
        score_of_eps_std(eps, &self.std, out);
    }

    /// Score as a function of ε (w = m + s ⊙ ε): (ε/s, ε² − 1).
    ///
    /// # Panics
    /// If `eps.len() != dim`.
    pub fn score_of_eps(&self, eps: &[f64]) -> DVector<f64> {
        let mut out = DVector::zeros(self.n_params());
        self.score_of_eps_into(eps, out.as_mut_slice());
        out
    }

    /// Writes du/dw (2·dim × dim) into `out`: ∂u_{m_i}/∂w_i = 1/s_i²,
    /// ∂u_{log s_i}/∂w_i = 2(w_i − m_i)/s_i², zero elsewhere.
    ///
    /// # Panics
    /// If `w.len() != dim` or `out` is not 2·dim × dim.
    pub fn score_jacobian_w_into(&self, w: &[f64], out: &mut DMatrix<f64>) {
        assert_eq!(w.len(), self.dim(), "score_jacobian_w: w has wrong length");
        let d = self.dim();
        assert_eq!(
            out.shape(),
            (2 * d, d),
            "score_jacobian_w: out has wrong shape"
        );
        out.fill(0.0);
        for i in 0..d {
            let inv_var = 1.0 / (self.std[i] * self.std[i]);
            out[(i, i)] = inv_var;
            out[(d + i, i)] = 2.0 * (w[i] - self.mean[i]) * inv_var;
        }
    }

    /// Jacobian du/dw (2·dim × dim), see [`ParameterGaussian::score_jacobian_w_into`].
    ///
    /// # Panics
    /// If `w.len() != dim`.
    pub fn score_jacobian_w(&self, w: &[f64]) -> DMatrix<f64> {
        let mut j = DMatrix::zeros(self.n_params(), self.dim());
        self.score_jacobian_w_into(w, &mut j);
        j
    }

    /// Writes du/dε (2·dim × dim) into `out`: ∂u_{m_i}/∂ε_i = 1/s_i, ∂u_{log s_i}/∂ε_i = 2 ε_i.
    ///
    /// # Panics
    /// If `eps.len() != dim` or `out` is not 2·dim × dim.
    pub fn score_jacobian_eps_into(&self, eps: &[f64], out: &mut DMatrix<f64>) {
        assert_eq!(
            eps.len(),
            self.dim(),
            "score_jacobian_eps: eps has wrong length"
        );
        let d = self.dim();
        assert_eq!(
            out.shape(),
            (2 * d, d),
            "score_jacobian_eps: out has wrong shape"
        );
        out.fill(0.0);
        for i in 0..d {
            out[(i, i)] = 1.0 / self.std[i];
            out[(d + i, i)] = 2.0 * eps[i];
        }
    }

    /// Jacobian du/dε (2·dim × dim), see [`ParameterGaussian::score_jacobian_eps_into`].
    ///
    /// # Panics
    /// If `eps.len() != dim`.
    pub fn score_jacobian_eps(&self, eps: &[f64]) -> DMatrix<f64> {
        let mut j = DMatrix::zeros(self.n_params(), self.dim());
        self.score_jacobian_eps_into(eps, &mut j);
        j
    }

    /// Diagonal of the Fisher information, (1/s², 2).
    pub fn fisher_diag(&self) -> DVector<f64> {
        let d = self.dim();
        DVector::from_iterator(
            2 * d,
            (0..2 * d).map(|i| {
                if i < d {
                    1.0 / (self.std[i] * self.std[i])
                } else {
                    2.0
                }
            }),
        )
    }

    /// Fisher information G = diag(1/s², 2) as a matrix.
    pub fn fisher(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&self.fisher_diag())
    }

    /// Natural gradient G⁻¹ g = (s² ⊙ g_m, g_log s / 2).
    ///
    /// # Panics
    /// If `g.len() != n_params()`.
    pub fn natural_gradient(&self, g: &[f64]) -> DVector<f64> {
        assert_eq!(
            g.len(),
            self.n_params(),
            "natural_gradient: g has wrong length"
        );
        let d = self.dim();
        DVector::from_iterator(
            2 * d,
            (0..2 * d).map(|i| {
                if i < d {
                    self.std[i] * self.std[i] * g[i]
                } else {
                    0.5 * g[i]
                }
            }),
        )
    }

    /// √(gᵀ G⁻¹ g), the normaliser of a fixed-KL natural-gradient step.
    ///
    /// # Panics
    /// If `g.len() != n_params()`.
    pub fn fisher_norm(&self, g: &[f64]) -> f64 {
        let ng = self.natural_gradient(g);
        ng.iter().zip(g).map(|(a, b)| a * b).sum::<f64>().sqrt()
    }

    /// Deterministic controller a = W(w) φ (W(w) row-major, act_dim = `out.len()`,
    /// feat_dim = `phi.len()`); the same as [`crate::linear_act`].
    ///
    /// # Panics
    /// If `w.len() != out.len() * phi.len()`.
    pub fn act(w: &[f64], phi: &[f64], out: &mut [f64]) {
        crate::linear_act(w, phi, out);
    }
}

/// The parameter-space score at ε for stds s, (ε/s, ε² − 1), written into `out` (length 2·dim).
/// The one implementation of this formula: [`ParameterGaussian::score_of_eps_into`] and the
/// learner's [`crate::PolicyState::parameter_score`] both call it.
pub(crate) fn score_of_eps_std(eps: &[f64], std: &[f64], out: &mut [f64]) {
    let d = eps.len();
    for i in 0..d {
        out[i] = eps[i] / std[i];
        out[d + i] = eps[i] * eps[i] - 1.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_close, fd_gradient, fd_jacobian, mc_check_score};
    use crate::LinearGaussian;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn example() -> ParameterGaussian {
        ParameterGaussian::new(&[0.5, -1.0, 2.0, 0.0], &[0.3, 1.0, 2.5, 0.05]).unwrap()
    }

    #[test]
    fn construction_errors_carry_facts() {
        assert!(matches!(
            ParameterGaussian::new(&[], &[]),
            Err(PolicyError::ZeroDimension { .. })
        ));
        assert!(matches!(
            ParameterGaussian::new(&[0.0, 0.0], &[1.0]),
            Err(PolicyError::LengthMismatch {
                name: "std",
                expected: 2,
                got: 1
            })
        ));
        assert!(matches!(
            ParameterGaussian::new(&[0.0, 0.0], &[1.0, -1.0]),
            Err(PolicyError::NonPositiveStd { index: 1, .. })
        ));
        assert!(matches!(
            ParameterGaussian::new(&[0.0, f64::NAN], &[1.0, 1.0]),
            Err(PolicyError::NonFinite {
                name: "mean",
                index: 1,
                ..
            })
        ));
        assert!(matches!(
            ParameterGaussian::isotropic(&[0.0], 1e-4),
            Err(PolicyError::BelowStdFloor { .. })
        ));
        assert!(matches!(
            ParameterGaussian::from_params(&[0.0, 0.0, 0.0]),
            Err(PolicyError::LengthMismatch { name: "theta", .. })
        ));
        assert!(example().with_min_std(f64::NAN).is_err());
        assert!(
            example().with_min_std(0.1).is_err(),
            "s_3 = 0.05 is below 0.1"
        );
        let mut p = example();
        let before = p.clone();
        assert!(p.set_params(&[0.0; 3]).is_err());
        let mut th = p.params();
        th[6] = f64::NAN;
        assert!(p.set_params(th.as_slice()).is_err());
        th[6] = 710.0;
        assert!(matches!(
            p.set_params(th.as_slice()),
            Err(PolicyError::NonFinite { index: 6, .. })
        ));
        assert_eq!(p, before);
    }

    #[test]
    fn layout_eps_and_w_maps() {
        let p = example();
        let th = p.params();
        assert_eq!(p.n_params(), 8);
        assert_eq!(&th.as_slice()[..4], p.mean());
        assert_eq!(&th.as_slice()[4..], p.log_std());
        let w = [1.0, 0.0, -3.0, 0.2];
        let eps = p.eps_of(&w);
        assert_close(
            p.w_of(eps.as_slice()).as_slice(),
            &w,
            1e-14,
            "w_of(eps_of(w))",
        );
        assert_close(
            p.score_of_eps(eps.as_slice()).as_slice(),
            p.score(&w).as_slice(),
            1e-12,
            "score_of_eps",
        );
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut w1, mut e1) = ([0.0; 4], [0.0; 4]);
        p.sample_into(&mut rng, &mut w1, &mut e1);
        assert_close(p.w_of(&e1).as_slice(), &w1, 1e-15, "sample_into");
        let w2 = p.sample(&mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(
            w2.as_slice(),
            &w1,
            "sample and sample_into use the same stream"
        );
    }

    #[test]
    fn score_matches_finite_differences_of_log_density() {
        let p = example();
        for w in [
            [1.0, 0.0, -3.0, 0.2],
            [0.5, -1.0, 2.0, 0.0],
            [0.1, 2.0, 6.0, -0.1],
        ] {
            let fd = fd_gradient(p.params().as_slice(), |th| {
                ParameterGaussian::from_params(th).unwrap().log_density(&w)
            });
            assert_close(p.score(&w).as_slice(), &fd, 1e-6, "parameter score");
            let mut out = vec![0.0; 8];
            p.score_into(&w, &mut out);
            assert_eq!(out.as_slice(), p.score(&w).as_slice());
        }
    }

    #[test]
    fn score_jacobians_match_finite_differences() {
        let p = example();
        let w = [1.0, 0.0, -3.0, 0.2];
        let fd_w = fd_jacobian(&w, |x| p.score(x).as_slice().to_vec());
        assert_close(
            p.score_jacobian_w(&w).as_slice(),
            fd_w.as_slice(),
            1e-6,
            "du/dw",
        );
        let eps = p.eps_of(&w);
        let fd_e = fd_jacobian(eps.as_slice(), |e| {
            p.score(p.w_of(e).as_slice()).as_slice().to_vec()
        });
        assert_close(
            p.score_jacobian_eps(eps.as_slice()).as_slice(),
            fd_e.as_slice(),
            1e-6,
            "du/deps",
        );
        // The _into forms overwrite whatever the buffer held.
        let mut buf = DMatrix::from_element(8, 4, 9.0);
        p.score_jacobian_w_into(&w, &mut buf);
        assert_eq!(buf, p.score_jacobian_w(&w));
        buf.fill(-3.0);
        p.score_jacobian_eps_into(eps.as_slice(), &mut buf);
        assert_close(buf.as_slice(), fd_e.as_slice(), 1e-6, "du/deps into");
        let mut u = vec![5.0; 8];
        p.score_of_eps_into(eps.as_slice(), &mut u);
        assert_close(&u, p.score(&w).as_slice(), 1e-12, "score_of_eps_into");
    }

    #[test]
    fn monte_carlo_mean_score_zero_and_fisher() {
        let p = example();
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        mc_check_score(
            100_000,
            &p.fisher(),
            || p.score(p.sample(&mut rng).as_slice()),
            "parameter",
        );
    }

    #[test]
    fn natural_gradient_solves_fisher_system() {
        let p = example();
        let g = [1.0, -2.0, 0.5, 3.0, -1.0, 0.25, 4.0, -0.5];
        let ng = p.natural_gradient(&g);
        assert_close((p.fisher() * &ng).as_slice(), &g, 1e-13, "G G^-1 g");
        let quad: f64 = ng.iter().zip(&g).map(|(a, b)| a * b).sum();
        assert!((p.fisher_norm(&g) - quad.sqrt()).abs() < 1e-13);
        assert_close(
            p.fisher_diag().as_slice(),
            &[1.0 / 0.09, 1.0, 1.0 / 6.25, 400.0, 2.0, 2.0, 2.0, 2.0],
            1e-12,
            "G diag",
        );
    }

    #[test]
    fn set_params_floors_std() {
        let mut p = example().with_min_std(0.01).unwrap();
        let mut th = p.params();
        th[5] = -100.0;
        p.set_params(th.as_slice()).unwrap();
        assert_eq!(p.std()[1], 0.01f64.ln().exp());
        assert!(p.std().iter().all(|&s| s >= 0.01 * (1.0 - 1e-15)));
        assert!(p.log_density(p.mean()).is_finite());
    }

    #[test]
    fn act_matches_linear_gaussian_mean_action() {
        let mean = [0.5, -1.0, 0.25, 2.0, 0.1, -0.7];
        let lin = LinearGaussian::new(&DMatrix::from_row_slice(2, 3, &mean), &[1.0, 1.0]).unwrap();
        let phi = [0.9, -0.4, 1.0];
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        ParameterGaussian::act(&mean, &phi, &mut a);
        lin.mean_action(&phi, &mut b);
        assert_eq!(a, b);
        assert!((a[1] - (2.0 * 0.9 + 0.1 * -0.4 - 0.7)).abs() < 1e-15);
    }

    #[test]
    fn serde_round_trip_and_corrupt_input() {
        let p = example();
        let s = serde_json::to_string(&p).unwrap();
        let q: ParameterGaussian = serde_json::from_str(&s).unwrap();
        // serde_json without its `float_roundtrip` feature may parse the last bit differently, so
        // compare to 4 ulp here; bit-exact checkpoints need that feature (see the crate docs).
        assert_close(
            p.params().as_slice(),
            q.params().as_slice(),
            1e-15,
            "serde round trip",
        );
        assert_eq!(p.min_std(), q.min_std());
        let bad = r#"{"mean":[0.0,1.0],"log_std":[0.0],"min_std":0.001}"#;
        assert!(serde_json::from_str::<ParameterGaussian>(bad).is_err());
        let bad = r#"{"mean":[0.0],"log_std":[0.0],"min_std":-1.0}"#;
        assert!(serde_json::from_str::<ParameterGaussian>(bad).is_err());
    }

    fn theta_strategy() -> impl Strategy<Value = Vec<f64>> {
        (1usize..8).prop_flat_map(|d| {
            (
                prop::collection::vec(-10.0f64..10.0, d),
                prop::collection::vec(-4.0f64..2.0, d),
            )
                .prop_map(|(m, l)| m.into_iter().chain(l).collect())
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn params_round_trip_and_finite_values(theta in theta_strategy(), seed in any::<u64>()) {
            let p = ParameterGaussian::from_params(&theta).unwrap();
            let got = p.params();
            prop_assert_eq!(got.as_slice(), theta.as_slice());
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let w = p.sample(&mut rng);
            prop_assert!(p.log_density(w.as_slice()).is_finite());
            prop_assert!(p.score(w.as_slice()).iter().all(|v| v.is_finite()));
            let eps = p.eps_of(w.as_slice());
            let back = p.w_of(eps.as_slice());
            for i in 0..p.dim() {
                prop_assert!((back[i] - w[i]).abs() <= 1e-12 * (1.0 + w[i].abs()));
            }
        }

        #[test]
        fn score_averages_to_zero_and_squares_to_fisher(
            theta in theta_strategy(), seed in any::<u64>()
        ) {
            let p = ParameterGaussian::from_params(&theta).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let n = 10_000;
            let np = p.n_params();
            let (mut sum, mut sum_sq, mut u) = (vec![0.0; np], vec![0.0; np], vec![0.0; np]);
            let (mut w, mut e) = (vec![0.0; p.dim()], vec![0.0; p.dim()]);
            for _ in 0..n {
                p.sample_into(&mut rng, &mut w, &mut e);
                p.score_into(&w, &mut u);
                for i in 0..np {
                    sum[i] += u[i];
                    sum_sq[i] += u[i] * u[i];
                }
            }
            let g = p.fisher_diag();
            let nf = n as f64;
            for i in 0..np {
                // Var(u_i) = G_ii: 6 standard errors of the mean.
                let tol = 6.0 * (g[i] / nf).sqrt();
                let mean = sum[i] / nf;
                prop_assert!(mean.abs() <= tol, "E[u_{}] = {} tol {}", i, mean, tol);
                // u_m² = ε²/s² has variance 2 G_ii²; u_log s² = (ε² − 1)² has variance 56.
                let sd = if i < p.dim() { 2f64.sqrt() * g[i] } else { 56f64.sqrt() };
                let tol = 6.0 * sd / nf.sqrt();
                let second = sum_sq[i] / nf;
                prop_assert!((second - g[i]).abs() <= tol, "E[u_{}^2] = {} vs {} tol {}", i, second, g[i], tol);
            }
        }
    }
}
