//! Small statistics used by the estimators and the comparison: batch standardisation and
//! order statistics.

/// Mean of a non-empty slice (0 for an empty one).
pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    x.iter().sum::<f64>() / x.len() as f64
}

/// Population standard deviation (divides by n).
pub fn std_dev(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let m = mean(x);
    (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / x.len() as f64).sqrt()
}

/// Standardised returns of a batch, `(r - mean) / std`: a baseline and a scale in one. A
/// batch whose returns are all equal (or of one episode) carries no direction and maps to
/// zeros.
pub fn standardise(returns: &[f64]) -> Vec<f64> {
    standardise_with_scale(returns).0
}

/// [`standardise`], with the baseline and the scale it used: `(r̃, mean, scale)`, the scale
/// infinite for a batch of equal returns (so that r = mean + scale · r̃ undoes it elsewhere).
pub fn standardise_with_scale(returns: &[f64]) -> (Vec<f64>, f64, f64) {
    let m = mean(returns);
    let s = std_dev(returns);
    let scale = if s > 1e-12 * (1.0 + m.abs()) {
        s
    } else {
        f64::INFINITY
    };
    (returns.iter().map(|r| (r - m) / scale).collect(), m, scale)
}

/// The q-quantile (0 ≤ q ≤ 1) by linear interpolation between order statistics (the
/// "type 7" rule of R and NumPy). `None` for an empty slice.
pub fn quantile(x: &[f64], q: f64) -> Option<f64> {
    if x.is_empty() {
        return None;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let h = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = h.floor() as usize;
    let hi = h.ceil() as usize;
    Some(v[lo] + (h - lo as f64) * (v[hi] - v[lo]))
}

/// Median (type-7 quantile 0.5).
pub fn median(x: &[f64]) -> Option<f64> {
    quantile(x, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_numpy_type_7() {
        let x = [7.0, 1.0, 3.0, 5.0];
        assert_eq!(median(&x), Some(4.0));
        assert_eq!(quantile(&x, 0.25), Some(2.5));
        assert_eq!(quantile(&x, 0.75), Some(5.5));
        assert_eq!(quantile(&[2.0], 0.9), Some(2.0));
        assert_eq!(median(&[]), None);
    }

    #[test]
    fn standardised_batch_has_zero_mean_unit_spread() {
        let z = standardise(&[1.0, 2.0, 3.0, 10.0]);
        assert!(mean(&z).abs() < 1e-12);
        assert!((std_dev(&z) - 1.0).abs() < 1e-12);
        assert_eq!(standardise(&[4.0, 4.0]), vec![0.0, 0.0]);
        assert_eq!(standardise(&[4.0]), vec![0.0]);
    }
}
