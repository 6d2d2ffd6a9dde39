//! The arm7 reference controller (a hand-tuned IK servo): its mean return over many starts,
//! a small gain search around it, and the return of doing nothing, from which the arm7
//! threshold is derived.
//!
//! ```text
//! cargo run --release -p sim --example arm7_reference            # reference gains
//! cargo run --release -p sim --example arm7_reference -- --grid  # gain search too
//! ```
//!
//! Evaluation starts are seeds 0..1000; the search is scored on seeds 5000..5200.

use nalgebra::DMatrix;
use sim::bench::{reach_servo, reference_controller, ARM7_KD, ARM7_KP};
use sim::{Runner, Task, TaskKind, Threads};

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

fn main() {
    let task = Task::builtin(TaskKind::Arm7).expect("built-in arm7");
    let eval: Vec<u64> = (0..1000).collect();
    let w = reference_controller(TaskKind::Arm7);
    let (m, se) = mean_se(&task, &w, &eval);
    println!("arm7 reference servo: mean return {m:.3} ± {se:.3} (seeds 0..1000)");
    let zero = DMatrix::zeros(w.nrows(), w.ncols());
    let (mz, sez) = mean_se(&task, &zero, &eval);
    println!("arm7 zero controller: mean return {mz:.3} ± {sez:.3} (seeds 0..1000)");
    if std::env::args().any(|a| a == "--grid") {
        let tune: Vec<u64> = (5000..5200).collect();
        let mut best = (f64::NEG_INFINITY, 0.0, 0.0);
        for sp in [0.25, 0.5, 1.0, 2.0, 4.0] {
            for sd in [0.25, 0.5, 1.0, 2.0, 4.0] {
                let kp: Vec<f64> = ARM7_KP.iter().map(|k| k * sp).collect();
                let kd: Vec<f64> = ARM7_KD.iter().map(|k| k * sd).collect();
                let (m, _) = mean_se(&task, &reach_servo(&kp, &kd), &tune);
                println!("  kp x{sp}, kd x{sd}: {m:.3}");
                if m > best.0 {
                    best = (m, sp, sd);
                }
            }
        }
        println!(
            "best scaling kp x{}, kd x{}: {:.3} on the tuning seeds",
            best.1, best.2, best.0
        );
    }
}
