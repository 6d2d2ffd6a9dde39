//! Bayesian policy gradient, passive (`bpg`: samples drawn from the policy) and active
//! (`off-bpg`: seed Algorithm 2, every sample picked by Algorithm 1).
//!
//! Both use the same quadrature ([`super::bq`]) on the batch; they differ only in the plan.
//!
//! Parameter exploration: the measure is N(0, I) over ε = (w − m)/s and the Fisher kernel only
//! sees ũ = G^{-1/2} u = (ε, (ε² − 1)/√2), which does not depend on θ. The BQ variance does not
//! depend on returns, so the M picks of an iteration are chosen one after another on the growing
//! design (gp-core's sampler: multi-start projected steepest descent inside |ε_j| ≤ r) before any
//! rollout, and the M rollouts then run in parallel.
//!
//! Action exploration (an experiment): the path score u(x) is only known after the
//! rollout. Off-BPG chooses the injected standard-normal noise ε_{1:T} of each episode against
//! the score *predicted* along the states of the previous batch's episode in the same slot,
//! û(ε) = Σ_t (ε_t ⊗ φ̂_t / σ, ε_t² − 1), with the Fisher estimated from that batch. The
//! quadrature then uses the scores of the trajectories actually run, so the estimate is valid
//! whatever the prediction error; only the quality of the design depends on it. The first batch
//! has no states to predict from and is drawn passively.

use gp_core::{ScoreMap, StartFactor, StartModel2};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::bq::{self, BqModel, BqSettings};
use super::design::PassiveDesign;
use super::method::MethodConfig;
use super::reuse::{pool_capacity, Memory, ReuseBpg, ReuseSettings};
use super::sampler::{
    design_variance, pick_parameter_sequence, pick_sequence, pick_start_sequence, random_radii,
    PickShape, SamplerSettings,
};
use super::{
    active_parameter_plan, batch_returns, combine, pair_up, passive_plan, save_checked,
    score_batch, state_error, wrong_kind, BatchSettings, Estimate, Estimator, EstimatorState,
    Needs, Outcome, PlanCtx, Planned, StateDims,
};
use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::seeds::{stream, stream_seed, Purpose};
use crate::task::NoiseSeq;
use crate::update::UpdateSettings;
use crate::vocab::Exploration;
use policy::{feature_gram, PolicyState};

/// `off-bpg`: BPG with every sample picked by the active sampler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffBpgSettings {
    pub batch: BatchSettings,
    pub update: UpdateSettings,
    pub bq: BqSettings,
    pub reuse: ReuseSettings,
    pub sampler: SamplerSettings,
    /// Keep the signs of each pick and draw its magnitudes |ε_j| from |N(0, 1)| (parameter
    /// exploration).
    pub random_radii: bool,
    /// Past rollouts whose controllers the picks are chosen beside, as if they were in the
    /// design, without entering the estimate (0 = none; parameter exploration).
    #[serde(default)]
    pub past_design: usize,
    /// Weigh the passive design carried across batches against the picks on the BQ variance
    /// and run whichever leaves less (parameter exploration; absent in configs written before
    /// it existed: off).
    #[serde(default)]
    pub cover_candidate: bool,
}

/// The flags that only `off-bpg` has.
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Off-BPG")]
pub struct OffBpgArgs {
    /// Keep the signs of each active pick and draw its magnitudes |ε_j| from |N(0, 1)| (the
    /// corners of a 1σ trust region carry no information about the stds; parameter
    /// exploration); =false keeps the sampler's magnitudes [default: per bar, on for the
    /// reacher above −5, else off].
    #[arg(long, value_name = "BOOL", num_args = 0..=1, require_equals = true,
          default_missing_value = "true")]
    pub random_radii: Option<bool>,
    /// Choose each batch's picks beside the controllers of K past rollouts (the K nearest the
    /// policy among the last 4K, re-standardised at it), as if they were already in the
    /// design: the picks then fill the directions those leave uncertain, so consecutive
    /// batches explore complementary directions. The estimate still uses the batch's own
    /// rollouts only (parameter exploration; not with --reuse, --stop-error or
    /// --start-kernel) [default: arm7 14, two batches; else off].
    #[arg(long, value_name = "K")]
    pub past_design: Option<usize>,
    /// Weigh, in each batch, the passive design carried across batches (bpg's mirrored
    /// orthogonal pairs, --passive-design mirrored-orthogonal-across-batches) against the
    /// picks on the posterior variance of the gradient, the picks' own objective, and run
    /// whichever leaves less: a second candidate for the greedy sampler (parameter
    /// exploration; not with --reuse, --stop-error, --start-kernel or --paired-starts)
    /// [default: off].
    #[arg(long, value_name = "BOOL", num_args = 0..=1, require_equals = true,
          default_missing_value = "true")]
    pub cover_candidate: Option<bool>,
}

impl MethodConfig for OffBpgSettings {
    fn batch_settings(&self) -> Option<&BatchSettings> {
        Some(&self.batch)
    }
    fn bq(&self) -> Option<&BqSettings> {
        Some(&self.bq)
    }
    fn start_pool(&self) -> usize {
        self.sampler.start_pool
    }
    fn update(&self) -> Option<&UpdateSettings> {
        Some(&self.update)
    }
    fn update_mut(&mut self) -> Option<&mut UpdateSettings> {
        Some(&mut self.update)
    }
    fn validate(&self) -> Result<(), TrainError> {
        self.batch.validate()?;
        self.update.validate()?;
        self.bq.validate()?;
        self.reuse.validate(&self.batch)?;
        self.bq.validate_batch(
            self.batch.samples,
            self.batch.paired_starts,
            self.reuse.reuse,
        )?;
        self.sampler.validate()?;
        self.validate_past_design()?;
        self.validate_cover_candidate()?;
        if self.sampler.pick_shape == PickShape::ThreeLevel
            && self.batch.exploration != Exploration::Parameter
        {
            return Err(TrainError::invalid(
                "--pick-shape",
                "three-level",
                "three-level picks are controllers: they need parameter exploration",
            ));
        }
        if self.random_radii && self.batch.exploration != Exploration::Parameter {
            return Err(TrainError::invalid(
                "--random-radii",
                "off-bpg",
                "random radii need parameter exploration",
            ));
        }
        if self.random_radii && self.sampler.pick_shape == PickShape::ThreeLevel {
            return Err(TrainError::invalid(
                "--random-radii",
                "with --pick-shape three-level",
                "both give the picks varied magnitudes: use one or the other",
            ));
        }
        Ok(())
    }
    fn build(&self) -> Box<dyn Estimator> {
        let (model, noise) = (self.bq.model(), self.bq.bq_noise);
        if self.reuse.reuse > 0 {
            return Box::new(
                ReuseBpg::new(model, noise, Some(self.sampler), self.reuse.reuse)
                    .with_random_radii(self.random_radii),
            );
        }
        Box::new(
            Bpg::active(self.batch.exploration, model, noise, self.sampler)
                .with_random_radii(self.random_radii)
                .with_pairs(self.batch.paired_starts)
                .with_starts(&self.bq)
                .with_past_design(self.past_design)
                .with_cover_candidate(self.cover_candidate, self.batch.samples),
        )
    }
}

impl OffBpgSettings {
    /// `--cover-candidate`: a batch planned in one go on the ε of `--samples` rollouts
    /// (parameter exploration, no growth by the posterior, no start model, no reuse window, no
    /// mirrored picks, which the cover has of its own).
    pub(crate) fn validate_cover_candidate(&self) -> Result<(), TrainError> {
        if !self.cover_candidate {
            return Ok(());
        }
        let conflict = if self.batch.exploration != Exploration::Parameter {
            Some(self.batch.exploration.name())
        } else if self.reuse.reuse > 0 {
            Some("with --reuse")
        } else if self.bq.stop_error > 0.0 {
            Some("with --stop-error")
        } else if self.bq.models_starts() {
            Some("with --start-kernel")
        } else if self.batch.paired_starts {
            Some("with --paired-starts")
        } else {
            None
        };
        match conflict {
            Some(value) => Err(TrainError::invalid(
                "--cover-candidate",
                value,
                "the cover is a batch of --samples controllers in parameter exploration, \
                 weighed as one design: use one or the other",
            )),
            None => Ok(()),
        }
    }

    /// `--past-design`: at most [`crate::bounds::MAX_SAMPLES`] rollouts, and only where the
    /// picks are controllers planned in one go on the ε of the batch (parameter exploration,
    /// no growth by the posterior, no start model, and not beside `--reuse`, which has a design
    /// of its own).
    pub(crate) fn validate_past_design(&self) -> Result<(), TrainError> {
        let k = self.past_design;
        crate::bounds::at_most("--past-design", k, crate::bounds::MAX_SAMPLES)?;
        if k == 0 {
            return Ok(());
        }
        let conflict = if self.batch.exploration != Exploration::Parameter {
            Some((
                self.batch.exploration.name(),
                "past controllers can only join the design in parameter exploration",
            ))
        } else if self.reuse.reuse > 0 {
            Some((
                "with --reuse",
                "--reuse already puts its past rollouts in the design, and in the estimate: use one or the other",
            ))
        } else if self.bq.stop_error > 0.0 {
            Some((
                "with --stop-error",
                "a batch that stops early leaves picks it never ran: use one or the other",
            ))
        } else if self.bq.models_starts() {
            Some((
                "with --start-kernel",
                "the start-state quadrature plans its picks with their starts: use one or the other",
            ))
        } else {
            None
        };
        match conflict {
            Some((value, reason)) => Err(TrainError::invalid("--past-design", value, reason)),
            None => Ok(()),
        }
    }
}

/// `bpg`: passive BPG, samples drawn from the policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BpgSettings {
    pub batch: BatchSettings,
    pub update: UpdateSettings,
    pub bq: BqSettings,
    pub reuse: ReuseSettings,
    /// How the batch is drawn in parameter exploration (absent in configs written before it
    /// existed: random, from the policy).
    #[serde(default)]
    pub passive_design: PassiveDesign,
}

/// The flags that only `bpg` has.
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Passive BPG (bpg)")]
pub struct BpgArgs {
    /// How passive BPG draws its batch in parameter exploration: random (from the policy, as
    /// the paper's Algorithm 2), mirrored-orthogonal or mirrored-orthogonal-across-batches
    /// (`mc`'s --design, under Bayesian quadrature; not with --reuse or --stop-error)
    /// [default: mirrored-orthogonal-across-batches on every task, random with --reuse,
    /// --stop-error or action exploration].
    #[arg(long, value_name = "DESIGN")]
    pub passive_design: Option<PassiveDesign>,
}

impl MethodConfig for BpgSettings {
    fn batch_settings(&self) -> Option<&BatchSettings> {
        Some(&self.batch)
    }
    fn bq(&self) -> Option<&BqSettings> {
        Some(&self.bq)
    }
    fn update(&self) -> Option<&UpdateSettings> {
        Some(&self.update)
    }
    fn update_mut(&mut self) -> Option<&mut UpdateSettings> {
        Some(&mut self.update)
    }
    fn validate(&self) -> Result<(), TrainError> {
        self.batch.validate()?;
        self.update.validate()?;
        self.bq.validate()?;
        self.reuse.validate(&self.batch)?;
        self.bq.validate_batch(
            self.batch.samples,
            self.batch.paired_starts,
            self.reuse.reuse,
        )?;
        self.validate_passive_design()
    }
    fn build(&self) -> Box<dyn Estimator> {
        let (model, noise) = (self.bq.model(), self.bq.bq_noise);
        if self.reuse.reuse > 0 {
            return Box::new(ReuseBpg::new(model, noise, None, self.reuse.reuse));
        }
        Box::new(
            Bpg::passive(self.batch.exploration, model, noise)
                .with_pairs(self.batch.paired_starts)
                .with_starts(&self.bq)
                .with_passive_design(self.passive_design, self.batch.samples),
        )
    }
}

impl BpgSettings {
    /// A design other than random draws controllers for batches of `--samples`, without
    /// reuse (parameter exploration, no `--reuse`, no `--stop-error`).
    pub(crate) fn validate_passive_design(&self) -> Result<(), TrainError> {
        self.passive_design
            .validate("--passive-design", self.batch.exploration)?;
        let conflict = if self.passive_design == PassiveDesign::Random {
            None
        } else if self.reuse.reuse > 0 {
            Some("--reuse")
        } else if self.bq.stop_error > 0.0 {
            Some("--stop-error")
        } else {
            None
        };
        match conflict {
            Some(flag) => Err(TrainError::invalid(
                "--passive-design",
                format!("{} with {flag}", self.passive_design.name()),
                "the design is drawn for batches of --samples, without reuse: use one or the other",
            )),
            None => Ok(()),
        }
    }
}

/// The defaults of `off-bpg` on a task.
pub fn off_bpg_defaults(d: &EnvDefaults) -> OffBpgSettings {
    OffBpgSettings {
        batch: BatchSettings::of_task(d.samples, d),
        update: UpdateSettings::of_task(d),
        bq: BqSettings::default(),
        reuse: ReuseSettings::default(),
        sampler: SamplerSettings::with_trust_region(d.trust_region),
        random_radii: false,
        past_design: 0,
        cover_candidate: false,
    }
}

/// The defaults of `bpg` on a task.
pub fn bpg_defaults(d: &EnvDefaults) -> BpgSettings {
    BpgSettings {
        batch: BatchSettings::of_task(d.samples, d),
        update: UpdateSettings::of_task(d),
        bq: BqSettings::default(),
        reuse: ReuseSettings::default(),
        passive_design: PassiveDesign::Random,
    }
}

/// What the action-space active plan remembers of the last batch.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LastBatch {
    /// Features of each episode (row-major step × feature).
    pub features: Vec<Vec<f64>>,
    /// The past rollouts Off-BPG's picks are chosen beside (`--past-design`).
    #[serde(default, skip_serializing_if = "Memory::is_empty")]
    pub past: Memory,
}

impl LastBatch {
    /// Every episode holds whole steps of `dims.feature_dim` features within the horizon.
    pub fn check(&self, dims: &StateDims) -> Result<(), String> {
        let f = dims.feature_dim;
        for (i, v) in self.features.iter().enumerate() {
            if !v.len().is_multiple_of(f.max(1)) || v.len() > dims.horizon * f {
                return Err(format!(
                    "features of episode {i} have {} entries, not whole steps of {f} features within the horizon {}",
                    v.len(),
                    dims.horizon
                ));
            }
        }
        EstimatorState::LastBatch(self.clone()).check_finite()
    }
}

/// Passive or active BPG.
#[derive(Debug, Clone)]
pub struct Bpg {
    exploration: Exploration,
    model: BqModel,
    noise_rel: f64,
    active: Option<SamplerSettings>,
    last: LastBatch,
    random_radii: bool,
    paired: bool,
    /// The start-state quadrature's settings (`--start-kernel`), and its start terms once a
    /// task has given them.
    starts: Option<BqSettings>,
    factor: Option<StartFactor>,
    /// `--past-design`: how many past rollouts the picks are chosen beside.
    past_design: usize,
    /// Passive BPG's design (`--passive-design`) and batch size ([`PassiveDesign::plan`]).
    passive_design: PassiveDesign,
    samples: usize,
    /// `--cover-candidate`: the passive cover weighed against the picks.
    cover_candidate: bool,
}

impl Bpg {
    /// Passive BPG.
    pub fn passive(exploration: Exploration, model: BqModel, noise_rel: f64) -> Self {
        Bpg {
            exploration,
            model,
            noise_rel,
            active: None,
            last: LastBatch::default(),
            random_radii: false,
            paired: false,
            starts: None,
            factor: None,
            past_design: 0,
            passive_design: PassiveDesign::Random,
            samples: 0,
            cover_candidate: false,
        }
    }

    /// Off-BPG weighing the passive design carried across batches (batches of `samples`)
    /// against its picks on the posterior variance of the gradient (`--cover-candidate`,
    /// parameter exploration): Algorithm 1's greedy picks optimise that variance one point at
    /// a time, and an even cover of the directions across batches can leave less.
    pub fn with_cover_candidate(mut self, on: bool, samples: usize) -> Self {
        self.cover_candidate = on;
        self.samples = samples;
        self
    }

    /// Passive BPG drawing its batches of `samples` by `design` in parameter exploration
    /// (`--passive-design`).
    pub fn with_passive_design(mut self, design: PassiveDesign, samples: usize) -> Self {
        self.passive_design = design;
        self.samples = samples;
        self
    }

    /// Off-BPG choosing its picks beside the controllers of `k` past rollouts
    /// (`--past-design`, parameter exploration): the `k` nearest the policy (the largest
    /// density under it) among the last 4k, re-standardised at it, join the design before the
    /// first pick, and stay out of the estimate. The BQ variance needs no returns, so they
    /// steer the picks to the directions the past batches left uncertain: consecutive batches
    /// explore complementary directions, as the picks of one batch do. The estimate is the
    /// batch's own quadrature, whatever the design.
    pub fn with_past_design(mut self, k: usize) -> Self {
        self.past_design = k;
        self
    }

    /// The past controllers the picks are chosen beside, in ε at the current policy.
    fn past_design(&self, p: &PolicyState) -> Vec<Vec<f64>> {
        self.last
            .past
            .nearest(p, self.past_design)
            .map(|(_, eps)| eps)
            .collect()
    }

    /// The start-state quadrature (`--start-kernel`, Model 2, parameter exploration): the
    /// GP on the return gets a start baseline and the quadrature integrates over the task's
    /// start distribution (gp-core's [`StartModel2`]); Off-BPG scores each pick at its
    /// episode's start, or with `--start-pool` chooses the start among fresh draws too.
    pub fn with_starts(mut self, bq: &BqSettings) -> Self {
        self.starts = bq.models_starts().then(|| bq.clone());
        self
    }

    /// The start terms, computed from the task once.
    fn start_factor(&mut self, ctx: &PlanCtx<'_>) -> Result<StartFactor, TrainError> {
        if let Some(f) = &self.factor {
            return Ok(f.clone());
        }
        let (Some(bq), Some(task)) = (&self.starts, ctx.task) else {
            return Err(TrainError::Estimator {
                method: "bpg",
                reason: "the start-state quadrature needs the task's start states",
            });
        };
        let f = crate::starts::start_factor(task, bq)?;
        self.factor = Some(f.clone());
        Ok(f)
    }

    /// An empty start-state quadrature over whitened scores of dimension `n`; the noise is
    /// `--bq-noise` times the kernel's prior scale 1 + β + n.
    fn start_model(&mut self, ctx: &PlanCtx<'_>, n: usize) -> Result<StartModel2, TrainError> {
        let f = self.start_factor(ctx)?;
        let noise = self.noise_rel * (1.0 + f.baseline_weight + n as f64);
        StartModel2::new(n, noise, f).map_err(super::gp)
    }

    /// Off-BPG with the start-state quadrature: each pick is scored at a start, the slot's own
    /// or the best of `--start-pool` fresh draws, and the plan runs it from there.
    fn active_start_plan(
        &mut self,
        ctx: &PlanCtx<'_>,
        s: SamplerSettings,
    ) -> Result<Vec<Planned>, TrainError> {
        let p = ctx.policy;
        let n = p.n_weights();
        let mut q = self.start_model(ctx, 2 * n)?;
        let task = ctx.task.expect("start_model checked the task");
        let pool = s.start_pool as u64;
        let candidates = (0..ctx.count as u64)
            .map(|k| {
                let seeds: Vec<u64> = if pool > 1 {
                    (0..pool)
                        .map(|j| {
                            stream_seed(
                                ctx.seed,
                                Purpose::StartPool,
                                (ctx.first_episode + k) * pool + j,
                            )
                        })
                        .collect()
                } else {
                    vec![ctx.start_seeds[k as usize]]
                };
                seeds
                    .into_iter()
                    .map(|seed| Ok((seed, crate::starts::start_of(task, seed)?)))
                    .collect::<Result<Vec<_>, TrainError>>()
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut rng = stream(ctx.seed, Purpose::Pick, ctx.iteration as u64);
        let chosen = pick_start_sequence(&mut q, &candidates, s, &mut rng)?;
        let (mut picks, seeds): (Vec<Vec<f64>>, Vec<u64>) = chosen.into_iter().unzip();
        if self.random_radii {
            random_radii(&mut picks, &mut rng);
        }
        let mut plan = active_parameter_plan(p, picks);
        for (planned, seed) in plan.iter_mut().zip(seeds) {
            planned.start_seed = Some(seed);
        }
        Ok(plan)
    }

    /// Off-BPG.
    pub fn active(
        exploration: Exploration,
        model: BqModel,
        noise_rel: f64,
        sampler: SamplerSettings,
    ) -> Self {
        Bpg {
            active: Some(sampler),
            ..Bpg::passive(exploration, model, noise_rel)
        }
    }

    /// Off-BPG with random radii (`--random-radii`): each pick keeps the signs the sampler
    /// chose and takes its magnitudes |ε_j| from |N(0, 1)|, drawn from the iteration's pick
    /// stream after the picks. The picks of a 1σ trust region sit at its corners, where every
    /// ε_j² − 1 is zero, so their scores say nothing about the stds; with the magnitudes of
    /// Gaussian draws they do, and each coordinate keeps its N(0, 1) marginal. The quadrature is
    /// valid for any design, so the estimate stays the posterior mean of the gradient.
    pub fn with_random_radii(mut self, on: bool) -> Self {
        self.random_radii = on;
        self
    }

    /// Mirrored pairs on common starts (`--paired-starts`, parameter exploration): passive
    /// BPG mirrors every other draw, Off-BPG follows each pick with its mirror in the design.
    /// The set of whitened scores is then closed under ε → −ε, so the quadrature weights of a
    /// pair are equal and the mean block of the estimate sees each pair only through the
    /// difference of its two returns: what the common start adds to both cancels.
    pub fn with_pairs(mut self, on: bool) -> Self {
        self.paired = on;
        self
    }

    /// The posterior mean of the return, [`bq::return_mean`] with this method's noise.
    fn return_mean(&self, uw: &[Vec<f64>], outcomes: &[Outcome]) -> Result<f64, TrainError> {
        let raw: Vec<f64> = outcomes.iter().map(|o| o.ret).collect();
        bq::return_mean(uw, &raw, self.noise_rel)
    }

    /// Pick `count` points one after another on a growing design.
    fn pick_all<S: ScoreMap + Clone>(
        &self,
        score: S,
        dim_u: usize,
        count: usize,
        settings: SamplerSettings,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Vec<Vec<f64>>, TrainError> {
        let noise = self.model.noise(self.noise_rel, dim_u);
        pick_sequence(self.model, noise, score, &[], count, settings, rng)
    }

    fn active_parameter_plan(
        &self,
        ctx: &PlanCtx<'_>,
        s: SamplerSettings,
    ) -> Result<Vec<Planned>, TrainError> {
        let p = ctx.policy;
        let n = p.n_weights();
        let noise = self.model.noise(self.noise_rel, 2 * n);
        let mut rng = stream(ctx.seed, Purpose::Pick, ctx.iteration as u64);
        let past = self.past_design(p);
        let mut picks = pick_parameter_sequence(
            self.model,
            noise,
            n,
            &past,
            ctx.count,
            s,
            self.paired,
            &mut rng,
        )?;
        if self.cover_candidate {
            let cover =
                PassiveDesign::MirroredOrthogonalAcrossBatches.plan(ctx, self.samples, false);
            let eps: Vec<Vec<f64>> = cover.iter().map(|pl| pl.eps.clone()).collect();
            let v = |batch: &[Vec<f64>]| {
                let design: Vec<Vec<f64>> = past.iter().chain(batch).cloned().collect();
                design_variance(self.model, noise, n, &design)
            };
            if v(&eps)? < v(&picks)? {
                return Ok(cover);
            }
        }
        if self.random_radii {
            random_radii(&mut picks, &mut rng);
        }
        let mut plan = active_parameter_plan(p, picks);
        if self.paired {
            // random radii redraw the pair's second magnitudes: mirror the first again
            pair_up(p, &mut plan);
        }
        Ok(plan)
    }

    fn active_action_plan(
        &self,
        ctx: &PlanCtx<'_>,
        s: SamplerSettings,
    ) -> Result<Vec<Planned>, TrainError> {
        let p = ctx.policy;
        if self.last.features.is_empty() {
            return Ok(passive_plan(ctx));
        }
        let f = p.feature_dim;
        let a = p.action_dim;
        let sigma = p.std();
        let map = PredictedActionScore::from_batch(&self.last.features, f, &sigma, ctx.horizon)?;
        let mut rng = stream(ctx.seed, Purpose::Pick, ctx.iteration as u64);
        let picks = self.pick_all(map, a * f + a, ctx.count, s, &mut rng)?;
        Ok(picks
            .into_iter()
            .enumerate()
            .map(|(i, eps)| {
                let ep = ctx.first_episode + i as u64;
                Planned {
                    eps: eps.clone(),
                    weights: p.mean.clone(),
                    noise: Some(NoiseSeq::Given {
                        eps,
                        fallback: stream_seed(ctx.seed, Purpose::Explore, ep),
                    }),
                    active: true,
                    start_of: None,
                    start_seed: None,
                }
            })
            .collect())
    }
}

/// The action-space path score predicted along a fixed feature sequence φ̂_1..φ̂_T:
/// x = ε (T×A, row-major), û(ε) = Σ_t (ε_t ⊗ φ̂_t / σ, ε_t² − 1), with the Fisher of the same
/// sequence, blockdiag_j(Σ_t φ̂ φ̂ᵀ / σ_j²) ⊕ 2T I (damped).
#[derive(Debug, Clone)]
pub struct PredictedActionScore {
    phi: Vec<f64>,
    f: usize,
    sigma: Vec<f64>,
    steps: usize,
}

impl PredictedActionScore {
    /// The predicted sequence is the per-step mean of the features of the last batch's episodes
    /// (over those still running at that step), cut to the horizon.
    pub fn from_batch(
        batch: &[Vec<f64>],
        f: usize,
        sigma: &[f64],
        horizon: usize,
    ) -> Result<Self, TrainError> {
        let steps = batch
            .iter()
            .map(|x| x.len() / f)
            .max()
            .unwrap_or(0)
            .min(horizon);
        if steps == 0 || f == 0 {
            return Err(TrainError::Estimator {
                method: "bpg",
                reason: "no states to predict the action-space score from",
            });
        }
        let mut phi = vec![0.0; steps * f];
        for t in 0..steps {
            let rows: Vec<&[f64]> = batch
                .iter()
                .filter(|x| x.len() >= (t + 1) * f)
                .map(|x| &x[t * f..(t + 1) * f])
                .collect();
            for k in 0..f {
                phi[t * f + k] = rows.iter().map(|r| r[k]).sum::<f64>() / rows.len() as f64;
            }
        }
        Ok(PredictedActionScore {
            phi,
            f,
            sigma: sigma.to_vec(),
            steps,
        })
    }
}

impl ScoreMap for PredictedActionScore {
    fn input_dim(&self) -> usize {
        self.steps * self.sigma.len()
    }

    fn param_dim(&self) -> usize {
        self.sigma.len() * (self.f + 1)
    }

    fn score(&self, x: &[f64], out: &mut [f64]) {
        let (a, f) = (self.sigma.len(), self.f);
        out.iter_mut().for_each(|v| *v = 0.0);
        for t in 0..self.steps {
            let phi = &self.phi[t * f..(t + 1) * f];
            for j in 0..a {
                let e = x[t * a + j];
                for k in 0..f {
                    out[j * f + k] += e * phi[k] / self.sigma[j];
                }
                out[a * f + j] += e * e - 1.0;
            }
        }
    }

    fn score_jacobian(&self, x: &[f64], out: &mut DMatrix<f64>) {
        let (a, f) = (self.sigma.len(), self.f);
        out.fill(0.0);
        for t in 0..self.steps {
            let phi = &self.phi[t * f..(t + 1) * f];
            for j in 0..a {
                let col = t * a + j;
                for k in 0..f {
                    out[(j * f + k, col)] = phi[k] / self.sigma[j];
                }
                out[(a * f + j, col)] = 2.0 * x[col];
            }
        }
    }

    fn fisher(&self) -> DMatrix<f64> {
        let (a, f) = (self.sigma.len(), self.f);
        let gram = feature_gram(&self.phi, f);
        let damp = 1e-3 * (0..f).map(|k| gram[k * f + k]).sum::<f64>() / f as f64 + 1e-12;
        let n = a * f + a;
        let mut g = DMatrix::zeros(n, n);
        for j in 0..a {
            let s2 = self.sigma[j] * self.sigma[j];
            for r in 0..f {
                for c in 0..f {
                    g[(j * f + r, j * f + c)] =
                        (gram[r * f + c] + if r == c { damp } else { 0.0 }) / s2;
                }
            }
            g[(a * f + j, a * f + j)] = 2.0 * self.steps as f64;
        }
        g
    }
}

impl Estimator for Bpg {
    fn name(&self) -> &'static str {
        if self.active.is_some() {
            "off-bpg"
        } else {
            "bpg"
        }
    }

    fn needs(&self) -> Needs {
        let action = self.exploration == Exploration::Action;
        Needs {
            score: action,
            features: action && self.active.is_some(),
            start: self.starts.is_some(),
        }
    }

    fn plan(&mut self, ctx: &PlanCtx<'_>) -> Result<Vec<Planned>, TrainError> {
        match (self.active, self.exploration) {
            (None, Exploration::Parameter) => {
                Ok(self.passive_design.plan(ctx, self.samples, self.paired))
            }
            (None, _) => Ok(passive_plan(ctx)),
            (Some(s), Exploration::Parameter) if self.starts.is_some() => {
                self.active_start_plan(ctx, s)
            }
            (Some(s), Exploration::Parameter) => self.active_parameter_plan(ctx, s),
            (Some(s), Exploration::Action) => self.active_action_plan(ctx, s),
        }
    }

    fn estimate(
        &mut self,
        ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
    ) -> Result<Estimate, TrainError> {
        let batch = score_batch(ctx.policy, plan, outcomes, super::ACTION_DAMPING)?;
        let r = batch_returns(outcomes, ctx.start_block);
        let (c, var, err) = if self.starts.is_some() {
            let n = batch.uw.first().map_or(0, Vec::len);
            let mut q = self.start_model(ctx, n)?;
            for (u, o) in batch.uw.iter().zip(outcomes) {
                q.push_whitened(u, &o.start).map_err(super::gp)?;
            }
            let c = q.weights(&r).map_err(super::gp)?;
            let var = q.variance();
            (c, var, q.amplitude(&r) * n as f64 * var.max(0.0))
        } else {
            let fit = bq::weights_with_error(self.model, &batch.uw, &r, self.noise_rel)?;
            if self.needs().features {
                self.last.features = outcomes.iter().map(|o| o.features.clone()).collect();
            }
            if self.past_design > 0 {
                self.last.past.extend(
                    Memory::batch(ctx, plan, outcomes, 0.0),
                    pool_capacity(self.past_design),
                );
            }
            fit
        };
        Ok(Estimate {
            return_mean: Some(self.return_mean(&batch.uw, outcomes)?),
            ..combine(&batch, &c, Some(var), Some(err))
        })
    }

    fn save_state(&self) -> Result<EstimatorState, TrainError> {
        save_checked(self.name(), EstimatorState::LastBatch(self.last.clone()))
    }

    fn load_state(&mut self, state: EstimatorState, dims: &StateDims) -> Result<(), TrainError> {
        let EstimatorState::LastBatch(last) = state else {
            return Err(wrong_kind(self.name(), "last-batch", &state));
        };
        last.check(dims)
            .and_then(|()| last.past.check(dims.n_weights, self.past_design))
            .map_err(|r| state_error(self.name(), r))?;
        self.last = last;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn random_radii_keep_the_signs_and_give_gaussian_magnitudes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let corners: Vec<Vec<f64>> = (0..4000)
            .map(|i| {
                (0..5)
                    .map(|j| if (i + j) % 3 == 0 { -1.0 } else { 1.0 })
                    .collect()
            })
            .collect();
        let mut picks = corners.clone();
        random_radii(&mut picks, &mut rng);
        let mut sq = 0.0;
        let mut abs = 0.0;
        for (p, c) in picks.iter().zip(&corners) {
            for (e, s) in p.iter().zip(c) {
                assert_eq!(e.signum(), s.signum());
                sq += e * e;
                abs += e.abs();
            }
        }
        let n = 20_000.0;
        // E ε² = 1 (standard error 0.01) and E|ε| = √(2/π) (standard error 0.004): the std
        // score ε² − 1 is no longer zero at every pick, as it is at the 1σ corners.
        assert!((sq / n - 1.0).abs() < 0.05, "{}", sq / n);
        assert!((abs / n - (2.0 / std::f64::consts::PI).sqrt()).abs() < 0.02);
        // Deterministic from the stream.
        let mut again = corners;
        random_radii(&mut again, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        assert_eq!(again, picks);
    }

    fn ctx(p: &PolicyState, iteration: usize) -> PlanCtx<'_> {
        PlanCtx {
            policy: p,
            iteration,
            count: 5,
            first_episode: 5 * iteration as u64,
            seed: 11,
            horizon: 1,
            start_seeds: &[],
            task: None,
            start_block: 0,
            shared_starts: true,
        }
    }

    /// Returns of a bowl at the weights, a stand-in for rollouts.
    fn bowl(plan: &[Planned]) -> Vec<Outcome> {
        plan.iter()
            .map(|pl| Outcome {
                ret: -pl.weights.iter().map(|w| (w - 0.3).powi(2)).sum::<f64>(),
                ..Outcome::default()
            })
            .collect()
    }

    fn sampler() -> SamplerSettings {
        SamplerSettings {
            trust_region: 1.0,
            sampler_starts: 4,
            sampler_steps: 40,
            sampler_tolerance: 0.0,
            sampler_memory: 0,
            pick_shape: PickShape::Box,
            start_pool: 1,
        }
    }

    /// The posterior variance of the gradient (Model 1, whitened) after the points of `plans`.
    fn variance_after(n: usize, plans: &[&[Planned]]) -> f64 {
        use gp_core::VarianceObjective;
        let mut q = gp_core::WhitenedModel1::new(n, BqModel::One.noise(0.01, 2 * n)).unwrap();
        for pl in plans.iter().flat_map(|p| p.iter()) {
            q.add_point(&pl.eps).unwrap();
        }
        q.variance()
    }

    /// Off-BPG on parameter exploration with the test sampler.
    fn off_bpg() -> Bpg {
        Bpg::active(Exploration::Parameter, BqModel::One, 0.01, sampler())
    }

    /// Off-BPG with a past design of 5 after its first batch, and that batch.
    fn after_one_batch(p: &PolicyState) -> (Bpg, Vec<Planned>) {
        let mut beside = off_bpg().with_past_design(5);
        let first = beside.plan(&ctx(p, 0)).unwrap();
        beside.estimate(&ctx(p, 0), &first, &bowl(&first)).unwrap();
        (beside, first)
    }

    #[test]
    fn picks_beside_a_past_design_fill_what_it_left_uncertain() {
        let n = 6;
        let p = PolicyState::parameter(1, n, 0.5);
        let (mut beside, first) = after_one_batch(&p);
        assert_eq!(beside.last.past.entries.len(), 5);
        assert_eq!(beside.past_design(&p).len(), 5);
        let second = beside.plan(&ctx(&p, 1)).unwrap();
        // The same iteration planned without the past batch in its design.
        let alone = off_bpg().plan(&ctx(&p, 1)).unwrap();
        assert_ne!(second, alone);
        // Together with the past batch, the picks chosen beside it leave the gradient less
        // uncertain than picks chosen as if nothing had been sampled.
        let (v_beside, v_alone) = (
            variance_after(n, &[&first, &second]),
            variance_after(n, &[&first, &alone]),
        );
        assert!(v_beside < 0.95 * v_alone, "{v_beside} {v_alone}");
    }

    #[test]
    fn a_past_design_steers_the_picks_and_stays_out_of_the_estimate() {
        let n = 6;
        let p = PolicyState::parameter(1, n, 0.5);
        let (mut beside, _) = after_one_batch(&p);
        let second = beside.plan(&ctx(&p, 1)).unwrap();
        let out = bowl(&second);
        let with_past = beside.estimate(&ctx(&p, 1), &second, &out).unwrap();
        let own = off_bpg().estimate(&ctx(&p, 1), &second, &out).unwrap();
        assert_eq!(with_past.gradient, own.gradient);
        assert_eq!(with_past.return_mean, own.return_mean);
        // The window keeps at most 4 × 5 past rollouts, and the state round-trips.
        for it in 2..8 {
            let plan = beside.plan(&ctx(&p, it)).unwrap();
            beside.estimate(&ctx(&p, it), &plan, &bowl(&plan)).unwrap();
        }
        assert_eq!(beside.last.past.entries.len(), 20);
        let state = beside.save_state().unwrap();
        let mut resumed = off_bpg().with_past_design(5);
        let dims = StateDims {
            n_weights: n,
            feature_dim: 1,
            horizon: 1,
        };
        resumed.load_state(state.clone(), &dims).unwrap();
        assert_eq!(resumed.last, beside.last);
        // A window larger than the run keeps is a corrupt checkpoint.
        let mut small = off_bpg().with_past_design(2);
        let err = small.load_state(state, &dims).unwrap_err().to_string();
        assert!(err.contains("capacity 8"), "{err}");
    }

    #[test]
    fn passive_bpg_draws_the_passive_designs_of_mc_and_refuses_what_they_cannot_run_with() {
        let n = 6;
        let p = PolicyState::parameter(1, n, 0.5);
        for design in [
            PassiveDesign::Random,
            PassiveDesign::MirroredOrthogonal,
            PassiveDesign::MirroredOrthogonalAcrossBatches,
        ] {
            let mut bpg = Bpg::passive(Exploration::Parameter, BqModel::One, 0.01)
                .with_passive_design(design, 5);
            let mut mc = crate::TrainConfig::defaults("reacher", crate::Method::Mc).unwrap();
            mc.set("design", design).unwrap();
            mc.set("samples", 5).unwrap();
            let mut mc = mc.method.build();
            for it in 0..3 {
                let plan = bpg.plan(&ctx(&p, it)).unwrap();
                assert_eq!(plan, mc.plan(&ctx(&p, it)).unwrap(), "{design:?} {it}");
                assert!(plan.iter().all(|pl| !pl.active));
            }
        }
        // the random design is the passive plan of before
        let plan = Bpg::passive(Exploration::Parameter, BqModel::One, 0.01)
            .plan(&ctx(&p, 1))
            .unwrap();
        assert_eq!(plan, super::super::passive_plan(&ctx(&p, 1)));
        let mut c = crate::TrainConfig::defaults("reacher", crate::Method::Bpg).unwrap();
        c.set(
            "passive_design",
            PassiveDesign::MirroredOrthogonalAcrossBatches,
        )
        .unwrap();
        c.validate().unwrap();
        for (flag, value) in [
            ("reuse", serde_json::json!(5)),
            ("stop_error", serde_json::json!(0.5)),
        ] {
            let mut with = c.clone();
            with.set(flag, value).unwrap();
            let err = with.validate().unwrap_err().to_string();
            let named = format!("--{}", flag.replace('_', "-"));
            assert!(
                err.contains("--passive-design") && err.contains(&named),
                "{err}"
            );
        }
    }

    #[test]
    fn weighed_against_the_passive_cover_the_picks_leave_the_least_gradient_variance() {
        // Algorithm 1 minimises the posterior variance of the gradient one pick at a time:
        // within a batch its picks beat random draws and the mirrored orthogonal designs on
        // that objective, but over two batches the orthogonal cover carried across them
        // leaves less than picks beside the past batch. Weighing the cover against the picks
        // in each batch (`--cover-candidate`) keeps the better of the two batch by batch.
        let n = 6;
        let p = PolicyState::parameter(1, n, 0.5);
        let designs = [
            PassiveDesign::Random,
            PassiveDesign::MirroredOrthogonal,
            PassiveDesign::MirroredOrthogonalAcrossBatches,
        ];
        let (mut one, mut two) = ([0.0; 3], [0.0; 3]);
        let (mut picks_one, mut picks_two, mut weighed_two) = (0.0, 0.0, 0.0);
        let runs = 20;
        fn two_batches(mut e: Bpg, p: &PolicyState, seed: u64) -> (f64, f64) {
            let at = |it: usize| PlanCtx { seed, ..ctx(p, it) };
            let first = e.plan(&at(0)).unwrap();
            e.estimate(&at(0), &first, &bowl(&first)).unwrap();
            let second = e.plan(&at(1)).unwrap();
            let n = p.n_weights();
            (
                variance_after(n, &[&first]),
                variance_after(n, &[&first, &second]),
            )
        }
        for r in 0..runs {
            let at = |it: usize| PlanCtx {
                seed: 100 + r,
                ..ctx(&p, it)
            };
            for (k, d) in designs.iter().enumerate() {
                let first = d.plan(&at(0), 5, false);
                let second = d.plan(&at(1), 5, false);
                one[k] += variance_after(n, &[&first]) / runs as f64;
                two[k] += variance_after(n, &[&first, &second]) / runs as f64;
            }
            let (v1, v2) = two_batches(off_bpg().with_past_design(5), &p, 100 + r);
            picks_one += v1 / runs as f64;
            picks_two += v2 / runs as f64;
            let weighed = off_bpg().with_past_design(5).with_cover_candidate(true, 5);
            weighed_two += two_batches(weighed, &p, 100 + r).1 / runs as f64;
        }
        eprintln!("one batch: picks {picks_one:.3}, random / orthogonal / across {one:.3?}");
        eprintln!(
            "two batches: picks {picks_two:.3}, weighed {weighed_two:.3}, random / orthogonal / \
             across {two:.3?}"
        );
        assert!(one.iter().all(|v| picks_one < *v), "{picks_one} {one:?}");
        assert!(two[2] < picks_two, "{two:?} {picks_two}");
        // batch by batch, the cover complements its own first batch, not the picks'
        assert!(weighed_two < picks_two, "{weighed_two} {picks_two}");
    }

    #[test]
    fn the_cover_candidate_is_refused_where_the_batch_is_not_one_design_of_controllers() {
        let mut c = crate::TrainConfig::defaults("reacher", crate::Method::OffBpg).unwrap();
        c.set("cover_candidate", true).unwrap();
        c.validate().unwrap();
        for (flag, value, named) in [
            ("reuse", serde_json::json!(5), "with --reuse"),
            ("stop_error", serde_json::json!(0.5), "with --stop-error"),
            (
                "paired_starts",
                serde_json::json!(true),
                "with --paired-starts",
            ),
            ("exploration", serde_json::json!("action"), "action"),
        ] {
            let mut with = c.clone();
            with.set(flag, value).unwrap();
            if flag == "exploration" {
                with.set("policy", "linear").unwrap();
            }
            let err = with.validate().unwrap_err().to_string();
            assert!(
                err.contains("--cover-candidate") && err.contains(named),
                "{err}"
            );
        }
    }
}
