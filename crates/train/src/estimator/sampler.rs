//! The active sampler of Algorithm 1 as the BQ methods use it (off-bpg, off-bpg-se): its
//! settings and flags, and the picks it makes one after another on a growing design, in
//! parameter space (ε coordinates) or along a predicted action-score map.

use gp_core::{
    ActiveSampler, GaussianMeasure, LinearFisher, ParameterSpaceScore, Pick, QuadraticFisher,
    Quadrature, SamplerConfig, ScoreMap, StartModel2, ThreeLevelSampler, VarianceObjective,
    WhitenedModel1,
};
use nalgebra::DVector;
use serde::{Deserialize, Serialize};

use super::bq::BqModel;
use super::gp;
use crate::bounds::{
    self, MAX_SAMPLER_MEMORY, MAX_SAMPLER_STARTS, MAX_SAMPLER_STEPS, MAX_START_POOL,
    MAX_TRUST_REGION,
};
use crate::error::TrainError;

/// The active sampler of Algorithm 1 (off-bpg, off-bpg-se): where it may pick and how hard
/// it searches.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplerSettings {
    /// Trust region half-width, in standard deviations per coordinate.
    pub trust_region: f64,
    /// Random starts per pick.
    pub sampler_starts: usize,
    /// Descent steps per start.
    pub sampler_steps: usize,
    /// Relative stopping tolerance of a start (gp-core's `SamplerConfig::tolerance`; 0: every
    /// start runs to its step limit).
    pub sampler_tolerance: f64,
    /// L-BFGS memory of each start (gp-core's `SamplerConfig::memory`; 0: steepest descent).
    pub sampler_memory: usize,
    /// Where a pick may lie (absent in configs written before it existed: the box).
    #[serde(default)]
    pub pick_shape: PickShape,
    /// Candidate start states per pick (with `--start-kernel`; 1: the slot's own start).
    #[serde(default = "one")]
    pub start_pool: usize,
}

fn one() -> usize {
    1
}

/// Where the active sampler looks for a pick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PickShape {
    /// Anywhere in the box |ε_j| ≤ r, by projected descent (the optimum is at its corners).
    #[default]
    Box,
    /// ε ∈ {−a, 0, a}^d with half the coordinates non-zero and |ε|² = d r², by local search
    /// (parameter exploration): the std scores then differ between coordinates.
    ThreeLevel,
}

impl SamplerSettings {
    /// 8 starts of at most 50 steepest-descent steps, in a trust region of `trust_region`.
    pub fn with_trust_region(trust_region: f64) -> Self {
        SamplerSettings {
            trust_region,
            sampler_starts: 8,
            sampler_steps: 50,
            sampler_tolerance: 0.0,
            sampler_memory: 0,
            pick_shape: PickShape::Box,
            start_pool: 1,
        }
    }

    /// Both bounds of every field.
    pub fn validate(&self) -> Result<(), TrainError> {
        bounds::positive("--trust-region", self.trust_region, MAX_TRUST_REGION)?;
        bounds::count(
            "--sampler-starts",
            self.sampler_starts,
            1,
            MAX_SAMPLER_STARTS,
        )?;
        bounds::at_most("--sampler-steps", self.sampler_steps, MAX_SAMPLER_STEPS)?;
        bounds::at_most("--sampler-memory", self.sampler_memory, MAX_SAMPLER_MEMORY)?;
        bounds::count("--start-pool", self.start_pool, 1, MAX_START_POOL)?;
        if !(self.sampler_tolerance.is_finite() && (0.0..1.0).contains(&self.sampler_tolerance)) {
            return Err(TrainError::invalid(
                "--sampler-tolerance",
                self.sampler_tolerance,
                "must be a finite number in [0, 1)",
            ));
        }
        Ok(())
    }
}

/// The flags of [`SamplerSettings`].
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Active sampler (off-bpg, off-bpg-se)")]
pub struct SamplerArgs {
    /// Trust region of the picks: |ε_j| ≤ r standard deviations [default: pendulum 2 (off-bpg
    /// 0.75, on its normalised features), reacher and arms 1, off-bpg-se 3].
    #[arg(long, value_name = "R")]
    pub trust_region: Option<f64>,
    /// Random starts per pick [default: 8].
    #[arg(long, value_name = "N")]
    pub sampler_starts: Option<usize>,
    /// Maximum descent steps per start [default: 50].
    #[arg(long, value_name = "N")]
    pub sampler_steps: Option<usize>,
    /// Stop a start once a step gains less than this fraction of the variance reduction
    /// reached [default: 0, every start runs to its step limit; 1e-3 with --sampler-starts 2
    /// makes a pick at d = 100 cost about one reacher rollout].
    #[arg(long, value_name = "TOL")]
    pub sampler_tolerance: Option<f64>,
    /// L-BFGS memory of each start's descent [default: 0, normalised steepest descent].
    #[arg(long, value_name = "PAIRS")]
    pub sampler_memory: Option<usize>,
    /// Where a pick may lie: box (|ε_j| ≤ r; its corners leave every std score equal) or
    /// three-level (ε_j ∈ {−a, 0, a}, half of them non-zero, |ε|² = d r², found by local
    /// search with --sampler-starts starts of at most --sampler-steps passes; off-bpg,
    /// parameter exploration; an ablation: the equal lengths leave the stds' common move
    /// unidentified, and the std step is biased) [default: box].
    #[arg(long, value_name = "SHAPE")]
    pub pick_shape: Option<PickShape>,
    /// Choose each pick's start state too: among N fresh draws from the task's start
    /// distribution, the one whose (ε, start) pair leaves the gradient the smallest
    /// posterior variance (with --start-kernel) [default: 1, the slot's own start].
    #[arg(long, value_name = "N")]
    pub start_pool: Option<usize>,
}

/// The sampler of a pick shape over `n` coordinates.
enum Picker {
    Box(ActiveSampler),
    ThreeLevel(ThreeLevelSampler),
}

impl Picker {
    fn new(s: SamplerSettings, n: usize) -> Result<Self, TrainError> {
        Ok(match s.pick_shape {
            PickShape::Box => Picker::Box(build_sampler(s)?),
            PickShape::ThreeLevel => Picker::ThreeLevel(
                ThreeLevelSampler::new(n, s.trust_region, s.sampler_starts, s.sampler_steps)
                    .map_err(gp)?,
            ),
        })
    }

    fn pick<Q: VarianceObjective>(
        &self,
        q: &Q,
        measure: &GaussianMeasure,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Pick, TrainError> {
        match self {
            Picker::Box(s) => s.pick(q, measure, rng),
            Picker::ThreeLevel(s) => s.pick(q, rng),
        }
        .map_err(gp)
    }
}

/// The active sampler for the settings.
pub(super) fn build_sampler(s: SamplerSettings) -> Result<ActiveSampler, TrainError> {
    SamplerConfig {
        starts: s.sampler_starts,
        max_iterations: s.sampler_steps,
        trust_radius: s.trust_region,
        tolerance: s.sampler_tolerance,
        memory: s.sampler_memory,
        ..SamplerConfig::default()
    }
    .build()
    .map_err(gp)
}

/// [`pick_sequence`] for parameter-space exploration over `n` weights, in ε coordinates (the
/// kernel on whitened scores does not depend on s, so s = 1). With `mirrored`, each pick is
/// followed by its mirror −ε, which joins the design before the next pick (`--paired-starts`). Model 1 runs on gp-core's
/// [`WhitenedModel1`] (the same variance as the generic quadrature, O(M n + M²) per sampler
/// evaluation); Model 2 on the generic quadrature.
pub(super) fn pick_parameter_sequence(
    model: BqModel,
    noise: f64,
    n: usize,
    design: &[Vec<f64>],
    count: usize,
    settings: SamplerSettings,
    mirrored: bool,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Vec<Vec<f64>>, TrainError> {
    let sampler = Picker::new(settings, n)?;
    let measure = GaussianMeasure::standard(n).map_err(gp)?;
    match model {
        BqModel::One => {
            let mut q = WhitenedModel1::new(n, noise).map_err(gp)?;
            run_picks(&mut q, design, &sampler, &measure, count, mirrored, rng)
        }
        BqModel::Two => {
            let score = ParameterSpaceScore::new(DVector::from_element(n, 1.0)).map_err(gp)?;
            let mut q = Quadrature::new(LinearFisher::new(score, 1.0, 1.0).map_err(gp)?, noise)
                .map_err(gp)?;
            run_picks(&mut q, design, &sampler, &measure, count, mirrored, rng)
        }
    }
}

/// The posterior variance of the gradient after the points `design` (ε coordinates, `n`
/// weights), under the objective [`pick_parameter_sequence`] picks on.
pub(super) fn design_variance(
    model: BqModel,
    noise: f64,
    n: usize,
    design: &[Vec<f64>],
) -> Result<f64, TrainError> {
    fn after<Q: VarianceObjective>(mut q: Q, design: &[Vec<f64>]) -> Result<f64, TrainError> {
        for x in design {
            q.add_point(x).map_err(gp)?;
        }
        Ok(q.variance())
    }
    match model {
        BqModel::One => after(WhitenedModel1::new(n, noise).map_err(gp)?, design),
        BqModel::Two => {
            let score = ParameterSpaceScore::new(DVector::from_element(n, 1.0)).map_err(gp)?;
            let q = Quadrature::new(LinearFisher::new(score, 1.0, 1.0).map_err(gp)?, noise)
                .map_err(gp)?;
            after(q, design)
        }
    }
}

/// Add `design` to `q`, then pick `count` points one after another, adding each (and with
/// `mirrored`, after each pick its mirror, while the count allows).
fn run_picks<Q: VarianceObjective>(
    q: &mut Q,
    design: &[Vec<f64>],
    sampler: &Picker,
    measure: &GaussianMeasure,
    count: usize,
    mirrored: bool,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Vec<Vec<f64>>, TrainError> {
    for x in design {
        q.add_point(x).map_err(gp)?;
    }
    let mut out: Vec<Vec<f64>> = Vec::with_capacity(count);
    while out.len() < count {
        let pick = sampler.pick(q, measure, rng)?;
        q.add_point(pick.x.as_slice()).map_err(gp)?;
        out.push(pick.x.iter().copied().collect());
        if mirrored && out.len() < count {
            let mirror: Vec<f64> = pick.x.iter().map(|e| -e).collect();
            q.add_point(&mirror).map_err(gp)?;
            out.push(mirror);
        }
    }
    Ok(out)
}

/// Pick `count` points one after another with the BQ `model` (GP noise variance `noise`) on
/// a design that starts with the points `design` and grows with each pick; inputs x ~ N(0, I).
pub(super) fn pick_sequence<S: ScoreMap + Clone>(
    model: BqModel,
    noise: f64,
    score: S,
    design: &[Vec<f64>],
    count: usize,
    settings: SamplerSettings,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Vec<Vec<f64>>, TrainError> {
    let sampler = Picker::Box(build_sampler(settings)?);
    let measure = GaussianMeasure::standard(score.input_dim()).map_err(gp)?;
    match model {
        BqModel::One => {
            let mut q = Quadrature::new(QuadraticFisher::new(score, 1.0).map_err(gp)?, noise)
                .map_err(gp)?;
            run_picks(&mut q, design, &sampler, &measure, count, false, rng)
        }
        BqModel::Two => {
            let mut q = Quadrature::new(LinearFisher::new(score, 1.0, 1.0).map_err(gp)?, noise)
                .map_err(gp)?;
            run_picks(&mut q, design, &sampler, &measure, count, false, rng)
        }
    }
}

/// Picks on the start-state quadrature `q`, one per slot of `candidates` (each slot's
/// candidate starts as (seed, start vector)): for each candidate start the sampler finds the
/// best ε at it, and the (ε, start) pair with the smallest posterior variance joins the design.
/// Returns each slot's ε and start seed.
pub(super) fn pick_start_sequence(
    q: &mut StartModel2,
    candidates: &[Vec<(u64, Vec<f64>)>],
    settings: SamplerSettings,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Vec<(Vec<f64>, u64)>, TrainError> {
    let n = VarianceObjective::dim(q);
    let sampler = Picker::new(settings, n)?;
    let measure = GaussianMeasure::standard(n).map_err(gp)?;
    let mut out = Vec::with_capacity(candidates.len());
    for slot in candidates {
        let mut best: Option<(f64, Vec<f64>, usize)> = None;
        for (j, (_, start)) in slot.iter().enumerate() {
            q.set_start(start).map_err(gp)?;
            let pick = sampler.pick(q, &measure, rng)?;
            if best.as_ref().is_none_or(|b| pick.variance < b.0) {
                best = Some((pick.variance, pick.x.iter().copied().collect(), j));
            }
        }
        let Some((_, x, j)) = best else {
            continue;
        };
        q.set_start(&slot[j].1).map_err(gp)?;
        q.add_point(&x).map_err(gp)?;
        out.push((x, slot[j].0));
    }
    Ok(out)
}

/// Replace every |ε_j| of the picks by |z| with z ~ N(0, 1), keeping the signs (a zero keeps
/// the sign +).
pub fn random_radii(picks: &mut [Vec<f64>], rng: &mut rand_chacha::ChaCha8Rng) {
    use rand_distr::{Distribution, StandardNormal};
    for e in picks.iter_mut().flat_map(|p| p.iter_mut()) {
        let z: f64 = StandardNormal.sample(rng);
        *e = if *e < 0.0 { -z.abs() } else { z.abs() };
    }
}
