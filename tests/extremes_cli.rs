//! Extreme values on every flag of every subcommand: the flags come from the binary's own clap
//! tree (`OFFBPG_LIST_ARGS=1 offbpg` prints it), so a new flag or subcommand cannot escape.
//! Each of 0, 1, 2^64 − 1, 1e12 and NaN, given to one flag of an otherwise small command, must
//! end quickly with success or with a clear error (exit 1 or clap's 2, an `error:` line), and a
//! command that fails leaves no output behind. Never a panic (101), an abort (134), a signal or
//! a hang.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::{bin, scratch, stderr};

const VALUES: [&str; 5] = ["0", "1", "18446744073709551615", "1e12", "NaN"];

/// Longest a case may take: every value is either refused up front or runs a small command.
const LIMIT: Duration = Duration::from_secs(60);

/// (subcommand, argument) of every argument that takes a value.
fn arg_tree() -> Vec<(String, String)> {
    let o = bin().env("OFFBPG_LIST_ARGS", "1").output().unwrap();
    assert!(o.status.success());
    String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            assert_eq!(f.len(), 3, "{l}");
            (f[0].to_string(), f[1].to_string())
        })
        .collect()
}

/// The small command each subcommand's flags are tried on (`LOG`, `PART` and `RUN` stand for
/// the files made once by [`fixtures`]). A subcommand missing here fails the test.
fn base(sub: &str) -> Option<Vec<&'static str>> {
    let train = [
        "--env",
        "pendulum",
        "--budget",
        "10",
        "--eval-episodes",
        "2",
        "--threads",
        "1",
        "--out",
        "out",
    ];
    Some(match sub {
        "bandit figures" => vec!["--runs", "2", "--max-samples", "3", "--out", "out"],
        "bandit evaluate" => vec!["--runs", "2", "--max-samples", "3", "--out", "out"],
        "bandit improve" => vec![
            "--runs",
            "2",
            "--samples",
            "3",
            "--iterations",
            "2",
            "--out",
            "out",
        ],
        "bench" => vec![
            "--env",
            "pendulum",
            "--steps",
            "100",
            "--episodes",
            "2",
            "--rounds",
            "1",
        ],
        "bench-pick" => vec![
            "--sizes",
            "10",
            "--dim",
            "3",
            "--repeats",
            "1",
            "--rollout-env",
            "pendulum",
            "--episodes",
            "1",
            "--rounds",
            "1",
            "--starts",
            "1",
            "--steps",
            "2",
        ],
        "train" => train.to_vec(),
        "compare" => vec![
            "--env",
            "pendulum",
            "--methods",
            "mc",
            "--seeds",
            "1",
            "--budget",
            "10",
            "--eval-episodes",
            "2",
            "--threads",
            "1",
            "--out",
            "out",
        ],
        "compare merge" => vec!["<parts>", "PART", "--out", "out"],
        "evaluate" => vec![
            "--env",
            "pendulum",
            "--weights",
            "0,0,0,0,0",
            "--episodes",
            "2",
            "--threads",
            "1",
        ],
        // A replay serves until it is stopped: a folder without a log ends it at once.
        "replay" => vec!["<dir>", "RUN", "<addr>", "127.0.0.1:0"],
        "render-scene" => vec!["<log>", "LOG", "--out", "out.svg"],
        _ => return None,
    })
}

/// A finished pendulum run (its log for render-scene) and a one-part comparison for merge.
fn fixtures(dir: &Path) -> BTreeMap<&'static str, PathBuf> {
    let run = dir.join("run");
    let o = bin()
        .args(["--quiet", "train", "--env", "pendulum", "--budget", "10"])
        .args(["--eval-episodes", "2", "--threads", "1", "--out"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let part = dir.join("part");
    let o = bin()
        .args(["--quiet", "compare", "--env", "pendulum", "--methods", "mc"])
        .args(["--seeds", "1", "--budget", "10", "--eval-episodes", "2"])
        .args(["--threads", "1", "--shard", "0/1", "--out"])
        .arg(&part)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let mut m = BTreeMap::new();
    m.insert("LOG", run.join("episodes.mcap"));
    m.insert("RUN", dir.join("no-such-run"));
    m.insert("PART", part);
    m
}

/// `base` with the argument `arg` set to `value` (replacing its base value, if any).
fn case_args(
    base: &[&str],
    arg: &str,
    value: &str,
    files: &BTreeMap<&str, PathBuf>,
) -> Vec<String> {
    let mut out = Vec::new();
    let mut replaced = false;
    let mut i = 0;
    while i < base.len() {
        let a = base[i];
        if a.starts_with('<') {
            // a positional: its marker, then its value
            let v = if a == arg {
                replaced = true;
                value.to_string()
            } else {
                resolve(base[i + 1], files)
            };
            out.push(v);
            i += 2;
            continue;
        }
        if a == arg {
            i += 2;
            continue;
        }
        out.push(resolve(a, files));
        i += 1;
    }
    if !replaced {
        out.push(arg.to_string());
        out.push(value.to_string());
    }
    out
}

fn resolve(a: &str, files: &BTreeMap<&str, PathBuf>) -> String {
    files
        .get(a)
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| a.to_string())
}

/// Run `args` in a fresh folder `cwd`; Err describes what went wrong.
fn try_case(sub: &str, args: &[String], cwd: &Path) -> Result<(), String> {
    let _ = std::fs::remove_dir_all(cwd);
    std::fs::create_dir_all(cwd).unwrap();
    let mut cmd: Command = bin();
    cmd.current_dir(cwd)
        .arg("--quiet")
        .args(sub.split(' '))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let started = Instant::now();
    let mut child = cmd.spawn().unwrap();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("still running after {LIMIT:?}"));
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    let left: Vec<String> = std::fs::read_dir(cwd)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    match status.code() {
        Some(0) => Ok(()),
        Some(1) | Some(2) if err.contains("error") => {
            if left.is_empty() {
                Ok(())
            } else {
                Err(format!("failed but left {left:?} behind: {err}"))
            }
        }
        other => Err(format!("exit {other:?}: {err}")),
    }
}

#[test]
fn every_flag_of_every_subcommand_takes_extreme_values_without_panic_abort_or_hang() {
    let dir = scratch("offbpg-extremes", "all");
    std::fs::create_dir_all(&dir).unwrap();
    let files = fixtures(&dir);
    let tree = arg_tree();
    let subs: Vec<&str> = {
        let mut s: Vec<&str> = tree.iter().map(|t| t.0.as_str()).collect();
        s.dedup();
        s
    };
    for s in &subs {
        assert!(
            base(s).is_some(),
            "no base command for `{s}`: add one to base()"
        );
    }
    for must in [
        "train",
        "compare",
        "compare merge",
        "evaluate",
        "bandit improve",
    ] {
        assert!(subs.contains(&must), "the tree lost `{must}`");
    }
    let cases: Vec<(String, Vec<String>)> = tree
        .iter()
        .flat_map(|(sub, arg)| {
            let b = base(sub).unwrap();
            let files = &files;
            VALUES
                .iter()
                .map(move |v| (sub.clone(), case_args(&b, arg, v, files)))
        })
        .collect();
    assert!(cases.len() > 300, "only {} cases", cases.len());
    let failures = Mutex::new(Vec::new());
    let next = Mutex::new(0usize);
    std::thread::scope(|s| {
        for w in 0..2 {
            let (cases, failures, next, dir) = (&cases, &failures, &next, &dir);
            s.spawn(move || loop {
                let i = {
                    let mut n = next.lock().unwrap();
                    *n += 1;
                    *n - 1
                };
                let Some((sub, args)) = cases.get(i) else {
                    break;
                };
                let cwd = dir.join(format!("w{w}"));
                if let Err(e) = try_case(sub, args, &cwd) {
                    failures
                        .lock()
                        .unwrap()
                        .push(format!("offbpg {sub} {}: {e}", args.join(" ")));
                }
            });
        }
    });
    let failures = failures.into_inner().unwrap();
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
