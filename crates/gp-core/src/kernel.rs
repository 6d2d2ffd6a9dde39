//! Covariance functions: the [`Kernel`] trait and the squared-exponential kernel with its
//! Bayes–Hermite kernel means under a [`GaussianMeasure`].
//!
//! A kernel first turns a raw input into a prepared [`Kernel::Point`] (for the SE kernel the input
//! itself, for Fisher kernels the score and G⁻¹·score), so that a design of M points never
//! recomputes per-point work. Gradients are always with respect to the raw input x of the first
//! argument.

use nalgebra::{DMatrix, DVector};

use crate::error::check_len;
use crate::{GaussianMeasure, GpError};

/// A positive-definite covariance function k(x, x').
pub trait Kernel: Clone {
    /// Whatever the kernel precomputes for one input.
    type Point: Clone + std::fmt::Debug;

    /// Input dimension d.
    fn dim(&self) -> usize;

    /// Prepare an input of length [`Kernel::dim`].
    fn prepare(&self, x: &[f64]) -> Self::Point;

    /// k(a, b).
    fn value(&self, a: &Self::Point, b: &Self::Point) -> f64;

    /// Σ_i w_i ∂k(x, b_i)/∂x added into `grad` (length d), where `a = prepare(x)`. This weighted
    /// form is all that gradients of posterior quantities need, and lets feature kernels share
    /// one Jacobian evaluation across all points.
    fn grad_x_weighted(
        &self,
        x: &[f64],
        a: &Self::Point,
        bs: &[Self::Point],
        w: &[f64],
        grad: &mut [f64],
    );

    /// ∂k(x, b)/∂x written into `grad` (length d).
    fn grad_x(&self, x: &[f64], a: &Self::Point, b: &Self::Point, grad: &mut [f64]) {
        grad.iter_mut().for_each(|g| *g = 0.0);
        self.grad_x_weighted(x, a, std::slice::from_ref(b), &[1.0], grad);
    }

    /// d/dx k(x, x) (the total derivative) written into `grad`; for a symmetric kernel this is
    /// twice the partial derivative in the first argument.
    fn diag_grad(&self, x: &[f64], a: &Self::Point, grad: &mut [f64]) {
        grad.iter_mut().for_each(|g| *g = 0.0);
        self.grad_x_weighted(x, a, std::slice::from_ref(a), &[2.0], grad);
    }

    /// The amplitude (prior variance scale) that multiplies the whole kernel.
    fn amplitude(&self) -> f64;

    /// Replace the amplitude (must be finite and > 0; callers validate).
    fn set_amplitude(&mut self, amplitude: f64);
}

/// Kernel means of a kernel under the measure its quadrature integrates against.
///
/// `z(x) = ∫ k(x', x) dμ(x')` may be vector-valued (q components): q = 1 for scalar quadrature
/// (SE, BPG Model 1), q = n for BPG Model 2 whose measure is ∇p. `z0 = ∫∫ k dμ dμᵀ` is q×q.
pub trait KernelMean: Kernel {
    /// Number of components q of z(x).
    fn mean_dim(&self) -> usize;

    /// z(x) written into `out` (length q).
    fn kernel_mean(&self, x: &[f64], a: &Self::Point, out: &mut [f64]);

    /// The Jacobian ∂z/∂x (q×d) written into `out`.
    fn kernel_mean_jacobian(&self, x: &[f64], a: &Self::Point, out: &mut DMatrix<f64>);

    /// z0, the prior covariance (q×q) of the integral.
    fn initial_covariance(&self) -> DMatrix<f64>;
}

pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<(), GpError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(GpError::InvalidParameter {
            name,
            value,
            reason: "must be finite and > 0",
        })
    }
}

/// Squared-exponential (Gaussian) kernel k(x, x') = s² exp(−½ Σ_j (x_j − x'_j)²/ℓ_j²).
///
/// `amplitude` is s² (the prior variance of f), `lengthscales` the ℓ_j.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SquaredExponential {
    amplitude: f64,
    lengthscales: DVector<f64>,
}

impl SquaredExponential {
    /// An SE kernel with amplitude s² > 0 and length-scales ℓ_j > 0.
    pub fn new(amplitude: f64, lengthscales: DVector<f64>) -> Result<Self, GpError> {
        check_positive("amplitude", amplitude)?;
        if lengthscales.is_empty() {
            return Err(GpError::DimensionMismatch {
                what: "SquaredExponential lengthscales",
                expected: 1,
                got: 0,
            });
        }
        for &l in lengthscales.iter() {
            check_positive("lengthscale", l)?;
        }
        Ok(Self {
            amplitude,
            lengthscales,
        })
    }

    /// An isotropic SE kernel in `dim` dimensions.
    pub fn isotropic(dim: usize, amplitude: f64, lengthscale: f64) -> Result<Self, GpError> {
        Self::new(amplitude, DVector::from_element(dim, lengthscale))
    }

    /// The length-scales ℓ.
    pub fn lengthscales(&self) -> &DVector<f64> {
        &self.lengthscales
    }

    /// k(x, y) on raw slices.
    pub fn eval(&self, x: &[f64], y: &[f64]) -> f64 {
        let mut q = 0.0;
        for j in 0..x.len() {
            let d = (x[j] - y[j]) / self.lengthscales[j];
            q += d * d;
        }
        self.amplitude * (-0.5 * q).exp()
    }

    fn check_measure(&self, m: &GaussianMeasure) -> Result<(), GpError> {
        check_len(
            "measure for SquaredExponential",
            self.lengthscales.len(),
            m.dim(),
        )
    }

    /// Kernel mean z(x) = ∫ k(x', x) N(x'; μ, diag σ²) dx'
    /// = s² Π_j √(ℓ_j²/(ℓ_j² + σ_j²)) exp(−½ Σ_j (x_j − μ_j)²/(ℓ_j² + σ_j²)).
    pub fn kernel_mean(&self, m: &GaussianMeasure, x: &[f64]) -> Result<f64, GpError> {
        self.check_measure(m)?;
        Ok(self.kernel_mean_unchecked(m, x))
    }

    fn kernel_mean_unchecked(&self, m: &GaussianMeasure, x: &[f64]) -> f64 {
        let mut pre = self.amplitude;
        let mut q = 0.0;
        for j in 0..x.len() {
            let l2 = self.lengthscales[j] * self.lengthscales[j];
            let s2 = m.std()[j] * m.std()[j];
            pre *= (l2 / (l2 + s2)).sqrt();
            let d = x[j] - m.mean()[j];
            q += d * d / (l2 + s2);
        }
        pre * (-0.5 * q).exp()
    }

    /// ∇_x z(x) = −z(x) (x − μ)/(ℓ² + σ²) (componentwise).
    pub fn kernel_mean_grad_x(
        &self,
        m: &GaussianMeasure,
        x: &[f64],
    ) -> Result<DVector<f64>, GpError> {
        self.check_measure(m)?;
        let z = self.kernel_mean_unchecked(m, x);
        Ok(DVector::from_fn(x.len(), |j, _| {
            let l2 = self.lengthscales[j].powi(2);
            -z * (x[j] - m.mean()[j]) / (l2 + m.std()[j].powi(2))
        }))
    }

    /// ∇_μ z(x) = z(x) (x − μ)/(ℓ² + σ²): the derivative with respect to the measure's mean, which
    /// gives the posterior mean of ∇_μ ∫ f dN(μ, σ²) (GIBO-style gradients).
    pub fn kernel_mean_grad_mean(
        &self,
        m: &GaussianMeasure,
        x: &[f64],
    ) -> Result<DVector<f64>, GpError> {
        Ok(-self.kernel_mean_grad_x(m, x)?)
    }

    /// z0 = ∫∫ k(x, x') dN dN = s² Π_j √(ℓ_j²/(ℓ_j² + 2σ_j²)).
    pub fn initial_variance(&self, m: &GaussianMeasure) -> Result<f64, GpError> {
        self.check_measure(m)?;
        Ok(self.initial_variance_unchecked(m))
    }

    fn initial_variance_unchecked(&self, m: &GaussianMeasure) -> f64 {
        let mut v = self.amplitude;
        for j in 0..self.lengthscales.len() {
            let l2 = self.lengthscales[j].powi(2);
            v *= (l2 / (l2 + 2.0 * m.std()[j].powi(2))).sqrt();
        }
        v
    }
}

impl Kernel for SquaredExponential {
    type Point = Vec<f64>;

    fn dim(&self) -> usize {
        self.lengthscales.len()
    }

    fn prepare(&self, x: &[f64]) -> Vec<f64> {
        x.to_vec()
    }

    fn value(&self, a: &Vec<f64>, b: &Vec<f64>) -> f64 {
        self.eval(a, b)
    }

    fn grad_x_weighted(
        &self,
        x: &[f64],
        _a: &Vec<f64>,
        bs: &[Vec<f64>],
        w: &[f64],
        grad: &mut [f64],
    ) {
        for (b, &wi) in bs.iter().zip(w) {
            if wi == 0.0 {
                continue;
            }
            let k = self.eval(x, b);
            for j in 0..x.len() {
                let l2 = self.lengthscales[j] * self.lengthscales[j];
                grad[j] -= wi * k * (x[j] - b[j]) / l2;
            }
        }
    }

    fn diag_grad(&self, _x: &[f64], _a: &Vec<f64>, grad: &mut [f64]) {
        grad.iter_mut().for_each(|g| *g = 0.0);
    }

    fn amplitude(&self) -> f64 {
        self.amplitude
    }

    fn set_amplitude(&mut self, amplitude: f64) {
        self.amplitude = amplitude;
    }
}

/// The SE kernel bound to the Gaussian measure it is integrated against: the kernel of
/// Bayes–Hermite quadrature (q = 1).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SeUnderGaussian {
    kernel: SquaredExponential,
    measure: GaussianMeasure,
}

impl SeUnderGaussian {
    /// Bind `kernel` to `measure` (dimensions must agree).
    pub fn new(kernel: SquaredExponential, measure: GaussianMeasure) -> Result<Self, GpError> {
        kernel.check_measure(&measure)?;
        Ok(Self { kernel, measure })
    }

    /// The kernel.
    pub fn kernel(&self) -> &SquaredExponential {
        &self.kernel
    }

    /// The measure.
    pub fn measure(&self) -> &GaussianMeasure {
        &self.measure
    }
}

impl Kernel for SeUnderGaussian {
    type Point = Vec<f64>;

    fn dim(&self) -> usize {
        self.kernel.dim()
    }

    fn prepare(&self, x: &[f64]) -> Vec<f64> {
        x.to_vec()
    }

    fn value(&self, a: &Vec<f64>, b: &Vec<f64>) -> f64 {
        self.kernel.eval(a, b)
    }

    fn grad_x_weighted(
        &self,
        x: &[f64],
        a: &Vec<f64>,
        bs: &[Vec<f64>],
        w: &[f64],
        grad: &mut [f64],
    ) {
        self.kernel.grad_x_weighted(x, a, bs, w, grad)
    }

    fn diag_grad(&self, x: &[f64], a: &Vec<f64>, grad: &mut [f64]) {
        self.kernel.diag_grad(x, a, grad)
    }

    fn amplitude(&self) -> f64 {
        self.kernel.amplitude
    }

    fn set_amplitude(&mut self, amplitude: f64) {
        self.kernel.amplitude = amplitude;
    }
}

impl KernelMean for SeUnderGaussian {
    fn mean_dim(&self) -> usize {
        1
    }

    fn kernel_mean(&self, x: &[f64], _a: &Vec<f64>, out: &mut [f64]) {
        out[0] = self.kernel.kernel_mean_unchecked(&self.measure, x);
    }

    fn kernel_mean_jacobian(&self, x: &[f64], _a: &Vec<f64>, out: &mut DMatrix<f64>) {
        let z = self.kernel.kernel_mean_unchecked(&self.measure, x);
        for j in 0..x.len() {
            let l2 = self.kernel.lengthscales[j].powi(2);
            out[(0, j)] =
                -z * (x[j] - self.measure.mean()[j]) / (l2 + self.measure.std()[j].powi(2));
        }
    }

    fn initial_covariance(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.kernel.initial_variance_unchecked(&self.measure))
    }
}
