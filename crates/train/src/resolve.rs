//! How a [`TrainConfig`] is resolved and checked: the task's defaults ([`crate::tasks`]), then
//! the estimator's ([`crate::estimator::registry`]), then the task's adjustments for that
//! estimator; validation asks the registry what the method allows. This module sits above the
//! configuration, the tasks and the registry, so that none of them imports another in a cycle.

use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::estimator::registry;
use crate::tasks;
use crate::vocab::{Exploration, Method, UpdateRule};

impl TrainConfig {
    /// The default configuration for `env` with `method`, before flags override it.
    pub fn defaults(env: &str, method: Method) -> Result<TrainConfig, TrainError> {
        let task = tasks::task(env)?;
        let d = &task.defaults;
        let mut c = TrainConfig {
            env: env.to_string(),
            model: None,
            features: task.features.to_string(),
            policy: task.policy,
            reward_timing: sim::RewardTiming::default(),
            tip_site: sim::tasks::DEFAULT_TIP_SITE.to_string(),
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
            std_rule: crate::vocab::StdRule::Score,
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
            random_radii: false,
            sampler_starts: 8,
            sampler_steps: 50,
            sampler_tolerance: 0.0,
            sampler_memory: 0,
            shared_lengthscale: false,
            ars_directions: d.ars_directions,
            ars_top: d.ars_top,
            ars_step: d.ars_step,
            ars_noise: d.ars_noise,
            fisher_damping: 1e-3,
            log_every: 10,
            log_max_mib: None,
            reuse: 0,
        };
        if registry::spec(method).normalises_features {
            // ARS folds its normaliser into linear weights.
            c.policy = policy::ControllerClass::Linear;
        }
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
        crate::bounds::check_config(self)?;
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
        if self.log_max_mib == Some(0) {
            return Err(TrainError::invalid(
                "--log-max-mib",
                0,
                "must be at least 1",
            ));
        }
        pos_u("--sampler-starts", self.sampler_starts)?;
        pos_u("--ars-directions", self.ars_directions)?;
        pos_u("--ars-top", self.ars_top)?;
        pos_f("--step-size", self.step_size)?;
        pos_f("--kl", self.kl)?;
        pos_f("--init-std", self.init_std)?;
        pos_f("--min-std", self.min_std)?;
        pos_f("--bq-noise", self.bq_noise)?;
        pos_f("--trust-region", self.trust_region)?;
        if self.random_radii
            && (self.method != Method::OffBpg
                || self.exploration != Exploration::Parameter
                || self.reuse > 0)
        {
            return Err(TrainError::invalid(
                "--random-radii",
                self.method.name(),
                "only off-bpg in parameter exploration without --reuse has random radii",
            ));
        }
        pos_f("--ars-step", self.ars_step)?;
        pos_f("--ars-noise", self.ars_noise)?;
        pos_f("--fisher-damping", self.fisher_damping)?;
        if !(self.sampler_tolerance.is_finite() && (0.0..1.0).contains(&self.sampler_tolerance)) {
            return Err(TrainError::invalid(
                "--sampler-tolerance",
                self.sampler_tolerance,
                "must be a finite number in [0, 1)",
            ));
        }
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
        if !self.policy.is_linear()
            && (self.exploration != Exploration::Parameter || spec.normalises_features)
        {
            return Err(TrainError::invalid(
                "--policy",
                self.policy,
                "controller classes other than linear need parameter exploration and a method \
                 that does not fold a feature normaliser into linear weights (not ars)",
            ));
        }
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
