//! # gp-core: Gaussian processes, Bayesian quadrature and active sampling
//!
//! The numerical core of Off-BPG (seed paper §3–4).
//!
//! - A GP prior f ~ GP(0, k) observed at X with noise σ_n² has posterior mean k_X(x)ᵀ C y and
//!   covariance k(x,x') − k_X(x)ᵀ C k_X(x'), C = (K + σ_n² I)⁻¹ (seed eqs. 1–2).
//! - Bayesian quadrature of ρ = ∫ f dμ: mean Z C y, covariance z0 − Z C Zᵀ, with kernel means
//!   z(x) = ∫ k(x, x') dμ(x') and z0 = ∫∫ k dμ dμ (eqs. 3–4). The variance needs no y.
//! - Bayesian policy gradient: with the Fisher kernels over the policy score u(x), ∇η = ∫ R u p
//!   is a quadrature with closed-form kernel means (Model 1: z = 1 + uᵀG⁻¹u, z0 = 1 + n;
//!   Model 2: Z = u, Z0 = G).
//! - Active sampling (Algorithm 1): choose x minimising V(x), the variance after adding x,
//!   by projected steepest descent with analytic gradients inside a trust region.
//!
//! Modules by role:
//! - [`measure`]: [`GaussianMeasure`] N(μ, diag σ²).
//! - [`kernel`]: the [`Kernel`] / [`KernelMean`] traits, [`SquaredExponential`] and its
//!   Bayes–Hermite kernel means, [`SeUnderGaussian`].
//! - [`fisher`]: the [`ScoreMap`] trait, [`ParameterSpaceScore`], [`QuadraticFisher`],
//!   [`LinearFisher`].
//! - [`posterior`]: [`GpPosterior`] on an incrementally updated Cholesky factor with jitter
//!   retries.
//! - [`quadrature`]: [`Quadrature`] ([`SeQuadrature`], [`BpgModel1`], [`BpgModel2`]).
//! - [`hyper`]: amplitude and noise, fixed or by maximum marginal likelihood ([`HyperSpec`]).
//! - [`sampler`]: [`VarianceObjective`], [`SamplerConfig`] → [`ActiveSampler`], [`Pick`].
//! - [`three_level`]: [`ThreeLevelSampler`], discrete picks in {−a, 0, a}^d whose std scores
//!   vary from coordinate to coordinate (the box's corners make them all equal).
//! - [`start`]: BQ over the product measure N(ε) × p(start state): [`StartModel2`], BPG Model 2
//!   with a start-state baseline and start factor, closed form for a uniform box
//!   ([`StartMeasure`], [`StartKernel`]), and the sampler's objective at a chosen start.
//! - [`herd`]: [`StartHerd`], one start state per batch chosen among draws by the quadrature
//!   variance of the integral over the start distribution (kernel herding).
//! - [`whitened`]: [`WhitenedModel1`], BPG Model 1 of parameter-space exploration on whitened
//!   scores, O(M n + M²) per sampler evaluation.
//! - [`gradient_bq`]: BQ of the policy gradient ∇_m ∫ f dN(m, S) with an SE kernel over
//!   controller parameters and its GIBO-style trace acquisition ([`GradientBq`], [`fit_se`]).
//!
//! Defaults: GP noise and kernel amplitude are whatever the caller passes; [`HyperSpec::default`]
//! fits both by maximum marginal likelihood with σ_n²/a in [1e-8, 1e2]; jitter retries start at
//! 1e-10 · mean diagonal ([`JitterPolicy::default`]); the sampler uses 6 starts, ≤ 60 descent
//! steps and a trust region of 3 standard deviations ([`SamplerConfig::default`]).
//!
//! Everything is concrete `f64` with nalgebra `DVector`/`DMatrix` at the boundaries; randomness
//! is injected (`&mut impl Rng`).

pub mod error;
pub mod fisher;
pub mod gradient_bq;
pub mod herd;
pub mod hyper;
pub mod kernel;
pub mod measure;
pub mod posterior;
pub mod quadrature;
pub mod sampler;
pub mod start;
pub mod three_level;
pub mod whitened;

#[cfg(test)]
mod testutil;

pub use error::GpError;
pub use fisher::{FisherPoint, LinearFisher, ParameterSpaceScore, QuadraticFisher, ScoreMap};
pub use gradient_bq::{fit_se, GradientBq, SeFit, SeHyperSpec};
pub use herd::StartHerd;
pub use hyper::{Fitted, Hyper, HyperSpec};
pub use kernel::{Kernel, KernelMean, SeUnderGaussian, SquaredExponential};
pub use measure::GaussianMeasure;
pub use posterior::{GpPosterior, JitterPolicy};
pub use quadrature::{BpgModel1, BpgModel2, Quadrature, SeQuadrature};
pub use sampler::{ActiveSampler, Pick, SamplerConfig, VarianceObjective};
pub use start::{StartFactor, StartKernel, StartMeasure, StartModel2};
pub use three_level::ThreeLevelSampler;
pub use whitened::WhitenedModel1;
