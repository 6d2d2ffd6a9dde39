//! How a [`TrainConfig`] is resolved and checked: the task's numbers ([`crate::tasks`]) build
//! the method's default settings ([`crate::estimator::registry`]), the task adjusts them for
//! the method, and the flags are laid over them ([`TrainConfig::overlay`]). Validation is each
//! block's own `validate`, then the checks between blocks. This module sits above the
//! configuration, the tasks and the registry, so that none of them imports another in a cycle.

use crate::config::{EvalSettings, RunSettings, TaskSettings, TrainConfig};
use crate::error::TrainError;
use crate::estimator::design::PassiveDesign;
use crate::estimator::registry::{Method, MethodSettings};
use crate::estimator::sampler::SamplerSettings;
use crate::tasks;

/// The flags that choose a batch's starts other than by sharing one: a task's or a fine bar's
/// default `--shared-starts` gives way to them.
const OTHER_STARTS: &[&str] = &["stratified_starts", "paired_starts", "start_kernel"];

/// Why a task's default controller class gives way to the linear servo under the flags
/// given, if it does: `diagonal-servo` needs parameter exploration, per-joint features and no
/// feature normaliser (which folds into linear weights only).
fn linear_instead(
    leaves: &std::collections::BTreeMap<String, serde_json::Value>,
    flags: &serde_json::Map<String, serde_json::Value>,
    features: &str,
) -> bool {
    let class = leaves.get("policy").and_then(|v| v.as_str());
    if flags.contains_key("policy") || class != Some("diagonal-servo") {
        return false;
    }
    let exploration = leaves.get("exploration").and_then(|v| v.as_str());
    let normalised = flags.get("normalise_features").and_then(|v| v.as_bool());
    exploration == Some("action") || features == "raw-bias" || normalised == Some(true)
}

/// The leaves of the active sampler's settings, each named after its flag: `--passive-picks`
/// draws every rollout from the policy, so they would have no effect with it.
fn sampler_keys() -> Vec<String> {
    let settings = SamplerSettings::with_trust_region(1.0);
    match serde_json::to_value(settings) {
        Ok(serde_json::Value::Object(map)) => map.into_iter().map(|(k, _)| k).collect(),
        _ => Vec::new(),
    }
}

/// Any of `keys` is among the flags given.
fn any_given(flags: &serde_json::Map<String, serde_json::Value>, keys: &[&str]) -> bool {
    keys.iter().any(|k| flags.contains_key(*k))
}

impl TrainConfig {
    /// The default configuration for `env` with `method`, before flags override it.
    pub fn defaults(env: &str, method: Method) -> Result<TrainConfig, TrainError> {
        let task = tasks::task(env)?;
        let d = &task.defaults;
        let shared_starts = task.shared_starts.contains(&method);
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
                shared_starts,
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

    /// The defaults that depend on the flags, laid under them: a task's default controller
    /// class gives way to the linear servo where a flag excludes it (action exploration, raw
    /// features, the feature normaliser), its default feature normaliser to a flag that
    /// excludes it, and its default shared starts to a flag that chooses the starts another
    /// way ([`OTHER_STARTS`]), then a fine bar's defaults ([`TrainConfig::apply_fine_bar`]),
    /// and last a task's default `--past-design` (off-bpg) or `--passive-design` (bpg) to a
    /// flag it cannot run with (`--reuse`, `--stop-error`, `--start-kernel` for the first,
    /// action exploration).
    /// Returns the names of the settings it changed, or an error naming an active sampler's
    /// flag given with `--passive-picks`, where it would have no effect ([`sampler_keys`]).
    pub fn apply_flag_dependent_defaults(
        &mut self,
        flags: &serde_json::Map<String, serde_json::Value>,
    ) -> Result<Vec<String>, TrainError> {
        if flags.get("passive_picks") == Some(&serde_json::Value::Bool(true)) {
            if let Some(key) = sampler_keys().iter().find(|k| flags.contains_key(*k)) {
                return Err(TrainError::invalid(
                    crate::config::flag_of(key),
                    &flags[key],
                    "an active sampler's flag, with no effect under --passive-picks, which \
                     draws every rollout from the policy",
                ));
            }
        }
        let mut changed = Vec::new();
        if linear_instead(&self.leaves(), flags, &self.task.features) {
            self.set("policy", policy::ControllerClass::Linear)?;
            changed.push("policy".to_string());
        }
        let reuse = self
            .leaves()
            .get("reuse")
            .and_then(|v| v.as_u64())
            .unwrap_or(0);
        let excluded = self.method.get().batch_settings().is_some_and(|b| {
            b.normalise_features && b.normaliser_conflict(reuse as usize).is_some()
        });
        if excluded && !flags.contains_key("normalise_features") {
            self.set("normalise_features", false)?;
            changed.push("normalise_features".to_string());
        }
        let given = |keys: &[&str]| any_given(flags, keys);
        if self.run.shared_starts && !given(&["shared_starts"]) && given(OTHER_STARTS) {
            self.run.shared_starts = false;
            changed.push("shared_starts".to_string());
        }
        changed.extend(self.apply_fine_bar(flags)?);
        if let MethodSettings::OffBpg(s) = &mut self.method {
            if s.past_design > 0
                && !flags.contains_key("past_design")
                && s.validate_past_design().is_err()
            {
                s.past_design = 0;
                changed.push("past_design".to_string());
            }
        }
        if let MethodSettings::Bpg(s) = &mut self.method {
            if s.passive_design != PassiveDesign::Random
                && !flags.contains_key("passive_design")
                && s.validate_passive_design().is_err()
            {
                s.passive_design = PassiveDesign::Random;
                changed.push("passive_design".to_string());
            }
        }
        Ok(changed)
    }

    /// Lay the task's defaults for a fine bar ([`tasks::FineBar`]) over this configuration
    /// where `flags` set a threshold above the bar's cut, except the settings that `flags`
    /// set themselves. Returns the names of the settings it changed.
    pub fn apply_fine_bar(
        &mut self,
        flags: &serde_json::Map<String, serde_json::Value>,
    ) -> Result<Vec<String>, TrainError> {
        let Some(bar) = tasks::task(&self.task.env)?.fine_bar else {
            return Ok(Vec::new());
        };
        if !(flags.contains_key("threshold") && self.eval.threshold > bar.above) {
            return Ok(Vec::new());
        }
        let given = |keys: &[&str]| any_given(flags, keys);
        let mut changed = Vec::new();
        if !given(&["shared_starts"])
            && !given(OTHER_STARTS)
            && self.run.shared_starts != bar.shared_starts
        {
            self.run.shared_starts = bar.shared_starts;
            changed.push("shared_starts".to_string());
        }
        let radii = self.leaves().get("random_radii").and_then(|v| v.as_bool());
        if !given(&["random_radii", "pick_shape", "exploration"])
            && radii.is_some_and(|r| r != bar.random_radii)
        {
            self.set("random_radii", bar.random_radii)?;
            changed.push("random_radii".to_string());
        }
        // The bar's method settings, then the flags again over every leaf they moved.
        let before = self.leaves();
        (bar.tune)(&mut self.method);
        let mut again = serde_json::Map::new();
        for (k, v) in self.leaves() {
            if before.get(&k) != Some(&v) {
                match flags.get(&k) {
                    Some(given) => {
                        again.insert(k, given.clone());
                    }
                    None => changed.push(k),
                }
            }
        }
        self.overlay(&again, true)?;
        Ok(changed)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::registry::Method;
    use serde_json::{json, Map, Value};

    fn at(env: &str, method: Method, flags: Value) -> (TrainConfig, Vec<String>) {
        let flags: Map<String, Value> = flags.as_object().unwrap().clone();
        let mut c = TrainConfig::defaults(env, method).unwrap();
        c.overlay(&flags, true).unwrap();
        let changed = c.apply_flag_dependent_defaults(&flags).unwrap();
        c.validate().unwrap();
        (c, changed)
    }

    /// The value of the configuration's leaf `key`, if it has one.
    fn leaf(c: &TrainConfig, key: &str) -> Option<Value> {
        c.leaves().get(key).cloned()
    }

    fn radii(c: &TrainConfig) -> Option<bool> {
        leaf(c, "random_radii")?.as_bool()
    }

    #[test]
    fn each_task_and_method_takes_its_tuned_step_settings() {
        let leaf = |env, m, key| {
            let c = at(env, m, json!({})).0;
            c.leaves().get(key).and_then(Value::as_f64)
        };
        let kl = |env, m| leaf(env, m, "kl");
        for (env, m, want) in [
            ("arm7", Method::OffBpg, 0.7),
            ("arm7", Method::Bpg, 0.7),
            ("arm7", Method::Mc, 0.7),
            ("reach", Method::OffBpg, 0.7),
            ("reach", Method::Bpg, 0.3),
            ("reach", Method::Mc, 0.5),
            ("pendulum", Method::OffBpgSe, 1.0),
            ("pendulum", Method::Bpg, 0.7),
            ("pendulum", Method::OffBpg, 0.5),
        ] {
            assert_eq!(leaf(env, m, "init_std"), Some(want), "{env} {m:?}");
        }
        assert_eq!(leaf("pendulum", Method::OffBpg, "trust_region"), Some(0.75));
        assert_eq!(leaf("reacher", Method::OffBpg, "trust_region"), Some(1.0));
        for (env, m, want) in [
            ("reacher", Method::OffBpg, 0.3),
            ("reacher", Method::Bpg, 0.3),
            ("reacher", Method::OffBpgSe, 0.3),
            ("pendulum", Method::OffBpg, 2.0),
            ("pendulum", Method::Bpg, 0.5),
            ("pendulum", Method::Mc, 1.0),
            ("arm7", Method::OffBpg, 2.0),
            ("arm7", Method::Bpg, 2.0),
            ("arm7", Method::Mc, 1.0),
            ("arm7", Method::OffBpgSe, 0.1),
            ("reach", Method::OffBpg, 2.0),
            ("reach", Method::Bpg, 1.0),
            ("reach", Method::Mc, 1.0),
            ("reach", Method::OffBpgSe, 0.3),
        ] {
            assert_eq!(kl(env, m), Some(want), "{env} {m:?}");
        }
        // off-bpg chooses its picks beside two past batches on arm7 only
        assert_eq!(leaf("arm7", Method::OffBpg, "past_design"), Some(14.0));
        for env in ["reacher", "pendulum", "reach"] {
            assert_eq!(leaf(env, Method::OffBpg, "past_design"), Some(0.0), "{env}");
        }
        // off-bpg-se's batches of 3 on the reacher, the task's 5 for the others
        assert_eq!(leaf("reacher", Method::OffBpgSe, "samples"), Some(3.0));
        assert_eq!(leaf("reacher", Method::OffBpg, "samples"), Some(5.0));
        assert_eq!(leaf("pendulum", Method::OffBpgSe, "samples"), Some(5.0));
        // passive BPG carries its orthogonal blocks across batches on every task, at the
        // reacher's fine bar too; mc keeps its random draws unless --design says otherwise
        let design = |env, m, flags: Value| {
            let c = at(env, m, flags).0;
            c.leaves()["passive_design"].as_str().map(String::from)
        };
        let across = Some("mirrored-orthogonal-across-batches".to_string());
        for env in ["reacher", "pendulum", "arm7", "reach"] {
            assert_eq!(design(env, Method::Bpg, json!({})), across, "{env}");
        }
        let fine = json!({"threshold": -3.75});
        assert_eq!(design("reacher", Method::Bpg, fine), across);
        let mc = at("arm7", Method::Mc, json!({})).0;
        assert_eq!(mc.leaves()["design"], "random");
    }

    #[test]
    fn a_default_past_design_gives_way_to_the_flags_it_cannot_run_with() {
        let past = |c: &TrainConfig| leaf(c, "past_design").and_then(|v| v.as_u64());
        for flags in [
            json!({"reuse": 5}),
            json!({"stop_error": 0.3}),
            json!({"exploration": "action"}),
            json!({"bq_model": 2, "start_kernel": 0.5}),
        ] {
            let (c, changed) = at("arm7", Method::OffBpg, flags.clone());
            assert_eq!(past(&c), Some(0), "{flags}");
            assert!(
                changed.contains(&"past_design".to_string()),
                "{flags} {changed:?}"
            );
        }
        let (c, changed) = at("arm7", Method::OffBpg, json!({"kl": 1.0}));
        assert_eq!((past(&c), changed.len()), (Some(14), 0));
        // given as a flag it stays, and the conflict is an error naming it
        let mut c = TrainConfig::defaults("arm7", Method::OffBpg).unwrap();
        let flags = json!({"past_design": 14, "reuse": 5});
        let flags = flags.as_object().unwrap();
        c.overlay(flags, true).unwrap();
        c.apply_flag_dependent_defaults(flags).unwrap();
        let err = c.validate().unwrap_err().to_string();
        assert!(
            err.contains("--past-design") && err.contains("--reuse"),
            "{err}"
        );
    }

    #[test]
    fn a_default_passive_design_gives_way_to_the_flags_it_cannot_run_with() {
        let design =
            |c: &TrainConfig| leaf(c, "passive_design").and_then(|v| v.as_str().map(String::from));
        let across = Some("mirrored-orthogonal-across-batches".to_string());
        for flags in [
            json!({"reuse": 5}),
            json!({"stop_error": 0.3}),
            json!({"exploration": "action"}),
        ] {
            let (c, changed) = at("arm7", Method::Bpg, flags.clone());
            assert_eq!(design(&c).as_deref(), Some("random"), "{flags}");
            assert!(
                changed.contains(&"passive_design".to_string()),
                "{flags} {changed:?}"
            );
        }
        let (c, changed) = at("arm7", Method::Bpg, json!({"kl": 1.0}));
        assert_eq!((design(&c), changed.len()), (across, 0));
        // given as a flag it stays, and the conflict is an error naming it
        let mut c = TrainConfig::defaults("arm7", Method::Bpg).unwrap();
        let flags = json!({"passive_design": "mirrored-orthogonal", "reuse": 5});
        let flags = flags.as_object().unwrap();
        c.overlay(flags, true).unwrap();
        c.apply_flag_dependent_defaults(flags).unwrap();
        let err = c.validate().unwrap_err().to_string();
        assert!(
            err.contains("--passive-design") && err.contains("--reuse"),
            "{err}"
        );
    }

    #[test]
    fn a_fine_bar_lays_its_defaults_under_the_flags() {
        let (c, changed) = at("reacher", Method::OffBpg, json!({"threshold": -3.75}));
        assert!(
            c.run.shared_starts && radii(&c) == Some(true),
            "{changed:?}"
        );
        // off-bpg keeps its batches of 5 there; its KL bound of 0.3 becomes 0.2
        assert_eq!(changed, ["shared_starts", "random_radii", "kl"]);
        let kl = |c: &TrainConfig| leaf(c, "kl")?.as_f64();
        let samples = |c: &TrainConfig| leaf(c, "samples")?.as_f64();
        assert_eq!((samples(&c), kl(&c)), (Some(5.0), Some(0.2)));
        let c = at("reacher", Method::OffBpg, json!({})).0;
        assert_eq!((samples(&c), kl(&c)), (Some(5.0), Some(0.3)));
        // bpg has no radii to set; its batches of 5 at KL 0.3 of the default bar become 6 at
        // 0.2
        let c = at("reacher", Method::Bpg, json!({})).0;
        assert_eq!((samples(&c), kl(&c)), (Some(5.0), Some(0.3)));
        let (c, changed) = at("reacher", Method::Bpg, json!({"threshold": -4.0}));
        assert!(c.run.shared_starts && radii(&c).is_none());
        assert_eq!((samples(&c), kl(&c)), (Some(6.0), Some(0.2)));
        assert_eq!(changed, ["shared_starts", "kl", "samples"]);
        let (c, changed) = at(
            "reacher",
            Method::Bpg,
            json!({"threshold": -4.0, "kl": 0.15}),
        );
        assert!(
            kl(&c) == Some(0.15) && changed == ["shared_starts", "samples"],
            "{changed:?}"
        );
        // off-bpg-se goes back to its batches of 5 at 0.05 there, and a flag given still wins
        let (c, changed) = at("reacher", Method::OffBpgSe, json!({"threshold": -3.75}));
        assert_eq!((samples(&c), kl(&c)), (Some(5.0), Some(0.05)));
        assert_eq!(changed, ["shared_starts", "kl", "samples"]);
        let (c, _) = at(
            "reacher",
            Method::OffBpgSe,
            json!({"threshold": -3.75, "samples": 4}),
        );
        assert_eq!((samples(&c), kl(&c)), (Some(4.0), Some(0.05)));
        // below the cut, without a threshold, or on a task without a fine bar: nothing
        for (env, flags) in [
            ("reacher", json!({"threshold": -5.0})),
            ("reacher", json!({})),
            ("pendulum", json!({"threshold": 990.0})),
            ("arm7", json!({"threshold": -20.0})),
        ] {
            let (c, changed) = at(env, Method::OffBpg, flags.clone());
            // arm7 shares starts at any bar, as its own default
            let own = env == "arm7";
            assert!(
                changed.is_empty() && c.run.shared_starts == own,
                "{env} {flags}"
            );
        }
        // a flag given wins, and so does one that excludes the default
        let (c, _) = at(
            "reacher",
            Method::OffBpg,
            json!({"threshold": -3.75, "shared_starts": false, "random_radii": false}),
        );
        assert!(!c.run.shared_starts && radii(&c) == Some(false));
        let (c, changed) = at(
            "reacher",
            Method::Bpg,
            json!({"threshold": -3.75, "stratified_starts": true}),
        );
        assert!(!c.run.shared_starts && c.run.stratified_starts);
        assert_eq!(changed, ["kl", "samples"]);
        let (c, changed) = at(
            "reacher",
            Method::OffBpg,
            json!({"threshold": -3.75, "bq_model": 2, "start_kernel": 1.0}),
        );
        assert!(!c.run.shared_starts && changed == ["random_radii", "kl"]);
        let (c, changed) = at(
            "reacher",
            Method::OffBpg,
            json!({"threshold": -3.75, "pick_shape": "three-level"}),
        );
        assert!(radii(&c) == Some(false) && changed == ["shared_starts", "kl"]);
    }

    #[test]
    fn arm7_and_user_arms_share_starts_by_default_and_give_way_to_other_start_designs() {
        let shared = |c: &TrainConfig| c.run.shared_starts;
        for m in [Method::OffBpg, Method::Bpg, Method::Mc, Method::CmaEs] {
            let (c, changed) = at("arm7", m, json!({}));
            assert!(shared(&c) && changed.is_empty(), "{m:?}");
            assert!(!shared(&at("reacher", m, json!({})).0), "{m:?}");
            let (c, changed) = at("arm7", m, json!({"shared_starts": false}));
            assert!(!shared(&c) && changed.is_empty(), "{m:?}");
        }
        // cma-es has no paired design
        for m in [Method::OffBpg, Method::Bpg, Method::Mc] {
            for flags in [
                json!({"stratified_starts": true}),
                json!({"paired_starts": true}),
            ] {
                let (c, changed) = at("arm7", m, flags.clone());
                assert!(!shared(&c) && changed == ["shared_starts"], "{m:?} {flags}");
            }
        }
        let (c, changed) = at(
            "arm7",
            Method::OffBpg,
            json!({"bq_model": 2, "start_kernel": 0.5}),
        );
        // (and off-bpg's past design, which the start model plans without)
        assert!(!shared(&c) && changed == ["shared_starts", "past_design"]);
        // given with a design it excludes, the flag is kept and the pair refused by name
        let flags = json!({"shared_starts": true, "stratified_starts": true});
        let flags = flags.as_object().unwrap();
        let mut c = TrainConfig::defaults("arm7", Method::Bpg).unwrap();
        c.overlay(flags, true).unwrap();
        assert!(c.apply_flag_dependent_defaults(flags).unwrap().is_empty());
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("--stratified-starts"), "{err}");
        // the methods not measured with it keep their own starts
        for m in [Method::OffBpgSe, Method::Ars] {
            assert!(!shared(&at("arm7", m, json!({})).0), "{m:?}");
        }
        // arm7's batches: 7 for off-bpg and bpg, the task's 5 for mc
        let samples = |env, m| at(env, m, json!({})).0.leaves()["samples"].clone();
        assert_eq!(samples("arm7", Method::OffBpg), json!(7));
        assert_eq!(samples("arm7", Method::Bpg), json!(7));
        assert_eq!(samples("arm7", Method::Mc), json!(5));
        // a user's arm: the methods arm7 shares starts for share them (off-bpg-se and ars
        // are not measured there), and off-bpg's batches are 7
        for m in [Method::OffBpg, Method::Bpg, Method::Mc] {
            assert!(shared(&at("reach", m, json!({})).0), "{m:?}");
            let (c, changed) = at("reach", m, json!({"paired_starts": true}));
            assert!(!shared(&c) && changed == ["shared_starts"], "{m:?}");
        }
        assert!(shared(&at("reach", Method::CmaEs, json!({})).0));
        for m in [Method::OffBpgSe, Method::Ars] {
            assert!(!shared(&at("reach", m, json!({})).0), "{m:?}");
        }
        assert_eq!(samples("reach", Method::OffBpg), json!(7));
        assert_eq!(samples("reach", Method::Bpg), json!(5));
    }

    #[test]
    fn the_reacher_and_the_arms_take_the_diagonal_servo_and_give_way_to_flags_that_exclude_it() {
        let class = |c: &TrainConfig| leaf(c, "policy");
        let diag = Some(json!("diagonal-servo"));
        let linear = Some(json!("linear"));
        for env in ["reacher", "arm7", "reach"] {
            for m in [Method::OffBpg, Method::Bpg, Method::Mc, Method::CmaEs] {
                let (c, changed) = at(env, m, json!({}));
                assert!(class(&c) == diag && changed.is_empty(), "{env} {m:?}");
            }
            for flags in [
                json!({"exploration": "action"}),
                json!({"features": "raw-bias"}),
                json!({"normalise_features": true}),
            ] {
                let (c, changed) = at(env, Method::Bpg, flags.clone());
                // bpg's orthogonal design draws controllers, so it gives way to actions too
                let want: &[&str] = if flags.get("exploration").is_some() {
                    &["policy", "passive_design"]
                } else {
                    &["policy"]
                };
                assert!(class(&c) == linear && changed == want, "{env} {flags}");
            }
            // a class given is kept: with action exploration it is refused by name
            let flags = json!({"policy": "diagonal-servo", "exploration": "action"});
            let flags = flags.as_object().unwrap();
            let mut c = TrainConfig::defaults(env, Method::Bpg).unwrap();
            c.overlay(flags, true).unwrap();
            let changed = c.apply_flag_dependent_defaults(flags).unwrap();
            assert_eq!(changed, ["passive_design"]);
            let err = c.validate().unwrap_err().to_string();
            assert!(err.contains("--policy"), "{err}");
        }
        assert_eq!(class(&at("pendulum", Method::OffBpg, json!({})).0), linear);
        // ars is linear and has no class to choose
        assert_eq!(class(&at("reacher", Method::Ars, json!({})).0), None);
    }

    #[test]
    fn the_pendulums_feature_normaliser_gives_way_to_flags_that_exclude_it() {
        let norm = |c: &TrainConfig| leaf(c, "normalise_features")?.as_bool();
        for m in [Method::OffBpg, Method::Bpg, Method::Mc] {
            let (c, changed) = at("pendulum", m, json!({}));
            assert!(norm(&c) == Some(true) && changed.is_empty(), "{m:?}");
            assert_eq!(norm(&at("reacher", m, json!({})).0), Some(false), "{m:?}");
            let (c, changed) = at("pendulum", m, json!({"exploration": "action"}));
            let want: &[&str] = if m == Method::Bpg {
                &["normalise_features", "passive_design"]
            } else {
                &["normalise_features"]
            };
            assert!(norm(&c) == Some(false) && changed == want, "{m:?}");
        }
        for flags in [json!({"reuse": 5}), json!({"policy": "tanh-servo"})] {
            let (c, changed) = at("pendulum", Method::OffBpg, flags.clone());
            assert!(
                norm(&c) == Some(false) && changed == ["normalise_features"],
                "{flags}"
            );
        }
        // given, the flag is kept, and the combination is refused by name
        let flags = json!({"reuse": 5, "normalise_features": true});
        let flags = flags.as_object().unwrap();
        let mut c = TrainConfig::defaults("pendulum", Method::OffBpg).unwrap();
        c.overlay(flags, true).unwrap();
        assert!(c.apply_flag_dependent_defaults(flags).unwrap().is_empty());
        let err = c.validate().unwrap_err().to_string();
        assert!(
            err.contains("--normalise-features") && err.contains("--reuse"),
            "{err}"
        );
        // off-bpg-se reuses past rollouts by default, so it keeps raw features; cma-es has no
        // exploration or reuse to exclude them; ars always normalises and has no such leaf
        assert_eq!(
            norm(&at("pendulum", Method::OffBpgSe, json!({})).0),
            Some(false)
        );
        assert_eq!(
            norm(&at("pendulum", Method::CmaEs, json!({})).0),
            Some(true)
        );
        assert_eq!(
            norm(&at("reacher", Method::CmaEs, json!({})).0),
            Some(false)
        );
        assert_eq!(norm(&at("pendulum", Method::Ars, json!({})).0), None);
    }

    #[test]
    fn passive_picks_refuse_the_active_samplers_flags_by_name() {
        // every leaf of the sampler's settings, read from the settings themselves
        let keys = sampler_keys();
        assert_eq!(keys.len(), 7, "{keys:?}");
        for (key, value, flag) in [
            ("trust_region", json!(2.0), "--trust-region"),
            ("sampler_starts", json!(16), "--sampler-starts"),
            ("start_pool", json!(4), "--start-pool"),
        ] {
            let mut flags = Map::new();
            flags.insert("passive_picks".into(), json!(true));
            flags.insert(key.into(), value);
            let mut c = TrainConfig::defaults("reacher", Method::OffBpgSe).unwrap();
            c.overlay(&flags, true).unwrap();
            let err = c.apply_flag_dependent_defaults(&flags).unwrap_err();
            let err = err.to_string();
            assert!(
                err.contains(flag) && err.contains("--passive-picks"),
                "{err}"
            );
        }
        // the same flags with the active picks, and the passive picks alone, are accepted
        let (c, _) = at("reacher", Method::OffBpgSe, json!({"trust_region": 2.0}));
        assert_eq!(leaf(&c, "trust_region"), Some(json!(2.0)));
        let (c, _) = at("reacher", Method::OffBpgSe, json!({"passive_picks": true}));
        assert_eq!(leaf(&c, "passive_picks"), Some(json!(true)));
    }
}
