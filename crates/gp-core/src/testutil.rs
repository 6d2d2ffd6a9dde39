//! Shared test helpers.

/// Central finite differences (f(x + h e_j) − f(x − h e_j)) / 2h of `f` at `x`, one per
/// coordinate, with the fixed step `h`.
pub fn central_differences(x: &[f64], h: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    (0..x.len())
        .map(|j| {
            let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
            xp[j] += h;
            xm[j] -= h;
            (f(&xp) - f(&xm)) / (2.0 * h)
        })
        .collect()
}
