//! `offbpg train --env reach` on the test arms of `models/arms/`: what the run says about the
//! arm (actuators, holds, rewrites, the derived threshold), what it records (summary.json, the
//! log's config record), and the errors for a tip that nothing moves, files for current
//! MuJoCo and arm flags on tasks without an arm.

mod common;

use common::{json, run, scratch, stderr};

fn arm(file: &str) -> String {
    format!("{}/models/arms/{file}", env!("CARGO_MANIFEST_DIR"))
}

fn contains(bytes: &[u8], s: &str) -> bool {
    bytes.windows(s.len()).any(|w| w == s.as_bytes())
}

#[test]
fn a_gripper_arm_trains_with_its_gripper_held_and_a_derived_threshold() {
    let out = scratch("arms", "gripper");
    let o = run(&[
        "train",
        "--env",
        "reach",
        "--model",
        &arm("gripper_arm.xml"),
        "--tip-site",
        "grip_site",
        "--budget",
        "10",
        "--eval-episodes",
        "5",
        "--threads",
        "1",
        "--out",
        &out.display().to_string(),
    ]);
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(o.status.success(), "{text}");
    for want in [
        "arm: actuator 0 ('yaw') drives joint 'yaw' (position servo, kp 600",
        "held: actuator 4 ('gripper') (drives tendon 'grip'",
        "held at 0.02 (keyframe 'home')",
        "start: keyframe 'home'",
        "derived threshold",
    ] {
        assert!(text.contains(want), "missing {want:?} in\n{text}");
    }
    let s = json(&out.join("summary.json"));
    let r = &s["reference"];
    let (zero, reference) = (
        r["zero_return"].as_f64().unwrap(),
        r["reference_return"].as_f64().unwrap(),
    );
    assert!(reference > zero, "{r}");
    let threshold = s["threshold"].as_f64().unwrap();
    let want = zero + 0.766 * (reference - zero);
    assert!((threshold - want).abs() < 6e-4, "{threshold} vs {want}");
    let c = json(&out.join("config.json"));
    assert_eq!(c["eval"]["threshold"].as_f64().unwrap(), threshold);
    // The log's config record says which actuators are the arm and which are held.
    let log = std::fs::read(out.join("episodes.mcap")).unwrap();
    assert!(contains(&log, "held_actuators") && contains(&log, "gripper=0.02"));
    assert!(contains(&log, "arm_actuators") && contains(&log, "yaw,shoulder,elbow,wrist"));
    // evaluate --reference prints both scores for the run's task.
    let o = run(&[
        "evaluate",
        "--reference",
        "--run",
        &out.display().to_string(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(e["reference_return"].as_f64(), Some(reference));
    assert_eq!(e["zero_return"].as_f64(), Some(zero));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_tip_site_nothing_moves_is_refused_before_anything_is_written() {
    let dir = scratch("arms", "unmoved");
    std::fs::create_dir_all(&dir).unwrap();
    let xml = std::fs::read_to_string(arm("torque_arm.xml"))
        .unwrap()
        .replace("<site name=\"attachment_site\"", "<site name=\"old\"")
        .replacen(
            "<worldbody>",
            "<worldbody><site name=\"attachment_site\" pos=\"0.3 0 0.3\"/>",
            1,
        );
    let model = dir.join("world_tip.xml");
    std::fs::write(&model, xml).unwrap();
    let out = dir.join("run");
    let o = run(&[
        "train",
        "--env",
        "reach",
        "--model",
        &model.display().to_string(),
        "--tip-site",
        "attachment_site",
        "--budget",
        "10",
        "--threads",
        "1",
        "--out",
        &out.display().to_string(),
    ]);
    let err = stderr(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("no actuated joint moves the tip site 'attachment_site'")
            && err.contains("world body"),
        "{err}"
    );
    assert!(!out.exists(), "nothing written");
    // arm7 on a model whose tip is on the mocap target.
    let xml = std::fs::read_to_string(format!("{}/models/arm7.xml", env!("CARGO_MANIFEST_DIR")))
        .unwrap()
        .replace("<site name=\"fingertip\"", "<site name=\"old\"")
        .replacen(
            "mocap=\"true\" pos=\"0.5 0 0\">",
            "mocap=\"true\" pos=\"0.5 0 0\"><site name=\"fingertip\"/>",
            1,
        );
    let model = dir.join("mocap_tip.xml");
    std::fs::write(&model, xml).unwrap();
    let o = run(&[
        "train",
        "--env",
        "arm7",
        "--model",
        &model.display().to_string(),
        "--budget",
        "10",
        "--threads",
        "1",
        "--out",
        &out.display().to_string(),
    ]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("a mocap body"), "{err}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_for_current_mujoco_names_the_2_2_equivalent_and_compat_rewrites_it() {
    let out = scratch("arms", "compat");
    let base = [
        "train",
        "--env",
        "reach",
        "--model",
        &arm("servo_arm_current.xml"),
        "--budget",
        "7",
        "--eval-episodes",
        "2",
        "--threads",
        "1",
    ];
    let mut args: Vec<String> = base.iter().map(|s| s.to_string()).collect();
    args.extend(["--out".into(), out.display().to_string()]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = run(&refs);
    let err = stderr(&o);
    assert!(!o.status.success());
    for want in [
        "implicitfast",
        "integrator=\"implicit\"",
        "kv=\"60\"",
        "biasprm=\"0 -KP -KV\"",
        "--compat",
    ] {
        assert!(err.contains(want), "missing {want}: {err}");
    }
    assert!(!out.exists());
    let mut with = refs.clone();
    with.push("--compat");
    let o = run(&with);
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains(
            "compat: line 8: <option integrator=\"implicitfast\"> → integrator=\"implicit\""
        ),
        "{text}"
    );
    assert!(text.contains("biasprm=\"0 -2000 -60\""), "{text}");
    let log = std::fs::read(out.join("episodes.mcap")).unwrap();
    assert!(
        contains(&log, "compat_rewrites") && contains(&log, "integrator=\\\"implicit\\\"")
            || contains(&log, "integrator=\"implicit\"")
    );
    assert_eq!(json(&out.join("config.json"))["task"]["compat"], true);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn arm_flags_are_checked() {
    let out = scratch("arms", "flags");
    let o_arg = out.display().to_string();
    let torque = arm("torque_arm.xml");
    let torque_arm = [
        "--env",
        "reach",
        "--model",
        torque.as_str(),
        "--tip-site",
        "attachment_site",
    ];
    let cases: [(Vec<&str>, &str); 3] = [
        (
            vec!["--env", "reacher", "--arm-joints", "joint0"],
            "--arm-joints",
        ),
        (
            [&torque_arm[..], &["--arm-joints", "yaw,knee"]].concat(),
            "no joint named 'knee'",
        ),
        (
            [&torque_arm[..], &["--keyframe", "ready"]].concat(),
            "no keyframe named 'ready'",
        ),
    ];
    for (flags, want) in cases {
        let mut args = vec!["train"];
        args.extend(flags);
        args.extend(["--budget", "10", "--out", o_arg.as_str()]);
        let o = run(&args);
        assert!(
            !o.status.success() && stderr(&o).contains(want),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    assert!(!out.exists());
}
