//! `evaluate` (seed Fig. 3) and `improve` (seed Fig. 4): many independent runs in parallel, each
//! with its own random stream derived from (seed, run index), so results do not depend on the
//! number of threads. Methods share the stream of a run (common random numbers): `bpg` and
//! `mc` see the same policy samples.

use policy::GaussianBandit;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::output::{fmt_opt, Csv, Legend, Panel, Series};
use super::problem::{
    estimate_sequence, true_gradient, Method, ModelSettings, ValidModel, THETA_0, THETA_OPT,
};
use crate::ExperimentError;

/// Numerical events of a whole experiment, reported beside the results.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Diagnostics {
    /// Runs (method × run, and × M for improve) whose Cholesky factor needed diagonal jitter.
    pub runs_with_jitter: usize,
    /// Largest jitter added anywhere.
    pub max_jitter: f64,
    /// Runs stopped because a factorisation failed even with jitter (counted as diverged).
    pub factorisation_failures: usize,
    /// Runs in total.
    pub runs: usize,
}

impl Diagnostics {
    fn add(&mut self, jitter: f64, failed: bool) {
        self.runs += 1;
        if jitter > 0.0 {
            self.runs_with_jitter += 1;
        }
        self.max_jitter = self.max_jitter.max(jitter);
        if failed {
            self.factorisation_failures += 1;
        }
    }
}

/// The random stream of one run.
pub fn run_rng(seed: u64, run: usize, salt: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    rng.set_stream(run as u64);
    rng
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        let (a, b) = (v[n / 2 - 1], v[n / 2]);
        if a.is_infinite() || b.is_infinite() {
            if a == b {
                a
            } else {
                f64::INFINITY
            }
        } else {
            0.5 * (a + b)
        }
    }
}

fn check_runs(runs: usize) -> Result<(), ExperimentError> {
    if runs == 0 {
        return Err(ExperimentError::invalid(
            "--runs",
            runs,
            "need at least one run",
        ));
    }
    Ok(train::bounds::at_most(
        "--runs",
        runs,
        train::bounds::MAX_BANDIT_RUNS,
    )?)
}

fn check_methods(methods: &[Method]) -> Result<(), ExperimentError> {
    if methods.is_empty() {
        return Err(ExperimentError::invalid(
            "--methods",
            "",
            "need at least one method",
        ));
    }
    Ok(())
}

/// Settings of `offbpg bandit evaluate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluateConfig {
    /// Largest number of samples M (the sweep is M = 1..=max_samples).
    pub max_samples: usize,
    /// Independent runs.
    pub runs: usize,
    /// Base seed.
    pub seed: u64,
    /// Methods to compare.
    pub methods: Vec<Method>,
    /// The policy θ = (μ, σ) at which the gradient is estimated.
    pub theta: [f64; 2],
    /// The Bayesian model.
    pub model: ModelSettings,
}

impl Default for EvaluateConfig {
    fn default() -> Self {
        Self {
            max_samples: 20,
            runs: 100,
            seed: 0,
            methods: Method::ALL.to_vec(),
            theta: THETA_0,
            model: ModelSettings::default(),
        }
    }
}

impl EvaluateConfig {
    /// Check every value once.
    pub fn validate(&self) -> Result<ValidModel, ExperimentError> {
        if self.max_samples == 0 {
            return Err(ExperimentError::invalid(
                "--max-samples",
                self.max_samples,
                "need at least one sample",
            ));
        }
        train::bounds::at_most(
            "--max-samples",
            self.max_samples,
            train::bounds::MAX_BANDIT_SAMPLES,
        )?;
        check_runs(self.runs)?;
        check_methods(&self.methods)?;
        GaussianBandit::new(self.theta[0], self.theta[1])
            .map_err(|e| ExperimentError::invalid("theta", format!("{:?}", self.theta), e))?;
        self.model.validate()
    }

    /// Number of progress units ([`evaluate`] calls `progress` once per run and method).
    pub fn work(&self) -> u64 {
        (self.runs * self.methods.len()) as u64
    }
}

/// One row of `bandit_evaluate.csv`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvaluateRow {
    /// Method.
    pub method: Method,
    /// Number of samples M.
    pub samples: usize,
    /// Runs aggregated.
    pub runs: usize,
    /// Mean over runs of ‖E[∇η | D] − ∇η‖.
    pub mean_error: f64,
    /// Median of the same.
    pub median_error: f64,
    /// Mean BQ variance (None for mc).
    pub mean_bq_variance: Option<f64>,
}

/// The CSV header, exactly as the issue specifies.
pub const EVALUATE_HEADER: [&str; 6] = [
    "method",
    "samples",
    "runs",
    "mean_error",
    "median_error",
    "mean_bq_variance",
];

/// Run the Fig. 3 experiment.
pub fn evaluate(
    cfg: &EvaluateConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<(Vec<EvaluateRow>, Diagnostics), ExperimentError> {
    let model = cfg.validate()?;
    let policy = GaussianBandit::new(cfg.theta[0], cfg.theta[1])
        .map_err(|e| ExperimentError::invalid("theta", "", e))?;
    let truth = true_gradient(cfg.theta[0], cfg.theta[1]);
    let jobs: Vec<(Method, usize)> = cfg
        .methods
        .iter()
        .flat_map(|&m| (0..cfg.runs).map(move |r| (m, r)))
        .collect();
    type RunResult = Result<Vec<(f64, Option<f64>, f64)>, ExperimentError>;
    let results: Vec<RunResult> = jobs
        .par_iter()
        .map(|&(method, run)| {
            let mut rng = run_rng(cfg.seed, run, 1);
            let seq = estimate_sequence(method, &policy, cfg.max_samples, &model, &mut rng)?;
            progress();
            Ok(seq
                .iter()
                .map(|e| {
                    let d0 = e.gradient[0] - truth[0];
                    let d1 = e.gradient[1] - truth[1];
                    ((d0 * d0 + d1 * d1).sqrt(), e.bq_variance, e.jitter)
                })
                .collect())
        })
        .collect();
    let mut per_job = Vec::with_capacity(results.len());
    let mut diag = Diagnostics::default();
    for r in results {
        let r = r?;
        diag.add(r.iter().map(|e| e.2).fold(0.0, f64::max), false);
        per_job.push(r);
    }
    let mut rows = Vec::new();
    for &method in &cfg.methods {
        let idx: Vec<usize> = jobs
            .iter()
            .enumerate()
            .filter(|(_, j)| j.0 == method)
            .map(|(i, _)| i)
            .collect();
        for m in 0..cfg.max_samples {
            let mut errs: Vec<f64> = idx.iter().map(|&i| per_job[i][m].0).collect();
            let mean_error = errs.iter().sum::<f64>() / errs.len() as f64;
            let vars: Vec<f64> = idx.iter().filter_map(|&i| per_job[i][m].1).collect();
            let mean_bq_variance =
                (!vars.is_empty()).then(|| vars.iter().sum::<f64>() / vars.len() as f64);
            rows.push(EvaluateRow {
                method,
                samples: m + 1,
                runs: cfg.runs,
                mean_error,
                median_error: median(&mut errs),
                mean_bq_variance,
            });
        }
    }
    Ok((rows, diag))
}

/// `bandit_evaluate.csv`.
pub fn evaluate_csv(rows: &[EvaluateRow]) -> Csv {
    let mut csv = Csv::new(&EVALUATE_HEADER);
    for r in rows {
        csv.row(&[
            r.method.name().to_string(),
            r.samples.to_string(),
            r.runs.to_string(),
            format!("{}", r.mean_error),
            format!("{}", r.median_error),
            fmt_opt(r.mean_bq_variance),
        ]);
    }
    csv
}

/// The Fig. 3 panels: error and BQ variance against M.
pub fn evaluate_panels(rows: &[EvaluateRow], methods: &[Method]) -> Vec<Panel> {
    let err = methods
        .iter()
        .map(|&m| {
            Series::marked(
                m.name(),
                rows.iter()
                    .filter(|r| r.method == m)
                    .map(|r| (r.samples as f64, r.mean_error))
                    .collect(),
            )
        })
        .collect();
    let var = methods
        .iter()
        .filter(|&&m| m != Method::Mc)
        .map(|&m| {
            Series::marked(
                m.name(),
                rows.iter()
                    .filter(|r| r.method == m)
                    .filter_map(|r| {
                        r.mean_bq_variance
                            .map(|v| (r.samples as f64, v.max(1e-300)))
                    })
                    .collect(),
            )
        })
        .collect();
    vec![
        Panel {
            title: "(a) gradient error at θ = (0, 3)".into(),
            x_label: "samples M".into(),
            y_label: "mean ‖E[∇η|D] − (6, −6)‖".into(),
            log_y: true,
            series: err,
            legend: Legend::UpperRight,
        },
        Panel {
            title: "(b) BQ variance".into(),
            x_label: "samples M".into(),
            y_label: "mean BQ variance".into(),
            log_y: true,
            series: var,
            legend: Legend::UpperRight,
        },
    ]
}

/// Settings of `offbpg bandit improve`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImproveConfig {
    /// Samples per policy evaluation (one curve per value).
    pub samples: Vec<usize>,
    /// Policy updates K.
    pub iterations: usize,
    /// Independent runs.
    pub runs: usize,
    /// Step size α of θ ← θ + α E[∇η | D].
    pub learning_rate: f64,
    /// Base seed.
    pub seed: u64,
    /// Methods to compare.
    pub methods: Vec<Method>,
    /// A run diverges when σ ≤ 0 is asked for, θ stops being finite, or ‖θ − θ_opt‖ exceeds
    /// this factor times the initial distance.
    pub divergence_factor: f64,
    /// The Bayesian model.
    pub model: ModelSettings,
}

impl Default for ImproveConfig {
    fn default() -> Self {
        Self {
            samples: vec![5, 10],
            iterations: 50,
            runs: 100,
            learning_rate: 0.05,
            seed: 0,
            methods: Method::ALL.to_vec(),
            divergence_factor: 10.0,
            model: ModelSettings::default(),
        }
    }
}

impl ImproveConfig {
    /// Check every value once.
    pub fn validate(&self) -> Result<ValidModel, ExperimentError> {
        if self.samples.is_empty() {
            return Err(ExperimentError::invalid(
                "--samples",
                "",
                "need at least one sample size",
            ));
        }
        if let Some(&m) = self.samples.iter().find(|&&m| m == 0) {
            return Err(ExperimentError::invalid(
                "--samples",
                m,
                "each sample size must be >= 1",
            ));
        }
        if self.iterations == 0 {
            return Err(ExperimentError::invalid(
                "--iterations",
                self.iterations,
                "need at least one iteration",
            ));
        }
        if let Some(&m) = self
            .samples
            .iter()
            .find(|&&m| m > train::bounds::MAX_BANDIT_SAMPLES)
        {
            train::bounds::at_most("--samples", m, train::bounds::MAX_BANDIT_SAMPLES)?;
        }
        train::bounds::at_most(
            "--iterations",
            self.iterations,
            train::bounds::MAX_BANDIT_ITERATIONS,
        )?;
        check_runs(self.runs)?;
        check_methods(&self.methods)?;
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(ExperimentError::invalid(
                "--learning-rate",
                self.learning_rate,
                "must be finite and > 0",
            ));
        }
        if !(self.divergence_factor.is_finite() && self.divergence_factor > 1.0) {
            return Err(ExperimentError::invalid(
                "divergence_factor",
                self.divergence_factor,
                "must be > 1",
            ));
        }
        self.model.validate()
    }

    /// Progress units: one per (method, M, run).
    pub fn work(&self) -> u64 {
        (self.methods.len() * self.samples.len() * self.runs) as u64
    }
}

/// One row of `bandit_improve.csv`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImproveRow {
    /// Method.
    pub method: Method,
    /// Samples per policy evaluation M.
    pub samples: usize,
    /// Iteration (0 = the initial policy).
    pub iteration: usize,
    /// Rollouts used so far (iteration · M).
    pub rollouts: usize,
    /// Median over runs of ‖θ_opt − θ‖ (a diverged run counts as +∞).
    pub median_distance: f64,
    /// Median over runs of σ (a diverged run keeps its last valid σ).
    pub median_sigma: f64,
    /// Runs that have diverged by this iteration.
    pub diverged_runs: usize,
}

/// The CSV header, exactly as the issue specifies.
pub const IMPROVE_HEADER: [&str; 7] = [
    "method",
    "samples",
    "iteration",
    "rollouts",
    "median_distance",
    "median_sigma",
    "diverged_runs",
];

/// A GP failure that the numbers at this θ caused (a factorisation that failed even with
/// jitter, non-finite values): the run counts as diverged. Anything else (a dimension
/// mismatch, an invalid parameter) is a programming error and stops the experiment.
fn numerical_failure(e: &gp_core::GpError) -> bool {
    use gp_core::GpError as G;
    matches!(
        e,
        G::NotPositiveDefinite { .. }
            | G::FisherNotPositiveDefinite { .. }
            | G::NonFinite { .. }
            | G::DegenerateTargets { .. }
    )
}

/// Per-iteration (distance, σ, diverged) of one run.
fn improve_run(
    method: Method,
    m: usize,
    cfg: &ImproveConfig,
    model: &ValidModel,
    run: usize,
) -> Result<ImproveRun, ExperimentError> {
    let mut rng = run_rng(cfg.seed, run, 2 + m as u64 * 16);
    let mut policy = GaussianBandit::new(THETA_0[0], THETA_0[1])
        .map_err(|e| ExperimentError::invalid("theta", "", e))?;
    let dist = |p: &GaussianBandit| {
        ((p.mu() - THETA_OPT[0]).powi(2) + (p.sigma() - THETA_OPT[1]).powi(2)).sqrt()
    };
    let limit = cfg.divergence_factor * dist(&policy);
    let mut out = vec![(dist(&policy), policy.sigma(), false)];
    let mut diverged = false;
    let mut max_jitter: f64 = 0.0;
    let mut failed = false;
    for _ in 0..cfg.iterations {
        if !diverged {
            let est = estimate_sequence(method, &policy, m, model, &mut rng);
            let g = match est {
                Ok(seq) => seq.last().map(|e| {
                    max_jitter = max_jitter.max(e.jitter);
                    e.gradient
                }),
                // A model that cannot be factorised at this θ stops the run: it counts as
                // diverged and is reported in the diagnostics.
                Err(ExperimentError::Gp(e)) if numerical_failure(&e) => {
                    failed = true;
                    None
                }
                Err(e) => return Err(e),
            };
            match g {
                Some(g) if g.iter().all(|v| v.is_finite()) => {
                    let theta = [
                        policy.mu() + cfg.learning_rate * g[0],
                        policy.sigma() + cfg.learning_rate * g[1],
                    ];
                    if policy.set_params(&theta).is_err() || dist(&policy) > limit {
                        diverged = true;
                    }
                }
                _ => diverged = true,
            }
        }
        let d = if diverged {
            f64::INFINITY
        } else {
            dist(&policy)
        };
        out.push((d, policy.sigma(), diverged));
    }
    Ok(ImproveRun {
        trace: out,
        max_jitter,
        failed,
    })
}

/// One improve run: per-iteration (distance, σ, diverged) and its numerical events.
struct ImproveRun {
    trace: Vec<(f64, f64, bool)>,
    max_jitter: f64,
    failed: bool,
}

/// Run the Fig. 4 experiment.
pub fn improve(
    cfg: &ImproveConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<(Vec<ImproveRow>, Diagnostics), ExperimentError> {
    let model = cfg.validate()?;
    let jobs: Vec<(Method, usize, usize)> = cfg
        .methods
        .iter()
        .flat_map(|&me| {
            cfg.samples
                .iter()
                .flat_map(move |&m| (0..cfg.runs).map(move |r| (me, m, r)))
        })
        .collect();
    type RunResult = Result<ImproveRun, ExperimentError>;
    let results: Vec<RunResult> = jobs
        .par_iter()
        .map(|&(method, m, run)| {
            let r = improve_run(method, m, cfg, &model, run);
            progress();
            r
        })
        .collect();
    let mut per_job = Vec::with_capacity(results.len());
    let mut diag = Diagnostics::default();
    for r in results {
        let r = r?;
        diag.add(r.max_jitter, r.failed);
        per_job.push(r.trace);
    }
    let mut rows = Vec::new();
    for &method in &cfg.methods {
        for &m in &cfg.samples {
            let idx: Vec<usize> = jobs
                .iter()
                .enumerate()
                .filter(|(_, j)| j.0 == method && j.1 == m)
                .map(|(i, _)| i)
                .collect();
            for it in 0..=cfg.iterations {
                let mut d: Vec<f64> = idx.iter().map(|&i| per_job[i][it].0).collect();
                let mut s: Vec<f64> = idx.iter().map(|&i| per_job[i][it].1).collect();
                rows.push(ImproveRow {
                    method,
                    samples: m,
                    iteration: it,
                    rollouts: it * m,
                    median_distance: median(&mut d),
                    median_sigma: median(&mut s),
                    diverged_runs: idx.iter().filter(|&&i| per_job[i][it].2).count(),
                });
            }
        }
    }
    Ok((rows, diag))
}

/// `bandit_improve.csv`.
pub fn improve_csv(rows: &[ImproveRow]) -> Csv {
    let mut csv = Csv::new(&IMPROVE_HEADER);
    for r in rows {
        csv.row(&[
            r.method.name().to_string(),
            r.samples.to_string(),
            r.iteration.to_string(),
            r.rollouts.to_string(),
            format!("{}", r.median_distance),
            format!("{}", r.median_sigma),
            r.diverged_runs.to_string(),
        ]);
    }
    csv
}

/// The Fig. 4 panels: distance and σ against iterations.
pub fn improve_panels(rows: &[ImproveRow], cfg: &ImproveConfig) -> Vec<Panel> {
    let mut dist = Vec::new();
    let mut sigma = Vec::new();
    let mut per_rollout = Vec::new();
    for &method in &cfg.methods {
        for &m in &cfg.samples {
            let sel: Vec<&ImproveRow> = rows
                .iter()
                .filter(|r| r.method == method && r.samples == m)
                .collect();
            let label = format!("{} M={m}", method.name());
            dist.push(Series::line(
                label.clone(),
                sel.iter()
                    .map(|r| (r.iteration as f64, r.median_distance))
                    .collect(),
            ));
            sigma.push(Series::line(
                label.clone(),
                sel.iter()
                    .map(|r| (r.iteration as f64, r.median_sigma))
                    .collect(),
            ));
            per_rollout.push(Series::line(
                label,
                sel.iter()
                    .map(|r| (r.rollouts as f64, r.median_distance))
                    .collect(),
            ));
        }
    }
    vec![
        Panel {
            title: "(a) distance to θ_opt = (3, 0)".into(),
            x_label: "iteration".into(),
            y_label: "median ‖θ_opt − θ‖".into(),
            log_y: true,
            series: dist,
            legend: Legend::UpperRight,
        },
        Panel {
            title: "(b) policy standard deviation σ".into(),
            x_label: "iteration".into(),
            y_label: "median σ".into(),
            log_y: false,
            series: sigma,
            legend: Legend::UpperRight,
        },
        Panel {
            title: "(c) distance against rollouts".into(),
            x_label: "rollouts (iteration × M)".into(),
            y_label: "median ‖θ_opt − θ‖".into(),
            log_y: true,
            series: per_rollout,
            legend: Legend::UpperRight,
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let cfg = ImproveConfig {
            runs: 4,
            iterations: 5,
            samples: vec![3],
            ..ImproveConfig::default()
        };
        let go = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| improve(&cfg, &|| {}).unwrap().0)
        };
        let (a, b) = (go(1), go(2));
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.median_distance.to_bits(), y.median_distance.to_bits());
            assert_eq!(x.median_sigma.to_bits(), y.median_sigma.to_bits());
        }
    }

    #[test]
    fn exact_gradients_follow_the_closed_form_path() {
        // Off-BPG with >= 3 samples is exact here, so θ follows θ_k+1 = θ_k + α ∇η(θ_k):
        // μ − 3 and σ both shrink by (1 − 2α) per step.
        let cfg = ImproveConfig {
            runs: 3,
            iterations: 10,
            samples: vec![5],
            methods: vec![Method::OffBpg],
            ..ImproveConfig::default()
        };
        let (rows, diag) = improve(&cfg, &|| {}).unwrap();
        let expect = 18f64.sqrt() * (1.0 - 2.0 * cfg.learning_rate).powi(10);
        let last = rows.last().unwrap();
        assert!(
            (last.median_distance - expect).abs() < 1e-4 * expect,
            "{last:?} vs {expect}"
        );
        assert_eq!(last.diverged_runs, 0);
        assert_eq!(diag.factorisation_failures, 0);
    }

    #[test]
    fn evaluate_aggregates_one_row_per_method_and_m() {
        let cfg = EvaluateConfig {
            runs: 3,
            max_samples: 4,
            ..EvaluateConfig::default()
        };
        let (rows, _) = evaluate(&cfg, &|| {}).unwrap();
        assert_eq!(rows.len(), 3 * 4);
        assert!(rows
            .iter()
            .all(|r| (r.method == Method::Mc) == r.mean_bq_variance.is_none()));
        assert!(EvaluateConfig {
            runs: 0,
            ..cfg.clone()
        }
        .validate()
        .is_err());
        assert!(ImproveConfig {
            learning_rate: -1.0,
            ..ImproveConfig::default()
        }
        .validate()
        .is_err());
        assert!(ImproveConfig {
            samples: vec![5, 0],
            ..ImproveConfig::default()
        }
        .validate()
        .is_err());
    }

    #[test]
    fn median_handles_even_counts_and_infinities() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(&mut [1.0, f64::INFINITY]), f64::INFINITY);
        assert_eq!(
            median(&mut [f64::INFINITY, f64::INFINITY, 1.0]),
            f64::INFINITY
        );
    }
}
