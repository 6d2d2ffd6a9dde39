//! The fully resolved [`TrainConfig`] that every run writes as `config.json`: plain data. How it
//! is built from the task's and the estimator's defaults and how it is checked is in
//! [`crate::resolve`], which asks the registries.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use crate::vocab::{Exploration, Method, StdRule, UpdateRule};

fn default_tip_site() -> String {
    sim::tasks::DEFAULT_TIP_SITE.to_string()
}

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
    /// Feature map of the controller (`raw-bias`, `jacobian-transpose`, `joint-servo`).
    pub features: String,
    /// Controller class on those features (`--policy`: linear, tanh-servo, gain-schedule:K,
    /// mlp:H); classes other than linear need parameter exploration.
    #[serde(default)]
    pub policy: policy::ControllerClass,
    /// Reacher: distance term on the state after the step (`post`, Gymnasium Reacher-v5) or
    /// before it (`pre`, v2/v4). Absent in older configs: `post`.
    #[serde(default)]
    pub reward_timing: sim::RewardTiming,
    /// Reach tasks: the site of the tool tip (absent in older configs: `fingertip`).
    #[serde(default = "default_tip_site")]
    pub tip_site: String,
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
    /// How the std is learned when it is (`adapt_std`): from the estimate's std components
    /// (`score`) or by the mean steps' path length (`path`). Absent in older configs: `score`.
    #[serde(default)]
    pub std_rule: StdRule,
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
    /// Off-BPG (parameter exploration, without reuse): keep the signs of each pick and draw its
    /// magnitudes |ε_j| from |N(0, 1)|. Absent in older configs: false.
    #[serde(default)]
    pub random_radii: bool,
    /// Active sampler: random starts and descent steps per pick.
    pub sampler_starts: usize,
    pub sampler_steps: usize,
    /// Active sampler: stop a start once a step gains less than this fraction of the variance
    /// reduction reached (0: every start runs to its step limit).
    #[serde(default)]
    pub sampler_tolerance: f64,
    /// Active sampler: L-BFGS memory of each start's descent (0: normalised steepest descent).
    #[serde(default)]
    pub sampler_memory: usize,
    /// off-bpg-se: one SE length-scale shared by every weight instead of one per weight (ARD).
    #[serde(default)]
    pub shared_lengthscale: bool,
    /// ARS: directions per iteration, how many best are kept, step size, perturbation scale.
    pub ars_directions: usize,
    pub ars_top: usize,
    pub ars_step: f64,
    pub ars_noise: f64,
    /// Damping added to the estimated action-space Fisher (relative to its mean diagonal).
    pub fisher_damping: f64,
    /// Log the steps of every K-th learning episode to MCAP (episode summaries always).
    pub log_every: usize,
    /// Soft cap on the MCAP log (MiB): past 1/2, 3/4, 7/8, ... of it, `log_every` doubles.
    #[serde(default)]
    pub log_max_mib: Option<u64>,
    /// Past rollouts kept in the BQ design (`--reuse N`; off-bpg, bpg, off-bpg-se in parameter
    /// exploration; 0 = none).
    #[serde(default)]
    pub reuse: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks;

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

    #[test]
    fn policy_class_is_recorded_and_needs_parameter_exploration() {
        let mut c = TrainConfig::defaults("reacher", Method::OffBpg).unwrap();
        c.policy = policy::ControllerClass::GainSchedule { basis: 3 };
        c.validate().unwrap();
        let s = serde_json::to_string(&c).unwrap();
        assert!(s.contains("\"policy\":\"gain-schedule:3\""), "{s}");
        assert_eq!(serde_json::from_str::<TrainConfig>(&s).unwrap(), c);
        c.exploration = Exploration::Action;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("--policy") && e.contains("gain-schedule:3"),
            "{e}"
        );
        let mut a = TrainConfig::defaults("reacher", Method::Ars).unwrap();
        assert!(a.policy.is_linear());
        a.policy = policy::ControllerClass::TanhServo;
        assert!(a.validate().unwrap_err().to_string().contains("--policy"));
        // A config.json written before the field existed reads as the linear class.
        let old = s.replace(",\"policy\":\"gain-schedule:3\"", "");
        let back: TrainConfig = serde_json::from_str(&old).unwrap();
        assert!(back.policy.is_linear());
    }
}
