//! The active sampler (seed Algorithm 1): steepest descent on the variance V(x) that the
//! integral would have after adding a candidate x.
//!
//! Descent runs in standardised coordinates ξ = (x − μ)/σ of the measure, projected onto the
//! trust region |ξ_j| ≤ r (default r = 3): with polynomial (Fisher) kernels V(x) can keep falling
//! far from the policy, and a robot must not be sent there. Steps are along −∇_ξV/|∇_ξV| with a
//! backtracking (Armijo) step length that doubles after a success and halves after a failure,
//! so no learning rate has to be tuned. Several starts are drawn from the measure (injected RNG);
//! the best end point wins.
//!
//! For high-dimensional candidates (d ≳ 50) two options make a pick far cheaper for the same
//! objective and trust region: an L-BFGS direction ([`SamplerConfig::memory`]), which converges
//! in tens of evaluations where the normalised steps crawl, and a relative stopping tolerance
//! ([`SamplerConfig::tolerance`]). With 2 starts, memory 8 and tolerance 1e-3 the picks reach
//! within 1 % of the variance reduction of the default 8 starts × 50 steps (tests/fast_pick.rs).

use nalgebra::DVector;
use rand::Rng;

use crate::error::check_len;
use crate::{GaussianMeasure, GpError};

/// Something whose variance after adding a candidate can be evaluated and differentiated.
pub trait VarianceObjective {
    /// Dimension of the candidate.
    fn dim(&self) -> usize;
    /// The current variance (no candidate).
    fn variance(&self) -> f64;
    /// V(x): the variance after adding `x` with the model's observation noise.
    fn variance_after(&self, x: &[f64]) -> f64;
    /// V(x), with ∇_x V written into `grad`.
    fn variance_after_grad(&self, x: &[f64], grad: &mut [f64]) -> f64;
    /// Add `x` to the design (no target needed: the variance does not depend on it).
    fn add_point(&mut self, x: &[f64]) -> Result<(), GpError>;
}

/// Sampler settings; [`SamplerConfig::build`] validates them once.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SamplerConfig {
    /// Number of starts drawn from the measure (default 6).
    pub starts: usize,
    /// Maximum descent iterations per start (default 60).
    pub max_iterations: usize,
    /// Trust-region radius r in standard deviations: |x_j − μ_j| ≤ r σ_j (default 3).
    pub trust_radius: f64,
    /// First step length in standardised units (default 0.5).
    pub initial_step: f64,
    /// Stop a start once the step length falls below this (standardised units, default 1e-6).
    pub min_step: f64,
    /// Armijo sufficient-decrease constant (default 1e-4).
    pub armijo: f64,
    /// Stop a start once an accepted step gains less than this fraction of the variance
    /// reduction reached so far, (V₀ − V_before_step) < tol · (V₀ − V_after_step) with V₀ the
    /// variance without the candidate (default 0: run until `min_step` or `max_iterations`).
    #[serde(default)]
    pub tolerance: f64,
    /// Curvature pairs of the limited-memory BFGS direction (0, the default: normalised
    /// steepest descent with a doubling/halving step, as the seed's Algorithm 1). With m > 0
    /// each step goes along −H∇V (two-loop recursion over the last m pairs, coordinates on the
    /// boundary that the direction pushes outward held fixed), projected onto the trust region
    /// with Armijo backtracking from the full quasi-Newton step; the objective and the trust
    /// region are the same, only the descent converges in fewer evaluations.
    #[serde(default)]
    pub memory: usize,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            starts: 6,
            max_iterations: 60,
            trust_radius: 3.0,
            initial_step: 0.5,
            min_step: 1e-6,
            armijo: 1e-4,
            tolerance: 0.0,
            memory: 0,
        }
    }
}

impl SamplerConfig {
    /// Validate and build the sampler.
    pub fn build(self) -> Result<ActiveSampler, GpError> {
        if self.starts == 0 {
            return Err(GpError::InvalidParameter {
                name: "starts",
                value: 0.0,
                reason: "at least one start is needed",
            });
        }
        for (name, v) in [
            ("trust_radius", self.trust_radius),
            ("initial_step", self.initial_step),
            ("min_step", self.min_step),
        ] {
            crate::kernel::check_positive(name, v)?;
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(GpError::InvalidParameter {
                name: "tolerance",
                value: self.tolerance,
                reason: "must be finite and >= 0",
            });
        }
        if !(self.armijo > 0.0 && self.armijo < 1.0) {
            return Err(GpError::InvalidParameter {
                name: "armijo",
                value: self.armijo,
                reason: "must lie in (0, 1)",
            });
        }
        Ok(ActiveSampler { cfg: self })
    }
}

/// One chosen point.
#[derive(Debug, Clone, PartialEq)]
pub struct Pick {
    /// The candidate x.
    pub x: DVector<f64>,
    /// Its predicted variance V(x) after adding it.
    pub variance: f64,
    /// Variance before adding it.
    pub variance_before: f64,
    /// Gradient evaluations spent (all starts).
    pub evaluations: usize,
}

/// A validated active sampler.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveSampler {
    cfg: SamplerConfig,
}

impl ActiveSampler {
    /// The settings.
    pub fn config(&self) -> &SamplerConfig {
        &self.cfg
    }

    /// Choose the next point by multi-start projected steepest descent on V(x).
    pub fn pick<T, R>(
        &self,
        obj: &T,
        measure: &GaussianMeasure,
        rng: &mut R,
    ) -> Result<Pick, GpError>
    where
        T: VarianceObjective + ?Sized,
        R: Rng + ?Sized,
    {
        let d = obj.dim();
        check_len("sampler measure", d, measure.dim())?;
        let r = self.cfg.trust_radius;
        let mu = measure.mean();
        let sd = measure.std();
        let to_x = |xi: &[f64], x: &mut [f64]| {
            for j in 0..d {
                x[j] = mu[j] + sd[j] * xi[j];
            }
        };
        let mut best: Option<(Vec<f64>, f64)> = None;
        let mut evals = 0usize;
        let mut x = vec![0.0; d];
        let mut gx = vec![0.0; d];
        let mut trial_xi = vec![0.0; d];
        let mut g_new = vec![0.0; d];
        let v0 = obj.variance();
        for _ in 0..self.cfg.starts {
            let mut xi: Vec<f64> = measure
                .sample(rng)
                .iter()
                .enumerate()
                .map(|(j, v)| ((v - mu[j]) / sd[j]).clamp(-r, r))
                .collect();
            to_x(&xi, &mut x);
            let mut f = obj.variance_after_grad(&x, &mut gx);
            evals += 1;
            if self.cfg.memory > 0 {
                let (f_end, n) = self.quasi_newton(obj, measure, &mut xi, f, &gx, v0);
                evals += n;
                if best.as_ref().is_none_or(|(_, bf)| f_end < *bf) {
                    best = Some((xi.clone(), f_end));
                }
                continue;
            }
            let mut step = self.cfg.initial_step;
            for _ in 0..self.cfg.max_iterations {
                // Gradient in ξ: σ ⊙ ∇_x V.
                let g: Vec<f64> = (0..d).map(|j| sd[j] * gx[j]).collect();
                let gn = g.iter().map(|v| v * v).sum::<f64>().sqrt();
                if !(gn.is_finite() && gn > 0.0) {
                    break;
                }
                let mut accepted = false;
                let mut gain = 0.0;
                while step >= self.cfg.min_step {
                    for j in 0..d {
                        trial_xi[j] = (xi[j] - step * g[j] / gn).clamp(-r, r);
                    }
                    let decrease: f64 = (0..d).map(|j| g[j] * (xi[j] - trial_xi[j])).sum();
                    if decrease <= 0.0 {
                        // Projected step does not move (stuck on the boundary).
                        step = 0.0;
                        break;
                    }
                    to_x(&trial_xi, &mut x);
                    let f_new = obj.variance_after_grad(&x, &mut g_new);
                    evals += 1;
                    if f_new.is_finite() && f_new <= f - self.cfg.armijo * decrease {
                        gain = f - f_new;
                        xi.copy_from_slice(&trial_xi);
                        f = f_new;
                        std::mem::swap(&mut gx, &mut g_new);
                        accepted = true;
                        step = (step * 2.0).min(2.0 * r);
                        break;
                    }
                    step *= 0.5;
                }
                if !accepted || gain < self.cfg.tolerance * (v0 - f) {
                    break;
                }
            }
            if best.as_ref().is_none_or(|(_, bf)| f < *bf) {
                best = Some((xi.clone(), f));
            }
        }
        let (xi, f) = best.expect("starts >= 1 is validated at build");
        to_x(&xi, &mut x);
        if !f.is_finite() {
            return Err(GpError::NonFinite {
                what: "variance after candidate",
            });
        }
        Ok(Pick {
            x: DVector::from_column_slice(&x),
            variance: f,
            variance_before: obj.variance(),
            evaluations: evals,
        })
    }

    /// One start of the limited-memory quasi-Newton descent from `xi` (standardised, inside the
    /// box) with V = `f` and ∇_x V = `gx` there; leaves the end point in `xi` and returns its V
    /// and the evaluations spent.
    fn quasi_newton<T: VarianceObjective + ?Sized>(
        &self,
        obj: &T,
        measure: &GaussianMeasure,
        xi: &mut [f64],
        mut f: f64,
        gx: &[f64],
        v0: f64,
    ) -> (f64, usize) {
        let d = xi.len();
        let r = self.cfg.trust_radius;
        let mu = measure.mean();
        let sd = measure.std();
        let mem = self.cfg.memory;
        let mut evals = 0usize;
        let mut g: Vec<f64> = (0..d).map(|j| sd[j] * gx[j]).collect();
        let mut pairs: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> =
            std::collections::VecDeque::with_capacity(mem);
        let mut p = vec![0.0; d];
        let mut trial = vec![0.0; d];
        let mut x = vec![0.0; d];
        let mut gx_new = vec![0.0; d];
        let mut alpha = vec![0.0; mem];
        for _ in 0..self.cfg.max_iterations {
            // p = −H g by the two-loop recursion, H0 = γ I with γ = sᵀy/yᵀy of the last pair.
            p.iter_mut().zip(&g).for_each(|(pj, gj)| *pj = -gj);
            for (k, (sv, yv, rho)) in pairs.iter().enumerate().rev() {
                let a = rho * dot(sv, &p);
                alpha[k] = a;
                p.iter_mut().zip(yv).for_each(|(pj, yj)| *pj -= a * yj);
            }
            let gamma = match pairs.back() {
                Some((sv, yv, _)) => dot(sv, yv) / dot(yv, yv),
                None => {
                    let gn = dot(&g, &g).sqrt();
                    if !(gn.is_finite() && gn > 0.0) {
                        break;
                    }
                    self.cfg.initial_step / gn
                }
            };
            p.iter_mut().for_each(|pj| *pj *= gamma);
            for (k, (sv, yv, rho)) in pairs.iter().enumerate() {
                let b = rho * dot(yv, &p);
                p.iter_mut()
                    .zip(sv)
                    .for_each(|(pj, sj)| *pj += (alpha[k] - b) * sj);
            }
            // Hold the coordinates on the boundary that p pushes outward.
            for j in 0..d {
                if (xi[j] >= r && p[j] > 0.0) || (xi[j] <= -r && p[j] < 0.0) {
                    p[j] = 0.0;
                }
            }
            let slope = dot(&g, &p);
            if slope.is_nan() || slope >= 0.0 {
                if pairs.is_empty() {
                    break;
                }
                // Not a descent direction: forget the curvature and restart from −g.
                pairs.clear();
                continue;
            }
            let mut t = 1.0;
            let pn = dot(&p, &p).sqrt();
            let mut accepted = None;
            while t * pn >= self.cfg.min_step {
                for j in 0..d {
                    trial[j] = (xi[j] + t * p[j]).clamp(-r, r);
                }
                let decrease: f64 = (0..d).map(|j| g[j] * (xi[j] - trial[j])).sum();
                if decrease <= 0.0 {
                    break;
                }
                for j in 0..d {
                    x[j] = mu[j] + sd[j] * trial[j];
                }
                let f_new = obj.variance_after_grad(&x, &mut gx_new);
                evals += 1;
                if f_new.is_finite() && f_new <= f - self.cfg.armijo * decrease {
                    accepted = Some(f_new);
                    break;
                }
                t *= 0.5;
            }
            let Some(f_new) = accepted else {
                break;
            };
            let sv: Vec<f64> = (0..d).map(|j| trial[j] - xi[j]).collect();
            let g_new: Vec<f64> = (0..d).map(|j| sd[j] * gx_new[j]).collect();
            let yv: Vec<f64> = (0..d).map(|j| g_new[j] - g[j]).collect();
            let sy = dot(&sv, &yv);
            if sy > 1e-12 * dot(&sv, &sv).sqrt() * dot(&yv, &yv).sqrt() {
                if pairs.len() == mem {
                    pairs.pop_front();
                }
                pairs.push_back((sv, yv, 1.0 / sy));
            }
            let gain = f - f_new;
            xi.copy_from_slice(&trial);
            f = f_new;
            g = g_new;
            if gain < self.cfg.tolerance * (v0 - f) {
                break;
            }
        }
        (f, evals)
    }

    /// Build a design of `m` points by repeated picks, adding each chosen point to `obj`.
    pub fn design<T, R>(
        &self,
        obj: &mut T,
        measure: &GaussianMeasure,
        m: usize,
        rng: &mut R,
    ) -> Result<Vec<Pick>, GpError>
    where
        T: VarianceObjective + ?Sized,
        R: Rng + ?Sized,
    {
        let mut picks = Vec::with_capacity(m);
        for _ in 0..m {
            let p = self.pick(obj, measure, rng)?;
            obj.add_point(p.x.as_slice())?;
            picks.push(p);
        }
        Ok(picks)
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
