//! The reach task's reading of an arm and its reference scores:
//! `cargo run --release -p sim --example arm_reference -- ARM.xml [TIP_SITE] [--compat]`.
//!
//! Prints the arm's actuators and holds, the start, the rewrites of `--compat`, and the mean
//! returns of doing nothing and of the reference controller with the threshold between them.

use sim::reach::ReachOptions;
use sim::{Task, TaskKind};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let compat = args.iter().any(|a| a == "--compat");
    let rest: Vec<&String> = args.iter().filter(|a| *a != "--compat").collect();
    let path = rest
        .first()
        .ok_or("usage: arm_reference ARM.xml [TIP_SITE] [--compat]")?;
    let tip = rest.get(1).map(|s| s.as_str()).unwrap_or("fingertip");
    sim::init()?;
    let options = ReachOptions {
        user: true,
        ..ReachOptions::raw(tip)
    };
    let task = Task::with_reach_options(
        TaskKind::Reach,
        Some(std::path::Path::new(path.as_str())),
        &options,
        compat,
    )?;
    for r in task.rewrites() {
        println!("rewrite: {r}");
    }
    if let Some(l) = task.reach_layout() {
        for line in l.describe() {
            println!("{line}");
        }
    }
    let t = std::time::Instant::now();
    if let Some(s) = task.reference_scores()? {
        println!(
            "doing nothing {:.3}, reference {:.3}, threshold {:.3} over {} starts; targets: {} of {} draws rejected ({:.1} s)",
            s.zero_return,
            s.reference_return,
            s.threshold,
            s.starts,
            s.rejected_draws,
            s.target_draws,
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
