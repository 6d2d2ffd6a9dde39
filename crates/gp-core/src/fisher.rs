//! Fisher kernels of Bayesian policy gradient (Ghavamzadeh & Engel), built on any policy's score.
//!
//! A [`ScoreMap`] gives the score u(x) = ∇_θ log p(x; θ) of the measure being integrated against,
//! its Jacobian ∂u/∂x (for the active sampler's gradients) and the Fisher information
//! G = E[u uᵀ] (analytic or estimated: the kernels only assume E\[u\] = 0 and E[u uᵀ] = G).
//!
//! - [`QuadraticFisher`]: k = a (1 + u(x)ᵀ G⁻¹ u(x'))², BPG Model 1 (measure p, q = 1):
//!   z(x) = a (1 + u(x)ᵀ G⁻¹ u(x)), z0 = a (1 + n).
//! - [`LinearFisher`]: k = a (u(x)ᵀ G⁻¹ u(x') + c), BPG Model 2 (measure ∇p, q = n):
//!   Z(x) = a u(x), Z0 = a G (the constant integrates to zero against ∇p).

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::error::check_finite;
use crate::kernel::{check_positive, Kernel, KernelMean};
use crate::GpError;

/// The score of a parametric measure p(x; θ) at fixed θ.
pub trait ScoreMap: Clone {
    /// Dimension d of x.
    fn input_dim(&self) -> usize;
    /// Dimension n of θ (and of u).
    fn param_dim(&self) -> usize;
    /// u(x) = ∇_θ log p(x; θ) written into `out` (length n).
    fn score(&self, x: &[f64], out: &mut [f64]);
    /// ∂u/∂x (n×d) written into `out`.
    fn score_jacobian(&self, x: &[f64], out: &mut DMatrix<f64>);
    /// The Fisher information G (n×n, symmetric positive definite).
    fn fisher(&self) -> DMatrix<f64>;
}

/// Score of parameter-space exploration in standardised coordinates: w = m + s ⊙ ε with
/// ε ~ N(0, I) (so x = ε and the measure is N(0, I)), θ = (m, log s):
/// u = (ε/s, ε² − 1), ∂u/∂ε = [diag(1/s); diag(2ε)], G = diag(1/s², 2).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParameterSpaceScore {
    s: DVector<f64>,
}

impl ParameterSpaceScore {
    /// The score for exploration standard deviations `s` (finite, > 0).
    pub fn new(s: DVector<f64>) -> Result<Self, GpError> {
        if s.is_empty() {
            return Err(GpError::DimensionMismatch {
                what: "ParameterSpaceScore s",
                expected: 1,
                got: 0,
            });
        }
        for &v in s.iter() {
            check_positive("s", v)?;
        }
        Ok(Self { s })
    }

    /// The exploration standard deviations.
    pub fn s(&self) -> &DVector<f64> {
        &self.s
    }
}

impl ScoreMap for ParameterSpaceScore {
    fn input_dim(&self) -> usize {
        self.s.len()
    }

    fn param_dim(&self) -> usize {
        2 * self.s.len()
    }

    fn score(&self, x: &[f64], out: &mut [f64]) {
        let d = self.s.len();
        for j in 0..d {
            out[j] = x[j] / self.s[j];
            out[d + j] = x[j] * x[j] - 1.0;
        }
    }

    fn score_jacobian(&self, x: &[f64], out: &mut DMatrix<f64>) {
        let d = self.s.len();
        out.fill(0.0);
        for j in 0..d {
            out[(j, j)] = 1.0 / self.s[j];
            out[(d + j, j)] = 2.0 * x[j];
        }
    }

    fn fisher(&self) -> DMatrix<f64> {
        let d = self.s.len();
        let mut g = DMatrix::zeros(2 * d, 2 * d);
        for j in 0..d {
            g[(j, j)] = 1.0 / (self.s[j] * self.s[j]);
            g[(d + j, d + j)] = 2.0;
        }
        g
    }
}

/// A prepared input of a Fisher kernel: u(x), G⁻¹ u(x) and uᵀ G⁻¹ u.
#[derive(Debug, Clone, PartialEq)]
pub struct FisherPoint {
    /// u(x).
    pub u: DVector<f64>,
    /// G⁻¹ u(x).
    pub ginv_u: DVector<f64>,
    /// u(x)ᵀ G⁻¹ u(x).
    pub quad: f64,
}

/// Shared part of both Fisher kernels: the score map and the Cholesky factor of G.
#[derive(Debug, Clone)]
struct FisherCore<S> {
    score: S,
    chol: Cholesky<f64, Dyn>,
    fisher: DMatrix<f64>,
}

impl<S: ScoreMap> FisherCore<S> {
    fn new(score: S) -> Result<Self, GpError> {
        let g = score.fisher();
        let n = score.param_dim();
        if g.nrows() != n || g.ncols() != n {
            return Err(GpError::DimensionMismatch {
                what: "Fisher information",
                expected: n,
                got: g.nrows(),
            });
        }
        check_finite("Fisher information", g.iter())?;
        let chol = Cholesky::new(g.clone()).ok_or(GpError::FisherNotPositiveDefinite { dim: n })?;
        Ok(Self {
            score,
            chol,
            fisher: g,
        })
    }

    fn prepare(&self, x: &[f64]) -> FisherPoint {
        let mut u = DVector::zeros(self.score.param_dim());
        self.score.score(x, u.as_mut_slice());
        let ginv_u = self.chol.solve(&u);
        let quad = u.dot(&ginv_u);
        FisherPoint { u, ginv_u, quad }
    }

    /// J(x)ᵀ v into grad (added).
    fn add_jt(&self, x: &[f64], v: &DVector<f64>, grad: &mut [f64]) {
        let mut j = DMatrix::zeros(self.score.param_dim(), self.score.input_dim());
        self.score.score_jacobian(x, &mut j);
        let g = j.tr_mul(v);
        for (o, gi) in grad.iter_mut().zip(g.iter()) {
            *o += gi;
        }
    }
}

/// Quadratic Fisher kernel k(x, x') = a (1 + u(x)ᵀ G⁻¹ u(x'))²: BPG Model 1.
#[derive(Debug, Clone)]
pub struct QuadraticFisher<S> {
    core: FisherCore<S>,
    amplitude: f64,
}

impl<S: ScoreMap> QuadraticFisher<S> {
    /// The kernel for `score` with amplitude `a > 0` (1 is the unscaled kernel of the paper).
    pub fn new(score: S, amplitude: f64) -> Result<Self, GpError> {
        check_positive("amplitude", amplitude)?;
        Ok(Self {
            core: FisherCore::new(score)?,
            amplitude,
        })
    }

    /// The score map.
    pub fn score_map(&self) -> &S {
        &self.core.score
    }

    /// The Fisher information used by the kernel.
    pub fn fisher(&self) -> &DMatrix<f64> {
        &self.core.fisher
    }

    /// k(x, y) on raw inputs.
    pub fn eval(&self, x: &[f64], y: &[f64]) -> f64 {
        self.value(&self.prepare(x), &self.prepare(y))
    }
}

impl<S: ScoreMap> Kernel for QuadraticFisher<S> {
    type Point = FisherPoint;

    fn dim(&self) -> usize {
        self.core.score.input_dim()
    }

    fn prepare(&self, x: &[f64]) -> FisherPoint {
        self.core.prepare(x)
    }

    fn value(&self, a: &FisherPoint, b: &FisherPoint) -> f64 {
        let t = 1.0 + a.u.dot(&b.ginv_u);
        self.amplitude * t * t
    }

    fn grad_x_weighted(
        &self,
        x: &[f64],
        a: &FisherPoint,
        bs: &[FisherPoint],
        w: &[f64],
        grad: &mut [f64],
    ) {
        // ∂/∂x a (1 + u(x)·G⁻¹u_b)² = 2a (1 + u·G⁻¹u_b) Jᵀ G⁻¹ u_b.
        let mut v = DVector::zeros(a.u.len());
        for (b, &wi) in bs.iter().zip(w) {
            let coef = 2.0 * self.amplitude * wi * (1.0 + a.u.dot(&b.ginv_u));
            v.axpy(coef, &b.ginv_u, 1.0);
        }
        self.core.add_jt(x, &v, grad);
    }

    fn amplitude(&self) -> f64 {
        self.amplitude
    }

    fn set_amplitude(&mut self, amplitude: f64) {
        self.amplitude = amplitude;
    }
}

impl<S: ScoreMap> KernelMean for QuadraticFisher<S> {
    fn mean_dim(&self) -> usize {
        1
    }

    fn kernel_mean(&self, _x: &[f64], a: &FisherPoint, out: &mut [f64]) {
        out[0] = self.amplitude * (1.0 + a.quad);
    }

    fn kernel_mean_jacobian(&self, x: &[f64], a: &FisherPoint, out: &mut DMatrix<f64>) {
        let mut g = vec![0.0; self.dim()];
        self.core
            .add_jt(x, &(2.0 * self.amplitude * &a.ginv_u), &mut g);
        for (j, gj) in g.into_iter().enumerate() {
            out[(0, j)] = gj;
        }
    }

    fn initial_covariance(&self) -> DMatrix<f64> {
        DMatrix::from_element(
            1,
            1,
            self.amplitude * (1.0 + self.core.score.param_dim() as f64),
        )
    }
}

/// Linear Fisher kernel plus a constant, k(x, x') = a (u(x)ᵀ G⁻¹ u(x') + c): BPG Model 2.
#[derive(Debug, Clone)]
pub struct LinearFisher<S> {
    core: FisherCore<S>,
    amplitude: f64,
    constant: f64,
}

impl<S: ScoreMap> LinearFisher<S> {
    /// The kernel for `score` with amplitude `a > 0` and constant `c ≥ 0` (relative to a).
    pub fn new(score: S, amplitude: f64, constant: f64) -> Result<Self, GpError> {
        check_positive("amplitude", amplitude)?;
        if !(constant.is_finite() && constant >= 0.0) {
            return Err(GpError::InvalidParameter {
                name: "constant",
                value: constant,
                reason: "must be finite and >= 0",
            });
        }
        Ok(Self {
            core: FisherCore::new(score)?,
            amplitude,
            constant,
        })
    }

    /// The score map.
    pub fn score_map(&self) -> &S {
        &self.core.score
    }

    /// The Fisher information used by the kernel.
    pub fn fisher(&self) -> &DMatrix<f64> {
        &self.core.fisher
    }

    /// The constant c.
    pub fn constant(&self) -> f64 {
        self.constant
    }

    /// k(x, y) on raw inputs.
    pub fn eval(&self, x: &[f64], y: &[f64]) -> f64 {
        self.value(&self.prepare(x), &self.prepare(y))
    }
}

impl<S: ScoreMap> Kernel for LinearFisher<S> {
    type Point = FisherPoint;

    fn dim(&self) -> usize {
        self.core.score.input_dim()
    }

    fn prepare(&self, x: &[f64]) -> FisherPoint {
        self.core.prepare(x)
    }

    fn value(&self, a: &FisherPoint, b: &FisherPoint) -> f64 {
        self.amplitude * (a.u.dot(&b.ginv_u) + self.constant)
    }

    fn grad_x_weighted(
        &self,
        x: &[f64],
        a: &FisherPoint,
        bs: &[FisherPoint],
        w: &[f64],
        grad: &mut [f64],
    ) {
        let mut v = DVector::zeros(a.u.len());
        for (b, &wi) in bs.iter().zip(w) {
            v.axpy(self.amplitude * wi, &b.ginv_u, 1.0);
        }
        self.core.add_jt(x, &v, grad);
    }

    fn amplitude(&self) -> f64 {
        self.amplitude
    }

    fn set_amplitude(&mut self, amplitude: f64) {
        self.amplitude = amplitude;
    }
}

/// Model 2 kernel means, against the signed measure ∇_θ p(x; θ): Z(x) = a u(x), Z0 = a G.
impl<S: ScoreMap> KernelMean for LinearFisher<S> {
    fn mean_dim(&self) -> usize {
        self.core.score.param_dim()
    }

    fn kernel_mean(&self, _x: &[f64], a: &FisherPoint, out: &mut [f64]) {
        for (o, u) in out.iter_mut().zip(a.u.iter()) {
            *o = self.amplitude * u;
        }
    }

    fn kernel_mean_jacobian(&self, x: &[f64], _a: &FisherPoint, out: &mut DMatrix<f64>) {
        self.core.score.score_jacobian(x, out);
        *out *= self.amplitude;
    }

    fn initial_covariance(&self) -> DMatrix<f64> {
        &self.core.fisher * self.amplitude
    }
}
