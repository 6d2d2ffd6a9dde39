//! `off-bpg-se`: Off-BPG with a smooth kernel over the controller parameters, in
//! parameter-space exploration.
//!
//! The Fisher kernels of BPG see a rollout only through its score, a quadratic in ε = (w − m)/s,
//! and so share no information between nearby controllers beyond that quadratic. Here the return
//! itself is modelled, R(w) ~ GP(0, k) with the squared-exponential kernel
//! k = a exp(−½ Σ_j (w_j − w'_j)²/ℓ_j²) over the raw controller weights w (one length-scale per
//! weight), and η(θ) = ∫ R(w) N(w; m, diag s²) dw is integrated in closed form (Bayes–Hermite
//! quadrature, gp-core's [`GradientBq`]):
//!
//! - E[∇_m η | D] = Σ_i ∇_m z_i (C y)_i, ∇_m z_i = (w_i − m)/(ℓ² + s²) z_i, and the same for
//!   ∂/∂log s; the update is the natural (fixed-KL) or plain step on θ = (m, log s) like every
//!   other estimator (G = diag(1/s², 2) is analytic).
//! - Targets y are the returns standardised over the design (a baseline and a scale);
//!   the posterior mean is linear in y, so the direction does not depend on the return units.
//! - a, ℓ and σ_n² maximise the marginal likelihood (amplitude profiled, ℓ and σ_n²/a by cyclic
//!   bounded golden-section search in log space, warm-started from the last update, with a
//!   log-normal prior of one e-fold around ℓ0 = [`LENGTHSCALE_FACTOR`] · init_std so that a
//!   handful of points in ten dimensions cannot fit a degenerate kernel).
//! - Active picks (GIBO's acquisition): each of the M rollouts of an update is chosen by gp-core's
//!   active sampler to minimise tr(S · Cov[∇_m η | D ∪ {w}]) — the trace of the gradient's
//!   posterior covariance in standardised coordinates — inside the trust region
//!   |w_j − m_j| ≤ r s_j, on the design made of the reused points and the picks so far, with the
//!   last fitted hyperparameters (the covariance does not depend on returns).
//! - Passive picks (`--passive-picks`): the rollouts are drawn from the policy as bpg draws
//!   them, and the model, reuse and update stay the same: the passive counterpart, so that a
//!   comparison of the two measures the active picks alone.
//! - Reuse (`--reuse N`, [`super::reuse`]): the N past rollouts with the largest kernel mean
//!   z(w_i) under the current measure stay in the design; no importance weights are needed.
//!
//! State carried between updates (checkpointed): the reuse window and the last hyperparameters.

use gp_core::{fit_se, GaussianMeasure, GpError, GradientBq, SeHyperSpec, SquaredExponential};
use nalgebra::DVector;
use serde::{Deserialize, Serialize};

use super::method::MethodConfig;
use super::reuse::ReuseSettings;
use super::reuse::{batch_centre, pool_capacity, Memory, Past};
use super::sampler::{build_sampler, SamplerSettings};
use super::BatchSettings;
use super::{
    finite, gp, passive_plan, save_checked, state_error, wrong_kind, Estimate, Estimator,
    EstimatorState, Needs, Outcome, PlanCtx, Planned, StateDims,
};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::seeds::{stream, Purpose};
use crate::stats::standardise;
use crate::update::UpdateSettings;
use policy::FisherOp;
use policy::PolicyState;

/// Initial length-scale (and centre of its prior) as a multiple of the initial exploration std.
pub const LENGTHSCALE_FACTOR: f64 = 2.0;
/// Default of [`SeParams::track_std`].
pub const TRACK_STD: bool = false;
/// Initial noise-to-amplitude ratio σ_n²/a.
pub const INITIAL_NOISE_RATIO: f64 = 0.1;
/// Default `--reuse` of `off-bpg-se`.
pub const DEFAULT_REUSE: usize = 100;
/// Default rollouts per update of `off-bpg-se` (with reuse, small batches update more often).
pub const DEFAULT_SAMPLES: usize = 5;
/// Default trust region of the picks, in exploration stds per coordinate.
pub const DEFAULT_TRUST_REGION: f64 = 3.0;

/// `off-bpg-se`: its batch, update, reuse window and sampler, and the length-scale choice.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeSettings {
    pub batch: BatchSettings,
    pub update: UpdateSettings,
    pub reuse: ReuseSettings,
    pub sampler: SamplerSettings,
    /// One SE length-scale shared by every weight instead of one per weight (ARD).
    pub shared_lengthscale: bool,
    /// Draw the rollouts from the policy instead of picking them: the same SE model and
    /// reuse window, sampled passively (absent in configs written before it existed: active).
    #[serde(default)]
    pub passive_picks: bool,
}

impl SeSettings {
    /// The defaults of `off-bpg-se` on a task (chosen by the measurements in
    /// docs/se-kernel.md): 5 rollouts per update, 100 reused, trust region 3. Its per-task
    /// adjustments live with the tasks ([`crate::tasks::TASKS`]).
    pub fn defaults(d: &EnvDefaults) -> Self {
        SeSettings {
            batch: BatchSettings::of_task(DEFAULT_SAMPLES, d),
            update: UpdateSettings::of_task(d),
            reuse: ReuseSettings {
                reuse: DEFAULT_REUSE,
            },
            sampler: SamplerSettings::with_trust_region(DEFAULT_TRUST_REGION),
            shared_lengthscale: false,
            passive_picks: false,
        }
    }
}

impl MethodConfig for SeSettings {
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
        self.batch.parameter_only("off-bpg-se")?;
        if self.sampler.pick_shape != super::sampler::PickShape::Box {
            return Err(TrainError::invalid(
                "--pick-shape",
                "three-level",
                "off-bpg-se picks in its box only",
            ));
        }
        if self.batch.paired_starts {
            return Err(TrainError::invalid(
                "--paired-starts",
                "off-bpg-se",
                "its picks over the reuse window are not made in mirrored pairs",
            ));
        }
        self.update.validate()?;
        self.reuse.validate(&self.batch)?;
        self.sampler.validate()
    }
    fn build(&self) -> Box<dyn Estimator> {
        Box::new(OffBpgSe::new(self.params()))
    }
}

impl SeSettings {
    /// The estimator's parameters.
    pub fn params(&self) -> SeParams {
        SeParams {
            sampler: self.sampler,
            reuse: self.reuse.reuse,
            lengthscale: LENGTHSCALE_FACTOR * self.update.init_std,
            track_std: TRACK_STD,
            learn_std: true,
            shared_lengthscale: self.shared_lengthscale,
            passive: self.passive_picks,
        }
    }
}

/// The flags that only `off-bpg-se` has.
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Off-BPG with an SE kernel (off-bpg-se)")]
pub struct SeArgs {
    /// Fit one SE length-scale shared by every weight instead of one per weight (ARD); at
    /// d ≈ 100 the fit then costs two one-dimensional searches instead of d + 1.
    #[arg(long)]
    pub shared_lengthscale: bool,
    /// Draw every rollout from the policy instead of picking it by the posterior variance:
    /// the passive counterpart of off-bpg-se, with the same SE model and reuse window, so
    /// that the two differ by the active picks alone (the active sampler's flags, which would
    /// have no effect, are refused with it).
    #[arg(long)]
    pub passive_picks: bool,
}

/// The length-scale search of `off-bpg-se`: one length-scale per weight (ARD), or one shared
/// by all (`shared`, `--shared-lengthscale`).
pub fn hyper_spec(shared: bool) -> SeHyperSpec {
    SeHyperSpec {
        shared,
        lengthscale_bounds: (1e-2, 1e2),
        noise_ratio_bounds: (1e-3, 10.0),
        prior_log_std: 1.0,
        bracket: 1.5,
        sweeps: 1,
        golden_steps: 8,
    }
}

/// Settings of [`OffBpgSe`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeParams {
    pub sampler: SamplerSettings,
    /// Past rollouts kept in the design.
    pub reuse: usize,
    /// ℓ0: start (and, unless `track_std`, prior centre) of every length-scale.
    pub lengthscale: f64,
    /// Centre the length-scale prior at [`LENGTHSCALE_FACTOR`] · s_j of the current policy
    /// instead of at ℓ0, so that the model stays local as the exploration shrinks.
    pub track_std: bool,
    /// Follow the gradient in log s too (otherwise s stays fixed, as in GIBO).
    pub learn_std: bool,
    /// One length-scale shared by every weight instead of one per weight.
    pub shared_lengthscale: bool,
    /// Draw the rollouts from the policy instead of picking them.
    pub passive: bool,
}

/// What is carried between updates.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SeState {
    pub memory: Memory,
    /// Last fitted length-scales (empty before the first fit).
    pub lengthscales: Vec<f64>,
    /// Last fitted σ_n²/a (0 before the first fit).
    pub noise_ratio: f64,
}

impl SeState {
    /// Every number is finite.
    pub fn check_finite(&self) -> Result<(), String> {
        self.memory.check_finite()?;
        finite("lengthscales", &self.lengthscales)?;
        if !self.noise_ratio.is_finite() {
            return Err(format!("noise ratio {} is not finite", self.noise_ratio));
        }
        Ok(())
    }

    /// The state fits a run keeping `reuse` rollouts on controllers of `n_weights` weights.
    pub fn check(&self, n_weights: usize, reuse: usize) -> Result<(), String> {
        self.memory.check(n_weights, reuse)?;
        self.check_finite()?;
        let l = &self.lengthscales;
        if !l.is_empty() && l.len() != n_weights {
            return Err(format!(
                "lengthscales has {} entries, expected {n_weights}",
                l.len()
            ));
        }
        if l.iter().any(|&x| x <= 0.0) {
            return Err("lengthscales must be positive".into());
        }
        if self.noise_ratio < 0.0 {
            return Err(format!("noise ratio {} is negative", self.noise_ratio));
        }
        Ok(())
    }
}

/// The `off-bpg-se` estimator.
#[derive(Debug, Clone)]
pub struct OffBpgSe {
    settings: SeParams,
    state: SeState,
}

/// N(m, diag s²) of a parameter-exploration policy.
pub fn policy_measure(p: &PolicyState) -> Result<GaussianMeasure, TrainError> {
    GaussianMeasure::new(
        DVector::from_column_slice(&p.mean),
        DVector::from_vec(p.std()),
    )
    .map_err(gp)
}

impl OffBpgSe {
    pub fn new(settings: SeParams) -> Self {
        OffBpgSe {
            settings,
            state: SeState::default(),
        }
    }

    /// The carried state.
    pub fn state(&self) -> &SeState {
        &self.state
    }

    fn lengthscales(&self, n: usize) -> DVector<f64> {
        if self.state.lengthscales.len() == n {
            DVector::from_column_slice(&self.state.lengthscales)
        } else {
            DVector::from_element(n, self.settings.lengthscale)
        }
    }

    fn noise_ratio(&self) -> f64 {
        if self.state.noise_ratio > 0.0 {
            self.state.noise_ratio
        } else {
            INITIAL_NOISE_RATIO
        }
    }

    /// The reused past rollouts at the current policy: the N largest kernel means
    /// z(w) ∝ exp(−½ Σ (w − m)²/(ℓ² + s²)).
    fn reused(&self, p: &PolicyState) -> Vec<&Past> {
        let ls = self.lengthscales(p.n_weights());
        let s = p.std();
        self.state
            .memory
            .select(self.settings.reuse, |past| {
                -0.5 * past
                    .weights
                    .iter()
                    .zip(&p.mean)
                    .enumerate()
                    .map(|(j, (w, m))| (w - m).powi(2) / (ls[j] * ls[j] + s[j] * s[j]))
                    .sum::<f64>()
            })
            .into_iter()
            .map(|i| &self.state.memory.entries[i])
            .collect()
    }

    /// The design object for the acquisition: unit amplitude and the current noise ratio (the
    /// picks do not depend on the amplitude when the noise is a fixed fraction of it).
    fn design(&self, p: &PolicyState) -> Result<GradientBq, TrainError> {
        let n = p.n_weights();
        let kernel = SquaredExponential::new(1.0, self.lengthscales(n)).map_err(gp)?;
        let measure = policy_measure(p)?;
        let omega = DVector::from_iterator(n, p.std().into_iter().map(|s| s * s));
        let mut bq = GradientBq::new(kernel, self.noise_ratio(), measure, omega).map_err(gp)?;
        for past in self.reused(p) {
            bq.push(&past.weights).map_err(gp)?;
        }
        Ok(bq)
    }
}

impl Estimator for OffBpgSe {
    fn name(&self) -> &'static str {
        "off-bpg-se"
    }

    fn needs(&self) -> Needs {
        Needs::default()
    }

    fn plan(&mut self, ctx: &PlanCtx<'_>) -> Result<Vec<Planned>, TrainError> {
        if self.settings.passive {
            return Ok(passive_plan(ctx));
        }
        let p = ctx.policy;
        let s = self.settings.sampler;
        let sampler = build_sampler(s)?;
        let mut bq = self.design(p)?;
        let measure = policy_measure(p)?;
        let mut rng = stream(ctx.seed, Purpose::Pick, ctx.iteration as u64);
        let std = p.std();
        let mut out = Vec::with_capacity(ctx.count);
        for _ in 0..ctx.count {
            let pick = sampler.pick(&bq, &measure, &mut rng).map_err(gp)?;
            bq.push(pick.x.as_slice()).map_err(gp)?;
            let weights: Vec<f64> = pick.x.iter().copied().collect();
            let eps = weights
                .iter()
                .zip(&p.mean)
                .zip(&std)
                .map(|((w, m), s)| (w - m) / s)
                .collect();
            out.push(Planned {
                eps,
                weights,
                noise: None,
                active: true,
                start_of: None,
                start_seed: None,
            });
        }
        Ok(out)
    }

    fn estimate(
        &mut self,
        ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
    ) -> Result<Estimate, TrainError> {
        let p = ctx.policy;
        let n = p.n_weights();
        let mut inputs: Vec<DVector<f64>> = Vec::new();
        let mut rets: Vec<f64> = Vec::new();
        // Raw returns, also with shared starts: the SE model regresses the return on the
        // weights across the batches of a window, and the differences between the batches'
        // means are much of what it learns from. Centring each batch on its own mean, as the
        // Fisher-kernel reuse does, took the reacher at −3.75 (evaluation seeds 100–109) from
        // 2/10 runs reaching it to 0/10 (median final −4.53 against −4.04; commit ad934cd).
        for past in self.reused(p) {
            inputs.push(DVector::from_column_slice(&past.weights));
            rets.push(past.ret);
        }
        for (pl, o) in plan.iter().zip(outcomes) {
            inputs.push(DVector::from_column_slice(&pl.weights));
            rets.push(o.ret);
        }
        let y = DVector::from_vec(standardise(&rets));
        let centre = if self.settings.track_std {
            DVector::from_iterator(n, p.std().into_iter().map(|s| LENGTHSCALE_FACTOR * s))
        } else {
            DVector::from_element(n, self.settings.lengthscale)
        };
        let fitted = match fit_se(
            &inputs,
            &y,
            &self.lengthscales(n),
            self.noise_ratio(),
            &centre,
            &hyper_spec(self.settings.shared_lengthscale),
        ) {
            Ok(f) => Some(f),
            // All returns equal: no direction, keep the hyperparameters.
            Err(GpError::DegenerateTargets { .. }) => None,
            Err(e) => return Err(gp(e)),
        };
        let mut gradient = vec![0.0; 2 * n];
        let mut bq_variance = None;
        let mut error_sq = None;
        if let Some(f) = &fitted {
            let kernel =
                SquaredExponential::new(f.amplitude, f.lengthscales.clone()).map_err(gp)?;
            let omega = DVector::from_iterator(n, p.std().into_iter().map(|s| s * s));
            let bq =
                GradientBq::with_points(kernel, f.noise_var, policy_measure(p)?, omega, &inputs)
                    .map_err(gp)?;
            let gm = bq.gradient_mean(&y).map_err(gp)?;
            gradient[..n].copy_from_slice(gm.as_slice());
            if self.settings.learn_std {
                let gs = bq.gradient_mean_log_std(&y).map_err(gp)?;
                gradient[n..].copy_from_slice(gs.as_slice());
            }
            bq_variance = Some(bq.weighted_trace());
            // tr(Ω Σ) with Ω = diag(s²) = G⁻¹ on the means: the expected squared Fisher-norm
            // error of the mean gradient (the fitted amplitude makes it calibrated).
            error_sq = bq_variance;
            self.state.lengthscales = f.lengthscales.iter().copied().collect();
            self.state.noise_ratio = f.noise_var / f.amplitude;
        }
        self.state.memory.extend(
            Memory::batch(ctx, plan, outcomes, batch_centre(ctx, outcomes)),
            pool_capacity(self.settings.reuse),
        );
        let natural = FisherOp::parameter(&p.std()).solve(&gradient);
        Ok(Estimate {
            gradient,
            natural: Some(natural),
            bq_variance,
            error_sq,
            return_mean: None,
            direct: false,
        })
    }

    fn save_state(&self) -> Result<EstimatorState, TrainError> {
        save_checked(self.name(), EstimatorState::Se(self.state.clone()))
    }

    fn load_state(&mut self, state: EstimatorState, dims: &StateDims) -> Result<(), TrainError> {
        let EstimatorState::Se(s) = state else {
            return Err(wrong_kind(self.name(), "se", &state));
        };
        s.check(dims.n_weights, self.settings.reuse)
            .map_err(|r| state_error(self.name(), r))?;
        self.state = s;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicBool;

    use super::*;
    use crate::config::{Exploration, Method, TrainConfig};
    use crate::task::toy::{stop_after, PointMass, Quadratic};
    use crate::task::{EpisodeSpec, Task};
    use crate::trainer::{Checkpoint, NoObserver, RunEnd, TrainState, Trainer};

    fn policy() -> PolicyState {
        let mut p = PolicyState::parameter(1, 3, 0.5);
        p.mean = vec![0.5, -0.3, 0.2];
        p.log_std = vec![0.5f64.ln(), 0.8f64.ln(), 0.3f64.ln()];
        p
    }

    /// R(w) = −|w|² on three weights, without noise.
    fn bowl() -> Quadratic {
        Quadratic {
            target: vec![0.0; 3],
            noise: 0.0,
        }
    }

    /// off-bpg-se's parameters on the pendulum's defaults with an initial std of 0.5 and the
    /// setting `key` = `value`.
    fn se_params(key: &str, value: serde_json::Value) -> SeParams {
        let mut c = TrainConfig::defaults("pendulum", Method::OffBpgSe).unwrap();
        c.set("init_std", 0.5).unwrap();
        c.set(key, value).unwrap();
        let crate::MethodSettings::OffBpgSe(s) = &c.method else {
            unreachable!()
        };
        s.params()
    }

    /// The plan context of batch `iteration` of `count` episodes at `p` (run seed 3).
    fn plan_ctx(p: &PolicyState, iteration: usize, count: usize) -> PlanCtx<'_> {
        PlanCtx {
            policy: p,
            iteration,
            count,
            first_episode: (iteration * count) as u64,
            seed: 3,
            horizon: 1,
            start_seeds: &[],
            start_block: 0,
            shared_starts: false,
            task: None,
        }
    }

    /// Plan, run and estimate one batch of `count` on `task` at `p`; the gradient is rescaled by
    /// the spread of the design's returns (the estimators work on standardised returns).
    fn batch(
        e: &mut dyn Estimator,
        p: &PolicyState,
        task: &Quadratic,
        iteration: usize,
        count: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let ctx = plan_ctx(p, iteration, count);
        let plan = e.plan(&ctx).unwrap();
        let outs: Vec<Outcome> = plan
            .iter()
            .enumerate()
            .map(|(i, q)| Outcome {
                ret: task
                    .run(&EpisodeSpec {
                        start_seed: (iteration * count + i) as u64,
                        weights: q.weights.clone(),
                        class: Default::default(),
                        noise: None,
                        record: false,
                    })
                    .unwrap()
                    .ret,
                length: 1,
                ..Outcome::default()
            })
            .collect();
        let est = e.estimate(&ctx, &plan, &outs).unwrap();
        (est.gradient, outs.iter().map(|o| o.ret).collect())
    }

    fn rel_err(a: &[f64], b: &[f64]) -> f64 {
        let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
        (d / b.iter().map(|x| x * x).sum::<f64>()).sqrt()
    }

    #[test]
    fn se_gradient_matches_the_quadratic_task_and_reuse_keeps_it_right_after_a_move() {
        // R(w) = −|w|²: ∇_m η = −2m, ∂η/∂log s = −2s². 30 active picks without noise must give
        // both within 25%; then after θ moves, 10 new picks plus the 30 reused pairs (rescored at
        // the new θ, no importance weights) must again match the new true gradient.
        let task = bowl();
        let mut e = OffBpgSe::new(se_params("reuse", serde_json::json!(30)));
        let p = policy();
        let (g, rets) = batch(&mut e, &p, &task, 0, 30);
        let sd = crate::stats::std_dev(&rets);
        let g: Vec<f64> = g.iter().map(|v| v * sd).collect();
        let truth = task.true_gradient(&p.mean, &p.std());
        assert!(rel_err(&g, &truth) < 0.25, "{g:?} vs {truth:?}");
        assert_eq!(e.state().memory.entries.len(), 30);
        assert_eq!(e.state().lengthscales.len(), 3);

        let mut q = p.clone();
        q.mean = vec![0.2, 0.1, -0.1];
        let (g2, _) = batch(&mut e, &q, &task, 1, 10);
        // the design is the 30 reused + 10 new: rescale by the spread over all of them
        let all: Vec<f64> = e.state().memory.entries.iter().map(|x| x.ret).collect();
        let sd = crate::stats::std_dev(&all);
        let g2: Vec<f64> = g2.iter().map(|v| v * sd).collect();
        let truth2 = task.true_gradient(&q.mean, &q.std());
        assert!(
            rel_err(&g2[..3], &truth2[..3]) < 0.25,
            "{g2:?} vs {truth2:?}"
        );
    }

    #[test]
    fn passive_picks_are_the_policys_draws_and_still_fit_the_gradient() {
        // With --passive-picks the plan is the passive draw every passive method makes
        // (ε ~ N(0, I) from the episode's stream), marked passive, and differs from the active
        // picks; the SE quadrature on 40 such draws still finds R = −|w|²'s mean gradient.
        let task = bowl();
        let passive = se_params("passive_picks", serde_json::json!(true));
        let p = policy();
        let ctx = plan_ctx(&p, 0, 6);
        let plan = OffBpgSe::new(passive).plan(&ctx).unwrap();
        let drawn = passive_plan(&ctx);
        assert_eq!(plan.len(), 6);
        for (a, b) in plan.iter().zip(&drawn) {
            assert_eq!((&a.eps, &a.weights, a.active), (&b.eps, &b.weights, false));
        }
        let mut active = passive;
        active.passive = false;
        let picked = OffBpgSe::new(active).plan(&ctx).unwrap();
        assert!(picked.iter().all(|q| q.active));
        assert_ne!(picked[0].eps, plan[0].eps);

        let mut e = OffBpgSe::new(passive);
        let (g, rets) = batch(&mut e, &p, &task, 0, 40);
        let sd = crate::stats::std_dev(&rets);
        let g: Vec<f64> = g.iter().map(|v| v * sd).collect();
        let truth = task.true_gradient(&p.mean, &p.std());
        assert!(rel_err(&g[..3], &truth[..3]) < 0.3, "{g:?} vs {truth:?}");
    }

    #[test]
    fn reuse_bpg_uses_rescored_old_pairs() {
        // Passive BPG with reuse: after a move, the estimate from 100 reused + 20 new samples is
        // closer to the truth than the one from the 20 new samples alone (seeds fixed).
        let task = bowl();
        let p = policy();
        let mut q = p.clone();
        q.mean = vec![0.4, -0.2, 0.1];
        let truth = task.true_gradient(&q.mean, &q.std());
        let mut errs = Vec::new();
        for reuse in [0, 100] {
            let mut c = TrainConfig::defaults("pendulum", Method::Bpg).unwrap();
            // the same draws from the policy with and without reuse
            c.set(
                "passive_design",
                crate::estimator::design::PassiveDesign::Random,
            )
            .unwrap();
            c.set("reuse", reuse).unwrap();
            let mut e: Box<dyn Estimator> = if reuse == 0 {
                c.method.build()
            } else {
                Box::new(super::super::reuse::ReuseBpg::new(
                    super::super::bq::BqModel::One,
                    1e-2,
                    None,
                    reuse,
                ))
            };
            for it in 0..5 {
                batch(e.as_mut(), &p, &task, it, 20);
            }
            let (g, rets) = batch(e.as_mut(), &q, &task, 5, 20);
            let _ = rets;
            // compare directions (the scale depends on the standardisation of each design)
            let n = g.iter().map(|v| v * v).sum::<f64>().sqrt();
            let nt = truth.iter().map(|v| v * v).sum::<f64>().sqrt();
            let cos: f64 = g.iter().zip(&truth).map(|(a, b)| a * b).sum::<f64>() / (n * nt);
            errs.push(cos);
        }
        assert!(
            errs[1] > errs[0],
            "cosine to the truth: no reuse {}, reuse {}",
            errs[0],
            errs[1]
        );
        assert!(errs[1] > 0.9, "cosine with reuse {}", errs[1]);
    }

    fn config(method: Method, reuse: usize, threads: usize) -> TrainConfig {
        let mut c = TrainConfig::defaults("pendulum", method).unwrap();
        // the pendulum's feature normaliser and bpg's passive design have tests of their own
        // (tests/loop.rs, resolve, mc), and --reuse excludes the design
        c.set_if_applies("normalise_features", false);
        c.set_if_applies(
            "passive_design",
            crate::estimator::design::PassiveDesign::Random,
        );
        c.set("exploration", Exploration::Parameter).unwrap();
        c.set("threads", threads).unwrap();
        c.set("seed", 7).unwrap();
        c.set("budget", 60).unwrap();
        c.set("samples", 6).unwrap();
        c.set("eval_episodes", 3).unwrap();
        c.set("keep_going", true).unwrap();
        c.set("kl", 0.1).unwrap();
        // The sampler's settings and the reuse window, where the method has them.
        let flags = serde_json::json!({ "sampler_starts": 3, "sampler_steps": 20, "reuse": reuse });
        c.overlay(flags.as_object().unwrap(), false).unwrap();
        c
    }

    fn fingerprint(s: &TrainState) -> Vec<u64> {
        s.policy
            .mean
            .iter()
            .chain(&s.policy.log_std)
            .copied()
            .chain(
                s.curve
                    .iter()
                    .flat_map(|p| [p.eval_return, p.bq_variance.unwrap_or(-1.0)]),
            )
            .map(f64::to_bits)
            .chain([s.rollouts as u64, s.env_steps, s.iteration as u64])
            .collect()
    }

    fn run_full(c: TrainConfig, task: &dyn Task) -> TrainState {
        let mut t = Trainer::new(c, task).unwrap();
        assert_eq!(
            t.run(&mut NoObserver, &AtomicBool::new(false)).unwrap(),
            RunEnd::Finished
        );
        t.state().clone()
    }

    #[test]
    fn reuse_runs_are_thread_independent_and_resume_bit_identically() {
        let task = PointMass::default();
        let cases = [
            (Method::OffBpgSe, 20),
            (Method::OffBpgSe, 0),
            (Method::OffBpg, 12),
            (Method::Bpg, 12),
        ];
        for (m, reuse) in cases {
            let full = run_full(config(m, reuse, 2), &task);
            let one = run_full(config(m, reuse, 1), &task);
            assert_eq!(
                fingerprint(&full),
                fingerprint(&one),
                "{m} reuse {reuse}: threads"
            );
            assert_eq!(full.rollouts, 60);
            let first = full.curve.first().unwrap().eval_return;
            let best = full
                .curve
                .iter()
                .map(|p| p.eval_return)
                .fold(f64::MIN, f64::max);
            assert!(best > first, "{m} reuse {reuse}: {first} -> best {best}");
            if reuse > 0 {
                // the reuse actually changed the run
                let plain = run_full(config(m, 0, 2), &task);
                if m != Method::OffBpgSe {
                    assert_ne!(
                        fingerprint(&plain),
                        fingerprint(&full),
                        "{m}: reuse had no effect"
                    );
                }
                let kept = match &full.estimator {
                    EstimatorState::Reuse(m) => m.entries.len(),
                    EstimatorState::Se(s) => s.memory.entries.len(),
                    other => panic!("{m}: a run with reuse saved `{}` state", other.kind()),
                };
                assert_eq!(
                    kept,
                    super::super::reuse::pool_capacity(reuse).min(60),
                    "{m}"
                );
            }
            // episodes 1-3 evaluate, 4-9 are batch 1, 10-12 evaluate, 13-18 batch 2: stop in it
            let flag = AtomicBool::new(false);
            let stopper = stop_after(16, &flag);
            let ckpt_json = {
                let mut t = Trainer::new(config(m, reuse, 1), &stopper).unwrap();
                assert_eq!(t.run(&mut NoObserver, &flag).unwrap(), RunEnd::Interrupted);
                serde_json::to_string(&t.checkpoint()).unwrap()
            };
            let ckpt: Checkpoint = serde_json::from_str(&ckpt_json).unwrap();
            assert_eq!(
                ckpt.state.pending.len(),
                4,
                "{m}: the stop should land in batch 2"
            );
            let mut t = Trainer::from_checkpoint(ckpt, &task, 2).unwrap();
            assert_eq!(
                t.run(&mut NoObserver, &AtomicBool::new(false)).unwrap(),
                RunEnd::Finished
            );
            assert_eq!(
                fingerprint(t.state()),
                fingerprint(&full),
                "{m} reuse {reuse}: resume"
            );
        }
    }

    #[test]
    fn off_bpg_se_and_reuse_are_refused_where_they_do_not_apply() {
        let mut c = TrainConfig::defaults("reacher", Method::OffBpgSe).unwrap();
        c.validate().unwrap();
        c.set("exploration", Exploration::Action).unwrap();
        assert!(c.validate().is_err());
        // mc keeps no design: --reuse cannot even be written into its settings.
        let mut c = TrainConfig::defaults("reacher", Method::Mc).unwrap();
        let err = c.set("reuse", 5).unwrap_err().to_string();
        assert!(err.contains("--reuse") && err.contains("mc"), "{err}");
        let mut c = TrainConfig::defaults("reacher", Method::Bpg).unwrap();
        c.set(
            "passive_design",
            crate::estimator::design::PassiveDesign::Random,
        )
        .unwrap();
        c.set("reuse", 5).unwrap();
        c.validate().unwrap();
        c.set("exploration", Exploration::Action).unwrap();
        assert!(c.validate().is_err());
    }
}
