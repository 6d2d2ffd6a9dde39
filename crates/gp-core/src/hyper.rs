//! Kernel amplitude and observation noise: fixed, or fitted by maximising the marginal
//! likelihood.
//!
//! With a kernel k = a k̃ and noise σ_n², the Gram matrix is A = a K̃ + σ_n² I. For p independent
//! target columns sharing that kernel (p = n for BPG Model 1's vector integrand),
//! log L = −½ Σ_j y_jᵀ A⁻¹ y_j − (p/2) log|A| − (pM/2) log 2π.
//! When both are fitted, write σ_n² = λ a: the optimal a for fixed λ is Σ_j y_jᵀ(K̃+λI)⁻¹y_j/(pM)
//! in closed form, so only the ratio λ is searched (log grid, then golden section). Fitting both
//! makes the posterior mean exactly linear in y (so equivariant to the units of y) and the
//! variances scale with y² — the property a scale-free model asks for.
//!
//! Defaults ([`HyperSpec::default`]): amplitude fitted, noise fitted with the ratio λ = σ_n²/a
//! searched in [1e-8, 1e2].

use nalgebra::{Cholesky, DMatrix};

use crate::error::{check_finite, check_len};
use crate::GpError;

/// One hyperparameter: a fixed value, or fitted by maximum marginal likelihood.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Hyper {
    /// Use this value.
    Fixed(f64),
    /// Fit it.
    Fit,
}

/// Which hyperparameters are fixed and the search range of the fitted ones.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HyperSpec {
    /// Kernel amplitude a (> 0 when fixed).
    pub amplitude: Hyper,
    /// Observation-noise variance σ_n² (≥ 0 when fixed).
    pub noise_var: Hyper,
    /// Smallest noise-to-amplitude ratio σ_n²/a a fit may return (default 1e-8).
    pub min_noise_ratio: f64,
    /// Largest noise-to-amplitude ratio a fit may return (default 1e2).
    pub max_noise_ratio: f64,
}

impl Default for HyperSpec {
    fn default() -> Self {
        Self {
            amplitude: Hyper::Fit,
            noise_var: Hyper::Fit,
            min_noise_ratio: 1e-8,
            max_noise_ratio: 1e2,
        }
    }
}

impl HyperSpec {
    /// Both fixed.
    pub fn fixed(amplitude: f64, noise_var: f64) -> Self {
        Self {
            amplitude: Hyper::Fixed(amplitude),
            noise_var: Hyper::Fixed(noise_var),
            ..Self::default()
        }
    }

    /// Check the values once.
    pub fn validate(&self) -> Result<(), GpError> {
        if let Hyper::Fixed(a) = self.amplitude {
            crate::kernel::check_positive("amplitude", a)?;
        }
        if let Hyper::Fixed(s) = self.noise_var {
            crate::posterior::check_noise(s)?;
        }
        crate::kernel::check_positive("min_noise_ratio", self.min_noise_ratio)?;
        if !(self.max_noise_ratio.is_finite() && self.max_noise_ratio > self.min_noise_ratio) {
            return Err(GpError::InvalidParameter {
                name: "max_noise_ratio",
                value: self.max_noise_ratio,
                reason: "must be finite and > min_noise_ratio",
            });
        }
        Ok(())
    }
}

/// The hyperparameters chosen by [`fit`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Fitted {
    /// Kernel amplitude a.
    pub amplitude: f64,
    /// Observation-noise variance σ_n².
    pub noise_var: f64,
    /// log marginal likelihood at the optimum.
    pub log_marginal_likelihood: f64,
}

/// log L for A = a K̃ + σ² I and targets Y (M×p); −∞ if A is not positive definite.
pub fn log_marginal_likelihood(
    k_unit: &DMatrix<f64>,
    targets: &DMatrix<f64>,
    amplitude: f64,
    noise_var: f64,
) -> f64 {
    let m = k_unit.nrows();
    let mut a = k_unit * amplitude;
    for i in 0..m {
        a[(i, i)] += noise_var;
    }
    let Some(c) = Cholesky::new(a) else {
        return f64::NEG_INFINITY;
    };
    let l = c.unpack();
    let logdet: f64 = (0..m).map(|i| 2.0 * l[(i, i)].ln()).sum();
    let mut quad = 0.0;
    for j in 0..targets.ncols() {
        let mut b = targets.column(j).clone_owned();
        crate::posterior::forward_solve(&l, b.as_mut_slice());
        quad += b.dot(&b);
    }
    let p = targets.ncols() as f64;
    let v = -0.5 * quad - 0.5 * p * logdet - 0.5 * p * m as f64 * (2.0 * std::f64::consts::PI).ln();
    if v.is_finite() {
        v
    } else {
        f64::NEG_INFINITY
    }
}

/// Golden-section search for a maximum of `f` on the bracket [a, b] over `steps` shrinking
/// steps; returns the two final interior points with their values, `(c, f(c))` then `(d, f(d))`,
/// so that each caller keeps its own rule for choosing between them and its earlier best.
pub(crate) fn golden_section(
    mut a: f64,
    mut b: f64,
    steps: usize,
    mut f: impl FnMut(f64) -> f64,
) -> [(f64, f64); 2] {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..steps {
        if fc > fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    [(c, fc), (d, fd)]
}

/// Maximise a 1-D function on [lo, hi]: 25-point grid, then golden-section around the best.
fn maximise_1d(lo: f64, hi: f64, f: impl Fn(f64) -> f64) -> (f64, f64) {
    let n = 25;
    let h = (hi - lo) / (n - 1) as f64;
    let (mut best_t, mut best_v) = (lo, f64::NEG_INFINITY);
    for i in 0..n {
        let t = lo + h * i as f64;
        let v = f(t);
        if v > best_v {
            best_t = t;
            best_v = v;
        }
    }
    let [(c, fc), (d, fd)] = golden_section((best_t - h).max(lo), (best_t + h).min(hi), 40, &f);
    let (t, v) = if fc > fd { (c, fc) } else { (d, fd) };
    if v > best_v {
        (t, v)
    } else {
        (best_t, best_v)
    }
}

/// Choose amplitude and noise for unit-amplitude Gram matrix `k_unit` (M×M) and targets (M×p).
pub fn fit(
    k_unit: &DMatrix<f64>,
    targets: &DMatrix<f64>,
    spec: &HyperSpec,
) -> Result<Fitted, GpError> {
    spec.validate()?;
    let m = k_unit.nrows();
    check_len("hyperparameter targets", m, targets.nrows())?;
    check_finite("hyperparameter targets", targets.iter())?;
    let p = targets.ncols().max(1) as f64;
    let yy: f64 = targets.iter().map(|v| v * v).sum();
    let needs_scale = matches!(spec.amplitude, Hyper::Fit);
    if needs_scale && yy == 0.0 {
        return Err(GpError::DegenerateTargets {
            count: targets.len(),
        });
    }
    let lml = |a: f64, s: f64| log_marginal_likelihood(k_unit, targets, a, s);
    let (lo, hi) = (spec.min_noise_ratio.ln(), spec.max_noise_ratio.ln());
    let (amplitude, noise_var) = match (spec.amplitude, spec.noise_var) {
        (Hyper::Fixed(a), Hyper::Fixed(s)) => (a, s),
        (Hyper::Fit, Hyper::Fit) => {
            // Profile likelihood in the ratio λ; a(λ) = Σ y_jᵀ(K̃+λI)⁻¹y_j / (pM).
            let a_of = |lam: f64| -> Option<f64> {
                let mut a = k_unit.clone();
                for i in 0..m {
                    a[(i, i)] += lam;
                }
                let c = Cholesky::new(a)?;
                let mut q = 0.0;
                for j in 0..targets.ncols() {
                    let col = targets.column(j).clone_owned();
                    q += col.dot(&c.solve(&col));
                }
                Some((q / (p * m as f64)).max(f64::MIN_POSITIVE))
            };
            let (t, _) = maximise_1d(lo, hi, |t| {
                let lam = t.exp();
                a_of(lam).map_or(f64::NEG_INFINITY, |a| lml(a, lam * a))
            });
            let lam = t.exp();
            let a = a_of(lam).ok_or(GpError::NotPositiveDefinite {
                points: m,
                jitter: lam,
            })?;
            (a, lam * a)
        }
        (Hyper::Fit, Hyper::Fixed(s)) => {
            // Search log a around the moment estimate yᵀy/(pM · mean diag K̃).
            let kd = (k_unit.trace() / m.max(1) as f64).max(f64::MIN_POSITIVE);
            let a0 = (yy / (p * m as f64) / kd).max(f64::MIN_POSITIVE).ln();
            let (t, _) = maximise_1d(a0 - 12.0, a0 + 5.0, |t| lml(t.exp(), s));
            (t.exp(), s)
        }
        (Hyper::Fixed(a), Hyper::Fit) => {
            let (t, _) = maximise_1d(lo, hi, |t| lml(a, a * t.exp()));
            (a, a * t.exp())
        }
    };
    let v = lml(amplitude, noise_var);
    if !v.is_finite() {
        return Err(GpError::NotPositiveDefinite {
            points: m,
            jitter: noise_var,
        });
    }
    Ok(Fitted {
        amplitude,
        noise_var,
        log_marginal_likelihood: v,
    })
}
