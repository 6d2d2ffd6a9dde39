//! Whose log is this? The `config` record at the head of a run's episode log names the run that
//! wrote it: its whole configuration (seed, method, task, budget, ...) and the hash of the model
//! it trained on. Before a run continues a log, the record is read (only read: nothing is
//! written) and compared with the checkpoint, so that another run's `episodes.mcap` put in the
//! folder is refused instead of being continued.
//!
//! The record is the run's identity: two runs that agree in it write the same bytes (results
//! and logs do not depend on anything else, the thread count aside), so a log whose record
//! matches is this run's log as far as any reader can tell; its length is then checked against
//! the checkpoint's mark by [`crate::durable::recover_log`].

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use serde_json::Value;

use crate::checkpoint::Checkpoint;
use crate::config::TrainConfig;

/// Metadata key of the model's FNV-1a hash in the `config` record (runs on a `--model` only).
pub const MODEL_HASH_KEY: &str = "model_fnv1a64";
/// Metadata key of the configuration as JSON (without `threads`).
pub const CONFIG_JSON_KEY: &str = "config_json";

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const OP_METADATA: u8 = 0x0C;
/// Largest metadata record read (the config record is a few kilobytes).
const MAX_METADATA_BYTES: u64 = 16 << 20;

/// The `config` metadata record of the MCAP log at `path` (finished, closed at a sync point, or
/// an unfinished `.partial`), or `None` if the file has none. Records are walked from the
/// start by their length fields alone (only metadata records are read), and a torn tail ends
/// the walk. An error says what is wrong with the file.
pub fn read_config_record(path: &Path) -> Result<Option<BTreeMap<String, String>>, String> {
    let file = File::open(path).map_err(|e| format!("cannot open it: {e}"))?;
    let size = file
        .metadata()
        .map_err(|e| format!("cannot stat it: {e}"))?
        .len();
    let mut r = BufReader::new(file);
    let mut magic = [0u8; 8];
    if r.read_exact(&mut magic).is_err() || &magic != MAGIC {
        return Err("it is not an MCAP file (no MCAP magic at its start)".into());
    }
    let mut pos = 8u64;
    let mut head = [0u8; 9];
    while pos + 9 <= size {
        r.seek(SeekFrom::Start(pos))
            .map_err(|e| format!("cannot seek to byte {pos}: {e}"))?;
        r.read_exact(&mut head)
            .map_err(|e| format!("cannot read the record at byte {pos}: {e}"))?;
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or([0; 8]));
        let body_at = pos + 9;
        if len > size - body_at {
            // A torn tail (an unfinished log) or a corrupt length: nothing more to read.
            break;
        }
        if op == OP_METADATA && len <= MAX_METADATA_BYTES {
            let mut body = vec![0u8; len as usize];
            r.read_exact(&mut body)
                .map_err(|e| format!("cannot read the metadata record at byte {pos}: {e}"))?;
            match mcap::parse_record(op, &body) {
                Ok(mcap::records::Record::Metadata(m))
                    if m.name == episode_log::CONFIG_METADATA =>
                {
                    return Ok(Some(m.metadata));
                }
                Ok(_) => {}
                Err(e) => return Err(format!("the metadata record at byte {pos} is corrupt: {e}")),
            }
        }
        pos = body_at + len;
    }
    Ok(None)
}

/// The configuration a `config` record describes: its `config_json` in the current form, or in
/// the flat form of checkpoint version 2 (read through [`crate::legacy`]). The record has no
/// thread count (results do not depend on it); the returned one has 1.
fn recorded_config(meta: &BTreeMap<String, String>) -> Result<TrainConfig, String> {
    let text = meta
        .get(CONFIG_JSON_KEY)
        .ok_or_else(|| format!("its config record has no {CONFIG_JSON_KEY}"))?;
    let mut v: Value = serde_json::from_str(text)
        .map_err(|e| format!("its config record's {CONFIG_JSON_KEY} is not JSON: {e}"))?;
    match v.get_mut("run").and_then(Value::as_object_mut) {
        Some(run) => {
            run.insert("threads".into(), 1.into());
        }
        None => {
            if let Some(flat) = v.as_object_mut() {
                flat.insert("threads".into(), 1.into());
            }
        }
    }
    TrainConfig::try_from(v)
        .map_err(|e| format!("its config record is not a configuration this program reads: {e}"))
}

/// Check that the log at `path` was written by the run of `ckpt`: its `config` record must
/// describe the checkpoint's configuration (the thread count aside) and, if it carries a model
/// hash, the checkpoint's model. The error says how they differ; the caller names the file.
pub fn check_log_is_own(path: &Path, ckpt: &Checkpoint) -> Result<(), String> {
    let meta = read_config_record(path)?
        .ok_or("it has no config record, so it is not a log of this run")?;
    let logged = recorded_config(&meta)?;
    if !logged.same_run(&ckpt.config) {
        let (a, b) = (logged.leaves(), ckpt.config.leaves());
        let differ: Vec<String> = b
            .iter()
            .filter(|(k, v)| k.as_str() != "threads" && a.get(*k) != Some(*v))
            .map(|(k, v)| {
                let was = a.get(k).map_or("absent".into(), |x| x.to_string());
                format!("{k} {was} in the log, {v} in the checkpoint")
            })
            .chain(
                a.keys()
                    .filter(|k| !b.contains_key(*k))
                    .map(|k| format!("{k} only in the log")),
            )
            .take(4)
            .collect();
        return Err(format!(
            "it is the log of another run ({}); put this run's own log back, or start a new run",
            if differ.is_empty() {
                "its configuration differs".to_string()
            } else {
                differ.join(", ")
            }
        ));
    }
    // Logs written before the model hash was recorded carry none; their configuration (with
    // the model's absolute path) matched, and the checkpoint's own stamp checks the file.
    if let Some(logged) = meta.get(MODEL_HASH_KEY) {
        let ours = ckpt.model.as_ref().map(|m| m.fnv1a64.as_str());
        if ours != Some(logged.as_str()) {
            return Err(format!(
                "it is the log of a run on another model (model hash {logged} in the log, {} in the checkpoint)",
                ours.unwrap_or("none")
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("offbpg-logid-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn write_log(path: &Path, meta: &BTreeMap<String, String>) {
        let mut cfg = episode_log::McapLogConfig::new(10_000_000);
        cfg.metadata = meta.clone();
        let log = episode_log::McapLogger::create(path, cfg).unwrap();
        log.finish().unwrap();
    }

    #[test]
    fn the_config_record_is_read_from_finished_and_torn_logs_and_garbage_is_an_error() {
        let d = scratch("read");
        let mut meta = BTreeMap::new();
        meta.insert("seed".to_string(), "7".to_string());
        let log = d.join("episodes.mcap");
        write_log(&log, &meta);
        assert_eq!(read_config_record(&log).unwrap(), Some(meta.clone()));
        // torn: cut in the middle of its last record
        let bytes = std::fs::read(&log).unwrap();
        let torn = d.join("torn.mcap");
        std::fs::write(&torn, &bytes[..bytes.len() - 5]).unwrap();
        assert_eq!(read_config_record(&torn).unwrap(), Some(meta));
        let junk = d.join("junk.mcap");
        std::fs::write(&junk, b"not an mcap file at all").unwrap();
        assert!(read_config_record(&junk)
            .unwrap_err()
            .contains("MCAP magic"));
        std::fs::remove_dir_all(&d).unwrap();
    }
}
