//! `offbpg compare`: every method × seed on one task, in parallel, in one process or as shards
//! merged afterwards, aggregated into rollouts-to-threshold statistics and plots.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

use anyhow::Context;
use experiments::compare::{self, CompareSpec, FolderConfig, PlotSettings, RunResult, Shard};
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
/// into --out: compare.csv (one row per run), compare.md and stats.json (median and IQM with
/// 95 % bootstrap CIs, share reached; against the reference: ratio of medians, probability of
/// improvement, Mann-Whitney U), learning_curves.svg, profile.svg + profile.csv (performance
/// profile), curves.csv, config.json, seeds.json (the seeds' role: tuning or
/// evaluation) and runs/ (one file per finished run).
///
/// A run that never reaches the threshold is censored: it counts as more than the budget.
///
/// `--shard K/N` runs only runs i with i mod N = K and leaves a part folder;
/// `offbpg compare merge PART...` combines the parts into the same files as one process.
/// Ctrl-C or SIGTERM stops at the next episode boundary and checkpoints the runs in flight;
/// the same command with --resume continues (finished runs are kept, stopped ones resume
/// bit-identically).
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CompareCmd {
    #[command(subcommand)]
    pub sub: Option<CompareSub>,
    #[command(flatten)]
    pub args: CompareArgs,
}

#[derive(Debug, clap::Subcommand)]
pub enum CompareSub {
    /// Merge the part folders of a sharded comparison into the files of one run.
    Merge(MergeArgs),
}

/// Merge the part folders written by `offbpg compare --shard K/N` (all N of them) into the
/// result files a single-process `offbpg compare` would have written. The parts must hold the
/// same comparison (config.json), every run exactly once, all finished.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Part folders (the --out of each shard).
    #[arg(required = true, value_name = "PART")]
    pub parts: Vec<PathBuf>,
    /// Output folder of the merged comparison.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite the results in an existing output folder.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Task: reacher, pendulum or arm7 (7-DoF arm in 3-D).
    #[arg(long, required = true, help_heading = "Runs")]
    pub env: Option<String>,
    /// Comma-separated methods (off-bpg, bpg, mc, ars, off-bpg-se).
    #[arg(
        long,
        default_value = "off-bpg,bpg,mc,ars",
        value_delimiter = ',',
        help_heading = "Runs"
    )]
    pub methods: Vec<String>,
    /// Number of seeds per method (seeds first-seed .. first-seed + N − 1).
    #[arg(long, default_value_t = 10, help_heading = "Runs")]
    pub seeds: usize,
    /// First seed. Seeds 0–99 are reserved for tuning (every default was chosen on seeds
    /// 0–19); the default, 100, starts the evaluation seeds.
    #[arg(long, default_value_t = train::seeds::FIRST_EVALUATION_SEED, help_heading = "Runs")]
    pub first_seed: u64,
    /// What the seeds are for: tuning (inside 0–99) or evaluation (disjoint from them; an
    /// error otherwise) [default: from the seeds]. Written into seeds.json.
    #[arg(long, value_name = "tuning|evaluation", help_heading = "Runs")]
    pub seed_role: Option<String>,
    /// Learning-rollout budget per run [default: per task, pendulum 200, reacher 2000].
    #[arg(long, help_heading = "Runs")]
    pub budget: Option<usize>,
    /// Evaluation-return threshold [default: pendulum 950, reacher -6.0].
    #[arg(long, allow_hyphen_values = true, help_heading = "Runs")]
    pub threshold: Option<f64>,
    /// Exploration mode of every method: parameter or action (ars: parameter only).
    #[arg(long, default_value = "parameter", help_heading = "Methods")]
    pub exploration: String,
    /// Controller features: raw-bias, jacobian-transpose or joint-servo (reacher only).
    #[arg(long, help_heading = "Methods")]
    pub features: Option<String>,
    /// Controller class of every method but ars (which stays linear): linear, tanh-servo,
    /// gain-schedule:K or mlp:H [default: per task].
    #[arg(long, value_name = "CLASS", help_heading = "Methods")]
    pub policy: Option<String>,
    /// Policy update: natural (fixed KL), plain, or natural-bq (KL sized by the BQ
    /// posterior's signal-to-noise ratio).
    #[arg(long, help_heading = "Methods")]
    pub update: Option<String>,
    /// How the gradient methods learn the std: score (from the estimate) or path (the mean
    /// steps' path length) [default: per task and method].
    #[arg(long, value_name = "score|path", help_heading = "Methods")]
    pub std_rule: Option<String>,
    /// Off-BPG: keep the signs of each active pick and draw its magnitudes |ε_j| from |N(0, 1)|
    /// (the other methods ignore it).
    #[arg(long, help_heading = "Methods")]
    pub random_radii: bool,
    /// Reacher reward: distance after the physics step (post, Gymnasium Reacher-v5) or before
    /// it (pre, the v2/v4 convention of published SAC/TD3 curves).
    #[arg(
        long,
        default_value = "post",
        value_name = "pre|post",
        help_heading = "Runs"
    )]
    pub reward_timing: String,
    /// Rollouts per update for the gradient methods [default: per task].
    #[arg(long, help_heading = "Methods")]
    pub samples: Option<usize>,
    /// KL bound of the natural step [default: per task].
    #[arg(long, help_heading = "Methods")]
    pub kl: Option<f64>,
    /// Initial exploration std [default: per task].
    #[arg(long, help_heading = "Methods")]
    pub init_std: Option<f64>,
    /// Keep the exploration std fixed (only the mean is learned).
    #[arg(long, help_heading = "Methods")]
    pub fixed_std: bool,
    /// All episodes of a batch start from the same start state (common random numbers).
    #[arg(long, help_heading = "Methods")]
    pub shared_starts: bool,
    /// Held-out starts of the full evaluation set, on which the threshold is judged
    /// [default: pendulum 5, reacher 800].
    #[arg(long, value_name = "N", help_heading = "Evaluation")]
    pub eval_episodes: Option<usize>,
    /// Screen: each evaluation runs this many held-out starts first, then doubles them up to
    /// the full set, stopping at a stage whose mean + Z stderr is below the threshold; the
    /// threshold is judged on the full set only (0: the full set every time) [default:
    /// pendulum 0, reacher 20].
    #[arg(long, value_name = "N", help_heading = "Evaluation")]
    pub screen_episodes: Option<usize>,
    /// Z of --screen-episodes [default: 3].
    #[arg(long, value_name = "Z", help_heading = "Evaluation")]
    pub screen_z: Option<f64>,
    /// After an evaluation past the first screen stage, screen only on the first stage for
    /// the next N learning rollouts (0: no limit) [default: 0].
    #[arg(long, value_name = "N", help_heading = "Evaluation")]
    pub screen_gap: Option<usize>,
    /// BPG model for off-bpg and bpg: 1 or 2.
    #[arg(long, default_value_t = 1, help_heading = "Methods")]
    pub bq_model: u8,
    /// Active sampler trust region, standard deviations per coordinate [default: pendulum 2, reacher 1].
    #[arg(long, help_heading = "Methods")]
    pub trust_region: Option<f64>,
    /// Active sampler: random starts per pick [default: 8].
    #[arg(long, value_name = "N", help_heading = "Methods")]
    pub sampler_starts: Option<usize>,
    /// Active sampler: stop a start once a step gains less than this fraction of the variance
    /// reduction reached [default: 0].
    #[arg(long, value_name = "TOL", help_heading = "Methods")]
    pub sampler_tolerance: Option<f64>,
    /// Active sampler: L-BFGS memory of each start's descent [default: 0, steepest descent].
    #[arg(long, value_name = "PAIRS", help_heading = "Methods")]
    pub sampler_memory: Option<usize>,
    /// off-bpg-se: one SE length-scale shared by every weight instead of one per weight (ARD).
    #[arg(long, help_heading = "Methods")]
    pub shared_lengthscale: bool,
    /// Past rollouts kept in the BQ design by off-bpg, bpg and off-bpg-se (parameter
    /// exploration) [default: off-bpg-se 100, others 0]; the other methods ignore it.
    #[arg(long, value_name = "N", help_heading = "Methods")]
    pub reuse: Option<usize>,
    /// ARS: directions per update [default: per task].
    #[arg(long, help_heading = "Methods")]
    pub ars_directions: Option<usize>,
    /// ARS: best directions kept [default: per task].
    #[arg(long, help_heading = "Methods")]
    pub ars_top: Option<usize>,
    /// ARS: step size [default: per task].
    #[arg(long, help_heading = "Methods")]
    pub ars_step: Option<f64>,
    /// ARS: perturbation scale [default: per task].
    #[arg(long, help_heading = "Methods")]
    pub ars_noise: Option<f64>,
    /// Method the others are compared against [default: bpg if compared, else none].
    #[arg(long, value_name = "METHOD", help_heading = "Statistics")]
    pub reference: Option<String>,
    /// Bootstrap replicates of every confidence interval.
    #[arg(long, default_value_t = 10_000, help_heading = "Statistics")]
    pub bootstrap_reps: usize,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 0, help_heading = "Statistics")]
    pub bootstrap_seed: u64,
    /// Confidence level of the intervals.
    #[arg(long, default_value_t = 0.95, help_heading = "Statistics")]
    pub confidence: f64,
    /// Right end of the plots' x-axis in rollouts [default: where the last run reached the
    /// threshold or stopped].
    #[arg(long, value_name = "ROLLOUTS", help_heading = "Plots")]
    pub x_max: Option<f64>,
    /// Logarithmic x-axis in the plots.
    #[arg(long, help_heading = "Plots")]
    pub log_x: bool,
    /// Output folder [default: logs/compare-<env>/; with --shard K/N: logs/compare-<env>/part-K].
    #[arg(long, help_heading = "Output")]
    pub out: Option<PathBuf>,
    /// Run only the runs i with i mod N = K (0 ≤ K < N; runs are numbered methods × seeds)
    /// and leave a part folder for `offbpg compare merge`.
    #[arg(long, value_name = "K/N", help_heading = "Output")]
    pub shard: Option<String>,
    /// Continue the interrupted comparison (or shard) in --out: same flags as when it started.
    #[arg(long, help_heading = "Output")]
    pub resume: bool,
    /// Overwrite the results in an existing output folder.
    #[arg(long, help_heading = "Output")]
    pub force: bool,
    /// Worker threads [default: all cores].
    #[arg(long, help_heading = "Output")]
    pub threads: Option<usize>,
}

/// The run configurations of the comparison, methods × seeds.
fn build_configs(args: &CompareArgs, env: &str) -> anyhow::Result<Vec<TrainConfig>> {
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
            let mut c = TrainConfig::defaults(env, m)?;
            c.exploration = exploration;
            c.reward_timing = reward_timing;
            c.seed = args.first_seed + k as u64;
            c.threads = 1;
            if let Some(f) = &args.features {
                c.features = f.clone();
            }
            if let (Some(p), false) = (&args.policy, m == Method::Ars) {
                c.policy = p.parse().context("invalid value for --policy")?;
            }
            if let Some(u) = &args.update {
                c.update = u.parse()?;
            }
            if let Some(r) = &args.std_rule {
                c.std_rule = r.parse()?;
            }
            if args.random_radii && m == Method::OffBpg {
                c.random_radii = true;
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
            if let Some(v) = args.sampler_starts {
                c.sampler_starts = v;
            }
            if let Some(v) = args.sampler_tolerance {
                c.sampler_tolerance = v;
            }
            if let Some(v) = args.sampler_memory {
                c.sampler_memory = v;
            }
            if args.shared_lengthscale {
                c.shared_lengthscale = true;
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
    Ok(configs)
}

/// The command line that defines the comparison: argv without the flags that only say where
/// and how it runs (--out, --shard, --threads, --resume, --force, --quiet).
fn defining_command() -> String {
    let mut out = vec!["offbpg".to_string()];
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let name = a.split('=').next().unwrap_or("");
        match name {
            "--out" | "--shard" | "--threads" if !a.contains('=') => {
                args.next();
            }
            "--out" | "--shard" | "--threads" | "--resume" | "--force" | "--quiet" | "-q" => {}
            _ if a.contains(' ') => out.push(format!("'{a}'")),
            _ => out.push(a),
        }
    }
    out.join(" ")
}

/// The seeds' role: derived from the seeds, or as `--seed-role` says (evaluation on tuning
/// seeds is refused).
fn seed_role(args: &CompareArgs) -> anyhow::Result<SeedRole> {
    let derived = SeedRole::of(args.first_seed, args.seeds as u64);
    let Some(r) = &args.seed_role else {
        return Ok(derived);
    };
    let r: SeedRole = r.parse()?;
    if r == SeedRole::Evaluation && derived == SeedRole::Tuning {
        anyhow::bail!(
            "invalid value for --seed-role: evaluation (seeds {}..{} overlap the tuning seeds \
             {}..{}; use --first-seed {} or later)",
            args.first_seed,
            args.first_seed + args.seeds as u64,
            TUNING_SEEDS.start,
            TUNING_SEEDS.end,
            TUNING_SEEDS.end
        );
    }
    Ok(r)
}

/// `seeds.json` (which seeds the comparison ran and what they are for) and the same note in
/// `compare.md`, after its command line.
fn write_seeds(dir: &std::path::Path, role: SeedRole, spec: &CompareSpec) -> anyhow::Result<()> {
    let first = spec.runs.iter().map(|c| c.seed).min().unwrap_or(0);
    let last = spec.runs.iter().map(|c| c.seed).max().unwrap_or(0);
    run_dir::write_json(
        &dir.join("seeds.json"),
        &serde_json::json!({
            "role": role.name(),
            "first_seed": first,
            "seeds": last - first + 1,
            "tuning_seeds": [TUNING_SEEDS.start, TUNING_SEEDS.end],
        }),
    )?;
    let note = format!(
        "Seeds {first}–{last}: {} seeds (defaults were tuned on seeds inside {}–{}).\n\n",
        role.name(),
        TUNING_SEEDS.start,
        TUNING_SEEDS.end - 1
    );
    let path = dir.join("compare.md");
    let md = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    // after the heading and the command line
    let md = match md.match_indices("\n\n").nth(1) {
        Some((i, _)) => format!("{}{note}{}", &md[..i + 2], &md[i + 2..]),
        None => format!("{md}\n{note}"),
    };
    run_dir::write_atomic(&path, md.as_bytes())?;
    Ok(())
}

pub fn run(cmd: CompareCmd, ui: &Ui) -> anyhow::Result<ExitCode> {
    match cmd.sub {
        Some(CompareSub::Merge(m)) => merge(m, ui),
        None => compare(cmd.args, ui),
    }
}

fn compare(args: CompareArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let env = args.env.clone().unwrap_or_default();
    train::bounds::check_seeds(args.seeds, args.first_seed)?;
    if args.methods.is_empty() {
        anyhow::bail!("--methods is empty");
    }
    let threads = args.threads.unwrap_or_else(super::train::default_threads);
    train::bounds::check_threads(threads)?;
    let shard: Shard = match &args.shard {
        Some(s) => s.parse()?,
        None => Shard::ALL,
    };
    if let Some(x) = args.x_max {
        if !(x.is_finite() && x >= 1.0) {
            anyhow::bail!("invalid value for --x-max: {x} (must be a number of rollouts ≥ 1)");
        }
    }
    let seed_role = seed_role(&args)?;
    let configs = build_configs(&args, &env)?;
    let methods: Vec<Method> = {
        let mut m: Vec<Method> = Vec::new();
        for c in &configs {
            if !m.contains(&c.method) {
                m.push(c.method);
            }
        }
        m
    };
    let reference = match &args.reference {
        Some(r) => {
            let r: Method = r.trim().parse().context("invalid value for --reference")?;
            if !methods.contains(&r) {
                anyhow::bail!(
                    "invalid value for --reference: {r} (not among --methods {})",
                    args.methods.join(",")
                );
            }
            Some(r)
        }
        None => methods.contains(&Method::Bpg).then_some(Method::Bpg),
    };
    let bootstrap = rl_stats::Bootstrap {
        reps: args.bootstrap_reps,
        confidence: args.confidence,
        seed: args.bootstrap_seed,
    };
    bootstrap
        .validate()
        .map_err(|e| anyhow::anyhow!("invalid value for --bootstrap-reps or --confidence: {e}"))?;
    let spec = CompareSpec {
        format: compare::FORMAT.into(),
        version: compare::VERSION,
        env: env.clone(),
        command: defining_command(),
        reference,
        bootstrap,
        plot: PlotSettings {
            x_max: args.x_max,
            log_x: args.log_x,
        },
        runs: configs,
    };
    let cfg = FolderConfig { shard, spec };
    let dir = args.out.clone().unwrap_or_else(|| {
        let base = PathBuf::from(format!("logs/compare-{env}"));
        if shard == Shard::ALL {
            base
        } else {
            base.join(format!("part-{}", shard.index))
        }
    });
    let first = &cfg.spec.runs[0];
    let task = SimTask::load(
        &env,
        None,
        &first.features,
        first.reward_timing,
        &first.tip_site,
    )?;
    let _lock = train::run_lock::RunLock::acquire(&dir)?;
    compare::open_folder(&dir, &cfg, args.resume, args.force)?;

    let stop = crate::signals::install();
    let held = (0..cfg.spec.runs.len()).filter(|&i| shard.holds(i)).count();
    let bar = ui.bar(held as u64, "compare");
    let done = |r: &RunResult| {
        bar.inc(1);
        bar.set_message(format!("{} seed {}", r.method, r.seed));
    };
    let outcome = compare::run_folder(&dir, &cfg, &task, threads, &done, stop)?;
    bar.finish_and_clear();
    if outcome.reused > 0 {
        ui.result(&format!(
            "{} finished runs read back from {}",
            outcome.reused,
            dir.join(compare::RUNS).display()
        ));
    }
    if outcome.unfinished > 0 || stop.load(Ordering::SeqCst) {
        ui.result(&format!(
            "interrupted: {} of {held} runs unfinished (checkpoints in {}); continue with the \
             same command and --resume",
            outcome.unfinished,
            dir.join(compare::RUNS).display()
        ));
        return Ok(ExitCode::from(crate::signals::exit_status()));
    }
    if shard != Shard::ALL {
        ui.result(&format!(
            "shard {shard}: {held} runs in {}; combine all {} parts with `offbpg compare merge`",
            dir.display(),
            shard.count
        ));
        return Ok(ExitCode::SUCCESS);
    }
    let md = compare::write_outputs(&dir, &cfg.spec, &outcome.results)?;
    write_seeds(&dir, seed_role, &cfg.spec)?;
    ui.result(&md);
    ui.result(&format!("written to {}", dir.display()));
    Ok(ExitCode::SUCCESS)
}

fn merge(args: MergeArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let out_abs = std::fs::canonicalize(&args.out).ok();
    for p in &args.parts {
        if out_abs.is_some() && std::fs::canonicalize(p).ok() == out_abs {
            anyhow::bail!(
                "--out {} is one of the parts; merge into another folder",
                args.out.display()
            );
        }
    }
    let (spec, results) = compare::load_parts(&args.parts)?;
    let cfg = FolderConfig {
        shard: Shard::ALL,
        spec,
    };
    compare::open_folder(&args.out, &cfg, false, args.force)?;
    // the merged folder is a complete comparison folder: copy the per-run files
    for p in &args.parts {
        let runs = p.join(compare::RUNS);
        for e in std::fs::read_dir(&runs).with_context(|| format!("read {}", runs.display()))? {
            let e = e.with_context(|| format!("read {}", runs.display()))?;
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.ends_with(".json")
                && !name.ends_with(".checkpoint.json")
                && !name.starts_with('.')
            {
                let to = args.out.join(compare::RUNS).join(&*name);
                std::fs::copy(e.path(), &to)
                    .with_context(|| format!("copy {} to {}", e.path().display(), to.display()))?;
            }
        }
    }
    let md = compare::write_outputs(&args.out, &cfg.spec, &results)?;
    let role = if cfg.spec.runs.iter().any(|c| TUNING_SEEDS.contains(&c.seed)) {
        SeedRole::Tuning
    } else {
        SeedRole::Evaluation
    };
    write_seeds(&args.out, role, &cfg.spec)?;
    ui.result(&md);
    ui.result(&format!(
        "merged {} parts ({} runs) into {}",
        args.parts.len(),
        results.len(),
        args.out.display()
    ));
    Ok(ExitCode::SUCCESS)
}
