//! `off-bpg-se`: Off-BPG with a smooth kernel over the controller parameters (issue 5,
//! design.md §5), in parameter-space exploration.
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
//! - Targets y are the returns standardised over the design (a baseline and a scale, design.md §3);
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
//! - Reuse (`--reuse N`, [`super::reuse`]): the N past rollouts with the largest kernel mean
//!   z(w_i) under the current measure stay in the design; no importance weights are needed.
//!
//! State carried between updates (checkpointed): the reuse window and the last hyperparameters.

use gp_core::{
    fit_se, GaussianMeasure, GpError, GradientBq, SamplerConfig, SeHyperSpec, SquaredExponential,
};
use nalgebra::DVector;
use serde::{Deserialize, Serialize};

use super::bpg::SamplerSettings;
use super::fisher::FisherOp;
use super::reuse::{pool_capacity, Memory, Past};
use super::{Estimate, Estimator, Needs, Outcome, PlanCtx, Planned};
use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::policy_state::PolicyState;
use crate::seeds::{stream, Purpose};
use crate::stats::standardise;

/// Initial length-scale (and centre of its prior) as a multiple of the initial exploration std.
pub const LENGTHSCALE_FACTOR: f64 = 2.0;
/// Initial noise-to-amplitude ratio σ_n²/a.
pub const INITIAL_NOISE_RATIO: f64 = 0.1;
/// Default `--reuse` of `off-bpg-se`.
pub const DEFAULT_REUSE: usize = 100;
/// Default rollouts per update of `off-bpg-se` (with reuse, small batches update more often).
pub const DEFAULT_SAMPLES: usize = 5;
/// Default trust region of the picks, in exploration stds per coordinate.
pub const DEFAULT_TRUST_REGION: f64 = 3.0;

/// `off-bpg-se`'s defaults, applied by [`TrainConfig::defaults`] before flags override them
/// (chosen by the measurements in docs/issue5.md): 5 rollouts per update, 100 reused, trust
/// region 3; on the pendulum an initial exploration std of 1 (its balancing gains are of order
/// 3, far from the initial m = 0).
pub fn apply_defaults(c: &mut TrainConfig) {
    c.reuse = DEFAULT_REUSE;
    c.samples = DEFAULT_SAMPLES;
    c.trust_region = DEFAULT_TRUST_REGION;
    if c.env == "pendulum" {
        c.init_std = 1.0;
    }
}

/// The length-scale search of `off-bpg-se`.
pub fn hyper_spec() -> SeHyperSpec {
    SeHyperSpec {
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
pub struct SeSettings {
    pub sampler: SamplerSettings,
    /// Past rollouts kept in the design.
    pub reuse: usize,
    /// ℓ0: start and prior centre of every length-scale.
    pub lengthscale: f64,
    /// Follow the gradient in log s too (otherwise s stays fixed, as in GIBO).
    pub learn_std: bool,
}

impl SeSettings {
    /// From a training configuration.
    pub fn from_config(c: &TrainConfig) -> Self {
        SeSettings {
            sampler: SamplerSettings {
                trust_region: c.trust_region,
                starts: c.sampler_starts,
                steps: c.sampler_steps,
            },
            reuse: c.reuse,
            lengthscale: LENGTHSCALE_FACTOR * c.init_std,
            learn_std: true,
        }
    }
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

/// The `off-bpg-se` estimator.
#[derive(Debug, Clone)]
pub struct OffBpgSe {
    settings: SeSettings,
    state: SeState,
}

fn gp(e: GpError) -> TrainError {
    TrainError::Gp(e.to_string())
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
    pub fn new(settings: SeSettings) -> Self {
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
        let p = ctx.policy;
        let s = self.settings.sampler;
        let sampler = SamplerConfig {
            starts: s.starts,
            max_iterations: s.steps,
            trust_radius: s.trust_region,
            ..SamplerConfig::default()
        }
        .build()
        .map_err(gp)?;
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
        for past in self.reused(p) {
            inputs.push(DVector::from_column_slice(&past.weights));
            rets.push(past.ret);
        }
        for (pl, o) in plan.iter().zip(outcomes) {
            inputs.push(DVector::from_column_slice(&pl.weights));
            rets.push(o.ret);
        }
        let y = DVector::from_vec(standardise(&rets));
        let centre = DVector::from_element(n, self.settings.lengthscale);
        let fitted = match fit_se(
            &inputs,
            &y,
            &self.lengthscales(n),
            self.noise_ratio(),
            &centre,
            &hyper_spec(),
        ) {
            Ok(f) => Some(f),
            // All returns equal: no direction, keep the hyperparameters.
            Err(GpError::DegenerateTargets { .. }) => None,
            Err(e) => return Err(gp(e)),
        };
        let mut gradient = vec![0.0; 2 * n];
        let mut bq_variance = None;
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
            self.state.lengthscales = f.lengthscales.iter().copied().collect();
            self.state.noise_ratio = f.noise_var / f.amplitude;
        }
        self.state.memory.extend(
            Memory::batch(ctx, plan, outcomes),
            pool_capacity(self.settings.reuse),
        );
        let natural = FisherOp::parameter(p).solve(&gradient);
        Ok(Estimate {
            gradient,
            natural: Some(natural),
            bq_variance,
            direct: false,
        })
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::to_value(&self.state).unwrap_or(serde_json::Value::Null)
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), String> {
        if state.is_null() {
            self.state = SeState::default();
            return Ok(());
        }
        self.state = serde_json::from_value(state.clone()).map_err(|e| e.to_string())?;
        Ok(())
    }
}
