//! Headless MuJoCo 2.2.2 environments for policy-gradient learning on simulated arms.
//!
//! - [`mj`]: safe owners of `mjModel` (read-only, shared across threads in an `Arc`) and
//!   `mjData` (one per thread), the start-up version check and MuJoCo's error/warning handlers
//!   (no process exit from C, no `MUJOCO_LOG.TXT`).
//! - [`env`]: the [`Env`] trait every task implements.
//! - [`tasks`]: `reacher`, `pendulum` and the 7-DoF `arm7` on the MJCF of `models/` or a
//!   user's variant, and `reach` on any user's arm.
//! - [`reach`]: the reach tasks' model checks, target sampling and numerical inverse
//!   kinematics (damped least squares on `mj_jacSite`).
//! - [`features`]: feature maps φ(s) for linear policies.
//! - [`rollout`]: parallel deterministic episodes (parameter-space, action-space Gaussian,
//!   evaluation) with full episode records.
//! - [`bench`]: the raw `mj_step` loop and the environment loop timed on the same actions.
//!
//! ```
//! use sim::{bench::reference_controller, row_major, Runner, Task, TaskKind, Threads};
//!
//! sim::init()?; // MuJoCo 2.2.2 present, handlers installed
//! let task = Task::builtin(TaskKind::Pendulum)?; // or Task::from_path(kind, path)
//! let runner = Runner::new(&task, task.default_feature_map()).threads(Threads::Count(2));
//! let w = reference_controller(TaskKind::Pendulum); // act_dim x feat_dim
//! // Parameter-space batch: one parameter vector per episode, streams from (seed 7, index).
//! let recs = runner.parameter_episodes(&[row_major(&w)], 7, 0)?;
//! assert_eq!(recs[0].episode_return, 1000.0);
//! // Evaluation of the mean policy from held-out start seeds, no noise.
//! let eval = runner.evaluate(&w, &[101, 102])?;
//! assert!(eval.iter().all(|r| r.length == 1000 && r.diverged.is_none()));
//! # Ok::<(), sim::SimError>(())
//! ```

pub mod arm;
pub mod bench;
pub mod compat;
pub mod env;
pub mod error;
pub mod features;
pub mod mj;
pub mod reach;
pub mod rollout;
pub mod tasks;

pub use env::{Divergence, Env, EnvSpec, StepOutcome};
pub use error::{Result, SimError};
pub use features::{FeatureKind, FeatureMap};
pub use mj::{
    init, library_version, BodyPose, Data, GeomInfo, GeomKind, Keyframe, MeshData, Model,
    ScalarJoint,
};
pub use rollout::{
    episode_rng, from_row_major, row_major, run_episode, thread_pool, Controller, EpisodeJob,
    EpisodeRecord, JointTrace, Noise, Runner, Start, Threads,
};
pub use tasks::{RewardTiming, Task, TaskEnv, TaskKind};
