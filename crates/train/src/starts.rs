//! Start states as part of the design: the stratified passive batch (`--stratified-starts`),
//! herded batch starts (`--herd-starts`) and the start terms of the start-state quadrature
//! (`--start-kernel`): its measure over the task's start distribution and its length-scales.

use gp_core::{StartFactor, StartHerd, StartKernel, StartMeasure};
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

/// The task's start distribution as a measure: its box where it is one, else a fixed sample
/// of [`MEASURE_SAMPLE`] starts (the same for every run seed); and its spread √(Σ_j Var s_j),
/// the unit of the start kernels' length-scales. `flag` is the flag an error names.
pub fn start_measure(
    task: &dyn Task,
    flag: &'static str,
) -> Result<(StartMeasure, f64), TrainError> {
    let measure = match task.start_box() {
        Some((lo, hi)) => StartMeasure::uniform_box(lo, hi),
        None => StartMeasure::sample(
            (0..MEASURE_SAMPLE as u64)
                .map(|j| start_of(task, stream_seed(0, Purpose::StartMeasure, j)))
                .collect::<Result<Vec<_>, _>>()?,
        ),
    }
    .map_err(|e| TrainError::invalid(flag, task.name(), e.to_string()))?;
    let spread = measure.total_variance().sqrt();
    if !(spread.is_finite() && spread > 0.0) {
        return Err(TrainError::invalid(
            flag,
            task.name(),
            "the task's start states do not vary: there is nothing for a start model to explain",
        ));
    }
    Ok((measure, spread))
}

/// The start terms of `bq` on `task`: the measure of [`start_measure`], the length-scales in
/// units of its spread.
pub fn start_factor(task: &dyn Task, bq: &BqSettings) -> Result<StartFactor, TrainError> {
    let (measure, spread) = start_measure(task, "--start-kernel")?;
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

/// Draws from the task that each herded batch start is chosen among (`--herd-starts`).
pub const HERD_CANDIDATES: usize = 32;

/// The start seeds of a run's herded batches (`--herd-starts`), one per iteration. The choice
/// of iteration i depends only on the run seed and the choices before it, so the sequence is
/// rebuilt from the first iteration wherever a run resumes.
pub struct HerdedStarts {
    herd: StartHerd,
    seed: u64,
    chosen: Vec<u64>,
}

impl HerdedStarts {
    /// The herd of a run on `task` with seed `seed`, choosing each start given the last
    /// `window − 1` (`--herd-starts`, 0: None, the starts are drawn) with the kernel's
    /// length-scale `lengthscale` × the start distribution's spread (`--herd-lengthscale`).
    pub fn of(
        task: &dyn Task,
        window: usize,
        lengthscale: f64,
        seed: u64,
    ) -> Result<Option<Self>, TrainError> {
        if window == 0 {
            return Ok(None);
        }
        let (measure, spread) = start_measure(task, "--herd-starts")?;
        let kernel = StartKernel::new(lengthscale * spread)
            .map_err(|e| TrainError::invalid("--herd-lengthscale", lengthscale, e.to_string()))?;
        let herd = StartHerd::new(kernel, measure, window)
            .map_err(|e| TrainError::invalid("--herd-starts", window, e.to_string()))?;
        Ok(Some(HerdedStarts {
            herd,
            seed,
            chosen: Vec::new(),
        }))
    }

    /// The start seed of iteration `iteration`'s batch.
    pub fn seed_at(&mut self, task: &dyn Task, iteration: usize) -> Result<u64, TrainError> {
        while self.chosen.len() <= iteration {
            let i = self.chosen.len() as u64;
            let k = HERD_CANDIDATES as u64;
            let seeds: Vec<u64> = (0..k)
                .map(|j| stream_seed(self.seed, Purpose::HerdPool, i * k + j))
                .collect();
            let points = seeds
                .iter()
                .map(|&s| start_of(task, s))
                .collect::<Result<Vec<_>, _>>()?;
            let at = self
                .herd
                .choose(&points)
                .map_err(|e| TrainError::invalid("--herd-starts", task.name(), e.to_string()))?;
            self.chosen.push(seeds[at]);
        }
        Ok(self.chosen[iteration])
    }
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

    #[test]
    fn herded_batch_starts_cover_each_window_more_evenly_than_drawn_ones() {
        // U(±1): summed over every window of 8 consecutive batches, the squared errors of the
        // herded starts' mean and second moment (against 0 and 1/3) are under half of those
        // of the drawn shared starts.
        let task = PointMass::default();
        let mut herd = HerdedStarts::of(&task, 8, 0.5, 5).unwrap().unwrap();
        let x = |s: u64| start_of(&task, s).unwrap()[0];
        let herded: Vec<f64> = (0..200)
            .map(|i| x(herd.seed_at(&task, i).unwrap()))
            .collect();
        // each is one of its iteration's candidates
        for (i, v) in herded.iter().enumerate().take(5) {
            let k = HERD_CANDIDATES as u64;
            assert!((0..k).any(|j| x(stream_seed(5, Purpose::HerdPool, i as u64 * k + j)) == *v));
        }
        let drawn: Vec<f64> = (0..200)
            .map(|i| x(stream_seed(5, Purpose::Start, 6 * i)))
            .collect();
        let error = |v: &[f64]| {
            v.windows(8)
                .map(|w| {
                    let m1 = w.iter().sum::<f64>() / 8.0;
                    let m2 = w.iter().map(|a| a * a).sum::<f64>() / 8.0;
                    m1 * m1 + (m2 - 1.0 / 3.0).powi(2)
                })
                .sum::<f64>()
        };
        assert!(
            error(&herded) < 0.5 * error(&drawn),
            "herded {} drawn {}",
            error(&herded),
            error(&drawn)
        );
        // rebuilt from the start, the sequence is the same (what a resumed run does)
        let mut again = HerdedStarts::of(&task, 8, 0.5, 5).unwrap().unwrap();
        assert_eq!(
            again.seed_at(&task, 150).unwrap(),
            herd.seed_at(&task, 150).unwrap()
        );
        // no herd at 0
        assert!(HerdedStarts::of(&task, 0, 0.5, 5).unwrap().is_none());
    }
}
