//! Monte-Carlo policy gradient with a baseline: PGPE in parameter space, REINFORCE in action
//! space. g = (1/M) Σ R̃_i u_i with the batch's standardised returns R̃ (mean baseline).
//!
//! In parameter space the batch is drawn from the policy (`--design random`) or as mirrored,
//! orthogonal directions with χ-distributed radii (`--design mirrored-orthogonal`): pairs
//! ±r_k q_k, the q_k orthonormal in blocks of n (Gram–Schmidt of Gaussian vectors) and each r_k
//! the length of an independent N(0, I_n) draw. Every ε is then still N(0, I) on its own, so the
//! estimate is unbiased, while the batch covers the directions evenly: the passive
//! quasi-Monte-Carlo design, the baseline for what Bayesian quadrature's choice adds beyond
//! orthogonality.

use serde::{Deserialize, Serialize};

use super::method::MethodConfig;
use super::{
    active_parameter_plan, batch_returns, combine, mark_pairs, pair_up, passive_plan, score_batch,
    BatchSettings, Estimate, Estimator, Needs, Outcome, PlanCtx, Planned,
};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::seeds::{stream, Purpose};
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
    pub design: McDesign,
}

/// How `mc` draws the ε of a batch (parameter exploration).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum McDesign {
    /// Independent draws from the policy.
    #[default]
    Random,
    /// Mirrored pairs ±r q of orthonormal directions q with χ_n radii r.
    MirroredOrthogonal,
}

/// The flags of [`McSettings`].
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Monte-Carlo policy gradient (mc)")]
pub struct McArgs {
    /// How the batch is drawn in parameter exploration: random (from the policy) or
    /// mirrored-orthogonal (pairs ±r q of orthonormal directions, radii r ~ χ_n: passive PGPE's
    /// quasi-Monte-Carlo design) [default: random].
    #[arg(long, value_name = "DESIGN")]
    pub design: Option<McDesign>,
}

/// `count` exploration vectors of `n` coordinates: mirrored pairs ±r q, the q orthonormal in
/// blocks of `n`, each r the length of an independent N(0, I_n) draw (an odd count ends with
/// an unpaired +r q).
pub fn mirrored_orthogonal(n: usize, count: usize, rng: &mut impl rand::Rng) -> Vec<Vec<f64>> {
    use rand_distr::{Distribution, StandardNormal};
    let gauss = |rng: &mut dyn rand::RngCore| -> Vec<f64> {
        (0..n).map(|_| StandardNormal.sample(&mut *rng)).collect()
    };
    let mut out = Vec::with_capacity(count);
    let mut block: Vec<Vec<f64>> = Vec::new();
    while out.len() < count {
        if block.len() == n {
            block.clear();
        }
        // the next direction: a Gaussian draw made orthogonal to the block (Gram–Schmidt)
        let mut q = gauss(rng);
        for b in &block {
            let d: f64 = q.iter().zip(b).map(|(x, y)| x * y).sum();
            q.iter_mut().zip(b).for_each(|(x, y)| *x -= d * y);
        }
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm.is_nan() || norm <= 1e-12 {
            continue;
        }
        q.iter_mut().for_each(|x| *x /= norm);
        block.push(q.clone());
        let r = gauss(rng).iter().map(|x| x * x).sum::<f64>().sqrt();
        let e: Vec<f64> = q.iter().map(|x| r * x).collect();
        out.push(e.iter().map(|x| -x).collect());
        out.push(e);
    }
    // the pair's + first, then its mirror
    for pair in out.chunks_mut(2) {
        pair.swap(0, 1);
    }
    out.truncate(count);
    out
}

impl McSettings {
    /// The defaults of `mc` on a task.
    pub fn defaults(d: &EnvDefaults) -> Self {
        McSettings {
            batch: BatchSettings::of_task(d.samples, d),
            update: UpdateSettings::of_task(d),
            design: McDesign::Random,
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
        if self.design != McDesign::Random && self.batch.exploration != Exploration::Parameter {
            return Err(TrainError::invalid(
                "--design",
                "mirrored-orthogonal",
                "the design draws controllers: it needs parameter exploration",
            ));
        }
        Ok(())
    }
    fn build(&self) -> Box<dyn Estimator> {
        Box::new(MonteCarlo {
            exploration: self.batch.exploration,
            design: self.design,
            paired: self.batch.paired_starts,
        })
    }
}

/// PGPE / REINFORCE with the batch-mean baseline.
#[derive(Debug, Clone)]
pub struct MonteCarlo {
    exploration: Exploration,
    design: McDesign,
    /// `--paired-starts`: mirrored pairs, each on a start of its own (the random design
    /// mirrors every other draw; the mirrored-orthogonal design is made of pairs already).
    paired: bool,
}

impl MonteCarlo {
    pub fn new(exploration: Exploration) -> Self {
        MonteCarlo {
            exploration,
            design: McDesign::Random,
            paired: false,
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
        if self.design == McDesign::Random {
            let mut plan = passive_plan(ctx);
            if self.paired {
                pair_up(ctx.policy, &mut plan);
            }
            return Ok(plan);
        }
        let mut rng = stream(ctx.seed, Purpose::Explore, ctx.first_episode);
        let eps = mirrored_orthogonal(ctx.policy.n_weights(), ctx.count, &mut rng);
        let mut plan = active_parameter_plan(ctx.policy, eps);
        // drawn by a fixed rule, not chosen by a sampler
        plan.iter_mut().for_each(|p| p.active = false);
        if self.paired {
            mark_pairs(&mut plan);
        }
        Ok(plan)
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
    fn mirrored_orthogonal_pairs_are_mirrors_orthogonal_and_chi_long() {
        let n = 4;
        let mut rng = stream(3, Purpose::Explore, 0);
        let e = mirrored_orthogonal(n, 9, &mut rng);
        assert_eq!(e.len(), 9);
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        for k in 0..4 {
            let (a, b) = (&e[2 * k], &e[2 * k + 1]);
            assert!(
                a.iter().zip(b).all(|(x, y)| (x + y).abs() < 1e-15),
                "pair {k}"
            );
        }
        // the first n pairs' directions are orthogonal to each other
        for i in 0..4 {
            for j in 0..i {
                let c = dot(&e[2 * i], &e[2 * j]);
                assert!(c.abs() < 1e-9, "pairs {i} and {j}: {c}");
            }
        }
        // radii r ~ χ_n: E r² = n over many pairs; every coordinate N(0, 1) on its own
        let mut rng = stream(4, Purpose::Explore, 0);
        let many = mirrored_orthogonal(n, 40_000, &mut rng);
        let mean_r2 = many.iter().map(|v| dot(v, v)).sum::<f64>() / many.len() as f64;
        assert!((mean_r2 - n as f64).abs() < 0.1, "E r² = {mean_r2}");
        let var0 = many.iter().map(|v| v[0] * v[0]).sum::<f64>() / many.len() as f64;
        assert!((var0 - 1.0).abs() < 0.05, "Var ε_0 = {var0}");
    }

    #[test]
    fn the_design_needs_parameter_exploration_and_reads_from_older_configs() {
        let mut c = crate::TrainConfig::defaults("pendulum", crate::Method::Mc).unwrap();
        // the pendulum's normaliser needs parameter exploration
        c.set("normalise_features", false).unwrap();
        c.set("design", McDesign::MirroredOrthogonal).unwrap();
        c.validate().unwrap();
        c.set("exploration", Exploration::Action).unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("--design"));
        // a config written before the design existed is random
        let mut v = serde_json::to_value(&c).unwrap();
        v["method"].as_object_mut().unwrap().remove("design");
        let back: crate::TrainConfig = serde_json::from_value(v).unwrap();
        let crate::MethodSettings::Mc(m) = back.method else {
            unreachable!()
        };
        assert_eq!(m.design, McDesign::Random);
    }
}
