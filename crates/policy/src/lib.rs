//! Gaussian policies for Bayesian policy gradients: sampling, log-densities, score functions
//! u(x) = ∇_θ log p(x; θ), their Jacobians in x, and analytic Fisher information
//! G = E[u uᵀ] (design notes §3–5).
//!
//! Bayesian policy gradient needs only the policy's side of the path likelihood: the dynamics
//! cancel out of the score, and the quadratic/linear Fisher kernels of gp-core are built from u
//! and G. Every policy here has `E[u] = 0` and `E[u uᵀ] = G`, which the tests check by Monte Carlo.
//!
//! # The three policies
//!
//! | type | samples | θ (in this order) | score u | Fisher G |
//! |---|---|---|---|---|
//! | [`GaussianBandit`] | a ~ N(μ, σ²) | (μ, σ) | ((a − μ)/σ², ((a − μ)² − σ²)/σ³) | diag(1/σ², 2/σ²) |
//! | [`LinearGaussian`] | a = W φ(s) + σ ⊙ ε each step | (W row-major, log σ) | ε_j φ_k/σ_j, ε_j² − 1 | per state: (φφᵀ)/σ_j² blocks, 2 |
//! | [`ParameterGaussian`] | w = m + s ⊙ ε once per episode | (m, log s) | (w − m)/s², (w − m)²/s² − 1 | diag(1/s², 2) |
//!
//! ε ~ N(0, I) throughout.
//!
//! ## Gaussian bandit (seed §5)
//! The paper's 1-D example. θ = (μ, σ) with σ itself a parameter, so a plain gradient step can
//! ask for σ ≤ 0; [`GaussianBandit::set_params`] refuses that with
//! [`PolicyError::NonPositiveStd`] and leaves the policy unchanged, so the experiment can count
//! the run as diverged. `score_jacobian(a)` = du/da = (1/σ², 2(a − μ)/σ³) is what the active
//! sampler needs when it moves the action.
//!
//! ## Action-space linear-Gaussian
//! π(a | s) = N(W φ(s), diag σ²), W of shape act_dim × feat_dim. θ has length
//! act_dim·feat_dim + act_dim: θ[j·feat_dim + k] = W_jk, then θ[act_dim·feat_dim + j] = log σ_j.
//! The per-step score is accumulated in place ([`LinearGaussian::add_score`]):
//! ∂/∂W_jk = ε_j φ_k/σ_j, ∂/∂log σ_j = ε_j² − 1, using the *sampled, unclipped* noise (the
//! environment may clip the action; the score is of the distribution that was sampled). The path
//! score is Σ_t of these. [`LinearGaussian::add_fisher`] adds the per-state Fisher information
//! F(s) (block diagonal: (φφᵀ)/σ_j² for row j of W, 2 for log σ_j); the path Fisher is
//! E[Σ_t F(s_t)], estimated by averaging over sampled paths. Hot-path methods take slices and
//! do not allocate.
//!
//! ## Parameter-space exploration (PGPE-style)
//! Once per episode draw w ~ N(m, diag s²) and run the deterministic controller a = W(w) φ(s)
//! ([`linear_act`], same row-major layout as the W block above). θ = (m, log s), length 2·dim.
//! The score depends on w only, so the learner may choose w (or ε = (w − m)/s) freely: it has
//! [`ParameterGaussian::score_jacobian_w`] and [`ParameterGaussian::score_jacobian_eps`] for
//! the active sampler and the cheap diagonal natural gradient
//! [`ParameterGaussian::natural_gradient`] G⁻¹ g = (s² ⊙ g_m, g_log s / 2).
//!
//! ## The learner's policy
//! [`PolicyState`] is what the training loop updates: θ for parameter or action exploration
//! (and ARS's feature normaliser), the controller of an episode, and, through [`FisherOp`], the
//! scores, whitened scores and Fisher solves the estimators need. It implements the [`Policy`]
//! trait, behind which other controller classes plug in; its score formulas are the ones of
//! [`ParameterGaussian`] and [`LinearGaussian`] (one implementation each).
//!
//! ## Controller classes
//! Parameter exploration learns any deterministic controller a = f(w, φ(s_t), t): the score and
//! Fisher are those of the search distribution over w. [`ControllerClass`] names the classes
//! (`linear`, `tanh-servo`, `gain-schedule:K`, `mlp:H`) and [`ControlLaw`] binds one to a task's
//! shape (see the [`controller`] module).
//!
//! ## Floors and validation
//! Constructors and `set_params` check lengths and finiteness once; hot-path methods on slices
//! then only `assert!` lengths (a mismatch is a programming error; see each `# Panics`).
//! [`LinearGaussian`] and [`ParameterGaussian`] keep every standard deviation ≥ `min_std`
//! (default [`DEFAULT_MIN_STD`], change with `with_min_std`): `set_params` raises any log σ below
//! ln(min_std) to it, so an update can never make σ zero.
//!
//! ## Serialisation
//! All three types implement serde `Serialize`/`Deserialize` (for checkpoints). Deserialising
//! validates exactly like the constructors, so a corrupt checkpoint is an error, not a policy
//! with σ ≤ 0. Serialised fields: bandit `{mu, sigma}`; linear
//! `{act_dim, feat_dim, w (row-major), log_std, min_std}`; parameter `{mean, log_std, min_std}`.
//! For bit-exact round trips through JSON, serde_json needs its `float_roundtrip` feature
//! (without it the parser may be 1 ulp off).
//!
//! ```
//! use policy::{ParameterGaussian, GaussianBandit};
//! use rand::SeedableRng;
//!
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
//! let bandit = GaussianBandit::new(0.0, 3.0)?;
//! let a = bandit.sample(&mut rng);
//! let u = bandit.score(a);
//! assert_eq!(u.len(), 2);
//! assert_eq!(bandit.fisher()[(1, 1)], 2.0 / 9.0);
//!
//! // Controller with 1 action and 3 features, s = 0.5 on every weight.
//! let pgpe = ParameterGaussian::isotropic(&[0.0; 3], 0.5)?;
//! let w = pgpe.sample(&mut rng);
//! let mut action = [0.0];
//! ParameterGaussian::act(w.as_slice(), &[1.0, 0.2, -0.3], &mut action);
//! let step = pgpe.natural_gradient(pgpe.score(w.as_slice()).as_slice());
//! assert_eq!(step.len(), pgpe.n_params());
//! # Ok::<(), policy::PolicyError>(())
//! ```

mod bandit;
pub mod controller;
mod error;
pub mod fisher_op;
mod learner;
mod linear;
mod parameter;
#[cfg(test)]
mod testutil;

pub use bandit::GaussianBandit;
pub use controller::{ControlLaw, ControllerClass};
pub use error::{PolicyError, Result};
pub use fisher_op::{action_score, feature_gram, parameter_score, parameter_whitened, FisherOp};
pub use learner::{Exploration, Normaliser, Policy, PolicyState};
pub use linear::{linear_act, LinearGaussian};
pub use parameter::ParameterGaussian;

/// Default floor on the standard deviations of [`LinearGaussian`] and [`ParameterGaussian`].
pub const DEFAULT_MIN_STD: f64 = 1e-3;

/// ½ ln(2π).
pub(crate) const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

#[cfg(test)]
mod tests {
    #[test]
    fn half_ln_2pi_constant() {
        assert!((super::HALF_LN_2PI - 0.5 * (2.0 * std::f64::consts::PI).ln()).abs() < 1e-16);
    }
}
