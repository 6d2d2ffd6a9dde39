//! Bayesian quadrature (seed eqs. 3–4) on top of [`GpPosterior`].
//!
//! For a kernel with kernel means z(x) ∈ R^q (see [`KernelMean`]) and a design X with noise σ_n²:
//! mean Z C y, covariance z0 − Z C Zᵀ (Z = [z(x_1) … z(x_M)], q×M). The covariance does not
//! depend on y, so designs are chosen before any reward is seen. [`Quadrature`] caches L⁻¹Zᵀ and
//! C Zᵀ and updates them in O(M² q) per added point, which makes V(x) (variance after adding x)
//! and its gradient O(M² + M q) per evaluation.
//!
//! - [`SeQuadrature`]: SE kernel under N(μ, diag σ²), scalar integrand: zᵀ C y, z0 − zᵀ C z.
//! - [`BpgModel1`]: quadratic Fisher kernel, vector integrand y_i = R_i u_i: mean Y C z,
//!   covariance (z0 − zᵀ C z) I_n.
//! - [`BpgModel2`]: linear Fisher kernel + constant against ∇p, scalar integrand R_i:
//!   mean Z C y, covariance a G − Z C Zᵀ.

use nalgebra::{DMatrix, DVector};

use crate::error::check_len;
use crate::fisher::{LinearFisher, QuadraticFisher, ScoreMap};
use crate::hyper::{self, Fitted, HyperSpec};
use crate::kernel::{KernelMean, SeUnderGaussian};
use crate::posterior::{backward_solve, forward_solve, GpPosterior};
use crate::sampler::VarianceObjective;
use crate::GpError;

/// Bayesian quadrature with kernel `K` over a growing design.
#[derive(Debug, Clone)]
pub struct Quadrature<K: KernelMean> {
    gp: GpPosterior<K>,
    /// Zᵀ (M×q): kernel means of the design points.
    zt: DMatrix<f64>,
    /// L⁻¹ Zᵀ (M×q).
    lz: DMatrix<f64>,
    /// C Zᵀ (M×q): the quadrature weights.
    czt: DMatrix<f64>,
    z0: DMatrix<f64>,
}

/// SE kernel under a Gaussian measure (Bayes–Hermite quadrature).
pub type SeQuadrature = Quadrature<SeUnderGaussian>;
/// BPG Model 1 (quadratic Fisher kernel, integrand R u, isotropic covariance).
pub type BpgModel1<S> = Quadrature<QuadraticFisher<S>>;
/// BPG Model 2 (linear Fisher kernel + constant, measure ∇p, integrand R).
pub type BpgModel2<S> = Quadrature<LinearFisher<S>>;

impl<K: KernelMean> Quadrature<K> {
    /// No data yet: mean 0, covariance z0.
    pub fn new(kernel: K, noise_var: f64) -> Result<Self, GpError> {
        let q = kernel.mean_dim();
        let z0 = kernel.initial_covariance();
        Ok(Self {
            gp: GpPosterior::new(kernel, noise_var)?,
            zt: DMatrix::zeros(0, q),
            lz: DMatrix::zeros(0, q),
            czt: DMatrix::zeros(0, q),
            z0,
        })
    }

    /// A design factorised from scratch.
    pub fn with_points(
        kernel: K,
        noise_var: f64,
        inputs: &[DVector<f64>],
    ) -> Result<Self, GpError> {
        let mut s = Self::new(kernel, noise_var)?;
        s.gp.refactor_with(inputs.to_vec())?;
        s.recompute_means();
        Ok(s)
    }

    fn recompute_means(&mut self) {
        let k = self.gp.kernel();
        let q = k.mean_dim();
        let m = self.gp.len();
        self.z0 = k.initial_covariance();
        let mut zt = DMatrix::zeros(m, q);
        let mut buf = vec![0.0; q];
        for (i, (x, p)) in self.gp.inputs().iter().zip(self.gp.points()).enumerate() {
            k.kernel_mean(x.as_slice(), p, &mut buf);
            for j in 0..q {
                zt[(i, j)] = buf[j];
            }
        }
        let mut lz = zt.clone();
        for j in 0..q {
            forward_solve(self.gp.factor(), lz.column_mut(j).as_mut_slice());
        }
        self.zt = zt;
        self.lz = lz;
        self.recompute_weights();
    }

    fn recompute_weights(&mut self) {
        let mut czt = self.lz.clone();
        for j in 0..czt.ncols() {
            backward_solve(self.gp.factor(), czt.column_mut(j).as_mut_slice());
        }
        self.czt = czt;
    }

    /// Add a point (no target needed); O(M² q). Returns the jitter that was needed (usually 0).
    pub fn push(&mut self, x: &[f64]) -> Result<f64, GpError> {
        let app = self.gp.push_internal(x)?;
        let k = self.gp.kernel();
        let q = k.mean_dim();
        let m = self.gp.len() - 1;
        let mut z = vec![0.0; q];
        k.kernel_mean(x, &self.gp.points()[m], &mut z);
        let new_row: Vec<f64> = (0..q)
            .map(|j| (z[j] - app.l.dot(&self.lz.column(j))) / app.d)
            .collect();
        let zt = std::mem::replace(&mut self.zt, DMatrix::zeros(0, 0)).insert_row(m, 0.0);
        let lz = std::mem::replace(&mut self.lz, DMatrix::zeros(0, 0)).insert_row(m, 0.0);
        self.zt = zt;
        self.lz = lz;
        for j in 0..q {
            self.zt[(m, j)] = z[j];
            self.lz[(m, j)] = new_row[j];
        }
        self.recompute_weights();
        Ok(app.jitter)
    }

    /// The underlying GP posterior (design, factor, kernel).
    pub fn gp(&self) -> &GpPosterior<K> {
        &self.gp
    }

    /// Number of points M.
    pub fn len(&self) -> usize {
        self.gp.len()
    }

    /// True before any point is added.
    pub fn is_empty(&self) -> bool {
        self.gp.is_empty()
    }

    /// Kernel means of the design, Zᵀ (M×q).
    pub fn kernel_means(&self) -> &DMatrix<f64> {
        &self.zt
    }

    /// Quadrature weights C Zᵀ (M×q): the mean is Σ_i y_i (C Zᵀ)_i.
    pub fn weights(&self) -> &DMatrix<f64> {
        &self.czt
    }

    /// Prior covariance z0 (q×q).
    pub fn initial_covariance(&self) -> &DMatrix<f64> {
        &self.z0
    }

    /// Posterior covariance of the integral, z0 − Z C Zᵀ (q×q, seed eq. 4).
    pub fn covariance(&self) -> DMatrix<f64> {
        &self.z0 - self.lz.tr_mul(&self.lz)
    }

    /// Trace of [`Quadrature::covariance`] (the scalar BQ variance for q = 1).
    pub fn variance(&self) -> f64 {
        self.z0.trace() - self.lz.iter().map(|v| v * v).sum::<f64>()
    }

    fn check_targets(&self, n: usize) -> Result<(), GpError> {
        check_len("quadrature targets", self.len(), n)
    }

    /// Posterior mean of the integral of a scalar integrand, Z C y (length q, seed eq. 3).
    pub fn mean(&self, y: &DVector<f64>) -> Result<DVector<f64>, GpError> {
        self.check_targets(y.len())?;
        Ok(self.czt.tr_mul(y))
    }

    /// Posterior mean for a vector integrand with values `ys` (n×M, column i = y_i), each
    /// component an independent GP with this kernel: Y C Zᵀ (n×q).
    pub fn mean_vector(&self, ys: &DMatrix<f64>) -> Result<DMatrix<f64>, GpError> {
        self.check_targets(ys.ncols())?;
        Ok(ys * &self.czt)
    }

    /// Fit amplitude and/or noise to `targets` (M×p: one column per independent output) by
    /// maximum marginal likelihood, then refactorise with them.
    pub fn fit_hyperparameters(
        &mut self,
        targets: &DMatrix<f64>,
        spec: &HyperSpec,
    ) -> Result<Fitted, GpError> {
        self.check_targets(targets.nrows())?;
        let mut unit = self.gp.kernel().clone();
        unit.set_amplitude(1.0);
        let pts = self.gp.points();
        let m = pts.len();
        let mut k = DMatrix::zeros(m, m);
        for i in 0..m {
            for j in 0..=i {
                let v = unit.value(&pts[i], &pts[j]);
                k[(i, j)] = v;
                k[(j, i)] = v;
            }
        }
        let fitted = hyper::fit(&k, targets, spec)?;
        unit.set_amplitude(fitted.amplitude);
        self.gp.set_hyperparameters(unit, fitted.noise_var)?;
        self.recompute_means();
        Ok(fitted)
    }

    /// V(x) for a prepared candidate: (c(x), v(x), a = L⁻¹k) with c = z(x) − Z C k_X(x)
    /// and v = k(x,x) + σ_n² − k_X(x)ᵀ C k_X(x).
    fn candidate(&self, x: &[f64], p: &K::Point) -> (Vec<f64>, f64, DVector<f64>) {
        let k = self.gp.kernel();
        let q = k.mean_dim();
        let mut z = vec![0.0; q];
        k.kernel_mean(x, p, &mut z);
        let mut a = self.gp.kernel_vector(p);
        forward_solve(self.gp.factor(), a.as_mut_slice());
        for j in 0..q {
            z[j] -= a.dot(&self.lz.column(j));
        }
        let v = k.value(p, p) + self.gp.noise_var() - a.dot(&a);
        (z, v, a)
    }

    fn check_x(&self, x: &[f64]) -> Result<(), GpError> {
        let d = self.gp.kernel().dim();
        check_len("quadrature candidate", d, x.len())
    }

    /// Trace of the posterior covariance after adding `x` (with the model's noise).
    pub fn variance_after(&self, x: &[f64]) -> Result<f64, GpError> {
        self.check_x(x)?;
        Ok(self.variance_after_unchecked(x))
    }

    fn variance_after_unchecked(&self, x: &[f64]) -> f64 {
        let p = self.gp.kernel().prepare(x);
        let (c, v, _) = self.candidate(x, &p);
        let c2: f64 = c.iter().map(|t| t * t).sum();
        if v <= 0.0 {
            return self.variance();
        }
        self.variance() - c2 / v
    }

    /// V(x) and its gradient ∇V written into `grad`:
    /// ∇(|c|²/v) = 2 Σ_j c_j ∇c_j / v − |c|² ∇v / v², ∇c_j = ∇z_j − Σ_i (CZᵀ)_ij ∇k(x, x_i),
    /// ∇v = ∇k(x,x) − 2 Σ_i (C k)_i ∇k(x, x_i).
    fn variance_after_grad_unchecked(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        let k = self.gp.kernel();
        let d = k.dim();
        let q = k.mean_dim();
        let p = k.prepare(x);
        let (c, v, a) = self.candidate(x, &p);
        grad.iter_mut().for_each(|g| *g = 0.0);
        if v <= 0.0 {
            return self.variance();
        }
        let c2: f64 = c.iter().map(|t| t * t).sum();
        let m = self.len();
        // C k = L⁻ᵀ a.
        let mut ck = a;
        backward_solve(self.gp.factor(), ck.as_mut_slice());
        // Weights on ∇k(x, x_i) in ∇(|c|²/v).
        let mut w = vec![0.0; m];
        for i in 0..m {
            let mut s = 0.0;
            for j in 0..q {
                s += c[j] * self.czt[(i, j)];
            }
            w[i] = -2.0 * s / v + 2.0 * c2 / (v * v) * ck[i];
        }
        let mut gr = vec![0.0; d];
        k.grad_x_weighted(x, &p, self.gp.points(), &w, &mut gr);
        let mut jz = DMatrix::zeros(q, d);
        k.kernel_mean_jacobian(x, &p, &mut jz);
        let mut gd = vec![0.0; d];
        k.diag_grad(x, &p, &mut gd);
        for t in 0..d {
            let mut s = 0.0;
            for j in 0..q {
                s += c[j] * jz[(j, t)];
            }
            let g_ratio = gr[t] + 2.0 * s / v - c2 / (v * v) * gd[t];
            grad[t] = -g_ratio;
        }
        self.variance() - c2 / v
    }
}

impl<K: KernelMean> VarianceObjective for Quadrature<K> {
    fn dim(&self) -> usize {
        self.gp.kernel().dim()
    }

    fn variance(&self) -> f64 {
        Quadrature::variance(self)
    }

    fn variance_after(&self, x: &[f64]) -> f64 {
        self.variance_after_unchecked(x)
    }

    fn variance_after_grad(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        self.variance_after_grad_unchecked(x, grad)
    }

    fn add_point(&mut self, x: &[f64]) -> Result<(), GpError> {
        self.push(x).map(|_| ())
    }
}

impl<S: ScoreMap + Clone> Quadrature<QuadraticFisher<S>> {
    /// Model 1 targets: column j of the M×n result is y_ij = R_i u_j(x_i).
    pub fn model1_targets(&self, returns: &DVector<f64>) -> Result<DMatrix<f64>, GpError> {
        self.check_targets(returns.len())?;
        let pts = self.gp.points();
        let n = self.gp.kernel().score_map().param_dim();
        Ok(DMatrix::from_fn(pts.len(), n, |i, j| {
            returns[i] * pts[i].u[j]
        }))
    }

    /// Posterior mean of ∇η = ∫ R(x) u(x) p(x) dx given returns R_i at the design points:
    /// Σ_i R_i u_i (C z)_i.
    pub fn gradient_mean(&self, returns: &DVector<f64>) -> Result<DVector<f64>, GpError> {
        let y = self.model1_targets(returns)?;
        Ok(y.tr_mul(&self.czt.column(0)))
    }

    /// Posterior covariance of ∇η: (z0 − zᵀ C z) I_n.
    pub fn gradient_covariance(&self) -> DMatrix<f64> {
        let n = self.gp.kernel().score_map().param_dim();
        DMatrix::identity(n, n) * self.variance()
    }

    /// Fit amplitude/noise to the Model 1 targets R_i u_i (n independent outputs).
    pub fn fit_to_returns(
        &mut self,
        returns: &DVector<f64>,
        spec: &HyperSpec,
    ) -> Result<Fitted, GpError> {
        let y = self.model1_targets(returns)?;
        self.fit_hyperparameters(&y, spec)
    }
}

impl<S: ScoreMap + Clone> Quadrature<LinearFisher<S>> {
    /// Posterior mean of ∇η = ∫ R(x) ∇p(x) dx: Z C R.
    pub fn gradient_mean(&self, returns: &DVector<f64>) -> Result<DVector<f64>, GpError> {
        self.mean(returns)
    }

    /// Posterior covariance of ∇η: a G − Z C Zᵀ.
    pub fn gradient_covariance(&self) -> DMatrix<f64> {
        self.covariance()
    }

    /// Fit amplitude/noise to the returns (one output).
    pub fn fit_to_returns(
        &mut self,
        returns: &DVector<f64>,
        spec: &HyperSpec,
    ) -> Result<Fitted, GpError> {
        self.check_targets(returns.len())?;
        let y = DMatrix::from_column_slice(returns.len(), 1, returns.as_slice());
        self.fit_hyperparameters(&y, spec)
    }
}

impl Quadrature<SeUnderGaussian> {
    /// Fit amplitude/noise to scalar targets.
    pub fn fit_to_targets(
        &mut self,
        y: &DVector<f64>,
        spec: &HyperSpec,
    ) -> Result<Fitted, GpError> {
        self.check_targets(y.len())?;
        let t = DMatrix::from_column_slice(y.len(), 1, y.as_slice());
        self.fit_hyperparameters(&t, spec)
    }
}
