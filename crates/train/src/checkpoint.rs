//! What a run saves to continue: the learning curve's points, the loop's state, and the
//! checkpoint file that holds them with the configuration, the log's mark and the model's
//! stamp. A leaf of the run's modules: the trainer, the checkpoint's validation, the durable
//! writes and the run folder all read these types, and this module reads none of them.

use std::path::{Path, PathBuf};

use policy::PolicyState;
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::estimator::{EstimatorState, Outcome};

/// One point of the learning curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Learning rollouts used so far.
    pub rollouts: usize,
    /// Learning env steps so far.
    pub env_steps: u64,
    /// Mean return of the mean policy on the held-out start states.
    pub eval_return: f64,
    /// How many held-out starts `eval_return` is over: the full set (`eval_episodes`), on which
    /// the threshold is judged, or the screen (`screen_episodes`). Absent in older
    /// checkpoints: 0 (they always used the full set).
    #[serde(default)]
    pub eval_starts: usize,
    /// BQ variance of the last gradient estimate (Bayesian methods).
    pub bq_variance: Option<f64>,
    /// The posterior mean of the policy's return from the batch before this evaluation
    /// (Bayesian methods; absent in older checkpoints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bq_return: Option<f64>,
    /// Learning episodes that diverged so far.
    #[serde(default)]
    pub diverged_episodes: usize,
    /// Evaluation episodes of this evaluation that diverged; any makes the evaluation fail
    /// (it never counts as reaching the threshold).
    #[serde(default)]
    pub eval_diverged: usize,
}

/// Everything a run needs to continue (saved in `checkpoint.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Updates done.
    pub iteration: usize,
    /// Learning rollouts used.
    pub rollouts: usize,
    pub env_steps: u64,
    /// Evaluation episodes run (never counted as rollouts).
    pub eval_episodes: usize,
    pub eval_env_steps: u64,
    pub policy: PolicyState,
    pub curve: Vec<CurvePoint>,
    pub rollouts_to_threshold: Option<usize>,
    /// Outcomes of the interrupted batch, by position in the batch.
    pub pending: Vec<(usize, Outcome)>,
    /// Estimator state carried between iterations.
    pub estimator: EstimatorState,
    /// Simulated nanoseconds of the learning episodes so far (episodes laid end to end).
    pub clock_ns: u64,
    /// Where the episode log's clock stood when the run last stopped (set by the caller).
    pub log_clock_ns: u64,
    pub diverged_episodes: usize,
    pub active_picks: usize,
    /// The run has ended (budget or threshold).
    pub finished: bool,
    /// Wall-clock seconds spent so far (all segments).
    pub wall_seconds: f64,
    /// Of `wall_seconds`, those the method spent choosing, estimating and stepping (the
    /// active picks, the quadrature, the update; 0 in older checkpoints).
    #[serde(default)]
    pub method_seconds: f64,
    /// Of `wall_seconds`, those spent on held-out evaluations (0 in older checkpoints).
    #[serde(default)]
    pub eval_seconds: f64,
    /// Learning rollouts at the last evaluation that went past the screen's first stage.
    #[serde(default)]
    pub last_deep_eval: Option<usize>,
    /// The path of the path-length std rule (`--std-rule path`; empty otherwise and in older
    /// checkpoints).
    #[serde(default)]
    pub std_path: Vec<f64>,
    /// The momentum's averages of g and G⁻¹g, g's first (`--momentum`; empty otherwise and in
    /// older checkpoints).
    #[serde(default)]
    pub momentum: Vec<f64>,
}

/// Checkpoint file content.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    pub format: String,
    pub version: u32,
    pub config: TrainConfig,
    pub state: TrainState,
    /// Where the episode log stood when this checkpoint was written (set by the caller).
    #[serde(default)]
    pub log: Option<LogMark>,
    /// The model the run trains on (set by the caller).
    #[serde(default)]
    pub model: Option<ModelStamp>,
}

/// Name and version written into every checkpoint.
pub const CHECKPOINT_FORMAT: &str = "offbpg-checkpoint";
/// Version 3: the configuration is typed per method ([`TrainConfig`]); version 2 held every
/// setting flat, and is still read ([`crate::legacy`]).
pub const CHECKPOINT_VERSION: u32 = 3;
/// The earliest version still read.
pub const OLDEST_CHECKPOINT_VERSION: u32 = 2;

/// Where the episode log stood when a checkpoint was written.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogMark {
    /// File name of the log in the run folder: `episodes.mcap`, or [`PREVIOUS`] while a
    /// resumed run has not yet checkpointed its continuation.
    pub segment: String,
    /// Length of the segment's synced `.partial` prefix; `None` once the segment is finished.
    pub bytes: Option<u64>,
}

/// The model a run trains on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelStamp {
    /// Absolute path of the MJCF file.
    pub path: PathBuf,
    /// FNV-1a 64-bit hash of its bytes and its includes' ([`ModelStamp::of_file`]), as 16 hex
    /// digits.
    pub fnv1a64: String,
}

/// FNV-1a, 64 bit: a stable hash (the same on every platform and Rust version) for noticing
/// that a file changed. Not a cryptographic hash.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The files an MJCF's `<include file="..."/>` elements name, in document order, outside
/// comments (MuJoCo resolves them against the folder of the main model file).
pub fn included_files(xml: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = xml;
    while let Some(i) = rest.find('<') {
        rest = &rest[i..];
        if let Some(body) = rest.strip_prefix("<!--") {
            rest = body.find("-->").map_or("", |j| &body[j + 3..]);
            continue;
        }
        let end = rest.find('>').map_or(rest.len(), |j| j + 1);
        let tag = &rest[..end];
        rest = &rest[end..];
        let Some(attrs) = tag.strip_prefix("<include") else {
            continue;
        };
        if !attrs.starts_with(|c: char| c.is_whitespace() || c == '/' || c == '>') {
            continue;
        }
        if let Some(k) = attrs.find("file") {
            let v = attrs[k + 4..].trim_start();
            if let Some(v) = v.strip_prefix('=') {
                let v = v.trim_start();
                if let Some(q) = v.chars().next().filter(|q| *q == '"' || *q == '\'') {
                    if let Some(close) = v[1..].find(q) {
                        out.push(v[1..1 + close].to_string());
                    }
                }
            }
        }
    }
    out
}

/// Deepest chain of includes followed (MuJoCo refuses include cycles; this bounds them here).
const MAX_INCLUDE_DEPTH: usize = 32;

impl ModelStamp {
    /// Stamp the file at `path` (which should be absolute) and every file it `<include>`s,
    /// recursively: the hash covers the main file's bytes, then each included file's name and
    /// bytes in document order (a model without includes hashes as its bytes alone). Other
    /// assets (meshes, textures) are not hashed.
    pub fn of_file(path: &Path) -> std::io::Result<ModelStamp> {
        let bytes = std::fs::read(path)?;
        let mut all = bytes.clone();
        let base = path.parent().unwrap_or(Path::new("."));
        let mut stack: Vec<(Vec<u8>, usize)> = vec![(bytes, 0)];
        while let Some((text, depth)) = stack.pop() {
            let names = included_files(&String::from_utf8_lossy(&text));
            let mut children = Vec::new();
            for name in names {
                if depth >= MAX_INCLUDE_DEPTH {
                    return Err(std::io::Error::other(format!(
                        "includes nest deeper than {MAX_INCLUDE_DEPTH} files (a cycle?)"
                    )));
                }
                let file = base.join(&name);
                let b = std::fs::read(&file).map_err(|e| {
                    std::io::Error::new(e.kind(), format!("its <include> {}: {e}", file.display()))
                })?;
                all.extend_from_slice(b"\0include\0");
                all.extend_from_slice(name.as_bytes());
                all.push(0);
                all.extend_from_slice(&b);
                children.push((b, depth + 1));
            }
            // depth first, in document order
            stack.extend(children.into_iter().rev());
        }
        Ok(ModelStamp {
            path: path.to_path_buf(),
            fnv1a64: format!("{:016x}", fnv1a64(&all)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn includes_are_found_outside_comments_and_their_edits_change_the_stamp() {
        let xml = r#"<mujoco><!-- <include file="gone.xml"/> --><include file="a.xml"/>
            <includes/><include  file = 'sub/b.xml' ></include></mujoco>"#;
        assert_eq!(included_files(xml), vec!["a.xml", "sub/b.xml"]);
        let dir = std::env::temp_dir().join(format!("offbpg-stamp-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        let main = dir.join("main.xml");
        std::fs::write(&main, "<mujoco/>").unwrap();
        // without includes: the hash of the bytes, as before includes were followed
        assert_eq!(
            ModelStamp::of_file(&main).unwrap().fnv1a64,
            format!("{:016x}", fnv1a64(b"<mujoco/>"))
        );
        std::fs::write(&main, r#"<mujoco><include file="a.xml"/></mujoco>"#).unwrap();
        std::fs::write(dir.join("a.xml"), r#"<x><include file="sub/b.xml"/></x>"#).unwrap();
        std::fs::write(dir.join("sub/b.xml"), "<y/>").unwrap();
        let before = ModelStamp::of_file(&main).unwrap();
        std::fs::write(dir.join("sub/b.xml"), "<y a='1'/>").unwrap();
        assert_ne!(
            ModelStamp::of_file(&main).unwrap(),
            before,
            "a nested include's edit"
        );
        std::fs::remove_file(dir.join("sub/b.xml")).unwrap();
        let e = ModelStamp::of_file(&main).unwrap_err().to_string();
        assert!(e.contains("b.xml"), "{e}");
        // a cycle is bounded
        std::fs::write(dir.join("a.xml"), r#"<include file="a.xml"/>"#).unwrap();
        assert!(ModelStamp::of_file(&main).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn fnv1a64_matches_its_published_test_vectors() {
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }
}
