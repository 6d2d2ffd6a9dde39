//! End-to-end tests of `offbpg compare` sharding, merging, resuming and its statistics files,
//! on the built binary.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{bin, json, run, scratch, stderr};
// Every file a whole comparison writes besides config.json and runs/.
use experiments::compare::OUTPUTS;

/// A small comparison: 2 methods × 3 seeds of pendulum, a threshold some runs reach.
const SWEEP: [&str; 12] = [
    "--env",
    "pendulum",
    "--methods",
    "bpg,off-bpg",
    "--seeds",
    "3",
    "--budget",
    "60",
    "--threshold",
    "300",
    "--bootstrap-reps",
    "2000",
];

/// The arguments of a quiet `compare` of the test sweep with `extra` flags, written to `out`.
fn compare_args(extra: &[&str], out: &Path) -> Vec<String> {
    let mut a: Vec<String> = ["--quiet", "compare"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    a.extend(SWEEP.iter().map(|s| s.to_string()));
    a.extend(extra.iter().map(|s| s.to_string()));
    a.extend(["--out".to_string(), out.display().to_string()]);
    a
}

fn compare(extra: &[&str], out: &Path) -> std::process::Output {
    bin().args(compare_args(extra, out)).output().unwrap()
}

fn merge(parts: &[&PathBuf], out: &Path) -> std::process::Output {
    let mut a = vec!["--quiet".to_string(), "compare".into(), "merge".into()];
    a.extend(parts.iter().map(|p| p.display().to_string()));
    a.extend(["--out".to_string(), out.display().to_string()]);
    bin().args(&a).output().unwrap()
}

fn finished_runs(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir.join("runs"))
        .map(|d| {
            d.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".json") && !n.ends_with(".checkpoint.json"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn assert_same_outputs(a: &Path, b: &Path) {
    for f in OUTPUTS {
        let x = std::fs::read(a.join(f)).unwrap_or_else(|e| panic!("{}: {e}", a.join(f).display()));
        let y = std::fs::read(b.join(f)).unwrap_or_else(|e| panic!("{}: {e}", b.join(f).display()));
        assert!(
            x == y,
            "{f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    assert_eq!(finished_runs(a), finished_runs(b));
}

/// Starts a shard, waits until its first run has finished, sends SIGTERM (what Slurm sends
/// before a time limit) and returns the exit status.
fn terminate_after_first_run(extra: &[&str], out: &Path) -> std::process::ExitStatus {
    let a = compare_args(extra, out);
    let mut child = bin()
        .args(&a)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    for _ in 0..3000 {
        if !finished_runs(out).is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    child.wait().unwrap()
}

#[test]
fn shards_merged_equal_one_process_and_a_terminated_shard_resumes() {
    let single = scratch("cmp", "single");
    let o = compare(&["--threads", "2"], &single);
    assert!(o.status.success(), "{}", stderr(&o));

    // shard 0/2 is stopped by SIGTERM after its first run and resumed; 1/2 runs through
    let p0 = scratch("cmp", "part0");
    let p1 = scratch("cmp", "part1");
    let st = terminate_after_first_run(&["--shard", "0/2", "--threads", "1"], &p0);
    // one thread: the second run is in flight when the signal comes, the third not started
    let done_before = finished_runs(&p0).len();
    assert_eq!(done_before, 1);
    assert_eq!(
        st.code(),
        Some(143),
        "a shard stopped by SIGTERM exits with 128 + 15"
    );
    let checkpoints = std::fs::read_dir(p0.join("runs"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".checkpoint.json")
        })
        .count();
    assert!(checkpoints >= 1, "the run in flight left a checkpoint");
    // merging now is refused: the shard has not finished
    let early = scratch("cmp", "early");
    let o = merge(&[&p0], &early);
    assert!(
        !o.status.success() && stderr(&o).contains("has not finished"),
        "{}",
        stderr(&o)
    );
    assert!(!early.exists(), "a refused merge writes nothing");
    // resuming with other flags is refused
    let o = compare(&["--shard", "0/2", "--resume", "--x-max", "50"], &p0);
    assert!(
        !o.status.success() && stderr(&o).contains("another comparison"),
        "{}",
        stderr(&o)
    );
    let o = compare(&["--shard", "0/2", "--resume", "--threads", "2"], &p0);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 finished runs read back"));
    let o = compare(&["--shard", "1/2", "--threads", "1"], &p1);
    assert!(o.status.success(), "{}", stderr(&o));
    // a part folder holds its runs only
    assert_eq!(finished_runs(&p0).len(), 3);
    assert!(!p0.join("compare.csv").exists());

    let merged = scratch("cmp", "merged");
    let o = merge(&[&p1, &p0], &merged);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_same_outputs(&single, &merged);

    // the statistics are there, in compare.md and stats.json
    let md = std::fs::read_to_string(merged.join("compare.md")).unwrap();
    assert!(
        md.contains("median [95 % CI]") && md.contains("P(fewer rollouts than bpg)"),
        "{md}"
    );
    let s = json(&merged.join("stats.json"));
    assert_eq!(s["reference"], "bpg");
    assert_eq!(s["censor_level"], 61.0);
    let off = &s["methods"][1];
    assert_eq!(off["method"], "off-bpg");
    for k in ["median", "iqm"] {
        let (lo, est, hi) = (
            off[k]["lo"]["value"].as_f64().unwrap(),
            off[k]["estimate"]["value"].as_f64().unwrap(),
            off[k]["hi"]["value"].as_f64().unwrap(),
        );
        assert!(lo <= est && est <= hi, "{k}: {lo} {est} {hi}");
    }
    let p = off["vs_reference"]["mann_whitney"]["p_value"]
        .as_f64()
        .unwrap();
    assert!((0.0..=1.0).contains(&p));
    let pi = &off["vs_reference"]["prob_improvement"];
    assert!(pi["lo"]["value"].as_f64().unwrap() <= pi["hi"]["value"].as_f64().unwrap());
    let profile = std::fs::read_to_string(merged.join("profile.csv")).unwrap();
    assert!(
        profile.starts_with("method,rollouts,share_reached\nbpg,0,"),
        "{profile}"
    );

    for d in [&single, &p0, &p1, &merged] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn merge_refuses_parts_that_do_not_fit() {
    let p0 = scratch("cmpbad", "part0");
    let p1 = scratch("cmpbad", "part1");
    let other = scratch("cmpbad", "other");
    for (shard, dir, extra) in [
        ("0/2", &p0, None),
        ("1/2", &p1, None),
        ("1/2", &other, Some("--log-x")),
    ] {
        let mut flags = vec!["--shard", shard];
        flags.extend(extra);
        let o = compare(&flags, dir);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let out = scratch("cmpbad", "out");
    let o = merge(&[&p0], &out);
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("in none of the parts") && e.contains("bpg-seed1"),
        "{e}"
    );
    let o = merge(&[&p0, &p0, &p1], &out);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("in two parts"), "{e}");
    let o = merge(&[&p0, &other], &out);
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("another comparison"),
        "{e}"
    );
    assert!(!out.exists(), "refused merges write nothing");
    let o = merge(&[&p0, &p1], &p0);
    assert!(!o.status.success() && stderr(&o).contains("one of the parts"));
    // a part with a broken config names the file
    std::fs::write(p1.join("config.json"), "{").unwrap();
    let o = merge(&[&p0, &p1], &out);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("config.json"), "{e}");

    // bad flags
    for (flags, needle) in [
        (vec!["--shard", "2/2"], "--shard"),
        (vec!["--shard", "x"], "--shard"),
        (vec!["--reference", "ars"], "--reference"),
        (vec!["--x-max", "0"], "--x-max"),
        (vec!["--bootstrap-reps", "0"], "--bootstrap-reps"),
    ] {
        let d = scratch("cmpbad", "flag");
        let o = compare(&flags, &d);
        let e = stderr(&o);
        assert!(!o.status.success() && e.contains(needle), "{flags:?}: {e}");
        assert!(!d.exists(), "{flags:?} wrote {}", d.display());
    }
    let o = run(&["compare", "merge", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    for d in [&p0, &p1, &other] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

fn merge_with(parts: &[&PathBuf], out: &Path, extra: &[&str]) -> std::process::Output {
    let mut a = vec!["--quiet".to_string(), "compare".into(), "merge".into()];
    a.extend(parts.iter().map(|p| p.display().to_string()));
    a.extend(extra.iter().map(|s| s.to_string()));
    a.extend(["--out".to_string(), out.display().to_string()]);
    bin().args(&a).output().unwrap()
}

/// Names beside `dir` in its parent that a merge or a forced compare may leave behind.
fn leftovers_beside(dir: &Path) -> Vec<String> {
    let name = dir.file_name().unwrap().to_string_lossy().into_owned();
    std::fs::read_dir(dir.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&format!(".{name}.")))
        .collect()
}

fn folder_bytes(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            v.extend(folder_bytes(&p));
        } else {
            v.push((p.clone(), std::fs::read(&p).unwrap()));
        }
    }
    v.sort();
    v
}

/// `compare merge` is a transaction and trusts no run summary: a summary that no run could
/// have written (a count beyond the budget, `reached` without a count, an unfinished run) is
/// refused by name, by merge and by `compare --resume`, and the folder given as `--out` is as
/// it was; a merge killed at any moment leaves no folder or a whole one. `--force` (merge and
/// compare) replaces the whole folder: no file of the old one stays.
#[test]
fn merge_is_a_transaction_and_run_summaries_that_do_not_fit_are_refused() {
    let part = scratch("cmptx", "part");
    let o = compare(&["--shard", "0/1", "--threads", "2"], &part);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = scratch("cmptx", "out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("unknown.txt"), "old").unwrap();
    let o = merge_with(&[&part], &out, &[]);
    assert!(!o.status.success() && stderr(&o).contains("already exists"));
    let o = merge_with(&[&part], &out, &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        !out.join("unknown.txt").exists(),
        "--force kept a file of the old folder"
    );
    for f in OUTPUTS {
        assert!(out.join(f).exists(), "{f}");
    }
    assert!(
        leftovers_beside(&out).is_empty(),
        "{:?}",
        leftovers_beside(&out)
    );

    let rec = part.join("runs").join(&finished_runs(&part)[0]);
    let original = std::fs::read_to_string(&rec).unwrap();
    type Edit = fn(&mut serde_json::Value);
    let edits: [(&str, Edit); 4] = [
        ("rollouts_to_threshold", |v| {
            v["summary"]["rollouts_to_threshold"] = 1_000_000.into();
            v["summary"]["reached"] = true.into();
        }),
        ("reached", |v| {
            v["summary"]["rollouts_to_threshold"] = serde_json::Value::Null;
            v["summary"]["reached"] = true.into();
        }),
        ("finished", |v| v["summary"]["finished"] = false.into()),
        ("curve", |v| v["curve"] = serde_json::json!([])),
    ];
    let before = folder_bytes(&out);
    for (what, edit) in edits {
        let mut v: serde_json::Value = serde_json::from_str(&original).unwrap();
        edit(&mut v);
        std::fs::write(&rec, v.to_string()).unwrap();
        let o = merge_with(&[&part], &out, &["--force"]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{what}: {e}");
        assert!(
            e.contains(rec.to_str().unwrap()) && e.contains(what),
            "{what}: {e}"
        );
        assert!(
            folder_bytes(&out) == before,
            "{what}: the refused merge changed --out"
        );
        assert!(
            leftovers_beside(&out).is_empty(),
            "{what}: {:?}",
            leftovers_beside(&out)
        );
        let o = compare(&["--shard", "0/1", "--resume"], &part);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{what}: {e}");
        assert!(e.contains(rec.to_str().unwrap()), "{what}: {e}");
    }
    std::fs::write(&rec, &original).unwrap();
    // a bound broken in the parts' config: refused before anything is written
    let cfg_path = part.join("config.json");
    let cfg = std::fs::read_to_string(&cfg_path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&cfg).unwrap();
    v["bootstrap"]["reps"] = 1_000_000_000_000u64.into();
    std::fs::write(&cfg_path, v.to_string()).unwrap();
    let fresh = scratch("cmptx", "fresh");
    let o = merge_with(&[&part], &fresh, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("config.json"), "{}", stderr(&o));
    assert!(!fresh.exists() && leftovers_beside(&fresh).is_empty());
    std::fs::write(&cfg_path, cfg).unwrap();

    // SIGKILL at moments through a merge: no folder, or a whole one
    for i in 0..6u64 {
        let dest = scratch("cmptx", &format!("killed{i}"));
        let mut a = vec!["--quiet".to_string(), "compare".into(), "merge".into()];
        a.push(part.display().to_string());
        a.extend(["--out".to_string(), dest.display().to_string()]);
        let mut child = bin()
            .args(&a)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(10 * i));
        let _ = child.kill();
        child.wait().unwrap();
        if dest.exists() {
            for f in OUTPUTS {
                assert!(
                    dest.join(f).exists(),
                    "killed after {} ms: {f} missing",
                    10 * i
                );
            }
        }
        // the next merge clears what the killed one left
        let o = merge_with(&[&part], &dest, &["--force"]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            leftovers_beside(&dest).is_empty(),
            "{:?}",
            leftovers_beside(&dest)
        );
        std::fs::remove_dir_all(&dest).unwrap();
    }

    // compare --force replaces the whole folder too
    std::fs::write(part.join("unknown.txt"), "old").unwrap();
    let o = compare(&["--shard", "0/1", "--threads", "2", "--force"], &part);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!part.join("unknown.txt").exists());
    assert!(
        leftovers_beside(&part).is_empty(),
        "{:?}",
        leftovers_beside(&part)
    );
    for d in [&part, &out] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// One worker runs one run at a time: the runs' own wall times add up to no more than the whole
/// comparison took. (A worker that waited for a trainer's pool by running other runs on its
/// stack would count them in its own run's time, and hold more runs in flight than --threads.)
#[test]
fn a_worker_runs_one_run_at_a_time_and_each_run_times_itself_alone() {
    let out = scratch("compare", "one-at-a-time");
    let started = std::time::Instant::now();
    let o = compare(&["--threads", "1"], &out);
    let elapsed = started.elapsed().as_secs_f64();
    assert!(o.status.success(), "{}", stderr(&o));
    let runs = finished_runs(&out);
    assert_eq!(runs.len(), 6, "{runs:?}");
    let summed: f64 = runs
        .iter()
        .map(|r| {
            json(&out.join("runs").join(r))["summary"]["wall_seconds"]
                .as_f64()
                .unwrap()
        })
        .sum();
    assert!(
        summed <= elapsed,
        "the runs' wall times add up to {summed:.3} s within a comparison of {elapsed:.3} s"
    );
}
