//! Run folders written before the typed settings (flat `config.json`, checkpoint version 2)
//! still resume, and end byte-identical to the run that was never interrupted, as the binary
//! that wrote them would have finished it (see tests/fixtures/README.md).

mod common;

use std::path::{Path, PathBuf};

use common::{bin, scratch, stderr};

/// What the uninterrupted run wrote: the log's length and FNV-1a-64 hash.
const EXPECTED_LOG_BYTES: usize = 271_698;
const EXPECTED_LOG_FNV1A64: u64 = 0x2cb3_0c6d_02db_56b7;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

fn resume_fixture(name: &str, threads: &str) {
    let dir = scratch("legacy", &format!("{name}-{threads}"));
    copy_dir(&fixtures().join(name), &dir);
    let out = bin()
        .args(["-q", "train", "--resume"])
        .arg(&dir)
        .args(["--threads", threads])
        .output()
        .unwrap();
    assert!(out.status.success(), "{name}: {}", stderr(&out));
    let log = std::fs::read(dir.join("episodes.mcap")).unwrap();
    assert_eq!(log.len(), EXPECTED_LOG_BYTES, "{name}: log length");
    assert_eq!(
        train::checkpoint::fnv1a64(&log),
        EXPECTED_LOG_FNV1A64,
        "{name}: the resumed log is not the uninterrupted run's"
    );
    // The fixture's curve was written before curve.csv had its last column, `bq_return`: the
    // columns it has must match, and the return estimate is there for the points the resumed
    // run recorded itself (those the old run recorded have none).
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    let expected = std::fs::read_to_string(fixtures().join("v2-expected-curve.csv")).unwrap();
    let (old, estimates): (Vec<&str>, Vec<&str>) =
        curve.lines().map(|l| l.rsplit_once(',').unwrap()).unzip();
    assert_eq!(old.join("\n") + "\n", expected, "{name}: curve.csv");
    assert_eq!(estimates[0], "bq_return", "{name}");
    let last: f64 = estimates.last().unwrap().parse().unwrap();
    assert!(last.is_finite(), "{name}: {curve}");
    // The checkpoint is rewritten in the current version; the flat config.json still reads.
    let ckpt = common::json(&dir.join("checkpoint.json"));
    assert_eq!(ckpt["version"], train::checkpoint::CHECKPOINT_VERSION);
    assert_eq!(ckpt["config"]["method"]["method"], "off-bpg");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_v2_run_stopped_by_sigint_resumes_to_the_uninterrupted_log() {
    resume_fixture("v2-run-sigint", "1");
    resume_fixture("v2-run-sigint", "2");
}

#[test]
fn a_v2_run_killed_mid_log_resumes_to_the_uninterrupted_log() {
    resume_fixture("v2-run-sigkill", "2");
}

#[test]
fn a_v2_config_with_a_field_no_version_wrote_is_refused() {
    let dir = scratch("legacy", "unknown-field");
    copy_dir(&fixtures().join("v2-run-sigint"), &dir);
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, text.replacen("\"kl\"", "\"kl_bound\"", 1)).unwrap();
    let out = bin()
        .args(["-q", "train", "--resume"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("config.json") && err.contains("kl_bound"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
