//! Everything `compare` reports, with censoring: per-method median and IQM with CIs, and a
//! method against a reference (ratio of medians, probability of improvement, Mann–Whitney U).
//!
//! Values are rollouts-to-threshold, censored runs carry [`crate::censor_level`]; see the crate
//! documentation for what censoring does to each statistic.

use crate::bootstrap::Bootstrap;
use crate::error::{check, StatsError};
use crate::order::{iqm_sorted, iqm_top_index, quantile_weights};
use crate::rank::{mann_whitney_u, prob_less_unchecked, MannWhitney};

/// How a reported number relates to the value it would have without censoring.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Bound {
    /// No censored run carries weight: the number is what it says.
    Exact,
    /// Censored runs carry weight and push the number down: the uncensored value is ≥ it.
    AtLeast,
    /// The uncensored value is ≤ it (a censored denominator).
    AtMost,
    /// Censoring pushes both ways (censored numerator and denominator).
    Unknown,
}

impl Bound {
    /// The bound of a number computed from two numbers with bounds `self` and `other`, both
    /// entering with a positive sign (a weighted mean, a product).
    pub fn join(self, other: Bound) -> Bound {
        use Bound::*;
        match (self, other) {
            (Exact, b) | (b, Exact) => b,
            (a, b) if a == b => a,
            _ => Unknown,
        }
    }

    /// The bound of `1 / v` for `v` with bound `self`.
    pub fn invert(self) -> Bound {
        match self {
            Bound::AtLeast => Bound::AtMost,
            Bound::AtMost => Bound::AtLeast,
            b => b,
        }
    }

    /// `"≥ "`, `"≤ "`, `"? "` or `""`, for tables.
    pub fn prefix(self) -> &'static str {
        match self {
            Bound::Exact => "",
            Bound::AtLeast => "≥ ",
            Bound::AtMost => "≤ ",
            Bound::Unknown => "? ",
        }
    }
}

/// A number and its [`Bound`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Estimate {
    pub value: f64,
    pub bound: Bound,
}

/// A point estimate with its percentile bootstrap confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Interval {
    pub estimate: Estimate,
    pub lo: Estimate,
    pub hi: Estimate,
}

/// Statistics of one method's runs.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MethodStats {
    pub runs: usize,
    /// Runs that reached the threshold (value below the censoring level).
    pub reached: usize,
    pub share_reached: f64,
    pub median: Interval,
    pub iqm: Interval,
}

/// A method (X) against a reference (Y).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PairStats {
    /// median(X) / median(Y); `None` when the reference has a run at 0 (a zero median possible).
    pub ratio_of_medians: Option<Interval>,
    /// P(X < Y) + ½ P(X = Y): X needs fewer rollouts than Y.
    pub prob_improvement: Interval,
    pub mann_whitney: MannWhitney,
}

fn sorted_copy(v: &[f64]) -> Vec<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s
}

/// The median of a sorted sample and whether a censored run carries weight in it.
fn median_est(sorted: &[f64], level: f64) -> Estimate {
    let [(lo, wl), (hi, wh)] = quantile_weights(sorted.len(), 0.5);
    let censored = (wl > 0.0 && sorted[lo] >= level) || (wh > 0.0 && sorted[hi] >= level);
    let value = if wh == 0.0 {
        sorted[lo]
    } else {
        wl * sorted[lo] + wh * sorted[hi]
    };
    Estimate {
        value,
        bound: if censored {
            Bound::AtLeast
        } else {
            Bound::Exact
        },
    }
}

/// The IQM of a sorted sample and whether a censored run carries weight in it.
fn iqm_est(sorted: &[f64], level: f64) -> Estimate {
    Estimate {
        value: iqm_sorted(sorted),
        bound: if sorted[iqm_top_index(sorted.len())] >= level {
            Bound::AtLeast
        } else {
            Bound::Exact
        },
    }
}

/// The percentile interval of replicate estimates; a bound read from replicates inherits their
/// bounds (joined over the one or two replicates the type-7 percentile interpolates).
fn interval_of(boot: &Bootstrap, estimate: Estimate, mut reps: Vec<Estimate>) -> Interval {
    reps.sort_by(|a, b| a.value.total_cmp(&b.value).then(a.bound.cmp(&b.bound)));
    let at = |q: f64| {
        let [(lo, wl), (hi, wh)] = quantile_weights(reps.len(), q);
        if wh == 0.0 {
            reps[lo]
        } else {
            let mut bound = Bound::Exact;
            if wl > 0.0 {
                bound = bound.join(reps[lo].bound);
            }
            bound = bound.join(reps[hi].bound);
            Estimate {
                value: wl * reps[lo].value + wh * reps[hi].value,
                bound,
            }
        }
    };
    let a = (1.0 - boot.confidence) / 2.0;
    Interval {
        estimate,
        lo: at(a),
        hi: at(1.0 - a),
    }
}

/// Median and IQM with stratified-bootstrap CIs, and the share of runs that reached the
/// threshold, of one method's rollouts-to-threshold `values` (censored runs ≥ `level`).
/// `label` names the bootstrap streams (`<label>/median`, `<label>/iqm`).
pub fn method_stats(
    values: &[f64],
    level: f64,
    boot: &Bootstrap,
    label: &str,
) -> Result<MethodStats, StatsError> {
    check("rollouts to threshold", values)?;
    let s = sorted_copy(values);
    let reached = values.iter().filter(|&&v| v < level).count();
    let med = boot.replicates(&format!("{label}/median"), &[values], |r| {
        median_est(&sorted_copy(&r[0]), level)
    })?;
    let iqm = boot.replicates(&format!("{label}/iqm"), &[values], |r| {
        iqm_est(&sorted_copy(&r[0]), level)
    })?;
    Ok(MethodStats {
        runs: values.len(),
        reached,
        share_reached: reached as f64 / values.len() as f64,
        median: interval_of(boot, median_est(&s, level), med),
        iqm: interval_of(boot, iqm_est(&s, level), iqm),
    })
}

/// Method `x` against reference `y`: ratio of medians and probability of improvement with
/// stratified-bootstrap CIs (x and y resampled separately), and the Mann–Whitney U test.
pub fn pair_stats(
    x: &[f64],
    y: &[f64],
    level: f64,
    boot: &Bootstrap,
    label: &str,
) -> Result<PairStats, StatsError> {
    let mann_whitney = mann_whitney_u(x, y)?;
    let ratio = |a: &[f64], b: &[f64]| {
        let (mx, my) = (
            median_est(&sorted_copy(a), level),
            median_est(&sorted_copy(b), level),
        );
        Estimate {
            value: mx.value / my.value,
            bound: mx.bound.join(my.bound.invert()),
        }
    };
    let ratio_of_medians = if y.iter().all(|&v| v > 0.0) {
        let reps = boot.replicates(&format!("{label}/ratio"), &[x, y], |r| ratio(&r[0], &r[1]))?;
        Some(interval_of(boot, ratio(x, y), reps))
    } else {
        None
    };
    let exact = |value| Estimate {
        value,
        bound: Bound::Exact,
    };
    let reps = boot.replicates(&format!("{label}/prob_improvement"), &[x, y], |r| {
        exact(prob_less_unchecked(&r[0], &r[1]))
    })?;
    Ok(PairStats {
        ratio_of_medians,
        prob_improvement: interval_of(boot, exact(prob_less_unchecked(x, y)), reps),
        mann_whitney,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn censoring_marks_lower_bounds() {
        let b = Bootstrap {
            reps: 2000,
            ..Bootstrap::default()
        };
        // 5 runs, budget 100 → level 101; two censored: the median (3rd) is not censored, the
        // IQM (weights .75 on the 4th) is
        let x = [10.0, 20.0, 30.0, 101.0, 101.0];
        let s = method_stats(&x, 101.0, &b, "m").unwrap();
        assert_eq!((s.runs, s.reached), (5, 3));
        assert_eq!(s.share_reached, 0.6);
        assert_eq!(
            s.median.estimate,
            Estimate {
                value: 30.0,
                bound: Bound::Exact
            }
        );
        assert_eq!(s.iqm.estimate.bound, Bound::AtLeast);
        assert!((s.iqm.estimate.value - (0.75 * 20.0 + 30.0 + 0.75 * 101.0) / 2.5).abs() < 1e-12);
        // upper CI end: a replicate with ≥ 3 censored runs has a censored median
        assert_eq!(
            s.median.hi,
            Estimate {
                value: 101.0,
                bound: Bound::AtLeast
            }
        );
        assert_eq!(s.median.lo.bound, Bound::Exact);
        assert!(s.median.lo.value <= 30.0 && s.iqm.lo.value <= s.iqm.estimate.value);
        // deterministic
        assert_eq!(method_stats(&x, 101.0, &b, "m").unwrap(), s);
        // nothing censored
        let s = method_stats(&[1.0, 2.0, 3.0], 101.0, &b, "m").unwrap();
        assert_eq!(s.median.hi.bound, Bound::Exact);
        assert_eq!(s.median.estimate.value, 2.0);
    }

    #[test]
    fn pair_statistics_and_their_bounds() {
        let b = Bootstrap {
            reps: 4000,
            ..Bootstrap::default()
        };
        let x = [10.0, 12.0, 14.0, 16.0];
        let y = [20.0, 24.0, 28.0, 101.0];
        let p = pair_stats(&x, &y, 101.0, &b, "x-vs-y").unwrap();
        let r = p.ratio_of_medians.unwrap();
        assert_eq!(
            r.estimate,
            Estimate {
                value: 13.0 / 26.0,
                bound: Bound::Exact
            }
        );
        // every x is below every y: P = 1 in every replicate
        assert_eq!(p.prob_improvement.estimate.value, 1.0);
        assert_eq!(
            (p.prob_improvement.lo.value, p.prob_improvement.hi.value),
            (1.0, 1.0)
        );
        // scipy 1.17.1 mannwhitneyu([10,12,14,16], [20,24,28,101], method='exact'): (0.0, 0.02857142857142857)
        assert_eq!(p.mann_whitney.u, 0.0);
        assert!((p.mann_whitney.p_value - 0.02857142857142857).abs() < 1e-12);
        // a replicate of y with ≥ 3 copies of 101 has a censored median, so the ratio there is an
        // upper bound: the low end of the CI is marked ≤
        assert_eq!(r.lo.bound, Bound::AtMost);
        assert!(r.lo.value < r.estimate.value && r.estimate.value < r.hi.value);
        // censored numerator and denominator: unknown direction
        let c = pair_stats(&[101.0; 3], &[101.0; 3], 101.0, &b, "c").unwrap();
        assert_eq!(c.ratio_of_medians.unwrap().estimate.bound, Bound::Unknown);
        assert_eq!(c.prob_improvement.estimate.value, 0.5);
        assert_eq!(c.mann_whitney.p_value, 1.0);
        // a zero in the reference: no ratio
        assert!(pair_stats(&x, &[0.0, 5.0], 101.0, &b, "z")
            .unwrap()
            .ratio_of_medians
            .is_none());
    }

    #[test]
    fn bound_algebra() {
        use Bound::*;
        assert_eq!(Exact.join(AtLeast), AtLeast);
        assert_eq!(AtLeast.join(AtLeast), AtLeast);
        assert_eq!(AtLeast.join(AtMost), Unknown);
        assert_eq!(AtMost.invert(), AtLeast);
        assert_eq!(Unknown.invert(), Unknown);
    }
}
