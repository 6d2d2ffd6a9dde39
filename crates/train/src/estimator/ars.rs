//! Augmented random search, ARS V2-t (Mania, Guy & Recht 2018): N antithetic directions
//! δ_k ~ N(0, I) per iteration, rollouts at W ± ν δ_k on normalised features, keep the b
//! directions with the largest max(r⁺, r⁻), and step
//! W ← W + α / (b σ_R) Σ_top (r⁺_k − r⁻_k) δ_k, σ_R the std of the 2b returns kept.
//! The feature normaliser is updated by the trainer from every learning episode's states.

use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::method::MethodConfig;
use super::{Estimate, Estimator, Needs, Outcome, PlanCtx, Planned};
use crate::bounds::{self, MAX_ARS_DIRECTIONS, MAX_SCALE};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::seeds::{stream, Purpose};
use crate::stats::std_dev;
use crate::update::UpdateSettings;

/// `ars`: directions per update, how many of the best are kept, step and perturbation scale.
/// Its estimate is the step itself, so it has no policy-update settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArsSettings {
    pub ars_directions: usize,
    pub ars_top: usize,
    pub ars_step: f64,
    pub ars_noise: f64,
}

impl ArsSettings {
    /// The defaults of `ars` on a task.
    pub fn defaults(d: &EnvDefaults) -> Self {
        ArsSettings {
            ars_directions: d.ars_directions,
            ars_top: d.ars_top,
            ars_step: d.ars_step,
            ars_noise: d.ars_noise,
        }
    }
}

impl MethodConfig for ArsSettings {
    fn batch(&self) -> usize {
        2 * self.ars_directions
    }
    fn update(&self) -> Option<&UpdateSettings> {
        None
    }
    fn update_mut(&mut self) -> Option<&mut UpdateSettings> {
        None
    }
    fn min_batch(&self) -> usize {
        2
    }
    fn normalises_features(&self) -> bool {
        true
    }
    fn validate(&self) -> Result<(), TrainError> {
        bounds::count(
            "--ars-directions",
            self.ars_directions,
            1,
            MAX_ARS_DIRECTIONS,
        )?;
        bounds::count("--ars-top", self.ars_top, 1, MAX_ARS_DIRECTIONS)?;
        if self.ars_top > self.ars_directions {
            return Err(TrainError::invalid(
                "--ars-top",
                self.ars_top,
                format!("must not exceed --ars-directions {}", self.ars_directions),
            ));
        }
        bounds::positive("--ars-step", self.ars_step, MAX_SCALE)?;
        bounds::positive("--ars-noise", self.ars_noise, MAX_SCALE)
    }
    fn build(&self) -> Box<dyn Estimator> {
        Box::new(Ars::new(
            self.ars_directions,
            self.ars_top,
            self.ars_step,
            self.ars_noise,
        ))
    }
}

/// The flags of [`ArsSettings`].
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "ARS")]
pub struct ArsArgs {
    /// ARS: directions per update (2 rollouts each) [default: per task].
    #[arg(long, value_name = "N")]
    pub ars_directions: Option<usize>,
    /// ARS: best directions kept [default: per task].
    #[arg(long, value_name = "N")]
    pub ars_top: Option<usize>,
    /// ARS: step size [default: per task].
    #[arg(long, value_name = "ALPHA")]
    pub ars_step: Option<f64>,
    /// ARS: perturbation scale ν [default: per task].
    #[arg(long, value_name = "NU")]
    pub ars_noise: Option<f64>,
}

/// ARS V2-t.
#[derive(Debug, Clone)]
pub struct Ars {
    directions: usize,
    top: usize,
    step: f64,
    noise: f64,
}

impl Ars {
    pub fn new(directions: usize, top: usize, step: f64, noise: f64) -> Self {
        Ars {
            directions,
            top,
            step,
            noise,
        }
    }
}

impl Estimator for Ars {
    fn name(&self) -> &'static str {
        "ars"
    }

    fn needs(&self) -> Needs {
        // its normaliser's statistics are the policy's, which the trainer keeps
        Needs::default()
    }

    /// Episodes 2k and 2k+1 are W + νδ_k and W − νδ_k; a batch of `count` rollouts uses
    /// ⌊count/2⌋ directions.
    fn plan(&mut self, ctx: &PlanCtx<'_>) -> Result<Vec<Planned>, TrainError> {
        let p = ctx.policy;
        let n = p.n_weights();
        let dirs = (ctx.count / 2).min(self.directions);
        let mut rng = stream(ctx.seed, Purpose::Directions, ctx.iteration as u64);
        let mut out = Vec::with_capacity(2 * dirs);
        for _ in 0..dirs {
            let d: Vec<f64> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
            for sign in [1.0, -1.0] {
                let eps: Vec<f64> = d.iter().map(|v| sign * v).collect();
                let weights = p
                    .mean
                    .iter()
                    .zip(&eps)
                    .map(|(m, e)| m + self.noise * e)
                    .collect();
                out.push(Planned {
                    eps,
                    weights,
                    noise: None,
                    active: false,
                    start_of: None,
                    start_seed: None,
                });
            }
        }
        Ok(out)
    }

    fn estimate(
        &mut self,
        _ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
    ) -> Result<Estimate, TrainError> {
        let dirs = plan.len() / 2;
        let n = plan.first().map_or(0, |p| p.eps.len());
        let mut pairs: Vec<(usize, f64, f64)> = (0..dirs)
            .map(|k| (k, outcomes[2 * k].ret, outcomes[2 * k + 1].ret))
            .collect();
        // stable order: by max return, descending; ties by direction index
        pairs.sort_by(|a, b| b.1.max(b.2).total_cmp(&a.1.max(a.2)).then(a.0.cmp(&b.0)));
        let b = self.top.min(dirs).max(1);
        let kept = &pairs[..b.min(pairs.len())];
        let rs: Vec<f64> = kept.iter().flat_map(|&(_, p, m)| [p, m]).collect();
        let sd = std_dev(&rs);
        let mut step = vec![0.0; n];
        if sd > 1e-12 {
            for &(k, rp, rm) in kept {
                let c = self.step / (b as f64 * sd) * (rp - rm);
                for (s, d) in step.iter_mut().zip(&plan[2 * k].eps) {
                    *s += c * d;
                }
            }
        }
        Ok(Estimate {
            gradient: step,
            natural: None,
            bq_variance: None,
            error_sq: None,
            return_mean: None,
            direct: true,
        })
    }
}
