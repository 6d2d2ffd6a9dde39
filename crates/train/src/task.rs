//! What the learner needs from an environment: run one episode of a linear controller from a
//! named start state, with optional action noise, and report its return, flags and features.
//!
//! [`crate::sim_task::SimTask`] implements [`Task`] on the MuJoCo environments; [`toy`] holds
//! two closed-form tasks used by the tests (a quadratic return in parameter space, whose
//! gradient is known, and a 1-D point mass).

use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// The action noise of one episode (action-space exploration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum NoiseSeq {
    /// Standard-normal noise drawn from the stream with this seed.
    Seeded(u64),
    /// The standard-normal noise ε_t, row-major (step × action); steps past its end get
    /// noise from `Seeded(fallback)`.
    Given { eps: Vec<f64>, fallback: u64 },
}

/// Gaussian action noise a = W φ(s) + σ ⊙ ε.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionNoise {
    /// σ per action dimension.
    pub std: Vec<f64>,
    pub eps: NoiseSeq,
}

/// One episode to run.
#[derive(Debug, Clone)]
pub struct EpisodeSpec {
    /// Seed of the start state.
    pub start_seed: u64,
    /// Controller weights: W (action × feature, row-major, a = W φ(s)) for the linear class,
    /// else the layout of `class`.
    pub weights: Vec<f64>,
    /// The controller class the weights are for.
    pub class: policy::ControllerClass,
    /// Action noise, if exploring in action space.
    pub noise: Option<ActionNoise>,
    /// Keep the per-step trace (for the episode log).
    pub record: bool,
}

/// A body pose: position and quaternion (w, x, y, z, MuJoCo's order); the simulator's type.
pub use sim::BodyPose as Pose;

/// Per-step trace of a recorded episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepTrace {
    /// Observation before each action (row-major, step × obs).
    pub observations: Vec<f64>,
    pub obs_dim: usize,
    /// Action applied (after clipping), row-major.
    pub actions: Vec<f64>,
    pub rewards: Vec<f64>,
    /// Body poses after reset (one per body).
    pub reset_poses: Vec<Pose>,
    /// Body poses after each step, row-major (step × body).
    pub poses: Vec<Pose>,
    /// Joint positions after each step, row-major (step × joint of the log scene's
    /// `joints`);
    /// empty if the task has none.
    pub joint_positions: Vec<f64>,
    /// Joint velocities after each step, row-major.
    pub joint_velocities: Vec<f64>,
    /// Joint efforts (actuator force or torque) during each step, row-major.
    pub joint_efforts: Vec<f64>,
    /// Simulated seconds per step.
    pub dt: f64,
}

/// What one episode gave.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Undiscounted return.
    pub ret: f64,
    /// Steps taken.
    pub length: usize,
    pub terminated: bool,
    pub truncated: bool,
    /// The simulation became unstable; the episode was cut short and flagged.
    pub diverged: bool,
    /// What the simulator said about the divergence.
    pub divergence: Option<String>,
    /// Features φ(s_t) at each step (row-major, step × feature).
    pub features: Vec<f64>,
    /// Standard-normal action noise actually used at each step (row-major), if any.
    pub noise: Vec<f64>,
    /// The per-step trace, if requested.
    pub trace: Option<StepTrace>,
}

/// An environment with a linear-in-features controller.
pub trait Task: Sync {
    /// Environment name.
    fn name(&self) -> &str;
    fn action_dim(&self) -> usize;
    fn feature_dim(&self) -> usize;
    /// Maximum episode length.
    fn horizon(&self) -> usize;
    /// Simulated seconds per step (the episode log's clock).
    fn dt(&self) -> f64;
    /// Index of a constant feature (always 1), if the feature map has one.
    fn bias_feature(&self) -> Option<usize>;
    /// The model the task runs on, for messages (a file path, or the built-in model's name).
    fn model_label(&self) -> String {
        self.name().to_string()
    }
    /// Names of the logged bodies, in the order of [`StepTrace::poses`].
    fn body_names(&self) -> Vec<String> {
        Vec::new()
    }
    /// Run one episode. Must be a pure function of `spec`.
    fn run(&self, spec: &EpisodeSpec) -> Result<Episode, TrainError>;
    /// The start state that `start_seed` gives, as a vector (for the quadratures that model
    /// the start, `--start-kernel`); None if the task cannot say. A pure function of the seed.
    fn start_state(&self, _start_seed: u64) -> Result<Option<Vec<f64>>, TrainError> {
        Ok(None)
    }
    /// The start distribution's bounds, where it is uniform on a box.
    fn start_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        None
    }
}

/// Standard-normal draws for action noise: the given prefix, then the fallback stream.
pub(crate) struct NoiseStream<'a> {
    given: &'a [f64],
    pos: usize,
    rng: rand_chacha::ChaCha8Rng,
}

impl<'a> NoiseStream<'a> {
    pub(crate) fn new(seq: &'a NoiseSeq) -> Self {
        use rand::SeedableRng;
        let (given, seed): (&[f64], u64) = match seq {
            NoiseSeq::Seeded(s) => (&[], *s),
            NoiseSeq::Given { eps, fallback } => (eps.as_slice(), *fallback),
        };
        NoiseStream {
            given,
            pos: 0,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        }
    }

    pub(crate) fn next_normal(&mut self) -> f64 {
        use rand_distr::Distribution;
        let v = if self.pos < self.given.len() {
            self.given[self.pos]
        } else {
            rand_distr::StandardNormal.sample(&mut self.rng)
        };
        self.pos += 1;
        v
    }
}

/// Closed-form tasks for tests and for checking estimators against known gradients.
pub mod toy {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// A one-step task whose return is a quadratic in the controller weights,
    /// R(w) = −Σ_k (w_k − w*_k)² (+ optional start-state noise), so that under
    /// w ~ N(m, diag s²) the expected return is η = −|m − w*|² − Σ s_k² and
    /// ∇_m η = −2 (m − w*), ∂η/∂log s_k = −2 s_k².
    #[derive(Debug, Clone)]
    pub struct Quadratic {
        pub target: Vec<f64>,
        /// Std of an additive return noise drawn from the start seed.
        pub noise: f64,
    }

    impl Quadratic {
        /// Expected return under N(m, diag s²).
        pub fn expected_return(&self, m: &[f64], s: &[f64]) -> f64 {
            -m.iter()
                .zip(&self.target)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                - s.iter().map(|v| v * v).sum::<f64>()
        }

        /// The true gradient with respect to θ = (m, log s).
        pub fn true_gradient(&self, m: &[f64], s: &[f64]) -> Vec<f64> {
            let mut g: Vec<f64> = m
                .iter()
                .zip(&self.target)
                .map(|(a, b)| -2.0 * (a - b))
                .collect();
            g.extend(s.iter().map(|v| -2.0 * v * v));
            g
        }
    }

    impl Task for Quadratic {
        fn name(&self) -> &str {
            "toy-quadratic"
        }
        fn action_dim(&self) -> usize {
            1
        }
        fn feature_dim(&self) -> usize {
            self.target.len()
        }
        fn horizon(&self) -> usize {
            1
        }
        fn dt(&self) -> f64 {
            1.0
        }
        fn bias_feature(&self) -> Option<usize> {
            None
        }
        /// The uniform draw u behind the return noise, (2u − 1)√3 · noise.
        fn start_state(&self, start_seed: u64) -> Result<Option<Vec<f64>>, TrainError> {
            let mut rng = ChaCha8Rng::seed_from_u64(start_seed);
            Ok(Some(vec![rng.random::<f64>()]))
        }
        fn start_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
            Some((vec![0.0], vec![1.0]))
        }
        fn run(&self, spec: &EpisodeSpec) -> Result<Episode, TrainError> {
            let mut rng = ChaCha8Rng::seed_from_u64(spec.start_seed);
            let noise: f64 = if self.noise > 0.0 {
                self.noise * (rng.random::<f64>() * 2.0 - 1.0) * 3f64.sqrt()
            } else {
                0.0
            };
            let r = -spec
                .weights
                .iter()
                .zip(&self.target)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                + noise;
            Ok(Episode {
                ret: r,
                length: 1,
                terminated: true,
                truncated: false,
                diverged: false,
                divergence: None,
                features: vec![1.0; self.target.len()],
                noise: Vec::new(),
                trace: spec.record.then(StepTrace::default),
            })
        }
    }

    /// A 1-D point mass pushed towards the origin: state (x, v), features (x, v, 1),
    /// v ← v + a·dt, x ← x + v·dt, reward −(x² + 0.1 a²) per step, start x ~ U(±1), v = 0.
    #[derive(Debug, Clone)]
    pub struct PointMass {
        pub horizon: usize,
        pub dt: f64,
    }

    impl Default for PointMass {
        fn default() -> Self {
            PointMass {
                horizon: 30,
                dt: 0.1,
            }
        }
    }

    impl Task for PointMass {
        fn name(&self) -> &str {
            "toy-point-mass"
        }
        fn action_dim(&self) -> usize {
            1
        }
        fn feature_dim(&self) -> usize {
            3
        }
        fn horizon(&self) -> usize {
            self.horizon
        }
        fn dt(&self) -> f64 {
            self.dt
        }
        fn bias_feature(&self) -> Option<usize> {
            Some(2)
        }
        fn body_names(&self) -> Vec<String> {
            vec!["mass".into()]
        }
        /// The start position x₀ (the velocity starts at 0).
        fn start_state(&self, start_seed: u64) -> Result<Option<Vec<f64>>, TrainError> {
            let mut rng = ChaCha8Rng::seed_from_u64(start_seed);
            Ok(Some(vec![rng.random::<f64>() * 2.0 - 1.0]))
        }
        fn start_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
            Some((vec![-1.0], vec![1.0]))
        }
        fn run(&self, spec: &EpisodeSpec) -> Result<Episode, TrainError> {
            let mut rng = ChaCha8Rng::seed_from_u64(spec.start_seed);
            let mut x = rng.random::<f64>() * 2.0 - 1.0;
            let mut v = 0.0;
            let mut ret = 0.0;
            let mut features = Vec::with_capacity(3 * self.horizon);
            let mut noise_used = Vec::new();
            let mut trace = spec.record.then(|| StepTrace {
                obs_dim: 2,
                dt: self.dt,
                reset_poses: vec![Pose {
                    pos: [x, 0.0, 0.0],
                    quat: [1.0, 0.0, 0.0, 0.0],
                }],
                ..StepTrace::default()
            });
            let mut stream = spec.noise.as_ref().map(|n| NoiseStream::new(&n.eps));
            let law = policy::ControlLaw::new(spec.class, 1, 3, self.horizon, &[5.0])
                .map_err(|e| TrainError::invalid("--policy", spec.class, e))?;
            if spec.weights.len() != law.n_weights() {
                return Err(TrainError::invalid(
                    "--policy",
                    spec.class,
                    format!(
                        "{} weights given, the class has {}",
                        spec.weights.len(),
                        law.n_weights()
                    ),
                ));
            }
            for t in 0..self.horizon {
                let phi = [x, v, 1.0];
                features.extend_from_slice(&phi);
                let mut a = [0.0];
                law.act(&spec.weights, &phi, t, &mut a);
                let mut a = a[0];
                if let (Some(n), Some(s)) = (spec.noise.as_ref(), stream.as_mut()) {
                    let e = s.next_normal();
                    noise_used.push(e);
                    a += n.std[0] * e;
                }
                if !a.is_finite() {
                    return Err(TrainError::NonFiniteAction { value: a });
                }
                let a = a.clamp(-5.0, 5.0);
                let r = -(x * x + 0.1 * a * a);
                if let Some(t) = trace.as_mut() {
                    t.observations.extend_from_slice(&[x, v]);
                    t.actions.push(a);
                    t.rewards.push(r);
                }
                v += a * self.dt;
                x += v * self.dt;
                if let Some(t) = trace.as_mut() {
                    t.poses.push(Pose {
                        pos: [x, 0.0, 0.0],
                        quat: [1.0, 0.0, 0.0, 0.0],
                    });
                }
                ret += r;
            }
            Ok(Episode {
                ret,
                length: self.horizon,
                terminated: false,
                truncated: true,
                diverged: false,
                divergence: None,
                features,
                noise: noise_used,
                trace,
            })
        }
    }

    /// [`PointMass`] that calls `hook` with each episode's spec before running it: the tests
    /// watch a run, or stop it, through it.
    pub struct Hooked<F> {
        inner: PointMass,
        hook: F,
    }

    impl<F: Fn(&EpisodeSpec) + Sync> Hooked<F> {
        pub fn new(hook: F) -> Self {
            Hooked {
                inner: PointMass::default(),
                hook,
            }
        }
    }

    impl<F: Fn(&EpisodeSpec) + Sync> Task for Hooked<F> {
        fn name(&self) -> &str {
            self.inner.name()
        }
        fn action_dim(&self) -> usize {
            self.inner.action_dim()
        }
        fn feature_dim(&self) -> usize {
            self.inner.feature_dim()
        }
        fn horizon(&self) -> usize {
            self.inner.horizon()
        }
        fn dt(&self) -> f64 {
            self.inner.dt()
        }
        fn bias_feature(&self) -> Option<usize> {
            self.inner.bias_feature()
        }
        fn run(&self, spec: &EpisodeSpec) -> Result<Episode, TrainError> {
            (self.hook)(spec);
            self.inner.run(spec)
        }
        fn start_state(&self, start_seed: u64) -> Result<Option<Vec<f64>>, TrainError> {
            self.inner.start_state(start_seed)
        }
        fn start_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
            self.inner.start_box()
        }
    }

    /// [`PointMass`] that raises `flag` once `after` episodes have started: a Ctrl-C inside a
    /// batch, for the tests that stop a run and resume it.
    pub fn stop_after(
        after: usize,
        flag: &std::sync::atomic::AtomicBool,
    ) -> Hooked<impl Fn(&EpisodeSpec) + Sync + '_> {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let started = AtomicUsize::new(0);
        Hooked::new(move |_: &EpisodeSpec| {
            if started.fetch_add(1, Ordering::SeqCst) + 1 >= after {
                flag.store(true, Ordering::SeqCst);
            }
        })
    }
}
