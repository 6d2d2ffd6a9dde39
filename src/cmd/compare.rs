//! `offbpg compare`: every method × seed on one task, in parallel, in one process or as shards
//! merged afterwards, aggregated into rollouts-to-threshold statistics and plots.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

use experiments::compare::{self, CompareSpec, FolderConfig, PlotSettings, RunResult, Shard};
use experiments::compare_setup as setup;
use train::sim_task::SimTask;
use train::TrainingArgs;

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
    /// Comma-separated methods (off-bpg, bpg, mc, ars, off-bpg-se, cma-es).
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
    /// inside 0–99); the default, 100, starts the evaluation seeds.
    #[arg(long, default_value_t = train::seeds::FIRST_EVALUATION_SEED, help_heading = "Runs")]
    pub first_seed: u64,
    /// What the seeds are for: tuning (inside 0–99) or evaluation (disjoint from them; an
    /// error otherwise) [default: from the seeds]. Written into seeds.json.
    #[arg(long, value_name = "tuning|evaluation", help_heading = "Runs")]
    pub seed_role: Option<String>,
    /// Every training flag of `offbpg train`; each applies to the methods that have it, and
    /// one that applies to none of --methods is refused.
    #[command(flatten)]
    pub training: TrainingArgs,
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

pub fn run(cmd: CompareCmd, ui: &Ui) -> anyhow::Result<ExitCode> {
    match cmd.sub {
        Some(CompareSub::Merge(m)) => merge(m, ui),
        None => compare(cmd.args, ui),
    }
}

fn compare(args: CompareArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let env = args
        .training
        .task
        .env
        .clone()
        .unwrap_or_else(|| super::train::DEFAULT_ENV.into());
    let methods = setup::methods(&args.methods)?;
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
    let seed_role = setup::seed_role(args.first_seed, args.seeds, args.seed_role.as_deref())?;
    let flags = args.training.given()?;
    let mut configs = setup::runs(&env, &methods, args.seeds, args.first_seed, &flags)?;
    for c in configs.iter_mut() {
        train::sim_task::derive_threshold(c, &flags)?;
    }
    let reference = setup::reference(args.reference.as_deref(), &methods)?;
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
    let task = SimTask::from_settings(&first.task)?;
    let _lock = train::run_lock::RunLock::acquire(&dir)?;
    compare::open_folder(&dir, &cfg, args.resume, args.force)?;

    let stop = train::run::signals::install();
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
        return Ok(ExitCode::from(train::run::signals::exit_status()));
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
    setup::write_seeds(&dir, seed_role, &cfg.spec)?;
    ui.result(&md);
    ui.result(&format!("written to {}", dir.display()));
    Ok(ExitCode::SUCCESS)
}

fn merge(args: MergeArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let merged = setup::merge(&args.parts, &args.out, args.force)?;
    ui.result(&merged.markdown);
    ui.result(&format!(
        "merged {} parts ({} runs) into {}",
        args.parts.len(),
        merged.runs,
        args.out.display()
    ));
    Ok(ExitCode::SUCCESS)
}
