//! Timing helpers for `offbpg bench`: the same model and the same actions through a raw
//! `mj_step` loop and through the environment, and rollout throughput. Measurements only:
//! nothing here is asserted on in tests.

use std::time::Instant;

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::Env;
use crate::error::Result;
use crate::mj::Data;
use crate::rollout::{Runner, Threads};
use crate::tasks::{Task, TaskKind};

/// Physics steps done and the seconds they took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    pub physics_steps: u64,
    pub seconds: f64,
}

impl Timing {
    /// Physics steps per second.
    pub fn steps_per_s(&self) -> f64 {
        self.physics_steps as f64 / self.seconds
    }
}

/// `episodes × horizon` actions (row-major, `act_dim` per step) drawn uniformly inside the
/// action bounds from `seed`.
pub fn random_actions(task: &Task, episodes: usize, seed: u64) -> Vec<f64> {
    let spec = task.spec();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..episodes * spec.horizon)
        .flat_map(|_| 0..spec.act_dim)
        .map(|j| {
            let (lo, hi) = (spec.action_low[j], spec.action_high[j]);
            let (lo, hi) = if lo.is_finite() && hi.is_finite() {
                (lo, hi)
            } else {
                (-1.0, 1.0)
            };
            rng.random_range(lo..=hi)
        })
        .collect()
}

/// The raw loop: per environment step, write the (already in-range) control and call `mj_step`
/// `frame_skip` times; `mj_resetData` every `horizon` environment steps. No observation, reward,
/// warning check or clipping: MuJoCo alone.
pub fn time_raw(task: &Task, actions: &[f64]) -> Result<Timing> {
    let spec = task.spec();
    let (nu, horizon, skip) = (spec.act_dim, spec.horizon, spec.frame_skip);
    let mut data = Data::new(task.model())?;
    data.reset()?;
    // SAFETY (raw_ptrs' contract): the pointers are used only inside the loop below, while
    // `data` is not touched, and the model is only read. The engine calls are unguarded on
    // purpose (this loop measures MuJoCo alone): on this model they cannot raise mju_error (the
    // same calls run guarded in the environment), and if they did the process would abort
    // rather than continue.
    let (m, d) = unsafe { data.raw_ptrs() };
    let steps = actions.len() / nu;
    let start = Instant::now();
    // SAFETY: `m` and `d` are the live model and data owned by `task` and `data`, which outlive
    // the loop; `d->ctrl` has `nu` entries.
    unsafe {
        for t in 0..steps {
            if t % horizon == 0 {
                mujoco_sys::mj_resetData(m, d);
            }
            std::ptr::copy_nonoverlapping(actions[t * nu..].as_ptr(), (*d).ctrl, nu);
            for _ in 0..skip {
                mujoco_sys::mj_step(m, d);
            }
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(data.qpos());
    Ok(Timing {
        physics_steps: (steps * skip) as u64,
        seconds,
    })
}

/// The environment loop on the same actions: `reset` (seeded) every `horizon` steps, `step`
/// otherwise (stepping on after a pendulum has fallen, so both loops do the same physics work).
pub fn time_env(task: &Task, actions: &[f64]) -> Result<Timing> {
    let spec = task.spec();
    let (nu, horizon, skip) = (spec.act_dim, spec.horizon, spec.frame_skip);
    let mut env = task.make_env()?;
    let steps = actions.len() / nu;
    let mut acc = 0.0;
    let start = Instant::now();
    for t in 0..steps {
        if t % horizon == 0 {
            env.reset(t as u64)?;
        }
        let out = env.step(&actions[t * nu..(t + 1) * nu])?;
        acc += out.reward;
    }
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(acc);
    Ok(Timing {
        physics_steps: (steps * skip) as u64,
        seconds,
    })
}

/// A hand-tuned linear controller for the task's default feature map. Reacher (joint servo,
/// gains from a grid search): `a0 = 0.25 Δq0 − 0.5 q̇0/10`, `a1 = 0.2 Δq1 − 0.4 q̇1/10`, mean
/// return −4.20 over start seeds 0..1000 (−4.14 over 1000..1200). Pendulum (raw + bias):
/// `a = 0.1 x + 3 θ + 0.1 ẋ + 0.3 θ̇`, balances for the full 1000 steps. A sanity baseline for
/// training and the controller the benchmarks run.
pub fn reference_controller(kind: TaskKind) -> DMatrix<f64> {
    match kind {
        TaskKind::Reacher => {
            DMatrix::from_row_slice(2, 5, &[0.25, 0.0, -0.5, 0.0, 0.0, 0.0, 0.2, 0.0, -0.4, 0.0])
        }
        TaskKind::Pendulum => DMatrix::from_row_slice(1, 5, &[0.1, 3.0, 0.1, 0.3, 0.0]),
        TaskKind::Arm7 => reach_servo(&ARM7_KP, &ARM7_KD),
        // No fixed size: see `reference_for`.
        TaskKind::Reach => DMatrix::zeros(0, 1),
    }
}

/// Hand-tuned arm7 servo gains per joint on the joint-servo features (shoulder pan, shoulder
/// lift, upper-arm roll, elbow flex, forearm roll, wrist flex, wrist roll): a pattern set by
/// hand (large joints get large gains), then the best of a 5 × 5 search over one scale for all
/// kp and one for all kd, scored on start seeds 5000..5200
/// (`cargo run --release -p sim --example arm7_reference -- --grid`). Mean return −16.19 ± 0.26
/// over start seeds 0..1000, against −89.2 for doing nothing.
pub const ARM7_KP: [f64; 7] = [4.0, 4.0, 2.0, 2.0, 1.0, 1.0, 0.5];
/// Damping gains of the arm7 servo, on q̇/10.
pub const ARM7_KD: [f64; 7] = [-8.0, -8.0, -3.0, -3.0, -1.0, -1.0, -0.4];

/// The diagonal joint servo `a_k = kp_k (q*_k − q_k) + kd_k q̇_k/10` on the reach features
/// (n × (2n + 1)).
pub fn reach_servo(kp: &[f64], kd: &[f64]) -> DMatrix<f64> {
    let n = kp.len();
    let mut w = DMatrix::zeros(n, 2 * n + 1);
    for k in 0..n {
        w[(k, k)] = kp[k];
        w[(k, n + k)] = kd[k];
    }
    w
}

/// The reference controller of `task`: [`reference_controller`] for the tasks with a fixed
/// size; for `reach` the arm7 gains pattern reduced to one gain pair for every joint.
pub fn reference_for(task: &Task) -> DMatrix<f64> {
    match (task.kind(), task.reach_layout()) {
        (TaskKind::Reach, Some(r)) => {
            let n = r.n();
            reach_servo(&vec![2.0; n], &vec![-1.5; n])
        }
        (kind, _) => reference_controller(kind),
    }
}

/// Full rollouts per second of the reference controller (deterministic, default features) over
/// `episodes` episodes, with `threads` threads in a pool built beforehand (not timed).
pub fn rollouts_per_s(task: &Task, episodes: usize, threads: usize, seed: u64) -> Result<f64> {
    let pool = crate::rollout::thread_pool(threads)?;
    let runner = Runner::new(task, task.default_feature_map()).threads(Threads::Pool(&pool));
    let w = crate::rollout::row_major(&reference_for(task));
    let params = vec![w; episodes];
    // Warm the pool's threads (first use spawns them).
    runner.parameter_episodes(&params[..threads.min(episodes)], seed, 0)?;
    let start = Instant::now();
    let recs = runner.parameter_episodes(&params, seed, 0)?;
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(recs.len());
    Ok(episodes as f64 / seconds)
}
