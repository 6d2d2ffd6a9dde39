//! `offbpg bandit figures|evaluate|improve`: the seed paper's bandit experiments (§5, Figs. 1–4).
//!
//! Each command validates every flag, checks that `--out` is writable and holds no earlier
//! results (unless `--force`), runs in parallel with a progress bar, then writes its CSV, SVG
//! and resolved config JSON atomically.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use experiments::bandit::experiments::{
    evaluate_csv, evaluate_panels, improve_csv, improve_panels,
};
use experiments::bandit::figures::{
    figure1, figure1_csv, figure1_panels, figure2, figure2_candidates, figure2_csv, figure2_panels,
};
use experiments::bandit::output::{prepare_dir, render_svg, to_json, write_atomic};
use experiments::bandit::problem::{parse_hyper, Baseline, FisherSource, Method, ModelSettings};
use experiments::bandit::{Diagnostics, EvaluateConfig, FiguresConfig, ImproveConfig};
use gp_core::SamplerConfig;
use serde::Serialize;

use crate::ui::Ui;

#[derive(Debug, clap::Subcommand)]
pub enum BanditCommand {
    /// Seed Figs. 1-2: GP regression of x^4 - x^2 before and after active samples, and Bayesian
    /// quadrature of its mean under N(0, 1) (= 2) as samples are added, active vs random.
    Figures(FiguresArgs),
    /// Seed Fig. 3: gradient error and BQ variance at theta = (0, 3) against the number of samples,
    /// for off-bpg (active samples), bpg (samples from the policy) and mc (Monte Carlo).
    Evaluate(EvaluateArgs),
    /// Seed Fig. 4: policy improvement from theta = (0, 3) with M samples per gradient estimate:
    /// median distance to theta_opt = (3, 0), median sigma and diverged runs per iteration.
    Improve(ImproveArgs),
}

#[derive(Debug, clap::Args)]
pub struct CommonArgs {
    /// Independent runs (the paper averages 100).
    #[arg(long, default_value_t = 100)]
    runs: usize,
    /// Base seed; every run derives its own random stream from (seed, run index).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (created if missing).
    #[arg(long, default_value = "logs/bandit")]
    out: PathBuf,
    /// Overwrite this command's earlier results in --out.
    #[arg(long)]
    force: bool,
}

#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    /// Methods to run, comma-separated: off-bpg, bpg, mc.
    #[arg(long, default_value = "off-bpg,bpg,mc")]
    methods: String,
    /// Observation-noise variance of the GP on y = r(a) u(a): a number >= 0, or `fit`
    /// (maximum marginal likelihood). The rewards are noiseless.
    #[arg(long, default_value = "1e-6", allow_hyphen_values = true)]
    noise: String,
    /// Amplitude of the quadratic Fisher kernel: a number > 0 (1 = the paper's kernel) or `fit`.
    #[arg(long, default_value = "1", allow_hyphen_values = true)]
    amplitude: String,
    /// Fisher information in the kernel: `known` (analytic diag(1/sigma^2, 2/sigma^2)) or
    /// `estimated` (sample average of u u^T over the bpg samples; off-bpg always uses the known G).
    #[arg(long, default_value = "known", value_parser = ["known", "estimated"])]
    fisher: String,
    /// Baseline subtracted from the rewards: `none` (the paper) or `mean` (the batch's mean
    /// reward; any constant leaves the true gradient unchanged).
    #[arg(long, default_value = "none", value_parser = ["none", "mean"])]
    baseline: String,
    /// Trust region of the active sampler: |a - mu| <= r sigma.
    #[arg(long, default_value_t = 3.0)]
    trust_radius: f64,
    /// Random starts of the active sampler's steepest descent.
    #[arg(long, default_value_t = 4)]
    starts: usize,
}

impl ModelArgs {
    fn resolve(&self) -> anyhow::Result<(Vec<Method>, ModelSettings)> {
        let methods = Method::parse_list(&self.methods).context("invalid value for --methods")?;
        let fisher = match self.fisher.as_str() {
            "estimated" => FisherSource::Estimated,
            _ => FisherSource::Known,
        };
        let base = ModelSettings::default();
        let model = ModelSettings {
            noise: parse_hyper("--noise", &self.noise, true)?,
            amplitude: parse_hyper("--amplitude", &self.amplitude, false)?,
            fisher,
            baseline: if self.baseline == "mean" {
                Baseline::Mean
            } else {
                Baseline::None
            },
            sampler: SamplerConfig {
                trust_radius: self.trust_radius,
                starts: self.starts,
                ..base.sampler
            },
        };
        if !(self.trust_radius.is_finite() && self.trust_radius > 0.0) {
            anyhow::bail!(
                "invalid value for --trust-radius: {} (must be finite and > 0)",
                self.trust_radius
            );
        }
        if self.starts == 0 {
            anyhow::bail!("invalid value for --starts: 0 (need at least one start)");
        }
        Ok((methods, model))
    }
}

#[derive(Debug, clap::Args)]
pub struct FiguresArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Largest number of samples in Fig. 2.
    #[arg(long, default_value_t = 12)]
    max_samples: usize,
}

#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    /// Largest number of samples M (the sweep is M = 1..N).
    #[arg(long, default_value_t = 20)]
    max_samples: usize,
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(Debug, clap::Args)]
pub struct ImproveArgs {
    /// Samples per policy evaluation, comma-separated (one curve each).
    #[arg(long, value_delimiter = ',', default_value = "5,10")]
    samples: Vec<usize>,
    /// Policy updates per run.
    #[arg(long, default_value_t = 50)]
    iterations: usize,
    /// Step size alpha of theta <- theta + alpha E[grad eta | D].
    #[arg(long, default_value_t = 0.05, allow_negative_numbers = true)]
    learning_rate: f64,
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(Serialize)]
struct Resolved<'a, T: Serialize> {
    command: &'a str,
    version: &'a str,
    config: &'a T,
    diagnostics: Option<&'a Diagnostics>,
    files: &'a [&'a str],
}

pub fn run(cmd: BanditCommand, ui: &Ui) -> anyhow::Result<ExitCode> {
    match cmd {
        BanditCommand::Figures(a) => run_figures(a, ui),
        BanditCommand::Evaluate(a) => run_evaluate(a, ui),
        BanditCommand::Improve(a) => run_improve(a, ui),
    }
}

/// Creates --out (checked writable, no earlier results); removes it again if the run fails and
/// it was created here and is still empty.
struct OutDir {
    path: PathBuf,
    created: bool,
}

impl OutDir {
    fn prepare(path: &Path, files: &[&str], force: bool) -> anyhow::Result<Self> {
        let created = !path.exists();
        prepare_dir(path, files, force)?;
        Ok(Self {
            path: path.to_path_buf(),
            created,
        })
    }

    fn abandon(&self) {
        if self.created {
            let _ = std::fs::remove_dir(&self.path);
        }
    }

    fn write(&self, name: &str, contents: &[u8]) -> anyhow::Result<()> {
        write_atomic(&self.path, name, contents)?;
        Ok(())
    }
}

fn with_out<T>(out: &OutDir, f: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
    let r = f();
    if r.is_err() {
        out.abandon();
    }
    r
}

fn svg(
    out: &OutDir,
    name: &str,
    panels: &[experiments::bandit::output::Panel],
) -> anyhow::Result<()> {
    let text = render_svg(panels, &out.path.join(name))?;
    out.write(name, text.as_bytes())
}

fn run_figures(a: FiguresArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let cfg = FiguresConfig {
        runs: a.common.runs,
        seed: a.common.seed,
        max_samples: a.max_samples,
        ..FiguresConfig::default()
    };
    cfg.validate()?;
    const FILES: [&str; 7] = [
        "fig1_gp.csv",
        "fig1_samples.csv",
        "fig1_gp.svg",
        "fig2_bq.csv",
        "fig2_candidates.csv",
        "fig2_bq.svg",
        "figures_config.json",
    ];
    let out = OutDir::prepare(&a.common.out, &FILES, a.common.force)?;
    let bar = ui.bar(cfg.work(), "figures");
    let (f1, rows, cand) = with_out(&out, || {
        let mut rng = experiments::bandit::experiments::run_rng(cfg.seed, 0, 99);
        let f1 = figure1(&cfg, &mut rng)?;
        bar.inc(1);
        let rows = figure2(&cfg, &|| bar.inc(1))?;
        let cand = figure2_candidates(&cfg)?;
        Ok((f1, rows, cand))
    })?;
    bar.finish_and_clear();
    let (c1, s1) = figure1_csv(&f1);
    let (c2, d2) = figure2_csv(&rows, &cand);
    out.write("fig1_gp.csv", c1.as_str().as_bytes())?;
    out.write("fig1_samples.csv", s1.as_str().as_bytes())?;
    svg(&out, "fig1_gp.svg", &figure1_panels(&f1))?;
    out.write("fig2_bq.csv", c2.as_str().as_bytes())?;
    out.write("fig2_candidates.csv", d2.as_str().as_bytes())?;
    svg(&out, "fig2_bq.svg", &figure2_panels(&rows, &cand))?;
    write_config(&out, "figures", &cfg, None, &FILES)?;
    ui.result(&format!(
        "Fig. 1: initial samples {:?}, active samples {:?}",
        f1.initial, f1.active
    ));
    ui.result("Fig. 2: BQ of rho = 2 (median |error| over runs / mean BQ variance)");
    ui.result(&format!(
        "{:>8} {:>6} {:>14} {:>14}",
        "method", "M", "median |err|", "BQ variance"
    ));
    for r in rows
        .iter()
        .filter(|r| [1, 2, 3, 5, 8, 12].contains(&r.samples) || r.samples == cfg.max_samples)
    {
        ui.result(&format!(
            "{:>8} {:>6} {:>14.4e} {:>14.4e}",
            r.method, r.samples, r.median_abs_error, r.mean_bq_variance
        ));
    }
    ui.result(&format!(
        "wrote {} files to {}",
        FILES.len(),
        out.path.display()
    ));
    Ok(ExitCode::SUCCESS)
}

fn write_config<T: Serialize>(
    out: &OutDir,
    command: &str,
    cfg: &T,
    diagnostics: Option<&Diagnostics>,
    files: &[&str],
) -> anyhow::Result<()> {
    let json = to_json(&Resolved {
        command,
        version: env!("CARGO_PKG_VERSION"),
        config: cfg,
        diagnostics,
        files,
    })?;
    out.write(&format!("{command}_config.json"), json.as_bytes())
        .with_context(|| format!("writing the config of `bandit {command}`"))
}

fn run_evaluate(a: EvaluateArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let (methods, model) = a.model.resolve()?;
    let cfg = EvaluateConfig {
        max_samples: a.max_samples,
        runs: a.common.runs,
        seed: a.common.seed,
        methods,
        model,
        ..EvaluateConfig::default()
    };
    cfg.validate()?;
    const FILES: [&str; 3] = [
        "bandit_evaluate.csv",
        "bandit_evaluate.svg",
        "evaluate_config.json",
    ];
    let out = OutDir::prepare(&a.common.out, &FILES, a.common.force)?;
    let bar = ui.bar(cfg.work(), "evaluate");
    let (rows, diag) = with_out(&out, || {
        Ok(experiments::bandit::evaluate(&cfg, &|| bar.inc(1))?)
    })?;
    bar.finish_and_clear();
    out.write(
        "bandit_evaluate.csv",
        evaluate_csv(&rows).as_str().as_bytes(),
    )?;
    svg(
        &out,
        "bandit_evaluate.svg",
        &evaluate_panels(&rows, &cfg.methods),
    )?;
    write_config(&out, "evaluate", &cfg, Some(&diag), &FILES)?;
    ui.result(&format!(
        "gradient error at theta = (0, 3), true gradient (6, -6), {} runs",
        cfg.runs
    ));
    ui.result(&format!(
        "{:>8} {:>4} {:>12} {:>12} {:>12}",
        "method", "M", "mean err", "median err", "BQ var"
    ));
    for r in rows
        .iter()
        .filter(|r| [1, 2, 3, 5, 10, 20].contains(&r.samples) || r.samples == cfg.max_samples)
    {
        ui.result(&format!(
            "{:>8} {:>4} {:>12.4e} {:>12.4e} {:>12}",
            r.method.name(),
            r.samples,
            r.mean_error,
            r.median_error,
            r.mean_bq_variance
                .map(|v| format!("{v:.4e}"))
                .unwrap_or_else(|| "-".into())
        ));
    }
    report_diagnostics(ui, &diag);
    ui.result(&format!(
        "wrote {} files to {}",
        FILES.len(),
        out.path.display()
    ));
    Ok(ExitCode::SUCCESS)
}

fn report_diagnostics(ui: &Ui, d: &Diagnostics) {
    if d.runs_with_jitter > 0 || d.factorisation_failures > 0 {
        ui.result(&format!(
            "numerics: {} of {} runs needed Cholesky jitter (largest {:.1e}); {} stopped on a failed factorisation (counted as diverged)",
            d.runs_with_jitter, d.runs, d.max_jitter, d.factorisation_failures
        ));
    }
}

fn run_improve(a: ImproveArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let (methods, model) = a.model.resolve()?;
    let cfg = ImproveConfig {
        samples: a.samples,
        iterations: a.iterations,
        runs: a.common.runs,
        learning_rate: a.learning_rate,
        seed: a.common.seed,
        methods,
        model,
        ..ImproveConfig::default()
    };
    cfg.validate()?;
    const FILES: [&str; 3] = [
        "bandit_improve.csv",
        "bandit_improve.svg",
        "improve_config.json",
    ];
    let out = OutDir::prepare(&a.common.out, &FILES, a.common.force)?;
    let bar = ui.bar(cfg.work(), "improve");
    let (rows, diag) = with_out(&out, || {
        Ok(experiments::bandit::improve(&cfg, &|| bar.inc(1))?)
    })?;
    bar.finish_and_clear();
    out.write("bandit_improve.csv", improve_csv(&rows).as_str().as_bytes())?;
    svg(&out, "bandit_improve.svg", &improve_panels(&rows, &cfg))?;
    write_config(&out, "improve", &cfg, Some(&diag), &FILES)?;
    ui.result(&format!(
        "policy improvement from theta = (0, 3), alpha = {}, {} runs",
        cfg.learning_rate, cfg.runs
    ));
    ui.result(&format!(
        "{:>8} {:>3} {:>5} {:>9} {:>12} {:>12} {:>9}",
        "method", "M", "iter", "rollouts", "median dist", "median sigma", "diverged"
    ));
    let checkpoints = [10, 20, cfg.iterations];
    for r in rows.iter().filter(|r| checkpoints.contains(&r.iteration)) {
        ui.result(&format!(
            "{:>8} {:>3} {:>5} {:>9} {:>12.4e} {:>12.4e} {:>9}",
            r.method.name(),
            r.samples,
            r.iteration,
            r.rollouts,
            r.median_distance,
            r.median_sigma,
            r.diverged_runs
        ));
    }
    report_diagnostics(ui, &diag);
    ui.result(&format!(
        "wrote {} files to {}",
        FILES.len(),
        out.path.display()
    ));
    Ok(ExitCode::SUCCESS)
}
