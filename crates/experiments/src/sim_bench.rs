//! `offbpg bench`: how fast the simulation runs, measured in one process on one model, with
//! `sim::bench`'s loops.
//!
//! 1. Step cost: the same uniformly random in-range actions through a raw `mj_step` loop
//!    (MuJoCo alone) and through our environment step (clipping, NaN check, frame skip, warning
//!    check after every physics step, kinematics, observation, reward). Both count physics
//!    steps; `step_cost_ratio` = raw speed / environment speed (1.0 = no overhead).
//! 2. Rollouts per second of full episodes of a hand-tuned linear controller with 1 and with 2
//!    threads; `speedup` = 2-thread / 1-thread rate.
//!
//! Rounds alternate between the loops and the best round of each is reported, which filters
//! out interference from other processes; nothing is written to disk.

use std::fmt;
use std::path::PathBuf;

use sim::bench::{random_actions, rollouts_per_s, time_env, time_raw};
use sim::{Task, TaskKind};

use crate::{ExperimentError, Progress};

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct SimBench {
    /// The task.
    pub env: TaskKind,
    /// A user's MJCF variant of it instead of the built-in model.
    pub model: Option<PathBuf>,
    /// Reach tasks: the site of the tool tip.
    pub tip_site: String,
    /// Environment steps per timing round of the step-cost comparison.
    pub steps: usize,
    /// Episodes per round of the rollout throughput (None: 50 000 environment steps' worth).
    pub episodes: Option<usize>,
    /// Timing rounds per measurement; the best round is reported.
    pub rounds: usize,
    /// Seed of the random actions and of the rollouts' start states.
    pub seed: u64,
}

/// What was measured (best rounds).
#[derive(Debug, Clone, PartialEq)]
pub struct SimBenchReport {
    pub env: TaskKind,
    /// Where the model came from (built-in file or the user's path).
    pub model_origin: String,
    pub rounds: usize,
    /// Environment steps of one episode at most.
    pub horizon: usize,
    pub raw_steps_per_s: f64,
    pub env_steps_per_s: f64,
    /// raw / environment speed.
    pub step_cost_ratio: f64,
    pub rollouts_per_s_1thread: f64,
    pub rollouts_per_s_2threads: f64,
    /// 2-thread / 1-thread rate.
    pub speedup: f64,
}

fn too_few(flag: &'static str, min: usize, note: &'static str, value: usize) -> ExperimentError {
    ExperimentError::TooFew {
        flag,
        min,
        note,
        value,
    }
}

impl SimBench {
    /// Check every setting, load the model, then time both loops and the rollouts; `progress`
    /// counts 4 units per round.
    pub fn run(&self, progress: &dyn Progress) -> Result<SimBenchReport, ExperimentError> {
        use train::bounds::{at_most, MAX_BENCH_EPISODES, MAX_BENCH_ROUNDS, MAX_BENCH_STEPS};
        if self.steps == 0 {
            return Err(too_few("--steps", 1, "", 0));
        }
        if let Some(n @ 0..=1) = self.episodes {
            return Err(too_few("--episodes", 2, " (one per thread)", n));
        }
        if self.rounds == 0 {
            return Err(too_few("--rounds", 1, "", 0));
        }
        at_most("--steps", self.steps, MAX_BENCH_STEPS)?;
        at_most("--episodes", self.episodes.unwrap_or(2), MAX_BENCH_EPISODES)?;
        at_most("--rounds", self.rounds, MAX_BENCH_ROUNDS)?;
        let kind = self.env;
        sim::init().map_err(|source| ExperimentError::SimIn {
            context: "checking the MuJoCo library".into(),
            source,
        })?;
        let task =
            Task::with_tip_site(kind, self.model.as_deref(), &self.tip_site).map_err(|source| {
                ExperimentError::SimIn {
                    context: match &self.model {
                        Some(p) => format!("loading --model {}", p.display()),
                        None => format!("loading the built-in {kind} model"),
                    },
                    source,
                }
            })?;
        let m = ExperimentError::Measure;

        let horizon = task.spec().horizon;
        let episodes = self.episodes.unwrap_or((50_000 / horizon).max(2));
        let episodes_for_steps = self.steps.div_ceil(horizon);
        let actions = random_actions(&task, episodes_for_steps, self.seed);

        progress.start(4 * self.rounds as u64);
        let (mut raw_best, mut env_best) = (0.0f64, 0.0f64);
        // One warm-up pass of each loop (page faults, caches).
        let warm_up = &actions[..actions.len().min(1000 * task.spec().act_dim)];
        time_raw(&task, warm_up).map_err(m)?;
        time_env(&task, warm_up).map_err(m)?;
        for _ in 0..self.rounds {
            raw_best = raw_best.max(time_raw(&task, &actions).map_err(m)?.steps_per_s());
            progress.advance(1);
            env_best = env_best.max(time_env(&task, &actions).map_err(m)?.steps_per_s());
            progress.advance(1);
        }
        let (mut r1, mut r2) = (0.0f64, 0.0f64);
        for _ in 0..self.rounds {
            r1 = r1.max(rollouts_per_s(&task, episodes, 1, self.seed).map_err(m)?);
            progress.advance(1);
            r2 = r2.max(rollouts_per_s(&task, episodes, 2, self.seed).map_err(m)?);
            progress.advance(1);
        }
        progress.finish();
        Ok(SimBenchReport {
            env: kind,
            model_origin: task.spec().model_origin.clone(),
            rounds: self.rounds,
            horizon,
            raw_steps_per_s: raw_best,
            env_steps_per_s: env_best,
            step_cost_ratio: raw_best / env_best,
            rollouts_per_s_1thread: r1,
            rollouts_per_s_2threads: r2,
            speedup: r2 / r1,
        })
    }
}

impl SimBenchReport {
    /// One JSON object (keys: env, raw_steps_per_s, env_steps_per_s, step_cost_ratio,
    /// rollouts_per_s_1thread, rollouts_per_s_2threads, speedup), pretty-printed.
    pub fn json(&self) -> String {
        let out = serde_json::json!({
            "env": self.env.name(),
            "raw_steps_per_s": self.raw_steps_per_s,
            "env_steps_per_s": self.env_steps_per_s,
            "step_cost_ratio": self.step_cost_ratio,
            "rollouts_per_s_1thread": self.rollouts_per_s_1thread,
            "rollouts_per_s_2threads": self.rollouts_per_s_2threads,
            "speedup": self.speedup,
        });
        serde_json::to_string_pretty(&out).expect("a JSON value always serialises")
    }
}

/// The table `offbpg bench` prints.
impl fmt::Display for SimBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (raw_best, env_best, ratio) = (
            self.raw_steps_per_s,
            self.env_steps_per_s,
            self.step_cost_ratio,
        );
        let (r1, r2, speedup, horizon) = (
            self.rollouts_per_s_1thread,
            self.rollouts_per_s_2threads,
            self.speedup,
            self.horizon,
        );
        writeln!(
            f,
            "env {} ({}), best of {} rounds",
            self.env.name(),
            self.model_origin,
            self.rounds
        )?;
        writeln!(f, "raw mj_step loop      {raw_best:>12.0} physics steps/s")?;
        writeln!(f, "environment step      {env_best:>12.0} physics steps/s")?;
        writeln!(
            f,
            "step cost ratio       {ratio:>12.3} (environment / raw; target <= 1.1)"
        )?;
        writeln!(
            f,
            "rollouts, 1 thread    {r1:>12.1} episodes/s ({horizon} steps each at most)"
        )?;
        writeln!(f, "rollouts, 2 threads   {r2:>12.1} episodes/s")?;
        write!(
            f,
            "speed-up              {speedup:>12.2} (target >= 1.8 on 2 cores)"
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bench() -> SimBench {
        SimBench {
            env: TaskKind::Pendulum,
            model: None,
            tip_site: sim::tasks::DEFAULT_TIP_SITE.into(),
            steps: 100,
            episodes: Some(2),
            rounds: 1,
            seed: 0,
        }
    }

    #[test]
    fn counts_are_checked_before_the_model_is_loaded() {
        let refused = |b: SimBench| b.run(&()).unwrap_err().to_string();
        let missing = Some(PathBuf::from("/nonexistent/pendulum.xml"));
        let b = SimBench {
            steps: 0,
            rounds: 0,
            model: missing.clone(),
            ..bench()
        };
        assert_eq!(refused(b), "--steps must be at least 1, got 0");
        let b = SimBench {
            episodes: Some(1),
            ..bench()
        };
        assert_eq!(
            refused(b),
            "--episodes must be at least 2 (one per thread), got 1"
        );
        let b = SimBench {
            rounds: 0,
            model: missing.clone(),
            ..bench()
        };
        assert_eq!(refused(b), "--rounds must be at least 1, got 0");
        let b = SimBench {
            model: missing,
            ..bench()
        };
        let err = refused(b);
        assert!(
            err.starts_with("loading --model /nonexistent/pendulum.xml"),
            "{err}"
        );
    }

    #[test]
    fn a_short_run_reports_every_rate() {
        let r = bench().run(&()).unwrap();
        assert_eq!((r.env, r.rounds, r.horizon), (TaskKind::Pendulum, 1, 1000));
        assert!(r.raw_steps_per_s > 0.0 && r.rollouts_per_s_2threads > 0.0);
        let text = r.to_string();
        assert!(text.starts_with("env pendulum (built-in "), "{text}");
        assert_eq!(text.lines().count(), 7, "{text}");
        let json: serde_json::Value = serde_json::from_str(&r.json()).unwrap();
        assert_eq!(json["env"], "pendulum");
        assert_eq!(json.as_object().unwrap().len(), 7);
    }
}
