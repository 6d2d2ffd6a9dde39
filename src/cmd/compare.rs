//! `offbpg compare`: every method × seed on one task in one run, in parallel, aggregated into
//! rollouts-to-threshold tables and learning curves.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use experiments::compare::{self, RunResult};
use train::estimator::registry;
use train::run_dir;
use train::seeds::{SeedRole, TUNING_SEEDS};
use train::sim_task::SimTask;
use train::{Method, TrainConfig};

use crate::ui::Ui;

/// Compare how many learning rollouts each method needs to reach the task threshold.
///
/// Runs every (method, seed) with the per-task defaults of `offbpg train` (each run on one
/// thread, runs spread over --threads; results do not depend on the thread count) and writes
/// compare.csv, compare.md, learning_curves.svg, curves.csv, config.json and seeds.json (the
/// seeds' role: tuning or evaluation) into --out.
#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Task: reacher or pendulum.
    #[arg(long)]
    pub env: String,
    /// Comma-separated methods (off-bpg, bpg, mc, ars, off-bpg-se).
    #[arg(long, default_value = "off-bpg,bpg,mc,ars", value_delimiter = ',')]
    pub methods: Vec<String>,
    /// Number of seeds per method (seeds first-seed .. first-seed + N − 1).
    #[arg(long, default_value_t = 10)]
    pub seeds: usize,
    /// First seed. Seeds 0–99 are reserved for tuning (every default was chosen on seeds
    /// 0–19); the default, 100, starts the evaluation seeds.
    #[arg(long, default_value_t = train::seeds::FIRST_EVALUATION_SEED)]
    pub first_seed: u64,
    /// What the seeds are for: tuning (inside 0–99) or evaluation (disjoint from them; an
    /// error otherwise) [default: from the seeds]. Written into compare.md and seeds.json.
    #[arg(long, value_name = "tuning|evaluation")]
    pub seed_role: Option<String>,
    /// Learning-rollout budget per run [default: per task, pendulum 200, reacher 2000].
    #[arg(long)]
    pub budget: Option<usize>,
    /// Evaluation-return threshold [default: pendulum 950, reacher -6.0].
    #[arg(long, allow_hyphen_values = true)]
    pub threshold: Option<f64>,
    /// Exploration mode of every method: parameter or action (ars: parameter only).
    #[arg(long, default_value = "parameter")]
    pub exploration: String,
    /// Controller features: raw-bias, jacobian-transpose or joint-servo (reacher only).
    #[arg(long)]
    pub features: Option<String>,
    /// Reacher reward: distance after the physics step (post, Gymnasium Reacher-v5) or before
    /// it (pre, the v2/v4 convention of published SAC/TD3 curves).
    #[arg(long, default_value = "post", value_name = "pre|post")]
    pub reward_timing: String,
    /// Rollouts per update for the gradient methods [default: per task].
    #[arg(long)]
    pub samples: Option<usize>,
    /// KL bound of the natural step [default: per task].
    #[arg(long)]
    pub kl: Option<f64>,
    /// Initial exploration std [default: per task].
    #[arg(long)]
    pub init_std: Option<f64>,
    /// Keep the exploration std fixed (only the mean is learned).
    #[arg(long)]
    pub fixed_std: bool,
    /// All episodes of a batch start from the same start state (common random numbers).
    #[arg(long)]
    pub shared_starts: bool,
    /// Held-out starts of the full evaluation set, on which the threshold is judged
    /// [default: pendulum 5, reacher 800].
    #[arg(long, value_name = "N")]
    pub eval_episodes: Option<usize>,
    /// Screen: each evaluation runs this many held-out starts first, then doubles them up to
    /// the full set, stopping at a stage whose mean + Z stderr is below the threshold; the
    /// threshold is judged on the full set only (0: the full set every time) [default:
    /// pendulum 0, reacher 20].
    #[arg(long, value_name = "N")]
    pub screen_episodes: Option<usize>,
    /// Z of --screen-episodes [default: 3].
    #[arg(long, value_name = "Z")]
    pub screen_z: Option<f64>,
    /// After an evaluation past the first screen stage, screen only on the first stage for
    /// the next N learning rollouts (0: no limit) [default: 0].
    #[arg(long, value_name = "N")]
    pub screen_gap: Option<usize>,
    /// BPG model for off-bpg and bpg: 1 or 2.
    #[arg(long, default_value_t = 1)]
    pub bq_model: u8,
    /// Active sampler trust region, standard deviations per coordinate [default: pendulum 2, reacher 1].
    #[arg(long)]
    pub trust_region: Option<f64>,
    /// Past rollouts kept in the BQ design by off-bpg, bpg and off-bpg-se (parameter
    /// exploration) [default: off-bpg-se 100, others 0]; the other methods ignore it.
    #[arg(long, value_name = "N")]
    pub reuse: Option<usize>,
    /// ARS: directions per update [default: per task].
    #[arg(long)]
    pub ars_directions: Option<usize>,
    /// ARS: best directions kept [default: per task].
    #[arg(long)]
    pub ars_top: Option<usize>,
    /// ARS: step size [default: per task].
    #[arg(long)]
    pub ars_step: Option<f64>,
    /// ARS: perturbation scale [default: per task].
    #[arg(long)]
    pub ars_noise: Option<f64>,
    /// Output folder [default: logs/compare-<env>/].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Overwrite the results in an existing output folder.
    #[arg(long)]
    pub force: bool,
}

const FILES: [&str; 6] = [
    "seeds.json",
    "compare.csv",
    "compare.md",
    "learning_curves.svg",
    "curves.csv",
    "config.json",
];

pub fn run(args: CompareArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    if args.seeds == 0 {
        anyhow::bail!("invalid value for --seeds: 0 (must be at least 1)");
    }
    if args.methods.is_empty() {
        anyhow::bail!("--methods is empty");
    }
    let threads = args.threads.unwrap_or_else(super::train::default_threads);
    if threads == 0 {
        anyhow::bail!("invalid value for --threads: 0 (must be at least 1)");
    }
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
        .map_err(|e| anyhow::anyhow!("--reward-timing: {e}"))?;
    let derived = SeedRole::of(args.first_seed, args.seeds as u64);
    let seed_role = match &args.seed_role {
        None => derived,
        Some(r) => {
            let r: SeedRole = r.parse()?;
            if r == SeedRole::Evaluation && derived == SeedRole::Tuning {
                anyhow::bail!(
                    "invalid value for --seed-role: evaluation (seeds {}..{} overlap the tuning \
                     seeds {}..{}; use --first-seed {} or later)",
                    args.first_seed,
                    args.first_seed + args.seeds as u64,
                    TUNING_SEEDS.start,
                    TUNING_SEEDS.end,
                    TUNING_SEEDS.end
                );
            }
            r
        }
    };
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
            if let Some(v) = args.eval_episodes {
                c.eval_episodes = v;
            }
            if let Some(v) = args.screen_episodes {
                c.screen_episodes = v;
            }
            if let Some(v) = args.screen_z {
                c.screen_z = v;
            }
            if let Some(v) = args.screen_gap {
                c.screen_gap = v;
            }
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
    )?;
    run_dir::prepare(&dir, args.force, &FILES)?;
    run_dir::write_json(&dir.join("config.json"), &configs)?;
    run_dir::write_json(
        &dir.join("seeds.json"),
        &serde_json::json!({
            "role": seed_role.name(),
            "first_seed": args.first_seed,
            "seeds": args.seeds,
            "tuning_seeds": [TUNING_SEEDS.start, TUNING_SEEDS.end],
        }),
    )?;

    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        let _ = ctrlc::set_handler(move || s.store(true, Ordering::SeqCst));
    }
    let bar = ui.bar(configs.len() as u64, "compare");
    let done = |r: &RunResult| {
        bar.inc(1);
        bar.set_message(format!("{} seed {}", r.method, r.seed));
    };
    let results = compare::run_all(&configs, &task, threads, &done, &stop)?;
    bar.finish_and_clear();
    if stop.load(Ordering::SeqCst) || results.iter().any(|r| r.interrupted) {
        ui.result("interrupted: no comparison written (only config.json)");
        return Ok(ExitCode::from(130));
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
    let note = format!(
        "Seeds {}–{}: {} seeds (defaults were tuned on seeds inside {}–{}).\n\n",
        args.first_seed,
        args.first_seed + args.seeds as u64 - 1,
        seed_role.name(),
        TUNING_SEEDS.start,
        TUNING_SEEDS.end - 1
    );
    // after the heading and the command line
    let md = match md.match_indices("\n\n").nth(1) {
        Some((i, _)) => format!("{}{note}{}", &md[..i + 2], &md[i + 2..]),
        None => format!("{md}\n{note}"),
    };
    let mut curves =
        String::from("method,seed,rollouts,env_steps,eval_return,bq_variance,eval_starts\n");
    for r in &results {
        for p in &r.curve {
            curves.push_str(&format!(
                "{},{},{},{},{},{},{}\n",
                r.method,
                r.seed,
                p.rollouts,
                p.env_steps,
                p.eval_return,
                p.bq_variance.map(|v| v.to_string()).unwrap_or_default(),
                p.eval_starts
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
