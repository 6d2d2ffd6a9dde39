//! Deterministic random streams: every random draw of a run comes from a stream named by
//! (run seed, purpose, index), so results do not depend on thread count or scheduling, and a
//! resumed run draws exactly what the uninterrupted run would have drawn.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What a stream is used for; part of the stream's name so that purposes never share draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Purpose {
    /// Start state of learning episode `index` (global episode counter).
    Start = 1,
    /// Exploration noise (parameters or actions) of learning episode `index`.
    Explore = 2,
    /// Multi-start points of the active sampler in iteration `index`.
    Pick = 3,
    /// Random directions of ARS in iteration `index`.
    Directions = 4,
    /// Held-out evaluation start state `index` (independent of the run seed).
    Eval = 5,
    /// Candidate start states of the active sampler (`--start-pool`), `index` = episode ×
    /// pool size + candidate.
    StartPool = 6,
    /// The draws a stratified batch is cut from (`--stratified-starts`), `index` = episode × 4
    /// + draw; with `index` = the batch's first episode, the choice within each cell.
    Stratum = 7,
    /// The fixed sample of start states a start kernel's means are taken over (independent of
    /// the run seed).
    StartMeasure = 8,
    /// The candidates a herded batch start is chosen from (`--herd-starts`), `index` =
    /// iteration × [`crate::starts::HERD_CANDIDATES`] + candidate.
    HerdPool = 9,
    /// The orthonormal block of directions `index` that consecutive batches share
    /// (`--design mirrored-orthogonal-across-batches`).
    DesignBlock = 10,
}

/// Run seeds reserved for tuning. Every default of this crate was chosen on run seeds inside
/// 0..100 (most on 0–19, the later ones on 0–69: each says which in [`crate::tasks`]); every
/// published comparison uses run seeds from [`FIRST_EVALUATION_SEED`] on, which no default has
/// seen.
pub const TUNING_SEEDS: std::ops::Range<u64> = 0..100;

/// The first run seed of the published comparisons (evaluation seeds 100, 101, ...).
pub const FIRST_EVALUATION_SEED: u64 = TUNING_SEEDS.end;

/// What a set of run seeds is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SeedRole {
    /// Choosing defaults: seeds inside [`TUNING_SEEDS`].
    Tuning,
    /// Reporting: seeds disjoint from [`TUNING_SEEDS`].
    Evaluation,
}

impl SeedRole {
    pub fn name(self) -> &'static str {
        match self {
            SeedRole::Tuning => "tuning",
            SeedRole::Evaluation => "evaluation",
        }
    }

    /// The role of the seeds `first .. first + count`: evaluation when none is a tuning seed.
    pub fn of(first: u64, count: u64) -> SeedRole {
        let end = first.saturating_add(count);
        // no seed of the set is a tuning seed (the set is one seed per run, so short)
        if !(first..end).any(|s| TUNING_SEEDS.contains(&s)) {
            SeedRole::Evaluation
        } else {
            SeedRole::Tuning
        }
    }
}

impl std::str::FromStr for SeedRole {
    type Err = crate::error::TrainError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "tuning" => Ok(SeedRole::Tuning),
            "evaluation" => Ok(SeedRole::Evaluation),
            _ => Err(crate::error::TrainError::invalid(
                "--seed-role",
                s,
                "expected tuning or evaluation",
            )),
        }
    }
}

/// SplitMix64 finaliser: a bijective mixer with good avalanche.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Fixed salt of the evaluation start states: every run and method is evaluated on the same set.
const EVAL_SALT: u64 = 0x0FFB_9E00_E7A1_0000;

/// The 64-bit seed of stream (seed, purpose, index).
pub fn stream_seed(seed: u64, purpose: Purpose, index: u64) -> u64 {
    let seed = if purpose == Purpose::Eval {
        EVAL_SALT
    } else {
        seed
    };
    mix(mix(mix(seed) ^ (purpose as u64)) ^ index)
}

/// A ChaCha8 generator for stream (seed, purpose, index).
pub fn stream(seed: u64, purpose: Purpose, index: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(stream_seed(seed, purpose, index))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn seed_roles_follow_the_tuning_range() {
        assert_eq!(SeedRole::of(0, 10), SeedRole::Tuning);
        assert_eq!(SeedRole::of(95, 10), SeedRole::Tuning);
        assert_eq!(SeedRole::of(100, 10), SeedRole::Evaluation);
        assert_eq!(SeedRole::of(FIRST_EVALUATION_SEED, 1), SeedRole::Evaluation);
        assert!("held-out".parse::<SeedRole>().is_err());
    }

    #[test]
    fn streams_differ_by_every_part_of_their_name() {
        let a = stream_seed(1, Purpose::Start, 0);
        assert_ne!(a, stream_seed(2, Purpose::Start, 0));
        assert_ne!(a, stream_seed(1, Purpose::Explore, 0));
        assert_ne!(a, stream_seed(1, Purpose::Start, 1));
        // evaluation states do not depend on the run seed
        assert_eq!(
            stream_seed(1, Purpose::Eval, 3),
            stream_seed(9, Purpose::Eval, 3)
        );
        let x: u64 = stream(5, Purpose::Pick, 7).random();
        let y: u64 = stream(5, Purpose::Pick, 7).random();
        assert_eq!(x, y);
    }
}
