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
//! How the std moves is a second choice ([`StdRule`]): with the mean in the same step (`score`),
//! or by the mean steps' path length (`path`, [`path_std_step`]).
//!
//! Every std is kept at or above its floor after the step.

use serde::{Deserialize, Serialize};

use crate::bounds::{self, MAX_KL, MAX_SCALE};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::estimator::Estimate;
use crate::vocab::{StdRule, UpdateRule};
use policy::PolicyState;

/// How a gradient method turns its estimate into a step, and how its exploration std moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UpdateSettings {
    /// The step rule (`--update`).
    #[serde(rename = "update")]
    pub rule: UpdateRule,
    /// Plain-step size α.
    pub step_size: f64,
    /// KL bound δ of the natural step.
    pub kl: f64,
    /// Initial exploration std (s or σ); the path rule never widens a std beyond it.
    pub init_std: f64,
    /// Floor of every exploration std (keeps σ strictly positive).
    pub min_std: f64,
    /// Keep the exploration std fixed: only the mean moves, and the whole KL budget of a
    /// natural step goes to it.
    pub fixed_std: bool,
    /// How the std is learned when it is: from the estimate's std components (`score`) or by
    /// the mean steps' path length (`path`).
    pub std_rule: StdRule,
    /// Momentum β of the natural step: the step follows an exponential average, with weight
    /// β on the past, of the batches' unit natural gradients ([`with_momentum`]); 0 takes each
    /// batch's own direction.
    #[serde(default)]
    pub momentum: f64,
}

impl UpdateSettings {
    /// The natural step with the task's KL, step size and initial std; the std learned from
    /// the scores, floored at 10⁻³.
    pub fn of_task(d: &EnvDefaults) -> Self {
        UpdateSettings {
            rule: UpdateRule::Natural,
            step_size: d.step_size,
            kl: d.kl,
            init_std: d.init_std,
            min_std: 1e-3,
            fixed_std: false,
            std_rule: StdRule::Score,
            momentum: 0.0,
        }
    }

    /// Both bounds of every number, and a floor at or below the initial std.
    pub fn validate(&self) -> Result<(), TrainError> {
        bounds::positive("--step-size", self.step_size, MAX_SCALE)?;
        bounds::positive("--kl", self.kl, MAX_KL)?;
        bounds::positive("--init-std", self.init_std, MAX_SCALE)?;
        bounds::positive("--min-std", self.min_std, MAX_SCALE)?;
        if !(0.0..1.0).contains(&self.momentum) {
            return Err(TrainError::invalid(
                "--momentum",
                self.momentum,
                "must be at least 0 and below 1",
            ));
        }
        if self.min_std > self.init_std {
            return Err(TrainError::invalid(
                "--min-std",
                self.min_std,
                format!("must not exceed --init-std {}", self.init_std),
            ));
        }
        Ok(())
    }

    /// Apply an estimate to the policy with these settings (see [`apply`]); `memory` is the
    /// momentum's average ([`with_momentum`]).
    pub fn apply(
        &self,
        policy: &mut PolicyState,
        est: &Estimate,
        path: &mut Vec<f64>,
        memory: &mut Vec<f64>,
    ) {
        let averaged;
        let est = if self.momentum > 0.0 && !est.direct {
            averaged = with_momentum(memory, est, self.momentum);
            &averaged
        } else {
            est
        };
        apply(
            policy,
            self.rule,
            est,
            self.step_size,
            self.kl,
            self.min_std,
            !self.fixed_std,
            self.std_rule,
            path,
            self.init_std,
        );
    }
}

/// The flags of [`UpdateSettings`] (`train` and `compare`).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Policy update (off-bpg, bpg, mc, off-bpg-se)")]
pub struct UpdateArgs {
    /// Policy update: natural (fixed-KL natural-gradient step), natural-bq (KL sized by the
    /// BQ posterior: δ q/(q + e), e the expected squared error of g) or plain (θ += α g)
    /// [default: natural].
    #[arg(long, value_name = "RULE")]
    pub update: Option<UpdateRule>,
    /// KL bound δ of the natural step [default: per task and method: pendulum 1 (off-bpg 2,
    /// bpg 0.5), reacher 0.1 (off-bpg and bpg 0.3 at thresholds up to −5 and 0.2 above,
    /// off-bpg-se 0.3 up to −5 and 0.05 above), arm7 1 (off-bpg and bpg 2, off-bpg-se 0.1),
    /// reach 0.3 (off-bpg 2, bpg and mc 1)].
    #[arg(long, value_name = "NATS")]
    pub kl: Option<f64>,
    /// Step size α of the plain step [default: per task].
    #[arg(long, value_name = "ALPHA")]
    pub step_size: Option<f64>,
    /// Initial exploration std (s or σ) [default: per task and method: pendulum 0.5
    /// (bpg 0.7, off-bpg-se 1), reacher 0.3, arm7 0.3 (off-bpg, bpg and mc 0.7), reach 0.3
    /// (off-bpg 0.7, mc 0.5)].
    #[arg(long, value_name = "STD")]
    pub init_std: Option<f64>,
    /// Floor of every exploration std [default: 0.001].
    #[arg(long, value_name = "STD")]
    pub min_std: Option<f64>,
    /// Keep the exploration std fixed (only the mean is learned).
    #[arg(long)]
    pub fixed_std: bool,
    /// Momentum β of the natural step, in [0, 1): the step follows an exponential average of
    /// the batches' unit natural gradients, with weight β on the past, so that the start
    /// states of several batches average out of each direction [default: 0].
    #[arg(long, value_name = "BETA")]
    pub momentum: Option<f64>,
    /// How the std is learned: score (from the estimate's std components, with the mean) or
    /// path (the whole step to the mean, the std by the mean steps' path length, as CMA-ES's
    /// step-size control) [default: score].
    #[arg(long, value_name = "score|path")]
    pub std_rule: Option<StdRule>,
}

/// The step Δθ of an estimate (zeros for a zero or non-finite gradient).
pub fn step(rule: UpdateRule, est: &Estimate, step_size: f64, kl: f64) -> Vec<f64> {
    if est.direct {
        return est.gradient.clone();
    }
    let g = &est.gradient;
    match (rule, &est.natural, est.fisher_norm_sq()) {
        (UpdateRule::Natural | UpdateRule::NaturalBq, Some(nat), Some(quad)) => {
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

/// The estimate whose gradient and natural gradient are the momentum's averages: each batch's
/// pair (g, G⁻¹g) enters divided by its Fisher norm √(gᵀG⁻¹g), so every batch weighs the same
/// whatever the scale of its returns, and `memory` (both averages, g's first) becomes
/// β·memory + (1 − β)·(g, G⁻¹g)/√(gᵀG⁻¹g). An empty `memory`, or one of another length, starts
/// at zero, so the first step is the batch's own. The expected squared error is divided by the
/// same norm. An estimate without a metric or with a zero gradient is returned as it is, and
/// leaves `memory` alone.
pub fn with_momentum(memory: &mut Vec<f64>, est: &Estimate, beta: f64) -> Estimate {
    let (Some(nat), Some(q)) = (&est.natural, est.fisher_norm_sq()) else {
        return est.clone();
    };
    if !(q.is_finite() && q > 1e-300) {
        return est.clone();
    }
    let k = est.gradient.len();
    if memory.len() != 2 * k {
        memory.clear();
        memory.resize(2 * k, 0.0);
    }
    let unit = q.sqrt().recip();
    for (m, v) in memory.iter_mut().zip(est.gradient.iter().chain(nat)) {
        *m = beta * *m + (1.0 - beta) * unit * v;
    }
    let mut e = est.clone();
    e.gradient = memory[..k].to_vec();
    e.natural = Some(memory[k..].to_vec());
    e.error_sq = est.error_sq.map(|x| x / q);
    e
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

/// Rate c of the path-length std rule: the weight of the newest step in the path, and the
/// log-std change per unit of (‖p‖² − 1)/2. With c = 0.3 a path of steps that keep their
/// direction widens the std by up to e^0.7 per update and one that reverses every step narrows
/// it by e^−0.12 per update; uncorrelated steps leave it unchanged on average.
pub const PATH_RATE: f64 = 0.3;

/// The path-length std rule (cumulative step-size adaptation) for the mean step `dm` taken at
/// stds `std`: p ← (1 − c) p + √(c(2 − c)) v with v = (dm ⊘ s)/‖dm ⊘ s‖, then the change of every
/// log s, c (‖p‖² − 1)/2. Under unit steps of independent random directions E‖p‖² = 1 once the
/// path has filled, so the rule has no drift without a signal; an empty `path` starts at zero
/// and `path` is resized to the mean's length. A zero step leaves path and std alone (0 returned).
pub fn path_std_step(path: &mut Vec<f64>, dm: &[f64], std: &[f64]) -> f64 {
    let c = PATH_RATE;
    path.resize(dm.len(), 0.0);
    let z: Vec<f64> = dm.iter().zip(std).map(|(d, s)| d / s).collect();
    let norm = z.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 0.0) {
        return 0.0;
    }
    let gain = (c * (2.0 - c)).sqrt() / norm;
    for (p, v) in path.iter_mut().zip(&z) {
        *p = (1.0 - c) * *p + gain * v;
    }
    let sq: f64 = path.iter().map(|v| v * v).sum();
    0.5 * c * (sq - 1.0)
}

/// Apply an estimate to the policy; returns the step taken (mean and log-std components).
/// `path` is the path-length rule's state (untouched by the other rules), which also keeps
/// every std at or below `max_std` (the initial std): where the return is flat, as when every
/// action saturates, steps keep their direction and the path alone would widen the search
/// without bound.
#[allow(clippy::too_many_arguments)]
pub fn apply(
    policy: &mut PolicyState,
    rule: UpdateRule,
    est: &Estimate,
    step_size: f64,
    kl: f64,
    min_std: f64,
    adapt_std: bool,
    std_rule: StdRule,
    path: &mut Vec<f64>,
    max_std: f64,
) -> Vec<f64> {
    let n = policy.n_weights();
    let path_rule = adapt_std && std_rule == StdRule::Path && !est.direct && n > 0;
    let mut d = if (adapt_std && !path_rule) || est.direct {
        step(rule, est, step_size, kl)
    } else {
        step(rule, &mean_only(est, n), step_size, kl)
    };
    if path_rule && d.len() > n {
        let dlog = path_std_step(path, &d[..n], &policy.std());
        let cap = max_std.ln();
        for (v, ls) in d.iter_mut().skip(n).zip(&policy.log_std) {
            *v = dlog.min(cap - ls);
        }
    }
    policy.step(&d, min_std);
    d
}

/// Apply an estimate that is the step itself (ARS): the mean moves by it; there are no stds.
pub fn apply_direct(policy: &mut PolicyState, est: &Estimate) {
    debug_assert!(est.direct && policy.log_std.is_empty());
    policy.step(&est.gradient, 1e-3);
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy::FisherOp;

    fn estimate(op: &FisherOp, g: &[f64]) -> Estimate {
        Estimate {
            natural: Some(op.solve(g)),
            gradient: g.to_vec(),
            bq_variance: None,
            error_sq: Some(2.0),
            return_mean: None,
            direct: false,
        }
    }

    /// ½ dᵀ G d with G = diag(1/s², 2) (parameter exploration).
    fn half_quad(d: &[f64], s: &[f64]) -> f64 {
        let n = s.len();
        0.5 * (0..n)
            .map(|j| d[j] * d[j] / (s[j] * s[j]) + 2.0 * d[n + j] * d[n + j])
            .sum::<f64>()
    }

    #[test]
    fn momentum_averages_unit_natural_gradients_and_keeps_the_steps_kl() {
        let p = PolicyState::parameter(1, 3, 0.4);
        let op = FisherOp::parameter(&p.std());
        let g1 = [1.0, -2.0, 0.5, 0.3, 0.1, -0.2];
        // a second batch: the same signal in the first weight, noise of the other sign elsewhere
        let g2 = [1.0, 2.0, -0.5, -0.3, 0.1, 0.2];
        let (e1, e2) = (estimate(&op, &g1), estimate(&op, &g2));
        let kl = 0.1;
        let mut memory = Vec::new();
        // the first step, from an empty memory, is the batch's own
        let a = with_momentum(&mut memory, &e1, 0.5);
        assert_eq!(memory.len(), 12);
        let (own, first) = (
            step(UpdateRule::Natural, &e1, 1.0, kl),
            step(UpdateRule::Natural, &a, 1.0, kl),
        );
        for (x, y) in own.iter().zip(&first) {
            assert!((x - y).abs() < 1e-12, "{own:?} vs {first:?}");
        }
        // the second: (1 − β)(β u1 + u2), each u the batch's pair over its Fisher norm;
        // the pair's expected squared error over its own norm
        let b = with_momentum(&mut memory, &e2, 0.5);
        let q = |e: &Estimate| e.fisher_norm_sq().unwrap();
        let (q1, q2) = (q(&e1), q(&e2));
        for j in 0..6 {
            let want = 0.25 * g1[j] / q1.sqrt() + 0.5 * g2[j] / q2.sqrt();
            assert!((b.gradient[j] - want).abs() < 1e-12);
        }
        assert!((b.error_sq.unwrap() - 2.0 / q2).abs() < 1e-12);
        // the noise of the other weights partly cancels: the first weight's share of the step
        // grows against the batch's own step
        let d = step(UpdateRule::Natural, &b, 1.0, kl);
        let alone = step(UpdateRule::Natural, &e2, 1.0, kl);
        let share = |d: &[f64]| d[0].abs() / d.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(share(&d) > 1.5 * share(&alone), "{d:?} vs {alone:?}");
        // in a fixed metric the averaged step keeps the KL bound
        assert!((half_quad(&d, &p.std()) - kl).abs() < 1e-12);
        // each batch enters by its direction alone: a batch 10⁴ times as large moves the
        // average exactly as much
        let mut scaled = Vec::new();
        with_momentum(&mut scaled, &e1, 0.5);
        let big: Vec<f64> = g2.iter().map(|v| 1e4 * v).collect();
        with_momentum(&mut scaled, &estimate(&op, &big), 0.5);
        for (x, y) in scaled.iter().zip(&memory) {
            assert!((x - y).abs() < 1e-12 * x.abs().max(1.0));
        }
        // a zero gradient leaves the memory alone
        let before = memory.clone();
        with_momentum(&mut memory, &estimate(&op, &[0.0; 6]), 0.5);
        assert_eq!(memory, before);
    }

    #[test]
    fn momentum_outside_zero_to_one_is_refused_by_name() {
        let mut u = UpdateSettings::of_task(&crate::tasks::task("reacher").unwrap().defaults);
        for bad in [-0.1, 1.0, f64::NAN] {
            u.momentum = bad;
            let e = u.validate().unwrap_err().to_string();
            assert!(e.contains("--momentum"), "{e}");
        }
        u.momentum = 0.9;
        u.validate().unwrap();
    }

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
            return_mean: None,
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
            return_mean: None,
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

    #[test]
    fn path_rule_widens_on_steady_steps_narrows_on_reversals_and_has_no_drift_on_noise() {
        let s = vec![0.5, 2.0, 1.0];
        let c = PATH_RATE;
        // The same whitened direction every time: ‖p‖² → (2 − c)/c.
        let mut path = Vec::new();
        let mut last = 0.0;
        for _ in 0..200 {
            last = path_std_step(&mut path, &[0.05, 0.2, 0.1], &s);
        }
        assert!(
            (last - 0.5 * c * ((2.0 - c) / c - 1.0)).abs() < 1e-9,
            "{last}"
        );
        // Reversing every step: ‖p‖² → c/(2 − c).
        let mut path = Vec::new();
        for k in 0..200 {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            last = path_std_step(&mut path, &[sign * 0.05, 0.0, 0.0], &s);
        }
        assert!(
            (last - 0.5 * c * (c / (2.0 - c) - 1.0)).abs() < 1e-9,
            "{last}"
        );
        // The whitening: steps of equal size in std units but different raw sizes count equally.
        let mut a = Vec::new();
        let mut b = Vec::new();
        let da = path_std_step(&mut a, &[0.5, 0.0, 0.0], &s);
        let db = path_std_step(&mut b, &[0.0, 2.0, 0.0], &s);
        assert!((da - db).abs() < 1e-12);
        // A zero step changes nothing.
        let before = a.clone();
        assert_eq!(path_std_step(&mut a, &[0.0; 3], &s), 0.0);
        assert_eq!(a, before);
        // Independent random directions: the mean change over a long run is near zero (well
        // inside 0.01), while steady steps give +0.7 and reversals -0.12.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut path = Vec::new();
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..20_000 {
            let dm: Vec<f64> = (0..10).map(|_| rng.random::<f64>() - 0.5).collect();
            let d = path_std_step(&mut path, &dm, &[1.0; 10]);
            if k >= 100 {
                sum += d;
                n += 1;
            }
        }
        let mean = sum / n as f64;
        assert!(mean.abs() < 0.01, "{mean}");
    }

    #[test]
    fn path_rule_moves_every_std_alike_and_gives_the_whole_kl_to_the_mean() {
        let mut p = PolicyState::parameter(1, 3, 0.4);
        let op = FisherOp::parameter(&p.std());
        let g = vec![1.0, -2.0, 0.5, 0.3, 0.1, -0.2];
        let est = Estimate {
            natural: Some(op.solve(&g)),
            gradient: g,
            bq_variance: None,
            error_sq: None,
            return_mean: None,
            direct: false,
        };
        let mut path = Vec::new();
        let d = apply(
            &mut p,
            UpdateRule::Natural,
            &est,
            1.0,
            0.1,
            1e-3,
            true,
            StdRule::Path,
            &mut path,
            1.0,
        );
        assert_eq!(path.len(), 3);
        // ½ Δmᵀ diag(1/s²) Δm = δ: the std took none of the KL budget.
        let s = 0.4f64;
        let kl: f64 = 0.5 * d[..3].iter().map(|v| v * v / (s * s)).sum::<f64>();
        assert!((kl - 0.1).abs() < 1e-12, "{kl}");
        // First step: ‖p‖² = c(2 − c), every log s moves by c(c(2 − c) − 1)/2.
        let want = 0.5 * PATH_RATE * (PATH_RATE * (2.0 - PATH_RATE) - 1.0);
        for v in &d[3..] {
            assert!((v - want).abs() < 1e-12, "{v} vs {want}");
        }
        for ls in &p.log_std {
            assert!((ls - (0.4f64.ln() + want)).abs() < 1e-12);
        }
        // With the score rule the path is left alone.
        let mut q = PolicyState::parameter(1, 3, 0.4);
        let mut untouched = Vec::new();
        apply(
            &mut q,
            UpdateRule::Natural,
            &est,
            1.0,
            0.1,
            1e-3,
            true,
            StdRule::Score,
            &mut untouched,
            1.0,
        );
        assert!(untouched.is_empty());
    }
}
