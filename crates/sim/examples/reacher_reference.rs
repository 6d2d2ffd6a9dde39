//! Mean return of linear joint-servo controllers on the reacher, for both reward timings, and
//! a grid search of the diagonal servo gains (how the reference controller is derived).
//!
//! ```text
//! cargo run --release -p sim --example reacher_reference            # reference gains
//! cargo run --release -p sim --example reacher_reference -- --grid  # grid search too
//! ```
//!
//! Evaluation starts are seeds 0..1000 (the reference figures); the grid is scored on seeds
//! 5000..5200 and its winner then evaluated on 0..1000.

use nalgebra::DMatrix;
use sim::bench::reference_controller;
use sim::{RewardTiming, Runner, Task, TaskKind, Threads};

fn mean_se(task: &Task, w: &DMatrix<f64>, seeds: &[u64]) -> (f64, f64) {
    let recs = Runner::new(task, task.default_feature_map())
        .threads(Threads::Count(2))
        .evaluate(w, seeds)
        .expect("rollouts");
    let n = recs.len() as f64;
    let m = recs.iter().map(|r| r.episode_return).sum::<f64>() / n;
    let v = recs
        .iter()
        .map(|r| (r.episode_return - m).powi(2))
        .sum::<f64>()
        / (n - 1.0);
    (m, (v / n).sqrt())
}

fn servo(kp: [f64; 2], kd: [f64; 2]) -> DMatrix<f64> {
    DMatrix::from_row_slice(
        2,
        5,
        &[kp[0], 0.0, kd[0], 0.0, 0.0, 0.0, kp[1], 0.0, kd[1], 0.0],
    )
}

fn main() {
    let grid = std::env::args().any(|a| a == "--grid");
    let eval: Vec<u64> = (0..1000).collect();
    for timing in [RewardTiming::Pre, RewardTiming::Post] {
        let task = Task::builtin(TaskKind::Reacher)
            .expect("built-in reacher")
            .with_reward_timing(timing);
        let (m, se) = mean_se(&task, &reference_controller(TaskKind::Reacher), &eval);
        println!("reference servo, reward {timing}: mean return {m:.3} ± {se:.3} (seeds 0..1000)");
        let (z, zse) = mean_se(&task, &DMatrix::zeros(2, 5), &eval);
        println!("zero controller, reward {timing}: mean return {z:.3} ± {zse:.3} (seeds 0..1000)");
        if !grid {
            continue;
        }
        let tune: Vec<u64> = (5000..5200).collect();
        let kps = [0.15, 0.2, 0.25, 0.3, 0.4, 0.5];
        let kds = [-0.2, -0.3, -0.4, -0.5, -0.6, -0.8];
        let mut best = (f64::NEG_INFINITY, servo([0.0; 2], [0.0; 2]));
        for &kp0 in &kps {
            for &kp1 in &kps {
                for &kd0 in &kds {
                    for &kd1 in &kds {
                        let w = servo([kp0, kp1], [kd0, kd1]);
                        let (m, _) = mean_se(&task, &w, &tune);
                        if m > best.0 {
                            best = (m, w);
                        }
                    }
                }
            }
        }
        let w = &best.1;
        let (m, se) = mean_se(&task, w, &eval);
        println!(
            "  grid best (kp {:.2} {:.2}, kd {:.2} {:.2}): {:.3} on the tuning seeds, {m:.3} ± {se:.3} on 0..1000",
            w[(0, 0)],
            w[(1, 1)],
            w[(0, 2)],
            w[(1, 3)],
            best.0
        );
    }
}
