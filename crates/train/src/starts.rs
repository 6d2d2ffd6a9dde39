//! Start states as part of the design: the stratified passive batch (`--stratified-starts`)
//! and the start terms of the start-state quadrature (`--start-kernel`): its measure over the
//! task's start distribution and its length-scales.

use gp_core::{StartFactor, StartKernel, StartMeasure};
use rand::Rng;

use crate::error::TrainError;
use crate::estimator::bq::BqSettings;
use crate::seeds::{stream, stream_seed, Purpose};
use crate::task::Task;

/// Draws per slot that a stratified batch is cut from.
pub const STRATUM_DRAWS: usize = 4;

/// Start states in the fixed sample that a start kernel's means are taken over, where the
/// start distribution is not a box.
pub const MEASURE_SAMPLE: usize = 256;

/// The start state of `seed` as a vector; an error names the task if it cannot give one.
pub fn start_of(task: &dyn Task, seed: u64) -> Result<Vec<f64>, TrainError> {
    task.start_state(seed)?.ok_or_else(|| {
        TrainError::invalid(
            "--start-kernel",
            task.name(),
            "this task does not expose its start states",
        )
    })
}

/// The start seeds of a stratified batch of `count` episodes from `first_episode` on:
/// [`STRATUM_DRAWS`] × count draws, split into `count` cells of equal size by median cuts along
/// the coordinate of widest spread, one draw taken uniformly from each cell. Every draw is
/// taken with probability 1/[`STRATUM_DRAWS`], so on average the batch's starts are the start
/// distribution, with fewer empty regions than independent draws leave.
pub fn stratified_seeds(
    task: &dyn Task,
    seed: u64,
    first_episode: u64,
    count: usize,
) -> Result<Vec<u64>, TrainError> {
    let k = STRATUM_DRAWS as u64;
    let seeds: Vec<u64> = (0..count as u64 * k)
        .map(|j| stream_seed(seed, Purpose::Stratum, first_episode * k + j))
        .collect();
    let points = seeds
        .iter()
        .map(|&s| start_of(task, s))
        .collect::<Result<Vec<_>, _>>()?;
    let mut cells = Vec::with_capacity(count);
    split(&points, (0..points.len()).collect(), count, &mut cells);
    let mut rng = stream(seed, Purpose::Stratum, first_episode);
    Ok(cells
        .into_iter()
        .map(|cell| seeds[cell[rng.random_range(0..cell.len())]])
        .collect())
}

/// Split `idx` into `groups` cells of equal size by recursive median cuts.
fn split(points: &[Vec<f64>], mut idx: Vec<usize>, groups: usize, out: &mut Vec<Vec<usize>>) {
    if groups <= 1 {
        out.push(idx);
        return;
    }
    let dim = points[idx[0]].len();
    let spread = |j: usize| {
        let (lo, hi) = idx
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
                (lo.min(points[i][j]), hi.max(points[i][j]))
            });
        hi - lo
    };
    let axis = (0..dim)
        .max_by(|&a, &b| spread(a).total_cmp(&spread(b)))
        .unwrap_or(0);
    idx.sort_by(|&a, &b| points[a][axis].total_cmp(&points[b][axis]).then(a.cmp(&b)));
    let left = groups / 2;
    let cut = idx.len() * left / groups;
    let right = idx.split_off(cut);
    split(points, idx, left, out);
    split(points, right, groups - left, out);
}

/// The start terms of `bq` on `task`: the task's box where its start distribution is one,
/// else a fixed sample of [`MEASURE_SAMPLE`] starts (the same for every run seed); the
/// length-scales in units of the distribution's spread, √(Σ_j Var s_j).
pub fn start_factor(task: &dyn Task, bq: &BqSettings) -> Result<StartFactor, TrainError> {
    let measure = match task.start_box() {
        Some((lo, hi)) => StartMeasure::uniform_box(lo, hi),
        None => StartMeasure::sample(
            (0..MEASURE_SAMPLE as u64)
                .map(|j| start_of(task, stream_seed(0, Purpose::StartMeasure, j)))
                .collect::<Result<Vec<_>, _>>()?,
        ),
    }
    .map_err(|e| TrainError::invalid("--start-kernel", task.name(), e.to_string()))?;
    let spread = measure.total_variance().sqrt();
    if !(spread.is_finite() && spread > 0.0) {
        return Err(TrainError::invalid(
            "--start-kernel",
            task.name(),
            "the task's start states do not vary: there is nothing for a start model to explain",
        ));
    }
    let kernel = |scale: f64| {
        StartKernel::new(scale * spread)
            .map_err(|e| TrainError::invalid("--start-kernel", scale, e.to_string()))
    };
    Ok(StartFactor {
        baseline_weight: bq.start_weight,
        baseline: kernel(bq.start_kernel)?,
        gradient: if bq.start_gradient_lengthscale > 0.0 {
            Some(kernel(bq.start_gradient_lengthscale)?)
        } else {
            None
        },
        measure,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::toy::PointMass;

    #[test]
    fn a_stratified_batch_takes_one_draw_from_each_cell_and_is_reproducible() {
        let task = PointMass::default();
        let a = stratified_seeds(&task, 3, 40, 8).unwrap();
        assert_eq!(a, stratified_seeds(&task, 3, 40, 8).unwrap());
        assert_ne!(a, stratified_seeds(&task, 3, 48, 8).unwrap());
        // On the point mass's U(±1) the 8 cells are the octiles of the 32 draws: one start in
        // each, so the batch covers the interval where 8 independent starts leave gaps.
        let mut x: Vec<f64> = a.iter().map(|&s| start_of(&task, s).unwrap()[0]).collect();
        x.sort_by(f64::total_cmp);
        let mut draws: Vec<f64> = (0..32)
            .map(|j| start_of(&task, stream_seed(3, Purpose::Stratum, 40 * 4 + j)).unwrap()[0])
            .collect();
        draws.sort_by(f64::total_cmp);
        for (c, v) in x.iter().enumerate() {
            assert!(
                draws[4 * c] <= *v && *v <= draws[4 * c + 3],
                "cell {c}: {v}"
            );
        }
    }

    #[test]
    fn on_average_a_stratified_start_is_a_draw_from_the_distribution() {
        // U(±1): mean 0, variance 1/3.
        let task = PointMass::default();
        let x: Vec<f64> = (0..300)
            .flat_map(|b| stratified_seeds(&task, 1, 6 * b, 6).unwrap())
            .map(|s| start_of(&task, s).unwrap()[0])
            .collect();
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.05, "{mean}");
        assert!((var - 1.0 / 3.0).abs() < 0.03, "{var}");
    }

    #[test]
    fn the_start_factor_uses_the_box_and_scales_by_the_spread() {
        let task = PointMass::default();
        let bq = BqSettings {
            bq_model: 2,
            start_kernel: 0.5,
            start_gradient_lengthscale: 2.0,
            ..BqSettings::default()
        };
        let f = start_factor(&task, &bq).unwrap();
        assert_eq!(
            f.measure,
            StartMeasure::Box {
                lo: vec![-1.0],
                hi: vec![1.0]
            }
        );
        let spread = (1.0f64 / 3.0).sqrt();
        assert!((f.baseline.lengthscale() - 0.5 * spread).abs() < 1e-12);
        assert!((f.gradient.unwrap().lengthscale() - 2.0 * spread).abs() < 1e-12);
    }
}
