//! End-to-end tests of `offbpg train` and `offbpg compare` on the built binary.

mod common;

use std::path::{Path, PathBuf};

use common::{bin, interrupt_after_start, json, resume, run, stderr, with_out};

fn scratch(name: &str) -> PathBuf {
    common::scratch("offbpg-cli", name)
}

fn tiny(out: &Path) -> Vec<String> {
    with_out(
        &[
            "--quiet",
            "train",
            "--env",
            "pendulum",
            "--budget",
            "10",
            "--samples",
            "5",
            "--eval-episodes",
            "2",
            "--log-every",
            "3",
            "--out",
        ],
        out,
    )
}

#[test]
fn bad_flags_fail_and_write_nothing() {
    let cases: [(&[&str], &str); 15] = [
        (&["--env", "cartpole"], "cartpole"),
        (
            &["--env", "pendulum", "--normalise-features", "--reuse", "4"],
            "--normalise-features",
        ),
        (&["--max-samples", "20"], "--max-samples"),
        (&["--method", "mc", "--stop-error", "1"], "--stop-error"),
        (&["--start-kernel", "0.5"], "--bq-model 2"),
        (
            &["--bq-model", "2", "--start-kernel", "1", "--shared-starts"],
            "--start-kernel",
        ),
        (&["--start-pool", "4"], "--start-pool"),
        (&["--samples", "0"], "--samples"),
        (&["--method", "sgd"], "sgd"),
        (&["--kl=-1"], "--kl"),
        (&["--exploration", "joint"], "--exploration"),
        (&["--sampler-tolerance=-0.1"], "--sampler-tolerance"),
        (&["--sampler-memory", "1000"], "--sampler-memory"),
        (&["--momentum", "1"], "--momentum"),
        (&["--method", "ars", "--momentum", "0.5"], "--momentum"),
    ];
    for (i, (flags, needle)) in cases.iter().enumerate() {
        let out = scratch(&format!("bad{i}"));
        let mut args = vec!["train", "--out", out.to_str().unwrap()];
        args.extend_from_slice(flags);
        let o = run(&args);
        assert!(!o.status.success(), "{flags:?} should fail");
        assert!(stderr(&o).contains(needle), "{flags:?}: {}", stderr(&o));
        assert!(!out.exists(), "{flags:?} created {}", out.display());
    }
    let out = scratch("badmodel");
    let bad = std::env::temp_dir().join(format!("offbpg-cli-{}-bad.xml", std::process::id()));
    std::fs::write(&bad, "<mujoco><worldbody><body></mujoco>").unwrap();
    let o = run(&[
        "train",
        "--model",
        bad.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(!out.exists(), "a bad --model must leave no output");
    let _ = std::fs::remove_file(bad);
}

#[test]
fn tiny_run_writes_five_files_and_a_readable_mcap_then_refuses_to_overwrite() {
    let out = scratch("tiny");
    let o = bin().args(tiny(&out)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "episodes.mcap",
        "summary.json",
        "curve.csv",
        "config.json",
        "checkpoint.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let summary = json(&out.join("summary.json"));
    for k in [
        "env",
        "method",
        "seed",
        "rollouts",
        "env_steps",
        "eval_episodes",
        "final_eval_return",
        "threshold",
        "rollouts_to_threshold",
        "wall_seconds",
        "method_seconds",
        "eval_seconds",
    ] {
        assert!(summary.get(k).is_some(), "summary.json lacks {k}");
    }
    // the method's time and the evaluations' are parts of the wall time, and both were spent
    let secs = |k: &str| summary[k].as_f64().unwrap();
    assert!(
        secs("method_seconds") > 0.0 && secs("eval_seconds") > 0.0,
        "{summary}"
    );
    assert!(
        secs("method_seconds") + secs("eval_seconds") <= secs("wall_seconds"),
        "{summary}"
    );
    assert_eq!(summary["rollouts"], 10);
    assert_eq!(summary["env"], "pendulum");
    assert_eq!(summary["method"], "off-bpg");
    // 3 evaluations (before, after each of 2 updates) of 2 episodes, never counted as rollouts
    assert_eq!(summary["eval_episodes"], 6);
    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    assert_eq!(
        curve.lines().next().unwrap(),
        "rollouts,env_steps,eval_return,bq_variance,diverged_episodes,eval_diverged,eval_starts,bq_return"
    );
    assert_eq!(curve.lines().count(), 4);

    // the MCAP: every episode summarised, steps of episodes 0, 3, 6, 9, the scene once,
    // iterations, metadata
    let bytes = std::fs::read(out.join("episodes.mcap")).unwrap();
    let mut topics = std::collections::BTreeMap::<String, usize>::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *topics.entry(m.channel.topic.clone()).or_default() += 1;
    }
    assert_eq!(topics.get("/rl/episode"), Some(&10), "{topics:?}");
    assert_eq!(topics.get("/train/iteration"), Some(&2), "{topics:?}");
    assert_eq!(topics.get("/sim/scene"), Some(&1), "{topics:?}");
    assert!(
        topics.get("/rl/step").copied().unwrap_or(0) >= 4,
        "{topics:?}"
    );
    assert!(
        topics.get("/sim/transforms").copied().unwrap_or(0) > topics["/rl/step"],
        "{topics:?}"
    );
    let summary_section = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary section written");
    assert!(
        !summary_section.metadata_indexes.is_empty(),
        "config metadata record"
    );

    // an existing folder is refused without --force, and its results stay untouched
    let before = std::fs::read(out.join("summary.json")).unwrap();
    let o = bin().args(tiny(&out)).output().unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--force"), "{}", stderr(&o));
    assert_eq!(std::fs::read(out.join("summary.json")).unwrap(), before);
    let mut forced = tiny(&out);
    forced.push("--force".into());
    assert!(bin().args(forced).output().unwrap().status.success());

    // a corrupt checkpoint is reported by name and nothing is written
    std::fs::write(out.join("checkpoint.json"), "{\"format\": 3").unwrap();
    let o = run(&["train", "--resume", out.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("checkpoint.json"), "{}", stderr(&o));
    assert!(!out.join("episodes.previous.mcap").exists());
    // and so is a corrupt config
    std::fs::write(out.join("config.json"), "[]").unwrap();
    let o = run(&["train", "--resume", out.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("config.json"), "{}", stderr(&o));
    std::fs::remove_dir_all(&out).unwrap();
}

/// Ctrl-C (SIGINT) stops at an episode boundary with exit code 130 and a checkpoint; the
/// resumed run ends with the same policy, curve and summary as an uninterrupted one.
#[test]
fn sigint_then_resume_matches_an_uninterrupted_run() {
    let args = |out: &Path| -> Vec<String> {
        with_out(
            &[
                "--quiet",
                "train",
                "--env",
                "reacher",
                "--budget",
                "1500",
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
    let full = scratch("full");
    let o = bin().args(args(&full)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));

    let cut = scratch("cut");
    let status = interrupt_after_start(&args(&cut), &cut);
    let ckpt = json(&cut.join("checkpoint.json"));
    if status.code() == Some(130) {
        assert!(
            cut.join("episodes.mcap").is_file(),
            "the log is finished on Ctrl-C"
        );
        assert_eq!(ckpt["state"]["finished"], false);
        let o = resume(&cut, "2");
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(!cut.join("episodes.previous.mcap").exists());
    } else {
        // the run finished before the signal arrived: nothing to resume, still comparable
        assert!(status.success(), "{status:?}");
    }
    let read = |d: &Path, f: &str| json(&d.join(f));
    let (a, b) = (
        read(&full, "checkpoint.json"),
        read(&cut, "checkpoint.json"),
    );
    assert_eq!(a["state"]["policy"], b["state"]["policy"]);
    assert_eq!(a["state"]["curve"], b["state"]["curve"]);
    let (mut sa, mut sb) = (read(&full, "summary.json"), read(&cut, "summary.json"));
    for k in ["wall_seconds", "method_seconds", "eval_seconds"] {
        sa[k] = 0.into();
        sb[k] = 0.into();
    }
    assert_eq!(sa, sb);
    assert_eq!(
        std::fs::read(full.join("curve.csv")).unwrap(),
        std::fs::read(cut.join("curve.csv")).unwrap()
    );
    // one log, byte-identical to the uninterrupted run's (the resumed part used 2 threads)
    assert!(
        std::fs::read(full.join("episodes.mcap")).unwrap()
            == std::fs::read(cut.join("episodes.mcap")).unwrap(),
        "the resumed run's log differs from the uninterrupted one"
    );
    std::fs::remove_dir_all(&full).unwrap();
    std::fs::remove_dir_all(&cut).unwrap();
}

#[test]
fn compare_writes_its_three_files() {
    let out = scratch("compare");
    let o = run(&[
        "--quiet",
        "compare",
        "--env",
        "pendulum",
        "--methods",
        "off-bpg,bpg,mc,ars",
        "--seeds",
        "2",
        "--budget",
        "20",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("compare.csv")).unwrap();
    assert_eq!(
        csv.lines().next().unwrap(),
        "method,seed,rollouts_to_threshold,reached,final_eval_return,rollouts"
    );
    assert_eq!(csv.lines().count(), 1 + 4 * 2);
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    assert!(
        md.contains("| off-bpg |") && md.contains("ratio of medians to bpg"),
        "{md}"
    );
    let svg = std::fs::read_to_string(out.join("learning_curves.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("off-bpg"));
    let o = run(&[
        "compare",
        "--env",
        "pendulum",
        "--seeds",
        "0",
        "--out",
        scratch("c0").to_str().unwrap(),
    ]);
    assert!(!o.status.success() && stderr(&o).contains("--seeds"));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn train_help_groups_its_flags_under_headings() {
    let o = bin().args(["train", "--help"]).output().unwrap();
    assert!(o.status.success());
    let help = String::from_utf8(o.stdout).unwrap();
    let sections = [
        ("Task:", "--env"),
        ("Method:", "--method"),
        ("Run:", "--budget"),
        ("Evaluation:", "--threshold"),
        ("Batch:", "--samples"),
        ("Policy update (off-bpg, bpg, mc, off-bpg-se):", "--kl"),
        ("Bayesian quadrature (off-bpg, bpg):", "--bq-model"),
        ("Active sampler (off-bpg, off-bpg-se):", "--trust-region"),
        ("ARS:", "--ars-top"),
        ("Output:", "--out"),
    ];
    // each flag is listed under its heading: after it and before the next heading (an
    // unindented line; long help puts each flag's text on lines of its own)
    for (heading, flag) in sections {
        let at = help
            .lines()
            .position(|l| l == heading)
            .unwrap_or_else(|| panic!("train --help has no heading {heading}\n{help}"));
        let listed = help
            .lines()
            .skip(at + 1)
            .take_while(|l| l.is_empty() || l.starts_with(' '))
            .any(|l| l.trim_start().starts_with(&format!("{flag} ")));
        assert!(listed, "{flag} is not under {heading}\n{help}");
    }
}

/// `--log-max-mib 1` on a run whose log would be about three times larger: the file stays
/// near 1 MiB, every episode's summary is in it, `/log` says when the steps thinned out, and
/// `--help` lists the flag under Output.
#[test]
fn log_max_mib_keeps_the_log_near_its_cap() {
    let out = scratch("cap");
    let o = run(&[
        "--quiet",
        "train",
        "--env",
        "reacher",
        "--method",
        "mc",
        "--budget",
        "300",
        "--keep-going",
        "--eval-episodes",
        "2",
        "--log-every",
        "1",
        "--log-max-mib",
        "1",
        "--threads",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(out.join("episodes.mcap")).unwrap();
    let mib = bytes.len() as f64 / 1048576.0;
    assert!(mib > 0.5 && mib < 1.15, "{mib:.3} MiB");
    let (mut episodes, mut notices) = (0, Vec::new());
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/rl/episode" => episodes += 1,
            "/log" => {
                let text = String::from_utf8_lossy(&m.data).into_owned();
                if text.contains("MiB cap") {
                    notices.push(text);
                }
            }
            _ => {}
        }
    }
    assert_eq!(episodes, 300, "every summary kept");
    assert!(!notices.is_empty(), "no notice on /log");
    let help = run(&["train", "--help"]);
    let text = String::from_utf8_lossy(&help.stdout).into_owned();
    let output = text.find("Output:").expect("an Output heading");
    let flag = text.find("--log-max-mib").expect("the flag in --help");
    assert!(flag > output, "--log-max-mib is under Output");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn the_start_designs_train_end_to_end_on_the_pendulum_and_the_reacher() {
    let start_model = &[
        "--bq-model",
        "2",
        "--start-kernel",
        "1",
        "--start-pool",
        "3",
    ][..];
    for (env, flags) in [
        ("pendulum", start_model),
        ("reacher", start_model),
        ("reacher", &["--method", "bpg", "--stratified-starts"][..]),
    ] {
        let out = scratch(&format!("starts-{env}-{}", flags.len()));
        let mut args = tiny(&out);
        let at = args.iter().position(|a| a == "--env").unwrap();
        args[at + 1] = env.to_string();
        args.extend(flags.iter().map(|s| s.to_string()));
        let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{env} {flags:?}: {}", stderr(&o));
        let config = json(&out.join("config.json"));
        let recorded = &config["method"]["bq"]["start_kernel"];
        if flags.contains(&"--start-kernel") {
            assert_eq!(recorded, 1.0, "{config}");
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn a_batch_sized_by_the_posterior_trains_end_to_end_and_reports_the_return_estimate() {
    let out = scratch("stop-error");
    let mut args = tiny(&out);
    let at = args.iter().position(|a| a == "--budget").unwrap();
    args[at + 1] = "40".into();
    args.extend(
        [
            "--stop-error",
            "0.3",
            "--max-samples",
            "15",
            "--eval-every",
            "1",
        ]
        .map(String::from),
    );
    let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let config = json(&out.join("config.json"));
    assert_eq!(config["method"]["bq"]["stop_error"], 0.3, "{config}");
    assert_eq!(config["method"]["bq"]["max_samples"], 15, "{config}");
    // batches of 5, 10 or 15 rollouts, and a finite return estimate after every update
    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    let rows: Vec<Vec<&str>> = curve
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let rollouts: Vec<usize> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    for w in rollouts.windows(2) {
        let n = w[1] - w[0];
        assert!(n > 0 && n % 5 == 0 && n <= 15, "{curve}");
    }
    assert!(
        rows[0][7].is_empty(),
        "no estimate before the first batch: {curve}"
    );
    // The posterior mean of a GP is not bounded by the returns it saw (it extrapolates a
    // little below the pendulum's 0 at a batch of short episodes), but it stays near them.
    for r in &rows[1..] {
        let j: f64 = r[7].parse().unwrap();
        assert!(j.is_finite() && (-100.0..=1100.0).contains(&j), "{curve}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_pendulum_normalises_features_by_default_and_a_flag_turns_it_off() {
    // (method, flags, the normaliser as config.json records it, one in the checkpoint)
    let cases: [(&str, &[&str], bool); 7] = [
        ("off-bpg", &[], true),
        ("off-bpg", &["--normalise-features=false"], false),
        ("bpg", &["--exploration", "action"], false),
        ("mc", &[], true),
        ("off-bpg-se", &[], false),
        ("cma-es", &["--cma-population", "4"], true),
        (
            "cma-es",
            &["--cma-population", "4", "--normalise-features=false"],
            false,
        ),
    ];
    for (i, (method, flags, on)) in cases.into_iter().enumerate() {
        let out = scratch(&format!("normalise-{i}"));
        let mut args = tiny(&out);
        if method == "cma-es" {
            // cma-es sizes its own generations
            let at = args.iter().position(|a| a == "--samples").unwrap();
            args.drain(at..at + 2);
        }
        args.extend(["--method", method].map(String::from));
        args.extend(flags.iter().map(|s| s.to_string()));
        let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{method} {flags:?}: {}", stderr(&o));
        let config = json(&out.join("config.json"));
        let settings = &config["method"];
        let leaf = match &settings["batch"] {
            serde_json::Value::Null => &settings["normalise_features"],
            batch => &batch["normalise_features"],
        };
        assert_eq!(*leaf, on, "{method} {flags:?}: {config}");
        let ckpt = json(&out.join("checkpoint.json"));
        let norm = &ckpt["state"]["policy"]["normaliser"];
        assert_eq!(!norm.is_null(), on, "{method} {flags:?}: {norm}");
        if on {
            let steps = ckpt["state"]["env_steps"].as_f64();
            assert_eq!(norm["count"].as_f64(), steps, "{method}");
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn the_reacher_s_fine_bar_shares_starts_by_default_and_each_flag_still_wins() {
    // (flags, shared starts, off-bpg's random radii) as config.json records them.
    let cases: [(&[&str], bool, bool); 5] = [
        (&[], false, false),
        (&["--threshold", "-3.75"], true, true),
        (
            &["--threshold", "-3.75", "--shared-starts=false"],
            false,
            true,
        ),
        (
            &["--threshold", "-3.75", "--random-radii=false"],
            true,
            false,
        ),
        (&["--threshold", "-6", "--shared-starts"], true, false),
    ];
    // The config.json of a tiny reacher run of `method` with `flags`.
    let config_of = |name: &str, method: &str, flags: &[&str]| {
        let out = scratch(name);
        let mut args = tiny(&out);
        let at = args.iter().position(|a| a == "--env").unwrap();
        args[at + 1] = "reacher".into();
        args.extend(["--method", method].map(String::from));
        args.extend(flags.iter().map(|s| s.to_string()));
        let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{flags:?}: {}", stderr(&o));
        let config = json(&out.join("config.json"));
        let _ = std::fs::remove_dir_all(&out);
        config
    };
    for (i, (flags, shared, radii)) in cases.into_iter().enumerate() {
        let config = config_of(&format!("fine-bar-{i}"), "off-bpg", flags);
        assert_eq!(
            config["run"]["shared_starts"], shared,
            "{flags:?}: {config}"
        );
        assert_eq!(
            config["method"]["random_radii"], radii,
            "{flags:?}: {config}"
        );
    }
    // bpg's KL bound: its own at the default bar, the fine bar's near −3.75, a flag's anywhere.
    let cases: [(&[&str], f64); 3] = [
        (&[], 0.3),
        (&["--threshold", "-3.75"], 0.2),
        (&["--threshold", "-3.75", "--kl", "0.15"], 0.15),
    ];
    for (i, (flags, kl)) in cases.into_iter().enumerate() {
        let config = config_of(&format!("fine-bar-bpg-{i}"), "bpg", flags);
        assert_eq!(config["method"]["update"]["kl"], kl, "{flags:?}: {config}");
    }
    let out = scratch("fine-bar-bad");
    let o = run(&[
        "train",
        "--shared-starts=yes",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success() && stderr(&o).contains("--shared-starts"));
    assert!(!out.exists());
}

#[test]
fn the_passive_orthogonal_designs_train_end_to_end_with_the_same_log_on_any_thread_count() {
    for (method, flag, design) in [
        ("mc", "--design", "mirrored-orthogonal"),
        ("mc", "--design", "mirrored-orthogonal-across-batches"),
        (
            "bpg",
            "--passive-design",
            "mirrored-orthogonal-across-batches",
        ),
        // off-bpg weighing that design against its picks
        ("off-bpg", "--cover-candidate", "true"),
    ] {
        let mut logs = Vec::new();
        for threads in ["1", "2"] {
            let out = scratch(&format!("{method}-{design}-{threads}"));
            let mut args = tiny(&out);
            // batches of 4 over the pendulum's 5 weights: the across-batches design carries
            // its blocks over five batches, across the ends of two blocks
            let at = args.iter().position(|a| a == "--budget").unwrap();
            args[at + 1] = "20".into();
            let at = args.iter().position(|a| a == "--samples").unwrap();
            args[at + 1] = "4".into();
            let value = format!("{flag}={design}");
            args.extend(["--method", method, &value, "--threads", threads].map(String::from));
            let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
            assert!(o.status.success(), "{method} {design}: {}", stderr(&o));
            let config = json(&out.join("config.json"));
            let leaf = flag.trim_start_matches("--").replace('-', "_");
            let recorded = &config["method"][leaf.as_str()];
            let recorded = recorded.as_str().map_or(recorded.to_string(), String::from);
            assert_eq!(recorded, design, "{config}");
            logs.push(std::fs::read(out.join("episodes.mcap")).unwrap());
            std::fs::remove_dir_all(&out).unwrap();
        }
        assert!(
            logs[0] == logs[1],
            "{method} {design}: the log depends on the thread count"
        );
    }
    // a design passive BPG cannot run with, or a method without one: refused, nothing written
    for (extra, named) in [
        (
            &["--method", "bpg", "--reuse", "5"][..],
            "--passive-design: mirrored-orthogonal with --reuse",
        ),
        (
            &["--method", "off-bpg"][..],
            "--passive-design does not apply to method off-bpg",
        ),
        (
            &[
                "--method",
                "bpg",
                "--exploration",
                "action",
                "--policy",
                "linear",
            ][..],
            "--passive-design: mirrored-orthogonal",
        ),
    ] {
        let out = scratch("passive-design-refused");
        let mut args = tiny(&out);
        args.extend(["--passive-design", "mirrored-orthogonal"].map(String::from));
        args.extend(extra.iter().map(|s| s.to_string()));
        let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(!o.status.success(), "{extra:?} ran");
        assert!(stderr(&o).contains(named), "{extra:?}: {}", stderr(&o));
        assert!(!out.exists(), "{extra:?} wrote {}", out.display());
    }
}
