//! Upper bounds of the numeric settings, checked before anything is allocated or started.
//!
//! Every bound sits far above any value that makes sense for these tasks and well below what
//! exhausts memory or threads, or overflows the arithmetic of an update:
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
//! | `--init-std`, `--step-size`, `--ars-step`, `--ars-noise`, `--fisher-damping` | 1000 | |
//! | `--trust-region` | 100 | standard deviations |
//! | `--bq-noise` | 10⁶ | relative to the kernel's scale |
//! | `--threshold` | ±10¹² | |
//! | `--log-max-mib` | 1 048 576 (1 TiB) | bytes must fit in u64 |

use crate::config::TrainConfig;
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
/// Largest std, step size, ARS scale and Fisher damping.
pub const MAX_SCALE: f64 = 1000.0;
/// Largest trust region (standard deviations).
pub const MAX_TRUST_REGION: f64 = 100.0;
/// Largest relative GP noise.
pub const MAX_BQ_NOISE: f64 = 1e6;
/// Largest threshold magnitude.
pub const MAX_THRESHOLD: f64 = 1e12;
/// Largest log cap (MiB).
pub const MAX_LOG_MIB: u64 = 1 << 20;

fn at_most_u(flag: &'static str, v: usize, max: usize) -> Result<(), TrainError> {
    if v > max {
        return Err(TrainError::invalid(
            flag,
            v,
            format!("must be at most {max}"),
        ));
    }
    Ok(())
}

fn at_most_f(flag: &'static str, v: f64, max: f64) -> Result<(), TrainError> {
    if v.abs() > max {
        return Err(TrainError::invalid(
            flag,
            v,
            format!("must be at most {max} in magnitude"),
        ));
    }
    Ok(())
}

/// `--threads`: 1 to [`MAX_THREADS`].
pub fn check_threads(threads: usize) -> Result<(), TrainError> {
    if threads == 0 {
        return Err(TrainError::invalid("--threads", 0, "must be at least 1"));
    }
    at_most_u("--threads", threads, MAX_THREADS)
}

/// `compare --seeds`: 1 to [`MAX_SEEDS`], and the last seed must fit in u64.
pub fn check_seeds(seeds: usize, first_seed: u64) -> Result<(), TrainError> {
    if seeds == 0 {
        return Err(TrainError::invalid("--seeds", 0, "must be at least 1"));
    }
    at_most_u("--seeds", seeds, MAX_SEEDS)?;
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
    if dim == 0 {
        return Err(TrainError::invalid("--dim", 0, "must be at least 1"));
    }
    at_most_u("--dim", dim, MAX_DIM)
}

/// The upper bounds of a training configuration (the lower bounds are checked by
/// [`TrainConfig::validate_numbers`]).
pub fn check_config(c: &TrainConfig) -> Result<(), TrainError> {
    check_threads(c.threads)?;
    at_most_u("--samples", c.samples, MAX_SAMPLES)?;
    at_most_u("--reuse", c.reuse, MAX_SAMPLES)?;
    at_most_u("--ars-directions", c.ars_directions, MAX_ARS_DIRECTIONS)?;
    at_most_u("--budget", c.budget, MAX_BUDGET)?;
    at_most_u("--eval-episodes", c.eval_episodes, MAX_EVAL_EPISODES)?;
    at_most_u("--sampler-starts", c.sampler_starts, MAX_SAMPLER_STARTS)?;
    at_most_u("--sampler-steps", c.sampler_steps, MAX_SAMPLER_STEPS)?;
    at_most_u("--sampler-memory", c.sampler_memory, MAX_SAMPLER_MEMORY)?;
    at_most_f("--kl", c.kl, MAX_KL)?;
    at_most_f("--init-std", c.init_std, MAX_SCALE)?;
    at_most_f("--min-std", c.min_std, MAX_SCALE)?;
    at_most_f("--step-size", c.step_size, MAX_SCALE)?;
    at_most_f("--ars-step", c.ars_step, MAX_SCALE)?;
    at_most_f("--ars-noise", c.ars_noise, MAX_SCALE)?;
    at_most_f("--fisher-damping", c.fisher_damping, MAX_SCALE)?;
    at_most_f("--trust-region", c.trust_region, MAX_TRUST_REGION)?;
    at_most_f("--bq-noise", c.bq_noise, MAX_BQ_NOISE)?;
    at_most_f("--threshold", c.threshold, MAX_THRESHOLD)?;
    if let Some(m) = c.log_max_mib {
        at_most_u("--log-max-mib", m as usize, MAX_LOG_MIB as usize)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Method;

    #[test]
    fn defaults_are_within_bounds_and_each_bound_names_its_flag() {
        for env in crate::tasks::TASKS.iter().map(|t| t.name) {
            for m in Method::ALL {
                check_config(&TrainConfig::defaults(env, m).unwrap()).unwrap();
            }
        }
        let mut c = TrainConfig::defaults("reacher", Method::OffBpg).unwrap();
        c.kl = 1e308;
        assert!(check_config(&c).unwrap_err().to_string().contains("--kl"));
        let mut c = TrainConfig::defaults("reacher", Method::OffBpg).unwrap();
        c.threads = 100_000;
        assert!(check_config(&c)
            .unwrap_err()
            .to_string()
            .contains("--threads"));
        assert!(check_seeds(usize::MAX, 0).is_err());
        assert!(check_seeds(2, u64::MAX).is_err());
        assert!(check_dim(100_000).is_err());
        let mut c = TrainConfig::defaults("reacher", Method::OffBpg).unwrap();
        c.log_max_mib = Some(MAX_LOG_MIB + 1);
        assert!(check_config(&c)
            .unwrap_err()
            .to_string()
            .contains("--log-max-mib"));
    }
}
