//! Helpers shared by the end-to-end tests of the binary (each test target has `mod common;`
//! and uses only some of them).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Output, Stdio};
use std::time::Duration;

/// The built `offbpg` binary.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_offbpg"))
}

/// Runs the binary with `args` to the end.
pub fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("binary runs")
}

/// Resumes the interrupted run in `dir` (`train --resume DIR`) on `threads` threads, to the end.
pub fn resume(dir: &Path, threads: &str) -> Output {
    run(&[
        "--quiet",
        "train",
        "--resume",
        dir.to_str().unwrap(),
        "--threads",
        threads,
    ])
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A path under the system temp dir that does not exist yet: `<prefix>-<pid>-<name>`.
pub fn scratch(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("{prefix}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `args` followed by `out` as the last argument (the value of a trailing `--out`).
pub fn with_out(args: &[&str], out: &Path) -> Vec<String> {
    args.iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .collect()
}

/// Starts a `train` run writing to `out`, waits until training has started (the log exists),
/// sends SIGINT and returns how the run ended.
pub fn interrupt_after_start(args: &[String], out: &Path) -> ExitStatus {
    let mut child = bin()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let partial = out.join("episodes.mcap.partial");
    for _ in 0..400 {
        if partial.exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    child.wait().unwrap()
}
