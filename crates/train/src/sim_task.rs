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

    /// Load the task of `settings`: its environment, model (with `--compat`'s rewrites),
    /// features, reward timing and, for the reach tasks, tip site, arm joints and keyframe.
    pub fn from_settings(settings: &crate::config::TaskSettings) -> Result<SimTask, TrainError> {
        let kind = sim::TaskKind::ALL
            .into_iter()
            .find(|k| k.name() == settings.env)
            .ok_or_else(|| TrainError::UnknownEnv {
                name: settings.env.clone(),
                known: crate::tasks::known(),
            })?;
        sim::init().map_err(sim_err)?;
        let arm_joints = match &settings.arm_joints {
            None => None,
            Some(list) => {
                let names: Vec<String> = list
                    .split(',')
                    .map(|s| s.trim().to_string())
                    .filter(|s| !s.is_empty())
                    .collect();
                if names.is_empty() {
                    return Err(TrainError::invalid(
                        "--arm-joints",
                        list,
                        "names no joint (give joint names, comma-separated)",
                    ));
                }
                Some(names)
            }
        };
        if matches!(kind, sim::TaskKind::Reacher | sim::TaskKind::Pendulum) {
            for (flag, given) in [
                ("--arm-joints", settings.arm_joints.is_some()),
                ("--keyframe", settings.keyframe.is_some()),
            ] {
                if given {
                    return Err(TrainError::invalid(
                        flag,
                        &settings.env,
                        "applies to the reach tasks (arm7, reach) only",
                    ));
                }
            }
        }
        let options = sim::reach::ReachOptions {
            tip_site: settings.tip_site.clone(),
            arm_joints,
            keyframe: settings.keyframe.clone(),
            user: kind == sim::TaskKind::Reach,
        };
        let task = sim::Task::with_reach_options(
            kind,
            settings.model.as_deref(),
            &options,
            settings.compat,
        )
        .map_err(sim_err)?
        .with_reward_timing(settings.reward_timing);
        let fkind: sim::FeatureKind = settings
            .features
            .parse()
            .map_err(|e: String| TrainError::invalid("--features", &settings.features, e))?;
        let features = task
            .feature_map(fkind)
            .map_err(|e| TrainError::invalid("--features", features_name(fkind), e))?;
        Ok(SimTask {
            task,
            features,
            envs: Mutex::new(Vec::new()),
            name: settings.env.clone(),
        })
    }

    /// User arms: the reference scores and the threshold they give (see `sim::arm`), computed
    /// once per process for each task setting.
    pub fn reference_scores(&self) -> Result<Option<sim::arm::ReferenceScores>, TrainError> {
        use std::collections::HashMap;
        use std::sync::OnceLock;
        static CACHE: OnceLock<Mutex<HashMap<String, sim::arm::ReferenceScores>>> = OnceLock::new();
        if self.task.reach_layout().is_none_or(|r| r.drive.is_empty()) {
            return Ok(None);
        }
        let key = format!(
            "{}|{:?}|{:?}",
            self.task.spec().model_origin,
            self.task
                .reach_layout()
                .map(|r| (&r.actuator_ids, r.tip_site)),
            self.task
                .reach_layout()
                .and_then(|r| r.keyframe.as_ref().map(|k| k.name.clone()))
        );
        let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
        if let Some(s) = cache.lock().ok().and_then(|c| c.get(&key).copied()) {
            return Ok(Some(s));
        }
        let s = self.task.reference_scores().map_err(sim_err)?;
        if let (Some(s), Ok(mut c)) = (s, cache.lock()) {
            c.insert(key, s);
        }
        Ok(s)
    }

    /// What the run says about the arm: the rewrites of `--compat`, the arm's actuators, the
    /// held ones, the start (reach tasks; empty otherwise).
    pub fn arm_report(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .task
            .rewrites()
            .iter()
            .map(|r| format!("compat: {r}"))
            .collect();
        if let Some(r) = self.task.reach_layout() {
            out.extend(r.describe());
        }
        out
    }

    /// The log's config-record entries about the arm: `arm_actuators`, `held_actuators`,
    /// `start_keyframe` and `compat_rewrites` (reach tasks; empty otherwise).
    pub fn log_metadata(&self) -> Vec<(String, String)> {
        let Some(r) = self.task.reach_layout() else {
            return Vec::new();
        };
        // arm7 on its own model: nothing to add (its log stays as it was).
        if r.drive.is_empty()
            && r.held.is_empty()
            && r.keyframe.is_none()
            && self.task.rewrites().is_empty()
        {
            return Vec::new();
        }
        let model = self.task.model();
        let names = |ids: &mut dyn Iterator<Item = usize>| {
            ids.map(|i| model.id2name(sim::mj::ObjType::Actuator, i))
                .collect::<Vec<_>>()
                .join(",")
        };
        let mut out = vec![
            (
                "arm_actuators".to_string(),
                names(&mut r.actuator_ids.iter().copied()),
            ),
            (
                "held_actuators".to_string(),
                r.held
                    .iter()
                    .map(|h| {
                        format!(
                            "{}={}",
                            model.id2name(sim::mj::ObjType::Actuator, h.id),
                            h.ctrl
                        )
                    })
                    .collect::<Vec<_>>()
                    .join(","),
            ),
            (
                "start_keyframe".to_string(),
                r.keyframe
                    .as_ref()
                    .map(|k| k.name.clone())
                    .unwrap_or_default(),
            ),
        ];
        let rewrites: Vec<String> = self.task.rewrites().iter().map(|r| r.to_string()).collect();
        out.push(("compat_rewrites".to_string(), rewrites.join("; ")));
        out
    }

    /// The geometry of the model, for the episode log: its primitives, and with `meshes` its
    /// mesh geoms and the compiled meshes they use.
    pub fn scene(&self, meshes: bool) -> Scene {
        let model = self.task.model();
        let bodies = model.body_names();
        let geoms = model
            .geoms()
            .into_iter()
            .filter(|g| match g.kind {
                sim::GeomKind::Hfield | sim::GeomKind::Other(_) => false,
                sim::GeomKind::Mesh => meshes && g.mesh.is_some(),
                _ => true,
            })
            .collect();
        let n = bodies.len();
        Scene {
            meshes: if meshes { model.meshes() } else { Vec::new() },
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

/// A user's arm (`reach`) without `--threshold` in `flags`: the threshold derived from its
/// reference controller (see `sim::arm`) is set in `config`. Other tasks keep theirs.
pub fn derive_threshold(
    config: &mut crate::config::TrainConfig,
    flags: &serde_json::Map<String, serde_json::Value>,
) -> Result<Option<sim::arm::ReferenceScores>, TrainError> {
    if config.task.env != "reach" || flags.contains_key("threshold") {
        return Ok(None);
    }
    let task = SimTask::from_settings(&config.task)?;
    let scores = task.reference_scores()?;
    if let Some(s) = &scores {
        // Three decimals, as the built-in tasks' thresholds are written.
        config.eval.threshold = (s.threshold * 1000.0).round() / 1000.0;
    }
    Ok(scores)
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

    fn start_state(&self, start_seed: u64) -> Result<Option<Vec<f64>>, TrainError> {
        use sim::Env;
        let mut env = self.env()?;
        let start = env.draw_start(start_seed).map_err(sim_err)?;
        if let Ok(mut v) = self.envs.lock() {
            v.push(env);
        }
        Ok(Some(start))
    }

    fn start_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        use sim::Env;
        let env = self.env().ok()?;
        let b = env.start_box();
        if let Ok(mut v) = self.envs.lock() {
            v.push(env);
        }
        b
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
