//! The files of a run folder: written atomically (temporary name in the same folder, then
//! rename), never over existing results unless forced, and read back with errors that name the
//! file.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::checkpoint::CurvePoint;
use crate::error::TrainError;

/// File names of a training run.
pub const EPISODES: &str = "episodes.mcap";
pub const SUMMARY: &str = "summary.json";
pub const CURVE: &str = "curve.csv";
pub const CONFIG: &str = "config.json";
pub const CHECKPOINT: &str = "checkpoint.json";

/// Make sure `dir` can receive new results: refuse a folder that exists and is not empty
/// unless `force` (then the listed result files are removed). Creates the folder.
pub fn prepare(dir: &Path, force: bool, files: &[&str]) -> Result<(), TrainError> {
    if dir.exists() {
        let non_empty = fs::read_dir(dir)
            .map_err(|e| TrainError::io("read folder", dir, e))?
            .next()
            .is_some();
        if non_empty && !force {
            return Err(TrainError::OutputExists {
                path: dir.to_path_buf(),
            });
        }
        if !dir.is_dir() {
            return Err(TrainError::io(
                "use as output folder",
                dir,
                std::io::Error::other("exists and is not a folder"),
            ));
        }
        for f in files {
            let p = dir.join(f);
            if p.exists() {
                fs::remove_file(&p).map_err(|e| TrainError::io("remove", &p, e))?;
            }
        }
    }
    fs::create_dir_all(dir).map_err(|e| TrainError::io("create folder", dir, e))
}

/// The temporary name next to `path` that [`write_atomic`] uses.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.part"))
}

/// Write `bytes` to `path` durably: a temporary file in the same folder, synced, renamed over
/// `path`, and the folder synced. A crash leaves the old file or the new one, never a mix; on
/// failure (a full disk, ...) the temporary file is removed and the old file is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    let tmp = temp_path(path);
    let written = (|| {
        // A new file, never one found there: whatever has the temporary name (a leftover, or
        // a symlink planted to make the write land elsewhere) is removed, not written through,
        // and `create_new` (O_EXCL) fails rather than follow a link that appears in between.
        match fs::remove_file(&tmp) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let mut f = fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        return Err(TrainError::io("write", &tmp, e));
    }
    if let Err(e) = fs::rename(&tmp, path) {
        let _ = fs::remove_file(&tmp);
        return Err(TrainError::io("rename into", path, e));
    }
    sync_parent(path)
}

/// Pretty JSON, written atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), TrainError> {
    let mut s = serde_json::to_string_pretty(value).map_err(|source| TrainError::Json {
        path: path.to_path_buf(),
        what: "JSON value",
        source,
    })?;
    s.push('\n');
    write_atomic(path, s.as_bytes())
}

/// Read a JSON file; a missing, unreadable or malformed file is an error naming it.
pub fn read_json<T: DeserializeOwned>(path: &Path, what: &'static str) -> Result<T, TrainError> {
    let text = fs::read_to_string(path).map_err(|e| TrainError::io("read", path, e))?;
    serde_json::from_str(&text).map_err(|source| TrainError::Json {
        path: path.to_path_buf(),
        what,
        source,
    })
}

/// `curve.csv`: `rollouts,env_steps,eval_return,bq_variance,diverged_episodes,eval_diverged,eval_starts,bq_return`
/// (`bq_variance` and `bq_return`, the posterior mean of the return from the last batch, empty
/// without BQ; `eval_starts`: the held-out starts the return is over, the
/// full set or the screen; `diverged_episodes` counts the learning episodes that
/// diverged so far, `eval_diverged` the episodes of this evaluation that did; an evaluation
/// with any is a failure).
pub fn curve_csv(curve: &[CurvePoint]) -> String {
    let mut s = String::from(
        "rollouts,env_steps,eval_return,bq_variance,diverged_episodes,eval_diverged,eval_starts,bq_return\n",
    );
    for p in curve {
        let v = p.bq_variance.map(|v| format!("{v}")).unwrap_or_default();
        let j = p.bq_return.map(|v| format!("{v}")).unwrap_or_default();
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            p.rollouts,
            p.env_steps,
            p.eval_return,
            v,
            p.diverged_episodes,
            p.eval_diverged,
            p.eval_starts,
            j
        ));
    }
    s
}

/// Sync the folder holding `path`, so that a rename into it survives a power cut.
pub fn sync_parent(path: &Path) -> Result<(), TrainError> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| TrainError::io("sync folder", dir, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prepare_refuses_results_unless_forced_and_reads_name_the_file() {
        let dir = std::env::temp_dir().join(format!("offbpg-rundir-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        prepare(&dir, false, &[SUMMARY]).unwrap();
        write_json(&dir.join(SUMMARY), &serde_json::json!({"a": 1})).unwrap();
        assert!(!temp_path(&dir.join(SUMMARY)).exists());
        let err = prepare(&dir, false, &[SUMMARY]).unwrap_err();
        assert!(matches!(err, TrainError::OutputExists { .. }));
        prepare(&dir, true, &[SUMMARY]).unwrap();
        assert!(!dir.join(SUMMARY).exists());
        fs::write(dir.join(CONFIG), "{ not json").unwrap();
        let err = read_json::<serde_json::Value>(&dir.join(CONFIG), "config").unwrap_err();
        assert!(err.to_string().contains("config.json"), "{err}");
        // a symlink at the temporary name is removed, never written through
        let victim = dir.with_extension("victim");
        fs::write(&victim, "precious").unwrap();
        std::os::unix::fs::symlink(&victim, temp_path(&dir.join(SUMMARY))).unwrap();
        write_json(&dir.join(SUMMARY), &serde_json::json!({"a": 2})).unwrap();
        assert_eq!(fs::read_to_string(&victim).unwrap(), "precious");
        assert!(!temp_path(&dir.join(SUMMARY)).exists());
        fs::remove_file(&victim).unwrap();
        fs::remove_dir_all(&dir).unwrap();
    }
}
