//! The learner's policy: θ, how it becomes a controller for one episode, and its scores.
//!
//! - Parameter exploration: θ = (m, log s), w = m + s ⊙ ε per episode, ε ~ N(0, I)
//!   (the [`crate::ParameterGaussian`] of this crate, whose score formula it shares).
//! - Action exploration: θ = (W, log σ), a = W φ(s) + σ ⊙ ε every step
//!   (the [`crate::LinearGaussian`], whose per-step score it shares).
//! - ARS: W plus a running normaliser of the features, folded into the weights it sends.
//!
//! W is stored action × feature, row-major.
//!
//! The training loop sees a policy through the [`Policy`] trait; [`PolicyState`] (a linear
//! controller) is its implementation today, and other controller classes plug in beside it.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::controller::ControllerClass;
use crate::error::PolicyError;
use crate::fisher_op::{action_score, parameter_score, FisherOp};

/// Where the exploration noise enters (`--exploration`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Exploration {
    /// Perturb the controller weights once per episode, w = m + s ⊙ ε.
    Parameter,
    /// Gaussian noise on every action, a = W φ(s) + σ ⊙ ε.
    Action,
}

impl Exploration {
    /// Every mode.
    pub const ALL: [Exploration; 2] = [Exploration::Parameter, Exploration::Action];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Exploration::Parameter => "parameter",
            Exploration::Action => "action",
        }
    }
}

impl fmt::Display for Exploration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Exploration {
    type Err = PolicyError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Exploration::ALL
            .into_iter()
            .find(|e| e.name() == s)
            .ok_or_else(|| PolicyError::UnknownName {
                what: "exploration",
                name: s.to_string(),
                known: "parameter, action",
            })
    }
}

/// What the training loop needs from a policy class: θ and its update, the controller an
/// episode runs, and the scores and Fisher information of the episodes it explored.
pub trait Policy: Clone + fmt::Debug + Send + Sync {
    /// Where this policy explores.
    fn exploration(&self) -> Exploration;
    /// Number of controller weights.
    fn n_weights(&self) -> usize;
    /// θ as one vector.
    fn theta(&self) -> Vec<f64>;
    /// The exploration stds.
    fn std(&self) -> Vec<f64>;
    /// Add a step to θ, keeping every std at or above `min_std`.
    fn step(&mut self, delta: &[f64], min_std: f64);
    /// The controller weights sent to the environment for raw weights `w`.
    fn controller(&self, w: &[f64]) -> Vec<f64>;
    /// The evaluation controller (no exploration).
    fn eval_controller(&self) -> Vec<f64>;
    /// θ-space score of a parameter-space episode explored with ε.
    fn parameter_score(&self, eps: &[f64]) -> Vec<f64>;
    /// θ-space path score of an action-space episode from its features (steps × features,
    /// row-major) and sampled noise (steps × actions).
    fn path_score(&self, features: &[f64], noise: &[f64]) -> Vec<f64>;
    /// The analytic Fisher of parameter exploration, factorised.
    fn parameter_fisher(&self) -> FisherOp;
}

/// Running mean and variance of the features visited by learning episodes (ARS V2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    /// Steps seen.
    pub count: f64,
    pub sum: Vec<f64>,
    pub sum_sq: Vec<f64>,
    /// The constant feature, left alone.
    pub bias: Option<usize>,
}

impl Normaliser {
    pub fn new(dim: usize, bias: Option<usize>) -> Self {
        Normaliser {
            count: 0.0,
            sum: vec![0.0; dim],
            sum_sq: vec![0.0; dim],
            bias,
        }
    }

    /// Add the per-feature sums of some steps.
    pub fn add(&mut self, count: usize, sum: &[f64], sum_sq: &[f64]) {
        self.count += count as f64;
        for k in 0..self.sum.len() {
            self.sum[k] += sum[k];
            self.sum_sq[k] += sum_sq[k];
        }
    }

    /// Per-feature (mean, 1/std); identity before any data, for the bias feature, and for
    /// features of (nearly) zero spread.
    pub fn shift_scale(&self) -> (Vec<f64>, Vec<f64>) {
        let f = self.sum.len();
        let mut mu = vec![0.0; f];
        let mut inv = vec![1.0; f];
        if self.count < 2.0 {
            return (mu, inv);
        }
        for k in 0..f {
            if Some(k) == self.bias {
                continue;
            }
            let m = self.sum[k] / self.count;
            let var = (self.sum_sq[k] / self.count - m * m).max(0.0);
            mu[k] = m;
            if var > 1e-8 {
                inv[k] = 1.0 / var.sqrt();
            }
        }
        if self.bias.is_none() {
            // without a constant feature the shift cannot be folded into the weights
            mu.iter_mut().for_each(|v| *v = 0.0);
        }
        (mu, inv)
    }

    /// The weights that act on raw features like `w` acts on normalised ones:
    /// W (φ − μ) ⊙ inv = (W diag(inv)) φ − W diag(inv) μ, the last term moved onto the bias.
    pub fn fold(&self, w: &[f64], action_dim: usize) -> Vec<f64> {
        let f = self.sum.len();
        let (mu, inv) = self.shift_scale();
        let mut out = vec![0.0; w.len()];
        for j in 0..action_dim {
            let row = &w[j * f..(j + 1) * f];
            let mut shift = 0.0;
            for k in 0..f {
                out[j * f + k] = row[k] * inv[k];
                shift += row[k] * inv[k] * mu[k];
            }
            if let Some(b) = self.bias {
                out[j * f + b] -= shift;
            }
        }
        out
    }
}

/// θ and the shape of a linear controller (the learner's policy).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyState {
    pub exploration: Exploration,
    pub action_dim: usize,
    pub feature_dim: usize,
    /// m (parameter exploration) or W (action exploration, ARS): action × feature.
    pub mean: Vec<f64>,
    /// log s (one per weight) or log σ (one per action); empty for ARS.
    pub log_std: Vec<f64>,
    /// ARS's feature normaliser.
    pub normaliser: Option<Normaliser>,
    /// The controller class the weights are for (parameter exploration; linear otherwise).
    #[serde(default)]
    pub class: ControllerClass,
}

impl PolicyState {
    /// Parameter exploration from m = 0, s = `init_std`.
    pub fn parameter(action_dim: usize, feature_dim: usize, init_std: f64) -> Self {
        let n = action_dim * feature_dim;
        PolicyState {
            exploration: Exploration::Parameter,
            action_dim,
            feature_dim,
            mean: vec![0.0; n],
            log_std: vec![init_std.ln(); n],
            normaliser: None,
            class: ControllerClass::Linear,
        }
    }

    /// Parameter exploration of the controller class `class` from its initial mean
    /// ([`ControllerClass::initial_mean`]), s = `init_std` on every weight.
    pub fn parameter_class(
        class: ControllerClass,
        action_dim: usize,
        feature_dim: usize,
        init_std: f64,
    ) -> Self {
        let mean = class.initial_mean(action_dim, feature_dim);
        let n = mean.len();
        PolicyState {
            exploration: Exploration::Parameter,
            action_dim,
            feature_dim,
            mean,
            log_std: vec![init_std.ln(); n],
            normaliser: None,
            class,
        }
    }

    /// Action exploration from W = 0, σ = `init_std`.
    pub fn action(action_dim: usize, feature_dim: usize, init_std: f64) -> Self {
        PolicyState {
            exploration: Exploration::Action,
            action_dim,
            feature_dim,
            mean: vec![0.0; action_dim * feature_dim],
            log_std: vec![init_std.ln(); action_dim],
            normaliser: None,
            class: ControllerClass::Linear,
        }
    }

    /// ARS from W = 0 with an empty normaliser.
    pub fn ars(action_dim: usize, feature_dim: usize, bias: Option<usize>) -> Self {
        PolicyState {
            exploration: Exploration::Parameter,
            action_dim,
            feature_dim,
            mean: vec![0.0; action_dim * feature_dim],
            log_std: Vec::new(),
            normaliser: Some(Normaliser::new(feature_dim, bias)),
            class: ControllerClass::Linear,
        }
    }

    /// Number of controller weights.
    pub fn n_weights(&self) -> usize {
        self.mean.len()
    }

    /// θ = (mean, log std) as one vector.
    pub fn theta(&self) -> Vec<f64> {
        let mut t = self.mean.clone();
        t.extend_from_slice(&self.log_std);
        t
    }

    /// The exploration stds.
    pub fn std(&self) -> Vec<f64> {
        self.log_std.iter().map(|v| v.exp()).collect()
    }

    /// Add a step to θ and keep every std at or above `min_std`.
    pub fn step(&mut self, delta: &[f64], min_std: f64) {
        let n = self.mean.len();
        for (i, d) in delta.iter().enumerate() {
            if i < n {
                self.mean[i] += d;
            } else {
                self.log_std[i - n] += d;
            }
        }
        let floor = min_std.ln();
        for v in &mut self.log_std {
            if *v < floor {
                *v = floor;
            }
        }
    }

    /// The controller weights sent to the environment for raw weights `w`.
    pub fn controller(&self, w: &[f64]) -> Vec<f64> {
        match &self.normaliser {
            Some(norm) => norm.fold(w, self.action_dim),
            None => w.to_vec(),
        }
    }

    /// Weights w = m + scale ⊙ ε (scale = s, or ARS's ν for every weight).
    pub fn perturbed(&self, eps: &[f64], scale: &[f64]) -> Vec<f64> {
        let w: Vec<f64> = self
            .mean
            .iter()
            .zip(eps)
            .zip(scale)
            .map(|((m, e), s)| m + s * e)
            .collect();
        self.controller(&w)
    }

    /// The evaluation controller: the mean, no exploration.
    pub fn eval_controller(&self) -> Vec<f64> {
        self.controller(&self.mean)
    }

    /// θ-space score of parameter exploration at ε: u = (ε/s, ε² − 1).
    pub fn parameter_score(&self, eps: &[f64]) -> Vec<f64> {
        parameter_score(eps, &self.std())
    }

    /// Path score of action exploration from one episode's features and sampled noise:
    /// ∂/∂W_jk = Σ_t ε_tj φ_tk / σ_j, ∂/∂log σ_j = Σ_t (ε_tj² − 1).
    pub fn path_score(&self, features: &[f64], noise: &[f64]) -> Vec<f64> {
        action_score(features, noise, self.feature_dim, &self.std())
    }
}

impl Policy for PolicyState {
    fn exploration(&self) -> Exploration {
        self.exploration
    }
    fn n_weights(&self) -> usize {
        PolicyState::n_weights(self)
    }
    fn theta(&self) -> Vec<f64> {
        PolicyState::theta(self)
    }
    fn std(&self) -> Vec<f64> {
        PolicyState::std(self)
    }
    fn step(&mut self, delta: &[f64], min_std: f64) {
        PolicyState::step(self, delta, min_std)
    }
    fn controller(&self, w: &[f64]) -> Vec<f64> {
        PolicyState::controller(self, w)
    }
    fn eval_controller(&self) -> Vec<f64> {
        PolicyState::eval_controller(self)
    }
    fn parameter_score(&self, eps: &[f64]) -> Vec<f64> {
        PolicyState::parameter_score(self, eps)
    }
    fn path_score(&self, features: &[f64], noise: &[f64]) -> Vec<f64> {
        PolicyState::path_score(self, features, noise)
    }
    fn parameter_fisher(&self) -> FisherOp {
        FisherOp::parameter(&PolicyState::std(self))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folded_weights_act_like_normalised_features() {
        let mut norm = Normaliser::new(3, Some(2));
        // steps with features (x, y, 1)
        let steps = [[1.0, 10.0, 1.0], [3.0, 14.0, 1.0], [2.0, 9.0, 1.0]];
        let mut sum = [0.0; 3];
        let mut sq = [0.0; 3];
        for s in &steps {
            for k in 0..3 {
                sum[k] += s[k];
                sq[k] += s[k] * s[k];
            }
        }
        norm.add(3, &sum, &sq);
        let (mu, inv) = norm.shift_scale();
        let w = [0.5, -0.25, 2.0, 1.5, 0.75, -1.0];
        let folded = norm.fold(&w, 2);
        let phi = [2.5, 11.0, 1.0];
        for j in 0..2 {
            let raw: f64 = (0..3).map(|k| folded[j * 3 + k] * phi[k]).sum();
            let normed: f64 = (0..3)
                .map(|k| w[j * 3 + k] * (phi[k] - mu[k]) * inv[k])
                .sum();
            assert!((raw - normed).abs() < 1e-12, "{raw} vs {normed}");
        }
    }

    #[test]
    fn step_keeps_std_above_floor() {
        let mut p = PolicyState::parameter(1, 2, 0.5);
        p.step(&[0.1, 0.2, -50.0, 0.0], 1e-3);
        assert_eq!(p.mean, vec![0.1, 0.2]);
        assert!((p.std()[0] - 1e-3).abs() < 1e-15);
        assert!((p.std()[1] - 0.5).abs() < 1e-15);
    }
}
