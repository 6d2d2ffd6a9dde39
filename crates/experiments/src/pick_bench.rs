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
use crate::Progress;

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

/// What to measure as the command line gives it: [`PickFlags::check`] makes it a [`PickBench`].
#[derive(Debug, Clone, PartialEq)]
pub struct PickFlags {
    /// Design sizes M (each 1 ..= 5000).
    pub sizes: Vec<usize>,
    /// Controller weights d.
    pub dim: usize,
    /// Method names (`off-bpg-se`, `off-bpg`; repeats are dropped).
    pub methods: Vec<String>,
    pub repeats: usize,
    pub episodes: usize,
    pub rounds: usize,
    pub starts: usize,
    pub steps: usize,
    pub tolerance: f64,
    pub memory: usize,
    pub seed: u64,
    /// Task name of the reference rollout.
    pub rollout_env: String,
}

/// The largest design size: the design is O(M²) memory.
pub const MAX_SIZE: usize = 5000;

impl PickFlags {
    /// Check every value (in the order of the flags in this message list: sizes, dim,
    /// tolerance, size bound, counts, methods, task) before any work.
    pub fn check(self) -> Result<PickBench, ExperimentError> {
        if self.sizes.is_empty() || self.sizes.contains(&0) {
            return Err(ExperimentError::DesignSizes(self.sizes));
        }
        train::bounds::check_dim(self.dim)?;
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(ExperimentError::invalid(
                "--tolerance",
                self.tolerance,
                "must be finite and >= 0",
            ));
        }
        if let Some(m) = self.sizes.iter().find(|&&m| m > MAX_SIZE) {
            return Err(ExperimentError::invalid(
                "--sizes",
                m,
                "must be at most 5000: the design is O(M²) memory",
            ));
        }
        for (flag, v) in [
            ("--repeats", self.repeats),
            ("--episodes", self.episodes),
            ("--rounds", self.rounds),
            ("--starts", self.starts),
        ] {
            if v == 0 {
                return Err(ExperimentError::TooFew {
                    flag,
                    min: 1,
                    note: "",
                    value: 0,
                });
            }
        }
        {
            use train::bounds::*;
            at_most("--repeats", self.repeats, MAX_BENCH_ROUNDS)?;
            at_most("--episodes", self.episodes, MAX_BENCH_EPISODES)?;
            at_most("--rounds", self.rounds, MAX_BENCH_ROUNDS)?;
            at_most("--starts", self.starts, MAX_SAMPLER_STARTS)?;
            at_most("--steps", self.steps, MAX_SAMPLER_STEPS)?;
            at_most("--memory", self.memory, MAX_SAMPLER_MEMORY)?;
        }
        let mut methods = Vec::new();
        for m in &self.methods {
            let Some(m) = PickMethod::parse(m.trim()) else {
                return Err(ExperimentError::UnknownName {
                    flag: "--methods",
                    what: "method",
                    name: m.clone(),
                    expected: "off-bpg-se or off-bpg",
                });
            };
            if !methods.contains(&m) {
                methods.push(m);
            }
        }
        if methods.is_empty() {
            return Err(ExperimentError::EmptyList { flag: "--methods" });
        }
        let Some(rollout_env) = sim::TaskKind::ALL
            .into_iter()
            .find(|k| k.name() == self.rollout_env)
        else {
            return Err(ExperimentError::UnknownName {
                flag: "--rollout-env",
                what: "task",
                name: self.rollout_env,
                expected: "reacher or pendulum",
            });
        };
        Ok(PickBench {
            sizes: self.sizes,
            dim: self.dim,
            methods,
            repeats: self.repeats,
            episodes: self.episodes,
            rounds: self.rounds,
            starts: self.starts,
            steps: self.steps,
            tolerance: self.tolerance,
            memory: self.memory,
            seed: self.seed,
            rollout_env,
        })
    }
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
    /// Run the measurements: one progress unit per (method, M), its status `<method> M = <M>`.
    pub fn run(&self, progress: &dyn Progress) -> Result<PickReport, ExperimentError> {
        progress.start((self.sizes.len() * self.methods.len()) as u64);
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
                progress.advance(1);
                progress.status(&format!("{} M = {}", row.method, row.m));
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
        progress.finish();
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

impl PickBench {
    /// The tables `offbpg bench-pick` prints for `report` (a run of these settings).
    pub fn tables(&self, report: &PickReport) -> String {
        let mut out = format!(
            "one {} rollout ({} steps): {:.3} ms; picks in d = {} ({} starts, ≤ {} steps, tolerance {}, memory {}, median of {})",
            report.rollout_env,
            report.rollout_env_steps,
            report.rollout_seconds * 1e3,
            report.dim,
            self.starts,
            self.steps,
            self.tolerance,
            self.memory,
            self.repeats
        );
        out += "\n| method | M | pick (ms) | evaluations | pick / rollout | variance reduction |";
        out += "\n|---|---:|---:|---:|---:|---:|";
        for r in &report.picks {
            out += &format!(
                "\n| {} | {} | {:.3} | {:.0} | {:.3} | {:.4e} |",
                r.method,
                r.m,
                r.pick_seconds * 1e3,
                r.evaluations,
                r.ratio_to_rollout,
                r.reduction
            );
        }
        if !report.se_fits.is_empty() {
            out += "\noff-bpg-se's length-scale fit (best of the repeats):";
            out += "\n| M | length-scales | fit (ms) | likelihood evaluations | fit / rollout |";
            out += "\n|---:|---|---:|---:|---:|";
            for f in &report.se_fits {
                out += &format!(
                    "\n| {} | {} | {:.2} | {} | {:.1} |",
                    f.m,
                    if f.shared { "shared" } else { "ARD" },
                    f.fit_seconds * 1e3,
                    f.evaluations,
                    f.ratio_to_rollout
                );
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags() -> PickFlags {
        PickFlags {
            sizes: vec![10, 30],
            dim: 4,
            methods: vec!["off-bpg".into(), " off-bpg-se".into(), "off-bpg".into()],
            repeats: 1,
            episodes: 1,
            rounds: 1,
            starts: 2,
            steps: 5,
            tolerance: 0.0,
            memory: 0,
            seed: 0,
            rollout_env: "pendulum".into(),
        }
    }

    fn refused(f: PickFlags) -> String {
        f.check().unwrap_err().to_string()
    }

    #[test]
    fn flags_are_checked_in_order_with_their_messages() {
        let b = flags().check().unwrap();
        assert_eq!(b.methods, vec![PickMethod::OffBpg, PickMethod::OffBpgSe]);
        assert_eq!(b.rollout_env, sim::TaskKind::Pendulum);
        // The sizes come first, whatever else is wrong.
        let mut f = flags();
        f.sizes = vec![0];
        f.dim = 0;
        f.methods = vec!["x".into()];
        assert_eq!(
            refused(f),
            "--sizes must list design sizes of at least 1, got [0]"
        );
        let mut f = flags();
        f.tolerance = f64::NAN;
        f.sizes = vec![6000];
        assert_eq!(
            refused(f),
            "invalid value for --tolerance: NaN (must be finite and >= 0)"
        );
        let mut f = flags();
        f.sizes = vec![6000];
        f.starts = 0;
        assert!(refused(f).contains("must be at most 5000"));
        let mut f = flags();
        f.rounds = 0;
        f.methods = vec!["x".into()];
        assert_eq!(refused(f), "--rounds must be at least 1, got 0");
        let mut f = flags();
        f.methods = vec!["x".into()];
        f.rollout_env = "y".into();
        assert_eq!(
            refused(f),
            "--methods: unknown method 'x' (expected off-bpg-se or off-bpg)"
        );
        let mut f = flags();
        f.methods = vec![];
        assert_eq!(refused(f), "--methods is empty");
        let mut f = flags();
        f.rollout_env = "y".into();
        assert_eq!(
            refused(f),
            "--rollout-env: unknown task 'y' (expected reacher or pendulum)"
        );
    }
}
