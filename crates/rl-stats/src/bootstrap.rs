//! Percentile bootstrap confidence intervals, stratified and seeded.
//!
//! A replicate resamples every stratum with replacement, independently and keeping its size
//! (rliable's `StratifiedBootstrap`: strata are tasks there; here one comparison has one task,
//! so the strata are the methods: a per-method statistic resamples that method's runs, a
//! two-method statistic resamples each method's runs on its own). The statistic is computed on
//! every replicate, and the `(1 ± c)/2` type-7 percentiles of the replicates (NumPy's
//! `percentile`, as rliable) are the interval.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{check, StatsError};
use crate::order::quantile_sorted;

/// Bootstrap settings: number of replicates, confidence level and seed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Bootstrap {
    pub reps: usize,
    /// Confidence level in (0, 1), e.g. 0.95.
    pub confidence: f64,
    pub seed: u64,
}

impl Default for Bootstrap {
    /// 10 000 replicates, 95 %, seed 0.
    fn default() -> Self {
        Bootstrap {
            reps: 10_000,
            confidence: 0.95,
            seed: 0,
        }
    }
}

/// 64-bit FNV-1a of a label: a stable stream number (not `std`'s hasher, whose output may change
/// between Rust releases).
fn fnv1a(label: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in label.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Most replicates [`Bootstrap::validate`] accepts.
pub const MAX_REPS: usize = 1_000_000;

impl Bootstrap {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), StatsError> {
        if self.reps == 0 {
            return Err(StatsError::Invalid {
                name: "bootstrap replicates",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        if self.reps > MAX_REPS {
            return Err(StatsError::Invalid {
                name: "bootstrap replicates",
                value: self.reps.to_string(),
                reason: "must be at most 1 000 000 (one statistic is kept per replicate)",
            });
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(StatsError::Invalid {
                name: "confidence level",
                value: self.confidence.to_string(),
                reason: "must lie strictly between 0 and 1",
            });
        }
        Ok(())
    }

    /// The random stream of the statistic named `label`: ChaCha8 seeded by [`Self::seed`] on
    /// the stream FNV-1a(label). Same seed and label → same draws, whatever else is computed.
    pub fn rng(&self, label: &str) -> ChaCha8Rng {
        let mut r = ChaCha8Rng::seed_from_u64(self.seed);
        r.set_stream(fnv1a(label));
        r
    }

    /// The statistic on [`Self::reps`] stratified replicates of `strata` (each resampled with
    /// replacement to its own size), in draw order.
    pub fn replicates<T>(
        &self,
        label: &str,
        strata: &[&[f64]],
        mut stat: impl FnMut(&[Vec<f64>]) -> T,
    ) -> Result<Vec<T>, StatsError> {
        self.validate()?;
        for s in strata {
            check("bootstrap stratum", s)?;
        }
        let mut rng = self.rng(label);
        let mut buf: Vec<Vec<f64>> = strata.iter().map(|s| vec![0.0; s.len()]).collect();
        let mut out = Vec::with_capacity(self.reps);
        for _ in 0..self.reps {
            for (b, s) in buf.iter_mut().zip(strata) {
                for v in b.iter_mut() {
                    *v = s[rng.random_range(0..s.len())];
                }
            }
            out.push(stat(&buf));
        }
        Ok(out)
    }

    /// The percentile interval `(lo, hi)` of replicate values (sorted in place).
    pub fn percentile_interval(&self, reps: &mut [f64]) -> (f64, f64) {
        reps.sort_by(f64::total_cmp);
        let a = (1.0 - self.confidence) / 2.0;
        (quantile_sorted(reps, a), quantile_sorted(reps, 1.0 - a))
    }

    /// Percentile bootstrap CI of a scalar statistic over stratified replicates.
    pub fn interval(
        &self,
        label: &str,
        strata: &[&[f64]],
        stat: impl FnMut(&[Vec<f64>]) -> f64,
    ) -> Result<(f64, f64), StatsError> {
        let mut r = self.replicates(label, strata, stat)?;
        if let Some(&value) = r.iter().find(|v| !v.is_finite()) {
            return Err(StatsError::NonFinite {
                what: "bootstrap replicate",
                value,
            });
        }
        Ok(self.percentile_interval(&mut r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::order::{iqm_sorted, quantile_sorted};

    fn median(v: &[f64]) -> f64 {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        quantile_sorted(&v, 0.5)
    }

    #[test]
    fn same_seed_and_label_same_draws_other_label_other_draws() {
        let b = Bootstrap {
            reps: 50,
            confidence: 0.9,
            seed: 7,
        };
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let mean = |s: &[Vec<f64>]| s[0].iter().sum::<f64>();
        let r1 = b.replicates("a", &[&x], mean).unwrap();
        let r2 = b.replicates("a", &[&x], mean).unwrap();
        let r3 = b.replicates("b", &[&x], mean).unwrap();
        let r4 = Bootstrap { seed: 8, ..b }
            .replicates("a", &[&x], mean)
            .unwrap();
        assert_eq!(r1, r2);
        assert_ne!(r1, r3);
        assert_ne!(r1, r4);
    }

    #[test]
    fn strata_are_resampled_separately_and_keep_their_size() {
        // a constant stratum stays constant in every replicate; sizes are kept
        let b = Bootstrap {
            reps: 200,
            ..Bootstrap::default()
        };
        let x = [5.0, 5.0, 5.0];
        let y = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let r = b
            .replicates("s", &[&x, &y], |s| {
                assert_eq!((s[0].len(), s[1].len()), (3, 7));
                assert!(s[1].iter().all(|v| y.contains(v)));
                s[0].iter().sum::<f64>()
            })
            .unwrap();
        assert!(r.iter().all(|&v| v == 15.0));
        // a pooled (unstratified) resample would mix the strata; the stratified one never does
        let r = b
            .replicates("s", &[&x, &y], |s| s[0].contains(&1.0))
            .unwrap();
        assert!(r.iter().all(|&v| !v));
    }

    #[test]
    fn refuses_bad_settings_and_samples() {
        let b = Bootstrap::default();
        assert!(Bootstrap { reps: 0, ..b }.validate().is_err());
        assert!(Bootstrap {
            confidence: 1.0,
            ..b
        }
        .validate()
        .is_err());
        assert!(b.replicates("x", &[&[]], |_| 0.0).is_err());
        assert!(b.replicates("x", &[&[f64::INFINITY]], |_| 0.0).is_err());
    }

    /// The bootstrap distribution of a tiny sample can be enumerated: every one of the n^n
    /// ordered resamples is equally likely. Reference values from Python 3 + NumPy 2:
    /// `itertools.product(x, repeat=n)` over all resamples, the statistic on each, and the exact
    /// distribution's 2.5 % and 97.5 % quantiles (the smallest value whose CDF reaches the
    /// level; for these samples the CDF steps over both levels, so the type-7 percentiles of
    /// many replicates converge to those atoms).
    #[test]
    fn matches_the_enumerated_bootstrap_distribution() {
        let b = Bootstrap {
            reps: 40_000,
            confidence: 0.95,
            seed: 1,
        };
        // x = [1, 2, 4, 8, 16], median: 3125 resamples, P(median = v) in REF_MEDIAN_5.
        let x = [1.0, 2.0, 4.0, 8.0, 16.0];
        let reps = b.replicates("m", &[&x], |s| median(&s[0])).unwrap();
        for (v, exact) in REF_MEDIAN_5 {
            let f = reps.iter().filter(|&&r| r == v).count() as f64 / reps.len() as f64;
            // binomial standard error at 40 000 draws is ≤ 0.0025; allow 4 of them
            assert!(
                (f - exact).abs() < 0.01,
                "P(median = {v}) = {f}, exact {exact}"
            );
        }
        let (lo, hi) = b.interval("m", &[&x], |s| median(&s[0])).unwrap();
        assert_eq!((lo, hi), REF_MEDIAN_5_CI);

        // the IQM of x = [1, 2, 4, 8] (n = 4: the mean of the middle two of each resample)
        let x4 = [1.0, 2.0, 4.0, 8.0];
        let iqm = |s: &[Vec<f64>]| {
            let mut v = s[0].clone();
            v.sort_by(f64::total_cmp);
            iqm_sorted(&v)
        };
        let reps = b.replicates("i", &[&x4], iqm).unwrap();
        let mean: f64 = reps.iter().sum::<f64>() / reps.len() as f64;
        assert!((mean - REF_IQM_4_MEAN).abs() < 0.03, "{mean}");
        let (lo, hi) = b.interval("i", &[&x4], iqm).unwrap();
        assert_eq!((lo, hi), REF_IQM_4_CI);
    }

    // Python 3.12, NumPy 2.4.6: counts of numpy.median over the 3125 resamples of
    // [1, 2, 4, 8, 16] are 181, 811, 1141, 811, 181; the CDF is 0.058 at 1 and 0.942 at 8, so
    // the exact 95 % percentile interval is [1, 16].
    const REF_MEDIAN_5: [(f64, f64); 5] = [
        (1.0, 0.05792),
        (2.0, 0.25952),
        (4.0, 0.36512),
        (8.0, 0.25952),
        (16.0, 0.05792),
    ];
    const REF_MEDIAN_5_CI: (f64, f64) = (1.0, 16.0);
    // scipy 1.17.1 scipy.stats.trim_mean(r, 0.25) over the 256 resamples of [1, 2, 4, 8]: mean
    // 3.46875 (= 888/256); CDF 0.0508 at 1 and 0.949 at 6, so the 95 % interval is [1, 8].
    const REF_IQM_4_MEAN: f64 = 3.46875;
    const REF_IQM_4_CI: (f64, f64) = (1.0, 8.0);
}
