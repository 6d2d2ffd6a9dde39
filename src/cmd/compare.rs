//! `offbpg compare`: every method × seed on one task in one run, in parallel, aggregated into
//! rollouts-to-threshold tables and learning curves.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

use anyhow::Context;
use experiments::compare::{self, RunResult};
use train::estimator::registry;
use train::run_dir;
use train::sim_task::SimTask;
use train::{Method, TrainConfig};

use super::heading;
use crate::ui::Ui;

/// Compare how many learning rollouts each method needs to reach the task threshold.
///
/// Runs every (method, seed) with the per-task defaults of `offbpg train` (each run on one
/// thread, runs spread over --threads; results do not depend on the thread count) and writes
/// compare.csv, compare.md, learning_curves.svg, curves.csv and config.json into --out.
#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Task: reacher, pendulum or arm7 (7-DoF arm in 3-D).
    #[arg(help_heading = heading::TASK)]
    #[arg(long)]
    pub env: String,
    /// Comma-separated methods (off-bpg, bpg, mc, ars, off-bpg-se).
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value = "off-bpg,bpg,mc,ars", value_delimiter = ',')]
    pub methods: Vec<String>,
    /// Number of seeds per method (seeds first-seed .. first-seed + N − 1).
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value_t = 10)]
    pub seeds: usize,
    /// First seed.
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// Learning-rollout budget per run [default: per task, pendulum 200, reacher 2000].
    #[arg(help_heading = heading::TASK)]
    #[arg(long)]
    pub budget: Option<usize>,
    /// Evaluation-return threshold [default: pendulum 950, reacher -6.0].
    #[arg(help_heading = heading::TASK)]
    #[arg(long, allow_hyphen_values = true)]
    pub threshold: Option<f64>,
    /// Exploration mode of every method: parameter or action (ars: parameter only).
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value = "parameter")]
    pub exploration: String,
    /// Controller features: raw-bias, jacobian-transpose or joint-servo (reacher only).
    #[arg(help_heading = heading::TASK)]
    #[arg(long)]
    pub features: Option<String>,
    /// Reacher reward: distance after the physics step (post, Gymnasium Reacher-v5) or before
    /// it (pre, the v2/v4 convention of published SAC/TD3 curves).
    #[arg(help_heading = heading::TASK)]
    #[arg(long, default_value = "post", value_name = "pre|post")]
    pub reward_timing: String,
    /// Rollouts per update for the gradient methods [default: per task].
    #[arg(help_heading = heading::METHOD)]
    #[arg(long)]
    pub samples: Option<usize>,
    /// KL bound of the natural step [default: per task].
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long)]
    pub kl: Option<f64>,
    /// Initial exploration std [default: per task].
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long)]
    pub init_std: Option<f64>,
    /// Keep the exploration std fixed (only the mean is learned).
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long)]
    pub fixed_std: bool,
    /// All episodes of a batch start from the same start state (common random numbers).
    #[arg(help_heading = heading::METHOD)]
    #[arg(long)]
    pub shared_starts: bool,
    /// BPG model for off-bpg and bpg: 1 or 2.
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value_t = 1)]
    pub bq_model: u8,
    /// Active sampler trust region, standard deviations per coordinate [default: pendulum 2, reacher 1].
    #[arg(help_heading = heading::SAMPLER)]
    #[arg(long)]
    pub trust_region: Option<f64>,
    /// Past rollouts kept in the BQ design by off-bpg, bpg and off-bpg-se (parameter
    /// exploration) [default: off-bpg-se 100, others 0]; the other methods ignore it.
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, value_name = "N")]
    pub reuse: Option<usize>,
    /// ARS: directions per update [default: per task].
    #[arg(help_heading = heading::ARS)]
    #[arg(long)]
    pub ars_directions: Option<usize>,
    /// ARS: best directions kept [default: per task].
    #[arg(help_heading = heading::ARS)]
    #[arg(long)]
    pub ars_top: Option<usize>,
    /// ARS: step size [default: per task].
    #[arg(help_heading = heading::ARS)]
    #[arg(long)]
    pub ars_step: Option<f64>,
    /// ARS: perturbation scale [default: per task].
    #[arg(help_heading = heading::ARS)]
    #[arg(long)]
    pub ars_noise: Option<f64>,
    /// Output folder [default: logs/compare-<env>/].
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads [default: all cores].
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long)]
    pub threads: Option<usize>,
    /// Overwrite the results in an existing output folder.
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long)]
    pub force: bool,
}

const FILES: [&str; 5] = [
    "compare.csv",
    "compare.md",
    "learning_curves.svg",
    "curves.csv",
    "config.json",
];

pub fn run(args: CompareArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    train::bounds::check_seeds(args.seeds, args.first_seed)?;
    if args.methods.is_empty() {
        anyhow::bail!("--methods is empty");
    }
    let threads = args.threads.unwrap_or_else(super::train::default_threads);
    train::bounds::check_threads(threads)?;
    let mut methods: Vec<Method> = Vec::new();
    for m in &args.methods {
        let m: Method = m.trim().parse()?;
        if !methods.contains(&m) {
            methods.push(m);
        }
    }
    let exploration = args
        .exploration
        .parse()
        .context("invalid value for --exploration")?;
    let reward_timing: sim::RewardTiming = args
        .reward_timing
        .parse()
        .context("invalid value for --reward-timing")?;
    let mut configs = Vec::new();
    for &m in &methods {
        for k in 0..args.seeds {
            let mut c = TrainConfig::defaults(&args.env, m)?;
            c.exploration = exploration;
            c.reward_timing = reward_timing;
            c.seed = args.first_seed + k as u64;
            c.threads = 1;
            if let Some(f) = &args.features {
                c.features = f.clone();
            }
            if let Some(v) = args.budget {
                c.budget = v;
            }
            if let Some(v) = args.threshold {
                c.threshold = v;
            }
            if let Some(v) = args.samples {
                c.samples = v;
            }
            if let Some(v) = args.kl {
                c.kl = v;
            }
            if let Some(v) = args.init_std {
                c.init_std = v;
            }
            if args.fixed_std {
                c.adapt_std = false;
            }
            c.shared_starts = args.shared_starts;
            if let Some(v) = args.ars_directions {
                c.ars_directions = v;
            }
            if let Some(v) = args.ars_top {
                c.ars_top = v;
            }
            if let Some(v) = args.ars_step {
                c.ars_step = v;
            }
            if let Some(v) = args.ars_noise {
                c.ars_noise = v;
            }
            if let Some(v) = args.trust_region {
                c.trust_region = v;
            }
            let spec = registry::spec(m);
            if let Some(v) = args.reuse {
                if spec.reuse {
                    c.reuse = v;
                }
            }
            if spec.bq_models {
                c.bq_model = args.bq_model;
            }
            c.validate()?;
            configs.push(c);
        }
    }
    let budget = configs.iter().map(|c| c.budget).max().unwrap_or(0);
    let threshold = configs[0].threshold;
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("logs/compare-{}", args.env)));
    let task = SimTask::load(
        &args.env,
        None,
        &configs[0].features,
        configs[0].reward_timing,
        &configs[0].tip_site,
    )?;
    let _lock = train::run_lock::RunLock::acquire(&dir)?;
    run_dir::prepare(&dir, args.force, &FILES)?;
    run_dir::write_json(&dir.join("config.json"), &configs)?;

    let stop = crate::signals::install();
    let bar = ui.bar(configs.len() as u64, "compare");
    let done = |r: &RunResult| {
        bar.inc(1);
        bar.set_message(format!("{} seed {}", r.method, r.seed));
    };
    let results = compare::run_all(&configs, &task, threads, &done, stop)?;
    bar.finish_and_clear();
    if stop.load(Ordering::SeqCst) || results.iter().any(|r| r.interrupted) {
        ui.result("interrupted: no comparison written (only config.json)");
        return Ok(ExitCode::from(crate::signals::exit_status()));
    }
    let rows = compare::aggregate(&results);
    let command = std::env::args()
        .enumerate()
        .map(|(i, a)| match i {
            0 => "offbpg".to_string(),
            _ if a.contains(' ') => format!("'{a}'"),
            _ => a,
        })
        .collect::<Vec<_>>()
        .join(" ");
    let md = compare::compare_md(&rows, &args.env, threshold, budget, &command);
    let mut curves = String::from("method,seed,rollouts,env_steps,eval_return,bq_variance\n");
    for r in &results {
        for p in &r.curve {
            curves.push_str(&format!(
                "{},{},{},{},{},{}\n",
                r.method,
                r.seed,
                p.rollouts,
                p.env_steps,
                p.eval_return,
                p.bq_variance.map(|v| v.to_string()).unwrap_or_default()
            ));
        }
    }
    run_dir::write_atomic(
        &dir.join("compare.csv"),
        compare::compare_csv(&results).as_bytes(),
    )?;
    run_dir::write_atomic(&dir.join("compare.md"), md.as_bytes())?;
    run_dir::write_atomic(&dir.join("curves.csv"), curves.as_bytes())?;
    compare::curves_svg(
        &results,
        &dir.join("learning_curves.svg"),
        &format!("{}: evaluation return, {} seeds", args.env, args.seeds),
        threshold,
    )?;
    ui.result(&md);
    ui.result(&format!("written to {}", dir.display()));
    Ok(ExitCode::SUCCESS)
}
