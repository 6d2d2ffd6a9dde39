//! `cma-es`: the covariance matrix adaptation evolution strategy over the controller weights,
//! (μ/μ_W, λ)-CMA-ES with the default parameters of Hansen's tutorial ("The CMA Evolution
//! Strategy: A Tutorial", arXiv:1604.00772, Table 1 and Fig. 7), one rollout per candidate.
//!
//! A generation is a batch: the λ candidates w_k = m + σ B D z_k, z_k ~ N(0, I) (C = B D² Bᵀ),
//! each run once. The estimate ranks them by return (higher is better) and moves the mean to
//! the weighted mean of the μ = ⌊λ/2⌋ best, m ← m + σ Σ_i w_i y_{i:λ} (c_m = 1): that step is
//! the estimate (`direct`), applied to the trainer's policy mean as is, so the mean lives in
//! [`policy::PolicyState::mean`] and only σ, C and the two evolution paths are this estimator's state.
//! Step size by cumulative step-size adaptation (CSA), covariance by the rank-one (with the
//! h_σ stall) and rank-μ updates; only the μ positive log-weights are used (no active update).
//!
//! Randomness: z_k comes from the exploration stream of the candidate's learning episode, so a
//! run is the same for any thread count and a resumed run draws what the uninterrupted one drew.
//! The state (σ, p_σ, p_c, C, generation) is checkpointed exactly; the eigendecomposition of C
//! is recomputed from C, deterministically, after every update and on restore.
//!
//! CMA-ES is invariant under linear changes of the weights' coordinates once C has adapted, so
//! it needs no feature normaliser; the policy carries no exploration stds (the registry gives
//! a method whose estimate is the step a policy of its mean alone).
//!
//! No crate is used: the `cmaes` crate (0.2) runs its own objective loop with its own RNG and
//! cannot save its state, so it cannot be driven plan/estimate from our seeded streams or
//! checkpointed; this is written on nalgebra, which the crate already uses.

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use policy::ControllerClass;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::method::MethodConfig;
use super::{
    finite, save_checked, state_error, wrong_kind, Estimate, Estimator, EstimatorState, Needs,
    Outcome, PlanCtx, Planned, StateDims,
};
use crate::bounds::{self, MAX_SAMPLES, MAX_SCALE};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::seeds::{stream, Purpose};
use crate::update::UpdateSettings;

/// Most controller weights: C is n × n, saved in every checkpoint and decomposed every
/// generation (O(n³)); the tasks here have at most a few hundred weights.
pub const MAX_CMA_WEIGHTS: usize = 1000;

/// The tutorial's default population for `n` weights, λ = 4 + ⌊3 ln n⌋.
pub fn default_population(n: usize) -> usize {
    4 + (3.0 * (n.max(1) as f64).ln()).floor() as usize
}

/// `cma-es`: the initial step size and the population. Its estimate is the step itself, so it
/// has no policy-update settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CmaEsSettings {
    /// Initial step size σ₀ (C₀ = I).
    pub cma_sigma: f64,
    /// Candidates per generation λ (0: the default 4 + ⌊3 ln n⌋ for n weights).
    pub cma_population: usize,
    /// The candidates act on normalised features (`--normalise-features`, as ARS's do; absent
    /// in configs written before it existed: off).
    #[serde(default)]
    pub normalise_features: bool,
    /// Class of the candidates (`--policy`; absent in configs written before cma-es had one:
    /// linear).
    #[serde(default)]
    pub policy: ControllerClass,
}

impl CmaEsSettings {
    /// The defaults of `cma-es` on a task: σ₀ the task's initial exploration std, the default λ,
    /// the task's controller class.
    pub fn defaults(d: &EnvDefaults) -> Self {
        CmaEsSettings {
            cma_sigma: d.init_std,
            cma_population: 0,
            normalise_features: false,
            policy: d.policy,
        }
    }
}

impl MethodConfig for CmaEsSettings {
    /// λ; with the default population (which depends on the weights, unknown here), the
    /// largest default λ of any dimension the estimator accepts (n ≤ [`MAX_CMA_WEIGHTS`]):
    /// the estimator plans its own λ ≤ that.
    fn batch(&self) -> usize {
        match self.cma_population {
            0 => default_population(MAX_CMA_WEIGHTS),
            p => p,
        }
    }
    fn update(&self) -> Option<&UpdateSettings> {
        None
    }
    fn update_mut(&mut self) -> Option<&mut UpdateSettings> {
        None
    }
    fn normalises_features(&self) -> bool {
        self.normalise_features
    }
    fn policy(&self) -> ControllerClass {
        self.policy
    }
    /// λ: a generation is not cut short. With the default population λ is not known here, and
    /// a last generation of the budget smaller than λ (at least 2) updates as a generation of
    /// that many candidates.
    fn min_batch(&self) -> usize {
        match self.cma_population {
            0 => 2,
            p => p,
        }
    }
    fn validate(&self) -> Result<(), TrainError> {
        bounds::positive("--cma-sigma", self.cma_sigma, MAX_SCALE)?;
        if self.normalise_features && !self.policy.is_linear() {
            return Err(TrainError::invalid(
                "--normalise-features",
                format!("with --policy {}", self.policy),
                "the normaliser folds into linear controllers only",
            ));
        }
        if self.cma_population == 1 {
            return Err(TrainError::invalid(
                "--cma-population",
                1,
                "a ranking needs at least 2 candidates (0: the default)",
            ));
        }
        bounds::at_most("--cma-population", self.cma_population, MAX_SAMPLES)
    }
    fn build(&self) -> Box<dyn Estimator> {
        Box::new(CmaEs::new(self.cma_sigma, self.cma_population))
    }
}

/// The flags of [`CmaEsSettings`].
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "CMA-ES")]
pub struct CmaEsArgs {
    /// CMA-ES: initial step size σ₀ (C₀ = I) [default: the task's --init-std; arm7 0.5].
    #[arg(long, value_name = "SIGMA")]
    pub cma_sigma: Option<f64>,
    /// CMA-ES: candidates per generation λ, one rollout each (0: 4 + ⌊3 ln n⌋ for n weights)
    /// [default: 0].
    #[arg(long, value_name = "LAMBDA")]
    pub cma_population: Option<usize>,
}

/// What `cma-es` carries from one generation to the next (checkpointed). Before the first
/// generation the vectors are empty (the dimension is not known until then).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CmaState {
    /// Generations done.
    pub generation: u64,
    /// Step size σ.
    pub sigma: f64,
    /// Evolution path of the step size, p_σ.
    pub p_sigma: Vec<f64>,
    /// Evolution path of the covariance, p_c.
    pub p_c: Vec<f64>,
    /// C, n × n row-major (exactly symmetric).
    pub cov: Vec<f64>,
}

impl CmaState {
    /// Every number is finite.
    pub fn check_finite(&self) -> Result<(), String> {
        if !self.sigma.is_finite() {
            return Err(format!("sigma {} is not finite", self.sigma));
        }
        finite("p_sigma", &self.p_sigma)?;
        finite("p_c", &self.p_c)?;
        finite("cov", &self.cov)
    }

    /// The state fits controllers of `n` weights; returns the decomposition of C (None before
    /// the first generation).
    fn check(&self, n: usize) -> Result<Option<Decomposition>, String> {
        self.check_finite()?;
        if self.sigma <= 0.0 {
            return Err(format!("sigma {} must be positive", self.sigma));
        }
        if self.p_sigma.is_empty() && self.p_c.is_empty() && self.cov.is_empty() {
            if self.generation != 0 {
                return Err(format!(
                    "generation {} has no covariance matrix",
                    self.generation
                ));
            }
            return Ok(None);
        }
        if n > MAX_CMA_WEIGHTS {
            return Err(format!(
                "{n} weights are more than the {MAX_CMA_WEIGHTS} cma-es accepts"
            ));
        }
        for (what, v, want) in [
            ("p_sigma", &self.p_sigma, n),
            ("p_c", &self.p_c, n),
            ("cov", &self.cov, n * n),
        ] {
            if v.len() != want {
                return Err(format!("{what} has {} entries, expected {want}", v.len()));
            }
        }
        for j in 0..n {
            for k in j + 1..n {
                if self.cov[j * n + k].to_bits() != self.cov[k * n + j].to_bits() {
                    return Err(format!("cov is not symmetric at ({j}, {k})"));
                }
            }
        }
        Decomposition::of(&self.cov, n).map(Some)
    }
}

/// C = B diag(d)² Bᵀ: the eigenvectors B (columns) and the square roots d of the eigenvalues.
#[derive(Debug, Clone)]
struct Decomposition {
    b: DMatrix<f64>,
    d: DVector<f64>,
}

impl Decomposition {
    /// The decomposition of the symmetric `cov` (n × n row-major); an error if it is not
    /// positive definite.
    fn of(cov: &[f64], n: usize) -> Result<Self, String> {
        let c = DMatrix::from_row_slice(n, n, cov);
        let eig = SymmetricEigen::new(c);
        if let Some(v) = eig
            .eigenvalues
            .iter()
            .find(|v| !(v.is_finite() && **v > 0.0))
        {
            return Err(format!("cov is not positive definite (eigenvalue {v:e})"));
        }
        Ok(Decomposition {
            d: eig.eigenvalues.map(f64::sqrt),
            b: eig.eigenvectors,
        })
    }

    /// The identity (C = I).
    fn identity(n: usize) -> Self {
        Decomposition {
            b: DMatrix::identity(n, n),
            d: DVector::from_element(n, 1.0),
        }
    }

    /// y = B D z, a draw of N(0, C) for z ~ N(0, I).
    fn y(&self, z: &DVector<f64>) -> DVector<f64> {
        &self.b * self.d.component_mul(z)
    }
}

/// The tutorial's strategy parameters for `n` weights and a generation of `lambda` candidates.
#[derive(Debug, Clone)]
struct Strategy {
    /// Recombination weights of the μ best (positive, summing to 1).
    weights: Vec<f64>,
    mu_eff: f64,
    c_sigma: f64,
    d_sigma: f64,
    c_c: f64,
    c_1: f64,
    c_mu: f64,
    /// E‖N(0, I)‖.
    chi_n: f64,
}

impl Strategy {
    fn new(n: usize, lambda: usize) -> Self {
        let nf = n as f64;
        let mu = lambda / 2;
        let half = ((lambda + 1) as f64 / 2.0).ln();
        let raw: Vec<f64> = (1..=mu).map(|i| half - (i as f64).ln()).collect();
        let sum: f64 = raw.iter().sum();
        let weights: Vec<f64> = raw.iter().map(|w| w / sum).collect();
        let mu_eff = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
        let c_sigma = (mu_eff + 2.0) / (nf + mu_eff + 5.0);
        let d_sigma = 1.0 + 2.0 * (((mu_eff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + c_sigma;
        let c_c = (4.0 + mu_eff / nf) / (nf + 4.0 + 2.0 * mu_eff / nf);
        let alpha_cov = 2.0;
        let c_1 = alpha_cov / ((nf + 1.3).powi(2) + mu_eff);
        let c_mu = (1.0 - c_1).min(
            alpha_cov * (mu_eff - 2.0 + 1.0 / mu_eff)
                / ((nf + 2.0).powi(2) + alpha_cov * mu_eff / 2.0),
        );
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        Strategy {
            weights,
            mu_eff,
            c_sigma,
            d_sigma,
            c_c,
            c_1,
            c_mu,
            chi_n,
        }
    }
}

/// (μ/μ_W, λ)-CMA-ES with CSA.
#[derive(Debug, Clone)]
pub struct CmaEs {
    /// λ (0: the default for the dimension).
    population: usize,
    state: CmaState,
    /// The decomposition of `state.cov` (None before the first generation: C = I).
    decomposition: Option<Decomposition>,
}

impl CmaEs {
    /// Starts at σ = `sigma0`, C = I; `population` candidates per generation (0: the default).
    pub fn new(sigma0: f64, population: usize) -> Self {
        CmaEs {
            population,
            state: CmaState {
                sigma: sigma0,
                ..CmaState::default()
            },
            decomposition: None,
        }
    }

    /// The current state (σ, paths, C).
    pub fn state(&self) -> &CmaState {
        &self.state
    }

    /// λ for `n` weights.
    pub fn lambda(&self, n: usize) -> usize {
        match self.population {
            0 => default_population(n),
            p => p,
        }
    }

    /// The dimension the state is for (None before the first generation).
    fn dim(&self) -> Option<usize> {
        (!self.state.p_sigma.is_empty()).then_some(self.state.p_sigma.len())
    }

    fn check_dim(&self, n: usize) -> Result<(), TrainError> {
        if n == 0 || n > MAX_CMA_WEIGHTS {
            return Err(TrainError::invalid(
                "--method",
                "cma-es",
                format!("the controller has {n} weights; cma-es takes 1 to {MAX_CMA_WEIGHTS}"),
            ));
        }
        match self.dim() {
            Some(d) if d != n => Err(TrainError::Dimension {
                what: "cma-es policy mean",
                expected: d,
                got: n,
            }),
            _ => Ok(()),
        }
    }

    /// The decomposition of C (the identity before the first generation).
    fn decomposition(&self, n: usize) -> Decomposition {
        self.decomposition
            .clone()
            .unwrap_or_else(|| Decomposition::identity(n))
    }
}

impl Estimator for CmaEs {
    fn name(&self) -> &'static str {
        "cma-es"
    }

    fn needs(&self) -> Needs {
        Needs::default()
    }

    /// λ candidates w_k = m + σ B D z_k (fewer, at least 2, only when the budget has fewer
    /// rollouts left); `eps` holds z_k.
    fn plan(&mut self, ctx: &PlanCtx<'_>) -> Result<Vec<Planned>, TrainError> {
        let p = ctx.policy;
        let n = p.n_weights();
        self.check_dim(n)?;
        let lambda = self.lambda(n).min(ctx.count);
        if lambda < 2 {
            return Err(TrainError::Estimator {
                method: "cma-es",
                reason: "a generation needs at least 2 candidates",
            });
        }
        let dec = self.decomposition(n);
        let sigma = self.state.sigma;
        Ok((0..lambda)
            .map(|k| {
                let mut rng = stream(ctx.seed, Purpose::Explore, ctx.first_episode + k as u64);
                let z = DVector::from_fn(n, |_, _| StandardNormal.sample(&mut rng));
                let y = dec.y(&z);
                let weights = p
                    .mean
                    .iter()
                    .zip(y.iter())
                    .map(|(m, y)| m + sigma * y)
                    .collect();
                Planned {
                    eps: z.as_slice().to_vec(),
                    weights,
                    noise: None,
                    active: false,
                    start_of: None,
                    start_seed: None,
                }
            })
            .collect())
    }

    /// Rank, recombine the μ best, update p_σ, σ, p_c and C; the estimate is Δm = σ y_w.
    fn estimate(
        &mut self,
        ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
    ) -> Result<Estimate, TrainError> {
        let n = ctx.policy.n_weights();
        self.check_dim(n)?;
        let lambda = plan.len();
        if outcomes.len() != lambda {
            return Err(TrainError::Dimension {
                what: "cma-es outcomes",
                expected: lambda,
                got: outcomes.len(),
            });
        }
        if lambda < 2 {
            return Err(TrainError::Estimator {
                method: "cma-es",
                reason: "a generation needs at least 2 candidates",
            });
        }
        if let Some(q) = plan.iter().find(|q| q.eps.len() != n) {
            return Err(TrainError::Dimension {
                what: "cma-es candidate",
                expected: n,
                got: q.eps.len(),
            });
        }
        let s = Strategy::new(n, lambda);
        let dec = self.decomposition(n);
        let mut order: Vec<usize> = (0..lambda).collect();
        // best first; ties by candidate index, so the ranking is deterministic
        order.sort_by(|&a, &b| outcomes[b].ret.total_cmp(&outcomes[a].ret).then(a.cmp(&b)));

        let mut z_w = DVector::zeros(n);
        let mut y_w = DVector::zeros(n);
        let mut ys = Vec::with_capacity(s.weights.len());
        for (w, &k) in s.weights.iter().zip(&order) {
            let z = DVector::from_column_slice(&plan[k].eps);
            let y = dec.y(&z);
            z_w.axpy(*w, &z, 1.0);
            y_w.axpy(*w, &y, 1.0);
            ys.push(y);
        }
        let st = &self.state;
        let sigma = st.sigma;
        let step: Vec<f64> = y_w.iter().map(|v| sigma * v).collect();

        let p_sigma0 = if st.p_sigma.is_empty() {
            DVector::zeros(n)
        } else {
            DVector::from_column_slice(&st.p_sigma)
        };
        let p_c0 = if st.p_c.is_empty() {
            DVector::zeros(n)
        } else {
            DVector::from_column_slice(&st.p_c)
        };
        // p_σ ← (1 − c_σ) p_σ + √(c_σ (2 − c_σ) μ_eff) C^{-1/2} y_w, C^{-1/2} y_w = B z_w
        let c_inv_half_y = &dec.b * &z_w;
        let p_sigma = p_sigma0 * (1.0 - s.c_sigma)
            + c_inv_half_y * (s.c_sigma * (2.0 - s.c_sigma) * s.mu_eff).sqrt();
        let ps_norm = p_sigma.norm();
        let g = st.generation as f64;
        let h_sigma = ps_norm / (1.0 - (1.0 - s.c_sigma).powf(2.0 * (g + 1.0))).sqrt()
            < (1.4 + 2.0 / (n as f64 + 1.0)) * s.chi_n;
        let h = if h_sigma { 1.0 } else { 0.0 };
        let p_c = p_c0 * (1.0 - s.c_c) + &y_w * (h * (s.c_c * (2.0 - s.c_c) * s.mu_eff).sqrt());
        let delta_h = (1.0 - h) * s.c_c * (2.0 - s.c_c);
        let keep = 1.0 + s.c_1 * delta_h - s.c_1 - s.c_mu;
        let mut cov = vec![0.0; n * n];
        for j in 0..n {
            for k in j..n {
                let old = if st.cov.is_empty() {
                    if j == k {
                        1.0
                    } else {
                        0.0
                    }
                } else {
                    st.cov[j * n + k]
                };
                let rank_mu: f64 = s
                    .weights
                    .iter()
                    .zip(&ys)
                    .map(|(w, y)| w * y[j] * y[k])
                    .sum();
                let v = keep * old + s.c_1 * p_c[j] * p_c[k] + s.c_mu * rank_mu;
                cov[j * n + k] = v;
                cov[k * n + j] = v;
            }
        }
        let next = CmaState {
            generation: st.generation + 1,
            sigma: sigma * ((s.c_sigma / s.d_sigma) * (ps_norm / s.chi_n - 1.0)).exp(),
            p_sigma: p_sigma.as_slice().to_vec(),
            p_c: p_c.as_slice().to_vec(),
            cov,
        };
        let non_finite = TrainError::NonFinite {
            what: "cma-es state",
            iteration: ctx.iteration,
        };
        if next.check_finite().is_err() || step.iter().any(|v| !v.is_finite()) {
            return Err(non_finite);
        }
        let decomposition = next
            .check(n)
            .map_err(|reason| state_error(self.name(), reason))?;
        self.state = next;
        self.decomposition = decomposition;
        Ok(Estimate {
            gradient: step,
            natural: None,
            bq_variance: None,
            error_sq: None,
            return_mean: None,
            direct: true,
        })
    }

    fn save_state(&self) -> Result<EstimatorState, TrainError> {
        save_checked(self.name(), EstimatorState::CmaEs(self.state.clone()))
    }

    fn load_state(&mut self, state: EstimatorState, dims: &StateDims) -> Result<(), TrainError> {
        let EstimatorState::CmaEs(s) = state else {
            return Err(wrong_kind(self.name(), "cma-es", &state));
        };
        let decomposition = s
            .check(dims.n_weights)
            .map_err(|r| state_error(self.name(), r))?;
        self.state = s;
        self.decomposition = decomposition;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicBool;

    use super::*;
    use crate::config::{Exploration, Method, TrainConfig};
    use crate::task::toy::{stop_after, PointMass};
    use crate::task::Task;
    use crate::trainer::{Checkpoint, NoObserver, RunEnd, TrainState, Trainer};
    use crate::update::apply_direct;
    use policy::PolicyState;

    /// The policy the registry gives cma-es for one action on `n` features: the mean alone.
    fn policy(n: usize) -> PolicyState {
        let mut c = TrainConfig::defaults("pendulum", Method::CmaEs).unwrap();
        c.set("normalise_features", false).unwrap();
        let p = c.method.initial_policy(1, n, None);
        assert!(p.log_std.is_empty() && p.normaliser.is_none());
        p
    }

    fn ctx(p: &PolicyState, it: usize, count: usize, seed: u64) -> PlanCtx<'_> {
        PlanCtx {
            policy: p,
            iteration: it,
            count,
            first_episode: (it * count) as u64,
            seed,
            horizon: 1,
            start_seeds: &[],
            start_block: 0,
            shared_starts: false,
            task: None,
        }
    }

    /// One generation on the return `f` of the weights, the mean stepped as the trainer steps
    /// it; returns the plan and the estimate.
    fn generation(
        e: &mut dyn Estimator,
        p: &mut PolicyState,
        it: usize,
        seed: u64,
        f: &dyn Fn(&[f64]) -> f64,
    ) -> (Vec<Planned>, Estimate) {
        let count = default_population(p.n_weights());
        let plan = e.plan(&ctx(p, it, count, seed)).unwrap();
        assert_eq!(plan.len(), count);
        let outcomes: Vec<Outcome> = plan
            .iter()
            .map(|q| Outcome {
                ret: f(&q.weights),
                length: 1,
                ..Outcome::default()
            })
            .collect();
        let est = e
            .estimate(&ctx(p, it, count, seed), &plan, &outcomes)
            .unwrap();
        assert!(est.direct);
        apply_direct(p, &est);
        (plan, est)
    }

    /// The ill-conditioned convex quadratic f(w) = −Σ c_i (w_i − t_i)², c_i = 10^{3i/(n−1)}
    /// (condition number 1000), and its optimum t.
    fn ellipsoid(n: usize) -> (impl Fn(&[f64]) -> f64, Vec<f64>) {
        let c: Vec<f64> = (0..n)
            .map(|i| 10f64.powf(3.0 * i as f64 / (n - 1) as f64))
            .collect();
        let t: Vec<f64> = (0..n).map(|i| 1.0 - 0.2 * i as f64).collect();
        let target = t.clone();
        let f = move |w: &[f64]| -> f64 {
            -w.iter()
                .zip(&c)
                .zip(&t)
                .map(|((w, c), t)| c * (w - t) * (w - t))
                .sum::<f64>()
        };
        (f, target)
    }

    fn distance(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt()
    }

    fn sigma(e: &dyn Estimator) -> f64 {
        match e.save_state().unwrap() {
            EstimatorState::CmaEs(s) => s.sigma,
            other => panic!("cma-es saved `{}` state", other.kind()),
        }
    }

    /// Generations until the mean is within 1e-3 of the optimum of the n = 10 ellipsoid, from
    /// m = 0 (distance 1.4) with σ₀ = 0.5; None if not within `limit`.
    fn generations_to_converge(seed: u64, limit: usize) -> Option<usize> {
        let n = 10;
        let (f, t) = ellipsoid(n);
        let mut e = CmaEs::new(0.5, 0);
        let mut p = policy(n);
        for it in 0..limit {
            generation(&mut e, &mut p, it, seed, &f);
            if distance(&p.mean, &t) < 1e-3 {
                return Some(it + 1);
            }
        }
        None
    }

    #[test]
    fn it_converges_on_an_ill_conditioned_quadratic() {
        // Measured on seeds 0-29: 190 to 256 generations (λ = 10, so 1900 to 2560 returns). An
        // independent implementation (the Python `cmaes` package, its negative weights set to
        // 0 to match this one) takes 189 to 256 on the same problem from the same start, and
        // 142 to 192 with its active update. The bound leaves a margin of about 1.5.
        const BOUND: usize = 400;
        for seed in 0..8 {
            let g = generations_to_converge(seed, BOUND);
            assert!(
                g.is_some(),
                "seed {seed}: not within 1e-3 in {BOUND} generations"
            );
        }
    }

    #[test]
    fn the_step_size_grows_on_a_slope_and_shrinks_at_the_optimum() {
        let n = 10;
        // far from anything, on a linear slope, started with a tiny σ: CSA grows it
        let slope = |w: &[f64]| w.iter().sum::<f64>();
        let mut e = CmaEs::new(1e-3, 0);
        let mut p = policy(n);
        for it in 0..40 {
            generation(&mut e, &mut p, it, 3, &slope);
        }
        // measured on seeds 0-4: σ = 0.23 to 1.9 after 40 generations (seed 3: 0.93)
        let grown = sigma(&e);
        assert!(grown > 1e-1, "σ after 40 generations on a slope: {grown:e}");
        // started at the optimum of the sphere with σ = 1: CSA shrinks it
        let sphere = |w: &[f64]| -w.iter().map(|v| v * v).sum::<f64>();
        let mut e = CmaEs::new(1.0, 0);
        let mut p = policy(n);
        for it in 0..100 {
            generation(&mut e, &mut p, it, 3, &sphere);
        }
        // measured on seeds 0-4: σ = 4e-4 to 1e-3 after 100 generations
        let shrunk = sigma(&e);
        assert!(
            shrunk < 1e-2,
            "σ after 100 generations at the optimum: {shrunk:e}"
        );
        assert!(distance(&p.mean, &[0.0; 10]) < 1e-2);
    }

    #[test]
    fn a_saved_state_round_trips_through_json_and_restores_bit_identical_behaviour() {
        let n = 10;
        let (f, _) = ellipsoid(n);
        let c = TrainConfig::defaults("reacher", Method::CmaEs).unwrap();
        let dims = StateDims {
            n_weights: n,
            feature_dim: n,
            horizon: 1,
        };
        // before the first generation (the state a fresh run saves) and after a few
        for done in [0, 6] {
            let mut a = c.method.build();
            let mut p = policy(n);
            for it in 0..done {
                generation(a.as_mut(), &mut p, it, 11, &f);
            }
            let saved = a.save_state().unwrap();
            assert_eq!(saved.kind(), "cma-es");
            let text = serde_json::to_string_pretty(&saved).unwrap();
            let back: EstimatorState = serde_json::from_str(&text).unwrap();
            assert_eq!(back, saved);
            let mut b = c.method.build();
            b.load_state(back, &dims).unwrap();
            assert_eq!(b.save_state().unwrap(), saved);
            let mut pb = p.clone();
            for it in done..done + 3 {
                let (plan_a, est_a) = generation(a.as_mut(), &mut p, it, 11, &f);
                let (plan_b, est_b) = generation(b.as_mut(), &mut pb, it, 11, &f);
                assert_eq!(plan_a, plan_b, "after {done}: plans differ after a restore");
                assert_eq!(
                    est_a, est_b,
                    "after {done}: estimates differ after a restore"
                );
            }
            assert_eq!(a.save_state().unwrap(), b.save_state().unwrap());
            if done > 0 {
                // the state matters: a fresh estimator does not reproduce the run
                let mut fresh = c.method.build();
                let mut pf = policy(n);
                pf.mean = pb.mean.clone();
                let (plan_f, _) = generation(fresh.as_mut(), &mut pf, done + 3, 11, &f);
                let (plan_a, _) = generation(a.as_mut(), &mut p, done + 3, 11, &f);
                assert_ne!(plan_f, plan_a, "the state had no effect");
            }
        }
    }

    #[test]
    fn a_state_that_does_not_fit_is_refused_and_changes_nothing() {
        let n = 3;
        let dims = StateDims {
            n_weights: n,
            feature_dim: n,
            horizon: 1,
        };
        let eye = |n: usize| -> Vec<f64> {
            (0..n * n)
                .map(|i| if i % (n + 1) == 0 { 1.0 } else { 0.0 })
                .collect()
        };
        let good = CmaState {
            generation: 4,
            sigma: 0.3,
            p_sigma: vec![0.1; n],
            p_c: vec![-0.2; n],
            cov: eye(n),
        };
        let with = |f: &dyn Fn(&mut CmaState)| {
            let mut s = good.clone();
            f(&mut s);
            EstimatorState::CmaEs(s)
        };
        let mut asym = eye(n);
        asym[1] = 0.5;
        let mut indefinite = eye(n);
        indefinite[0] = -1.0;
        let cases = [
            (with(&|s| s.cov = eye(2)), "cov has 4 entries, expected 9"),
            (
                with(&|s| s.p_sigma = vec![0.0; 4]),
                "p_sigma has 4 entries, expected 3",
            ),
            (with(&|s| s.p_c.clear()), "p_c has 0 entries, expected 3"),
            (
                with(&|s| s.cov = asym.clone()),
                "cov is not symmetric at (0, 1)",
            ),
            (
                with(&|s| s.cov = indefinite.clone()),
                "cov is not positive definite",
            ),
            (with(&|s| s.sigma = 0.0), "sigma 0 must be positive"),
            (with(&|s| s.p_c[1] = f64::NAN), "p_c[1] is not finite"),
            (
                EstimatorState::CmaEs(CmaState {
                    generation: 2,
                    sigma: 1.0,
                    ..CmaState::default()
                }),
                "generation 2 has no covariance matrix",
            ),
            (
                EstimatorState::Stateless,
                "it keeps `cma-es` state but was given `stateless` state",
            ),
        ];
        let mut e = CmaEs::new(0.5, 0);
        e.load_state(EstimatorState::CmaEs(good.clone()), &dims)
            .unwrap();
        for (state, want) in cases {
            let err = e.load_state(state, &dims).unwrap_err();
            assert!(matches!(err, TrainError::EstimatorState { .. }), "{err}");
            let msg = err.to_string();
            assert!(msg.contains(want) && msg.contains("cma-es"), "{msg}");
            assert_eq!(
                e.save_state().unwrap(),
                EstimatorState::CmaEs(good.clone()),
                "a refused state changed nothing"
            );
        }
        // the good state for another dimension
        let other = StateDims {
            n_weights: 4,
            ..dims
        };
        let err = e
            .load_state(EstimatorState::CmaEs(good.clone()), &other)
            .unwrap_err();
        assert!(
            err.to_string()
                .contains("p_sigma has 3 entries, expected 4"),
            "{err}"
        );
        // a restored estimator refuses a policy of another size
        let mut fresh = CmaEs::new(0.5, 0);
        fresh
            .load_state(EstimatorState::CmaEs(good), &dims)
            .unwrap();
        let p = policy(4);
        let err = fresh.plan(&ctx(&p, 0, 8, 0)).unwrap_err();
        assert!(matches!(err, TrainError::Dimension { .. }), "{err}");
    }

    #[test]
    fn settings_bound_both_ends_and_cma_es_has_no_exploration_to_choose() {
        let bad = |key: &str, v: serde_json::Value| {
            let mut c = TrainConfig::defaults("pendulum", Method::CmaEs).unwrap();
            c.set(key, v).unwrap();
            c.validate().unwrap_err().to_string()
        };
        assert!(bad("cma_sigma", 0.0.into()).contains("--cma-sigma"));
        assert!(bad("cma_sigma", 1e6.into()).contains("--cma-sigma"));
        assert!(bad("cma_population", 1.into()).contains("--cma-population"));
        assert!(bad("cma_population", 1001.into()).contains("--cma-population"));
        let mut c = TrainConfig::defaults("pendulum", Method::CmaEs).unwrap();
        assert_eq!(c.method.get().batch(), default_population(MAX_CMA_WEIGHTS));
        assert_eq!(c.method.get().min_batch(), 2);
        c.set("cma_population", 6).unwrap();
        c.validate().unwrap();
        assert_eq!((c.method.get().batch(), c.method.get().min_batch()), (6, 6));
        let v = serde_json::to_value(&c.method).unwrap();
        assert_eq!(v["method"], "cma-es");
        assert_eq!(v["cma_sigma"], 0.5, "the task's init_std");
        for key in ["exploration", "samples", "kl", "init_std"] {
            let err = c.set(key, 1).unwrap_err().to_string();
            assert!(err.contains("cma-es"), "{key}: {err}");
        }
        assert_eq!(c.exploration(), Exploration::Parameter);
        // the tutorial's λ
        assert_eq!(
            [1, 3, 4, 10, 105, 1000].map(default_population),
            [4, 7, 8, 10, 17, 24]
        );
    }

    fn config(threads: usize, population: usize, budget: usize) -> TrainConfig {
        let mut c = TrainConfig::defaults("pendulum", Method::CmaEs).unwrap();
        c.set("threads", threads).unwrap();
        c.set("seed", 7).unwrap();
        c.set("budget", budget).unwrap();
        c.set("eval_episodes", 3).unwrap();
        c.set("keep_going", true).unwrap();
        c.set("cma_population", population).unwrap();
        c.validate().unwrap();
        c
    }

    fn fingerprint(s: &TrainState) -> (Vec<u64>, Vec<u64>, String, usize, u64, usize) {
        (
            s.policy.mean.iter().map(|v| v.to_bits()).collect(),
            s.curve.iter().map(|p| p.eval_return.to_bits()).collect(),
            serde_json::to_string(&s.estimator).unwrap(),
            s.rollouts,
            s.env_steps,
            s.iteration,
        )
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
    fn runs_learn_do_not_depend_on_threads_and_resume_bit_identically() {
        let task = PointMass::default();
        // 3 weights: λ = 7, so 60 rollouts are 8 generations and a last one of 4
        let full = run_full(config(2, 0, 60), &task);
        assert_eq!(
            fingerprint(&run_full(config(1, 0, 60), &task)),
            fingerprint(&full)
        );
        assert_eq!((full.rollouts, full.iteration), (60, 9));
        let EstimatorState::CmaEs(s) = &full.estimator else {
            panic!("cma-es saved `{}` state", full.estimator.kind());
        };
        assert_eq!((s.generation, s.p_sigma.len(), s.cov.len()), (9, 3, 9));
        // the pendulum's defaults normalise the features: every learning step is counted
        let norm = full.policy.normaliser.as_ref().expect("a normaliser");
        assert_eq!(norm.count, full.env_steps as f64);
        let first = full.curve.first().unwrap().eval_return;
        let best = full
            .curve
            .iter()
            .map(|p| p.eval_return)
            .fold(f64::MIN, f64::max);
        assert!(best > first, "{first} -> best {best}");
        // an explicit λ never runs a short generation: 62 rollouts are 12 generations of 5
        let five = run_full(config(2, 5, 62), &task);
        assert_eq!((five.rollouts, five.iteration), (60, 12));
        // episodes 1-3 evaluate, 4-10 are generation 1, 11-13 evaluate, 14-20 generation 2
        let flag = AtomicBool::new(false);
        let stopper = stop_after(16, &flag);
        let ckpt_json = {
            let mut t = Trainer::new(config(1, 0, 60), &stopper).unwrap();
            assert_eq!(t.run(&mut NoObserver, &flag).unwrap(), RunEnd::Interrupted);
            serde_json::to_string(&t.checkpoint()).unwrap()
        };
        let ckpt: Checkpoint = serde_json::from_str(&ckpt_json).unwrap();
        assert_eq!(ckpt.state.iteration, 1);
        assert!(
            (1..7).contains(&ckpt.state.pending.len()),
            "the stop should land inside generation 2: {} pending",
            ckpt.state.pending.len()
        );
        let mut t = Trainer::from_checkpoint(ckpt, &task, 2).unwrap();
        assert_eq!(
            t.run(&mut NoObserver, &AtomicBool::new(false)).unwrap(),
            RunEnd::Finished
        );
        assert_eq!(fingerprint(t.state()), fingerprint(&full), "resume");
    }
}
