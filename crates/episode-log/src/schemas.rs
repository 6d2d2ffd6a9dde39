//! JSON Schema records for every channel.
//!
//! The Foxglove schemas describe the fields of Foxglove's well-known message types
//! (`foxglove.FrameTransforms`, `foxglove.SceneUpdate`, `foxglove.Log`) as documented at
//! <https://docs.foxglove.dev/docs/visualization/message-schemas/>, written out here by hand.
//! Every schema is *flat* in the sense Lichtblick's JSON Schema reader needs: each property has
//! exactly one `"type"` (no type unions, no `oneOf` enums, no `$ref`), every object lists its
//! `properties`, every array gives its `items`. Enumerations (the log level) are plain integers
//! with their meaning in the description.

use serde_json::{json, Value};

fn time(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        },
        "required": ["sec", "nsec"]
    })
}

fn duration(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "duration",
        "description": description,
        "properties": {
            "sec": { "type": "integer" },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        },
        "required": ["sec", "nsec"]
    })
}

fn vector3(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "foxglove.Vector3",
        "description": description,
        "properties": {
            "x": { "type": "number" },
            "y": { "type": "number" },
            "z": { "type": "number" }
        },
        "required": ["x", "y", "z"]
    })
}

fn quaternion(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "foxglove.Quaternion",
        "description": description,
        "properties": {
            "x": { "type": "number" },
            "y": { "type": "number" },
            "z": { "type": "number" },
            "w": { "type": "number" }
        },
        "required": ["x", "y", "z", "w"]
    })
}

fn pose(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "foxglove.Pose",
        "description": description,
        "properties": {
            "position": vector3("position in the entity's frame"),
            "orientation": quaternion("orientation in the entity's frame")
        },
        "required": ["position", "orientation"]
    })
}

fn color() -> Value {
    json!({
        "type": "object",
        "title": "foxglove.Color",
        "description": "RGBA colour, each component in [0, 1]",
        "properties": {
            "r": { "type": "number" },
            "g": { "type": "number" },
            "b": { "type": "number" },
            "a": { "type": "number" }
        },
        "required": ["r", "g", "b", "a"]
    })
}

/// A primitive list that offbpg always leaves empty (arrows, lines, ...): typed as an array of
/// objects so that readers deriving datatypes from the schema accept it.
fn unused_primitives(title: &str) -> Value {
    json!({
        "type": "array",
        "description": "always empty in offbpg logs",
        "items": { "type": "object", "title": title, "properties": {} }
    })
}

/// Schema of `foxglove.FrameTransforms` (topic `/sim/transforms`).
pub fn frame_transforms() -> Value {
    json!({
        "title": "foxglove.FrameTransforms",
        "description": "An array of FrameTransform messages",
        "type": "object",
        "properties": {
            "transforms": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.FrameTransform",
                    "description": "Pose of child_frame_id in parent_frame_id",
                    "properties": {
                        "timestamp": time("timestamp of the transform"),
                        "parent_frame_id": { "type": "string" },
                        "child_frame_id": { "type": "string" },
                        "translation": vector3("child origin in the parent frame"),
                        "rotation": quaternion("child orientation in the parent frame")
                    },
                    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]
                }
            }
        },
        "required": ["transforms"]
    })
}

/// Schema of `foxglove.SceneUpdate` (topic `/sim/scene`).
pub fn scene_update() -> Value {
    let cube = json!({
        "type": "object",
        "title": "foxglove.CubePrimitive",
        "properties": {
            "pose": pose("centre and orientation of the box"),
            "size": vector3("full edge lengths along x, y, z"),
            "color": color()
        },
        "required": ["pose", "size", "color"]
    });
    let sphere = json!({
        "type": "object",
        "title": "foxglove.SpherePrimitive",
        "properties": {
            "pose": pose("centre and orientation of the sphere or ellipsoid"),
            "size": vector3("diameters along x, y, z"),
            "color": color()
        },
        "required": ["pose", "size", "color"]
    });
    let cylinder = json!({
        "type": "object",
        "title": "foxglove.CylinderPrimitive",
        "properties": {
            "pose": pose("centre of the cylinder; flat faces perpendicular to local z"),
            "size": vector3("bounding box: diameters along x, y and full length along z"),
            "bottom_scale": { "type": "number" },
            "top_scale": { "type": "number" },
            "color": color()
        },
        "required": ["pose", "size", "bottom_scale", "top_scale", "color"]
    });
    json!({
        "title": "foxglove.SceneUpdate",
        "description": "An update to the entities displayed in a 3D scene",
        "type": "object",
        "properties": {
            "deletions": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.SceneEntityDeletion",
                    "properties": {
                        "timestamp": time("only matching entities earlier than this are deleted"),
                        "type": { "type": "integer", "description": "0 = MATCHING_ID, 1 = ALL" },
                        "id": { "type": "string" }
                    },
                    "required": ["timestamp", "type", "id"]
                }
            },
            "entities": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.SceneEntity",
                    "properties": {
                        "timestamp": time("timestamp of the entity"),
                        "frame_id": { "type": "string" },
                        "id": { "type": "string" },
                        "lifetime": duration("zero: shown until replaced"),
                        "frame_locked": { "type": "boolean" },
                        "metadata": {
                            "type": "array",
                            "items": {
                                "type": "object",
                                "title": "foxglove.KeyValuePair",
                                "properties": {
                                    "key": { "type": "string" },
                                    "value": { "type": "string" }
                                },
                                "required": ["key", "value"]
                            }
                        },
                        "arrows": unused_primitives("foxglove.ArrowPrimitive"),
                        "cubes": { "type": "array", "items": cube },
                        "spheres": { "type": "array", "items": sphere },
                        "cylinders": { "type": "array", "items": cylinder },
                        "lines": unused_primitives("foxglove.LinePrimitive"),
                        "triangles": unused_primitives("foxglove.TriangleListPrimitive"),
                        "texts": unused_primitives("foxglove.TextPrimitive"),
                        "models": unused_primitives("foxglove.ModelPrimitive")
                    },
                    "required": [
                        "timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
                        "arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                        "models"
                    ]
                }
            }
        },
        "required": ["deletions", "entities"]
    })
}

/// Schema of `foxglove.Log` (topic `/log`).
pub fn log() -> Value {
    json!({
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": time("simulated time of the message"),
            "level": {
                "type": "integer",
                "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"
            },
            "message": { "type": "string" },
            "name": { "type": "string" },
            "file": { "type": "string" },
            "line": { "type": "integer", "minimum": 0 }
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"]
    })
}

/// Schema `offbpg.Step` (topic `/rl/step`).
pub fn step() -> Value {
    json!({
        "title": "offbpg.Step",
        "description": "One environment step: the observation the action was chosen on, the action, the reward",
        "type": "object",
        "properties": {
            "episode": { "type": "integer", "minimum": 0 },
            "t": { "type": "integer", "minimum": 0, "description": "step index within the episode" },
            "observation": { "type": "array", "items": { "type": "number" } },
            "action": { "type": "array", "items": { "type": "number" } },
            "reward": { "type": "number" }
        },
        "required": ["episode", "t", "observation", "action", "reward"]
    })
}

/// Schema `offbpg.Episode` (topic `/rl/episode`).
pub fn episode() -> Value {
    json!({
        "title": "offbpg.Episode",
        "description": "Summary of one learning rollout",
        "type": "object",
        "properties": {
            "episode": { "type": "integer", "minimum": 0 },
            "iteration": { "type": "integer", "minimum": 0 },
            "return": { "type": "number", "description": "undiscounted sum of rewards" },
            "length": { "type": "integer", "minimum": 0, "description": "steps taken" },
            "terminated": { "type": "boolean" },
            "truncated": { "type": "boolean" },
            "diverged": { "type": "boolean", "description": "the simulation went unstable; the episode was cut" },
            "active_pick": { "type": "boolean", "description": "chosen by active sampling (Algorithm 1), not drawn from the policy" }
        },
        "required": ["episode", "iteration", "return", "length", "terminated", "truncated", "diverged", "active_pick"]
    })
}

/// Schema `offbpg.Iteration` (topic `/train/iteration`).
pub fn iteration() -> Value {
    json!({
        "title": "offbpg.Iteration",
        "description": "One policy update. eval_return and bq_variance are omitted when not computed at this iteration or by this method",
        "type": "object",
        "properties": {
            "iteration": { "type": "integer", "minimum": 0 },
            "rollouts": { "type": "integer", "minimum": 0, "description": "learning rollouts used so far" },
            "eval_return": { "type": "number", "description": "mean return of the mean policy on the held-out start states" },
            "grad_norm": { "type": "number", "description": "Euclidean norm of the gradient estimate" },
            "bq_variance": { "type": "number", "description": "posterior variance of the Bayesian-quadrature gradient estimate, as reported by the estimator" }
        },
        "required": ["iteration", "rollouts", "grad_norm"]
    })
}
