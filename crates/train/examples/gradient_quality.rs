//! Gradient quality at the initial policy (the seed paper's "policy evaluation step" on an MDP):
//! the mean cosine between each estimator's natural gradient from one batch of M rollouts and a
//! reference from 20 000 Monte-Carlo rollouts, in the Fisher metric (G^{-1/2} g).
//!
//! `cargo run --release -p train --example gradient_quality -- pendulum 5`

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

/// One batch's gradient estimate (on standardised returns).
fn estimate(task: &SimTask, c: &TrainConfig, p: &PolicyState, seed: u64, m: usize) -> Vec<f64> {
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
                    start_seed: stream_seed(seed, Purpose::Start, i as u64),
                    weights: q.weights.clone(),
                    class: Default::default(),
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
    let mut g = vec![0.0; refs[0].len()];
    for r in &refs {
        for (gi, ri) in g.iter_mut().zip(r) {
            *gi += ri / refs.len() as f64;
        }
    }
    let reference = whitened(&g, &s);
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
