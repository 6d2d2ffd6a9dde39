//! A logged arm7 episode read back from its MCAP file: every geom of the model is in the scene
//! at the right size and orientation, in the frame of its body, with the target; and
//! `render-scene` draws it.

mod common;

use common::{run, scratch, stderr};
use foxglove::messages as fm;
use foxglove::Decode;
use sim::{GeomKind, Task, TaskKind};

/// `render-scene LOG --episode last --out SVG`, which must succeed: its output and the SVG's
/// text.
fn render_last(log: &std::path::Path, svg: &std::path::Path) -> (std::process::Output, String) {
    let o = run(&[
        "render-scene",
        log.to_str().unwrap(),
        "--episode",
        "last",
        "--out",
        svg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(svg).unwrap();
    (o, text)
}

/// The primitives (cylinders, spheres, cubes) of every entity of `scene`.
fn primitive_count(scene: &fm::SceneUpdate) -> usize {
    scene
        .entities
        .iter()
        .map(|e| e.cylinders.len() + e.spheres.len() + e.cubes.len())
        .sum()
}

/// `v` rotated by the unit quaternion `q` (w, x, y, z).
fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let (w, u) = (q[0], [q[1], q[2], q[3]]);
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross(u, v).map(|c| 2.0 * c);
    let c = cross(u, t);
    [
        v[0] + w * t[0] + c[0],
        v[1] + w * t[1] + c[1],
        v[2] + w * t[2] + c[2],
    ]
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    (0..3).all(|k| (a[k] - b[k]).abs() <= tol)
}

fn v3(v: &Option<fm::Vector3>) -> [f64; 3] {
    let v = v.as_ref().expect("vector present");
    [v.x, v.y, v.z]
}

/// Position and (w, x, y, z) orientation of a primitive's pose.
fn pose(p: &Option<fm::Pose>) -> ([f64; 3], [f64; 4]) {
    let p = p.as_ref().expect("pose present");
    let q = p.orientation.as_ref().expect("orientation present");
    (v3(&p.position), [q.w, q.x, q.y, q.z])
}

/// The end points of a primitive's z axis (Foxglove cylinders and capsules run along z).
fn z_ends(p: &Option<fm::Pose>, height: f64) -> ([f64; 3], [f64; 3]) {
    let (c, q) = pose(p);
    let a = rotate(q, [0.0, 0.0, height / 2.0]);
    (
        [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
        [c[0] + a[0], c[1] + a[1], c[2] + a[2]],
    )
}

/// Whether the segment (a, b) is (p, q) either way round.
fn same_segment(s: ([f64; 3], [f64; 3]), p: [f64; 3], q: [f64; 3]) -> bool {
    let tol = 1e-6;
    (close(s.0, p, tol) && close(s.1, q, tol)) || (close(s.0, q, tol) && close(s.1, p, tol))
}

#[test]
fn a_logged_arm7_episode_has_every_geom_and_the_target_and_renders() {
    let dir = scratch("scene", "arm7");
    let out = dir.join("run");
    let o = run(&[
        "train",
        "--env",
        "arm7",
        "--method",
        "mc",
        "--budget",
        "10",
        "--log-every",
        "1",
        "--threads",
        "1",
        "--log-observations",
        "-q",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let log = out.join("episodes.mcap");
    let bytes = std::fs::read(&log).unwrap();

    // The first logged episode: its scene, its reset transforms and its first step.
    let mut scene = None;
    let mut reset: Option<fm::FrameTransforms> = None;
    let mut first_obs: Option<Vec<f32>> = None;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/sim/scene" if scene.is_none() => {
                scene = Some(fm::SceneUpdate::decode(&m.data[..]).unwrap())
            }
            "/sim/transforms" if reset.is_none() => {
                reset = Some(fm::FrameTransforms::decode(&m.data[..]).unwrap())
            }
            "/rl/step" if first_obs.is_none() => {
                // steps.Steps: field 7 is the observation's dimension, field 8 the packed
                // observations of every step (kept with --log-observations).
                #[derive(Clone, PartialEq, prost::Message)]
                struct Steps {
                    #[prost(uint64, tag = "7")]
                    observation_dim: u64,
                    #[prost(float, repeated, packed = "true", tag = "8")]
                    observations: Vec<f32>,
                }
                let s = <Steps as prost::Message>::decode(&m.data[..]).unwrap();
                let dim = s.observation_dim as usize;
                assert!(dim > 16 && s.observations.len() % dim == 0, "{dim}");
                first_obs = Some(s.observations[..dim].to_vec());
            }
            _ => {}
        }
    }
    let scene = scene.expect("a /sim/scene message");
    let reset = reset.expect("a /sim/transforms message");
    let obs = first_obs.expect("a /rl/step message");

    // Every geom of the model (compiled by the simulator from models/arm7.xml), in the entity
    // of its body, as the primitives of its kind, with MuJoCo's half-sizes doubled.
    let task = Task::builtin(TaskKind::Arm7).unwrap();
    let model = task.model();
    let bodies = model.body_names();
    let entity = |name: &str| {
        scene
            .entities
            .iter()
            .find(|e| e.id == name)
            .unwrap_or_else(|| panic!("no entity for body {name}"))
    };
    let geoms = model.geoms();
    assert_eq!(geoms.len(), 10, "arm7 has 10 geoms");
    let mut counts = std::collections::BTreeMap::<String, (usize, usize, usize)>::new();
    for g in &geoms {
        let body = &bodies[g.body];
        let e = entity(body);
        assert_eq!(e.frame_id, *body);
        assert!(e.frame_locked);
        let c = counts.entry(body.clone()).or_default();
        let (r, h) = (g.size[0], g.size[1]);
        match g.kind {
            GeomKind::Capsule | GeomKind::Cylinder => {
                let cyl = e
                    .cylinders
                    .iter()
                    .find(|p| close(pose(&p.pose).0, g.pos, 1e-9))
                    .unwrap_or_else(|| panic!("geom {} has no cylinder", g.name));
                let size = v3(&cyl.size);
                assert!(
                    close(size, [2.0 * r, 2.0 * r, 2.0 * h], 1e-9),
                    "{}: cylinder size {size:?}, MuJoCo radius {r} half-length {h}",
                    g.name
                );
                // Its axis is the geom's z axis, whatever the orientation.
                let want = rotate(g.quat, [0.0, 0.0, 1.0]);
                let got = rotate(pose(&cyl.pose).1, [0.0, 0.0, 1.0]);
                assert!(
                    close(got, want, 1e-9),
                    "{}: axis {got:?} vs {want:?}",
                    g.name
                );
                c.0 += 1;
                if g.kind == GeomKind::Capsule {
                    for sign in [-1.0, 1.0] {
                        let a = rotate(g.quat, [0.0, 0.0, sign * h]);
                        let centre = [g.pos[0] + a[0], g.pos[1] + a[1], g.pos[2] + a[2]];
                        assert!(
                            e.spheres
                                .iter()
                                .any(|s| close(pose(&s.pose).0, centre, 1e-9)
                                    && close(v3(&s.size), [2.0 * r; 3], 1e-9)),
                            "{}: no end sphere of diameter {} at {centre:?}",
                            g.name,
                            2.0 * r
                        );
                        c.1 += 1;
                    }
                }
            }
            GeomKind::Sphere => {
                assert!(
                    e.spheres.iter().any(|s| close(pose(&s.pose).0, g.pos, 1e-9)
                        && close(v3(&s.size), [2.0 * r; 3], 1e-9)),
                    "{}: no sphere of diameter {}",
                    g.name,
                    2.0 * r
                );
                c.1 += 1;
            }
            GeomKind::Plane => {
                assert_eq!(e.cubes.len(), 1, "{}: the floor is one slab", g.name);
                let s = v3(&e.cubes[0].size);
                assert!(close(s, [2.0, 2.0, 1e-3], 1e-9), "{}: {s:?}", g.name);
                c.2 += 1;
            }
            other => panic!("arm7 has no {other:?} geom"),
        }
    }
    // Nothing drawn twice or left over.
    for e in &scene.entities {
        let want = counts.get(&e.id).copied().unwrap_or_default();
        assert_eq!(
            (e.cylinders.len(), e.spheres.len(), e.cubes.len()),
            want,
            "entity {}",
            e.id
        );
    }

    // The MJCF's own numbers (models/arm7.xml `fromto` and `size`), in the body frames: the
    // capsules and cylinders lie where the file puts them, at its radii.
    let check = |geom: &str, from: [f64; 3], to: [f64; 3], radius: f64| {
        let g = geoms.iter().find(|g| g.name == geom).unwrap();
        let e = entity(&bodies[g.body]);
        let cyl = e
            .cylinders
            .iter()
            .find(|p| close(pose(&p.pose).0, g.pos, 1e-9))
            .unwrap();
        let size = v3(&cyl.size);
        assert!((size[0] - 2.0 * radius).abs() < 1e-9, "{geom}: {size:?}");
        let ends = z_ends(&cyl.pose, size[2]);
        assert!(same_segment(ends, from, to), "{geom}: {ends:?}");
    };
    check("torso", [0.0, 0.0, -0.12], [0.0, 0.0, 0.12], 0.08);
    check("shoulder", [0.0, -0.07, 0.0], [0.0, 0.07, 0.0], 0.07);
    check("upper_arm", [0.0; 3], [0.4, 0.0, 0.0], 0.05);
    check("elbow", [0.0, -0.05, 0.0], [0.0, 0.05, 0.0], 0.055);
    check("forearm", [0.0; 3], [0.29, 0.0, 0.0], 0.04);
    check("wrist", [0.0, -0.03, 0.0], [0.0, 0.03, 0.0], 0.03);
    check("hand", [0.0; 3], [0.08, 0.0, 0.0], 0.02);
    check("pedestal", [0.0, 0.0, -0.4], [0.0, 0.0, -0.12], 0.07);

    // The target: a sphere in its own frame, placed at the reset on the episode's goal (the
    // observation's target entries). The log rounds observations to a 2^-14 grid and poses to
    // a 2^-20 grid, so they agree to half an observation step.
    let t = entity("target");
    assert!(close(v3(&t.spheres[0].size), [0.04; 3], 1e-9));
    let tf = reset
        .transforms
        .iter()
        .find(|t| t.child_frame_id == "target")
        .expect("a transform for the target");
    let goal = [obs[14] as f64, obs[15] as f64, obs[16] as f64];
    let half_step = 0.5 * 2f64.powi(-14) + 0.5 * 2f64.powi(-20);
    assert!(
        close(v3(&tf.translation), goal, half_step),
        "{tf:?} vs {goal:?}"
    );
    // Every moving body has a transform at the reset.
    for b in &bodies[1..] {
        assert!(
            reset.transforms.iter().any(|t| &t.child_frame_id == b),
            "no reset transform for {b}"
        );
    }

    // render-scene draws it: one shape per primitive in each of the two views.
    let svg = dir.join("arm7.svg");
    let (_, text) = render_last(&log, &svg);
    let primitives = primitive_count(&scene);
    let shapes = text.matches("<polygon").count() + text.matches("<ellipse").count();
    assert_eq!(
        shapes,
        2 * primitives,
        "{shapes} shapes for {primitives} primitives"
    );
    assert!(text.contains("front (x–z") && text.contains("top (x–y"));

    // Bad input: named, non-zero, nothing written.
    let bad = dir.join("bad.svg");
    let o = run(&[
        "render-scene",
        log.to_str().unwrap(),
        "--episode",
        "500",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--episode 500"), "{}", stderr(&o));
    assert!(!bad.exists());
    let o = run(&[
        "render-scene",
        dir.join("missing.mcap").to_str().unwrap(),
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("missing.mcap"), "{}", stderr(&o));
    assert!(!bad.exists());
    // The picture never replaces its own log, however the path is spelled.
    let before = std::fs::read(&log).unwrap();
    let other = out.join("..").join("run").join("episodes.mcap");
    let o = run(&[
        "render-scene",
        log.to_str().unwrap(),
        "--out",
        other.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("is the log it would be drawn from"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read(&log).unwrap(), before, "the log was touched");
    // A folder as --out, and views too small or too large: refused, nothing left behind.
    let o = run(&[
        "render-scene",
        log.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is a folder"), "{}", stderr(&o));
    for size in ["10", "1e9", "NaN"] {
        let o = run(&[
            "render-scene",
            log.to_str().unwrap(),
            "--view-size",
            size,
            "--out",
            bad.to_str().unwrap(),
        ]);
        assert!(!o.status.success(), "--view-size {size}");
        assert!(stderr(&o).contains("--view-size"), "{}", stderr(&o));
    }
    let mut left: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(
        left,
        ["arm7.svg", "run"],
        "nothing but the picture and the run"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Trains the gripper test arm (mesh base and palm) for 10 rollouts, every episode logged, with
/// `extra` flags; returns the log's path.
fn gripper_log(name: &str, extra: &[&str]) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = scratch("scene", name);
    let out = dir.join("run");
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/arms/gripper_arm.xml");
    let mut args = vec![
        "train",
        "--env",
        "reach",
        "--model",
        model,
        "--tip-site",
        "grip_site",
        "--budget",
        "10",
        "--eval-episodes",
        "2",
        "--threshold",
        "0",
        "--log-every",
        "1",
        "--threads",
        "1",
        "-q",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    (dir, out.join("episodes.mcap"))
}

fn scenes(log: &std::path::Path) -> Vec<fm::SceneUpdate> {
    let bytes = std::fs::read(log).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/sim/scene")
        .map(|m| fm::SceneUpdate::decode(&m.data[..]).unwrap())
        .collect()
}

#[test]
fn a_mesh_arms_log_holds_its_meshes_once_as_tagged_triangle_lists_and_renders_them() {
    let (dir, log) = gripper_log("gripper-mesh", &[]);
    let scenes = scenes(&log);
    assert_eq!(scenes.len(), 1, "the scene once per log");
    let scene = &scenes[0];
    sim::init().unwrap();
    let model = sim::Model::from_xml_path(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/arms/gripper_arm.xml"
    )))
    .unwrap();
    let meshes = model.meshes();
    let geoms = model.geoms();
    for (id, geom) in [
        ("base/visual/base_mesh", "base_mesh"),
        ("hand/visual/palm_mesh", "palm_mesh"),
    ] {
        let e = scene
            .entities
            .iter()
            .find(|e| e.id == id)
            .unwrap_or_else(|| panic!("no entity {id}"));
        let g = geoms.iter().find(|g| g.name == geom).unwrap();
        let mesh = &meshes[g.mesh.unwrap()];
        assert_eq!(e.frame_id, model.body_names()[g.body]);
        assert!(e.frame_locked);
        let tag = |k: &str| {
            e.metadata
                .iter()
                .find(|kv| kv.key == k)
                .unwrap()
                .value
                .clone()
        };
        assert_eq!((tag("role"), tag("group")), ("visual".into(), "2".into()));
        assert_eq!(tag("mesh"), mesh.name);
        // The compiled mesh, as MuJoCo holds it, at the geom's pose in its body.
        assert_eq!(e.triangles.len(), 1);
        let t = &e.triangles[0];
        let (p, q) = pose(&t.pose);
        assert!(close(p, g.pos, 1e-12) && (0..4).all(|k| (q[k] - g.quat[k]).abs() < 1e-12));
        assert_eq!(t.points.len(), mesh.vertices.len());
        for (a, b) in t.points.iter().zip(&mesh.vertices) {
            assert_eq!([a.x, a.y, a.z], b.map(f64::from));
        }
        let faces: Vec<u32> = mesh.faces.iter().flatten().copied().collect();
        assert_eq!(t.indices, faces);
    }
    // The palm's collision box is a primitive of the hand, tagged as such.
    let hand = scene.entities.iter().find(|e| e.id == "hand").unwrap();
    let class = hand
        .metadata
        .iter()
        .find(|kv| kv.key == "class:palm_box")
        .unwrap();
    assert_eq!(class.value, "group 3, collision");

    // render-scene draws every triangle in both views.
    let svg = dir.join("gripper.svg");
    let (o, text) = render_last(&log, &svg);
    let primitives = primitive_count(scene);
    let triangles: usize = meshes.iter().map(|m| m.faces.len()).sum();
    assert_eq!(triangles, 32 + 12);
    let shapes = text.matches("<polygon").count() + text.matches("<ellipse").count();
    assert_eq!(shapes, 2 * (primitives + triangles));
    let said = String::from_utf8_lossy(&o.stdout).to_string() + &stderr(&o);
    assert!(said.contains("2 meshes (44 triangles)"), "{said}");

    // --log-primitives-only: the same run without the meshes; the log differs by them only,
    // once (the steps are the same).
    let (plain_dir, plain) = gripper_log("gripper-plain", &["--log-primitives-only"]);
    let plain_scenes = self::scenes(&plain);
    assert_eq!(plain_scenes.len(), 1);
    assert!(plain_scenes[0]
        .entities
        .iter()
        .all(|e| e.triangles.is_empty()));
    assert_eq!(plain_scenes[0].entities.len(), model.body_names().len());
    let (a, b) = (
        std::fs::metadata(&log).unwrap().len(),
        std::fs::metadata(&plain).unwrap().len(),
    );
    assert!(b < a && a - b < 4096, "{a} bytes with meshes, {b} without");
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&plain_dir).unwrap();
}
