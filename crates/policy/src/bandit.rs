//! The seed paper's one-dimensional Gaussian bandit policy (seed §5).

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{check_finite, check_len, PolicyError, Result};
use crate::HALF_LN_2PI;

/// Gaussian bandit policy π(a) = N(μ, σ²) with parameters θ = (μ, σ) (in this order).
///
/// Score u(a) = ∇_θ log π(a) = ((a − μ)/σ², ((a − μ)² − σ²)/σ³), analytic Fisher information
/// G = E[u uᵀ] = diag(1/σ², 2/σ²). σ is the parameter itself (not its log), as in the paper, so
/// an update may try to make it non-positive: [`GaussianBandit::set_params`] refuses that with
/// [`PolicyError::NonPositiveStd`] and leaves the policy unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "BanditRepr")]
pub struct GaussianBandit {
    mu: f64,
    sigma: f64,
}

/// Unvalidated serde form of [`GaussianBandit`].
#[derive(Deserialize)]
struct BanditRepr {
    mu: f64,
    sigma: f64,
}

impl TryFrom<BanditRepr> for GaussianBandit {
    type Error = PolicyError;
    fn try_from(r: BanditRepr) -> Result<Self> {
        GaussianBandit::new(r.mu, r.sigma)
    }
}

impl GaussianBandit {
    /// Number of parameters, n = 2.
    pub const N_PARAMS: usize = 2;

    /// Builds N(mu, sigma²); `mu` must be finite and `sigma` finite and > 0.
    pub fn new(mu: f64, sigma: f64) -> Result<Self> {
        check_finite("mu", &[mu])?;
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(PolicyError::NonPositiveStd {
                name: "sigma",
                index: 0,
                value: sigma,
            });
        }
        Ok(Self { mu, sigma })
    }

    /// Mean μ.
    pub fn mu(&self) -> f64 {
        self.mu
    }

    /// Standard deviation σ.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Number of parameters (2).
    pub fn n_params(&self) -> usize {
        Self::N_PARAMS
    }

    /// θ = (μ, σ).
    pub fn params(&self) -> DVector<f64> {
        DVector::from_vec(vec![self.mu, self.sigma])
    }

    /// Sets θ = (μ, σ). Errors (and leaves `self` unchanged) on a wrong length, a non-finite μ
    /// or σ ≤ 0.
    pub fn set_params(&mut self, theta: &[f64]) -> Result<()> {
        check_len("theta", Self::N_PARAMS, theta.len())?;
        *self = Self::new(theta[0], theta[1])?;
        Ok(())
    }

    /// Draws a ~ N(μ, σ²).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        let eps: f64 = rng.sample(StandardNormal);
        self.mu + self.sigma * eps
    }

    /// log N(a; μ, σ²).
    pub fn log_density(&self, a: f64) -> f64 {
        let z = (a - self.mu) / self.sigma;
        -0.5 * z * z - self.sigma.ln() - HALF_LN_2PI
    }

    /// Score u(a) = ((a − μ)/σ², ((a − μ)² − σ²)/σ³) as an array.
    pub fn score_array(&self, a: f64) -> [f64; 2] {
        let d = a - self.mu;
        let s2 = self.sigma * self.sigma;
        [d / s2, (d * d - s2) / (s2 * self.sigma)]
    }

    /// Score u(a) = ∇_θ log π(a).
    pub fn score(&self, a: f64) -> DVector<f64> {
        DVector::from_row_slice(&self.score_array(a))
    }

    /// Derivative of the score with respect to the action, du/da = (1/σ², 2(a − μ)/σ³).
    /// This is what an active sampler needs when it moves the action.
    pub fn score_jacobian_array(&self, a: f64) -> [f64; 2] {
        let s2 = self.sigma * self.sigma;
        [1.0 / s2, 2.0 * (a - self.mu) / (s2 * self.sigma)]
    }

    /// du/da as a vector (a 2×1 Jacobian).
    pub fn score_jacobian(&self, a: f64) -> DVector<f64> {
        DVector::from_row_slice(&self.score_jacobian_array(a))
    }

    /// Diagonal of the Fisher information, (1/σ², 2/σ²).
    pub fn fisher_diag(&self) -> DVector<f64> {
        let s2 = self.sigma * self.sigma;
        DVector::from_vec(vec![1.0 / s2, 2.0 / s2])
    }

    /// Fisher information G = diag(1/σ², 2/σ²).
    pub fn fisher(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&self.fisher_diag())
    }

    /// Natural gradient G⁻¹ g = (σ² g₀, σ² g₁ / 2).
    ///
    /// # Panics
    /// If `g.len() != 2`.
    pub fn natural_gradient(&self, g: &[f64]) -> DVector<f64> {
        assert_eq!(
            g.len(),
            Self::N_PARAMS,
            "natural_gradient: g has wrong length"
        );
        let s2 = self.sigma * self.sigma;
        DVector::from_vec(vec![s2 * g[0], 0.5 * s2 * g[1]])
    }

    /// √(gᵀ G⁻¹ g), the normaliser of a fixed-KL natural-gradient step.
    ///
    /// # Panics
    /// If `g.len() != 2`.
    pub fn fisher_norm(&self, g: &[f64]) -> f64 {
        let ng = self.natural_gradient(g);
        (g[0] * ng[0] + g[1] * ng[1]).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_close, fd_gradient, mc_check_score};
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn rejects_bad_sigma() {
        assert!(matches!(
            GaussianBandit::new(0.0, 0.0),
            Err(PolicyError::NonPositiveStd { value, .. }) if value == 0.0
        ));
        assert!(GaussianBandit::new(0.0, -1.0).is_err());
        assert!(GaussianBandit::new(0.0, f64::NAN).is_err());
        assert!(GaussianBandit::new(f64::INFINITY, 1.0).is_err());
        let mut p = GaussianBandit::new(0.0, 3.0).unwrap();
        assert!(p.set_params(&[1.0, -0.5]).is_err());
        assert_eq!(
            p.params().as_slice(),
            &[0.0, 3.0],
            "failed update must not change θ"
        );
        assert!(matches!(
            p.set_params(&[1.0]),
            Err(PolicyError::LengthMismatch {
                expected: 2,
                got: 1,
                ..
            })
        ));
    }

    #[test]
    fn score_matches_finite_differences_of_log_density() {
        let p = GaussianBandit::new(0.7, 1.9).unwrap();
        for &a in &[-4.0, -0.3, 0.7, 2.5, 6.0] {
            let fd = fd_gradient(p.params().as_slice(), |th| {
                GaussianBandit::new(th[0], th[1]).unwrap().log_density(a)
            });
            assert_close(p.score(a).as_slice(), &fd, 1e-6, "bandit score");
        }
    }

    #[test]
    fn score_jacobian_matches_finite_differences() {
        let p = GaussianBandit::new(-1.2, 0.8).unwrap();
        for &a in &[-3.0, -1.2, 0.4, 2.0] {
            let h = 1e-5;
            let up = p.score_array(a + h);
            let dn = p.score_array(a - h);
            let fd = [(up[0] - dn[0]) / (2.0 * h), (up[1] - dn[1]) / (2.0 * h)];
            assert_close(p.score_jacobian(a).as_slice(), &fd, 1e-6, "bandit du/da");
        }
    }

    #[test]
    fn seed_setting_fisher_and_natural_gradient() {
        // θ = (0, 3): G = diag(1/9, 2/9).
        let p = GaussianBandit::new(0.0, 3.0).unwrap();
        assert_close(
            p.fisher_diag().as_slice(),
            &[1.0 / 9.0, 2.0 / 9.0],
            1e-15,
            "G",
        );
        let g = [6.0, -6.0];
        let ng = p.natural_gradient(&g);
        let gm = p.fisher();
        let back = &gm * &ng;
        assert_close(back.as_slice(), &g, 1e-14, "G G^-1 g");
        // gᵀ G⁻¹ g = 36·9 + 36·4.5 = 486.
        assert!((p.fisher_norm(&g) - 486f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn monte_carlo_mean_score_zero_and_fisher() {
        let p = GaussianBandit::new(0.0, 3.0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        mc_check_score(
            200_000,
            &p.fisher(),
            || p.score(p.sample(&mut rng)),
            "bandit",
        );
    }

    #[test]
    fn serde_round_trip_and_validation() {
        let p = GaussianBandit::new(0.25, 1.5).unwrap();
        let s = serde_json::to_string(&p).unwrap();
        let q: GaussianBandit = serde_json::from_str(&s).unwrap();
        assert_eq!(p, q);
        let bad: std::result::Result<GaussianBandit, _> =
            serde_json::from_str(r#"{"mu":0.0,"sigma":-1.0}"#);
        assert!(bad.is_err());
    }

    proptest! {
        #[test]
        fn params_round_trip_and_finite_log_density(
            mu in -50.0f64..50.0, sigma in 1e-3f64..50.0, a in -200.0f64..200.0
        ) {
            let mut p = GaussianBandit::new(0.0, 1.0).unwrap();
            p.set_params(&[mu, sigma]).unwrap();
            let theta = p.params();
            prop_assert_eq!(theta.as_slice(), &[mu, sigma]);
            prop_assert!(p.log_density(a).is_finite());
            prop_assert!(p.score(a).iter().all(|v| v.is_finite()));
        }
    }
}
