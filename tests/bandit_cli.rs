//! End-to-end tests of `offbpg bandit …`: the built binary on small inputs in temporary folders.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::bin;

/// A fresh, empty folder under the system temp dir (removed at the end of each test).
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("offbpg-bandit-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn run(args: &[&str]) -> Output {
    bin()
        .args(["--quiet", "bandit"])
        .args(args)
        .output()
        .expect("binary runs")
}

fn read_csv(path: &Path) -> (String, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn evaluate_writes_csv_svg_and_config() {
    let t = TempDir::new("evaluate");
    let out = t.path().join("out");
    let o = run(&[
        "evaluate",
        "--runs",
        "3",
        "--max-samples",
        "6",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let (header, rows) = read_csv(&out.join("bandit_evaluate.csv"));
    assert_eq!(
        header,
        "method,samples,runs,mean_error,median_error,mean_bq_variance"
    );
    assert_eq!(rows.len(), 3 * 6);
    for r in &rows {
        assert_eq!(r.len(), 6);
        assert_eq!(r[2], "3");
        let err: f64 = r[3].parse().unwrap();
        assert!(err.is_finite() && err >= 0.0);
        if r[0] == "mc" {
            assert_eq!(r[5], "", "mc has no BQ variance");
        } else {
            assert!(r[5].parse::<f64>().unwrap() >= -1e-9);
        }
    }
    // Off-BPG with 6 active samples recovers the gradient (6, -6) almost exactly.
    let off6 = rows
        .iter()
        .find(|r| r[0] == "off-bpg" && r[1] == "6")
        .unwrap();
    assert!(
        off6[4].parse::<f64>().unwrap() < 1e-2,
        "off-bpg median error at M=6: {}",
        off6[4]
    );
    let svg = std::fs::read_to_string(out.join("bandit_evaluate.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("off-bpg"));
    let cfg: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("evaluate_config.json")).unwrap()).unwrap();
    assert_eq!(cfg["config"]["runs"], 3);
    assert_eq!(cfg["config"]["max_samples"], 6);
    // A second run refuses to overwrite, --force allows it.
    let again = run(&[
        "evaluate",
        "--runs",
        "3",
        "--max-samples",
        "6",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));
    let forced = run(&[
        "evaluate",
        "--runs",
        "2",
        "--max-samples",
        "2",
        "--force",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(forced.status.success());
}

#[test]
fn evaluate_is_deterministic_for_a_seed() {
    let t = TempDir::new("determinism");
    let csv = |name: &str, threads: &str| {
        let out = t.path().join(name);
        let o = bin()
            .env("RAYON_NUM_THREADS", threads)
            .args([
                "--quiet",
                "bandit",
                "evaluate",
                "--runs",
                "4",
                "--max-samples",
                "4",
                "--seed",
                "9",
            ])
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success());
        std::fs::read_to_string(out.join("bandit_evaluate.csv")).unwrap()
    };
    assert_eq!(csv("a", "1"), csv("b", "2"));
}

#[test]
fn improve_writes_csv_with_the_exact_columns() {
    let t = TempDir::new("improve");
    let out = t.path().join("out");
    let o = run(&[
        "improve",
        "--runs",
        "3",
        "--iterations",
        "4",
        "--samples",
        "5,10",
        "--learning-rate",
        "0.05",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let (header, rows) = read_csv(&out.join("bandit_improve.csv"));
    assert_eq!(
        header,
        "method,samples,iteration,rollouts,median_distance,median_sigma,diverged_runs"
    );
    assert_eq!(rows.len(), 3 * 2 * 5);
    for r in &rows {
        let m: usize = r[1].parse().unwrap();
        let it: usize = r[2].parse().unwrap();
        assert_eq!(r[3].parse::<usize>().unwrap(), m * it);
        assert!(r[6].parse::<usize>().unwrap() <= 3);
    }
    let start = rows.iter().find(|r| r[2] == "0").unwrap();
    assert!((start[4].parse::<f64>().unwrap() - 18f64.sqrt()).abs() < 1e-12);
    assert_eq!(start[5].parse::<f64>().unwrap(), 3.0);
    // Off-BPG moves towards the optimum.
    let last = rows
        .iter()
        .find(|r| r[0] == "off-bpg" && r[1] == "5" && r[2] == "4")
        .unwrap();
    assert!(last[4].parse::<f64>().unwrap() < 18f64.sqrt());
    assert!(out.join("bandit_improve.svg").exists() && out.join("improve_config.json").exists());
}

#[test]
fn figures_write_both_figures() {
    let t = TempDir::new("figures");
    let out = t.path().join("out");
    let o = run(&[
        "figures",
        "--runs",
        "3",
        "--max-samples",
        "5",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    for f in [
        "fig1_gp.csv",
        "fig1_samples.csv",
        "fig1_gp.svg",
        "fig2_bq.csv",
        "fig2_candidates.csv",
        "fig2_bq.svg",
        "figures_config.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let (h, rows) = read_csv(&out.join("fig2_bq.csv"));
    assert_eq!(
        h,
        "method,samples,runs,mean_estimate,median_abs_error,mean_bq_variance"
    );
    assert_eq!(rows.len(), 2 * 5);
    let (h1, rows1) = read_csv(&out.join("fig1_gp.csv"));
    assert_eq!(h1, "x,truth,mean_before,sd_before,mean_after,sd_after");
    // After the active samples the posterior is tighter everywhere on [-2, 2].
    for r in rows1
        .iter()
        .filter(|r| r[0].parse::<f64>().unwrap().abs() <= 2.0)
    {
        let (sb, sa): (f64, f64) = (r[3].parse().unwrap(), r[5].parse().unwrap());
        assert!(sa <= sb + 1e-9);
    }
}

fn assert_rejected(args: &[&str], needle: &str) {
    let t = TempDir::new(&format!("bad-{}", needle.trim_start_matches('-')));
    let out = t.path().join("never");
    let mut full: Vec<&str> = args.to_vec();
    let o = out.to_str().unwrap().to_string();
    full.push("--out");
    full.push(&o);
    let res = run(&full);
    assert!(!res.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        err.contains(needle),
        "{args:?}: message `{err}` should name `{needle}`"
    );
    assert!(!out.exists(), "{args:?} must write nothing");
}

#[test]
fn bad_input_is_refused_and_writes_nothing() {
    assert_rejected(&["evaluate", "--runs", "0"], "--runs");
    assert_rejected(&["improve", "--runs", "0"], "--runs");
    assert_rejected(&["figures", "--runs", "0"], "--runs");
    assert_rejected(&["evaluate", "--max-samples", "0"], "--max-samples");
    assert_rejected(&["improve", "--samples", "0"], "--samples");
    assert_rejected(&["improve", "--samples", "5,0"], "--samples");
    assert_rejected(&["improve", "--learning-rate", "-0.1"], "--learning-rate");
    assert_rejected(&["improve", "--learning-rate", "0"], "--learning-rate");
    assert_rejected(&["evaluate", "--methods", "off-bpg,nope"], "nope");
    assert_rejected(&["improve", "--methods", "bpg,bpg"], "--methods");
    assert_rejected(&["evaluate", "--noise", "-1"], "--noise");
    assert_rejected(&["evaluate", "--amplitude", "0"], "--amplitude");
    assert_rejected(&["improve", "--iterations", "0"], "--iterations");
}

#[test]
fn unwritable_out_is_refused() {
    let t = TempDir::new("unwritable");
    // A path below a regular file can never be created.
    let file = t.path().join("plain-file");
    std::fs::write(&file, b"x").unwrap();
    let out = file.join("sub");
    let o = run(&[
        "evaluate",
        "--runs",
        "1",
        "--max-samples",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("plain-file") && err.contains("--out"),
        "message should name the flag and the path: {err}"
    );
    assert_eq!(files_in(t.path()), vec!["plain-file".to_string()]);
}
