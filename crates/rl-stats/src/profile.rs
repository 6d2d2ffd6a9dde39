//! Performance profiles: the fraction of runs that reached the threshold within `r` rollouts.

use crate::error::{check, StatsError};

/// The fraction of runs with a value ≤ `r`; censored runs (value ≥ `censor_level`) never count,
/// so the profile of a method tops out at its share of runs that reached the threshold.
pub fn fraction_within(values: &[f64], censor_level: f64, r: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values
        .iter()
        .filter(|&&v| v < censor_level && v <= r)
        .count() as f64
        / values.len() as f64
}

/// The profile as a right-continuous step function: `(0, F(0))` and then `(v, F(v))` at every
/// distinct value `v` at which a run reached the threshold, in increasing order.
pub fn profile_steps(values: &[f64], censor_level: f64) -> Result<Vec<(f64, f64)>, StatsError> {
    check("performance profile", values)?;
    let mut reached: Vec<f64> = values
        .iter()
        .copied()
        .filter(|&v| v < censor_level)
        .collect();
    reached.sort_by(f64::total_cmp);
    reached.dedup();
    let mut out = vec![(0.0, fraction_within(values, censor_level, 0.0))];
    for v in reached {
        if v > 0.0 {
            out.push((v, fraction_within(values, censor_level, v)));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_at_every_reached_value_and_censored_runs_never_count() {
        let x = [30.0, 10.0, 201.0, 30.0, 50.0];
        let s = profile_steps(&x, 201.0).unwrap();
        assert_eq!(s, vec![(0.0, 0.0), (10.0, 0.2), (30.0, 0.6), (50.0, 0.8)]);
        assert_eq!(fraction_within(&x, 201.0, 1e9), 0.8);
        assert_eq!(fraction_within(&x, 201.0, 29.9), 0.2);
        assert_eq!(
            profile_steps(&[0.0, 5.0], 9.0).unwrap(),
            vec![(0.0, 0.5), (5.0, 1.0)]
        );
        assert!(profile_steps(&[], 1.0).is_err());
    }
}
