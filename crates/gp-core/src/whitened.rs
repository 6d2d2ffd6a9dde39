//! BPG Model 1 for parameter-space exploration, specialised to its whitened score so that the
//! active sampler's objective costs O(M n + M²) per evaluation (n = 2d), with no d × d work.
//!
//! With w = m + s ⊙ ε, ε ~ N(0, I), the score in ε coordinates is u = (ε/s, ε² − 1) with
//! G = diag(1/s², 2), so the Fisher inner product is u(x)ᵀ G⁻¹ u(x') = ũ(x)ᵀ ũ(x') with the
//! whitened score ũ(ε) = (ε, (ε² − 1)/√2) ∈ R^{2d}, whatever s is. The quadratic Fisher kernel
//! k = (1 + ũᵀũ')² therefore has kernel mean z(ε) = 1 + |ũ|² and prior variance z0 = 1 + 2d
//! ([`crate::QuadraticFisher`] over [`crate::ParameterSpaceScore`] with unit amplitude: the same
//! numbers, which the tests check).
//!
//! For a candidate ε with t = U ũ (U: the design's whitened scores, one row per point),
//! k_X = (1 + t)², β = C z_X and a = L⁻¹ k_X:
//!
//! - c = z − βᵀ k_X, v = (1 + |ũ|²)² + σ_n² − |a|², V(ε) = V0 − c²/v;
//! - ∇_ũ (c²/v) = A ũ + Uᵀ w, A = 4c/v − 4c²(1 + |ũ|²)/v², w_i = (1 + t_i)(4c² (C k_X)_i/v² − 4c β_i/v);
//! - ∂ũ/∂ε_j: 1 on ũ_j and √2 ε_j on ũ_{d+j}.
//!
//! Only β and V0 change when a point is added (O(M²)), so a pick with a fixed design does two
//! passes over U (t = U ũ and Uᵀ w) and two triangular solves per evaluation.

use nalgebra::DVector;

use crate::fisher::{ParameterSpaceScore, QuadraticFisher};
use crate::posterior::{backward_cols, forward_cols, GpPosterior};
use crate::sampler::VarianceObjective;
use crate::GpError;

/// BPG Model 1 (quadratic Fisher kernel, unit amplitude) on ε-coordinates of parameter-space
/// exploration: the same variance as `Quadrature<QuadraticFisher<ParameterSpaceScore>>`,
/// evaluated in O(M n + M²).
#[derive(Debug, Clone)]
pub struct WhitenedModel1 {
    d: usize,
    /// The design and its factor L Lᵀ = K + σ_n² I (shared jitter rules with every GP here).
    gp: GpPosterior<QuadraticFisher<ParameterSpaceScore>>,
    /// Whitened scores of the design, row-major M × 2d.
    u: Vec<f64>,
    /// L⁻¹ z_X.
    lz: Vec<f64>,
    /// β = C z_X.
    beta: Vec<f64>,
    /// Current variance z0 − z_Xᵀ C z_X.
    variance: f64,
}

/// ũ(ε) = (ε, (ε² − 1)/√2) into `out` (length 2d).
pub fn whitened_score(eps: &[f64], out: &mut [f64]) {
    let d = eps.len();
    for j in 0..d {
        out[j] = eps[j];
        out[d + j] = (eps[j] * eps[j] - 1.0) * std::f64::consts::FRAC_1_SQRT_2;
    }
}

impl WhitenedModel1 {
    /// An empty design over d weights with GP noise variance σ_n² ≥ 0.
    pub fn new(d: usize, noise_var: f64) -> Result<Self, GpError> {
        let score = ParameterSpaceScore::new(DVector::from_element(d, 1.0))?;
        let gp = GpPosterior::new(QuadraticFisher::new(score, 1.0)?, noise_var)?;
        Ok(Self {
            d,
            gp,
            u: Vec::new(),
            lz: Vec::new(),
            beta: Vec::new(),
            variance: 1.0 + 2.0 * d as f64,
        })
    }

    /// Number of design points M.
    pub fn len(&self) -> usize {
        self.gp.len()
    }

    /// True before any point is added.
    pub fn is_empty(&self) -> bool {
        self.gp.is_empty()
    }

    /// Add a point ε (no return needed) in O(M² + M d). Returns the jitter that was needed.
    pub fn push(&mut self, eps: &[f64]) -> Result<f64, GpError> {
        let app = self.gp.push_internal(eps)?;
        let n = 2 * self.d;
        let start = self.u.len();
        self.u.resize(start + n, 0.0);
        whitened_score(eps, &mut self.u[start..]);
        let q: f64 = self.u[start..].iter().map(|v| v * v).sum();
        let z = 1.0 + q;
        let dot: f64 = app.l.iter().zip(&self.lz).map(|(a, b)| a * b).sum();
        let row = (z - dot) / app.d;
        self.lz.push(row);
        self.variance -= row * row;
        let mut beta = self.lz.clone();
        backward_cols(self.gp.factor(), &mut beta);
        self.beta = beta;
        Ok(app.jitter)
    }

    /// The current variance z0 − z_Xᵀ C z_X.
    pub fn variance(&self) -> f64 {
        self.variance
    }

    fn after(&self, eps: &[f64], grad: Option<&mut [f64]>) -> f64 {
        let d = self.d;
        let n = 2 * d;
        let m = self.len();
        let mut ut = vec![0.0; n];
        whitened_score(eps, &mut ut);
        let q: f64 = ut.iter().map(|v| v * v).sum();
        // t = U ũ, k_X = (1 + t)².
        let mut one_t = vec![0.0; m];
        let mut kx = vec![0.0; m];
        for i in 0..m {
            let row = &self.u[i * n..(i + 1) * n];
            let t: f64 = row.iter().zip(&ut).map(|(a, b)| a * b).sum();
            one_t[i] = 1.0 + t;
            kx[i] = one_t[i] * one_t[i];
        }
        let c = 1.0 + q - self.beta.iter().zip(&kx).map(|(b, k)| b * k).sum::<f64>();
        let mut a = kx;
        forward_cols(self.gp.factor(), &mut a);
        let v = (1.0 + q) * (1.0 + q) + self.gp.noise_var() - a.iter().map(|x| x * x).sum::<f64>();
        if v <= 0.0 {
            if let Some(g) = grad {
                g.iter_mut().for_each(|x| *x = 0.0);
            }
            return self.variance;
        }
        let value = self.variance - c * c / v;
        let Some(grad) = grad else {
            return value;
        };
        // C k_X = L⁻ᵀ a.
        backward_cols(self.gp.factor(), &mut a);
        let ck = a;
        let cv = c / v;
        let c2v2 = cv * cv;
        let big_a = 4.0 * cv - 4.0 * c2v2 * (1.0 + q);
        // g_ũ = A ũ + Uᵀ w.
        let mut gu: Vec<f64> = ut.iter().map(|x| big_a * x).collect();
        for i in 0..m {
            let w = one_t[i] * (4.0 * c2v2 * ck[i] - 4.0 * cv * self.beta[i]);
            if w == 0.0 {
                continue;
            }
            let row = &self.u[i * n..(i + 1) * n];
            for (g, r) in gu.iter_mut().zip(row) {
                *g += w * r;
            }
        }
        let sqrt2 = std::f64::consts::SQRT_2;
        for j in 0..d {
            grad[j] = -(gu[j] + sqrt2 * eps[j] * gu[d + j]);
        }
        value
    }
}

impl VarianceObjective for WhitenedModel1 {
    fn dim(&self) -> usize {
        self.d
    }

    fn variance(&self) -> f64 {
        self.variance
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BpgModel1, GaussianMeasure, Quadrature};
    use rand::SeedableRng;

    fn generic(d: usize, noise: f64) -> BpgModel1<ParameterSpaceScore> {
        let score = ParameterSpaceScore::new(DVector::from_element(d, 1.0)).unwrap();
        Quadrature::new(QuadraticFisher::new(score, 1.0).unwrap(), noise).unwrap()
    }

    #[test]
    fn variance_and_gradient_equal_the_generic_quadrature() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for &(d, m) in &[(1usize, 3usize), (4, 12), (9, 30)] {
            let noise = 1e-2 * (1.0 + 2.0 * d as f64).powi(2);
            let measure = GaussianMeasure::standard(d).unwrap();
            let mut fast = WhitenedModel1::new(d, noise).unwrap();
            let mut slow = generic(d, noise);
            assert!((fast.variance() - VarianceObjective::variance(&slow)).abs() < 1e-12);
            for _ in 0..m {
                let x = measure.sample(&mut rng);
                fast.push(x.as_slice()).unwrap();
                slow.push(x.as_slice()).unwrap();
                let vs = VarianceObjective::variance(&slow);
                assert!(
                    (fast.variance() - vs).abs() < 1e-9 * vs.abs().max(1.0),
                    "d={d}: {} vs {vs}",
                    fast.variance()
                );
                for _ in 0..3 {
                    let c: Vec<f64> = measure.sample(&mut rng).iter().map(|v| 1.7 * v).collect();
                    let (mut gf, mut gs) = (vec![0.0; d], vec![0.0; d]);
                    let vf = fast.variance_after_grad(&c, &mut gf);
                    let vs = slow.variance_after_grad(&c, &mut gs);
                    assert!((vf - vs).abs() < 1e-9 * vs.abs().max(1.0), "{vf} vs {vs}");
                    assert_eq!(fast.variance_after(&c), vf);
                    let scale = gs.iter().map(|g| g.abs()).fold(1e-12, f64::max);
                    for (a, b) in gf.iter().zip(&gs) {
                        assert!((a - b).abs() < 1e-7 * scale, "d={d}: {gf:?} vs {gs:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let d = 5;
        let measure = GaussianMeasure::standard(d).unwrap();
        let mut fast = WhitenedModel1::new(d, 0.5).unwrap();
        for _ in 0..8 {
            fast.push(measure.sample(&mut rng).as_slice()).unwrap();
        }
        let x: Vec<f64> = measure.sample(&mut rng).iter().copied().collect();
        let mut g = vec![0.0; d];
        fast.variance_after_grad(&x, &mut g);
        let fds = crate::testutil::central_differences(&x, 1e-6, |x| fast.variance_after(x));
        for (j, fd) in fds.into_iter().enumerate() {
            assert!(
                (fd - g[j]).abs() < 1e-5 * (1.0 + fd.abs()),
                "{j}: {fd} vs {}",
                g[j]
            );
        }
    }
}
