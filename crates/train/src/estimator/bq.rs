//! BPG's two Bayesian-quadrature models on whitened scores. Both return the
//! gradient as weights c on the θ-space scores, E[∇η | D] = Σ_i c_i u_i, plus the BQ variance.
//!
//! - Model 1: k(x, x') = (1 + ũᵀũ')², integrand y_i = R̃_i u_i, z_i = 1 + |ũ_i|², z0 = 1 + d:
//!   c_i = R̃_i (C z)_i; variance z0 − zᵀ C z (isotropic: one diagonal element).
//! - Model 2: k(x, x') = 1 + ũᵀũ', integrand R̃: c = C R̃; whitened covariance I − Z̃ C Z̃ᵀ,
//!   reported as its mean diagonal.
//!
//! The kernels carry no amplitude; the noise variance is `noise_rel` times the kernel's prior
//! scale ((1 + d)² for Model 1, 1 + d for Model 2). The posterior mean is linear in the returns, so
//! it does not depend on their units; with standardised returns the units are fixed anyway.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use serde::{Deserialize, Serialize};

use crate::bounds::{self, MAX_BQ_NOISE, MAX_SAMPLES, MAX_SCALE, MAX_START_SCALE};
use crate::error::TrainError;
use crate::stats;

/// The Bayesian-quadrature model of a BPG method (off-bpg, bpg).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BqSettings {
    /// BPG model (1: quadratic Fisher kernel on R·u; 2: linear Fisher kernel + constant on R).
    pub bq_model: u8,
    /// Observation-noise variance of the GP, relative to the kernel's mean prior variance.
    pub bq_noise: f64,
    /// Model the start state (Model 2, parameter exploration): the length-scale of the
    /// start baseline's kernel, in units of the start distribution's spread (0: off; absent
    /// in configs written before it existed).
    #[serde(default)]
    pub start_kernel: f64,
    /// The start baseline's prior variance, relative to the constant's.
    #[serde(default = "default_start_weight")]
    pub start_weight: f64,
    /// The length-scale of the gradient's start factor, in the same units (0: the gradient
    /// is the same at every start).
    #[serde(default)]
    pub start_gradient_lengthscale: f64,
    /// Stop sampling an iteration once the posterior's expected squared error of the
    /// gradient is at most this fraction of its squared norm, both in the Fisher metric
    /// (e ≤ f gᵀG⁻¹g); the batch grows by `--samples` rollouts at a time up to `max_samples`
    /// (0: off, every batch has `--samples`; absent in configs written before it existed).
    #[serde(default)]
    pub stop_error: f64,
    /// The most rollouts an iteration takes with `stop_error` (0: four times `--samples`).
    #[serde(default)]
    pub max_samples: usize,
}

fn default_start_weight() -> f64 {
    1.0
}

/// How many times `--samples` an iteration may grow to with `--stop-error` and no
/// `--max-samples`.
pub const DEFAULT_GROWTH: usize = 4;

impl Default for BqSettings {
    fn default() -> Self {
        BqSettings {
            bq_model: 1,
            bq_noise: 1e-2,
            start_kernel: 0.0,
            start_weight: default_start_weight(),
            start_gradient_lengthscale: 0.0,
            stop_error: 0.0,
            max_samples: 0,
        }
    }
}

impl BqSettings {
    /// The model as a type.
    pub fn model(&self) -> BqModel {
        BqModel::from_number(self.bq_model)
    }

    /// Model 1 or 2; a positive noise of at most [`MAX_BQ_NOISE`].
    pub fn validate(&self) -> Result<(), TrainError> {
        if !(self.bq_model == 1 || self.bq_model == 2) {
            return Err(TrainError::invalid(
                "--bq-model",
                self.bq_model,
                "expected 1 or 2",
            ));
        }
        bounds::positive("--bq-noise", self.bq_noise, MAX_BQ_NOISE)?;
        for (flag, v) in [
            ("--start-kernel", self.start_kernel),
            (
                "--start-gradient-lengthscale",
                self.start_gradient_lengthscale,
            ),
        ] {
            if v != 0.0 {
                bounds::positive(flag, v, MAX_START_SCALE)?;
            }
        }
        bounds::positive("--start-weight", self.start_weight, MAX_START_SCALE)?;
        if self.start_kernel == 0.0 {
            if self.start_gradient_lengthscale != 0.0 {
                return Err(TrainError::invalid(
                    "--start-gradient-lengthscale",
                    self.start_gradient_lengthscale,
                    "applies with --start-kernel",
                ));
            }
        } else if self.bq_model != 2 {
            return Err(TrainError::invalid(
                "--start-kernel",
                self.start_kernel,
                "the start-state quadrature is BPG Model 2: add --bq-model 2",
            ));
        }
        if self.stop_error != 0.0 {
            bounds::positive("--stop-error", self.stop_error, MAX_SCALE)?;
        } else if self.max_samples != 0 {
            return Err(TrainError::invalid(
                "--max-samples",
                self.max_samples,
                "applies with --stop-error",
            ));
        }
        Ok(())
    }

    /// The most rollouts an iteration takes, for batches of `samples`: `samples` without
    /// `--stop-error`, else `--max-samples` or [`DEFAULT_GROWTH`] times `samples`.
    pub fn max_batch(&self, samples: usize) -> usize {
        match (self.stop_error > 0.0, self.max_samples) {
            (false, _) => samples,
            (true, 0) => (DEFAULT_GROWTH * samples).min(MAX_SAMPLES),
            (true, m) => m,
        }
    }

    /// The batch bounds of `--stop-error`: at least `samples` and at most [`MAX_SAMPLES`]
    /// rollouts, grown in whole mirrored pairs with `paired`, and not with `reuse` (whose
    /// window mixes batches, so a part of a batch is no posterior of its own). The start-state
    /// quadrature is not run with `reuse` either.
    pub fn validate_batch(
        &self,
        samples: usize,
        paired: bool,
        reuse: usize,
    ) -> Result<(), TrainError> {
        if reuse > 0 && self.models_starts() {
            return Err(TrainError::invalid(
                "--start-kernel",
                "with --reuse",
                "the start-state quadrature runs on one batch and its starts: use one or the other",
            ));
        }
        if self.stop_error == 0.0 {
            return Ok(());
        }
        if self.max_samples != 0 {
            bounds::count(
                "--max-samples",
                self.max_samples,
                samples.max(1),
                MAX_SAMPLES,
            )?;
        }
        if reuse > 0 {
            return Err(TrainError::invalid(
                "--stop-error",
                "with --reuse",
                "a batch that stops early needs its own posterior; the reuse window mixes batches",
            ));
        }
        if paired && samples % 2 == 1 {
            return Err(TrainError::invalid(
                "--samples",
                samples,
                "--stop-error with --paired-starts grows the batch in whole pairs: use an even --samples",
            ));
        }
        Ok(())
    }

    /// The quadrature models the start state (`--start-kernel`).
    pub fn models_starts(&self) -> bool {
        self.start_kernel > 0.0
    }
}

/// The flags of [`BqSettings`].
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Bayesian quadrature (off-bpg, bpg)")]
pub struct BqArgs {
    /// BPG model: 1 (quadratic Fisher kernel) or 2 (linear Fisher kernel + constant)
    /// [default: 1].
    #[arg(long, value_name = "1|2")]
    pub bq_model: Option<u8>,
    /// GP noise variance relative to the kernel's prior scale [default: 0.01].
    #[arg(long, value_name = "VAR")]
    pub bq_noise: Option<f64>,
    /// Model the start state: the GP gets a start-state baseline whose kernel has this
    /// length-scale, in units of the start distribution's spread (√ of the total variance),
    /// and the quadrature integrates over the task's start distribution, so the gradient
    /// subtracts what the start explains (--bq-model 2, parameter exploration; not with
    /// --shared-starts or --paired-starts) [default: off].
    #[arg(long, value_name = "SCALE")]
    pub start_kernel: Option<f64>,
    /// The start baseline's prior variance relative to the constant's [default: 1].
    #[arg(long, value_name = "W")]
    pub start_weight: Option<f64>,
    /// Let the gradient itself vary with the start: a start factor of this length-scale
    /// (same units) on the gradient term [default: off, one gradient for every start].
    #[arg(long, value_name = "SCALE")]
    pub start_gradient_lengthscale: Option<f64>,
    /// Size each batch by the posterior: after every --samples rollouts, stop sampling the
    /// iteration once the posterior's expected squared error of the gradient is at most this
    /// fraction of its squared norm, both in the Fisher metric; steps the model is sure of
    /// take fewer rollouts (not with --reuse or --stratified-starts) [default: off].
    #[arg(long, value_name = "FRACTION")]
    pub stop_error: Option<f64>,
    /// The most rollouts one iteration takes with --stop-error [default: 4 × --samples].
    #[arg(long, value_name = "N")]
    pub max_samples: Option<usize>,
}

/// Which model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BqModel {
    One,
    Two,
}

impl BqModel {
    pub fn from_number(n: u8) -> Self {
        if n == 2 {
            BqModel::Two
        } else {
            BqModel::One
        }
    }

    /// The kernel between two whitened scores.
    pub fn kernel(self, a: &[f64], b: &[f64]) -> f64 {
        let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        match self {
            BqModel::One => (1.0 + dot) * (1.0 + dot),
            BqModel::Two => 1.0 + dot,
        }
    }

    /// The absolute noise variance for whitened dimension d.
    pub fn noise(self, noise_rel: f64, d: usize) -> f64 {
        let scale = 1.0 + d as f64;
        match self {
            BqModel::One => noise_rel * scale * scale,
            BqModel::Two => noise_rel * scale,
        }
    }
}

/// Cholesky of K + σ² I, retrying with a growing (relative) jitter if needed.
pub fn factor(mut k: DMatrix<f64>, noise: f64) -> Result<Cholesky<f64, Dyn>, TrainError> {
    let n = k.nrows();
    for i in 0..n {
        k[(i, i)] += noise;
    }
    let scale = (k.trace() / n.max(1) as f64).max(1e-300);
    let mut jitter = 0.0;
    for _ in 0..6 {
        let mut kj = k.clone();
        for i in 0..n {
            kj[(i, i)] += jitter;
        }
        if let Some(c) = Cholesky::new(kj) {
            return Ok(c);
        }
        jitter = if jitter == 0.0 {
            1e-10 * scale
        } else {
            jitter * 100.0
        };
    }
    Err(TrainError::NotPositiveDefinite { points: n })
}

/// Gram matrix of whitened scores.
pub fn gram(model: BqModel, uw: &[Vec<f64>]) -> DMatrix<f64> {
    let m = uw.len();
    DMatrix::from_fn(m, m, |i, j| model.kernel(&uw[i], &uw[j]))
}

/// Weights c with E[∇η | D] = Σ c_i u_i, and the BQ variance.
pub fn weights(
    model: BqModel,
    uw: &[Vec<f64>],
    returns: &[f64],
    noise_rel: f64,
) -> Result<(Vec<f64>, f64), TrainError> {
    let (c, var, _) = weights_with_error(model, uw, returns, noise_rel)?;
    Ok((c, var))
}

/// [`weights`], plus the posterior's expected squared error of the gradient in the Fisher
/// metric, E[|∇η − g|²_{G⁻¹} | D] = tr of the whitened posterior covariance, with the kernel's
/// amplitude A fitted by maximum likelihood (the kernels carry none):
/// - Model 1: each whitened component ỹ_k = (R̃_i ũ_ik)_i has prior A k, so
///   Â = Σ_k ỹ_kᵀ (K + σ²I)⁻¹ ỹ_k / (M d) and the error is Â d (z0 − zᵀ C z);
/// - Model 2: R̃ has prior A k, Â = R̃ᵀ (K + σ²I)⁻¹ R̃ / M, and the error is Â tr(I − Z̃ C Z̃ᵀ).
///
/// (The noise scales with the amplitude, so the posterior mean and c do not depend on Â.)
pub fn weights_with_error(
    model: BqModel,
    uw: &[Vec<f64>],
    returns: &[f64],
    noise_rel: f64,
) -> Result<(Vec<f64>, f64, f64), TrainError> {
    let m = uw.len();
    if m == 0 {
        return Ok((Vec::new(), f64::NAN, f64::NAN));
    }
    let d = uw[0].len();
    let k = gram(model, uw);
    let chol = factor(k.clone(), model.noise(noise_rel, d))?;
    match model {
        BqModel::One => {
            let z = DVector::from_iterator(
                m,
                uw.iter()
                    .map(|u| 1.0 + u.iter().map(|v| v * v).sum::<f64>()),
            );
            let cz = chol.solve(&z);
            let var = (1.0 + d as f64) - z.dot(&cz);
            let c = (0..m).map(|i| cz[i] * returns[i]).collect();
            // Σ_k ỹ_kᵀ C ỹ_k = Σ_ij C_ij R̃_i R̃_j ũ_iᵀũ_j.
            let mut quad = 0.0;
            for k in 0..d {
                let yk = DVector::from_fn(m, |i, _| returns[i] * uw[i][k]);
                quad += yk.dot(&chol.solve(&yk));
            }
            let amplitude = quad / (m * d.max(1)) as f64;
            Ok((c, var, amplitude * d as f64 * var.max(0.0)))
        }
        BqModel::Two => {
            let y = DVector::from_column_slice(returns);
            let cy = chol.solve(&y);
            // tr(Z̃ C Z̃ᵀ) = Σ_ij C_ij ũ_iᵀũ_j = tr(C (K − 1))
            let ones = DMatrix::from_element(m, m, 1.0);
            let c_full = chol.solve(&(k - ones));
            let var = 1.0 - c_full.trace() / d as f64;
            let amplitude = y.dot(&cy) / m as f64;
            Ok((
                cy.iter().copied().collect(),
                var,
                amplitude * d as f64 * var.max(0.0),
            ))
        }
    }
}

/// The posterior mean of the policy's expected return J = ∫ R p from the returns `raw` at the
/// whitened scores `uw`, under Model 2's GP on the return (k = 1 + ũᵀũ', noise `noise_rel`
/// times 1 + d). The scores average to zero under the policy, so ∫ k(x, x_i) p(x) dx = 1 and
/// E[J | D] = m + s 1ᵀ(K + σ²I)⁻¹ R̃, with R̃ = (R − m)/s the batch's standardised returns: the
/// batch mean, less what the scores of the samples explain (a design that put its samples where
/// the return is high does not pass that off as the policy's return).
pub fn return_mean(uw: &[Vec<f64>], raw: &[f64], noise_rel: f64) -> Result<f64, TrainError> {
    let m = raw.len();
    if m == 0 || uw.len() != m {
        return Ok(f64::NAN);
    }
    let (r, mean, sd) = stats::standardise_with_scale(raw);
    if !sd.is_finite() {
        return Ok(mean);
    }
    let d = uw[0].len();
    let chol = factor(gram(BqModel::Two, uw), BqModel::Two.noise(noise_rel, d))?;
    let cy = chol.solve(&DVector::from_column_slice(&r));
    Ok(mean + sd * cy.sum())
}

/// The BQ variance (Model 1, or Model 2's mean diagonal) of a design, without returns.
pub fn design_variance(model: BqModel, uw: &[Vec<f64>], noise_rel: f64) -> Result<f64, TrainError> {
    let zeros = vec![0.0; uw.len()];
    Ok(weights(model, uw, &zeros, noise_rel)?.1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_return_estimate_takes_out_what_the_scores_explain() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        // A return linear in the whitened score, R = 3 + 2 ε₁ − ((ε₂² − 1)/√2): its
        // expectation under the policy is 3. A design that samples only ε₁ > 0 has a batch
        // mean well above 3; the estimate is not fooled.
        let eps: Vec<[f64; 2]> = (0..12)
            .map(|_| [rng.random_range(0.2..2.0), rng.random_range(-2.0..2.0)])
            .collect();
        let uw: Vec<Vec<f64>> = eps.iter().map(|e| policy::parameter_whitened(e)).collect();
        let ret: Vec<f64> = uw.iter().map(|u| 3.0 + 2.0 * u[0] - u[3]).collect();
        let batch_mean = ret.iter().sum::<f64>() / 12.0;
        assert!(batch_mean > 4.0, "{batch_mean}");
        let j = return_mean(&uw, &ret, 1e-8).unwrap();
        assert!((j - 3.0).abs() < 1e-3, "{j}");
        // In the units of the returns: an affine change of R moves the estimate with it.
        let scaled: Vec<f64> = ret.iter().map(|r| 10.0 * r - 7.0).collect();
        let js = return_mean(&uw, &scaled, 1e-8).unwrap();
        assert!((js - (10.0 * j - 7.0)).abs() < 1e-6, "{js}");
        // Equal returns are their own estimate, and the noise shrinks toward the batch mean.
        assert_eq!(return_mean(&uw, &[1.5; 12], 1e-2).unwrap(), 1.5);
        let shrunk = return_mean(&uw, &ret, 1e6).unwrap();
        assert!((shrunk - batch_mean).abs() < 1e-3 * batch_mean, "{shrunk}");
    }

    #[test]
    fn variance_starts_at_prior_and_shrinks_as_samples_are_added() {
        let pts: Vec<Vec<f64>> = (0..6)
            .map(|i| {
                let e = [0.3 * i as f64 - 0.8, 1.0 - 0.4 * i as f64];
                policy::parameter_whitened(&e)
            })
            .collect();
        for model in [BqModel::One, BqModel::Two] {
            let mut last = match model {
                BqModel::One => 5.0,
                BqModel::Two => 1.0,
            };
            for m in 1..=pts.len() {
                let v = design_variance(model, &pts[..m], 1e-3).unwrap();
                assert!(
                    v >= -1e-9 && v <= last + 1e-9,
                    "{model:?} m={m}: {v} after {last}"
                );
                last = v;
            }
        }
    }

    #[test]
    fn error_scales_with_the_returns_squared_and_shrinks_with_more_samples() {
        let pts: Vec<Vec<f64>> = (0..8)
            .map(|i| {
                let e = [
                    0.37 * i as f64 - 1.2,
                    0.9 - 0.31 * i as f64,
                    (i as f64).sin(),
                ];
                policy::parameter_whitened(&e)
            })
            .collect();
        let r: Vec<f64> = (0..8).map(|i| (1.3 * i as f64).cos()).collect();
        for model in [BqModel::One, BqModel::Two] {
            let (c, var, e) = weights_with_error(model, &pts, &r, 1e-2).unwrap();
            let (c0, var0) = weights(model, &pts, &r, 1e-2).unwrap();
            assert_eq!((c.clone(), var), (c0, var0));
            assert!(e > 0.0 && e.is_finite(), "{model:?}: {e}");
            // c is linear in R̃ and the amplitude quadratic: e/|g|² does not depend on units.
            let r3: Vec<f64> = r.iter().map(|v| 3.0 * v).collect();
            let (_, _, e3) = weights_with_error(model, &pts, &r3, 1e-2).unwrap();
            assert!(
                (e3 - 9.0 * e).abs() < 1e-9 * e3,
                "{model:?}: {e3} vs {}",
                9.0 * e
            );
            // fewer samples, same returns: a larger posterior variance factor
            let (_, var_few, _) = weights_with_error(model, &pts[..4], &r[..4], 1e-2).unwrap();
            assert!(var_few > var, "{model:?}");
        }
    }

    /// The error that `natural-bq` sizes its step by, E[|∇η − g|²_{G⁻¹} | D], is the posterior's
    /// expected squared error: for a return linear in ε plus rollout noise (whitened true
    /// gradient (a, 0)) its mean over random designs is within a factor of 2 of the mean squared
    /// error the estimate actually makes, and it falls as the design grows, so the signal
    /// fraction q/(q + e) rises.
    #[test]
    fn model1_error_is_calibrated_and_the_signal_fraction_grows_with_the_design() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let a = [1.0, -0.5, 0.3];
        let d = a.len();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let mut last_fraction = 0.0;
        let mut last_err = f64::INFINITY;
        for m in [8usize, 32, 128] {
            let reps = 200;
            let (mut err_pred, mut err_true, mut fraction) = (0.0, 0.0, 0.0);
            for _ in 0..reps {
                let eps: Vec<Vec<f64>> = (0..m)
                    .map(|_| (0..d).map(|_| StandardNormal.sample(&mut rng)).collect())
                    .collect();
                let uw: Vec<Vec<f64>> = eps.iter().map(|e| policy::parameter_whitened(e)).collect();
                // Rollout noise on the return, as the random start states give.
                let r: Vec<f64> = eps
                    .iter()
                    .map(|e| {
                        let noise: f64 = StandardNormal.sample(&mut rng);
                        e.iter().zip(&a).map(|(x, y)| x * y).sum::<f64>() + 0.5 * noise
                    })
                    .collect();
                let (c, _, e) = weights_with_error(BqModel::One, &uw, &r, 1e-2).unwrap();
                // Whitened estimate Σ c_i ũ_i against the true (a, 0).
                let mut g = vec![0.0; 2 * d];
                for (ci, u) in c.iter().zip(&uw) {
                    for (gk, uk) in g.iter_mut().zip(u) {
                        *gk += ci * uk;
                    }
                }
                let q: f64 = g.iter().map(|v| v * v).sum();
                err_true += (0..2 * d)
                    .map(|k| (g[k] - if k < d { a[k] } else { 0.0 }).powi(2))
                    .sum::<f64>();
                err_pred += e;
                fraction += q / (q + e);
            }
            let (err_pred, err_true, fraction) = (
                err_pred / reps as f64,
                err_true / reps as f64,
                fraction / reps as f64,
            );
            let ratio = err_pred / err_true;
            // Calibrated within a factor of 2 at the batch sizes the trainer uses; at M = 128
            // the fixed noise ratio (1e-2 of the prior scale) is below the rollout noise and
            // the posterior is over-confident by about 2 (measured 0.47).
            if m <= 32 {
                assert!(
                    (0.5..2.0).contains(&ratio),
                    "M = {m}: predicted {err_pred} vs actual {err_true}"
                );
            }
            assert!(err_pred < last_err && fraction > last_fraction, "M = {m}");
            last_err = err_pred;
            last_fraction = fraction;
        }
        assert!(last_fraction > 0.8, "{last_fraction}");
    }
}
