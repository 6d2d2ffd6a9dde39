//! Rollout batches: determinism across thread counts, noise bookkeeping, evaluation.

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use sim::bench::reference_controller;
use sim::{row_major, EpisodeRecord, Runner, Task, TaskKind, Threads};

fn bits(m: &DMatrix<f64>) -> Vec<u64> {
    m.iter().map(|x| x.to_bits()).collect()
}

fn assert_identical(a: &[EpisodeRecord], b: &[EpisodeRecord]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!(
            (x.episode, x.reset_seed, x.length),
            (y.episode, y.reset_seed, y.length)
        );
        assert_eq!(bits(&x.observations), bits(&y.observations));
        assert_eq!(bits(&x.features), bits(&y.features));
        assert_eq!(bits(&x.actions), bits(&y.actions));
        assert_eq!(bits(&x.applied_actions), bits(&y.applied_actions));
        assert_eq!(x.noise.as_ref().map(bits), y.noise.as_ref().map(bits));
        let r: Vec<u64> = x.rewards.iter().map(|v| v.to_bits()).collect();
        let s: Vec<u64> = y.rewards.iter().map(|v| v.to_bits()).collect();
        assert_eq!(r, s);
        assert_eq!(x.episode_return.to_bits(), y.episode_return.to_bits());
        assert_eq!((x.terminated, x.truncated), (y.terminated, y.truncated));
        assert_eq!(x.diverged, y.diverged);
        assert_eq!(x.poses, y.poses);
    }
}

fn random_params(n: usize, dim: usize, scale: f64, seed: u64) -> Vec<DVector<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            DVector::from_fn(dim, |_, _| {
                let z: f64 = StandardNormal.sample(&mut rng);
                scale * z
            })
        })
        .collect()
}

#[test]
fn parameter_episodes_are_bit_identical_with_1_and_2_threads() {
    for kind in [TaskKind::Reacher, TaskKind::Pendulum] {
        let t = Task::builtin(kind).unwrap();
        let base = Runner::new(&t, t.default_feature_map());
        let mean = row_major(&reference_controller(kind));
        let params: Vec<_> = random_params(12, mean.len(), 0.3, 7)
            .into_iter()
            .map(|d| &mean + d)
            .collect();
        let one = base
            .clone()
            .threads(Threads::Count(1))
            .record_poses(true)
            .parameter_episodes(&params, 42, 100)
            .unwrap();
        let pool = sim::thread_pool(2).unwrap();
        let two = base
            .clone()
            .threads(Threads::Pool(&pool))
            .record_poses(true)
            .parameter_episodes(&params, 42, 100)
            .unwrap();
        let two_b = base
            .clone()
            .threads(Threads::Count(2))
            .record_poses(true)
            .parameter_episodes(&params, 42, 100)
            .unwrap();
        assert_identical(&one, &two);
        assert_identical(&one, &two_b);
        for (k, r) in one.iter().enumerate() {
            assert_eq!(r.episode, 100 + k as u64);
            assert_eq!(r.params.as_ref().unwrap(), &params[k]);
            assert!(r.noise.is_none());
        }
        // Episode k is the same when run alone (its stream depends only on (seed, k)).
        let alone = base
            .clone()
            .record_poses(true)
            .parameter_episodes(&params[5..6], 42, 105)
            .unwrap();
        assert_identical(&one[5..6], &alone);
        // Different episodes start differently.
        assert_ne!(one[0].reset_seed, one[1].reset_seed);
    }
}

#[test]
fn gaussian_episodes_record_their_noise_and_replay_exactly_from_it() {
    let t = Task::builtin(TaskKind::Reacher).unwrap();
    let w = reference_controller(TaskKind::Reacher);
    let std = DVector::from_vec(vec![0.2, 0.05]);
    let runner = Runner::new(&t, t.default_feature_map());
    let one = runner.clone().gaussian_episodes(&w, &std, 6, 9, 0).unwrap();
    let two = runner
        .clone()
        .threads(Threads::Count(2))
        .gaussian_episodes(&w, &std, 6, 9, 0)
        .unwrap();
    assert_identical(&one, &two);
    for r in &one {
        let eps = r.noise.as_ref().unwrap();
        assert_eq!(eps.nrows(), r.length);
        for k in 0..r.length {
            let phi = r.features.row(k).transpose();
            let mean = &w * phi;
            for j in 0..2 {
                let a = mean[j] + std[j] * eps[(k, j)];
                assert!((r.actions[(k, j)] - a).abs() < 1e-12);
            }
        }
    }
    // Noise looks standard normal: mean ~ 0, variance ~ 1 over 600 draws (5 sigma bounds).
    let all: Vec<f64> = one
        .iter()
        .flat_map(|r| {
            r.noise
                .as_ref()
                .unwrap()
                .iter()
                .copied()
                .collect::<Vec<_>>()
        })
        .collect();
    let n = all.len() as f64;
    let m = all.iter().sum::<f64>() / n;
    let v = all.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    assert!(
        m.abs() < 5.0 / n.sqrt() && (v - 1.0).abs() < 5.0 * (2.0 / n).sqrt(),
        "mean {m} var {v}"
    );
    // Supplying the recorded noise reproduces the episodes bit for bit.
    let given: Vec<DMatrix<f64>> = one.iter().map(|r| r.noise.clone().unwrap()).collect();
    let replay = runner
        .gaussian_episodes_with_noise(&w, &std, &given, 9, 0)
        .unwrap();
    assert_identical(&one, &replay);
    // Too little noise is refused with the sizes.
    let short = vec![DMatrix::zeros(10, 2)];
    let e = runner
        .gaussian_episodes_with_noise(&w, &std, &short, 9, 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("10x2") && e.contains("50x2"), "{e}");
}

#[test]
fn evaluation_uses_the_fixed_starts_and_no_noise() {
    let t = Task::builtin(TaskKind::Pendulum).unwrap();
    let w = reference_controller(TaskKind::Pendulum);
    let runner = Runner::new(&t, t.default_feature_map());
    let seeds = [5u64, 6, 7];
    let a = runner.evaluate(&w, &seeds).unwrap();
    let b = runner
        .clone()
        .threads(Threads::Count(2))
        .evaluate(&w, &seeds)
        .unwrap();
    assert_identical(&a, &b);
    for (k, r) in a.iter().enumerate() {
        assert_eq!(r.reset_seed, seeds[k]);
        assert!(r.noise.is_none());
        // Deterministic controller: the actions are exactly W φ.
        for s in 0..r.length {
            let phi = r.features.row(s).transpose();
            assert_eq!((&w * phi)[0].to_bits(), r.actions[(s, 0)].to_bits());
        }
    }
    // The same start seed through a plain env gives the same first observation.
    let mut env = t.make_env().unwrap();
    sim::Env::reset(&mut env, 6).unwrap();
    assert_eq!(
        sim::Env::observation(&env),
        a[1].observations
            .row(0)
            .iter()
            .copied()
            .collect::<Vec<_>>()
            .as_slice()
    );
}

#[test]
fn wrong_parameter_lengths_and_zero_threads_are_refused() {
    let t = Task::builtin(TaskKind::Reacher).unwrap();
    let runner = Runner::new(&t, t.default_feature_map());
    assert_eq!(runner.n_weights(), 10);
    let e = runner
        .parameter_episodes(&[DVector::zeros(9)], 0, 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("length 9, expected 10"), "{e}");
    let e = runner
        .clone()
        .threads(Threads::Count(0))
        .parameter_episodes(&[DVector::zeros(10)], 0, 0)
        .unwrap_err();
    assert!(e.to_string().contains("threads"), "{e}");
    // A feature map of another task is refused, not a panic.
    let p = Task::builtin(TaskKind::Pendulum).unwrap();
    let wrong = Runner::new(&p, t.default_feature_map());
    let e = wrong
        .parameter_episodes(&[DVector::zeros(5)], 0, 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("observation length"), "{e}");
    let w = DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    assert_eq!(
        sim::from_row_major(row_major(&w).as_slice(), 2, 3).unwrap(),
        w
    );
}

/// A controller class runs its own law: the linear class (and a gain schedule whose time blocks
/// are zero) reproduce the linear controller bit for bit, a tanh servo stays inside the bound,
/// and a wrong weight count is an error naming it.
#[test]
fn controller_classes_run_their_law() {
    use policy::ControllerClass;
    use sim::{Controller, EpisodeJob, Start};
    let task = Task::builtin(TaskKind::Reacher).unwrap();
    let runner = Runner::new(&task, task.default_feature_map());
    let w = DVector::from_vec(
        row_major(&reference_controller(TaskKind::Reacher))
            .as_slice()
            .to_vec(),
    );
    let job = |controller| EpisodeJob {
        start: Start::Fixed {
            reset_seed: 3,
            episode: 0,
        },
        controller,
    };
    let linear = runner
        .run(&[job(Controller::Linear { w: w.clone() })])
        .unwrap();
    let class = runner
        .run(&[job(Controller::Class {
            class: ControllerClass::Linear,
            w: w.clone(),
        })])
        .unwrap();
    assert_identical(&linear, &class);
    let sched = ControllerClass::GainSchedule { basis: 2 };
    let mut ws = vec![0.0; sched.n_weights(2, w.len() / 2)];
    ws[..w.len()].copy_from_slice(w.as_slice());
    let scheduled = runner
        .run(&[job(Controller::Class {
            class: sched,
            w: DVector::from_vec(ws),
        })])
        .unwrap();
    assert_eq!(bits(&scheduled[0].features), bits(&linear[0].features));
    assert_eq!(scheduled[0].episode_return, linear[0].episode_return);
    let big = DVector::from_fn(w.len(), |i, _| 50.0 * w[i]);
    let tanh = runner
        .run(&[job(Controller::Class {
            class: ControllerClass::TanhServo,
            w: big,
        })])
        .unwrap();
    assert!(tanh[0].actions.iter().all(|a| a.abs() <= 1.0));
    let err = runner
        .run(&[job(Controller::Class {
            class: ControllerClass::Mlp { hidden: 4 },
            w: w.clone(),
        })])
        .unwrap_err()
        .to_string();
    assert!(err.contains("class"), "{err}");
}
