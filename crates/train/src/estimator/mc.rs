//! Monte-Carlo policy gradient with a baseline: PGPE in parameter space, REINFORCE in action
//! space. g = (1/M) Σ R̃_i u_i with the batch's standardised returns R̃ (mean baseline).

use super::{
    batch_returns, combine, passive_plan, score_batch, Estimate, Estimator, Needs, Outcome,
    PlanCtx, Planned,
};
use crate::config::Exploration;
use crate::error::TrainError;

/// PGPE / REINFORCE with the batch-mean baseline.
#[derive(Debug, Clone)]
pub struct MonteCarlo {
    exploration: Exploration,
}

impl MonteCarlo {
    pub fn new(exploration: Exploration) -> Self {
        MonteCarlo { exploration }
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
        Ok(passive_plan(ctx))
    }

    fn estimate(
        &mut self,
        ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
    ) -> Result<Estimate, TrainError> {
        let batch = score_batch(ctx.policy, plan, outcomes, super::ACTION_DAMPING)?;
        let r = batch_returns(outcomes);
        let m = r.len().max(1) as f64;
        let c: Vec<f64> = r.iter().map(|v| v / m).collect();
        Ok(combine(&batch, &c, None, None))
    }
}
