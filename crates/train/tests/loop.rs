//! The training loop: same results for any thread count, and an interrupted-then-resumed run
//! ends bit-identical to an uninterrupted one (also when interrupted inside a batch).

use std::sync::atomic::AtomicBool;

use train::task::toy::{stop_after, Hooked, PointMass};
use train::task::Task;
use train::trainer::NoObserver;
use train::{Checkpoint, Exploration, Method, RunEnd, TrainConfig, TrainState, Trainer};

fn config(method: Method, exploration: Exploration, threads: usize) -> TrainConfig {
    let mut c = TrainConfig::defaults("pendulum", method).unwrap();
    // the pendulum's normaliser is a case of its own (start_cases), and bpg's passive design
    // (which --stop-error and action exploration exclude) has tests of its own
    c.set_if_applies("normalise_features", false);
    c.set_if_applies(
        "passive_design",
        train::estimator::design::PassiveDesign::Random,
    );
    c.set_if_applies("exploration", exploration);
    c.set_if_applies("threads", threads);
    c.set_if_applies("seed", 7);
    c.set_if_applies("budget", 60);
    c.set_if_applies("samples", 6);
    c.set_if_applies("ars_directions", 3);
    c.set_if_applies("ars_top", 2);
    c.set_if_applies("ars_step", 0.02);
    c.set_if_applies("ars_noise", 0.03);
    c.set_if_applies("trust_region", 2.0);
    c.set_if_applies("eval_episodes", 3);
    c.set_if_applies("keep_going", true);
    c.set_if_applies("sampler_starts", 3);
    c.set_if_applies("sampler_steps", 20);
    c.set_if_applies("kl", 0.1);
    c
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Everything that defines a run's result, as bits (wall time excluded).
fn fingerprint(s: &TrainState) -> (Vec<u64>, Vec<u64>, Vec<u64>, usize, u64, usize, usize) {
    let curve: Vec<f64> = s
        .curve
        .iter()
        .flat_map(|p| {
            [
                p.rollouts as f64,
                p.eval_return,
                p.bq_variance.unwrap_or(-1.0),
            ]
        })
        .collect();
    (
        bits(&s.policy.mean),
        bits(&s.policy.log_std),
        bits(&curve),
        s.rollouts,
        s.env_steps,
        s.iteration,
        s.eval_episodes,
    )
}

fn run_full(c: TrainConfig, task: &dyn Task) -> TrainState {
    let mut t = Trainer::new(c, task).unwrap();
    assert_eq!(
        t.run(&mut NoObserver, &AtomicBool::new(false)).unwrap(),
        RunEnd::Finished
    );
    t.state().clone()
}

const CASES: [(Method, Exploration); 6] = [
    (Method::OffBpg, Exploration::Parameter),
    (Method::Bpg, Exploration::Parameter),
    (Method::Mc, Exploration::Parameter),
    (Method::Ars, Exploration::Parameter),
    (Method::OffBpg, Exploration::Action),
    (Method::Mc, Exploration::Action),
];

/// The start designs on top of [`CASES`]: the start-state quadrature (bpg, and off-bpg choosing
/// among 4 candidate starts per pick), a stratified passive batch and herded batch starts; and
/// normalised features (off-bpg, mc); and the momentum step (off-bpg, bpg).
fn start_cases(threads: usize) -> Vec<(String, TrainConfig)> {
    let start_model = |m: Method| {
        let mut c = config(m, Exploration::Parameter, threads);
        c.set("bq_model", 2).unwrap();
        c.set("start_kernel", 0.5).unwrap();
        c
    };
    let mut pool = start_model(Method::OffBpg);
    pool.set("start_pool", 4).unwrap();
    let mut stratified = config(Method::Bpg, Exploration::Parameter, threads);
    stratified.set("stratified_starts", true).unwrap();
    let mut herded = config(Method::OffBpg, Exploration::Parameter, threads);
    herded.set("shared_starts", true).unwrap();
    herded.set("herd_starts", 4).unwrap();
    let normalised = |m: Method| {
        let mut c = config(m, Exploration::Parameter, threads);
        c.set("normalise_features", true).unwrap();
        c
    };
    let momentum = |m: Method| {
        let mut c = config(m, Exploration::Parameter, threads);
        c.set("momentum", 0.5).unwrap();
        c
    };
    vec![
        ("bpg --start-kernel".into(), start_model(Method::Bpg)),
        ("off-bpg --start-kernel".into(), start_model(Method::OffBpg)),
        ("off-bpg --start-pool 4".into(), pool),
        ("bpg --stratified-starts".into(), stratified),
        ("off-bpg --herd-starts 4".into(), herded),
        (
            "off-bpg --normalise-features".into(),
            normalised(Method::OffBpg),
        ),
        ("mc --normalise-features".into(), normalised(Method::Mc)),
        ("off-bpg --momentum 0.5".into(), momentum(Method::OffBpg)),
        ("bpg --momentum 0.5".into(), momentum(Method::Bpg)),
    ]
}

/// Every case of the loop tests, named.
fn all_cases(threads: usize) -> Vec<(String, TrainConfig)> {
    CASES
        .iter()
        .map(|&(m, e)| (format!("{m} {e}"), config(m, e, threads)))
        .chain(start_cases(threads))
        .collect()
}

#[test]
fn results_do_not_depend_on_threads() {
    let task = PointMass::default();
    for ((name, one), (_, two)) in all_cases(1).into_iter().zip(all_cases(2)) {
        let a = run_full(one, &task);
        let b = run_full(two, &task);
        let (m, e) = (&name, "");
        assert_eq!(fingerprint(&a), fingerprint(&b), "{m} {e}");
        assert_eq!(a.rollouts, 60, "{m} {e}");
        // it learned something: the mean policy beats the initial one
        let first = a.curve.first().unwrap().eval_return;
        let best = a
            .curve
            .iter()
            .map(|p| p.eval_return)
            .fold(f64::MIN, f64::max);
        assert!(best > first, "{m} {e}: {first} -> best {best}");
    }
}

#[test]
fn interrupted_and_resumed_runs_end_bit_identical() {
    let task = PointMass::default();
    for ((name, one), (_, two)) in all_cases(1).into_iter().zip(all_cases(2)) {
        let (m, e) = (&name, "");
        let full = run_full(two, &task);
        // episodes 1-3 evaluate, 4-9 are batch 1, 10-12 evaluate, 13-18 are batch 2: stop in it
        let flag = AtomicBool::new(false);
        let stopper = stop_after(16, &flag);
        let ckpt_json = {
            let mut t = Trainer::new(one, &stopper).unwrap();
            assert_eq!(
                t.run(&mut NoObserver, &flag).unwrap(),
                RunEnd::Interrupted,
                "{m} {e}"
            );
            assert!(t.state().rollouts < 60);
            serde_json::to_string(&t.checkpoint()).unwrap()
        };
        let ckpt: Checkpoint = serde_json::from_str(&ckpt_json).unwrap();
        assert_eq!(
            ckpt.state.pending.len(),
            4,
            "{m} {e}: the stop should land inside batch 2"
        );
        if name.contains("--momentum") {
            // one update in: the average of that batch's direction is carried over
            let theta = ckpt.state.policy.mean.len() + ckpt.state.policy.log_std.len();
            assert_eq!(ckpt.state.momentum.len(), 2 * theta, "{m}");
        }
        let mut t = Trainer::from_checkpoint(ckpt, &task, 2).unwrap();
        assert_eq!(
            t.run(&mut NoObserver, &AtomicBool::new(false)).unwrap(),
            RunEnd::Finished
        );
        assert_eq!(fingerprint(t.state()), fingerprint(&full), "{m} {e}");
    }
}

#[test]
fn a_checkpoint_of_another_shape_is_refused() {
    let task = PointMass::default();
    let mut t = Trainer::new(config(Method::Mc, Exploration::Parameter, 1), &task).unwrap();
    t.run(&mut NoObserver, &AtomicBool::new(true)).unwrap();
    let mut ckpt = t.checkpoint();
    ckpt.state.policy.mean.push(0.0);
    let err = Trainer::from_checkpoint(ckpt, &task, 1)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("checkpoint"), "{err}");
}

/// The start seeds and weights of the first learning batch of `c` (6 episodes), in plan
/// order.
fn first_batch(c: TrainConfig) -> Vec<(u64, Vec<f64>)> {
    let mut c = c;
    c.set("budget", 6).unwrap();
    c.set("threads", 1).unwrap();
    let seen = std::sync::Mutex::new(Vec::new());
    let task = Hooked::new(|spec: &train::task::EpisodeSpec| {
        seen.lock()
            .unwrap()
            .push((spec.start_seed, spec.weights.clone()));
    });
    run_full(c, &task);
    let seen = std::mem::take(&mut *seen.lock().unwrap());
    // the first evaluation runs the initial mean (all weights zero); the batch does not
    let batch: Vec<_> = seen
        .into_iter()
        .filter(|(_, w)| w.iter().any(|x| *x != 0.0))
        .take(6)
        .collect();
    assert_eq!(batch.len(), 6);
    batch
}

#[test]
fn paired_starts_run_each_mirrored_pair_from_its_own_start() {
    for m in [Method::OffBpg, Method::Bpg, Method::Mc] {
        let mut c = config(m, Exploration::Parameter, 1);
        c.set("paired_starts", true).unwrap();
        let b = first_batch(c.clone());
        for k in 0..3 {
            let ((s0, w0), (s1, w1)) = (&b[2 * k], &b[2 * k + 1]);
            assert_eq!(s0, s1, "{m}: pair {k} shares its start");
            // the initial mean is zero, so a mirrored pair has opposite weights
            assert!(w0.iter().zip(w1).all(|(a, b)| a == &-b), "{m}: pair {k}");
        }
        assert!(
            b[0].0 != b[2].0 && b[2].0 != b[4].0,
            "{m}: pairs on different starts"
        );
        // with --shared-starts as well, every pair starts from the batch's one start
        c.set("shared_starts", true).unwrap();
        let b = first_batch(c);
        assert!(b.iter().all(|(s, _)| *s == b[0].0), "{m}");
        // and without either, every episode has its own
        let b = first_batch(config(m, Exploration::Parameter, 1));
        let mut seeds: Vec<u64> = b.iter().map(|(s, _)| *s).collect();
        seeds.dedup();
        assert_eq!(seeds.len(), 6, "{m}");
    }
}

#[test]
fn start_designs_run_each_episode_from_the_start_they_chose() {
    use train::seeds::{stream_seed, Purpose};
    let cases = start_cases(1);
    let seeds =
        |c: &TrainConfig| -> Vec<u64> { first_batch(c.clone()).iter().map(|b| b.0).collect() };
    // the start model alone keeps each slot's own start
    let own = seeds(&config(Method::Bpg, Exploration::Parameter, 1));
    assert_eq!(seeds(&cases[0].1), own);
    assert_eq!(seeds(&cases[1].1), own);
    // a pool: each pick's start is one of its slot's 4 candidates, and not always the first
    let pool = seeds(&cases[2].1);
    let mut firsts = 0;
    for (k, s) in pool.iter().enumerate() {
        let cands: Vec<u64> = (0..4)
            .map(|j| stream_seed(7, Purpose::StartPool, k as u64 * 4 + j))
            .collect();
        assert!(cands.contains(s), "slot {k}");
        firsts += usize::from(*s == cands[0]);
    }
    assert!(firsts < 6, "the pool's choice is not always its first draw");
    // stratified: the cells' picks
    let task = PointMass::default();
    assert_eq!(
        seeds(&cases[3].1),
        train::starts::stratified_seeds(&task, 7, 0, 6).unwrap()
    );
}

#[test]
fn normalised_features_fold_the_running_normaliser_into_every_controller() {
    let mut c = config(Method::OffBpg, Exploration::Parameter, 1);
    c.set("normalise_features", true).unwrap();
    c.set("keep_going", false).unwrap();
    c.set("budget", 18).unwrap();
    let seen = std::sync::Mutex::new(Vec::new());
    let task = Hooked::new(|spec: &train::task::EpisodeSpec| {
        seen.lock().unwrap().push(spec.weights.clone());
    });
    let s = run_full(c, &task);
    let norm = s.policy.normaliser.as_ref().expect("a normaliser");
    // every learning step is in it, and no evaluation step
    assert_eq!(norm.count, s.env_steps as f64);
    // the last evaluation ran the mean through the final normaliser, which moved it
    let last = seen.lock().unwrap().last().unwrap().clone();
    assert_eq!(bits(&last), bits(&s.policy.eval_controller()));
    assert_eq!(
        bits(&s.policy.eval_controller()),
        bits(&norm.fold(&s.policy.mean, s.policy.action_dim))
    );
    assert_ne!(bits(&last), bits(&s.policy.mean));
    // the same run without it differs
    let mut raw = config(Method::OffBpg, Exploration::Parameter, 1);
    raw.set("keep_going", false).unwrap();
    raw.set("budget", 18).unwrap();
    let r = run_full(raw, &PointMass::default());
    assert!(r.policy.normaliser.is_none());
    assert_ne!(bits(&r.policy.mean), bits(&s.policy.mean));
}

/// `c` fails validation with an error that names `flag`.
fn refused(c: &TrainConfig, flag: &str) {
    let err = c.validate().unwrap_err().to_string();
    assert!(err.contains(flag), "{err}");
}

#[test]
fn start_settings_that_disagree_are_refused_by_flag() {
    let mut c = config(Method::OffBpg, Exploration::Parameter, 1);
    c.set("start_kernel", 0.5).unwrap();
    refused(&c, "--bq-model 2");
    c.set("bq_model", 2).unwrap();
    c.validate().unwrap();
    let mut shared = c.clone();
    shared.set("shared_starts", true).unwrap();
    refused(&shared, "--start-kernel");
    let mut paired = c.clone();
    paired.set("paired_starts", true).unwrap();
    refused(&paired, "--start-kernel");
    let mut both = c.clone();
    both.set("start_pool", 3).unwrap();
    both.set("stratified_starts", true).unwrap();
    refused(&both, "--start-pool");
    let mut pool = config(Method::OffBpg, Exploration::Parameter, 1);
    pool.set("start_pool", 3).unwrap();
    refused(&pool, "--start-pool");
    let mut strat = config(Method::Mc, Exploration::Parameter, 1);
    strat.set("stratified_starts", true).unwrap();
    strat.validate().unwrap();
    strat.set("shared_starts", true).unwrap();
    refused(&strat, "--stratified-starts");
}

/// `config` with `--stop-error fraction` (and `--max-samples` where given), evaluated after
/// every update so that the curve shows each batch's size.
fn stopping(m: Method, fraction: f64, max: Option<usize>, threads: usize) -> TrainConfig {
    let mut c = config(m, Exploration::Parameter, threads);
    c.set("eval_every", 1).unwrap();
    c.set("stop_error", fraction).unwrap();
    if let Some(n) = max {
        c.set("max_samples", n).unwrap();
    }
    c
}

/// A fraction at which the point mass's batches of each method sometimes stop at `--samples`
/// and sometimes grow (Off-BPG's design leaves less error at equal size, so it needs a
/// smaller fraction).
const MIXED: [(Method, f64); 2] = [(Method::Bpg, 0.5), (Method::OffBpg, 0.2)];

/// The rollouts of each batch of a run evaluated after every update.
fn batch_sizes(s: &TrainState) -> Vec<usize> {
    s.curve
        .windows(2)
        .map(|w| w[1].rollouts - w[0].rollouts)
        .collect()
}

#[test]
fn a_batch_stops_sampling_once_the_posterior_is_sure_of_the_gradient() {
    let task = PointMass::default();
    let mut plain = config(Method::Bpg, Exploration::Parameter, 1);
    plain.set("eval_every", 1).unwrap();
    // Always sure after the first --samples: the run is the run with fixed batches.
    let sure = run_full(stopping(Method::Bpg, 1000.0, None, 1), &task);
    assert_eq!(
        fingerprint(&sure),
        fingerprint(&run_full(plain.clone(), &task))
    );
    // Never sure: every batch grows to --max-samples, as a run with that many samples per
    // update (the passive plan draws each episode from its own stream).
    let never = run_full(stopping(Method::Bpg, 1e-12, Some(12), 1), &task);
    plain.set("samples", 12).unwrap();
    assert_eq!(fingerprint(&never), fingerprint(&run_full(plain, &task)));
    assert!(batch_sizes(&never).iter().all(|&n| n == 12));
    // In between, the batch size follows the posterior: whole --samples steps, some batches
    // stop at the first and some grow.
    for (m, f) in MIXED {
        let s = run_full(stopping(m, f, None, 1), &task);
        let sizes = batch_sizes(&s);
        assert_eq!(s.rollouts, 60, "{m}");
        assert!(
            sizes.iter().all(|n| n % 6 == 0 && *n <= 24),
            "{m}: {sizes:?}"
        );
        assert!(sizes.contains(&6), "{m}: {sizes:?}");
        assert!(sizes.iter().any(|&n| n > 6), "{m}: {sizes:?}");
    }
}

#[test]
fn a_batch_sized_by_the_posterior_is_the_same_for_any_thread_count_and_on_resume() {
    let task = PointMass::default();
    for (m, f) in MIXED {
        let full = run_full(stopping(m, f, None, 2), &task);
        assert_eq!(
            fingerprint(&run_full(stopping(m, f, None, 1), &task)),
            fingerprint(&full),
            "{m}"
        );
        // stop at several points, inside the first --samples of a batch and in its growth
        for after in [8, 13, 20, 27] {
            let flag = AtomicBool::new(false);
            let stopper = stop_after(after, &flag);
            let ckpt_json = {
                let mut t = Trainer::new(stopping(m, f, None, 1), &stopper).unwrap();
                assert_eq!(
                    t.run(&mut NoObserver, &flag).unwrap(),
                    RunEnd::Interrupted,
                    "{m} {after}"
                );
                serde_json::to_string(&t.checkpoint()).unwrap()
            };
            let ckpt: Checkpoint = serde_json::from_str(&ckpt_json).unwrap();
            let mut t = Trainer::from_checkpoint(ckpt, &task, 2).unwrap();
            t.run(&mut NoObserver, &AtomicBool::new(false)).unwrap();
            assert_eq!(fingerprint(t.state()), fingerprint(&full), "{m} {after}");
        }
    }
}

#[test]
fn stop_error_settings_that_disagree_are_refused_by_flag() {
    let mut c = config(Method::OffBpg, Exploration::Parameter, 1);
    c.set("max_samples", 12).unwrap();
    refused(&c, "--max-samples");
    c.set("stop_error", 0.5).unwrap();
    c.validate().unwrap();
    c.set("max_samples", 4).unwrap();
    refused(&c, "--max-samples");
    let mut reuse = stopping(Method::Bpg, 0.5, None, 1);
    reuse.set("reuse", 10).unwrap();
    refused(&reuse, "--stop-error");
    let mut strat = stopping(Method::Bpg, 0.5, None, 1);
    strat.set("stratified_starts", true).unwrap();
    refused(&strat, "--stop-error");
    let mut odd = stopping(Method::Bpg, 0.5, None, 1);
    odd.set("samples", 5).unwrap();
    odd.set("paired_starts", true).unwrap();
    refused(&odd, "--samples");
    odd.set("samples", 6).unwrap();
    odd.validate().unwrap();
    // only the BPG methods have a posterior to stop on
    assert!(!config(Method::Mc, Exploration::Parameter, 1).set_if_applies("stop_error", 0.5));
}

#[test]
fn blocks_of_shared_starts_give_each_block_its_own_start() {
    for m in [Method::OffBpg, Method::Bpg, Method::Mc] {
        let mut c = config(m, Exploration::Parameter, 1);
        c.set("shared_starts", true).unwrap();
        c.set("start_block", 3).unwrap();
        let b = first_batch(c.clone());
        let s: Vec<u64> = b.iter().map(|x| x.0).collect();
        assert!(s[0] == s[1] && s[1] == s[2], "{m}: {s:?}");
        assert!(s[3] == s[4] && s[4] == s[5], "{m}: {s:?}");
        assert_ne!(s[0], s[3], "{m}: {s:?}");
        // the first block keeps the start the whole batch shared before
        let mut whole = c.clone();
        whole.set("start_block", 0).unwrap();
        assert_eq!(first_batch(whole)[0].0, s[0], "{m}");
        // the same for any thread count, and it learns
        let task = PointMass::default();
        let one = run_full(c.clone(), &task);
        c.set("threads", 2).unwrap();
        assert_eq!(fingerprint(&one), fingerprint(&run_full(c, &task)), "{m}");
    }
    let mut c = config(Method::Bpg, Exploration::Parameter, 1);
    c.set("start_block", 3).unwrap();
    refused(&c, "--shared-starts");
    c.set("shared_starts", true).unwrap();
    c.validate().unwrap();
    c.set("start_block", 1).unwrap();
    refused(&c, "--start-block");
    c.set("start_block", 2).unwrap();
    c.set("paired_starts", true).unwrap();
    refused(&c, "--start-block");
}

#[test]
fn herded_batches_share_the_start_the_herd_chose() {
    let mut c = config(Method::Bpg, Exploration::Parameter, 1);
    c.set("shared_starts", true).unwrap();
    c.set("herd_starts", 4).unwrap();
    c.set("eval_every", 100).unwrap();
    let seen = std::sync::Mutex::new(Vec::new());
    let task = Hooked::new(|spec: &train::task::EpisodeSpec| {
        seen.lock().unwrap().push(spec.start_seed);
    });
    run_full(c.clone(), &task);
    let eval: Vec<u64> = (0..3)
        .map(|i| train::seeds::stream_seed(0, train::seeds::Purpose::Eval, i))
        .collect();
    let learning: Vec<u64> = std::mem::take(&mut *seen.lock().unwrap())
        .into_iter()
        .filter(|s| !eval.contains(s))
        .collect();
    assert_eq!(learning.len(), 60);
    let plain = PointMass::default();
    let run = &c.run;
    let mut herd =
        train::starts::HerdedStarts::of(&plain, run.herd_window(), run.herd_lengthscale, run.seed)
            .unwrap()
            .unwrap();
    for (i, batch) in learning.chunks(6).enumerate() {
        assert!(batch.iter().all(|s| *s == batch[0]), "batch {i}: {batch:?}");
        assert_eq!(batch[0], herd.seed_at(&plain, i).unwrap(), "batch {i}");
    }
    // without the herd the batch shares a drawn start instead
    let mut drawn = c.clone();
    drawn.set("herd_starts", 0).unwrap();
    assert_ne!(first_batch(drawn)[0].0, first_batch(c.clone())[0].0);
    // refusals name the flag
    c.set("shared_starts", false).unwrap();
    refused(&c, "--herd-starts");
    c.set("shared_starts", true).unwrap();
    c.set("start_block", 3).unwrap();
    refused(&c, "--herd-starts");
    c.set("start_block", 0).unwrap();
    c.set("herd_starts", 1).unwrap();
    refused(&c, "--herd-starts");
    c.set("herd_starts", 4).unwrap();
    c.set("herd_lengthscale", -1.0).unwrap();
    refused(&c, "--herd-lengthscale");
}
