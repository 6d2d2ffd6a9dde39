//! `offbpg evaluate`: the mean return of one fixed controller over many start states, with its
//! standard error, e.g. to check a task against another implementation of it or to measure how
//! far a run's held-out set is from the task's mean.

use std::path::PathBuf;
use std::process::ExitCode;

use experiments::evaluate::{self, Controller, EvaluateRequest, Starts};

use crate::ui::Ui;

/// Evaluate a fixed controller (no exploration) on many start states.
///
/// The controller is either given as weights over the task's feature map (`--weights`) or taken
/// from a finished or interrupted run folder (`--run`: its mean policy, on its task, features
/// and reward timing). Prints mean, std, standard error, the number of diverged and terminated
/// episodes; `--json` prints them as one JSON object. Results do not depend on --threads.
#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    /// Task: reacher or pendulum [default: the run's task with --run, else reacher].
    #[arg(long, help_heading = "Controller")]
    pub env: Option<String>,
    /// Controller rows over the task's features, rows separated by ';', values by ','
    /// (reacher joint servo: "kp0,0,kd0,0,b0;0,kp1,0,kd1,b1").
    #[arg(
        long,
        allow_hyphen_values = true,
        conflicts_with = "run",
        help_heading = "Controller"
    )]
    pub weights: Option<String>,
    /// A run folder (offbpg train --out): evaluate its final mean policy.
    #[arg(long, value_name = "DIR", help_heading = "Controller")]
    pub run: Option<PathBuf>,
    /// Feature map of --weights: raw-bias, jacobian-transpose or joint-servo [default: the
    /// task's, reacher joint-servo, pendulum raw-bias].
    #[arg(long, conflicts_with = "run", help_heading = "Controller")]
    pub features: Option<String>,
    /// Reacher reward: distance after the physics step (post, Reacher-v5) or before it (pre,
    /// v2/v4).
    #[arg(
        long,
        value_name = "pre|post",
        conflicts_with = "run",
        help_heading = "Controller"
    )]
    pub reward_timing: Option<String>,
    /// Your own MJCF variant of the task.
    #[arg(
        long,
        value_name = "PATH",
        conflicts_with = "run",
        help_heading = "Controller"
    )]
    pub model: Option<PathBuf>,
    /// Number of start states.
    #[arg(long, default_value_t = 1000, help_heading = "Start states")]
    pub episodes: usize,
    /// First start: reset seed (plain starts) or position in the held-out evaluation stream.
    #[arg(long, default_value_t = 0, help_heading = "Start states")]
    pub first_start: u64,
    /// Use the training loop's held-out evaluation starts instead of reset seeds
    /// first-start.. (to measure the bias of a run's evaluation set).
    #[arg(long, help_heading = "Start states")]
    pub held_out: bool,
    /// Worker threads [default: all cores].
    #[arg(long, help_heading = "Output")]
    pub threads: Option<usize>,
    /// Print one JSON object (keys: env, episodes, first_start, starts, mean, std, stderr, min,
    /// max, diverged, terminated, mean_length) instead of text.
    #[arg(long, help_heading = "Output")]
    pub json: bool,
    /// A user's arm (the reach task of --run, or --model): print the returns of doing nothing
    /// and of the model-based reference controller, and the threshold derived from them,
    /// instead of evaluating a controller.
    #[arg(long, conflicts_with = "weights", help_heading = "Controller")]
    pub reference: bool,
    /// With --reference and --model: the MJCF site at the tool tip [default: fingertip].
    #[arg(
        long,
        value_name = "NAME",
        requires = "reference",
        help_heading = "Controller"
    )]
    pub tip_site: Option<String>,
}

use train::task::Task as _;

/// `--reference`: the reference scores of the run's task, or of the reach task on `--model`.
fn reference(args: &EvaluateArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let settings = match (&args.run, &args.model) {
        (Some(dir), _) => {
            let path = dir.join("config.json");
            let text = std::fs::read_to_string(&path)
                .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
            let c: train::TrainConfig = serde_json::from_str(&text).map_err(|e| {
                anyhow::anyhow!("{} is not a run configuration: {e}", path.display())
            })?;
            c.task
        }
        (None, Some(model)) => {
            let env = args.env.as_deref().unwrap_or("reach");
            let mut c = train::TrainConfig::defaults(env, train::Method::OffBpg)?;
            c.task.model = Some(model.clone());
            if let Some(t) = &args.tip_site {
                c.task.tip_site = t.clone();
            }
            c.task
        }
        (None, None) => {
            anyhow::bail!("--reference needs the run (--run DIR) or your arm's MJCF (--model FILE)")
        }
    };
    let task = train::sim_task::SimTask::from_settings(&settings)?;
    let Some(s) = task.reference_scores()? else {
        anyhow::bail!(
            "--reference applies to a user's arm (--env reach); {} has its threshold built in",
            settings.env
        );
    };
    ui.result(&if args.json {
        serde_json::to_string(&s)?
    } else {
        format!(
            "{}: doing nothing {:.3}, reference controller {:.3} (mean over starts 0..{}); threshold {:.3} ({} of the way); targets: {} of {} draws rejected",
            task.model_label(),
            s.zero_return,
            s.reference_return,
            s.starts,
            s.threshold,
            sim::arm::GAP_FRACTION,
            s.rejected_draws,
            s.target_draws
        )
    });
    Ok(ExitCode::SUCCESS)
}

pub fn run(args: EvaluateArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    if args.reference {
        return reference(&args, ui);
    }
    let controller = match (args.run, args.weights) {
        (Some(dir), None) => Some(Controller::Run(dir)),
        (None, Some(rows)) => Some(Controller::Weights {
            rows,
            features: args.features,
            reward_timing: args.reward_timing,
            model: args.model,
        }),
        _ => None,
    };
    let request = EvaluateRequest {
        env: args.env,
        controller,
        starts: if args.held_out {
            Starts::HeldOut
        } else {
            Starts::Plain
        },
        first_start: args.first_start,
        episodes: args.episodes,
        threads: args.threads.unwrap_or_else(train::run::default_threads),
    };
    let result = evaluate::run(&request, &ui.progress("evaluate"))?;
    ui.result(&if args.json {
        result.json()
    } else {
        result.to_string()
    });
    Ok(ExitCode::SUCCESS)
}
