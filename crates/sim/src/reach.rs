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
    /// Actuated joints in actuator order: joint id, qpos address, dof address, range.
    pub joints: Vec<ReachJoint>,
    /// The tip site.
    pub tip_site: usize,
    /// The body named `target`, if any, and its mocap index.
    pub target: Option<(usize, usize)>,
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
    /// Checks `model` for a reach task. Every error names the missing or wrong piece.
    ///
    /// Requirements: at least one actuator; every actuator drives a hinge or slide joint (one
    /// actuator per joint); every slide joint driven has a range; a site named `tip_site`; a
    /// body named `target`, if present, is a mocap body (so that reset can move it).
    pub fn from_model(model: &Model, tip_site: &str) -> std::result::Result<ReachLayout, String> {
        if model.nu() == 0 {
            return Err(
                "it has no actuators (the reach task needs actuated hinge or slide joints)".into(),
            );
        }
        let mut joints: Vec<ReachJoint> = Vec::with_capacity(model.nu());
        for i in 0..model.nu() {
            let act = model.id2name(ObjType::Actuator, i);
            let label = if act.is_empty() {
                format!("actuator {i}")
            } else {
                format!("actuator {i} ('{act}')")
            };
            let j = model.actuator_joint(i).ok_or_else(|| {
                format!("{label} does not drive a joint (the reach task needs joint actuators)")
            })?;
            let name = model.id2name(ObjType::Joint, j);
            let jname = if name.is_empty() {
                format!("joint {j}")
            } else {
                format!("joint '{name}'")
            };
            let ty = model.jnt_type(j);
            if ty != mujoco_sys::mjJNT_HINGE && ty != mujoco_sys::mjJNT_SLIDE {
                return Err(format!(
                    "{label} drives {jname}, which is a {} joint (the reach task needs hinge or slide joints)",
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
                    "{label} drives {jname}, which another actuator drives too"
                ));
            }
            joints.push(ReachJoint {
                name,
                id: j,
                qadr: model.jnt_qposadr(j),
                dadr: model.jnt_dofadr(j),
                range,
            });
        }
        let tip_site = model.name2id(ObjType::Site, tip_site).ok_or_else(|| {
            format!(
                "no site named '{tip_site}' for the tool tip (add one, or name it with --tip-site)"
            )
        })?;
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
        Ok(ReachLayout {
            joints,
            tip_site,
            target,
        })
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
pub struct Kinematics {
    layout: ReachLayout,
    data: Data,
    jac: Vec<f64>,
    options: IkOptions,
}

impl Kinematics {
    /// A solver for `model` with `layout`.
    pub fn new(model: &Arc<Model>, layout: ReachLayout, options: IkOptions) -> Result<Kinematics> {
        let data = Data::new(model)?;
        Ok(Kinematics {
            jac: vec![0.0; 3 * model.nv()],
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
        self.set(base_qpos, q)?;
        self.data.kinematics()?;
        Ok(self.tip())
    }

    fn set(&mut self, base_qpos: &[f64], q: &[f64]) -> Result<()> {
        if q.len() != self.layout.n() {
            return Err(SimError::Dimension {
                what: "joint angles",
                expected: self.layout.n(),
                found: q.len(),
            });
        }
        if base_qpos.len() != self.data.qpos().len() {
            return Err(SimError::Dimension {
                what: "qpos",
                expected: self.data.qpos().len(),
                found: base_qpos.len(),
            });
        }
        let qpos = self.data.qpos_mut();
        qpos.copy_from_slice(base_qpos);
        for (j, &x) in self.layout.joints.iter().zip(q) {
            qpos[j.qadr] = x;
        }
        Ok(())
    }

    fn tip(&self) -> [f64; 3] {
        let s = 3 * self.layout.tip_site;
        let x = &self.data.site_xpos()[s..s + 3];
        [x[0], x[1], x[2]]
    }

    /// Damped-least-squares IK for the tip at `target`, started from `q0` (actuated joints,
    /// clamped into their ranges first); the other coordinates are taken from `base_qpos`.
    pub fn solve(&mut self, base_qpos: &[f64], q0: &[f64], target: [f64; 3]) -> Result<IkSolution> {
        let n = self.layout.n();
        let nv = self.data.qvel().len();
        let opt = self.options;
        let mut q: Vec<f64> = self
            .layout
            .joints
            .iter()
            .zip(q0)
            .map(|(j, &x)| j.clamp(x))
            .collect();
        let mut iterations = 0;
        loop {
            self.set(base_qpos, &q)?;
            self.data.kinematics_com()?;
            let tip = self.tip();
            let e = [target[0] - tip[0], target[1] - tip[1], target[2] - tip[2]];
            let error = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            if error <= opt.tolerance || iterations >= opt.max_iterations {
                return Ok(IkSolution {
                    q,
                    error,
                    iterations,
                });
            }
            self.data.jac_site(self.layout.tip_site, &mut self.jac)?;
            // A joint at a limit that the step would push further out is left out of the step
            // (and the step recomputed without it), so the free joints do the work.
            let mut free = vec![true; n];
            let mut dq = self.dls_step(nv, &free, e);
            for (k, j) in self.layout.joints.iter().enumerate() {
                if let Some((lo, hi)) = j.range {
                    if (q[k] <= lo && dq[k] < 0.0) || (q[k] >= hi && dq[k] > 0.0) {
                        free[k] = false;
                    }
                }
            }
            if free.iter().any(|f| !f) {
                dq = self.dls_step(nv, &free, e);
            }
            let largest = dq.iter().fold(0.0f64, |m, d| m.max(d.abs()));
            if largest > opt.max_step {
                let s = opt.max_step / largest;
                dq.iter_mut().for_each(|d| *d *= s);
            }
            for ((x, d), j) in q.iter_mut().zip(&dq).zip(&self.layout.joints) {
                *x = j.clamp(*x + d);
            }
            iterations += 1;
        }
    }
}

impl Kinematics {
    /// `Jᵀ (J Jᵀ + λ² I)⁻¹ e` over the joints marked free (zero for the others), with J the
    /// tip Jacobian restricted to the actuated joints' dofs.
    fn dls_step(&self, nv: usize, free: &[bool], e: [f64; 3]) -> Vec<f64> {
        let n = self.layout.n();
        let lambda = self.options.damping;
        let col = |r: usize, k: usize| {
            if free[k] {
                self.jac[r * nv + self.layout.joints[k].dadr]
            } else {
                0.0
            }
        };
        let mut a = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                a[r][c] = (0..n).map(|k| col(r, k) * col(c, k)).sum::<f64>();
            }
            a[r][r] += lambda * lambda;
        }
        let y = solve3(a, e);
        (0..n)
            .map(|k| (0..3).map(|r| col(r, k) * y[r]).sum())
            .collect()
    }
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
