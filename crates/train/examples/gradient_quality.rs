//! Gradient quality at the initial policy (the seed paper's "policy evaluation step" on an MDP):
//! the mean cosine between each estimator's natural gradient from one batch of M rollouts and a
//! reference from 20 000 Monte-Carlo rollouts, in the Fisher metric (G^{-1/2} g).
//!
//! `cargo run --release -p train --example gradient_quality -- pendulum 5`
//!
//! With a checkpoint as a third argument it measures at that run's policy instead, with one
//! start state per batch (`--shared-starts`), and splits the error of a batch's direction in
//! two: the reference is the task's gradient, the mean of 200 start states' own gradient
//! directions (400 rollouts each); a batch is compared both with it and with the gradient of
//! the start it ran from. The second shows how well the design fits the start's return; the
//! first adds which start the batch drew, which no design of ε changes. Each method runs
//! with and without mirrored pairs (`--paired-starts`).
//!
//! `cargo run --release -p train --example gradient_quality -- reacher 5 run/checkpoint.json`

use policy::PolicyState;
use rayon::prelude::*;
use train::estimator::{Outcome, PlanCtx};
use train::seeds::{stream_seed, Purpose};
use train::sim_task::SimTask;
use train::task::{EpisodeSpec, Task};
use train::{Method, TrainConfig};

/// G^{-1/2} g for G = diag(1/s², 2).
fn whitened(g: &[f64], s: &[f64]) -> Vec<f64> {
    let n = s.len();
    (0..2 * n)
        .map(|i| {
            if i < n {
                g[i] * s[i]
            } else {
                g[i] / 2f64.sqrt()
            }
        })
        .collect()
}

fn cosine(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    d / (na * nb).max(1e-300)
}

/// One batch's gradient estimate (on standardised returns), every episode from its own start.
fn estimate(task: &SimTask, c: &TrainConfig, p: &PolicyState, seed: u64, m: usize) -> Vec<f64> {
    batch_estimate(task, c, p, seed, m, None)
}

/// One batch's gradient estimate; with `start`, every episode runs from that start seed.
fn batch_estimate(
    task: &SimTask,
    c: &TrainConfig,
    p: &PolicyState,
    seed: u64,
    m: usize,
    start: Option<u64>,
) -> Vec<f64> {
    let mut e = c.method.build();
    let ctx = PlanCtx {
        policy: p,
        iteration: 0,
        count: m,
        first_episode: 0,
        seed,
        horizon: task.horizon(),
        start_seeds: &[],
        start_block: 0,
        shared_starts: false,
        task: None,
    };
    let plan = e.plan(&ctx).expect("plan");
    let outs: Vec<Outcome> = plan
        .iter()
        .enumerate()
        .map(|(i, q)| {
            let ep = task
                .run(&EpisodeSpec {
                    start_seed: start
                        .unwrap_or_else(|| stream_seed(seed, Purpose::Start, i as u64)),
                    weights: q.weights.clone(),
                    class: p.class,
                    noise: None,
                    record: false,
                })
                .expect("episode");
            Outcome {
                ret: ep.ret,
                length: ep.length,
                ..Outcome::default()
            }
        })
        .collect();
    e.estimate(&ctx, &plan, &outs).expect("estimate").gradient
}

fn mean_vec(v: &[Vec<f64>]) -> Vec<f64> {
    let mut g = vec![0.0; v[0].len()];
    for r in v {
        for (gi, ri) in g.iter_mut().zip(r) {
            *gi += ri / v.len() as f64;
        }
    }
    g
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The split of a batch's error at a checkpoint's policy, one start per batch.
fn at_checkpoint(env: &str, m: usize, path: &str, task: &SimTask) {
    let text = std::fs::read_to_string(path).expect("checkpoint readable");
    let ckpt: train::Checkpoint = serde_json::from_str(&text).expect("a checkpoint");
    let p = ckpt.state.policy;
    let s = p.std();
    let mc = TrainConfig::defaults(env, Method::Mc).expect("known env");
    // each start's own gradient, from two halves of 200 rollouts on it; start seeds far from
    // any run's
    let starts: Vec<u64> = (0..200u64).map(|k| 5_000_000 + k).collect();
    let halves_of_start: Vec<(Vec<f64>, Vec<f64>)> = starts
        .par_iter()
        .enumerate()
        .map(|(k, &st)| {
            let half =
                |seed: u64| whitened(&batch_estimate(task, &mc, &p, seed, 200, Some(st)), &s);
            (half(7000 + k as u64), half(8000 + k as u64))
        })
        .collect();
    let per_start: Vec<Vec<f64>> = halves_of_start
        .iter()
        .map(|(a, b)| mean_vec(&[a.clone(), b.clone()]))
        .collect();
    let start_halves: Vec<f64> = halves_of_start.iter().map(|(a, b)| cosine(a, b)).collect();
    // each start's direction, at unit length, so that a start with a steep return does not
    // outweigh the others; the task's direction is their mean, from two halves to show how
    // sure it is
    let unit: Vec<Vec<f64>> = per_start
        .iter()
        .map(|g| {
            let n = g.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
            g.iter().map(|x| x / n).collect()
        })
        .collect();
    let reference = mean_vec(&unit);
    let halves = cosine(&mean_vec(&unit[..100]), &mean_vec(&unit[100..]));
    let start_vs_task: Vec<f64> = unit.iter().map(|g| cosine(g, &reference)).collect();
    println!(
        "{env} at {path}: mean std {:.4}, M = {m}, 200 start states",
        mean(&s)
    );
    println!("two halves of the reference: cosine {halves:.3}");
    println!(
        "two halves (200 rollouts each) of one start's gradient: mean cosine {:.3}",
        mean(&start_halves)
    );
    println!(
        "one start's own gradient against the task's: mean cosine {:.3}",
        mean(&start_vs_task)
    );
    let variant = |method: Method, paired: bool| {
        let mut c = TrainConfig::defaults(env, method).expect("known env");
        c.set_if_applies("random_radii", true);
        if paired {
            c.set("paired_starts", true).expect("a batch method");
        }
        let label = if paired {
            format!("{method} paired")
        } else {
            method.to_string()
        };
        (label, c)
    };
    let variants = [Method::Mc, Method::Bpg, Method::OffBpg]
        .into_iter()
        .flat_map(|m| [variant(m, false), variant(m, true)]);
    for (label, c) in variants {
        let (to_task, to_start): (Vec<f64>, Vec<f64>) = (0..200usize)
            .into_par_iter()
            .map(|k| {
                let g = whitened(
                    &batch_estimate(task, &c, &p, 9000 + k as u64, m, Some(starts[k])),
                    &s,
                );
                (cosine(&g, &reference), cosine(&g, &per_start[k]))
            })
            .unzip();
        println!(
            "{label:15} batch against the task's gradient {:.3}, against its start's {:.3}",
            mean(&to_task),
            mean(&to_start)
        );
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let env = args.get(1).cloned().unwrap_or_else(|| "pendulum".into());
    let m: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let base = TrainConfig::defaults(&env, Method::Mc).expect("known env");
    let task = SimTask::load(
        &env,
        None,
        &base.task.features,
        base.task.reward_timing,
        &base.task.tip_site,
    )
    .expect("task loads");
    if let Some(path) = args.get(3) {
        at_checkpoint(&env, m, path, &task);
        return;
    }
    let p = PolicyState::parameter(
        task.action_dim(),
        task.feature_dim(),
        base.method.update().expect("a gradient method").init_std,
    );
    let s = p.std();
    // reference: 40 batches of 500 Monte-Carlo rollouts, averaged
    let refs: Vec<Vec<f64>> = (0..40u64)
        .into_par_iter()
        .map(|k| estimate(&task, &base, &p, 1000 + k, 500))
        .collect();
    let reference = whitened(&mean_vec(&refs), &s);
    println!(
        "{env}, M = {m}, 200 batches per method, s = {}",
        base.method.update().expect("a gradient method").init_std
    );
    for method in [Method::Mc, Method::Bpg, Method::OffBpg] {
        let c = TrainConfig::defaults(&env, method).expect("known env");
        let cs: Vec<f64> = (0..200u64)
            .into_par_iter()
            .map(|k| cosine(&whitened(&estimate(&task, &c, &p, k, m), &s), &reference))
            .collect();
        println!(
            "{method:8} mean cosine {:.3}, median {:.3}",
            cs.iter().sum::<f64>() / cs.len() as f64,
            train::stats::median(&cs).unwrap_or(f64::NAN)
        );
    }
}
