//! The payloads, as the `foxglove` SDK's protobuf types, and the conversions from MuJoCo
//! conventions to Foxglove's. The `/rl` and `/train` records are our own protobuf messages,
//! described by the SDK's `Encode` derive (schema names `steps.Steps`, `episode.Episode`,
//! `iteration.Iteration`; `step.Step` in logs of the first format).

use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, Duration, FrameTransform, FrameTransforms, JointState,
    JointStates, KeyValuePair, Point3, Pose as FoxPose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, Timestamp, TriangleListPrimitive, Vector3,
};

use crate::scene::{Geom, GeomKind, Mesh, Pose};

/// One environment step (`/rl/step` of the first format, [`crate::LogFormat::PerStep`]).
#[derive(Clone, Debug, PartialEq, foxglove::Encode)]
pub struct Step {
    /// Global episode index.
    pub episode: u64,
    /// Step index within the episode.
    pub t: u64,
    /// The observation the action was chosen on, on the display grid ([`VALUE_RESOLUTION`]) in
    /// single precision: a log for viewing.
    pub observation: Vec<f32>,
    /// The action applied, likewise.
    pub action: Vec<f32>,
    /// The reward received.
    pub reward: f64,
}

/// A repeated scalar field written packed (one length-delimited record holding the values
/// back to back), as proto3 declares repeated scalars by default; the SDK's derive writes a
/// `Vec` as one record per element. Readers accept both encodings.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Packed<T>(pub Vec<T>);

impl<T: foxglove::protobuf::ProtobufField> foxglove::protobuf::ProtobufField for Packed<T> {
    fn field_type() -> foxglove::prost_types::field_descriptor_proto::Type {
        T::field_type()
    }

    fn wire_type() -> u32 {
        2 // length-delimited
    }

    fn write_tagged(&self, field_number: u32, buf: &mut impl foxglove::bytes::BufMut) {
        // An empty packed field is left out, as proto3 does.
        if self.0.is_empty() {
            return;
        }
        let tag = (field_number << 3) | Self::wire_type();
        foxglove::protobuf::encode_varint(u64::from(tag), buf);
        self.write(buf);
    }

    fn write(&self, buf: &mut impl foxglove::bytes::BufMut) {
        let len: usize = self.0.iter().map(|v| v.encoded_len()).sum();
        foxglove::protobuf::encode_varint(len as u64, buf);
        for v in &self.0 {
            v.write(buf);
        }
    }

    fn repeating() -> bool {
        true
    }

    fn encoded_len(&self) -> usize {
        let len: usize = self.0.iter().map(|v| v.encoded_len()).sum();
        foxglove::protobuf::encoded_len_varint(len as u64) + len
    }

    fn encoded_len_tagged(&self, field_number: u32) -> usize {
        if self.0.is_empty() {
            return 0;
        }
        let tag = (field_number << 3) | Self::wire_type();
        foxglove::protobuf::encoded_len_varint(u64::from(tag)) + self.encoded_len()
    }
}

/// All steps of one logged episode (`/rl/step`, schema `steps.Steps`), written once when the
/// episode ends: arrays of `length` rows, row-major.
#[derive(Clone, Debug, PartialEq, foxglove::Encode)]
pub struct Steps {
    /// Global episode index.
    pub episode: u64,
    /// Steps in the arrays.
    pub length: u64,
    /// Simulated time between steps (ns): step `t` is stamped `start + (t + 1)·dt_ns`.
    pub dt_ns: u64,
    /// Components per action.
    pub action_dim: u64,
    /// The actions applied (`length × action_dim`), on the display grid
    /// ([`VALUE_RESOLUTION`]) in single precision.
    pub actions: Packed<f32>,
    /// The reward of every step, in double precision.
    pub rewards: Packed<f64>,
    /// Components per observation (0 unless the log keeps observations).
    pub observation_dim: u64,
    /// The observation each action was chosen on (`length × observation_dim`), likewise;
    /// empty unless the log keeps observations (joints and transforms carry the state).
    pub observations: Packed<f32>,
}

/// Summary of one learning rollout (`/rl/episode`).
#[derive(Clone, Debug, PartialEq, foxglove::Encode)]
pub struct Episode {
    /// Global episode index.
    pub episode: u64,
    /// Training iteration the episode belongs to.
    pub iteration: u64,
    /// Undiscounted return.
    pub episode_return: f64,
    /// Steps taken.
    pub length: u64,
    /// Ended by the task's termination condition.
    pub terminated: bool,
    /// Ended by the horizon or by divergence.
    pub truncated: bool,
    /// The simulation went unstable; the episode was cut.
    pub diverged: bool,
    /// Chosen by active sampling, not drawn from the policy.
    pub active_pick: bool,
}

/// One policy update (`/train/iteration`); the optional fields are absent when not computed.
#[derive(Clone, Debug, PartialEq, foxglove::Encode)]
pub struct Iteration {
    /// Iteration index.
    pub iteration: u64,
    /// Learning rollouts used so far.
    pub rollouts: u64,
    /// Mean return of the mean policy on the held-out start states.
    pub eval_return: Option<f64>,
    /// Euclidean norm of the gradient estimate.
    pub grad_norm: f64,
    /// Posterior variance of the Bayesian-quadrature gradient estimate.
    pub bq_variance: Option<f64>,
}

/// Simulated time as a Foxglove timestamp (seconds since the log's epoch). The clock is checked
/// against `u32` seconds by the logger.
pub(crate) fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn vec3(v: [f64; 3]) -> Vector3 {
    Vector3 {
        x: v[0],
        y: v[1],
        z: v[2],
    }
}

/// MuJoCo stores quaternions as (w, x, y, z); Foxglove wants {x, y, z, w}.
pub fn foxglove_quat(wxyz: [f64; 4]) -> [f64; 4] {
    [wxyz[1], wxyz[2], wxyz[3], wxyz[0]]
}

fn quat(wxyz: [f64; 4]) -> Quaternion {
    let [x, y, z, w] = foxglove_quat(wxyz);
    Quaternion { x, y, z, w }
}

fn fox_pose(pos: [f64; 3], quat_wxyz: [f64; 4]) -> Option<FoxPose> {
    Some(FoxPose {
        position: Some(vec3(pos)),
        orientation: Some(quat(quat_wxyz)),
    })
}

fn color(c: [f32; 4]) -> Option<Color> {
    Some(Color {
        r: f64::from(c[0]),
        g: f64::from(c[1]),
        b: f64::from(c[2]),
        a: f64::from(c[3]),
    })
}

/// Rotates `v` by the unit quaternion `q` given in MuJoCo order (w, x, y, z).
pub(crate) fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let (w, u) = (q[0], [q[1], q[2], q[3]]);
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    // v' = v + 2 w (u × v) + 2 u × (u × v)
    let uv = cross(u, v);
    let uuv = cross(u, uv);
    [
        v[0] + 2.0 * (w * uv[0] + uuv[0]),
        v[1] + 2.0 * (w * uv[1] + uuv[1]),
        v[2] + 2.0 * (w * uv[2] + uuv[2]),
    ]
}

/// Display resolution of positions (m), angles and quaternion components: 2⁻²⁰ ≈ 9.5e-7.
pub const POSE_RESOLUTION: f64 = 1.0 / (1u64 << 20) as f64;
/// Display resolution of joint velocities and efforts, observations and actions:
/// 2⁻¹⁴ ≈ 6.1e-5 (in their own units).
pub const VALUE_RESOLUTION: f64 = 1.0 / (1u64 << 14) as f64;

/// `x` rounded to the nearest multiple of `res` (a power of two, so the result is exact and its
/// low mantissa bits are zero: zstd compresses them away). Non-finite values stay as they are.
pub fn grid(x: f64, res: f64) -> f64 {
    if x.is_finite() {
        (x / res).round() * res
    } else {
        x
    }
}

/// A pose on the display grid ([`POSE_RESOLUTION`]).
pub(crate) fn grid_pose(p: &Pose) -> Pose {
    Pose {
        pos: p.pos.map(|x| grid(x, POSE_RESOLUTION)),
        quat: p.quat.map(|x| grid(x, POSE_RESOLUTION)),
    }
}

/// The pose of `child` in the frame of `parent` (both world poses, unit quaternions):
/// translation `R_pᵀ (x_c − x_p)`, rotation `q_p* ⊗ q_c`.
pub(crate) fn relative(parent: &Pose, child: &Pose) -> Pose {
    let [w, x, y, z] = parent.quat;
    let conj = [w, -x, -y, -z];
    let d = [
        child.pos[0] - parent.pos[0],
        child.pos[1] - parent.pos[1],
        child.pos[2] - parent.pos[2],
    ];
    Pose {
        pos: rotate(conj, d),
        quat: qmul(conj, child.quat),
    }
}

/// The Hamilton product `a ⊗ b` of quaternions in MuJoCo order (w, x, y, z).
pub(crate) fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The frame tree of a logged scene: frame names, each frame's parent frame (`None`: the root
/// frame) and whether it is fixed to its parent.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Frames {
    pub names: Vec<String>,
    pub parents: Vec<Option<usize>>,
    pub fixed: Vec<bool>,
}

/// Parent → each body frame whose pose relative to its parent frame, on the display grid
/// ([`grid_pose`]), changed since `last` (all frames when `last` is empty), skipping the root;
/// a frame fixed to its parent is sent only when `last` has none for it. `last` is updated.
/// Foxglove keeps a frame's latest transform and composes the tree itself, so a pose that did
/// not move by a grid step is not sent again. With no parents (every frame hangs from `root`)
/// these are the world poses.
pub(crate) fn frame_transforms(
    ns: u64,
    root: &str,
    frames: &Frames,
    poses: &[Pose],
    last: &mut Vec<Option<Pose>>,
) -> FrameTransforms {
    let ts = timestamp(ns);
    let n = frames.names.len();
    last.resize(n, None);
    let mut transforms = Vec::with_capacity(n);
    for i in 0..n {
        let name = &frames.names[i];
        if name.as_str() == root {
            continue;
        }
        let fixed = frames.fixed.get(i).copied().unwrap_or(false);
        if fixed && last[i].is_some() {
            continue;
        }
        let parent = frames.parents.get(i).copied().flatten();
        let p = match parent {
            Some(j) => grid_pose(&relative(&poses[j], &poses[i])),
            None => grid_pose(&poses[i]),
        };
        if last[i].as_ref() == Some(&p) {
            continue;
        }
        last[i] = Some(p);
        transforms.push(FrameTransform {
            timestamp: Some(ts),
            parent_frame_id: parent
                .map_or(root, |j| frames.names[j].as_str())
                .to_string(),
            child_frame_id: name.clone(),
            translation: Some(vec3(p.pos)),
            rotation: Some(quat(p.quat)),
        });
    }
    FrameTransforms { transforms }
}

/// Joint names with positions ([`POSE_RESOLUTION`]), velocities and efforts
/// ([`VALUE_RESOLUTION`]) (`/sim/joints`).
pub(crate) fn joint_states(
    ns: u64,
    names: &[String],
    position: &[f64],
    velocity: &[f64],
    effort: &[f64],
) -> JointStates {
    let joints = names
        .iter()
        .enumerate()
        .map(|(i, name)| JointState {
            name: name.clone(),
            position: position.get(i).map(|&x| grid(x, POSE_RESOLUTION)),
            velocity: velocity.get(i).map(|&x| grid(x, VALUE_RESOLUTION)),
            acceleration: None,
            effort: effort.get(i).map(|&x| grid(x, VALUE_RESOLUTION)),
        })
        .collect();
    JointStates {
        timestamp: Some(timestamp(ns)),
        joints,
    }
}

/// The primitives: heightfields, meshes and unknown kinds are not drawn as one.
pub(crate) fn drawable(kind: GeomKind) -> bool {
    !matches!(kind, GeomKind::Hfield | GeomKind::Mesh | GeomKind::Other(_))
}

/// A geom's role: `collision` if it can collide (`contype` or `conaffinity` set), else `visual`.
pub fn geom_role(g: &Geom) -> &'static str {
    if g.collides() {
        "collision"
    } else {
        "visual"
    }
}

/// One frame-locked entity per body (id and frame = the body's frame name) holding the
/// primitives of all its geoms, posed in the body frame.
///
/// With `meshes` (logs that write their scene once, [`crate::McapLogConfig::scene_once`]), also
/// every named geom's group and role in its body's metadata (`class:NAME` → `group G,
/// visual|collision`), and one more frame-locked entity per mesh geom whose mesh is in
/// `meshes`: id `BODY/ROLE/GEOM` (`GEOM` is the geom's name, `geom<i>` for the i-th geom of the
/// scene if unnamed), frame the body's, metadata `geom`, `mesh`, `group` and `role`, holding one
/// `TriangleListPrimitive` posed at the geom's `pos`/`quat` in the body frame: the mesh's
/// vertices as `points` and its faces as `indices`. Without (logs of the per-episode scene),
/// the primitives only, as those logs always had them.
pub(crate) fn scene_update(
    ns: u64,
    frames: &[String],
    geoms: &[Geom],
    meshes: Option<&[Mesh]>,
    plane_extent: f64,
) -> SceneUpdate {
    let ts = timestamp(ns);
    let entity = |frame: &str, id: String| SceneEntity {
        timestamp: Some(ts),
        frame_id: frame.to_string(),
        id,
        lifetime: Some(Duration::new(0, 0)),
        frame_locked: true,
        ..Default::default()
    };
    let mut entities: Vec<SceneEntity> = frames
        .iter()
        .map(|name| entity(name, name.clone()))
        .collect();
    let kv = |key: String, value: String| KeyValuePair { key, value };
    for g in geoms.iter().filter(|g| drawable(g.kind)) {
        let e = &mut entities[g.body];
        if !g.name.is_empty() {
            e.metadata.push(kv(
                format!("geom:{}", g.name),
                format!("{:?}", g.kind).to_lowercase(),
            ));
            if meshes.is_some() {
                e.metadata.push(kv(
                    format!("class:{}", g.name),
                    format!("group {}, {}", g.group, geom_role(g)),
                ));
            }
        }
        add_geom(e, g, plane_extent);
    }
    for (i, g) in geoms.iter().enumerate() {
        let Some(mesh) = g
            .mesh
            .filter(|_| g.kind == GeomKind::Mesh)
            .and_then(|k| meshes?.get(k))
        else {
            continue;
        };
        let label = if g.name.is_empty() {
            format!("geom{i}")
        } else {
            g.name.clone()
        };
        let role = geom_role(g);
        let frame = &frames[g.body];
        let mut e = entity(frame, format!("{frame}/{role}/{label}"));
        e.metadata = vec![
            kv("geom".into(), label),
            kv("mesh".into(), mesh.name.clone()),
            kv("group".into(), g.group.to_string()),
            kv("role".into(), role.into()),
        ];
        e.triangles.push(triangle_list(g, mesh));
        entities.push(e);
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// A mesh geom as one indexed triangle list in its body frame.
fn triangle_list(g: &Geom, mesh: &Mesh) -> TriangleListPrimitive {
    TriangleListPrimitive {
        pose: fox_pose(g.pos, g.quat),
        points: mesh
            .vertices
            .iter()
            .map(|v| Point3 {
                x: f64::from(v[0]),
                y: f64::from(v[1]),
                z: f64::from(v[2]),
            })
            .collect(),
        color: color(g.rgba),
        colors: Vec::new(),
        indices: mesh.faces.iter().flatten().copied().collect(),
    }
}

/// MuJoCo sizes are half-sizes and radii; Foxglove primitives take full sizes (diameters, edge
/// lengths). Capsules become a cylinder between the two cap centres plus two spheres.
fn add_geom(e: &mut SceneEntity, g: &Geom, plane_extent: f64) {
    let color = color(g.rgba);
    let [s0, s1, s2] = g.size;
    match g.kind {
        GeomKind::Sphere => e.spheres.push(SpherePrimitive {
            pose: fox_pose(g.pos, g.quat),
            size: Some(vec3([2.0 * s0; 3])),
            color,
        }),
        GeomKind::Ellipsoid => e.spheres.push(SpherePrimitive {
            pose: fox_pose(g.pos, g.quat),
            size: Some(vec3([2.0 * s0, 2.0 * s1, 2.0 * s2])),
            color,
        }),
        GeomKind::Box => e.cubes.push(CubePrimitive {
            pose: fox_pose(g.pos, g.quat),
            size: Some(vec3([2.0 * s0, 2.0 * s1, 2.0 * s2])),
            color,
        }),
        GeomKind::Cylinder => e.cylinders.push(CylinderPrimitive {
            pose: fox_pose(g.pos, g.quat),
            size: Some(vec3([2.0 * s0, 2.0 * s0, 2.0 * s1])),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color,
        }),
        GeomKind::Capsule => {
            e.cylinders.push(CylinderPrimitive {
                pose: fox_pose(g.pos, g.quat),
                size: Some(vec3([2.0 * s0, 2.0 * s0, 2.0 * s1])),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color,
            });
            for sign in [-1.0, 1.0] {
                let off = rotate(g.quat, [0.0, 0.0, sign * s1]);
                let centre = [g.pos[0] + off[0], g.pos[1] + off[1], g.pos[2] + off[2]];
                e.spheres.push(SpherePrimitive {
                    pose: fox_pose(centre, g.quat),
                    size: Some(vec3([2.0 * s0; 3])),
                    color,
                });
            }
        }
        GeomKind::Plane => {
            // size = (half-x, half-y, grid spacing); a zero half-size means infinite. Drawn as
            // a thin slab whose top face is the plane (z = 0 in the geom frame).
            const THICKNESS: f64 = 1e-3;
            let half = |h: f64| if h > 0.0 { h } else { plane_extent / 2.0 };
            let off = rotate(g.quat, [0.0, 0.0, -THICKNESS / 2.0]);
            let centre = [g.pos[0] + off[0], g.pos[1] + off[1], g.pos[2] + off[2]];
            e.cubes.push(CubePrimitive {
                pose: fox_pose(centre, g.quat),
                size: Some(vec3([2.0 * half(s0), 2.0 * half(s1), THICKNESS])),
                color,
            });
        }
        GeomKind::Hfield | GeomKind::Mesh | GeomKind::Other(_) => {}
    }
}
