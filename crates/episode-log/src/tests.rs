//! Round-trip tests: write logs with synthetic scenes, read them back with the `mcap` crate.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

use super::messages::rotate;
use super::*;

/// Step-record fields a test without joints leaves empty.
const NO_JOINTS: StepRecord<'static> = StepRecord {
    t: 0,
    observation: &[],
    action: &[],
    reward: 0.0,
    poses: &[],
    joint_positions: &[],
    joint_velocities: &[],
    joint_efforts: &[],
};

/// Test-side protobuf mirrors of the derived `/rl` and `/train` messages (field numbers follow
/// declaration order), to decode what the logger wrote.
pub(crate) mod pb {
    /// `/rl/step` of [`crate::LogFormat::Packed`]: its repeated fields are packed.
    #[derive(Clone, PartialEq, prost::Message, serde::Serialize)]
    pub struct Steps {
        #[prost(uint64, tag = "1")]
        pub episode: u64,
        #[prost(uint64, tag = "2")]
        pub length: u64,
        #[prost(uint64, tag = "3")]
        pub dt_ns: u64,
        #[prost(uint64, tag = "4")]
        pub action_dim: u64,
        #[prost(float, repeated, packed = "true", tag = "5")]
        pub actions: Vec<f32>,
        #[prost(double, repeated, packed = "true", tag = "6")]
        pub rewards: Vec<f64>,
        #[prost(uint64, tag = "7")]
        pub observation_dim: u64,
        #[prost(float, repeated, packed = "true", tag = "8")]
        pub observations: Vec<f32>,
    }
    /// `/rl/step` of [`crate::LogFormat::PerStep`].
    #[derive(Clone, PartialEq, prost::Message, serde::Serialize)]
    pub struct Step {
        #[prost(uint64, tag = "1")]
        pub episode: u64,
        #[prost(uint64, tag = "2")]
        pub t: u64,
        #[prost(float, repeated, packed = "false", tag = "3")]
        pub observation: Vec<f32>,
        #[prost(float, repeated, packed = "false", tag = "4")]
        pub action: Vec<f32>,
        #[prost(double, tag = "5")]
        pub reward: f64,
    }
    #[derive(Clone, PartialEq, prost::Message, serde::Serialize)]
    pub struct Episode {
        #[prost(uint64, tag = "1")]
        pub episode: u64,
        #[prost(uint64, tag = "2")]
        pub iteration: u64,
        #[prost(double, tag = "3")]
        pub episode_return: f64,
        #[prost(uint64, tag = "4")]
        pub length: u64,
        #[prost(bool, tag = "5")]
        pub terminated: bool,
        #[prost(bool, tag = "6")]
        pub truncated: bool,
        #[prost(bool, tag = "7")]
        pub diverged: bool,
        #[prost(bool, tag = "8")]
        pub active_pick: bool,
    }
    #[derive(Clone, PartialEq, prost::Message, serde::Serialize)]
    pub struct Iteration {
        #[prost(uint64, tag = "1")]
        pub iteration: u64,
        #[prost(uint64, tag = "2")]
        pub rollouts: u64,
        #[prost(double, optional, tag = "3")]
        pub eval_return: Option<f64>,
        #[prost(double, tag = "4")]
        pub grad_norm: f64,
        #[prost(double, optional, tag = "5")]
        pub bq_variance: Option<f64>,
    }
}

/// Decodes a payload of `topic` into JSON for inspection.
pub(crate) fn decode(topic: &str, data: &[u8]) -> Value {
    use foxglove::messages as fm;
    use foxglove::Decode;
    fn j<T: serde::Serialize>(x: T) -> Value {
        serde_json::to_value(x).unwrap()
    }
    match topic {
        TOPIC_TRANSFORMS => j(fm::FrameTransforms::decode(data).unwrap()),
        TOPIC_SCENE => j(fm::SceneUpdate::decode(data).unwrap()),
        TOPIC_JOINTS => j(fm::JointStates::decode(data).unwrap()),
        TOPIC_LOG => j(fm::Log::decode(data).unwrap()),
        TOPIC_STEP => j(<pb::Steps as prost::Message>::decode(data).unwrap()),
        TOPIC_EPISODE => j(<pb::Episode as prost::Message>::decode(data).unwrap()),
        TOPIC_ITERATION => j(<pb::Iteration as prost::Message>::decode(data).unwrap()),
        other => panic!("unexpected topic {other}"),
    }
}

const IDENTITY: Pose = Pose {
    pos: [0.0; 3],
    quat: [1.0, 0.0, 0.0, 0.0],
};

/// A fresh, empty folder for one test.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("offbpg-mcap-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    fn path(&self) -> &Path {
        &self.0
    }
    fn entries(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

const DT: u64 = 20_000_000; // 20 ms
const GAP: u64 = 200_000_000;

fn quat_z(angle: f64) -> [f64; 4] {
    [(angle / 2.0).cos(), 0.0, 0.0, (angle / 2.0).sin()]
}

/// `world` (a floor plane and a box) plus two bodies: an arm (capsule along x) and a target (sphere).
fn two_body_scene() -> Scene {
    // Capsule along local x: rotate the geom's z axis onto x (90° about y).
    let s = std::f64::consts::FRAC_1_SQRT_2;
    Scene {
        joints: Vec::new(),
        parents: Vec::new(),
        fixed: Vec::new(),
        meshes: Vec::new(),
        bodies: vec!["world".into(), "arm".into(), "target".into()],
        geoms: vec![
            Geom {
                name: "floor".into(),
                body: 0,
                kind: GeomKind::Plane,
                size: [1.0, 0.0, 0.1],
                pos: [0.0; 3],
                quat: [1.0, 0.0, 0.0, 0.0],
                rgba: [0.9, 0.9, 0.9, 1.0],
                group: 0,
                contype: 1,
                conaffinity: 1,
                mesh: None,
            },
            Geom {
                name: "post".into(),
                body: 0,
                kind: GeomKind::Box,
                size: [0.01, 0.02, 0.03],
                pos: [0.0, 0.0, 0.03],
                quat: [1.0, 0.0, 0.0, 0.0],
                rgba: [0.2, 0.2, 0.2, 1.0],
                group: 0,
                contype: 1,
                conaffinity: 1,
                mesh: None,
            },
            Geom {
                name: "link".into(),
                body: 1,
                kind: GeomKind::Capsule,
                size: [0.01, 0.05, 0.0],
                pos: [0.05, 0.0, 0.0],
                quat: [s, 0.0, s, 0.0],
                rgba: [0.0, 0.4, 0.6, 1.0],
                group: 0,
                contype: 1,
                conaffinity: 1,
                mesh: None,
            },
            Geom {
                name: "".into(),
                body: 1,
                kind: GeomKind::Cylinder,
                size: [0.02, 0.01, 0.0],
                pos: [0.0; 3],
                quat: [1.0, 0.0, 0.0, 0.0],
                rgba: [0.5, 0.5, 0.5, 1.0],
                group: 0,
                contype: 1,
                conaffinity: 1,
                mesh: None,
            },
            Geom {
                name: "target".into(),
                body: 2,
                kind: GeomKind::Sphere,
                size: [0.009, 0.0, 0.0],
                pos: [0.0; 3],
                quat: [1.0, 0.0, 0.0, 0.0],
                rgba: [0.9, 0.2, 0.2, 1.0],
                group: 0,
                contype: 1,
                conaffinity: 1,
                mesh: None,
            },
        ],
    }
}

fn poses(episode: u64, t: usize) -> Vec<Pose> {
    let a = 0.1 * t as f64 + episode as f64;
    vec![
        IDENTITY,
        Pose {
            pos: [0.0, 0.0, 0.01],
            quat: quat_z(a),
        },
        Pose {
            pos: [0.1 + 0.01 * episode as f64, -0.05, 0.01],
            quat: [1.0, 0.0, 0.0, 0.0],
        },
    ]
}

fn config(log_every: u64) -> McapLogConfig {
    let mut cfg = McapLogConfig::new(DT);
    cfg.log_every = log_every;
    // Poses at every step (the rate's own test sets another).
    cfg.step_every = 1;
    cfg.episode_gap_ns = GAP;
    cfg.metadata = BTreeMap::from([
        ("env".to_string(), "reacher".to_string()),
        ("seed".to_string(), "7".to_string()),
    ]);
    cfg
}

fn summary(episode: u64, length: usize) -> EpisodeSummary {
    EpisodeSummary {
        episode,
        iteration: episode / 2,
        ret: -(episode as f64) - 0.5,
        length,
        terminated: false,
        truncated: true,
        diverged: false,
        active_pick: episode % 2 == 1,
    }
}

/// `episodes` episodes of `len` steps, an iteration summary after every odd episode and one
/// warning.
fn write_log(path: &Path, log_every: u64, episodes: u64, len: usize) -> McapLogStats {
    let scene = two_body_scene();
    let mut log = McapLogger::create(path, config(log_every)).unwrap();
    for e in 0..episodes {
        let logged = log.begin_episode(e, &scene, Some(&poses(e, 0))).unwrap();
        assert_eq!(logged, e % log_every == 0);
        for t in 0..len {
            let obs = [t as f64, e as f64, 0.25];
            let act = [0.5, -0.5];
            log.step(&StepRecord {
                t,
                observation: &obs,
                action: &act,
                reward: -0.1 * t as f64,
                poses: &poses(e, t + 1),
                ..NO_JOINTS
            })
            .unwrap();
        }
        log.end_episode(&summary(e, len)).unwrap();
        if e % 2 == 1 {
            log.log_iteration(&IterationSummary {
                iteration: e / 2,
                rollouts: e + 1,
                eval_return: (e % 4 == 1).then_some(-3.0),
                grad_norm: 1.5,
                bq_variance: Some(0.25),
            })
            .unwrap();
        }
    }
    log.warn("synthetic warning").unwrap();
    assert!(log.partial_path().exists());
    assert!(!path.exists(), "final name appears only after finish");
    log.finish().unwrap()
}

struct Msg {
    topic: String,
    log_time: u64,
    publish_time: u64,
    json: Value,
}

fn read_messages(bytes: &[u8]) -> Vec<Msg> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            Msg {
                topic: m.channel.topic.clone(),
                log_time: m.log_time,
                publish_time: m.publish_time,
                json: decode(&m.channel.topic, &m.data),
            }
        })
        .collect()
}

fn ns_of(time: &Value) -> u64 {
    time["sec"].as_u64().unwrap() * 1_000_000_000 + time["nsec"].as_u64().unwrap()
}

fn count(msgs: &[Msg], topic: &str) -> usize {
    msgs.iter().filter(|m| m.topic == topic).count()
}

#[test]
fn channels_schemas_summary_indexes_and_metadata() {
    let dir = TempDir::new("structure");
    let path = dir.path().join("episodes.mcap");
    let stats = write_log(&path, 2, 5, 7);
    assert_eq!(dir.entries(), vec!["episodes.mcap"]);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(stats.bytes, bytes.len() as u64);

    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary section");
    let mut topics: BTreeMap<String, (String, String, String)> = BTreeMap::new();
    for c in summary.channels.values() {
        let s = c.schema.as_ref().expect("every channel has a schema");
        topics.insert(
            c.topic.clone(),
            (
                s.name.clone(),
                s.encoding.clone(),
                c.message_encoding.clone(),
            ),
        );
    }
    let expect = |schema: &str| {
        (
            schema.to_string(),
            "protobuf".to_string(),
            "protobuf".to_string(),
        )
    };
    let want = BTreeMap::from([
        (
            "/sim/transforms".to_string(),
            expect("foxglove.FrameTransforms"),
        ),
        ("/sim/scene".to_string(), expect("foxglove.SceneUpdate")),
        ("/rl/step".to_string(), expect("steps.Steps")),
        ("/rl/episode".to_string(), expect("episode.Episode")),
        (
            "/train/iteration".to_string(),
            expect("iteration.Iteration"),
        ),
        ("/log".to_string(), expect("foxglove.Log")),
    ]);
    assert_eq!(topics, want);

    // Summary: statistics, chunk indexes, metadata index; message indexes in the data section.
    let st = summary.stats.as_ref().expect("statistics record");
    assert!(!summary.chunk_indexes.is_empty());
    let md_index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "config")
        .expect("config metadata indexed");
    let md = mcap::read::metadata(&bytes, md_index).unwrap();
    assert_eq!(md.metadata, config(1).metadata);
    let mut message_indexes = 0;
    let mut footer_summary_start = 0;
    for r in mcap::read::LinearReader::new(&bytes).unwrap() {
        match r.unwrap() {
            Record::MessageIndex(_) => message_indexes += 1,
            Record::Footer(f) => footer_summary_start = f.summary_start,
            _ => {}
        }
    }
    assert!(
        message_indexes >= 6,
        "one message index per channel per chunk"
    );
    assert!(footer_summary_start > 0);

    // Counts: episodes 0, 2, 4 logged (log_every 2); 7 steps + reset pose each.
    let msgs = read_messages(&bytes);
    assert_eq!(count(&msgs, TOPIC_TRANSFORMS), 3 * 8);
    assert_eq!(count(&msgs, TOPIC_SCENE), 1, "the scene once per log");
    assert_eq!(count(&msgs, TOPIC_STEP), 3, "one per logged episode");
    assert_eq!(count(&msgs, TOPIC_EPISODE), 5);
    assert_eq!(count(&msgs, TOPIC_ITERATION), 2);
    assert_eq!(count(&msgs, TOPIC_LOG), 1);
    assert_eq!(st.message_count, msgs.len() as u64);
    assert_eq!(stats.messages[TOPIC_STEP], 3);
    assert_eq!((stats.episodes, stats.episodes_with_steps), (5, 3));
    let episodes: Vec<u64> = msgs
        .iter()
        .filter(|m| m.topic == TOPIC_STEP)
        .map(|m| m.json["episode"].as_u64().unwrap())
        .collect();
    assert!(episodes.iter().all(|e| e % 2 == 0));
}

#[test]
fn one_clock_episodes_end_to_end() {
    let dir = TempDir::new("clock");
    let path = dir.path().join("e.mcap");
    let (n, len) = (4u64, 5usize);
    write_log(&path, 1, n, len);
    let msgs = read_messages(&std::fs::read(&path).unwrap());
    // Log times never decrease, and publish time is the same clock.
    assert!(msgs.windows(2).all(|w| w[0].log_time <= w[1].log_time));
    assert!(msgs.iter().all(|m| m.publish_time == m.log_time));
    let period = len as u64 * DT + GAP;
    for m in &msgs {
        match m.topic.as_str() {
            TOPIC_TRANSFORMS => {
                for tf in m.json["transforms"].as_array().unwrap() {
                    assert_eq!(ns_of(&tf["timestamp"]), m.log_time);
                }
            }
            TOPIC_SCENE => {
                let e = m.log_time / period;
                assert_eq!(m.log_time, e * period, "scene at the episode's start");
                for ent in m.json["entities"].as_array().unwrap() {
                    assert_eq!(ns_of(&ent["timestamp"]), m.log_time);
                }
            }
            TOPIC_LOG => assert_eq!(ns_of(&m.json["timestamp"]), m.log_time),
            TOPIC_STEP => {
                let e = m.json["episode"].as_u64().unwrap();
                assert_eq!(m.json["length"].as_u64(), Some(len as u64));
                assert_eq!(m.json["dt_ns"].as_u64(), Some(DT));
                assert_eq!(m.log_time, e * period + len as u64 * DT, "at the last step");
            }
            TOPIC_EPISODE => {
                let e = m.json["episode"].as_u64().unwrap();
                assert_eq!(m.log_time, e * period + len as u64 * DT);
            }
            _ => {}
        }
    }
}

#[test]
fn quaternions_are_reordered_to_xyzw() {
    assert_eq!(foxglove_quat([1.0, 2.0, 3.0, 4.0]), [2.0, 3.0, 4.0, 1.0]);
    let dir = TempDir::new("quat");
    let path = dir.path().join("e.mcap");
    write_log(&path, 1, 2, 3);
    let msgs = read_messages(&std::fs::read(&path).unwrap());
    let tf = msgs
        .iter()
        .filter(|m| m.topic == TOPIC_TRANSFORMS)
        .nth(2)
        .unwrap(); // episode 0, after step 1
    let arr = tf.json["transforms"].as_array().unwrap();
    assert_eq!(
        arr.len(),
        1,
        "world gets no transform, and the target, which has not moved, is not sent again"
    );
    let arm = &arr[0];
    assert_eq!(arm["parent_frame_id"], "world");
    assert_eq!(arm["child_frame_id"], "arm");
    let q = quat_z(0.2); // (w, x, y, z)
    let r = &arm["rotation"];
    assert_eq!(
        [
            r["x"].as_f64(),
            r["y"].as_f64(),
            r["z"].as_f64(),
            r["w"].as_f64()
        ],
        [q[1], q[2], q[3], q[0]].map(|v| Some(messages::grid(v, messages::POSE_RESOLUTION))),
        "reordered, on the display grid"
    );
    assert_eq!(
        arm["translation"]["z"].as_f64(),
        Some(messages::grid(0.01, messages::POSE_RESOLUTION))
    );
    // The reset message carries every body but the root.
    let reset = msgs.iter().find(|m| m.topic == TOPIC_TRANSFORMS).unwrap();
    assert_eq!(reset.json["transforms"].as_array().unwrap().len(), 2);
}

#[test]
fn rotation_matches_foxglove_example() {
    // 90° about z maps (1, 0, 0) to (0, 1, 0).
    let v = rotate(quat_z(std::f64::consts::FRAC_PI_2), [1.0, 0.0, 0.0]);
    assert!((v[0]).abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12 && v[2].abs() < 1e-12);
}

proptest! {
    /// Rotation by a unit quaternion equals multiplication by its rotation matrix.
    #[test]
    fn rotate_equals_matrix(w in -1.0f64..1.0, x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0,
                            v in prop::array::uniform3(-2.0f64..2.0)) {
        let n = (w * w + x * x + y * y + z * z).sqrt();
        prop_assume!(n > 0.1);
        let (w, x, y, z) = (w / n, x / n, y / n, z / n);
        let m = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ];
        let r = rotate([w, x, y, z], v);
        for i in 0..3 {
            let want = m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2];
            prop_assert!((r[i] - want).abs() < 1e-12);
        }
    }
}

fn close(v: &Value, want: [f64; 3]) -> bool {
    let got = [
        v["x"].as_f64().unwrap(),
        v["y"].as_f64().unwrap(),
        v["z"].as_f64().unwrap(),
    ];
    got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-12)
}

#[test]
fn scene_primitives_have_full_sizes_and_follow_their_bodies() {
    let dir = TempDir::new("scene");
    let path = dir.path().join("e.mcap");
    write_log(&path, 1, 1, 1);
    let msgs = read_messages(&std::fs::read(&path).unwrap());
    let scene = &msgs.iter().find(|m| m.topic == TOPIC_SCENE).unwrap().json;
    let ents = scene["entities"].as_array().unwrap();
    assert_eq!(ents.len(), 3, "one entity per body, the target included");
    for (e, body) in ents.iter().zip(["world", "arm", "target"]) {
        assert_eq!(e["frame_id"], body);
        assert_eq!(e["id"], body);
        assert_eq!(e["frame_locked"], true);
    }
    let (world, arm, target) = (&ents[0], &ents[1], &ents[2]);
    // Plane 1 m half-x, infinite y (drawn 10 m), 1 mm slab under z = 0; box of half-edges .01/.02/.03.
    let cubes = world["cubes"].as_array().unwrap();
    assert!(close(&cubes[0]["size"], [2.0, 10.0, 1e-3]));
    assert!(close(&cubes[0]["pose"]["position"], [0.0, 0.0, -5e-4]));
    assert!(close(&cubes[1]["size"], [0.02, 0.04, 0.06]));
    // Capsule radius .01, half-length .05, along body x centred at x = .05: a cylinder of
    // diameter .02 and length .1, caps of diameter .02 at x = 0 and x = .1.
    let cyl = arm["cylinders"].as_array().unwrap();
    assert_eq!(cyl.len(), 2);
    assert!(close(&cyl[0]["size"], [0.02, 0.02, 0.1]));
    assert!(close(&cyl[0]["pose"]["position"], [0.05, 0.0, 0.0]));
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let o = &cyl[0]["pose"]["orientation"];
    assert!(
        (o["y"].as_f64().unwrap() - s).abs() < 1e-12
            && (o["w"].as_f64().unwrap() - s).abs() < 1e-12
    );
    let caps = arm["spheres"].as_array().unwrap();
    assert_eq!(caps.len(), 2);
    assert!(close(&caps[0]["size"], [0.02; 3]));
    assert!(close(&caps[0]["pose"]["position"], [0.0, 0.0, 0.0]));
    assert!(close(&caps[1]["pose"]["position"], [0.1, 0.0, 0.0]));
    // Plain cylinder: radius .02, half-length .01.
    assert!(close(&cyl[1]["size"], [0.04, 0.04, 0.02]));
    assert_eq!(cyl[1]["top_scale"].as_f64(), Some(1.0));
    // Target sphere radius .009.
    let ts = target["spheres"].as_array().unwrap();
    assert!(close(&ts[0]["size"], [0.018; 3]));
    assert_eq!(ts[0]["color"]["r"].as_f64(), Some(f64::from(0.9f32)));
}

#[test]
fn unwritable_path_is_an_error_and_leaves_nothing() {
    let dir = TempDir::new("unwritable");
    let path = dir.path().join("missing-folder").join("e.mcap");
    let err = McapLogger::create(&path, config(1)).expect_err("must fail");
    assert!(
        matches!(&err, LogError::Io { action: "create", path: p, .. } if p.ends_with("e.mcap.partial")),
        "{err}"
    );
    assert!(err.to_string().contains("missing-folder"));
    assert!(dir.entries().is_empty());
    // Invalid settings: refused before anything is created.
    let mut bad = config(1);
    bad.log_every = 0;
    let ok_path = dir.path().join("e.mcap");
    assert!(matches!(
        McapLogger::create(&ok_path, bad),
        Err(LogError::InvalidConfig {
            field: "log_every",
            ..
        })
    ));
    assert!(matches!(
        McapLogger::create(&ok_path, McapLogConfig::new(0)),
        Err(LogError::InvalidConfig {
            field: "step_dt_ns",
            ..
        })
    ));
    assert!(McapLogConfig::dt_ns_from_secs(f64::NAN).is_err());
    assert_eq!(McapLogConfig::dt_ns_from_secs(0.02).unwrap(), DT);
    assert!(dir.entries().is_empty());
}

#[test]
fn failed_rename_and_drop_without_finish_leave_no_file() {
    let dir = TempDir::new("partial");
    // The final name is taken by a folder: finish fails at the rename and cleans up.
    let path = dir.path().join("taken.mcap");
    std::fs::create_dir(&path).unwrap();
    std::fs::write(path.join("keep"), b"x").unwrap();
    let mut log = McapLogger::create(&path, config(1)).unwrap();
    log.warn("w").unwrap();
    let err = log
        .finish()
        .expect_err("rename onto a non-empty folder fails");
    assert!(
        matches!(
            err,
            LogError::Io {
                action: "rename onto",
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(dir.entries(), vec!["taken.mcap"]);
    // Dropped mid-episode (e.g. an error in the trainer): the partial file goes away.
    let path = dir.path().join("dropped.mcap");
    {
        let mut log = McapLogger::create(&path, config(1)).unwrap();
        log.begin_episode(0, &two_body_scene(), None).unwrap();
        assert!(log.partial_path().exists());
    }
    assert_eq!(dir.entries(), vec!["taken.mcap"]);
}

#[test]
fn misuse_is_reported_with_the_facts() {
    let dir = TempDir::new("misuse");
    let mut log = McapLogger::create(dir.path().join("e.mcap"), config(1)).unwrap();
    let scene = two_body_scene();
    let p = poses(0, 0);
    let rec = |t, poses: &'static [Pose]| StepRecord {
        t,
        observation: &[],
        action: &[],
        reward: 0.0,
        poses,
        ..NO_JOINTS
    };
    assert!(matches!(
        log.step(&rec(0, &[])),
        Err(LogError::NoOpenEpisode { call: "step" })
    ));
    assert!(matches!(
        log.begin_episode(0, &scene, Some(&p[..2])),
        Err(LogError::PoseCount {
            expected: 3,
            got: 2,
            t: StepLabel::Reset,
            ..
        })
    ));
    let mut bad = scene.clone();
    bad.geoms[2].body = 9;
    let err = log.begin_episode(0, &bad, None).unwrap_err();
    assert!(
        err.to_string().contains("\"link\"") && err.to_string().contains("body 9"),
        "{err}"
    );
    let mut bad = scene.clone();
    bad.bodies[2] = "arm".into();
    assert!(matches!(
        log.begin_episode(0, &bad, None),
        Err(LogError::InvalidScene { .. })
    ));
    log.begin_episode(3, &scene, None).unwrap();
    assert!(matches!(
        log.begin_episode(4, &scene, None),
        Err(LogError::EpisodeStillOpen {
            open: 3,
            requested: 4
        })
    ));
    assert!(matches!(
        log.step(&rec(1, &[])),
        Err(LogError::StepOrder {
            episode: 3,
            expected: 0,
            got: 1
        })
    ));
    assert!(matches!(
        log.step(&rec(0, &[IDENTITY])),
        Err(LogError::PoseCount {
            t: StepLabel::Step(0),
            ..
        })
    ));
    // A step refused is not counted; the next valid one is step 0.
    log.step(&StepRecord {
        t: 0,
        poses: &p,
        ..NO_JOINTS
    })
    .unwrap();
    assert!(matches!(
        log.step(&StepRecord {
            t: 1,
            action: &[1.0],
            poses: &p,
            ..NO_JOINTS
        }),
        Err(LogError::StepShape {
            what: "action",
            expected: 0,
            got: 1,
            ..
        })
    ));
    assert!(matches!(
        log.end_episode(&summary(2, 1)),
        Err(LogError::EpisodeMismatch { open: 3, got: 2 })
    ));
    assert!(matches!(
        log.end_episode(&summary(3, 5)),
        Err(LogError::LengthMismatch {
            episode: 3,
            length: 5,
            logged: 1
        })
    ));
    log.end_episode(&summary(3, 1)).unwrap();
    // A logged episode without any steps (no trace recorded) still gets its summary.
    log.begin_episode(4, &scene, None).unwrap();
    log.end_episode(&summary(4, 50)).unwrap();
    assert_eq!(log.next_episode_ns(), 2 * GAP + 51 * DT);
    assert!(matches!(
        log.begin_episode(4, &scene, None),
        Err(LogError::EpisodeOrder {
            previous: 4,
            requested: 4
        })
    ));
    log.finish().unwrap();
}

#[test]
fn non_finite_values_are_kept_with_a_warning() {
    let dir = TempDir::new("nan");
    let path = dir.path().join("e.mcap");
    let mut cfg = config(1);
    cfg.keep_observations = true;
    let mut log = McapLogger::create(&path, cfg).unwrap();
    let scene = two_body_scene();
    log.begin_episode(0, &scene, None).unwrap();
    let good = poses(0, 1);
    let mut nan = good.clone();
    nan[1].pos[0] = f64::NAN;
    for (t, p) in [&good, &nan].into_iter().enumerate() {
        log.step(&StepRecord {
            t,
            observation: &[f64::NAN, 1.0],
            action: &[0.0],
            reward: 0.0,
            poses: p,
            ..NO_JOINTS
        })
        .unwrap();
    }
    log.end_episode(&summary(0, 2)).unwrap();
    log.finish().unwrap();
    let msgs = read_messages(&std::fs::read(&path).unwrap());
    assert_eq!(
        count(&msgs, TOPIC_TRANSFORMS),
        1,
        "the NaN pose is not sent"
    );
    let step = &msgs.iter().find(|m| m.topic == TOPIC_STEP).unwrap().json;
    assert!(
        step["observations"][0].is_null() && step["observations"][3] == 1.0,
        "NaN reads back as NaN (JSON null)"
    );
    let warn = &msgs.iter().find(|m| m.topic == TOPIC_LOG).unwrap().json;
    assert_eq!(warn["level"], "WARNING");
    assert!(warn["message"].as_str().unwrap().contains("2 step(s)"));
}

#[test]
fn finish_with_an_open_episode_keeps_the_log_and_says_so() {
    let dir = TempDir::new("open");
    let path = dir.path().join("e.mcap");
    let mut log = McapLogger::create(&path, config(1)).unwrap();
    log.begin_episode(0, &two_body_scene(), None).unwrap();
    log.finish().unwrap();
    let msgs = read_messages(&std::fs::read(&path).unwrap());
    assert_eq!(count(&msgs, TOPIC_EPISODE), 0);
    let warn = &msgs.iter().find(|m| m.topic == TOPIC_LOG).unwrap().json;
    assert!(warn["message"]
        .as_str()
        .unwrap()
        .contains("episode 0 was not ended"));
}

/// Reacher-like episodes: world + 4 bodies (two links, fingertip, target), 50 steps, 10-D
/// observation, 2-D action, full-precision values from a seeded random walk.
fn write_reacher_like(path: &Path, log_every: u64, episodes: u64) -> McapLogStats {
    let mut scene = two_body_scene();
    scene.bodies = vec![
        "world".into(),
        "body0".into(),
        "body1".into(),
        "fingertip".into(),
        "target".into(),
    ];
    scene.geoms[4].body = 4;
    scene.geoms.push(Geom {
        body: 2,
        ..scene.geoms[2].clone()
    });
    scene.geoms.push(Geom {
        body: 3,
        ..scene.geoms[4].clone()
    });
    let mut cfg = config(log_every);
    cfg.metadata
        .insert("log_every".into(), log_every.to_string());
    let mut log = McapLogger::create(path, cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for e in 0..episodes {
        let mut q: [f64; 2] = [rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1)];
        let target: [f64; 2] = [rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2)];
        let logged = log.begin_episode(e, &scene, None).unwrap();
        let mut ret = 0.0;
        for t in 0..50 {
            let act = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let qd = [act[0] * 0.3, act[1] * 0.3];
            let obs = [
                q[0].cos(),
                q[1].cos(),
                q[0].sin(),
                q[1].sin(),
                target[0],
                target[1],
                qd[0],
                qd[1],
                0.1 * q[0].cos() - target[0],
                0.1 * q[0].sin() - target[1],
            ];
            q = [q[0] + 0.02 * qd[0], q[1] + 0.02 * qd[1]];
            let reward = -(obs[8].hypot(obs[9])) - (act[0] * act[0] + act[1] * act[1]);
            ret += reward;
            if !logged {
                log.step(&StepRecord {
                    t,
                    observation: &obs,
                    action: &act,
                    reward,
                    poses: &[],
                    ..NO_JOINTS
                })
                .unwrap();
                continue;
            }
            let l1 = [0.1 * q[0].cos(), 0.1 * q[0].sin(), 0.01];
            let a2 = q[0] + q[1];
            let tip = [l1[0] + 0.11 * a2.cos(), l1[1] + 0.11 * a2.sin(), 0.01];
            let p = [
                IDENTITY,
                Pose {
                    pos: [0.0, 0.0, 0.01],
                    quat: quat_z(q[0]),
                },
                Pose {
                    pos: l1,
                    quat: quat_z(a2),
                },
                Pose {
                    pos: tip,
                    quat: quat_z(a2),
                },
                Pose {
                    pos: [target[0], target[1], 0.01],
                    quat: [1.0, 0.0, 0.0, 0.0],
                },
            ];
            log.step(&StepRecord {
                t,
                observation: &obs,
                action: &act,
                reward,
                poses: &p,
                ..NO_JOINTS
            })
            .unwrap();
        }
        log.end_episode(&EpisodeSummary {
            ret,
            length: 50,
            ..summary(e, 50)
        })
        .unwrap();
        if e % 10 == 9 {
            log.log_iteration(&IterationSummary {
                iteration: e / 10,
                rollouts: e + 1,
                eval_return: Some(ret),
                grad_norm: rng.random_range(0.0..2.0),
                bq_variance: Some(rng.random_range(0.0..1.0)),
            })
            .unwrap();
        }
    }
    log.finish().unwrap()
}

/// Size per 1000 reacher-like episodes (the figures in docs/mcap.md):
/// `cargo test -p episode-log --release tests::size_per_1000_episodes -- --nocapture`.
#[test]
fn size_per_1000_episodes() {
    let dir = TempDir::new("size");
    let all = write_reacher_like(&dir.path().join("k1.mcap"), 1, 1000);
    let tenth = write_reacher_like(&dir.path().join("k10.mcap"), 10, 1000);
    eprintln!(
        "1000 reacher-like episodes: log_every 1: {} bytes ({:.2} MiB); log_every 10: {} bytes ({:.2} MiB)",
        all.bytes,
        all.bytes as f64 / 1048576.0,
        tenth.bytes,
        tenth.bytes as f64 / 1048576.0
    );
    assert_eq!(all.messages[TOPIC_STEP], 1000, "one per logged episode");
    assert_eq!(tenth.messages[TOPIC_STEP], 100);
    assert_eq!(tenth.messages[TOPIC_EPISODE], 1000);
    assert_eq!(tenth.messages[TOPIC_SCENE], 1, "the scene once per log");
    // Steps dominate: a tenth of them costs well under a quarter of the bytes.
    assert!(
        tenth.bytes * 4 < all.bytes,
        "{} vs {}",
        tenth.bytes,
        all.bytes
    );
}

/// The shipped Foxglove layout is valid JSON and plots fields that the schemas declare.
#[test]
fn layout_refers_to_logged_topics_and_fields() {
    let layout: Value =
        serde_json::from_str(include_str!("../../../foxglove/layout.json")).unwrap();
    let panels = layout["configById"].as_object().unwrap();
    let three_d = panels
        .iter()
        .find(|(k, _)| k.starts_with("3D!"))
        .map(|(_, v)| v)
        .expect("a 3D panel");
    assert_eq!(three_d["followTf"], ROOT_FRAME);
    for topic in [TOPIC_SCENE, TOPIC_TRANSFORMS] {
        assert_eq!(three_d["topics"][topic]["visible"], true, "{topic}");
    }
    let mut plotted = Vec::new();
    for (_, p) in panels.iter().filter(|(k, _)| k.starts_with("Plot!")) {
        for path in p["paths"].as_array().unwrap() {
            let value = path["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').unwrap();
            let fields: &[&str] = match topic {
                TOPIC_EPISODE => &["episode_return", "length"],
                TOPIC_ITERATION => &["eval_return", "grad_norm", "bq_variance"],
                other => panic!("plot of unexpected topic {other}"),
            };
            assert!(fields.contains(&field), "{value}");
            plotted.push(value.to_string());
        }
    }
    plotted.sort();
    assert_eq!(
        plotted,
        ["/rl/episode.episode_return", "/train/iteration.eval_return"]
    );
    // Every panel named in the tree is configured.
    fn leaves(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::String(s) => out.push(s.clone()),
            Value::Object(o) => {
                leaves(&o["first"], out);
                leaves(&o["second"], out);
            }
            _ => panic!("bad layout tree node {v}"),
        }
    }
    let mut ids = Vec::new();
    leaves(&layout["layout"], &mut ids);
    assert_eq!(ids.len(), panels.len());
    assert!(ids.iter().all(|id| panels.contains_key(id)));
}

/// Serving a log live does not change a byte of the file, and the server reports the port the
/// system chose.
#[test]
fn live_server_leaves_the_file_unchanged() {
    let dir = TempDir::new("live");
    let plain = dir.path().join("plain.mcap");
    write_log(&plain, 1, 3, 4);
    let served = dir.path().join("served.mcap");
    let scene = two_body_scene();
    let mut log = McapLogger::create(&served, config(1)).unwrap();
    let server = log
        .serve_live(live::LiveOptions::new(
            live::parse_addr("--live", "127.0.0.1:0").unwrap(),
        ))
        .unwrap();
    assert_ne!(server.addr().port(), 0);
    assert_eq!(server.clients(), 0);
    for e in 0..3 {
        log.begin_episode(e, &scene, Some(&poses(e, 0))).unwrap();
        for t in 0..4 {
            let obs = [t as f64, e as f64, 0.25];
            log.step(&StepRecord {
                t,
                observation: &obs,
                action: &[0.5, -0.5],
                reward: -0.1 * t as f64,
                poses: &poses(e, t + 1),
                ..NO_JOINTS
            })
            .unwrap();
        }
        log.end_episode(&summary(e, 4)).unwrap();
        if e % 2 == 1 {
            log.log_iteration(&IterationSummary {
                iteration: e / 2,
                rollouts: e + 1,
                eval_return: (e % 4 == 1).then_some(-3.0),
                grad_norm: 1.5,
                bq_variance: Some(0.25),
            })
            .unwrap();
        }
    }
    log.warn("synthetic warning").unwrap();
    server.stop();
    log.finish().unwrap();
    assert_eq!(
        std::fs::read(&plain).unwrap(),
        std::fs::read(&served).unwrap()
    );
    let err = live::parse_addr("--live", "localhost").unwrap_err();
    assert!(err.to_string().contains("--live = localhost"), "{err}");
}

/// The `len` steps of episode `e` in the pattern of [`log_episodes`], with observation `obs(t)`.
fn log_steps(log: &mut McapLogger, e: u64, len: usize, obs: &dyn Fn(usize) -> Vec<f64>) {
    for t in 0..len {
        log.step(&StepRecord {
            t,
            observation: &obs(t),
            action: &[0.5, -0.5],
            reward: -0.1 * t as f64,
            poses: &poses(e, t + 1),
            joint_positions: &[0.1 * t as f64],
            joint_velocities: &[e as f64],
            joint_efforts: &[-0.5],
        })
        .unwrap();
    }
}

/// Episodes `range` of [`write_log`]'s pattern (with joints), the chunk ended after every
/// iteration summary (as the trainer does at every update).
fn log_episodes(log: &mut McapLogger, range: std::ops::Range<u64>, len: usize) {
    let mut scene = two_body_scene();
    scene.joints = vec!["hinge".into()];
    for e in range {
        log.begin_episode(e, &scene, Some(&poses(e, 0))).unwrap();
        log_steps(log, e, len, &|t| vec![t as f64, e as f64, 0.25]);
        if e % 5 == 3 {
            log.warn(&format!("episode {e} diverged")).unwrap();
        }
        log.end_episode(&summary(e, len)).unwrap();
        if e % 2 == 1 {
            log.log_iteration(&IterationSummary {
                iteration: e / 2,
                rollouts: e + 1,
                eval_return: Some(-1.0),
                grad_norm: 1.0,
                bq_variance: None,
            })
            .unwrap();
            log.end_chunk().unwrap();
        }
    }
}

#[test]
fn a_log_continued_after_a_crash_or_a_stop_is_byte_identical_to_an_uninterrupted_one() {
    let dir = TempDir::new("resume");
    let (n, len) = (12u64, 6usize);
    let full = dir.path().join("full.mcap");
    let mut log = McapLogger::create(&full, config(1)).unwrap();
    log_episodes(&mut log, 0..n, len);
    log.finish().unwrap();
    let expect = std::fs::read(&full).unwrap();

    // A crash: the file as it was at a sync point (after episode 5's update), closed there.
    let path = dir.path().join("crash.mcap");
    let mut log = McapLogger::create(&path, config(1)).unwrap();
    log_episodes(&mut log, 0..6, len);
    let mark = log.sync_point().unwrap();
    let clock = log.next_episode_ns();
    log_episodes(&mut log, 6..9, len); // lost with the crash
    let killed = dir.path().join("killed.partial");
    std::fs::copy(log.partial_path(), &killed).unwrap();
    drop(log);
    let prev = dir.path().join("prev.mcap");
    recover::close_prefix(&killed, mark, &prev).unwrap();
    let mut cfg = config(1);
    cfg.start_time_ns = clock;
    cfg.metadata.clear(); // the config record comes from the earlier log
    let mut log = McapLogger::resume(&path, cfg, &prev, true).unwrap();
    log_episodes(&mut log, 6..n, len);
    let stats = log.finish().unwrap();
    assert_eq!(stats.episodes, n);
    assert_eq!(stats.messages[TOPIC_EPISODE], n);
    assert!(std::fs::read(&path).unwrap() == expect, "crash + resume");

    // A stop in the middle of an update (episode 8 of the pair 8, 9): the log is finished with
    // its summary; the episodes that follow join its last chunk.
    for (stop, whole) in [(9u64, false), (8, true)] {
        let path = dir.path().join(format!("stop-{stop}.mcap"));
        let mut log = McapLogger::create(&path, config(1)).unwrap();
        log_episodes(&mut log, 0..stop, len);
        let clock = log.next_episode_ns();
        log.finish().unwrap();
        let prev = dir.path().join(format!("stop-{stop}-prev.mcap"));
        std::fs::rename(&path, &prev).unwrap();
        let mut cfg = config(1);
        cfg.start_time_ns = clock;
        let mut log = McapLogger::resume(&path, cfg, &prev, whole).unwrap();
        log_episodes(&mut log, stop..n, len);
        log.finish().unwrap();
        assert!(std::fs::read(&path).unwrap() == expect, "stop at {stop}");
    }
}

#[test]
fn a_log_that_cannot_be_continued_is_refused_naming_why() {
    let dir = TempDir::new("resume-bad");
    let prev = dir.path().join("prev.mcap");
    let mut log = McapLogger::create(&prev, config(1)).unwrap();
    log_episodes(&mut log, 0..4, 3);
    let clock = log.next_episode_ns();
    let mark = log.sync_point().unwrap();
    log.finish().unwrap();
    let path = dir.path().join("next.mcap");
    // a clock before the log's end
    let mut cfg = config(1);
    cfg.start_time_ns = clock - 2 * GAP;
    let e = McapLogger::resume(&path, cfg, &prev, true).unwrap_err();
    assert!(e.to_string().contains("prev.mcap"), "{e}");
    assert!(e.to_string().contains("where the run continues"), "{e}");
    // not an MCAP file
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let e = McapLogger::resume(&path, config(1), &junk, true).unwrap_err();
    assert!(e.to_string().contains("junk.mcap"), "{e}");
    // truncated in the middle of a record
    let bytes = std::fs::read(&prev).unwrap();
    std::fs::write(&junk, &bytes[..mark as usize - 5]).unwrap();
    let e = McapLogger::resume(&path, config(1), &junk, true).unwrap_err();
    assert!(e.to_string().contains("junk.mcap"), "{e}");
    assert!(format!("{e:?}").contains("claims"), "{e:?}");
    assert!(!path.exists());
}

#[test]
fn the_display_grid_rounds_to_the_nearest_step_and_keeps_non_finite_values() {
    use messages::{grid, POSE_RESOLUTION as R};
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..10_000 {
        let x: f64 = rng.random_range(-20.0..20.0);
        let g = grid(x, R);
        assert!((g - x).abs() <= R / 2.0, "{x} -> {g}");
        assert_eq!((g / R).fract(), 0.0, "{g} is a multiple of the step");
        // at most 20 fractional bits: the low mantissa bits are zero
        assert_eq!(g.to_bits() & 0xff, 0, "{g}");
    }
    assert!(grid(f64::NAN, R).is_nan());
    assert_eq!(grid(f64::INFINITY, R), f64::INFINITY);
}

/// Size experiments on a real log (not a test: `OFFBPG_MCAP=path cargo test -p episode-log
/// size_experiment -- --ignored --nocapture`).
#[test]
#[ignore]
fn size_experiment() {
    use foxglove::messages as fm;
    use foxglove::{Decode, Encode};
    let Ok(src) = std::env::var("OFFBPG_MCAP") else {
        return;
    };
    let src = PathBuf::from(src);
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    recover::read_log(&src, |item| {
        if let recover::Item::Message { channel, data, .. } = item {
            *per_topic.entry(channel.topic.clone()).or_default() += data.len() as u64;
        }
        Ok(())
    })
    .unwrap();
    eprintln!("uncompressed payload bytes per topic: {per_topic:?}");
    let q = |x: f64, res: f64| (x / res).round() * res;
    let only_topic = std::env::var("ONLY").unwrap_or_default();
    // Settings: LEVEL (zstd, 0 = default), QUANT (grid of poses and joint positions; joint
    // velocities and efforts get 64 × QUANT), OBSQ (grid of observations and actions),
    // PARENTS ("child=parent,..." to send transforms relative to the parent body), NOFLUSH
    // (chunks by size only), ONLY (keep only this topic besides scene and transforms).
    let env_f = |k: &str| std::env::var(k).ok().and_then(|s| s.parse::<f64>().ok());
    let noflush = std::env::var("NOFLUSH").is_ok();
    let level = env_f("LEVEL").unwrap_or(0.0) as u32;
    let quant = env_f("QUANT").unwrap_or(0.0);
    let obsq = env_f("OBSQ").unwrap_or(0.0);
    let parents: BTreeMap<String, String> = std::env::var("PARENTS")
        .unwrap_or_default()
        .split(',')
        .filter_map(|kv| kv.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let relative = !parents.is_empty();
    {
        let mut world: BTreeMap<String, ([f64; 3], [f64; 4])> = BTreeMap::new();
        let mut sent: BTreeMap<String, ([f64; 3], [f64; 4])> = BTreeMap::new();
        let out = std::env::temp_dir().join("offbpg-size-exp.mcap");
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(level)
            .compression_threads(0)
            .create(std::io::BufWriter::new(
                std::fs::File::create(&out).unwrap(),
            ))
            .unwrap();
        let mut ids: BTreeMap<String, u16> = BTreeMap::new();
        let mut seq = 0u32;
        recover::read_log(&src, |item| {
            match item {
                recover::Item::Message {
                    channel,
                    log_time,
                    data,
                } => {
                    if !only_topic.is_empty()
                        && channel.topic != only_topic
                        && channel.topic != TOPIC_SCENE
                        && channel.topic != TOPIC_TRANSFORMS
                    {
                        return Ok(());
                    }
                    let id = match ids.get(&channel.topic) {
                        Some(&id) => id,
                        None => {
                            let (n, e, d) = channel.schema.clone().unwrap();
                            let s = w.add_schema(&n, &e, &d).unwrap();
                            let id = w
                                .add_channel(
                                    s,
                                    &channel.topic,
                                    &channel.message_encoding,
                                    &BTreeMap::new(),
                                )
                                .unwrap();
                            ids.insert(channel.topic.clone(), id);
                            id
                        }
                    };
                    let mut buf = Vec::new();
                    let data: &[u8] = if quant > 0.0 && channel.topic == TOPIC_TRANSFORMS {
                        let mut m = fm::FrameTransforms::decode(data).unwrap();
                        for t in &m.transforms {
                            let v = t.translation.as_ref().unwrap();
                            let r = t.rotation.as_ref().unwrap();
                            world.insert(
                                t.child_frame_id.clone(),
                                ([v.x, v.y, v.z], [r.w, r.x, r.y, r.z]),
                            );
                        }
                        if relative {
                            let parent =
                                |c: &str| parents.get(c).map_or(ROOT_FRAME, |p| p.as_str());
                            let mut keep = Vec::new();
                            for mut t in m.transforms.clone() {
                                let p = parent(&t.child_frame_id);
                                let (cp, cq) = world[&t.child_frame_id];
                                let (pp, pq) = world
                                    .get(p)
                                    .copied()
                                    .unwrap_or(([0.0; 3], [1.0, 0.0, 0.0, 0.0]));
                                let inv = [pq[0], -pq[1], -pq[2], -pq[3]];
                                let d = [cp[0] - pp[0], cp[1] - pp[1], cp[2] - pp[2]];
                                let rp = messages::rotate(inv, d);
                                let mul = |a: [f64; 4], b: [f64; 4]| {
                                    [
                                        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                                        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                                        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                                        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
                                    ]
                                };
                                let rq = mul(inv, cq);
                                let rp = rp.map(|x| q(x, quant));
                                let rq = rq.map(|x| q(x, quant));
                                if sent.get(&t.child_frame_id) == Some(&(rp, rq)) {
                                    continue;
                                }
                                sent.insert(t.child_frame_id.clone(), (rp, rq));
                                t.parent_frame_id = p.to_string();
                                t.translation = Some(fm::Vector3 {
                                    x: rp[0],
                                    y: rp[1],
                                    z: rp[2],
                                });
                                t.rotation = Some(fm::Quaternion {
                                    x: rq[1],
                                    y: rq[2],
                                    z: rq[3],
                                    w: rq[0],
                                });
                                keep.push(t);
                            }
                            m.transforms = keep;
                        }
                        for t in &mut m.transforms {
                            if let Some(v) = t.translation.as_mut() {
                                v.x = q(v.x, quant);
                                v.y = q(v.y, quant);
                                v.z = q(v.z, quant);
                            }
                            if let Some(r) = t.rotation.as_mut() {
                                r.x = q(r.x, quant);
                                r.y = q(r.y, quant);
                                r.z = q(r.z, quant);
                                r.w = q(r.w, quant);
                            }
                        }
                        m.encode(&mut buf).unwrap();
                        &buf
                    } else if quant > 0.0 && channel.topic == TOPIC_JOINTS {
                        let mut m = fm::JointStates::decode(data).unwrap();
                        for j in &mut m.joints {
                            j.position = j.position.map(|x| q(x, quant));
                            j.velocity = j.velocity.map(|x| q(x, quant * 64.0));
                            j.effort = j.effort.map(|x| q(x, quant * 64.0));
                        }
                        m.encode(&mut buf).unwrap();
                        &buf
                    } else if obsq > 0.0 && channel.topic == TOPIC_STEP {
                        let mut m = <pb::Step as prost::Message>::decode(data).unwrap();
                        for x in m.observation.iter_mut().chain(m.action.iter_mut()) {
                            *x = q(*x as f64, obsq) as f32;
                        }
                        m.reward = q(m.reward, obsq);
                        buf = prost::Message::encode_to_vec(&m);
                        &buf
                    } else {
                        data
                    };
                    if channel.topic == TOPIC_SCENE {
                        sent.clear();
                        world.clear();
                    }
                    seq += 1;
                    w.write_to_known_channel(
                        &mcap::records::MessageHeader {
                            channel_id: id,
                            sequence: seq,
                            log_time,
                            publish_time: log_time,
                        },
                        data,
                    )
                    .unwrap();
                }
                recover::Item::ChunkEnd { .. } => {
                    if !noflush {
                        w.flush().unwrap();
                    }
                }
                recover::Item::Metadata(m) => w.write_metadata(&m).unwrap(),
            }
            Ok(())
        })
        .unwrap();
        w.finish().unwrap();
        drop(w);
        let n = std::fs::metadata(&out).unwrap().len();
        eprintln!(
            "level {level} quant {quant:e} relative {relative} obs {obsq:e}: {n} bytes = {:.2} MiB",
            n as f64 / 1048576.0
        );
    }
}

#[test]
fn a_capped_log_stays_near_its_cap_keeps_every_summary_and_says_so() {
    let dir = TempDir::new("cap");
    let (n, len) = (400u64, 20usize);
    let write = |name: &str, cap: Option<u64>, upto: u64| {
        let path = dir.path().join(name);
        let mut cfg = config(1);
        cfg.max_bytes = cap;
        let mut log = McapLogger::create(&path, cfg).unwrap();
        log_episodes(&mut log, 0..upto, len);
        (path, log)
    };
    let (free, log) = write("free.mcap", None, n);
    log.finish().unwrap();
    let free_len = std::fs::metadata(&free).unwrap().len();
    let cap = free_len / 4;
    // what is always logged: summaries, iterations, warnings (and the file's indexes)
    let bare = dir.path().join("bare.mcap");
    let mut cfg = config(1);
    cfg.log_every = u64::MAX;
    let mut log = McapLogger::create(&bare, cfg).unwrap();
    log_episodes(&mut log, 0..n, len);
    log.finish().unwrap();
    let bare_len = std::fs::metadata(&bare).unwrap().len();
    let (capped, log) = write("capped.mcap", Some(cap), n);
    assert!(
        log.effective_log_every() >= 4,
        "{}",
        log.effective_log_every()
    );
    log.finish().unwrap();
    let bytes = std::fs::read(&capped).unwrap();
    let got = bytes.len() as u64;
    assert!(
        got > cap / 2 && got <= cap + bare_len,
        "{got} bytes for a cap of {cap} (uncapped {free_len}, summaries alone {bare_len})"
    );
    let msgs = read_messages(&bytes);
    let episodes: Vec<u64> = msgs
        .iter()
        .filter(|m| m.topic == TOPIC_EPISODE)
        .map(|m| m.json["episode"].as_u64().unwrap())
        .collect();
    assert_eq!(episodes, (0..n).collect::<Vec<_>>(), "every summary kept");
    let notices: Vec<&str> = msgs
        .iter()
        .filter(|m| m.topic == TOPIC_LOG)
        .map(|m| m.json["message"].as_str().unwrap())
        .filter(|t| t.contains("MiB cap"))
        .collect();
    assert!(notices.len() >= 2, "{notices:?}");
    assert!(notices[0].contains("every 2-th episode"), "{}", notices[0]);
    // steps thin out: episodes with steps late in the log are multiples of a larger K
    let stepped: Vec<u64> = msgs
        .iter()
        .filter(|m| m.topic == TOPIC_STEP)
        .map(|m| m.json["episode"].as_u64().unwrap())
        .collect();
    assert!(stepped.len() < n as usize / 2, "{}", stepped.len());
    assert!(
        stepped.iter().rev().take(3).all(|e| e % 4 == 0),
        "{stepped:?}"
    );

    // continued after a crash, the capped log is the same, thresholds and notices included
    let (cut, mut log) = write("cut.mcap", Some(cap), 250);
    let mark = log.sync_point().unwrap();
    let clock = log.next_episode_ns();
    let killed = dir.path().join("cut.killed");
    std::fs::copy(log.partial_path(), &killed).unwrap();
    drop(log);
    let prev = dir.path().join("cut.prev.mcap");
    recover::close_prefix(&killed, mark, &prev).unwrap();
    let mut cfg = config(1);
    cfg.max_bytes = Some(cap);
    cfg.start_time_ns = clock;
    let mut log = McapLogger::resume(&cut, cfg, &prev, true).unwrap();
    log_episodes(&mut log, 250..n, len);
    log.finish().unwrap();
    assert!(
        std::fs::read(&cut).unwrap() == bytes,
        "resumed capped log differs"
    );
}

#[test]
fn a_logged_scene_draws_every_primitive_in_both_views_and_bad_requests_name_the_file() {
    use render::{render_scene, RenderOptions};
    let dir = TempDir::new("render");
    let path = dir.path().join("episodes.mcap");
    let len = 4;
    write_log(&path, 2, 5, len); // episodes 0, 2 and 4 are logged
    let last = RenderOptions {
        episode: None,
        ..RenderOptions::default()
    };
    let img = render_scene(&path, &last).unwrap();
    assert_eq!((img.episode, img.episodes), (2, 3));
    // The arm turns every step: the reset and one update per step.
    assert_eq!((img.frame, img.frames), (len, len + 1));
    // floor slab and post (cubes), the link capsule (a cylinder and two spheres), a cylinder
    // and the target sphere: drawn once in each view.
    assert_eq!(img.primitives, 7);
    let shapes = img.svg.matches("<polygon").count() + img.svg.matches("<ellipse").count();
    assert_eq!(shapes, 2 * img.primitives, "{}", img.svg);
    assert!(img.svg.contains("front (x–z") && img.svg.contains("top (x–y"));
    assert!(img
        .svg
        .contains("logged episode 2 of 3, pose update 4 of 4"));
    // Another moment, another picture; past the end is the last.
    let reset = RenderOptions {
        frame: Some(0),
        ..last
    };
    let first = render_scene(&path, &reset).unwrap();
    assert_eq!(first.frame, 0);
    assert_ne!(first.svg, img.svg);
    let past = RenderOptions {
        frame: Some(99),
        ..last
    };
    assert_eq!(render_scene(&path, &past).unwrap(), img);
    // A log closed at a sync point (no summary section) draws the same.
    let mut log = McapLogger::create(dir.path().join("cut.mcap"), config(1)).unwrap();
    log_episodes(&mut log, 0..2, 3);
    let mark = log.sync_point().unwrap();
    let partial = log.partial_path().to_path_buf();
    drop(log);
    let cut = dir.path().join("closed.mcap");
    recover::close_prefix(&partial, mark, &cut).unwrap();
    let closed = render_scene(&cut, &last).unwrap();
    assert_eq!((closed.episode, closed.episodes), (1, 2));

    // Bad requests: typed errors that name the file.
    let e = render_scene(
        &path,
        &RenderOptions {
            episode: Some(3),
            ..last
        },
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            LogError::NoSuchEpisode {
                episode: 3,
                episodes: 3,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("episodes.mcap") && e.to_string().contains("0 to 2"));
    let missing = dir.path().join("missing.mcap");
    let e = render_scene(&missing, &last).unwrap_err();
    assert!(matches!(e, LogError::Io { .. }) && e.to_string().contains("missing.mcap"));
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let e = render_scene(&junk, &last).unwrap_err();
    assert!(e.to_string().contains("junk.mcap"), "{e}");
    let tiny = RenderOptions {
        view_px: 10.0,
        ..last
    };
    assert!(matches!(
        render_scene(&path, &tiny),
        Err(LogError::InvalidConfig { .. })
    ));
}

/// The pose error of logging poses at every K-th step, measured on a log written at every step
/// (`--log-step-every 1`): at every step of every logged episode, a viewer of the K log shows
/// the poses of the latest step it carries (every K-th, the last, the reset), and the error is
/// the largest distance over the bodies between their world origins so shown and at the step
/// itself (world poses composed from the parent-relative transforms).
/// `OFFBPG_MCAP=<log> cargo test -p episode-log pose_error_per_step_rate -- --ignored --nocapture`
#[test]
#[ignore]
fn pose_error_per_step_rate() {
    use foxglove::messages as fm;
    use foxglove::Decode;
    let Ok(path) = std::env::var("OFFBPG_MCAP") else {
        eprintln!("set OFFBPG_MCAP to a log written with --log-step-every 1");
        return;
    };
    // Per logged episode: its start, dt, length, and the world origin of every frame after
    // every transforms message (time, frame -> position).
    struct Ep {
        start: u64,
        dt: u64,
        len: u64,
        states: Vec<(u64, BTreeMap<String, [f64; 3]>)>,
    }
    let mut eps: Vec<Ep> = Vec::new();
    let mut next = true;
    let mut latest: BTreeMap<String, (String, Pose)> = BTreeMap::new();
    let world = |latest: &BTreeMap<String, (String, Pose)>| {
        let mut out = BTreeMap::new();
        for name in latest.keys() {
            let mut pose = IDENTITY;
            let mut at = name.as_str();
            let mut ok = false;
            for _ in 0..=latest.len() {
                if at == ROOT_FRAME {
                    ok = true;
                    break;
                }
                let Some((parent, rel)) = latest.get(at) else {
                    break;
                };
                let r = rotate(rel.quat, pose.pos);
                pose = Pose {
                    pos: [rel.pos[0] + r[0], rel.pos[1] + r[1], rel.pos[2] + r[2]],
                    quat: messages::qmul(rel.quat, pose.quat),
                };
                at = parent;
            }
            if ok {
                out.insert(name.clone(), pose.pos);
            }
        }
        out
    };
    recover::read_log(Path::new(&path), |item| {
        let recover::Item::Message {
            channel,
            log_time,
            data,
        } = item
        else {
            return Ok(());
        };
        match channel.topic.as_str() {
            // An episode's transforms start after the previous one's summary (or its scene, in
            // logs that write one per episode); its first is stamped at its start.
            TOPIC_SCENE | TOPIC_EPISODE => next = true,
            TOPIC_TRANSFORMS => {
                if std::mem::take(&mut next) {
                    latest.clear();
                    eps.push(Ep {
                        start: log_time,
                        dt: 0,
                        len: 0,
                        states: Vec::new(),
                    });
                }
                for t in fm::FrameTransforms::decode(data).unwrap().transforms {
                    let (p, q) = (t.translation.unwrap(), t.rotation.unwrap());
                    let pose = Pose {
                        pos: [p.x, p.y, p.z],
                        quat: [q.w, q.x, q.y, q.z],
                    };
                    latest.insert(t.child_frame_id, (t.parent_frame_id, pose));
                }
                let w = world(&latest);
                let ep = eps.last_mut().unwrap();
                match ep.states.last_mut() {
                    Some((time, s)) if *time == log_time => *s = w,
                    _ => ep.states.push((log_time, w)),
                }
            }
            TOPIC_STEP => {
                let s = decode(TOPIC_STEP, data);
                let ep = eps.last_mut().unwrap();
                ep.dt = s["dt_ns"].as_u64().unwrap();
                ep.len = s["length"].as_u64().unwrap();
            }
            _ => {}
        }
        Ok(())
    })
    .unwrap();
    // The state shown at time `t`: the latest one at or before it.
    let at = |ep: &Ep, t: u64| -> BTreeMap<String, [f64; 3]> {
        let i = ep.states.partition_point(|(time, _)| *time <= t);
        ep.states[i.max(1) - 1].1.clone()
    };
    let eps: Vec<Ep> = eps.into_iter().filter(|e| e.len > 0).collect();
    eprintln!("{path}: {} logged episodes", eps.len());
    for k in 1..=6u64 {
        let mut errs: Vec<f64> = Vec::new();
        for ep in &eps {
            for s in 1..=ep.len {
                let shown_step = if s == ep.len { s } else { s - s % k };
                let truth = at(ep, ep.start + s * ep.dt);
                let shown = at(ep, ep.start + shown_step * ep.dt);
                let e = truth
                    .iter()
                    .map(|(name, p)| {
                        let q = shown.get(name).unwrap_or(p);
                        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
                            .sqrt()
                    })
                    .fold(0.0f64, f64::max);
                errs.push(e * 1000.0);
            }
        }
        errs.sort_by(f64::total_cmp);
        let q = |f: f64| errs[((errs.len() - 1) as f64 * f).round() as usize];
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        eprintln!(
            "K = {k}: {} steps, pose error (mm, largest over the bodies): mean {mean:.3}, p50 {:.3}, p95 {:.3}, p99 {:.3}, max {:.3}",
            errs.len(),
            q(0.5),
            q(0.95),
            q(0.99),
            q(1.0)
        );
    }
}

/// A finished log with joints, two logged episodes of five steps, for corruption tests.
fn small_log(path: &Path) -> Vec<u8> {
    let mut log = McapLogger::create(path, config(1)).unwrap();
    log_episodes(&mut log, 0..3, 5);
    log.finish().unwrap();
    std::fs::read(path).unwrap()
}

/// Every reader of a log, on `bytes`: each returns, error or not, and never panics.
fn read_every_way(dir: &Path, bytes: &[u8]) -> Result<(), String> {
    let path = dir.join("corrupt.mcap");
    std::fs::write(&path, bytes).unwrap();
    let run = |what: &str, f: &dyn Fn() -> Result<(), LogError>| -> Result<(), String> {
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => {
                let text = e.to_string();
                if !text.contains("corrupt.mcap") {
                    return Err(format!("{what}: the error does not name the file: {text}"));
                }
                Ok(())
            }
            Err(_) => Err(format!("{what} panicked")),
        }
    };
    run("read_log", &|| {
        recover::read_log(&path, |_| Ok(())).map(|_| ())
    })?;
    run("resume", &|| {
        let out = dir.join("resumed.mcap");
        let mut cfg = config(1);
        cfg.start_time_ns = u64::MAX / 4;
        McapLogger::resume(&out, cfg, &path, true).map(drop)
    })?;
    run("replay", &|| {
        let log = ReplayLog::open(&path)?;
        let (a, b) = log.time_range();
        log.messages_from(a)?;
        log.backfill((a + b) / 2).map(|_| ())
    })?;
    run("render", &|| {
        render::render_scene(&path, &render::RenderOptions::default()).map(|_| ())
    })?;
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
    /// Flipped bits and overwritten runs of bytes anywhere in a finished log: every reader
    /// returns an error naming the file (or reads it), none panics.
    #[test]
    fn a_corrupt_log_is_an_error_never_a_panic(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 0u8..8), 1..4),
        run in proptest::option::of((any::<prop::sample::Index>(), 1usize..2000, any::<u8>())),
    ) {
        let dir = TempDir::new(&format!("corrupt-{}", rand::random::<u32>()));
        let mut bytes = small_log(&dir.path().join("clean.mcap"));
        for (i, bit) in flips {
            let i = i.index(bytes.len());
            bytes[i] ^= 1 << bit;
        }
        if let Some((at, len, byte)) = run {
            let at = at.index(bytes.len());
            let end = (at + len).min(bytes.len());
            bytes[at..end].iter_mut().for_each(|b| *b = byte);
        }
        prop_assert_eq!(read_every_way(dir.path(), &bytes), Ok(()));
    }
}

/// `world` → `arm` (hinge) → `tip` (fixed to the arm), and a free `target` on the world.
fn chain_scene() -> Scene {
    let sphere = |body: usize, r: f64| Geom {
        name: String::new(),
        body,
        kind: GeomKind::Sphere,
        size: [r, 0.0, 0.0],
        pos: [0.0; 3],
        quat: [1.0, 0.0, 0.0, 0.0],
        rgba: [0.5, 0.5, 0.5, 1.0],
        group: 0,
        contype: 1,
        conaffinity: 1,
        mesh: None,
    };
    Scene {
        bodies: vec!["world".into(), "arm".into(), "tip".into(), "target".into()],
        geoms: vec![sphere(1, 0.02), sphere(2, 0.01), sphere(3, 0.01)],
        joints: vec!["hinge".into()],
        parents: vec![0, 0, 1, 0],
        fixed: vec![false, false, true, false],
        meshes: Vec::new(),
    }
}

/// World poses of [`chain_scene`] at angle `a` (the tip 0.1 m along the arm's x).
fn chain_poses(a: f64) -> Vec<Pose> {
    let q = quat_z(a);
    vec![
        IDENTITY,
        Pose {
            pos: [0.0, 0.0, 0.01],
            quat: q,
        },
        Pose {
            pos: [0.1 * a.cos(), 0.1 * a.sin(), 0.01],
            quat: q,
        },
        Pose {
            pos: [0.2, -0.1, 0.01],
            quat: [1.0, 0.0, 0.0, 0.0],
        },
    ]
}

fn chain_episodes(log: &mut McapLogger, range: std::ops::Range<u64>, len: usize) {
    let scene = chain_scene();
    for e in range {
        log.begin_episode(e, &scene, Some(&chain_poses(e as f64)))
            .unwrap();
        for t in 0..len {
            let a = e as f64 + 0.3 * (t + 1) as f64;
            log.step(&StepRecord {
                t,
                observation: &[a, 1.0],
                action: &[0.25 * t as f64, -1.0],
                reward: -0.125 * t as f64,
                poses: &chain_poses(a),
                joint_positions: &[a],
                joint_velocities: &[15.0],
                joint_efforts: &[0.5],
            })
            .unwrap();
        }
        log.end_episode(&summary(e, len)).unwrap();
        // A chunk per episode, as the trainer ends one per update.
        log.end_chunk().unwrap();
    }
}

/// The stamps of `topic` in `msgs` are steps `per_episode` (0: the reset) of each of `n`
/// episodes of `period` ns.
fn assert_stamps(msgs: &[Msg], topic: &str, per_episode: &[u64], n: u64, period: u64) {
    let times: Vec<u64> = msgs
        .iter()
        .filter(|m| m.topic == topic)
        .map(|m| m.log_time)
        .collect();
    let want: Vec<u64> = (0..n)
        .flat_map(|e| per_episode.iter().map(move |s| e * period + s * DT))
        .collect();
    assert_eq!(times, want, "{topic}");
}

#[test]
fn packed_steps_parent_relative_poses_at_every_kth_step_and_a_fixed_body_sent_once() {
    let dir = TempDir::new("packed");
    let path = dir.path().join("e.mcap");
    let (n, len) = (3u64, 7usize);
    let mut cfg = config(1);
    cfg.step_every = 3;
    let mut log = McapLogger::create(&path, cfg.clone()).unwrap();
    chain_episodes(&mut log, 0..n, len);
    log.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let msgs = read_messages(&bytes);
    let period = len as u64 * DT + GAP;
    // Poses and joints at the reset (transforms only), steps 3 and 6, and the last step (7).
    assert_stamps(&msgs, TOPIC_TRANSFORMS, &[0, 3, 6, 7], n, period);
    assert_stamps(&msgs, TOPIC_JOINTS, &[3, 6, 7], n, period);
    let mut tip_sent = 0;
    let mut latest: BTreeMap<String, (String, Pose)> = BTreeMap::new();
    for m in msgs.iter().filter(|m| m.topic == TOPIC_TRANSFORMS) {
        for tf in m.json["transforms"].as_array().unwrap() {
            let child = tf["child_frame_id"].as_str().unwrap().to_string();
            let parent = tf["parent_frame_id"].as_str().unwrap().to_string();
            let want = if child == "tip" { "arm" } else { "world" };
            assert_eq!(parent, want, "{child}");
            tip_sent += usize::from(child == "tip");
            let (t, r) = (&tf["translation"], &tf["rotation"]);
            let f = |v: &Value, k: &str| v[k].as_f64().unwrap_or(0.0);
            let pose = Pose {
                pos: [f(t, "x"), f(t, "y"), f(t, "z")],
                quat: [f(r, "w"), f(r, "x"), f(r, "y"), f(r, "z")],
            };
            latest.insert(child, (parent, pose));
        }
        // Composed back, the tip is where the world poses put it, to the grid.
        let (_, arm) = latest["arm"];
        let (_, tip) = latest["tip"];
        let offset = rotate(arm.quat, tip.pos);
        let world_tip = [
            arm.pos[0] + offset[0],
            arm.pos[1] + offset[1],
            arm.pos[2] + offset[2],
        ];
        let step = (m.log_time % period) / DT;
        let a = (m.log_time / period) as f64 + 0.3 * step as f64;
        let truth = chain_poses(a)[2].pos;
        for k in 0..3 {
            assert!(
                (world_tip[k] - truth[k]).abs() < 4.0 * messages::POSE_RESOLUTION,
                "{world_tip:?} vs {truth:?}"
            );
        }
    }
    assert_eq!(tip_sent, n as usize, "the fixed tip once per episode");
    // One packed /rl/step per episode: every step's action and reward, no observation.
    let steps: Vec<&Value> = msgs
        .iter()
        .filter(|m| m.topic == TOPIC_STEP)
        .map(|m| &m.json)
        .collect();
    assert_eq!(steps.len(), n as usize);
    for s in &steps {
        assert_eq!(s["length"], len as u64);
        assert_eq!(s["action_dim"], 2);
        let actions: Vec<f64> = s["actions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let want: Vec<f64> = (0..len).flat_map(|t| [0.25 * t as f64, -1.0]).collect();
        assert_eq!(actions, want);
        let rewards: Vec<f64> = s["rewards"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(
            rewards,
            (0..len).map(|t| -0.125 * t as f64).collect::<Vec<_>>()
        );
        assert!(s["observations"].as_array().unwrap().is_empty());
    }
    // Packed on the wire: one length-delimited record (tag 5, wire type 2) for the actions.
    let raw = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .find(|m| m.channel.topic == TOPIC_STEP)
        .unwrap();
    assert_eq!(
        raw.data.iter().filter(|&&b| b == (5 << 3 | 5)).count(),
        0,
        "no unpacked floats"
    );
    assert!(raw.data.contains(&(5 << 3 | 2)));
    // The format record says how it was written.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let idx = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == FORMAT_METADATA)
        .unwrap();
    let rec = mcap::read::metadata(&bytes, idx).unwrap();
    assert_eq!(rec.metadata["step_every"], "3");
    assert_eq!(rec.metadata, cfg.format_record().unwrap());

    // Resumed after a crash, with other settings given: the log goes on in its own format and
    // rate, byte for byte.
    let cut = dir.path().join("cut.mcap");
    let mut log = McapLogger::create(&cut, cfg.clone()).unwrap();
    chain_episodes(&mut log, 0..1, len);
    let mark = log.sync_point().unwrap();
    let clock = log.next_episode_ns();
    let killed = dir.path().join("cut.killed");
    std::fs::copy(log.partial_path(), &killed).unwrap();
    drop(log);
    let prev = dir.path().join("cut.prev.mcap");
    recover::close_prefix(&killed, mark, &prev).unwrap();
    let mut other = config(1);
    other.start_time_ns = clock;
    other.keep_observations = true;
    let mut log = McapLogger::resume(&cut, other, &prev, true).unwrap();
    assert_eq!(
        (log.config().step_every, log.config().keep_observations),
        (3, false)
    );
    chain_episodes(&mut log, 1..n, len);
    log.finish().unwrap();
    assert!(
        std::fs::read(&cut).unwrap() == bytes,
        "resumed packed log differs"
    );
}

#[test]
fn a_log_of_the_first_format_continues_in_it() {
    let dir = TempDir::new("perstep");
    let (n, len) = (4u64, 5usize);
    let mut cfg = config(1);
    cfg.format = LogFormat::PerStep;
    let full = dir.path().join("full.mcap");
    let mut log = McapLogger::create(&full, cfg.clone()).unwrap();
    chain_episodes(&mut log, 0..n, len);
    log.finish().unwrap();
    let expect = std::fs::read(&full).unwrap();
    let summary = mcap::Summary::read(&expect).unwrap().unwrap();
    assert!(summary
        .metadata_indexes
        .iter()
        .all(|m| m.name != FORMAT_METADATA));
    let step = summary
        .channels
        .values()
        .find(|c| c.topic == TOPIC_STEP)
        .unwrap();
    assert_eq!(step.schema.as_ref().unwrap().name, "step.Step");
    // World poses for every body, one step message per step.
    let msgs = mcap::MessageStream::new(&expect)
        .unwrap()
        .map(|m| m.unwrap());
    let mut steps = 0;
    for m in msgs {
        if m.channel.topic == TOPIC_TRANSFORMS {
            for tf in decode(TOPIC_TRANSFORMS, &m.data)["transforms"]
                .as_array()
                .unwrap()
            {
                assert_eq!(tf["parent_frame_id"], "world");
            }
        }
        steps += usize::from(m.channel.topic == TOPIC_STEP);
    }
    assert_eq!(steps, n as usize * len);
    // Stopped after two episodes and resumed with today's defaults: still the first format.
    let path = dir.path().join("stop.mcap");
    let mut log = McapLogger::create(&path, cfg).unwrap();
    chain_episodes(&mut log, 0..2, len);
    let clock = log.next_episode_ns();
    log.finish().unwrap();
    let prev = dir.path().join("stop-prev.mcap");
    std::fs::rename(&path, &prev).unwrap();
    let mut now = config(1);
    now.start_time_ns = clock;
    let mut log = McapLogger::resume(&path, now, &prev, true).unwrap();
    assert_eq!(log.config().format, LogFormat::PerStep);
    chain_episodes(&mut log, 2..n, len);
    log.finish().unwrap();
    assert!(
        std::fs::read(&path).unwrap() == expect,
        "resumed first-format log differs"
    );
}

/// [`two_body_scene`] with a tetrahedron drawn on the arm (a named visual mesh, group 2) and
/// the same tetrahedron colliding on the world (an unnamed collision mesh, group 3).
fn mesh_scene() -> Scene {
    let mut scene = two_body_scene();
    scene.joints = vec!["hinge".into()];
    let mesh = |name: &str, body, group, collide: bool, pos| Geom {
        name: name.into(),
        body,
        kind: GeomKind::Mesh,
        size: [0.05; 3],
        pos,
        quat: quat_z(0.3),
        rgba: [0.2, 0.6, 0.3, 1.0],
        group,
        contype: i32::from(collide),
        conaffinity: i32::from(collide),
        mesh: Some(0),
    };
    scene
        .geoms
        .push(mesh("shell", 1, 2, false, [0.02, 0.0, 0.01]));
    scene.geoms.push(mesh("", 0, 3, true, [0.0, 0.1, 0.0]));
    scene.meshes = vec![Mesh {
        name: "tetra".into(),
        vertices: vec![
            [0.0, 0.0, 0.0],
            [0.05, 0.0, 0.0],
            [0.0, 0.05, 0.0],
            [0.0, 0.0, 0.05],
        ],
        faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    }];
    scene
}

/// Episodes `range` of [`mesh_scene`] (as [`log_episodes`], which they follow step for step).
fn mesh_episodes(log: &mut McapLogger, range: std::ops::Range<u64>, len: usize, scene: &Scene) {
    for e in range {
        log.begin_episode(e, scene, Some(&poses(e, 0))).unwrap();
        log_steps(log, e, len, &|t| vec![t as f64]);
        log.end_episode(&summary(e, len)).unwrap();
        if e % 2 == 1 {
            log.end_chunk().unwrap();
        }
    }
}

#[test]
fn mesh_geoms_are_tagged_triangle_lists_in_a_scene_written_once_per_log() {
    let dir = TempDir::new("mesh");
    let (n, len) = (6u64, 4usize);
    let scene = mesh_scene();
    let full = dir.path().join("full.mcap");
    let mut log = McapLogger::create(&full, config(1)).unwrap();
    mesh_episodes(&mut log, 0..n, len, &scene);
    let stats = log.finish().unwrap();
    assert_eq!((stats.episodes, stats.episodes_with_steps), (n, n));
    let expect = std::fs::read(&full).unwrap();
    let msgs = read_messages(&expect);
    assert_eq!(count(&msgs, TOPIC_SCENE), 1, "once per log");
    assert_eq!(count(&msgs, TOPIC_EPISODE), n as usize);
    let s = &msgs.iter().find(|m| m.topic == TOPIC_SCENE).unwrap();
    assert_eq!(s.log_time, 0, "at the first logged episode's start");
    let entities = s.json["entities"].as_array().unwrap();
    let entity = |id: &str| {
        entities
            .iter()
            .find(|e| e["id"] == id)
            .unwrap_or_else(|| panic!("no entity {id} in {entities:?}"))
    };
    let meta = |e: &Value, k: &str| -> String {
        e["metadata"]
            .as_array()
            .unwrap()
            .iter()
            .find(|kv| kv["key"] == k)
            .map(|kv| kv["value"].as_str().unwrap().to_string())
            .unwrap_or_default()
    };
    // The visual mesh: its own entity in its body's frame, tagged in id and metadata.
    let shell = entity("arm/visual/shell");
    assert_eq!(shell["frame_id"], "arm");
    assert_eq!(shell["frame_locked"], true);
    for (k, v) in [
        ("geom", "shell"),
        ("mesh", "tetra"),
        ("group", "2"),
        ("role", "visual"),
    ] {
        assert_eq!(meta(shell, k), v, "{k}");
    }
    let tri = &shell["triangles"][0];
    assert_eq!(tri["points"].as_array().unwrap().len(), 4);
    // The vertices as MuJoCo holds them, in single precision.
    assert!(close(&tri["points"][1], [f64::from(0.05f32), 0.0, 0.0]));
    let indices: Vec<u64> = tri["indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i.as_u64().unwrap())
        .collect();
    assert_eq!(indices, [0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3]);
    // Posed like the primitives: the geom's pos and quat in the body frame.
    assert!(close(&tri["pose"]["position"], [0.02, 0.0, 0.01]));
    let q = quat_z(0.3);
    assert!((tri["pose"]["orientation"]["w"].as_f64().unwrap() - q[0]).abs() < 1e-12);
    assert!((tri["pose"]["orientation"]["z"].as_f64().unwrap() - q[3]).abs() < 1e-12);
    assert!((tri["color"]["g"].as_f64().unwrap() - 0.6).abs() < 1e-6);
    // The collision mesh, unnamed: named after its place in the scene.
    let hull = entity("world/collision/geom6");
    assert_eq!(
        (meta(hull, "role"), meta(hull, "group")),
        ("collision".into(), "3".into())
    );
    // The primitives stay in their body's entity, with their group and role.
    let world = entity("world");
    assert_eq!(meta(world, "geom:post"), "box");
    assert_eq!(meta(world, "class:post"), "group 0, collision");
    assert!(world["triangles"].as_array().unwrap().is_empty());
    assert_eq!(entity("arm")["cylinders"].as_array().unwrap().len(), 2);

    // A stop after episode 3 and a resume: the same bytes, still one scene.
    let path = dir.path().join("stop.mcap");
    let mut log = McapLogger::create(&path, config(1)).unwrap();
    mesh_episodes(&mut log, 0..4, len, &scene);
    let clock = log.next_episode_ns();
    log.finish().unwrap();
    let prev = dir.path().join("stop-prev.mcap");
    std::fs::rename(&path, &prev).unwrap();
    let mut cfg = config(1);
    cfg.start_time_ns = clock;
    let mut log = McapLogger::resume(&path, cfg, &prev, true).unwrap();
    mesh_episodes(&mut log, 4..n, len, &scene);
    let resumed = log.finish().unwrap();
    assert_eq!(resumed.episodes_with_steps, n);
    assert!(std::fs::read(&path).unwrap() == expect, "stop + resume");

    // A scene that changes is written again, at the episode that brings it.
    let path = dir.path().join("changed.mcap");
    let mut log = McapLogger::create(&path, config(1)).unwrap();
    mesh_episodes(&mut log, 0..2, len, &scene);
    let mut moved = scene.clone();
    moved.meshes[0].vertices[3] = [0.0, 0.0, 0.08];
    mesh_episodes(&mut log, 2..4, len, &moved);
    log.finish().unwrap();
    let msgs = read_messages(&std::fs::read(&path).unwrap());
    let scenes: Vec<u64> = msgs
        .iter()
        .filter(|m| m.topic == TOPIC_SCENE)
        .map(|m| m.log_time)
        .collect();
    let period = len as u64 * DT + GAP;
    assert_eq!(scenes, [0, 2 * period]);

    // Bad meshes are refused, naming them.
    let mut bad = scene.clone();
    bad.meshes[0].faces.push([0, 1, 4]);
    let mut log = McapLogger::create(dir.path().join("bad.mcap"), config(1)).unwrap();
    let e = log.begin_episode(0, &bad, None).unwrap_err();
    assert!(
        e.to_string().contains("\"tetra\"") && e.to_string().contains("4 vertices"),
        "{e}"
    );
}

/// Where a log's bytes go: per channel, the messages, their payload bytes, the payload
/// compressed on its own (each chunk's messages of that channel as one zstd frame, at the
/// level of `LEVEL`, default 0 = zstd's default) and the message index records' bytes; then
/// the file's other records. `OFFBPG_MCAP=DIR/episodes.mcap cargo test -p episode-log --release
/// bytes_per_channel -- --ignored --nocapture`.
#[test]
#[ignore]
fn bytes_per_channel() {
    let Ok(path) = std::env::var("OFFBPG_MCAP") else {
        eprintln!("set OFFBPG_MCAP to a log");
        return;
    };
    let level: i32 = std::env::var("LEVEL")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let bytes = std::fs::read(&path).unwrap();
    #[derive(Default)]
    struct Row {
        messages: u64,
        payload: u64,
        alone: u64,
        index: u64,
    }
    let mut topic_of: BTreeMap<u16, String> = BTreeMap::new();
    let mut rows: BTreeMap<String, Row> = BTreeMap::new();
    let (mut chunks, mut chunk_bytes, mut other) = (0u64, 0u64, BTreeMap::<&str, u64>::new());
    let mut joint_msgs = 0u64;
    // Position, velocity and effort of each joint when last carried.
    type Values = (Option<f64>, Option<f64>, Option<f64>);
    let mut last_joint: BTreeMap<String, Values> = BTreeMap::new();
    let mut rest = &bytes[8..];
    while rest.len() >= 9 {
        let op = rest[0];
        let len = u64::from_le_bytes(rest[1..9].try_into().unwrap()) as usize;
        let body = &rest[9..9 + len];
        let size = 9 + len as u64;
        match mcap::parse_record(op, body).unwrap() {
            Record::Channel(c) => {
                topic_of.insert(c.id, c.topic.clone());
                *other.entry("channel").or_default() += size;
            }
            Record::MessageIndex(mi) => {
                rows.entry(topic_of[&mi.channel_id].clone())
                    .or_default()
                    .index += size;
            }
            Record::Chunk { header, data } => {
                chunks += 1;
                chunk_bytes += size;
                let mut per: BTreeMap<u16, Vec<u8>> = BTreeMap::new();
                // What-if settings for /sim/joints: JOINTS_EVERY=K keeps every K-th message,
                // JOINTS_MOVED=1 keeps a joint only when its values changed since the last
                // message that carried it (an approximation: a joint whose values equal those it had when last carried, even in
                // an earlier episode, is left out).
                let joints_every: u64 = std::env::var("JOINTS_EVERY")
                    .ok()
                    .and_then(|s| s.parse().ok())
                    .unwrap_or(1);
                let joints_moved = std::env::var("JOINTS_MOVED").is_ok();
                for r in recover::chunk_records(&header, &data).unwrap() {
                    let r = match r {
                        Record::Message { header: h, data: d }
                            if topic_of.get(&h.channel_id).map(String::as_str)
                                == Some(TOPIC_JOINTS) =>
                        {
                            use foxglove::{Decode, Encode};
                            joint_msgs += 1;
                            if !(joint_msgs - 1).is_multiple_of(joints_every) {
                                continue;
                            }
                            let mut m = foxglove::messages::JointStates::decode(&d[..]).unwrap();
                            if joints_moved {
                                m.joints.retain(|j| {
                                    let v = (j.position, j.velocity, j.effort);
                                    let keep = last_joint.get(&j.name) != Some(&v);
                                    last_joint.insert(j.name.clone(), v);
                                    keep
                                });
                            }
                            let mut buf = Vec::new();
                            m.encode(&mut buf).unwrap();
                            Record::Message {
                                header: h,
                                data: buf.into(),
                            }
                        }
                        r => r,
                    };
                    if let Record::Channel(c) = &r {
                        topic_of.insert(c.id, c.topic.clone());
                    }
                    if let Record::Message { header: h, data: d } = r {
                        let row = rows.entry(topic_of[&h.channel_id].clone()).or_default();
                        row.messages += 1;
                        row.payload += d.len() as u64;
                        // The record as the chunk holds it: header fields, then the payload.
                        let buf = per.entry(h.channel_id).or_default();
                        buf.extend_from_slice(&h.channel_id.to_le_bytes());
                        buf.extend_from_slice(&h.sequence.to_le_bytes());
                        buf.extend_from_slice(&h.log_time.to_le_bytes());
                        buf.extend_from_slice(&h.publish_time.to_le_bytes());
                        buf.extend_from_slice(&d);
                    }
                }
                for (id, buf) in per {
                    rows.get_mut(&topic_of[&id]).unwrap().alone +=
                        zstd::bulk::compress(&buf, level).unwrap().len() as u64;
                }
            }
            Record::Footer(_) => {
                *other.entry("footer").or_default() += size;
                break;
            }
            r => {
                let name = match r {
                    Record::Schema { .. } => "schema",
                    Record::Metadata(_) => "metadata",
                    Record::ChunkIndex(_) => "chunk index",
                    Record::Statistics(_) => "statistics",
                    Record::MetadataIndex(_) => "metadata index",
                    Record::SummaryOffset(_) => "summary offset",
                    Record::DataEnd(_) => "data end",
                    Record::Header(_) => "header",
                    _ => "other",
                };
                *other.entry(name).or_default() += size;
            }
        }
        rest = &rest[9 + len..];
    }
    let total = bytes.len() as u64;
    eprintln!("{path}: {total} B, {chunks} chunks ({chunk_bytes} B)");
    eprintln!("| channel | messages | payload B | compressed alone B | index B | index share |");
    eprintln!("|---|---:|---:|---:|---:|---:|");
    for (topic, r) in &rows {
        eprintln!(
            "| `{topic}` | {} | {} | {} | {} | {:.1} % |",
            r.messages,
            r.payload,
            r.alone,
            r.index,
            100.0 * r.index as f64 / total as f64
        );
    }
    let index: u64 = rows.values().map(|r| r.index).sum();
    eprintln!(
        "message indexes {index} B ({:.1} %), chunks {chunk_bytes} B ({:.1} %), other records {other:?}",
        100.0 * index as f64 / total as f64,
        100.0 * chunk_bytes as f64 / total as f64
    );
}

#[test]
fn a_log_of_the_per_episode_scene_continues_in_it_without_meshes() {
    let dir = TempDir::new("scene-per-episode");
    let (n, len) = (5u64, 3usize);
    let scene = mesh_scene();
    let mut cfg = config(1);
    cfg.scene_once = false;
    let full = dir.path().join("full.mcap");
    let mut log = McapLogger::create(&full, cfg.clone()).unwrap();
    mesh_episodes(&mut log, 0..n, len, &scene);
    log.finish().unwrap();
    let expect = std::fs::read(&full).unwrap();
    let summary = mcap::Summary::read(&expect).unwrap().unwrap();
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == FORMAT_METADATA)
        .unwrap();
    let record = mcap::read::metadata(&expect, index).unwrap();
    assert!(!record.metadata.contains_key("scene"), "{record:?}");
    let msgs = read_messages(&expect);
    assert_eq!(
        count(&msgs, TOPIC_SCENE),
        n as usize,
        "one per logged episode"
    );
    for m in msgs.iter().filter(|m| m.topic == TOPIC_SCENE) {
        let entities = m.json["entities"].as_array().unwrap();
        assert_eq!(entities.len(), 3, "one per body, no mesh entity");
        assert!(entities
            .iter()
            .all(|e| e["triangles"].as_array().unwrap().is_empty()
                && e["metadata"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .all(|kv| kv["key"].as_str().unwrap().starts_with("geom:"))));
    }
    // Resumed with today's defaults: still a scene per episode, the same bytes.
    let path = dir.path().join("stop.mcap");
    let mut log = McapLogger::create(&path, cfg).unwrap();
    mesh_episodes(&mut log, 0..2, len, &scene);
    let clock = log.next_episode_ns();
    log.finish().unwrap();
    let prev = dir.path().join("stop-prev.mcap");
    std::fs::rename(&path, &prev).unwrap();
    let mut now = config(1);
    now.start_time_ns = clock;
    let mut log = McapLogger::resume(&path, now, &prev, true).unwrap();
    assert!(!log.config().writes_scene_once());
    mesh_episodes(&mut log, 2..n, len, &scene);
    log.finish().unwrap();
    assert!(std::fs::read(&path).unwrap() == expect, "stop + resume");
}

#[test]
fn a_seek_backfills_the_one_scene_and_the_episodes_transforms() {
    let dir = TempDir::new("mesh-backfill");
    let (n, len) = (6u64, 4usize);
    let path = dir.path().join("episodes.mcap");
    let mut log = McapLogger::create(&path, config(2)).unwrap(); // episodes 0, 2, 4 logged
    mesh_episodes(&mut log, 0..n, len, &mesh_scene());
    log.finish().unwrap();
    let replay = replay::ReplayLog::open(&path).unwrap();
    let period = len as u64 * DT + GAP;
    let topic = |m: &replay::LoggedMessage| replay.topic(m.channel).unwrap().to_string();
    // Inside episode 4 after its step 2; in the gap after it; during episode 5 (not logged).
    for (t, start, updates) in [
        (4 * period + 2 * DT, 4 * period, 3),
        (4 * period + len as u64 * DT + 1, 4 * period, len + 1),
        (5 * period + DT, 4 * period, len + 1),
        (2 * period, 2 * period, 1),
    ] {
        let b = replay.backfill(t).unwrap();
        let scenes: Vec<u64> = b
            .iter()
            .filter(|m| topic(m) == TOPIC_SCENE)
            .map(|m| m.log_time)
            .collect();
        assert_eq!(scenes, [0], "t = {t}: the one scene");
        let tf: Vec<u64> = b
            .iter()
            .filter(|m| topic(m) == TOPIC_TRANSFORMS)
            .map(|m| m.log_time)
            .collect();
        assert_eq!(tf.len(), updates, "t = {t}: {tf:?}");
        assert_eq!(tf[0], start, "t = {t}: from the episode's reset");
        assert!(b.windows(2).all(|w| w[0].log_time <= w[1].log_time));
    }
}

#[test]
fn meshes_are_drawn_triangle_by_triangle() {
    use render::{render_scene, RenderOptions};
    let dir = TempDir::new("mesh-render");
    let path = dir.path().join("episodes.mcap");
    let mut log = McapLogger::create(&path, config(1)).unwrap();
    mesh_episodes(&mut log, 0..3, 4, &mesh_scene());
    log.finish().unwrap();
    let opts = RenderOptions {
        episode: None,
        ..RenderOptions::default()
    };
    let img = render_scene(&path, &opts).unwrap();
    // Three logged episodes, though the scene is written once.
    assert_eq!((img.episode, img.episodes), (2, 3));
    assert_eq!((img.meshes, img.triangles, img.primitives), (2, 8, 7));
    let shapes = img.svg.matches("<polygon").count() + img.svg.matches("<ellipse").count();
    assert_eq!(shapes, 2 * (img.primitives + img.triangles));
    // Without its meshes the picture has the primitives only.
    let mut plain = mesh_scene();
    plain.meshes.clear();
    let path = dir.path().join("plain.mcap");
    let mut log = McapLogger::create(&path, config(1)).unwrap();
    mesh_episodes(&mut log, 0..1, 4, &plain);
    log.finish().unwrap();
    let img = render_scene(&path, &opts).unwrap();
    assert_eq!((img.meshes, img.triangles, img.primitives), (0, 0, 7));
}

#[test]
fn joint_states_at_a_rate_of_their_own_named_in_the_format_record_and_kept_on_resume() {
    let dir = TempDir::new("joints-rate");
    let (n, len) = (4u64, 7usize);
    let mut cfg = config(1);
    cfg.joints_every = Some(3);
    let full = dir.path().join("full.mcap");
    let mut log = McapLogger::create(&full, cfg.clone()).unwrap();
    chain_episodes(&mut log, 0..n, len);
    log.finish().unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let msgs = read_messages(&bytes);
    let period = len as u64 * DT + GAP;
    // Poses at the reset and every step; joint states at steps 3, 6 and the last (7).
    assert_stamps(
        &msgs,
        TOPIC_TRANSFORMS,
        &(0..=7).collect::<Vec<u64>>(),
        n,
        period,
    );
    assert_stamps(&msgs, TOPIC_JOINTS, &[3, 6, 7], n, period);
    // Each joint state carries the values of its own step.
    let joints: Vec<&Value> = msgs
        .iter()
        .filter(|m| m.topic == TOPIC_JOINTS)
        .map(|m| &m.json)
        .collect();
    let pos = joints[0]["joints"][0]["position"].as_f64().unwrap();
    assert!((pos - 0.9).abs() < 1e-5, "step 3 of episode 0: {pos}");
    let rec = cfg.format_record().unwrap();
    assert_eq!(rec["joints_every"], "3");
    // At the poses' rate the record is the one logs had before this setting.
    let mut same = config(1);
    same.joints_every = Some(same.step_every);
    assert!(!same.format_record().unwrap().contains_key("joints_every"));

    // Resumed with other settings given, the log goes on at its own joint rate, byte for byte.
    let first = dir.path().join("first.mcap");
    let mut log = McapLogger::create(&first, cfg.clone()).unwrap();
    chain_episodes(&mut log, 0..2, len);
    let clock = log.next_episode_ns();
    log.finish().unwrap();
    let path = dir.path().join("resumed.mcap");
    let mut other = config(1);
    other.start_time_ns = clock;
    let mut log = McapLogger::resume(&path, other, &first, true).unwrap();
    chain_episodes(&mut log, 2..n, len);
    log.finish().unwrap();
    assert!(
        std::fs::read(&path).unwrap() == bytes,
        "resumed at its own joint rate"
    );
}
