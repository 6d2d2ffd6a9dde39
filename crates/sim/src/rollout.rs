//! Parallel, deterministic rollouts of linear controllers.
//!
//! Episodes run in parallel (rayon) over one shared [`Task`] model, one environment (`mjData`)
//! per worker. Every random number of an episode comes from its own stream,
//! `ChaCha12Rng::seed_from_u64(seed)` with `set_stream(episode)`: first the reset seed
//! (`next_u64`), then, for action-space exploration, the noise ε_t ~ N(0, I) in step order. So
//! a batch gives bit-identical records whatever the thread count, and episode `k` of a run is
//! the same whether it was run alone or in a batch.
//!
//! Three batch kinds cover what a trainer needs ([`Runner`]):
//! - [`Runner::parameter_episodes`]: one given parameter vector wᵢ per episode (chosen by an
//!   active sampler or drawn from a search distribution), deterministic a = clip(W(wᵢ) φ(s));
//! - [`Runner::gaussian_episodes`] / [`Runner::gaussian_episodes_with_noise`]: action-space
//!   linear-Gaussian a = W φ(s) + σ ⊙ ε with ε from the episode stream or supplied by the caller;
//! - [`Runner::evaluate`]: the mean policy a = clip(W φ(s)), no noise, from fixed start seeds.
//!
//! W is `act_dim × feat_dim`; parameter vectors are its row-major flattening (the layout of the
//! `policy` crate). The recorded `actions` are the controller's outputs before clipping (the
//! score of a Gaussian policy uses the sampled action); `applied_actions` are what the motors got.

use nalgebra::{DMatrix, DVector};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha12Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use crate::env::{Divergence, Env};
use crate::error::{Result, SimError};
use crate::features::FeatureMap;
use crate::mj::BodyPose;
use crate::tasks::{Task, TaskEnv};

/// The random stream of episode `episode` under `seed`.
pub fn episode_rng(seed: u64, episode: u64) -> ChaCha12Rng {
    let mut rng = ChaCha12Rng::seed_from_u64(seed);
    rng.set_stream(episode);
    rng
}

/// Where the parallelism comes from.
#[derive(Clone, Copy)]
pub enum Threads<'a> {
    /// A pool of this many threads built for each call (1 = run on the calling thread).
    Count(usize),
    /// An existing pool.
    Pool(&'a rayon::ThreadPool),
}

impl std::fmt::Debug for Threads<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Threads::Count(n) => write!(f, "Threads::Count({n})"),
            Threads::Pool(p) => write!(f, "Threads::Pool({} threads)", p.current_num_threads()),
        }
    }
}

/// Builds a rayon pool of `threads` threads (an error names the count).
pub fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    if threads == 0 {
        return Err(SimError::Config {
            what: "threads",
            reason: "must be at least 1".into(),
        });
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| SimError::ThreadPool {
            threads,
            message: e.to_string(),
        })
}

/// How one episode chooses its actions.
#[derive(Debug, Clone, PartialEq)]
pub enum Controller {
    /// a = clip(W φ(s)); `w` row-major `act_dim × feat_dim`.
    Linear { w: DVector<f64> },
    /// a = clip(f_w(φ(s_t), t)) for a controller class of the `policy` crate; `w` has the
    /// class's layout and length ([`policy::ControllerClass::n_weights`]). The class's action
    /// bound is max(|low|, |high|) of each actuator.
    Class {
        class: policy::ControllerClass,
        w: DVector<f64>,
    },
    /// a = W φ(s) + σ ⊙ ε (then clipped by the environment).
    Gaussian {
        w: DVector<f64>,
        std: DVector<f64>,
        noise: Noise,
    },
}

/// The exploration noise of a Gaussian episode.
#[derive(Debug, Clone, PartialEq)]
pub enum Noise {
    /// ε_t drawn from the episode's stream after its reset seed.
    Stream,
    /// Given ε, one row per step (at least `horizon` rows, `act_dim` columns).
    Given(DMatrix<f64>),
}

/// Where an episode starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// Reset seed drawn from the episode stream of (seed, episode).
    Stream { seed: u64, episode: u64 },
    /// A fixed reset seed (held-out evaluation starts); `episode` only labels the record.
    Fixed { reset_seed: u64, episode: u64 },
}

/// One episode to run.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeJob {
    pub start: Start,
    pub controller: Controller,
}

/// Everything recorded about one episode. Matrices have one row per time step.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    /// Episode index within its stream (or position among evaluation starts).
    pub episode: u64,
    /// The seed the environment was reset with.
    pub reset_seed: u64,
    /// s_0 … s_T: (T+1) × obs_dim.
    pub observations: DMatrix<f64>,
    /// φ(s_0) … φ(s_{T−1}): T × feat_dim.
    pub features: DMatrix<f64>,
    /// Controller outputs before clipping (the sampled actions): T × act_dim.
    pub actions: DMatrix<f64>,
    /// Actions after clipping to the control range (what the motors got): T × act_dim.
    pub applied_actions: DMatrix<f64>,
    /// ε of a Gaussian episode: T × act_dim.
    pub noise: Option<DMatrix<f64>>,
    /// The parameter vector w of a deterministic linear episode.
    pub params: Option<DVector<f64>>,
    /// r_0 … r_{T−1}.
    pub rewards: DVector<f64>,
    /// Σ_t r_t.
    pub episode_return: f64,
    /// T, the number of steps taken.
    pub length: usize,
    /// The task reached a terminal state.
    pub terminated: bool,
    /// Cut by the horizon or by a divergence.
    pub truncated: bool,
    /// Set when the physics diverged (MuJoCo warning): never train on such an episode
    /// unnoticed. The step that diverged is the last one recorded.
    pub diverged: Option<Divergence>,
    /// World poses of every body for s_0 … s_T ((T+1) × nbody), when recording was asked for.
    pub poses: Option<Vec<Vec<BodyPose>>>,
    /// With `poses`: the hinge and slide joints ([`crate::Model::scalar_joints`]) after each
    /// step, T × njoint row-major each: positions (qpos), velocities (qvel) and efforts
    /// (`qfrc_actuator`, the actuator force or torque on the joint during the step).
    pub joints: Option<JointTrace>,
}

/// Joint states after each step of an episode (see [`EpisodeRecord::joints`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointTrace {
    /// Joint names, in the order of every row.
    pub names: Vec<String>,
    /// Positions, T × njoint.
    pub positions: Vec<f64>,
    /// Velocities, T × njoint.
    pub velocities: Vec<f64>,
    /// Efforts, T × njoint.
    pub efforts: Vec<f64>,
}

fn rows(data: Vec<f64>, ncols: usize) -> DMatrix<f64> {
    let nrows = data.len().checked_div(ncols).unwrap_or(0);
    DMatrix::from_row_slice(nrows, ncols, &data)
}

/// Runs one episode on `env` (reset included).
pub fn run_episode(
    env: &mut TaskEnv,
    features: &FeatureMap,
    job: &EpisodeJob,
    record_poses: bool,
) -> Result<EpisodeRecord> {
    let spec = env.spec().clone();
    let (obs_dim, act_dim, horizon) = (spec.obs_dim, spec.act_dim, spec.horizon);
    let feat_dim = features.dim();
    let n_w = act_dim * feat_dim;

    let (episode, reset_seed, mut rng) = match job.start {
        Start::Stream { seed, episode } => {
            let mut rng = episode_rng(seed, episode);
            let reset = rng.next_u64();
            (episode, reset, Some(rng))
        }
        Start::Fixed {
            reset_seed,
            episode,
        } => (episode, reset_seed, None),
    };

    if features.obs_dim() != obs_dim {
        return Err(SimError::Dimension {
            what: "feature map input (observation length)",
            expected: obs_dim,
            found: features.obs_dim(),
        });
    }
    let (w, std, noise) = match &job.controller {
        Controller::Linear { w } | Controller::Class { w, .. } => (w, None, None),
        Controller::Gaussian { w, std, noise } => (w, Some(std), Some(noise)),
    };
    let law = match &job.controller {
        Controller::Class { class, .. } if !class.is_linear() => {
            let bound: Vec<f64> = spec
                .action_low
                .iter()
                .zip(&spec.action_high)
                .map(|(lo, hi)| lo.abs().max(hi.abs()))
                .collect();
            let law = policy::ControlLaw::new(*class, act_dim, feat_dim, horizon, &bound).map_err(
                |e| SimError::Config {
                    what: "controller class",
                    reason: e.to_string(),
                },
            )?;
            if w.len() != law.n_weights() {
                return Err(SimError::Dimension {
                    what: "controller parameters (the class's layout)",
                    expected: law.n_weights(),
                    found: w.len(),
                });
            }
            Some(law)
        }
        _ => None,
    };
    if law.is_none() && w.len() != n_w {
        return Err(SimError::Dimension {
            what: "controller parameters (act_dim x feat_dim, row-major)",
            expected: n_w,
            found: w.len(),
        });
    }
    if let Some(std) = std {
        if std.len() != act_dim {
            return Err(SimError::Dimension {
                what: "action noise std",
                expected: act_dim,
                found: std.len(),
            });
        }
    }
    if let Some(Noise::Given(eps)) = noise {
        if eps.ncols() != act_dim || eps.nrows() < horizon {
            return Err(SimError::Config {
                what: "noise",
                reason: format!(
                    "given noise is {}x{}, expected at least {horizon}x{act_dim} (horizon x act_dim)",
                    eps.nrows(),
                    eps.ncols()
                ),
            });
        }
    }
    if matches!(noise, Some(Noise::Stream)) && rng.is_none() {
        return Err(SimError::Config {
            what: "noise",
            reason: "stream noise needs a stream start (seed, episode)".into(),
        });
    }

    env.reset(reset_seed)?;
    let mut obs_buf = Vec::with_capacity((horizon + 1) * obs_dim);
    let mut feat_buf = Vec::with_capacity(horizon * feat_dim);
    let mut act_buf = Vec::with_capacity(horizon * act_dim);
    let mut applied_buf = Vec::with_capacity(horizon * act_dim);
    let mut eps_buf = Vec::with_capacity(if std.is_some() { horizon * act_dim } else { 0 });
    let mut rewards = Vec::with_capacity(horizon);
    let mut poses = record_poses.then(|| Vec::with_capacity(horizon + 1));
    let mut pose_buf = Vec::new();
    let scalar = if record_poses {
        env.data().model().scalar_joints()
    } else {
        Vec::new()
    };
    let mut joints = record_poses.then(|| JointTrace {
        names: scalar.iter().map(|j| j.name.clone()).collect(),
        positions: Vec::with_capacity(horizon * scalar.len()),
        velocities: Vec::with_capacity(horizon * scalar.len()),
        efforts: Vec::with_capacity(horizon * scalar.len()),
    });

    let mut phi = vec![0.0; feat_dim];
    let mut a = vec![0.0; act_dim];
    let mut applied = vec![0.0; act_dim];
    obs_buf.extend_from_slice(env.observation());
    if let Some(p) = poses.as_mut() {
        env.body_poses(&mut pose_buf)?;
        p.push(pose_buf.clone());
    }
    let (mut terminated, mut truncated, mut diverged) = (false, false, None);
    for t in 0..horizon {
        features.compute(env.observation(), &mut phi);
        match &law {
            Some(law) => law.act(w.as_slice(), &phi, t, &mut a),
            None => policy::linear_act(w.as_slice(), &phi, &mut a),
        }
        if let (Some(std), Some(noise)) = (std, noise) {
            for j in 0..act_dim {
                let e = match noise {
                    Noise::Given(m) => m[(t, j)],
                    Noise::Stream => match rng.as_mut() {
                        Some(r) => StandardNormal.sample(r),
                        None => 0.0,
                    },
                };
                eps_buf.push(e);
                a[j] += std[j] * e;
            }
        }
        applied.copy_from_slice(&a);
        spec.clip(&mut applied);
        let out = env.step(&a)?;
        feat_buf.extend_from_slice(&phi);
        act_buf.extend_from_slice(&a);
        applied_buf.extend_from_slice(&applied);
        rewards.push(out.reward);
        obs_buf.extend_from_slice(env.observation());
        if let Some(p) = poses.as_mut() {
            env.body_poses(&mut pose_buf)?;
            p.push(pose_buf.clone());
        }
        if let Some(j) = joints.as_mut() {
            let d = env.data();
            let (q, v, f) = (d.qpos(), d.qvel(), d.qfrc_actuator());
            for s in &scalar {
                j.positions.push(q[s.qpos]);
                j.velocities.push(v[s.dof]);
                j.efforts.push(f[s.dof]);
            }
        }
        if out.done() {
            terminated = out.terminated;
            truncated = out.truncated;
            diverged = out.diverged;
            break;
        }
    }
    let length = rewards.len();
    let rewards = DVector::from_vec(rewards);
    Ok(EpisodeRecord {
        episode,
        reset_seed,
        observations: rows(obs_buf, obs_dim),
        features: rows(feat_buf, feat_dim),
        actions: rows(act_buf, act_dim),
        applied_actions: rows(applied_buf, act_dim),
        noise: std.map(|_| rows(eps_buf, act_dim)),
        params: match &job.controller {
            Controller::Linear { w } | Controller::Class { w, .. } => Some(w.clone()),
            Controller::Gaussian { .. } => None,
        },
        episode_return: rewards.sum(),
        rewards,
        length,
        terminated,
        truncated,
        diverged,
        poses,
        joints,
    })
}

/// Runs batches of episodes of one task with one feature map.
#[derive(Debug, Clone)]
pub struct Runner<'a> {
    task: &'a Task,
    features: FeatureMap,
    record_poses: bool,
    threads: Threads<'a>,
}

impl<'a> Runner<'a> {
    /// A runner on `task` with feature map `features`, one thread, no pose recording.
    pub fn new(task: &'a Task, features: FeatureMap) -> Self {
        Runner {
            task,
            features,
            record_poses: false,
            threads: Threads::Count(1),
        }
    }

    /// Record body poses at every step (for logging; costs memory).
    pub fn record_poses(mut self, yes: bool) -> Self {
        self.record_poses = yes;
        self
    }

    /// Where the threads come from.
    pub fn threads(mut self, threads: Threads<'a>) -> Self {
        self.threads = threads;
        self
    }

    /// The feature map.
    pub fn feature_map(&self) -> &FeatureMap {
        &self.features
    }

    /// Number of controller parameters (act_dim × feat_dim).
    pub fn n_weights(&self) -> usize {
        self.task.spec().act_dim * self.features.dim()
    }

    /// Runs arbitrary jobs; records come back in job order.
    pub fn run(&self, jobs: &[EpisodeJob]) -> Result<Vec<EpisodeRecord>> {
        let work = || -> Result<Vec<EpisodeRecord>> {
            jobs.par_iter()
                .map_init(
                    || self.task.make_env(),
                    |env, job| match env {
                        Ok(env) => run_episode(env, &self.features, job, self.record_poses),
                        Err(e) => Err(clone_setup_error(e)),
                    },
                )
                .collect()
        };
        match self.threads {
            Threads::Pool(pool) => pool.install(work),
            Threads::Count(1) => {
                let mut env = self.task.make_env()?;
                jobs.iter()
                    .map(|job| run_episode(&mut env, &self.features, job, self.record_poses))
                    .collect()
            }
            Threads::Count(n) => thread_pool(n)?.install(work),
        }
    }

    /// Parameter-space episodes: episode `first_episode + i` runs the deterministic controller
    /// a = clip(W(params[i]) φ(s)) from the reset seed of its stream.
    pub fn parameter_episodes(
        &self,
        params: &[DVector<f64>],
        seed: u64,
        first_episode: u64,
    ) -> Result<Vec<EpisodeRecord>> {
        let jobs: Vec<_> = params
            .iter()
            .zip(first_episode..)
            .map(|(w, episode)| EpisodeJob {
                start: Start::Stream { seed, episode },
                controller: Controller::Linear { w: w.clone() },
            })
            .collect();
        self.run(&jobs)
    }

    /// `episodes` action-space Gaussian episodes a = W φ + σ ⊙ ε, ε from each episode's stream.
    pub fn gaussian_episodes(
        &self,
        w: &DMatrix<f64>,
        std: &DVector<f64>,
        episodes: usize,
        seed: u64,
        first_episode: u64,
    ) -> Result<Vec<EpisodeRecord>> {
        let w = row_major(w);
        let jobs: Vec<_> = (first_episode..first_episode + episodes as u64)
            .map(|episode| EpisodeJob {
                start: Start::Stream { seed, episode },
                controller: Controller::Gaussian {
                    w: w.clone(),
                    std: std.clone(),
                    noise: Noise::Stream,
                },
            })
            .collect();
        self.run(&jobs)
    }

    /// Action-space Gaussian episodes with caller-supplied noise: episode `first_episode + i`
    /// uses `noise[i]` (≥ horizon rows × act_dim), starting from its stream's reset seed.
    pub fn gaussian_episodes_with_noise(
        &self,
        w: &DMatrix<f64>,
        std: &DVector<f64>,
        noise: &[DMatrix<f64>],
        seed: u64,
        first_episode: u64,
    ) -> Result<Vec<EpisodeRecord>> {
        let w = row_major(w);
        let jobs: Vec<_> = noise
            .iter()
            .zip(first_episode..)
            .map(|(eps, episode)| EpisodeJob {
                start: Start::Stream { seed, episode },
                controller: Controller::Gaussian {
                    w: w.clone(),
                    std: std.clone(),
                    noise: Noise::Given(eps.clone()),
                },
            })
            .collect();
        self.run(&jobs)
    }

    /// Evaluation of the mean policy a = clip(W φ(s)), without noise, from fixed reset seeds
    /// (held-out start states). Record `i` is labelled episode `i`.
    pub fn evaluate(&self, w: &DMatrix<f64>, start_seeds: &[u64]) -> Result<Vec<EpisodeRecord>> {
        let w = row_major(w);
        let jobs: Vec<_> = start_seeds
            .iter()
            .zip(0u64..)
            .map(|(&reset_seed, episode)| EpisodeJob {
                start: Start::Fixed {
                    reset_seed,
                    episode,
                },
                controller: Controller::Linear { w: w.clone() },
            })
            .collect();
        self.run(&jobs)
    }
}

/// Row-major flattening of W.
pub fn row_major(w: &DMatrix<f64>) -> DVector<f64> {
    DVector::from_iterator(w.len(), w.transpose().iter().copied())
}

/// W from its row-major flattening.
pub fn from_row_major(w: &[f64], act_dim: usize, feat_dim: usize) -> Result<DMatrix<f64>> {
    if w.len() != act_dim * feat_dim {
        return Err(SimError::Dimension {
            what: "controller parameters (act_dim x feat_dim, row-major)",
            expected: act_dim * feat_dim,
            found: w.len(),
        });
    }
    Ok(DMatrix::from_row_slice(act_dim, feat_dim, w))
}

/// Environment set-up errors happen once per worker; each job of that worker reports it.
fn clone_setup_error(e: &SimError) -> SimError {
    SimError::Config {
        what: "environment",
        reason: format!("could not create a worker environment: {e}"),
    }
}
