//! End-to-end checks of `offbpg evaluate`: JSON keys, agreement with the reference servo's
//! known behaviour, thread-count independence, a run folder's final policy, and bad input.

mod common;

use common::{run, scratch, stderr};

const SERVO: &str = "0.25,0,-0.5,0,0;0,0.2,0,-0.4,0";

fn eval_json(args: &[&str]) -> serde_json::Value {
    let out = run(args);
    assert!(out.status.success(), "{}", stderr(&out));
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn reference_servo_beats_doing_nothing_and_json_is_thread_count_free() {
    let base = [
        "evaluate",
        "--env",
        "reacher",
        "--episodes",
        "200",
        "--json",
        "--quiet",
    ];
    let servo = |threads: &str| {
        let mut a = base.to_vec();
        a.extend(["--weights", SERVO, "--threads", threads]);
        eval_json(&a)
    };
    let one = servo("1");
    assert_eq!(one, servo("2"));
    for key in ["mean", "std", "stderr", "episodes", "diverged"] {
        assert!(one.get(key).is_some(), "missing {key}: {one}");
    }
    assert_eq!(one["episodes"], 200);
    let (m, se) = (
        one["mean"].as_f64().unwrap(),
        one["stderr"].as_f64().unwrap(),
    );
    let sd = one["std"].as_f64().unwrap();
    assert!((se - sd / 200f64.sqrt()).abs() < 1e-9);
    let mut a = base.to_vec();
    a.extend(["--weights", "0,0,0,0,0;0,0,0,0,0"]);
    let zero = eval_json(&a);
    let z = zero["mean"].as_f64().unwrap();
    // the servo gets close to the target, doing nothing does not (≈ −3.7 against ≈ −11.9)
    assert!(
        m > z + 5.0 && m > -5.0 && z < -9.0,
        "servo {m} ± {se}, zero {z}"
    );
    // other starts: a different mean, but within Monte Carlo error of the first 200
    let mut a = base.to_vec();
    a.extend(["--weights", SERVO, "--first-start", "5000"]);
    let other = eval_json(&a);
    let (m2, se2) = (
        other["mean"].as_f64().unwrap(),
        other["stderr"].as_f64().unwrap(),
    );
    assert_ne!(m, m2);
    assert!((m - m2).abs() < 4.0 * se.hypot(se2), "{m} vs {m2}");
}

#[test]
fn a_run_folders_final_policy_is_evaluated_on_its_task() {
    // A linear controller with a feature normaliser, and a diagonal servo's 6 weights.
    for (env, policy, episodes) in [
        ("pendulum", "linear", "5"),
        ("reacher", "diagonal-servo", "20"),
    ] {
        let dir = scratch("offbpg-eval-cli", &format!("run-{env}"));
        let out = run(&[
            "train",
            "--env",
            env,
            "--method",
            "bpg",
            "--policy",
            policy,
            "--budget",
            "10",
            "--eval-episodes",
            episodes,
            "--screen-episodes",
            "0",
            "--quiet",
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        let v = eval_json(&[
            "evaluate",
            "--run",
            dir.to_str().unwrap(),
            "--episodes",
            episodes,
            "--held-out",
            "--json",
            "--quiet",
        ]);
        assert_eq!(v["env"], env);
        // the same held-out starts as the run's own final evaluation
        let summary = common::json(&dir.join("summary.json"));
        let final_eval = summary["final_eval_return"].as_f64().unwrap();
        assert!(
            (v["mean"].as_f64().unwrap() - final_eval).abs() < 1e-9,
            "{env}: {v} vs {final_eval}"
        );
    }
}

#[test]
fn bad_weights_and_missing_runs_are_clear_errors() {
    let out = run(&[
        "evaluate",
        "--env",
        "reacher",
        "--weights",
        "1,2,3",
        "--quiet",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--weights"), "{}", stderr(&out));
    let out = run(&[
        "evaluate",
        "--env",
        "reacher",
        "--weights",
        "1,0,0,0,x;0,0,0,0,0",
        "--quiet",
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("`x` is not a number"),
        "{}",
        stderr(&out)
    );
    let out = run(&["evaluate", "--run", "/nonexistent/offbpg-run", "--quiet"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("/nonexistent/offbpg-run"),
        "{}",
        stderr(&out)
    );
    let out = run(&["evaluate", "--env", "reacher", "--quiet"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--weights"), "{}", stderr(&out));
    let out = run(&["evaluate", "--weights", SERVO, "--episodes", "0", "--quiet"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--episodes"), "{}", stderr(&out));
}
