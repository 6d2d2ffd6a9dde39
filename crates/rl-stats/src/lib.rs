//! # rl-stats: statistics for comparing RL methods that hold up in a paper
//!
//! The aggregates and interval estimates recommended by Agarwal et al., "Deep Reinforcement
//! Learning at the Edge of the Statistical Precipice" (NeurIPS 2021, the `rliable` library),
//! plus the Mann–Whitney U test, for samples of one number per run (here: rollouts to reach a
//! return threshold, lower is better).
//!
//! - [`order`]: type-7 quantiles, the median and the interquartile mean (IQM: the mean of the
//!   middle 50 % of the sorted runs, observations at the quartiles weighted fractionally).
//! - [`bootstrap`]: percentile bootstrap confidence intervals, stratified (every stratum, e.g.
//!   a method or a task, is resampled with replacement on its own, keeping its size), seeded.
//! - [`rank`]: the probability of improvement P(X < Y) (ties count ½) and the two-sided
//!   Mann–Whitney U test (exact null distribution without ties and for samples of at most
//!   [`rank::EXACT_MAX`] runs each; otherwise the normal approximation with tie and continuity
//!   correction).
//! - [`profile`]: performance profiles, the fraction of runs that reached the threshold within
//!   `r` rollouts.
//! - [`summary`]: everything above for one method ([`summary::method_stats`]) and for a method
//!   against a reference ([`summary::pair_stats`]), with censoring.
//!
//! ## Censoring
//! A run that never reaches the threshold within its budget `B` has an unknown number of
//! rollouts-to-threshold, only known to be `> B`. Such a run enters every statistic with the
//! value `B + 1` ([`censor_level`]): it ranks after every run that reached the threshold, and
//! all censored runs tie with each other. Consequences, all reported by [`summary::Bound`]:
//! - the rank statistics (P(X < Y), Mann–Whitney U) are exact for this ordering: a censored
//!   run is worse than any run that reached, and two censored runs are a tie;
//! - the median and the IQM are non-decreasing in every value, so when a censored run carries
//!   weight in them they are *lower bounds* of the uncensored value (`≥`); a value of exactly
//!   `B + 1` means "more than `B`";
//! - a bootstrap CI bound is a lower bound as soon as the replicate(s) it is read from include
//!   a censored run with weight, so a CI whose upper end is censored says "at least this";
//! - a ratio of medians X/Y is a lower bound when only X's median is censored, an upper bound
//!   when only Y's is, and unknown when both are.
//!
//! Everything is deterministic: the bootstrap draws from ChaCha8 seeded by
//! [`bootstrap::Bootstrap::seed`], one stream per statistic label, so the interval of one method
//! does not depend on which other methods were compared alongside it.

pub mod bootstrap;
pub mod error;
pub mod order;
pub mod profile;
pub mod rank;
pub mod summary;

pub use bootstrap::Bootstrap;
pub use error::StatsError;
pub use order::{iqm, median, quantile};
pub use rank::{mann_whitney_u, prob_less, MannWhitney, PMethod};
pub use summary::{method_stats, pair_stats, Bound, Estimate, Interval, MethodStats, PairStats};

/// The value a run that never reached the threshold within `budget` rollouts takes in every
/// statistic: `budget + 1`, i.e. "more than the budget".
pub fn censor_level(budget: usize) -> f64 {
    budget as f64 + 1.0
}
