//! `offbpg bandit figures`: the seed's Fig. 1 (GP regression of f(x) = x⁴ − x² before and after
//! active samples) and Fig. 2 (Bayesian quadrature of ρ = ∫ (x⁴ − x²) N(x; 0, 1) dx = 2 as
//! samples are added, active against random).
//!
//! Model: SE kernel with length-scale 1 and noise variance 1e-6 · amplitude (the data are
//! noiseless). Fig. 1 fits the amplitude by maximum marginal likelihood on all of its samples
//! and uses it in both panels (so the panels are comparable; the choice of the active samples,
//! argmax of the posterior variance, does not depend on the amplitude). Fig. 2 keeps the
//! amplitude at 1, as the paper's BQ variance does not depend on y: its variances are in units
//! of the prior amplitude, and its means do not depend on the amplitude at all.

use gp_core::{
    GaussianMeasure, GpError, GpPosterior, Hyper, HyperSpec, Quadrature, SamplerConfig,
    SeUnderGaussian, SquaredExponential,
};
use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::experiments::run_rng;
use super::output::{Csv, Legend, Panel, Series};
use crate::ExperimentError;

/// f(x) = x⁴ − x².
pub fn seed_function(x: f64) -> f64 {
    x.powi(4) - x * x
}

/// ∫ f(x) N(x; 0, 1) dx = 3 − 1.
pub const RHO: f64 = 2.0;

/// Settings of `offbpg bandit figures`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FiguresConfig {
    /// Runs averaged in Fig. 2 (each run: its own random design and sampler starts).
    pub runs: usize,
    /// Base seed.
    pub seed: u64,
    /// Largest number of samples in Fig. 2.
    pub max_samples: usize,
    /// Fig. 1: initial samples drawn from N(0, 1).
    pub initial_samples: usize,
    /// Fig. 1: active samples added after them (each where the posterior variance on
    /// [−2, 2] is largest).
    pub active_samples: usize,
    /// SE length-scale.
    pub lengthscale: f64,
}

impl Default for FiguresConfig {
    fn default() -> Self {
        Self {
            runs: 100,
            seed: 0,
            max_samples: 12,
            initial_samples: 2,
            active_samples: 4,
            lengthscale: 1.0,
        }
    }
}

impl FiguresConfig {
    /// Check every value once.
    pub fn validate(&self) -> Result<(), ExperimentError> {
        if self.runs == 0 {
            return Err(ExperimentError::invalid(
                "--runs",
                self.runs,
                "need at least one run",
            ));
        }
        if self.max_samples == 0 {
            return Err(ExperimentError::invalid(
                "--max-samples",
                self.max_samples,
                "need at least one sample",
            ));
        }
        train::bounds::at_most("--runs", self.runs, train::bounds::MAX_BANDIT_RUNS)?;
        train::bounds::at_most(
            "--max-samples",
            self.max_samples,
            train::bounds::MAX_BANDIT_SAMPLES,
        )?;
        if self.initial_samples == 0 {
            return Err(ExperimentError::invalid(
                "initial_samples",
                0,
                "need at least one sample",
            ));
        }
        if !(self.lengthscale.is_finite() && self.lengthscale > 0.0) {
            return Err(ExperimentError::invalid(
                "lengthscale",
                self.lengthscale,
                "must be > 0",
            ));
        }
        Ok(())
    }

    /// Progress units.
    pub fn work(&self) -> u64 {
        2 * self.runs as u64 + 1
    }
}

fn gp_err(e: GpError) -> ExperimentError {
    ExperimentError::Gp(e)
}

/// Noise variance relative to the kernel amplitude.
const NOISE_RATIO: f64 = 1e-6;

fn spec() -> HyperSpec {
    HyperSpec {
        amplitude: Hyper::Fit,
        noise_var: Hyper::Fit,
        min_noise_ratio: NOISE_RATIO,
        max_noise_ratio: NOISE_RATIO * (1.0 + 1e-12),
    }
}

/// Fit amplitude/noise of a plain GP on (xs, ys).
fn fitted_gp(
    ls: f64,
    xs: &[f64],
    ys: &[f64],
) -> Result<GpPosterior<SquaredExponential>, ExperimentError> {
    let k = SquaredExponential::isotropic(1, 1.0, ls).map_err(gp_err)?;
    let pts: Vec<DVector<f64>> = xs.iter().map(|&x| DVector::from_element(1, x)).collect();
    let m = pts.len();
    let mut kk = DMatrix::zeros(m, m);
    for i in 0..m {
        for j in 0..m {
            kk[(i, j)] = k.eval(pts[i].as_slice(), pts[j].as_slice());
        }
    }
    let f =
        gp_core::hyper::fit(&kk, &DMatrix::from_column_slice(m, 1, ys), &spec()).map_err(gp_err)?;
    let k = SquaredExponential::isotropic(1, f.amplitude, ls).map_err(gp_err)?;
    GpPosterior::with_points(k, f.noise_var, &pts).map_err(gp_err)
}

/// Fig. 1 result.
#[derive(Debug, Clone)]
pub struct Figure1 {
    /// Initial sample inputs.
    pub initial: Vec<f64>,
    /// Active sample inputs, in the order chosen.
    pub active: Vec<f64>,
    /// Rows (x, truth, mean_before, sd_before, mean_after, sd_after) on a grid of [−2.5, 2.5].
    pub grid: Vec<[f64; 6]>,
}

/// Compute Fig. 1.
pub fn figure1<R: Rng + ?Sized>(
    cfg: &FiguresConfig,
    rng: &mut R,
) -> Result<Figure1, ExperimentError> {
    let ls = cfg.lengthscale;
    let initial: Vec<f64> = (0..cfg.initial_samples)
        .map(|_| {
            let z: f64 = rng.sample(rand_distr::StandardNormal);
            z.clamp(-2.0, 2.0)
        })
        .collect();
    let mut xs = initial.clone();
    let mut active = Vec::new();
    let cand: Vec<f64> = (0..=400).map(|i| -2.0 + 4.0 * i as f64 / 400.0).collect();
    for _ in 0..cfg.active_samples {
        let pts: Vec<DVector<f64>> = xs.iter().map(|&x| DVector::from_element(1, x)).collect();
        let k = SquaredExponential::isotropic(1, 1.0, ls).map_err(gp_err)?;
        let gp = GpPosterior::with_points(k, NOISE_RATIO, &pts).map_err(gp_err)?;
        let mut best = (cand[0], f64::NEG_INFINITY);
        for &c in &cand {
            let v = gp.variance(&[c]).map_err(gp_err)?;
            if v > best.1 {
                best = (c, v);
            }
        }
        xs.push(best.0);
        active.push(best.0);
    }
    let before_y: Vec<f64> = initial.iter().map(|&x| seed_function(x)).collect();
    let after_y: Vec<f64> = xs.iter().map(|&x| seed_function(x)).collect();
    let after = fitted_gp(ls, &xs, &after_y)?;
    let init_pts: Vec<DVector<f64>> = initial
        .iter()
        .map(|&x| DVector::from_element(1, x))
        .collect();
    let before = GpPosterior::with_points(after.kernel().clone(), after.noise_var(), &init_pts)
        .map_err(gp_err)?;
    let (yb, ya) = (DVector::from_vec(before_y), DVector::from_vec(after_y));
    let mut grid = Vec::new();
    for i in 0..=200 {
        let x = -2.5 + 5.0 * i as f64 / 200.0;
        grid.push([
            x,
            seed_function(x),
            before.mean(&[x], &yb).map_err(gp_err)?,
            before.variance(&[x]).map_err(gp_err)?.max(0.0).sqrt(),
            after.mean(&[x], &ya).map_err(gp_err)?,
            after.variance(&[x]).map_err(gp_err)?.max(0.0).sqrt(),
        ]);
    }
    Ok(Figure1 {
        initial,
        active,
        grid,
    })
}

/// One row of `fig2_bq.csv`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Figure2Row {
    /// `active` or `random`.
    pub method: &'static str,
    /// Samples M.
    pub samples: usize,
    /// Runs.
    pub runs: usize,
    /// Mean BQ estimate of ρ.
    pub mean_estimate: f64,
    /// Median |estimate − 2|.
    pub median_abs_error: f64,
    /// Mean BQ variance.
    pub mean_bq_variance: f64,
}

/// One design run of Fig. 2: (estimate, variance) after each sample.
fn bq_run<R: Rng + ?Sized>(
    cfg: &FiguresConfig,
    active: bool,
    rng: &mut R,
) -> Result<Vec<(f64, f64)>, ExperimentError> {
    let measure = GaussianMeasure::standard(1).map_err(gp_err)?;
    let k = SeUnderGaussian::new(
        SquaredExponential::isotropic(1, 1.0, cfg.lengthscale).map_err(gp_err)?,
        measure.clone(),
    )
    .map_err(gp_err)?;
    let mut q = Quadrature::new(k, NOISE_RATIO).map_err(gp_err)?;
    let sampler = SamplerConfig::default().build().map_err(gp_err)?;
    let mut ys = Vec::new();
    let mut out = Vec::new();
    for _ in 0..cfg.max_samples {
        let x = if active {
            sampler.pick(&q, &measure, rng).map_err(gp_err)?.x[0]
        } else {
            rng.sample::<f64, _>(rand_distr::StandardNormal)
        };
        q.push(&[x]).map_err(gp_err)?;
        ys.push(seed_function(x));
        let y = DVector::from_vec(ys.clone());
        out.push((q.mean(&y).map_err(gp_err)?[0], q.variance()));
    }
    Ok(out)
}

/// Compute Fig. 2 (all runs, in parallel, per-run streams).
pub fn figure2(
    cfg: &FiguresConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Figure2Row>, ExperimentError> {
    let jobs: Vec<(bool, usize)> = [true, false]
        .iter()
        .flat_map(|&a| (0..cfg.runs).map(move |r| (a, r)))
        .collect();
    let res: Vec<Result<Vec<(f64, f64)>, ExperimentError>> = jobs
        .par_iter()
        .map(|&(active, run)| {
            let mut rng = run_rng(cfg.seed, run, 100 + active as u64);
            let r = bq_run(cfg, active, &mut rng);
            progress();
            r
        })
        .collect();
    let mut runs = Vec::with_capacity(res.len());
    for r in res {
        runs.push(r?);
    }
    let mut rows = Vec::new();
    for active in [true, false] {
        let sel: Vec<&Vec<(f64, f64)>> = jobs
            .iter()
            .zip(&runs)
            .filter(|(j, _)| j.0 == active)
            .map(|(_, r)| r)
            .collect();
        for m in 0..cfg.max_samples {
            let est: Vec<f64> = sel.iter().map(|r| r[m].0).collect();
            let mut err: Vec<f64> = est.iter().map(|e| (e - RHO).abs()).collect();
            err.sort_by(f64::total_cmp);
            let n = err.len();
            let med = if n % 2 == 1 {
                err[n / 2]
            } else {
                0.5 * (err[n / 2 - 1] + err[n / 2])
            };
            rows.push(Figure2Row {
                method: if active { "active" } else { "random" },
                samples: m + 1,
                runs: cfg.runs,
                mean_estimate: est.iter().sum::<f64>() / n as f64,
                median_abs_error: med,
                mean_bq_variance: sel.iter().map(|r| r[m].1).sum::<f64>() / n as f64,
            });
        }
    }
    Ok(rows)
}

/// Fig. 2(a–c) of the seed: with two samples at −1 and 0.5, the BQ mean and variance that a third
/// sample at x would give, for x on [−3, 3]. Rows (x, bq_mean_after, bq_variance_after).
pub fn figure2_candidates(cfg: &FiguresConfig) -> Result<Vec<[f64; 3]>, ExperimentError> {
    let measure = GaussianMeasure::standard(1).map_err(gp_err)?;
    let k = SeUnderGaussian::new(
        SquaredExponential::isotropic(1, 1.0, cfg.lengthscale).map_err(gp_err)?,
        measure,
    )
    .map_err(gp_err)?;
    let base = [-1.0, 0.5];
    let mut out = Vec::new();
    for i in 0..=120 {
        let x = -3.0 + 6.0 * i as f64 / 120.0;
        let pts: Vec<DVector<f64>> = base
            .iter()
            .chain(std::iter::once(&x))
            .map(|&v| DVector::from_element(1, v))
            .collect();
        let q = Quadrature::with_points(k.clone(), NOISE_RATIO, &pts).map_err(gp_err)?;
        let y = DVector::from_iterator(3, pts.iter().map(|p| seed_function(p[0])));
        out.push([x, q.mean(&y).map_err(gp_err)?[0], q.variance()]);
    }
    Ok(out)
}

/// CSV of Fig. 1's curves.
pub fn figure1_csv(f: &Figure1) -> (Csv, Csv) {
    let mut c = Csv::new(&[
        "x",
        "truth",
        "mean_before",
        "sd_before",
        "mean_after",
        "sd_after",
    ]);
    for r in &f.grid {
        c.row(&r.map(|v| format!("{v}")));
    }
    let mut s = Csv::new(&["stage", "x", "y"]);
    for &x in &f.initial {
        s.row(&[
            "initial".into(),
            format!("{x}"),
            format!("{}", seed_function(x)),
        ]);
    }
    for &x in &f.active {
        s.row(&[
            "active".into(),
            format!("{x}"),
            format!("{}", seed_function(x)),
        ]);
    }
    (c, s)
}

/// Fig. 1 panels.
pub fn figure1_panels(f: &Figure1) -> Vec<Panel> {
    let col = |i: usize| f.grid.iter().map(|r| (r[0], r[i])).collect::<Vec<_>>();
    let band = |m: usize, s: usize, sign: f64| {
        f.grid
            .iter()
            .map(|r| (r[0], r[m] + sign * 2.0 * r[s]))
            .collect::<Vec<_>>()
    };
    let pts = |xs: &[f64]| {
        xs.iter()
            .map(|&x| (x, seed_function(x)))
            .collect::<Vec<_>>()
    };
    let all: Vec<f64> = f.initial.iter().chain(&f.active).copied().collect();
    vec![
        Panel {
            title: format!("(a) {} samples", f.initial.len()),
            x_label: "x".into(),
            y_label: "f(x) = x⁴ − x²".into(),
            log_y: false,
            series: vec![
                Series::line("true f", col(1)),
                Series::line("posterior mean", col(2)),
                Series::line("mean ± 2 sd", band(2, 3, 2.0)),
                Series::line("", band(2, 3, -2.0)).colored(2),
                Series::scatter("samples", pts(&f.initial)).colored(3),
            ],
            legend: Legend::UpperMiddle,
        },
        Panel {
            title: format!("(b) after {} active samples", f.active.len()),
            x_label: "x".into(),
            y_label: "f(x) = x⁴ − x²".into(),
            log_y: false,
            series: vec![
                Series::line("true f", col(1)),
                Series::line("posterior mean", col(4)),
                Series::line("mean ± 2 sd", band(4, 5, 2.0)),
                Series::line("", band(4, 5, -2.0)).colored(2),
                Series::scatter("samples", pts(&all)).colored(3),
            ],
            legend: Legend::UpperMiddle,
        },
    ]
}

/// CSV of Fig. 2.
pub fn figure2_csv(rows: &[Figure2Row], cand: &[[f64; 3]]) -> (Csv, Csv) {
    let mut c = Csv::new(&[
        "method",
        "samples",
        "runs",
        "mean_estimate",
        "median_abs_error",
        "mean_bq_variance",
    ]);
    for r in rows {
        c.row(&[
            r.method.to_string(),
            r.samples.to_string(),
            r.runs.to_string(),
            format!("{}", r.mean_estimate),
            format!("{}", r.median_abs_error),
            format!("{}", r.mean_bq_variance),
        ]);
    }
    let mut d = Csv::new(&["x", "bq_mean_after", "bq_variance_after"]);
    for r in cand {
        d.row(&r.map(|v| format!("{v}")));
    }
    (c, d)
}

/// Fig. 2 panels.
pub fn figure2_panels(rows: &[Figure2Row], cand: &[[f64; 3]]) -> Vec<Panel> {
    let sel = |m: &str, f: fn(&Figure2Row) -> f64| {
        rows.iter()
            .filter(|r| r.method == m)
            .map(|r| (r.samples as f64, f(r)))
            .collect::<Vec<_>>()
    };
    vec![
        Panel {
            title: "(a) BQ mean with a third sample at x (samples at −1, 0.5)".into(),
            x_label: "candidate x".into(),
            y_label: "BQ mean".into(),
            log_y: false,
            series: vec![
                Series::line(
                    "BQ mean after x",
                    cand.iter().map(|r| (r[0], r[1])).collect(),
                ),
                Series::line("ρ = 2", vec![(-3.0, RHO), (3.0, RHO)]).colored(2),
            ],
            legend: Legend::UpperMiddle,
        },
        Panel {
            title: "(b) BQ variance with a third sample at x".into(),
            x_label: "candidate x".into(),
            y_label: "BQ variance (units of amplitude)".into(),
            log_y: false,
            series: vec![Series::line(
                "BQ variance after x",
                cand.iter().map(|r| (r[0], r[2])).collect(),
            )
            .colored(1)],
            legend: Legend::UpperMiddle,
        },
        Panel {
            title: "(c) |BQ mean − 2| against M".into(),
            x_label: "samples M".into(),
            y_label: "median |error|".into(),
            log_y: true,
            series: vec![
                Series::marked("active", sel("active", |r| r.median_abs_error.max(1e-300))),
                Series::marked("random", sel("random", |r| r.median_abs_error.max(1e-300))),
            ],
            legend: Legend::UpperRight,
        },
        Panel {
            title: "(d) BQ variance against M".into(),
            x_label: "samples M".into(),
            y_label: "mean BQ variance".into(),
            log_y: true,
            series: vec![
                Series::marked("active", sel("active", |r| r.mean_bq_variance.max(1e-300))),
                Series::marked("random", sel("random", |r| r.mean_bq_variance.max(1e-300))),
            ],
            legend: Legend::UpperRight,
        },
    ]
}
