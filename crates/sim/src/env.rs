//! The environment interface shared by every task.

use std::sync::Arc;

use crate::error::Result;
use crate::mj::{BodyPose, GeomInfo, Model};

/// Static facts about an environment.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EnvSpec {
    /// Task name (`reacher`, `pendulum`).
    pub name: &'static str,
    /// Observation length.
    pub obs_dim: usize,
    /// Action length (= actuators).
    pub act_dim: usize,
    /// Episode length in environment steps (truncation).
    pub horizon: usize,
    /// Physics steps per environment step.
    pub frame_skip: usize,
    /// Physics timestep in seconds; one environment step lasts `frame_skip * timestep`.
    pub timestep: f64,
    /// Per-component action bounds (the actuators' control ranges); actions are clipped to them.
    pub action_low: Vec<f64>,
    pub action_high: Vec<f64>,
    /// Where the model came from (path, or the built-in model's label).
    pub model_origin: String,
}

impl EnvSpec {
    /// Clips `a` into the action bounds, in place.
    pub fn clip(&self, a: &mut [f64]) {
        for ((x, lo), hi) in a.iter_mut().zip(&self.action_low).zip(&self.action_high) {
            *x = x.clamp(*lo, *hi);
        }
    }
}

/// Why the simulation stopped being trustworthy: MuJoCo raised a divergence warning.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Divergence {
    /// Environment step (0-based) during which the warning appeared.
    pub step: usize,
    /// `mjWARN_*` code.
    pub warning: u32,
    /// What the code means.
    pub what: &'static str,
    /// MuJoCo's warning text, when it printed one on this thread.
    pub message: Option<String>,
}

/// Result of one environment step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutcome {
    /// Reward of this step.
    pub reward: f64,
    /// The task reached a terminal state (pendulum fell, state not finite).
    pub terminated: bool,
    /// The episode was cut: horizon reached, or the physics diverged.
    pub truncated: bool,
    /// Set when MuJoCo flagged a divergence (MuJoCo 2.2 then silently resets its state, so the
    /// observation after such a step must not be trained on). Implies `truncated`.
    pub diverged: Option<Divergence>,
}

impl StepOutcome {
    /// Whether the episode is over.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A headless MuJoCo task. One instance owns one `mjData`; many instances share a model.
pub trait Env: Send {
    /// Dimensions, horizon and bounds.
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode; every random draw of the initial state comes from `seed`. The same
    /// as [`Env::reset_to`] the state [`Env::draw_start`] draws from `seed`, bit for bit.
    fn reset(&mut self, seed: u64) -> Result<()> {
        let start = self.draw_start(seed)?;
        self.reset_to(&start)
    }

    /// The start state that `seed` draws from the task's start distribution, as a vector of
    /// [`Env::start_dim`] values: (qpos, qvel), led by the target's position for the reach
    /// tasks (the reacher's target is part of its qpos). Leaves the simulation state undefined
    /// until the next reset.
    fn draw_start(&mut self, seed: u64) -> Result<Vec<f64>>;

    /// Length of a start state.
    fn start_dim(&self) -> usize;

    /// Starts an episode at a chosen start state (a vector as [`Env::draw_start`] gives).
    fn reset_to(&mut self, start: &[f64]) -> Result<()>;

    /// The start distribution's bounds, where it is uniform on a box (the pendulum).
    fn start_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        None
    }

    /// Applies `action` (clipped to the bounds) for `frame_skip` physics steps. A non-finite
    /// action component is an error naming the step. Stepping after the episode ended is
    /// allowed but its outcome is meaningless; call `reset`.
    fn step(&mut self, action: &[f64]) -> Result<StepOutcome>;

    /// The current observation (`obs_dim` values).
    fn observation(&self) -> &[f64];

    /// Environment steps taken since the last reset.
    fn steps_taken(&self) -> usize;

    /// The shared model.
    fn model(&self) -> &Arc<Model>;

    /// World poses of every body (index = body id, 0 = world) at the current state.
    fn body_poses(&mut self, out: &mut Vec<BodyPose>) -> Result<()>;

    /// Body names by id, for logging (id 0 is `world`).
    fn body_names(&self) -> Vec<String> {
        self.model().body_names()
    }

    /// Geoms to draw, frame-locked to their bodies (the reacher's target is a body too).
    fn geoms(&self) -> Vec<GeomInfo> {
        self.model().geoms()
    }
}
