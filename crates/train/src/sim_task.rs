//! [`Task`] on the MuJoCo environments of `sim`: one shared read-only model, a small pool of
//! per-thread environments (`mjData`), the task's default feature map (Jacobian-transpose for the
//! reacher, raw observation + bias for the pendulum), and conversion of `sim`'s episode records.

use std::path::Path;
use std::sync::Mutex;

use nalgebra::{DMatrix, DVector};

use crate::error::TrainError;
use crate::task::{Episode, EpisodeSpec, NoiseStream, StepTrace, Task};
use episode_log::Scene;

/// A MuJoCo task with its feature map.
pub struct SimTask {
    task: sim::Task,
    features: sim::FeatureMap,
    envs: Mutex<Vec<sim::TaskEnv>>,
    name: String,
}

fn sim_err(e: sim::SimError) -> TrainError {
    TrainError::Sim(e)
}

impl SimTask {
    /// Load `env` (`reacher` or `pendulum`), on its built-in model or on `model` (a user's MJCF),
    /// with the feature map named `features` (`raw-bias`, `jacobian-transpose`, `joint-servo`)
    /// the reward's distance measured at `reward_timing` and, for the reach tasks, the tool tip
    /// at site `tip_site`.
    pub fn load(
        env: &str,
        model: Option<&Path>,
        features: &str,
        reward_timing: sim::RewardTiming,
        tip_site: &str,
    ) -> Result<SimTask, TrainError> {
        let kind = sim::TaskKind::ALL
            .into_iter()
            .find(|k| k.name() == env)
            .ok_or_else(|| TrainError::UnknownEnv {
                name: env.to_string(),
                known: crate::tasks::known(),
            })?;
        sim::init().map_err(sim_err)?;
        let task = sim::Task::with_tip_site(kind, model, tip_site)
            .map_err(sim_err)?
            .with_reward_timing(reward_timing);
        let kind: sim::FeatureKind = features
            .parse()
            .map_err(|e: String| TrainError::invalid("--features", features, e))?;
        let features = task
            .feature_map(kind)
            .map_err(|e| TrainError::invalid("--features", features_name(kind), e))?;
        Ok(SimTask {
            task,
            features,
            envs: Mutex::new(Vec::new()),
            name: env.to_string(),
        })
    }

    /// The geometry of the model, for the episode log.
    pub fn scene(&self) -> Scene {
        let model = self.task.model();
        let bodies = model.body_names();
        let geoms = model
            .geoms()
            .into_iter()
            .filter(|g| {
                !matches!(
                    g.kind,
                    sim::GeomKind::Hfield | sim::GeomKind::Mesh | sim::GeomKind::Other(_)
                )
            })
            .collect();
        let n = bodies.len();
        Scene {
            bodies,
            geoms,
            joints: model.scalar_joints().into_iter().map(|j| j.name).collect(),
            parents: (0..n).map(|b| model.body_parentid(b)).collect(),
            // No joint and not mocap: rigidly attached to its parent.
            fixed: (0..n)
                .map(|b| b > 0 && model.body_jntnum(b) == 0 && model.body_mocapid(b).is_none())
                .collect(),
        }
    }

    fn env(&self) -> Result<sim::TaskEnv, TrainError> {
        let popped = self.envs.lock().map(|mut v| v.pop()).unwrap_or(None);
        match popped {
            Some(e) => Ok(e),
            None => self.task.make_env().map_err(sim_err),
        }
    }
}

fn features_name(kind: sim::FeatureKind) -> &'static str {
    match kind {
        sim::FeatureKind::RawBias => "raw-bias",
        sim::FeatureKind::JacobianTranspose => "jacobian-transpose",
        sim::FeatureKind::JointServo => "joint-servo",
    }
}

fn row_major(m: &DMatrix<f64>) -> Vec<f64> {
    let mut out = Vec::with_capacity(m.len());
    for r in 0..m.nrows() {
        for c in 0..m.ncols() {
            out.push(m[(r, c)]);
        }
    }
    out
}

impl Task for SimTask {
    fn name(&self) -> &str {
        &self.name
    }

    fn action_dim(&self) -> usize {
        self.task.spec().act_dim
    }

    fn feature_dim(&self) -> usize {
        self.features.dim()
    }

    fn horizon(&self) -> usize {
        self.task.spec().horizon
    }

    fn dt(&self) -> f64 {
        self.task.spec().timestep * self.task.spec().frame_skip as f64
    }

    /// Every feature map ends with the constant 1.
    fn bias_feature(&self) -> Option<usize> {
        Some(self.features.dim() - 1)
    }

    fn model_label(&self) -> String {
        self.task.spec().model_origin.clone()
    }

    fn body_names(&self) -> Vec<String> {
        self.task.model().body_names()
    }

    fn run(&self, spec: &EpisodeSpec) -> Result<Episode, TrainError> {
        let a = self.action_dim();
        let horizon = self.horizon();
        let w = DVector::from_column_slice(&spec.weights);
        let controller = match &spec.noise {
            None if spec.class.is_linear() => sim::Controller::Linear { w },
            None => sim::Controller::Class {
                class: spec.class,
                w,
            },
            Some(n) => {
                let mut stream = NoiseStream::new(&n.eps);
                let eps = DMatrix::from_fn(horizon, a, |_, _| 0.0);
                let mut eps = eps;
                for t in 0..horizon {
                    for j in 0..a {
                        eps[(t, j)] = stream.next_normal();
                    }
                }
                sim::Controller::Gaussian {
                    w,
                    std: DVector::from_column_slice(&n.std),
                    noise: sim::Noise::Given(eps),
                }
            }
        };
        let job = sim::EpisodeJob {
            start: sim::Start::Fixed {
                reset_seed: spec.start_seed,
                episode: 0,
            },
            controller,
        };
        let mut env = self.env()?;
        let rec = sim::run_episode(&mut env, &self.features, &job, spec.record).map_err(sim_err)?;
        if let Ok(mut v) = self.envs.lock() {
            v.push(env);
        }
        let trace = if spec.record {
            let poses = rec.poses.as_ref();
            let t = rec.length;
            let obs = row_major(&rec.observations);
            let obs_dim = rec.observations.ncols();
            Some(StepTrace {
                observations: obs[..t * obs_dim].to_vec(),
                obs_dim,
                actions: row_major(&rec.applied_actions),
                rewards: rec.rewards.iter().copied().collect(),
                reset_poses: poses
                    .and_then(|p| p.first())
                    .map(|p| p.to_vec())
                    .unwrap_or_default(),
                poses: poses
                    .map(|p| {
                        p.iter()
                            .skip(1)
                            .flat_map(|row| row.iter().copied())
                            .collect()
                    })
                    .unwrap_or_default(),
                joint_positions: rec
                    .joints
                    .as_ref()
                    .map(|j| j.positions.clone())
                    .unwrap_or_default(),
                joint_velocities: rec
                    .joints
                    .as_ref()
                    .map(|j| j.velocities.clone())
                    .unwrap_or_default(),
                joint_efforts: rec
                    .joints
                    .as_ref()
                    .map(|j| j.efforts.clone())
                    .unwrap_or_default(),
                dt: self.dt(),
            })
        } else {
            None
        };
        Ok(Episode {
            ret: rec.episode_return,
            length: rec.length,
            terminated: rec.terminated,
            truncated: rec.truncated,
            diverged: rec.diverged.is_some(),
            divergence: rec.diverged.as_ref().map(|d| {
                format!(
                    "{} at step {}{}",
                    d.what,
                    d.step,
                    d.message
                        .as_ref()
                        .map(|m| format!(": {m}"))
                        .unwrap_or_default()
                )
            }),
            features: row_major(&rec.features),
            noise: rec.noise.as_ref().map(row_major).unwrap_or_default(),
            trace,
        })
    }
}
