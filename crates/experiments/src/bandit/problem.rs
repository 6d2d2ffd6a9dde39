//! The seed's bandit (§5): policy N(μ, σ²) with θ = (μ, σ), reward r(a) = −(a − 3)², and the
//! three gradient estimators compared in its Figs. 3–4.

use gp_core::{
    ActiveSampler, GaussianMeasure, GpError, Hyper, HyperSpec, QuadraticFisher, Quadrature,
    SamplerConfig, ScoreMap,
};
use nalgebra::{DMatrix, DVector};
use policy::GaussianBandit;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::ExperimentError;

/// The optimum θ_opt = (3, 0) (σ → 0 at a = 3).
pub const THETA_OPT: [f64; 2] = [3.0, 0.0];
/// The paper's starting policy θ_0 = (0, 3).
pub const THETA_0: [f64; 2] = [0.0, 3.0];

/// r(a) = −(a − 3)².
pub fn reward(a: f64) -> f64 {
    -(a - 3.0) * (a - 3.0)
}

/// ∇η(θ) for η = E\[r\] = −((μ − 3)² + σ²): (2(3 − μ), −2σ).
pub fn true_gradient(mu: f64, sigma: f64) -> [f64; 2] {
    [2.0 * (3.0 - mu), -2.0 * sigma]
}

/// How a gradient is estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Method {
    /// Off-BPG: BPG Model 1 with every sample picked by the active sampler (Algorithm 1).
    #[serde(rename = "off-bpg")]
    OffBpg,
    /// BPG Model 1 with samples drawn from the policy.
    #[serde(rename = "bpg")]
    Bpg,
    /// Monte Carlo (1/M) Σ r(a_i) u(a_i).
    #[serde(rename = "mc")]
    Mc,
}

impl Method {
    /// All methods, in report order.
    pub const ALL: [Method; 3] = [Method::OffBpg, Method::Bpg, Method::Mc];

    /// The CLI / CSV name.
    pub fn name(self) -> &'static str {
        match self {
            Method::OffBpg => "off-bpg",
            Method::Bpg => "bpg",
            Method::Mc => "mc",
        }
    }

    /// Parse a CLI name.
    pub fn parse(s: &str) -> Result<Self, ExperimentError> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| ExperimentError::UnknownMethod {
                name: s.to_string(),
                known: Self::ALL.map(Method::name).join(", "),
            })
    }

    /// Parse a comma-separated list (no duplicates, at least one).
    pub fn parse_list(s: &str) -> Result<Vec<Self>, ExperimentError> {
        let mut out = Vec::new();
        for part in s.split(',').map(str::trim) {
            let m = Self::parse(part)?;
            if out.contains(&m) {
                return Err(ExperimentError::invalid(
                    "--methods",
                    s,
                    format!("`{part}` is listed twice"),
                ));
            }
            out.push(m);
        }
        Ok(out)
    }
}

/// Which Fisher information the kernel uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FisherSource {
    /// The analytic G = diag(1/σ², 2/σ²).
    Known,
    /// Ĝ = (1/M) Σ u_i u_iᵀ + δ I from the passive samples (δ = 1e-3 · tr(Ĝ)/2); Off-BPG's
    /// samples are not draws of the policy, so Off-BPG always uses the analytic G.
    Estimated,
}

/// What is subtracted from the rewards before estimating (∫ b u p = 0, so any constant leaves
/// the true gradient unchanged).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Baseline {
    /// Nothing (the paper).
    None,
    /// The mean reward of the current batch of M samples.
    Mean,
}

/// A hyperparameter as given on the command line: a number or `fit`.
pub fn parse_hyper(
    flag: &'static str,
    s: &str,
    allow_zero: bool,
) -> Result<Hyper, ExperimentError> {
    if s == "fit" {
        return Ok(Hyper::Fit);
    }
    let v: f64 = s
        .parse()
        .map_err(|_| ExperimentError::invalid(flag, s, "expected a number or `fit`"))?;
    let ok = v.is_finite() && (v > 0.0 || (allow_zero && v == 0.0));
    if !ok {
        let need = if allow_zero { ">= 0" } else { "> 0" };
        return Err(ExperimentError::invalid(
            flag,
            s,
            format!("must be finite and {need}, or `fit`"),
        ));
    }
    Ok(Hyper::Fixed(v))
}

/// The Bayesian model shared by `bpg` and `off-bpg`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelSettings {
    /// Observation-noise variance of the GP on y = r u (fixed, or fitted by marginal likelihood).
    pub noise: Hyper,
    /// Amplitude of the quadratic Fisher kernel (1 = the paper's kernel, or fitted).
    pub amplitude: Hyper,
    /// Known or estimated Fisher information (the latter for `bpg` only).
    pub fisher: FisherSource,
    /// Baseline subtracted from the rewards (all methods).
    pub baseline: Baseline,
    /// The active sampler (trust region, starts, iterations).
    pub sampler: SamplerConfig,
}

impl Default for ModelSettings {
    fn default() -> Self {
        Self {
            noise: Hyper::Fixed(1e-6),
            amplitude: Hyper::Fixed(1.0),
            fisher: FisherSource::Known,
            baseline: Baseline::None,
            sampler: SamplerConfig {
                starts: 4,
                max_iterations: 30,
                ..SamplerConfig::default()
            },
        }
    }
}

impl ModelSettings {
    /// The sampler's flags: `--trust-radius` finite and > 0, at least one of `--starts` (checked
    /// as soon as the flags are read, before [`ModelSettings::validate`]).
    pub fn check_sampler(&self) -> Result<(), ExperimentError> {
        let r = self.sampler.trust_radius;
        if !(r.is_finite() && r > 0.0) {
            return Err(ExperimentError::invalid(
                "--trust-radius",
                r,
                "must be finite and > 0",
            ));
        }
        if self.sampler.starts == 0 {
            return Err(ExperimentError::invalid(
                "--starts",
                0,
                "need at least one start",
            ));
        }
        train::bounds::at_most(
            "--starts",
            self.sampler.starts,
            train::bounds::MAX_SAMPLER_STARTS,
        )?;
        Ok(())
    }

    /// Validate once and keep the built sampler.
    pub fn validate(&self) -> Result<ValidModel, ExperimentError> {
        let sampler = self
            .sampler
            .build()
            .map_err(|e| ExperimentError::invalid("sampler", "", e))?;
        let spec = HyperSpec {
            amplitude: self.amplitude,
            noise_var: self.noise,
            ..HyperSpec::default()
        };
        spec.validate()
            .map_err(|e| ExperimentError::invalid("--noise/--amplitude", "", e))?;
        Ok(ValidModel {
            settings: *self,
            sampler,
            spec,
        })
    }
}

/// Validated [`ModelSettings`].
#[derive(Debug, Clone, Copy)]
pub struct ValidModel {
    /// The settings.
    pub settings: ModelSettings,
    sampler: ActiveSampler,
    spec: HyperSpec,
}

/// The bandit policy's score as a gp-core [`ScoreMap`] (x = action), with the Fisher information
/// the kernel should use.
#[derive(Debug, Clone)]
pub struct BanditScore {
    policy: GaussianBandit,
    fisher: DMatrix<f64>,
}

impl BanditScore {
    /// With the analytic G.
    pub fn known(policy: GaussianBandit) -> Self {
        Self {
            policy,
            fisher: policy.fisher(),
        }
    }

    /// With a given G (e.g. an estimate).
    pub fn with_fisher(policy: GaussianBandit, fisher: DMatrix<f64>) -> Self {
        Self { policy, fisher }
    }
}

impl ScoreMap for BanditScore {
    fn input_dim(&self) -> usize {
        1
    }

    fn param_dim(&self) -> usize {
        2
    }

    fn score(&self, x: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&self.policy.score_array(x[0]));
    }

    fn score_jacobian(&self, x: &[f64], out: &mut DMatrix<f64>) {
        let j = self.policy.score_jacobian_array(x[0]);
        out[(0, 0)] = j[0];
        out[(1, 0)] = j[1];
    }

    fn fisher(&self) -> DMatrix<f64> {
        self.fisher.clone()
    }
}

/// Ĝ = (1/M) Σ u uᵀ + δ I with δ = 1e-3 · tr(Ĝ)/2.
pub fn estimated_fisher(policy: &GaussianBandit, actions: &[f64]) -> DMatrix<f64> {
    let mut g = DMatrix::zeros(2, 2);
    for &a in actions {
        let u = policy.score(a);
        g += &u * u.transpose();
    }
    g /= actions.len().max(1) as f64;
    let delta = 1e-3 * g.trace() / 2.0;
    let delta = if delta > 0.0 { delta } else { 1e-12 };
    g + DMatrix::identity(2, 2) * delta
}

/// A gradient estimate after M samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// E[∇η | D] (or the MC average).
    pub gradient: [f64; 2],
    /// The BQ variance (one diagonal element of the isotropic covariance); None for `mc`.
    pub bq_variance: Option<f64>,
    /// Largest diagonal jitter the Cholesky factor needed so far (0 when none).
    pub jitter: f64,
}

fn baseline_of(b: Baseline, rewards: &[f64]) -> f64 {
    match b {
        Baseline::None => 0.0,
        Baseline::Mean => rewards.iter().sum::<f64>() / rewards.len().max(1) as f64,
    }
}

fn gp_err(e: GpError) -> ExperimentError {
    ExperimentError::Gp(e)
}

/// Estimates of ∇η at `policy` after each of M = 1..=n samples (one sequential design per call,
/// as in the seed's Algorithm 2 policy-evaluation loop).
pub fn estimate_sequence<R: Rng + ?Sized>(
    method: Method,
    policy: &GaussianBandit,
    n: usize,
    model: &ValidModel,
    rng: &mut R,
) -> Result<Vec<Estimate>, ExperimentError> {
    let mut out = Vec::with_capacity(n);
    let mut actions: Vec<f64> = Vec::with_capacity(n);
    match method {
        Method::Mc => {
            for m in 1..=n {
                actions.push(policy.sample(rng));
                let rewards: Vec<f64> = actions.iter().map(|&a| reward(a)).collect();
                let b = baseline_of(model.settings.baseline, &rewards);
                let mut sum = [0.0; 2];
                for (&a, &r) in actions.iter().zip(&rewards) {
                    let u = policy.score_array(a);
                    sum[0] += (r - b) * u[0];
                    sum[1] += (r - b) * u[1];
                }
                out.push(Estimate {
                    gradient: [sum[0] / m as f64, sum[1] / m as f64],
                    bq_variance: None,
                    jitter: 0.0,
                });
            }
        }
        Method::Bpg | Method::OffBpg => {
            let measure = GaussianMeasure::scalar(policy.mu(), policy.sigma()).map_err(gp_err)?;
            let initial_amp = match model.spec.amplitude {
                Hyper::Fixed(a) => a,
                Hyper::Fit => 1.0,
            };
            let initial_noise = match model.spec.noise_var {
                Hyper::Fixed(s) => s,
                Hyper::Fit => 1e-2,
            };
            let estimated =
                method == Method::Bpg && model.settings.fisher == FisherSource::Estimated;
            let kernel =
                QuadraticFisher::new(BanditScore::known(*policy), initial_amp).map_err(gp_err)?;
            let mut quad = Quadrature::new(kernel, initial_noise).map_err(gp_err)?;
            let fit = !matches!(
                model.spec,
                HyperSpec {
                    amplitude: Hyper::Fixed(_),
                    noise_var: Hyper::Fixed(_),
                    ..
                }
            );
            for _ in 1..=n {
                let a = match method {
                    Method::OffBpg => {
                        model.sampler.pick(&quad, &measure, rng).map_err(gp_err)?.x[0]
                    }
                    _ => policy.sample(rng),
                };
                actions.push(a);
                let rewards: Vec<f64> = actions.iter().map(|&a| reward(a)).collect();
                let b = baseline_of(model.settings.baseline, &rewards);
                let returns = DVector::from_iterator(rewards.len(), rewards.iter().map(|r| r - b));
                if estimated {
                    let g = estimated_fisher(policy, &actions);
                    let k = QuadraticFisher::new(BanditScore::with_fisher(*policy, g), initial_amp)
                        .map_err(gp_err)?;
                    let xs: Vec<DVector<f64>> = actions
                        .iter()
                        .map(|&a| DVector::from_element(1, a))
                        .collect();
                    quad = Quadrature::with_points(k, initial_noise, &xs).map_err(gp_err)?;
                } else {
                    quad.push(&[a]).map_err(gp_err)?;
                }
                // The design is chosen before y is seen; a fit (if asked) only changes the model
                // used for this estimate and the next pick.
                if fit {
                    quad.fit_to_returns(&returns, &model.spec).map_err(gp_err)?;
                }
                let g = quad.gradient_mean(&returns).map_err(gp_err)?;
                let jitter = quad.gp().jitter().iter().copied().fold(0.0, f64::max);
                out.push(Estimate {
                    gradient: [g[0], g[1]],
                    bq_variance: Some(quad.variance()),
                    jitter,
                });
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn model(noise: f64, baseline: Baseline) -> ValidModel {
        ModelSettings {
            noise: Hyper::Fixed(noise),
            baseline,
            ..ModelSettings::default()
        }
        .validate()
        .unwrap()
    }

    fn err(e: &Estimate, mu: f64, sigma: f64) -> f64 {
        let t = true_gradient(mu, sigma);
        ((e.gradient[0] - t[0]).powi(2) + (e.gradient[1] - t[1]).powi(2)).sqrt()
    }

    #[test]
    fn score_adapter_jacobian_matches_finite_differences() {
        let s = BanditScore::known(GaussianBandit::new(0.4, 1.7).unwrap());
        let mut j = DMatrix::zeros(2, 1);
        s.score_jacobian(&[0.9], &mut j);
        let h = 1e-6;
        let (mut up, mut dn) = ([0.0; 2], [0.0; 2]);
        s.score(&[0.9 + h], &mut up);
        s.score(&[0.9 - h], &mut dn);
        for i in 0..2 {
            let fd = (up[i] - dn[i]) / (2.0 * h);
            assert!((j[(i, 0)] - fd).abs() < 1e-6 * (1.0 + fd.abs()));
        }
    }

    #[test]
    fn off_bpg_builds_an_exact_quadrature_rule_from_three_samples() {
        // R(a) u(a) is a polynomial of degree 4 in a, inside the span of the quadratic Fisher
        // kernel's features; 3 well-placed nodes with free weights integrate degree 4 exactly.
        let p = GaussianBandit::new(0.0, 3.0).unwrap();
        let m = model(1e-6, Baseline::None);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let seq = estimate_sequence(Method::OffBpg, &p, 3, &m, &mut rng).unwrap();
        assert!(
            err(&seq[2], 0.0, 3.0) < 1e-3,
            "error after 3 active samples: {:?}",
            seq[2]
        );
        assert!(seq[2].bq_variance.unwrap() < 1e-5);
        assert!(
            seq[1].bq_variance.unwrap() > 0.5,
            "two samples cannot pin the integral down"
        );
        // The design itself is a 3-node quadrature rule for N(μ, σ²) that is exact up to degree
        // 4 (the span of the kernel's features): the weights C z integrate every monomial.
        let kernel = QuadraticFisher::new(BanditScore::known(p), 1.0).unwrap();
        let mut q = Quadrature::new(kernel, 1e-6).unwrap();
        let measure = GaussianMeasure::scalar(0.0, 3.0).unwrap();
        let picks = m.sampler.design(&mut q, &measure, 3, &mut rng).unwrap();
        let w = q.weights().column(0).clone_owned();
        for (k, moment) in [1.0, 0.0, 1.0, 0.0, 3.0].into_iter().enumerate() {
            let est: f64 = picks
                .iter()
                .zip(w.iter())
                .map(|(p, wi)| wi * (p.x[0] / 3.0).powi(k as i32))
                .sum();
            assert!(
                (est - moment).abs() < 1e-4,
                "E[t^{k}]: rule gives {est}, exact {moment}"
            );
        }
        assert!(picks.iter().all(|p| p.x[0].abs() <= 9.0 + 1e-12));
    }

    #[test]
    fn bpg_with_known_fisher_is_exact_from_five_random_samples() {
        let p = GaussianBandit::new(0.5, 2.0).unwrap();
        let m = model(1e-9, Baseline::None);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let seq = estimate_sequence(Method::Bpg, &p, 6, &m, &mut rng).unwrap();
        assert!(err(&seq[5], 0.5, 2.0) < 1e-3, "{:?}", seq[5]);
        // With four samples the degree-4 feature space is not pinned down.
        assert!(err(&seq[3], 0.5, 2.0) > 1e-2);
    }

    #[test]
    fn baseline_does_not_change_an_exact_estimate_and_helps_a_noisy_one() {
        // Far from the optimum with a narrow policy, R ≈ −9 is mostly a constant, which a noisy
        // GP leaks into the σ-component of the gradient unless it is subtracted.
        let p = GaussianBandit::new(0.0, 0.3).unwrap();
        let run = |noise, b| {
            let mut rng = ChaCha8Rng::seed_from_u64(6);
            estimate_sequence(Method::OffBpg, &p, 5, &model(noise, b), &mut rng).unwrap()[4]
        };
        let (a, b) = (run(1e-9, Baseline::None), run(1e-9, Baseline::Mean));
        assert!(
            (a.gradient[0] - b.gradient[0]).abs() < 1e-4
                && (a.gradient[1] - b.gradient[1]).abs() < 1e-4
        );
        let (c, d) = (run(1.0, Baseline::None), run(1.0, Baseline::Mean));
        assert!(
            err(&d, 0.0, 0.3) < 0.5 * err(&c, 0.0, 0.3),
            "baseline should reduce the noisy bias: {c:?} vs {d:?}"
        );
    }

    #[test]
    fn method_lists_are_validated() {
        assert_eq!(
            Method::parse_list("mc,off-bpg").unwrap(),
            vec![Method::Mc, Method::OffBpg]
        );
        assert!(matches!(
            Method::parse_list("mc,nope"),
            Err(ExperimentError::UnknownMethod { .. })
        ));
        assert!(Method::parse_list("mc,mc").is_err());
        assert!(parse_hyper("--noise", "-1", true).is_err());
        assert!(parse_hyper("--amplitude", "0", false).is_err());
        assert_eq!(
            parse_hyper("--noise", "0", true).unwrap(),
            Hyper::Fixed(0.0)
        );
        assert_eq!(parse_hyper("--noise", "fit", true).unwrap(), Hyper::Fit);
    }

    #[test]
    fn estimated_fisher_converges_to_the_analytic_one() {
        let p = GaussianBandit::new(1.0, 0.5).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let a: Vec<f64> = (0..200_000).map(|_| p.sample(&mut rng)).collect();
        let g = estimated_fisher(&p, &a);
        let t = p.fisher();
        // Relative Monte-Carlo error of E[u_σ²] with 2e5 draws is ~0.5 %; damping adds 0.1 %.
        for i in 0..2 {
            assert!((g[(i, i)] / t[(i, i)] - 1.0).abs() < 0.03, "{g} vs {t}");
        }
        assert!(g[(0, 1)].abs() < 0.03 * t[(0, 0)]);
    }
}
