//! How a [`TrainConfig`] is resolved and checked: the task's numbers ([`crate::tasks`]) build
//! the method's default settings ([`crate::estimator::registry`]), the task adjusts them for
//! the method, and the flags are laid over them ([`TrainConfig::overlay`]). Validation is each
//! block's own `validate`, then the checks between blocks. This module sits above the
//! configuration, the tasks and the registry, so that none of them imports another in a cycle.

use crate::config::{EvalSettings, RunSettings, TaskSettings, TrainConfig};
use crate::error::TrainError;
use crate::estimator::registry::{Method, MethodSettings};
use crate::tasks;

impl TrainConfig {
    /// The default configuration for `env` with `method`, before flags override it.
    pub fn defaults(env: &str, method: Method) -> Result<TrainConfig, TrainError> {
        let task = tasks::task(env)?;
        let d = &task.defaults;
        let mut method = MethodSettings::defaults(method, d);
        (task.tune)(&mut method);
        Ok(TrainConfig {
            task: TaskSettings {
                env: env.to_string(),
                model: None,
                features: task.features.to_string(),
                reward_timing: sim::RewardTiming::default(),
                tip_site: sim::tasks::DEFAULT_TIP_SITE.to_string(),
                arm_joints: None,
                keyframe: None,
                compat: false,
            },
            run: RunSettings {
                seed: 0,
                budget: d.budget,
                threads: 2,
                shared_starts: false,
                start_block: 0,
                stratified_starts: false,
                herd_starts: 0,
                herd_lengthscale: crate::config::DEFAULT_HERD_LENGTHSCALE,
                log_every: 10,
                log_max_mib: None,
                log_step_every: episode_log::DEFAULT_STEP_EVERY as usize,
                log_observations: false,
                log_primitives_only: false,
                log_joints_every: episode_log::DEFAULT_JOINTS_EVERY as usize,
            },
            eval: EvalSettings {
                eval_episodes: d.eval_episodes,
                screen_episodes: d.screen_episodes,
                screen_z: d.screen_z,
                screen_gap: 0,
                eval_every: 1,
                threshold: d.threshold,
                keep_going: false,
            },
            method,
        })
    }

    /// Check every value, the environment name included; the error names the flag and the value.
    pub fn validate(&self) -> Result<(), TrainError> {
        tasks::task(&self.task.env)?;
        self.validate_numbers()
    }

    /// Check every value except the environment name (library tasks may have other names):
    /// each block's bounds, then the checks between blocks.
    pub fn validate_numbers(&self) -> Result<(), TrainError> {
        self.task.validate()?;
        self.run.validate()?;
        self.eval.validate()?;
        self.method.validate()?;
        self.validate_starts()?;
        if self.batch() > self.run.budget {
            return Err(TrainError::invalid(
                "--budget",
                self.run.budget,
                format!("smaller than one update's {} rollouts", self.batch()),
            ));
        }
        Ok(())
    }

    /// The start-state settings agree: one way of choosing a batch's starts at a time, and a
    /// start model only where the starts differ.
    fn validate_starts(&self) -> Result<(), TrainError> {
        let m = self.method.get();
        let models = m.bq().is_some_and(|b| b.models_starts());
        let paired = m.batch_settings().is_some_and(|b| b.paired_starts);
        let (shared, stratified) = (self.run.shared_starts, self.run.stratified_starts);
        if self.run.start_block != 0 {
            if !shared {
                return Err(TrainError::invalid(
                    "--start-block",
                    self.run.start_block,
                    "blocks of shared starts need --shared-starts",
                ));
            }
            if paired {
                return Err(TrainError::invalid(
                    "--start-block",
                    "with --paired-starts",
                    "choose one way of giving a batch its start states",
                ));
            }
            crate::bounds::count(
                "--start-block",
                self.run.start_block,
                2,
                crate::bounds::MAX_SAMPLES,
            )?;
        }
        if self.run.herd_starts != 0 {
            if !shared {
                return Err(TrainError::invalid(
                    "--herd-starts",
                    self.run.herd_starts,
                    "herding chooses the start a batch shares: it needs --shared-starts",
                ));
            }
            if self.run.start_block != 0 {
                return Err(TrainError::invalid(
                    "--herd-starts",
                    "with --start-block",
                    "choose one way of giving a batch its start states",
                ));
            }
        }
        if stratified && m.stop_error().is_some() {
            return Err(TrainError::invalid(
                "--stop-error",
                "with --stratified-starts",
                "a batch that stops early uses only the first of its strata",
            ));
        }
        if stratified && (shared || paired) {
            return Err(TrainError::invalid(
                "--stratified-starts",
                if shared {
                    "with --shared-starts"
                } else {
                    "with --paired-starts"
                },
                "choose one way of giving a batch its start states",
            ));
        }
        if models && (shared || paired) {
            return Err(TrainError::invalid(
                "--start-kernel",
                if shared { "with --shared-starts" } else { "with --paired-starts" },
                "the start model needs each episode's own start; tied starts leave it nothing to learn",
            ));
        }
        if models && self.method.exploration() != crate::vocab::Exploration::Parameter {
            return Err(TrainError::invalid(
                "--start-kernel",
                self.method.exploration().name(),
                "the start-state quadrature needs parameter exploration",
            ));
        }
        if m.start_pool() > 1 {
            if !models {
                return Err(TrainError::invalid(
                    "--start-pool",
                    m.start_pool(),
                    "choosing starts by the posterior variance needs --start-kernel",
                ));
            }
            if stratified {
                return Err(TrainError::invalid(
                    "--start-pool",
                    "with --stratified-starts",
                    "choose one way of giving a batch its start states",
                ));
            }
        }
        Ok(())
    }
}
