//! End-to-end tests of rollout reuse and the SE kernel on the built binary: `--reuse N`,
//! Off-BPG's `--past-design K` (past controllers in the design only), `--method off-bpg-se` and
//! `offbpg bench-pick`.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{bin, interrupt_after_start, json, resume, run, stderr, with_out};

fn scratch(name: &str) -> PathBuf {
    common::scratch("offbpg-reuse", name)
}

fn train(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "--quiet".to_string(),
        "train".into(),
        "--eval-episodes".into(),
        "2".into(),
        "--log-every".into(),
        "1000".into(),
        "--out".into(),
        out.display().to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    bin().args(&args).output().unwrap()
}

/// Interrupt the run of `args` (writing to `cut`) with SIGINT once it has started, and resume
/// it on 2 threads; a run that finished before the signal arrived is left as it is.
fn interrupt_and_resume(args: &[String], cut: &Path) {
    let status = interrupt_after_start(args, cut);
    if status.code() == Some(130) {
        let o = resume(cut, "2");
        assert!(o.status.success(), "{}", stderr(&o));
    } else {
        // the run finished before the signal arrived: nothing to resume, still comparable
        assert!(status.success(), "{status:?}");
    }
}

/// The runs in `full` and `cut` ended in the same policy, curve and estimator state, with the
/// same bytes in `files`.
fn assert_same_run(full: &Path, cut: &Path, files: &[&str]) {
    let (a, b) = (
        json(&full.join("checkpoint.json")),
        json(&cut.join("checkpoint.json")),
    );
    for key in ["policy", "curve", "estimator"] {
        assert_eq!(a["state"][key], b["state"][key], "{key}");
    }
    for file in files {
        assert_eq!(
            std::fs::read(full.join(file)).unwrap(),
            std::fs::read(cut.join(file)).unwrap(),
            "{file}"
        );
    }
}

#[test]
fn reuse_keeps_a_bounded_window_in_the_checkpoint_and_does_not_depend_on_threads() {
    let flags = [
        "--env",
        "pendulum",
        "--method",
        "off-bpg",
        "--reuse",
        "4",
        "--budget",
        "25",
        "--samples",
        "5",
        "--sampler-starts",
        "3",
        "--keep-going",
    ];
    let mut curves = Vec::new();
    for threads in ["1", "2"] {
        let out = scratch(&format!("window-{threads}"));
        let mut f = flags.to_vec();
        f.extend(["--threads", threads]);
        let o = train(&out, &f);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(
            json(&out.join("config.json"))["method"]["reuse"]["reuse"],
            4
        );
        let ckpt = json(&out.join("checkpoint.json"));
        // the window holds at most 4 × N = 16 past rollouts of the 25 run
        let entries = ckpt["state"]["estimator"]["entries"].as_array().unwrap();
        assert_eq!(entries.len(), 16);
        assert_eq!(entries.last().unwrap()["episode"], 24);
        assert_eq!(json(&out.join("summary.json"))["rollouts"], 25);
        curves.push((
            std::fs::read(out.join("curve.csv")).unwrap(),
            ckpt["state"]["policy"].clone(),
        ));
        std::fs::remove_dir_all(&out).unwrap();
    }
    assert_eq!(curves[0], curves[1], "results depend on --threads");
}

#[test]
fn past_design_keeps_its_window_and_resumes_bit_identically_whatever_the_threads() {
    let args = |out: &Path, threads: &str| -> Vec<String> {
        with_out(
            &[
                "--quiet",
                "train",
                "--env",
                "arm7",
                "--past-design",
                "14",
                "--budget",
                "140",
                "--keep-going",
                "--eval-episodes",
                "2",
                "--log-every",
                "50",
                "--threads",
                threads,
                "--out",
            ],
            out,
        )
    };
    let full = scratch("past-full");
    let o = bin().args(args(&full, "1")).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(json(&full.join("config.json"))["method"]["past_design"], 14);
    let ckpt = json(&full.join("checkpoint.json"));
    // the window holds the last 4 × K = 56 of the 140 rollouts
    let entries = ckpt["state"]["estimator"]["past"]["entries"]
        .as_array()
        .unwrap();
    assert_eq!(entries.len(), 56);
    assert_eq!(entries.last().unwrap()["episode"], 139);
    assert_eq!(entries[0]["weights"].as_array().unwrap().len(), 21);

    let cut = scratch("past-cut");
    interrupt_and_resume(&args(&cut, "2"), &cut);
    assert_same_run(&full, &cut, &["curve.csv", "episodes.mcap"]);
    std::fs::remove_dir_all(&full).unwrap();
    std::fs::remove_dir_all(&cut).unwrap();
}

#[test]
fn past_design_is_refused_where_it_does_not_apply_and_writes_nothing() {
    let cases: [(&[&str], &str); 6] = [
        (&["--method", "bpg", "--past-design", "5"], "--past-design"),
        (
            &["--past-design", "5", "--reuse", "5"],
            "--past-design: with --reuse",
        ),
        (
            &["--past-design", "5", "--stop-error", "0.3"],
            "--past-design: with --stop-error",
        ),
        (
            &[
                "--past-design",
                "5",
                "--exploration",
                "action",
                "--policy",
                "linear",
            ],
            "--past-design: action",
        ),
        (
            &[
                "--past-design",
                "5",
                "--bq-model",
                "2",
                "--start-kernel",
                "0.5",
                "--shared-starts=false",
                "--random-radii=false",
            ],
            "--past-design: with --start-kernel",
        ),
        // the start-state quadrature runs on one batch: not beside reused rollouts either
        (
            &[
                "--reuse",
                "5",
                "--bq-model",
                "2",
                "--start-kernel",
                "0.5",
                "--shared-starts=false",
                "--random-radii=false",
            ],
            "--start-kernel: with --reuse",
        ),
    ];
    for (k, (c, want)) in cases.iter().enumerate() {
        let out = scratch(&format!("past-refused-{k}"));
        let o = train(&out, c);
        assert!(!o.status.success(), "{c:?} was accepted");
        let err = stderr(&o);
        assert!(err.contains(want), "{c:?}: {err}");
        assert!(!out.exists(), "{c:?} created {}", out.display());
    }
}

#[test]
fn off_bpg_se_trains_with_its_defaults_and_resumes_after_sigint_bit_identically() {
    let args = |out: &Path| -> Vec<String> {
        with_out(
            &[
                "--quiet",
                "train",
                "--env",
                "reacher",
                "--method",
                "off-bpg-se",
                "--budget",
                "300",
                "--keep-going",
                "--eval-episodes",
                "2",
                "--log-every",
                "50",
                "--threads",
                "1",
                "--out",
            ],
            out,
        )
    };
    let full = scratch("se-full");
    let o = bin().args(args(&full)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let config = json(&full.join("config.json"));
    assert_eq!(config["method"]["method"], "off-bpg-se");
    assert_eq!(config["method"]["reuse"]["reuse"], 100);
    assert_eq!(config["method"]["batch"]["samples"], 3);
    let ckpt = json(&full.join("checkpoint.json"));
    assert_eq!(
        ckpt["state"]["estimator"]["lengthscales"]
            .as_array()
            .unwrap()
            .len(),
        6,
        "one length-scale per weight of the reacher's diagonal servo"
    );
    assert_eq!(
        ckpt["state"]["estimator"]["memory"]["entries"]
            .as_array()
            .unwrap()
            .len(),
        300
    );
    assert_eq!(ckpt["state"]["active_picks"], 300);

    let cut = scratch("se-cut");
    interrupt_and_resume(&args(&cut), &cut);
    assert_same_run(&full, &cut, &["curve.csv"]);
    std::fs::remove_dir_all(&full).unwrap();
    std::fs::remove_dir_all(&cut).unwrap();
}

#[test]
fn reuse_and_off_bpg_se_are_refused_where_they_do_not_apply_and_write_nothing() {
    let cases: [&[&str]; 4] = [
        &["--env", "pendulum", "--method", "mc", "--reuse", "5"],
        &["--env", "reacher", "--method", "off-bpg", "--passive-picks"],
        &[
            "--env",
            "pendulum",
            "--method",
            "bpg",
            "--exploration",
            "action",
            "--reuse",
            "5",
        ],
        &[
            "--env",
            "reacher",
            "--method",
            "off-bpg-se",
            "--exploration",
            "action",
        ],
    ];
    for (k, c) in cases.iter().enumerate() {
        let out = scratch(&format!("refused-{k}"));
        let o = train(&out, c);
        assert!(!o.status.success(), "{c:?} was accepted");
        let err = stderr(&o);
        assert!(
            err.contains("--reuse") || err.contains("action") || err.contains("--passive-picks"),
            "{c:?}: {err}"
        );
        assert!(!out.exists(), "{c:?} created {}", out.display());
    }
    // --reuse cannot change a resumed run
    let o = run(&["train", "--resume", "/nonexistent", "--reuse", "3"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--reuse"), "{}", stderr(&o));
}

#[test]
fn bench_pick_reports_every_size_and_rejects_bad_flags() {
    let o = run(&[
        "--quiet",
        "bench-pick",
        "--sizes",
        "5,20",
        "--dim",
        "3",
        "--repeats",
        "1",
        "--episodes",
        "2",
        "--rounds",
        "1",
        "--rollout-env",
        "pendulum",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["dim"], 3);
    assert_eq!(
        v["rollout_env_steps"], 1000,
        "the reference pendulum rollout balances"
    );
    assert!(v["rollout_seconds"].as_f64().unwrap() > 0.0);
    let picks = v["picks"].as_array().unwrap();
    assert_eq!(picks.len(), 4);
    for p in picks {
        assert!(p["pick_seconds"].as_f64().unwrap() > 0.0);
        assert!(p["evaluations"].as_f64().unwrap() >= 1.0);
        assert!(p["ratio_to_rollout"].as_f64().unwrap() > 0.0);
        let r = p["reduction"].as_f64().unwrap();
        assert!(r > 0.0 && r <= 1.0, "variance reduction {r}");
    }
    let methods: Vec<&str> = picks
        .iter()
        .map(|p| p["method"].as_str().unwrap())
        .collect();
    assert_eq!(methods, ["off-bpg-se", "off-bpg", "off-bpg-se", "off-bpg"]);
    for bad in [
        &["bench-pick", "--sizes", "0"][..],
        &["bench-pick", "--dim", "0"],
        &["bench-pick", "--methods", "sgd"],
        &["bench-pick", "--repeats", "0"],
        &["bench-pick", "--tolerance", "nan"],
    ] {
        let o = run(bad);
        assert!(!o.status.success(), "{bad:?} was accepted");
        assert!(stderr(&o).contains(bad[1]), "{bad:?}: {}", stderr(&o));
    }
}
