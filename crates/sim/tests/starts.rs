//! Start states as vectors: a start drawn from a seed, given back to `reset_to` in a fresh
//! environment, reproduces the seeded reset bit for bit (state, observation, and the episode
//! that follows), on every task; bad start vectors are refused by name.

use std::path::Path;

use sim::reach::ReachOptions;
use sim::{Env, SimError, Task, TaskKind};

fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// Observation bits after the reset and after each of `steps` steps of a fixed action pattern.
fn trajectory(env: &mut sim::TaskEnv, steps: usize) -> Vec<Vec<u64>> {
    let act = env.spec().act_dim;
    let mut out = vec![
        bits(env.observation()),
        bits(env.data().qpos()),
        bits(env.data().qvel()),
    ];
    for t in 0..steps {
        let a: Vec<f64> = (0..act).map(|k| ((t + 3 * k) as f64 * 0.7).sin()).collect();
        env.step(&a).unwrap();
        out.push(bits(env.observation()));
    }
    out
}

fn tasks() -> Vec<(&'static str, Task)> {
    let arm = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/arms/gripper_arm.xml");
    let options = ReachOptions {
        user: true,
        ..ReachOptions::raw("grip_site")
    };
    vec![
        ("reacher", Task::builtin(TaskKind::Reacher).unwrap()),
        ("pendulum", Task::builtin(TaskKind::Pendulum).unwrap()),
        ("arm7", Task::builtin(TaskKind::Arm7).unwrap()),
        (
            "gripper arm",
            Task::with_reach_options(TaskKind::Reach, Some(&arm), &options, false).unwrap(),
        ),
    ]
}

#[test]
fn a_chosen_start_reproduces_a_sampled_one_bit_for_bit() {
    for (name, task) in tasks() {
        let mut seeded = task.make_env().unwrap();
        let mut drawer = task.make_env().unwrap();
        let mut chosen = task.make_env().unwrap();
        let mut distinct = std::collections::BTreeSet::new();
        for seed in [0u64, 1, 7, 12345] {
            seeded.reset(seed).unwrap();
            let want = trajectory(&mut seeded, 12);
            let start = drawer.draw_start(seed).unwrap();
            assert_eq!(start.len(), chosen.start_dim(), "{name}");
            // the start of another episode in between must not leak into the chosen one
            chosen.reset(seed + 1000).unwrap();
            chosen.reset_to(&start).unwrap();
            assert_eq!(trajectory(&mut chosen, 12), want, "{name}, seed {seed}");
            // drawing is a pure function of the seed
            assert_eq!(
                bits(&drawer.draw_start(seed).unwrap()),
                bits(&start),
                "{name}"
            );
            distinct.insert(bits(&start));
        }
        assert_eq!(
            distinct.len(),
            4,
            "{name}: different seeds, different starts"
        );
    }
}

#[test]
fn the_pendulum_declares_its_start_box_and_the_others_none() {
    for (name, task) in tasks() {
        let mut env = task.make_env().unwrap();
        match env.start_box() {
            Some((lo, hi)) => {
                assert_eq!(name, "pendulum");
                assert_eq!(lo.len(), env.start_dim());
                for seed in 0..50 {
                    let s = env.draw_start(seed).unwrap();
                    for j in 0..s.len() {
                        assert!(
                            lo[j] <= s[j] && s[j] <= hi[j],
                            "{j}: {} in [{}, {}]",
                            s[j],
                            lo[j],
                            hi[j]
                        );
                    }
                }
            }
            None => assert_ne!(name, "pendulum"),
        }
    }
}

#[test]
fn bad_start_vectors_are_refused_by_name() {
    let task = Task::builtin(TaskKind::Reacher).unwrap();
    let mut env = task.make_env().unwrap();
    let mut start = env.draw_start(3).unwrap();
    let err = env.reset_to(&start[1..]).unwrap_err();
    assert!(
        matches!(
            err,
            SimError::Dimension {
                what: "start state",
                ..
            }
        ),
        "{err}"
    );
    start[2] = f64::NAN;
    let err = env.reset_to(&start).unwrap_err().to_string();
    assert!(
        err.contains("start state") && err.contains("component 2"),
        "{err}"
    );
}
