//! Three-level active picks: candidates ε ∈ {−a, 0, a}^d with exactly k = ⌈d/2⌉ non-zero
//! coordinates, a = r √(d/k), so that every pick has the squared length d r² of a corner of
//! the box |ε_j| ≤ r.
//!
//! Why: in parameter exploration the whitened score is ũ(ε) = (ε, (ε² − 1)/√2). The
//! continuous sampler's optimum sits at the corners of its box, where every |ε_j| is r, so
//! the std block of every pick's score is the same vector ((r² − 1)/√2 in each coordinate,
//! zero at r = 1): the design says nothing about the stds one by one. Here each pick's std
//! block is a balanced pattern of two values ((a² − 1)/√2 on the support, −1/√2 off it; ±1/√2
//! at r = 1 for even d), which the variance objective spreads over the coordinates just as it
//! spreads the signs of the mean block. Each coordinate's second moment over a uniformly drawn
//! support is k a²/d = r², as at the corners.
//!
//! What it does not fix: every pick has the same |ε|², so Σ_j (ε_j² − 1) takes one value over
//! the whole design and the common mode of the std scores is confounded with the constant
//! (at the corners every std score is). A quadrature over such a design identifies how the
//! stds should move against each other, not how they should move together, and at a = √2 each
//! squared std score is constant too, which Model 1's quadratic kernel needs. On a quadratic
//! return the estimate of the std block is therefore biased (the train crate's estimator tests
//! show it); the shape is kept as a measured ablation.
//!
//! The search is discrete: from random starts, first-improvement local search over two moves,
//! flipping the sign of a non-zero coordinate and moving a non-zero coordinate's level (either
//! sign) to a zero coordinate, until a full pass improves nothing or the sweep limit is
//! reached. Each move costs one evaluation of V(x).

use nalgebra::DVector;
use rand::seq::SliceRandom;
use rand::Rng;

use crate::error::check_len;
use crate::sampler::{Pick, VarianceObjective};
use crate::GpError;

/// A validated three-level sampler over d coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThreeLevelSampler {
    d: usize,
    support: usize,
    level: f64,
    starts: usize,
    sweeps: usize,
}

impl ThreeLevelSampler {
    /// Picks over `d` ≥ 1 coordinates with the squared length d r² (r > 0), from `starts` ≥ 1
    /// random starts of at most `sweeps` passes each.
    pub fn new(d: usize, r: f64, starts: usize, sweeps: usize) -> Result<Self, GpError> {
        if d == 0 {
            return Err(GpError::InvalidParameter {
                name: "dimension",
                value: 0.0,
                reason: "at least one coordinate is needed",
            });
        }
        crate::kernel::check_positive("trust_radius", r)?;
        if starts == 0 {
            return Err(GpError::InvalidParameter {
                name: "starts",
                value: 0.0,
                reason: "at least one start is needed",
            });
        }
        let support = d.div_ceil(2);
        Ok(ThreeLevelSampler {
            d,
            support,
            level: r * (d as f64 / support as f64).sqrt(),
            starts,
            sweeps,
        })
    }

    /// The non-zero level a.
    pub fn level(&self) -> f64 {
        self.level
    }

    /// The number k of non-zero coordinates of every pick.
    pub fn support(&self) -> usize {
        self.support
    }

    /// A uniformly drawn candidate: a random support of k coordinates with random signs.
    fn random_candidate<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..self.d).collect();
        idx.shuffle(rng);
        let mut x = vec![0.0; self.d];
        for &j in &idx[..self.support] {
            x[j] = if rng.random::<bool>() {
                self.level
            } else {
                -self.level
            };
        }
        x
    }

    /// Choose the next point: the candidate of least V(x) found.
    pub fn pick<T, R>(&self, obj: &T, rng: &mut R) -> Result<Pick, GpError>
    where
        T: VarianceObjective + ?Sized,
        R: Rng + ?Sized,
    {
        check_len("three-level sampler", self.d, obj.dim())?;
        let v0 = obj.variance();
        let mut evals = 0usize;
        let mut best: Option<(Vec<f64>, f64)> = None;
        for _ in 0..self.starts {
            let mut x = self.random_candidate(rng);
            let mut f = obj.variance_after(&x);
            evals += 1;
            for _ in 0..self.sweeps {
                let mut improved = false;
                let mut on: Vec<usize> = (0..self.d).filter(|&j| x[j] != 0.0).collect();
                on.shuffle(rng);
                // sign flips
                for &j in &on {
                    x[j] = -x[j];
                    let g = obj.variance_after(&x);
                    evals += 1;
                    if g < f {
                        f = g;
                        improved = true;
                    } else {
                        x[j] = -x[j];
                    }
                }
                // moves of a level from a non-zero coordinate to a zero one
                for &i in &on {
                    let mut off: Vec<usize> = (0..self.d).filter(|&j| x[j] == 0.0).collect();
                    off.shuffle(rng);
                    let level = x[i];
                    x[i] = 0.0;
                    let mut moved = false;
                    'targets: for &j in &off {
                        for v in [level, -level] {
                            x[j] = v;
                            let g = obj.variance_after(&x);
                            evals += 1;
                            if g < f {
                                f = g;
                                improved = true;
                                moved = true;
                                break 'targets;
                            }
                            x[j] = 0.0;
                        }
                    }
                    if !moved {
                        x[i] = level;
                    }
                }
                if !improved {
                    break;
                }
            }
            if best.as_ref().is_none_or(|(_, bf)| f < *bf) {
                best = Some((x, f));
            }
        }
        let (x, variance) = best.expect("at least one start");
        Ok(Pick {
            x: DVector::from_vec(x),
            variance,
            variance_before: v0,
            evaluations: evals,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{LinearFisher, ParameterSpaceScore, Quadrature};
    use rand::SeedableRng;

    fn model2(d: usize) -> Quadrature<LinearFisher<ParameterSpaceScore>> {
        let score = ParameterSpaceScore::new(DVector::from_element(d, 1.0)).unwrap();
        Quadrature::new(LinearFisher::new(score, 1.0, 1.0).unwrap(), 1e-6).unwrap()
    }

    /// The std block's part of the posterior covariance's trace (coordinates d..2d).
    fn std_block_variance(q: &Quadrature<LinearFisher<ParameterSpaceScore>>, d: usize) -> f64 {
        let c = q.gradient_covariance();
        (d..2 * d).map(|j| c[(j, j)]).sum()
    }

    #[test]
    fn picks_have_the_corner_length_a_balanced_support_and_improve_on_random_candidates() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for d in [1, 2, 5, 10] {
            let s = ThreeLevelSampler::new(d, 1.0, 3, 20).unwrap();
            let mut q = model2(d);
            for _ in 0..4 {
                let p = s.pick(&q, &mut rng).unwrap();
                let nz = p.x.iter().filter(|v| **v != 0.0).count();
                assert_eq!(nz, d.div_ceil(2));
                assert!((p.x.norm_squared() - d as f64).abs() < 1e-12);
                assert!(p
                    .x
                    .iter()
                    .all(|v| *v == 0.0 || (v.abs() - s.level()).abs() < 1e-15));
                // no worse than any random candidate of the same shape
                let v = q.variance_after(p.x.as_slice()).unwrap();
                for _ in 0..20 {
                    let c = s.random_candidate(&mut rng);
                    assert!(v <= q.variance_after(&c).unwrap() + 1e-12, "d = {d}");
                }
                q.push(p.x.as_slice()).unwrap();
            }
        }
    }

    #[test]
    fn the_std_block_learns_from_three_level_picks_and_not_from_corners() {
        // Model 2's posterior covariance of the gradient is blockwise: a design whose std
        // scores (ε² − 1)/√2 are all zero, as the 1σ corners are, leaves the std block at its
        // prior; three-level picks of the same length shrink it.
        let d = 6;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        // the prior covariance is the Fisher G = diag(1/s², 2) at s = 1
        let prior = std_block_variance(&model2(d), d);
        assert!((prior - 2.0 * d as f64).abs() < 1e-9, "prior {prior}");
        let mut corners = model2(d);
        let mut three = model2(d);
        let s = ThreeLevelSampler::new(d, 1.0, 4, 20).unwrap();
        for _ in 0..6 {
            let c: Vec<f64> = (0..d)
                .map(|_| if rng.random::<bool>() { 1.0 } else { -1.0 })
                .collect();
            corners.push(&c).unwrap();
            let p = s.pick(&three, &mut rng).unwrap();
            three.push(p.x.as_slice()).unwrap();
        }
        let (vc, vt) = (
            std_block_variance(&corners, d),
            std_block_variance(&three, d),
        );
        assert!(
            (vc - prior).abs() < 1e-9,
            "corners: {vc} against the prior {prior}"
        );
        assert!(
            vt < 0.5 * prior,
            "three-level: {vt} against the prior {prior}"
        );
        // the mean block learns too, if less than from the corners, whose every coordinate
        // is non-zero (the price of the std information)
        let mean = |q: &Quadrature<LinearFisher<ParameterSpaceScore>>| {
            let c = q.gradient_covariance();
            (0..d).map(|j| c[(j, j)]).sum::<f64>()
        };
        let (mc, mt) = (mean(&corners), mean(&three));
        eprintln!("mean block: corners {mc}, three-level {mt}, prior {d}");
        assert!(mt < 0.7 * d as f64 && mc < mt, "{mc} {mt}");
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(ThreeLevelSampler::new(0, 1.0, 1, 1).is_err());
        assert!(ThreeLevelSampler::new(3, 0.0, 1, 1).is_err());
        assert!(ThreeLevelSampler::new(3, f64::NAN, 1, 1).is_err());
        assert!(ThreeLevelSampler::new(3, 1.0, 0, 1).is_err());
        let s = ThreeLevelSampler::new(3, 1.0, 1, 1).unwrap();
        let q = model2(4);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        assert!(s.pick(&q, &mut rng).is_err());
    }
}
