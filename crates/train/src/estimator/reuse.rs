//! Rollout reuse in parameter-space exploration.
//!
//! With parameter exploration an episode is the pair (w_i, R_i): the controller weights it ran
//! and its return. The path score u(w; θ) = ((w − m)/s², (w − m)²/s² − 1) depends on θ only
//! through m and s, so an old pair is still a valid sample of the integrand once θ moves: its
//! score and G are recomputed at the new θ. Bayesian quadrature integrates the measure
//! analytically and needs no importance weights — the old w_i are simply design points.
//!
//! - [`Memory`]: a bounded window of past pairs (at most [`pool_capacity`]`(N)` of the most recent
//!   ones, so memory is O(N d)), from which the N most useful are chosen at every update. For the
//!   Fisher kernels "useful" is the density of w_i under the current policy (smallest
//!   |ε'|², ε' = (w − m)/s, which also keeps the polynomial kernel well conditioned); for the SE
//!   kernel ([`super::se`]) it is the kernel mean z(w_i) under the current measure. Ties go to the
//!   more recent episode, so the choice is deterministic.
//! - [`ReuseBpg`]: `bpg` and `off-bpg` with `--reuse N`. The active plan (`off-bpg`) starts the
//!   design from the reused points, so Algorithm 1 only fills what they leave uncertain; the
//!   estimate runs BQ on the reused pairs plus the batch, with the returns standardised over all
//!   of them (a valid baseline and scale for the whole design).
//! - With `--shared-starts` every batch ran from a start of its own, and the start moves a
//!   batch's returns by more than its controllers do. Each pair then enters centred on the mean
//!   return of the batch it ran in ([`Past::centre`]), the current batch on its own: the design
//!   compares controllers within a start, never across starts, as one shared-start batch does.
//!
//! The memory is the estimator's checkpointed state: a resumed run selects the same points.

use serde::{Deserialize, Serialize};

use super::bq::{self, BqModel};
use super::sampler::{pick_parameter_sequence, random_radii, SamplerSettings};
use super::ScoreBatch;
use super::{
    active_parameter_plan, combine, finite, passive_plan, save_checked, state_error, wrong_kind,
    BatchSettings, Estimate, Estimator, EstimatorState, Needs, Outcome, PlanCtx, Planned,
    StateDims,
};
use crate::bounds::{self, MAX_SAMPLES};
use crate::error::TrainError;
use crate::seeds::{stream, Purpose};
use crate::stats::{mean, standardise};
use crate::vocab::Exploration;
use policy::PolicyState;
use policy::{parameter_score, parameter_whitened, FisherOp};

/// Rollout reuse of a method with a BQ design (off-bpg, bpg, off-bpg-se).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReuseSettings {
    /// Past rollouts kept in the BQ design (0 = none; parameter exploration only).
    pub reuse: usize,
}

impl ReuseSettings {
    /// At most [`MAX_SAMPLES`] past rollouts, only where the samples are controllers, whose
    /// weights keep their meaning (no feature normaliser), planned one batch at a time (no
    /// mirrored pairs).
    pub fn validate(&self, batch: &BatchSettings) -> Result<(), TrainError> {
        bounds::at_most("--reuse", self.reuse, MAX_SAMPLES)?;
        if self.reuse == 0 {
            return Ok(());
        }
        if batch.exploration != Exploration::Parameter {
            return Err(TrainError::invalid(
                "--reuse",
                self.reuse,
                "past rollouts can only be reused in parameter exploration",
            ));
        }
        if batch.paired_starts {
            return Err(TrainError::invalid(
                "--paired-starts",
                "with --reuse",
                "paired starts plan one batch at a time: use one or the other",
            ));
        }
        match batch.normaliser_conflict(self.reuse) {
            Some(e) if batch.normalise_features => Err(e),
            _ => Ok(()),
        }
    }
}

/// The flags of [`ReuseSettings`].
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
#[command(next_help_heading = "Rollout reuse (off-bpg, bpg, off-bpg-se)")]
pub struct ReuseArgs {
    /// Keep the N most useful past rollouts in the BQ design (parameter exploration)
    /// [default: off-bpg-se 100, others 0].
    #[arg(long, value_name = "N")]
    pub reuse: Option<usize>,
}

/// One past rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Past {
    /// The controller weights w it ran (before any normaliser).
    pub weights: Vec<f64>,
    /// Its return.
    pub ret: f64,
    /// Global learning-episode index (orders by recency).
    pub episode: u64,
    /// What its return is centred on where `bpg` and `off-bpg` reuse it: the mean return of its
    /// batch when the batch shared one start, else 0 (`off-bpg-se` reuses the raw return).
    #[serde(default)]
    pub centre: f64,
}

/// How many past rollouts are kept to choose the N most useful from.
pub fn pool_capacity(reuse: usize) -> usize {
    4 * reuse
}

/// A bounded window of past rollouts.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Memory {
    /// Oldest first.
    pub entries: Vec<Past>,
}

impl Memory {
    /// No rollout is kept.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Append a batch and drop the oldest entries beyond `capacity`.
    pub fn extend(&mut self, batch: impl IntoIterator<Item = Past>, capacity: usize) {
        self.entries.extend(batch);
        if self.entries.len() > capacity {
            let drop = self.entries.len() - capacity;
            self.entries.drain(..drop);
        }
    }

    /// Indices of the `n` entries with the highest `usefulness`, ties to the more recent, in
    /// chronological order.
    pub fn select(&self, n: usize, usefulness: impl Fn(&Past) -> f64) -> Vec<usize> {
        if n == 0 || self.entries.is_empty() {
            return Vec::new();
        }
        let mut scored: Vec<(f64, u64, usize)> = self
            .entries
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let u = usefulness(p);
                (if u.is_nan() { f64::NEG_INFINITY } else { u }, p.episode, i)
            })
            .collect();
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.cmp(&a.1)));
        let mut idx: Vec<usize> = scored.into_iter().take(n).map(|t| t.2).collect();
        idx.sort_unstable();
        idx
    }

    /// The `n` entries nearest `policy` (the largest density under it, [`fisher_usefulness`]),
    /// each with its weights re-standardised at it ([`standardised`]), in chronological order.
    pub fn nearest<'a>(
        &'a self,
        policy: &'a PolicyState,
        n: usize,
    ) -> impl Iterator<Item = (&'a Past, Vec<f64>)> + 'a {
        self.select(n, |p| fisher_usefulness(policy, p))
            .into_iter()
            .map(move |i| {
                let p = &self.entries[i];
                (p, standardised(policy, &p.weights))
            })
    }

    /// Every weight and return is finite.
    pub fn check_finite(&self) -> Result<(), String> {
        for (i, p) in self.entries.iter().enumerate() {
            finite(&format!("reuse entry {i} weights"), &p.weights)?;
            if !(p.ret.is_finite() && p.centre.is_finite()) {
                return Err(format!("reuse entry {i} return is not finite"));
            }
        }
        Ok(())
    }

    /// The window fits a run keeping `reuse` rollouts on controllers of `n_weights` weights.
    pub fn check(&self, n_weights: usize, reuse: usize) -> Result<(), String> {
        let cap = pool_capacity(reuse);
        if self.entries.len() > cap {
            return Err(format!(
                "the window of past rollouts holds {} rollouts, more than its capacity {cap}",
                self.entries.len()
            ));
        }
        for (i, p) in self.entries.iter().enumerate() {
            if p.weights.len() != n_weights {
                return Err(format!(
                    "reuse entry {i} weights has {} entries, expected {n_weights}",
                    p.weights.len()
                ));
            }
        }
        self.check_finite()
    }

    /// The past pairs of a batch that has just been run, each with `centre`, the centre of its
    /// batch ([`batch_centre`]).
    pub fn batch(
        ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
        centre: f64,
    ) -> Vec<Past> {
        plan.iter()
            .zip(outcomes)
            .enumerate()
            .map(|(i, (p, o))| Past {
                weights: p.weights.clone(),
                ret: o.ret,
                episode: ctx.first_episode + i as u64,
                centre,
            })
            .collect()
    }
}

/// What the returns of a batch are centred on before they join reused ones: their mean when
/// the batch shares one start (`--shared-starts`), so that the start's offset cancels, else 0.
pub fn batch_centre(ctx: &PlanCtx<'_>, outcomes: &[Outcome]) -> f64 {
    if ctx.shared_starts {
        mean(&outcomes.iter().map(|o| o.ret).collect::<Vec<_>>())
    } else {
        0.0
    }
}

/// ε' = (w − m)/s of a stored pair at the current policy.
pub fn standardised(policy: &PolicyState, w: &[f64]) -> Vec<f64> {
    policy
        .mean
        .iter()
        .zip(policy.log_std.iter())
        .zip(w)
        .map(|((m, ls), w)| (w - m) / ls.exp())
        .collect()
}

/// Usefulness for the Fisher kernels: log-density (up to a constant) under the current policy.
pub fn fisher_usefulness(policy: &PolicyState, p: &Past) -> f64 {
    -0.5 * standardised(policy, &p.weights)
        .iter()
        .map(|e| e * e)
        .sum::<f64>()
}

/// `bpg` / `off-bpg` with reuse of the N most useful past rollouts (parameter exploration).
#[derive(Debug, Clone)]
pub struct ReuseBpg {
    model: BqModel,
    noise_rel: f64,
    active: Option<SamplerSettings>,
    reuse: usize,
    random_radii: bool,
    memory: Memory,
}

impl ReuseBpg {
    /// Passive (`active = None`) or active BPG keeping `reuse` past rollouts.
    pub fn new(
        model: BqModel,
        noise_rel: f64,
        active: Option<SamplerSettings>,
        reuse: usize,
    ) -> Self {
        ReuseBpg {
            model,
            noise_rel,
            active,
            reuse,
            random_radii: false,
            memory: Memory::default(),
        }
    }

    /// Off-BPG's picks keep their signs and take magnitudes drawn from |N(0, 1)|
    /// (`--random-radii`), after the design has chosen them beside the reused points.
    pub fn with_random_radii(mut self, on: bool) -> Self {
        self.random_radii = on;
        self
    }

    /// The stored window.
    pub fn memory(&self) -> &Memory {
        &self.memory
    }

    /// ε' of the reused pairs at the current policy, with their returns.
    fn reused(&self, policy: &PolicyState) -> Vec<(Vec<f64>, f64)> {
        self.memory
            .nearest(policy, self.reuse)
            .map(|(p, eps)| (eps, p.ret - p.centre))
            .collect()
    }

    fn active_plan(
        &self,
        ctx: &PlanCtx<'_>,
        s: SamplerSettings,
    ) -> Result<Vec<Planned>, TrainError> {
        let p = ctx.policy;
        let n = p.n_weights();
        let noise = self.model.noise(self.noise_rel, 2 * n);
        let design: Vec<Vec<f64>> = self.reused(p).into_iter().map(|(e, _)| e).collect();
        let mut rng = stream(ctx.seed, Purpose::Pick, ctx.iteration as u64);
        let mut picks =
            pick_parameter_sequence(self.model, noise, n, &design, ctx.count, s, false, &mut rng)?;
        if self.random_radii {
            random_radii(&mut picks, &mut rng);
        }
        Ok(active_parameter_plan(p, picks))
    }
}

impl Estimator for ReuseBpg {
    fn name(&self) -> &'static str {
        if self.active.is_some() {
            "off-bpg"
        } else {
            "bpg"
        }
    }

    fn needs(&self) -> Needs {
        Needs::default()
    }

    fn plan(&mut self, ctx: &PlanCtx<'_>) -> Result<Vec<Planned>, TrainError> {
        match self.active {
            None => Ok(passive_plan(ctx)),
            Some(s) => self.active_plan(ctx, s),
        }
    }

    fn estimate(
        &mut self,
        ctx: &PlanCtx<'_>,
        plan: &[Planned],
        outcomes: &[Outcome],
    ) -> Result<Estimate, TrainError> {
        let p = ctx.policy;
        let s = p.std();
        let mut eps: Vec<Vec<f64>> = Vec::new();
        let mut rets: Vec<f64> = Vec::new();
        for (e, r) in self.reused(p) {
            eps.push(e);
            rets.push(r);
        }
        let centre = batch_centre(ctx, outcomes);
        for (pl, o) in plan.iter().zip(outcomes) {
            eps.push(pl.eps.clone());
            rets.push(o.ret - centre);
        }
        let batch = ScoreBatch {
            u: eps.iter().map(|e| parameter_score(e, &s)).collect(),
            uw: eps.iter().map(|e| parameter_whitened(e)).collect(),
            op: FisherOp::parameter(&s),
        };
        let r = standardise(&rets);
        let (c, var, err) = bq::weights_with_error(self.model, &batch.uw, &r, self.noise_rel)?;
        self.memory.extend(
            Memory::batch(ctx, plan, outcomes, centre),
            pool_capacity(self.reuse),
        );
        Ok(combine(&batch, &c, Some(var), Some(err)))
    }

    fn save_state(&self) -> Result<EstimatorState, TrainError> {
        save_checked(self.name(), EstimatorState::Reuse(self.memory.clone()))
    }

    fn load_state(&mut self, state: EstimatorState, dims: &StateDims) -> Result<(), TrainError> {
        let EstimatorState::Reuse(memory) = state else {
            return Err(wrong_kind(self.name(), "reuse", &state));
        };
        memory
            .check(dims.n_weights, self.reuse)
            .map_err(|r| state_error(self.name(), r))?;
        self.memory = memory;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn past(w: &[f64], ep: u64) -> Past {
        Past {
            weights: w.to_vec(),
            ret: ep as f64,
            episode: ep,
            centre: 0.0,
        }
    }

    #[test]
    fn window_is_bounded_and_selection_prefers_near_then_recent() {
        let mut m = Memory::default();
        m.extend((0..10).map(|i| past(&[i as f64], i)), 6);
        assert_eq!(m.entries.len(), 6);
        assert_eq!(m.entries[0].episode, 4);
        // usefulness = −|w − 6.2|: nearest are 6, 7, 5 (then 8 and 4 tie at distance 1.8 / 2.2)
        let idx = m.select(3, |p| -(p.weights[0] - 6.2).abs());
        let eps: Vec<u64> = idx.iter().map(|&i| m.entries[i].episode).collect();
        assert_eq!(eps, vec![5, 6, 7]);
        // exact ties go to the more recent episode
        let idx = m.select(2, |_| 1.0);
        let eps: Vec<u64> = idx.iter().map(|&i| m.entries[i].episode).collect();
        assert_eq!(eps, vec![8, 9]);
        assert!(m.select(0, |_| 1.0).is_empty());
        assert_eq!(m.select(100, |_| 1.0).len(), 6);
    }

    #[test]
    fn reused_pairs_are_rescored_at_the_new_policy() {
        let mut p = PolicyState::parameter(1, 2, 0.5);
        let w = [0.5, -1.0];
        assert_eq!(standardised(&p, &w), vec![1.0, -2.0]);
        p.mean = vec![0.5, 0.0];
        p.log_std = vec![0.25f64.ln(), 1.0f64.ln()];
        assert_eq!(standardised(&p, &w), vec![0.0, -1.0]);
        assert_eq!(fisher_usefulness(&p, &past(&w, 0)), -0.5);
    }
}

#[cfg(test)]
mod centring_tests {
    use super::*;

    fn ctx(p: &PolicyState, iteration: usize, shared_starts: bool) -> PlanCtx<'_> {
        PlanCtx {
            policy: p,
            iteration,
            count: 5,
            first_episode: 5 * iteration as u64,
            seed: 3,
            horizon: 1,
            start_seeds: &[],
            task: None,
            start_block: 0,
            shared_starts,
        }
    }

    /// Two iterations of passive BPG reusing 5 rollouts; the first batch's returns are moved by
    /// `offset` (another start); returns the second update's gradient.
    fn second_gradient(offset: f64, shared_starts: bool) -> Vec<f64> {
        let mut e = ReuseBpg::new(BqModel::One, 0.01, None, 5);
        let bowl = |w: &[f64]| -w.iter().map(|x| (x - 0.4).powi(2)).sum::<f64>();
        let mut p = PolicyState::parameter(1, 3, 0.5);
        let mut last = Vec::new();
        for (it, shift) in [(0, offset), (1, 0.0)] {
            let c = ctx(&p, it, shared_starts);
            let plan = e.plan(&c).unwrap();
            let out: Vec<Outcome> = plan
                .iter()
                .map(|pl| Outcome {
                    ret: bowl(&pl.weights) + shift,
                    ..Outcome::default()
                })
                .collect();
            last = e.estimate(&c, &plan, &out).unwrap().gradient;
            p.mean = vec![0.1, -0.05, 0.2];
        }
        last
    }

    #[test]
    fn active_picks_beside_reused_points_can_take_random_radii() {
        let s = SamplerSettings {
            trust_region: 1.0,
            sampler_starts: 2,
            sampler_steps: 20,
            sampler_tolerance: 0.0,
            sampler_memory: 0,
            pick_shape: Default::default(),
            start_pool: 1,
        };
        let p = PolicyState::parameter(1, 3, 0.5);
        let c = ctx(&p, 0, true);
        let corners = ReuseBpg::new(BqModel::One, 0.01, Some(s), 5)
            .plan(&c)
            .unwrap();
        let random = ReuseBpg::new(BqModel::One, 0.01, Some(s), 5)
            .with_random_radii(true)
            .plan(&c)
            .unwrap();
        // the same design's signs, with other magnitudes
        let mut moved = 0.0;
        for (a, b) in corners.iter().zip(&random) {
            for (x, y) in a.eps.iter().zip(&b.eps) {
                assert_eq!(x.signum(), y.signum(), "{:?} {:?}", a.eps, b.eps);
                moved += (x.abs() - y.abs()).abs();
            }
        }
        assert!(moved > 0.5, "{moved}");
    }

    #[test]
    fn shared_start_batches_are_reused_centred_on_their_own_mean() {
        // With shared starts a past batch's start offset cancels out of the update that reuses
        // it; without, the offset of 100 dominates that update.
        let plain = second_gradient(0.0, true);
        let moved = second_gradient(100.0, true);
        for (a, b) in plain.iter().zip(&moved) {
            assert!(
                (a - b).abs() < 1e-9 * (1.0 + a.abs()),
                "{plain:?} {moved:?}"
            );
        }
        let raw = second_gradient(100.0, false);
        let gap: f64 = raw.iter().zip(&plain).map(|(a, b)| (a - b).abs()).sum();
        assert!(gap > 0.1, "{raw:?} {plain:?}");
    }
}
