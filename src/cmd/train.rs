//! `offbpg train`: train a linear policy on a MuJoCo task with one gradient estimator, log
//! every episode to MCAP and write the run's results.

use std::path::PathBuf;
use std::process::ExitCode;

use train::config::LogArgs;
use train::run::{signals, Ended, Start};
use train::{Method, RunEnd, TrainConfig, TrainingArgs};

use super::heading;
use crate::ui::Ui;

/// Train a policy on a simulated arm and log every episode for Foxglove.
///
/// With no flags: a short Off-BPG run on the reacher (about a minute in release) that writes
/// logs/reacher-off-bpg-0/ with episodes.mcap, summary.json, curve.csv, config.json and
/// checkpoint.json. Ctrl-C stops at the next episode boundary, finishes the log, writes the
/// checkpoint and exits with 130; `--resume DIR` continues it bit-identically.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Method: off-bpg (active BQ), bpg (passive BQ), mc (PGPE/REINFORCE), ars, off-bpg-se
    /// (active BQ with an SE kernel over the controller parameters), cma-es (CMA-ES over the
    /// controller weights, one rollout per candidate).
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value = "off-bpg", value_name = "METHOD")]
    pub method: Method,
    /// Run seed: every random draw derives from it.
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub training: TrainingArgs,
    #[command(flatten)]
    pub log: LogArgs,
    /// Rollout threads (results do not depend on it) [default: all cores].
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output folder [default: logs/<env>-<method>-<seed>/].
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the interrupted run in DIR (its config.json and checkpoint.json); only
    /// --threads may be given with it. The episode log continues in DIR/episodes.mcap, which
    /// ends byte-identical to the log of the run never interrupted; curve, summary and
    /// checkpoint are rewritten.
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long, value_name = "DIR", conflicts_with_all = ["method", "seed", "out", "force"])]
    pub resume: Option<PathBuf>,
    /// Overwrite the results in an existing output folder.
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long)]
    pub force: bool,
    /// Also serve the log's topics live over the Foxglove WebSocket protocol on ADDR while
    /// training (Foxglove/Lichtblick: Open connection → ws://ADDR). Slow clients lose messages;
    /// training never waits for them; the messages dropped are counted at the end.
    #[arg(help_heading = heading::LIVE)]
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = episode_log::live::DEFAULT_ADDR)]
    pub live: Option<String>,
    /// Clients served at once by --live: each client costs the server a copy of every message
    /// whether it reads or not, so later ones are told so and receive nothing.
    #[arg(help_heading = heading::LIVE)]
    #[arg(long, value_name = "N", requires = "live", default_value_t = episode_log::live::DEFAULT_MAX_CLIENTS,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=episode_log::live::MAX_CLIENTS as u64))]
    pub live_max_clients: usize,
}

impl TrainArgs {
    /// The resolved configuration (defaults of the task and method, then the flags),
    /// validated. A flag the method has no setting for is refused.
    pub fn config(&self) -> anyhow::Result<TrainConfig> {
        let env = self.training.task.env.as_deref().unwrap_or(DEFAULT_ENV);
        let mut c = TrainConfig::defaults(env, self.method)?;
        c.run.seed = self.seed;
        c.run.threads = self.threads.unwrap_or_else(default_threads);
        let mut flags = self.training.given()?;
        flags.extend(train::config::given(&self.log));
        c.overlay(&flags, true)?;
        c.apply_flag_dependent_defaults(&flags)?;
        c.validate()?;
        train::sim_task::derive_threshold(&mut c, &flags)?;
        Ok(c)
    }
}

/// `--resume` excludes every training and log flag: each flag of those groups is made to
/// conflict with it here, from the groups themselves, so that a new flag needs no edit.
pub fn add_groups(cmd: clap::Command) -> clap::Command {
    use clap::Args;
    let mut ids = TrainingArgs::ids();
    let log = LogArgs::augment_args(clap::Command::new("log"));
    ids.extend(log.get_arguments().map(|a| a.get_id().clone()));
    ids.into_iter().fold(cmd, |cmd, id| {
        cmd.mut_arg(id, |a| a.conflicts_with("resume"))
    })
}

/// The task of `train` without `--env`.
pub const DEFAULT_ENV: &str = "reacher";

pub use train::run::default_threads;

pub fn run(args: TrainArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    // Flags are checked before the folder is even locked.
    let live = match &args.live {
        Some(a) => Some(episode_log::LiveOptions {
            addr: episode_log::live::parse_addr("--live", a)?,
            max_clients: args.live_max_clients,
        }),
        None => None,
    };
    let stop = signals::install();
    let start = match &args.resume {
        Some(dir) => Start::Resume {
            dir: dir.clone(),
            threads: args.threads,
        },
        None => {
            let config = args.config()?;
            let dir = args.out.clone().unwrap_or_else(|| {
                PathBuf::from(format!(
                    "logs/{}-{}-{}",
                    config.task.env,
                    config.method(),
                    config.run.seed
                ))
            });
            Start::New {
                config: Box::new(config),
                dir,
                force: args.force,
            }
        }
    };
    let mut rep = ui.reporter("train");
    let Some(ended) = train::run::train_folder(start, live, stop, &mut rep)? else {
        return Ok(ExitCode::SUCCESS);
    };
    report(&ended, ui)
}

/// The end-of-run lines, and the exit status.
fn report(e: &Ended, ui: &Ui) -> anyhow::Result<ExitCode> {
    let s = &e.summary;
    let final_eval = match e.final_eval {
        Some((_, true)) => "failed (diverged)".to_string(),
        Some((r, false)) => format!("{r:.3}"),
        None => "none".to_string(),
    };
    let reached = match s.rollouts_to_threshold {
        Some(r) => format!("threshold {} reached after {r} rollouts", s.threshold),
        None => format!("threshold {} not reached", s.threshold),
    };
    ui.result(&format!(
        "{} {} seed {}: {} rollouts, {} env steps, final eval return {final_eval}; {reached}; {:.1} s (method {:.1} s, evaluations {:.1} s); log {} ({} bytes)",
        s.env,
        s.method,
        s.seed,
        s.rollouts,
        s.env_steps,
        s.wall_seconds,
        s.method_seconds,
        s.eval_seconds,
        e.dir.join(e.log.path.file_name().unwrap_or_default()).display(),
        e.log.bytes,
    ));
    if s.failed_evaluations > 0 && s.failed_evaluations == e.evaluations {
        anyhow::bail!(
            "every evaluation diverged ({} of {}): the model {} is not simulable as configured (check its damping, gear and timestep); results in {}",
            s.failed_evaluations,
            e.evaluations,
            e.model_label,
            e.dir.display()
        );
    }
    match e.end {
        RunEnd::Finished => Ok(ExitCode::SUCCESS),
        RunEnd::Interrupted => {
            ui.result(&format!(
                "interrupted by {}: continue with `offbpg train --resume {}`",
                signals::name(),
                e.dir.display()
            ));
            Ok(ExitCode::from(signals::exit_status()))
        }
    }
}
