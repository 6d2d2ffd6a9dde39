//! Bayesian quadrature of the policy *gradient* with a smooth kernel over controller parameters
//!, and the acquisition that minimises the trace of the gradient's posterior
//! covariance (GIBO, Müller et al. 2021) inside a trust region.
//!
//! The expected return of parameter-space exploration is η(m) = ∫ f(w) N(w; m, S) dw with
//! S = diag(s²). With f ~ GP(0, k), k the squared-exponential kernel a·exp(−½ Σ_j Δ_j²/ℓ_j²)
//! (Λ = diag ℓ²), and returns observed at w_1..w_M with noise σ_n², C = (K + σ_n² I)⁻¹:
//!
//! - kernel mean z(x) = a Π_j √(ℓ_j²/B_j) exp(−½ Σ_j (x_j − m_j)²/B_j), B = ℓ² + s²;
//! - E[∇_m η | D] = Σ_i ∇_m z_i (C y)_i with ∇_m z_i = (w_i − m)/B · z_i;
//! - E[∂η/∂log s_j | D] = Σ_i ∂z_i/∂log s_j (C y)_i, ∂z/∂log s_j = z s_j² ((x_j − m_j)²/B_j² − 1/B_j);
//! - Cov[∇_m η | D] = z0 diag(1/B2) − J C Jᵀ, J = [∇_m z_1 … ∇_m z_M], B2 = ℓ² + 2s²,
//!   z0 = a Π_j √(ℓ_j²/B2_j): the prior is ∂²/∂m∂m' of ∫∫ k N(m) N(m') at m = m'.
//!
//! Adding a candidate x changes the covariance by a rank-one term: with the cross-covariance
//! c(x) = Cov[∇_m η, f(x) | D] = ∇_m z(x) − J C k_X(x) and v(x) = k(x,x) + σ_n² − k_Xᵀ C k_X,
//! Cov' = Cov − c cᵀ / v. The acquisition is V(x) = tr_ω(Cov') = tr_ω(Cov) − Σ_j ω_j c_j² / v
//! (ω ≥ 0 weights the trace; ω = s² is the trace of the covariance of the gradient in the
//! standardised coordinates ε = (w − m)/s). Its gradient is analytic:
//!
//! ∇(|c|²_ω / v) = (2/v) Σ_j ω_j c_j ∇h_j + Σ_i ρ_i ∇k(x_i, x),
//! ρ = L⁻ᵀ(−(2/v) L⁻¹Jᵀ(ω ⊙ c) + (2|c|²_ω/v²) L⁻¹k_X), h = ∇_m z,
//!
//! so one evaluation costs two triangular solves, O(M² + M d). [`GradientBq`] implements
//! [`VarianceObjective`], so gp-core's [`crate::ActiveSampler`] (multi-start projected descent
//! inside |x_j − m_j| ≤ r s_j) picks the points.
//!
//! [`fit_se`] chooses the length-scales ℓ and the noise-to-amplitude ratio by maximising the
//! (profiled) marginal likelihood, optionally with a log-normal prior on each ℓ_j, by cyclic
//! bounded golden-section search in log space: deterministic, no random restarts.

use nalgebra::{Cholesky, DMatrix, DVector};

use crate::error::{check_len, check_vector};
use crate::kernel::check_positive;
use crate::posterior::{backward_cols, forward_cols, GpPosterior};
use crate::sampler::VarianceObjective;
use crate::{GaussianMeasure, GpError, SquaredExponential};

/// BQ of η(m) = ∫ f dN(m, S) and of its gradient, with an SE kernel over the parameters.
#[derive(Debug, Clone)]
pub struct GradientBq {
    measure: GaussianMeasure,
    trace_weights: DVector<f64>,
    gp: GpPosterior<SquaredExponential>,
    /// ℓ² + s².
    b1: Vec<f64>,
    /// ℓ² + 2 s².
    b2: Vec<f64>,
    /// a Π √(ℓ²/B).
    z_pre: f64,
    /// z0 = a Π √(ℓ²/B2).
    z0: f64,
    /// Jᵀ (M×d): row i is ∇_m z(w_i).
    jt: DMatrix<f64>,
    /// L⁻¹ Jᵀ (M×d).
    ljt: DMatrix<f64>,
    /// Kernel means z(w_i).
    z: Vec<f64>,
    /// The design inputs, row-major M × d (one contiguous row per point, for the sampler).
    xs: Vec<f64>,
    /// 1/ℓ².
    inv_l2: Vec<f64>,
    /// tr_ω of the current gradient covariance.
    trace: f64,
}

impl GradientBq {
    /// No data yet. `trace_weights` ω (length d, finite, ≥ 0, not all zero) weight the trace the
    /// acquisition minimises.
    pub fn new(
        kernel: SquaredExponential,
        noise_var: f64,
        measure: GaussianMeasure,
        trace_weights: DVector<f64>,
    ) -> Result<Self, GpError> {
        let d = kernel.lengthscales().len();
        check_len("GradientBq measure", d, measure.dim())?;
        check_len("GradientBq trace weights", d, trace_weights.len())?;
        if let Some(&w) = trace_weights
            .iter()
            .find(|w| !(w.is_finite() && **w >= 0.0))
        {
            return Err(GpError::InvalidParameter {
                name: "trace_weights",
                value: w,
                reason: "must be finite and >= 0",
            });
        }
        if trace_weights.iter().all(|w| *w == 0.0) {
            return Err(GpError::InvalidParameter {
                name: "trace_weights",
                value: 0.0,
                reason: "at least one weight must be > 0",
            });
        }
        let inv_l2: Vec<f64> = kernel
            .lengthscales()
            .iter()
            .map(|l| 1.0 / (l * l))
            .collect();
        let amp = crate::Kernel::amplitude(&kernel);
        let mut b1 = Vec::with_capacity(d);
        let mut b2 = Vec::with_capacity(d);
        let (mut z_pre, mut z0) = (amp, amp);
        for j in 0..d {
            let l2 = kernel.lengthscales()[j].powi(2);
            let s2 = measure.std()[j].powi(2);
            b1.push(l2 + s2);
            b2.push(l2 + 2.0 * s2);
            z_pre *= (l2 / (l2 + s2)).sqrt();
            z0 *= (l2 / (l2 + 2.0 * s2)).sqrt();
        }
        let trace = (0..d).map(|j| z0 * trace_weights[j] / b2[j]).sum();
        Ok(Self {
            measure,
            trace_weights,
            gp: GpPosterior::new(kernel, noise_var)?,
            b1,
            b2,
            z_pre,
            z0,
            jt: DMatrix::zeros(0, d),
            ljt: DMatrix::zeros(0, d),
            z: Vec::new(),
            xs: Vec::new(),
            inv_l2,
            trace,
        })
    }

    /// A design of `inputs`, added one after another (incremental factor).
    pub fn with_points(
        kernel: SquaredExponential,
        noise_var: f64,
        measure: GaussianMeasure,
        trace_weights: DVector<f64>,
        inputs: &[DVector<f64>],
    ) -> Result<Self, GpError> {
        let mut s = Self::new(kernel, noise_var, measure, trace_weights)?;
        for x in inputs {
            s.push(x.as_slice())?;
        }
        Ok(s)
    }

    /// Input dimension d.
    pub fn dim(&self) -> usize {
        self.b1.len()
    }

    /// Number of points M.
    pub fn len(&self) -> usize {
        self.gp.len()
    }

    /// True before any point is added.
    pub fn is_empty(&self) -> bool {
        self.gp.is_empty()
    }

    /// The underlying GP (kernel, noise, factor, inputs).
    pub fn gp(&self) -> &GpPosterior<SquaredExponential> {
        &self.gp
    }

    /// The measure N(m, S).
    pub fn measure(&self) -> &GaussianMeasure {
        &self.measure
    }

    /// The trace weights ω.
    pub fn trace_weights(&self) -> &DVector<f64> {
        &self.trace_weights
    }

    /// z(x) = ∫ k(w, x) N(w; m, S) dw.
    pub fn kernel_mean(&self, x: &[f64]) -> f64 {
        let mu = self.measure.mean();
        let mut q = 0.0;
        for j in 0..self.dim() {
            let e = x[j] - mu[j];
            q += e * e / self.b1[j];
        }
        self.z_pre * (-0.5 * q).exp()
    }

    /// ∇_m z(x) = z(x) (x − m)/B written into `out`; returns z(x).
    fn grad_mean_into(&self, x: &[f64], out: &mut [f64]) -> f64 {
        let z = self.kernel_mean(x);
        let mu = self.measure.mean();
        for j in 0..self.dim() {
            out[j] = z * (x[j] - mu[j]) / self.b1[j];
        }
        z
    }

    /// ∇_m z(x) = z(x) (x − m)/(ℓ² + s²) (Cov[∇_m η, f(x)] under the prior).
    pub fn kernel_mean_grad_m(&self, x: &[f64]) -> DVector<f64> {
        let mut g = DVector::zeros(self.dim());
        self.grad_mean_into(x, g.as_mut_slice());
        g
    }

    /// z0 = ∫∫ k N N, the prior variance of η.
    pub fn initial_variance(&self) -> f64 {
        self.z0
    }

    /// Add a point (no target needed) in O(M² + M d). Returns the jitter that was needed.
    pub fn push(&mut self, x: &[f64]) -> Result<f64, GpError> {
        let app = self.gp.push_internal(x)?;
        let d = self.dim();
        let m = self.gp.len() - 1;
        let mut h = vec![0.0; d];
        let z = self.grad_mean_into(x, &mut h);
        let row: Vec<f64> = (0..d)
            .map(|j| (h[j] - app.l.dot(&self.ljt.column(j))) / app.d)
            .collect();
        let jt = std::mem::replace(&mut self.jt, DMatrix::zeros(0, 0)).insert_row(m, 0.0);
        let ljt = std::mem::replace(&mut self.ljt, DMatrix::zeros(0, 0)).insert_row(m, 0.0);
        self.jt = jt;
        self.ljt = ljt;
        for j in 0..d {
            self.jt[(m, j)] = h[j];
            self.ljt[(m, j)] = row[j];
            self.trace -= self.trace_weights[j] * row[j] * row[j];
        }
        self.z.push(z);
        self.xs.extend_from_slice(x);
        Ok(app.jitter)
    }

    fn check_targets(&self, y: &DVector<f64>) -> Result<(), GpError> {
        check_vector("GradientBq targets", y.as_slice(), self.len())
    }

    /// Posterior mean of η: zᵀ C y.
    pub fn mean(&self, y: &DVector<f64>) -> Result<f64, GpError> {
        self.check_targets(y)?;
        let cy = self.gp.solve(y);
        Ok(self.z.iter().zip(cy.iter()).map(|(a, b)| a * b).sum())
    }

    /// Posterior mean of ∇_m η: Σ_i ∇_m z_i (C y)_i.
    pub fn gradient_mean(&self, y: &DVector<f64>) -> Result<DVector<f64>, GpError> {
        self.check_targets(y)?;
        let cy = self.gp.solve(y);
        Ok(self.jt.tr_mul(&cy))
    }

    /// Posterior mean of ∂η/∂log s: Σ_i z_i s² ((w_i − m)²/B² − 1/B) (C y)_i.
    pub fn gradient_mean_log_std(&self, y: &DVector<f64>) -> Result<DVector<f64>, GpError> {
        self.check_targets(y)?;
        let cy = self.gp.solve(y);
        let d = self.dim();
        let mu = self.measure.mean();
        let sd = self.measure.std();
        let mut g = DVector::zeros(d);
        for (i, x) in self.gp.inputs().iter().enumerate() {
            for j in 0..d {
                let e = x[j] - mu[j];
                let b = self.b1[j];
                g[j] += cy[i] * self.z[i] * sd[j] * sd[j] * (e * e / (b * b) - 1.0 / b);
            }
        }
        Ok(g)
    }

    /// Prior covariance of ∇_m η: z0 diag(1/(ℓ² + 2s²)).
    pub fn prior_gradient_covariance(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&DVector::from_iterator(
            self.dim(),
            self.b2.iter().map(|b| self.z0 / b),
        ))
    }

    /// Posterior covariance of ∇_m η: z0 diag(1/B2) − J C Jᵀ (d×d; does not depend on y).
    pub fn gradient_covariance(&self) -> DMatrix<f64> {
        self.prior_gradient_covariance() - self.ljt.tr_mul(&self.ljt)
    }

    /// tr_ω of [`GradientBq::gradient_covariance`]: Σ_j ω_j Cov_jj.
    pub fn weighted_trace(&self) -> f64 {
        self.trace
    }

    /// (c(x), v(x), a = L⁻¹ k_X(x), k_X(x)).
    fn candidate(&self, x: &[f64]) -> (Vec<f64>, f64, DVector<f64>, DVector<f64>) {
        let d = self.dim();
        let mut c = vec![0.0; d];
        self.grad_mean_into(x, &mut c);
        let amp = crate::Kernel::amplitude(self.gp.kernel());
        let kx = DVector::from_iterator(
            self.len(),
            self.xs.chunks_exact(d.max(1)).map(|xi| {
                let q: f64 = xi
                    .iter()
                    .zip(x)
                    .zip(&self.inv_l2)
                    .map(|((a, b), il)| (a - b) * (a - b) * il)
                    .sum();
                amp * (-0.5 * q).exp()
            }),
        );
        let mut a = kx.clone();
        forward_cols(self.gp.factor(), a.as_mut_slice());
        // c −= (L⁻¹Jᵀ)ᵀ a.
        let mut cv = DVector::from_vec(c);
        cv.gemv_tr(-1.0, &self.ljt, &a, 1.0);
        let c: Vec<f64> = cv.data.into();
        let v = amp + self.gp.noise_var() - a.dot(&a);
        (c, v, a, kx)
    }

    /// The cross-covariance c(x) = Cov[∇_m η, f(x) | D] and the predictive variance v(x) of a
    /// noisy observation at x.
    pub fn cross_covariance(&self, x: &[f64]) -> Result<(DVector<f64>, f64), GpError> {
        self.check_x(x)?;
        let (c, v, _, _) = self.candidate(x);
        Ok((DVector::from_vec(c), v))
    }

    fn check_x(&self, x: &[f64]) -> Result<(), GpError> {
        check_vector("GradientBq candidate", x, self.dim())
    }

    fn after(&self, x: &[f64], grad: Option<&mut [f64]>) -> f64 {
        let d = self.dim();
        let (c, v, a, kx) = self.candidate(x);
        let w = &self.trace_weights;
        if !(v > 0.0 && v.is_finite()) {
            if let Some(g) = grad {
                g.iter_mut().for_each(|t| *t = 0.0);
            }
            return self.trace;
        }
        let c2: f64 = (0..d).map(|j| w[j] * c[j] * c[j]).sum();
        let value = self.trace - c2 / v;
        let Some(grad) = grad else {
            return value;
        };
        // ρ = L⁻ᵀ(−(2/v) L⁻¹Jᵀ (ω ⊙ c) + (2|c|²/v²) a).
        let wc: Vec<f64> = (0..d).map(|j| w[j] * c[j]).collect();
        // ρ = −(2/v) L⁻¹Jᵀ (ω ⊙ c) + (2|c|²/v²) a, then L⁻ᵀ ρ.
        let mut rho_v = a.clone();
        rho_v.gemv(
            -2.0 / v,
            &self.ljt,
            &DVector::from_column_slice(&wc),
            2.0 * c2 / (v * v),
        );
        let mut rho: Vec<f64> = rho_v.data.into();
        backward_cols(self.gp.factor(), &mut rho);
        // ∇R = (2/v) Σ_j ω_j c_j ∇h_j + Σ_i ρ_i ∇k(x_i, x);  ∇V = −∇R.
        let z = self.kernel_mean(x);
        let mu = self.measure.mean();
        let e: Vec<f64> = (0..d).map(|j| (x[j] - mu[j]) / self.b1[j]).collect();
        let wce: f64 = (0..d).map(|j| wc[j] * e[j]).sum();
        for l in 0..d {
            grad[l] = -(2.0 / v) * z * (wc[l] / self.b1[l] - e[l] * wce);
        }
        // ∂k(x_i, x)/∂x_l = −k (x_l − x_il)/ℓ_l²: Σ_i ρ_i k_i (x_l − x_il)/ℓ_l².
        let mut acc = vec![0.0; d];
        for (i, xi) in self.xs.chunks_exact(d.max(1)).enumerate() {
            let rk = rho[i] * kx[i];
            if rk == 0.0 {
                continue;
            }
            for ((al, xl), xil) in acc.iter_mut().zip(x).zip(xi) {
                *al += rk * (xl - xil);
            }
        }
        for l in 0..d {
            grad[l] += acc[l] * self.inv_l2[l];
        }
        value
    }

    /// V(x) = tr_ω of the gradient covariance after adding x (with the model's noise).
    pub fn trace_after(&self, x: &[f64]) -> Result<f64, GpError> {
        self.check_x(x)?;
        Ok(self.after(x, None))
    }
}

impl VarianceObjective for GradientBq {
    fn dim(&self) -> usize {
        GradientBq::dim(self)
    }

    fn variance(&self) -> f64 {
        self.trace
    }

    fn variance_after(&self, x: &[f64]) -> f64 {
        self.after(x, None)
    }

    fn variance_after_grad(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        self.after(x, Some(grad))
    }

    fn add_point(&mut self, x: &[f64]) -> Result<(), GpError> {
        self.push(x).map(|_| ())
    }
}

/// Search ranges and prior of [`fit_se`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SeHyperSpec {
    /// Smallest and largest length-scale (in input units).
    pub lengthscale_bounds: (f64, f64),
    /// Smallest and largest noise-to-amplitude ratio σ_n²/a.
    pub noise_ratio_bounds: (f64, f64),
    /// Standard deviation of the log-normal prior on each ℓ_j around its centre (in natural-log
    /// units); `f64::INFINITY` for plain maximum likelihood.
    pub prior_log_std: f64,
    /// How far (natural-log units) each coordinate may move from its start in one sweep.
    pub bracket: f64,
    /// Cyclic sweeps over the coordinates (each: log ℓ_1, …, log ℓ_d, log ratio).
    pub sweeps: usize,
    /// Golden-section steps per coordinate.
    pub golden_steps: usize,
    /// One length-scale shared by every input dimension (isotropic kernel; the prior then acts
    /// once, around the mean log centre) instead of one per dimension (ARD). At d ≈ 100 a sweep
    /// costs two one-dimensional searches instead of d + 1, for data that cannot pin d
    /// length-scales anyway.
    #[serde(default)]
    pub shared: bool,
}

impl Default for SeHyperSpec {
    fn default() -> Self {
        Self {
            lengthscale_bounds: (1e-2, 1e2),
            noise_ratio_bounds: (1e-4, 10.0),
            prior_log_std: 1.0,
            bracket: 2.0,
            sweeps: 2,
            golden_steps: 10,
            shared: false,
        }
    }
}

impl SeHyperSpec {
    /// Check the values once.
    pub fn validate(&self) -> Result<(), GpError> {
        for (name, (lo, hi)) in [
            ("lengthscale_bounds", self.lengthscale_bounds),
            ("noise_ratio_bounds", self.noise_ratio_bounds),
        ] {
            check_positive(name, lo)?;
            if !(hi.is_finite() && hi > lo) {
                return Err(GpError::InvalidParameter {
                    name,
                    value: hi,
                    reason: "upper bound must be finite and > lower bound",
                });
            }
        }
        if self.prior_log_std.is_nan() || self.prior_log_std <= 0.0 {
            return Err(GpError::InvalidParameter {
                name: "prior_log_std",
                value: self.prior_log_std,
                reason: "must be > 0 (infinity: no prior)",
            });
        }
        check_positive("bracket", self.bracket)
    }
}

/// Hyperparameters chosen by [`fit_se`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SeFit {
    /// Kernel amplitude a (profiled: yᵀ(K̃ + λI)⁻¹y / M).
    pub amplitude: f64,
    /// Length-scales ℓ.
    pub lengthscales: DVector<f64>,
    /// Observation-noise variance σ_n² = λ a.
    pub noise_var: f64,
    /// Log marginal likelihood at the optimum (without the prior).
    pub log_marginal_likelihood: f64,
    /// Likelihood evaluations spent.
    pub evaluations: usize,
}

/// Profiled marginal likelihood of unit-amplitude SE Gram matrices built from per-dimension
/// squared distances.
struct Profile<'a> {
    dist: Vec<DMatrix<f64>>,
    y: &'a DVector<f64>,
    evals: usize,
}

impl Profile<'_> {
    /// (profiled log L, a) for the scaled distance sum S = Σ_j D_j/ℓ_j² and ratio λ.
    fn eval(&mut self, s: &DMatrix<f64>, lam: f64) -> (f64, f64) {
        self.evals += 1;
        let m = s.nrows();
        let mut k = s.map(|v| (-0.5 * v).exp());
        for i in 0..m {
            k[(i, i)] += lam;
        }
        let Some(c) = Cholesky::new(k) else {
            return (f64::NEG_INFINITY, f64::NAN);
        };
        // Only the lower triangle and the diagonal are read.
        let l = c.l_dirty();
        let mut b = self.y.clone_owned();
        forward_cols(l, b.as_mut_slice());
        let q = b.dot(&b);
        let a = (q / m as f64).max(f64::MIN_POSITIVE);
        let logdet: f64 = (0..m).map(|i| 2.0 * l[(i, i)].ln()).sum();
        let mf = m as f64;
        let v = -0.5 * mf * a.ln()
            - 0.5 * logdet
            - 0.5 * mf * (1.0 + (2.0 * std::f64::consts::PI).ln());
        if v.is_finite() {
            (v, a)
        } else {
            (f64::NEG_INFINITY, f64::NAN)
        }
    }

    fn scaled_sum(&self, t: &[f64], skip: Option<usize>) -> DMatrix<f64> {
        let m = self.y.len();
        let mut s = DMatrix::zeros(m, m);
        for (j, dj) in self.dist.iter().enumerate() {
            if Some(j) == skip {
                continue;
            }
            s += dj * (-2.0 * t[j]).exp();
        }
        s
    }
}

/// Golden-section maximisation of `f` on [lo, hi] starting from a bracket around `x0` (whose
/// value `f0` is known); returns the best point seen (never worse than `x0`).
fn golden_max(
    lo: f64,
    hi: f64,
    x0: f64,
    f0: f64,
    steps: usize,
    mut f: impl FnMut(f64) -> f64,
) -> (f64, f64) {
    let (mut best_x, mut best_v) = (x0, f0);
    // Coarse look at 4 interior points to avoid the wrong local bump, then golden section
    // around the best.
    let n = 5;
    let h = (hi - lo) / n as f64;
    for i in 1..n {
        let x = lo + h * i as f64;
        let v = f(x);
        if v > best_v {
            best_x = x;
            best_v = v;
        }
    }
    let ends =
        crate::hyper::golden_section((best_x - h).max(lo), (best_x + h).min(hi), steps, &mut f);
    for (x, v) in ends {
        if v > best_v {
            best_x = x;
            best_v = v;
        }
    }
    (best_x, best_v)
}

/// Fit the SE length-scales and noise ratio to targets `y` at `inputs` by maximising the
/// profiled marginal likelihood (amplitude in closed form) plus a log-normal prior on each ℓ_j
/// centred at `prior_center`, starting from `start_lengthscales` and `start_noise_ratio`.
pub fn fit_se(
    inputs: &[DVector<f64>],
    y: &DVector<f64>,
    start_lengthscales: &DVector<f64>,
    start_noise_ratio: f64,
    prior_center: &DVector<f64>,
    spec: &SeHyperSpec,
) -> Result<SeFit, GpError> {
    spec.validate()?;
    let m = inputs.len();
    let d = start_lengthscales.len();
    check_len("fit_se targets", m, y.len())?;
    check_len("fit_se prior centre", d, prior_center.len())?;
    if let Some(x) = inputs.iter().find(|x| x.len() != d) {
        return Err(GpError::DimensionMismatch {
            what: "fit_se input",
            expected: d,
            got: x.len(),
        });
    }
    if y.iter()
        .chain(inputs.iter().flat_map(|x| x.iter()))
        .any(|v| !v.is_finite())
    {
        return Err(GpError::NonFinite {
            what: "fit_se data",
        });
    }
    for &l in start_lengthscales.iter().chain(prior_center.iter()) {
        check_positive("lengthscale", l)?;
    }
    check_positive("start_noise_ratio", start_noise_ratio)?;
    if m == 0 || y.iter().all(|v| *v == 0.0) {
        return Err(GpError::DegenerateTargets { count: m });
    }
    // Length-scale groups: one per dimension (ARD), or a single shared one.
    let groups: Vec<Vec<usize>> = if spec.shared {
        vec![(0..d).collect()]
    } else {
        (0..d).map(|j| vec![j]).collect()
    };
    let dist: Vec<DMatrix<f64>> = groups
        .iter()
        .map(|g| {
            DMatrix::from_fn(m, m, |a, b| {
                g.iter()
                    .map(|&j| (inputs[a][j] - inputs[b][j]).powi(2))
                    .sum()
            })
        })
        .collect();
    let ng = groups.len();
    let mut prof = Profile { dist, y, evals: 0 };
    let (llo, lhi) = (
        spec.lengthscale_bounds.0.ln(),
        spec.lengthscale_bounds.1.ln(),
    );
    let (rlo, rhi) = (
        spec.noise_ratio_bounds.0.ln(),
        spec.noise_ratio_bounds.1.ln(),
    );
    let mean_log = |v: &DVector<f64>, g: &[usize]| -> f64 {
        g.iter().map(|&j| v[j].ln()).sum::<f64>() / g.len() as f64
    };
    let centre: Vec<f64> = groups.iter().map(|g| mean_log(prior_center, g)).collect();
    let tau2 = spec.prior_log_std * spec.prior_log_std;
    let prior = |t: &[f64]| -> f64 {
        if tau2.is_finite() {
            -0.5 * (0..ng).map(|j| (t[j] - centre[j]).powi(2)).sum::<f64>() / tau2
        } else {
            0.0
        }
    };
    let mut t: Vec<f64> = groups
        .iter()
        .map(|g| mean_log(start_lengthscales, g).clamp(llo, lhi))
        .collect();
    let mut r = start_noise_ratio.ln().clamp(rlo, rhi);
    let s_full = prof.scaled_sum(&t, None);
    let mut best = prof.eval(&s_full, r.exp()).0 + prior(&t);
    for _ in 0..spec.sweeps {
        for j in 0..ng {
            let rest = prof.scaled_sum(&t, Some(j));
            let dj = prof.dist[j].clone();
            let lo = (t[j] - spec.bracket).max(llo);
            let hi = (t[j] + spec.bracket).min(lhi);
            let lam = r.exp();
            let mut tt = t.clone();
            let (x, v) = golden_max(lo, hi, t[j], best, spec.golden_steps, |x| {
                let s = &rest + &dj * (-2.0 * x).exp();
                tt[j] = x;
                prof.eval(&s, lam).0 + prior(&tt)
            });
            t[j] = x;
            best = v;
        }
        let s = prof.scaled_sum(&t, None);
        let pt = prior(&t);
        let lo = (r - spec.bracket).max(rlo);
        let hi = (r + spec.bracket).min(rhi);
        let (x, v) = golden_max(lo, hi, r, best, spec.golden_steps, |x| {
            prof.eval(&s, x.exp()).0 + pt
        });
        r = x;
        best = v;
    }
    let s = prof.scaled_sum(&t, None);
    let lam = r.exp();
    let (lml, a) = prof.eval(&s, lam);
    if !lml.is_finite() {
        return Err(GpError::NotPositiveDefinite {
            points: m,
            jitter: lam,
        });
    }
    Ok(SeFit {
        amplitude: a,
        lengthscales: if spec.shared {
            DVector::from_element(d, t[0].exp())
        } else {
            DVector::from_iterator(d, t.iter().map(|v| v.exp()))
        },
        noise_var: lam * a,
        log_marginal_likelihood: lml,
        evaluations: prof.evals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    fn setup(m: usize) -> (GradientBq, DVector<f64>) {
        let kernel = SquaredExponential::new(1.7, DVector::from_vec(vec![0.8, 1.4])).unwrap();
        let measure = GaussianMeasure::new(
            DVector::from_vec(vec![0.3, -0.2]),
            DVector::from_vec(vec![0.5, 0.9]),
        )
        .unwrap();
        let mut rng = StdRng::seed_from_u64(11);
        let xs: Vec<DVector<f64>> = (0..m).map(|_| measure.sample(&mut rng) * 1.3).collect();
        let y = DVector::from_iterator(m, xs.iter().map(|x| (x[0] * 1.5).sin() + 0.3 * x[1]));
        let bq = GradientBq::with_points(
            kernel,
            0.05,
            measure,
            DVector::from_vec(vec![0.25, 0.81]),
            &xs,
        )
        .unwrap();
        (bq, y)
    }

    #[test]
    fn weighted_trace_tracks_the_covariance_and_the_acquisition_predicts_a_push() {
        let (mut bq, _) = setup(6);
        let w = bq.trace_weights().clone();
        let cov = bq.gradient_covariance();
        let tr: f64 = (0..2).map(|j| w[j] * cov[(j, j)]).sum();
        assert!((tr - bq.weighted_trace()).abs() < 1e-12);
        let x = [0.9, -1.1];
        let predicted = bq.trace_after(&x).unwrap();
        bq.push(&x).unwrap();
        assert!((predicted - bq.weighted_trace()).abs() < 1e-10);
        let cov = bq.gradient_covariance();
        let tr: f64 = (0..2).map(|j| w[j] * cov[(j, j)]).sum();
        assert!((tr - bq.weighted_trace()).abs() < 1e-10);
    }

    fn at(bq: &GradientBq, mean: &[f64], std: &[f64]) -> GradientBq {
        let measure = GaussianMeasure::new(
            DVector::from_column_slice(mean),
            DVector::from_column_slice(std),
        )
        .unwrap();
        GradientBq::with_points(
            bq.gp().kernel().clone(),
            bq.gp().noise_var(),
            measure,
            bq.trace_weights().clone(),
            bq.gp().inputs(),
        )
        .unwrap()
    }

    #[test]
    fn gradient_means_equal_finite_differences_of_the_bq_mean() {
        let (bq, y) = setup(9);
        let m = bq.measure().mean().clone();
        let s = bq.measure().std().clone();
        let g = bq.gradient_mean(&y).unwrap();
        let gs = bq.gradient_mean_log_std(&y).unwrap();
        let h = 1e-5;
        for j in 0..2 {
            let (mut mp, mut mm) = (m.clone(), m.clone());
            mp[j] += h;
            mm[j] -= h;
            let fd = (at(&bq, mp.as_slice(), s.as_slice()).mean(&y).unwrap()
                - at(&bq, mm.as_slice(), s.as_slice()).mean(&y).unwrap())
                / (2.0 * h);
            assert!((fd - g[j]).abs() < 1e-7, "d/dm_{j}: fd {fd} vs {}", g[j]);
            let (mut sp, mut sm) = (s.clone(), s.clone());
            sp[j] *= h.exp();
            sm[j] *= (-h).exp();
            let fd = (at(&bq, m.as_slice(), sp.as_slice()).mean(&y).unwrap()
                - at(&bq, m.as_slice(), sm.as_slice()).mean(&y).unwrap())
                / (2.0 * h);
            assert!(
                (fd - gs[j]).abs() < 1e-7,
                "d/dlog s_{j}: fd {fd} vs {}",
                gs[j]
            );
        }
    }

    #[test]
    fn acquisition_gradient_equals_finite_differences() {
        let (bq, _) = setup(7);
        let empty = at(&setup(0).0, &[0.3, -0.2], &[0.5, 0.9]);
        for obj in [&bq, &empty] {
            for x in [[0.9, -1.1], [0.1, 0.4], [-0.7, 1.6], [1.5, 0.0]] {
                let mut g = [0.0; 2];
                let v = obj.variance_after_grad(&x, &mut g);
                assert!((v - obj.variance_after(&x)).abs() < 1e-14);
                let fds = crate::testutil::central_differences(&x, 1e-6, |x| obj.variance_after(x));
                for (j, fd) in fds.into_iter().enumerate() {
                    let tol = 1e-6 * (1.0 + g[j].abs());
                    assert!(
                        (fd - g[j]).abs() < tol,
                        "x {x:?} j {j}: fd {fd} vs {}",
                        g[j]
                    );
                }
            }
        }
    }

    /// Posterior covariance function of the GP.
    fn k_post(bq: &GradientBq, a: &[f64], b: &[f64]) -> f64 {
        bq.gp().covariance(a, b).unwrap()
    }

    #[test]
    fn closed_forms_match_monte_carlo_over_the_measure() {
        // η = ∫ μ(w) N(w; m, S) dw and ∇_m η = ∫ μ(w) (w − m)/s² N dw (score identity) for the
        // posterior mean μ; Cov[∇_m η | D] = E[k_post(w, w') u(w) u(w')ᵀ] over independent
        // w, w' ~ N(m, S), u = (w − m)/s². 200 000 draws (pairs); tolerances are > 5 standard
        // errors estimated from the same draws.
        let (bq, y) = setup(8);
        let n = 200_000;
        let mut rng = StdRng::seed_from_u64(5);
        let cy = bq.gp().solve(&y);
        let meas = bq.measure().clone();
        let (m, s) = (meas.mean().clone(), meas.std().clone());
        let mu_post = |w: &[f64]| -> f64 {
            bq.gp()
                .inputs()
                .iter()
                .zip(cy.iter())
                .map(|(xi, c)| bq.gp().kernel().eval(xi.as_slice(), w) * c)
                .sum()
        };
        let mut acc = [0.0f64; 3];
        let mut acc2 = [0.0f64; 3];
        let mut cov = DMatrix::<f64>::zeros(2, 2);
        let mut cov2 = DMatrix::<f64>::zeros(2, 2);
        let mut prior = DMatrix::<f64>::zeros(2, 2);
        let mut prior2 = DMatrix::<f64>::zeros(2, 2);
        for _ in 0..n {
            let w = meas.sample(&mut rng);
            let w2 = meas.sample(&mut rng);
            let f = mu_post(w.as_slice());
            let u: Vec<f64> = (0..2).map(|j| (w[j] - m[j]) / (s[j] * s[j])).collect();
            let u2: Vec<f64> = (0..2).map(|j| (w2[j] - m[j]) / (s[j] * s[j])).collect();
            let vals = [f, f * u[0], f * u[1]];
            for k in 0..3 {
                acc[k] += vals[k];
                acc2[k] += vals[k] * vals[k];
            }
            let kp = k_post(&bq, w.as_slice(), w2.as_slice());
            let k0 = bq.gp().kernel().eval(w.as_slice(), w2.as_slice());
            for a in 0..2 {
                for b in 0..2 {
                    let t = kp * u[a] * u2[b];
                    cov[(a, b)] += t;
                    cov2[(a, b)] += t * t;
                    let t0 = k0 * u[a] * u2[b];
                    prior[(a, b)] += t0;
                    prior2[(a, b)] += t0 * t0;
                }
            }
        }
        let nf = n as f64;
        let se = |sum: f64, sq: f64| ((sq / nf - (sum / nf).powi(2)) / nf).sqrt();
        let eta = bq.mean(&y).unwrap();
        let g = bq.gradient_mean(&y).unwrap();
        let closed = [eta, g[0], g[1]];
        for k in 0..3 {
            let mc = acc[k] / nf;
            let tol = 5.0 * se(acc[k], acc2[k]) + 1e-9;
            assert!(
                (mc - closed[k]).abs() < tol,
                "component {k}: MC {mc} vs {}",
                closed[k]
            );
        }
        let post = bq.gradient_covariance();
        let pri = bq.prior_gradient_covariance();
        for a in 0..2 {
            for b in 0..2 {
                let mc = cov[(a, b)] / nf;
                let tol = 5.0 * se(cov[(a, b)], cov2[(a, b)]) + 1e-9;
                assert!(
                    (mc - post[(a, b)]).abs() < tol,
                    "post cov ({a},{b}): MC {mc} vs {}",
                    post[(a, b)]
                );
                let mc = prior[(a, b)] / nf;
                let tol = 5.0 * se(prior[(a, b)], prior2[(a, b)]) + 1e-9;
                assert!(
                    (mc - pri[(a, b)]).abs() < tol,
                    "prior cov ({a},{b}): MC {mc} vs {}",
                    pri[(a, b)]
                );
            }
        }
        // The posterior shrinks the prior (positive semi-definite difference on the diagonal).
        assert!(post[(0, 0)] < pri[(0, 0)] && post[(1, 1)] < pri[(1, 1)]);
        assert!(post[(0, 0)] > 0.0 && post[(1, 1)] > 0.0);
    }

    #[test]
    fn incremental_design_equals_a_fresh_one_and_the_sampler_lowers_the_trace() {
        let (bq, y) = setup(10);
        let fresh = at(&bq, &[0.3, -0.2], &[0.5, 0.9]);
        assert_eq!(fresh.len(), 10);
        let d = (bq.gradient_covariance() - fresh.gradient_covariance())
            .abs()
            .max();
        assert!(d < 1e-12);
        let g = (bq.gradient_mean(&y).unwrap() - fresh.gradient_mean(&y).unwrap())
            .abs()
            .max();
        assert!(g < 1e-12);
        let sampler = crate::SamplerConfig {
            trust_radius: 2.0,
            ..Default::default()
        }
        .build()
        .unwrap();
        let mut q = bq.clone();
        let mut rng = StdRng::seed_from_u64(3);
        let meas = q.measure().clone();
        for _ in 0..5 {
            let before = q.weighted_trace();
            let pick = sampler.pick(&q, &meas, &mut rng).unwrap();
            for j in 0..2 {
                let e = (pick.x[j] - meas.mean()[j]) / meas.std()[j];
                assert!(e.abs() <= 2.0 + 1e-12, "outside the trust region: {e}");
            }
            q.push(pick.x.as_slice()).unwrap();
            assert!(q.weighted_trace() < before);
            assert!((q.weighted_trace() - pick.variance).abs() < 1e-10);
        }
    }

    #[test]
    fn shared_fit_finds_the_isotropic_scale_with_a_fraction_of_the_evaluations() {
        // y = sin(|x|·a) in 12 dimensions, every direction alike: one shared ℓ fits it.
        let d = 12;
        let mut rng = StdRng::seed_from_u64(4);
        let meas = GaussianMeasure::standard(d).unwrap();
        let xs: Vec<DVector<f64>> = (0..50).map(|_| meas.sample(&mut rng)).collect();
        let y = DVector::from_iterator(50, xs.iter().map(|x| (0.6 * x.sum()).sin()));
        let start = DVector::from_element(d, 1.0);
        let ard = SeHyperSpec::default();
        let shared = SeHyperSpec {
            shared: true,
            ..Default::default()
        };
        let fa = fit_se(&xs, &y, &start, 0.1, &start, &ard).unwrap();
        let fs = fit_se(&xs, &y, &start, 0.1, &start, &shared).unwrap();
        let l0 = fs.lengthscales[0];
        assert!(
            fs.lengthscales.iter().all(|l| *l == l0),
            "{}",
            fs.lengthscales
        );
        assert!(
            fs.evaluations * 4 < fa.evaluations,
            "{} vs {}",
            fs.evaluations,
            fa.evaluations
        );
        // Its likelihood is the GP's and better than the start's.
        let k = SquaredExponential::new(fs.amplitude, fs.lengthscales.clone()).unwrap();
        let gp = GpPosterior::with_points(k, fs.noise_var, &xs).unwrap();
        let lml = gp.log_marginal_likelihood(&y).unwrap();
        assert!((lml - fs.log_marginal_likelihood).abs() < 1e-8);
        let gp0 = GpPosterior::with_points(
            SquaredExponential::new(1.0, start.clone()).unwrap(),
            0.1,
            &xs,
        )
        .unwrap();
        assert!(gp0.log_marginal_likelihood(&y).unwrap() < lml);
        // The signal moves along the diagonal at rate 0.6√d per unit: ℓ well above the
        // 0.01 floor and below the 100 ceiling.
        assert!(l0 > 0.3 && l0 < 30.0, "{l0}");
    }

    #[test]
    fn fit_finds_the_short_axis_and_matches_the_gp_likelihood() {
        // y varies fast along x0 and slowly along x1: the fitted ℓ_0 must be the shorter one.
        let mut rng = StdRng::seed_from_u64(8);
        let meas = GaussianMeasure::standard(2).unwrap();
        let xs: Vec<DVector<f64>> = (0..60).map(|_| meas.sample(&mut rng)).collect();
        let y = DVector::from_iterator(60, xs.iter().map(|x| (3.0 * x[0]).sin() + 0.2 * x[1]));
        let start = DVector::from_element(2, 1.0);
        let spec = SeHyperSpec {
            prior_log_std: f64::INFINITY,
            ..Default::default()
        };
        let fit = fit_se(&xs, &y, &start, 0.1, &start, &spec).unwrap();
        assert!(
            fit.lengthscales[0] < 0.6 && fit.lengthscales[1] > 2.0 * fit.lengthscales[0],
            "{:?}",
            fit.lengthscales
        );
        assert!(fit.noise_var / fit.amplitude < 0.05, "{fit:?}");
        let k = SquaredExponential::new(fit.amplitude, fit.lengthscales.clone()).unwrap();
        let gp = GpPosterior::with_points(k, fit.noise_var, &xs).unwrap();
        let lml = gp.log_marginal_likelihood(&y).unwrap();
        assert!(
            (lml - fit.log_marginal_likelihood).abs() < 1e-8,
            "{lml} vs {fit:?}"
        );
        // Better than the start.
        let k0 = SquaredExponential::new(1.0, start.clone()).unwrap();
        let gp0 = GpPosterior::with_points(k0, 0.1, &xs).unwrap();
        assert!(gp0.log_marginal_likelihood(&y).unwrap() < lml);
        // Degenerate targets and bad specs are errors.
        assert!(fit_se(&xs, &DVector::zeros(60), &start, 0.1, &start, &spec).is_err());
        let bad = SeHyperSpec {
            lengthscale_bounds: (1.0, 0.5),
            ..Default::default()
        };
        assert!(fit_se(&xs, &y, &start, 0.1, &start, &bad).is_err());
    }
}
