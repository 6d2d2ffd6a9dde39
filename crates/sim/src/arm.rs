//! A user's arm as the `reach` task drives it: which actuators form the arm (the tip chain),
//! which are held, what each actuator is (torque motor, position servo, velocity servo), the
//! policy's normalised actions in each actuator's own units, gravity compensation, and the
//! model-based reference controller that sets the task's threshold.
//!
//! # The arm is the tip chain
//! The actuated hinge and slide joints on the chain of bodies from the world to the tip site
//! form the arm, in actuator order (`--arm-joints` names them instead). Every other actuator (a
//! gripper, a tendon, a second arm) is held at the keyframe's control, or 0 without a
//! keyframe. A tip site that no actuated joint moves is refused: the task would be "solved" by
//! doing nothing.
//!
//! # Actions
//! The policy acts in [−1, 1] per arm actuator (`a`), and the action penalty of the reward is
//! on `a`. With `c` the actuator's control:
//! - **motor** (no bias): `c = mid + a · half` over its `ctrlrange` (or its `forcerange`
//!   divided by its gain where the control is unlimited), plus the gravity and bias
//!   compensation `qfrc_bias / (gear · gain)` when gravity is on;
//! - **servo** (`position`, or `general` with an affine bias on the position, `biasprm[1] =
//!   −kp`): a target, `c = gear · q + a · w + qfrc_bias / (gear · kp)`, with `w`
//!   [`SERVO_STEP_HINGE`] (or [`SERVO_STEP_SLIDE`]; at most the joint's half range): the
//!   target moves at most `w` from the joint per step. A zero action holds the arm where it
//!   is, and the penalty is on the change of target `a · w`, normalised;
//! - **velocity** (affine bias on the velocity only): `c = a · half` of its `ctrlrange`.
//!
//! Each control is clipped into its `ctrlrange`. The compensation uses `qfrc_bias` of the last
//! physics step (one `timestep` old), refreshed at every physics step of an environment step.
//!
//! # Reference controller and threshold
//! Servos: the target `q*` itself (`a = (q* − q) gear / w`). Motors: joint-space computed torque
//! on MuJoCo's mass matrix of the arm joints, `τ = M(q) (ω² (q* − q) − 2ω q̇)` with
//! ω = [`REFERENCE_OMEGA`], on top of the compensation. Velocity servos: `q̇ = ω (q* − q)`. Both
//! the reference and doing nothing (`a = 0`) are scored on the task's start distribution
//! (starts 0..[`REFERENCE_STARTS`]); the threshold closes [`GAP_FRACTION`] of the gap between
//! them, the fraction the reacher's and arm7's thresholds close.

use crate::mj::{Data, Keyframe, Model, ObjType};

/// Fraction of the gap between doing nothing and the reference controller that a threshold
/// closes (the reacher's −6.0 between −11.875 and −4.204).
pub const GAP_FRACTION: f64 = 0.766;
/// Natural frequency (rad/s) of the reference controller's critically damped joint servo.
pub const REFERENCE_OMEGA: f64 = 15.0;
/// Start states (reset seeds 0..N) the reference and doing nothing are scored on.
pub const REFERENCE_STARTS: u64 = 50;
/// A servo's largest change of target per environment step (a = ±1) on a hinge, in radians,
/// and on a slide, in metres (at most the joint's half range).
pub const SERVO_STEP_HINGE: f64 = 0.5;
pub const SERVO_STEP_SLIDE: f64 = 0.05;
/// Largest number of joint-angle draws for one reachable target.
pub const MAX_TARGET_DRAWS: u32 = 1000;

/// What an actuator is, read from its gain and bias.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ActuatorKind {
    /// A torque (or force) motor: fixed gain, no bias.
    Motor,
    /// A position servo (`position`, or `general` with an affine bias on the position).
    Servo { kp: f64 },
    /// A velocity servo (affine bias on the velocity only).
    Velocity { kv: f64 },
}

impl ActuatorKind {
    /// Reads actuator `i` of `model`; `None` for what none of the three covers (activation
    /// dynamics, non-fixed gain, other bias).
    pub fn of(model: &Model, i: usize) -> Option<ActuatorKind> {
        let (dyn_, gain, bias) = model.actuator_types(i);
        let (g, b) = model.actuator_prm(i);
        if dyn_ != mujoco_sys::mjDYN_NONE || gain != mujoco_sys::mjGAIN_FIXED || g[0] == 0.0 {
            return None;
        }
        match bias {
            mujoco_sys::mjBIAS_NONE => Some(ActuatorKind::Motor),
            mujoco_sys::mjBIAS_AFFINE
                if b[0] == 0.0 && b[1] < 0.0 && (b[1] + g[0]).abs() <= 1e-9 * g[0].abs() =>
            {
                Some(ActuatorKind::Servo { kp: g[0] })
            }
            mujoco_sys::mjBIAS_AFFINE if b[0] == 0.0 && b[1] == 0.0 && b[2] < 0.0 => {
                Some(ActuatorKind::Velocity { kv: g[0] })
            }
            _ => None,
        }
    }

    /// Short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            ActuatorKind::Motor => "motor",
            ActuatorKind::Servo { .. } => "position servo",
            ActuatorKind::Velocity { .. } => "velocity servo",
        }
    }
}

/// One arm actuator and how a normalised action maps onto its control.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmActuator {
    /// Actuator id.
    pub id: usize,
    pub name: String,
    pub kind: ActuatorKind,
    pub gear: f64,
    /// `gainprm[0]`.
    pub gain: f64,
    /// `ctrlrange`, if control-limited.
    pub ctrl_range: Option<(f64, f64)>,
    /// Centre and half width of the control a normalised action spans (motors, velocity
    /// servos), or the target change per unit action `w` (servos).
    pub mid: f64,
    pub half: f64,
}

impl ArmActuator {
    /// The arm actuator `id`, driving `joint` (joint range `range`), or an error naming what
    /// the reach task cannot drive.
    pub fn new(
        model: &Model,
        id: usize,
        range: Option<(f64, f64)>,
        slide: bool,
    ) -> Result<ArmActuator, String> {
        let name = label(model, ObjType::Actuator, id, "actuator");
        let kind = ActuatorKind::of(model, id).ok_or_else(|| {
            format!(
                "{name} is neither a motor nor a position or velocity servo (the reach task needs fixed gain, no activation dynamics, and no bias or an affine one)"
            )
        })?;
        let (g, _) = model.actuator_prm(id);
        let gear = model.actuator_gear(id);
        let ctrl_range = model.ctrl_range(id);
        let span = |r: (f64, f64)| (0.5 * (r.0 + r.1), 0.5 * (r.1 - r.0));
        let (mid, half) = match kind {
            ActuatorKind::Motor | ActuatorKind::Velocity { .. } => match ctrl_range {
                Some(r) => span(r),
                None => match model.force_range(id) {
                    Some(r) => {
                        let (m, h) = span(r);
                        (m / g[0], (h / g[0]).abs())
                    }
                    None => (0.0, 1.0),
                },
            },
            ActuatorKind::Servo { .. } => {
                let step = if slide {
                    SERVO_STEP_SLIDE
                } else {
                    SERVO_STEP_HINGE
                };
                let w = match range {
                    Some((lo, hi)) => (0.5 * (hi - lo)).min(step),
                    None => step,
                };
                (0.0, w * gear.abs())
            }
        };
        if !(half.is_finite() && half > 0.0) {
            return Err(format!(
                "{name} has an empty control range (the policy's actions would not move it)"
            ));
        }
        Ok(ArmActuator {
            id,
            name,
            kind,
            gear,
            gain: g[0],
            ctrl_range,
            mid,
            half,
        })
    }

    /// The control for normalised action `a` at joint position `q`, before compensation.
    pub fn base_ctrl(&self, a: f64, q: f64) -> f64 {
        match self.kind {
            ActuatorKind::Servo { .. } => self.gear * q + a * self.half,
            _ => self.mid + a * self.half,
        }
    }

    /// The control offset that produces the generalised force `bias` on the joint.
    pub fn compensation(&self, bias: f64) -> f64 {
        match self.kind {
            ActuatorKind::Motor => bias / (self.gear * self.gain),
            ActuatorKind::Servo { kp } => bias / (self.gear * kp),
            ActuatorKind::Velocity { .. } => 0.0,
        }
    }

    /// `c` clipped into the control range.
    pub fn clip(&self, c: f64) -> f64 {
        match self.ctrl_range {
            Some((lo, hi)) => c.clamp(lo, hi),
            None => c,
        }
    }

    /// One line for the run's report.
    pub fn describe(&self, joint: &str) -> String {
        let range = match self.ctrl_range {
            Some((lo, hi)) => format!("ctrl {lo} .. {hi}"),
            None => "ctrl unlimited".into(),
        };
        let what = match self.kind {
            ActuatorKind::Motor => format!("motor, gear {}, {range}", self.gear),
            ActuatorKind::Servo { kp } => {
                format!(
                    "position servo, kp {kp}, {range}; a = ±1 moves the target ±{:.3}",
                    self.half
                )
            }
            ActuatorKind::Velocity { kv } => format!("velocity servo, kv {kv}, {range}"),
        };
        format!("{} drives {joint} ({what})", self.name)
    }
}

/// An actuator the arm does not use, held at a constant control.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Hold {
    pub id: usize,
    pub name: String,
    /// The control it is held at.
    pub ctrl: f64,
    /// Why it is not part of the arm, and where the value comes from.
    pub why: String,
}

/// The name of object `id`, or "`kind` `id`" if it has none, quoted for messages.
pub fn label(model: &Model, obj: ObjType, id: usize, kind: &str) -> String {
    let n = model.id2name(obj, id);
    match (n.is_empty(), obj) {
        (true, _) => format!("{kind} {id}"),
        // Actuators by index too: the index is the control's position in `ctrl`.
        (false, ObjType::Actuator) => format!("{kind} {id} ('{n}')"),
        (false, _) => format!("{kind} '{n}'"),
    }
}

/// The keyframe a reach task starts from: `name` if given (an error lists the model's
/// keyframes when there is no such one), else `home` if the model has it.
pub fn choose_keyframe(model: &Model, name: Option<&str>) -> Result<Option<Keyframe>, String> {
    let keys: Vec<Keyframe> = (0..model.nkey()).map(|k| model.keyframe(k)).collect();
    match name {
        Some(n) => keys
            .iter()
            .find(|k| k.name == n)
            .cloned()
            .map(Some)
            .ok_or_else(|| {
                let names: Vec<&str> = keys
                    .iter()
                    .map(|k| k.name.as_str())
                    .filter(|s| !s.is_empty())
                    .collect();
                if names.is_empty() {
                    format!(
                        "no keyframe named '{n}' (--keyframe): the model has no named keyframes"
                    )
                } else {
                    format!(
                        "no keyframe named '{n}' (--keyframe): the model has {}",
                        names.join(", ")
                    )
                }
            }),
        None => Ok(keys.into_iter().find(|k| k.name == "home")),
    }
}

/// The bodies from the tip site's body up to (not including) the world, and why no actuated
/// joint moves it when that is so.
pub fn tip_chain(model: &Model, site: usize) -> Vec<usize> {
    let mut b = model.site_bodyid(site);
    let mut out = Vec::new();
    while b != 0 {
        out.push(b);
        b = model.body_parentid(b);
    }
    out
}

/// Why a tip site has no actuated joint on its chain, for the error.
pub fn unmoved_reason(model: &Model, site: usize, chain: &[usize]) -> String {
    let site_name = label(model, ObjType::Site, site, "site");
    let body = model.site_bodyid(site);
    let why = if body == 0 {
        "it is on the world body".to_string()
    } else if model.body_mocapid(body).is_some() {
        format!(
            "it is on {}, a mocap body",
            label(model, ObjType::Body, body, "body")
        )
    } else {
        let joints: Vec<String> = chain
            .iter()
            .flat_map(|&b| {
                let first = model.body_jntadr(b);
                (first..first + model.body_jntnum(b))
                    .map(|j| label(model, ObjType::Joint, j, "joint"))
            })
            .collect();
        if joints.is_empty() {
            format!(
                "it is on {}, and no body between it and the world has a joint",
                label(model, ObjType::Body, body, "body")
            )
        } else {
            format!(
                "it is on {}, and no actuator drives the joints on its way to the world ({})",
                label(model, ObjType::Body, body, "body"),
                joints.join(", ")
            )
        }
    };
    format!(
        "no actuated joint moves the tip {site_name}: {why}. The reach task would be solved by doing nothing (choose the tool tip with --tip-site)"
    )
}

/// Reference scores of a task: the mean returns of doing nothing and of the reference
/// controller over the start states 0..[`REFERENCE_STARTS`], and the threshold between them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReferenceScores {
    pub zero_return: f64,
    pub reference_return: f64,
    pub threshold: f64,
    pub starts: u64,
    /// Joint-angle draws of the targets of those starts, and how many were rejected (pose in
    /// collision, or tip below the floor).
    pub target_draws: u64,
    pub rejected_draws: u64,
}

impl ReferenceScores {
    /// The threshold [`GAP_FRACTION`] of the way from `zero` to `reference`.
    pub fn threshold_between(zero: f64, reference: f64) -> f64 {
        zero + GAP_FRACTION * (reference - zero)
    }
}

/// Scratch and settings of the reference controller.
pub(crate) struct ReferenceScratch {
    pub m: Vec<f64>,
    pub dofs: Vec<usize>,
}

/// The reference controller's normalised action for the arm in `data` (after a forward pass
/// of the current state), with `q_err` = q* − q and `qd` the arm joints' velocities.
pub(crate) fn reference_action(
    acts: &[ArmActuator],
    data: &Data,
    q_err: &[f64],
    qd: &[f64],
    scratch: &mut ReferenceScratch,
    out: &mut [f64],
) {
    let n = acts.len();
    let w = REFERENCE_OMEGA;
    let any_motor = acts.iter().any(|a| a.kind == ActuatorKind::Motor);
    if any_motor {
        data.mass_matrix(&scratch.dofs, &mut scratch.m);
    }
    for (k, act) in acts.iter().enumerate() {
        out[k] = match act.kind {
            ActuatorKind::Servo { .. } => q_err[k] * act.gear / act.half,
            ActuatorKind::Velocity { .. } => (w * q_err[k] / act.gear - act.mid) / act.half,
            ActuatorKind::Motor => {
                let tau: f64 = (0..n)
                    .map(|c| scratch.m[k * n + c] * (w * w * q_err[c] - 2.0 * w * qd[c]))
                    .sum();
                (tau / (act.gear * act.gain) - act.mid) / act.half
            }
        }
        .clamp(-1.0, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actuator_kinds_are_read_from_gain_and_bias() {
        let xml = r#"<mujoco><compiler autolimits="true"/><worldbody><body><joint name="a" axis="0 1 0" range="-1 1"/>
          <geom size="0.1"/></body></worldbody><actuator>
          <motor joint="a" gear="2" ctrlrange="-40 40"/>
          <position joint="a" kp="300" ctrlrange="-3 3"/>
          <velocity joint="a" kv="7" ctrlrange="-2 2"/>
          <general joint="a" gainprm="500" biastype="affine" biasprm="0 -500 -20"/>
          <motor joint="a" forcerange="-8 8" forcelimited="true"/>
          <general joint="a" dyntype="filter" dynprm="0.1"/>
          </actuator></mujoco>"#;
        let m = Model::from_xml_str(xml, "kinds").unwrap();
        assert_eq!(ActuatorKind::of(&m, 0), Some(ActuatorKind::Motor));
        assert_eq!(
            ActuatorKind::of(&m, 1),
            Some(ActuatorKind::Servo { kp: 300.0 })
        );
        assert_eq!(
            ActuatorKind::of(&m, 2),
            Some(ActuatorKind::Velocity { kv: 7.0 })
        );
        assert_eq!(
            ActuatorKind::of(&m, 3),
            Some(ActuatorKind::Servo { kp: 500.0 })
        );
        assert_eq!(ActuatorKind::of(&m, 5), None);
        let r = Some((-1.0, 1.0));
        let motor = ArmActuator::new(&m, 0, r, false).unwrap();
        assert_eq!((motor.mid, motor.half), (0.0, 40.0));
        // Torque 2·40 = 80 at a = 1; compensation of a bias of 10 N·m is 10 / (2·1).
        assert_eq!(motor.base_ctrl(1.0, 0.3), 40.0);
        assert_eq!(motor.compensation(10.0), 5.0);
        let servo = ArmActuator::new(&m, 1, r, false).unwrap();
        // Target = q + a·w, w = 0.5 rad (the joint's half range is 1).
        assert_eq!(servo.half, SERVO_STEP_HINGE);
        assert_eq!(servo.base_ctrl(0.0, 0.3), 0.3);
        assert!((servo.base_ctrl(-0.5, 0.3) - 0.05).abs() < 1e-15);
        let narrow = ArmActuator::new(&m, 1, Some((-0.2, 0.2)), false).unwrap();
        assert!((narrow.half - 0.2).abs() < 1e-15);
        assert!((servo.compensation(30.0) - 0.1).abs() < 1e-15);
        assert_eq!(servo.clip(5.0), 3.0);
        // An unlimited motor spans its force range over its gain.
        let forced = ArmActuator::new(&m, 4, r, false).unwrap();
        assert_eq!((forced.mid, forced.half), (0.0, 8.0));
    }

    #[test]
    fn the_threshold_closes_the_reachers_fraction_of_the_gap() {
        let t = ReferenceScores::threshold_between(-11.875, -4.204);
        assert!((t - -6.0).abs() < 0.01, "{t}");
        let t = ReferenceScores::threshold_between(-89.216, -16.190);
        assert!((t - -33.3).abs() < 0.05, "{t}");
    }
}
