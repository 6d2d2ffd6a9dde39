//! Gaussian policies for Bayesian policy gradients: sampling, log-densities, score functions
//! u = ∇_θ log p and analytic Fisher information G = E[u uᵀ] (design notes §3–5).
//!
//! Placeholder docs; see the module docs of each policy.

mod bandit;
mod error;
mod linear;
mod parameter;
#[cfg(test)]
mod testutil;

pub use bandit::GaussianBandit;
pub use error::{PolicyError, Result};
pub use linear::{linear_act, LinearGaussian};
pub use parameter::ParameterGaussian;

/// Default floor on standard deviations of [`LinearGaussian`] and [`ParameterGaussian`].
pub const DEFAULT_MIN_STD: f64 = 1e-3;

/// ½ ln(2π).
pub(crate) const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;
