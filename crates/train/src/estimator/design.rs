//! The passive designs of a batch in parameter exploration (`mc --design`, `bpg
//! --passive-design`): draws from the policy, or mirrored, orthogonal directions with
//! χ-distributed radii, pairs ±r_k q_k, the q_k orthonormal in blocks of n (Gram–Schmidt of
//! Gaussian vectors) and each r_k the length of an independent N(0, I_n) draw. Every ε is then
//! still N(0, I) on its own, so the estimates stay unbiased, while the batch covers the
//! directions evenly: the passive quasi-Monte-Carlo design.
//!
//! `mirrored-orthogonal-across-batches` carries each block of n orthonormal directions across
//! consecutive batches: a batch of M takes the next ⌈M/2⌉ directions of the block, and a new
//! block starts once n have been used. Where a batch spans only part of the n directions,
//! consecutive batches then explore complementary ones: the passive counterpart of Off-BPG's
//! picks beside past batches (`--past-design`), which are chosen where the past left the
//! gradient uncertain.

use serde::{Deserialize, Serialize};

use super::{active_parameter_plan, mark_pairs, pair_up, passive_plan, PlanCtx, Planned};
use crate::error::TrainError;
use crate::seeds::{stream, Purpose};
use crate::vocab::Exploration;

/// How a passive batch's ε are drawn (parameter exploration): `mc`'s `--design`, `bpg`'s
/// `--passive-design`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PassiveDesign {
    /// Independent draws from the policy.
    #[default]
    Random,
    /// Mirrored pairs ±r q of orthonormal directions q with χ_n radii r.
    MirroredOrthogonal,
    /// The same pairs, each block of n orthonormal directions carried across consecutive
    /// batches.
    MirroredOrthogonalAcrossBatches,
}

/// `count` exploration vectors of `n` coordinates: mirrored pairs ±r q, the q orthonormal in
/// blocks of `n`, each r the length of an independent N(0, I_n) draw (an odd count ends with
/// an unpaired +r q).
pub fn mirrored_orthogonal(n: usize, count: usize, rng: &mut impl rand::Rng) -> Vec<Vec<f64>> {
    use rand_distr::{Distribution, StandardNormal};
    let gauss = |rng: &mut dyn rand::RngCore| -> Vec<f64> {
        (0..n).map(|_| StandardNormal.sample(&mut *rng)).collect()
    };
    let mut out = Vec::with_capacity(count);
    let mut block: Vec<Vec<f64>> = Vec::new();
    while out.len() < count {
        if block.len() == n {
            block.clear();
        }
        // the next direction: a Gaussian draw made orthogonal to the block (Gram–Schmidt)
        let mut q = gauss(rng);
        if !orthonormalise(&mut q, &block, 1) {
            continue;
        }
        block.push(q.clone());
        let r = chi_radius(n, rng);
        let e: Vec<f64> = q.iter().map(|x| r * x).collect();
        out.push(e.iter().map(|x| -x).collect());
        out.push(e);
    }
    // the pair's + first, then its mirror
    for pair in out.chunks_mut(2) {
        pair.swap(0, 1);
    }
    out.truncate(count);
    out
}

/// The `count` exploration vectors of a batch whose directions are numbers `first`, `first` +
/// 1, ... of the run's sequence of orthonormal blocks of `n` (block b drawn from stream
/// (seed, [`Purpose::DesignBlock`], b) by Gram–Schmidt of Gaussian vectors): mirrored pairs
/// ±r q, each r the length of an independent N(0, I_n) draw from `rng` (an odd count ends
/// with an unpaired +r q). Each ε is N(0, I) on its own, and the directions of consecutive
/// batches are orthogonal until a block is used up.
pub fn mirrored_orthogonal_across(
    n: usize,
    count: usize,
    seed: u64,
    first: u64,
    rng: &mut impl rand::Rng,
) -> Vec<Vec<f64>> {
    let n64 = n.max(1) as u64;
    let mut block_index = first / n64;
    let mut block = orthonormal_block(n, &mut stream(seed, Purpose::DesignBlock, block_index));
    let mut out = Vec::with_capacity(count + 1);
    let mut k = first;
    while out.len() < count {
        if k / n64 != block_index {
            block_index = k / n64;
            block = orthonormal_block(n, &mut stream(seed, Purpose::DesignBlock, block_index));
        }
        let q = &block[(k % n64) as usize];
        let r = chi_radius(n, rng);
        out.push(q.iter().map(|x| r * x).collect::<Vec<f64>>());
        out.push(q.iter().map(|x| -r * x).collect());
        k += 1;
    }
    out.truncate(count);
    out
}

/// `n` orthonormal vectors of `n` coordinates: Gram–Schmidt of Gaussian draws (uniformly
/// distributed over the orthogonal group), redrawing any draw that falls in the span so far.
fn orthonormal_block(n: usize, rng: &mut impl rand::Rng) -> Vec<Vec<f64>> {
    use rand_distr::{Distribution, StandardNormal};
    let mut block: Vec<Vec<f64>> = Vec::with_capacity(n);
    while block.len() < n {
        let mut q: Vec<f64> = (0..n).map(|_| StandardNormal.sample(&mut *rng)).collect();
        // twice, for orthogonality to rounding in the later vectors of a long block
        if orthonormalise(&mut q, &block, 2) {
            block.push(q);
        }
    }
    block
}

/// Makes `q` orthogonal to the orthonormal `block` (`passes` rounds of Gram–Schmidt) and of
/// unit length; false where it fell in the block's span.
fn orthonormalise(q: &mut [f64], block: &[Vec<f64>], passes: usize) -> bool {
    for _ in 0..passes {
        for b in block {
            let d: f64 = q.iter().zip(b).map(|(x, y)| x * y).sum();
            q.iter_mut().zip(b).for_each(|(x, y)| *x -= d * y);
        }
    }
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if norm.is_nan() || norm <= 1e-12 {
        return false;
    }
    q.iter_mut().for_each(|x| *x /= norm);
    true
}

/// A χ_n radius: the length of an N(0, I_n) draw.
fn chi_radius(n: usize, rng: &mut (impl rand::Rng + ?Sized)) -> f64 {
    use rand_distr::{Distribution, StandardNormal};
    (0..n)
        .map(|_| {
            let x: f64 = StandardNormal.sample(&mut *rng);
            x * x
        })
        .sum::<f64>()
        .sqrt()
}

impl PassiveDesign {
    /// The design's name, as its flag takes it.
    pub fn name(self) -> String {
        clap::ValueEnum::to_possible_value(&self)
            .map(|v| v.get_name().to_owned())
            .unwrap_or_default()
    }

    /// Every design but `random` draws controllers: it needs parameter exploration.
    pub fn validate(self, flag: &'static str, exploration: Exploration) -> Result<(), TrainError> {
        if self != PassiveDesign::Random && exploration != Exploration::Parameter {
            return Err(TrainError::invalid(
                flag,
                self.name(),
                "the design draws controllers: it needs parameter exploration",
            ));
        }
        Ok(())
    }

    /// The plan of a passive batch in parameter exploration, with batches of `samples`
    /// (iteration i's batch takes the directions from i × ⌈samples/2⌉ on, across batches);
    /// `paired` runs each mirrored pair on a start of its own (`--paired-starts`: the random
    /// design mirrors every other draw; the orthogonal designs are made of pairs already).
    pub fn plan(self, ctx: &PlanCtx<'_>, samples: usize, paired: bool) -> Vec<Planned> {
        if self == PassiveDesign::Random {
            let mut plan = passive_plan(ctx);
            if paired {
                pair_up(ctx.policy, &mut plan);
            }
            return plan;
        }
        let mut rng = stream(ctx.seed, Purpose::Explore, ctx.first_episode);
        let n = ctx.policy.n_weights();
        let eps = if self == PassiveDesign::MirroredOrthogonalAcrossBatches {
            let first = ctx.iteration as u64 * samples.div_ceil(2) as u64;
            mirrored_orthogonal_across(n, ctx.count, ctx.seed, first, &mut rng)
        } else {
            mirrored_orthogonal(n, ctx.count, &mut rng)
        };
        let mut plan = active_parameter_plan(ctx.policy, eps);
        // drawn by a fixed rule, not chosen by a sampler
        plan.iter_mut().for_each(|p| p.active = false);
        if paired {
            mark_pairs(&mut plan);
        }
        plan
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirrored_orthogonal_pairs_are_mirrors_orthogonal_and_chi_long() {
        let n = 4;
        let mut rng = stream(3, Purpose::Explore, 0);
        let e = mirrored_orthogonal(n, 9, &mut rng);
        assert_eq!(e.len(), 9);
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        for k in 0..4 {
            let (a, b) = (&e[2 * k], &e[2 * k + 1]);
            assert!(
                a.iter().zip(b).all(|(x, y)| (x + y).abs() < 1e-15),
                "pair {k}"
            );
        }
        // the first n pairs' directions are orthogonal to each other
        for i in 0..4 {
            for j in 0..i {
                let c = dot(&e[2 * i], &e[2 * j]);
                assert!(c.abs() < 1e-9, "pairs {i} and {j}: {c}");
            }
        }
        // radii r ~ χ_n: E r² = n over many pairs; every coordinate N(0, 1) on its own
        let mut rng = stream(4, Purpose::Explore, 0);
        let many = mirrored_orthogonal(n, 40_000, &mut rng);
        let mean_r2 = many.iter().map(|v| dot(v, v)).sum::<f64>() / many.len() as f64;
        assert!((mean_r2 - n as f64).abs() < 0.1, "E r² = {mean_r2}");
        let var0 = many.iter().map(|v| v[0] * v[0]).sum::<f64>() / many.len() as f64;
        assert!((var0 - 1.0).abs() < 0.05, "Var ε_0 = {var0}");
    }

    #[test]
    fn blocks_carried_across_batches_make_consecutive_batches_complementary() {
        let n = 6;
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let unit = |v: &[f64]| {
            let r = dot(v, v).sqrt();
            v.iter().map(|x| x / r).collect::<Vec<f64>>()
        };
        // batches of 4 take two directions each: batches 0, 1 and 2 use up block 0
        let batch = |i: u64, rng_index: u64| {
            let mut rng = stream(9, Purpose::Explore, rng_index);
            mirrored_orthogonal_across(n, 4, 9, 2 * i, &mut rng)
        };
        let batches: Vec<Vec<Vec<f64>>> = (0..4).map(|i| batch(i, 100 + i)).collect();
        for b in &batches {
            assert_eq!(b.len(), 4);
            for pair in b.chunks(2) {
                assert!(pair[0].iter().zip(&pair[1]).all(|(x, y)| x + y == 0.0));
            }
        }
        let dirs: Vec<Vec<f64>> = batches
            .iter()
            .flat_map(|b| [unit(&b[0]), unit(&b[2])])
            .collect();
        // the six directions of batches 0–2 are orthonormal: together they span every weight
        for i in 0..6 {
            for j in 0..i {
                let c = dot(&dirs[i], &dirs[j]);
                assert!(c.abs() < 1e-12, "directions {i} and {j}: {c}");
            }
        }
        let mut frame = vec![vec![0.0; n]; n];
        for q in &dirs[..6] {
            for a in 0..n {
                for b in 0..n {
                    frame[a][b] += q[a] * q[b];
                }
            }
        }
        for (a, row) in frame.iter().enumerate() {
            for (b, v) in row.iter().enumerate() {
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-12, "Σ q qᵀ [{a}][{b}] = {v}");
            }
        }
        // batch 3 starts block 1, drawn afresh: not orthogonal to block 0 in general
        let worst = dirs[..6]
            .iter()
            .map(|q| dot(q, &dirs[6]).abs())
            .fold(0.0, f64::max);
        assert!(worst > 1e-3, "block 1 repeats block 0's span: {worst}");
        // the directions depend on the seed and the batch's place only, the radii on the rng
        let again = batch(1, 7);
        assert!(dot(&unit(&again[0]), &dirs[2]) > 1.0 - 1e-12);
        assert_ne!(again[0], batches[1][0]);
        // an odd batch ends on an unpaired +r q: three directions
        let mut rng = stream(9, Purpose::Explore, 5);
        let odd = mirrored_orthogonal_across(n, 5, 9, 0, &mut rng);
        assert_eq!(odd.len(), 5);
        assert!(dot(&unit(&odd[4]), &dirs[2]) > 1.0 - 1e-12);
    }

    #[test]
    fn each_draw_carried_across_batches_is_standard_normal_on_its_own() {
        // batches of 2 in 3 coordinates, over many batches: E ε = 0, E ε εᵀ = I
        let n = 3;
        let mut mean = [0.0; 3];
        let mut second = [[0.0; 3]; 3];
        let batches = 30_000u64;
        for i in 0..batches {
            let mut rng = stream(11, Purpose::Explore, i);
            let e = mirrored_orthogonal_across(n, 1, 11, i, &mut rng);
            for a in 0..n {
                mean[a] += e[0][a];
                for b in 0..n {
                    second[a][b] += e[0][a] * e[0][b];
                }
            }
        }
        let m = batches as f64;
        for a in 0..n {
            assert!((mean[a] / m).abs() < 0.03, "E ε_{a} = {}", mean[a] / m);
            for b in 0..n {
                let want = if a == b { 1.0 } else { 0.0 };
                let v = second[a][b] / m;
                assert!((v - want).abs() < 0.04, "E ε_{a} ε_{b} = {v}");
            }
        }
    }
}
