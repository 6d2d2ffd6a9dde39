//! GP regression posterior (seed eqs. 1–2) on a growing Cholesky factor.
//!
//! The design keeps L with L Lᵀ = K + σ_n² I (plus any jitter, recorded per point). Adding a point
//! appends one row to L in O(M²): l = L⁻¹ k_X(x), d = √(k(x,x) + σ_n² − lᵀl). Nothing forms an
//! explicit inverse; C b = L⁻ᵀ L⁻¹ b by two triangular solves.

use nalgebra::{DMatrix, DVector};

use crate::error::{check_len, check_vector};
use crate::kernel::Kernel;
use crate::GpError;

/// How a factorisation that fails is retried: diagonal jitter `initial · scale`, multiplied by
/// `factor` on each of up to `max_tries` retries, where `scale` is the mean prior variance
/// k(x, x) + σ_n² of the points involved.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JitterPolicy {
    /// First relative jitter (default 1e-10).
    pub initial: f64,
    /// Growth per retry (default 100).
    pub factor: f64,
    /// Number of retries with jitter (default 5, i.e. up to 1e-2 relative).
    pub max_tries: usize,
}

impl Default for JitterPolicy {
    fn default() -> Self {
        Self {
            initial: 1e-10,
            factor: 100.0,
            max_tries: 5,
        }
    }
}

impl JitterPolicy {
    fn levels(&self) -> impl Iterator<Item = f64> + '_ {
        std::iter::once(0.0)
            .chain((0..self.max_tries).map(|t| self.initial * self.factor.powi(t as i32)))
    }
}

/// Relative pivot below which an appended diagonal counts as singular.
const PIVOT_TOL: f64 = 1e-12;

/// Forward substitution: solve L a = b in place (L lower triangular, M×M, column-major).
pub(crate) fn forward_solve(l: &DMatrix<f64>, b: &mut [f64]) {
    let m = l.nrows();
    for i in 0..m {
        let mut s = b[i];
        for k in 0..i {
            s -= l[(i, k)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}

/// Back substitution: solve Lᵀ a = b in place.
pub(crate) fn backward_solve(l: &DMatrix<f64>, b: &mut [f64]) {
    let m = l.nrows();
    for i in (0..m).rev() {
        let mut s = b[i];
        for k in i + 1..m {
            s -= l[(k, i)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}

/// L⁻¹ b in place, column-oriented (L lower triangular, column-major): reads L one contiguous
/// column at a time, which is what keeps a pick at M = 1000 memory-bound rather than
/// cache-miss-bound.
pub(crate) fn forward_cols(l: &DMatrix<f64>, b: &mut [f64]) {
    let m = l.nrows();
    let data = l.as_slice();
    for k in 0..m {
        let col = &data[k * m..(k + 1) * m];
        let bk = b[k] / col[k];
        b[k] = bk;
        if bk != 0.0 {
            for (bi, lik) in b[k + 1..].iter_mut().zip(&col[k + 1..]) {
                *bi -= lik * bk;
            }
        }
    }
}

/// L⁻ᵀ b in place (column i of L below the diagonal is contiguous).
pub(crate) fn backward_cols(l: &DMatrix<f64>, b: &mut [f64]) {
    let m = l.nrows();
    let data = l.as_slice();
    for i in (0..m).rev() {
        let col = &data[i * m..(i + 1) * m];
        let s: f64 = col[i + 1..]
            .iter()
            .zip(&b[i + 1..])
            .map(|(a, x)| a * x)
            .sum();
        b[i] = (b[i] - s) / col[i];
    }
}

/// What one [`GpPosterior::push`] did to the factor.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Appended {
    /// L⁻¹ k_X(x) against the previous points.
    pub l: DVector<f64>,
    /// The new diagonal entry of L.
    pub d: f64,
    /// Jitter added to the new point's diagonal (0 if none).
    pub jitter: f64,
}

/// A zero-mean GP prior with kernel `K` conditioned on a design of inputs with Gaussian noise.
///
/// The targets are not stored: pass them to [`GpPosterior::mean`] (the design, and hence every
/// variance, does not depend on them).
#[derive(Debug, Clone)]
pub struct GpPosterior<K: Kernel> {
    kernel: K,
    noise_var: f64,
    jitter_policy: JitterPolicy,
    inputs: Vec<DVector<f64>>,
    points: Vec<K::Point>,
    chol: DMatrix<f64>,
    jitter: Vec<f64>,
}

pub(crate) fn check_noise(noise_var: f64) -> Result<(), GpError> {
    if noise_var.is_finite() && noise_var >= 0.0 {
        Ok(())
    } else {
        Err(GpError::InvalidParameter {
            name: "noise_var",
            value: noise_var,
            reason: "observation noise variance must be finite and >= 0",
        })
    }
}

impl<K: Kernel> GpPosterior<K> {
    /// An empty design (the prior) with observation-noise variance σ_n² ≥ 0.
    pub fn new(kernel: K, noise_var: f64) -> Result<Self, GpError> {
        check_noise(noise_var)?;
        Ok(Self {
            kernel,
            noise_var,
            jitter_policy: JitterPolicy::default(),
            inputs: Vec::new(),
            points: Vec::new(),
            chol: DMatrix::zeros(0, 0),
            jitter: Vec::new(),
        })
    }

    /// Replace the jitter policy (before adding points).
    pub fn with_jitter_policy(mut self, policy: JitterPolicy) -> Self {
        self.jitter_policy = policy;
        self
    }

    /// A design of `inputs` factorised from scratch (jitter, if needed, is the same on every
    /// diagonal entry and reported by [`GpPosterior::jitter`]).
    pub fn with_points(
        kernel: K,
        noise_var: f64,
        inputs: &[DVector<f64>],
    ) -> Result<Self, GpError> {
        let mut gp = Self::new(kernel, noise_var)?;
        gp.refactor_with(inputs.to_vec())?;
        Ok(gp)
    }

    fn check_input(&self, x: &[f64]) -> Result<(), GpError> {
        check_vector("GP input", x, self.kernel.dim())
    }

    /// Factorise K + σ_n² I for `inputs` from scratch.
    pub(crate) fn refactor_with(&mut self, inputs: Vec<DVector<f64>>) -> Result<(), GpError> {
        for x in &inputs {
            self.check_input(x.as_slice())?;
        }
        let points: Vec<K::Point> = inputs
            .iter()
            .map(|x| self.kernel.prepare(x.as_slice()))
            .collect();
        let m = points.len();
        let mut k = DMatrix::zeros(m, m);
        for i in 0..m {
            for j in 0..=i {
                let v = self.kernel.value(&points[i], &points[j]);
                k[(i, j)] = v;
                k[(j, i)] = v;
            }
            k[(i, i)] += self.noise_var;
        }
        let scale = if m == 0 {
            1.0
        } else {
            k.diagonal().mean().abs().max(f64::MIN_POSITIVE)
        };
        let mut last = 0.0;
        for rel in self.jitter_policy.levels() {
            let j = rel * scale;
            last = j;
            let mut kj = k.clone();
            for i in 0..m {
                kj[(i, i)] += j;
            }
            if let Some(c) = nalgebra::Cholesky::new(kj) {
                let l = c.unpack();
                if l.diagonal()
                    .iter()
                    .all(|d| d.is_finite() && *d * *d >= PIVOT_TOL * scale)
                {
                    self.chol = l;
                    self.inputs = inputs;
                    self.points = points;
                    self.jitter = vec![j; m];
                    return Ok(());
                }
            }
        }
        Err(GpError::NotPositiveDefinite {
            points: m,
            jitter: last,
        })
    }

    /// Change the kernel (e.g. a new amplitude) and noise, and refactorise the same inputs.
    pub fn set_hyperparameters(&mut self, kernel: K, noise_var: f64) -> Result<(), GpError> {
        check_noise(noise_var)?;
        self.kernel = kernel;
        self.noise_var = noise_var;
        let inputs = std::mem::take(&mut self.inputs);
        self.refactor_with(inputs)
    }

    /// Add one input (no target needed) and update the factor in O(M²). Returns the jitter that
    /// had to be added to its diagonal (0 when the factor was well conditioned).
    pub fn push(&mut self, x: &[f64]) -> Result<f64, GpError> {
        Ok(self.push_internal(x)?.jitter)
    }

    pub(crate) fn push_internal(&mut self, x: &[f64]) -> Result<Appended, GpError> {
        self.check_input(x)?;
        let p = self.kernel.prepare(x);
        let m = self.points.len();
        let mut l = self.kernel_vector(&p);
        forward_solve(&self.chol, l.as_mut_slice());
        let kxx = self.kernel.value(&p, &p) + self.noise_var;
        let d2 = kxx - l.dot(&l);
        let scale = kxx.abs().max(f64::MIN_POSITIVE);
        let mut chosen = None;
        let mut last = 0.0;
        for rel in self.jitter_policy.levels() {
            let j = rel * scale;
            last = j;
            if (d2 + j).is_finite() && d2 + j >= PIVOT_TOL * scale {
                chosen = Some(j);
                break;
            }
        }
        let jitter = chosen.ok_or(GpError::NotPositiveDefinite {
            points: m + 1,
            jitter: last,
        })?;
        let d = (d2 + jitter).sqrt();
        let old = std::mem::replace(&mut self.chol, DMatrix::zeros(0, 0));
        let mut new = old.resize(m + 1, m + 1, 0.0);
        for k in 0..m {
            new[(m, k)] = l[k];
        }
        new[(m, m)] = d;
        self.chol = new;
        self.inputs.push(DVector::from_column_slice(x));
        self.points.push(p);
        self.jitter.push(jitter);
        Ok(Appended { l, d, jitter })
    }

    /// Number of points M.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True before any point is added.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The kernel.
    pub fn kernel(&self) -> &K {
        &self.kernel
    }

    /// Observation-noise variance σ_n².
    pub fn noise_var(&self) -> f64 {
        self.noise_var
    }

    /// The inputs, in the order they were added.
    pub fn inputs(&self) -> &[DVector<f64>] {
        &self.inputs
    }

    /// The prepared points.
    pub fn points(&self) -> &[K::Point] {
        &self.points
    }

    /// The lower Cholesky factor L of K + σ_n² I (+ jitter).
    pub fn factor(&self) -> &DMatrix<f64> {
        &self.chol
    }

    /// The jitter added to each point's diagonal entry.
    pub fn jitter(&self) -> &[f64] {
        &self.jitter
    }

    /// k_X(x) = (k(x_1, x), …, k(x_M, x)) for a prepared point.
    pub fn kernel_vector(&self, p: &K::Point) -> DVector<f64> {
        DVector::from_iterator(
            self.points.len(),
            self.points.iter().map(|q| self.kernel.value(q, p)),
        )
    }

    /// L⁻¹ b.
    pub fn solve_lower(&self, b: &DVector<f64>) -> DVector<f64> {
        let mut a = b.clone();
        forward_solve(&self.chol, a.as_mut_slice());
        a
    }

    /// C b = (K + σ_n² I)⁻¹ b by two triangular solves.
    pub fn solve(&self, b: &DVector<f64>) -> DVector<f64> {
        let mut a = b.clone();
        forward_solve(&self.chol, a.as_mut_slice());
        backward_solve(&self.chol, a.as_mut_slice());
        a
    }

    fn check_targets(&self, y: &DVector<f64>) -> Result<(), GpError> {
        check_len("GP targets", self.len(), y.len())
    }

    /// Posterior mean k_X(x)ᵀ C y (seed eq. 1).
    pub fn mean(&self, x: &[f64], y: &DVector<f64>) -> Result<f64, GpError> {
        self.check_input(x)?;
        self.check_targets(y)?;
        let p = self.kernel.prepare(x);
        Ok(self.kernel_vector(&p).dot(&self.solve(y)))
    }

    /// Posterior covariance k(x, x') − k_X(x)ᵀ C k_X(x') (seed eq. 2).
    pub fn covariance(&self, x: &[f64], x2: &[f64]) -> Result<f64, GpError> {
        self.check_input(x)?;
        self.check_input(x2)?;
        let p = self.kernel.prepare(x);
        let p2 = self.kernel.prepare(x2);
        let a = self.solve_lower(&self.kernel_vector(&p));
        let b = self.solve_lower(&self.kernel_vector(&p2));
        Ok(self.kernel.value(&p, &p2) - a.dot(&b))
    }

    /// Posterior variance of f(x) (without the observation noise).
    pub fn variance(&self, x: &[f64]) -> Result<f64, GpError> {
        self.check_input(x)?;
        let p = self.kernel.prepare(x);
        let a = self.solve_lower(&self.kernel_vector(&p));
        Ok(self.kernel.value(&p, &p) - a.dot(&a))
    }

    /// log N(y; 0, K + σ_n² I).
    pub fn log_marginal_likelihood(&self, y: &DVector<f64>) -> Result<f64, GpError> {
        self.check_targets(y)?;
        let a = self.solve_lower(y);
        let logdet: f64 = self.chol.diagonal().iter().map(|d| 2.0 * d.ln()).sum();
        let m = self.len() as f64;
        Ok(-0.5 * a.dot(&a) - 0.5 * logdet - 0.5 * m * (2.0 * std::f64::consts::PI).ln())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SquaredExponential;
    use proptest::prelude::*;

    fn se() -> SquaredExponential {
        SquaredExponential::isotropic(1, 1.3, 0.7).unwrap()
    }

    #[test]
    fn incremental_factor_equals_fresh_factorisation() {
        let k = SquaredExponential::new(2.0, DVector::from_vec(vec![0.5, 1.5])).unwrap();
        let xs: Vec<DVector<f64>> = (0..12)
            .map(|i| {
                DVector::from_vec(vec![(i as f64 * 0.37).sin() * 2.0, (i as f64 * 0.71).cos()])
            })
            .collect();
        let mut inc = GpPosterior::new(k.clone(), 1e-3).unwrap();
        for x in &xs {
            assert_eq!(inc.push(x.as_slice()).unwrap(), 0.0);
        }
        let fresh = GpPosterior::with_points(k, 1e-3, &xs).unwrap();
        let diff = (inc.factor() - fresh.factor()).abs().max();
        assert!(diff < 1e-10, "max |L_inc - L_fresh| = {diff}");
        // And L Lᵀ reproduces K + σ² I.
        let llt = inc.factor() * inc.factor().transpose();
        for i in 0..xs.len() {
            for j in 0..xs.len() {
                let mut kij = inc.kernel().eval(xs[i].as_slice(), xs[j].as_slice());
                if i == j {
                    kij += 1e-3;
                }
                assert!((llt[(i, j)] - kij).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn duplicate_noiseless_point_is_jittered_and_reported() {
        let mut gp = GpPosterior::new(se(), 0.0).unwrap();
        assert_eq!(gp.push(&[0.3]).unwrap(), 0.0);
        let j = gp.push(&[0.3]).unwrap();
        assert!(j > 0.0, "a duplicate noiseless point needs jitter");
        assert_eq!(gp.jitter()[1], j);
        // A zero jitter budget turns the same situation into an error.
        let mut strict = GpPosterior::new(se(), 0.0)
            .unwrap()
            .with_jitter_policy(JitterPolicy {
                initial: 0.0,
                factor: 1.0,
                max_tries: 0,
            });
        strict.push(&[0.3]).unwrap();
        assert!(matches!(
            strict.push(&[0.3]),
            Err(GpError::NotPositiveDefinite { points: 2, .. })
        ));
        // Fresh factorisation of duplicates also reports its jitter.
        let fresh = GpPosterior::with_points(
            se(),
            0.0,
            &[DVector::from_element(1, 0.3), DVector::from_element(1, 0.3)],
        )
        .unwrap();
        assert!(fresh.jitter().iter().all(|&v| v > 0.0));
    }

    #[test]
    fn interpolates_with_small_noise_and_rejects_bad_input() {
        let xs = [-1.0, -0.2, 0.5, 1.4];
        let ys = DVector::from_iterator(4, xs.iter().map(|x: &f64| x.sin()));
        let gp = GpPosterior::with_points(se(), 1e-10, &xs.map(|x| DVector::from_element(1, x)))
            .unwrap();
        for (i, x) in xs.iter().enumerate() {
            assert!((gp.mean(&[*x], &ys).unwrap() - ys[i]).abs() < 1e-6);
        }
        assert!(gp.mean(&[0.0, 1.0], &ys).is_err());
        assert!(gp.mean(&[0.0], &DVector::zeros(3)).is_err());
        assert!(GpPosterior::new(se(), -1.0).is_err());
        assert!(GpPosterior::new(se(), f64::NAN).is_err());
        let mut g2 = gp.clone();
        assert!(g2.push(&[f64::NAN]).is_err());
    }

    #[test]
    fn log_marginal_likelihood_matches_dense_formula() {
        let xs: Vec<DVector<f64>> = [-1.0, 0.1, 0.9]
            .iter()
            .map(|&x| DVector::from_element(1, x))
            .collect();
        let y = DVector::from_vec(vec![0.3, -0.2, 1.1]);
        let gp = GpPosterior::with_points(se(), 0.05, &xs).unwrap();
        let mut k = DMatrix::zeros(3, 3);
        for i in 0..3 {
            for j in 0..3 {
                k[(i, j)] =
                    se().eval(xs[i].as_slice(), xs[j].as_slice()) + if i == j { 0.05 } else { 0.0 };
            }
        }
        let c = nalgebra::Cholesky::new(k.clone()).unwrap();
        let dense = -0.5 * y.dot(&c.solve(&y))
            - 0.5 * k.determinant().ln()
            - 1.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((gp.log_marginal_likelihood(&y).unwrap() - dense).abs() < 1e-10);
    }

    proptest! {
        #[test]
        fn variance_nonnegative_nonincreasing_and_small_at_data(
            xs in proptest::collection::vec(-3.0f64..3.0, 1..15),
            probe in -4.0f64..4.0,
            noise in 1e-6f64..0.5,
        ) {
            let mut gp = GpPosterior::new(se(), noise).unwrap();
            let mut prev = gp.variance(&[probe]).unwrap();
            for &x in &xs {
                gp.push(&[x]).unwrap();
                let v = gp.variance(&[probe]).unwrap();
                prop_assert!(v >= -1e-12, "negative variance {v}");
                prop_assert!(v <= prev + 1e-12, "variance grew: {prev} -> {v}");
                prev = v;
                // At an observed input the posterior variance is at most k σ²/(k + σ²) ≤ σ².
                let at = gp.variance(&[x]).unwrap();
                let k = 1.3;
                prop_assert!(at <= k * noise / (k + noise) + 1e-9, "variance at data {at} > bound");
            }
        }
    }
}
