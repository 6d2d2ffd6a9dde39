//! Crash-safe run folders: what a checkpoint records about the episode log, how a resumed run
//! closes the log of a run that died and continues it, and how `--force` replaces an old result
//! only once the new run has something to show.
//!
//! # The log and the checkpoint
//! After every update the episode log ends its current MCAP chunk and syncs its `.partial`
//! file ([`crate::log_observer::LogObserver::sync_point`]); the checkpoint then written records
//! that length in a [`LogMark`]. Whatever kills the process afterwards (SIGKILL, a second
//! Ctrl-C, a full disk), the last checkpoint and the first [`LogMark::bytes`] bytes of the log
//! belong together. [`recover_log`] cuts the log there and closes it as a valid MCAP: the
//! episodes logged after the checkpoint are dropped, and the resumed run, which continues from
//! that checkpoint, logs them again.
//!
//! # One log per run
//! A resumed run does not start a second file: [`set_aside`] moves the closed log to
//! [`PREVIOUS`] (hard link, checkpoint naming it, unlink: a crash at any point leaves the one
//! the checkpoint names), and the new `episodes.mcap.partial` starts with the whole earlier log
//! written again ([`episode_log::McapLogger::resume`]), chunk by chunk, so that it holds the bytes
//! an uninterrupted run would have written. [`PREVIOUS`] is removed by the first checkpoint of
//! the resumed run, which names the new file; until then the checkpoint names [`PREVIOUS`] and
//! a crash resumes from it again. After any number of interrupts the folder holds one
//! `episodes.mcap`, byte-identical to the log of the same run never interrupted.
//!
//! # Replacing a result
//! With `--force`, a run into a folder that holds results is built in a sibling folder
//! ([`staging_dir`]) and swapped in atomically ([`swap_in`]) after its first update; until
//! then the old result is untouched, and afterwards none of its files remain.

use std::ffi::CString;
use std::fs;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};

use crate::checkpoint::{Checkpoint, LogMark};
use crate::error::TrainError;
use crate::run_dir::{self, sync_parent, CHECKPOINT, EPISODES};
use episode_log::{partial_path, recover};

/// Where a resumed run keeps the log it continues until its first checkpoint.
pub const PREVIOUS: &str = "episodes.previous.mcap";

/// Whether `name` is the file name of a run's log (and nothing else: no folder part).
pub fn is_segment_name(name: &str) -> bool {
    name == EPISODES || name == PREVIOUS
}

/// Bring run folder `dir` to the state its checkpoint `ckpt` describes (see the
/// [module docs](self)): close the log at the checkpoint's length, remove a log the checkpoint
/// does not name, every unfinished log and every temporary file (they hold only episodes after
/// the checkpoint), and move a log set aside by a resume that never checkpointed back to
/// `episodes.mcap`. Returns the checkpoint as it now stands on disk, naming `episodes.mcap`.
pub fn recover_log(dir: &Path, ckpt: &Checkpoint) -> Result<Checkpoint, TrainError> {
    let mut ckpt = ckpt.clone();
    if let Some(mark) = &ckpt.log {
        if !is_segment_name(&mark.segment) {
            return Err(TrainError::Corrupt {
                path: dir.join(CHECKPOINT),
                what: "checkpoint",
                reason: format!(
                    "log {:?} is not {EPISODES} or {PREVIOUS} (a log split into episodes-resume-<k>.mcap files by an earlier version cannot be continued)",
                    mark.segment
                ),
            });
        }
    }
    let named = ckpt.log.as_ref().map(|m| m.segment.clone());
    let (episodes, previous) = (dir.join(EPISODES), dir.join(PREVIOUS));
    let remove = |p: &Path| -> Result<(), TrainError> {
        match fs::remove_file(p) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(TrainError::io("remove", p, e)),
        }
    };
    if named.as_deref() == Some(PREVIOUS) {
        // A resume died before its first checkpoint: what it wrote is after the checkpoint.
        remove(&episodes)?;
        remove_leftovers(dir)?;
    } else {
        remove(&previous)?;
    }
    if let Some(LogMark {
        segment,
        bytes: Some(len),
    }) = &ckpt.log
    {
        let dest = dir.join(segment);
        let partial = partial_path(&dest).unwrap_or_else(|| dest.clone());
        // A crash after the log was finished but before the checkpoint was rewritten leaves
        // the finished file: its first `len` bytes are the same.
        let src = if partial.exists() {
            partial
        } else {
            dest.clone()
        };
        // Neither is there (the log was deleted): the resumed run starts a new log.
        if src.exists() {
            recover::close_prefix(&src, *len, &dest).map_err(|source| TrainError::Log {
                path: dest.clone(),
                source,
            })?;
        }
    }
    remove_leftovers(dir)?;
    if named.as_deref() == Some(PREVIOUS) {
        ckpt = move_log(dir, &ckpt, EPISODES)?;
    }
    Ok(ckpt)
}

/// Move the log of `ckpt` to file name `to` so that a crash at any point leaves the file the
/// checkpoint on disk names: hard link, checkpoint rewritten, old name unlinked, folder synced.
/// Returns the new checkpoint.
fn move_log(dir: &Path, ckpt: &Checkpoint, to: &str) -> Result<Checkpoint, TrainError> {
    let mut ckpt = ckpt.clone();
    let Some(mark) = ckpt.log.as_mut() else {
        return Ok(ckpt);
    };
    let (from, dest) = (dir.join(&mark.segment), dir.join(to));
    if from == dest {
        return Ok(ckpt);
    }
    match fs::remove_file(&dest) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(TrainError::io("remove", &dest, e)),
    }
    fs::hard_link(&from, &dest).map_err(|e| TrainError::io("link", &dest, e))?;
    sync_parent(&dest)?;
    mark.segment = to.to_string();
    run_dir::write_json(&dir.join(CHECKPOINT), &ckpt)?;
    fs::remove_file(&from).map_err(|e| TrainError::io("remove", &from, e))?;
    sync_parent(&from)?;
    Ok(ckpt)
}

/// Set the log of a recovered run folder aside as [`PREVIOUS`] for a resumed run to continue
/// (see the [module docs](self)). Returns the checkpoint now on disk, the log to continue, and
/// whether its last chunk ended at an update (it did not if the run stopped in the middle of
/// one: the episodes that follow then join that chunk, as they would have without the stop).
/// `None` if the folder has no log (it was deleted): the resumed run starts a new one.
pub fn set_aside(
    dir: &Path,
    ckpt: &Checkpoint,
) -> Result<Option<(Checkpoint, PathBuf, bool)>, TrainError> {
    if ckpt.log.is_none() || !dir.join(EPISODES).is_file() {
        return Ok(None);
    }
    let ckpt = move_log(dir, ckpt, PREVIOUS)?;
    let whole = ckpt.state.pending.is_empty();
    Ok(Some((ckpt, dir.join(PREVIOUS), whole)))
}

/// The first checkpoint of a resumed run names the new log: the one set aside is done with.
pub fn drop_previous(dir: &Path) -> Result<(), TrainError> {
    let p = dir.join(PREVIOUS);
    match fs::remove_file(&p) {
        Ok(()) => sync_parent(&p),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(TrainError::io("remove", &p, e)),
    }
}

/// Remove unfinished logs (`*.mcap.partial`) and temporary files (`.*.part`) from `dir`.
pub fn remove_leftovers(dir: &Path) -> Result<(), TrainError> {
    let entries = fs::read_dir(dir).map_err(|e| TrainError::io("read folder", dir, e))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let stale =
            name.ends_with(".mcap.partial") || (name.starts_with('.') && name.ends_with(".part"));
        if stale {
            let p = entry.path();
            fs::remove_file(&p).map_err(|e| TrainError::io("remove", &p, e))?;
        }
    }
    Ok(())
}

/// The sibling folder a `--force` run is built in: `.<name>.new-<pid>` beside `dir`.
pub fn staging_dir(dir: &Path) -> Result<PathBuf, TrainError> {
    let (parent, name) = crate::run_lock::split(dir)?;
    Ok(parent.join(format!(".{name}.new-{}", std::process::id())))
}

/// Remove staging folders that runs on `dir` left behind when they died before swapping in.
/// Call only while holding the folder's [`crate::run_lock::RunLock`].
pub fn remove_stale_staging(dir: &Path) -> Result<(), TrainError> {
    let (parent, name) = crate::run_lock::split(dir)?;
    let prefix = format!(".{name}.new-");
    let Ok(entries) = fs::read_dir(&parent) else {
        return Ok(());
    };
    for entry in entries.flatten() {
        if entry.file_name().to_string_lossy().starts_with(&prefix) {
            let p = entry.path();
            fs::remove_dir_all(&p).map_err(|e| TrainError::io("remove", &p, e))?;
        }
    }
    Ok(())
}

fn c_path(p: &Path) -> Result<CString, TrainError> {
    CString::new(p.as_os_str().as_bytes()).map_err(|_| {
        TrainError::io(
            "use",
            p,
            std::io::Error::other("the path contains a NUL byte"),
        )
    })
}

/// Put the folder `staged` in the place of `dir` in one atomic step (the old `dir`, if any, is
/// exchanged into `staged`'s place and then removed). A crash leaves either the old result or
/// the new run in `dir`, plus at most a staging folder that [`remove_stale_staging`] clears.
pub fn swap_in(staged: &Path, dir: &Path) -> Result<(), TrainError> {
    if dir.exists() {
        let (a, b) = (c_path(staged)?, c_path(dir)?);
        // SAFETY: both are valid NUL-terminated paths; renameat2 only reads them.
        let rc = unsafe {
            libc::renameat2(
                libc::AT_FDCWD,
                a.as_ptr(),
                libc::AT_FDCWD,
                b.as_ptr(),
                libc::RENAME_EXCHANGE,
            )
        };
        if rc != 0 {
            return Err(TrainError::io(
                "swap in the new run as",
                dir,
                std::io::Error::last_os_error(),
            ));
        }
        sync_parent(dir)?;
        fs::remove_dir_all(staged).map_err(|e| TrainError::io("remove the old result", staged, e))
    } else {
        fs::rename(staged, dir).map_err(|e| TrainError::io("rename onto", dir, e))?;
        sync_parent(dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_names_are_plain_file_names() {
        assert!(is_segment_name("episodes.mcap"));
        assert!(is_segment_name(PREVIOUS));
        for bad in [
            "../episodes.mcap",
            "episodes-resume-12.mcap",
            "episodes-resume-.mcap",
            "x.mcap",
            "episodes-resume-1/.mcap",
        ] {
            assert!(!is_segment_name(bad), "{bad}");
        }
    }

    #[test]
    fn swap_in_replaces_the_old_folder_whole() {
        let base = std::env::temp_dir().join(format!("offbpg-swap-{}", std::process::id()));
        let _ = fs::remove_dir_all(&base);
        let dir = base.join("run");
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join("old-only.txt"), "old").unwrap();
        let staged = staging_dir(&dir).unwrap();
        fs::create_dir_all(&staged).unwrap();
        fs::write(staged.join("summary.json"), "new").unwrap();
        swap_in(&staged, &dir).unwrap();
        assert!(!staged.exists());
        assert!(!dir.join("old-only.txt").exists());
        assert_eq!(fs::read_to_string(dir.join("summary.json")).unwrap(), "new");
        fs::remove_dir_all(&base).unwrap();
    }
}
