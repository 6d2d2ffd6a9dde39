//! Rank statistics: the probability of improvement and the Mann–Whitney U test.

use crate::error::{check, StatsError};

/// Largest size of either sample for which [`mann_whitney_u`] uses the exact null distribution
/// (when there are no ties).
pub const EXACT_MAX: usize = 30;

/// P(X < Y) + ½ P(X = Y) for X drawn from `x` and Y from `y` independently: the share of all
/// pairs (x_i, y_j) with x_i < y_j, ties counting one half. With rollouts-to-threshold (lower is
/// better) it is the probability that a run of X improves on a run of Y (rliable's probability
/// of improvement, with the order reversed because rliable's scores are higher-is-better).
/// Equals `U_y / (m n)`, the Mann–Whitney U of `y`, normalised.
pub fn prob_less(x: &[f64], y: &[f64]) -> Result<f64, StatsError> {
    check("probability of improvement (X)", x)?;
    check("probability of improvement (Y)", y)?;
    Ok(prob_less_unchecked(x, y))
}

/// [`prob_less`] without the checks (for bootstrap replicates of checked samples).
pub fn prob_less_unchecked(x: &[f64], y: &[f64]) -> f64 {
    let mut s = 0.0;
    for &a in x {
        for &b in y {
            if a < b {
                s += 1.0;
            } else if a == b {
                s += 0.5;
            }
        }
    }
    s / (x.len() * y.len()) as f64
}

/// Which null distribution a p-value comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PMethod {
    /// The exact permutation distribution of U (no ties, both samples ≤ [`EXACT_MAX`]).
    Exact,
    /// The normal approximation with tie correction of the variance and continuity correction.
    Asymptotic,
}

/// The result of a two-sided Mann–Whitney U test.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MannWhitney {
    /// U of `x`: the number of pairs with x_i > y_j, ties counting ½ (SciPy's `statistic`).
    pub u: f64,
    /// Two-sided p-value of "X and Y have the same distribution".
    pub p_value: f64,
    pub method: PMethod,
}

/// The two-sided Mann–Whitney U test of `x` against `y`.
///
/// - Without ties and with both samples of at most [`EXACT_MAX`] runs: exact, `p = min(1,
///   2 P(U ≥ max(U_x, U_y)))` under the permutation distribution of U, computed by the
///   recursion on the largest observation, `P_{m,n}(u) = m/(m+n) P_{m−1,n}(u−n) + n/(m+n)
///   P_{m,n−1}(u)` (in probabilities, so it does not overflow).
/// - Otherwise (ties, e.g. censored runs, or larger samples): `z = (max(U_x, U_y) − mn/2 − ½) / σ`
///   with `σ² = mn/12 · ((N + 1) − Σ(t³ − t) / (N (N − 1)))` over tie groups of size t,
///   `p = min(1, 2 (1 − Φ(z)))`; when every value is tied (σ = 0), p = 1.
///
/// Both match `scipy.stats.mannwhitneyu(x, y, alternative='two-sided')` with
/// `method='exact'` / `method='asymptotic'` (continuity correction on, SciPy's default).
pub fn mann_whitney_u(x: &[f64], y: &[f64]) -> Result<MannWhitney, StatsError> {
    check("Mann-Whitney U (X)", x)?;
    check("Mann-Whitney U (Y)", y)?;
    let (m, n) = (x.len(), y.len());
    let mn = (m * n) as f64;
    let u_x = mn * (1.0 - prob_less_unchecked(x, y));
    let u_x = u_x.round_ties_even_half();
    let mut all: Vec<f64> = x.iter().chain(y).copied().collect();
    all.sort_by(f64::total_cmp);
    let mut tie_term = 0.0;
    let mut i = 0;
    while i < all.len() {
        let mut j = i + 1;
        while j < all.len() && all[j] == all[i] {
            j += 1;
        }
        let t = (j - i) as f64;
        tie_term += t * t * t - t;
        i = j;
    }
    let big = u_x.max(mn - u_x);
    if tie_term == 0.0 && m <= EXACT_MAX && n <= EXACT_MAX {
        let dist = u_distribution(m, n);
        // U is an integer without ties
        let k = big.round() as usize;
        let tail: f64 = dist[k..].iter().sum();
        return Ok(MannWhitney {
            u: u_x,
            p_value: (2.0 * tail).min(1.0),
            method: PMethod::Exact,
        });
    }
    let big_n = (m + n) as f64;
    let var = mn / 12.0 * ((big_n + 1.0) - tie_term / (big_n * (big_n - 1.0)));
    let p = if var <= 0.0 {
        1.0
    } else {
        let z = (big - mn / 2.0 - 0.5) / var.sqrt();
        (2.0 * normal_sf(z)).min(1.0)
    };
    Ok(MannWhitney {
        u: u_x,
        p_value: p,
        method: PMethod::Asymptotic,
    })
}

/// Rounds a sum of halves that picked up floating error back onto the half-integer grid.
trait HalfGrid {
    fn round_ties_even_half(self) -> f64;
}
impl HalfGrid for f64 {
    fn round_ties_even_half(self) -> f64 {
        (self * 2.0).round() / 2.0
    }
}

/// 1 − Φ(z) for the standard normal, through `erfc` (accurate in the far tail).
pub fn normal_sf(z: f64) -> f64 {
    0.5 * libm::erfc(z / std::f64::consts::SQRT_2)
}

/// The null distribution of U for samples of sizes m and n without ties: `P[u]`, u = 0..=mn.
pub fn u_distribution(m: usize, n: usize) -> Vec<f64> {
    // prev[j] = P_{i-1, j}, cur[j] = P_{i, j}
    let mut prev: Vec<Vec<f64>> = (0..=n).map(|_| vec![1.0]).collect(); // P_{0, j}(0) = 1
    for i in 1..=m {
        let mut cur: Vec<Vec<f64>> = Vec::with_capacity(n + 1);
        cur.push(vec![1.0]); // P_{i, 0}(0) = 1
        for j in 1..=n {
            let mut p = vec![0.0; i * j + 1];
            let a = i as f64 / (i + j) as f64;
            let b = j as f64 / (i + j) as f64;
            // largest observation from x: every y is below it, U gains j
            for (u, v) in prev[j].iter().enumerate() {
                p[u + j] += a * v;
            }
            for (u, v) in cur[j - 1].iter().enumerate() {
                p[u] += b * v;
            }
            cur.push(p);
        }
        prev = cur;
    }
    prev.swap_remove(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1e-300)
    }

    #[test]
    fn u_distribution_is_the_permutation_distribution() {
        // m = n = 2: the C(4,2) = 6 arrangements give U = 0,1,2,2,3,4
        let d = u_distribution(2, 2);
        let six = [1.0, 1.0, 2.0, 1.0, 1.0].map(|c: f64| c / 6.0);
        for (a, b) in d.iter().zip(six) {
            assert!(close(*a, b, 1e-15));
        }
        for (m, n) in [(1, 1), (3, 5), (7, 4), (12, 15)] {
            let d = u_distribution(m, n);
            assert_eq!(d.len(), m * n + 1);
            assert!((d.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            // symmetric about mn/2
            for u in 0..=m * n {
                assert!((d[u] - d[m * n - u]).abs() < 1e-15);
            }
        }
        // P(U = 0) = 1 / C(m + n, m)
        assert!(close(u_distribution(5, 6)[0], 1.0 / 462.0, 1e-12));
    }

    /// Reference values: scipy 1.17.1,
    /// `scipy.stats.mannwhitneyu(x, y, alternative='two-sided', method=M)` (statistic, pvalue).
    #[test]
    fn matches_scipy_mannwhitneyu() {
        type Case = (&'static [f64], &'static [f64], PMethod, f64, f64);
        let cases: [Case; 5] = [
            (
                &[3.0, 7.0, 12.0, 15.0, 20.0],
                &[1.0, 2.0, 4.0, 5.0, 6.0, 8.0],
                PMethod::Exact,
                25.0,
                0.08225108225108226,
            ),
            (
                &[19.0, 22.0, 16.0, 29.0, 24.0],
                &[20.0, 11.0, 17.0, 12.0],
                PMethod::Exact,
                17.0,
                0.1111111111111111,
            ),
            (
                &[1.5, 2.5, 3.5],
                &[10.0, 11.0, 12.0, 13.0],
                PMethod::Exact,
                0.0,
                0.05714285714285714,
            ),
            // censored runs (201 = budget 200 + 1) tie: method='asymptotic'
            (
                &[40.0, 60.0, 201.0, 201.0, 35.0],
                &[80.0, 120.0, 201.0, 201.0, 201.0, 90.0],
                PMethod::Asymptotic,
                9.0,
                0.2922631684464434,
            ),
            (
                &[1.0, 2.0, 2.0, 3.0, 3.0, 3.0],
                &[2.0, 3.0, 4.0, 4.0, 5.0],
                PMethod::Asymptotic,
                5.5,
                0.08871369199677616,
            ),
        ];
        for (x, y, method, u, p) in cases {
            let r = mann_whitney_u(x, y).unwrap();
            assert_eq!((r.method, r.u), (method, u), "{x:?} {y:?}");
            assert!(
                close(r.p_value, p, 1e-9),
                "{x:?} {y:?}: {} vs {p}",
                r.p_value
            );
        }
        // 12 vs 15, exact: (22.0, 0.0004773393250981083)
        let x = [
            12.1, 3.3, 8.8, 15.2, 9.9, 2.2, 7.7, 4.4, 11.0, 6.6, 13.3, 5.5,
        ];
        let y = [
            10.5, 14.5, 16.5, 18.5, 9.5, 20.5, 12.5, 17.5, 19.5, 8.5, 21.5, 22.5, 11.5, 13.5, 15.5,
        ];
        let r = mann_whitney_u(&x, &y).unwrap();
        assert_eq!((r.method, r.u), (PMethod::Exact, 22.0));
        assert!(
            close(r.p_value, 0.0004773393250981083, 1e-9),
            "{}",
            r.p_value
        );
        // 25 vs 30 (the exact limit), x = 1..=25, y = 3.25 + 1.1 k: (236.0, 0.0183630705671177)
        let x: Vec<f64> = (1..=25).map(|v| v as f64).collect();
        let y: Vec<f64> = (0..30)
            .map(|k| ((3.25 + 1.1 * k as f64) * 100.0).round() / 100.0)
            .collect();
        let r = mann_whitney_u(&x, &y).unwrap();
        assert_eq!((r.method, r.u), (PMethod::Exact, 236.0));
        assert!(close(r.p_value, 0.0183630705671177, 1e-9), "{}", r.p_value);
        // everything tied: scipy gives p = 1.0 (3.0, 1.0)
        let r = mann_whitney_u(&[5.0; 3], &[5.0; 2]).unwrap();
        assert_eq!((r.u, r.p_value, r.method), (3.0, 1.0, PMethod::Asymptotic));
        // more than EXACT_MAX runs without ties: asymptotic
        let big: Vec<f64> = (0..31).map(|v| v as f64).collect();
        let r = mann_whitney_u(&big, &[100.5]).unwrap();
        assert_eq!(r.method, PMethod::Asymptotic);
    }

    #[test]
    fn prob_less_counts_pairs_and_half_ties() {
        // pairs by hand (Python: sum((a < b) + 0.5 * (a == b)) / (m n)): 0.7 and 0.81666…
        assert!(close(
            prob_less(
                &[40.0, 60.0, 201.0, 201.0, 35.0],
                &[80.0, 120.0, 201.0, 201.0, 201.0, 90.0]
            )
            .unwrap(),
            0.7,
            1e-15
        ));
        assert!(close(
            prob_less(&[1.0, 2.0, 2.0, 3.0, 3.0, 3.0], &[2.0, 3.0, 4.0, 4.0, 5.0]).unwrap(),
            49.0 / 60.0,
            1e-15
        ));
        assert_eq!(prob_less(&[1.0], &[1.0]), Ok(0.5));
        assert_eq!(prob_less(&[1.0, 2.0], &[3.0]), Ok(1.0));
        // P(X < Y) + P(Y < X) = 1, and it is U_y / mn
        let x = [3.0, 7.0, 7.0, 1.0];
        let y = [7.0, 2.0, 9.0];
        let p = prob_less(&x, &y).unwrap() + prob_less(&y, &x).unwrap();
        assert!(close(p, 1.0, 1e-15));
        let u_y = mann_whitney_u(&y, &x).unwrap().u;
        assert!(close(prob_less(&x, &y).unwrap(), u_y / 12.0, 1e-15));
        assert!(prob_less(&[], &[1.0]).is_err());
    }

    #[test]
    fn normal_tail() {
        // scipy.stats.norm.sf: sf(0) = 0.5, sf(1.959963984540054) = 0.025, sf(8) = 6.22096057427174e-16
        assert_eq!(normal_sf(0.0), 0.5);
        assert!(close(normal_sf(1.959963984540054), 0.025, 1e-12));
        assert!(close(normal_sf(8.0), 6.22096057427174e-16, 1e-9));
    }
}
