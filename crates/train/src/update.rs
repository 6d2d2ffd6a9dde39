//! Policy updates: the seed paper's plain step and the natural-gradient step of fixed KL.
//!
//! - Plain: θ ← θ + α g.
//! - Natural: θ ← θ + √(2δ) G⁻¹g / √(gᵀ G⁻¹ g), so that the quadratic KL estimate
//!   ½ Δθᵀ G Δθ equals δ. It does not depend on the scale of g, which makes it the default with
//!   standardised returns.
//!
//! - Natural-BQ: the natural step with KL δ q/(q + e), q = gᵀG⁻¹g and e the posterior's
//!   expected squared error of g in the same metric ([`Estimate::error_sq`]): a trust region
//!   sized by the Bayesian-quadrature uncertainty, which the fixed-KL step ignores.
//!
//! Every std is kept at or above its floor after the step.

use crate::config::UpdateRule;
use crate::estimator::Estimate;
use policy::PolicyState;

/// The step Δθ of an estimate (zeros for a zero or non-finite gradient).
pub fn step(rule: UpdateRule, est: &Estimate, step_size: f64, kl: f64) -> Vec<f64> {
    if est.direct {
        return est.gradient.clone();
    }
    let g = &est.gradient;
    match (rule, &est.natural) {
        (UpdateRule::Natural | UpdateRule::NaturalBq, Some(nat)) => {
            let quad: f64 = g.iter().zip(nat).map(|(a, b)| a * b).sum();
            if !(quad.is_finite() && quad > 1e-300) {
                return vec![0.0; g.len()];
            }
            let kl = match (rule, est.error_sq) {
                (UpdateRule::NaturalBq, Some(e)) if e.is_finite() && e >= 0.0 => {
                    kl * quad / (quad + e)
                }
                _ => kl,
            };
            let scale = (2.0 * kl).sqrt() / quad.sqrt();
            nat.iter().map(|v| scale * v).collect()
        }
        _ => g.iter().map(|v| step_size * v).collect(),
    }
}

/// The estimate restricted to the mean parameters (the first `n` of θ): the std components of
/// g and G⁻¹g are zeroed (G is block-diagonal between mean and std for both exploration modes,
/// so this is the natural gradient of the mean alone).
pub fn mean_only(est: &Estimate, n: usize) -> Estimate {
    let mut e = est.clone();
    e.gradient.iter_mut().skip(n).for_each(|v| *v = 0.0);
    if let Some(nat) = e.natural.as_mut() {
        nat.iter_mut().skip(n).for_each(|v| *v = 0.0);
    }
    e
}

/// Apply an estimate to the policy; returns the step taken.
pub fn apply(
    policy: &mut PolicyState,
    rule: UpdateRule,
    est: &Estimate,
    step_size: f64,
    kl: f64,
    min_std: f64,
    adapt_std: bool,
) -> Vec<f64> {
    let d = if adapt_std || est.direct {
        step(rule, est, step_size, kl)
    } else {
        step(rule, &mean_only(est, policy.n_weights()), step_size, kl)
    };
    policy.step(&d, min_std);
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy::FisherOp;

    #[test]
    fn natural_step_has_the_requested_kl() {
        let p = PolicyState::parameter(1, 3, 0.4);
        let op = FisherOp::parameter(&p.std());
        let g = vec![1.0, -2.0, 0.5, 0.3, 0.1, -0.2];
        let est = Estimate {
            natural: Some(op.solve(&g)),
            gradient: g.clone(),
            bq_variance: None,
            error_sq: None,
            direct: false,
        };
        for kl in [0.01, 0.2] {
            let d = step(UpdateRule::Natural, &est, 1.0, kl);
            // ½ dᵀ G d with G = diag(1/s², 2)
            let s = p.std();
            let half_quad: f64 = 0.5
                * (0..3)
                    .map(|j| d[j] * d[j] / (s[j] * s[j]) + 2.0 * d[3 + j] * d[3 + j])
                    .sum::<f64>();
            assert!(
                (half_quad - kl).abs() < 1e-12 * kl.max(1.0),
                "{half_quad} vs {kl}"
            );
            // invariant to the scale of g
            let est2 = Estimate {
                gradient: g.iter().map(|v| 1e4 * v).collect(),
                natural: est
                    .natural
                    .as_ref()
                    .map(|n| n.iter().map(|v| 1e4 * v).collect()),
                ..est.clone()
            };
            let d2 = step(UpdateRule::Natural, &est2, 1.0, kl);
            for (a, b) in d.iter().zip(&d2) {
                assert!((a - b).abs() < 1e-12);
            }
        }
        let plain = step(UpdateRule::Plain, &est, 0.5, 0.1);
        assert_eq!(plain, g.iter().map(|v| 0.5 * v).collect::<Vec<_>>());
    }

    #[test]
    fn natural_bq_step_shrinks_the_kl_by_the_signal_fraction() {
        let p = PolicyState::parameter(1, 2, 0.5);
        let op = FisherOp::parameter(&p.std());
        let g = vec![0.4, -1.0, 0.2, 0.1];
        let nat = op.solve(&g);
        let q: f64 = g.iter().zip(&nat).map(|(a, b)| a * b).sum();
        let kl_of = |d: &[f64]| {
            let s = p.std();
            0.5 * (0..2)
                .map(|j| d[j] * d[j] / (s[j] * s[j]) + 2.0 * d[2 + j] * d[2 + j])
                .sum::<f64>()
        };
        let mut est = Estimate {
            natural: Some(nat),
            gradient: g,
            bq_variance: Some(0.5),
            error_sq: Some(0.0),
            direct: false,
        };
        let fixed = step(UpdateRule::Natural, &est, 1.0, 0.1);
        assert_eq!(step(UpdateRule::NaturalBq, &est, 1.0, 0.1), fixed);
        for e in [0.5 * q, 3.0 * q] {
            est.error_sq = Some(e);
            let d = step(UpdateRule::NaturalBq, &est, 1.0, 0.1);
            let want = 0.1 * q / (q + e);
            assert!((kl_of(&d) - want).abs() < 1e-12, "{} vs {want}", kl_of(&d));
            // same direction as the fixed-KL step
            let ratio = d[0] / fixed[0];
            for (a, b) in d.iter().zip(&fixed) {
                assert!((a - ratio * b).abs() < 1e-12);
            }
        }
        // no posterior (mc): the fixed-KL step
        est.error_sq = None;
        assert_eq!(step(UpdateRule::NaturalBq, &est, 1.0, 0.1), fixed);
    }
}
