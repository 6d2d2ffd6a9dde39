//! Every estimator describes itself here, once: its name, the explorations it allows, the
//! batch sizes it needs, its defaults and its constructor. The configuration, the trainer and
//! the command line (`train`, `compare`) all ask this table; adding an estimator is one new
//! file in this folder plus one entry in [`REGISTRY`].

use policy::PolicyState;

use super::{ars, bpg, bq, mc, reuse, se, Estimator};
use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::vocab::{Exploration, Method};

/// What the rest of the crate knows about one estimator.
pub struct EstimatorSpec {
    pub method: Method,
    /// The exploration modes it can run in.
    pub explorations: &'static [Exploration],
    /// Fewest `--samples` it accepts (2 for a baseline over the batch).
    pub min_samples: usize,
    /// Fewest rollouts a (last, partial) batch needs to make an update.
    pub min_batch: usize,
    /// It keeps past rollouts in its design (`--reuse`, parameter exploration only).
    pub reuse: bool,
    /// It has a BQ model choice (`--bq-model 2`).
    pub bq_models: bool,
    /// It normalises the features itself (ARS V2): the policy carries a normaliser.
    pub normalises_features: bool,
    /// Rollouts one update uses.
    pub batch: fn(&TrainConfig) -> usize,
    /// Its defaults, applied over the task's before any flag.
    pub defaults: fn(&mut TrainConfig),
    /// The estimator for a validated configuration.
    pub build: fn(&TrainConfig) -> Box<dyn Estimator>,
}

const BOTH: &[Exploration] = &[Exploration::Parameter, Exploration::Action];
const PARAMETER: &[Exploration] = &[Exploration::Parameter];

fn samples(c: &TrainConfig) -> usize {
    c.samples
}

fn no_defaults(_: &mut TrainConfig) {}

fn sampler(c: &TrainConfig) -> bpg::SamplerSettings {
    bpg::SamplerSettings {
        trust_region: c.trust_region,
        starts: c.sampler_starts,
        steps: c.sampler_steps,
        tolerance: c.sampler_tolerance,
        memory: c.sampler_memory,
    }
}

/// off-bpg and bpg: with `--reuse` in parameter exploration the reuse variant.
fn build_bq(c: &TrainConfig, active: bool) -> Box<dyn Estimator> {
    let model = bq::BqModel::from_number(c.bq_model);
    if c.reuse > 0 && c.exploration == Exploration::Parameter {
        return Box::new(reuse::ReuseBpg::new(
            model,
            c.bq_noise,
            active.then(|| sampler(c)),
            c.reuse,
        ));
    }
    if active {
        Box::new(
            bpg::Bpg::active(c.exploration, model, c.bq_noise, sampler(c))
                .with_random_radii(c.random_radii),
        )
    } else {
        Box::new(bpg::Bpg::passive(c.exploration, model, c.bq_noise))
    }
}

/// The estimators, in the order `compare` runs them.
pub static REGISTRY: [EstimatorSpec; 5] = [
    EstimatorSpec {
        method: Method::OffBpg,
        explorations: BOTH,
        min_samples: 2,
        min_batch: 1,
        reuse: true,
        bq_models: true,
        normalises_features: false,
        batch: samples,
        defaults: no_defaults,
        build: |c| build_bq(c, true),
    },
    EstimatorSpec {
        method: Method::Bpg,
        explorations: BOTH,
        min_samples: 2,
        min_batch: 1,
        reuse: true,
        bq_models: true,
        normalises_features: false,
        batch: samples,
        defaults: no_defaults,
        build: |c| build_bq(c, false),
    },
    EstimatorSpec {
        method: Method::Mc,
        explorations: BOTH,
        min_samples: 2,
        min_batch: 1,
        reuse: false,
        bq_models: false,
        normalises_features: false,
        batch: samples,
        defaults: no_defaults,
        build: |c| Box::new(mc::MonteCarlo::new(c.exploration)),
    },
    EstimatorSpec {
        method: Method::Ars,
        explorations: PARAMETER,
        min_samples: 1,
        min_batch: 2,
        reuse: false,
        bq_models: false,
        normalises_features: true,
        batch: |c| 2 * c.ars_directions,
        defaults: no_defaults,
        build: |c| {
            Box::new(ars::Ars::new(
                c.ars_directions,
                c.ars_top,
                c.ars_step,
                c.ars_noise,
            ))
        },
    },
    EstimatorSpec {
        method: Method::OffBpgSe,
        explorations: PARAMETER,
        min_samples: 2,
        min_batch: 1,
        reuse: true,
        bq_models: false,
        normalises_features: false,
        batch: samples,
        defaults: se::apply_defaults,
        build: |c| Box::new(se::OffBpgSe::new(se::SeSettings::from_config(c))),
    },
];

/// The estimator for a configuration: the registry's check of the exploration mode, then its
/// constructor.
pub fn build(config: &TrainConfig) -> Result<Box<dyn Estimator>, TrainError> {
    let spec = spec(config.method);
    spec.check_exploration(config.exploration)?;
    Ok((spec.build)(config))
}

/// The entry of `method`.
pub fn spec(method: Method) -> &'static EstimatorSpec {
    REGISTRY
        .iter()
        .find(|s| s.method == method)
        .expect("every Method has a registry entry (checked by a test)")
}

impl EstimatorSpec {
    /// Refuse an exploration mode this estimator cannot run in.
    pub fn check_exploration(&self, exploration: Exploration) -> Result<(), TrainError> {
        if self.explorations.contains(&exploration) {
            Ok(())
        } else {
            Err(TrainError::Unsupported {
                method: self.method.name().into(),
                exploration: exploration.name().into(),
            })
        }
    }

    /// The starting policy for a task with `action_dim` actions and `feature_dim` features.
    pub fn initial_policy(
        &self,
        config: &TrainConfig,
        action_dim: usize,
        feature_dim: usize,
        bias: Option<usize>,
    ) -> PolicyState {
        if self.normalises_features {
            return PolicyState::ars(action_dim, feature_dim, bias);
        }
        match config.exploration {
            Exploration::Parameter => PolicyState::parameter_class(
                config.policy,
                action_dim,
                feature_dim,
                config.init_std,
            ),
            Exploration::Action => PolicyState::action(action_dim, feature_dim, config.init_std),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::TASKS;

    #[test]
    fn every_method_has_one_entry_and_every_entry_builds_on_every_task() {
        for m in Method::ALL {
            assert_eq!(REGISTRY.iter().filter(|s| s.method == m).count(), 1, "{m}");
            assert_eq!(spec(m).method, m);
        }
        let order: Vec<Method> = REGISTRY.iter().map(|s| s.method).collect();
        assert_eq!(order, Method::ALL);
        for t in &TASKS {
            for s in &REGISTRY {
                for &e in s.explorations {
                    let mut c = TrainConfig::defaults(t.name, s.method).unwrap();
                    c.exploration = e;
                    c.validate().unwrap();
                    let est = (s.build)(&c);
                    assert_eq!(est.name(), s.method.name());
                }
            }
        }
    }

    #[test]
    fn explorations_are_enforced_from_the_registry() {
        for s in &REGISTRY {
            for e in Exploration::ALL {
                let mut c = TrainConfig::defaults("pendulum", s.method).unwrap();
                c.exploration = e;
                c.reuse = 0;
                let allowed = s.explorations.contains(&e);
                assert_eq!(c.validate().is_ok(), allowed, "{} {e}", s.method);
                assert_eq!(s.check_exploration(e).is_ok(), allowed);
                if !allowed {
                    let err = c.validate().unwrap_err();
                    assert!(matches!(err, TrainError::Unsupported { .. }), "{err}");
                }
            }
        }
    }
}
