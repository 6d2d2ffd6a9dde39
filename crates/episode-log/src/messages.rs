//! Serialisable message payloads (JSON field names as the schemas in [`crate::schemas`]) and the
//! conversions from MuJoCo conventions to Foxglove's.

use serde::Serialize;

use crate::scene::{Geom, GeomKind, Pose};

/// Foxglove `time`: seconds and nanoseconds since the log's epoch (here: simulated time).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub(crate) struct Time {
    pub sec: u64,
    pub nsec: u32,
}

impl Time {
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl From<[f64; 3]> for Vector3 {
    fn from(v: [f64; 3]) -> Self {
        Self {
            x: v[0],
            y: v[1],
            z: v[2],
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// MuJoCo stores quaternions as (w, x, y, z); Foxglove wants {x, y, z, w}.
pub fn foxglove_quat(wxyz: [f64; 4]) -> [f64; 4] {
    [wxyz[1], wxyz[2], wxyz[3], wxyz[0]]
}

impl Quaternion {
    pub fn from_mujoco(wxyz: [f64; 4]) -> Self {
        let [x, y, z, w] = foxglove_quat(wxyz);
        Self { x, y, z, w }
    }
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

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct FoxPose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

impl FoxPose {
    fn new(pos: [f64; 3], quat_wxyz: [f64; 4]) -> Self {
        Self {
            position: pos.into(),
            orientation: Quaternion::from_mujoco(quat_wxyz),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

impl From<[f32; 4]> for Color {
    fn from(c: [f32; 4]) -> Self {
        Self {
            r: f64::from(c[0]),
            g: f64::from(c[1]),
            b: f64::from(c[2]),
            a: f64::from(c[3]),
        }
    }
}

#[derive(Serialize)]
pub(crate) struct FrameTransform<'a> {
    pub timestamp: Time,
    pub parent_frame_id: &'a str,
    pub child_frame_id: &'a str,
    pub translation: Vector3,
    pub rotation: Quaternion,
}

#[derive(Serialize)]
pub(crate) struct FrameTransforms<'a> {
    pub transforms: Vec<FrameTransform<'a>>,
}

impl<'a> FrameTransforms<'a> {
    /// `world` → each body frame, skipping the root itself.
    pub fn new(ns: u64, root: &'a str, frames: &'a [String], poses: &[Pose]) -> Self {
        let timestamp = Time::from_ns(ns);
        let transforms = frames
            .iter()
            .zip(poses)
            .filter(|(name, _)| name.as_str() != root)
            .map(|(name, p)| FrameTransform {
                timestamp,
                parent_frame_id: root,
                child_frame_id: name,
                translation: p.pos.into(),
                rotation: Quaternion::from_mujoco(p.quat),
            })
            .collect();
        Self { transforms }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct CubePrimitive {
    pub pose: FoxPose,
    pub size: Vector3,
    pub color: Color,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct SpherePrimitive {
    pub pose: FoxPose,
    pub size: Vector3,
    pub color: Color,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct CylinderPrimitive {
    pub pose: FoxPose,
    pub size: Vector3,
    pub bottom_scale: f64,
    pub top_scale: f64,
    pub color: Color,
}

#[derive(Serialize)]
pub(crate) struct KeyValuePair {
    pub key: String,
    pub value: String,
}

/// Placeholder element type of the primitive lists offbpg leaves empty.
#[derive(Serialize)]
pub(crate) struct Unused {}

#[derive(Serialize)]
pub(crate) struct SceneEntity<'a> {
    pub timestamp: Time,
    pub frame_id: &'a str,
    pub id: &'a str,
    pub lifetime: Time,
    pub frame_locked: bool,
    pub metadata: Vec<KeyValuePair>,
    pub arrows: Vec<Unused>,
    pub cubes: Vec<CubePrimitive>,
    pub spheres: Vec<SpherePrimitive>,
    pub cylinders: Vec<CylinderPrimitive>,
    pub lines: Vec<Unused>,
    pub triangles: Vec<Unused>,
    pub texts: Vec<Unused>,
    pub models: Vec<Unused>,
}

#[derive(Serialize)]
pub(crate) struct SceneUpdate<'a> {
    pub deletions: Vec<Unused>,
    pub entities: Vec<SceneEntity<'a>>,
}

impl<'a> SceneUpdate<'a> {
    /// One frame-locked entity per body (id and frame = the body's frame name) holding the
    /// primitives of all its geoms, posed in the body frame.
    pub fn new(ns: u64, frames: &'a [String], geoms: &[Geom], plane_extent: f64) -> Self {
        let timestamp = Time::from_ns(ns);
        let mut entities: Vec<SceneEntity<'a>> = frames
            .iter()
            .map(|name| SceneEntity {
                timestamp,
                frame_id: name,
                id: name,
                lifetime: Time { sec: 0, nsec: 0 },
                frame_locked: true,
                metadata: Vec::new(),
                arrows: Vec::new(),
                cubes: Vec::new(),
                spheres: Vec::new(),
                cylinders: Vec::new(),
                lines: Vec::new(),
                triangles: Vec::new(),
                texts: Vec::new(),
                models: Vec::new(),
            })
            .collect();
        for g in geoms.iter().filter(|g| drawable(g.kind)) {
            let e = &mut entities[g.body];
            if !g.name.is_empty() {
                e.metadata.push(KeyValuePair {
                    key: format!("geom:{}", g.name),
                    value: format!("{:?}", g.kind).to_lowercase(),
                });
            }
            add_geom(e, g, plane_extent);
        }
        Self {
            deletions: Vec::new(),
            entities,
        }
    }
}

/// Heightfields, meshes and unknown kinds are not drawn.
pub(crate) fn drawable(kind: GeomKind) -> bool {
    !matches!(kind, GeomKind::Hfield | GeomKind::Mesh | GeomKind::Other(_))
}

/// MuJoCo sizes are half-sizes and radii; Foxglove primitives take full sizes (diameters, edge
/// lengths). Capsules become a cylinder between the two cap centres plus two spheres.
fn add_geom(e: &mut SceneEntity<'_>, g: &Geom, plane_extent: f64) {
    let color = Color::from(g.rgba);
    let [s0, s1, s2] = g.size;
    match g.kind {
        GeomKind::Sphere => e.spheres.push(SpherePrimitive {
            pose: FoxPose::new(g.pos, g.quat),
            size: [2.0 * s0; 3].into(),
            color,
        }),
        GeomKind::Ellipsoid => e.spheres.push(SpherePrimitive {
            pose: FoxPose::new(g.pos, g.quat),
            size: [2.0 * s0, 2.0 * s1, 2.0 * s2].into(),
            color,
        }),
        GeomKind::Box => e.cubes.push(CubePrimitive {
            pose: FoxPose::new(g.pos, g.quat),
            size: [2.0 * s0, 2.0 * s1, 2.0 * s2].into(),
            color,
        }),
        GeomKind::Cylinder => e.cylinders.push(CylinderPrimitive {
            pose: FoxPose::new(g.pos, g.quat),
            size: [2.0 * s0, 2.0 * s0, 2.0 * s1].into(),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color,
        }),
        GeomKind::Capsule => {
            e.cylinders.push(CylinderPrimitive {
                pose: FoxPose::new(g.pos, g.quat),
                size: [2.0 * s0, 2.0 * s0, 2.0 * s1].into(),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color,
            });
            for sign in [-1.0, 1.0] {
                let off = rotate(g.quat, [0.0, 0.0, sign * s1]);
                let centre = [g.pos[0] + off[0], g.pos[1] + off[1], g.pos[2] + off[2]];
                e.spheres.push(SpherePrimitive {
                    pose: FoxPose::new(centre, g.quat),
                    size: [2.0 * s0; 3].into(),
                    color,
                });
            }
        }
        GeomKind::Hfield | GeomKind::Mesh | GeomKind::Other(_) => {}
        GeomKind::Plane => {
            // size = (half-x, half-y, grid spacing); a zero half-size means infinite. Drawn as
            // a thin slab whose top face is the plane (z = 0 in the geom frame).
            const THICKNESS: f64 = 1e-3;
            let half = |h: f64| if h > 0.0 { h } else { plane_extent / 2.0 };
            let off = rotate(g.quat, [0.0, 0.0, -THICKNESS / 2.0]);
            let centre = [g.pos[0] + off[0], g.pos[1] + off[1], g.pos[2] + off[2]];
            e.cubes.push(CubePrimitive {
                pose: FoxPose::new(centre, g.quat),
                size: [2.0 * half(s0), 2.0 * half(s1), THICKNESS].into(),
                color,
            });
        }
    }
}

#[derive(Serialize)]
pub(crate) struct Log<'a> {
    pub timestamp: Time,
    pub level: u8,
    pub message: &'a str,
    pub name: &'a str,
    pub file: &'a str,
    pub line: u32,
}

#[derive(Serialize)]
pub(crate) struct Step<'a> {
    pub episode: u64,
    pub t: usize,
    pub observation: &'a [f64],
    pub action: &'a [f64],
    pub reward: f64,
}

#[derive(Serialize)]
pub(crate) struct Episode {
    pub episode: u64,
    pub iteration: u64,
    #[serde(rename = "return")]
    pub ret: f64,
    pub length: usize,
    pub terminated: bool,
    pub truncated: bool,
    pub diverged: bool,
    pub active_pick: bool,
}

#[derive(Serialize)]
pub(crate) struct Iteration {
    pub iteration: u64,
    pub rollouts: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_return: Option<f64>,
    pub grad_norm: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bq_variance: Option<f64>,
}
