//! `evaluate`: the return of one fixed controller (no exploration) over many start states, with
//! its Monte Carlo error. The same episodes as the training loop's evaluation
//! ([`train::task::Task::run`] with a fixed start seed), run in parallel, in start order, so the
//! figures do not depend on the thread count.
//!
//! Two families of start states:
//! - [`Starts::Plain`]: reset seeds `first .. first + n`, as in Gymnasium's `reset(seed=s)`;
//! - [`Starts::HeldOut`]: the training loop's held-out evaluation starts (`first .. first + n` of
//!   the evaluation stream, [`train::seeds::Purpose::Eval`]), to measure the bias of the set a
//!   run is judged on against a large reference set.
//!
//! [`run`] is `offbpg evaluate` from its request: the controller from weights or from a run
//! folder's checkpoint, its task loaded and checked, then [`evaluate`].

use std::fmt;
use std::path::PathBuf;

use rayon::prelude::*;
use serde::Serialize;

use train::seeds::{stream_seed, Purpose};
use train::sim_task::SimTask;
use train::task::{EpisodeSpec, Task};
use train::TrainConfig;

use crate::error::ExperimentError;
use crate::Progress;

/// Which start states to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Starts {
    /// Reset seeds `first, first + 1, ...`.
    Plain,
    /// Positions `first, first + 1, ...` of the held-out evaluation stream.
    HeldOut,
}

impl Starts {
    /// The reset seed of position `i`.
    pub fn reset_seed(self, i: u64) -> u64 {
        match self {
            Starts::Plain => i,
            Starts::HeldOut => stream_seed(0, Purpose::Eval, i),
        }
    }
}

/// The start states an evaluation runs: `episodes` positions from `first` in the family
/// `starts`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StartSpan {
    pub starts: Starts,
    pub first: u64,
    pub episodes: usize,
}

/// Mean return of a fixed controller and its Monte Carlo error.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalStats {
    pub episodes: usize,
    pub first_start: u64,
    pub starts: Starts,
    pub mean: f64,
    /// Sample standard deviation of the per-episode returns (n − 1 in the denominator).
    pub std: f64,
    /// Standard error of the mean, std / √n.
    pub stderr: f64,
    pub min: f64,
    pub max: f64,
    /// Episodes cut short because the simulation became unstable (their returns are included).
    pub diverged: usize,
    /// Episodes that terminated before the horizon (the pendulum falling).
    pub terminated: usize,
    /// Mean episode length in steps.
    pub mean_length: f64,
}

/// Mean, std, standard error of `returns` (std and stderr are 0 for a single episode).
pub fn mean_std_stderr(returns: &[f64]) -> (f64, f64, f64) {
    let n = returns.len() as f64;
    if returns.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let m = returns.iter().sum::<f64>() / n;
    if returns.len() < 2 {
        return (m, 0.0, 0.0);
    }
    let v = returns.iter().map(|r| (r - m) * (r - m)).sum::<f64>() / (n - 1.0);
    (m, v.sqrt(), (v / n).sqrt())
}

/// Run the controller `weights` of `class` (for `linear` row-major, action × feature, the
/// task's feature map; for the other classes their layout, [`policy::ControllerClass`]) on the
/// starts of `span`, over a pool of `threads`; `progress` is called with the number of
/// episodes finished so far, in chunks.
pub fn evaluate(
    task: &dyn Task,
    weights: &[f64],
    class: policy::ControllerClass,
    span: StartSpan,
    threads: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<EvalStats, ExperimentError> {
    let StartSpan {
        starts,
        first,
        episodes,
    } = span;
    let expected = class.n_weights(task.action_dim(), task.feature_dim());
    if weights.len() != expected {
        return Err(ExperimentError::invalid(
            "--weights",
            weights.len(),
            format!(
                "the task's {class} controller on {} actions and {} features has {expected} weights",
                task.action_dim(),
                task.feature_dim()
            ),
        ));
    }
    if weights.iter().any(|w| !w.is_finite()) {
        return Err(ExperimentError::invalid(
            "--weights",
            "a non-finite value",
            "every weight must be finite",
        ));
    }
    train::bounds::count(
        "--episodes",
        episodes,
        1,
        train::bounds::MAX_EVALUATE_EPISODES,
    )?;
    train::bounds::check_threads(threads.max(1))?;
    if first.checked_add(episodes as u64).is_none() {
        return Err(ExperimentError::invalid(
            "--first-start",
            first,
            "first start + episodes overflows",
        ));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| ExperimentError::invalid("--threads", threads, e))?;
    let mut returns = Vec::with_capacity(episodes);
    let (mut diverged, mut terminated, mut steps) = (0usize, 0usize, 0usize);
    const CHUNK: usize = 256;
    let mut done = 0;
    while done < episodes {
        let n = CHUNK.min(episodes - done);
        let specs: Vec<EpisodeSpec> = (done..done + n)
            .map(|i| EpisodeSpec {
                start_seed: starts.reset_seed(first + i as u64),
                weights: weights.to_vec(),
                class,
                noise: None,
                record: false,
            })
            .collect();
        let eps: Vec<_> = pool.install(|| specs.par_iter().map(|s| task.run(s)).collect());
        for e in eps {
            let e = e?;
            returns.push(e.ret);
            diverged += e.diverged as usize;
            terminated += e.terminated as usize;
            steps += e.length;
        }
        done += n;
        progress(done);
    }
    let (mean, std, stderr) = mean_std_stderr(&returns);
    Ok(EvalStats {
        episodes,
        first_start: first,
        starts,
        mean,
        std,
        stderr,
        min: returns.iter().copied().fold(f64::INFINITY, f64::min),
        max: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        diverged,
        terminated,
        mean_length: steps as f64 / episodes as f64,
    })
}

/// Where `offbpg evaluate`'s controller comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Controller {
    /// A run folder (`offbpg train --out`): its final mean policy, on its task, features and
    /// reward timing.
    Run(PathBuf),
    /// Controller rows over a task's features ([`parse_weights`]).
    Weights {
        rows: String,
        /// Feature map (default: the task's).
        features: Option<String>,
        /// `pre` or `post` (default: sim's).
        reward_timing: Option<String>,
        /// A user's MJCF variant of the task.
        model: Option<PathBuf>,
    },
}

/// What `offbpg evaluate` is asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluateRequest {
    /// The task (default: the run's with [`Controller::Run`], which it must match; else reacher).
    pub env: Option<String>,
    /// None: neither weights nor a run folder was given (refused).
    pub controller: Option<Controller>,
    pub starts: Starts,
    pub first_start: u64,
    pub episodes: usize,
    pub threads: usize,
}

/// The result of [`run`]: the task's name and the statistics. `Display` is the two-line text
/// `offbpg evaluate` prints, [`Evaluation::json`] its `--json` object.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub env: String,
    pub stats: EvalStats,
}

/// Check the request, load the controller and its task, then [`evaluate`] it; `progress` counts
/// episodes.
pub fn run(req: &EvaluateRequest, progress: &dyn Progress) -> Result<Evaluation, ExperimentError> {
    train::bounds::check_threads(req.threads)?;
    train::bounds::count(
        "--episodes",
        req.episodes,
        1,
        train::bounds::MAX_EVALUATE_EPISODES,
    )?;
    let (env, task, weights, class) = match &req.controller {
        Some(Controller::Run(dir)) => {
            let path = dir.join("checkpoint.json");
            // Checked as `--resume` checks it: config.json, the model's hash, every length and
            // counter against the task.
            let (ckpt, task) = train::run::read_checked(dir)?;
            let c: &TrainConfig = &ckpt.config;
            if let Some(e) = &req.env {
                if e != &c.task.env {
                    return Err(ExperimentError::RunEnvMismatch {
                        given: e.clone(),
                        dir: dir.clone(),
                        env: c.task.env.clone(),
                    });
                }
            }
            let w = ckpt.state.policy.eval_controller();
            let class = ckpt.state.policy.class;
            let needed = class.n_weights(task.action_dim(), task.feature_dim());
            if w.len() != needed {
                return Err(ExperimentError::PolicySize {
                    path,
                    found: w.len(),
                    needed,
                });
            }
            (c.task.env.clone(), task, w, class)
        }
        Some(Controller::Weights {
            rows,
            features,
            reward_timing,
            model,
        }) => {
            let env = req.env.clone().unwrap_or_else(|| "reacher".into());
            let defaults = TrainConfig::defaults(&env, train::Method::Bpg)?;
            let features = features.clone().unwrap_or(defaults.task.features);
            let timing: sim::RewardTiming = match reward_timing {
                Some(t) => t.parse().map_err(ExperimentError::RewardTiming)?,
                None => sim::RewardTiming::default(),
            };
            let task = SimTask::load(
                &env,
                model.as_deref(),
                &features,
                timing,
                sim::tasks::DEFAULT_TIP_SITE,
            )?;
            let w = parse_weights(rows, task.action_dim(), task.feature_dim())?;
            (env, task, w, policy::ControllerClass::Linear)
        }
        None => return Err(ExperimentError::NoController),
    };
    progress.start(req.episodes as u64);
    let span = StartSpan {
        starts: req.starts,
        first: req.first_start,
        episodes: req.episodes,
    };
    let stats = evaluate(&task, &weights, class, span, req.threads, &|done| {
        progress.set_position(done as u64)
    })?;
    progress.finish();
    Ok(Evaluation { env, stats })
}

impl Evaluation {
    /// One JSON object: the [`EvalStats`] fields and `env`, keys in alphabetical order.
    pub fn json(&self) -> String {
        let mut v = serde_json::to_value(&self.stats).expect("EvalStats holds numbers only");
        v["env"] = serde_json::Value::String(self.env.clone());
        v.to_string()
    }
}

impl fmt::Display for Evaluation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (env, stats) = (&self.env, &self.stats);
        let which = match stats.starts {
            Starts::Plain => "reset seeds",
            Starts::HeldOut => "held-out starts",
        };
        write!(
            f,
            "{env}: mean return {:.4} ± {:.4} (stderr), std {:.4}, over {} {which} {}..{}\n\
             min {:.4}, max {:.4}, diverged {}, terminated {}, mean length {:.1}",
            stats.mean,
            stats.stderr,
            stats.std,
            stats.episodes,
            stats.first_start,
            stats.first_start + stats.episodes as u64,
            stats.min,
            stats.max,
            stats.diverged,
            stats.terminated,
            stats.mean_length
        )
    }
}

/// Parse controller rows `"r1c1,r1c2,...;r2c1,..."` into a row-major vector, checking the shape
/// against `rows × cols`.
pub fn parse_weights(text: &str, rows: usize, cols: usize) -> Result<Vec<f64>, ExperimentError> {
    let parts: Vec<&str> = text.trim().split(';').collect();
    if parts.len() != rows {
        return Err(ExperimentError::invalid(
            "--weights",
            text,
            format!(
                "expected {rows} row(s) separated by ';', got {}",
                parts.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(rows * cols);
    for (r, row) in parts.iter().enumerate() {
        let vals: Vec<&str> = row.split(',').collect();
        if vals.len() != cols {
            return Err(ExperimentError::invalid(
                "--weights",
                text,
                format!(
                    "row {} has {} value(s), the task's features need {cols}",
                    r + 1,
                    vals.len()
                ),
            ));
        }
        for v in vals {
            let x: f64 = v.trim().parse().map_err(|_| {
                ExperimentError::invalid(
                    "--weights",
                    text,
                    format!("`{}` is not a number", v.trim()),
                )
            })?;
            if !x.is_finite() {
                return Err(ExperimentError::invalid(
                    "--weights",
                    text,
                    format!("`{}` is not finite", v.trim()),
                ));
            }
            out.push(x);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use train::task::toy::Quadratic;

    const LINEAR: policy::ControllerClass = policy::ControllerClass::Linear;

    #[test]
    fn weights_parse_by_rows_and_reject_bad_shapes() {
        assert_eq!(
            parse_weights("1,2,3;4,5,6", 2, 3).unwrap(),
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        );
        assert!(parse_weights("1,2,3", 2, 3).is_err());
        assert!(parse_weights("1,2;4,5,6", 2, 3).is_err());
        assert!(parse_weights("1,x,3;4,5,6", 2, 3).is_err());
        assert!(parse_weights("1,inf,3;4,5,6", 2, 3).is_err());
    }

    #[test]
    fn stats_match_closed_forms() {
        let (m, s, se) = mean_std_stderr(&[1.0, 2.0, 3.0, 6.0]);
        assert!((m - 3.0).abs() < 1e-12);
        // sample variance (4 + 1 + 0 + 9) / 3
        assert!((s - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((se - s / 2.0).abs() < 1e-12);
    }

    #[test]
    fn noisy_quadratic_mean_is_within_its_error_and_thread_count_free() {
        // R(w) = −|w − w*|² + U(±√3·0.5) noise: mean −|w − w*|², per-episode std 0.5.
        let task = Quadratic {
            target: vec![1.0, -1.0],
            noise: 0.5,
        };
        let w = [0.0, 0.0];
        let span = |starts, episodes| StartSpan {
            starts,
            first: 0,
            episodes,
        };
        let plain = span(Starts::Plain, 4000);
        let a = evaluate(&task, &w, LINEAR, plain, 1, &|_| {}).unwrap();
        let b = evaluate(&task, &w, LINEAR, plain, 3, &|_| {}).unwrap();
        assert_eq!(a, b);
        assert!((a.mean + 2.0).abs() < 4.0 * a.stderr, "{a:?}");
        assert!((a.std - 0.5).abs() < 0.05, "{a:?}");
        let h = evaluate(&task, &w, LINEAR, span(Starts::HeldOut, 100), 2, &|_| {}).unwrap();
        assert_ne!(
            h.mean,
            evaluate(&task, &w, LINEAR, span(Starts::Plain, 100), 2, &|_| {})
                .unwrap()
                .mean
        );
        let ten = span(Starts::Plain, 10);
        assert!(evaluate(&task, &[0.0], LINEAR, ten, 1, &|_| {}).is_err());
        assert!(evaluate(&task, &w, LINEAR, span(Starts::Plain, 0), 1, &|_| {}).is_err());
    }

    #[test]
    fn requests_are_checked_then_run_on_their_task() {
        let req = |controller, episodes, threads| EvaluateRequest {
            env: Some("pendulum".into()),
            controller,
            starts: Starts::Plain,
            first_start: 0,
            episodes,
            threads,
        };
        let refused = |r: EvaluateRequest| run(&r, &()).unwrap_err().to_string();
        assert_eq!(
            refused(req(None, 0, 0)),
            "invalid value for --threads: 0 (must be at least 1)"
        );
        assert_eq!(
            refused(req(None, 0, 1)),
            "invalid value for --episodes: 0 (must be at least 1)"
        );
        assert_eq!(
            refused(req(None, 3, 1)),
            "give the controller as --weights ROWS or --run DIR"
        );
        let weights = |rows: &str, reward_timing: Option<&str>| {
            Some(Controller::Weights {
                rows: rows.into(),
                features: None,
                reward_timing: reward_timing.map(Into::into),
                model: None,
            })
        };
        assert!(refused(req(weights("0,0,0,0,0", Some("x")), 3, 1))
            .starts_with("invalid value for --reward-timing: "));
        assert!(refused(req(weights("0,0,0,0", None), 3, 1)).contains("--weights"));
        let dir = PathBuf::from("/nonexistent/offbpg-run");
        let e = refused(req(Some(Controller::Run(dir)), 3, 1));
        assert!(
            e.contains("/nonexistent/offbpg-run") && e.contains("read run folder"),
            "{e}"
        );

        let e = run(&req(weights("0.1,3,0.1,0.3,0", None), 3, 2), &()).unwrap();
        assert_eq!((e.env.as_str(), e.stats.episodes), ("pendulum", 3));
        assert!(e.to_string().starts_with("pendulum: mean return "));
        assert_eq!(e.to_string().lines().count(), 2);
        let json: serde_json::Value = serde_json::from_str(&e.json()).unwrap();
        assert_eq!(json["env"], "pendulum");
        assert_eq!(json["episodes"], 3);
    }
}
