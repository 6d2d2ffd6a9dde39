//! Order statistics: type-7 quantiles, the median and the interquartile mean.

use crate::error::{check, StatsError};

/// A sorted copy of `x` (errors on an empty sample or a non-finite value).
pub fn sorted(what: &'static str, x: &[f64]) -> Result<Vec<f64>, StatsError> {
    check(what, x)?;
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    Ok(v)
}

/// The two order statistics (0-based indices into the sorted sample of size `n ≥ 1`) and their
/// weights that make up the type-7 q-quantile: `(1 − h + ⌊h⌋)·x₍⌊h⌋₎ + (h − ⌊h⌋)·x₍⌈h⌉₎`,
/// `h = q (n − 1)` (the default of R and NumPy, which rliable uses).
pub fn quantile_weights(n: usize, q: f64) -> [(usize, f64); 2] {
    let h = q.clamp(0.0, 1.0) * (n.max(1) - 1) as f64;
    let lo = h.floor() as usize;
    let hi = (h.ceil() as usize).min(n.max(1) - 1);
    let f = h - lo as f64;
    [(lo, 1.0 - f), (hi, f)]
}

/// The type-7 q-quantile of an already sorted, non-empty sample.
pub fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let [(lo, wl), (hi, wh)] = quantile_weights(v.len(), q);
    if wh == 0.0 {
        v[lo]
    } else {
        wl * v[lo] + wh * v[hi]
    }
}

/// The type-7 q-quantile (0 ≤ q ≤ 1; clamped) of `x`.
pub fn quantile(x: &[f64], q: f64) -> Result<f64, StatsError> {
    if !(0.0..=1.0).contains(&q) {
        return Err(StatsError::Invalid {
            name: "quantile level",
            value: q.to_string(),
            reason: "must lie in [0, 1]",
        });
    }
    Ok(quantile_sorted(&sorted("quantile", x)?, q))
}

/// The median (type-7 quantile ½: the middle value, or the mean of the two middle values).
pub fn median(x: &[f64]) -> Result<f64, StatsError> {
    Ok(quantile_sorted(&sorted("median", x)?, 0.5))
}

/// The weight of every order statistic in the interquartile mean of `n ≥ 1` runs.
///
/// The sorted sample is read as a distribution with mass 1/n on each run, observation `i`
/// (0-based) covering the interval [i/n, (i+1)/n); the IQM is the mean of that distribution over
/// the middle half [¼, ¾]. An observation straddling a quartile counts with the fraction of it
/// that lies inside, so `w_i = 2·|[i/n, (i+1)/n) ∩ [¼, ¾]|`, and the weights sum to 1. Computed
/// in integers (units of 1/(4n)), so the weights are exact: `w_i = L_i / (2n)` with
/// `L_i = |[4i, 4i+4] ∩ [n, 3n]|`.
///
/// For `n` a multiple of 4 this is the plain mean of the middle `n/2` runs, i.e.
/// `scipy.stats.trim_mean(x, 0.25)` (rliable's `aggregate_iqm`); for other `n` trim_mean drops
/// ⌊n/4⌋ runs at each end instead and the two differ.
pub fn iqm_weights(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let a = (4 * i).max(n);
            let b = (4 * i + 4).min(3 * n);
            b.saturating_sub(a) as f64 / (2 * n) as f64
        })
        .collect()
}

/// The interquartile mean of an already sorted, non-empty sample (see [`iqm_weights`]).
pub fn iqm_sorted(v: &[f64]) -> f64 {
    let n = v.len();
    // only indices in [n/4 - 1, 3n/4] carry weight; skip the rest
    let first = (n / 4).saturating_sub(1);
    let last = ((3 * n).div_ceil(4) + 1).min(n);
    let mut s = 0.0;
    for (i, &x) in v.iter().enumerate().take(last).skip(first) {
        let a = (4 * i).max(n);
        let b = (4 * i + 4).min(3 * n);
        let l = b.saturating_sub(a);
        if l > 0 {
            s += l as f64 * x;
        }
    }
    s / (2 * n) as f64
}

/// The interquartile mean of `x` (see [`iqm_weights`]).
pub fn iqm(x: &[f64]) -> Result<f64, StatsError> {
    Ok(iqm_sorted(&sorted("interquartile mean", x)?))
}

/// The largest 0-based index of the sorted sample of size `n` that carries weight in the IQM.
pub fn iqm_top_index(n: usize) -> usize {
    // L_i > 0 ⇔ 4i < 3n (and 4i + 4 > n)
    (3 * n - 1) / 4
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_follow_type_7() {
        // numpy.percentile([7, 1, 3, 5], [25, 50, 75]) = [2.5, 4.0, 5.5] (linear, the default)
        let x = [7.0, 1.0, 3.0, 5.0];
        assert_eq!(median(&x), Ok(4.0));
        assert_eq!(quantile(&x, 0.25), Ok(2.5));
        assert_eq!(quantile(&x, 0.75), Ok(5.5));
        assert_eq!(quantile(&[2.0], 0.9), Ok(2.0));
        assert_eq!(median(&[3.0, 1.0, 2.0]), Ok(2.0));
        assert!(matches!(median(&[]), Err(StatsError::Empty { .. })));
        assert!(matches!(
            median(&[1.0, f64::NAN]),
            Err(StatsError::NonFinite { .. })
        ));
        assert!(matches!(quantile(&x, 1.5), Err(StatsError::Invalid { .. })));
    }

    #[test]
    fn iqm_weights_are_the_middle_half() {
        for n in 1..40 {
            let w = iqm_weights(n);
            let total: f64 = w.iter().sum();
            assert!((total - 1.0).abs() < 1e-12, "n = {n}: {total}");
            // symmetric, and no weight outside the middle half
            for i in 0..n {
                assert_eq!(w[i], w[n - 1 - i], "n = {n}");
                assert!(w[i] <= 1.0 / (n as f64 / 2.0) + 1e-15);
            }
            let top = iqm_top_index(n);
            assert!(
                w[top] > 0.0 && w[top + 1..].iter().all(|&v| v == 0.0),
                "n = {n}"
            );
            // iqm_sorted skips zero-weight indices only
            let v: Vec<f64> = (0..n).map(|i| (i * i) as f64 + 0.5).collect();
            let direct: f64 = w.iter().zip(&v).map(|(a, b)| a * b).sum();
            assert!((iqm_sorted(&v) - direct).abs() < 1e-9 * direct.abs().max(1.0));
        }
        // n = 1, 2: everything is in the middle
        assert_eq!(iqm_weights(1), vec![1.0]);
        assert_eq!(iqm_weights(2), vec![0.5, 0.5]);
    }

    #[test]
    fn iqm_closed_forms() {
        // n = 8: the mean of the 3rd..6th order statistics (3, 4, 6, 7). Reference:
        // scipy 1.17.1 scipy.stats.trim_mean([10, 1, 7, 3, 100, 4, 2, 6], 0.25) = 5.0
        assert_eq!(iqm(&[10.0, 1.0, 7.0, 3.0, 100.0, 4.0, 2.0, 6.0]), Ok(5.0));
        // n = 9 (2.25 runs in each quarter): weights 0.75 on the 3rd and 7th order statistics,
        // 1 on the 4th..6th, over 4.5 runs: (0.75·5 + 7 + 9 + 11 + 0.75·13) / 4.5 = 9
        let odd = [1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 15.0, 17.0];
        assert_eq!(iqm(&odd), Ok(9.0));
        let skew = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 90.0];
        // (0.75·3 + 4 + 5 + 6 + 0.75·7) / 4.5 = 22.5 / 4.5 = 5
        assert!((iqm(&skew).unwrap() - 5.0).abs() < 1e-12);
        // n = 5: quarters of 1.25 runs; weights (0, .75, 1, .75, 0) / 2.5
        let five = [0.0, 4.0, 6.0, 8.0, 1000.0];
        assert!((iqm(&five).unwrap() - (0.75 * 4.0 + 6.0 + 0.75 * 8.0) / 2.5).abs() < 1e-12);
        // order does not matter, constants are fixed points
        assert_eq!(iqm(&[5.0; 7]), Ok(5.0));
    }
}
