//! `offbpg train`: train a linear policy on a MuJoCo task with one gradient estimator, log
//! every episode to MCAP and write the run's results.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use train::{Method, TrainConfig};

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
    /// Task: reacher, pendulum, arm7 (7-DoF arm in 3-D) or reach (your arm MJCF, with --model).
    #[arg(help_heading = heading::TASK)]
    #[arg(long, default_value = "reacher")]
    pub env: String,
    /// Gradient estimator: off-bpg (active BQ), bpg (passive BQ), mc (PGPE/REINFORCE), ars,
    /// off-bpg-se (active BQ with an SE kernel over the controller parameters).
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value = "off-bpg")]
    pub method: String,
    /// Where exploration noise enters: parameter (w ~ N(m, s²) per episode) or action.
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value = "parameter")]
    pub exploration: String,
    /// Controller features: raw-bias, jacobian-transpose or joint-servo (reacher only)
    /// [default: reacher joint-servo, pendulum raw-bias].
    #[arg(help_heading = heading::TASK)]
    #[arg(long)]
    pub features: Option<String>,
    /// Controller class on the features: linear (a = W φ), tanh-servo (b·tanh(W φ / b)),
    /// gain-schedule:K (servo gains scheduled by K RBFs in time, ProMP-style), mlp:H (servo plus
    /// a tanh layer of H units); all but linear need parameter exploration [default: per task].
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, value_name = "CLASS")]
    pub policy: Option<String>,
    /// Reacher reward: distance after the physics step (post, Gymnasium Reacher-v5) or before
    /// it (pre, the v2/v4 convention of published SAC/TD3 curves).
    #[arg(help_heading = heading::TASK)]
    #[arg(long, default_value = "post", value_name = "pre|post")]
    pub reward_timing: String,
    /// Reach tasks (arm7, reach): the MJCF site at the tool tip.
    #[arg(help_heading = heading::TASK)]
    #[arg(long, default_value = sim::tasks::DEFAULT_TIP_SITE, value_name = "NAME")]
    pub tip_site: String,
    /// Rollouts per policy update, M [default: 5].
    #[arg(help_heading = heading::METHOD)]
    #[arg(long)]
    pub samples: Option<usize>,
    /// Learning-rollout budget [default: per task, pendulum 200, reacher 2000].
    #[arg(help_heading = heading::METHOD)]
    #[arg(long)]
    pub budget: Option<usize>,
    /// Run seed: every random draw derives from it.
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Rollout threads (results do not depend on it) [default: all cores].
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output folder [default: logs/<env>-<method>-<seed>/].
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A user's MJCF variant of the task.
    #[arg(help_heading = heading::TASK)]
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Continue the interrupted run in DIR (its config.json and checkpoint.json); only
    /// --threads may be given with it. The episode log continues in DIR/episodes.mcap, which
    /// ends byte-identical to the log of the run never interrupted; curve, summary and
    /// checkpoint are rewritten.
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long, value_name = "DIR", conflicts_with_all = [
        "env", "method", "exploration", "features", "policy", "samples", "budget", "seed", "out", "model", "force",
        "log_every", "log_max_mib", "update", "kl", "step_size", "init_std", "min_std", "fixed_std", "shared_starts", "eval_episodes",
        "screen_episodes", "screen_z", "screen_gap",
        "eval_every", "threshold", "keep_going", "bq_model", "bq_noise", "trust_region",
        "sampler_starts", "sampler_steps", "sampler_tolerance", "sampler_memory", "shared_lengthscale", "ars_directions", "ars_top", "ars_step", "ars_noise",
        "reuse", "reward_timing", "tip_site",
    ])]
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
    /// Log the steps and body poses of every K-th episode (summaries of all episodes).
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long, default_value_t = 10, value_name = "K")]
    pub log_every: usize,
    /// Keep the episode log near N MiB: past 1/2, 3/4, 7/8, ... of N the steps of half as
    /// many episodes are logged (K doubles), with a notice on /log; every episode's summary
    /// is kept [default: no cap].
    #[arg(help_heading = heading::OUTPUT)]
    #[arg(long, value_name = "N")]
    pub log_max_mib: Option<u64>,
    /// Policy update: natural (fixed-KL natural-gradient step), natural-bq (KL sized by the
    /// BQ posterior: δ q/(q + e), e the expected squared error of g) or plain (θ += α g).
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long, default_value = "natural")]
    pub update: String,
    /// KL bound δ of the natural step [default: per task].
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long)]
    pub kl: Option<f64>,
    /// Step size α of the plain step [default: per task].
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long)]
    pub step_size: Option<f64>,
    /// Initial exploration std (s or σ) [default: per task].
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long)]
    pub init_std: Option<f64>,
    /// Floor of every exploration std.
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long, default_value_t = 1e-3)]
    pub min_std: f64,
    /// Keep the exploration std fixed (only the mean is learned).
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long)]
    pub fixed_std: bool,
    /// How the std is learned: score (from the estimate's std components, with the mean) or
    /// path (the whole step to the mean, the std by the mean steps' path length, as CMA-ES's
    /// step-size control) [default: per task and method].
    #[arg(help_heading = heading::UPDATE)]
    #[arg(long, value_name = "score|path")]
    pub std_rule: Option<String>,
    /// Off-BPG: keep the signs of each active pick and draw its magnitudes |ε_j| from |N(0, 1)|
    /// (the corners of a 1σ trust region carry no information about the stds).
    #[arg(help_heading = heading::SAMPLER)]
    #[arg(long)]
    pub random_radii: bool,
    /// All episodes of a batch start from the same start state (common random numbers).
    #[arg(help_heading = heading::METHOD)]
    #[arg(long)]
    pub shared_starts: bool,
    /// Held-out start states of the full evaluation set, on which the threshold is judged
    /// [default: pendulum 5, reacher 800].
    #[arg(help_heading = heading::TASK)]
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Screen: each evaluation runs this many held-out starts first, then doubles them up to
    /// the full set, stopping at a stage whose mean + Z stderr is below the threshold; the
    /// threshold is judged on the full set only (0: the full set every time) [default:
    /// pendulum 0, reacher 20].
    #[arg(help_heading = heading::TASK)]
    #[arg(long, value_name = "N")]
    pub screen_episodes: Option<usize>,
    /// Z of --screen-episodes.
    #[arg(help_heading = heading::TASK)]
    #[arg(long, value_name = "Z")]
    pub screen_z: Option<f64>,
    /// After an evaluation past the first screen stage, screen only on the first stage for
    /// the next N learning rollouts (bounds the cost near the threshold; 0: no limit).
    #[arg(help_heading = heading::TASK)]
    #[arg(long, value_name = "N")]
    pub screen_gap: Option<usize>,
    /// Evaluate the mean policy after every N updates.
    #[arg(help_heading = heading::TASK)]
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub eval_every: usize,
    /// Evaluation-return threshold [default: pendulum 950, reacher -6.0].
    #[arg(help_heading = heading::TASK)]
    #[arg(long, allow_hyphen_values = true)]
    pub threshold: Option<f64>,
    /// Keep training after the threshold is reached (default: stop there).
    #[arg(help_heading = heading::TASK)]
    #[arg(long)]
    pub keep_going: bool,
    /// BPG model: 1 (quadratic Fisher kernel) or 2 (linear Fisher kernel + constant).
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, default_value_t = 1)]
    pub bq_model: u8,
    /// GP noise variance relative to the kernel's prior scale.
    #[arg(help_heading = heading::METHOD)]
    #[arg(long)]
    pub bq_noise: Option<f64>,
    /// Active sampler trust region: |ε_j| ≤ r standard deviations [default: pendulum 2, reacher 1].
    #[arg(help_heading = heading::SAMPLER)]
    #[arg(long)]
    pub trust_region: Option<f64>,
    /// Active sampler: random starts per pick.
    #[arg(help_heading = heading::SAMPLER)]
    #[arg(long)]
    pub sampler_starts: Option<usize>,
    /// Active sampler: maximum descent steps per start.
    #[arg(help_heading = heading::SAMPLER)]
    #[arg(long)]
    pub sampler_steps: Option<usize>,
    /// Active sampler: stop a start once a step gains less than this fraction of the variance
    /// reduction reached [default: 0, every start runs to its step limit; 1e-3 with
    /// --sampler-starts 2 makes a pick at d = 100 cost about one reacher rollout].
    #[arg(help_heading = heading::SAMPLER)]
    #[arg(long, value_name = "TOL")]
    pub sampler_tolerance: Option<f64>,
    /// Active sampler: L-BFGS memory of each start's descent [default: 0, normalised steepest
    /// descent].
    #[arg(help_heading = heading::SAMPLER)]
    #[arg(long, value_name = "PAIRS")]
    pub sampler_memory: Option<usize>,
    /// off-bpg-se: fit one SE length-scale shared by every weight instead of one per weight
    /// (ARD); at d ≈ 100 the fit then costs two one-dimensional searches instead of d + 1.
    #[arg(help_heading = heading::METHOD)]
    #[arg(long)]
    pub shared_lengthscale: bool,
    /// ARS: directions per update (2 rollouts each) [default: per task].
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
    /// ARS: perturbation scale ν [default: per task].
    #[arg(help_heading = heading::ARS)]
    #[arg(long)]
    pub ars_noise: Option<f64>,
    /// Keep the N most useful past rollouts in the BQ design (off-bpg, bpg, off-bpg-se with
    /// parameter exploration) [default: off-bpg-se 100, others 0].
    #[arg(help_heading = heading::METHOD)]
    #[arg(long, value_name = "N")]
    pub reuse: Option<usize>,
}

impl TrainArgs {
    /// The resolved configuration (defaults of the task, then the flags), validated.
    pub fn config(&self) -> anyhow::Result<TrainConfig> {
        let method: Method = self.method.parse()?;
        let mut c = TrainConfig::defaults(&self.env, method)?;
        c.model = self.model.as_deref().map(absolute_model).transpose()?;
        if let Some(f) = &self.features {
            c.features = f.clone();
        }
        if let Some(p) = &self.policy {
            c.policy = p.parse().context("invalid value for --policy")?;
        }
        c.reward_timing = self
            .reward_timing
            .parse()
            .context("invalid value for --reward-timing")?;
        c.tip_site = self.tip_site.clone();
        c.exploration = self
            .exploration
            .parse()
            .context("invalid value for --exploration")?;
        c.seed = self.seed;
        c.update = self.update.parse()?;
        if let Some(v) = self.samples {
            c.samples = v;
        }
        if let Some(v) = self.budget {
            c.budget = v;
        }
        c.threads = self.threads.unwrap_or_else(default_threads);
        if let Some(v) = self.kl {
            c.kl = v;
        }
        if let Some(v) = self.step_size {
            c.step_size = v;
        }
        if let Some(v) = self.init_std {
            c.init_std = v;
        }
        c.min_std = self.min_std;
        c.adapt_std = !self.fixed_std;
        if let Some(r) = &self.std_rule {
            c.std_rule = r.parse()?;
        }
        if self.random_radii {
            c.random_radii = true;
        }
        c.shared_starts = self.shared_starts;
        if let Some(v) = self.eval_episodes {
            c.eval_episodes = v;
        }
        if let Some(v) = self.screen_episodes {
            c.screen_episodes = v;
        }
        if let Some(v) = self.screen_z {
            c.screen_z = v;
        }
        if let Some(v) = self.screen_gap {
            c.screen_gap = v;
        }
        c.eval_every = self.eval_every;
        if let Some(v) = self.threshold {
            c.threshold = v;
        }
        c.stop_at_threshold = !self.keep_going;
        c.bq_model = self.bq_model;
        if let Some(v) = self.bq_noise {
            c.bq_noise = v;
        }
        if let Some(v) = self.trust_region {
            c.trust_region = v;
        }
        if let Some(v) = self.sampler_starts {
            c.sampler_starts = v;
        }
        if let Some(v) = self.sampler_steps {
            c.sampler_steps = v;
        }
        if let Some(v) = self.sampler_tolerance {
            c.sampler_tolerance = v;
        }
        if let Some(v) = self.sampler_memory {
            c.sampler_memory = v;
        }
        if self.shared_lengthscale {
            c.shared_lengthscale = true;
        }
        if let Some(v) = self.ars_directions {
            c.ars_directions = v;
        }
        if let Some(v) = self.ars_top {
            c.ars_top = v;
        }
        if let Some(v) = self.ars_step {
            c.ars_step = v;
        }
        if let Some(v) = self.ars_noise {
            c.ars_noise = v;
        }
        c.log_every = self.log_every;
        c.log_max_mib = self.log_max_mib;
        if let Some(v) = self.reuse {
            c.reuse = v;
        }
        c.validate()?;
        Ok(c)
    }
}

/// All cores (results do not depend on it).
pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

pub fn run(args: TrainArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    super::train_run::run(args, ui)
}

/// `--model` as an absolute path, resolved now: a resumed run, started from any folder, must
/// load the same file.
fn absolute_model(p: &Path) -> anyhow::Result<PathBuf> {
    std::fs::canonicalize(p)
        .with_context(|| format!("invalid value for --model: cannot open {}", p.display()))
}
