//! `train`: the learning loop of Off-BPG and its baselines on the simulated arms.
//!
//! - [`vocab`]: method, exploration and update names; [`config`]: the [`TrainConfig`] every run
//!   writes as `config.json`; [`resolve`]: its defaults and validation from the registries.
//! - [`tasks`]: the task registry (per-task defaults); [`estimator::registry`]: the estimator
//!   registry (allowed explorations, batch sizes, defaults, constructor).
//! - [`estimator`]: the gradient estimators behind one trait ([`estimator::Estimator`]):
//!   `off-bpg` (seed Algorithm 2, every sample picked by gp-core's active sampler), `bpg`
//!   (passive, Model 1 or 2), `mc` (PGPE / REINFORCE with a baseline), `ars` (ARS V2-t), and
//!   `off-bpg-se` (SE kernel over controller weights) and rollout reuse (`--reuse`).
//! - [`update`]: plain and natural (fixed-KL) steps; θ and its scores are the `policy` crate's.
//! - [`trainer`]: the loop, deterministic for any thread count, interruptible at episode
//!   boundaries and resumable bit-identically from its checkpoint.
//! - [`task`]: what the loop needs from an environment; [`sim_task`] implements it on the
//!   MuJoCo tasks of `sim`, [`task::toy`] on closed-form tasks for tests.
//! - [`run_dir`]: the files of a run (atomic writes, refusal to overwrite).
//! - [`log_observer`]: the training loop's observer that feeds the `episode_log` crate's MCAP
//!   log (episode summaries, every K-th episode's steps, iterations, warnings).
//!
//! The experiments built on this loop (bandit reproduction, `compare`, the pick benchmark) live
//! in the `experiments` crate.
//!
//! Randomness is always derived from the run seed ([`seeds`]).

pub mod bounds;
pub mod checkpoint;
pub mod checkpoint_check;
pub mod config;
pub mod defaults;
pub mod durable;
pub mod error;
pub mod estimator;
pub mod legacy;
pub mod log_identity;
pub mod log_observer;
pub mod resolve;
pub mod run;
pub mod run_dir;
pub mod run_lock;
pub mod seeds;
pub mod sim_task;
pub mod starts;
pub mod stats;
pub mod task;
pub mod tasks;
pub mod trainer;
pub mod update;
pub mod vocab;

pub use checkpoint::{Checkpoint, CurvePoint, TrainState};
pub use config::{TrainConfig, TrainingArgs};
pub use error::TrainError;
pub use estimator::registry::{Method, MethodSettings};
pub use trainer::{IterationReport, Observer, RunEnd, Summary, Trainer};
pub use vocab::{Exploration, StdRule, UpdateRule};
