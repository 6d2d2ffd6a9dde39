//! Trajectory-level scores and Fisher information on real episodes.

use gp_core::QuadraticFisher;
use nalgebra::{DMatrix, DVector};
use policy::{LinearGaussian, ParameterGaussian};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::bench::reference_controller;
use sim::fisher::{
    action_fisher, parameter_fisher, parameter_scores, path_fisher, path_score, path_scores,
    PathScore,
};
use sim::{Runner, Task, TaskKind, Threads};

fn reacher_policy() -> LinearGaussian {
    LinearGaussian::new(&reference_controller(TaskKind::Reacher), &[0.2, 0.1]).unwrap()
}

fn gaussian_batch(t: &Task, p: &LinearGaussian, n: usize, seed: u64) -> Vec<sim::EpisodeRecord> {
    Runner::new(t, t.default_feature_map())
        .threads(Threads::Count(2))
        .gaussian_episodes(&p.w(), &DVector::from_column_slice(p.std()), n, seed, 0)
        .unwrap()
}

#[test]
fn path_score_matches_finite_differences_of_the_path_log_likelihood() {
    let t = Task::builtin(TaskKind::Reacher).unwrap();
    let p = reacher_policy();
    let recs = gaussian_batch(&t, &p, 3, 1);
    let (a, f) = (p.act_dim(), p.feat_dim());
    for rec in &recs {
        let log_lik = |theta: &[f64]| {
            let q = LinearGaussian::from_params(a, f, theta).unwrap();
            (0..rec.length)
                .map(|k| {
                    let phi: Vec<f64> = rec.features.row(k).iter().copied().collect();
                    let act: Vec<f64> = rec.actions.row(k).iter().copied().collect();
                    q.log_prob(&phi, &act)
                })
                .sum::<f64>()
        };
        let u = path_score(&p, rec).unwrap();
        let theta = p.params();
        let h = 1e-5;
        for i in 0..theta.len() {
            let mut tp = theta.clone();
            let mut tm = theta.clone();
            tp[i] += h;
            tm[i] -= h;
            let fd = (log_lik(tp.as_slice()) - log_lik(tm.as_slice())) / (2.0 * h);
            assert!(
                (fd - u[i]).abs() < 1e-5 * (1.0 + u[i].abs()),
                "param {i}: fd {fd} vs {}",
                u[i]
            );
        }
        // The score uses the sampled action, not the clipped one: with ε recorded, it is
        // Σ_t (ε_j φ_k / σ_j, ε_j² − 1).
        let eps = rec.noise.as_ref().unwrap();
        let ls = u[a * f];
        let expect: f64 = (0..rec.length)
            .map(|k| eps[(k, 0)] * eps[(k, 0)] - 1.0)
            .sum();
        assert!((ls - expect).abs() < 1e-9);
    }
}

#[test]
fn monte_carlo_path_score_has_mean_zero_and_second_moment_equal_to_the_path_fisher() {
    let t = Task::builtin(TaskKind::Reacher).unwrap();
    let p = reacher_policy();
    let m = 2000;
    let recs = gaussian_batch(&t, &p, m, 77);
    // Some actions saturate: the score must still average to zero (it uses the sampled action).
    let clipped = recs.iter().any(|r| {
        r.actions
            .iter()
            .zip(r.applied_actions.iter())
            .any(|(x, y)| x != y)
    });
    assert!(clipped, "the test should include clipped actions");
    let z = path_scores(&p, &recs).unwrap();
    let n = p.n_params();
    for i in 0..n {
        let row: Vec<f64> = z.row(i).iter().copied().collect();
        let mean = row.iter().sum::<f64>() / m as f64;
        let sd = (row.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (m - 1) as f64).sqrt();
        assert!(
            mean.abs() < 5.0 * sd / (m as f64).sqrt(),
            "E[u_{i}] = {mean} (sd {sd})"
        );
        // E[u_i^2] = E[Σ_t F_ii(s_t)]: compare per path (the same paths), 5 standard errors.
        let d: Vec<f64> = recs
            .iter()
            .zip(&row)
            .map(|(r, u)| u * u - path_fisher(&p, r).unwrap()[(i, i)])
            .collect();
        let dm = d.iter().sum::<f64>() / m as f64;
        let dsd = (d.iter().map(|x| (x - dm).powi(2)).sum::<f64>() / (m - 1) as f64).sqrt();
        assert!(
            dm.abs() < 5.0 * dsd / (m as f64).sqrt(),
            "E[u_{i}^2] - E[F_ii] = {dm} (sd {dsd})"
        );
    }
    let g = action_fisher(&p, &recs, 1e-6).unwrap();
    // The log σ block is exactly 2 T per path (+ damping).
    for j in 0..p.act_dim() {
        let k = p.log_std_index(j);
        assert!((g[(k, k)] - (100.0 + 1e-6)).abs() < 1e-9, "{}", g[(k, k)]);
    }
    assert!(g.clone().cholesky().is_some());
    assert!(action_fisher(&p, &recs, -1.0).is_err() && action_fisher(&p, &[], 0.0).is_err());
}

#[test]
fn parameter_space_scores_come_from_the_sampled_parameters() {
    let t = Task::builtin(TaskKind::Pendulum).unwrap();
    let mean = sim::row_major(&reference_controller(TaskKind::Pendulum));
    let search = ParameterGaussian::isotropic(mean.as_slice(), 0.05).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let ws: Vec<DVector<f64>> = (0..8).map(|_| search.sample(&mut rng)).collect();
    let recs = Runner::new(&t, t.default_feature_map())
        .parameter_episodes(&ws, 5, 0)
        .unwrap();
    let z = parameter_scores(&search, &recs).unwrap();
    for (i, w) in ws.iter().enumerate() {
        assert_eq!(z.column(i).into_owned(), search.score(w.as_slice()));
    }
    assert_eq!(parameter_fisher(&search), search.fisher());
    // A Gaussian episode has no parameters to score.
    let p = LinearGaussian::new(&reference_controller(TaskKind::Pendulum), &[0.1]).unwrap();
    let g = Runner::new(&t, t.default_feature_map())
        .gaussian_episodes(&p.w(), &DVector::from_vec(vec![0.1]), 1, 0, 0)
        .unwrap();
    let e = parameter_scores(&search, &g).unwrap_err().to_string();
    assert!(e.contains("no sampled parameters"), "{e}");
}

#[test]
fn path_scores_feed_gp_core_fisher_kernels() {
    let t = Task::builtin(TaskKind::Reacher).unwrap();
    let p = reacher_policy();
    let recs = gaussian_batch(&t, &p, 40, 9);
    let g = action_fisher(&p, &recs, 1e-3).unwrap();
    let z = path_scores(&p, &recs).unwrap();
    let k = QuadraticFisher::new(PathScore::new(g.clone()).unwrap(), 1.0).unwrap();
    let chol = g.cholesky().unwrap();
    let (u0, u1) = (z.column(0).into_owned(), z.column(1).into_owned());
    let expect = (1.0 + u0.dot(&chol.solve(&u1))).powi(2);
    let got = k.eval(u0.as_slice(), u1.as_slice());
    assert!(
        (got - expect).abs() < 1e-9 * expect.abs().max(1.0),
        "{got} vs {expect}"
    );
    assert!(PathScore::new(DMatrix::zeros(2, 3)).is_err());
}
