//! The reach tasks: model checks with named errors, numerical IK (against the two-link
//! analytic solution and on arm7), target sampling, rewards and determinism.

use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::bench::reference_controller;
use sim::features::{reacher_ik_solutions, reacher_joint_distance2, wrap_angle};
use sim::reach::{IkOptions, Kinematics, ReachLayout};
use sim::tasks::{ARM7_XML, REACHER_XML};
use sim::{Env, Model, Runner, Task, TaskKind, Threads};

fn arm7() -> Task {
    Task::builtin(TaskKind::Arm7).unwrap()
}

/// The built-in reacher with a `fingertip` site on its fingertip body.
fn reacher_with_site() -> std::sync::Arc<Model> {
    let xml = REACHER_XML
        .replace(
            r#"<body name="fingertip" pos="0.11 0 0">"#,
            r#"<body name="fingertip" pos="0.11 0 0"><site name="fingertip" size="0.005"/>"#,
        )
        // Its target moves on slide joints, not as a mocap body: rename it out of the way.
        .replace(r#"<body name="target""#, r#"<body name="goal""#);
    Model::from_xml_str(&xml, "reacher with a tip site").unwrap()
}

fn precise() -> IkOptions {
    IkOptions {
        tolerance: 1e-10,
        max_iterations: 500,
        ..IkOptions::default()
    }
}

#[test]
fn numerical_ik_on_the_two_link_reacher_finds_the_nearest_analytic_solution() {
    let model = reacher_with_site();
    // The two arm joints are the actuated ones; the target's slide joints are not.
    let layout = ReachLayout::from_model(&model, "fingertip").unwrap();
    assert_eq!(
        layout
            .joints
            .iter()
            .map(|j| j.name.as_str())
            .collect::<Vec<_>>(),
        ["joint0", "joint1"]
    );
    let mut kin = Kinematics::new(&model, layout, precise()).unwrap();
    let qpos0 = vec![0.0; model.nq()];
    let (l1, l2) = (0.1, 0.11);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut chose = [0usize; 2];
    for case in 0..60 {
        use rand::Rng;
        let r = rng.random_range(0.05..0.19);
        let bearing = rng.random_range(-3.0..3.0);
        let target = [r * f64::cos(bearing), r * f64::sin(bearing)];
        let sols = reacher_ik_solutions(l1, l2, target);
        // Start near one of the two solutions (alternating), 0.3 rad off in each joint.
        let near = sols[case % 2];
        let q0 = [
            near[0] + rng.random_range(-0.3..0.3),
            near[1] + rng.random_range(-0.3..0.3),
        ];
        // The height of the tip (MuJoCo's z) is the arm's own: aim at it.
        let z = kin.tip_at(&qpos0, &q0).unwrap()[2];
        let ik = kin.solve(&qpos0, &q0, [target[0], target[1], z]).unwrap();
        assert!(ik.error < 1e-9, "case {case}: error {}", ik.error);
        let d: Vec<f64> = sols
            .iter()
            .map(|&s| reacher_joint_distance2(q0, s))
            .collect();
        let nearest = if d[1] < d[0] { 1 } else { 0 };
        let s = sols[nearest];
        assert!(
            wrap_angle(ik.q[0] - s[0]).abs() < 1e-6 && (ik.q[1] - s[1]).abs() < 1e-6,
            "case {case}: numerical {:?}, analytic nearest {s:?} (other {:?})",
            ik.q,
            sols[1 - nearest]
        );
        chose[nearest] += 1;
    }
    assert!(
        chose[0] > 10 && chose[1] > 10,
        "both elbows exercised: {chose:?}"
    );
}

#[test]
fn arm7_ik_reaches_targets_sampled_by_forward_kinematics() {
    use rand::Rng;
    let t = arm7();
    let layout = t.reach_layout().unwrap().clone();
    assert_eq!(layout.n(), 7);
    let mut kin = Kinematics::new(t.model(), layout.clone(), precise()).unwrap();
    let qpos0 = vec![0.0; t.model().nq()];
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let cases = 200;
    // From the episodes' start pose (qpos0 + U(±0.1)), and from random angles anywhere.
    let mut reached = [0; 2];
    for case in 0..cases {
        let aim = layout.random_angles(&mut rng);
        let target = kin.tip_at(&qpos0, &aim).unwrap();
        let from_home = case % 2 == 0;
        let q0: Vec<f64> = if from_home {
            layout
                .joints
                .iter()
                .map(|j| j.clamp(rng.random_range(-0.1..0.1)))
                .collect()
        } else {
            layout.random_angles(&mut rng)
        };
        let ik = kin.solve(&qpos0, &q0, target).unwrap();
        for (j, x) in layout.joints.iter().zip(&ik.q) {
            let (lo, hi) = j.range.unwrap();
            assert!(
                *x >= lo && *x <= hi,
                "joint {} at {x} outside [{lo}, {hi}]",
                j.name
            );
        }
        let tip = kin.tip_at(&qpos0, &ik.q).unwrap();
        let err = (0..3)
            .map(|a| (tip[a] - target[a]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!((err - ik.error).abs() < 1e-12);
        if err < 1e-6 {
            reached[usize::from(!from_home)] += 1;
        }
    }
    eprintln!(
        "reached from the start pose {}, from random angles {} (of {} each)",
        reached[0],
        reached[1],
        cases / 2
    );
    assert!(reached[0] >= 95 * cases / 200, "{reached:?}");
    assert!(reached[1] >= 80 * cases / 200, "{reached:?}");
}

#[test]
fn arm7_reset_targets_are_reachable_and_the_mocap_target_follows() {
    let t = arm7();
    assert_eq!(t.spec().obs_dim, 27);
    assert_eq!((t.spec().horizon, t.spec().frame_skip), (100, 5));
    let mut env = t.make_env().unwrap();
    let target_body = t.reach_layout().unwrap().target.unwrap().0;
    let mut poses = Vec::new();
    let mut solved = 0;
    for seed in 0..20 {
        env.reset(seed).unwrap();
        let (tip, goal) = env.reach_points().unwrap().unwrap();
        let o = env.observation().to_vec();
        assert_eq!(&o[14..17], &goal);
        for a in 0..3 {
            assert!((o[17 + a] - (tip[a] - goal[a])).abs() < 1e-12);
        }
        env.body_poses(&mut poses).unwrap();
        assert_eq!(
            poses[target_body].pos, goal,
            "the mocap target sits on the goal"
        );
        // Start pose: qpos0 plus at most 0.1 per joint.
        assert!(
            o[..7].iter().all(|q| q.abs() <= 0.1 + 1e-12),
            "{:?}",
            &o[..7]
        );
        // The servo error is the step to an IK solution: q + (q* − q) puts the tip on the goal.
        let r = t.reach_layout().unwrap().clone();
        let mut kin = Kinematics::new(t.model(), r, IkOptions::default()).unwrap();
        let q_star: Vec<f64> = (0..7).map(|k| o[k] + o[20 + k]).collect();
        let at = kin.tip_at(&[0.0; 7], &q_star).unwrap();
        let err = (0..3)
            .map(|a| (at[a] - goal[a]).powi(2))
            .sum::<f64>()
            .sqrt();
        let start = (0..3)
            .map(|a| (tip[a] - goal[a]).powi(2))
            .sum::<f64>()
            .sqrt();
        // The per-step servo IK (at most 20 steps, 1 mm) gets most of the way at once.
        assert!(
            err < 0.5 * start,
            "seed {seed}: IK target leaves the tip {err} m from the goal (start {start})"
        );
        if err <= 1e-3 + 1e-12 {
            solved += 1;
        }
    }
    assert!(solved >= 15, "{solved} of 20 reset IK solves within 1 mm");
}

#[test]
fn arm7_reward_is_minus_distance_after_the_step_minus_control_cost() {
    let t = arm7();
    let mut env = t.make_env().unwrap();
    env.reset(4).unwrap();
    let a = [0.5, -0.3, 0.2, -1.0, 0.1, 0.4, 3.0];
    for _ in 0..5 {
        let out = env.step(&a).unwrap();
        let (tip, goal) = env.reach_points().unwrap().unwrap();
        let d = (0..3)
            .map(|k| (tip[k] - goal[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        // The last component is clipped to the control range ±2.
        let cost: f64 = a.iter().map(|x: &f64| x.clamp(-2.0, 2.0).powi(2)).sum();
        assert!((out.reward - (-d - 0.1 * cost)).abs() < 1e-12);
        assert!(!out.terminated && out.diverged.is_none());
    }
}

#[test]
fn arm7_reference_servo_beats_doing_nothing_and_rollouts_do_not_depend_on_threads() {
    let t = arm7();
    let w = reference_controller(TaskKind::Arm7);
    let seeds: Vec<u64> = (0..16).collect();
    let run = |threads: usize, w: &DMatrix<f64>| {
        Runner::new(&t, t.default_feature_map())
            .threads(Threads::Count(threads))
            .evaluate(w, &seeds)
            .unwrap()
    };
    let one = run(1, &w);
    let two = run(2, &w);
    for (a, b) in one.iter().zip(&two) {
        assert_eq!(a.episode_return.to_bits(), b.episode_return.to_bits());
        assert_eq!(a.observations, b.observations);
        assert_eq!(a.length, 100);
    }
    let mean = |r: &[sim::EpisodeRecord]| r.iter().map(|e| e.episode_return).sum::<f64>() / 16.0;
    let zero = run(2, &DMatrix::zeros(7, 15));
    assert!(
        mean(&one) > mean(&zero) + 20.0,
        "{} vs {}",
        mean(&one),
        mean(&zero)
    );
}

fn reach_err(xml: &str) -> String {
    let m = Model::from_xml_str(xml, "my arm").unwrap();
    match Task::from_model_with_tip(TaskKind::Reach, m, "fingertip") {
        Ok(_) => panic!("accepted: {xml}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn reach_model_checks_name_the_missing_piece() {
    // A valid user arm: arm7 itself loads as `reach`, and with another tip site name.
    let m = Model::from_xml_str(ARM7_XML, "arm7 as a user model").unwrap();
    assert!(Task::from_model_with_tip(TaskKind::Reach, m.clone(), "fingertip").is_ok());
    let e = Task::from_model_with_tip(TaskKind::Reach, m, "gripper")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("my arm") || e.contains("arm7 as a user model"),
        "{e}"
    );
    assert!(
        e.contains("no site named 'gripper'") && e.contains("--tip-site"),
        "{e}"
    );

    let arm = |joint: &str, extra_body: &str, actuators: &str| {
        format!(
            r#"<mujoco><worldbody><body name="link">{joint}
                <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02"/>
                <site name="fingertip" pos="0.3 0 0"/></body>{extra_body}</worldbody>
                <actuator>{actuators}</actuator></mujoco>"#
        )
    };
    let hinge = r#"<joint name="j" type="hinge" axis="0 0 1" range="-1 1" limited="true"/>"#;
    let motor = r#"<motor name="m" joint="j"/>"#;
    // No actuators.
    let e = reach_err(&arm(hinge, "", ""));
    assert!(e.contains("my arm") && e.contains("no actuators"), "{e}");
    // An actuator on a ball joint.
    let e = reach_err(&arm(r#"<joint name="j" type="ball"/>"#, "", motor));
    assert!(
        e.contains("actuator 0 ('m')") && e.contains("'j'") && e.contains("ball"),
        "{e}"
    );
    // A slide joint without a range.
    let e = reach_err(&arm(
        r#"<joint name="j" type="slide" axis="1 0 0"/>"#,
        "",
        motor,
    ));
    assert!(e.contains("slide joint 'j' has no range"), "{e}");
    // A tendon actuator.
    let tendon = arm(hinge, "", r#"<motor name="m" tendon="t"/>"#).replace(
        "<actuator>",
        r#"<tendon><fixed name="t"><joint joint="j" coef="1"/></fixed></tendon><actuator>"#,
    );
    // A tendon actuator is held; with nothing else, no actuated joint moves the tip.
    let e = reach_err(&tendon);
    assert!(
        e.contains("no actuated joint moves the tip site 'fingertip'") && e.contains("joint 'j'"),
        "{e}"
    );
    // No tip site.
    let e = reach_err(&arm(hinge, "", motor).replace(r#"name="fingertip""#, r#"name="tool""#));
    assert!(e.contains("no site named 'fingertip'"), "{e}");
    // A target body that is not mocap.
    let e = reach_err(&arm(hinge, r#"<body name="target" pos="0.2 0 0"/>"#, motor));
    assert!(e.contains("body 'target' is not a mocap body"), "{e}");
    // A mocap target is fine, and so is none.
    let ok = arm(
        hinge,
        r#"<body name="target" mocap="true" pos="0.2 0 0"/>"#,
        motor,
    );
    let m = Model::from_xml_str(&ok, "ok arm").unwrap();
    let t = Task::from_model_with_tip(TaskKind::Reach, m, "fingertip").unwrap();
    assert_eq!(t.spec().obs_dim, 9);
    let mut env = t.make_env().unwrap();
    env.reset(1).unwrap();
    let out = env.step(&[0.3]).unwrap();
    assert!(out.reward.is_finite() && out.reward < 0.0);
    // The reach task has no built-in model.
    let e = Task::builtin(TaskKind::Reach).unwrap_err().to_string();
    assert!(e.contains("--model"), "{e}");
}

/// Joint-space distance.
fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn tracked_ik_is_the_nearest_solution_to_a_moving_and_to_a_resting_arm() {
    let t = arm7();
    let layout = t.reach_layout().unwrap().clone();
    let servo = IkOptions::servo();
    let mut tracked = Kinematics::new(t.model(), layout.clone(), servo).unwrap();
    let mut cold = Kinematics::new(t.model(), layout.clone(), servo).unwrap();
    assert!(tracked.own_chain());
    let actions = sim::bench::random_actions(&t, 10, 3);
    let mut env = t.make_env().unwrap();
    let (mut near_tracked, mut near_cold, mut solved, mut steps) = (0.0, 0.0, 0, 0);
    for e in 0..10 {
        env.reset(e).unwrap();
        // The same history as the environment's solver: a fresh solve at the reset state.
        tracked.forget();
        let (_, goal) = env.reach_points().unwrap().unwrap();
        let q = env.data().qpos().to_vec();
        tracked.track(&q, &q, goal).unwrap();
        for s in 0..100 {
            let a = &actions[(e as usize * 100 + s) * 7..][..7];
            env.step(a).unwrap();
            let (_, goal) = env.reach_points().unwrap().unwrap();
            let q = env.data().qpos().to_vec();
            let (q_star, err, _) = tracked.track(&q, &q, goal).unwrap();
            let q_star = q_star.to_vec();
            // What the environment observes is the same tracked solution.
            let o = env.observation();
            for k in 0..7 {
                assert!((o[20 + k] - (q_star[k] - q[k])).abs() < 1e-12);
            }
            let c = cold.solve(&q, &q, goal).unwrap();
            near_tracked += dist(&q_star, &q);
            near_cold += dist(&c.q, &q);
            solved += usize::from(err <= servo.tolerance);
            steps += 1;
        }
    }
    // Random torques swing the arm far from its target; the tracked solution still holds the
    // tolerance and is nearer to the arm than a fresh solve from the current angles.
    assert!(
        solved >= steps * 98 / 100,
        "{solved} of {steps} within 1 mm"
    );
    assert!(
        near_tracked < near_cold,
        "tracked {near_tracked} vs fresh {near_cold}"
    );

    // A resting arm: tracking slides the solution along the solution set towards the arm. The
    // component of q − q* along the set (the null space of the tip Jacobian, which vanishes at
    // the nearest solution) shrinks, and the solution ends nearer than the fresh solve it
    // started from.
    let model = t.model().clone();
    let mut data = sim::Data::new(&model).unwrap();
    let mut jac = vec![0.0; 3 * model.nv()];
    let mut along = |q: &[f64], q_star: &[f64]| {
        data.qpos_mut().copy_from_slice(q_star);
        data.kinematics_com().unwrap();
        data.jac_site(layout.tip_site, &mut jac).unwrap();
        let j = DMatrix::from_row_slice(3, 7, &jac);
        let jp = j.clone().pseudo_inverse(1e-12).unwrap();
        let null = DMatrix::identity(7, 7) - &jp * &j;
        let v = nalgebra::DVector::from_iterator(7, q.iter().zip(q_star).map(|(a, b)| a - b));
        (&null * &v).norm()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (mut along_first, mut along_last, mut d_first, mut d_last) = (0.0, 0.0, 0.0, 0.0);
    for case in 0..20 {
        let target = cold
            .tip_at(&[0.0; 7], &layout.random_angles(&mut rng))
            .unwrap();
        let q: Vec<f64> = layout.random_angles(&mut rng);
        tracked.forget();
        let (first, e0, _) = tracked.track(&q, &q, target).unwrap();
        let first = first.to_vec();
        let mut q_star = first.clone();
        let mut err = e0;
        for _ in 0..200 {
            let (s, e, _) = tracked.track(&q, &q, target).unwrap();
            q_star = s.to_vec();
            err = e;
        }
        if e0 > servo.tolerance {
            continue;
        }
        assert!(err <= servo.tolerance, "case {case}: error {err}");
        assert!(dist(&q_star, &q) <= dist(&first, &q) + 1e-12, "case {case}");
        along_first += along(&q, &first);
        along_last += along(&q, &q_star);
        d_first += dist(&first, &q);
        d_last += dist(&q_star, &q);
    }
    eprintln!(
        "resting arm: along the solution set {along_first:.3} -> {along_last:.3}, distance {d_first:.3} -> {d_last:.3} (sums)"
    );
    assert!(
        along_last < 0.25 * along_first,
        "{along_first} -> {along_last}"
    );
    assert!(d_last < d_first, "{d_first} -> {d_last}");
}
