//! The cost of one active pick as the design grows, beside the cost of one full rollout
//! measured in the same process (a pick at M = 100 must cost less than the rollout it
//! chooses). Used by `offbpg bench-pick`; measurements only, nothing here is asserted on in tests.
//!
//! For each design size M, M points are drawn from the policy's measure N(0, diag s²) (d weights,
//! s = 0.5) and added to the estimator's quadrature incrementally (not timed); one pick — the
//! multi-start projected descent that `offbpg train` runs, with its default settings — is then
//! timed `repeats` times from different start streams and the median is reported.
//!
//! - `off-bpg-se`: gp-core's [`GradientBq`] (SE kernel, ℓ = 1, noise ratio 0.1, trace weights s²)
//!   with trust region 3 (its default).
//! - `off-bpg`: BPG Model 1 (quadratic Fisher kernel on ε = (w − m)/s) with trust region 2, on
//!   gp-core's [`WhitenedModel1`] (what `offbpg train` picks with in parameter exploration).
//!
//! `tolerance` is the sampler's relative stopping rule ([`SamplerConfig::tolerance`]) and
//! `memory` its quasi-Newton memory ([`SamplerConfig::memory`]); each row
//! reports the mean relative variance reduction its picks reached, so that cheaper settings can
//! be judged on what they give up.
//!
//! The rollout is one full episode of `rollout_env` under sim's hand-tuned reference controller
//! (reacher: 50 steps, 100 physics steps; pendulum: 1000 steps, 2000 physics steps),
//! single-threaded through sim's [`sim::rollout::Runner`]; the best of
//! several rounds is used.

use std::time::Instant;

use gp_core::{
    fit_se, ActiveSampler, GaussianMeasure, GradientBq, SamplerConfig, SquaredExponential,
    VarianceObjective, WhitenedModel1,
};
use nalgebra::DVector;
use serde::Serialize;

use train::estimator::{bq::BqModel, se::DEFAULT_TRUST_REGION};
use train::seeds::{stream, Purpose};

use crate::error::ExperimentError;

fn gp(e: gp_core::GpError) -> ExperimentError {
    ExperimentError::Gp(e)
}

/// Whose pick is timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PickMethod {
    OffBpgSe,
    OffBpg,
}

impl PickMethod {
    pub fn name(self) -> &'static str {
        match self {
            PickMethod::OffBpgSe => "off-bpg-se",
            PickMethod::OffBpg => "off-bpg",
        }
    }

    /// From the command-line name.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "off-bpg-se" => Some(PickMethod::OffBpgSe),
            "off-bpg" => Some(PickMethod::OffBpg),
            _ => None,
        }
    }
}

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct PickBench {
    pub sizes: Vec<usize>,
    pub dim: usize,
    pub methods: Vec<PickMethod>,
    pub repeats: usize,
    pub episodes: usize,
    pub rounds: usize,
    pub starts: usize,
    pub steps: usize,
    /// The sampler's relative stopping tolerance ([`SamplerConfig::tolerance`]).
    pub tolerance: f64,
    /// Quasi-Newton memory of the descent ([`SamplerConfig::memory`]; 0: steepest descent).
    pub memory: usize,
    pub seed: u64,
    /// The task whose rollout the picks are compared with.
    pub rollout_env: sim::TaskKind,
}

/// One (method, M) measurement.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PickRow {
    pub method: &'static str,
    pub m: usize,
    /// Median seconds of one pick.
    pub pick_seconds: f64,
    /// Mean objective evaluations (value and gradient) per pick.
    pub evaluations: f64,
    /// pick_seconds / rollout_seconds.
    pub ratio_to_rollout: f64,
    /// Mean relative variance reduction of the pick, (V_before − V(x)) / V_before.
    pub reduction: f64,
}

/// Everything measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PickReport {
    pub dim: usize,
    pub starts: usize,
    pub steps: usize,
    pub repeats: usize,
    /// The task of the reference rollout.
    pub rollout_env: &'static str,
    /// Seconds of one full rollout of it (best round, one thread).
    pub rollout_seconds: f64,
    /// Its length in environment steps.
    pub rollout_env_steps: usize,
    pub picks: Vec<PickRow>,
    /// off-bpg-se's hyperparameter fit on each design, ARD and shared (when off-bpg-se is
    /// measured).
    pub se_fits: Vec<FitRow>,
}

/// One fit of off-bpg-se's length-scales and noise ratio (its settings in `train`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitRow {
    pub m: usize,
    /// One length-scale shared by every weight (else one per weight, ARD).
    pub shared: bool,
    /// Seconds of one fit (best of `repeats`).
    pub fit_seconds: f64,
    /// Likelihood evaluations of the fit.
    pub evaluations: usize,
    /// fit_seconds / rollout_seconds.
    pub ratio_to_rollout: f64,
}

/// Time off-bpg-se's fit on `points`, with smooth standardised targets.
fn time_fit(
    points: &[DVector<f64>],
    s: f64,
    shared: bool,
    repeats: usize,
) -> Result<(f64, usize), ExperimentError> {
    let d = points[0].len();
    let raw: Vec<f64> = points
        .iter()
        .map(|p| (p.iter().sum::<f64>() / (d as f64).sqrt()).sin())
        .collect();
    let y = DVector::from_vec(train::stats::standardise(&raw));
    let l0 = DVector::from_element(d, train::estimator::se::LENGTHSCALE_FACTOR * s);
    let spec = train::estimator::se::hyper_spec(shared);
    let mut best = f64::INFINITY;
    let mut evals = 0;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let fit = fit_se(
            points,
            &y,
            &l0,
            train::estimator::se::INITIAL_NOISE_RATIO,
            &l0,
            &spec,
        )
        .map_err(gp)?;
        best = best.min(t.elapsed().as_secs_f64());
        evals = fit.evaluations;
    }
    Ok((best, evals))
}

fn sim_err(e: sim::SimError) -> ExperimentError {
    ExperimentError::Sim(e)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Median seconds, mean evaluations and mean relative variance reduction of `repeats` picks
/// on `obj`.
fn time_picks<T: VarianceObjective>(
    obj: &T,
    sampler: &ActiveSampler,
    measure: &GaussianMeasure,
    repeats: usize,
    seed: u64,
) -> Result<(f64, f64, f64), ExperimentError> {
    let mut times = Vec::with_capacity(repeats);
    let mut evals = 0usize;
    let mut reduction = 0.0;
    for r in 0..repeats {
        let mut rng = stream(seed, Purpose::Pick, 1_000_000 + r as u64);
        let t = Instant::now();
        let pick = sampler.pick(obj, measure, &mut rng).map_err(gp)?;
        times.push(t.elapsed().as_secs_f64());
        evals += pick.evaluations;
        reduction += (pick.variance_before - pick.variance) / pick.variance_before;
    }
    let r = repeats as f64;
    Ok((median(times), evals as f64 / r, reduction / r))
}

fn sampler(
    starts: usize,
    steps: usize,
    trust: f64,
    tolerance: f64,
    memory: usize,
) -> Result<ActiveSampler, ExperimentError> {
    SamplerConfig {
        starts,
        max_iterations: steps,
        trust_radius: trust,
        tolerance,
        memory,
        ..SamplerConfig::default()
    }
    .build()
    .map_err(gp)
}

/// Seconds of one full rollout of `kind` (best round) and its length.
pub fn rollout_cost(
    kind: sim::TaskKind,
    episodes: usize,
    rounds: usize,
    seed: u64,
) -> Result<(f64, usize), ExperimentError> {
    use sim::rollout::{row_major, Runner};
    sim::init().map_err(sim_err)?;
    let task = sim::Task::builtin(kind).map_err(sim_err)?;
    let runner = Runner::new(&task, task.default_feature_map());
    let w = row_major(&sim::bench::reference_controller(kind));
    let params = vec![w; episodes.max(1)];
    // Warm-up (first environment allocation).
    runner
        .parameter_episodes(&params[..1], seed, 0)
        .map_err(sim_err)?;
    let mut best = f64::INFINITY;
    let mut steps = 0usize;
    for round in 0..rounds.max(1) {
        let t = Instant::now();
        let recs = runner
            .parameter_episodes(&params, seed, (round * params.len()) as u64)
            .map_err(sim_err)?;
        let s = t.elapsed().as_secs_f64();
        steps = recs.iter().map(|r| r.length).sum::<usize>() / params.len();
        best = best.min(s / params.len() as f64);
    }
    Ok((best, steps))
}

impl PickBench {
    /// Run the measurements; `progress` is called after each (method, M).
    pub fn run(&self, progress: &mut dyn FnMut(&PickRow)) -> Result<PickReport, ExperimentError> {
        let se_sampler = sampler(
            self.starts,
            self.steps,
            DEFAULT_TRUST_REGION,
            self.tolerance,
            self.memory,
        )?;
        let bpg_sampler = sampler(self.starts, self.steps, 2.0, self.tolerance, self.memory)?;
        let (rollout_seconds, rollout_env_steps) =
            rollout_cost(self.rollout_env, self.episodes, self.rounds, self.seed)?;
        let d = self.dim;
        let s = 0.5;
        let measure =
            GaussianMeasure::new(DVector::zeros(d), DVector::from_element(d, s)).map_err(gp)?;
        let standard = GaussianMeasure::standard(d).map_err(gp)?;
        let mut rows = Vec::new();
        let mut fits = Vec::new();
        for &m in &self.sizes {
            let mut rng = stream(self.seed, Purpose::Explore, m as u64);
            let points: Vec<DVector<f64>> = (0..m).map(|_| measure.sample(&mut rng)).collect();
            for &method in &self.methods {
                let (secs, evals, reduction) = match method {
                    PickMethod::OffBpgSe => {
                        let kernel = SquaredExponential::isotropic(d, 1.0, 1.0).map_err(gp)?;
                        let omega = DVector::from_element(d, s * s);
                        let mut bq =
                            GradientBq::new(kernel, 0.1, measure.clone(), omega).map_err(gp)?;
                        for p in &points {
                            bq.push(p.as_slice()).map_err(gp)?;
                        }
                        time_picks(&bq, &se_sampler, &measure, self.repeats, self.seed)?
                    }
                    PickMethod::OffBpg => {
                        let noise = BqModel::One.noise(1e-2, 2 * d);
                        let mut q = WhitenedModel1::new(d, noise).map_err(gp)?;
                        for p in &points {
                            let eps: Vec<f64> = p.iter().map(|w| w / s).collect();
                            q.push(&eps).map_err(gp)?;
                        }
                        time_picks(&q, &bpg_sampler, &standard, self.repeats, self.seed)?
                    }
                };
                let row = PickRow {
                    method: method.name(),
                    m,
                    pick_seconds: secs,
                    evaluations: evals,
                    ratio_to_rollout: secs / rollout_seconds,
                    reduction,
                };
                progress(&row);
                rows.push(row);
            }
            if self.methods.contains(&PickMethod::OffBpgSe) {
                for shared in [false, true] {
                    let (secs, evaluations) = time_fit(&points, s, shared, self.repeats)?;
                    fits.push(FitRow {
                        m,
                        shared,
                        fit_seconds: secs,
                        evaluations,
                        ratio_to_rollout: secs / rollout_seconds,
                    });
                }
            }
        }
        Ok(PickReport {
            dim: d,
            starts: self.starts,
            steps: self.steps,
            repeats: self.repeats,
            rollout_env: self.rollout_env.name(),
            rollout_seconds,
            rollout_env_steps,
            picks: rows,
            se_fits: fits,
        })
    }
}
