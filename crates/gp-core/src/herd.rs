//! Start states chosen one batch at a time by Bayesian quadrature over the start distribution
//! (kernel herding).
//!
//! A run whose batches each share one start state estimates, at every update, the gradient of
//! one start's return. Over the updates that the policy's mean averages, the task's gradient
//! is the integral of those gradients over the start distribution p(s), and the starts the run
//! drew are the nodes of that integral. [`StartHerd`] chooses each new node among candidates
//! drawn from p: the one after which the Bayesian-quadrature variance of ∫ f(s) p(s) ds, under
//! a GP prior f ~ GP(0, k) with the squared-exponential [`StartKernel`], is smallest, given the
//! last `window − 1` nodes. With a design S (Gram matrix K, kernel means z_S, z0 = ∫∫ k p p,
//! C = (K + σ² I)⁻¹):
//!
//! - V(S) = z0 − z_Sᵀ C z_S;
//! - adding s with k_s = k(S, s), m(s) = ∫ k(s, s') p(s') ds' lowers it by
//!   (m(s) − k_sᵀ C z_S)² / (1 + σ² − k_sᵀ C k_s).
//!
//! The variance needs no returns, so the whole sequence follows from the candidates alone. The
//! chosen nodes fill the start distribution's gaps in every window: consecutive batches then
//! cover the starts more evenly than independent draws, which is what cancels the error that
//! the start of one batch leaves in its gradient.

use std::collections::VecDeque;

use nalgebra::{DMatrix, DVector};

use crate::error::check_vector;
use crate::start::{StartKernel, StartMeasure};
use crate::GpError;

/// The GP noise of the start integral, relative to the kernel's unit amplitude: a nugget that
/// keeps the Gram matrix positive definite when a candidate repeats a node.
pub const HERD_NOISE: f64 = 1e-6;

/// A sequence of start states chosen by the quadrature variance of the start integral over the
/// last `window` nodes (the new one included).
#[derive(Debug, Clone)]
pub struct StartHerd {
    kernel: StartKernel,
    measure: StartMeasure,
    window: usize,
    /// z0 = ∫∫ k p p.
    z0: f64,
    /// The last `window − 1` nodes, oldest first.
    nodes: VecDeque<Vec<f64>>,
}

impl StartHerd {
    /// A herd with no nodes yet; `window` ≥ 1 nodes enter each choice (the new one included).
    pub fn new(kernel: StartKernel, measure: StartMeasure, window: usize) -> Result<Self, GpError> {
        if window == 0 {
            return Err(GpError::InvalidParameter {
                name: "herd window",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        let z0 = kernel.double_mean(&measure);
        Ok(StartHerd {
            kernel,
            measure,
            window,
            z0,
            nodes: VecDeque::with_capacity(window),
        })
    }

    /// The nodes that the next choice conditions on, oldest first.
    pub fn nodes(&self) -> impl Iterator<Item = &[f64]> {
        self.nodes.iter().map(Vec::as_slice)
    }

    /// V(S) = z0 − z_Sᵀ C z_S, the posterior variance of ∫ f p given the design `points`.
    pub fn variance_of(&self, points: &[&[f64]]) -> Result<f64, GpError> {
        let n = points.len();
        if n == 0 {
            return Ok(self.z0);
        }
        let z =
            DVector::from_iterator(n, points.iter().map(|p| self.kernel.mean(&self.measure, p)));
        let chol = self.gram(points)?;
        Ok(self.z0 - z.dot(&chol.solve(&z)))
    }

    /// The index of the candidate after which the variance over the window is smallest (the
    /// first of equals), and that candidate becomes the newest node.
    pub fn choose(&mut self, candidates: &[Vec<f64>]) -> Result<usize, GpError> {
        if candidates.is_empty() {
            return Err(GpError::DimensionMismatch {
                what: "herd candidates",
                expected: 1,
                got: 0,
            });
        }
        let dim = self.measure.dim();
        for c in candidates {
            check_vector("herd candidate", c, dim)?;
        }
        let nodes: Vec<&[f64]> = self.nodes().collect();
        let z = DVector::from_iterator(
            nodes.len(),
            nodes.iter().map(|p| self.kernel.mean(&self.measure, p)),
        );
        let chol = self.gram(&nodes)?;
        let cz = chol.solve(&z);
        let mut best = (0, f64::NEG_INFINITY);
        for (i, c) in candidates.iter().enumerate() {
            let k =
                DVector::from_iterator(nodes.len(), nodes.iter().map(|p| self.kernel.value(c, p)));
            let ck = chol.solve(&k);
            let gain = (self.kernel.mean(&self.measure, c) - k.dot(&cz)).powi(2)
                / (1.0 + HERD_NOISE - k.dot(&ck)).max(HERD_NOISE);
            if gain > best.1 {
                best = (i, gain);
            }
        }
        if self.window > 1 {
            if self.nodes.len() == self.window - 1 {
                self.nodes.pop_front();
            }
            self.nodes.push_back(candidates[best.0].clone());
        }
        Ok(best.0)
    }

    /// The Cholesky factor of K + σ² I over `points` (an empty factor for no points).
    fn gram(&self, points: &[&[f64]]) -> Result<nalgebra::Cholesky<f64, nalgebra::Dyn>, GpError> {
        let n = points.len();
        let k = DMatrix::from_fn(n, n, |i, j| {
            self.kernel.value(points[i], points[j]) + if i == j { HERD_NOISE } else { 0.0 }
        });
        nalgebra::Cholesky::new(k).ok_or(GpError::NotPositiveDefinite {
            points: n,
            jitter: HERD_NOISE,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A test function and its integral over the square.
    type Integrand = fn(&[f64]) -> f64;

    fn square() -> StartMeasure {
        StartMeasure::uniform_box(vec![-1.0, -1.0], vec![1.0, 1.0]).unwrap()
    }

    fn draws(rng: &mut ChaCha8Rng, n: usize) -> Vec<Vec<f64>> {
        (0..n)
            .map(|_| vec![rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)])
            .collect()
    }

    #[test]
    fn the_first_node_is_the_candidate_nearest_the_middle() {
        let kernel = StartKernel::new(0.5).unwrap();
        let mut herd = StartHerd::new(kernel, square(), 8).unwrap();
        let c = vec![vec![0.9, -0.8], vec![0.1, 0.2], vec![-0.6, 0.0]];
        assert_eq!(herd.choose(&c).unwrap(), 1);
        // The next fills the square away from it: of two candidates, the far one.
        let c = vec![vec![0.15, 0.25], vec![-0.6, -0.5]];
        assert_eq!(herd.choose(&c).unwrap(), 1);
        assert_eq!(herd.nodes().count(), 2);
    }

    #[test]
    fn the_variance_falls_as_the_design_grows_and_matches_the_gain_formula() {
        let kernel = StartKernel::new(0.4).unwrap();
        let herd = StartHerd::new(kernel, square(), 4).unwrap();
        let a = [0.3, -0.2];
        let b = [-0.5, 0.6];
        let v0 = herd.variance_of(&[]).unwrap();
        let v1 = herd.variance_of(&[&a]).unwrap();
        let v2 = herd.variance_of(&[&a, &b]).unwrap();
        assert!(v0 > v1 && v1 > v2 && v2 > 0.0, "{v0} {v1} {v2}");
        // The gain of adding b to {a}, as choose computes it.
        let (ma, mb) = (kernel.mean(&square(), &a), kernel.mean(&square(), &b));
        let kab = kernel.value(&a, &b);
        let caa = 1.0 / (1.0 + HERD_NOISE);
        let gain = (mb - kab * caa * ma).powi(2) / (1.0 + HERD_NOISE - kab * caa * kab);
        assert!((v1 - v2 - gain).abs() < 1e-12, "{} {gain}", v1 - v2);
    }

    #[test]
    fn herded_nodes_integrate_smooth_functions_better_than_independent_draws() {
        // Over windows of 16 nodes, each chosen among 32 draws, the nodes' average of smooth
        // functions is closer to the integral over the square than 16 independent draws.
        let kernel = StartKernel::new(0.5).unwrap();
        let fs: [(Integrand, f64); 3] = [
            (|s| s[0], 0.0),
            (|s| s[0] * s[0] + s[1], 1.0 / 3.0),
            (|s| (2.0 * s[0]).cos() * (s[1] + 1.0), 0.5 * 2f64.sin()),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut herd = StartHerd::new(kernel, square(), 16).unwrap();
        let (mut herded, mut plain) = (vec![0.0; 3], vec![0.0; 3]);
        let mut window: VecDeque<Vec<f64>> = VecDeque::new();
        let trials = 200;
        for t in 0..trials + 16 {
            let c = draws(&mut rng, 32);
            let i = herd.choose(&c).unwrap();
            window.push_back(c[i].clone());
            if window.len() > 16 {
                window.pop_front();
            }
            if t < 16 {
                continue;
            }
            let iid = draws(&mut rng, 16);
            for (k, (f, truth)) in fs.iter().enumerate() {
                let avg = |p: &mut dyn Iterator<Item = &Vec<f64>>| {
                    p.map(|s| f(s)).sum::<f64>() / 16.0 - truth
                };
                herded[k] += avg(&mut window.iter()).powi(2);
                plain[k] += avg(&mut iid.iter()).powi(2);
            }
        }
        for k in 0..3 {
            assert!(
                herded[k] < 0.5 * plain[k],
                "function {k}: herded {} against independent {}",
                herded[k] / trials as f64,
                plain[k] / trials as f64
            );
        }
    }

    #[test]
    fn bad_candidates_are_errors() {
        let kernel = StartKernel::new(0.5).unwrap();
        let mut herd = StartHerd::new(kernel, square(), 4).unwrap();
        assert!(herd.choose(&[]).is_err());
        assert!(herd.choose(&[vec![0.0]]).is_err());
        assert!(herd.choose(&[vec![0.0, f64::NAN]]).is_err());
        assert!(StartHerd::new(kernel, square(), 0).is_err());
    }
}
