//! Bayesian quadrature over a product measure: the policy's Gaussian in ε times the task's
//! distribution of start states, so that the policy-gradient estimate subtracts what the start
//! state explains of the return.
//!
//! A rollout is x = (ε, s): exploration coordinates ε ~ N(0, I) (whitened score ũ(ε), with
//! E[ũ ũᵀ] = I) and a start state s ~ p(s). BPG Model 2 places the GP prior on the return with
//!
//! k(x, x') = 1 + β k_b(s, s') + ũᵀũ' k_g(s, s'),
//!
//! k_b, k_g squared-exponential kernels over start states with unit amplitude (k_g ≡ 1 when the
//! gradient is taken to be the same at every start). The term β k_b is a baseline b(s): it is
//! what the start alone adds to the return, and it integrates to zero against the score,
//! ∫ ũ(ε) N(ε) dε = 0, so it never enters the gradient. Under the product measure
//! N(ε) dε p(s) ds the gradient's kernel mean and prior covariance are
//!
//! - Z̃(x_i) = ∫∫ ũ k(·, x_i) = ũ_i m_g(s_i), with the start factor m_g(s) = ∫ k_g(s, s') p(s') ds';
//! - Z̃0 = ∫∫∫∫ ũ ũ'ᵀ k = z_g0 I, with z_g0 = ∫∫ k_g p p;
//!
//! so E[∇η | D] = Z̃ᵀ C R̃ (weights c_i = m_g(s_i) (C R̃)_i on the scores) and
//! Cov[∇η | D] = z_g0 I − Z̃ᵀ C Z̃, C = (K + σ² I)⁻¹. The variance needs no returns, so the active
//! sampler can choose the start of a rollout as well as its ε.
//!
//! The start factor is closed form for a uniform box (a product of error-function differences per
//! coordinate) and otherwise the mean over a fixed sample of start states, which costs no
//! rollouts ([`StartMeasure`]).
//!
//! Adding a candidate x = (ε, s) with k_X = (1 + β b_i + t_i g_i)_i (b_i = k_b(s, s_i),
//! g_i = k_g(s, s_i), t_i = ũ_iᵀũ), P = C Z̃ and n = dim ũ:
//!
//! - c = m_g(s) ũ − Pᵀ k_X, v = 1 + β + |ũ|² + σ² − k_Xᵀ C k_X, V(x) = V − |c|²/(n v)
//!   (V the mean diagonal of the covariance);
//! - ∇_ũ |c|² = 2 (m_g(s) c − Uᵀ (g ⊙ P c)), ∇_ũ v = 2 (ũ − Uᵀ (g ⊙ C k_X)), U the design's
//!   whitened scores, one row per point; then ∂ũ/∂ε as in [`crate::whitened`].

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::error::check_len;
use crate::kernel::check_positive;
use crate::sampler::VarianceObjective;
use crate::whitened::whitened_score;
use crate::GpError;

/// The distribution of start states that the quadrature integrates over.
#[derive(Debug, Clone, PartialEq)]
pub enum StartMeasure {
    /// Uniform on the box lo ≤ s ≤ hi (a coordinate with lo = hi is fixed).
    Box { lo: Vec<f64>, hi: Vec<f64> },
    /// The empirical measure of a fixed sample of start states (rows of equal length).
    Sample(Vec<Vec<f64>>),
}

impl StartMeasure {
    /// A box; every coordinate finite with lo ≤ hi.
    pub fn uniform_box(lo: Vec<f64>, hi: Vec<f64>) -> Result<Self, GpError> {
        if lo.len() != hi.len() || lo.is_empty() {
            return Err(GpError::DimensionMismatch {
                what: "start box bounds",
                expected: lo.len(),
                got: hi.len(),
            });
        }
        if let Some((&l, _)) = lo
            .iter()
            .zip(&hi)
            .find(|(l, h)| !(l.is_finite() && h.is_finite() && l <= h))
        {
            return Err(GpError::InvalidParameter {
                name: "start box",
                value: l,
                reason: "bounds must be finite with lo <= hi",
            });
        }
        Ok(StartMeasure::Box { lo, hi })
    }

    /// A sample of start states: at least one, all of one length, all finite.
    pub fn sample(points: Vec<Vec<f64>>) -> Result<Self, GpError> {
        let Some(first) = points.first() else {
            return Err(GpError::InvalidParameter {
                name: "start sample",
                value: 0.0,
                reason: "needs at least one start state",
            });
        };
        let d = first.len();
        if let Some(p) = points.iter().find(|p| p.len() != d) {
            return Err(GpError::DimensionMismatch {
                what: "start sample",
                expected: d,
                got: p.len(),
            });
        }
        if let Some(&v) = points.iter().flatten().find(|v| !v.is_finite()) {
            return Err(GpError::InvalidParameter {
                name: "start sample",
                value: v,
                reason: "must be finite",
            });
        }
        Ok(StartMeasure::Sample(points))
    }

    /// Dimension of a start state.
    pub fn dim(&self) -> usize {
        match self {
            StartMeasure::Box { lo, .. } => lo.len(),
            StartMeasure::Sample(p) => p[0].len(),
        }
    }

    /// The total variance Σ_j Var s_j: two independent starts are 2 Σ_j Var s_j apart in squared
    /// distance on average, the natural unit of a start kernel's length-scale.
    pub fn total_variance(&self) -> f64 {
        match self {
            StartMeasure::Box { lo, hi } => {
                lo.iter().zip(hi).map(|(l, h)| (h - l).powi(2) / 12.0).sum()
            }
            StartMeasure::Sample(p) => {
                let n = p.len() as f64;
                (0..self.dim())
                    .map(|j| {
                        let mean = p.iter().map(|s| s[j]).sum::<f64>() / n;
                        p.iter().map(|s| (s[j] - mean).powi(2)).sum::<f64>() / n
                    })
                    .sum()
            }
        }
    }
}

/// The squared-exponential kernel over start states with unit amplitude,
/// k(s, s') = exp(−|s − s'|²/(2ℓ²)), and its means under a [`StartMeasure`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartKernel {
    lengthscale: f64,
}

impl StartKernel {
    /// Length-scale ℓ > 0 (in the start state's units).
    pub fn new(lengthscale: f64) -> Result<Self, GpError> {
        check_positive("start kernel length-scale", lengthscale)?;
        Ok(StartKernel { lengthscale })
    }

    /// ℓ.
    pub fn lengthscale(&self) -> f64 {
        self.lengthscale
    }

    /// k(a, b).
    pub fn value(&self, a: &[f64], b: &[f64]) -> f64 {
        let q: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
        (-0.5 * q / (self.lengthscale * self.lengthscale)).exp()
    }

    /// The kernel mean m(x) = ∫ k(x, s) p(s) ds.
    pub fn mean(&self, measure: &StartMeasure, x: &[f64]) -> f64 {
        let l = self.lengthscale;
        match measure {
            StartMeasure::Box { lo, hi } => {
                let r = l * std::f64::consts::SQRT_2;
                let mut m = 1.0;
                for j in 0..lo.len() {
                    let w = hi[j] - lo[j];
                    m *= if w == 0.0 {
                        (-0.5 * ((x[j] - lo[j]) / l).powi(2)).exp()
                    } else {
                        l * (std::f64::consts::PI / 2.0).sqrt() / w
                            * (libm::erf((hi[j] - x[j]) / r) + libm::erf((x[j] - lo[j]) / r))
                    };
                }
                m
            }
            StartMeasure::Sample(p) => {
                p.iter().map(|s| self.value(x, s)).sum::<f64>() / p.len() as f64
            }
        }
    }

    /// z0 = ∫∫ k(s, s') p(s) p(s') ds ds'.
    pub fn double_mean(&self, measure: &StartMeasure) -> f64 {
        let l = self.lengthscale;
        match measure {
            StartMeasure::Box { lo, hi } => {
                let mut z = 1.0;
                for j in 0..lo.len() {
                    let w = hi[j] - lo[j];
                    if w == 0.0 {
                        continue;
                    }
                    // ∫₀ʷ∫₀ʷ e^{−(x−y)²/2ℓ²} = 2 ∫₀ʷ (w − t) e^{−t²/2ℓ²} dt
                    let first = w
                        * l
                        * (std::f64::consts::PI / 2.0).sqrt()
                        * libm::erf(w / (l * std::f64::consts::SQRT_2));
                    let second = l * l * (1.0 - (-0.5 * (w / l).powi(2)).exp());
                    z *= 2.0 * (first - second) / (w * w);
                }
                z
            }
            StartMeasure::Sample(p) => {
                let n = p.len();
                let mut sum = 0.0;
                for i in 0..n {
                    sum += 1.0;
                    for k in 0..i {
                        sum += 2.0 * self.value(&p[i], &p[k]);
                    }
                }
                sum / (n * n) as f64
            }
        }
    }
}

/// The start-state terms of the kernel: the baseline's weight β and kernel k_b, and the
/// gradient's start kernel k_g (None: the gradient is the same at every start, k_g ≡ 1).
#[derive(Debug, Clone, PartialEq)]
pub struct StartFactor {
    pub baseline_weight: f64,
    pub baseline: StartKernel,
    pub gradient: Option<StartKernel>,
    pub measure: StartMeasure,
}

impl StartFactor {
    /// k_g(a, b) (1 without a gradient kernel).
    fn g(&self, a: &[f64], b: &[f64]) -> f64 {
        self.gradient.map_or(1.0, |k| k.value(a, b))
    }

    /// m_g(s) (1 without a gradient kernel).
    pub fn gradient_mean(&self, s: &[f64]) -> f64 {
        self.gradient.map_or(1.0, |k| k.mean(&self.measure, s))
    }

    /// z_g0 (1 without a gradient kernel).
    pub fn gradient_double_mean(&self) -> f64 {
        self.gradient.map_or(1.0, |k| k.double_mean(&self.measure))
    }

    /// k((ũ, s), (ũ', s')).
    pub fn kernel(&self, u: &[f64], s: &[f64], u2: &[f64], s2: &[f64]) -> f64 {
        let dot: f64 = u.iter().zip(u2).map(|(a, b)| a * b).sum();
        1.0 + self.baseline_weight * self.baseline.value(s, s2) + dot * self.g(s, s2)
    }
}

/// BPG Model 2 on whitened scores under the product measure N(ε) × p(s): the design of
/// rollouts (ũ_i, s_i), its posterior over the gradient, and (for parameter exploration) the
/// active sampler's objective for a candidate ε at a chosen start ([`StartModel2::set_start`]).
#[derive(Debug, Clone)]
pub struct StartModel2 {
    factor: StartFactor,
    n: usize,
    noise_var: f64,
    z_g0: f64,
    /// Whitened scores, starts and m_g of the design.
    u: Vec<Vec<f64>>,
    s: Vec<Vec<f64>>,
    m_g: Vec<f64>,
    chol: Option<Cholesky<f64, Dyn>>,
    /// P = C Z̃ (M × n).
    p: DMatrix<f64>,
    variance: f64,
    /// The candidate's start, its m_g, and k_b, k_g against the design.
    cand: Vec<f64>,
    cand_m: f64,
    cand_b: Vec<f64>,
    cand_g: Vec<f64>,
}

impl StartModel2 {
    /// An empty design over whitened scores of dimension n, with GP noise variance σ² ≥ 0.
    pub fn new(n: usize, noise_var: f64, factor: StartFactor) -> Result<Self, GpError> {
        crate::posterior::check_noise(noise_var)?;
        if !(factor.baseline_weight.is_finite() && factor.baseline_weight >= 0.0) {
            return Err(GpError::InvalidParameter {
                name: "start baseline weight",
                value: factor.baseline_weight,
                reason: "must be finite and >= 0",
            });
        }
        let z_g0 = factor.gradient_double_mean();
        let d = factor.measure.dim();
        Ok(Self {
            factor,
            n,
            noise_var,
            z_g0,
            u: Vec::new(),
            s: Vec::new(),
            m_g: Vec::new(),
            chol: None,
            p: DMatrix::zeros(0, n),
            variance: z_g0,
            cand: vec![0.0; d],
            cand_m: f64::NAN,
            cand_b: Vec::new(),
            cand_g: Vec::new(),
        })
    }

    /// Number of rollouts M in the design.
    pub fn len(&self) -> usize {
        self.u.len()
    }

    /// True before any rollout is added.
    pub fn is_empty(&self) -> bool {
        self.u.is_empty()
    }

    /// The start terms.
    pub fn factor(&self) -> &StartFactor {
        &self.factor
    }

    /// The mean diagonal of the gradient's posterior covariance (whitened).
    pub fn variance(&self) -> f64 {
        self.variance
    }

    fn check(&self, u: &[f64], s: &[f64]) -> Result<(), GpError> {
        check_len("whitened score", self.n, u.len())?;
        check_len("start state", self.factor.measure.dim(), s.len())
    }

    /// Add a rollout (whitened score ũ, start s); refactors the Gram matrix (O(M³), M is a
    /// batch).
    pub fn push_whitened(&mut self, u: &[f64], s: &[f64]) -> Result<(), GpError> {
        self.check(u, s)?;
        self.m_g.push(self.factor.gradient_mean(s));
        self.u.push(u.to_vec());
        self.s.push(s.to_vec());
        self.refactor()?;
        let cand = std::mem::take(&mut self.cand);
        self.set_start(&cand)
    }

    fn refactor(&mut self) -> Result<(), GpError> {
        let m = self.len();
        let mut k = DMatrix::from_fn(m, m, |i, j| {
            self.factor
                .kernel(&self.u[i], &self.s[i], &self.u[j], &self.s[j])
        });
        for i in 0..m {
            k[(i, i)] += self.noise_var;
        }
        let scale = (k.trace() / m as f64).max(1e-300);
        let mut jitter = 0.0;
        let chol = loop {
            let mut kj = k.clone();
            for i in 0..m {
                kj[(i, i)] += jitter;
            }
            if let Some(c) = Cholesky::new(kj) {
                break c;
            }
            jitter = if jitter == 0.0 {
                1e-10 * scale
            } else {
                jitter * 100.0
            };
            if jitter > 1e-2 * scale {
                return Err(GpError::NotPositiveDefinite { points: m, jitter });
            }
        };
        let z = DMatrix::from_fn(m, self.n, |i, j| self.u[i][j] * self.m_g[i]);
        self.p = chol.solve(&z);
        let tr: f64 = z.iter().zip(self.p.iter()).map(|(a, b)| a * b).sum();
        self.variance = self.z_g0 - tr / self.n as f64;
        self.chol = Some(chol);
        Ok(())
    }

    /// The start the next candidates are scored at.
    pub fn set_start(&mut self, s: &[f64]) -> Result<(), GpError> {
        check_len("start state", self.factor.measure.dim(), s.len())?;
        self.cand = s.to_vec();
        self.cand_m = self.factor.gradient_mean(s);
        self.cand_b = self
            .s
            .iter()
            .map(|si| self.factor.baseline.value(s, si))
            .collect();
        self.cand_g = self.s.iter().map(|si| self.factor.g(s, si)).collect();
        Ok(())
    }

    /// E[∇η | D] as weights on the design's scores, c_i = m_g(s_i) (C R̃)_i, for returns R̃
    /// (one per rollout).
    pub fn weights(&self, returns: &[f64]) -> Result<Vec<f64>, GpError> {
        check_len("returns", self.len(), returns.len())?;
        let Some(chol) = &self.chol else {
            return Ok(Vec::new());
        };
        let cy = chol.solve(&DVector::from_column_slice(returns));
        Ok(cy.iter().zip(&self.m_g).map(|(a, m)| a * m).collect())
    }

    /// R̃ᵀ C R̃ / M, the maximum-likelihood amplitude of the returns under the kernel.
    pub fn amplitude(&self, returns: &[f64]) -> f64 {
        let Some(chol) = &self.chol else {
            return f64::NAN;
        };
        let y = DVector::from_column_slice(returns);
        y.dot(&chol.solve(&y)) / self.len() as f64
    }

    /// V after adding the candidate with whitened score `ut` at the current start, with
    /// ∇_ũ V in `grad_u` if asked.
    pub fn after_whitened(&self, ut: &[f64], grad_u: Option<&mut [f64]>) -> f64 {
        let (m, n) = (self.len(), self.n);
        let beta = self.factor.baseline_weight;
        let q: f64 = ut.iter().map(|v| v * v).sum();
        let kx: Vec<f64> = (0..m)
            .map(|i| {
                let t: f64 = self.u[i].iter().zip(ut).map(|(a, b)| a * b).sum();
                1.0 + beta * self.cand_b[i] + t * self.cand_g[i]
            })
            .collect();
        let mut c: Vec<f64> = ut.iter().map(|x| self.cand_m * x).collect();
        for (i, k) in kx.iter().enumerate() {
            for (j, cj) in c.iter_mut().enumerate() {
                *cj -= self.p[(i, j)] * k;
            }
        }
        let ck = match &self.chol {
            Some(chol) => chol.solve(&DVector::from_column_slice(&kx)),
            None => DVector::zeros(0),
        };
        let kck: f64 = kx.iter().zip(ck.iter()).map(|(a, b)| a * b).sum();
        let v = 1.0 + beta + q + self.noise_var - kck;
        let c2: f64 = c.iter().map(|x| x * x).sum();
        if v <= 0.0 {
            if let Some(g) = grad_u {
                g.iter_mut().for_each(|x| *x = 0.0);
            }
            return self.variance;
        }
        let value = self.variance - c2 / (n as f64 * v);
        let Some(grad) = grad_u else {
            return value;
        };
        // ∇(|c|²/v) = ∇|c|²/v − |c|²/v² ∇v
        let pc: Vec<f64> = (0..m)
            .map(|i| (0..n).map(|j| self.p[(i, j)] * c[j]).sum())
            .collect();
        let (a, b) = (2.0 / v, 2.0 * c2 / (v * v));
        for j in 0..n {
            grad[j] = a * self.cand_m * c[j] - b * ut[j];
        }
        for i in 0..m {
            let w = self.cand_g[i] * (-a * pc[i] + b * ck[i]);
            if w == 0.0 {
                continue;
            }
            for (g, r) in grad.iter_mut().zip(&self.u[i]) {
                *g += w * r;
            }
        }
        let scale = -1.0 / n as f64;
        grad.iter_mut().for_each(|g| *g *= scale);
        value
    }
}

/// The active sampler's objective over ε of parameter-space exploration (ũ(ε) =
/// (ε, (ε² − 1)/√2)), at the start set by [`StartModel2::set_start`]. `add_point` adds ε at
/// that start.
impl VarianceObjective for StartModel2 {
    fn dim(&self) -> usize {
        self.n / 2
    }

    fn variance(&self) -> f64 {
        self.variance
    }

    fn variance_after(&self, x: &[f64]) -> f64 {
        let mut ut = vec![0.0; self.n];
        whitened_score(x, &mut ut);
        self.after_whitened(&ut, None)
    }

    fn variance_after_grad(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        let d = self.n / 2;
        let mut ut = vec![0.0; self.n];
        whitened_score(x, &mut ut);
        let mut gu = vec![0.0; self.n];
        let value = self.after_whitened(&ut, Some(&mut gu));
        let sqrt2 = std::f64::consts::SQRT_2;
        for j in 0..d {
            grad[j] = gu[j] + sqrt2 * x[j] * gu[d + j];
        }
        value
    }

    fn add_point(&mut self, x: &[f64]) -> Result<(), GpError> {
        let mut ut = vec![0.0; self.n];
        whitened_score(x, &mut ut);
        let s = self.cand.clone();
        self.push_whitened(&ut, &s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    fn square(rng: &mut impl Rng, lo: &[f64], hi: &[f64]) -> Vec<f64> {
        lo.iter()
            .zip(hi)
            .map(|(l, h)| if l == h { *l } else { rng.random_range(*l..*h) })
            .collect()
    }

    #[test]
    fn the_box_kernel_means_equal_monte_carlo() {
        let (lo, hi) = (vec![-0.2, 0.0, 0.5], vec![0.2, 0.0, 1.5]);
        let measure = StartMeasure::uniform_box(lo.clone(), hi.clone()).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let n = 200_000;
        // Monte-Carlo mean of n draws and its standard error.
        let mc = |f: &mut dyn FnMut() -> f64| {
            let v: Vec<f64> = (0..n).map(|_| f()).collect();
            let mean = v.iter().sum::<f64>() / n as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
            (mean, (var / n as f64).sqrt())
        };
        for l in [0.05, 0.3, 2.0] {
            let k = StartKernel::new(l).unwrap();
            for x in [vec![0.0, 0.0, 1.0], vec![0.3, -0.1, 0.4]] {
                let (m, se) = mc(&mut || k.value(&x, &square(&mut rng, &lo, &hi)));
                let exact = k.mean(&measure, &x);
                assert!(
                    (m - exact).abs() < 4.0 * se + 1e-12,
                    "ℓ {l}: {m} ± {se} vs {exact}"
                );
            }
            let (m, se) = mc(&mut || {
                let (a, b) = (square(&mut rng, &lo, &hi), square(&mut rng, &lo, &hi));
                k.value(&a, &b)
            });
            let exact = k.double_mean(&measure);
            assert!(
                (m - exact).abs() < 4.0 * se + 1e-12,
                "ℓ {l}: {m} ± {se} vs {exact}"
            );
            // the sample path converges to the closed form
            let sample =
                StartMeasure::sample((0..3000).map(|_| square(&mut rng, &lo, &hi)).collect())
                    .unwrap();
            let (a, b) = (k.double_mean(&sample), exact);
            assert!((a - b).abs() < 0.03 * b.max(0.05), "ℓ {l}: {a} vs {b}");
        }
        assert!((measure.total_variance() - (0.16 + 1.0) / 12.0).abs() < 1e-12);
    }

    fn factor(weight: f64, lb: f64, lg: Option<f64>) -> StartFactor {
        StartFactor {
            baseline_weight: weight,
            baseline: StartKernel::new(lb).unwrap(),
            gradient: lg.map(|l| StartKernel::new(l).unwrap()),
            measure: StartMeasure::uniform_box(vec![-1.0, -1.0], vec![1.0, 1.0]).unwrap(),
        }
    }

    fn design(rng: &mut impl Rng, m: usize, d: usize) -> Vec<(Vec<f64>, Vec<f64>)> {
        (0..m)
            .map(|_| {
                let e: Vec<f64> = (0..d).map(|_| StandardNormal.sample(&mut *rng)).collect();
                (e, square(rng, &[-1.0, -1.0], &[1.0, 1.0]))
            })
            .collect()
    }

    /// Without start terms (β = 0, k_g ≡ 1) the model is BPG Model 2 with kernel 1 + ũᵀũ':
    /// the same weights C R̃ and mean-diagonal variance 1 − tr(C (K − 1))/n.
    #[test]
    fn without_start_terms_it_is_model_2() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let d = 3;
        let n = 2 * d;
        let pts = design(&mut rng, 9, d);
        let mut q = StartModel2::new(n, 0.07, factor(0.0, 0.5, None)).unwrap();
        let mut us = Vec::new();
        for (e, s) in &pts {
            let mut u = vec![0.0; n];
            whitened_score(e, &mut u);
            q.push_whitened(&u, s).unwrap();
            us.push(u);
        }
        let m = pts.len();
        let k = DMatrix::from_fn(m, m, |i, j| {
            1.0 + us[i].iter().zip(&us[j]).map(|(a, b)| a * b).sum::<f64>()
        });
        let mut kn = k.clone();
        for i in 0..m {
            kn[(i, i)] += 0.07;
        }
        let chol = Cholesky::new(kn).unwrap();
        let r: Vec<f64> = (0..m).map(|i| (i as f64).sin()).collect();
        let c = chol.solve(&DVector::from_column_slice(&r));
        for (a, b) in q.weights(&r).unwrap().iter().zip(c.iter()) {
            assert!((a - b).abs() < 1e-10);
        }
        let ones = DMatrix::from_element(m, m, 1.0);
        let var = 1.0 - chol.solve(&(k - ones)).trace() / n as f64;
        assert!(
            (q.variance() - var).abs() < 1e-10,
            "{} vs {var}",
            q.variance()
        );
    }

    /// The candidate's variance is the variance the design has once it is added, and its
    /// gradient is the finite difference of it, at several starts.
    #[test]
    fn variance_after_a_candidate_is_the_variance_with_it_and_its_gradient_is_exact() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let d = 4;
        for f in [factor(2.0, 0.4, None), factor(1.0, 0.7, Some(1.5))] {
            let mut q = StartModel2::new(2 * d, 0.05, f).unwrap();
            for (e, s) in design(&mut rng, 7, d) {
                q.set_start(&s).unwrap();
                q.add_point(&e).unwrap();
            }
            for _ in 0..4 {
                let (e, s) = design(&mut rng, 1, d).remove(0);
                q.set_start(&s).unwrap();
                let mut g = vec![0.0; d];
                let v = q.variance_after_grad(&e, &mut g);
                assert_eq!(v, q.variance_after(&e));
                let mut with = q.clone();
                with.add_point(&e).unwrap();
                assert!(
                    (with.variance() - v).abs() < 1e-9,
                    "{} vs {v}",
                    with.variance()
                );
                let fds = crate::testutil::central_differences(&e, 1e-6, |x| q.variance_after(x));
                for (j, fd) in fds.into_iter().enumerate() {
                    assert!(
                        (fd - g[j]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "{fd} vs {}",
                        g[j]
                    );
                }
            }
        }
    }

    /// The product-measure quadrature against Monte Carlo. The return is linear in ε plus a
    /// large effect of the start, R = aᵀε + 3 sin(2 s₁) + 2 s₂², so the true whitened gradient
    /// is (a, 0). Over many batches, the start-aware estimate is unbiased and its squared error
    /// is far below both the plain Model 2 estimate's and the Monte-Carlo estimate
    /// (1/M) Σ R_i ũ_i on the same rollouts: it subtracts what the start explains.
    #[test]
    fn the_start_aware_quadrature_subtracts_what_the_start_explains() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let a = [0.6, -0.4];
        let d = a.len();
        let n = 2 * d;
        let (m, reps) = (24, 300);
        let mut err = [0.0f64; 3];
        let mut mean = [[0.0f64; 2]; 3];
        for _ in 0..reps {
            let pts = design(&mut rng, m, d);
            let r: Vec<f64> = pts
                .iter()
                .map(|(e, s)| {
                    e.iter().zip(&a).map(|(x, y)| x * y).sum::<f64>()
                        + 3.0 * (2.0 * s[0]).sin()
                        + 2.0 * s[1] * s[1]
                })
                .collect();
            let us: Vec<Vec<f64>> = pts
                .iter()
                .map(|(e, _)| {
                    let mut u = vec![0.0; n];
                    whitened_score(e, &mut u);
                    u
                })
                .collect();
            let mut estimates = Vec::new();
            for f in [factor(20.0, 0.5, None), factor(0.0, 0.5, None)] {
                let mut q = StartModel2::new(n, 1e-2 * (1.0 + n as f64), f).unwrap();
                for ((_, s), u) in pts.iter().zip(&us) {
                    q.push_whitened(u, s).unwrap();
                }
                let c = q.weights(&r).unwrap();
                let g: Vec<f64> = (0..n)
                    .map(|k| (0..m).map(|i| c[i] * us[i][k]).sum())
                    .collect();
                estimates.push(g);
            }
            let mc: Vec<f64> = (0..n)
                .map(|k| (0..m).map(|i| r[i] * us[i][k]).sum::<f64>() / m as f64)
                .collect();
            estimates.push(mc);
            for (t, g) in estimates.iter().enumerate() {
                for k in 0..n {
                    let truth = if k < d { a[k] } else { 0.0 };
                    err[t] += (g[k] - truth).powi(2) / reps as f64;
                    if k < d {
                        mean[t][k] += g[k] / reps as f64;
                    }
                }
            }
        }
        let [start, plain, mc] = err;
        assert!(start < 0.25 * plain && start < 0.25 * mc, "{err:?}");
        for k in 0..d {
            assert!((mean[0][k] - a[k]).abs() < 0.1, "{:?} vs {a:?}", mean[0]);
        }
    }

    #[test]
    fn bad_inputs_are_refused() {
        assert!(StartMeasure::uniform_box(vec![1.0], vec![0.0]).is_err());
        assert!(StartMeasure::uniform_box(vec![0.0], vec![f64::NAN]).is_err());
        assert!(StartMeasure::sample(vec![]).is_err());
        assert!(StartMeasure::sample(vec![vec![0.0], vec![0.0, 1.0]]).is_err());
        assert!(StartKernel::new(0.0).is_err());
        let mut q = StartModel2::new(4, 0.1, factor(1.0, 0.5, None)).unwrap();
        assert!(q.push_whitened(&[0.0; 3], &[0.0, 0.0]).is_err());
        assert!(q.push_whitened(&[0.0; 4], &[0.0]).is_err());
        assert!(q.set_start(&[0.0; 3]).is_err());
        assert!(q.weights(&[1.0]).is_err());
    }
}
