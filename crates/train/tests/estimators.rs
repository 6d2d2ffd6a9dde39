//! Estimator maths on a known integrand: a quadratic return in parameter space, whose gradient
//! with respect to θ = (m, log s) is known in closed form.

use gp_core::{ParameterSpaceScore, QuadraticFisher, Quadrature};
use nalgebra::DVector;
use policy::PolicyState;
use train::estimator::{bq, Outcome, PlanCtx};
use train::task::toy::Quadratic;
use train::task::{EpisodeSpec, Task};
use train::{Method, TrainConfig};

fn policy() -> PolicyState {
    let mut p = PolicyState::parameter(1, 3, 0.5);
    p.mean = vec![0.5, -0.3, 0.2];
    p.log_std = vec![0.5f64.ln(), 0.8f64.ln(), 0.3f64.ln()];
    p
}

/// One batch of `m` episodes: the estimate rescaled by the batch's return spread (the
/// estimators work on standardised returns), so it estimates ∇η itself.
fn batch_estimate(method: Method, m: usize, seed: u64, noise_rel: f64) -> Vec<f64> {
    batch_estimate_with(method, m, seed, noise_rel, serde_json::json!({}))
}

/// [`batch_estimate`] with more flags.
fn batch_estimate_with(
    method: Method,
    m: usize,
    seed: u64,
    noise_rel: f64,
    more: serde_json::Value,
) -> Vec<f64> {
    let task = Quadratic {
        target: vec![0.0; 3],
        noise: 0.0,
    };
    let p = policy();
    let mut c = TrainConfig::defaults("pendulum", method).unwrap();
    // The GP's noise, the sampler's starts and the box of its picks (2σ, the pendulum's on raw
    // features; its default on normalised ones is smaller), where the method has them.
    let flags =
        serde_json::json!({ "bq_noise": noise_rel, "sampler_starts": 4, "trust_region": 2.0 });
    c.overlay(flags.as_object().unwrap(), false).unwrap();
    c.overlay(more.as_object().unwrap(), false).unwrap();
    let mut e = c.method.build();
    let ctx = PlanCtx {
        policy: &p,
        iteration: 0,
        count: m,
        first_episode: 0,
        seed,
        horizon: 1,
        start_seeds: &[],
        start_block: 0,
        shared_starts: false,
        task: None,
    };
    let plan = e.plan(&ctx).unwrap();
    let outs: Vec<Outcome> = plan
        .iter()
        .enumerate()
        .map(|(i, q)| {
            let ep = task
                .run(&EpisodeSpec {
                    start_seed: i as u64,
                    weights: q.weights.clone(),
                    class: Default::default(),
                    noise: None,
                    record: false,
                })
                .unwrap();
            Outcome {
                ret: ep.ret,
                length: 1,
                ..Outcome::default()
            }
        })
        .collect();
    let rets: Vec<f64> = outs.iter().map(|o| o.ret).collect();
    let sd = train::stats::std_dev(&rets);
    let est = e.estimate(&ctx, &plan, &outs).unwrap();
    est.gradient.iter().map(|g| g * sd).collect()
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt();
    d / b.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn truth() -> Vec<f64> {
    let p = policy();
    Quadratic {
        target: vec![0.0; 3],
        noise: 0.0,
    }
    .true_gradient(&p.mean, &p.std())
}

#[test]
fn monte_carlo_converges_to_the_true_gradient() {
    let t = truth();
    let e4000 = rel_err(&batch_estimate(Method::Mc, 40000, 1, 1e-2), &t);
    let e100 = rel_err(&batch_estimate(Method::Mc, 100, 1, 1e-2), &t);
    assert!(
        e4000 < 0.06,
        "MC with 40000 samples: relative error {e4000}"
    );
    assert!(
        e100 > e4000,
        "error should shrink with samples: {e100} vs {e4000}"
    );
}

/// The integrand R(w) u(w) of a quadratic return lies in the span of the quadratic Fisher
/// kernel's features, so Model 1 with little noise is exact once the design spans them
/// (1 + 2d + d(2d+1) = 34 functions for d = 3 weights).
#[test]
fn bayesian_quadrature_is_exact_on_a_quadratic_return_passive_and_active() {
    let t = truth();
    for method in [Method::Bpg, Method::OffBpg] {
        let e = rel_err(&batch_estimate(method, 60, 3, 1e-9), &t);
        assert!(e < 1e-3, "{method}: relative error {e}");
    }
    // with few samples, the active design beats passive sampling on average
    let (mut act, mut pas) = (0.0, 0.0);
    for seed in 0..20 {
        act += rel_err(&batch_estimate(Method::OffBpg, 8, seed, 1e-2), &t);
        pas += rel_err(&batch_estimate(Method::Bpg, 8, seed, 1e-2), &t);
    }
    assert!(
        act < pas,
        "active {act} vs passive {pas} (sum of relative errors, 20 batches)"
    );
}

/// Our quadrature weights agree with gp-core's BPG Model 1 on the same design.
#[test]
fn model_one_matches_gp_core() {
    let p = policy();
    let s = p.std();
    let eps: Vec<Vec<f64>> = (0..7)
        .map(|i| {
            let x = i as f64;
            vec![(0.7 * x).sin() * 1.5, (1.3 * x).cos(), 0.2 * x - 0.6]
        })
        .collect();
    let returns: Vec<f64> = (0..7).map(|i| (i as f64 * 0.9).cos() - 0.3).collect();
    let uw: Vec<Vec<f64>> = eps.iter().map(|e| policy::parameter_whitened(e)).collect();
    let noise_rel = 1e-2;
    let (c, var) = bq::weights(bq::BqModel::One, &uw, &returns, noise_rel).unwrap();
    let mut g = [0.0; 6];
    for (ci, e) in c.iter().zip(&eps) {
        for (gk, uk) in g.iter_mut().zip(policy::parameter_score(e, &s)) {
            *gk += ci * uk;
        }
    }
    let score = ParameterSpaceScore::new(DVector::from_column_slice(&s)).unwrap();
    let noise = bq::BqModel::One.noise(noise_rel, 6);
    let mut q = Quadrature::new(QuadraticFisher::new(score, 1.0).unwrap(), noise).unwrap();
    for e in &eps {
        q.push(e).unwrap();
    }
    let gm = q
        .gradient_mean(&DVector::from_column_slice(&returns))
        .unwrap();
    for (a, b) in g.iter().zip(gm.iter()) {
        assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
    }
    assert!(
        (var - q.variance()).abs() < 1e-9 * (1.0 + var.abs()),
        "{var} vs {}",
        q.variance()
    );
}

/// Off-BPG's design variants on the quadratic return, 60 picks, d = 3: the box, random radii
/// and mirrored pairs are exact. Three-level picks are not: every pick has the same |ε|², so
/// Σ_j (ε_j² − 1) is the same at every design point and the common mode of the std scores is
/// confounded with the constant (the corners confound every std score), and at a = √2 the
/// square of each std score is constant as well. Under Model 2 the mean block stays exact and
/// only the std block is biased.
#[test]
fn design_variants_are_exact_on_a_quadratic_return_except_three_level_stds() {
    let t = truth();
    let est = |more: serde_json::Value| batch_estimate_with(Method::OffBpg, 60, 3, 1e-9, more);
    for more in [
        serde_json::json!({}),
        serde_json::json!({"random_radii": true}),
        serde_json::json!({"paired_starts": true}),
        serde_json::json!({"bq_model": 2}),
        serde_json::json!({"paired_starts": true, "bq_model": 2}),
    ] {
        let e = rel_err(&est(more.clone()), &t);
        assert!(e < 1e-6, "{more}: relative error {e}");
    }
    let three = est(serde_json::json!({"pick_shape": "three-level", "bq_model": 2}));
    assert!(rel_err(&three[..3], &t[..3]) < 1e-6, "{three:?}");
    assert!(rel_err(&three[3..], &t[3..]) > 0.5, "{three:?}");
    let three = est(serde_json::json!({"pick_shape": "three-level"}));
    assert!(rel_err(&three, &t) > 0.5, "{three:?}");
}
