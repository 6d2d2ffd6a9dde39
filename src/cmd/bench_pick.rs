//! `offbpg bench-pick`: the cost of one active pick as the design grows (M = 10 … 1000), beside
//! the cost of one full rollout (reacher by default) measured in the same process. The measurement itself is
//! `experiments::pick_bench` (see its docs for the set-up); this file parses the flags and
//! prints a table or JSON. Nothing is written to disk.

use std::process::ExitCode;

use anyhow::bail;
use experiments::pick_bench::{PickBench, PickMethod};

use crate::ui::Ui;

/// Measure the cost of one active pick (off-bpg-se and off-bpg) for growing designs against
/// one full rollout of a task (reacher by default).
#[derive(Debug, clap::Args)]
pub struct BenchPickArgs {
    /// Design sizes M (comma-separated, each at most 5000).
    #[arg(long, default_value = "10,30,100,300,1000", value_delimiter = ',')]
    sizes: Vec<usize>,
    /// Controller weights d (reacher's policy has 10, the pendulum's 5; at most 1000).
    #[arg(long, default_value_t = 10, value_name = "D")]
    dim: usize,
    /// Methods to measure (off-bpg-se, off-bpg).
    #[arg(long, default_value = "off-bpg-se,off-bpg", value_delimiter = ',')]
    methods: Vec<String>,
    /// Timed picks per (method, M); the median is reported.
    #[arg(long, default_value_t = 5, value_name = "N")]
    repeats: usize,
    /// Task of the reference rollout: reacher or pendulum.
    #[arg(long, default_value = "reacher")]
    rollout_env: String,
    /// Rollouts per timing round.
    #[arg(long, default_value_t = 20, value_name = "N")]
    episodes: usize,
    /// Timing rounds of the rollout; the best round is used.
    #[arg(long, default_value_t = 3, value_name = "N")]
    rounds: usize,
    /// Random starts of each pick.
    #[arg(long, default_value_t = 8)]
    starts: usize,
    /// Maximum descent steps per start.
    #[arg(long, default_value_t = 50)]
    steps: usize,
    /// Stop a start once a step gains less than this fraction of the variance reduction reached
    /// (0: run every start to its step limit).
    #[arg(long, default_value_t = 0.0, value_name = "TOL")]
    tolerance: f64,
    /// Quasi-Newton (L-BFGS) memory of each start's descent (0: normalised steepest descent).
    #[arg(long, default_value_t = 0, value_name = "PAIRS")]
    memory: usize,
    /// Seed of the designs and of the picks' starts.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: BenchPickArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    // Validate every flag before doing any work.
    if args.sizes.is_empty() || args.sizes.contains(&0) {
        bail!(
            "--sizes must list design sizes of at least 1, got {:?}",
            args.sizes
        );
    }
    train::bounds::check_dim(args.dim)?;
    if !(args.tolerance.is_finite() && args.tolerance >= 0.0) {
        bail!(
            "invalid value for --tolerance: {} (must be finite and >= 0)",
            args.tolerance
        );
    }
    if let Some(m) = args.sizes.iter().find(|&&m| m > 5000) {
        bail!("invalid value for --sizes: {m} (must be at most 5000: the design is O(M²) memory)");
    }
    for (flag, v) in [
        ("--repeats", args.repeats),
        ("--episodes", args.episodes),
        ("--rounds", args.rounds),
        ("--starts", args.starts),
    ] {
        if v == 0 {
            bail!("{flag} must be at least 1, got 0");
        }
    }
    let mut methods = Vec::new();
    for m in &args.methods {
        let Some(m) = PickMethod::parse(m.trim()) else {
            bail!("--methods: unknown method '{m}' (expected off-bpg-se or off-bpg)");
        };
        if !methods.contains(&m) {
            methods.push(m);
        }
    }
    if methods.is_empty() {
        bail!("--methods is empty");
    }
    let Some(rollout_env) = sim::TaskKind::ALL
        .into_iter()
        .find(|k| k.name() == args.rollout_env)
    else {
        bail!(
            "--rollout-env: unknown task '{}' (expected reacher or pendulum)",
            args.rollout_env
        );
    };
    let bench = PickBench {
        rollout_env,
        sizes: args.sizes.clone(),
        dim: args.dim,
        methods,
        repeats: args.repeats,
        episodes: args.episodes,
        rounds: args.rounds,
        starts: args.starts,
        steps: args.steps,
        tolerance: args.tolerance,
        memory: args.memory,
        seed: args.seed,
    };
    let bar = ui.bar(
        (bench.sizes.len() * bench.methods.len()) as u64,
        "bench-pick",
    );
    let report = bench.run(&mut |r| {
        bar.inc(1);
        bar.set_message(format!("{} M = {}", r.method, r.m));
    })?;
    bar.finish_and_clear();
    let d = report.dim;
    if args.json {
        ui.result(&serde_json::to_string_pretty(&report)?);
    } else {
        ui.result(&format!(
            "one {} rollout ({} steps): {:.3} ms; picks in d = {} ({} starts, ≤ {} steps, tolerance {}, memory {}, median of {})",
            report.rollout_env,
            report.rollout_env_steps,
            report.rollout_seconds * 1e3,
            d,
            args.starts,
            args.steps,
            args.tolerance,
            args.memory,
            args.repeats
        ));
        ui.result("| method | M | pick (ms) | evaluations | pick / rollout | variance reduction |");
        ui.result("|---|---:|---:|---:|---:|---:|");
        for r in &report.picks {
            ui.result(&format!(
                "| {} | {} | {:.3} | {:.0} | {:.3} | {:.4e} |",
                r.method,
                r.m,
                r.pick_seconds * 1e3,
                r.evaluations,
                r.ratio_to_rollout,
                r.reduction
            ));
        }
        if !report.se_fits.is_empty() {
            ui.result("off-bpg-se's length-scale fit (best of the repeats):");
            ui.result("| M | length-scales | fit (ms) | likelihood evaluations | fit / rollout |");
            ui.result("|---:|---|---:|---:|---:|");
            for f in &report.se_fits {
                ui.result(&format!(
                    "| {} | {} | {:.2} | {} | {:.1} |",
                    f.m,
                    if f.shared { "shared" } else { "ARD" },
                    f.fit_seconds * 1e3,
                    f.evaluations,
                    f.ratio_to_rollout
                ));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
