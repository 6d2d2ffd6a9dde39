//! What is drawn: the bodies (frames) of a model and the geoms attached to them.
//!
//! Poses and geoms are the simulator's own types, so there is one definition of each.

use crate::error::LogError;

/// A body's pose in the world frame, MuJoCo conventions (`xpos`, `xquat` as (w, x, y, z)).
pub use sim::BodyPose as Pose;
/// One MuJoCo geom, in MuJoCo's conventions (sizes are half-sizes and radii).
pub use sim::GeomInfo as Geom;
/// Geometry kinds, as MuJoCo's `mjtGeom`. Heightfields and unknown kinds are not drawn; a mesh
/// is drawn from its [`Scene::meshes`] entry.
pub use sim::GeomKind;
/// A compiled mesh: vertices in the mesh frame and triangles (MuJoCo's `mesh_vert`, `mesh_face`).
pub use sim::MeshData as Mesh;

/// What a model looks like: its bodies (frames) and the geoms attached to them.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Scene {
    /// Body names in MuJoCo order; index 0 is normally `world`. A body named `world` is the
    /// root frame and gets no transform; an empty name is logged as `body<i>`.
    pub bodies: Vec<String>,
    /// Geoms to draw.
    pub geoms: Vec<Geom>,
    /// Joint names in MuJoCo order, for `/sim/joints` (empty: no joint states are logged).
    pub joints: Vec<String>,
    /// The parent body of every body, in scene order (MuJoCo's `body_parentid`: a body's
    /// parent comes before it, the first body is its own parent). Transforms are sent relative
    /// to the parent body, so that Foxglove composes the tree; empty: every body hangs from
    /// the root frame (world poses).
    pub parents: Vec<usize>,
    /// Bodies rigidly fixed to their parent (no joint, not mocap), in scene order: their
    /// transform is sent once per logged episode. Empty: none.
    pub fixed: Vec<bool>,
    /// The meshes that mesh geoms name ([`Geom::mesh`] indexes this list). A mesh geom whose
    /// mesh is not here is not drawn.
    pub meshes: Vec<Mesh>,
}

pub(crate) fn frame_name(i: usize, name: &str) -> String {
    if name.is_empty() {
        format!("body{i}")
    } else {
        name.to_string()
    }
}

pub(crate) fn finite(xs: &[f64]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

/// Checks a scene and returns its frame tree (frame names, parents, fixed bodies).
pub(crate) fn validate_scene(
    episode: u64,
    scene: &Scene,
) -> Result<crate::messages::Frames, LogError> {
    let bad = |reason: String| LogError::InvalidScene { episode, reason };
    let frames: Vec<String> = scene
        .bodies
        .iter()
        .enumerate()
        .map(|(i, n)| frame_name(i, n))
        .collect();
    let mut seen = std::collections::BTreeSet::new();
    for f in &frames {
        if !seen.insert(f.as_str()) {
            return Err(bad(format!("body name {f:?} appears twice")));
        }
    }
    for (i, g) in scene.geoms.iter().enumerate() {
        let label = if g.name.is_empty() {
            format!("geom {i}")
        } else {
            format!("geom {i} ({:?})", g.name)
        };
        if g.body >= frames.len() {
            return Err(bad(format!(
                "{label} is attached to body {} but the scene has {} bodies",
                g.body,
                frames.len()
            )));
        }
        if !finite(&g.size) || g.size.iter().any(|&s| s < 0.0) {
            return Err(bad(format!(
                "{label} has size {:?}; sizes must be finite and >= 0",
                g.size
            )));
        }
        if !finite(&g.pos) || !finite(&g.quat) || !g.rgba.iter().all(|c| c.is_finite()) {
            return Err(bad(format!("{label} has a non-finite pos, quat or rgba")));
        }
        let n2: f64 = g.quat.iter().map(|q| q * q).sum();
        if (n2 - 1.0).abs() > 1e-6 {
            return Err(bad(format!(
                "{label} has quaternion {:?} (w,x,y,z) of norm {}; expected a unit quaternion",
                g.quat,
                n2.sqrt()
            )));
        }
    }
    for (k, m) in scene.meshes.iter().enumerate() {
        if !m.vertices.iter().all(|v| v.iter().all(|x| x.is_finite())) {
            return Err(bad(format!(
                "mesh {k} ({:?}) has a non-finite vertex",
                m.name
            )));
        }
        let nv = m.vertices.len();
        if let Some(f) = m.faces.iter().find(|f| f.iter().any(|&i| i as usize >= nv)) {
            return Err(bad(format!(
                "mesh {k} ({:?}) has face {f:?} but {nv} vertices",
                m.name
            )));
        }
    }
    let n = frames.len();
    for (what, len) in [
        ("parents", scene.parents.len()),
        ("fixed", scene.fixed.len()),
    ] {
        if len != 0 && len != n {
            return Err(bad(format!(
                "{len} {what} entries for {n} bodies (give one per body, or none)"
            )));
        }
    }
    let mut parents = vec![None; n];
    for (i, &p) in scene.parents.iter().enumerate() {
        if p >= n || (p >= i && !(i == 0 && p == 0)) {
            return Err(bad(format!(
                "body {i} ({:?}) has parent {p}; a parent must be an earlier body",
                frames[i]
            )));
        }
        if p != i && frames[p] != crate::ROOT_FRAME {
            parents[i] = Some(p);
        }
    }
    Ok(crate::messages::Frames {
        names: frames,
        parents,
        fixed: if scene.fixed.is_empty() {
            vec![false; n]
        } else {
            scene.fixed.clone()
        },
    })
}
