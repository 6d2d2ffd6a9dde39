//! Every estimator describes itself here, once: its name ([`Method`]), its settings type (a
//! variant of [`MethodSettings`]), its flags (a group of [`MethodArgs`]) and its defaults (a
//! row of [`REGISTRY`]). The configuration, the trainer and the command line (`train`,
//! `compare`) all ask this file; adding an estimator is one new file in this folder (the
//! estimator, its settings type implementing [`MethodConfig`], and any flags of its own) plus
//! its variant, arm and row here.

use std::fmt;
use std::str::FromStr;

use policy::{Normaliser, PolicyState};
use serde::{Deserialize, Serialize};

use super::ars::{ArsArgs, ArsSettings};
use super::bpg::{self, BpgArgs, BpgSettings, OffBpgArgs, OffBpgSettings};
use super::bq::BqArgs;
use super::cmaes::{CmaEsArgs, CmaEsSettings};
use super::mc::{McArgs, McSettings};
use super::method::MethodConfig;
use super::reuse::ReuseArgs;
use super::sampler::SamplerArgs;
use super::se::{SeArgs, SeSettings};
use super::{BatchArgs, Estimator};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::update::{UpdateArgs, UpdateSettings};
use crate::vocab::Exploration;

/// The gradient estimators (`--method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Off-policy BPG: Bayesian quadrature with every sample picked by the active sampler.
    OffBpg,
    /// Passive BPG: Bayesian quadrature on samples drawn from the policy.
    Bpg,
    /// Monte-Carlo policy gradient with a baseline (PGPE / REINFORCE).
    Mc,
    /// Augmented random search (ARS V2-t).
    Ars,
    /// Off-BPG with a squared-exponential kernel over the controller parameters and the
    /// gradient-covariance (GIBO) acquisition (parameter exploration only).
    OffBpgSe,
    /// CMA-ES over the controller weights, one rollout per candidate (its own step size and
    /// covariance; the estimate is the step of the mean).
    CmaEs,
}

impl Method {
    /// All methods, in the order `compare` runs them.
    pub const ALL: [Method; 6] = [
        Method::OffBpg,
        Method::Bpg,
        Method::Mc,
        Method::Ars,
        Method::OffBpgSe,
        Method::CmaEs,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Method::OffBpg => "off-bpg",
            Method::Bpg => "bpg",
            Method::Mc => "mc",
            Method::Ars => "ars",
            Method::OffBpgSe => "off-bpg-se",
            Method::CmaEs => "cma-es",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = TrainError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| TrainError::UnknownMethod {
                name: s.to_string(),
                known: Method::ALL.map(Method::name).join(", "),
            })
    }
}

/// The settings of one method: a variant per method, each its own type (serialised with the
/// method's name as `"method"` beside the type's fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "kebab-case")]
pub enum MethodSettings {
    OffBpg(OffBpgSettings),
    Bpg(BpgSettings),
    Mc(McSettings),
    Ars(ArsSettings),
    OffBpgSe(SeSettings),
    CmaEs(CmaEsSettings),
}

impl fmt::Display for MethodSettings {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl MethodSettings {
    /// The method's command-line name.
    pub fn name(&self) -> &'static str {
        self.method().name()
    }

    /// The settings as the trait every method's type implements.
    pub fn get(&self) -> &dyn MethodConfig {
        match self {
            MethodSettings::OffBpg(s) => s,
            MethodSettings::Bpg(s) => s,
            MethodSettings::Mc(s) => s,
            MethodSettings::Ars(s) => s,
            MethodSettings::OffBpgSe(s) => s,
            MethodSettings::CmaEs(s) => s,
        }
    }

    fn get_mut(&mut self) -> &mut dyn MethodConfig {
        match self {
            MethodSettings::OffBpg(s) => s,
            MethodSettings::Bpg(s) => s,
            MethodSettings::Mc(s) => s,
            MethodSettings::Ars(s) => s,
            MethodSettings::OffBpgSe(s) => s,
            MethodSettings::CmaEs(s) => s,
        }
    }

    /// Which method.
    pub fn method(&self) -> Method {
        match self {
            MethodSettings::OffBpg(_) => Method::OffBpg,
            MethodSettings::Bpg(_) => Method::Bpg,
            MethodSettings::Mc(_) => Method::Mc,
            MethodSettings::Ars(_) => Method::Ars,
            MethodSettings::OffBpgSe(_) => Method::OffBpgSe,
            MethodSettings::CmaEs(_) => Method::CmaEs,
        }
    }

    /// The method's defaults on a task with `defaults`.
    pub fn defaults(method: Method, defaults: &EnvDefaults) -> Self {
        (spec(method).defaults)(defaults)
    }

    /// Rollouts one update uses.
    pub fn batch(&self) -> usize {
        self.get().batch()
    }

    /// Where the exploration noise enters.
    pub fn exploration(&self) -> Exploration {
        self.get().exploration()
    }

    /// The policy update (None for a method whose estimate is the step, ARS and CMA-ES).
    pub fn update(&self) -> Option<&UpdateSettings> {
        self.get().update()
    }

    /// The policy update, to change it (a task's tuning).
    pub fn update_mut(&mut self) -> Option<&mut UpdateSettings> {
        self.get_mut().update_mut()
    }

    /// Every field's bounds (the method's own `validate`).
    pub fn validate(&self) -> Result<(), TrainError> {
        self.get().validate()
    }

    /// The estimator for validated settings.
    pub fn build(&self) -> Box<dyn Estimator> {
        self.get().build()
    }

    /// The starting policy for a task with `action_dim` actions and `feature_dim` features.
    pub fn initial_policy(
        &self,
        action_dim: usize,
        feature_dim: usize,
        bias: Option<usize>,
    ) -> PolicyState {
        let s = self.get();
        let Some(update) = s.update() else {
            // ars, and cma-es with normalised features: a linear mean and a normaliser.
            if s.normalises_features() {
                return PolicyState::ars(action_dim, feature_dim, bias);
            }
            // A method whose estimate is the step keeps its own search distribution (CMA-ES's
            // σ and C): the policy is the mean alone, without exploration stds.
            let mut p = PolicyState::parameter_class(s.policy(), action_dim, feature_dim, 1.0);
            p.log_std.clear();
            return p;
        };
        let init_std = update.init_std;
        let mut p = match s.exploration() {
            Exploration::Parameter => {
                PolicyState::parameter_class(s.policy(), action_dim, feature_dim, init_std)
            }
            Exploration::Action => PolicyState::action(action_dim, feature_dim, init_std),
        };
        if s.normalises_features() {
            p.normaliser = Some(Normaliser::new(feature_dim, bias));
        }
        p
    }
}

/// The flags of every method's settings, one group per settings type (flattened into
/// `train` and `compare`).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
pub struct MethodArgs {
    #[command(flatten)]
    pub batch: BatchArgs,
    #[command(flatten)]
    pub update: UpdateArgs,
    #[command(flatten)]
    pub bq: BqArgs,
    #[command(flatten)]
    pub reuse: ReuseArgs,
    #[command(flatten)]
    pub sampler: SamplerArgs,
    #[command(flatten)]
    pub off_bpg: OffBpgArgs,
    #[command(flatten)]
    pub bpg: BpgArgs,
    #[command(flatten)]
    pub mc: McArgs,
    #[command(flatten)]
    pub ars: ArsArgs,
    #[command(flatten)]
    pub se: SeArgs,
    #[command(flatten)]
    pub cma_es: CmaEsArgs,
}

/// What the rest of the crate knows about one estimator besides its settings.
pub struct EstimatorSpec {
    pub method: Method,
    /// Its default settings on a task.
    pub defaults: fn(&EnvDefaults) -> MethodSettings,
}

/// The estimators, in the order `compare` runs them.
pub static REGISTRY: [EstimatorSpec; 6] = [
    EstimatorSpec {
        method: Method::OffBpg,
        defaults: |d| MethodSettings::OffBpg(bpg::off_bpg_defaults(d)),
    },
    EstimatorSpec {
        method: Method::Bpg,
        defaults: |d| MethodSettings::Bpg(bpg::bpg_defaults(d)),
    },
    EstimatorSpec {
        method: Method::Mc,
        defaults: |d| MethodSettings::Mc(McSettings::defaults(d)),
    },
    EstimatorSpec {
        method: Method::Ars,
        defaults: |d| MethodSettings::Ars(ArsSettings::defaults(d)),
    },
    EstimatorSpec {
        method: Method::OffBpgSe,
        defaults: |d| MethodSettings::OffBpgSe(SeSettings::defaults(d)),
    },
    EstimatorSpec {
        method: Method::CmaEs,
        defaults: |d| MethodSettings::CmaEs(CmaEsSettings::defaults(d)),
    },
];

/// The entry of `method`.
pub fn spec(method: Method) -> &'static EstimatorSpec {
    REGISTRY
        .iter()
        .find(|s| s.method == method)
        .expect("every Method has a registry entry (checked by a test)")
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use crate::tasks::TASKS;

    #[test]
    fn every_method_has_one_entry_and_its_defaults_build_on_every_task() {
        for m in Method::ALL {
            assert_eq!(REGISTRY.iter().filter(|s| s.method == m).count(), 1, "{m}");
            assert_eq!(spec(m).method, m);
        }
        let order: Vec<Method> = REGISTRY.iter().map(|s| s.method).collect();
        assert_eq!(order, Method::ALL);
        for t in &TASKS {
            for s in &REGISTRY {
                let c = TrainConfig::defaults(t.name, s.method).unwrap();
                assert_eq!(c.method(), s.method);
                c.validate().unwrap();
                assert_eq!(c.method.build().name(), s.method.name());
            }
        }
    }

    #[test]
    fn explorations_are_what_each_settings_type_allows() {
        // ars and cma-es have no exploration to choose (their candidates are controllers);
        // off-bpg-se runs in parameter exploration only.
        for m in Method::ALL {
            let mut c = TrainConfig::defaults("pendulum", m).unwrap();
            // the pendulum's normaliser and bpg's passive design need parameter exploration
            c.set_if_applies("normalise_features", false);
            c.set_if_applies(
                "passive_design",
                crate::estimator::design::PassiveDesign::Random,
            );
            let has = c.set("exploration", Exploration::Action).is_ok();
            assert_eq!(has, !matches!(m, Method::Ars | Method::CmaEs), "{m}");
            if has {
                let ok = c.validate().is_ok();
                assert_eq!(ok, m != Method::OffBpgSe, "{m}");
                if !ok {
                    let err = c.validate().unwrap_err();
                    assert!(matches!(err, TrainError::Unsupported { .. }), "{err}");
                }
            }
        }
    }

    #[test]
    fn settings_serialise_with_the_method_name_beside_their_fields() {
        let c = TrainConfig::defaults("reacher", Method::OffBpgSe).unwrap();
        let v = serde_json::to_value(&c.method).unwrap();
        assert_eq!(v["method"], "off-bpg-se");
        assert_eq!(v["reuse"]["reuse"], 100);
        let back: MethodSettings = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(back, c.method);
        // An unknown method, or a field of another method's type, is refused.
        let mut w = v.clone();
        w["method"] = "sgd".into();
        assert!(serde_json::from_value::<MethodSettings>(w).is_err());
        let mut w = v;
        w["random_radii"] = true.into();
        assert!(serde_json::from_value::<MethodSettings>(w).is_err());
    }
}
