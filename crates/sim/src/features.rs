//! Feature maps φ(s) for linear policies a = W φ(s).

/// Which feature map (a serialisable choice for configs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureKind {
    /// φ = (observation, 1).
    RawBias,
    /// Reacher only: φ = (Jᵀ(q)(target − tip)/L², q̇/10, 1), see [`FeatureMap::ReacherJacobian`].
    JacobianTranspose,
    /// Reacher only: φ = (q* − q, q̇/10, 1) with q* the inverse-kinematics solution for the
    /// target, see [`FeatureMap::ReacherJointServo`].
    JointServo,
}

impl std::str::FromStr for FeatureKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "raw-bias" => Ok(FeatureKind::RawBias),
            "jacobian-transpose" => Ok(FeatureKind::JacobianTranspose),
            "joint-servo" => Ok(FeatureKind::JointServo),
            other => Err(format!(
                "unknown feature map '{other}' (expected raw-bias, jacobian-transpose or joint-servo)"
            )),
        }
    }
}

/// A feature map, computed from the observation alone.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum FeatureMap {
    /// φ = (s, 1): the raw observation and a bias.
    RawBias { obs_dim: usize },
    /// Reacher: φ = (Jᵀ(q) e / L², q̇ / 10, 1), 5-D, with e = target − tip, J the planar
    /// fingertip Jacobian of the two-link arm with link lengths `l1`, `l2` (read from the model)
    /// and L = l1 + l2. A linear policy on it expresses Jacobian-transpose PD control
    /// a = k Jᵀe − d q̇; the scalings keep good weights of order one (|Jᵀe|/L² ≤ |e|/L).
    /// Everything comes from the reacher observation: cos/sin of both joint angles (q1 is the
    /// elbow angle relative to the first link), q̇ and tip − target.
    ReacherJacobian { l1: f64, l2: f64 },
    /// Reacher: φ = (q0* − q0, q1* − q1, q̇0/10, q̇1/10, 1), 5-D, where q* solves the two-link
    /// inverse kinematics for the target (of the two solutions, the one nearest to the current
    /// joint angles, see [`reacher_ik_nearest`]; targets out of reach clamp to the stretched or
    /// folded arm) and q0* − q0 is wrapped into (−π, π].
    /// A linear policy on it is a joint-space PD servo; unlike Jacobian-transpose control it
    /// does not stall near the stretched (singular) arm where every episode starts.
    ReacherJointServo { l1: f64, l2: f64 },
    /// Reach tasks with `joints` actuated joints: φ = (q* − q, q̇/10, 1), 2n + 1 values, where q*
    /// is the numerical IK solution the environment puts in its observation (see
    /// [`crate::tasks`]). A linear policy on it is a joint-space PD servo towards q*.
    ReachJointServo { joints: usize },
}

impl FeatureMap {
    /// Length of φ.
    pub fn dim(&self) -> usize {
        match self {
            FeatureMap::RawBias { obs_dim } => obs_dim + 1,
            FeatureMap::ReacherJacobian { .. } | FeatureMap::ReacherJointServo { .. } => 5,
            FeatureMap::ReachJointServo { joints } => 2 * joints + 1,
        }
    }

    /// Observation length the map reads.
    pub fn obs_dim(&self) -> usize {
        match self {
            FeatureMap::RawBias { obs_dim } => *obs_dim,
            FeatureMap::ReacherJacobian { .. } | FeatureMap::ReacherJointServo { .. } => 10,
            FeatureMap::ReachJointServo { joints } => 3 * joints + 6,
        }
    }

    /// Which kind this is.
    pub fn kind(&self) -> FeatureKind {
        match self {
            FeatureMap::RawBias { .. } => FeatureKind::RawBias,
            FeatureMap::ReacherJacobian { .. } => FeatureKind::JacobianTranspose,
            FeatureMap::ReacherJointServo { .. } | FeatureMap::ReachJointServo { .. } => {
                FeatureKind::JointServo
            }
        }
    }

    /// Writes φ(obs) into `out` (length [`FeatureMap::dim`]).
    ///
    /// # Panics
    /// If `obs` or `out` is shorter than the map needs (a programming error: dimensions come
    /// from the same task).
    pub fn compute(&self, obs: &[f64], out: &mut [f64]) {
        match *self {
            FeatureMap::RawBias { obs_dim } => {
                out[..obs_dim].copy_from_slice(&obs[..obs_dim]);
                out[obs_dim] = 1.0;
            }
            FeatureMap::ReacherJacobian { l1, l2 } => {
                let (c1, c2, s1, s2) = (obs[0], obs[1], obs[2], obs[3]);
                let (c12, s12) = (c1 * c2 - s1 * s2, s1 * c2 + c1 * s2);
                // e = target − tip = −(tip − target).
                let (ex, ey) = (-obs[8], -obs[9]);
                let inv_l2 = 1.0 / ((l1 + l2) * (l1 + l2));
                // J = [[−l1 s1 − l2 s12, −l2 s12], [l1 c1 + l2 c12, l2 c12]].
                out[0] = ((-l1 * s1 - l2 * s12) * ex + (l1 * c1 + l2 * c12) * ey) * inv_l2;
                out[1] = (-l2 * s12 * ex + l2 * c12 * ey) * inv_l2;
                out[2] = obs[6] * 0.1;
                out[3] = obs[7] * 0.1;
                out[4] = 1.0;
            }
            FeatureMap::ReacherJointServo { l1, l2 } => {
                let (q0, q1) = (obs[2].atan2(obs[0]), obs[3].atan2(obs[1]));
                let [q0s, q1s] = reacher_ik_nearest(l1, l2, [obs[4], obs[5]], [q0, q1]);
                out[0] = wrap_angle(q0s - q0);
                out[1] = q1s - q1;
                out[2] = obs[6] * 0.1;
                out[3] = obs[7] * 0.1;
                out[4] = 1.0;
            }
            FeatureMap::ReachJointServo { joints: n } => {
                out[..n].copy_from_slice(&obs[2 * n + 6..3 * n + 6]);
                for k in 0..n {
                    out[n + k] = obs[n + k] * 0.1;
                }
                out[2 * n] = 1.0;
            }
        }
    }

    /// φ(obs) as a new vector.
    pub fn features(&self, obs: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.dim()];
        self.compute(obs, &mut out);
        out
    }
}

/// Both solutions of the planar two-link inverse kinematics for the fingertip at `target`
/// (link lengths `l1`, `l2`; q1 is the elbow angle relative to the first link): elbow
/// `+acos c` first, then `−acos c`. A target out of reach clamps `c` to ±1 (stretched or folded
/// arm pointing at the target), where the two coincide.
pub fn reacher_ik_solutions(l1: f64, l2: f64, target: [f64; 2]) -> [[f64; 2]; 2] {
    let [tx, ty] = target;
    let c = ((tx * tx + ty * ty - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
    let bearing = ty.atan2(tx);
    let elbow = c.acos();
    [elbow, -elbow].map(|q1s| [bearing - (l2 * q1s.sin()).atan2(l1 + l2 * q1s.cos()), q1s])
}

/// Squared joint-space distance from `q` to `qs`, the base angle wrapped (it turns freely), the
/// elbow not (it is limited to less than ±π).
pub fn reacher_joint_distance2(q: [f64; 2], qs: [f64; 2]) -> f64 {
    wrap_angle(qs[0] - q[0]).powi(2) + (qs[1] - q[1]).powi(2)
}

/// The inverse-kinematics solution nearest to the current joint angles `q`
/// ([`reacher_joint_distance2`]); on a tie the `+acos` elbow.
pub fn reacher_ik_nearest(l1: f64, l2: f64, target: [f64; 2], q: [f64; 2]) -> [f64; 2] {
    let [a, b] = reacher_ik_solutions(l1, l2, target);
    if reacher_joint_distance2(q, b) < reacher_joint_distance2(q, a) {
        b
    } else {
        a
    }
}

/// Wraps an angle into (−π, π].
pub fn wrap_angle(x: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let y = x.rem_euclid(TAU);
    if y > PI {
        y - TAU
    } else {
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Reacher observation at angles q with target t, from the planar forward kinematics.
    fn obs(l1: f64, l2: f64, q0: f64, q1: f64, t: [f64; 2], qd: [f64; 2]) -> Vec<f64> {
        let tip = [
            l1 * q0.cos() + l2 * (q0 + q1).cos(),
            l1 * q0.sin() + l2 * (q0 + q1).sin(),
        ];
        vec![
            q0.cos(),
            q1.cos(),
            q0.sin(),
            q1.sin(),
            t[0],
            t[1],
            qd[0],
            qd[1],
            tip[0] - t[0],
            tip[1] - t[1],
        ]
    }

    proptest! {
        #[test]
        fn wrap_angle_lands_in_half_open_interval_and_keeps_the_angle(x in -50.0f64..50.0) {
            let y = wrap_angle(x);
            prop_assert!(y > -std::f64::consts::PI - 1e-12 && y <= std::f64::consts::PI + 1e-12);
            prop_assert!(((x - y) / std::f64::consts::TAU - ((x - y) / std::f64::consts::TAU).round()).abs() < 1e-9);
        }

        #[test]
        fn joint_servo_is_zero_exactly_when_the_target_is_on_the_tip(
            q0 in -3.0f64..3.0, q1 in 0.05f64..3.0, side in proptest::bool::ANY,
        ) {
            let (l1, l2) = (0.1, 0.11);
            let q1 = if side { q1 } else { -q1 };
            let fm = FeatureMap::ReacherJointServo { l1, l2 };
            let o = obs(l1, l2, q0, q1, [0.0, 0.0], [0.3, -0.2]);
            // Target on the fingertip.
            let (tx, ty) = (o[8], o[9]);
            let o = obs(l1, l2, q0, q1, [tx, ty], [0.3, -0.2]);
            let phi = fm.features(&o);
            prop_assert!(phi[0].abs() < 1e-7 && phi[1].abs() < 1e-7, "{:?}", phi);
            prop_assert_eq!((phi[2], phi[3], phi[4]), (0.3 * 0.1, -0.2 * 0.1, 1.0));
        }

        #[test]
        fn jacobian_transpose_features_equal_jt_times_error(
            q0 in -3.0f64..3.0, q1 in -3.0f64..3.0, tx in -0.2f64..0.2, ty in -0.2f64..0.2,
        ) {
            let (l1, l2) = (0.1, 0.11);
            let o = obs(l1, l2, q0, q1, [tx, ty], [0.0, 0.0]);
            let phi = FeatureMap::ReacherJacobian { l1, l2 }.features(&o);
            // Central differences of the forward kinematics.
            let h = 1e-6;
            let tip = |a: f64, b: f64| [l1 * a.cos() + l2 * (a + b).cos(), l1 * a.sin() + l2 * (a + b).sin()];
            let e = [-o[8], -o[9]];
            let big = (l1 + l2) * (l1 + l2);
            for j in 0..2 {
                let (p, m) = if j == 0 { (tip(q0 + h, q1), tip(q0 - h, q1)) } else { (tip(q0, q1 + h), tip(q0, q1 - h)) };
                let jt_e = ((p[0] - m[0]) * e[0] + (p[1] - m[1]) * e[1]) / (2.0 * h);
                prop_assert!((phi[j] - jt_e / big).abs() < 1e-7);
            }
        }
    }

    proptest! {
        #[test]
        fn both_ik_solutions_put_the_tip_on_a_reachable_target(
            r in 0.02f64..0.2, bearing in -3.1f64..3.1,
        ) {
            let (l1, l2) = (0.1, 0.11);
            let t = [r * bearing.cos(), r * bearing.sin()];
            for [a, b] in reacher_ik_solutions(l1, l2, t) {
                let tip = [l1 * a.cos() + l2 * (a + b).cos(), l1 * a.sin() + l2 * (a + b).sin()];
                prop_assert!((tip[0] - t[0]).abs() < 1e-12 && (tip[1] - t[1]).abs() < 1e-12);
            }
        }

        #[test]
        fn joint_servo_targets_the_solution_of_smallest_wrapped_distance(
            q0 in -6.0f64..6.0, q1 in -3.0f64..3.0, r in 0.02f64..0.2, bearing in -3.1f64..3.1,
        ) {
            let (l1, l2) = (0.1, 0.11);
            let t = [r * bearing.cos(), r * bearing.sin()];
            let sols = reacher_ik_solutions(l1, l2, t);
            let o = obs(l1, l2, q0, q1, t, [0.0, 0.0]);
            let phi = FeatureMap::ReacherJointServo { l1, l2 }.features(&o);
            // The features' target is q + Δq (Δq0 wrapped) and must be the nearest solution.
            let (q0w, q1w) = (o[2].atan2(o[0]), o[3].atan2(o[1]));
            let chosen = [q0w + phi[0], q1w + phi[1]];
            let d = |s: [f64; 2]| reacher_joint_distance2([q0w, q1w], s);
            let best = sols.iter().copied().fold(f64::INFINITY, |m, s| m.min(d(s)));
            prop_assert!((d(chosen) - best).abs() < 1e-9, "{chosen:?} {sols:?}");
            prop_assert!(sols.iter().any(|s| wrap_angle(s[0] - chosen[0]).abs() < 1e-9
                && (s[1] - chosen[1]).abs() < 1e-9));
        }
    }

    #[test]
    fn nearest_ik_takes_either_elbow_and_not_the_side_of_the_current_one() {
        let (l1, l2) = (0.1, 0.11);
        let fm = FeatureMap::ReacherJointServo { l1, l2 };
        let t = [0.05, 0.12];
        let [plus, minus] = reacher_ik_solutions(l1, l2, t);
        assert!(plus[1] > 0.5 && minus[1] < -0.5, "{plus:?} {minus:?}");
        // Start next to each solution, with the elbow barely on the other side of zero: the
        // old "same side as the current elbow" rule would pick the far solution both times.
        for (near, start_elbow) in [(plus, -0.01), (minus, 0.01)] {
            let q0 = near[0] + 0.02;
            let o = obs(l1, l2, q0, start_elbow, t, [0.0, 0.0]);
            let phi = fm.features(&o);
            let chosen = [q0 + phi[0], start_elbow + phi[1]];
            assert!(
                (chosen[1] - near[1]).abs() < 1e-12
                    && wrap_angle(chosen[0] - near[0]).abs() < 1e-12,
                "start elbow {start_elbow}: chose {chosen:?}, nearest {near:?}"
            );
        }
        // The base angle is compared wrapped: q0 = near + 2π is as near as q0 = near.
        let q0 = plus[0] + std::f64::consts::TAU + 0.02;
        let phi = fm.features(&obs(l1, l2, q0, 0.3, t, [0.0, 0.0]));
        assert!((phi[0] + 0.02).abs() < 1e-9 && (0.3 + phi[1] - plus[1]).abs() < 1e-12);
        // Out of reach: both solutions coincide (stretched arm towards the target).
        let [a, b] = reacher_ik_solutions(l1, l2, [0.5, 0.0]);
        assert_eq!(a, b);
        assert_eq!(a, [0.0, 0.0]);
    }

    #[test]
    fn raw_bias_appends_one_and_kinds_parse() {
        let fm = FeatureMap::RawBias { obs_dim: 3 };
        assert_eq!(fm.features(&[1.0, 2.0, 3.0]), vec![1.0, 2.0, 3.0, 1.0]);
        assert_eq!(fm.kind(), FeatureKind::RawBias);
        assert_eq!(
            "joint-servo".parse::<FeatureKind>(),
            Ok(FeatureKind::JointServo)
        );
        assert!("nope"
            .parse::<FeatureKind>()
            .unwrap_err()
            .contains("raw-bias"));
    }
}
