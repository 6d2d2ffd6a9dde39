//! A picture of a logged episode, drawn from the log alone: [`render_scene`].
//!
//! Reads the scene in force for the episode (the latest `/sim/scene`, `foxglove.SceneUpdate`:
//! frame-locked entities, the geoms as cube, sphere and cylinder primitives and the meshes as
//! triangle lists, in the body frame) and the episode's `/sim/transforms`
//! (`foxglove.FrameTransforms`, parent → body, composed up to `world`: world poses and
//! parent-relative ones both read), poses every primitive in the world at one
//! moment of the episode and projects it orthographically in two views side by side:
//!
//! - front: the x–z plane seen from −y (right = +x, up = +z);
//! - top: the x–y plane seen from +z (right = +x, up = +y).
//!
//! A sphere primitive (an ellipsoid in general) projects to the ellipse of its projected shape
//! matrix; a cylinder (its axis is the primitive's z, as in Foxglove) to the convex hull of its
//! two end discs; a cube to the hull of its eight corners; each triangle of a triangle list to
//! itself, shaded by how squarely it faces the view (a list of more than [`MAX_TRIANGLES`]
//! triangles to the hull of its points). Primitives are painted far to near
//! (painter's order on their centres, to the micrometre; at equal depth cubes, spheres, then
//! cylinders, so that a capsule's cylinder covers the inner halves of its end spheres). Painting
//! by centres is exact for the separate links of an arm and approximate where solids
//! interpenetrate. Thin slabs (the log's drawing of planes) are drawn but do
//! not set the picture's extent.
//!
//! A logged episode is the run of `/sim/transforms` messages between two episode summaries
//! (`/rl/episode`) or scenes: a log writes its scene once, or (logs written before meshes were
//! drawn) once per logged episode.
//!
//! The file is read with the crate's own record reader ([`crate::recover`]), one chunk in
//! memory at a time, so finished logs and logs closed at a sync point (no summary section)
//! both draw.

use std::f64::consts::PI;
use std::fmt::Write as _;
use std::path::Path;
use std::rc::Rc;

use foxglove::messages as fm;
use foxglove::Decode;

use crate::error::LogError;
use crate::recover::{read_log, Item};
use crate::{ROOT_FRAME, TOPIC_EPISODE, TOPIC_SCENE, TOPIC_TRANSFORMS};

/// The narrowest view [`render_scene`] draws, in pixels.
pub const MIN_VIEW_PX: f64 = 50.0;
/// The widest view [`render_scene`] draws, in pixels (an SVG scales; larger only costs).
pub const MAX_VIEW_PX: f64 = 10_000.0;
/// The most triangles of one triangle list drawn one by one; a larger list is drawn as the
/// outline (convex hull) of its points, so that the picture stays small.
pub const MAX_TRIANGLES: usize = 2000;

/// What [`render_scene`] draws: which moment of which logged episode, and how large.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Which logged episode: 0 is the first whose scene is in the log (with `log_every` K the
    /// logged episodes are every K-th one); `None` the last.
    pub episode: Option<usize>,
    /// The moment of the episode: 0 is the reset pose, N the N-th pose update after it; past
    /// the end, or `None`, the last.
    pub frame: Option<usize>,
    /// Width (and height) of each view in pixels, at least [`MIN_VIEW_PX`].
    pub view_px: f64,
}

impl Default for RenderOptions {
    /// The first logged episode at its last pose, 420-pixel views.
    fn default() -> Self {
        Self {
            episode: Some(0),
            frame: None,
            view_px: 420.0,
        }
    }
}

/// A drawn scene: the SVG document and what it shows.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneImage {
    /// The SVG document (front and top views side by side).
    pub svg: String,
    /// Primitives (cubes, spheres, cylinders) drawn in each view.
    pub primitives: usize,
    /// Triangle lists (meshes) drawn in each view, and their triangles drawn one by one.
    pub meshes: usize,
    pub triangles: usize,
    /// The logged episode drawn (0-based among the logged ones).
    pub episode: usize,
    /// Logged episodes (scenes) in the file.
    pub episodes: usize,
    /// The pose update drawn (0: the reset).
    pub frame: usize,
    /// Pose updates in the episode, the reset one included.
    pub frames: usize,
}

/// Draws one moment of one logged episode of the MCAP log at `path` as SVG.
///
/// Errors name the file: [`LogError::Io`] when it cannot be read or is not an MCAP file,
/// [`LogError::NoSuchEpisode`] when `opts.episode` is past the last logged episode,
/// [`LogError::Decode`] for a scene or transforms message that does not decode,
/// [`LogError::Render`] when there is nothing to draw, and [`LogError::InvalidConfig`] for a
/// view narrower than [`MIN_VIEW_PX`].
pub fn render_scene(path: &Path, opts: &RenderOptions) -> Result<SceneImage, LogError> {
    if !(opts.view_px.is_finite() && (MIN_VIEW_PX..=MAX_VIEW_PX).contains(&opts.view_px)) {
        return Err(LogError::InvalidConfig {
            field: "view_px",
            value: opts.view_px.to_string(),
            reason: "must be 50 to 10000 pixels",
        });
    }
    let snap = snapshot(path, opts.episode, opts.frame)?;
    let title = format!(
        "{}: logged episode {} of {}, pose update {} of {}",
        path.display(),
        snap.episode,
        snap.episodes,
        snap.frame,
        snap.frames - 1
    );
    let count = |f: fn(&Kind) -> bool| snap.solids.iter().filter(|s| f(&s.kind)).count();
    Ok(SceneImage {
        svg: render(&snap, &title, opts.view_px),
        primitives: count(|k| matches!(k, Kind::Sphere | Kind::Cylinder | Kind::Cube)),
        meshes: snap.meshes,
        triangles: count(|k| *k == Kind::Triangle),
        episode: snap.episode,
        episodes: snap.episodes,
        frame: snap.frame,
        frames: snap.frames,
    })
}

/// A rigid pose: position and unit quaternion (w, x, y, z).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pose {
    p: [f64; 3],
    q: [f64; 4],
}

impl Pose {
    const IDENTITY: Pose = Pose {
        p: [0.0; 3],
        q: [1.0, 0.0, 0.0, 0.0],
    };

    fn from_fox(p: Option<&fm::Pose>) -> Pose {
        let Some(p) = p else {
            return Pose::IDENTITY;
        };
        let pos = p.position.as_ref().map_or([0.0; 3], |v| [v.x, v.y, v.z]);
        let q = p
            .orientation
            .as_ref()
            .map_or([1.0, 0.0, 0.0, 0.0], |q| [q.w, q.x, q.y, q.z]);
        Pose { p: pos, q }
    }

    /// `self ∘ other`.
    fn then(&self, other: &Pose) -> Pose {
        let r = rotate(self.q, other.p);
        Pose {
            p: [self.p[0] + r[0], self.p[1] + r[1], self.p[2] + r[2]],
            q: qmul(self.q, other.q),
        }
    }

    /// The rotation matrix (columns are the frame's axes in the parent).
    fn matrix(&self) -> [[f64; 3]; 3] {
        let cols = [
            rotate(self.q, [1.0, 0.0, 0.0]),
            rotate(self.q, [0.0, 1.0, 0.0]),
            rotate(self.q, [0.0, 0.0, 1.0]),
        ];
        let mut m = [[0.0; 3]; 3];
        for (c, col) in cols.iter().enumerate() {
            for r in 0..3 {
                m[r][c] = col[r];
            }
        }
        m
    }
}

fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// `v` rotated by `q` (w, x, y, z), normalised first: logged quaternions are on the display
/// grid, so only nearly of unit norm.
fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    crate::messages::rotate(q.map(|c| c / n), v)
}

/// One primitive posed in the world.
#[derive(Debug, Clone)]
struct Solid {
    kind: Kind,
    /// The pose; of a triangle or a hull, the centroid of its points (no rotation).
    pose: Pose,
    /// Full sizes along the primitive's axes (diameters, edge lengths, cylinder height).
    size: [f64; 3],
    rgba: [f64; 4],
    /// A triangle's three corners, or the points of a hull, in the world.
    points: Vec<[f64; 3]>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Sphere,
    Cylinder,
    Cube,
    /// One triangle of a triangle list.
    Triangle,
    /// A triangle list of more than [`MAX_TRIANGLES`] drawn as its outline.
    Hull,
}

impl Solid {
    /// A cube much thinner in one axis than the others: how the log draws a plane.
    fn is_slab(&self) -> bool {
        let (lo, hi) = self
            .size
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(l, h), &s| (l.min(s), h.max(s)));
        self.kind == Kind::Cube && lo <= 1.5e-3 && hi >= 10.0 * lo.max(1e-9)
    }
}

/// The world poses of the bodies and the primitives of one logged episode at one moment.
struct Snapshot {
    solids: Vec<Solid>,
    /// Pose updates in the episode (the reset one included).
    frames: usize,
    /// Which update is drawn.
    frame: usize,
    /// Logged episodes in the file, and which one is drawn.
    episodes: usize,
    episode: usize,
    /// Triangle lists drawn.
    meshes: usize,
}

fn color(c: Option<&fm::Color>) -> [f64; 4] {
    c.map_or([0.6, 0.6, 0.6, 1.0], |c| [c.r, c.g, c.b, c.a])
}

fn size3(v: Option<&fm::Vector3>) -> [f64; 3] {
    v.map_or([0.0; 3], |v| [v.x, v.y, v.z])
}

fn unreadable(path: &Path, reason: String) -> LogError {
    LogError::Render {
        path: path.to_path_buf(),
        reason,
    }
}

/// An encoded scene, shared by the episodes it is in force for.
type Payload = Rc<Vec<u8>>;
/// Transforms messages in log order: (log time, payload).
type Updates = Vec<(u64, Vec<u8>)>;

/// Reads logged episode `episode` (None: the last) from `path` and poses it at update `frame`
/// (None: the last), in one pass over the file.
fn snapshot(
    path: &Path,
    episode: Option<usize>,
    frame: Option<usize>,
) -> Result<Snapshot, LogError> {
    // Logged episodes so far; the scene in force (the latest); the transforms of the episode
    // being read, with the scene in force when it began; the chosen episode's (with `episode`
    // None, the latest so far).
    let mut episodes = 0usize;
    let mut any_scene = false;
    let mut scene_now: Option<Payload> = None;
    let mut group: Updates = Vec::new();
    let mut group_scene: Option<Payload> = None;
    let mut chosen: Option<(Option<Payload>, Updates)> = None;
    let mut close = |group: &mut Updates, group_scene: &mut Option<Payload>| {
        if group.is_empty() {
            return;
        }
        if episode.is_none_or(|k| k == episodes) {
            chosen = Some((group_scene.take(), std::mem::take(group)));
        }
        group.clear();
        episodes += 1;
    };
    read_log(path, |item| {
        let Item::Message {
            channel,
            log_time,
            data,
        } = item
        else {
            return Ok(());
        };
        match channel.topic.as_str() {
            TOPIC_SCENE => {
                close(&mut group, &mut group_scene);
                scene_now = Some(Rc::new(data.to_vec()));
                any_scene = true;
            }
            TOPIC_EPISODE => close(&mut group, &mut group_scene),
            TOPIC_TRANSFORMS => {
                if group.is_empty() {
                    group_scene = scene_now.clone();
                }
                group.push((log_time, data.to_vec()));
            }
            _ => {}
        }
        Ok(())
    })?;
    close(&mut group, &mut group_scene);
    let Some((scene, updates)) = chosen else {
        if !any_scene {
            return Err(unreadable(
                path,
                format!("it has no {TOPIC_SCENE} message (was any episode logged? see train --log-every)"),
            ));
        }
        if episodes == 0 {
            return Err(unreadable(
                path,
                format!("no logged episode has a {TOPIC_TRANSFORMS} message"),
            ));
        }
        return Err(LogError::NoSuchEpisode {
            path: path.to_path_buf(),
            episode: episode.unwrap_or(0),
            episodes,
        });
    };
    let scenes = episodes;
    let episode = episode.unwrap_or(scenes - 1);
    let decode_err = |topic| {
        move |source| LogError::Decode {
            path: path.to_path_buf(),
            topic,
            source,
        }
    };
    let Some(scene) = scene else {
        return Err(unreadable(
            path,
            format!("logged episode {episode} has transforms before any {TOPIC_SCENE} message"),
        ));
    };
    let scene = fm::SceneUpdate::decode(&scene[..]).map_err(decode_err(TOPIC_SCENE))?;
    // Transforms logged at the same time are one pose update.
    let mut poses: Vec<(u64, Vec<fm::FrameTransform>)> = Vec::new();
    for (time, data) in &updates {
        let t = fm::FrameTransforms::decode(&data[..]).map_err(decode_err(TOPIC_TRANSFORMS))?;
        match poses.last_mut() {
            Some((last, list)) if last == time => list.extend(t.transforms),
            _ => poses.push((*time, t.transforms)),
        }
    }
    let last = poses.len() - 1;
    let frame = frame.unwrap_or(last).min(last);
    // The latest transform of every frame (child → parent and pose in the parent), composed
    // up to the root: transforms may be world poses or relative to a parent body.
    let mut latest: std::collections::BTreeMap<String, (String, Pose)> = Default::default();
    for (_, list) in &poses[..=frame] {
        for t in list {
            let pose = Pose::from_fox(Some(&fm::Pose {
                position: t.translation,
                orientation: t.rotation,
            }));
            latest.insert(t.child_frame_id.clone(), (t.parent_frame_id.clone(), pose));
        }
    }
    let mut bodies: std::collections::BTreeMap<String, Pose> = Default::default();
    for name in latest.keys() {
        if let Some(p) = compose(&latest, name) {
            bodies.insert(name.clone(), p);
        }
    }
    let mut solids = Vec::new();
    for e in &scene.entities {
        let frame_pose = if e.frame_id == ROOT_FRAME || e.frame_id.is_empty() {
            Pose::IDENTITY
        } else {
            *bodies.get(&e.frame_id).ok_or_else(|| {
                unreadable(
                    path,
                    format!(
                        "entity {:?} is in frame {:?}, which the transforms of episode {episode} do not place in {ROOT_FRAME}",
                        e.id, e.frame_id
                    ),
                )
            })?
        };
        let mut add = |kind, pose: Option<&fm::Pose>, size, c: Option<&fm::Color>| {
            solids.push(Solid {
                kind,
                pose: frame_pose.then(&Pose::from_fox(pose)),
                size,
                rgba: color(c),
                points: Vec::new(),
            })
        };
        for s in &e.spheres {
            add(
                Kind::Sphere,
                s.pose.as_ref(),
                size3(s.size.as_ref()),
                s.color.as_ref(),
            );
        }
        for c in &e.cylinders {
            add(
                Kind::Cylinder,
                c.pose.as_ref(),
                size3(c.size.as_ref()),
                c.color.as_ref(),
            );
        }
        for c in &e.cubes {
            add(
                Kind::Cube,
                c.pose.as_ref(),
                size3(c.size.as_ref()),
                c.color.as_ref(),
            );
        }
    }
    let mut meshes = 0;
    for e in &scene.entities {
        for t in &e.triangles {
            let frame_pose = if e.frame_id == ROOT_FRAME || e.frame_id.is_empty() {
                Pose::IDENTITY
            } else {
                match bodies.get(&e.frame_id) {
                    Some(p) => *p,
                    None => continue,
                }
            };
            let pose = frame_pose.then(&Pose::from_fox(t.pose.as_ref()));
            if add_triangles(&mut solids, &pose, t) {
                meshes += 1;
            }
        }
    }
    if solids.is_empty() {
        return Err(unreadable(
            path,
            format!(
                "the scene of episode {episode} has no sphere, cylinder, cube or triangle to draw"
            ),
        ));
    }
    Ok(Snapshot {
        solids,
        frames: poses.len(),
        frame,
        episodes: scenes,
        episode,
        meshes,
    })
}

/// Adds the triangles of a triangle list posed at `pose` in the world (each its own solid, or
/// past [`MAX_TRIANGLES`] one hull of its points); returns whether it drew anything. Indices
/// out of range and a last incomplete triple are skipped.
fn add_triangles(solids: &mut Vec<Solid>, pose: &Pose, t: &fm::TriangleListPrimitive) -> bool {
    let world: Vec<[f64; 3]> = t
        .points
        .iter()
        .map(|p| {
            pose.then(&Pose {
                p: [p.x, p.y, p.z],
                q: Pose::IDENTITY.q,
            })
            .p
        })
        .filter(|p| p.iter().all(|x| x.is_finite()))
        .collect();
    if world.len() != t.points.len() {
        return false;
    }
    let triples: Vec<[usize; 3]> = if t.indices.is_empty() {
        (0..world.len() / 3)
            .map(|k| [3 * k, 3 * k + 1, 3 * k + 2])
            .collect()
    } else {
        t.indices
            .chunks_exact(3)
            .map(|c| [c[0] as usize, c[1] as usize, c[2] as usize])
            .filter(|c| c.iter().all(|&i| i < world.len()))
            .collect()
    };
    if triples.is_empty() {
        return false;
    }
    let rgba = color(t.color.as_ref());
    let centroid = |pts: &[[f64; 3]]| {
        let n = pts.len() as f64;
        let mut c = [0.0; 3];
        for p in pts {
            for (ck, pk) in c.iter_mut().zip(p) {
                *ck += pk / n;
            }
        }
        Pose {
            p: c,
            q: Pose::IDENTITY.q,
        }
    };
    let solid = |kind, points: Vec<[f64; 3]>| Solid {
        kind,
        pose: centroid(&points),
        size: [0.0; 3],
        rgba,
        points,
    };
    if triples.len() > MAX_TRIANGLES {
        solids.push(solid(Kind::Hull, world));
    } else {
        for c in triples {
            solids.push(solid(Kind::Triangle, c.map(|i| world[i]).to_vec()));
        }
    }
    true
}

/// The world pose of `frame` through the chain of its parents' transforms; `None` when the
/// chain does not reach the root frame (a parent never placed, or a cycle).
fn compose(
    latest: &std::collections::BTreeMap<String, (String, Pose)>,
    frame: &str,
) -> Option<Pose> {
    let mut pose = Pose::IDENTITY;
    let mut at = frame;
    for _ in 0..=latest.len() {
        if at == ROOT_FRAME {
            return Some(pose);
        }
        let (parent, rel) = latest.get(at)?;
        pose = rel.then(&pose);
        at = parent;
    }
    None
}

/// A view: the world axes that map to screen right and screen up, and the depth axis (towards
/// the viewer).
#[derive(Clone, Copy)]
struct View {
    name: &'static str,
    right: [f64; 3],
    up: [f64; 3],
    toward: [f64; 3],
    labels: (&'static str, &'static str),
}

const FRONT: View = View {
    name: "front (x–z, seen from −y)",
    right: [1.0, 0.0, 0.0],
    up: [0.0, 0.0, 1.0],
    toward: [0.0, -1.0, 0.0],
    labels: ("x", "z"),
};
const TOP: View = View {
    name: "top (x–y, seen from +z)",
    right: [1.0, 0.0, 0.0],
    up: [0.0, 1.0, 0.0],
    toward: [0.0, 0.0, 1.0],
    labels: ("x", "y"),
};

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The outline of a solid in a view's plane (world units), as a polygon or an ellipse.
enum Outline {
    Polygon(Vec<[f64; 2]>),
    /// Centre, semi-axes and the angle of the first axis (radians, from screen right).
    Ellipse([f64; 2], [f64; 2], f64),
}

fn project(v: &View, x: [f64; 3]) -> [f64; 2] {
    [dot(v.right, x), dot(v.up, x)]
}

fn outline(v: &View, s: &Solid) -> Outline {
    let m = s.pose.matrix();
    let axis = |c: usize| [m[0][c], m[1][c], m[2][c]];
    let half = s.size.map(|x| x / 2.0);
    let at = |local: [f64; 3]| {
        let mut w = s.pose.p;
        for c in 0..3 {
            for (r, wr) in w.iter_mut().enumerate() {
                *wr += m[r][c] * local[c];
            }
        }
        project(v, w)
    };
    match s.kind {
        Kind::Triangle => Outline::Polygon(s.points.iter().map(|&p| project(v, p)).collect()),
        Kind::Hull => Outline::Polygon(hull(s.points.iter().map(|&p| project(v, p)).collect())),
        Kind::Sphere => {
            // The ellipsoid x = p + R diag(a) u, |u| = 1 projects to the ellipse with shape
            // matrix S = P R diag(a²) Rᵀ Pᵀ; its semi-axes are √eigenvalues.
            let mut sm = [[0.0; 2]; 2];
            let rows = [v.right, v.up];
            for i in 0..2 {
                for j in 0..2 {
                    sm[i][j] = (0..3)
                        .map(|c| dot(rows[i], axis(c)) * dot(rows[j], axis(c)) * half[c] * half[c])
                        .sum();
                }
            }
            let (a, b, c) = (sm[0][0], sm[0][1], sm[1][1]);
            let mean = 0.5 * (a + c);
            let d = (0.25 * (a - c) * (a - c) + b * b).sqrt();
            let (l1, l2) = (mean + d, (mean - d).max(0.0));
            let angle = 0.5 * (2.0 * b).atan2(a - c);
            Outline::Ellipse(project(v, s.pose.p), [l1.sqrt(), l2.sqrt()], angle)
        }
        Kind::Cylinder => {
            let n = 72;
            let mut pts = Vec::with_capacity(2 * n);
            for z in [-half[2], half[2]] {
                for k in 0..n {
                    let t = 2.0 * PI * k as f64 / n as f64;
                    pts.push(at([half[0] * t.cos(), half[1] * t.sin(), z]));
                }
            }
            Outline::Polygon(hull(pts))
        }
        Kind::Cube => {
            let mut pts = Vec::with_capacity(8);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    for sz in [-1.0, 1.0] {
                        pts.push(at([sx * half[0], sy * half[1], sz * half[2]]));
                    }
                }
            }
            Outline::Polygon(hull(pts))
        }
    }
}

/// Convex hull (monotone chain), counter-clockwise.
fn hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let turn = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut h: Vec<[f64; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = h.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while h.len() >= start + 2 && turn(h[h.len() - 2], h[h.len() - 1], p) <= 0.0 {
                h.pop();
            }
            h.push(p);
        }
        h.pop();
    }
    h
}

/// Bounds of an outline: (min x, min y, max x, max y).
fn bounds(o: &Outline) -> [f64; 4] {
    match o {
        Outline::Polygon(p) => p.iter().fold(
            [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ],
            |b, q| {
                [
                    b[0].min(q[0]),
                    b[1].min(q[1]),
                    b[2].max(q[0]),
                    b[3].max(q[1]),
                ]
            },
        ),
        Outline::Ellipse(c, r, a) => {
            let (ca, sa) = (a.cos(), a.sin());
            let hx = ((r[0] * ca).powi(2) + (r[1] * sa).powi(2)).sqrt();
            let hy = ((r[0] * sa).powi(2) + (r[1] * ca).powi(2)).sqrt();
            [c[0] - hx, c[1] - hy, c[0] + hx, c[1] + hy]
        }
    }
}

/// |cos| of the angle between a triangle's normal and the view's depth axis (0 edge-on).
fn facing(v: &View, p: &[[f64; 3]]) -> f64 {
    let d = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let (a, b) = (d(p[1], p[0]), d(p[2], p[0]));
    let n = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let len = dot(n, n).sqrt();
    if len > 0.0 {
        (dot(n, v.toward) / len).abs()
    } else {
        0.0
    }
}

fn rgb(c: [f64; 4], shade: f64) -> String {
    let ch = |x: f64| ((x * shade).clamp(0.0, 1.0) * 255.0).round() as u8;
    format!("#{:02x}{:02x}{:02x}", ch(c[0]), ch(c[1]), ch(c[2]))
}

/// Both views as one SVG document.
fn render(snap: &Snapshot, title: &str, view_px: f64) -> String {
    let views = [FRONT, TOP];
    let outlines: Vec<Vec<(f64, &Solid, Outline)>> = views
        .iter()
        .map(|v| {
            let mut o: Vec<(f64, &Solid, Outline)> = snap
                .solids
                .iter()
                .map(|s| (dot(v.toward, s.pose.p), s, outline(v, s)))
                .collect();
            // Far to near; at equal depth (a capsule's cylinder and caps) boxes, then spheres,
            // then cylinders, so a cylinder covers the inner halves of its caps.
            let rank = |s: &Solid| match s.kind {
                Kind::Hull | Kind::Triangle => 0,
                Kind::Cube => 1,
                Kind::Sphere => 2,
                Kind::Cylinder => 3,
            };
            o.sort_by(|a, b| {
                let (da, db) = ((a.0 * 1e6).round(), (b.0 * 1e6).round());
                da.total_cmp(&db).then(rank(a.1).cmp(&rank(b.1)))
            });
            o
        })
        .collect();
    // One scale for both views: the extent of everything but slabs, plus a margin.
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut extents = Vec::new();
    for per_view in &outlines {
        let mut vb = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for (_, s, o) in per_view {
            if s.is_slab() {
                continue;
            }
            let ob = bounds(o);
            vb = [
                vb[0].min(ob[0]),
                vb[1].min(ob[1]),
                vb[2].max(ob[2]),
                vb[3].max(ob[3]),
            ];
        }
        b[0] = b[0].min(vb[0]);
        b[2] = b[2].max(vb[2]);
        extents.push(vb);
    }
    let margin = 0.08 * (b[2] - b[0]).max(1e-3);
    let span = extents
        .iter()
        .map(|e| (e[2] - e[0]).max(e[3] - e[1]))
        .fold(0.0f64, f64::max)
        + 2.0 * margin;
    let scale = view_px / span;
    let (head, gap) = (44.0, 24.0);
    let width = 2.0 * view_px + 3.0 * gap;
    let height = view_px + head + 40.0;
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0}" height="{height:.0}" viewBox="0 0 {width:.0} {height:.0}" font-family="sans-serif" font-size="13">"##
    );
    let _ = writeln!(svg, r##"<rect width="100%" height="100%" fill="white"/>"##);
    let _ = writeln!(
        svg,
        r##"<text x="{gap}" y="20" font-size="15">{}</text>"##,
        xml_escape(title)
    );
    for (i, (v, per_view)) in views.iter().zip(&outlines).enumerate() {
        let e = extents[i];
        // Centre each view's content in its square.
        let cx = 0.5 * (e[0] + e[2]);
        let cy = 0.5 * (e[1] + e[3]);
        let x0 = gap + i as f64 * (view_px + gap);
        let y0 = head;
        let sx = |x: f64| x0 + view_px / 2.0 + (x - cx) * scale;
        let sy = |y: f64| y0 + view_px / 2.0 - (y - cy) * scale;
        let _ = writeln!(
            svg,
            r##"<clipPath id="v{i}"><rect x="{x0:.1}" y="{y0:.1}" width="{view_px:.1}" height="{view_px:.1}"/></clipPath>"##
        );
        let _ = writeln!(
            svg,
            r##"<rect x="{x0:.1}" y="{y0:.1}" width="{view_px:.1}" height="{view_px:.1}" fill="#f7f7f7" stroke="#999"/>"##
        );
        let _ = writeln!(
            svg,
            r##"<text x="{:.1}" y="{:.1}">{}</text>"##,
            x0,
            y0 - 6.0,
            xml_escape(v.name)
        );
        let _ = writeln!(svg, r##"<g clip-path="url(#v{i})">"##);
        for (_, s, o) in per_view {
            // A triangle is shaded by how squarely it faces the viewer.
            let shade = match s.kind {
                Kind::Triangle => 0.55 + 0.45 * facing(v, &s.points),
                _ => 1.0,
            };
            let fill = rgb(s.rgba, shade);
            let stroke = rgb(s.rgba, 0.6 * shade);
            let opacity = s.rgba[3].clamp(0.05, 1.0);
            match o {
                Outline::Polygon(p) => {
                    let pts: Vec<String> = p
                        .iter()
                        .map(|q| format!("{:.2},{:.2}", sx(q[0]), sy(q[1])))
                        .collect();
                    let _ = writeln!(
                        svg,
                        r##"<polygon points="{}" fill="{fill}" fill-opacity="{opacity:.2}" stroke="{stroke}" stroke-width="0.8"/>"##,
                        pts.join(" ")
                    );
                }
                Outline::Ellipse(c, r, a) => {
                    let _ = writeln!(
                        svg,
                        r##"<ellipse cx="{:.2}" cy="{:.2}" rx="{:.2}" ry="{:.2}" transform="rotate({:.2} {:.2} {:.2})" fill="{fill}" fill-opacity="{opacity:.2}" stroke="{stroke}" stroke-width="0.8"/>"##,
                        sx(c[0]),
                        sy(c[1]),
                        r[0] * scale,
                        r[1] * scale,
                        -a.to_degrees(),
                        sx(c[0]),
                        sy(c[1])
                    );
                }
            }
        }
        let _ = writeln!(svg, "</g>");
        // Axes through the world origin, if it is in view, and a 10 cm scale bar.
        let (ox, oy) = (sx(0.0), sy(0.0));
        let inside = |x: f64, y: f64| x >= x0 && x <= x0 + view_px && y >= y0 && y <= y0 + view_px;
        if inside(ox, oy) {
            let l = 0.1 * scale;
            let _ = writeln!(
                svg,
                r##"<g stroke-width="1.5"><line x1="{ox:.1}" y1="{oy:.1}" x2="{:.1}" y2="{oy:.1}" stroke="#c00"/><line x1="{ox:.1}" y1="{oy:.1}" x2="{ox:.1}" y2="{:.1}" stroke="#070"/></g><text x="{:.1}" y="{:.1}" fill="#c00">{}</text><text x="{:.1}" y="{:.1}" fill="#070">{}</text>"##,
                ox + l,
                oy - l,
                ox + l + 3.0,
                oy + 4.0,
                v.labels.0,
                ox - 4.0,
                oy - l - 4.0,
                v.labels.1
            );
        }
        let bar = 0.1 * scale;
        let (bx, by) = (x0 + 10.0, y0 + view_px + 20.0);
        let _ = writeln!(
            svg,
            r##"<line x1="{bx:.1}" y1="{by:.1}" x2="{:.1}" y2="{by:.1}" stroke="black" stroke-width="2"/><text x="{:.1}" y="{:.1}">10 cm</text>"##,
            bx + bar,
            bx + bar + 6.0,
            by + 4.0
        );
    }
    let _ = writeln!(svg, "</svg>");
    svg
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cylinder_along_x_projects_to_its_length_and_diameter() {
        // Foxglove cylinders run along their z axis: turn z onto world x (90° about y).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let s = Solid {
            kind: Kind::Cylinder,
            pose: Pose {
                p: [0.2, 0.0, 0.0],
                q: [h, 0.0, h, 0.0],
            },
            size: [0.1, 0.1, 0.4],
            rgba: [1.0; 4],
            points: Vec::new(),
        };
        let front = bounds(&outline(&FRONT, &s));
        let want = [0.0, -0.05, 0.4, 0.05];
        for k in 0..4 {
            assert!((front[k] - want[k]).abs() < 1e-3, "{front:?}");
        }
        // Seen end-on nothing is long: along the axis it is a disc of the diameter.
        let end = View {
            right: [0.0, 1.0, 0.0],
            up: [0.0, 0.0, 1.0],
            ..FRONT
        };
        let b = bounds(&outline(&end, &s));
        assert!((b[2] - b[0] - 0.1).abs() < 1e-3 && (b[3] - b[1] - 0.1).abs() < 1e-3);
    }

    #[test]
    fn an_ellipsoid_projects_to_the_ellipse_of_its_axes() {
        // Semi-axes 0.3, 0.1, 0.2 turned 90° about z: x-extent 0.1, y-extent 0.3.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let s = Solid {
            kind: Kind::Sphere,
            pose: Pose {
                p: [1.0, 2.0, 3.0],
                q: [h, 0.0, 0.0, h],
            },
            size: [0.6, 0.2, 0.4],
            rgba: [1.0; 4],
            points: Vec::new(),
        };
        let b = bounds(&outline(&TOP, &s));
        let want = [0.9, 1.7, 1.1, 2.3];
        for k in 0..4 {
            assert!((b[k] - want[k]).abs() < 1e-9, "{b:?}");
        }
        let f = bounds(&outline(&FRONT, &s));
        let want = [0.9, 2.8, 1.1, 3.2];
        for k in 0..4 {
            assert!((f[k] - want[k]).abs() < 1e-9, "{f:?}");
        }
    }

    #[test]
    fn the_hull_keeps_the_corners_only() {
        let pts = vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.2, 0.7],
        ];
        let h = hull(pts);
        assert_eq!(h.len(), 4, "{h:?}");
    }
}
