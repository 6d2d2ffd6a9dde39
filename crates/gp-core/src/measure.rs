//! Gaussian measures with diagonal covariance: the p(x) that Bayesian quadrature integrates
//! against, the distribution the active sampler draws its starts from and the centre/scale of its
//! trust region.

use nalgebra::DVector;
use rand::Rng;
use rand_distr::StandardNormal;

use crate::error::check_len;
use crate::GpError;

/// N(mean, diag(std²)) in any dimension.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GaussianMeasure {
    mean: DVector<f64>,
    std: DVector<f64>,
}

impl GaussianMeasure {
    /// A measure with the given mean and per-coordinate standard deviations (finite, > 0).
    pub fn new(mean: DVector<f64>, std: DVector<f64>) -> Result<Self, GpError> {
        check_len("GaussianMeasure std", mean.len(), std.len())?;
        if mean.is_empty() {
            return Err(GpError::DimensionMismatch {
                what: "GaussianMeasure mean",
                expected: 1,
                got: 0,
            });
        }
        if mean.iter().any(|m| !m.is_finite()) {
            return Err(GpError::NonFinite {
                what: "GaussianMeasure mean",
            });
        }
        if let Some(&s) = std.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(GpError::InvalidParameter {
                name: "std",
                value: s,
                reason: "standard deviations must be finite and > 0",
            });
        }
        Ok(Self { mean, std })
    }

    /// The standard normal N(0, I) in `dim` dimensions.
    pub fn standard(dim: usize) -> Result<Self, GpError> {
        Self::new(DVector::zeros(dim), DVector::from_element(dim, 1.0))
    }

    /// A one-dimensional N(mean, std²).
    pub fn scalar(mean: f64, std: f64) -> Result<Self, GpError> {
        Self::new(
            DVector::from_element(1, mean),
            DVector::from_element(1, std),
        )
    }

    /// Number of coordinates.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The mean μ.
    pub fn mean(&self) -> &DVector<f64> {
        &self.mean
    }

    /// The per-coordinate standard deviations σ.
    pub fn std(&self) -> &DVector<f64> {
        &self.std
    }

    /// One draw x = μ + σ ⊙ ε, ε ~ N(0, I).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> DVector<f64> {
        DVector::from_iterator(
            self.dim(),
            self.mean.iter().zip(self.std.iter()).map(|(m, s)| {
                let e: f64 = rng.sample(StandardNormal);
                m + s * e
            }),
        )
    }

    /// Log-density at `x` (slice of length `dim`).
    pub fn log_density(&self, x: &[f64]) -> f64 {
        let mut acc = 0.0;
        for j in 0..self.dim() {
            let e = (x[j] - self.mean[j]) / self.std[j];
            acc += -0.5 * e * e - self.std[j].ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        }
        acc
    }

    /// Project `x` in place onto the box |x_j − μ_j| ≤ r σ_j.
    pub fn clamp_to_box(&self, x: &mut [f64], r: f64) {
        for j in 0..self.dim() {
            let lo = self.mean[j] - r * self.std[j];
            let hi = self.mean[j] + r * self.std[j];
            x[j] = x[j].clamp(lo, hi);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn rejects_bad_parameters() {
        assert!(GaussianMeasure::scalar(0.0, 0.0).is_err());
        assert!(GaussianMeasure::scalar(0.0, -1.0).is_err());
        assert!(GaussianMeasure::scalar(f64::NAN, 1.0).is_err());
        assert!(GaussianMeasure::new(DVector::zeros(2), DVector::from_element(3, 1.0)).is_err());
        assert!(GaussianMeasure::standard(0).is_err());
    }

    #[test]
    fn samples_have_the_stated_moments() {
        // 20 000 draws: standard error of the mean 2/sqrt(2e4) ~ 0.014, tolerance 0.06 (> 4 s.e.).
        let m = GaussianMeasure::new(
            DVector::from_vec(vec![1.0, -2.0]),
            DVector::from_vec(vec![2.0, 0.5]),
        )
        .unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let n = 20_000;
        let mut s1 = DVector::zeros(2);
        let mut s2 = DVector::zeros(2);
        for _ in 0..n {
            let x = m.sample(&mut rng);
            s1 += &x;
            s2 += x.component_mul(&x);
        }
        let mean = s1 / n as f64;
        let var = s2 / n as f64 - mean.component_mul(&mean);
        assert!((mean[0] - 1.0).abs() < 0.06 && (mean[1] + 2.0).abs() < 0.06);
        assert!((var[0] - 4.0).abs() < 0.2 && (var[1] - 0.25).abs() < 0.02);
    }

    #[test]
    fn clamp_projects_onto_the_box() {
        let m = GaussianMeasure::scalar(1.0, 2.0).unwrap();
        let mut x = [100.0];
        m.clamp_to_box(&mut x, 3.0);
        assert_eq!(x[0], 7.0);
        let mut y = [-100.0];
        m.clamp_to_box(&mut y, 3.0);
        assert_eq!(y[0], -5.0);
    }
}
