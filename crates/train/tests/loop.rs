//! The training loop: same results for any thread count, and an interrupted-then-resumed run
//! ends bit-identical to an uninterrupted one (also when interrupted inside a batch).

use std::sync::atomic::AtomicBool;

use train::task::toy::{stop_after, Hooked, PointMass};
use train::task::Task;
use train::trainer::NoObserver;
use train::{Checkpoint, Exploration, Method, RunEnd, TrainConfig, TrainState, Trainer};

fn config(method: Method, exploration: Exploration, threads: usize) -> TrainConfig {
    let mut c = TrainConfig::defaults("pendulum", method).unwrap();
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
/// among 4 candidate starts per pick) and a stratified passive batch.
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
    vec![
        ("bpg --start-kernel".into(), start_model(Method::Bpg)),
        ("off-bpg --start-kernel".into(), start_model(Method::OffBpg)),
        ("off-bpg --start-pool 4".into(), pool),
        ("bpg --stratified-starts".into(), stratified),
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
fn start_settings_that_disagree_are_refused_by_flag() {
    let mut c = config(Method::OffBpg, Exploration::Parameter, 1);
    let refused = |c: &TrainConfig, flag: &str| {
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains(flag), "{err}");
    };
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
