//! Reaching with any arm: the model checks of the `reach` and `arm7` tasks, forward kinematics
//! of random joint angles (target sampling) and a numerical inverse kinematics on MuJoCo's site
//! Jacobian.
//!
//! # Inverse kinematics
//!
//! Damped least squares on the translational Jacobian `J` of the tip site with respect to the
//! actuated joints (`mj_jacSite`, after `mj_kinematics` and `mj_comPos`):
//! `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`, with `e` = target − tip, each step capped at
//! [`IkOptions::max_step`] (largest joint change) and followed by clamping every limited joint
//! into its range. It starts from the given joint angles (the arm's current ones), so it
//! converges to a solution near them: for the two-link reacher, the one of the two analytic
//! solutions nearest in joint space. Unactuated joints keep their current values.

use std::sync::Arc;

use rand::Rng;

use crate::error::{Result, SimError};
use crate::mj::{Data, Model, ObjType};

/// What a reach task knows about its model.
#[derive(Debug, Clone)]
pub struct ReachLayout {
    /// The arm's joints (actuated, on the tip chain, or named by `--arm-joints`) in actuator
    /// order: joint id, qpos address, dof address, range.
    pub joints: Vec<ReachJoint>,
    /// The actuator of each arm joint (parallel to `joints`).
    pub actuator_ids: Vec<usize>,
    /// User arms (`reach`): how a normalised action maps onto each arm actuator (parallel to
    /// `joints`); empty for arm7, whose actions are the motors' controls (Gymnasium's Pusher).
    pub drive: Vec<crate::arm::ArmActuator>,
    /// The actuators that are not part of the arm, each held at a constant control.
    pub held: Vec<crate::arm::Hold>,
    /// User arms: gravity and bias compensation of the motors and servos (on where gravity is).
    pub gravity_comp: bool,
    /// The keyframe episodes start from (`home`, or the one `--keyframe` names).
    pub keyframe: Option<crate::mj::Keyframe>,
    /// The tip site.
    pub tip_site: usize,
    /// The body named `target`, if any, and its mocap index.
    pub target: Option<(usize, usize)>,
    /// User arms: the target check (reject poses in collision and tips below a floor plane).
    pub target_check: Option<TargetCheck>,
}

/// What a reachable target is checked against.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetCheck {
    /// Per geom: whether it belongs to a mocap body (the target's marker), whose contacts do
    /// not count.
    pub mocap_geom: Vec<bool>,
    /// Collision planes of the world body: a point and the normal, the side targets stay on.
    pub planes: Vec<([f64; 3], [f64; 3])>,
}

/// How a reach task reads its model (the `reach` task's flags).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReachOptions {
    /// The tip site's name.
    pub tip_site: String,
    /// The arm's joints by name, instead of the actuated joints of the tip chain.
    pub arm_joints: Option<Vec<String>>,
    /// The keyframe to start from, instead of `home`.
    pub keyframe: Option<String>,
    /// A user's arm: normalised actions, gravity compensation, reachable-target checks.
    pub user: bool,
}

impl ReachOptions {
    /// arm7's reading of a model (actions are the motors' controls) with the tip at `tip_site`.
    pub fn raw(tip_site: &str) -> ReachOptions {
        ReachOptions {
            tip_site: tip_site.to_string(),
            arm_joints: None,
            keyframe: None,
            user: false,
        }
    }
}

/// One actuated joint of a reach model.
#[derive(Debug, Clone, PartialEq)]
pub struct ReachJoint {
    pub name: String,
    pub id: usize,
    pub qadr: usize,
    pub dadr: usize,
    /// Limits; hinge joints without a range sample targets in (−π, π].
    pub range: Option<(f64, f64)>,
}

impl ReachJoint {
    /// The interval target sampling draws from.
    fn sample_range(&self) -> (f64, f64) {
        self.range
            .unwrap_or((-std::f64::consts::PI, std::f64::consts::PI))
    }
    /// `x` clamped into the range (unchanged if unlimited).
    pub fn clamp(&self, x: f64) -> f64 {
        match self.range {
            Some((lo, hi)) => x.clamp(lo, hi),
            None => x,
        }
    }
}

impl ReachLayout {
    /// Checks `model` for the arm7 reading of a reach task with the tip at `tip_site`.
    pub fn from_model(model: &Model, tip_site: &str) -> std::result::Result<ReachLayout, String> {
        ReachLayout::from_model_with(model, &ReachOptions::raw(tip_site))
    }

    /// Checks `model` for a reach task. Every error names the missing or wrong piece.
    ///
    /// Requirements: a site named `tip_site`; at least one actuated hinge or slide joint on
    /// the chain from the world to it (or the joints `arm_joints` names, each on that chain
    /// and driven by one joint actuator); every slide joint of the arm has a range; a body
    /// named `target`, if present, is a mocap body (so that reset can move it). The other
    /// actuators are held (at the keyframe's control, or 0).
    pub fn from_model_with(
        model: &Model,
        options: &ReachOptions,
    ) -> std::result::Result<ReachLayout, String> {
        use crate::arm::{label, ArmActuator, Hold};
        if model.nu() == 0 {
            return Err(
                "it has no actuators (the reach task needs actuated hinge or slide joints)".into(),
            );
        }
        let tip_name = &options.tip_site;
        let tip_site = model.name2id(ObjType::Site, tip_name).ok_or_else(|| {
            format!(
                "no site named '{tip_name}' for the tool tip (add one, or name it with --tip-site)"
            )
        })?;
        let keyframe = crate::arm::choose_keyframe(model, options.keyframe.as_deref())?;
        let chain = crate::arm::tip_chain(model, tip_site);
        let on_chain = |j: usize| {
            chain.iter().any(|&b| {
                (model.body_jntadr(b)..model.body_jntadr(b) + model.body_jntnum(b)).contains(&j)
                    && model.body_jntnum(b) > 0
            })
        };
        // The arm's actuators: those on the chain, or those of the named joints.
        let mut arm: Vec<(usize, usize)> = Vec::new();
        let mut why_held: Vec<Option<String>> = vec![None; model.nu()];
        match &options.arm_joints {
            Some(names) => {
                for name in names {
                    let j = model
                        .name2id(ObjType::Joint, name)
                        .ok_or_else(|| format!("no joint named '{name}' (--arm-joints)"))?;
                    if !on_chain(j) {
                        return Err(format!(
                            "joint '{name}' (--arm-joints) does not move the tip site '{tip_name}': it is not on the chain from the world to the site"
                        ));
                    }
                    let acts: Vec<usize> = (0..model.nu())
                        .filter(|&i| model.actuator_joint(i) == Some(j))
                        .collect();
                    match acts.as_slice() {
                        [i] => arm.push((*i, j)),
                        [] => return Err(format!("joint '{name}' (--arm-joints) has no actuator")),
                        _ => {
                            return Err(format!(
                                "joint '{name}' (--arm-joints) is driven by {} actuators (the reach task needs one per joint)",
                                acts.len()
                            ))
                        }
                    }
                }
                for i in 0..model.nu() {
                    if !arm.iter().any(|&(a, _)| a == i) {
                        why_held[i] = Some("not named in --arm-joints".into());
                    }
                }
            }
            None => {
                for i in 0..model.nu() {
                    match model.actuator_joint(i) {
                        Some(j) if on_chain(j) => arm.push((i, j)),
                        Some(j) => {
                            why_held[i] = Some(format!(
                                "drives {}, which does not move the tip",
                                label(model, ObjType::Joint, j, "joint")
                            ))
                        }
                        None => {
                            let (ty, id) = model.actuator_trn(i);
                            why_held[i] = Some(if ty == mujoco_sys::mjTRN_TENDON && id >= 0 {
                                format!(
                                    "drives {}, not a joint of the tip's chain",
                                    label(model, ObjType::Tendon, id as usize, "tendon")
                                )
                            } else {
                                "does not drive a joint".to_string()
                            });
                        }
                    }
                }
            }
        }
        arm.sort_unstable();
        if arm.is_empty() {
            return Err(crate::arm::unmoved_reason(model, tip_site, &chain));
        }
        let mut joints: Vec<ReachJoint> = Vec::with_capacity(arm.len());
        let mut drive = Vec::new();
        for &(i, j) in &arm {
            let alabel = label(model, ObjType::Actuator, i, "actuator");
            let name = model.id2name(ObjType::Joint, j);
            let jname = label(model, ObjType::Joint, j, "joint");
            let ty = model.jnt_type(j);
            if ty != mujoco_sys::mjJNT_HINGE && ty != mujoco_sys::mjJNT_SLIDE {
                return Err(format!(
                    "{alabel} drives {jname}, which is a {} joint (the reach task needs hinge or slide joints)",
                    crate::tasks::joint_type_name(ty)
                ));
            }
            let range = model.jnt_range(j);
            if ty == mujoco_sys::mjJNT_SLIDE && range.is_none() {
                return Err(format!(
                    "slide {jname} has no range (targets are sampled within the joint ranges)"
                ));
            }
            if joints.iter().any(|k| k.id == j) {
                return Err(format!(
                    "{alabel} drives {jname}, which another actuator drives too"
                ));
            }
            if options.user {
                drive.push(ArmActuator::new(
                    model,
                    i,
                    range,
                    ty == mujoco_sys::mjJNT_SLIDE,
                )?);
            }
            joints.push(ReachJoint {
                name,
                id: j,
                qadr: model.jnt_qposadr(j),
                dadr: model.jnt_dofadr(j),
                range,
            });
        }
        let held = (0..model.nu())
            .filter_map(|i| {
                let why = why_held[i].clone()?;
                let (ctrl, from) = match &keyframe {
                    Some(k) => (k.ctrl[i], format!("keyframe '{}'", k.name)),
                    None => (0.0, "no keyframe".to_string()),
                };
                Some(Hold {
                    id: i,
                    name: label(model, ObjType::Actuator, i, "actuator"),
                    ctrl,
                    why: format!("{why}; held at {ctrl} ({from})"),
                })
            })
            .collect();
        let target = match model.name2id(ObjType::Body, "target") {
            None => None,
            Some(b) => match model.body_mocapid(b) {
                Some(k) => Some((b, k)),
                None => {
                    return Err(
                        "body 'target' is not a mocap body (give it mocap=\"true\" so that reset can move it, or remove it)"
                            .into(),
                    )
                }
            },
        };
        let target_check = options.user.then(|| TargetCheck {
            mocap_geom: model
                .geoms()
                .iter()
                .map(|g| model.body_mocapid(g.body).is_some())
                .collect(),
            planes: model.floor_planes(),
        });
        Ok(ReachLayout {
            joints,
            actuator_ids: arm.iter().map(|&(i, _)| i).collect(),
            gravity_comp: options.user && model.gravity_on(),
            drive,
            held,
            keyframe,
            tip_site,
            target,
            target_check,
        })
    }

    /// The run's report on the arm: one line per arm actuator, per held actuator, and the
    /// start keyframe and compensation.
    pub fn describe(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (k, j) in self.joints.iter().enumerate() {
            let joint = format!("joint '{}'", j.name);
            match self.drive.get(k) {
                Some(d) => out.push(format!("arm: {}", d.describe(&joint))),
                None => out.push(format!(
                    "arm: actuator {} drives {joint}",
                    self.actuator_ids[k]
                )),
            }
        }
        for h in &self.held {
            out.push(format!("held: {} ({})", h.name, h.why));
        }
        match &self.keyframe {
            Some(k) => out.push(format!(
                "start: keyframe '{}' plus the task's noise",
                k.name
            )),
            None => out.push("start: the model's qpos0 plus the task's noise".into()),
        }
        if !self.drive.is_empty() {
            out.push(format!(
                "gravity compensation: {}",
                if self.gravity_comp {
                    "on (qfrc_bias feed-forward)"
                } else {
                    "off (no gravity)"
                }
            ));
        }
        out
    }

    /// Number of actuated joints.
    pub fn n(&self) -> usize {
        self.joints.len()
    }

    /// Random joint angles, uniform within the ranges.
    pub fn random_angles(&self, rng: &mut impl Rng) -> Vec<f64> {
        self.joints
            .iter()
            .map(|j| {
                let (lo, hi) = j.sample_range();
                rng.random_range(lo..=hi)
            })
            .collect()
    }
}

/// Settings of the numerical inverse kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Damping λ of the least-squares step, in metres.
    pub damping: f64,
    /// Stop when ‖target − tip‖ is below this (metres).
    pub tolerance: f64,
    /// Largest number of Jacobian steps.
    pub max_iterations: usize,
    /// Largest change of any joint per step (radians or metres).
    pub max_step: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            damping: 0.01,
            tolerance: 1e-4,
            max_iterations: 50,
            max_step: 0.5,
        }
    }
}

impl IkOptions {
    /// The settings the reach environments use every step for the servo target: 1 mm and at
    /// most 20 steps (the servo needs a direction and a size, not a micrometre).
    pub fn servo() -> IkOptions {
        IkOptions {
            tolerance: 1e-3,
            max_iterations: 20,
            ..IkOptions::default()
        }
    }
}

/// An IK solution: joint angles (actuated joints, in actuator order), remaining tip error and
/// steps taken.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    pub q: Vec<f64>,
    pub error: f64,
    pub iterations: usize,
}

/// Forward and inverse kinematics of a reach model on a scratch `mjData` of its own.
///
/// Besides one-off solves ([`Kinematics::solve`]) it tracks the solution nearest to a moving
/// arm within an episode ([`Kinematics::track`]), which is what the reach environments observe
/// every step. All buffers are allocated once, in [`Kinematics::new`].
pub struct Kinematics {
    layout: ReachLayout,
    data: Data,
    /// The tip's kinematic chain, when it has hinge and slide joints only (else MuJoCo's
    /// `mj_kinematics`/`mj_jacSite` on `data` do the work).
    chain: Option<Chain>,
    /// The full 3 × nv tip Jacobian from `mj_jacSite` (MuJoCo path only).
    jac: Vec<f64>,
    /// The tip Jacobian restricted to the actuated joints, 3 × n row-major.
    jn: Vec<f64>,
    /// The tip position at the last evaluation.
    tip: [f64; 3],
    options: IkOptions,
    /// The full qpos at which `data` holds `mj_kinematics` + `mj_comPos` (`valid` says whether
    /// it does), so that a solve starting there skips one kinematics pass.
    at: Vec<f64>,
    valid: bool,
    /// Whether `jac` is the tip Jacobian at `at`.
    jac_valid: bool,
    /// The current iterate, the step and the joints free to move in it.
    q: Vec<f64>,
    dq: Vec<f64>,
    free: Vec<bool>,
    /// The target of the tracked solution, and whether there is one.
    track_target: [f64; 3],
    tracking: bool,
    /// Whether the last evaluation (tip and Jacobian) was at the tracked solution.
    at_track: bool,
    /// The tracked solution's tip error, and whether it is within the tolerance.
    track_error: f64,
    track_solved: bool,
    /// The fraction of the null-space move taken (halved after a move that ended farther from
    /// the arm, doubled after one that did not).
    track_alpha: f64,
    /// The tracked solution itself (`q` is scratch), and the full qpos it was found with
    /// (only the coordinates of `others`, those of the joints not actuated, are kept).
    track_q: Vec<f64>,
    track_base: Vec<f64>,
    others: Vec<usize>,
}

impl Kinematics {
    /// A solver for `model` with `layout`.
    pub fn new(model: &Arc<Model>, layout: ReachLayout, options: IkOptions) -> Result<Kinematics> {
        let data = Data::new(model)?;
        let n = layout.n();
        Ok(Kinematics {
            chain: Chain::new(model, &layout),
            jac: vec![0.0; 3 * model.nv()],
            jn: vec![0.0; 3 * n],
            tip: [0.0; 3],
            at: vec![0.0; model.nq()],
            valid: false,
            jac_valid: false,
            q: vec![0.0; n],
            dq: vec![0.0; n],
            free: vec![true; n],
            track_target: [0.0; 3],
            tracking: false,
            at_track: false,
            track_error: f64::INFINITY,
            track_solved: false,
            track_alpha: 1.0,
            track_q: vec![0.0; n],
            track_base: vec![0.0; model.nq()],
            others: (0..model.nq())
                .filter(|i| layout.joints.iter().all(|j| j.qadr != *i))
                .collect(),
            layout,
            data,
            options,
        })
    }

    /// The layout.
    pub fn layout(&self) -> &ReachLayout {
        &self.layout
    }

    /// Tip position at joint angles `q` (actuated joints; the others at `base_qpos`).
    pub fn tip_at(&mut self, base_qpos: &[f64], q: &[f64]) -> Result<[f64; 3]> {
        self.check(base_qpos, q)?;
        self.q.copy_from_slice(q);
        let target = [0.0; 3];
        let e = self.evaluate(base_qpos, target)?;
        Ok([-e[0], -e[1], -e[2]])
    }

    /// The tip position at the full configuration `qpos` of the model (on the chain when
    /// [`Kinematics::own_chain`], else with `mj_kinematics` on the scratch data).
    pub fn tip_of(&mut self, qpos: &[f64]) -> Result<[f64; 3]> {
        if qpos.len() != self.at.len() {
            return Err(SimError::Dimension {
                what: "qpos",
                expected: self.at.len(),
                found: qpos.len(),
            });
        }
        if let Some(chain) = &mut self.chain {
            return Ok(chain.tip(qpos));
        }
        for (k, j) in self.layout.joints.iter().enumerate() {
            self.q[k] = qpos[j.qadr];
        }
        let e = self.evaluate(qpos, [0.0; 3])?;
        Ok([-e[0], -e[1], -e[2]])
    }

    /// Whether the tip's chain is computed here rather than by MuJoCo's `mj_kinematics` (it
    /// is when every joint on the way from the world to the tip is a hinge or a slide).
    pub fn own_chain(&self) -> bool {
        self.chain.is_some()
    }

    fn check(&self, base_qpos: &[f64], q: &[f64]) -> Result<()> {
        if q.len() != self.layout.n() {
            return Err(SimError::Dimension {
                what: "joint angles",
                expected: self.layout.n(),
                found: q.len(),
            });
        }
        if base_qpos.len() != self.at.len() {
            return Err(SimError::Dimension {
                what: "qpos",
                expected: self.at.len(),
                found: base_qpos.len(),
            });
        }
        Ok(())
    }

    /// Writes `base_qpos` with the actuated joints at `q` into the scratch data.
    fn load(&mut self, base_qpos: &[f64], q: &[f64]) {
        let qpos = self.data.qpos_mut();
        qpos.copy_from_slice(base_qpos);
        for (j, &x) in self.layout.joints.iter().zip(q) {
            qpos[j.qadr] = x;
        }
    }

    /// The tip position at the iterate `self.q` (with `base_qpos` for the other coordinates),
    /// from the chain (with its Jacobian) or from MuJoCo's kinematics, which is skipped when
    /// the scratch data already holds it for that qpos. Returns target − tip.
    fn evaluate(&mut self, base_qpos: &[f64], target: [f64; 3]) -> Result<[f64; 3]> {
        self.at_track = false;
        if let Some(chain) = &mut self.chain {
            self.tip = chain.forward(base_qpos, &self.q, &mut self.jn);
            self.jac_valid = true;
        } else {
            let q = std::mem::take(&mut self.q);
            self.load(base_qpos, &q);
            self.q = q;
            if !(self.valid && self.data.qpos() == &self.at[..]) {
                self.valid = false;
                self.jac_valid = false;
                self.data.kinematics_com()?;
                self.at.copy_from_slice(self.data.qpos());
                self.valid = true;
            }
            let s = 3 * self.layout.tip_site;
            let x = &self.data.site_xpos()[s..s + 3];
            self.tip = [x[0], x[1], x[2]];
        }
        let tip = self.tip;
        Ok([target[0] - tip[0], target[1] - tip[1], target[2] - tip[2]])
    }

    /// The tip Jacobian (actuated columns) at the last [`Kinematics::evaluate`].
    fn jacobian(&mut self) -> Result<()> {
        if !self.jac_valid {
            self.data.jac_site(self.layout.tip_site, &mut self.jac)?;
            let (n, nv) = (self.layout.n(), self.jac.len() / 3);
            for r in 0..3 {
                for (k, j) in self.layout.joints.iter().enumerate() {
                    self.jn[r * n + k] = self.jac[r * nv + j.dadr];
                }
            }
            self.jac_valid = true;
        }
        Ok(())
    }

    /// Damped-least-squares IK for the tip at `target`, started from `q0` (actuated joints,
    /// clamped into their ranges first); the other coordinates are taken from `base_qpos`.
    pub fn solve(&mut self, base_qpos: &[f64], q0: &[f64], target: [f64; 3]) -> Result<IkSolution> {
        self.check(base_qpos, q0)?;
        for ((x, &y), j) in self.q.iter_mut().zip(q0).zip(&self.layout.joints) {
            *x = j.clamp(y);
        }
        let (error, iterations) = self.descend(base_qpos, target)?;
        Ok(IkSolution {
            q: self.q.clone(),
            error,
            iterations,
        })
    }

    /// Damped-least-squares steps from the iterate `self.q` until the tolerance or the step
    /// limit; returns the final error and the steps taken.
    fn descend(&mut self, base_qpos: &[f64], target: [f64; 3]) -> Result<(f64, usize)> {
        let n = self.layout.n();
        let opt = self.options;
        let mut iterations = 0;
        loop {
            let e = self.evaluate(base_qpos, target)?;
            let error = norm3(e);
            if error <= opt.tolerance || iterations >= opt.max_iterations {
                return Ok((error, iterations));
            }
            self.jacobian()?;
            // A joint at a limit that the step would push further out is left out of the step
            // (and the step recomputed without it), so the free joints do the work.
            self.free.iter_mut().for_each(|f| *f = true);
            self.dls_step(e);
            let mut pinned = false;
            for k in 0..n {
                if let Some((lo, hi)) = self.layout.joints[k].range {
                    let (x, d) = (self.q[k], self.dq[k]);
                    if (x <= lo && d < 0.0) || (x >= hi && d > 0.0) {
                        self.free[k] = false;
                        pinned = true;
                    }
                }
            }
            if pinned {
                self.dls_step(e);
            }
            self.apply_step();
            iterations += 1;
        }
    }

    /// `q ← clamp(q + s·dq)` with `s` scaling the largest joint change down to
    /// [`IkOptions::max_step`].
    fn apply_step(&mut self) {
        let largest = self.dq.iter().fold(0.0f64, |m, d| m.max(d.abs()));
        let s = if largest > self.options.max_step {
            self.options.max_step / largest
        } else {
            1.0
        };
        for ((x, d), j) in self.q.iter_mut().zip(&self.dq).zip(&self.layout.joints) {
            *x = j.clamp(*x + s * d);
        }
    }

    /// Forgets the tracked solution: the next [`Kinematics::track`] solves afresh.
    pub fn forget(&mut self) {
        self.tracking = false;
        self.track_alpha = 1.0;
    }

    /// The solution nearest to the joint angles `q_now`, tracked from call to call while the
    /// target stays the same.
    ///
    /// The first call (after [`Kinematics::forget`] or with a new target) is a [`solve`] from
    /// `q_now`. Each later call starts from the previous solution `q*`, moves it within the null
    /// space of the tip Jacobian towards `q_now` — `q* + (I − J⁺J)(q_now − q*)` with the damped
    /// pseudo-inverse `J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹`, capped at [`IkOptions::max_step`] and clamped
    /// into the joint ranges — and restores the tip onto the target with damped least squares.
    /// The null-space move leaves the tip in place to first order, so a converged `q*` stays a
    /// solution while sliding along the set of solutions until `q_now − q*` has no component
    /// along it: the first-order condition of the solution nearest to `q_now`. When the arm is
    /// not redundant (the two-link reacher), the null space is empty and `q*` stays on the
    /// solution it started on. If the restoring steps do not reach the tolerance, a fresh solve
    /// from `q_now` is taken instead when it ends nearer the target.
    ///
    /// Returns the solution (actuated joints, in actuator order), its remaining tip error and
    /// the damped-least-squares steps of this call.
    ///
    /// [`solve`]: Kinematics::solve
    pub fn track(
        &mut self,
        base_qpos: &[f64],
        q_now: &[f64],
        target: [f64; 3],
    ) -> Result<(&[f64], f64, usize)> {
        self.check(base_qpos, q_now)?;
        if !self.tracking || self.track_target != target {
            for ((x, &y), j) in self.q.iter_mut().zip(q_now).zip(&self.layout.joints) {
                *x = j.clamp(y);
            }
            let (error, iterations) = self.descend(base_qpos, target)?;
            return Ok(self.keep(base_qpos, target, error, iterations, true));
        }
        // The null-space move from the tracked solution, on the Jacobian there (still at hand
        // from the end of the last call unless something was evaluated since, or the other
        // coordinates moved).
        self.q.copy_from_slice(&self.track_q);
        let base_moved = self
            .others
            .iter()
            .any(|&i| self.track_base[i] != base_qpos[i]);
        if !self.at_track || base_moved {
            self.evaluate(base_qpos, target)?;
        }
        self.jacobian()?;
        for ((d, &x), &y) in self.dq.iter_mut().zip(q_now).zip(&self.track_q) {
            *d = x - y;
        }
        self.free.iter_mut().for_each(|f| *f = true);
        let jv = self.jac_times_dq();
        let y = self.normal_solve(jv);
        let n = self.layout.n();
        let alpha = self.track_alpha;
        for k in 0..n {
            let d = self.dq[k] - (0..3).map(|r| self.jn[r * n + k] * y[r]).sum::<f64>();
            self.dq[k] = alpha * d;
        }
        self.apply_step();
        let (error, iterations) = self.descend(base_qpos, target)?;
        if error <= self.options.tolerance {
            // Never trade a solution for one farther from the arm: on a curved solution set a
            // null-space move can overshoot (and near a joint limit two moves could alternate),
            // so a move that does is undone and the next one is half as long; a move that
            // helps lets the next one grow back, up to the full `(I − J⁺J)(q_now − q*)`.
            if self.track_solved && dist(&self.q, q_now) > dist(&self.track_q, q_now) {
                self.track_alpha = (0.5 * alpha).max(1.0 / 64.0);
                self.q.copy_from_slice(&self.track_q);
                let e = self.track_error;
                return Ok(self.keep(base_qpos, target, e, iterations, false));
            }
            self.track_alpha = (2.0 * alpha).min(1.0);
            return Ok(self.keep(base_qpos, target, error, iterations, true));
        }
        let (q_kept, e_kept) = (self.q.clone(), error);
        for ((x, &y), j) in self.q.iter_mut().zip(q_now).zip(&self.layout.joints) {
            *x = j.clamp(y);
        }
        let (e_fresh, more) = self.descend(base_qpos, target)?;
        if e_fresh < e_kept {
            Ok(self.keep(base_qpos, target, e_fresh, iterations + more, true))
        } else {
            self.q.copy_from_slice(&q_kept);
            Ok(self.keep(base_qpos, target, e_kept, iterations + more, false))
        }
    }

    /// Keeps `self.q` as the tracked solution; `evaluated` says whether the last evaluation
    /// was at it.
    fn keep(
        &mut self,
        base_qpos: &[f64],
        target: [f64; 3],
        error: f64,
        iterations: usize,
        evaluated: bool,
    ) -> (&[f64], f64, usize) {
        self.track_q.copy_from_slice(&self.q);
        self.track_error = error;
        self.track_solved = error <= self.options.tolerance;
        for &i in &self.others {
            self.track_base[i] = base_qpos[i];
        }
        self.at_track = evaluated;
        self.track_target = target;
        self.tracking = true;
        (&self.track_q, error, iterations)
    }

    /// `J dq` over the free joints.
    fn jac_times_dq(&self) -> [f64; 3] {
        let n = self.layout.n();
        let mut out = [0.0; 3];
        for (r, o) in out.iter_mut().enumerate() {
            *o = (0..n)
                .filter(|&k| self.free[k])
                .map(|k| self.jn[r * n + k] * self.dq[k])
                .sum();
        }
        out
    }

    /// `(J Jᵀ + λ² I)⁻¹ b` with J restricted to the free joints.
    fn normal_solve(&self, b: [f64; 3]) -> [f64; 3] {
        let n = self.layout.n();
        let lambda = self.options.damping;
        let mut a = [[0.0; 3]; 3];
        for (r, row) in a.iter_mut().enumerate() {
            for (c, x) in row.iter_mut().enumerate() {
                *x = (0..n)
                    .filter(|&k| self.free[k])
                    .map(|k| self.jn[r * n + k] * self.jn[c * n + k])
                    .sum::<f64>();
            }
            row[r] += lambda * lambda;
        }
        solve3(a, b)
    }

    /// `dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e` over the joints marked free (zero for the others), with J
    /// the tip Jacobian restricted to the actuated joints' dofs.
    fn dls_step(&mut self, e: [f64; 3]) {
        let n = self.layout.n();
        let y = self.normal_solve(e);
        for k in 0..n {
            self.dq[k] = if self.free[k] {
                (0..3).map(|r| self.jn[r * n + k] * y[r]).sum()
            } else {
                0.0
            };
        }
    }
}

/// The kinematic chain from the world to the tip site, for arms whose chain has hinge and
/// slide joints only: the same forward kinematics as MuJoCo's `mj_kinematics` (body offset and
/// orientation from the parent, then each joint about or along its axis through its anchor,
/// measured from qpos0) for the tip alone, and the tip Jacobian from the joint axes and
/// anchors (`axis × (tip − anchor)` for a hinge, `axis` for a slide), as `mj_jacSite` gives.
/// A fraction of the cost of `mj_kinematics`, which places every body, geom and site.
#[derive(Debug, Clone)]
struct Chain {
    /// Bodies from the world's child down to the tip's body.
    bodies: Vec<ChainBody>,
    /// The tip site in its body's frame.
    site_pos: [f64; 3],
    /// Scratch of [`Chain::run`]: (actuated index, hinge?, world axis, world anchor) of the
    /// actuated joints on the chain.
    frames: Vec<JointFrame>,
}

type JointFrame = (usize, bool, [f64; 3], [f64; 3]);

#[derive(Debug, Clone)]
struct ChainBody {
    pos: [f64; 3],
    quat: [f64; 4],
    /// `quat` is the identity (the body is not rotated in its parent).
    identity: bool,
    joints: Vec<ChainJoint>,
}

#[derive(Debug, Clone)]
struct ChainJoint {
    slide: bool,
    axis: [f64; 3],
    pos: [f64; 3],
    /// `pos` is the body origin.
    centred: bool,
    qadr: usize,
    qpos0: f64,
    /// Index among the actuated joints, if actuated.
    actuated: Option<usize>,
}

impl Chain {
    /// The tip's chain, or `None` if a body on it is a mocap body or has a ball or free joint.
    fn new(model: &Model, layout: &ReachLayout) -> Option<Chain> {
        let mut b = model.site_bodyid(layout.tip_site);
        let mut bodies = Vec::new();
        while b != 0 {
            if model.body_mocapid(b).is_some() {
                return None;
            }
            let first = model.body_jntadr(b);
            let mut joints = Vec::new();
            for j in first..first + model.body_jntnum(b) {
                let ty = model.jnt_type(j);
                if ty != mujoco_sys::mjJNT_HINGE && ty != mujoco_sys::mjJNT_SLIDE {
                    return None;
                }
                let qadr = model.jnt_qposadr(j);
                joints.push(ChainJoint {
                    slide: ty == mujoco_sys::mjJNT_SLIDE,
                    axis: model.jnt_axis(j),
                    pos: model.jnt_pos(j),
                    centred: model.jnt_pos(j) == [0.0; 3],
                    qadr,
                    qpos0: model.qpos0()[qadr],
                    actuated: layout.joints.iter().position(|a| a.id == j),
                });
            }
            bodies.push(ChainBody {
                pos: model.body_pos(b),
                quat: model.body_quat(b),
                identity: model.body_quat(b) == [1.0, 0.0, 0.0, 0.0],
                joints,
            });
            b = model.body_parentid(b);
        }
        bodies.reverse();
        Some(Chain {
            bodies,
            site_pos: model.site_pos(layout.tip_site),
            frames: vec![(0, false, [0.0; 3], [0.0; 3]); layout.n()],
        })
    }

    /// The tip position with the actuated joints at `q` and the others at `base_qpos`, and the
    /// tip Jacobian over the actuated joints into `jn` (3 × n row-major; zero columns for
    /// joints off the chain).
    fn forward(&mut self, base_qpos: &[f64], q: &[f64], jn: &mut [f64]) -> [f64; 3] {
        self.run(base_qpos, Some(q), Some(jn))
    }

    /// The tip position at the full configuration `qpos` (no Jacobian).
    fn tip(&mut self, qpos: &[f64]) -> [f64; 3] {
        self.run(qpos, None, None)
    }

    fn run(
        &mut self,
        base_qpos: &[f64],
        q: Option<&[f64]>,
        mut jn: Option<&mut [f64]>,
    ) -> [f64; 3] {
        let mut p = [0.0; 3];
        let mut quat = [1.0, 0.0, 0.0, 0.0];
        if let Some(jn) = jn.as_deref_mut() {
            jn.iter_mut().for_each(|x| *x = 0.0);
        }
        // Jacobian columns need the tip; the world axis and anchor of each actuated joint met
        // are kept until then (at most one per actuated joint, so `scratch` has room).
        let mut met = 0;
        for body in &self.bodies {
            p = add3(p, rot(quat, body.pos));
            if !body.identity {
                quat = qmul(quat, body.quat);
            }
            for j in &body.joints {
                let anchor = if j.centred {
                    p
                } else {
                    add3(rot(quat, j.pos), p)
                };
                let x = match (j.actuated, q) {
                    (Some(k), Some(q)) => q[k],
                    _ => base_qpos[j.qadr],
                } - j.qpos0;
                let want_axis = j.slide || (jn.is_some() && j.actuated.is_some());
                let axis = if want_axis {
                    rot(quat, j.axis)
                } else {
                    [0.0; 3]
                };
                if j.slide {
                    p = [p[0] + axis[0] * x, p[1] + axis[1] * x, p[2] + axis[2] * x];
                } else {
                    quat = qmul(quat, axis_angle(j.axis, x));
                    if !j.centred {
                        let v = rot(quat, j.pos);
                        p = [anchor[0] - v[0], anchor[1] - v[1], anchor[2] - v[2]];
                    }
                }
                if let (Some(k), true) = (j.actuated, jn.is_some()) {
                    self.frames[met] = (k, !j.slide, axis, anchor);
                    met += 1;
                }
            }
        }
        let tip = add3(p, rot(normalize4(quat), self.site_pos));
        if let Some(jn) = jn {
            let n = jn.len() / 3;
            for &(k, hinge, axis, anchor) in &self.frames[..met] {
                let col = if hinge {
                    cross(
                        axis,
                        [tip[0] - anchor[0], tip[1] - anchor[1], tip[2] - anchor[2]],
                    )
                } else {
                    axis
                };
                for (r, c) in col.iter().enumerate() {
                    jn[r * n + k] = *c;
                }
            }
        }
        tip
    }
}

fn add3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Hamilton product of quaternions (w, x, y, z).
fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// `v` rotated by the unit quaternion `q`.
fn rot(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    // v + 2 w (u × v) + 2 u × (u × v), u the vector part.
    let u = [q[1], q[2], q[3]];
    let t = cross(u, v);
    let t = [2.0 * t[0], 2.0 * t[1], 2.0 * t[2]];
    let c = cross(u, t);
    [
        v[0] + q[0] * t[0] + c[0],
        v[1] + q[0] * t[1] + c[1],
        v[2] + q[0] * t[2] + c[2],
    ]
}

fn axis_angle(axis: [f64; 3], angle: f64) -> [f64; 4] {
    let (s, c) = (0.5 * angle).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

fn normalize4(q: [f64; 4]) -> [f64; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n > 0.0 {
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    } else {
        [1.0, 0.0, 0.0, 0.0]
    }
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn norm3(e: [f64; 3]) -> f64 {
    (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
}

/// Solves the symmetric positive definite 3 × 3 system `a y = b` (Cholesky).
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> [f64; 3] {
    let mut l = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                l[i][j] = (a[i][i] - s).max(f64::MIN_POSITIVE).sqrt();
            } else {
                l[i][j] = (a[i][j] - s) / l[j][j];
            }
        }
    }
    let mut z = [0.0; 3];
    for i in 0..3 {
        z[i] = (b[i] - (0..i).map(|k| l[i][k] * z[k]).sum::<f64>()) / l[i][i];
    }
    let mut y = [0.0; 3];
    for i in (0..3).rev() {
        y[i] = (z[i] - (i + 1..3).map(|k| l[k][i] * y[k]).sum::<f64>()) / l[i][i];
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// An arm with what the arm7 model lacks: rotated bodies, off-centre and slanted hinge
    /// axes, a slide joint, an unactuated hinge on the chain, a body with two joints, joint
    /// reference angles (qpos0 ≠ 0) and a tip site that is offset and rotated.
    const ODD_ARM: &str = r#"<mujoco><compiler angle="radian" autolimits="true"/><worldbody>
        <body name="base" pos="0.1 -0.2 0.3" quat="0.9 0.1 -0.3 0.2">
          <joint name="lift" type="slide" axis="0 0.6 0.8" range="-0.2 0.3" ref="0.05"/>
          <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02"/>
          <body name="upper" pos="0.2 0.05 0" euler="0.3 -0.2 0.5">
            <joint name="a" type="hinge" axis="1 2 3" pos="0.03 -0.01 0.02" range="-2 2" ref="0.4"/>
            <joint name="b" type="hinge" axis="0 1 0" pos="0 0.02 0" range="-1.5 1.5"/>
            <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02"/>
            <body name="passive" pos="0.25 0 0">
              <joint name="free_hinge" type="hinge" axis="0 0 1" pos="0.01 0 0"/>
              <geom type="sphere" size="0.02"/>
              <body name="fore" pos="0.05 0 0.01" quat="0.7 0 0.7 0">
                <joint name="c" type="hinge" axis="0 0 1" range="-2.5 0.5"/>
                <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.015"/>
                <site name="fingertip" pos="0.2 0.01 -0.02" euler="0.1 0.2 0.3"/>
              </body>
            </body>
          </body>
        </body></worldbody>
        <actuator><motor joint="a"/><motor joint="lift"/><motor joint="c"/><motor joint="b"/></actuator>
        </mujoco>"#;

    #[test]
    fn the_chain_agrees_with_mj_kinematics_and_mj_jac_site() {
        let models = [
            Model::from_xml_str(crate::tasks::ARM7_XML, "arm7").unwrap(),
            Model::from_xml_str(ODD_ARM, "odd arm").unwrap(),
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for model in &models {
            let layout = ReachLayout::from_model(model, "fingertip").unwrap();
            let mut chain = Chain::new(model, &layout).expect("hinges and slides only");
            let n = layout.n();
            let mut data = Data::new(model).unwrap();
            let mut jac = vec![0.0; 3 * model.nv()];
            let mut jn = vec![0.0; 3 * n];
            for case in 0..50 {
                let q = layout.random_angles(&mut rng);
                let mut base: Vec<f64> = model.qpos0().to_vec();
                // The unactuated joints away from their reference too.
                for x in base.iter_mut() {
                    *x += rng.random_range(-1.0..1.0);
                }
                let tip = chain.forward(&base, &q, &mut jn);
                let qpos = data.qpos_mut();
                qpos.copy_from_slice(&base);
                for (j, &x) in layout.joints.iter().zip(&q) {
                    qpos[j.qadr] = x;
                }
                data.kinematics_com().unwrap();
                data.jac_site(layout.tip_site, &mut jac).unwrap();
                let s = 3 * layout.tip_site;
                let want = &data.site_xpos()[s..s + 3];
                for a in 0..3 {
                    assert!(
                        (tip[a] - want[a]).abs() < 1e-12,
                        "{} case {case}: tip {tip:?}, MuJoCo {want:?}",
                        model.origin()
                    );
                }
                let nv = model.nv();
                for r in 0..3 {
                    for (k, j) in layout.joints.iter().enumerate() {
                        let (mine, theirs) = (jn[r * n + k], jac[r * nv + j.dadr]);
                        assert!(
                            (mine - theirs).abs() < 1e-12,
                            "{} case {case}: J[{r}][{}] = {mine}, MuJoCo {theirs}",
                            model.origin(),
                            j.name
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn chains_with_ball_joints_are_left_to_mujoco() {
        let xml = ODD_ARM.replace(
            r#"<joint name="free_hinge" type="hinge" axis="0 0 1" pos="0.01 0 0"/>"#,
            r#"<joint name="free_ball" type="ball"/>"#,
        );
        let model = Model::from_xml_str(&xml, "ball arm").unwrap();
        let layout = ReachLayout::from_model(&model, "fingertip").unwrap();
        assert!(Chain::new(&model, &layout).is_none());
        let kin = Kinematics::new(&model, layout, IkOptions::default()).unwrap();
        assert!(!kin.own_chain());
    }

    #[test]
    fn solve3_inverts_a_spd_matrix() {
        let a = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let x = [0.3, -1.2, 2.5];
        let b = [0, 1, 2].map(|r| (0..3).map(|c| a[r][c] * x[c]).sum::<f64>());
        let y = solve3(a, b);
        for i in 0..3 {
            assert!((y[i] - x[i]).abs() < 1e-12, "{y:?}");
        }
    }
}
