//! Monte-Carlo policy gradient with a baseline: PGPE in parameter space, REINFORCE in action
//! space. g = (1/M) Σ R̃_i u_i with the batch's standardised returns R̃ (mean baseline).
//!
//! In parameter space the batch is drawn by one of the passive designs of
//! [`super::design`] (`--design`): from the policy, or as mirrored orthogonal pairs within a
//! batch or carried across batches, the baselines for what Bayesian quadrature's choice adds
//! beyond orthogonality.

use serde::{Deserialize, Serialize};

use super::design::PassiveDesign;
use super::method::MethodConfig;
use super::{
    batch_returns, combine, passive_plan, score_batch, BatchSettings, Estimate, Estimator, Needs,
    Outcome, PlanCtx, Planned,
};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::update::UpdateSettings;
use crate::vocab::Exploration;

/// `mc`: its batch, its update and its design.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct McSettings {
    pub batch: BatchSettings,
    pub update: UpdateSettings,
    /// How the batch's exploration is drawn in parameter exploration (absent in configs
    /// written before it existed: random).
    #[serde(default)]
    pub design: PassiveDesign,
}

/// The flags of [`McSettings`].
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Monte-Carlo policy gradient (mc)")]
pub struct McArgs {
    /// How the batch is drawn in parameter exploration: random (from the policy),
    /// mirrored-orthogonal (pairs ±r q of orthonormal directions, radii r ~ χ_n: passive PGPE's
    /// quasi-Monte-Carlo design) or mirrored-orthogonal-across-batches (the same pairs, with
    /// each block of orthonormal directions carried on across consecutive batches, so that
    /// batches of fewer than twice the weights explore complementary directions)
    /// [default: random].
    #[arg(long, value_name = "DESIGN")]
    pub design: Option<PassiveDesign>,
}

impl McSettings {
    /// The defaults of `mc` on a task.
    pub fn defaults(d: &EnvDefaults) -> Self {
        McSettings {
            batch: BatchSettings::of_task(d.samples, d),
            update: UpdateSettings::of_task(d),
            design: PassiveDesign::Random,
        }
    }
}

impl MethodConfig for McSettings {
    fn batch_settings(&self) -> Option<&BatchSettings> {
        Some(&self.batch)
    }
    fn update(&self) -> Option<&UpdateSettings> {
        Some(&self.update)
    }
    fn update_mut(&mut self) -> Option<&mut UpdateSettings> {
        Some(&mut self.update)
    }
    fn validate(&self) -> Result<(), TrainError> {
        self.batch.validate()?;
        self.update.validate()?;
        self.design.validate("--design", self.batch.exploration)
    }
    fn build(&self) -> Box<dyn Estimator> {
        Box::new(MonteCarlo {
            exploration: self.batch.exploration,
            design: self.design,
            paired: self.batch.paired_starts,
            samples: self.batch.samples,
        })
    }
}

/// PGPE / REINFORCE with the batch-mean baseline.
#[derive(Debug, Clone)]
pub struct MonteCarlo {
    exploration: Exploration,
    design: PassiveDesign,
    /// `--paired-starts` ([`PassiveDesign::plan`]).
    paired: bool,
    /// Rollouts per update ([`PassiveDesign::plan`]).
    samples: usize,
}

impl MonteCarlo {
    pub fn new(exploration: Exploration) -> Self {
        MonteCarlo {
            exploration,
            design: PassiveDesign::Random,
            paired: false,
            samples: 0,
        }
    }
}

impl Estimator for MonteCarlo {
    fn name(&self) -> &'static str {
        "mc"
    }

    fn needs(&self) -> Needs {
        Needs {
            score: self.exploration == Exploration::Action,
            ..Needs::default()
        }
    }

    fn plan(&mut self, ctx: &PlanCtx<'_>) -> Result<Vec<Planned>, TrainError> {
        if self.exploration != Exploration::Parameter {
            return Ok(passive_plan(ctx));
        }
        Ok(self.design.plan(ctx, self.samples, self.paired))
    }

    fn estimate(
        &mut self,
        ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
    ) -> Result<Estimate, TrainError> {
        let batch = score_batch(ctx.policy, plan, outcomes, super::ACTION_DAMPING)?;
        let r = batch_returns(outcomes, ctx.start_block);
        let m = r.len().max(1) as f64;
        let c: Vec<f64> = r.iter().map(|v| v / m).collect();
        Ok(combine(&batch, &c, None, None))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_design_needs_parameter_exploration_and_reads_from_older_configs() {
        let mut c = crate::TrainConfig::defaults("pendulum", crate::Method::Mc).unwrap();
        // the pendulum's normaliser needs parameter exploration
        c.set("normalise_features", false).unwrap();
        c.set("design", PassiveDesign::MirroredOrthogonal).unwrap();
        c.validate().unwrap();
        c.set("exploration", Exploration::Action).unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("--design"));
        c.set("design", PassiveDesign::MirroredOrthogonalAcrossBatches)
            .unwrap();
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("--design") && err.contains("mirrored-orthogonal-across-batches"));
        // a config written before the design existed is random
        let mut v = serde_json::to_value(&c).unwrap();
        v["method"].as_object_mut().unwrap().remove("design");
        let back: crate::TrainConfig = serde_json::from_value(v).unwrap();
        let crate::MethodSettings::Mc(m) = back.method else {
            unreachable!()
        };
        assert_eq!(m.design, PassiveDesign::Random);
    }
}
