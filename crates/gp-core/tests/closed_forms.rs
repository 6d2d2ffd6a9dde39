//! The test matrix: every closed form against Monte Carlo (tolerance: 5 Monte-Carlo standard
//! errors, from a fixed seed) and every analytic gradient against central finite differences
//! (tolerance stated per check).

use gp_core::*;
use nalgebra::{DMatrix, DVector};
use rand::rngs::StdRng;
use rand::SeedableRng;

const H: f64 = 1e-5;

fn fd_grad(f: impl Fn(&[f64]) -> f64, x: &[f64]) -> Vec<f64> {
    (0..x.len())
        .map(|j| {
            let mut a = x.to_vec();
            let mut b = x.to_vec();
            a[j] += H;
            b[j] -= H;
            (f(&a) - f(&b)) / (2.0 * H)
        })
        .collect()
}

fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let scale = 1.0 + x.abs().max(y.abs());
        assert!(
            (x - y).abs() <= tol * scale,
            "{what}[{i}]: analytic {x} vs finite-difference {y}"
        );
    }
}

/// Mean and standard error of `n` draws of `f`.
fn mc(n: usize, mut f: impl FnMut() -> f64) -> (f64, f64) {
    let (mut s, mut s2) = (0.0, 0.0);
    for _ in 0..n {
        let v = f();
        s += v;
        s2 += v * v;
    }
    let m = s / n as f64;
    let var = (s2 / n as f64 - m * m).max(0.0);
    (m, (var / n as f64).sqrt())
}

fn assert_mc(exact: f64, (m, se): (f64, f64), what: &str) {
    assert!(
        (exact - m).abs() <= 5.0 * se + 1e-12,
        "{what}: closed form {exact} vs Monte Carlo {m} ± {se}"
    );
}

fn se2() -> SquaredExponential {
    SquaredExponential::new(1.7, DVector::from_vec(vec![0.6, 1.9])).unwrap()
}

fn measure2() -> GaussianMeasure {
    GaussianMeasure::new(
        DVector::from_vec(vec![0.4, -1.0]),
        DVector::from_vec(vec![0.8, 1.3]),
    )
    .unwrap()
}

#[test]
fn se_gradient_matches_finite_differences() {
    let k = se2();
    let y = vec![0.3, 0.9];
    let x = vec![-0.2, 1.4];
    let mut g = vec![0.0; 2];
    k.grad_x(&x, &x, &y, &mut g);
    assert_close(&g, &fd_grad(|x| k.eval(x, &y), &x), 1e-7, "SE grad_x");
}

#[test]
fn se_kernel_means_match_monte_carlo() {
    let k = se2();
    let m = measure2();
    let mut rng = StdRng::seed_from_u64(11);
    let x = [1.0, -0.3];
    let z = k.kernel_mean(&m, &x).unwrap();
    assert_mc(
        z,
        mc(100_000, || k.eval(m.sample(&mut rng).as_slice(), &x)),
        "SE z(x)",
    );
    let z0 = k.initial_variance(&m).unwrap();
    assert_mc(
        z0,
        mc(100_000, || {
            let a = m.sample(&mut rng);
            let b = m.sample(&mut rng);
            k.eval(a.as_slice(), b.as_slice())
        }),
        "SE z0",
    );
    // Dimension mismatch is an error, not a panic.
    assert!(k
        .kernel_mean(&GaussianMeasure::standard(3).unwrap(), &[0.0; 3])
        .is_err());
}

#[test]
fn se_kernel_mean_gradients_match_finite_differences() {
    let k = se2();
    let m = measure2();
    let x = vec![1.0, -0.3];
    let g = k.kernel_mean_grad_x(&m, &x).unwrap();
    assert_close(
        g.as_slice(),
        &fd_grad(|x| k.kernel_mean(&m, x).unwrap(), &x),
        1e-7,
        "SE grad_x z",
    );
    let gm = k.kernel_mean_grad_mean(&m, &x).unwrap();
    let f = |mu: &[f64]| {
        let mm = GaussianMeasure::new(DVector::from_column_slice(mu), m.std().clone()).unwrap();
        k.kernel_mean(&mm, &x).unwrap()
    };
    assert_close(
        gm.as_slice(),
        &fd_grad(f, m.mean().as_slice()),
        1e-7,
        "SE grad_mu z",
    );
    let b = SeUnderGaussian::new(k.clone(), m.clone()).unwrap();
    let mut j = DMatrix::zeros(1, 2);
    b.kernel_mean_jacobian(&x, &x, &mut j);
    assert_close(
        j.as_slice(),
        g.as_slice(),
        1e-14,
        "SeUnderGaussian jacobian",
    );
}

fn pscore() -> ParameterSpaceScore {
    ParameterSpaceScore::new(DVector::from_vec(vec![0.7, 1.6])).unwrap()
}

#[test]
fn parameter_space_score_jacobian_and_fisher() {
    let s = pscore();
    let x = vec![0.3, -1.2];
    let mut j = DMatrix::zeros(4, 2);
    s.score_jacobian(&x, &mut j);
    for row in 0..4 {
        let fd = fd_grad(
            |x| {
                let mut u = vec![0.0; 4];
                s.score(x, &mut u);
                u[row]
            },
            &x,
        );
        assert_close(
            &j.row(row).iter().copied().collect::<Vec<_>>(),
            &fd,
            1e-7,
            "score jacobian",
        );
    }
    // E[u] = 0 and E[u uᵀ] = G under N(0, I).
    let m = GaussianMeasure::standard(2).unwrap();
    let g = s.fisher();
    let mut rng = StdRng::seed_from_u64(5);
    let draws: Vec<Vec<f64>> = (0..100_000)
        .map(|_| {
            let e = m.sample(&mut rng);
            let mut u = vec![0.0; 4];
            s.score(e.as_slice(), &mut u);
            u
        })
        .collect();
    for a in 0..4 {
        let mut it = draws.iter();
        assert_mc(0.0, mc(draws.len(), || it.next().unwrap()[a]), "E[u]");
        for b in 0..4 {
            let mut it = draws.iter();
            assert_mc(
                g[(a, b)],
                mc(draws.len(), || {
                    let u = it.next().unwrap();
                    u[a] * u[b]
                }),
                "E[u uT]",
            );
        }
    }
}

#[test]
fn fisher_kernel_gradients_match_finite_differences() {
    let q = QuadraticFisher::new(pscore(), 1.3).unwrap();
    let l = LinearFisher::new(pscore(), 0.8, 0.5).unwrap();
    let x = vec![0.4, -0.9];
    let y = vec![-1.1, 0.2];
    let (px, py) = (q.prepare(&x), q.prepare(&y));
    let mut g = vec![0.0; 2];
    q.grad_x(&x, &px, &py, &mut g);
    assert_close(
        &g,
        &fd_grad(|x| q.eval(x, &y), &x),
        1e-6,
        "quadratic Fisher grad_x",
    );
    q.diag_grad(&x, &px, &mut g);
    assert_close(
        &g,
        &fd_grad(|x| q.eval(x, x), &x),
        1e-6,
        "quadratic Fisher diag grad",
    );
    let mut jz = DMatrix::zeros(1, 2);
    q.kernel_mean_jacobian(&x, &px, &mut jz);
    let zf = |x: &[f64]| {
        let mut o = [0.0];
        q.kernel_mean(x, &q.prepare(x), &mut o);
        o[0]
    };
    assert_close(jz.as_slice(), &fd_grad(zf, &x), 1e-6, "Model 1 grad z");
    l.grad_x(&x, &px, &py, &mut g);
    assert_close(
        &g,
        &fd_grad(|x| l.eval(x, &y), &x),
        1e-6,
        "linear Fisher grad_x",
    );
    l.diag_grad(&x, &px, &mut g);
    assert_close(
        &g,
        &fd_grad(|x| l.eval(x, x), &x),
        1e-6,
        "linear Fisher diag grad",
    );
    let mut jl = DMatrix::zeros(4, 2);
    l.kernel_mean_jacobian(&x, &px, &mut jl);
    for row in 0..4 {
        let f = |x: &[f64]| {
            let mut o = [0.0; 4];
            l.kernel_mean(x, &l.prepare(x), &mut o);
            o[row]
        };
        assert_close(
            &jl.row(row).iter().copied().collect::<Vec<_>>(),
            &fd_grad(f, &x),
            1e-6,
            "Model 2 grad Z",
        );
    }
}

#[test]
fn fisher_kernel_means_match_monte_carlo() {
    let q = QuadraticFisher::new(pscore(), 1.3).unwrap();
    let l = LinearFisher::new(pscore(), 0.8, 0.5).unwrap();
    let m = GaussianMeasure::standard(2).unwrap();
    let mut rng = StdRng::seed_from_u64(21);
    let x = vec![0.4, -0.9];
    let px = q.prepare(&x);
    let mut z = [0.0];
    q.kernel_mean(&x, &px, &mut z);
    assert_mc(
        z[0],
        mc(200_000, || q.eval(m.sample(&mut rng).as_slice(), &x)),
        "Model 1 z(x)",
    );
    assert_mc(
        q.initial_covariance()[(0, 0)],
        mc(200_000, || {
            let a = m.sample(&mut rng);
            let b = m.sample(&mut rng);
            q.eval(a.as_slice(), b.as_slice())
        }),
        "Model 1 z0",
    );
    // Sharper: z0 = E_x[z(x)] with the (separately checked) closed-form z.
    assert_mc(
        q.initial_covariance()[(0, 0)],
        mc(200_000, || {
            let e = m.sample(&mut rng);
            let mut o = [0.0];
            q.kernel_mean(e.as_slice(), &q.prepare(e.as_slice()), &mut o);
            o[0]
        }),
        "Model 1 z0 via E[z]",
    );
    // Model 2: Z(x) = ∫ k(x', x) ∇p(x') dx' = E[k(x', x) u(x')], Z0 = E[k(x, x') u(x) u(x')ᵀ].
    let mut zz = [0.0; 4];
    l.kernel_mean(&x, &l.prepare(&x), &mut zz);
    let z0 = l.initial_covariance();
    let s = pscore();
    for a in 0..4 {
        assert_mc(
            zz[a],
            mc(200_000, || {
                let e = m.sample(&mut rng);
                let mut u = [0.0; 4];
                s.score(e.as_slice(), &mut u);
                l.eval(e.as_slice(), &x) * u[a]
            }),
            "Model 2 Z(x)",
        );
        assert_mc(
            z0[(a, a)],
            mc(400_000, || {
                let e = m.sample(&mut rng);
                let f = m.sample(&mut rng);
                let (mut u, mut v) = ([0.0; 4], [0.0; 4]);
                s.score(e.as_slice(), &mut u);
                s.score(f.as_slice(), &mut v);
                l.eval(e.as_slice(), f.as_slice()) * u[a] * v[a]
            }),
            "Model 2 Z0",
        );
        assert_mc(
            z0[(a, a)],
            mc(200_000, || {
                let e = m.sample(&mut rng);
                let mut u = [0.0; 4];
                s.score(e.as_slice(), &mut u);
                let mut o = [0.0; 4];
                l.kernel_mean(e.as_slice(), &l.prepare(e.as_slice()), &mut o);
                o[a] * u[a]
            }),
            "Model 2 Z0 via E[Z u]",
        );
    }
}

fn check_variance_after<K: KernelMean>(quad: &Quadrature<K>, x: &[f64], what: &str) {
    let mut g = vec![0.0; x.len()];
    let v = quad.variance_after_grad(x, &mut g);
    assert!((v - quad.variance_after(x).unwrap()).abs() < 1e-12);
    let fd = fd_grad(|x| quad.variance_after(x).unwrap(), x);
    assert_close(&g, &fd, 1e-5, what);
    // V(x) is the variance that pushing x really gives.
    let mut pushed = quad.clone();
    pushed.push(x).unwrap();
    assert!(
        (pushed.variance() - v).abs() <= 1e-8 * (1.0 + v.abs()),
        "{what}: predicted V(x) = {v}, after push {}",
        pushed.variance()
    );
}

fn pts(xs: &[[f64; 2]]) -> Vec<DVector<f64>> {
    xs.iter().map(|p| DVector::from_column_slice(p)).collect()
}

#[test]
fn variance_after_gradient_matches_finite_differences() {
    let design = pts(&[[0.1, 0.2], [-0.7, 1.1], [1.2, -0.4]]);
    let se = Quadrature::with_points(
        SeUnderGaussian::new(se2(), measure2()).unwrap(),
        0.01,
        &design,
    )
    .unwrap();
    let m1 = Quadrature::with_points(QuadraticFisher::new(pscore(), 1.0).unwrap(), 0.1, &design)
        .unwrap();
    let m2 = Quadrature::with_points(LinearFisher::new(pscore(), 1.0, 1.0).unwrap(), 0.1, &design)
        .unwrap();
    for x in [[0.5, -0.6], [-1.3, 0.8], [2.0, 1.5]] {
        check_variance_after(&se, &x, "SE V(x)");
        check_variance_after(&m1, &x, "Model 1 V(x)");
        check_variance_after(&m2, &x, "Model 2 V(x)");
    }
    // Also from an empty design.
    let empty = Quadrature::new(QuadraticFisher::new(pscore(), 1.0).unwrap(), 0.1).unwrap();
    check_variance_after(&empty, &[0.3, 0.4], "Model 1 V(x), empty design");
}

#[test]
fn incremental_quadrature_equals_fresh() {
    let design = pts(&[[0.1, 0.2], [-0.7, 1.1], [1.2, -0.4], [0.0, -1.5]]);
    let k = QuadraticFisher::new(pscore(), 1.0).unwrap();
    let mut inc = Quadrature::new(k.clone(), 0.05).unwrap();
    for x in &design {
        inc.push(x.as_slice()).unwrap();
    }
    let fresh = Quadrature::with_points(k, 0.05, &design).unwrap();
    assert!((inc.weights() - fresh.weights()).abs().max() < 1e-10);
    assert!((inc.variance() - fresh.variance()).abs() < 1e-10);
}

#[test]
fn bq_of_the_seed_integrand_approaches_two() {
    // ρ = ∫ (x⁴ − x²) N(x; 0, 1) dx = 3 − 1 = 2 (seed Fig. 2).
    let m = GaussianMeasure::standard(1).unwrap();
    let k = SeUnderGaussian::new(SquaredExponential::isotropic(1, 1.0, 0.8).unwrap(), m).unwrap();
    let xs: Vec<DVector<f64>> = (0..41)
        .map(|i| DVector::from_element(1, -4.0 + 0.2 * i as f64))
        .collect();
    let mut q = Quadrature::with_points(k, 1e-8, &xs).unwrap();
    let y = DVector::from_iterator(xs.len(), xs.iter().map(|x| x[0].powi(4) - x[0].powi(2)));
    q.fit_to_targets(&y, &HyperSpec::default()).unwrap();
    let est = q.mean(&y).unwrap()[0];
    assert!((est - 2.0).abs() < 0.05, "BQ estimate {est}");
}

#[test]
fn bpg_models_are_exact_for_a_quadratic_reward() {
    // Parameter-space exploration in 1-D: w = m + s ε, θ = (m, log s), R(w) = −(w − 3)².
    // η = −((m − 3)² + s²): ∇_m η = −2(m − 3), ∇_log s η = −2 s². R u is a degree-4 polynomial
    // in ε, inside the quadratic Fisher kernel's feature space; R is inside the linear one's.
    let (mm, s) = (0.5, 1.4);
    let score = ParameterSpaceScore::new(DVector::from_element(1, s)).unwrap();
    let truth = DVector::from_vec(vec![-2.0 * (mm - 3.0), -2.0 * s * s]);
    let eps: Vec<DVector<f64>> = [-1.3, -0.4, 0.2, 0.9, 1.7, 2.4]
        .iter()
        .map(|&e| DVector::from_element(1, e))
        .collect();
    let r = DVector::from_iterator(
        eps.len(),
        eps.iter().map(|e| -(mm + s * e[0] - 3.0).powi(2)),
    );
    let m1 = Quadrature::with_points(
        QuadraticFisher::new(score.clone(), 1.0).unwrap(),
        1e-9,
        &eps,
    )
    .unwrap();
    let g1 = m1.gradient_mean(&r).unwrap();
    assert!((&g1 - &truth).norm() < 1e-3, "Model 1 {g1} vs {truth}");
    let m2 =
        Quadrature::with_points(LinearFisher::new(score, 1.0, 1.0).unwrap(), 1e-9, &eps).unwrap();
    let g2 = m2.gradient_mean(&r).unwrap();
    assert!((&g2 - &truth).norm() < 1e-3, "Model 2 {g2} vs {truth}");
    assert!(m1.gradient_covariance()[(0, 0)] >= 0.0 && m1.gradient_covariance()[(0, 1)] == 0.0);
}

#[test]
fn fitted_hyperparameters_make_the_mean_unit_free() {
    let score = ParameterSpaceScore::new(DVector::from_element(1, 1.0)).unwrap();
    let eps: Vec<DVector<f64>> = [-1.1, -0.3, 0.5, 1.2]
        .iter()
        .map(|&e| DVector::from_element(1, e))
        .collect();
    // A noisy, non-polynomial reward so that the fit is not at a boundary.
    let r = DVector::from_iterator(
        eps.len(),
        eps.iter().map(|e| (2.0 * e[0]).sin() + 0.3 * e[0]),
    );
    let base =
        Quadrature::with_points(QuadraticFisher::new(score, 1.0).unwrap(), 1.0, &eps).unwrap();
    let spec = HyperSpec::default();
    let mut a = base.clone();
    let fa = a.fit_to_returns(&r, &spec).unwrap();
    let mut b = base.clone();
    let c = 1000.0;
    let fb = b.fit_to_returns(&(&r * c), &spec).unwrap();
    let (ga, gb) = (
        a.gradient_mean(&r).unwrap(),
        b.gradient_mean(&(&r * c)).unwrap(),
    );
    assert!(
        (&ga * c - &gb).norm() <= 1e-6 * gb.norm(),
        "mean not equivariant: {ga} vs {gb}"
    );
    assert!((fb.amplitude / fa.amplitude / (c * c) - 1.0).abs() < 1e-6);
    assert!((b.variance() / a.variance() / (c * c) - 1.0).abs() < 1e-6);
    // The fit is a maximum of the marginal likelihood.
    let t = b.model1_targets(&(&r * c)).unwrap();
    let mut kk = base.clone();
    kk.fit_hyperparameters(&t, &HyperSpec::fixed(fb.amplitude * 2.0, fb.noise_var))
        .unwrap();
    let worse = kk
        .fit_hyperparameters(
            &t,
            &HyperSpec::fixed(fb.amplitude * 0.5, fb.noise_var * 3.0),
        )
        .unwrap();
    assert!(worse.log_marginal_likelihood <= fb.log_marginal_likelihood);
    // With the amplitude fixed at 1 and y in different units, the noise fit is not unit-free.
    let fixed = HyperSpec {
        amplitude: Hyper::Fixed(1.0),
        ..HyperSpec::default()
    };
    let mut d = base.clone();
    let fd = d.fit_to_returns(&(&r * c), &fixed).unwrap();
    assert!(fd.amplitude == 1.0 && fd.noise_var >= 1.0);
    // Bad specs and all-zero targets are errors.
    let mut e = base.clone();
    assert!(matches!(
        e.fit_to_returns(&DVector::zeros(4), &spec),
        Err(GpError::DegenerateTargets { .. })
    ));
    assert!(e.fit_to_returns(&r, &HyperSpec::fixed(-1.0, 0.1)).is_err());
}
