//! The bounds of the numeric settings, checked before anything is allocated or started, and
//! the helpers every settings type's `validate()` uses to check its own fields.
//!
//! Every upper bound sits far above any value that makes sense for these tasks and well below
//! what exhausts memory or threads, or overflows the arithmetic of an update:
//!
//! | setting | at most | why |
//! |---|---:|---|
//! | `--threads` | 1024 | one OS thread each |
//! | `--samples`, `--reuse` | 1000 | the BQ design is O(M²) memory and O(M³) time; a pick at M = 1000 costs about 50 rollouts |
//! | `--ars-directions` | 1000 | 2 rollouts each per update |
//! | `--budget` | 10 000 000 | the learning curve grows with it |
//! | `--eval-episodes` | 10 000 | per evaluation |
//! | `--sampler-starts` | 1000 | per pick |
//! | `--sampler-steps` | 100 000 | per start |
//! | `--sampler-memory` | 100 | two d-vectors per pair |
//! | `--seeds` (compare) | 1000 | one run each |
//! | `--dim` (bench-pick) | 1000 | d × d matrices per design point |
//! | `--kl` | 100 | nats per natural step |
//! | `--init-std`, `--min-std`, `--step-size`, `--ars-step`, `--ars-noise` | 1000 | |
//! | `--trust-region` | 100 | standard deviations |
//! | `--bq-noise` | 10⁶ | relative to the kernel's scale |
//! | `--threshold` | ±10¹² | |
//! | `--log-max-mib` | 1 048 576 (1 TiB) | bytes must fit in u64 |
//! | the controller's weights (`--policy`, the model's joints × features) | 4096 | the Bayesian methods' Fisher matrices are (2d)² doubles: 512 MiB at the bound |
//! | `evaluate --episodes` | 10 000 000 | one return kept each |
//! | `compare --bootstrap-reps` | 1 000 000 | one statistic per replicate and comparison (`rl_stats::bootstrap::MAX_REPS`) |
//! | `bench --steps` | 10 000 000 | per timing round |
//! | `bench --episodes`, `bench-pick --episodes` | 100 000 | rollouts per round |
//! | `bench --rounds`, `bench-pick --rounds`, `bench-pick --repeats` | 1000 | |
//! | `bench-pick --starts`, `--steps`, `--memory` | as `--sampler-starts`, `--sampler-steps`, `--sampler-memory` | |
//! | `bandit --runs` | 100 000 | one run each |
//! | `bandit figures --max-samples`, `bandit evaluate --max-samples` | 1000 | the GP design is O(M²) memory and O(M³) time |
//! | `bandit improve --samples` | 1000 | each, per gradient estimate |
//! | `bandit improve --iterations` | 1 000 000 | |
//! | `bandit --starts` | as `--sampler-starts` | |
//!
//! Every bound is checked before anything is allocated, started or written.

use std::fmt::Display;

use crate::error::TrainError;

/// Most rollout threads.
pub const MAX_THREADS: usize = 1024;
/// Most rollouts per update (M), and most reused past rollouts.
pub const MAX_SAMPLES: usize = 1000;
/// Most ARS directions per update.
pub const MAX_ARS_DIRECTIONS: usize = 1000;
/// Largest rollout budget.
pub const MAX_BUDGET: usize = 10_000_000;
/// Most evaluation episodes per evaluation.
pub const MAX_EVAL_EPISODES: usize = 10_000;
/// Most random starts of the active sampler per pick.
pub const MAX_SAMPLER_STARTS: usize = 1000;
/// Most descent steps of the active sampler per start.
pub const MAX_SAMPLER_STEPS: usize = 100_000;
/// Largest `--sampler-memory` (L-BFGS pairs; each holds two d-vectors).
pub const MAX_SAMPLER_MEMORY: usize = 100;
/// Most seeds per method in `compare`.
pub const MAX_SEEDS: usize = 1000;
/// Largest parameter dimension of `bench-pick`.
pub const MAX_DIM: usize = 1000;
/// Largest KL bound of a natural step.
pub const MAX_KL: f64 = 100.0;
/// Largest std, step size and ARS scale.
pub const MAX_SCALE: f64 = 1000.0;
/// Largest trust region (standard deviations).
pub const MAX_TRUST_REGION: f64 = 100.0;
/// Largest relative GP noise.
pub const MAX_BQ_NOISE: f64 = 1e6;
/// Largest start-kernel length-scale and weight.
pub const MAX_START_SCALE: f64 = 1e6;
/// Most candidate start states per active pick.
pub const MAX_START_POOL: usize = 256;
/// Largest `--herd-starts` window (each choice factors a Gram matrix of this size per batch).
pub const MAX_HERD_WINDOW: usize = 256;
/// Largest threshold magnitude.
pub const MAX_THRESHOLD: f64 = 1e12;
/// Largest log cap (MiB).
pub const MAX_LOG_MIB: u64 = 1 << 20;
/// Most controller weights a training run may have.
pub const MAX_WEIGHTS: usize = 4096;
/// Most episodes of one `evaluate`.
pub const MAX_EVALUATE_EPISODES: usize = 10_000_000;
/// Most environment steps per timing round of `bench`.
pub const MAX_BENCH_STEPS: usize = 10_000_000;
/// Most rollouts per timing round (`bench`, `bench-pick`).
pub const MAX_BENCH_EPISODES: usize = 100_000;
/// Most timing rounds or repeats of a benchmark.
pub const MAX_BENCH_ROUNDS: usize = 1000;
/// Most independent runs of a bandit experiment.
pub const MAX_BANDIT_RUNS: usize = 100_000;
/// Most samples of a bandit design (`--max-samples`, each of `--samples`).
pub const MAX_BANDIT_SAMPLES: usize = 1000;
/// Most policy updates of `bandit improve`.
pub const MAX_BANDIT_ITERATIONS: usize = 1_000_000;

/// A count in `min..=max`.
pub fn count(flag: &'static str, v: usize, min: usize, max: usize) -> Result<(), TrainError> {
    if v < min {
        return Err(TrainError::invalid(
            flag,
            v,
            format!("must be at least {min}"),
        ));
    }
    at_most(flag, v, max)
}

/// A count of at most `max`.
pub fn at_most<T: PartialOrd + Display + Copy>(
    flag: &'static str,
    v: T,
    max: T,
) -> Result<(), TrainError> {
    if v > max {
        return Err(TrainError::invalid(
            flag,
            v,
            format!("must be at most {max}"),
        ));
    }
    Ok(())
}

/// A number as an error message shows it: in scientific notation when very large or very
/// small (1e308 is not 309 digits), as Rust writes it otherwise.
pub fn shown(v: f64) -> String {
    if v.is_finite() && v != 0.0 && !(1e-4..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// A positive finite number of magnitude at most `max`.
pub fn positive(flag: &'static str, v: f64, max: f64) -> Result<(), TrainError> {
    if !(v.is_finite() && v > 0.0) {
        return Err(TrainError::invalid(
            flag,
            shown(v),
            "must be a positive finite number",
        ));
    }
    magnitude(flag, v, max)
}

/// A finite number of magnitude at most `max`.
pub fn magnitude(flag: &'static str, v: f64, max: f64) -> Result<(), TrainError> {
    if !v.is_finite() {
        return Err(TrainError::invalid(flag, shown(v), "must be finite"));
    }
    if v.abs() > max {
        return Err(TrainError::invalid(
            flag,
            shown(v),
            format!("must be at most {} in magnitude", shown(max)),
        ));
    }
    Ok(())
}

/// Bytes as an error message shows them (1.5 GiB, 205 GB-scale figures in binary units).
pub fn bytes_shown(b: f64) -> String {
    const UNITS: [&str; 6] = ["bytes", "KiB", "MiB", "GiB", "TiB", "PiB"];
    let mut v = b;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{v} bytes")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

/// The controller a run would train: `action_dim` × `feature_dim` features under the policy
/// class `class` (named `what`: the `--policy` and the model), at most [`MAX_WEIGHTS`] weights.
/// The error names both and the memory the Bayesian methods' (2d)² Fisher matrix would take.
pub fn check_controller(
    class: policy::ControllerClass,
    action_dim: usize,
    feature_dim: usize,
    model: &str,
) -> Result<(), TrainError> {
    use policy::ControllerClass as C;
    if let Some(needed) = class.required_features(action_dim) {
        if needed != feature_dim {
            return Err(TrainError::invalid(
                "--policy",
                class.name(),
                format!(
                    "it reads each action's own error and velocity features and a bias, \
                     2A + 1 = {needed} features for {action_dim} actions, and on {model} there \
                     are {feature_dim}: it needs joint-servo or jacobian-transpose features \
                     (the reacher and the arms)"
                ),
            ));
        }
    }
    let d = class.checked_n_weights(action_dim, feature_dim);
    if d.is_some_and(|d| d <= MAX_WEIGHTS) {
        return Ok(());
    }
    let dd = d.map_or(f64::INFINITY, |d| d as f64);
    let reason = format!(
        "on {model} ({action_dim} actions × {feature_dim} features) the controller has {} weights, more than {MAX_WEIGHTS}; a Fisher matrix over them alone would need {}",
        d.map_or("too many".to_string(), |d| d.to_string()),
        bytes_shown(32.0 * dd * dd)
    );
    // A linear controller is as large as the model makes it; the others as --policy does.
    if class.is_linear() || class == C::TanhServo {
        Err(TrainError::invalid("--model", model, reason))
    } else {
        Err(TrainError::invalid("--policy", class.name(), reason))
    }
}

/// `--threads`: 1 to [`MAX_THREADS`].
pub fn check_threads(threads: usize) -> Result<(), TrainError> {
    count("--threads", threads, 1, MAX_THREADS)
}

/// `compare --seeds`: 1 to [`MAX_SEEDS`], and the last seed must fit in u64.
pub fn check_seeds(seeds: usize, first_seed: u64) -> Result<(), TrainError> {
    count("--seeds", seeds, 1, MAX_SEEDS)?;
    if first_seed.checked_add(seeds as u64 - 1).is_none() {
        return Err(TrainError::invalid(
            "--first-seed",
            first_seed,
            format!("the last of {seeds} seeds would not fit in 64 bits"),
        ));
    }
    Ok(())
}

/// `bench-pick --dim`: 1 to [`MAX_DIM`].
pub fn check_dim(dim: usize) -> Result<(), TrainError> {
    count("--dim", dim, 1, MAX_DIM)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_helper_names_its_flag_and_refuses_both_ends() {
        assert!(count("--x", 0, 1, 3)
            .unwrap_err()
            .to_string()
            .contains("--x"));
        assert!(count("--x", 4, 1, 3).is_err());
        count("--x", 3, 1, 3).unwrap();
        assert!(positive("--y", 0.0, 1.0).is_err());
        assert!(positive("--y", f64::NAN, 1.0).is_err());
        assert!(positive("--y", 2.0, 1.0).is_err());
        positive("--y", 1.0, 1.0).unwrap();
        assert!(magnitude("--z", -2.0, 1.0).is_err());
        magnitude("--z", -1.0, 1.0).unwrap();
        // huge values are shown short
        let e = positive("--kl", 1e308, 100.0).unwrap_err().to_string();
        assert!(e.contains("1e308") && e.len() < 100, "{e}");
        assert_eq!(shown(0.25), "0.25");
        assert_eq!(shown(2e-9), "2e-9");
        assert!(check_seeds(usize::MAX, 0).is_err());
        assert!(check_seeds(2, u64::MAX).is_err());
        assert!(check_dim(100_000).is_err());
        assert!(check_threads(100_000)
            .unwrap_err()
            .to_string()
            .contains("--threads"));
    }

    #[test]
    fn a_controller_is_refused_by_the_flag_that_sized_it() {
        use policy::ControllerClass as C;
        // The pendulum's one action on its 5 raw features: no joint-servo layout.
        let e = check_controller(C::DiagonalServo, 1, 5, "pendulum.xml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--policy") && e.contains("diagonal-servo") && e.contains("pendulum.xml"),
            "{e}"
        );
        check_controller(C::DiagonalServo, 7, 15, "arm7").unwrap();
        check_controller(C::Linear, 7, 15, "arm7").unwrap();
        let big = check_controller(C::Linear, 1000, 1000, "big.xml")
            .unwrap_err()
            .to_string();
        assert!(big.contains("--model") && big.contains("big.xml"), "{big}");
        let mlp = check_controller(C::Mlp { hidden: 100_000 }, 2, 5, "r")
            .unwrap_err()
            .to_string();
        assert!(
            mlp.contains("--policy") && mlp.contains("mlp:100000"),
            "{mlp}"
        );
    }
}
