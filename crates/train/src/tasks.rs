//! The tasks known to the command line, each with the defaults that depend on it. Adding a task
//! is one file in `sim` (its environment), one MJCF model and one entry in [`TASKS`].

use crate::defaults::EnvDefaults;
use crate::error::TrainError;
use crate::estimator::design::PassiveDesign;
use crate::estimator::registry::{Method, MethodSettings};

/// One task: its name, its controller features and its defaults.
pub struct TaskSpec {
    /// The `--env` name (also sim's task name).
    pub name: &'static str,
    /// Default feature map of its controller.
    pub features: &'static str,
    pub defaults: EnvDefaults,
    /// Method-specific adjustments on this task, applied after the estimator's own defaults.
    pub tune: fn(&mut MethodSettings),
    /// The defaults that a harder bar than the task's own calls for, if any.
    pub fine_bar: Option<FineBar>,
    /// The methods that start every episode of a batch from one start state by default
    /// (`--shared-starts`).
    pub shared_starts: &'static [Method],
}

/// Defaults that replace a task's own where `--threshold` asks for more than `above`: the best
/// configuration near the threshold differs from the best far below it. Each flag the user
/// gives still wins (`--shared-starts=false` turns the shared starts off again), and so does
/// a flag that chooses the starts another way or excludes random radii
/// (`--stratified-starts`, `--paired-starts`, `--start-kernel`; `--pick-shape`, `--exploration`).
#[derive(Clone, Copy)]
pub struct FineBar {
    /// Thresholds above this take these defaults.
    pub above: f64,
    /// One start state per batch (`--shared-starts`).
    pub shared_starts: bool,
    /// Off-BPG's picks keep their signs and draw their magnitudes (`--random-radii`).
    pub random_radii: bool,
    /// Method settings near the bar, laid over the task's own [`TaskSpec::tune`].
    pub tune: fn(&mut MethodSettings),
}

/// arm7's threshold: it closes the same fraction of the gap between doing nothing and the
/// hand-tuned reference controller as the reacher's −6.0 does on the reacher it was set on
/// (zero −11.875, reference −4.204, over start seeds 0..1000, pre-step reward): 0.766. On arm7
/// (zero −89.216, reference −16.190 over seeds 0..1000) that is −33.3.
pub const ARM7_THRESHOLD: f64 = -33.3;

/// The methods that share each batch's start by default on the arms (arm7 and a user's arm):
/// the best for each of them on arm7 and on every test arm of models/arms/.
const ARMS_SHARE_STARTS: &[Method] = &[Method::OffBpg, Method::Bpg, Method::Mc, Method::CmaEs];

/// Passive BPG's design on every task: mirrored orthogonal pairs whose blocks of directions
/// carry on across batches (`--passive-design mirrored-orthogonal-across-batches`), so that
/// consecutive batches explore complementary directions without any choice by the posterior.
/// bpg at its own best is then the passive counterpart of Off-BPG's picks beside past batches.
/// Tuning seeds, medians against random draws from the policy, and the geometric mean of the
/// per-seed ratios (budget 400 on arm7 and the test arms): arm7 84 / 91 / 77 against 105 /
/// 119 / 105 on seeds 10–39 / 40–69 / 70–99 (0.84 / 0.77 / 0.76; fewer rollouts on 20 / 16 /
/// 19 seeds, more on 9 / 13 / 8); the reacher at −6 30 against 45 (0.81, 19 / 10; 10–39);
/// the pendulum 57.5 (28/30) against 62.5 (26/30) (0.84, 17 / 12; 10–39); the torque, servo
/// and gripper test arms 97.5 / 82.5 / 60 against 162.5 (18/20) / 100 (19/20) / 70 (0.56 /
/// 0.85 / 0.72; 10–29). The design within one batch only (`mirrored-orthogonal`) gave arm7 98
/// / 91 / 119 (0.98 / 0.77 / 1.13). mc gains as much from it (`--design`, a flag there):
/// arm7 70 / 85 / 75 against 95 / 82.5 / 107.5 (0.77 / 0.90 / 0.76).
const ACROSS_BATCHES: PassiveDesign = PassiveDesign::MirroredOrthogonalAcrossBatches;

/// The defaults of the reach tasks (untuned, the reacher's rates, unless a task sets its own)
/// with `threshold`.
const fn reach_defaults(threshold: f64) -> EnvDefaults {
    EnvDefaults {
        policy: policy::ControllerClass::Linear,
        samples: 5,
        budget: 2000,
        threshold,
        init_std: 0.3,
        kl: 0.1,
        step_size: 0.05,
        // arm7's per-episode std is about 8 (reference servo over 1000 starts): 50 starts give
        // a standard error near 1, against a threshold 17 below the reference.
        eval_episodes: 50,
        screen_episodes: 10,
        screen_z: 3.0,
        ars_step: 0.02,
        ars_noise: 0.03,
        ars_directions: 8,
        ars_top: 4,
        trust_region: 1.0,
    }
}

/// The tasks, in the order they are listed.
pub static TASKS: [TaskSpec; 4] = [
    TaskSpec {
        name: "reacher",
        features: "joint-servo",
        defaults: EnvDefaults {
            policy: policy::ControllerClass::DiagonalServo,
            samples: 5,
            budget: 2000,
            threshold: -6.0,
            init_std: 0.3,
            kl: 0.1,
            step_size: 0.05,
            // 800 common starts: standard error ≤ 0.05 at the per-episode std ≈ 1.4 of a
            // good servo. Screen stages of 20, 40, 80, ... starts stop far from the threshold.
            eval_episodes: 800,
            screen_episodes: 20,
            screen_z: 3.0,
            ars_step: 0.02,
            ars_noise: 0.03,
            ars_directions: 8,
            ars_top: 4,
            trust_region: 1.0,
        },
        // The diagonal servo: 6 weights against the linear servo's 10 (tuning seeds 10–39,
        // medians): off-bpg 30 against 60 (fewer rollouts on 27 seeds, more on 3), bpg 45
        // against 80 (20 / 10). With it off-bpg takes a KL bound of 0.3: 25 against 30 (15 /
        // 5; 0.05 gave 40); for bpg 0.6 is a draw (42.5, 11 / 12) and 0.1 slower (50).
        // Both keep batches of 5 there. bpg's of 4 gave 42 against 45 on tuning seeds 10–39
        // (fewer rollouts on 20 seeds, more on 10, geometric mean of the ratios 0.81) but 52
        // against 47.5 on 40–69 (16 / 14, gm 1.13); its batches of 3 and 6 gave 42 (gm 0.99,
        // 0.98) on 10–39. off-bpg's of 4 gave 26 (gm 1.07) on 10–39 and 24 against 25 (gm
        // 0.89) on 40–69, of 6 24 (gm 1.00) and 30 (gm 1.07), of 3 39 (gm 1.22, 10–39).
        // off-bpg-se (tuning seeds 10–39, the diagonal servo): batches of 3 and a KL bound of
        // 0.3 need 21 rollouts against 30 at the linear servo's 5 and 0.05 (fewer on 21 seeds,
        // more on 9); 0.1, 0.2 and 0.5 at batches of 3 gave 25.5, 22.5 and 22.5, batches of 2
        // 19 and 22 with censored runs, trust regions 1 and 2 24 and 25.5, an initial std of
        // 0.5 27. Its passive picks (`--passive-picks`) need 43.5 with these, 40 at their own
        // best (batches of 5, 0.3).
        // The figures below are the linear servo's.
        // bpg: a KL bound of 0.3 (tuning seeds 10–39: median 80 against 97.5 at 0.1; 40–69:
        // 85 against 87.5; 0.5 gave 80 and 90).
        // bpg and the other passive designs, with the diagonal servo: see [`ACROSS_BATCHES`].
        tune: |m| match m {
            MethodSettings::OffBpgSe(s) => {
                s.batch.samples = 3;
                s.update.kl = 0.3;
            }
            MethodSettings::OffBpg(s) => s.update.kl = 0.3,
            MethodSettings::Bpg(s) => {
                s.update.kl = 0.3;
                s.passive_design = ACROSS_BATCHES;
            }
            _ => {}
        },
        // Near Gymnasium's −3.75 one start per batch and random radii are the best of every
        // tuned configuration for off-bpg and bpg (tuning seeds 0–39); at the default −6 they
        // cost off-bpg a third more rollouts (tuning seeds 10–39: median 85 against 60). bpg's
        // KL bound is the task's 0.1 there (0.15 gave 565 against 567.5 on tuning seeds
        // 10–39, 0.2 reached the bar on 2 of 4 seeds). The cut holds from both sides on tuning
        // seeds 10–39: at −5.5 the −6 settings need 85 (off-bpg) and 127.5 (bpg) against 130
        // and 155 with these, at −4.5 these need 212.5 and 217.5 against 10/30 reached and 310.
        // With the diagonal servo (tuning seeds 10–39) off-bpg needs 330 (28/30) against the
        // linear servo's 470 (fewer on 19 seeds, more on 11) and takes a KL bound of 0.2
        // there: 342.5 (fewer on 16 seeds, more on 11 than at 0.1; 0.05 gave 425); without
        // random radii it reaches the bar on 1 of 30 seeds. bpg needs 427.5 against 567.5 (23 /
        // 7) and takes 0.2 too: 362.5 (fewer on 20 seeds, more on 9 than at 0.1).
        // bpg then takes batches of 6, on both tuning sets: 294 (29/30) against 362.5 on seeds
        // 10–39 (fewer rollouts on 16 seeds, more on 14, geometric mean of the ratios 0.87),
        // 348 (30/30) against 407.5 (26/30) on 40–69 (19 / 11, gm 0.78); its 0.2 stays (0.15
        // and 0.3 with them gave 318 and 336, batches of 4, 7 and 8 318, 329 and 356, on
        // 10–39). off-bpg keeps 5: its batches of 6 gave 300 (30/30; gm 0.84) on 10–39 but
        // 351 against 287.5 (gm 1.18) on 40–69, and with a KL bound of 0.3 297 (gm 0.75
        // against 5 at 0.2) and 342 (gm 1.26); batches of 4, 7 and 8 gave 338 (26/30), 318.5
        // and 336, an initial std of 0.2 or 0.4 710 (23/30) and 385 (10–39).
        fine_bar: Some(FineBar {
            above: -5.0,
            shared_starts: true,
            random_radii: true,
            // off-bpg-se does not reach the fine bar with the diagonal servo (tuning seeds
            // 10–19, budget 1000, one start per batch like the others): batches of 5 at KL
            // 0.05 (its linear-servo settings) reach it on 2 of 10 seeds, the −6 settings (3
            // at 0.3) on none (0 of 20 on seeds 10–29), 3 at 0.1 on none (1 of 20), 5 at 0.2
            // on 1; a start per episode changes little (5 at 0.05: 2 of 10, 3 at 0.1: 1 of
            // 10). Its runs end near −4.
            tune: |m| match m {
                MethodSettings::OffBpg(s) => s.update.kl = 0.2,
                MethodSettings::Bpg(s) => {
                    s.batch.samples = 6;
                    s.update.kl = 0.2;
                }
                MethodSettings::OffBpgSe(s) => {
                    s.batch.samples = 5;
                    s.update.kl = 0.05;
                }
                _ => {}
            },
        }),
        shared_starts: &[],
    },
    TaskSpec {
        name: "pendulum",
        features: "raw-bias",
        defaults: EnvDefaults {
            policy: policy::ControllerClass::Linear,
            samples: 5,
            budget: 200,
            threshold: 950.0,
            init_std: 0.5,
            kl: 1.0,
            step_size: 0.05,
            eval_episodes: 5,
            screen_episodes: 0,
            screen_z: 3.0,
            ars_step: 0.1,
            ars_noise: 0.1,
            ars_directions: 4,
            ars_top: 4,
            trust_region: 2.0,
        },
        // off-bpg-se: an initial exploration std of 1 (the balancing gains are of order 3,
        // far from m = 0).
        // off-bpg: a KL bound of 2 per update (tuning seeds 0–59, raw features, with batches
        // of 4: median 78 against 97.5 on seeds 0–29 and 64 against 72.5 on 30–59, fewer
        // rollouts on 33 seeds and more on 26). With the normalised features below, the
        // task's batches of 5 beat those of 4 on the 100 tuning seeds 0–99: median 30 against
        // 36 on both halves, 99/100 against 98/100 reached, geometric mean of the ratios 0.88
        // (fewer rollouts on 48 seeds, more on 47); 6 gave 36, 3 57 / 37.5 (halves).
        // Normalised features for off-bpg, bpg, mc and cma-es: the raw observations differ in scale
        // by an order of magnitude (the pole angle's std is about 0.07 while the velocities'
        // are 0.25), so one initial std cannot fit every gain. With them (tuning seeds 0–29 /
        // 30–59, medians): off-bpg with a trust region of 0.75 needs 36 / 28 rollouts against
        // 78 / 72.5 raw (at 2, its raw default, 11/30 reach the bar); bpg with a KL bound of
        // 0.5 and an initial std of 0.7 62.5 / 75 against 127.5 / 127.5 raw; mc at its
        // defaults 75 / 115 against 122.5 / 145 raw, and with the mirrored orthogonal design
        // 67.5 / 55 against 100 / 125 (a KL bound of 0.5 gave 52.5 / 65); cma-es 88 / 76
        // (29/30 on both) against 7/30 reaching the bar raw (σ₀ 0.3 and 1 were draws).
        tune: |m| match m {
            MethodSettings::OffBpgSe(s) => s.update.init_std = 1.0,
            MethodSettings::OffBpg(s) => {
                s.batch.normalise_features = true;
                s.update.kl = 2.0;
                s.sampler.trust_region = 0.75;
            }
            MethodSettings::Bpg(s) => {
                s.batch.normalise_features = true;
                s.update.kl = 0.5;
                s.update.init_std = 0.7;
                s.passive_design = ACROSS_BATCHES;
            }
            MethodSettings::Mc(s) => s.batch.normalise_features = true,
            MethodSettings::CmaEs(s) => s.normalise_features = true,
            _ => {}
        },
        fine_bar: None,
        shared_starts: &[],
    },
    // arm7: a KL bound of 1 per update for off-bpg, bpg and mc (tuning seeds 10–39, medians
    // at 0.1 / 0.3 / 0.5 / 1 / 2: off-bpg 575 (10–29) / 385 (10–29) / 327.5 / 315 / 335, bpg
    // 725 (10–29) / 525 (10–29) / 492.5 / 437.5 / 552.5 (28/30); mc with the mirrored
    // orthogonal design 677.5 at 0.1 and 360 at 1 on seeds 10–29). Batches of 10 instead of 5
    // do not help either method at 1 (off-bpg 325 against 320, bpg 450 against 412.5, 10–29).
    // off-bpg-se keeps 0.1: at 1 it reached the bar on neither of the two tuning seeds (13, 14)
    // that finished in 15 minutes, as at 0.1 it reaches it on 1 of 10.
    // bpg: an initial std of 0.5 (at KL 1, tuning seeds 10–39: median 362.5 against 437.5,
    // fewer rollouts on 21 seeds and more on 7; 0.2 and 0.7 are slower on seeds 10–29). For
    // off-bpg 0.5 is a draw (300 against 315, fewer on 13 seeds and more on 15), so it keeps
    // the task's 0.3.
    // The figures above are the linear servo's (105 weights). With the diagonal servo (21
    // weights; tuning seeds 10–39, medians, shared starts) off-bpg needs 119 against 185.5
    // (fewer rollouts on 26 seeds, more on 4) at the settings above, and takes a KL bound of
    // 2 and an initial std of 0.7: 77 (against 0.5 and 3: 77, fewer on 13 seeds and more on
    // 8; 0.3 and 3: 98; 0.7 and 4: 80.5; batches of 5 or 10 were slower). bpg needs 150
    // against 260 (26 / 4) and takes batches of 7, a KL bound of 2 and an initial std of 0.7:
    // 105 (an initial std of 1 was a draw, 98, fewer on 12 seeds and more on 11; batches of 5
    // 130, of 10 110). mc with the mirrored orthogonal design needs 135 against 267.5 (27 /
    // 2) and takes an initial std of 0.7: 95 (against 0.5: 107.5, fewer on 15 seeds and more
    // on 7; a KL bound of 2 with either was a draw, batches of 7 slower). cma-es needs 169
    // against 323 (25 / 5) and takes σ₀ 0.5: 149.5 (28 / 2 against the linear servo; 0.7
    // gave 169, 1 195).
    // off-bpg then chooses its picks beside the controllers of two past batches
    // (`--past-design 14`): a batch of 7 spans a third of the 21 mean weights, and the picks
    // beside the past fill directions the last batches left out. Tuning seeds 10–39 / 40–69 /
    // 70–99, budget 400, medians and the geometric mean of the per-seed ratios: 59.5 / 63 / 84
    // against 77 / 91 / 98 (0.86 / 0.86 / 0.81; fewer rollouts on 17 / 17 / 16 seeds, more on
    // 11 / 12 / 11); 21 gave 0.91 / 0.97 / 0.66, 28 0.93 and 7 1.09 (10–39). On the reacher
    // (6 weights, batches of 5), the pendulum (5, batches of 5) and the three test arms (15,
    // 18 and 12 weights, batches of 7) it does not pay.
    TaskSpec {
        name: "arm7",
        features: "joint-servo",
        defaults: EnvDefaults {
            policy: policy::ControllerClass::DiagonalServo,
            kl: 1.0,
            ..reach_defaults(ARM7_THRESHOLD)
        },
        tune: |m| match m {
            MethodSettings::OffBpgSe(s) => s.update.kl = 0.1,
            MethodSettings::OffBpg(s) => {
                s.batch.samples = 7;
                s.update.kl = 2.0;
                s.update.init_std = 0.7;
                s.past_design = 14;
            }
            MethodSettings::Bpg(s) => {
                s.batch.samples = 7;
                s.update.kl = 2.0;
                s.update.init_std = 0.7;
                s.passive_design = ACROSS_BATCHES;
            }
            MethodSettings::Mc(s) => s.update.init_std = 0.7,
            MethodSettings::CmaEs(s) => s.cma_sigma = 0.5,
            _ => {}
        },
        fine_bar: None,
        // One start per batch, and batches of 7 for off-bpg and 10 for bpg (tuning seeds
        // 10–39 / 40–69, medians against the settings above with independent starts):
        // off-bpg 199.5 / 227.5 against 315 / 270, bpg 260 / 280 against 362.5 / 360, mc 295
        // against 450, and mc with the mirrored orthogonal design 267.5 against 347.5
        // (10–39). With shared starts alone off-bpg needs 250 and bpg 280 / 310; batches of
        // 10 gave off-bpg 270 and of 7 bpg 339.5 (10–39). With them, off-bpg takes a KL bound
        // of 1.5: 185.5 / 210 against 199.5 / 227.5 (fewer rollouts on 18 / 15 seeds, more on
        // 7 / 9; 2 gave 182 on 10–39, 0.7 220.5), where bpg's 1.5 is a draw (270 against
        // 260). cma-es gains most, with one start per generation: 323 (30/30) against 1011.5
        // (20/30) on 10–39.
        shared_starts: ARMS_SHARE_STARTS,
    },
    // A user's arm (`--model`, `--tip-site`): the threshold is derived from its reference
    // controller when the run is configured (`sim_task::derive_threshold`; the 0 here is
    // replaced unless --threshold is given). Normalised actions make one KL bound fit every
    // arm: 0.3 per update, against the 0.1 arm7 had then (off-bpg seed 0 of the three test arms of
    // models/arms/: 840, 425 and 90 rollouts to threshold, against 965, 725 and 145 with 0.1).
    TaskSpec {
        name: "reach",
        features: "joint-servo",
        defaults: EnvDefaults {
            policy: policy::ControllerClass::DiagonalServo,
            kl: 0.3,
            ..reach_defaults(0.0)
        },
        tune: |m| match m {
            MethodSettings::OffBpg(s) => {
                s.batch.samples = 7;
                s.update.kl = 2.0;
                s.update.init_std = 0.7;
            }
            MethodSettings::Bpg(s) => {
                s.update.kl = 1.0;
                s.passive_design = ACROSS_BATCHES;
            }
            MethodSettings::Mc(s) => {
                s.update.kl = 1.0;
                s.update.init_std = 0.5;
            }
            _ => {}
        },
        fine_bar: None,
        // One start per batch, a KL bound of 1, and batches of 7 for off-bpg, as on arm7, on
        // all three test arms of models/arms/ (tuning seeds 10–39, medians against a start per
        // episode at KL 0.3; torque / servo / gripper arm): off-bpg 273 / 199.5 / 98 against
        // 645 / 317.5 / 150 (fewer rollouts on 28 / 22 / 24 seeds, more on 2 / 8 / 6), bpg
        // 425 / 275 / 110 against 852.5 / 397.5 / 160 (26 / 19 / 23 fewer, 4 / 11 / 6 more).
        // Batches of 5 gave off-bpg 295 / 265 / 105; a KL bound of 1.5 280 (torque). bpg's
        // arm7 settings (batches of 10, initial std 0.5) gave 440 / 515 / 130. The peers gain
        // as much (tuning seeds 10–29): cma-es with one start per generation 376 / 399.5 (19/20)
        // / 112 against 976 (14/20) / 6/20 reached / 140, and mc's mirrored orthogonal design
        // with shared starts and KL 1 340 / 207.5 / 90 against 750 / 370 / 167.5 (425 / 265 /
        // 137.5 with shared starts at KL 0.3).
        // Those figures are the linear servo's. With the diagonal servo (tuning seeds 10–29,
        // torque / servo / gripper arm) off-bpg needs 101.5 / 77 / 49 against 283.5 / 185.5 /
        // 94.5 (fewer rollouts on 20 / 17 / 15 seeds, more on 0 / 3 / 2) and takes arm7's KL
        // bound of 2 and initial std of 0.7: 87.5 / 70 / 35 (fewer on 11 / 9 / 14 seeds, more
        // on 7 / 7 / 4). bpg needs 162.5 (19/20) / 100 / 70 against 447.5 / 275 / 110 and keeps
        // its settings (arm7's gave 147 / 115.5 / 59.5, more rollouts on 9 / 12 / 7 seeds and
        // fewer on 11 / 8 / 12). mc with the mirrored orthogonal design takes an initial std of
        // 0.5: 102.5 / 110 / 50 against 120 / 95 / 75 at the task's 0.3 (fewer rollouts on
        // 7 / 9 / 15 seeds, more on 9 / 9 / 4; geometric mean of the ratios 1.13 / 0.95 / 0.71,
        // 0.91 over the three arms; mc's random design takes it too, not measured there); 0.7
        // gave 150 / 112.5 / 57.5 (1.30 / 1.17 / 0.80). cma-es
        // keeps σ₀ 0.3: 0.5 gave 132 / 96 / 77 against 114 / 102 / 88 (1.15 / 1.39 / 0.82),
        // 0.7 168 (19/20) / 186 (19/20) / 71.5.
        shared_starts: ARMS_SHARE_STARTS,
    },
];

/// The names of every task, comma-separated (for error messages).
pub fn known() -> String {
    TASKS.iter().map(|t| t.name).collect::<Vec<_>>().join(", ")
}

/// The task called `name`.
pub fn task(name: &str) -> Result<&'static TaskSpec, TrainError> {
    TASKS
        .iter()
        .find(|t| t.name == name)
        .ok_or_else(|| TrainError::UnknownEnv {
            name: name.to_string(),
            known: known(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_is_a_sim_task_and_unknown_names_list_the_known_ones() {
        for t in &TASKS {
            assert!(
                sim::TaskKind::ALL.iter().any(|k| k.name() == t.name),
                "{}",
                t.name
            );
            assert_eq!(task(t.name).unwrap().name, t.name);
        }
        let err = task("cartpole").err().unwrap().to_string();
        assert!(
            err.contains("cartpole") && err.contains("reacher, pendulum, arm7, reach"),
            "{err}"
        );
    }
}
