//! Shared test helpers: finite differences, tolerant comparisons, Monte Carlo score checks.

use nalgebra::{DMatrix, DVector};

/// Central finite-difference gradient of `f` at `x` (step 1e-6 relative to |x|, at least 1e-6).
pub fn fd_gradient(x: &[f64], mut f: impl FnMut(&[f64]) -> f64) -> Vec<f64> {
    let mut xp = x.to_vec();
    (0..x.len())
        .map(|i| {
            let h = 1e-6 * x[i].abs().max(1.0);
            xp[i] = x[i] + h;
            let up = f(&xp);
            xp[i] = x[i] - h;
            let dn = f(&xp);
            xp[i] = x[i];
            (up - dn) / (2.0 * h)
        })
        .collect()
}

/// Central finite-difference Jacobian of a vector function: result[(r, c)] = d f_r / d x_c.
pub fn fd_jacobian(x: &[f64], mut f: impl FnMut(&[f64]) -> Vec<f64>) -> DMatrix<f64> {
    let rows = f(x).len();
    let mut jac = DMatrix::zeros(rows, x.len());
    let mut xp = x.to_vec();
    for c in 0..x.len() {
        let h = 1e-6 * x[c].abs().max(1.0);
        xp[c] = x[c] + h;
        let up = f(&xp);
        xp[c] = x[c] - h;
        let dn = f(&xp);
        xp[c] = x[c];
        for r in 0..rows {
            jac[(r, c)] = (up[r] - dn[r]) / (2.0 * h);
        }
    }
    jac
}

/// Asserts |a_i − b_i| ≤ tol · max(1, |a_i|, |b_i|) for every i.
pub fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let scale = 1f64.max(x.abs()).max(y.abs());
        assert!(
            (x - y).abs() <= tol * scale,
            "{what}[{i}]: {x} vs {y} (tol {tol} relative to {scale})"
        );
    }
}

/// Monte Carlo check of E[u] = 0 and E[u uᵀ] = G with `n` samples of the score.
///
/// Tolerance: every entry within 5 standard errors, where the standard error of the mean of
/// u_i is √(G_ii / n) (exact) and that of the mean of u_i u_j is the sample standard deviation of
/// u_i u_j over √n. With fixed seeds the test is deterministic; a wrong score or Fisher formula
/// (a factor of 2 in the log-σ block, a missing 1/σ) is off by many standard errors.
pub fn mc_check_score(
    n: usize,
    fisher: &DMatrix<f64>,
    mut sample_score: impl FnMut() -> DVector<f64>,
    what: &str,
) {
    let d = fisher.nrows();
    let mut sum = DVector::<f64>::zeros(d);
    let mut sum_outer = DMatrix::<f64>::zeros(d, d);
    let mut sum_outer_sq = DMatrix::<f64>::zeros(d, d);
    for _ in 0..n {
        let u = sample_score();
        assert_eq!(u.len(), d, "{what}: score length");
        sum += &u;
        for r in 0..d {
            for c in 0..d {
                let v = u[r] * u[c];
                sum_outer[(r, c)] += v;
                sum_outer_sq[(r, c)] += v * v;
            }
        }
    }
    let nf = n as f64;
    for i in 0..d {
        let mean = sum[i] / nf;
        let se = (fisher[(i, i)] / nf).sqrt();
        assert!(
            mean.abs() <= 5.0 * se,
            "{what}: E[u_{i}] = {mean}, expected 0 ± {}",
            5.0 * se
        );
    }
    for r in 0..d {
        for c in 0..d {
            let mean = sum_outer[(r, c)] / nf;
            let var = (sum_outer_sq[(r, c)] / nf - mean * mean).max(0.0);
            let se = (var / nf).sqrt();
            let want = fisher[(r, c)];
            assert!(
                (mean - want).abs() <= 5.0 * se + 1e-12,
                "{what}: E[u u^T]({r},{c}) = {mean}, expected {want} ± {}",
                5.0 * se
            );
        }
    }
}
