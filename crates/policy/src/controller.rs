//! Controller classes: how a weight vector w and the features φ(s_t) of step t become an action.
//!
//! Parameter-space exploration draws w ~ N(m, diag s²) once per episode, so the score
//! u = (ε/s, ε² − 1) and the Fisher G = diag(1/s², 2) do not depend on the controller: any
//! deterministic map from (w, φ, t) to an action can be learned with the same estimators. The
//! classes here (`--policy`) are, with W the act_dim × feat_dim servo gains (row-major, the
//! layout of [`crate::linear_act`]) and b_j the bound of action j:
//!
//! | class | action a_j (before the task clips it) | weights |
//! |---|---|---|
//! | `linear` | (W φ)_j | A·F |
//! | `tanh-servo` | b_j tanh((W φ)_j / b_j) | A·F |
//! | `gain-schedule:K` | ((W_0 + Σ_k ψ_k(τ) W_k) φ)_j | A·F·(K + 1) |
//! | `mlp:H` | (W φ)_j + (V tanh(U φ + c))_j | A·F + H·(F + 1) + A·H |
//! | `diagonal-servo` | k_j φ_j + d_j φ_{A+j} + c_j φ_{F−1} | 3·A |
//!
//! - `tanh-servo` is the linear servo near zero (slope 1) that saturates smoothly at the bound
//!   instead of being clipped, so gains that would only clip pay less control cost.
//! - `gain-schedule:K` is a movement-primitive gain schedule: K normalised Gaussian bumps in the
//!   phase τ = t/(T − 1) (ProMP-style, Σ_k ψ_k = 1, centres k/(K − 1), width 1/(K − 1)) scale K
//!   extra copies of the servo gains. Since φ ends with the constant 1, its bias column is a
//!   time-varying feed-forward on top of the servo; with W_k = 0 it is the linear servo.
//! - `mlp:H` is the linear servo plus one tanh hidden layer of H units (U: H × F, biases c,
//!   output V: A × H). W and V start at 0 (the class starts as the zero servo); U starts at a
//!   fixed, deterministic, non-symmetric value (see [`ControllerClass::initial_mean`]), because a
//!   hidden layer whose units start equal gets equal gradients and stays symmetric.
//! - `diagonal-servo` is the joint servo with each joint on its own features: on the joint-servo
//!   features φ = (q* − q, q̇/10, 1) (F = 2A + 1), action j reads only its joint's position
//!   error, its joint's velocity and the bias, with gains (k_j, d_j, c_j). It is `linear` with
//!   the cross-joint gains held at zero: 3A weights instead of A(2A + 1) (6 against 10 on the
//!   reacher, 21 against 105 on a 7-joint arm), so a batch of a few rollouts spans more of the
//!   gradient.
//!
//! Weight layout (row-major blocks, in this order): `linear`/`tanh-servo`: W;
//! `gain-schedule:K`: W_0, W_1, …, W_K; `mlp:H`: W, U, c, V; `diagonal-servo`: (k_j, d_j, c_j)
//! per action j.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::PolicyError;

/// Which controller class (`--policy`). Serialised as its command-line name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum ControllerClass {
    /// a = W φ.
    #[default]
    Linear,
    /// a = b ⊙ tanh(W φ / b).
    TanhServo,
    /// a = (W_0 + Σ_k ψ_k(t/(T − 1)) W_k) φ with `basis` = K normalised RBFs in time.
    GainSchedule { basis: usize },
    /// a = W φ + V tanh(U φ + c) with `hidden` = H units.
    Mlp { hidden: usize },
    /// a_j = k_j φ_j + d_j φ_{A+j} + c_j φ_{F−1} on joint-servo features (F = 2A + 1).
    DiagonalServo,
}

/// Default number of time bumps of `gain-schedule`.
pub const DEFAULT_SCHEDULE_BASIS: usize = 3;
/// Default hidden width of `mlp`.
pub const DEFAULT_MLP_HIDDEN: usize = 8;

impl ControllerClass {
    /// The names the command line accepts (with the optional `:N`).
    pub const KNOWN: &'static str =
        "linear, tanh-servo, gain-schedule[:K], mlp[:H], diagonal-servo";

    /// Number of weights w for `act_dim` actions and `feat_dim` features, `usize::MAX` where
    /// the count overflows (no weight vector has that length, so a length check against it
    /// fails; [`ControllerClass::checked_n_weights`] tells the two apart).
    pub fn n_weights(self, act_dim: usize, feat_dim: usize) -> usize {
        self.checked_n_weights(act_dim, feat_dim)
            .unwrap_or(usize::MAX)
    }

    /// [`ControllerClass::n_weights`], or None where the count overflows `usize`.
    pub fn checked_n_weights(self, act_dim: usize, feat_dim: usize) -> Option<usize> {
        let af = act_dim.checked_mul(feat_dim)?;
        match self {
            ControllerClass::Linear | ControllerClass::TanhServo => Some(af),
            ControllerClass::GainSchedule { basis } => af.checked_mul(basis.checked_add(1)?),
            ControllerClass::Mlp { hidden } => af
                .checked_add(hidden.checked_mul(feat_dim.checked_add(1)?)?)?
                .checked_add(act_dim.checked_mul(hidden)?),
            ControllerClass::DiagonalServo => act_dim.checked_mul(3),
        }
    }

    /// The feature count the class needs for `act_dim` actions, if it needs one:
    /// `diagonal-servo` reads the joint-servo layout, 2A + 1 features.
    pub fn required_features(self, act_dim: usize) -> Option<usize> {
        match self {
            ControllerClass::DiagonalServo => Some(2 * act_dim + 1),
            _ => None,
        }
    }

    /// Whether the class is the plain linear servo a = W φ (every class but `diagonal-servo`
    /// starts its weights with such a W, see the layout above).
    pub fn is_linear(self) -> bool {
        self == ControllerClass::Linear
    }

    /// The initial mean m of the search distribution: zero, except the hidden layer U of `mlp`,
    /// which starts at U_hk = cos(1 + 7h + 3k)·√(3/F) (entries in ±√(3/F), deterministic and
    /// different for every unit) with biases c = 0.
    pub fn initial_mean(self, act_dim: usize, feat_dim: usize) -> Vec<f64> {
        let mut m = vec![0.0; self.n_weights(act_dim, feat_dim)];
        if let ControllerClass::Mlp { hidden } = self {
            let o = act_dim * feat_dim;
            let scale = (3.0 / feat_dim as f64).sqrt();
            for h in 0..hidden {
                for k in 0..feat_dim {
                    m[o + h * feat_dim + k] = (1.0 + 7.0 * h as f64 + 3.0 * k as f64).cos() * scale;
                }
            }
        }
        m
    }

    /// The command-line name (`gain-schedule:3`, `mlp:8`, ...).
    pub fn name(self) -> String {
        match self {
            ControllerClass::Linear => "linear".into(),
            ControllerClass::TanhServo => "tanh-servo".into(),
            ControllerClass::GainSchedule { basis } => format!("gain-schedule:{basis}"),
            ControllerClass::Mlp { hidden } => format!("mlp:{hidden}"),
            ControllerClass::DiagonalServo => "diagonal-servo".into(),
        }
    }
}

impl fmt::Display for ControllerClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name())
    }
}

impl FromStr for ControllerClass {
    type Err = PolicyError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let unknown = || PolicyError::UnknownName {
            what: "policy class",
            name: s.to_string(),
            known: ControllerClass::KNOWN,
        };
        let (head, size) = match s.split_once(':') {
            Some((h, n)) => {
                let n: usize = n.parse().map_err(|_| unknown())?;
                if n == 0 {
                    return Err(PolicyError::ZeroDimension {
                        name: "policy class size (the N of class:N)",
                    });
                }
                (h, Some(n))
            }
            None => (s, None),
        };
        match (head, size) {
            ("linear", None) => Ok(ControllerClass::Linear),
            ("tanh-servo", None) => Ok(ControllerClass::TanhServo),
            ("diagonal-servo", None) => Ok(ControllerClass::DiagonalServo),
            ("gain-schedule", n) => Ok(ControllerClass::GainSchedule {
                basis: n.unwrap_or(DEFAULT_SCHEDULE_BASIS),
            }),
            ("mlp", n) => Ok(ControllerClass::Mlp {
                hidden: n.unwrap_or(DEFAULT_MLP_HIDDEN),
            }),
            _ => Err(unknown()),
        }
    }
}

impl TryFrom<String> for ControllerClass {
    type Error = PolicyError;
    fn try_from(s: String) -> Result<Self, PolicyError> {
        s.parse()
    }
}

impl From<ControllerClass> for String {
    fn from(c: ControllerClass) -> String {
        c.name()
    }
}

/// A controller class bound to a task's shape: what turns (w, φ(s_t), t) into an action.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlLaw {
    class: ControllerClass,
    act_dim: usize,
    feat_dim: usize,
    horizon: usize,
    /// b_j = max(|low_j|, |high_j|) (only `tanh-servo` uses it).
    bound: Vec<f64>,
}

impl ControlLaw {
    /// The law of `class` for `act_dim` actions bounded by `bound` (length act_dim, each
    /// finite and > 0), `feat_dim` features (2·act_dim + 1 for `diagonal-servo`) and episodes of
    /// `horizon` steps.
    pub fn new(
        class: ControllerClass,
        act_dim: usize,
        feat_dim: usize,
        horizon: usize,
        bound: &[f64],
    ) -> Result<Self, PolicyError> {
        for (name, v) in [
            ("act_dim", act_dim),
            ("feat_dim", feat_dim),
            ("horizon", horizon),
        ] {
            if v == 0 {
                return Err(PolicyError::ZeroDimension { name });
            }
        }
        crate::error::check_len("bound", act_dim, bound.len())?;
        if let Some(f) = class.required_features(act_dim) {
            crate::error::check_len(
                "diagonal-servo's features (joint errors, joint velocities, bias)",
                f,
                feat_dim,
            )?;
        }
        if let Some(index) = bound.iter().position(|b| !(b.is_finite() && *b > 0.0)) {
            return Err(PolicyError::NonPositiveStd {
                name: "action bound",
                index,
                value: bound[index],
            });
        }
        Ok(ControlLaw {
            class,
            act_dim,
            feat_dim,
            horizon,
            bound: bound.to_vec(),
        })
    }

    /// The class.
    pub fn class(&self) -> ControllerClass {
        self.class
    }

    /// Number of weights the law reads.
    pub fn n_weights(&self) -> usize {
        self.class.n_weights(self.act_dim, self.feat_dim)
    }

    /// The K normalised time bumps ψ_k(t/(T − 1)) of `gain-schedule:K` at step `t` into `out`
    /// (length K, sums to 1).
    pub fn schedule_basis(basis: usize, t: usize, horizon: usize, out: &mut [f64]) {
        let tau = if horizon > 1 {
            (t.min(horizon - 1)) as f64 / (horizon - 1) as f64
        } else {
            0.0
        };
        if basis == 1 {
            out[0] = 1.0;
            return;
        }
        let width = 1.0 / (basis - 1) as f64;
        let mut total = 0.0;
        for (k, o) in out.iter_mut().enumerate() {
            let z = (tau - k as f64 * width) / width;
            *o = (-0.5 * z * z).exp();
            total += *o;
        }
        out.iter_mut().for_each(|o| *o /= total);
    }

    /// The action at step `t` for weights `w` and features `phi` into `out` (length act_dim).
    ///
    /// # Panics
    /// If a length differs from the law's shape (a programming error: every length comes from
    /// the same task).
    pub fn act(&self, w: &[f64], phi: &[f64], t: usize, out: &mut [f64]) {
        let (a, f) = (self.act_dim, self.feat_dim);
        assert_eq!(
            w.len(),
            self.n_weights(),
            "ControlLaw::act: w has wrong length"
        );
        assert_eq!(phi.len(), f, "ControlLaw::act: phi has wrong length");
        assert_eq!(out.len(), a, "ControlLaw::act: out has wrong length");
        let af = a * f;
        if self.class == ControllerClass::DiagonalServo {
            for (j, (o, g)) in out.iter_mut().zip(w.chunks_exact(3)).enumerate() {
                *o = g[0] * phi[j] + g[1] * phi[a + j] + g[2] * phi[f - 1];
            }
            return;
        }
        crate::linear_act(&w[..af], phi, out);
        match self.class {
            // diagonal-servo has returned above.
            ControllerClass::Linear | ControllerClass::DiagonalServo => {}
            ControllerClass::TanhServo => {
                for (o, b) in out.iter_mut().zip(&self.bound) {
                    *o = b * (*o / b).tanh();
                }
            }
            ControllerClass::GainSchedule { basis } => {
                let mut psi = vec![0.0; basis];
                Self::schedule_basis(basis, t, self.horizon, &mut psi);
                let mut extra = vec![0.0; a];
                for (k, p) in psi.iter().enumerate() {
                    let block = &w[af * (k + 1)..af * (k + 2)];
                    crate::linear_act(block, phi, &mut extra);
                    for (o, e) in out.iter_mut().zip(&extra) {
                        *o += p * e;
                    }
                }
            }
            ControllerClass::Mlp { hidden } => {
                let u = &w[af..af + hidden * f];
                let c = &w[af + hidden * f..af + hidden * (f + 1)];
                let v = &w[af + hidden * (f + 1)..];
                let mut z = vec![0.0; hidden];
                crate::linear_act(u, phi, &mut z);
                for (zh, ch) in z.iter_mut().zip(c) {
                    *zh = (*zh + ch).tanh();
                }
                let mut extra = vec![0.0; a];
                crate::linear_act(v, &z, &mut extra);
                for (o, e) in out.iter_mut().zip(&extra) {
                    *o += e;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_close, mc_check_score};
    use crate::{linear_act, ParameterGaussian};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const A: usize = 2;
    const F: usize = 5;
    const T: usize = 50;

    fn law(class: ControllerClass) -> ControlLaw {
        ControlLaw::new(class, A, F, T, &[1.0, 0.5]).unwrap()
    }

    fn random(n: usize, seed: u64, scale: f64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-scale..scale)).collect()
    }

    #[test]
    fn names_round_trip_and_bad_names_are_refused() {
        for c in [
            ControllerClass::Linear,
            ControllerClass::TanhServo,
            ControllerClass::GainSchedule { basis: 4 },
            ControllerClass::Mlp { hidden: 6 },
            ControllerClass::DiagonalServo,
        ] {
            assert_eq!(c.name().parse::<ControllerClass>().unwrap(), c);
            let json = serde_json::to_string(&c).unwrap();
            assert_eq!(json, format!("\"{}\"", c.name()));
            assert_eq!(serde_json::from_str::<ControllerClass>(&json).unwrap(), c);
        }
        assert_eq!(
            "gain-schedule".parse::<ControllerClass>().unwrap(),
            ControllerClass::GainSchedule {
                basis: DEFAULT_SCHEDULE_BASIS
            }
        );
        for bad in ["mlp:0", "mlp:x", "linear:2", "diagonal-servo:2", "rbf", ""] {
            let e = bad.parse::<ControllerClass>().unwrap_err().to_string();
            assert!(!e.is_empty(), "{bad}");
        }
        let e = "quadratic"
            .parse::<ControllerClass>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("quadratic") && e.contains("tanh-servo"), "{e}");
        assert!(serde_json::from_str::<ControllerClass>("\"mlp:0\"").is_err());
    }

    #[test]
    fn weight_counts_follow_the_layout() {
        assert_eq!(ControllerClass::Linear.n_weights(A, F), 10);
        assert_eq!(ControllerClass::TanhServo.n_weights(A, F), 10);
        assert_eq!(
            ControllerClass::GainSchedule { basis: 3 }.n_weights(A, F),
            40
        );
        assert_eq!(
            ControllerClass::Mlp { hidden: 8 }.n_weights(A, F),
            10 + 48 + 16
        );
        assert_eq!(ControllerClass::DiagonalServo.n_weights(A, F), 6);
        assert_eq!(ControllerClass::DiagonalServo.n_weights(7, 15), 21);
        assert_eq!(
            ControllerClass::Linear.checked_n_weights(usize::MAX, 2),
            None
        );
        assert_eq!(
            ControllerClass::Mlp { hidden: usize::MAX }.checked_n_weights(1, 1),
            None
        );
        for c in [
            ControllerClass::Linear,
            ControllerClass::GainSchedule { basis: 2 },
            ControllerClass::Mlp { hidden: 3 },
            ControllerClass::DiagonalServo,
        ] {
            assert_eq!(c.initial_mean(A, F).len(), c.n_weights(A, F));
        }
    }

    #[test]
    fn bad_shapes_are_errors() {
        assert!(ControlLaw::new(ControllerClass::Linear, 0, F, T, &[]).is_err());
        assert!(ControlLaw::new(ControllerClass::Linear, A, F, 0, &[1.0, 1.0]).is_err());
        assert!(ControlLaw::new(ControllerClass::Linear, A, F, T, &[1.0]).is_err());
        assert!(matches!(
            ControlLaw::new(ControllerClass::TanhServo, A, F, T, &[1.0, 0.0]),
            Err(PolicyError::NonPositiveStd { index: 1, .. })
        ));
        // diagonal-servo reads 2A + 1 features: 5 for two actions, not 4 or 6.
        for f in [4, 6] {
            assert!(matches!(
                ControlLaw::new(ControllerClass::DiagonalServo, A, f, T, &[1.0, 1.0]),
                Err(PolicyError::LengthMismatch { expected: 5, got, .. }) if got == f
            ));
        }
        assert!(ControlLaw::new(ControllerClass::DiagonalServo, A, F, T, &[1.0, 1.0]).is_ok());
    }

    /// diagonal-servo is the linear servo whose W holds each action's gains on its own joint's
    /// error and velocity and on the bias, and zeros across joints.
    #[test]
    fn diagonal_servo_is_the_linear_servo_without_cross_joint_gains() {
        for (a, seed) in [(2usize, 21u64), (7, 22)] {
            let f = 2 * a + 1;
            let c = ControllerClass::DiagonalServo;
            let w = random(c.n_weights(a, f), seed, 1.0);
            let mut full = vec![0.0; a * f];
            for j in 0..a {
                full[j * f + j] = w[3 * j];
                full[j * f + a + j] = w[3 * j + 1];
                full[j * f + f - 1] = w[3 * j + 2];
            }
            let l = ControlLaw::new(c, a, f, T, &vec![1.0; a]).unwrap();
            for t in [0, T - 1] {
                let phi = random(f, seed + 10 + t as u64, 1.0);
                let (mut want, mut got) = (vec![0.0; a], vec![0.0; a]);
                linear_act(&full, &phi, &mut want);
                l.act(&w, &phi, t, &mut got);
                assert_close(&got, &want, 1e-14, "diagonal servo");
            }
            // Each action moves with its own joint's features only.
            let mut phi = vec![0.0; f];
            phi[a - 1] = 1.0;
            let mut out = vec![0.0; a];
            l.act(&w, &phi, 0, &mut out);
            assert_eq!(out[a - 1], w[3 * (a - 1)]);
            assert!(out[..a - 1].iter().all(|o| *o == 0.0), "{out:?}");
        }
    }

    #[test]
    fn every_class_is_the_linear_servo_at_its_linear_part() {
        let phi = random(F, 1, 1.0);
        let w = random(A * F, 2, 0.01);
        let mut want = [0.0; A];
        linear_act(&w, &phi, &mut want);
        for c in [
            ControllerClass::Linear,
            ControllerClass::GainSchedule { basis: 3 },
            ControllerClass::Mlp { hidden: 4 },
        ] {
            let mut full = vec![0.0; c.n_weights(A, F)];
            full[..A * F].copy_from_slice(&w);
            let mut got = [0.0; A];
            for t in [0, 17, T - 1] {
                law(c).act(&full, &phi, t, &mut got);
                assert_close(&got, &want, 1e-15, &c.name());
            }
        }
        // tanh-servo: b tanh(x/b) = x − x³/(3b²) + …, slope 1 at 0.
        let mut got = [0.0; A];
        law(ControllerClass::TanhServo).act(&w, &phi, 0, &mut got);
        for (j, b) in [1.0f64, 0.5].into_iter().enumerate() {
            let cubic = want[j].powi(3) / (3.0 * b * b);
            assert!((got[j] - (want[j] - cubic)).abs() <= 1e-3 * cubic.abs() + 1e-18);
        }
    }

    #[test]
    fn tanh_servo_saturates_at_the_bound_and_is_odd() {
        let l = law(ControllerClass::TanhServo);
        let phi = [1.0, 0.0, 0.0, 0.0, 0.0];
        let mut out = [0.0; A];
        let mut w = vec![0.0; A * F];
        w[0] = 40.0;
        w[F] = -40.0;
        l.act(&w, &phi, 0, &mut out);
        assert!(
            (out[0] - 1.0).abs() < 1e-12 && (out[1] + 0.5).abs() < 1e-12,
            "{out:?}"
        );
        w[0] = 0.7;
        w[F] = 0.3;
        l.act(&w, &phi, 0, &mut out);
        assert!((out[0] - 0.7f64.tanh()).abs() < 1e-15);
        assert!((out[1] - 0.5 * (0.3f64 / 0.5).tanh()).abs() < 1e-15);
        assert!(
            out[0] < 0.7 && out[1] < 0.3,
            "tanh shrinks towards the bound"
        );
    }

    #[test]
    fn schedule_basis_is_a_partition_of_unity_peaking_at_its_centres() {
        for k in [1usize, 2, 3, 6] {
            let mut psi = vec![0.0; k];
            for t in 0..T {
                ControlLaw::schedule_basis(k, t, T, &mut psi);
                assert!((psi.iter().sum::<f64>() - 1.0).abs() < 1e-12);
                assert!(psi.iter().all(|p| *p > 0.0));
            }
            ControlLaw::schedule_basis(k, 0, T, &mut psi);
            let first = psi[0];
            assert!(psi.iter().all(|p| *p <= first));
            ControlLaw::schedule_basis(k, T - 1, T, &mut psi);
            assert!(psi.iter().all(|p| *p <= psi[k - 1]));
        }
    }

    #[test]
    fn gain_schedule_matches_the_time_varying_gain_matrix() {
        let k = 3;
        let c = ControllerClass::GainSchedule { basis: k };
        let w = random(c.n_weights(A, F), 3, 1.0);
        let phi = random(F, 4, 1.0);
        let l = law(c);
        let mut psi = vec![0.0; k];
        for t in [0, 10, 25, 49] {
            ControlLaw::schedule_basis(k, t, T, &mut psi);
            // W(t) = W_0 + Σ ψ_k W_k, built entry by entry.
            let mut wt = w[..A * F].to_vec();
            for (b, p) in psi.iter().enumerate() {
                for i in 0..A * F {
                    wt[i] += p * w[A * F * (b + 1) + i];
                }
            }
            let (mut want, mut got) = ([0.0; A], [0.0; A]);
            linear_act(&wt, &phi, &mut want);
            l.act(&w, &phi, t, &mut got);
            assert_close(&got, &want, 1e-13, "gain schedule");
        }
        // Equal schedule blocks C act like W_0 + C at every step (Σ ψ = 1).
        let mut w2 = w.clone();
        let cblock = w[A * F..2 * A * F].to_vec();
        for b in 1..=k {
            w2[A * F * b..A * F * (b + 1)].copy_from_slice(&cblock);
        }
        let sum: Vec<f64> = (0..A * F).map(|i| w[i] + cblock[i]).collect();
        let (mut want, mut got) = ([0.0; A], [0.0; A]);
        linear_act(&sum, &phi, &mut want);
        for t in [0, 31] {
            l.act(&w2, &phi, t, &mut got);
            assert_close(&got, &want, 1e-13, "constant schedule");
        }
    }

    #[test]
    fn mlp_matches_its_formula() {
        let h = 3;
        let c = ControllerClass::Mlp { hidden: h };
        let w = random(c.n_weights(A, F), 5, 1.0);
        let phi = random(F, 6, 1.0);
        let mut got = [0.0; A];
        law(c).act(&w, &phi, 7, &mut got);
        let af = A * F;
        for j in 0..A {
            let mut a: f64 = (0..F).map(|k| w[j * F + k] * phi[k]).sum();
            for u in 0..h {
                let pre: f64 =
                    (0..F).map(|k| w[af + u * F + k] * phi[k]).sum::<f64>() + w[af + h * F + u];
                a += w[af + h * (F + 1) + j * h + u] * pre.tanh();
            }
            assert!((got[j] - a).abs() < 1e-13, "{j}: {} vs {a}", got[j]);
        }
        // The initial mean: W = V = 0 (the zero servo), U with distinct rows.
        let m = c.initial_mean(A, F);
        let mut out = [1.0; A];
        law(c).act(&m, &phi, 0, &mut out);
        assert_eq!(out, [0.0; A]);
        let rows: Vec<&[f64]> = (0..h).map(|u| &m[af + u * F..af + (u + 1) * F]).collect();
        assert!(rows[0] != rows[1] && rows[1] != rows[2]);
        assert!(m[af..af + h * F]
            .iter()
            .all(|v| v.abs() <= (3.0 / F as f64).sqrt()));
    }

    /// Exploring any class's weights in parameter space keeps the search distribution's score
    /// and Fisher: E[u] = 0 and E[u uᵀ] = diag(1/s², 2) at the class's dimension.
    #[test]
    fn parameter_score_and_fisher_hold_at_the_class_dimension() {
        let c = ControllerClass::GainSchedule { basis: 2 };
        let d = c.n_weights(1, 3);
        let mean = c.initial_mean(1, 3);
        let std: Vec<f64> = (0..d).map(|i| 0.2 + 0.1 * i as f64).collect();
        let p = ParameterGaussian::new(&mean, &std).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        mc_check_score(
            60_000,
            &p.fisher(),
            || p.score(p.sample(&mut rng).as_slice()),
            "gain-schedule parameter score",
        );
    }
}
