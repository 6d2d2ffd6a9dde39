//! Environment semantics: lengths, termination, reward formulas recomputed from body poses,
//! resets, divergence, bad inputs, feature maps and the hand-tuned controllers.

use nalgebra::DMatrix;
use sim::bench::reference_controller;
use sim::tasks::{PENDULUM_XML, REACHER_XML};
use sim::{Env, FeatureKind, FeatureMap, Runner, SimError, Task, TaskKind};

fn reacher() -> Task {
    Task::builtin(TaskKind::Reacher).unwrap()
}
fn pendulum() -> Task {
    Task::builtin(TaskKind::Pendulum).unwrap()
}

#[test]
fn specs_match_the_gymnasium_facts() {
    let r = reacher();
    let s = r.spec();
    assert_eq!(
        (s.obs_dim, s.act_dim, s.horizon, s.frame_skip),
        (10, 2, 50, 2)
    );
    assert_eq!(s.timestep, 0.01);
    assert_eq!(
        (s.action_low.clone(), s.action_high.clone()),
        (vec![-1.0; 2], vec![1.0; 2])
    );
    assert_eq!(r.model().integrator(), mujoco_rk4());
    assert_eq!(r.model().actuator_gear(0), 200.0);
    let p = pendulum();
    let s = p.spec();
    assert_eq!(
        (s.obs_dim, s.act_dim, s.horizon, s.frame_skip),
        (4, 1, 1000, 2)
    );
    assert_eq!(s.timestep, 0.02);
    assert_eq!(
        (s.action_low.clone(), s.action_high.clone()),
        (vec![-3.0], vec![3.0])
    );
    assert_eq!(p.model().actuator_gear(0), 100.0);
    assert_eq!(p.model().integrator(), mujoco_rk4());
}

fn mujoco_rk4() -> i32 {
    1
}

#[test]
fn reacher_runs_exactly_50_steps_and_never_terminates() {
    let t = reacher();
    let w = DMatrix::from_row_slice(2, 5, &[0.5, 0.1, -0.2, 0.3, 0.1, -0.4, 0.2, 0.0, 0.1, -0.1]);
    let recs = Runner::new(&t, t.default_feature_map())
        .evaluate(&w, &[1, 2, 3, 4])
        .unwrap();
    for r in &recs {
        assert_eq!(r.length, 50);
        assert_eq!(r.observations.nrows(), 51);
        assert_eq!(
            (r.features.nrows(), r.actions.nrows(), r.rewards.len()),
            (50, 50, 50)
        );
        assert!(!r.terminated && r.truncated && r.diverged.is_none());
    }
}

#[test]
fn reacher_reset_distribution() {
    let t = reacher();
    let mut env = t.make_env().unwrap();
    let mut far = 0usize;
    for seed in 0..300 {
        env.reset(seed).unwrap();
        let o = env.observation().to_vec();
        let q0 = o[2].atan2(o[0]);
        let q1 = o[3].atan2(o[1]);
        assert!(q0.abs() <= 0.1 && q1.abs() <= 0.1, "angles {q0} {q1}");
        assert!(o[6].abs() <= 0.005 && o[7].abs() <= 0.005);
        let r = o[4].hypot(o[5]);
        assert!(r < 0.2, "target at radius {r}");
        if r > 0.15 {
            far += 1;
        }
        // Same seed, same start.
        env.reset(seed).unwrap();
        assert_eq!(env.observation(), &o[..]);
    }
    // Uniform in the disc: P(r > 0.15) = 1 - 0.75^2 = 0.4375; 300 draws, 5 sigma ~ 0.14.
    let frac = far as f64 / 300.0;
    assert!((frac - 0.4375).abs() < 0.14, "fraction beyond 0.15: {frac}");
}

#[test]
fn reacher_reward_and_observation_recomputed_from_body_poses() {
    let t = reacher();
    let (tip, target) = t.reacher_bodies().unwrap();
    let w = DMatrix::from_row_slice(2, 5, &[3.0, 0.0, -0.5, 0.0, 0.2, 0.0, 3.0, 0.0, -0.5, -0.3]);
    let recs = Runner::new(&t, t.default_feature_map())
        .record_poses(true)
        .evaluate(&w, &[11, 12])
        .unwrap();
    for r in &recs {
        let poses = r.poses.as_ref().unwrap();
        assert_eq!(poses.len(), r.length + 1);
        let mut saturated = 0;
        for k in 0..r.length {
            let (p, g) = (poses[k][tip].pos, poses[k][target].pos);
            // Post-step reward (the default, Reacher-v5): the distance on the state after step k.
            let (pn, gn) = (poses[k + 1][tip].pos, poses[k + 1][target].pos);
            let dist =
                ((pn[0] - gn[0]).powi(2) + (pn[1] - gn[1]).powi(2) + (pn[2] - gn[2]).powi(2))
                    .sqrt();
            let a = r.applied_actions.row(k);
            let expect = -dist - a.dot(&a);
            assert!(
                (r.rewards[k] - expect).abs() < 1e-12,
                "step {k}: {} vs {expect}",
                r.rewards[k]
            );
            for j in 0..2 {
                assert_eq!(a[j], r.actions[(k, j)].clamp(-1.0, 1.0));
                if r.actions[(k, j)].abs() > 1.0 {
                    saturated += 1;
                }
            }
            let o = r.observations.row(k);
            assert!((o[8] - (p[0] - g[0])).abs() < 1e-12 && (o[9] - (p[1] - g[1])).abs() < 1e-12);
            assert!((o[4] - g[0]).abs() < 1e-12 && (o[5] - g[1]).abs() < 1e-12);
            assert!((o[0] * o[0] + o[2] * o[2] - 1.0).abs() < 1e-12);
        }
        assert!(
            saturated > 0,
            "the test controller should saturate sometimes"
        );
        assert!((r.episode_return - r.rewards.sum()).abs() < 1e-12);
    }
}

/// Distance fingertip–target on an independent copy of the state, from MuJoCo's kinematics.
fn distance_of(t: &Task, qpos: &[f64]) -> f64 {
    let (tip, target) = t.reacher_bodies().unwrap();
    let mut d = sim::Data::new(t.model()).unwrap();
    d.qpos_mut().copy_from_slice(qpos);
    d.kinematics().unwrap();
    let (p, g) = (d.body_pose(tip).pos, d.body_pose(target).pos);
    ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2) + (p[2] - g[2]).powi(2)).sqrt()
}

#[test]
fn reacher_reward_timing_post_is_the_distance_after_mj_step_and_pre_before() {
    use sim::{Env, RewardTiming};
    let post = reacher();
    assert_eq!(
        post.reward_timing(),
        RewardTiming::Post,
        "post-step is the default"
    );
    let pre = reacher().with_reward_timing(RewardTiming::Pre);
    let (mut ep, mut eq) = (post.make_env().unwrap(), pre.make_env().unwrap());
    let action = [0.7, -0.4];
    let mut differ = 0;
    for seed in 0..3 {
        ep.reset(seed).unwrap();
        eq.reset(seed).unwrap();
        for k in 0..10 {
            // Replicate the step on a separate mjData: same state, same control, frame_skip
            // mj_steps, then the distance of the resulting state.
            let mut d = sim::Data::new(post.model()).unwrap();
            d.qpos_mut().copy_from_slice(ep.data().qpos());
            d.qvel_mut().copy_from_slice(ep.data().qvel());
            d.ctrl_mut().copy_from_slice(&action);
            let before = distance_of(&post, ep.data().qpos());
            for _ in 0..post.spec().frame_skip {
                d.step().unwrap();
            }
            let after = distance_of(&post, d.qpos());
            let cost = action[0] * action[0] + action[1] * action[1];
            let rp = ep.step(&action).unwrap().reward;
            let rq = eq.step(&action).unwrap().reward;
            assert_eq!(
                ep.data().qpos(),
                d.qpos(),
                "seed {seed} step {k}: same physics"
            );
            assert!(
                (rp - (-after - cost)).abs() < 1e-12,
                "post {rp} vs {}",
                -after - cost
            );
            assert!(
                (rq - (-before - cost)).abs() < 1e-12,
                "pre {rq} vs {}",
                -before - cost
            );
            if (after - before).abs() > 1e-6 {
                differ += 1;
            }
        }
    }
    assert!(
        differ > 20,
        "the arm should move: {differ} of 30 steps changed the distance"
    );
    assert_eq!("pre".parse::<RewardTiming>().unwrap(), RewardTiming::Pre);
    let e = "during".parse::<RewardTiming>().unwrap_err().to_string();
    assert!(e.contains("during") && e.contains("pre or post"), "{e}");
}

#[test]
fn pendulum_terminates_when_the_pole_falls_and_rewards_alive_steps() {
    let t = pendulum();
    let zero = DMatrix::zeros(1, 5);
    let recs = Runner::new(&t, t.default_feature_map())
        .evaluate(&zero, &[1, 2, 3])
        .unwrap();
    for r in &recs {
        assert!(
            r.terminated && !r.truncated && r.length < 1000,
            "len {}",
            r.length
        );
        let last = r.observations.row(r.length);
        assert!(last[1].abs() > 0.2);
        for k in 0..r.length {
            let angle = r.observations[(k + 1, 1)];
            let expect = if angle.abs() > 0.2 { 0.0 } else { 1.0 };
            assert_eq!(r.rewards[k], expect, "step {k}");
        }
        assert_eq!(r.episode_return, (r.length - 1) as f64);
        // Every earlier state was alive.
        for k in 0..r.length {
            assert!(r.observations[(k, 1)].abs() <= 0.2);
        }
    }
}

#[test]
fn pendulum_reset_is_small_and_reference_controller_balances_1000_steps() {
    let t = pendulum();
    let mut env = t.make_env().unwrap();
    for seed in 0..50 {
        env.reset(seed).unwrap();
        assert!(env.observation().iter().all(|x| x.abs() <= 0.01));
    }
    let recs = Runner::new(&t, t.default_feature_map())
        .evaluate(
            &reference_controller(TaskKind::Pendulum),
            &(0..10).collect::<Vec<_>>(),
        )
        .unwrap();
    for r in &recs {
        assert_eq!(r.length, 1000);
        assert!(r.truncated && !r.terminated && r.diverged.is_none());
        assert_eq!(r.episode_return, 1000.0);
    }
}

#[test]
fn hand_tuned_reacher_controllers() {
    let t = reacher();
    let seeds: Vec<u64> = (1000..1200).collect();
    let mean = |fm: FeatureMap, w: &DMatrix<f64>| {
        let recs = Runner::new(&t, fm).evaluate(w, &seeds).unwrap();
        recs.iter().map(|r| r.episode_return).sum::<f64>() / recs.len() as f64
    };
    // Joint servo (the default): measured -4.14 on these 200 starts.
    let servo = mean(
        t.feature_map(FeatureKind::JointServo).unwrap(),
        &reference_controller(TaskKind::Reacher),
    );
    assert!(servo > -4.3, "joint servo mean return {servo}");
    // Jacobian transpose a = Jᵀe/L² − q̇/10: measured -5.6 (stalls near the stretched arm).
    let jt = DMatrix::from_row_slice(2, 5, &[1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0]);
    let jt = mean(t.feature_map(FeatureKind::JacobianTranspose).unwrap(), &jt);
    assert!(jt > -6.0, "Jacobian-transpose mean return {jt}");
    // Doing nothing is much worse.
    let zero = mean(t.default_feature_map(), &DMatrix::zeros(2, 5));
    assert!(
        zero < -10.0 && servo > jt && jt > zero,
        "{zero} {jt} {servo}"
    );
}

/// Observation (zero velocities) and MuJoCo's fingertip position of the built-in reacher at
/// joint angles q with the target at `target`, from MuJoCo's own forward kinematics.
fn tip_at(t: &Task, q: [f64; 2], target: [f64; 2]) -> (Vec<f64>, [f64; 3]) {
    let (tip_id, _) = t.reacher_bodies().unwrap();
    let mut d = sim::Data::new(t.model()).unwrap();
    d.qpos_mut()
        .copy_from_slice(&[q[0], q[1], target[0], target[1]]);
    d.kinematics().unwrap();
    let tip = d.body_pose(tip_id).pos;
    let obs = vec![
        q[0].cos(),
        q[1].cos(),
        q[0].sin(),
        q[1].sin(),
        target[0],
        target[1],
        0.0,
        0.0,
        tip[0] - target[0],
        tip[1] - target[1],
    ];
    (obs, tip)
}

#[test]
fn jacobian_transpose_features_match_finite_differences_of_mujoco_kinematics() {
    let t = reacher();
    let FeatureMap::ReacherJacobian { l1, l2 } =
        t.feature_map(FeatureKind::JacobianTranspose).unwrap()
    else {
        panic!()
    };
    assert_eq!((l1, l2), (0.1, 0.11));
    let fm = FeatureMap::ReacherJacobian { l1, l2 };
    let mut env = t.make_env().unwrap();
    for seed in 0..5 {
        env.reset(seed).unwrap();
        let o = env.observation().to_vec();
        let q = [o[2].atan2(o[0]), o[3].atan2(o[1])];
        // Central-difference Jacobian of MuJoCo's fingertip position.
        let h = 1e-6;
        let mut jac = [[0.0; 2]; 2];
        for j in 0..2 {
            let mut qp = q;
            let mut qm = q;
            qp[j] += h;
            qm[j] -= h;
            let (_, tp) = tip_at(&t, qp, [0.0, 0.0]);
            let (_, tm) = tip_at(&t, qm, [0.0, 0.0]);
            jac[0][j] = (tp[0] - tm[0]) / (2.0 * h);
            jac[1][j] = (tp[1] - tm[1]) / (2.0 * h);
        }
        let phi = fm.features(&o);
        let (ex, ey) = (-o[8], -o[9]);
        let big_l = (l1 + l2) * (l1 + l2);
        for j in 0..2 {
            let expect = (jac[0][j] * ex + jac[1][j] * ey) / big_l;
            assert!(
                (phi[j] - expect).abs() < 1e-6,
                "seed {seed} j {j}: {} vs {expect}",
                phi[j]
            );
        }
        assert_eq!((phi[2], phi[3], phi[4]), (o[6] * 0.1, o[7] * 0.1, 1.0));
    }
}

#[test]
fn joint_servo_features_vanish_at_the_inverse_kinematics_solution() {
    let t = reacher();
    let fm = t.feature_map(FeatureKind::JointServo).unwrap();
    for (q, target) in [
        ([0.4, 1.1], [0.0, 0.0]),
        ([-1.0, -0.7], [0.0, 0.0]),
        ([2.5, 2.0], [0.0, 0.0]),
    ] {
        // Put the target on the fingertip: the servo error must be zero.
        let (obs, tip) = tip_at(&t, q, target);
        let mut o = obs.clone();
        o[4] = tip[0];
        o[5] = tip[1];
        o[8] = 0.0;
        o[9] = 0.0;
        let phi = fm.features(&o);
        assert!(
            phi[0].abs() < 1e-9 && phi[1].abs() < 1e-9,
            "q {q:?}: {phi:?}"
        );
    }
}

#[test]
fn huge_gear_variant_diverges_is_truncated_and_flagged() {
    let xml = PENDULUM_XML.replace("gear=\"100\"", "gear=\"1e13\"");
    let t = Task::from_xml_str(TaskKind::Pendulum, &xml, "huge-gear pendulum").unwrap();
    let push = DMatrix::from_row_slice(1, 5, &[0.0, 0.0, 0.0, 0.0, 1.0]);
    let r = &Runner::new(&t, t.default_feature_map())
        .evaluate(&push, &[1])
        .unwrap()[0];
    let d = r.diverged.as_ref().expect("diverged");
    assert_eq!(r.length, 1);
    assert!(r.truncated && !r.terminated);
    assert_eq!(d.step, 0);
    assert!(d.what.contains("qacc"), "{d:?}");
    assert!(d.message.as_deref().unwrap_or("").contains("QACC"), "{d:?}");
    // MuJoCo's default handler would have written this file into the working directory.
    assert!(!std::path::Path::new("MUJOCO_LOG.TXT").exists());
    // The environment is usable again after a reset.
    let mut env = t.make_env().unwrap();
    env.reset(3).unwrap();
    let out = env.step(&[0.0]).unwrap();
    assert!(out.diverged.is_none());
}

#[test]
fn euler_reacher_with_huge_gear_diverges_too() {
    let xml = REACHER_XML
        .replace("gear=\"200\"", "gear=\"1e14\"")
        .replace("integrator=\"RK4\"", "integrator=\"Euler\"");
    let t = Task::from_xml_str(TaskKind::Reacher, &xml, "unstable reacher").unwrap();
    let w = DMatrix::from_row_slice(2, 5, &[0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    let r = &Runner::new(&t, t.default_feature_map())
        .evaluate(&w, &[2])
        .unwrap()[0];
    assert!(
        r.diverged.is_some() && r.truncated && r.length < 50,
        "{:?}",
        r.diverged
    );
}

#[test]
fn non_finite_actions_are_errors_naming_the_step() {
    let t = reacher();
    let mut env = t.make_env().unwrap();
    env.reset(0).unwrap();
    for _ in 0..3 {
        env.step(&[0.1, -0.1]).unwrap();
    }
    match env.step(&[0.0, f64::NAN]) {
        Err(SimError::NonFiniteAction { step, index, value }) => {
            assert_eq!((step, index), (3, 1));
            assert!(value.is_nan());
        }
        other => panic!("expected NonFiniteAction, got {other:?}"),
    }
    let e = env.step(&[f64::INFINITY, 0.0]).unwrap_err().to_string();
    assert!(e.contains("step 3") && e.contains("inf"), "{e}");
    assert!(matches!(
        env.step(&[0.0]),
        Err(SimError::Dimension {
            expected: 2,
            found: 1,
            ..
        })
    ));
    // A NaN controller fails the rollout with the same error.
    let w = DMatrix::from_element(2, 5, f64::NAN);
    let e = Runner::new(&t, t.default_feature_map())
        .evaluate(&w, &[0])
        .unwrap_err();
    assert!(
        matches!(e, SimError::NonFiniteAction { step: 0, .. }),
        "{e}"
    );
}

#[test]
fn user_variants_load_from_a_path_and_bad_ones_are_explained() {
    let dir = std::env::temp_dir().join(format!("sim-envs-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let long = dir.join("long_reacher.xml");
    std::fs::write(
        &long,
        REACHER_XML.replace("pos=\"0.11 0 0\"", "pos=\"0.15 0 0\""),
    )
    .unwrap();
    let t = Task::new(TaskKind::Reacher, Some(&long)).unwrap();
    assert!(t.spec().model_origin.contains("long_reacher.xml"));
    assert_eq!(
        t.feature_map(FeatureKind::JacobianTranspose).unwrap(),
        FeatureMap::ReacherJacobian { l1: 0.1, l2: 0.15 }
    );

    let no_target = dir.join("no_target.xml");
    std::fs::write(
        &no_target,
        REACHER_XML.replace("name=\"target_x\"", "name=\"tx\""),
    )
    .unwrap();
    let e = Task::from_path(TaskKind::Reacher, &no_target)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no_target.xml") && e.contains("target_x") && e.contains("reacher"),
        "{e}"
    );

    // A pendulum model is not a reacher.
    let e = Task::from_xml_str(TaskKind::Reacher, PENDULUM_XML, "pendulum.xml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("1 actuators, expected 2"), "{e}");

    let broken = dir.join("broken.xml");
    std::fs::write(&broken, "<mujoco><worldbody><body></worldbody></mujoco>").unwrap();
    let e = Task::from_path(TaskKind::Pendulum, &broken)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("broken.xml") && e.contains("MuJoCo could not load"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();

    assert!(t.feature_map(FeatureKind::JointServo).is_ok());
    assert!(pendulum()
        .feature_map(FeatureKind::JacobianTranspose)
        .is_err());
}

#[test]
fn geoms_and_body_names_for_the_logger() {
    let t = reacher();
    let env = t.make_env().unwrap();
    let names = env.body_names();
    assert_eq!(names[0], "world");
    for n in ["body0", "body1", "fingertip", "target"] {
        assert!(names.iter().any(|x| x == n), "{n} in {names:?}");
    }
    let geoms = env.geoms();
    let target = geoms.iter().find(|g| g.name == "target").unwrap();
    assert_eq!(target.kind, sim::GeomKind::Sphere);
    assert_eq!(target.size[0], 0.009);
    assert_eq!(names[target.body], "target");
    let link = geoms.iter().find(|g| g.name == "link0").unwrap();
    assert_eq!(link.kind, sim::GeomKind::Capsule);
    // fromto 0..0.1 along x: radius 0.01, half-length 0.05, centred at x = 0.05.
    assert!((link.size[0] - 0.01).abs() < 1e-12 && (link.size[1] - 0.05).abs() < 1e-12);
    assert!((link.pos[0] - 0.05).abs() < 1e-12);
    let p = pendulum();
    let pole = p
        .model()
        .geoms()
        .into_iter()
        .find(|g| g.name == "pole")
        .unwrap();
    assert!(
        (pole.size[1] - 0.3).abs() < 1e-3,
        "pole half-length {}",
        pole.size[1]
    );
}
