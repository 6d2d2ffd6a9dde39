//! The validated, fully resolved [`TrainConfig`] that every run writes as `config.json`, built
//! from the task's defaults ([`crate::tasks`]) and the estimator's ([`crate::estimator::registry`]).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::TrainError;
use crate::estimator::registry;
use crate::tasks;
pub use crate::vocab::{Exploration, Method, UpdateRule};

fn default_screen_z() -> f64 {
    3.0
}

/// A fully resolved, validated training configuration (written as `config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Environment name (`reacher`, `pendulum`).
    pub env: String,
    /// A user's MJCF variant of the environment, if any.
    pub model: Option<PathBuf>,
    /// Feature map of the linear controller (`raw-bias`, `jacobian-transpose`, `joint-servo`).
    pub features: String,
    /// Reacher: distance term on the state after the step (`post`, Gymnasium Reacher-v5) or
    /// before it (`pre`, v2/v4). Absent in older configs: `post`.
    #[serde(default)]
    pub reward_timing: sim::RewardTiming,
    pub method: Method,
    pub exploration: Exploration,
    pub seed: u64,
    /// Rollouts per update (M); ARS uses 2 × `ars_directions` instead.
    pub samples: usize,
    /// Learning-rollout budget.
    pub budget: usize,
    /// Worker threads for rollouts (results do not depend on it).
    pub threads: usize,
    pub update: UpdateRule,
    /// Plain-step size α.
    pub step_size: f64,
    /// KL bound δ of the natural step.
    pub kl: f64,
    /// Initial exploration std.
    pub init_std: f64,
    /// Floor of every exploration std (keeps σ strictly positive).
    pub min_std: f64,
    /// Every episode of a batch starts from the same start state (common random numbers:
    /// the returns of a batch then differ only through the exploration).
    pub shared_starts: bool,
    /// Learn the exploration std too (false: only the mean moves; the whole KL budget of a
    /// natural step goes to it).
    pub adapt_std: bool,
    /// Held-out evaluation episodes of the full set, on which the threshold is judged.
    pub eval_episodes: usize,
    /// Screen: an evaluation runs the first `screen_episodes` held-out starts, then doubles
    /// the count (40, 80, ...) up to the full set, and stops early at a stage whose mean +
    /// `screen_z` standard errors is below the threshold (never at the last evaluation).
    /// The threshold is judged on the full set only. 0 (or ≥ `eval_episodes`): the full set
    /// every time. Absent in older configs: 0.
    #[serde(default)]
    pub screen_episodes: usize,
    /// See `screen_episodes`.
    #[serde(default = "default_screen_z")]
    pub screen_z: f64,
    /// After an evaluation that went past the screen's first stage, the next this many
    /// learning rollouts are screened on the first stage only (bounds the cost of a policy
    /// that hovers just under the threshold; 0: no limit). Absent in older configs: 0.
    #[serde(default)]
    pub screen_gap: usize,
    /// Evaluate after every this many updates.
    pub eval_every: usize,
    /// Threshold on the evaluation return.
    pub threshold: f64,
    /// Stop as soon as the evaluation return reaches the threshold.
    pub stop_at_threshold: bool,
    /// BPG model (1: quadratic Fisher kernel on R·u; 2: linear Fisher kernel + constant on R).
    pub bq_model: u8,
    /// Observation-noise variance of the GP, relative to the kernel's mean prior variance.
    pub bq_noise: f64,
    /// Active sampler: trust region half-width in standard deviations, per coordinate.
    pub trust_region: f64,
    /// Active sampler: random starts and descent steps per pick.
    pub sampler_starts: usize,
    pub sampler_steps: usize,
    /// ARS: directions per iteration, how many best are kept, step size, perturbation scale.
    pub ars_directions: usize,
    pub ars_top: usize,
    pub ars_step: f64,
    pub ars_noise: f64,
    /// Damping added to the estimated action-space Fisher (relative to its mean diagonal).
    pub fisher_damping: f64,
    /// Log the steps of every K-th learning episode to MCAP (episode summaries always).
    pub log_every: usize,
    /// Past rollouts kept in the BQ design (`--reuse N`; off-bpg, bpg, off-bpg-se in parameter
    /// exploration; 0 = none).
    #[serde(default)]
    pub reuse: usize,
}

impl TrainConfig {
    /// The default configuration for `env` with `method`, before flags override it.
    pub fn defaults(env: &str, method: Method) -> Result<TrainConfig, TrainError> {
        let task = tasks::task(env)?;
        let d = &task.defaults;
        let mut c = TrainConfig {
            env: env.to_string(),
            model: None,
            features: task.features.to_string(),
            reward_timing: sim::RewardTiming::default(),
            method,
            exploration: Exploration::Parameter,
            seed: 0,
            samples: d.samples,
            budget: d.budget,
            threads: 2,
            update: UpdateRule::Natural,
            step_size: d.step_size,
            kl: d.kl,
            init_std: d.init_std,
            min_std: 1e-3,
            adapt_std: true,
            shared_starts: false,
            eval_episodes: d.eval_episodes,
            screen_episodes: d.screen_episodes,
            screen_z: d.screen_z,
            screen_gap: 0,
            eval_every: 1,
            threshold: d.threshold,
            stop_at_threshold: true,
            bq_model: 1,
            bq_noise: 1e-2,
            trust_region: d.trust_region,
            sampler_starts: 8,
            sampler_steps: 50,
            ars_directions: d.ars_directions,
            ars_top: d.ars_top,
            ars_step: d.ars_step,
            ars_noise: d.ars_noise,
            fisher_damping: 1e-3,
            log_every: 10,
            reuse: 0,
        };
        (registry::spec(method).defaults)(&mut c);
        (task.tune)(method, &mut c);
        Ok(c)
    }

    /// Rollouts one update uses.
    pub fn batch(&self) -> usize {
        (registry::spec(self.method).batch)(self)
    }

    /// Check every value, the environment name included; the error names the flag and the value.
    pub fn validate(&self) -> Result<(), TrainError> {
        tasks::task(&self.env)?;
        self.validate_numbers()
    }

    /// Check every value except the environment name (library tasks may have other names).
    pub fn validate_numbers(&self) -> Result<(), TrainError> {
        let pos_f = |flag: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(TrainError::invalid(
                    flag,
                    v,
                    "must be a positive finite number",
                ))
            }
        };
        let pos_u = |flag: &'static str, v: usize| {
            if v > 0 {
                Ok(())
            } else {
                Err(TrainError::invalid(flag, v, "must be at least 1"))
            }
        };
        let spec = registry::spec(self.method);
        pos_u("--samples", self.samples)?;
        if self.samples < spec.min_samples {
            return Err(TrainError::invalid(
                "--samples",
                self.samples,
                "a baseline needs at least 2 rollouts per update",
            ));
        }
        pos_u("--budget", self.budget)?;
        pos_u("--threads", self.threads)?;
        pos_u("--eval-episodes", self.eval_episodes)?;
        pos_u("--eval-every", self.eval_every)?;
        pos_u("--log-every", self.log_every)?;
        pos_u("--sampler-starts", self.sampler_starts)?;
        pos_u("--ars-directions", self.ars_directions)?;
        pos_u("--ars-top", self.ars_top)?;
        pos_f("--step-size", self.step_size)?;
        pos_f("--kl", self.kl)?;
        pos_f("--init-std", self.init_std)?;
        pos_f("--min-std", self.min_std)?;
        pos_f("--bq-noise", self.bq_noise)?;
        pos_f("--trust-region", self.trust_region)?;
        pos_f("--ars-step", self.ars_step)?;
        pos_f("--ars-noise", self.ars_noise)?;
        pos_f("--fisher-damping", self.fisher_damping)?;
        if !(self.screen_z.is_finite() && self.screen_z >= 0.0) {
            return Err(TrainError::invalid(
                "--screen-z",
                self.screen_z,
                "must be a finite number ≥ 0",
            ));
        }
        if !self.threshold.is_finite() {
            return Err(TrainError::invalid(
                "--threshold",
                self.threshold,
                "must be finite",
            ));
        }
        if self.min_std > self.init_std {
            return Err(TrainError::invalid(
                "--min-std",
                self.min_std,
                format!("must not exceed --init-std {}", self.init_std),
            ));
        }
        if self.ars_top > self.ars_directions {
            return Err(TrainError::invalid(
                "--ars-top",
                self.ars_top,
                format!("must not exceed --ars-directions {}", self.ars_directions),
            ));
        }
        if !(self.bq_model == 1 || self.bq_model == 2) {
            return Err(TrainError::invalid(
                "--bq-model",
                self.bq_model,
                "expected 1 or 2",
            ));
        }
        if self.bq_model == 2 && !spec.bq_models {
            return Err(TrainError::invalid(
                "--bq-model",
                self.bq_model,
                "only the BQ methods (off-bpg, bpg) have a model",
            ));
        }
        spec.check_exploration(self.exploration)?;
        if self.reuse > 0 && !(spec.reuse && self.exploration == Exploration::Parameter) {
            return Err(TrainError::invalid(
                "--reuse",
                self.reuse,
                "past rollouts can only be reused by off-bpg, bpg and off-bpg-se in parameter exploration",
            ));
        }
        if self.batch() > self.budget {
            return Err(TrainError::invalid(
                "--budget",
                self.budget,
                format!("smaller than one update's {} rollouts", self.batch()),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_listed() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
        }
        let err = "sgd".parse::<Method>().unwrap_err().to_string();
        assert!(err.contains("sgd") && err.contains("off-bpg"), "{err}");
    }

    #[test]
    fn defaults_validate_and_bad_values_name_their_flag() {
        for env in tasks::TASKS.iter().map(|t| t.name) {
            for m in Method::ALL {
                TrainConfig::defaults(env, m).unwrap().validate().unwrap();
            }
        }
        let mut c = TrainConfig::defaults("pendulum", Method::OffBpg).unwrap();
        c.samples = 0;
        assert!(c.validate().unwrap_err().to_string().contains("--samples"));
        let mut c = TrainConfig::defaults("pendulum", Method::Bpg).unwrap();
        c.kl = f64::NAN;
        assert!(c.validate().unwrap_err().to_string().contains("--kl"));
        let mut c = TrainConfig::defaults("reacher", Method::Ars).unwrap();
        c.exploration = Exploration::Action;
        assert!(c.validate().is_err());
        assert!(TrainConfig::defaults("cartpole", Method::Mc).is_err());
    }

    #[test]
    fn config_json_round_trips_bit_exactly() {
        let mut c = TrainConfig::defaults("reacher", Method::OffBpg).unwrap();
        c.kl = 0.1 + 0.2; // not representable in short decimal
        let s = serde_json::to_string(&c).unwrap();
        let back: TrainConfig = serde_json::from_str(&s).unwrap();
        assert_eq!(back.kl.to_bits(), c.kl.to_bits());
        assert_eq!(back, c);
    }
}
