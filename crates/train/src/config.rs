//! The resolved [`TrainConfig`] that every run writes as `config.json`: typed blocks of
//! settings, each with its own bounds, and the method's own settings type
//! ([`MethodSettings`]), so that a setting that does not apply to the method cannot be written
//! down. How it is built from the task's and the method's defaults is in [`crate::resolve`].
//!
//! Every leaf field of the configuration is named after its flag (`sampler_starts` is
//! `--sampler-starts`), and no two leaves share a name. The flags of a command are therefore
//! applied by one rule, [`TrainConfig::overlay`]: each flag given sets the one leaf of its name.
//! A flag whose leaf the method does not have does not apply to it. The same rule reads the
//! flat `config.json` of earlier versions ([`crate::legacy`]) and lays the configuration out as
//! the log's flat `config` record ([`TrainConfig::leaves`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::bounds::{
    self, MAX_BUDGET, MAX_EVAL_EPISODES, MAX_HERD_WINDOW, MAX_LOG_MIB, MAX_THRESHOLD,
};
use crate::error::TrainError;
pub use crate::estimator::registry::{Method, MethodArgs, MethodSettings};
pub use crate::vocab::{Exploration, StdRule, UpdateRule};

/// A fully resolved, validated training configuration (written as `config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct TrainConfig {
    pub task: TaskSettings,
    pub run: RunSettings,
    pub eval: EvalSettings,
    pub method: MethodSettings,
}

/// The task and the controller trained on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSettings {
    /// Environment name (`reacher`, `pendulum`, `arm7`, `reach`).
    pub env: String,
    /// A user's MJCF variant of the environment, if any (an absolute path).
    pub model: Option<PathBuf>,
    /// Feature map of the controller (`raw-bias`, `jacobian-transpose`, `joint-servo`).
    pub features: String,
    /// Reacher: distance term on the state after the step (`post`, Gymnasium Reacher-v5) or
    /// before it (`pre`, v2/v4).
    pub reward_timing: sim::RewardTiming,
    /// Reach tasks: the site of the tool tip.
    pub tip_site: String,
    /// Reach tasks: the arm's joints, comma-separated, instead of the actuated joints on the
    /// tip's chain (None).
    #[serde(default)]
    pub arm_joints: Option<String>,
    /// Reach tasks: the keyframe episodes start from (None: `home` if the model has it).
    #[serde(default)]
    pub keyframe: Option<String>,
    /// Rewrite what MuJoCo 2.2 lacks (implicitfast, position kv) in memory, each rewrite
    /// printed and logged.
    #[serde(default)]
    pub compat: bool,
}

/// The run: its seed, budget, threads, batch starts and episode log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    pub seed: u64,
    /// Learning-rollout budget.
    pub budget: usize,
    /// Worker threads for rollouts (results do not depend on it).
    pub threads: usize,
    /// Every episode of a batch starts from the same start state (common random numbers:
    /// the returns of a batch then differ only through the exploration).
    pub shared_starts: bool,
    /// With `shared_starts`, each block of this many consecutive episodes shares a start of
    /// its own, and each block's returns are centred on their own mean before the estimate
    /// (0: the whole batch shares one start; absent in configs written before it existed).
    #[serde(default)]
    pub start_block: usize,
    /// The batch's start states are stratified: drawn 4 per slot, split into as many cells
    /// as slots by median cuts, one taken at random from each (absent in configs written
    /// before it existed: off).
    #[serde(default)]
    pub stratified_starts: bool,
    /// With `shared_starts`, each batch's start is chosen among draws from the start
    /// distribution to shrink most the quadrature variance of the start integral over the
    /// last this many batch starts (kernel herding; 0: drawn; absent in configs written
    /// before it existed: 0).
    #[serde(default)]
    pub herd_starts: usize,
    /// The herd's kernel length-scale, in units of the start distribution's spread
    /// √(Σ_j Var s_j).
    #[serde(default = "default_herd_lengthscale")]
    pub herd_lengthscale: f64,
    /// Log the steps of every K-th learning episode to MCAP (episode summaries always).
    pub log_every: usize,
    /// Soft cap on the MCAP log (MiB): past 1/2, 3/4, 7/8, ... of it, `log_every` doubles.
    pub log_max_mib: Option<u64>,
    /// Poses and joint states of a logged episode at every K-th step and at its last.
    #[serde(default = "default_log_step_every")]
    pub log_step_every: usize,
    /// Keep each step's observation in the log's `/rl/step` (joints and poses carry it).
    #[serde(default)]
    pub log_observations: bool,
    /// Leave the mesh geoms out of the log's scene (its primitives only).
    #[serde(default)]
    pub log_primitives_only: bool,
    /// Joint states of a logged episode at every K-th step and at its last. Written to the
    /// configuration only when it is not the default, so that a default run's configuration
    /// reads as before; a resumed log keeps the rate its `log_format` record names.
    #[serde(
        default = "default_log_joints_every",
        skip_serializing_if = "is_default_log_joints_every"
    )]
    pub log_joints_every: usize,
}

/// The herd's length-scale where a configuration does not name one.
pub const DEFAULT_HERD_LENGTHSCALE: f64 = 0.5;

fn default_herd_lengthscale() -> f64 {
    DEFAULT_HERD_LENGTHSCALE
}

fn default_log_step_every() -> usize {
    episode_log::DEFAULT_STEP_EVERY as usize
}

/// Run settings that the configuration leaves out at their default (so that a default run's
/// configuration, and the `config` record of its log, read as before the setting existed).
pub const LEFT_OUT_AT_DEFAULT: [&str; 1] = ["log_joints_every"];

fn default_log_joints_every() -> usize {
    episode_log::DEFAULT_JOINTS_EVERY as usize
}

fn is_default_log_joints_every(k: &usize) -> bool {
    *k == default_log_joints_every()
}

/// How and when the mean policy is evaluated, and the threshold it is judged against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSettings {
    /// Held-out evaluation episodes of the full set, on which the threshold is judged.
    pub eval_episodes: usize,
    /// Screen: an evaluation runs the first `screen_episodes` held-out starts, then doubles
    /// the count (40, 80, ...) up to the full set, and stops early at a stage whose mean +
    /// `screen_z` standard errors is below the threshold (never at the last evaluation).
    /// 0 (or ≥ `eval_episodes`): the full set every time.
    pub screen_episodes: usize,
    /// See `screen_episodes`.
    pub screen_z: f64,
    /// After an evaluation that went past the screen's first stage, the next this many
    /// learning rollouts are screened on the first stage only (0: no limit).
    pub screen_gap: usize,
    /// Evaluate after every this many updates.
    pub eval_every: usize,
    /// Threshold on the evaluation return.
    pub threshold: f64,
    /// Keep training after the threshold is reached (otherwise the run stops there).
    pub keep_going: bool,
}

impl TaskSettings {
    /// The names are checked where they are used (the task loads them); nothing to bound.
    pub fn validate(&self) -> Result<(), TrainError> {
        Ok(())
    }
}

impl RunSettings {
    /// The size of the blocks of shared starts (`--start-block` with `--shared-starts`; 0:
    /// no blocks, the batch's starts are one shared start or the episodes' own).
    pub fn start_block(&self) -> usize {
        if self.shared_starts {
            self.start_block
        } else {
            0
        }
    }

    /// The window of herded batch starts (`--herd-starts` with `--shared-starts`; 0: the
    /// batch's starts are drawn).
    pub fn herd_window(&self) -> usize {
        if self.shared_starts {
            self.herd_starts
        } else {
            0
        }
    }

    /// Both bounds of every count.
    pub fn validate(&self) -> Result<(), TrainError> {
        bounds::check_threads(self.threads)?;
        bounds::count("--budget", self.budget, 1, MAX_BUDGET)?;
        bounds::count("--log-every", self.log_every, 1, usize::MAX)?;
        bounds::count("--log-step-every", self.log_step_every, 1, usize::MAX)?;
        bounds::count("--log-joints-every", self.log_joints_every, 1, usize::MAX)?;
        if self.herd_starts != 0 {
            bounds::count("--herd-starts", self.herd_starts, 2, MAX_HERD_WINDOW)?;
        }
        if !(self.herd_lengthscale.is_finite() && self.herd_lengthscale > 0.0) {
            return Err(TrainError::invalid(
                "--herd-lengthscale",
                self.herd_lengthscale,
                "must be a finite number > 0",
            ));
        }
        if let Some(m) = self.log_max_mib {
            bounds::count("--log-max-mib", m as usize, 1, MAX_LOG_MIB as usize)?;
        }
        Ok(())
    }
}

impl EvalSettings {
    /// Both bounds of every number.
    pub fn validate(&self) -> Result<(), TrainError> {
        bounds::count("--eval-episodes", self.eval_episodes, 1, MAX_EVAL_EPISODES)?;
        bounds::count("--eval-every", self.eval_every, 1, usize::MAX)?;
        if !(self.screen_z.is_finite() && self.screen_z >= 0.0) {
            return Err(TrainError::invalid(
                "--screen-z",
                self.screen_z,
                "must be a finite number ≥ 0",
            ));
        }
        bounds::magnitude("--threshold", self.threshold, MAX_THRESHOLD)
    }
}

/// The flags of [`TaskSettings`] (`train` and `compare`).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Task")]
pub struct TaskArgs {
    /// Task: reacher, pendulum, arm7 (7-DoF arm in 3-D) or reach (your arm MJCF, with
    /// --model) [default: reacher].
    #[arg(long, value_name = "NAME")]
    pub env: Option<String>,
    /// A user's MJCF variant of the task.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Controller features: raw-bias, jacobian-transpose or joint-servo [default: reacher
    /// and arms joint-servo, pendulum raw-bias].
    #[arg(long, value_name = "MAP")]
    pub features: Option<String>,
    /// Reacher reward: distance after the physics step (post, Gymnasium Reacher-v5) or before
    /// it (pre, the v2/v4 convention of published SAC/TD3 curves) [default: post].
    #[arg(long, value_name = "pre|post")]
    pub reward_timing: Option<sim::RewardTiming>,
    /// Reach tasks (arm7, reach): the MJCF site at the tool tip [default: fingertip].
    #[arg(long, value_name = "NAME")]
    pub tip_site: Option<String>,
    /// Reach tasks: the arm's joints, comma-separated, instead of the actuated joints on the
    /// chain from the base to the tip site; the other actuators are held [default: the tip
    /// chain].
    #[arg(long, value_name = "A,B,C")]
    pub arm_joints: Option<String>,
    /// Reach tasks: the keyframe episodes start from, plus the task's noise [default: home if
    /// the model has it, else qpos0].
    #[arg(long, value_name = "NAME")]
    pub keyframe: Option<String>,
    /// A model written for current MuJoCo: rewrite in memory exactly what MuJoCo 2.2 lacks
    /// (integrator implicitfast → implicit, position kv → general with biasprm="0 -kp -kv"),
    /// printing each rewrite and listing it in the log.
    #[arg(long)]
    pub compat: bool,
}

/// The training flags of [`RunSettings`] (`train` and `compare`).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Run")]
pub struct RunArgs {
    /// Learning-rollout budget [default: per task, pendulum 200, reacher and arms 2000].
    #[arg(long, value_name = "ROLLOUTS")]
    pub budget: Option<usize>,
    /// All episodes of a batch start from the same start state (common random numbers);
    /// =false gives every episode its own [default: per task, method and bar: on for
    /// off-bpg, bpg, mc and cma-es on arm7 and on a user's arm (reach) and for the reacher
    /// above −5, else off].
    #[arg(long, value_name = "BOOL", num_args = 0..=1, require_equals = true,
          default_missing_value = "true")]
    pub shared_starts: Option<bool>,
    /// With --shared-starts: each block of K consecutive episodes shares a start of its own,
    /// and every block's returns are centred on the block's mean, so that an update averages
    /// over several starts while each comparison stays within one (with --stop-error, K =
    /// --samples makes every growth step a block) [default: the whole batch, one start].
    #[arg(long, value_name = "K")]
    pub start_block: Option<usize>,
    /// Stratify the batch's start states over the start distribution: 4 draws per episode,
    /// split into one cell per episode by median cuts, one draw taken at random from each
    /// (each draw is still a draw from the distribution on average; not with --shared-starts).
    #[arg(long)]
    pub stratified_starts: bool,
    /// With --shared-starts: choose each batch's start among 32 draws from the task, the one
    /// that shrinks most the Bayesian-quadrature variance of the integral over the start
    /// distribution given the last W-1 batch starts (kernel herding: consecutive batches cover
    /// the starts evenly; the choice needs no returns) [default: off, drawn].
    #[arg(long, value_name = "W")]
    pub herd_starts: Option<usize>,
    /// --herd-starts: the kernel's length-scale in units of the start distribution's spread
    /// [default: 0.5].
    #[arg(long, value_name = "L")]
    pub herd_lengthscale: Option<f64>,
}

/// The log flags of [`RunSettings`] (`train` only: `compare` writes no episode log).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Output")]
pub struct LogArgs {
    /// Log the steps and body poses of every K-th episode (summaries of all episodes)
    /// [default: 10].
    #[arg(long, value_name = "K")]
    pub log_every: Option<usize>,
    /// Keep the episode log near N MiB: past 1/2, 3/4, 7/8, ... of N the steps of half as
    /// many episodes are logged (K doubles), with a notice on /log; every episode's summary
    /// is kept [default: no cap].
    #[arg(long, value_name = "N")]
    pub log_max_mib: Option<u64>,
    /// Within a logged episode, log body poses and joint states at every K-th step and at
    /// the last (actions and rewards of every step are kept) [default: 1].
    #[arg(long, value_name = "K")]
    pub log_step_every: Option<usize>,
    /// Keep every step's observation in the log (joint states and poses carry the state).
    #[arg(long)]
    pub log_observations: bool,
    /// Leave the model's mesh geoms out of the log's scene: its primitives only (the scene,
    /// meshes included, is written once per log).
    #[arg(long)]
    pub log_primitives_only: bool,
    /// Within a logged episode, log joint states at every K-th step and at the last (they are
    /// plotted, not drawn, and the largest topic) [default: 2].
    #[arg(long, value_name = "K")]
    pub log_joints_every: Option<usize>,
}

/// The flags of [`EvalSettings`] (`train` and `compare`).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Evaluation")]
pub struct EvalArgs {
    /// Held-out start states of the full evaluation set, on which the threshold is judged
    /// [default: pendulum 5, reacher 800, arms 50].
    #[arg(long, value_name = "N")]
    pub eval_episodes: Option<usize>,
    /// Screen: each evaluation runs this many held-out starts first, then doubles them up to
    /// the full set, stopping at a stage whose mean + Z stderr is below the threshold; the
    /// threshold is judged on the full set only (0: the full set every time) [default:
    /// pendulum 0, reacher 20, arms 10].
    #[arg(long, value_name = "N")]
    pub screen_episodes: Option<usize>,
    /// Z of --screen-episodes [default: 3].
    #[arg(long, value_name = "Z")]
    pub screen_z: Option<f64>,
    /// After an evaluation past the first screen stage, screen only on the first stage for
    /// the next N learning rollouts (bounds the cost near the threshold; 0: no limit)
    /// [default: 0].
    #[arg(long, value_name = "N")]
    pub screen_gap: Option<usize>,
    /// Evaluate the mean policy after every N updates [default: 1].
    #[arg(long, value_name = "N")]
    pub eval_every: Option<usize>,
    /// Evaluation-return threshold [default: pendulum 950, reacher -6.0, arm7 -33.3].
    #[arg(long, value_name = "RETURN", allow_hyphen_values = true)]
    pub threshold: Option<f64>,
    /// Keep training after the threshold is reached (default: stop there).
    #[arg(long)]
    pub keep_going: bool,
}

/// Every flag that configures training, shared by `train` and `compare` (one group per
/// settings type).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
pub struct TrainingArgs {
    #[command(flatten)]
    pub task: TaskArgs,
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub eval: EvalArgs,
    #[command(flatten)]
    pub method: MethodArgs,
}

impl TrainingArgs {
    /// The ids of every training flag (to group them, e.g. as the flags `--resume` excludes).
    pub fn ids() -> Vec<clap::Id> {
        let cmd = <TrainingArgs as clap::Args>::augment_args(clap::Command::new("training"));
        cmd.get_arguments().map(|a| a.get_id().clone()).collect()
    }

    /// The flags given, by the name of the leaf each sets. `--model` is made absolute here:
    /// a resumed run, started from any folder, must load the same file.
    pub fn given(&self) -> Result<Map<String, Value>, TrainError> {
        let mut flags = given(self);
        // The switches that can be turned off again ([`crate::tasks::FineBar`], a task's
        // feature normaliser): an explicit false is a flag given too.
        for (key, value) in [
            ("shared_starts", self.run.shared_starts),
            ("random_radii", self.method.off_bpg.random_radii),
            ("normalise_features", self.method.batch.normalise_features),
        ] {
            if value == Some(false) {
                flags.insert(key.into(), Value::Bool(false));
            }
        }
        if let Some(m) = &self.task.model {
            flags.insert(
                "model".into(),
                Value::String(absolute_model(m)?.to_string_lossy().into_owned()),
            );
        }
        Ok(flags)
    }
}

/// The flags given in `args` (any serialisable flag group), by the name of the leaf each sets:
/// every leaf that is neither null (an option not given) nor false (a switch not given).
pub fn given(args: &impl Serialize) -> Map<String, Value> {
    let v = serde_json::to_value(args).unwrap_or(Value::Null);
    let mut out = Map::new();
    collect_leaves(&v, &mut out);
    out.retain(|_, v| !(v.is_null() || *v == Value::Bool(false)));
    out
}

/// `--model` as an absolute path.
fn absolute_model(p: &Path) -> Result<PathBuf, TrainError> {
    std::fs::canonicalize(p).map_err(|e| TrainError::invalid("--model", p.display(), e))
}

/// Every non-object value in `v`, by its key (objects are walked into).
fn collect_leaves(v: &Value, out: &mut Map<String, Value>) {
    if let Value::Object(map) = v {
        for (k, v) in map {
            match v {
                Value::Object(_) => collect_leaves(v, out),
                _ => {
                    out.insert(k.clone(), v.clone());
                }
            }
        }
    }
}

/// Set the leaf `key` of `v` to `value`; false if `v` has no such leaf.
fn set_leaf(v: &mut Value, key: &str, value: &Value) -> bool {
    let Value::Object(map) = v else {
        return false;
    };
    if let Some(slot) = map.get_mut(key) {
        if !slot.is_object() {
            *slot = value.clone();
            return true;
        }
    }
    map.values_mut().any(|child| set_leaf(child, key, value))
}

/// The flag of a leaf.
pub fn flag_of(key: &str) -> String {
    format!("--{}", key.replace('_', "-"))
}

impl TrainConfig {
    /// Which method.
    pub fn method(&self) -> Method {
        self.method.method()
    }

    /// Where the exploration noise enters.
    pub fn exploration(&self) -> Exploration {
        self.method.exploration()
    }

    /// Rollouts one update uses.
    pub fn batch(&self) -> usize {
        self.method.batch()
    }

    /// The same run as `other`: equal in everything but the thread count, which is the
    /// running process's choice (results do not depend on it).
    pub fn same_run(&self, other: &TrainConfig) -> bool {
        let mut a = self.clone();
        a.run.threads = other.run.threads;
        a == *other
    }

    /// Every leaf of the configuration by name (the flat form of the log's `config` record).
    pub fn leaves(&self) -> BTreeMap<String, Value> {
        let mut out = Map::new();
        collect_leaves(&serde_json::to_value(self).unwrap_or(Value::Null), &mut out);
        out.into_iter().collect()
    }

    /// Set the one leaf `key` (a flag's name in snake case) to `value`; an error if the
    /// configuration has no such leaf.
    pub fn set(&mut self, key: &str, value: impl Serialize) -> Result<(), TrainError> {
        let mut map = Map::new();
        let value =
            serde_json::to_value(value).map_err(|e| TrainError::invalid("config", key, e))?;
        map.insert(key.to_string(), value);
        self.overlay(&map, true).map(|_| ())
    }

    /// Set the leaf `key` if the configuration has it (a setting of some methods only, set
    /// for whichever method this is); returns whether it did.
    pub fn set_if_applies(&mut self, key: &str, value: impl Serialize) -> bool {
        let mut map = Map::new();
        match serde_json::to_value(value) {
            Ok(v) => map.insert(key.to_string(), v),
            Err(_) => return false,
        };
        self.overlay(&map, false).is_ok_and(|set| !set.is_empty())
    }

    /// Set every leaf named in `values`. With `strict`, a name this configuration has no leaf
    /// of is an error naming its flag ("does not apply to method ..."); otherwise it is
    /// skipped. Returns the names that were set.
    pub fn overlay(
        &mut self,
        values: &Map<String, Value>,
        strict: bool,
    ) -> Result<Vec<String>, TrainError> {
        let mut v =
            serde_json::to_value(&*self).map_err(|e| TrainError::invalid("config", "", e))?;
        let mut set = Vec::new();
        for (k, value) in values {
            // Left out of the configuration at its default, so not a leaf to find.
            if LEFT_OUT_AT_DEFAULT.contains(&k.as_str()) {
                if let Some(obj) = v.get_mut("run").and_then(Value::as_object_mut) {
                    obj.insert(k.clone(), value.clone());
                    set.push(k.clone());
                    continue;
                }
            }
            if set_leaf(&mut v, k, value) {
                set.push(k.clone());
            } else if strict {
                return Err(TrainError::NotApplicable {
                    flag: flag_of(k),
                    method: self.method().name(),
                });
            }
        }
        *self = serde_json::from_value(v).map_err(|e| TrainError::invalid("config", "", e))?;
        Ok(set)
    }
}

/// The current form of `config.json` (the derive of [`TrainConfig`] reads through it, after
/// [`crate::legacy`] has turned an earlier flat form into this one).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Current {
    task: TaskSettings,
    run: RunSettings,
    eval: EvalSettings,
    method: MethodSettings,
}

impl TryFrom<Value> for TrainConfig {
    type Error = String;
    fn try_from(v: Value) -> Result<Self, String> {
        let v = crate::legacy::upgrade(v)?;
        let c: Current = serde_json::from_value(v).map_err(|e| e.to_string())?;
        Ok(TrainConfig {
            task: c.task,
            run: c.run,
            eval: c.eval,
            method: c.method,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks;

    #[test]
    fn names_round_trip_and_unknown_names_are_listed() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
        }
        let err = "sgd".parse::<Method>().unwrap_err().to_string();
        assert!(err.contains("sgd") && err.contains("off-bpg"), "{err}");
    }

    #[test]
    fn leaves_are_unique_and_named_after_their_flags() {
        for env in tasks::TASKS.iter().map(|t| t.name) {
            for m in Method::ALL {
                let c = TrainConfig::defaults(env, m).unwrap();
                let v = serde_json::to_value(&c).unwrap();
                let mut names = Vec::new();
                fn walk(v: &Value, names: &mut Vec<String>) {
                    if let Value::Object(map) = v {
                        for (k, v) in map {
                            match v {
                                Value::Object(_) => walk(v, names),
                                _ => names.push(k.clone()),
                            }
                        }
                    }
                }
                walk(&v, &mut names);
                let n = names.len();
                names.sort();
                names.dedup();
                assert_eq!(names.len(), n, "{env} {m}: a leaf name repeats");
            }
        }
    }

    #[test]
    fn every_flag_sets_a_leaf_of_some_method() {
        // The leaves of all methods together.
        let mut all = BTreeMap::new();
        for m in Method::ALL {
            all.extend(TrainConfig::defaults("reacher", m).unwrap().leaves());
        }
        let args = <TrainingArgs as clap::Args>::augment_args(clap::Command::new("t"));
        let args = <LogArgs as clap::Args>::augment_args(args);
        for a in args.get_arguments() {
            let id = a.get_id().as_str();
            assert!(
                all.contains_key(id) || LEFT_OUT_AT_DEFAULT.contains(&id),
                "flag --{id} has no leaf"
            );
        }
    }

    #[test]
    fn overlay_sets_leaves_and_refuses_what_does_not_apply() {
        let mut c = TrainConfig::defaults("pendulum", Method::Bpg).unwrap();
        let mut v = Map::new();
        v.insert("kl".into(), Value::from(0.25));
        v.insert("bq_model".into(), Value::from(2));
        v.insert("budget".into(), Value::from(60));
        c.overlay(&v, true).unwrap();
        assert_eq!(c.method.update().unwrap().kl, 0.25);
        assert_eq!(c.run.budget, 60);
        v.insert("sampler_starts".into(), Value::from(3));
        let err = c.overlay(&v, true).unwrap_err().to_string();
        assert!(
            err.contains("--sampler-starts") && err.contains("bpg"),
            "{err}"
        );
        // Not strict: skipped, the rest set.
        let set = c.overlay(&v, false).unwrap();
        assert!(!set.contains(&"sampler_starts".to_string()));
    }

    #[test]
    fn defaults_validate_and_bad_values_name_their_flag() {
        for env in tasks::TASKS.iter().map(|t| t.name) {
            for m in Method::ALL {
                TrainConfig::defaults(env, m).unwrap().validate().unwrap();
            }
        }
        let bad = |m: Method, key: &str, v: Value| {
            let mut c = TrainConfig::defaults("pendulum", m).unwrap();
            let mut map = Map::new();
            map.insert(key.into(), v);
            c.overlay(&map, true).unwrap();
            c.validate().unwrap_err().to_string()
        };
        assert!(bad(Method::OffBpg, "samples", Value::from(0)).contains("--samples"));
        assert!(bad(Method::Bpg, "kl", Value::from(1e300)).contains("--kl"));
        assert!(bad(Method::Mc, "threads", Value::from(100_000)).contains("--threads"));
        assert!(bad(Method::Ars, "ars_top", Value::from(100)).contains("--ars-top"));
        assert!(bad(Method::OffBpgSe, "exploration", Value::from("action")).contains("action"));
        assert!(
            bad(Method::Mc, "log_max_mib", Value::from(MAX_LOG_MIB + 1)).contains("--log-max-mib")
        );
        assert!(TrainConfig::defaults("cartpole", Method::Mc).is_err());
    }

    #[test]
    fn config_json_round_trips_bit_exactly() {
        for m in Method::ALL {
            let mut c = TrainConfig::defaults("reacher", m).unwrap();
            c.eval.threshold = 0.1 + 0.2; // not representable in short decimal
            let s = serde_json::to_string(&c).unwrap();
            let back: TrainConfig = serde_json::from_str(&s).unwrap();
            assert_eq!(back.eval.threshold.to_bits(), c.eval.threshold.to_bits());
            assert_eq!(back, c);
            // An unknown field is refused, whichever block it is in.
            let bad = s.replacen("\"budget\"", "\"budgett\"", 1);
            assert!(serde_json::from_str::<TrainConfig>(&bad).is_err());
        }
    }

    #[test]
    fn policy_class_is_recorded_and_needs_parameter_exploration() {
        let mut c = TrainConfig::defaults("reacher", Method::OffBpg).unwrap();
        c.set("policy", "gain-schedule:3").unwrap();
        c.validate().unwrap();
        let s = serde_json::to_string(&c).unwrap();
        assert!(s.contains("\"policy\":\"gain-schedule:3\""), "{s}");
        assert_eq!(serde_json::from_str::<TrainConfig>(&s).unwrap(), c);
        c.set("exploration", "action").unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("--policy") && e.contains("gain-schedule:3"),
            "{e}"
        );
        // ARS folds its normaliser into linear weights: it has no class to choose.
        let mut a = TrainConfig::defaults("reacher", Method::Ars).unwrap();
        let e = a.set("policy", "tanh-servo").unwrap_err().to_string();
        assert!(e.contains("--policy") && e.contains("ars"), "{e}");
    }
}
