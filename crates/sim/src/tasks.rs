//! The two tasks, `reacher` and `pendulum`, on the built-in MJCF of `models/` or a user's
//! variant of it. The built-in files live in this crate (`crates/sim/models/`, embedded with
//! `include_str!`); the workspace's `models/` holds symbolic links to them.
//!
//! Semantics follow Gymnasium's v5 environments (Reacher-v5, InvertedPendulum-v5):
//!
//! - **reacher**: 10-D observation `(cos q0, cos q1, sin q0, sin q1, target x, target y,
//!   q̇0, q̇1, (tip − target) x, (tip − target) y)`; reward `−‖tip − target‖ − ‖a‖²` where `a`
//!   is the (clipped) applied action and the distance is taken, by default, on the state *after*
//!   the step as in Reacher-v5 ([`RewardTiming::Post`]); [`RewardTiming::Pre`] takes it before
//!   the step, the v2/v4 convention. 50 steps, never terminates. Reset: joint angles `U(±0.1)`, joint velocities
//!   `U(±0.005)`, target uniform in the disc of radius 0.2 (rejection sampling in the square).
//! - **pendulum**: 4-D observation `(cart x, pole angle, cart ẋ, pole angular velocity)`;
//!   reward 1 per step while alive and 0 on the terminating step (v5's `int(not terminated)`);
//!   terminates when `|angle| > 0.2` or the observation is not finite; 1000 steps. Reset: every
//!   position and velocity `U(±0.01)`.
//!
//! - **arm7** (`models/arm7.xml`) and **reach** (any user's arm MJCF, [`crate::reach`]): for n
//!   actuated joints, a (3n + 6)-D observation `(q, q̇, target xyz, (tip − target) xyz, q* − q)`
//!   where q* is the numerical inverse-kinematics solution for the target started from the
//!   current joint angles; reward `−‖tip − target‖ − 0.1 ‖a‖²` (distance after the step, or
//!   before it with [`RewardTiming::Pre`]); 100 steps of frame skip 5, never terminates. Reset:
//!   the target is the tip position at joint angles drawn uniformly within the joint ranges
//!   (so it is always reachable; a mocap body `target` is moved there), then the joints start at
//!   the model's qpos0 plus `U(±0.1)` (clamped into their ranges) with velocities `U(±0.005)`.
//!
//! The reacher and the pendulum use frame skip 2. After every physics step the MuJoCo warning counters are checked
//! ([`crate::mj::DIVERGENCE_WARNINGS`]); a divergence ends the episode as truncated and flagged.

use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::{Divergence, Env, EnvSpec, StepOutcome};
use crate::error::{Result, SimError};
use crate::features::{FeatureKind, FeatureMap};
use crate::mj::{take_last_warning, BodyPose, Data, Model, ObjType};
use crate::reach::{IkOptions, Kinematics, ReachLayout, ReachOptions};

/// The built-in reacher MJCF (`crates/sim/models/reacher.xml`, linked as `models/reacher.xml`).
pub const REACHER_XML: &str = include_str!("../models/reacher.xml");
/// The built-in pendulum MJCF (`crates/sim/models/pendulum.xml`, linked as
/// `models/pendulum.xml`).
pub const PENDULUM_XML: &str = include_str!("../models/pendulum.xml");
/// The built-in 7-DoF arm MJCF (`crates/sim/models/arm7.xml`, linked as `models/arm7.xml`).
pub const ARM7_XML: &str = include_str!("../models/arm7.xml");
/// The tip site a reach model is searched for unless told otherwise.
pub const DEFAULT_TIP_SITE: &str = "fingertip";
/// Weight c of the reach tasks' control cost c‖a‖².
pub const REACH_CTRL_COST: f64 = 0.1;

/// Which task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    Reacher,
    Pendulum,
    /// The built-in 7-DoF arm reaching in 3-D.
    Arm7,
    /// A user's arm MJCF reaching in 3-D (no built-in model).
    Reach,
}

impl TaskKind {
    /// All tasks.
    pub const ALL: [TaskKind; 4] = [
        TaskKind::Reacher,
        TaskKind::Pendulum,
        TaskKind::Arm7,
        TaskKind::Reach,
    ];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Reacher => "reacher",
            TaskKind::Pendulum => "pendulum",
            TaskKind::Arm7 => "arm7",
            TaskKind::Reach => "reach",
        }
    }
    /// Episode length in environment steps.
    pub fn horizon(self) -> usize {
        match self {
            TaskKind::Reacher => 50,
            TaskKind::Pendulum => 1000,
            TaskKind::Arm7 | TaskKind::Reach => 100,
        }
    }
    /// Physics steps per environment step.
    pub fn frame_skip(self) -> usize {
        match self {
            TaskKind::Reacher | TaskKind::Pendulum => 2,
            TaskKind::Arm7 | TaskKind::Reach => 5,
        }
    }
    fn builtin(self) -> Result<(&'static str, &'static str)> {
        match self {
            TaskKind::Reacher => Ok((REACHER_XML, "built-in models/reacher.xml")),
            TaskKind::Pendulum => Ok((PENDULUM_XML, "built-in models/pendulum.xml")),
            TaskKind::Arm7 => Ok((ARM7_XML, "built-in models/arm7.xml")),
            TaskKind::Reach => Err(SimError::Config {
                what: "model",
                reason: "the reach task has no built-in model: give your arm's MJCF with --model"
                    .into(),
            }),
        }
    }
}

impl std::fmt::Display for TaskKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TaskKind {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "reacher" => Ok(TaskKind::Reacher),
            "pendulum" => Ok(TaskKind::Pendulum),
            "arm7" => Ok(TaskKind::Arm7),
            "reach" => Ok(TaskKind::Reach),
            other => Err(SimError::Config {
                what: "env",
                reason: format!(
                    "unknown task '{other}' (expected reacher, pendulum, arm7 or reach)"
                ),
            }),
        }
    }
}

/// When the reacher's distance term is measured.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum RewardTiming {
    /// On the state before the physics step (Gymnasium Reacher-v2/v4, the convention of the
    /// published SAC/TD3 curves).
    Pre,
    /// On the state after the physics step (Gymnasium Reacher-v5).
    #[default]
    Post,
}

impl RewardTiming {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            RewardTiming::Pre => "pre",
            RewardTiming::Post => "post",
        }
    }
}

impl std::fmt::Display for RewardTiming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for RewardTiming {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "pre" => Ok(RewardTiming::Pre),
            "post" => Ok(RewardTiming::Post),
            other => Err(SimError::Config {
                what: "reward-timing",
                reason: format!("unknown reward timing '{other}' (expected pre or post)"),
            }),
        }
    }
}

#[derive(Debug, Clone)]
struct ReacherLayout {
    q: [usize; 2],
    v: [usize; 2],
    target_q: [usize; 2],
    target_v: [usize; 2],
    tip: usize,
    target: usize,
    l1: f64,
    l2: f64,
}

#[derive(Debug, Clone)]
struct PendulumLayout {
    q: [usize; 2],
    v: [usize; 2],
}

#[derive(Debug, Clone)]
enum Layout {
    Reacher(ReacherLayout),
    Pendulum(PendulumLayout),
    Reach(Box<ReachLayout>),
}

/// A task bound to a compiled model: cheap to clone (the model is shared), `Send + Sync`, and
/// the factory of per-thread environments.
#[derive(Debug, Clone)]
pub struct Task {
    kind: TaskKind,
    model: Arc<Model>,
    layout: Layout,
    spec: EnvSpec,
    reward_timing: RewardTiming,
    /// What `--compat` rewrote in the model file (empty: loaded as written).
    rewrites: Vec<crate::compat::Rewrite>,
}

impl Task {
    /// The task on its built-in model, or on the MJCF at `model_path` (a user's variant).
    pub fn new(kind: TaskKind, model_path: Option<&Path>) -> Result<Task> {
        match model_path {
            Some(p) => Task::from_path(kind, p),
            None => Task::builtin(kind),
        }
    }

    /// The task on its built-in model.
    pub fn builtin(kind: TaskKind) -> Result<Task> {
        let (xml, label) = kind.builtin()?;
        Task::from_model(kind, Model::from_xml_str(xml, label)?)
    }

    /// As [`Task::new`], with the tip site of the reach tasks named (the other tasks ignore it).
    pub fn with_tip_site(
        kind: TaskKind,
        model_path: Option<&Path>,
        tip_site: &str,
    ) -> Result<Task> {
        let model = match model_path {
            Some(p) => Model::from_xml_path(p)?,
            None => {
                let (xml, label) = kind.builtin()?;
                Model::from_xml_str(xml, label)?
            }
        };
        Task::from_model_with_tip(kind, model, tip_site)
    }

    /// As [`Task::new`], with the reach tasks' reading of the model (`options`; the other tasks
    /// ignore it) and, with `compat`, the rewrites of [`crate::compat`] for a file written for
    /// current MuJoCo (without it such a file is refused with the 2.2 equivalent named).
    pub fn with_reach_options(
        kind: TaskKind,
        model_path: Option<&Path>,
        options: &ReachOptions,
        compat: bool,
    ) -> Result<Task> {
        let (model, rewrites) = match model_path {
            Some(p) => crate::compat::load(p, compat)?,
            None => {
                let (xml, label) = kind.builtin()?;
                (Model::from_xml_str(xml, label)?, Vec::new())
            }
        };
        let mut task = Task::from_model_with_options(kind, model, options)?;
        task.rewrites = rewrites;
        Ok(task)
    }

    /// What `--compat` rewrote in the model file, in order (empty: loaded as written).
    pub fn rewrites(&self) -> &[crate::compat::Rewrite] {
        &self.rewrites
    }

    /// The task on a user's MJCF file.
    pub fn from_path(kind: TaskKind, path: &Path) -> Result<Task> {
        Task::from_model(kind, Model::from_xml_path(path)?)
    }

    /// The task on an MJCF document in memory (`label` names it in errors).
    pub fn from_xml_str(kind: TaskKind, xml: &str, label: &str) -> Result<Task> {
        Task::from_model(kind, Model::from_xml_str(xml, label)?)
    }

    /// Binds a compiled model, checking that it has what the task needs.
    pub fn from_model(kind: TaskKind, model: Arc<Model>) -> Result<Task> {
        Task::from_model_with_tip(kind, model, DEFAULT_TIP_SITE)
    }

    /// As [`Task::from_model`], with the tip site of the reach tasks named.
    pub fn from_model_with_tip(kind: TaskKind, model: Arc<Model>, tip_site: &str) -> Result<Task> {
        let options = ReachOptions {
            user: kind == TaskKind::Reach,
            ..ReachOptions::raw(tip_site)
        };
        Task::from_model_with_options(kind, model, &options)
    }

    /// As [`Task::from_model`], with the reach tasks' reading of the model.
    pub fn from_model_with_options(
        kind: TaskKind,
        model: Arc<Model>,
        options: &ReachOptions,
    ) -> Result<Task> {
        let options = ReachOptions {
            user: kind == TaskKind::Reach,
            ..options.clone()
        };
        let bad = |reason: String| SimError::TaskModel {
            origin: model.origin().to_string(),
            task: kind.name(),
            reason,
        };
        let joint = |name: &str, want: u32| -> Result<usize> {
            let j = model
                .name2id(ObjType::Joint, name)
                .ok_or_else(|| bad(format!("no joint named '{name}'")))?;
            let ty = model.jnt_type(j);
            if ty != want {
                return Err(bad(format!(
                    "joint '{name}' has type {ty}, expected {}",
                    joint_type_name(want)
                )));
            }
            Ok(j)
        };
        let body = |name: &str| -> Result<usize> {
            model
                .name2id(ObjType::Body, name)
                .ok_or_else(|| bad(format!("no body named '{name}'")))
        };
        let want_nu = match kind {
            TaskKind::Reacher => 2,
            TaskKind::Pendulum => 1,
            TaskKind::Arm7 => 7,
            TaskKind::Reach => model.nu(),
        };
        if model.nu() != want_nu {
            return Err(bad(format!(
                "it has {} actuators, expected {want_nu}",
                model.nu()
            )));
        }
        let hinge = mujoco_sys::mjJNT_HINGE;
        let slide = mujoco_sys::mjJNT_SLIDE;
        let (layout, obs_dim) = match kind {
            TaskKind::Reacher => {
                let j0 = joint("joint0", hinge)?;
                let j1 = joint("joint1", hinge)?;
                let tx = joint("target_x", slide)?;
                let ty = joint("target_y", slide)?;
                let tip = body("fingertip")?;
                let target = body("target")?;
                let link2 = model.body_parentid(tip);
                let p2 = model.body_pos(tip);
                let p1 = model.body_pos(link2);
                (
                    Layout::Reacher(ReacherLayout {
                        q: [model.jnt_qposadr(j0), model.jnt_qposadr(j1)],
                        v: [model.jnt_dofadr(j0), model.jnt_dofadr(j1)],
                        target_q: [model.jnt_qposadr(tx), model.jnt_qposadr(ty)],
                        target_v: [model.jnt_dofadr(tx), model.jnt_dofadr(ty)],
                        tip,
                        target,
                        l1: p1[0].hypot(p1[1]),
                        l2: p2[0].hypot(p2[1]),
                    }),
                    10,
                )
            }
            TaskKind::Pendulum => {
                let s = joint("slider", slide)?;
                let h = joint("hinge", hinge)?;
                body("cart")?;
                body("pole")?;
                (
                    Layout::Pendulum(PendulumLayout {
                        q: [model.jnt_qposadr(s), model.jnt_qposadr(h)],
                        v: [model.jnt_dofadr(s), model.jnt_dofadr(h)],
                    }),
                    4,
                )
            }
            TaskKind::Arm7 | TaskKind::Reach => {
                let r = ReachLayout::from_model_with(&model, &options).map_err(bad)?;
                let n = r.n();
                (Layout::Reach(Box::new(r)), 3 * n + 6)
            }
        };
        // Structure: exactly the task's joints, and each actuator on its joint, in order. The
        // reach tasks check their own structure (actuated hinge/slide joints, tip site) above.
        let structure: Option<(usize, &[&str])> = match kind {
            TaskKind::Reacher => Some((4, &["joint0", "joint1"])),
            TaskKind::Pendulum => Some((2, &["slider"])),
            TaskKind::Arm7 | TaskKind::Reach => None,
        };
        if let Some((want_joints, driven)) = structure {
            if model.njnt() != want_joints {
                return Err(bad(format!(
                    "it has {} joints, expected {want_joints}",
                    model.njnt()
                )));
            }
            for (i, name) in driven.iter().enumerate() {
                let want = model.name2id(ObjType::Joint, name);
                let got = model.actuator_joint(i);
                if got.is_none() || got != want {
                    let on = got
                        .map(|j| format!("joint '{}'", model.id2name(ObjType::Joint, j)))
                        .unwrap_or_else(|| "no joint".to_string());
                    return Err(bad(format!(
                        "actuator {i} drives {on}, expected joint '{name}'"
                    )));
                }
            }
        }
        // The arm's actions: the motors' controls (arm7 and the fixed tasks), or in [−1, 1]
        // per arm actuator (a user's arm).
        let actuators: Vec<usize> = match &layout {
            Layout::Reach(r) => r.actuator_ids.clone(),
            _ => (0..model.nu()).collect(),
        };
        let act_dim = actuators.len();
        let (action_low, action_high) = match &layout {
            Layout::Reach(r) if !r.drive.is_empty() => (vec![-1.0; act_dim], vec![1.0; act_dim]),
            _ => actuators
                .iter()
                .map(|&i| {
                    model
                        .ctrl_range(i)
                        .unwrap_or((f64::NEG_INFINITY, f64::INFINITY))
                })
                .unzip(),
        };
        let timestep = model.timestep();
        if !(timestep > 0.0 && timestep.is_finite()) {
            return Err(bad(format!("timestep {timestep} is not positive")));
        }
        let spec = EnvSpec {
            name: kind.name(),
            obs_dim,
            act_dim,
            horizon: kind.horizon(),
            frame_skip: kind.frame_skip(),
            timestep,
            action_low,
            action_high,
            model_origin: model.origin().to_string(),
        };
        Ok(Task {
            kind,
            model,
            layout,
            spec,
            reward_timing: RewardTiming::default(),
            rewrites: Vec::new(),
        })
    }

    /// The same task with the reacher's distance measured at `timing` (the pendulum's reward
    /// does not depend on it).
    pub fn with_reward_timing(mut self, timing: RewardTiming) -> Task {
        self.reward_timing = timing;
        self
    }

    /// When the reacher's distance term is measured.
    pub fn reward_timing(&self) -> RewardTiming {
        self.reward_timing
    }

    /// Which task.
    pub fn kind(&self) -> TaskKind {
        self.kind
    }
    /// Dimensions, horizon, bounds.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    /// The shared model.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// A fresh environment with its own `mjData` (one per thread), already reset with seed 0.
    pub fn make_env(&self) -> Result<TaskEnv> {
        let kin = match &self.layout {
            Layout::Reach(r) => Some(Kinematics::new(
                &self.model,
                (**r).clone(),
                IkOptions::servo(),
            )?),
            _ => None,
        };
        let data = Data::new(&self.model)?;
        let qpos0 = data.qpos().to_vec();
        let mut env = TaskEnv {
            task: self.clone(),
            data,
            obs: vec![0.0; self.spec.obs_dim],
            t: 0,
            kin_fresh: false,
            last_distance: 0.0,
            ctrl: vec![0.0; self.spec.act_dim],
            kin,
            qpos0,
            goal: [0.0; 3],
            joint_q: Vec::new(),
            tip: [0.0; 3],
            base_ctrl: Vec::new(),
            target_draws: 0,
            rejected_draws: 0,
        };
        env.reset(0)?;
        Ok(env)
    }

    /// A feature map for linear policies on this task. `JacobianTranspose` exists for the
    /// reacher only; asking for it on the pendulum is an error.
    pub fn feature_map(&self, kind: FeatureKind) -> Result<FeatureMap> {
        match (kind, &self.layout) {
            (FeatureKind::RawBias, _) => Ok(FeatureMap::RawBias {
                obs_dim: self.spec.obs_dim,
            }),
            (FeatureKind::JacobianTranspose, Layout::Reacher(r)) => {
                Ok(FeatureMap::ReacherJacobian { l1: r.l1, l2: r.l2 })
            }
            (FeatureKind::JointServo, Layout::Reacher(r)) => {
                Ok(FeatureMap::ReacherJointServo { l1: r.l1, l2: r.l2 })
            }
            (FeatureKind::JointServo, Layout::Reach(r)) => {
                Ok(FeatureMap::ReachJointServo { joints: r.n() })
            }
            (k, Layout::Pendulum(_)) => Err(SimError::Config {
                what: "features",
                reason: format!("the {k:?} features exist for the reacher only"),
            }),
            (k, Layout::Reach(_)) => Err(SimError::Config {
                what: "features",
                reason: format!(
                    "the {k:?} features exist for the two-link reacher only (use joint-servo or raw-bias)"
                ),
            }),
        }
    }

    /// The default feature map: the joint servo for the reacher (a linear policy on the raw
    /// reacher observation cannot reach well, and Jacobian-transpose control stalls near the
    /// stretched arm), raw observation plus bias for the pendulum.
    pub fn default_feature_map(&self) -> FeatureMap {
        match &self.layout {
            Layout::Reacher(r) => FeatureMap::ReacherJointServo { l1: r.l1, l2: r.l2 },
            Layout::Pendulum(_) => FeatureMap::RawBias {
                obs_dim: self.spec.obs_dim,
            },
            Layout::Reach(r) => FeatureMap::ReachJointServo { joints: r.n() },
        }
    }

    /// User arms (`reach`): the mean returns of doing nothing and of the reference controller
    /// over the start states 0..[`crate::arm::REFERENCE_STARTS`], and the threshold
    /// [`crate::arm::GAP_FRACTION`] of the way between them; `None` for the other tasks.
    pub fn reference_scores(&self) -> Result<Option<crate::arm::ReferenceScores>> {
        match &self.layout {
            Layout::Reach(r) if !r.drive.is_empty() => {}
            _ => return Ok(None),
        }
        let mut env = self.make_env()?;
        let (draws0, rejected0) = env.target_draws();
        let n = self.spec.act_dim;
        let starts = crate::arm::REFERENCE_STARTS;
        let mut a = vec![0.0; n];
        let mut totals = [0.0; 2];
        for (which, total) in totals.iter_mut().enumerate() {
            for seed in 0..starts {
                env.reset(seed)?;
                loop {
                    if which == 1 {
                        env.reference_action(&mut a)?;
                    } else {
                        a.iter_mut().for_each(|x| *x = 0.0);
                    }
                    let out = env.step(&a)?;
                    *total += out.reward;
                    if out.done() {
                        break;
                    }
                }
            }
        }
        let (draws, rejected) = env.target_draws();
        let zero = totals[0] / starts as f64;
        let reference = totals[1] / starts as f64;
        Ok(Some(crate::arm::ReferenceScores {
            zero_return: zero,
            reference_return: reference,
            threshold: crate::arm::ReferenceScores::threshold_between(zero, reference),
            starts,
            // Each start was drawn twice (once per controller): count it once.
            target_draws: (draws - draws0) / 2,
            rejected_draws: (rejected - rejected0) / 2,
        }))
    }

    /// Reach tasks only: the model checks' result (joints, tip site, target body).
    pub fn reach_layout(&self) -> Option<&ReachLayout> {
        match &self.layout {
            Layout::Reach(r) => Some(r),
            _ => None,
        }
    }

    /// Reacher only: body ids of the fingertip and the target (for logging and tests).
    pub fn reacher_bodies(&self) -> Option<(usize, usize)> {
        match &self.layout {
            Layout::Reacher(r) => Some((r.tip, r.target)),
            _ => None,
        }
    }
}

pub(crate) fn joint_type_name(t: u32) -> &'static str {
    match t {
        mujoco_sys::mjJNT_FREE => "free",
        mujoco_sys::mjJNT_BALL => "ball",
        mujoco_sys::mjJNT_SLIDE => "slide",
        mujoco_sys::mjJNT_HINGE => "hinge",
        _ => "unknown",
    }
}

/// One environment instance of a [`Task`]: owns its `mjData`.
pub struct TaskEnv {
    task: Task,
    data: Data,
    obs: Vec<f64>,
    t: usize,
    kin_fresh: bool,
    /// Reacher and reach tasks: the tip's distance to the target at the last valid state. A
    /// step that diverges is rewarded on it, not on the state MuJoCo left behind (which can be
    /// non-finite, or a silent reset).
    last_distance: f64,
    ctrl: Vec<f64>,
    /// Reach tasks: forward/inverse kinematics on a scratch mjData.
    kin: Option<Kinematics>,
    /// The model's qpos0 (reach: start pose centre and the unactuated joints' values for IK).
    qpos0: Vec<f64>,
    /// Reach tasks: the target point of this episode.
    goal: [f64; 3],
    /// Scratch: the actuated joints' angles.
    joint_q: Vec<f64>,
    /// Reach tasks: the tip position at the current state (see [`TaskEnv::update_tip`]).
    tip: [f64; 3],
    /// User arms: the arm actuators' controls of this step before compensation.
    base_ctrl: Vec<f64>,
    /// User arms: joint-angle draws for targets since the environment was made, and how
    /// many were rejected (pose in collision, or the tip below a floor plane).
    target_draws: u64,
    rejected_draws: u64,
}

impl TaskEnv {
    /// Reach tasks: `(tip, target)` world positions at the current state.
    pub fn reach_points(&mut self) -> Result<Option<([f64; 3], [f64; 3])>> {
        let Layout::Reach(r) = &self.task.layout else {
            return Ok(None);
        };
        let s = 3 * r.tip_site;
        self.fresh_kinematics()?;
        let x = &self.data.site_xpos()[s..s + 3];
        Ok(Some(([x[0], x[1], x[2]], self.goal)))
    }
    /// The task this environment runs.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// The underlying MuJoCo data (read-only).
    pub fn data(&self) -> &Data {
        &self.data
    }

    /// Reacher only: `(tip, target)` world positions at the current state.
    pub fn reacher_points(&mut self) -> Result<Option<([f64; 3], [f64; 3])>> {
        let Layout::Reacher(r) = &self.task.layout else {
            return Ok(None);
        };
        let (tip, target) = (r.tip, r.target);
        self.fresh_kinematics()?;
        Ok(Some((
            self.data.body_pose(tip).pos,
            self.data.body_pose(target).pos,
        )))
    }

    /// ‖xpos(tip) − xpos(target)‖ at the last kinematics pass.
    fn tip_distance(&self, tip: usize, target: usize) -> f64 {
        let x = self.data.xpos();
        let (t, g) = (3 * tip, 3 * target);
        ((x[t] - x[g]).powi(2) + (x[t + 1] - x[g + 1]).powi(2) + (x[t + 2] - x[g + 2]).powi(2))
            .sqrt()
    }

    fn fresh_kinematics(&mut self) -> Result<()> {
        if !self.kin_fresh {
            self.data.kinematics()?;
            self.kin_fresh = true;
        }
        Ok(())
    }

    /// Reach tasks: the tip position at the current state into `self.tip`, on the solver's
    /// chain when it has one (the tip alone, not every body, geom and site of
    /// `mj_kinematics`), else from MuJoCo's kinematics.
    fn update_tip(&mut self) -> Result<()> {
        let kin = self.kin.as_mut().expect("reach environments own a solver");
        if kin.own_chain() {
            self.tip = kin.tip_of(self.data.qpos())?;
        } else if let Layout::Reach(r) = &self.task.layout {
            let s = 3 * r.tip_site;
            self.fresh_kinematics()?;
            let x = &self.data.site_xpos()[s..s + 3];
            self.tip = [x[0], x[1], x[2]];
        }
        Ok(())
    }

    fn write_obs(&mut self) -> Result<()> {
        if let Layout::Reach(r) = &self.task.layout {
            let n = r.n();
            let tip = self.tip;
            self.joint_q.clear();
            self.joint_q
                .extend(r.joints.iter().map(|j| self.data.qpos()[j.qadr]));
            let kin = self.kin.as_mut().expect("reach environments own a solver");
            let (q_star, _, _) = kin.track(self.data.qpos(), &self.joint_q, self.goal)?;
            let (q, v) = (self.data.qpos(), self.data.qvel());
            let o = &mut self.obs;
            for (k, j) in r.joints.iter().enumerate() {
                o[k] = q[j.qadr];
                o[n + k] = v[j.dadr];
                o[2 * n + 6 + k] = q_star[k] - q[j.qadr];
            }
            for a in 0..3 {
                o[2 * n + a] = self.goal[a];
                o[2 * n + 3 + a] = tip[a] - self.goal[a];
            }
            return Ok(());
        }
        let q = self.data.qpos();
        let v = self.data.qvel();
        match &self.task.layout {
            Layout::Reacher(r) => {
                let (q0, q1) = (q[r.q[0]], q[r.q[1]]);
                let x = self.data.xpos();
                let (t, g) = (3 * r.tip, 3 * r.target);
                let o = &mut self.obs;
                o[0] = q0.cos();
                o[1] = q1.cos();
                o[2] = q0.sin();
                o[3] = q1.sin();
                o[4] = q[r.target_q[0]];
                o[5] = q[r.target_q[1]];
                o[6] = v[r.v[0]];
                o[7] = v[r.v[1]];
                o[8] = x[t] - x[g];
                o[9] = x[t + 1] - x[g + 1];
            }
            Layout::Pendulum(p) => {
                let o = &mut self.obs;
                o[0] = q[p.q[0]];
                o[1] = q[p.q[1]];
                o[2] = v[p.v[0]];
                o[3] = v[p.v[1]];
            }
            Layout::Reach(_) => unreachable!("handled above"),
        }
        Ok(())
    }

    /// Reach tasks: a target, the tip position at joint angles drawn uniformly within the
    /// ranges (the other coordinates at the start pose). For a user's arm a draw whose pose
    /// penetrates anything (the arm itself, a floor) or whose tip is below a floor plane is
    /// drawn again, up to [`crate::arm::MAX_TARGET_DRAWS`] times.
    fn draw_target(&mut self, r: &ReachLayout, rng: &mut ChaCha8Rng) -> Result<[f64; 3]> {
        let kin = self.kin.as_mut().expect("reach environments own a solver");
        let Some(check) = &r.target_check else {
            let aim = r.random_angles(rng);
            return kin.tip_at(&self.qpos0, &aim);
        };
        for _ in 0..crate::arm::MAX_TARGET_DRAWS {
            let aim = r.random_angles(rng);
            self.target_draws += 1;
            let tip = kin.tip_at(&self.qpos0, &aim)?;
            let below = check
                .planes
                .iter()
                .any(|(p, n)| (0..3).map(|a| (tip[a] - p[a]) * n[a]).sum::<f64>() < 0.0);
            let qpos = self.data.qpos_mut();
            qpos.copy_from_slice(&self.qpos0);
            for (j, &x) in r.joints.iter().zip(&aim) {
                qpos[j.qadr] = x;
            }
            self.data.forward_position()?;
            let hit = self
                .data
                .penetrations()
                .iter()
                .any(|&(a, b)| !check.mocap_geom[a] && !check.mocap_geom[b]);
            if !(below || hit) {
                return Ok(tip);
            }
            self.rejected_draws += 1;
        }
        Err(SimError::Config {
            what: "reach targets",
            reason: format!(
                "{}: no reachable target in {} draws of the joint angles (every pose drawn was in collision or had the tip below the floor)",
                self.task.model.origin(),
                crate::arm::MAX_TARGET_DRAWS
            ),
        })
    }

    /// User arms: the arm actuators' controls for this physics step, the step's base controls
    /// plus the compensation of the current bias forces, clipped into the control ranges.
    fn drive_controls(&mut self) {
        let Layout::Reach(r) = &self.task.layout else {
            return;
        };
        for (k, d) in r.drive.iter().enumerate() {
            let mut c = self.base_ctrl[k];
            if r.gravity_comp {
                c += d.compensation(self.data.qfrc_bias()[r.joints[k].dadr]);
            }
            let i = d.id;
            self.data.ctrl_mut()[i] = d.clip(c);
        }
    }

    /// Reach tasks: the data at the model's defaults, then the keyframe (positions,
    /// velocities, mocap poses, controls) and the held actuators' controls.
    fn reach_defaults(&mut self, r: &ReachLayout) -> Result<()> {
        self.data.reset()?;
        if let Some(key) = &r.keyframe {
            self.data.qpos_mut().copy_from_slice(&key.qpos);
            self.data.qvel_mut().copy_from_slice(&key.qvel);
            self.data.mocap_pos_mut().copy_from_slice(&key.mocap_pos);
            self.data.ctrl_mut().copy_from_slice(&key.ctrl);
        }
        for h in &r.held {
            self.data.ctrl_mut()[h.id] = h.ctrl;
        }
        Ok(())
    }

    /// User arms: joint-angle draws for targets since this environment was made, and how many
    /// of them were rejected.
    pub fn target_draws(&self) -> (u64, u64) {
        (self.target_draws, self.rejected_draws)
    }

    /// User arms: the reference controller's normalised action at the current state (see
    /// [`crate::arm`]); `None` for the other tasks.
    pub fn reference_action(&mut self, out: &mut [f64]) -> Result<Option<()>> {
        let Layout::Reach(r) = &self.task.layout else {
            return Ok(None);
        };
        if r.drive.is_empty() {
            return Ok(None);
        }
        let r = r.clone();
        let n = r.n();
        self.data.forward()?;
        let q_err: Vec<f64> = (0..n).map(|k| self.obs[2 * n + 6 + k]).collect();
        let qd: Vec<f64> = (0..n).map(|k| self.obs[n + k]).collect();
        let mut scratch = crate::arm::ReferenceScratch {
            m: vec![0.0; n * n],
            dofs: r.joints.iter().map(|j| j.dadr).collect(),
        };
        crate::arm::reference_action(&r.drive, &self.data, &q_err, &qd, &mut scratch, out);
        Ok(Some(()))
    }

    /// ‖site(tip) − goal‖ at the last kinematics pass.
    /// `d` if this step's state is valid, else the distance at the last valid state; remembers
    /// the result for the next step.
    fn valid_distance(&mut self, d: f64, diverged: bool) -> f64 {
        let d = if diverged || !d.is_finite() {
            self.last_distance
        } else {
            d
        };
        self.last_distance = d;
        d
    }

    /// ‖tip − goal‖ at the last [`TaskEnv::update_tip`].
    fn site_distance(&self) -> f64 {
        let x = self.tip;
        ((x[0] - self.goal[0]).powi(2)
            + (x[1] - self.goal[1]).powi(2)
            + (x[2] - self.goal[2]).powi(2))
        .sqrt()
    }
}

impl Env for TaskEnv {
    fn spec(&self) -> &EnvSpec {
        &self.task.spec
    }

    fn draw_start(&mut self, seed: u64) -> Result<Vec<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.data.reset()?;
        let _ = take_last_warning();
        let mut goal = Vec::new();
        match &self.task.layout {
            Layout::Reacher(r) => {
                let (tq, tv) = (r.target_q, r.target_v);
                let goal = loop {
                    let g: [f64; 2] = [rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2)];
                    if g[0].hypot(g[1]) < 0.2 {
                        break g;
                    }
                };
                let q = self.data.qpos_mut();
                for x in q.iter_mut() {
                    *x += rng.random_range(-0.1..0.1);
                }
                q[tq[0]] = goal[0];
                q[tq[1]] = goal[1];
                let v = self.data.qvel_mut();
                for x in v.iter_mut() {
                    *x += rng.random_range(-0.005..0.005);
                }
                v[tv[0]] = 0.0;
                v[tv[1]] = 0.0;
            }
            Layout::Pendulum(_) => {
                for x in self.data.qpos_mut() {
                    *x += rng.random_range(-0.01..0.01);
                }
                for x in self.data.qvel_mut() {
                    *x += rng.random_range(-0.01..0.01);
                }
            }
            Layout::Reach(r) => {
                let r = r.clone();
                if let Some(key) = &r.keyframe {
                    self.qpos0.copy_from_slice(&key.qpos);
                }
                goal = self.draw_target(&r, &mut rng)?.to_vec();
                // The target check used the data: start again from the model's defaults.
                self.reach_defaults(&r)?;
                let q = self.data.qpos_mut();
                for j in &r.joints {
                    q[j.qadr] = j.clamp(q[j.qadr] + rng.random_range(-0.1..0.1));
                }
                let v = self.data.qvel_mut();
                for j in &r.joints {
                    v[j.dadr] = rng.random_range(-0.005..0.005);
                }
            }
        }
        goal.extend_from_slice(self.data.qpos());
        goal.extend_from_slice(self.data.qvel());
        Ok(goal)
    }

    fn start_dim(&self) -> usize {
        let m = &self.task.model;
        let goal = if matches!(self.task.layout, Layout::Reach(_)) {
            3
        } else {
            0
        };
        goal + m.nq() + m.nv()
    }

    fn start_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        let Layout::Pendulum(_) = &self.task.layout else {
            return None;
        };
        let m = &self.task.model;
        let centre: Vec<f64> = m.qpos0().iter().copied().chain(vec![0.0; m.nv()]).collect();
        Some((
            centre.iter().map(|c| c - 0.01).collect(),
            centre.iter().map(|c| c + 0.01).collect(),
        ))
    }

    fn reset_to(&mut self, start: &[f64]) -> Result<()> {
        if start.len() != self.start_dim() {
            return Err(SimError::Dimension {
                what: "start state",
                expected: self.start_dim(),
                found: start.len(),
            });
        }
        if let Some(i) = start.iter().position(|x| !x.is_finite()) {
            return Err(SimError::Config {
                what: "start state",
                reason: format!("component {i} is {}, not a finite number", start[i]),
            });
        }
        self.data.reset()?;
        let _ = take_last_warning();
        let (nq, nv) = (self.task.model.nq(), self.task.model.nv());
        let reach = match &self.task.layout {
            Layout::Reach(r) => Some(r.clone()),
            _ => None,
        };
        let state = match &reach {
            Some(r) => {
                self.goal = [start[0], start[1], start[2]];
                self.reach_defaults(r)?;
                &start[3..]
            }
            None => start,
        };
        self.data.qpos_mut().copy_from_slice(&state[..nq]);
        self.data.qvel_mut().copy_from_slice(&state[nq..nq + nv]);
        if let Some(r) = &reach {
            // A new episode solves its IK afresh (nothing carries over between episodes).
            self.kin
                .as_mut()
                .expect("reach environments own a solver")
                .forget();
            if let Some((_, k)) = r.target {
                let goal = self.goal;
                self.data.mocap_pos_mut()[3 * k..3 * k + 3].copy_from_slice(&goal);
            }
            if r.gravity_comp {
                // qfrc_bias of the start state, for the first step's compensation.
                self.data.forward()?;
            }
        }
        self.kin_fresh = false;
        if reach.is_some() {
            self.update_tip()?;
        } else {
            self.fresh_kinematics()?;
        }
        self.write_obs()?;
        self.last_distance = match &self.task.layout {
            Layout::Reacher(r) => self.tip_distance(r.tip, r.target),
            Layout::Reach(_) => self.site_distance(),
            Layout::Pendulum(_) => 0.0,
        };
        self.t = 0;
        Ok(())
    }

    fn step(&mut self, action: &[f64]) -> Result<StepOutcome> {
        let (act_dim, horizon, frame_skip) = (
            self.task.spec.act_dim,
            self.task.spec.horizon,
            self.task.spec.frame_skip,
        );
        if action.len() != act_dim {
            return Err(SimError::Dimension {
                what: "action",
                expected: act_dim,
                found: action.len(),
            });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(SimError::NonFiniteAction {
                step: self.t,
                index,
                value,
            });
        }
        self.ctrl.copy_from_slice(action);
        self.task.spec.clip(&mut self.ctrl);

        // The reacher's control cost is on the applied action; its distance term on the state
        // before or after the step (`RewardTiming`).
        let ctrl_cost: f64 = self.ctrl.iter().map(|a| a * a).sum();
        let pre_distance = match (&self.task.layout, self.task.reward_timing) {
            (Layout::Reacher(r), RewardTiming::Pre) => {
                let (tip, target) = (r.tip, r.target);
                self.fresh_kinematics()?;
                Some(self.tip_distance(tip, target))
            }
            (Layout::Reach(_), RewardTiming::Pre) => Some(self.site_distance()),
            _ => None,
        };

        let drive = match &self.task.layout {
            Layout::Reach(r) => {
                if r.drive.is_empty() {
                    // arm7: the action is the arm motors' controls.
                    for (k, &i) in r.actuator_ids.iter().enumerate() {
                        self.data.ctrl_mut()[i] = self.ctrl[k];
                    }
                } else {
                    self.base_ctrl.clear();
                    for (k, d) in r.drive.iter().enumerate() {
                        let q = self.data.qpos()[r.joints[k].qadr];
                        self.base_ctrl.push(d.base_ctrl(self.ctrl[k], q));
                    }
                }
                for h in &r.held {
                    self.data.ctrl_mut()[h.id] = h.ctrl;
                }
                !r.drive.is_empty()
            }
            _ => {
                self.data.ctrl_mut().copy_from_slice(&self.ctrl);
                false
            }
        };
        let mut diverged = None;
        for _ in 0..frame_skip {
            if drive {
                self.drive_controls();
            }
            self.data.step()?;
            if let Some((warning, what)) = self.data.divergence() {
                diverged = Some(Divergence {
                    step: self.t,
                    warning,
                    what,
                    message: take_last_warning(),
                });
                break;
            }
        }
        self.kin_fresh = false;
        let reward = match &self.task.layout {
            Layout::Reacher(r) => {
                let (tip, target) = (r.tip, r.target);
                self.fresh_kinematics()?;
                self.write_obs()?;
                let d = match pre_distance {
                    Some(d) => d,
                    None => self.tip_distance(tip, target),
                };
                let d = self.valid_distance(d, diverged.is_some());
                -d - ctrl_cost
            }
            Layout::Reach(_) => {
                self.update_tip()?;
                self.write_obs()?;
                let d = match pre_distance {
                    Some(d) => d,
                    None => self.site_distance(),
                };
                let d = self.valid_distance(d, diverged.is_some());
                -d - REACH_CTRL_COST * ctrl_cost
            }
            Layout::Pendulum(_) => {
                self.write_obs()?;
                0.0
            }
        };
        let (reward, terminated) = match &self.task.layout {
            Layout::Reacher(_) | Layout::Reach(_) => (reward, false),
            Layout::Pendulum(_) => {
                let fell = !self.obs.iter().all(|x| x.is_finite()) || self.obs[1].abs() > 0.2;
                (if fell { 0.0 } else { 1.0 }, fell)
            }
        };
        self.t += 1;
        let truncated = diverged.is_some() || (!terminated && self.t >= horizon);
        Ok(StepOutcome {
            reward,
            terminated,
            truncated,
            diverged,
        })
    }

    fn observation(&self) -> &[f64] {
        &self.obs
    }

    fn steps_taken(&self) -> usize {
        self.t
    }

    fn model(&self) -> &Arc<Model> {
        &self.task.model
    }

    fn body_poses(&mut self, out: &mut Vec<BodyPose>) -> Result<()> {
        self.fresh_kinematics()?;
        out.clear();
        out.extend((0..self.task.model.nbody()).map(|b| self.data.body_pose(b)));
        Ok(())
    }
}
