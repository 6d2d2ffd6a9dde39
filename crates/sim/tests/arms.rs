//! The reach task on the three test arms of `models/arms/` (torque motors with gravity,
//! position servos, servos with a tendon-driven gripper and meshes) and the variant written
//! for current MuJoCo: how each is read, started, driven, scored, and what is refused.

use std::path::{Path, PathBuf};

use sim::arm::{ActuatorKind, GAP_FRACTION};
use sim::reach::{ReachLayout, ReachOptions};
use sim::{Env, Model, Task, TaskKind};

fn arm(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models/arms")
        .join(file)
}

fn options(tip: &str) -> ReachOptions {
    ReachOptions {
        user: true,
        ..ReachOptions::raw(tip)
    }
}

fn task(file: &str, tip: &str) -> Task {
    sim::init().unwrap();
    Task::with_reach_options(TaskKind::Reach, Some(&arm(file)), &options(tip), false).unwrap()
}

const ARMS: [(&str, &str); 3] = [
    ("torque_arm.xml", "attachment_site"),
    ("servo_arm.xml", "fingertip"),
    ("gripper_arm.xml", "grip_site"),
];

#[test]
fn each_test_arm_is_read_as_its_kind_with_the_gripper_held() {
    let t = task("torque_arm.xml", "attachment_site");
    let r = t.reach_layout().unwrap();
    assert_eq!(r.n(), 5);
    assert!(r.drive.iter().all(|d| d.kind == ActuatorKind::Motor));
    // Normalised actions: a = ±1 spans each motor's own torque range.
    let halves: Vec<f64> = r.drive.iter().map(|d| d.half).collect();
    assert_eq!(halves, [80.0, 150.0, 80.0, 20.0, 10.0]);
    assert_eq!(t.spec().action_low, vec![-1.0; 5]);
    assert!(r.held.is_empty() && r.gravity_comp);
    assert_eq!(r.keyframe.as_ref().unwrap().name, "home");

    let t = task("servo_arm.xml", "fingertip");
    let r = t.reach_layout().unwrap();
    let kps: Vec<ActuatorKind> = r.drive.iter().map(|d| d.kind).collect();
    assert_eq!(kps[0], ActuatorKind::Servo { kp: 2000.0 });
    assert_eq!(kps[5], ActuatorKind::Servo { kp: 500.0 });

    let t = task("gripper_arm.xml", "grip_site");
    let r = t.reach_layout().unwrap();
    assert_eq!(t.spec().act_dim, 4, "the gripper is not part of the arm");
    let names: Vec<&str> = r.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["yaw", "shoulder", "elbow", "wrist"]);
    assert_eq!(r.held.len(), 1);
    assert_eq!(r.held[0].name, "actuator 4 ('gripper')");
    assert_eq!(r.held[0].ctrl, 0.02, "held at the keyframe's control");
    assert!(r.held[0].why.contains("tendon 'grip'"), "{}", r.held[0].why);
    let report = r.describe().join("\n");
    assert!(report.contains("held: actuator 4 ('gripper')") && report.contains("keyframe 'home'"));
    // The held control is applied: after some steps the fingers sit at 0.02 m.
    let mut env = t.make_env().unwrap();
    env.reset(3).unwrap();
    for _ in 0..50 {
        env.step(&[0.0; 4]).unwrap();
    }
    let m = t.model();
    let f = m.jnt_qposadr(m.name2id(sim::mj::ObjType::Joint, "finger_left").unwrap());
    assert!((env.data().ctrl()[4] - 0.02).abs() < 1e-12);
    assert!(
        (env.data().qpos()[f] - 0.02).abs() < 2e-3,
        "{}",
        env.data().qpos()[f]
    );
}

/// arm7's model with its `fingertip` site moved by `edit`.
fn arm7_with(edit: impl Fn(&str) -> String) -> String {
    let xml = sim::tasks::ARM7_XML.replace("<site name=\"fingertip\"", "<site name=\"old_tip\"");
    edit(&xml)
}

#[test]
fn a_tip_site_that_no_actuated_joint_moves_is_refused() {
    sim::init().unwrap();
    let cases = [
        (
            "world body",
            arm7_with(|x| x.replacen("<worldbody>", "<worldbody><site name=\"fingertip\"/>", 1)),
            "on the world body",
        ),
        (
            "body without joints",
            arm7_with(|x| {
                x.replacen(
                    "<worldbody>",
                    "<worldbody><body name=\"post\" pos=\"1 0 0\"><geom size=\"0.01\"/><site name=\"fingertip\"/></body>",
                    1,
                )
            }),
            "no body between it and the world has a joint",
        ),
        (
            "mocap body",
            arm7_with(|x| {
                x.replacen(
                    "<body name=\"target\" mocap=\"true\" pos=\"0.5 0 0\">",
                    "<body name=\"target\" mocap=\"true\" pos=\"0.5 0 0\"><site name=\"fingertip\"/>",
                    1,
                )
            }),
            "a mocap body",
        ),
    ];
    for (what, xml, says) in cases {
        for kind in [TaskKind::Arm7, TaskKind::Reach] {
            let err = Task::from_xml_str(kind, &xml, what)
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("no actuated joint moves the tip site 'fingertip'")
                    && err.contains(says),
                "{what} ({kind}): {err}"
            );
        }
    }
    // Joints on the way, none actuated.
    let xml = r#"<mujoco><worldbody><body><joint name="free_swing" axis="0 1 0"/>
      <geom size="0.05"/><site name="fingertip" pos="0 0 0.3"/></body>
      <body pos="1 0 0"><joint name="other" axis="0 1 0"/><geom size="0.05"/></body></worldbody>
      <actuator><motor joint="other"/></actuator></mujoco>"#;
    let err = Task::from_xml_str(TaskKind::Reach, xml, "unactuated")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no actuator drives the joints") && err.contains("'free_swing'"),
        "{err}"
    );
}

#[test]
fn arm_joints_choose_the_arm_and_name_what_is_wrong() {
    sim::init().unwrap();
    let model = Model::from_xml_path(&arm("torque_arm.xml")).unwrap();
    let with = |names: &[&str]| {
        ReachLayout::from_model_with(
            &model,
            &ReachOptions {
                arm_joints: Some(names.iter().map(|s| s.to_string()).collect()),
                ..options("attachment_site")
            },
        )
    };
    let r = with(&["shoulder", "yaw", "elbow"]).unwrap();
    let names: Vec<&str> = r.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["yaw", "shoulder", "elbow"], "in actuator order");
    assert_eq!(r.held.len(), 2);
    assert!(r
        .held
        .iter()
        .all(|h| h.why.contains("not named in --arm-joints")));
    // The torque arm's keyframe has no ctrl: held at 0.
    assert!(r.held.iter().all(|h| h.ctrl == 0.0));
    let err = with(&["yaw", "hip"]).unwrap_err();
    assert!(err.contains("no joint named 'hip'"), "{err}");
    let gripper = Model::from_xml_path(&arm("gripper_arm.xml")).unwrap();
    let err = ReachLayout::from_model_with(
        &gripper,
        &ReachOptions {
            arm_joints: Some(vec!["yaw".into(), "finger_left".into()]),
            ..options("grip_site")
        },
    )
    .unwrap_err();
    assert!(
        err.contains("'finger_left'") && err.contains("does not move the tip site"),
        "{err}"
    );
}

#[test]
fn episodes_start_at_the_keyframe_plus_the_tasks_noise() {
    let t = task("gripper_arm.xml", "grip_site");
    let key = t.reach_layout().unwrap().keyframe.clone().unwrap();
    let mut env = t.make_env().unwrap();
    let r = t.reach_layout().unwrap().clone();
    let mut moved = 0.0f64;
    for seed in 0..20 {
        env.reset(seed).unwrap();
        let q = env.data().qpos();
        for j in &r.joints {
            let d = (q[j.qadr] - key.qpos[j.qadr]).abs();
            assert!(d <= 0.1 + 1e-12, "seed {seed} joint {}: {d}", j.name);
            moved = moved.max(d);
        }
        // The fingers (not part of the arm) start exactly at the keyframe.
        assert_eq!(q[4], key.qpos[4]);
    }
    assert!(moved > 0.05, "the noise is there: {moved}");
    // --keyframe names another one, or an error lists what there is.
    sim::init().unwrap();
    let err = Task::with_reach_options(
        TaskKind::Reach,
        Some(&arm("gripper_arm.xml")),
        &ReachOptions {
            keyframe: Some("ready".into()),
            ..options("grip_site")
        },
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("no keyframe named 'ready'") && err.contains("home"),
        "{err}"
    );
}

#[test]
fn a_zero_action_holds_each_arm_where_it_is() {
    for (file, tip) in ARMS {
        let t = task(file, tip);
        let r = t.reach_layout().unwrap().clone();
        let mut env = t.make_env().unwrap();
        env.reset(1).unwrap();
        let q0: Vec<f64> = r.joints.iter().map(|j| env.data().qpos()[j.qadr]).collect();
        for _ in 0..100 {
            env.step(&vec![0.0; r.n()]).unwrap();
        }
        for (k, j) in r.joints.iter().enumerate() {
            let d = (env.data().qpos()[j.qadr] - q0[k]).abs();
            assert!(
                d < 0.05,
                "{file}: joint {} drifted {d} rad under gravity",
                j.name
            );
        }
    }
}

#[test]
fn the_action_penalty_is_on_the_normalised_action() {
    for (file, tip) in ARMS {
        let t = task(file, tip);
        let n = t.spec().act_dim;
        let mut env = t.make_env().unwrap();
        env.reset(2).unwrap();
        let a: Vec<f64> = (0..n).map(|k| 0.3 - 0.1 * k as f64).collect();
        // Clipped to [-1, 1] first.
        let mut big = a.clone();
        big[0] = 7.0;
        let out = env.step(&big).unwrap();
        let (tip_pos, goal) = env.reach_points().unwrap().unwrap();
        let d = (0..3)
            .map(|i| (tip_pos[i] - goal[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let mut want: f64 = a.iter().skip(1).map(|x| x * x).sum();
        want += 1.0;
        let penalty = -out.reward - d;
        assert!(
            (penalty - 0.1 * want).abs() < 1e-9,
            "{file}: penalty {penalty}, want {}",
            0.1 * want
        );
    }
}

#[test]
fn the_reference_controller_sets_a_threshold_between_it_and_doing_nothing() {
    for (file, tip) in ARMS {
        let t = task(file, tip);
        let s = t.reference_scores().unwrap().unwrap();
        assert!(
            s.reference_return > s.zero_return + 30.0,
            "{file}: reference {} against doing nothing {}",
            s.reference_return,
            s.zero_return
        );
        let want = s.zero_return + GAP_FRACTION * (s.reference_return - s.zero_return);
        assert_eq!(s.threshold, want);
        assert!(s.target_draws >= s.starts && s.rejected_draws < s.target_draws);
        // Deterministic.
        assert_eq!(t.reference_scores().unwrap().unwrap(), s);
    }
    // The built-in tasks have theirs already.
    assert!(Task::builtin(TaskKind::Arm7)
        .unwrap()
        .reference_scores()
        .unwrap()
        .is_none());
}

#[test]
fn targets_are_above_the_floor_and_not_in_collision() {
    // The servo arm's long links reach the floor and fold onto the base: many draws are
    // rejected, and every target kept is above the floor.
    let t = task("servo_arm.xml", "fingertip");
    let mut env = t.make_env().unwrap();
    let mut lowest = f64::INFINITY;
    for seed in 0..40 {
        env.reset(seed).unwrap();
        let (_, goal) = env.reach_points().unwrap().unwrap();
        lowest = lowest.min(goal[2]);
    }
    let (draws, rejected) = env.target_draws();
    assert!(lowest > 0.0, "{lowest}");
    assert!(rejected > 0 && draws > 40, "{rejected} of {draws}");
    // arm7 keeps Gymnasium's sampling (no check, so its results are unchanged).
    let t7 = Task::builtin(TaskKind::Arm7).unwrap();
    assert!(t7.reach_layout().unwrap().target_check.is_none());
}

#[test]
fn files_for_current_mujoco_are_refused_with_the_equivalent_or_rewritten_with_compat() {
    sim::init().unwrap();
    let path = arm("servo_arm_current.xml");
    let err = Task::with_reach_options(TaskKind::Reach, Some(&path), &options("fingertip"), false)
        .unwrap_err()
        .to_string();
    for want in [
        "servo_arm_current.xml",
        "implicitfast",
        "integrator=\"implicit\"",
        "kv=\"60\"",
        "biasprm=\"0 -KP -KV\"",
        "--compat",
    ] {
        assert!(err.contains(want), "missing {want}: {err}");
    }
    let t = Task::with_reach_options(TaskKind::Reach, Some(&path), &options("fingertip"), true)
        .unwrap();
    let rw: Vec<String> = t.rewrites().iter().map(|r| r.to_string()).collect();
    assert_eq!(rw.len(), 7, "{rw:?}");
    assert!(rw[0].contains("integrator=\"implicit\""));
    assert!(rw[1].contains("biasprm=\"0 -2000 -60\""), "{}", rw[1]);
    // The rewritten servos' velocity term does what the 2.2 file's joint damping does under
    // the implicit integrator: the scores agree to 1e-5 (the two terms enter the implicit
    // step by different routes).
    let a = t.reference_scores().unwrap().unwrap();
    let b = task("servo_arm.xml", "fingertip")
        .reference_scores()
        .unwrap()
        .unwrap();
    assert!(
        (a.reference_return - b.reference_return).abs() < 1e-4 * b.reference_return.abs(),
        "{a:?} {b:?}"
    );
    assert!(
        (a.zero_return - b.zero_return).abs() < 1e-6 * b.zero_return.abs(),
        "{a:?} {b:?}"
    );
    // A file without such attributes has no rewrites, with or without --compat.
    let t = Task::with_reach_options(
        TaskKind::Reach,
        Some(&arm("servo_arm.xml")),
        &options("fingertip"),
        true,
    )
    .unwrap();
    assert!(t.rewrites().is_empty());
}

/// The OBJ's vertices (`v x y z` lines), as written by scripts/gen-arm-meshes.py.
fn obj_vertices(file: &str) -> Vec<[f64; 3]> {
    let text = std::fs::read_to_string(arm("meshes").join(file)).unwrap();
    text.lines()
        .filter_map(|l| l.strip_prefix("v "))
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect()
}

/// (min, max) per axis.
fn extent(pts: &[[f64; 3]]) -> [(f64, f64); 3] {
    let mut e = [(f64::INFINITY, f64::NEG_INFINITY); 3];
    for p in pts {
        for (ek, pk) in e.iter_mut().zip(p) {
            *ek = (ek.0.min(*pk), ek.1.max(*pk));
        }
    }
    e
}

fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let (w, u) = (q[0], [q[1], q[2], q[3]]);
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let uv = cross(u, v);
    let uuv = cross(u, uv);
    [0, 1, 2].map(|i| v[i] + 2.0 * (w * uv[i] + uuv[i]))
}

#[test]
fn mesh_geoms_carry_the_compiled_mesh_and_its_groups() {
    sim::init().unwrap();
    let m = Model::from_xml_path(&arm("gripper_arm.xml")).unwrap();
    let meshes = m.meshes();
    let geoms = m.geoms();
    for (geom, file, faces) in [("base_mesh", "base.obj", 32), ("palm_mesh", "palm.obj", 12)] {
        let g = geoms.iter().find(|g| g.name == geom).unwrap();
        assert_eq!(g.kind, sim::GeomKind::Mesh);
        let mesh = &meshes[g.mesh.unwrap()];
        assert_eq!(mesh.name, file.trim_end_matches(".obj"));
        assert_eq!(mesh.faces.len(), faces, "{geom}");
        let nv = mesh.vertices.len();
        assert!(
            mesh.faces.iter().flatten().all(|&i| (i as usize) < nv),
            "{geom}"
        );
        // The visual class: group 2, no collisions.
        assert_eq!((g.group, g.collides()), (2, false), "{geom}");
        // MuJoCo moved the mesh onto its centroid, so its vertices alone are not the file's;
        // placed by the geom's pos and quat in the body they are, to float precision.
        let file_extent = extent(&obj_vertices(file));
        let raw: Vec<[f64; 3]> = mesh.vertices.iter().map(|v| v.map(f64::from)).collect();
        let raw_extent = extent(&raw);
        assert!(
            (0..3).any(|k| (raw_extent[k].0 - file_extent[k].0).abs() > 1e-3),
            "{geom}: {raw_extent:?} is already the file's {file_extent:?}"
        );
        let placed: Vec<[f64; 3]> = raw
            .iter()
            .map(|&v| {
                let r = rotate(g.quat, v);
                [0, 1, 2].map(|k| g.pos[k] + r[k])
            })
            .collect();
        let placed_extent = extent(&placed);
        for (p, f) in placed_extent.iter().zip(&file_extent) {
            assert!(
                (p.0 - f.0).abs() < 1e-5 && (p.1 - f.1).abs() < 1e-5,
                "{geom}: {placed_extent:?} vs {file_extent:?}"
            );
        }
    }
    // The palm's collision box: group 3, collides.
    let b = geoms.iter().find(|g| g.name == "palm_box").unwrap();
    assert_eq!((b.group, b.collides(), b.mesh), (3, true, None));
}
