//! The cheap pick at high dimension: the whitened Model 1 objective picks what the generic
//! quadrature picks, and a pick with 2 starts, an L-BFGS descent and a relative stopping
//! tolerance reaches the variance of the default 8-start steepest-descent pick on random
//! designs, with far fewer evaluations, inside the same trust region.

use gp_core::*;
use nalgebra::DVector;
use rand::rngs::StdRng;
use rand::SeedableRng;

fn generic_model1(d: usize, noise: f64) -> BpgModel1<ParameterSpaceScore> {
    let score = ParameterSpaceScore::new(DVector::from_element(d, 1.0)).unwrap();
    Quadrature::new(QuadraticFisher::new(score, 1.0).unwrap(), noise).unwrap()
}

fn sampler(starts: usize, tolerance: f64, memory: usize, trust: f64) -> ActiveSampler {
    SamplerConfig {
        starts,
        max_iterations: 50,
        trust_radius: trust,
        tolerance,
        memory,
        ..SamplerConfig::default()
    }
    .build()
    .unwrap()
}

#[test]
fn whitened_model1_picks_what_the_generic_quadrature_picks() {
    let d = 12;
    let noise = 1e-2 * (1.0 + 2.0 * d as f64).powi(2);
    let measure = GaussianMeasure::standard(d).unwrap();
    let mut rng = StdRng::seed_from_u64(21);
    let mut fast = WhitenedModel1::new(d, noise).unwrap();
    let mut slow = generic_model1(d, noise);
    for _ in 0..20 {
        let x = measure.sample(&mut rng);
        fast.push(x.as_slice()).unwrap();
        slow.push(x.as_slice()).unwrap();
    }
    let s = sampler(8, 0.0, 0, 2.0);
    for seed in 0..3 {
        let pf = s
            .pick(&fast, &measure, &mut StdRng::seed_from_u64(seed))
            .unwrap();
        let ps = s
            .pick(&slow, &measure, &mut StdRng::seed_from_u64(seed))
            .unwrap();
        assert!(
            (pf.variance - ps.variance).abs() < 1e-8 * ps.variance,
            "{} vs {}",
            pf.variance,
            ps.variance
        );
        assert!((&pf.x - &ps.x).amax() < 1e-6, "{} vs {}", pf.x, ps.x);
    }
}

/// Mean relative variance reduction of one pick, (V₀ − V(x))/V₀, and mean evaluations over
/// `designs` random designs of `m` points drawn from `measure`; every pick stays inside the
/// trust region |x_j − μ_j| ≤ r σ_j.
fn mean_reduction<T: VarianceObjective>(
    build: &dyn Fn(&[DVector<f64>]) -> T,
    measure: &GaussianMeasure,
    m: usize,
    designs: u64,
    s: &ActiveSampler,
) -> (f64, f64) {
    let (mut red, mut evals) = (0.0, 0.0);
    let r = s.config().trust_radius;
    for k in 0..designs {
        let mut rng = StdRng::seed_from_u64(1000 + k);
        let pts: Vec<DVector<f64>> = (0..m).map(|_| measure.sample(&mut rng)).collect();
        let obj = build(&pts);
        let p = s.pick(&obj, measure, &mut rng).unwrap();
        for j in 0..p.x.len() {
            let xi = (p.x[j] - measure.mean()[j]) / measure.std()[j];
            assert!(xi.abs() <= r + 1e-12, "coordinate {j} at {xi} outside ±{r}");
        }
        assert!(p.variance <= p.variance_before);
        red += (p.variance_before - p.variance) / p.variance_before;
        evals += p.evaluations as f64;
    }
    (red / designs as f64, evals / designs as f64)
}

#[test]
fn two_quasi_newton_starts_reach_the_default_picks_variance_at_a_fraction_of_the_cost() {
    let d = 60;
    let m = 60;
    let default = sampler(8, 0.0, 0, 2.0);
    let fast = sampler(2, 1e-3, 8, 2.0);
    // Fisher kernel (off-bpg), ε coordinates.
    let std = GaussianMeasure::standard(d).unwrap();
    let noise = 1e-2 * (1.0 + 2.0 * d as f64).powi(2);
    let build = |pts: &[DVector<f64>]| {
        let mut q = WhitenedModel1::new(d, noise).unwrap();
        for p in pts {
            q.push(p.as_slice()).unwrap();
        }
        q
    };
    let (r_old, e_old) = mean_reduction(&build, &std, m, 6, &default);
    let (r_new, e_new) = mean_reduction(&build, &std, m, 6, &fast);
    eprintln!("Fisher d = {d}, M = {m}: default {r_old:.4e} in {e_old} evaluations, fast {r_new:.4e} in {e_new}");
    assert!(r_old > 0.0 && r_new > 0.0);
    assert!(
        r_new >= 0.99 * r_old,
        "Fisher: reduction {r_new} vs default {r_old}"
    );
    assert!(
        e_new * 5.0 < e_old,
        "Fisher: {e_new} vs {e_old} evaluations"
    );
    // SE kernel (off-bpg-se), raw weights with s = 0.5 and ℓ = 2 s.
    let measure = GaussianMeasure::new(DVector::zeros(d), DVector::from_element(d, 0.5)).unwrap();
    let build_se = |pts: &[DVector<f64>]| {
        let kernel = SquaredExponential::isotropic(d, 1.0, 1.0).unwrap();
        GradientBq::with_points(
            kernel,
            0.1,
            measure.clone(),
            DVector::from_element(d, 0.25),
            pts,
        )
        .unwrap()
    };
    let default_se = sampler(8, 0.0, 0, 3.0);
    let fast_se = sampler(2, 1e-3, 8, 3.0);
    let (r_old, e_old) = mean_reduction(&build_se, &measure, m, 6, &default_se);
    let (r_new, e_new) = mean_reduction(&build_se, &measure, m, 6, &fast_se);
    eprintln!("SE d = {d}, M = {m}: default {r_old:.4e} in {e_old} evaluations, fast {r_new:.4e} in {e_new}");
    assert!(r_old > 0.0 && r_new > 0.0);
    assert!(
        r_new >= 0.95 * r_old,
        "SE: reduction {r_new} vs default {r_old}"
    );
    assert!(e_new * 5.0 < e_old, "SE: {e_new} vs {e_old} evaluations");
}
