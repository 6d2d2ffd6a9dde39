//! Active sampler: validation, trust region, optimality on a grid, designs, and the BQ
//! variance invariants as samples are added (property tests).

use gp_core::*;
use nalgebra::DVector;
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::SeedableRng;

fn se_quad(mu: f64, sd: f64) -> SeQuadrature {
    let m = GaussianMeasure::scalar(mu, sd).unwrap();
    Quadrature::new(
        SeUnderGaussian::new(SquaredExponential::isotropic(1, 1.0, 0.7).unwrap(), m).unwrap(),
        1e-4,
    )
    .unwrap()
}

#[test]
fn config_is_validated_once() {
    assert!(SamplerConfig {
        starts: 0,
        ..Default::default()
    }
    .build()
    .is_err());
    assert!(SamplerConfig {
        trust_radius: 0.0,
        ..Default::default()
    }
    .build()
    .is_err());
    assert!(SamplerConfig {
        trust_radius: f64::NAN,
        ..Default::default()
    }
    .build()
    .is_err());
    assert!(SamplerConfig {
        armijo: 1.0,
        ..Default::default()
    }
    .build()
    .is_err());
    assert!(SamplerConfig::default().build().is_ok());
}

#[test]
fn pick_is_a_grid_minimum_inside_the_trust_region() {
    let mut q = se_quad(0.5, 2.0);
    q.push(&[0.4]).unwrap();
    q.push(&[-1.0]).unwrap();
    let measure = GaussianMeasure::scalar(0.5, 2.0).unwrap();
    let sampler = SamplerConfig {
        trust_radius: 2.0,
        ..Default::default()
    }
    .build()
    .unwrap();
    let mut rng = StdRng::seed_from_u64(1);
    let p = sampler.pick(&q, &measure, &mut rng).unwrap();
    assert!((p.x[0] - 0.5).abs() <= 4.0 + 1e-12);
    let grid_min = (0..=4000)
        .map(|i| {
            q.variance_after(&[0.5 - 4.0 + 8.0 * i as f64 / 4000.0])
                .unwrap()
        })
        .fold(f64::INFINITY, f64::min);
    assert!(
        p.variance <= grid_min + 1e-6 * grid_min.abs().max(1e-12),
        "pick {} vs grid {}",
        p.variance,
        grid_min
    );
    assert!(p.variance < p.variance_before);
    // Wrong measure dimension is an error.
    assert!(sampler
        .pick(&q, &GaussianMeasure::standard(2).unwrap(), &mut rng)
        .is_err());
}

#[test]
fn fisher_kernel_picks_stay_in_the_trust_region() {
    // With the quadratic Fisher kernel V(x) keeps falling with |x|: the box must hold.
    let score = ParameterSpaceScore::new(DVector::from_element(1, 1.0)).unwrap();
    let mut q = Quadrature::new(QuadraticFisher::new(score, 1.0).unwrap(), 0.1).unwrap();
    let m = GaussianMeasure::standard(1).unwrap();
    let sampler = SamplerConfig::default().build().unwrap();
    let picks = sampler
        .design(&mut q, &m, 6, &mut StdRng::seed_from_u64(2))
        .unwrap();
    for p in &picks {
        assert!(p.x[0].abs() <= 3.0 + 1e-12);
    }
    assert_eq!(q.len(), 6);
}

#[test]
fn design_variances_are_the_realised_ones_and_do_not_increase() {
    let mut q = se_quad(0.0, 1.0);
    let m = GaussianMeasure::standard(1).unwrap();
    let sampler = SamplerConfig::default().build().unwrap();
    let picks = sampler
        .design(&mut q, &m, 5, &mut StdRng::seed_from_u64(3))
        .unwrap();
    let mut fresh = se_quad(0.0, 1.0);
    let mut prev = fresh.variance();
    for p in &picks {
        fresh.push(p.x.as_slice()).unwrap();
        assert!((fresh.variance() - p.variance).abs() < 1e-10);
        assert!(p.variance <= prev + 1e-12);
        prev = p.variance;
    }
}

#[test]
fn same_seed_same_design() {
    let m = GaussianMeasure::standard(1).unwrap();
    let sampler = SamplerConfig::default().build().unwrap();
    let run = |seed| {
        let mut q = se_quad(0.0, 1.0);
        sampler
            .design(&mut q, &m, 4, &mut StdRng::seed_from_u64(seed))
            .unwrap()
    };
    let (a, b) = (run(7), run(7));
    for (p, r) in a.iter().zip(&b) {
        assert_eq!(p.x[0].to_bits(), r.x[0].to_bits());
    }
}

proptest! {
    #[test]
    fn bq_variance_nonnegative_and_nonincreasing(
        xs in proptest::collection::vec((-3.0f64..3.0, -3.0f64..3.0), 1..12),
        noise in 1e-6f64..1.0,
    ) {
        let s = ParameterSpaceScore::new(DVector::from_vec(vec![0.8, 1.3])).unwrap();
        let mut m1 = Quadrature::new(QuadraticFisher::new(s.clone(), 1.0).unwrap(), noise).unwrap();
        let mut m2 = Quadrature::new(LinearFisher::new(s, 1.0, 1.0).unwrap(), noise).unwrap();
        let se = SquaredExponential::new(1.0, DVector::from_vec(vec![0.5, 2.0])).unwrap();
        let mut sq = Quadrature::new(SeUnderGaussian::new(se, GaussianMeasure::standard(2).unwrap()).unwrap(), noise).unwrap();
        let (mut p1, mut p2, mut p3) = (m1.variance(), m2.variance(), sq.variance());
        for (a, b) in xs {
            m1.push(&[a, b]).unwrap();
            m2.push(&[a, b]).unwrap();
            sq.push(&[a, b]).unwrap();
            let (v1, v2, v3) = (m1.variance(), m2.variance(), sq.variance());
            let tol = 1e-9;
            prop_assert!(v1 >= -tol * m1.initial_covariance()[(0, 0)] && v1 <= p1 + tol * p1.abs().max(1.0));
            prop_assert!(v2 >= -tol * 10.0 && v2 <= p2 + tol * p2.abs().max(1.0));
            prop_assert!(v3 >= -tol && v3 <= p3 + tol);
            // Model 2's covariance stays positive semi-definite.
            let ev = m2.covariance().symmetric_eigenvalues();
            prop_assert!(ev.iter().all(|&e| e >= -1e-7 * m2.initial_covariance().norm()));
            p1 = v1; p2 = v2; p3 = v3;
        }
    }
}
