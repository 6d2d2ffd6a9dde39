//! End-to-end tests of how `offbpg train` survives faults: a second process on the same folder,
//! SIGTERM/SIGHUP/SIGKILL at random moments, `--force` killed early, a full disk, a model that
//! diverges, corrupt checkpoints, an edited model, and out-of-range flags.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use common::{bin, json, run, stderr, with_out};

fn scratch(name: &str) -> PathBuf {
    common::scratch("offbpg-robust", name)
}

fn spawn(args: &[String]) -> Child {
    bin()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{sig}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

fn wait_for(p: &Path) {
    let t = Instant::now();
    while !p.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "{} never appeared",
            p.display()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// A small pseudo-random delay in [0, max_ms), different for every call.
fn random_ms(max_ms: u64) -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos() as u64;
    (t ^ (t >> 7)).wrapping_mul(0x9e37_79b9_7f4a_7c15) % max_ms
}

/// Files of a folder, sorted.
fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The fields of the log's `/rl/episode` protobuf message read here (field numbers as in the
/// schema the log carries).
#[derive(Clone, PartialEq, prost::Message)]
struct EpisodeRecord {
    #[prost(uint64, tag = "1")]
    episode: u64,
    #[prost(double, tag = "3")]
    episode_return: f64,
}

/// (episode, return bits) of every `/rl/episode` message of the run's log.
fn logged_episodes(dir: &Path) -> Vec<(u64, u64)> {
    let p = dir.join("episodes.mcap");
    let bytes = std::fs::read(&p).unwrap();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        if m.channel.topic == "/rl/episode" {
            let v = <EpisodeRecord as prost::Message>::decode(&m.data[..]).unwrap();
            out.push((v.episode, v.episode_return.to_bits()));
        }
    }
    out
}

fn reacher_args(out: &Path, budget: &str) -> Vec<String> {
    with_out(
        &[
            "--quiet",
            "train",
            "--env",
            "reacher",
            "--budget",
            budget,
            "--keep-going",
            "--eval-episodes",
            "2",
            "--log-every",
            "7",
            "--threads",
            "1",
            "--out",
        ],
        out,
    )
}

fn resume(dir: &Path) -> std::process::Output {
    run(&["--quiet", "train", "--resume", dir.to_str().unwrap()])
}

/// The results that must not depend on interruptions.
fn assert_same_run(full: &Path, cut: &Path) {
    let (a, b) = (
        json(&full.join("checkpoint.json")),
        json(&cut.join("checkpoint.json")),
    );
    for k in [
        "policy",
        "curve",
        "rollouts",
        "estimator",
        "clock_ns",
        "log_clock_ns",
    ] {
        assert_eq!(a["state"][k], b["state"][k], "state.{k}");
    }
    let (mut sa, mut sb) = (
        json(&full.join("summary.json")),
        json(&cut.join("summary.json")),
    );
    for k in ["wall_seconds", "method_seconds", "eval_seconds"] {
        sa[k] = 0.into();
        sb[k] = 0.into();
    }
    assert_eq!(sa, sb);
    assert_eq!(
        std::fs::read(full.join("curve.csv")).unwrap(),
        std::fs::read(cut.join("curve.csv")).unwrap()
    );
    // every episode is in the log exactly once, with the uninterrupted run's return, and the
    // one log is byte for byte the uninterrupted run's
    assert_eq!(logged_episodes(full), logged_episodes(cut));
    assert!(
        std::fs::read(full.join("episodes.mcap")).unwrap()
            == std::fs::read(cut.join("episodes.mcap")).unwrap(),
        "the resumed run's log differs from the uninterrupted one"
    );
    assert_eq!(
        files(cut),
        [
            "checkpoint.json",
            "config.json",
            "curve.csv",
            "episodes.mcap",
            "summary.json"
        ]
    );
}

#[test]
fn a_second_process_on_a_run_folder_is_refused_and_a_dead_holder_is_taken_over() {
    let out = scratch("lock");
    let mut a = spawn(&reacher_args(&out, "300"));
    wait_for(&out.join("checkpoint.json"));
    signal(&a, "STOP"); // hold A inside its run
    let pid = a.id().to_string();
    let before = files(&out);
    let refused = |o: std::process::Output| {
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(out.to_str().unwrap()) && e.contains(&pid), "{e}");
    };
    refused(bin().args(reacher_args(&out, "300")).output().unwrap());
    let mut forced = reacher_args(&out, "300");
    forced.push("--force".into());
    refused(bin().args(forced).output().unwrap());
    refused(resume(&out));
    refused(run(&[
        "--quiet",
        "compare",
        "--env",
        "pendulum",
        "--methods",
        "mc",
        "--seeds",
        "1",
        "--budget",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(files(&out), before, "the refused processes wrote nothing");
    signal(&a, "CONT");
    assert!(a.wait().unwrap().success());
    assert_eq!(
        json(&out.join("checkpoint.json"))["state"]["finished"],
        true
    );

    // a lock file left by a process that died is taken over
    let lock = out.parent().unwrap().join(format!(
        ".{}.lock",
        out.file_name().unwrap().to_string_lossy()
    ));
    std::fs::write(&lock, "999999999\n").unwrap();
    let mut forced = reacher_args(&out, "20");
    forced.push("--force".into());
    let o = bin().args(forced).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!lock.exists(), "the lock file is removed at the end");
    std::fs::remove_dir_all(&out).unwrap();
}

/// SIGTERM, SIGHUP, two SIGTERMs and SIGKILL at random moments, then `--resume`: the run ends
/// bit-identical to an uninterrupted one, and its log holds every episode exactly once.
#[test]
fn signals_and_sigkill_at_random_points_then_resume_match_an_uninterrupted_run() {
    let full = scratch("full");
    let o = bin().args(reacher_args(&full, "600")).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    for (name, signals, code) in [
        ("term", &["TERM"][..], Some(143)),
        ("hup", &["HUP"][..], Some(129)),
        ("term-twice", &["TERM", "TERM"][..], Some(143)),
        ("kill", &["KILL"][..], None),
    ] {
        let cut = scratch(name);
        let mut child = spawn(&reacher_args(&cut, "600"));
        wait_for(&cut.join("checkpoint.json"));
        std::thread::sleep(Duration::from_millis(random_ms(600)));
        for s in signals {
            signal(&child, s);
        }
        let status: ExitStatus = child.wait().unwrap();
        if status.success() {
            // the run ended before the signal arrived
        } else {
            assert_eq!(status.code(), code, "{name}: {status:?}");
            let o = resume(&cut);
            assert!(o.status.success(), "{name}: {}", stderr(&o));
        }
        assert_same_run(&full, &cut);
        std::fs::remove_dir_all(&cut).unwrap();
    }
    std::fs::remove_dir_all(&full).unwrap();
}

/// Per topic, every message's (log time, payload) in file order.
fn messages_by_topic(path: &Path) -> std::collections::BTreeMap<String, Vec<(u64, Vec<u8>)>> {
    let bytes = std::fs::read(path).unwrap();
    let mut out: std::collections::BTreeMap<String, Vec<(u64, Vec<u8>)>> = Default::default();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        out.entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, m.data.to_vec()));
    }
    out
}

/// Four interrupts (SIGINT, SIGKILL, SIGTERM, SIGINT at random moments, the first during the
/// fresh run and the others during resumed ones, with changing thread counts), each followed by
/// `--resume`: the folder ends with one `episodes.mcap`, byte-identical to the log of the
/// uninterrupted run, and with the same messages and log times on every channel.
#[test]
fn many_interrupts_and_resumes_leave_one_log_identical_to_an_uninterrupted_run() {
    let args = |out: &Path| {
        let mut a = reacher_args(out, "900");
        let k = a.iter().position(|x| x == "--log-every").unwrap();
        a[k + 1] = "3".into();
        a
    };
    let full = scratch("many-full");
    let o = bin().args(args(&full)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let cut = scratch("many-cut");
    let mut child = spawn(&args(&cut));
    let mut interrupts = 0;
    for (k, sig) in ["INT", "KILL", "TERM", "INT"].into_iter().enumerate() {
        wait_for(&cut.join("checkpoint.json"));
        wait_for(&cut.join("episodes.mcap.partial"));
        std::thread::sleep(Duration::from_millis(100 + random_ms(400)));
        signal(&child, sig);
        let status = child.wait().unwrap();
        if status.success() {
            break; // the run ended before the signal arrived
        }
        interrupts += 1;
        assert!(
            !cut.join("episodes.previous.mcap").exists() || sig == "KILL",
            "{sig}: {:?}",
            files(&cut)
        );
        let threads = ["2", "1", "3", "1"][k];
        child = spawn(
            &[
                "--quiet",
                "train",
                "--resume",
                cut.to_str().unwrap(),
                "--threads",
                threads,
            ]
            .map(String::from),
        );
    }
    assert!(child.wait().unwrap().success());
    assert!(interrupts >= 1, "no interrupt reached the run");
    eprintln!("{interrupts} interrupts, each resumed");
    assert_same_run(&full, &cut);
    let (a, b) = (
        messages_by_topic(&full.join("episodes.mcap")),
        messages_by_topic(&cut.join("episodes.mcap")),
    );
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (topic, msgs) in &a {
        assert_eq!(msgs.len(), b[topic].len(), "{topic}");
        assert!(msgs == &b[topic], "{topic}: messages or log times differ");
    }
    std::fs::remove_dir_all(&full).unwrap();
    std::fs::remove_dir_all(&cut).unwrap();
}

fn pendulum(out: &Path, extra: &[&str]) -> Vec<String> {
    let mut v = with_out(
        &[
            "--quiet",
            "train",
            "--env",
            "pendulum",
            "--budget",
            "10",
            "--eval-episodes",
            "2",
            "--threads",
            "1",
            "--out",
        ],
        out,
    );
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

#[test]
fn force_replaces_the_old_result_only_after_the_new_run_checkpointed() {
    let out = scratch("force");
    let o = bin().args(pendulum(&out, &[])).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::write(
        out.join("episodes.previous.mcap"),
        "a stale log of the old run",
    )
    .unwrap();
    let old = files(&out);
    let old_summary = std::fs::read(out.join("summary.json")).unwrap();

    // killed during its first evaluation (5000 reacher episodes, seconds): the old result is
    // untouched
    let staging = out.parent().unwrap();
    let mut slow = reacher_args(&out, "20");
    let k = slow.iter().position(|a| a == "--eval-episodes").unwrap();
    slow[k + 1] = "5000".into();
    slow.push("--force".into());
    let mut child = spawn(&slow);
    let prefix = format!(
        ".{}.new-{}",
        out.file_name().unwrap().to_string_lossy(),
        child.id()
    );
    wait_for(&staging.join(&prefix).join("checkpoint.json"));
    signal(&child, "KILL");
    child.wait().unwrap();
    assert_eq!(files(&out), old);
    assert_eq!(
        std::fs::read(out.join("summary.json")).unwrap(),
        old_summary
    );

    // run to the end: the new result replaces the old one whole, and the staging folder left
    // by the killed run is gone
    let o = bin()
        .args(pendulum(&out, &["--force", "--seed", "7"]))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        files(&out),
        [
            "checkpoint.json",
            "config.json",
            "curve.csv",
            "episodes.mcap",
            "summary.json"
        ]
    );
    assert_eq!(json(&out.join("summary.json"))["seed"], 7);
    assert!(!staging.join(&prefix).exists());
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_full_disk_names_the_cause_and_keeps_the_last_checkpoint_and_its_log() {
    let mnt = scratch("tmpfs");
    std::fs::create_dir_all(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args([
            "-t",
            "tmpfs",
            "-o",
            "size=400k",
            "tmpfs",
            mnt.to_str().unwrap(),
        ])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: cannot mount a small tmpfs here (needs root)");
        let _ = std::fs::remove_dir(&mnt);
        return;
    }
    let out = mnt.join("run");
    let mut args = reacher_args(&out, "2000");
    let k = args.iter().position(|a| a == "--log-every").unwrap();
    args[k + 1] = "1".into();
    let o = bin().args(&args).output().unwrap();
    let e = stderr(&o);
    let umount = || {
        let _ = Command::new("umount").arg(&mnt).status();
        let _ = std::fs::remove_dir_all(&mnt);
    };
    let check = || {
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert!(e.contains("No space left on device"), "{e}");
        assert!(
            e.contains(out.to_str().unwrap()),
            "the error names the file: {e}"
        );
        let names = files(&out);
        assert!(
            names
                .iter()
                .all(|f| !f.ends_with(".part") && !f.ends_with(".partial")),
            "{names:?}"
        );
        // the last checkpoint is readable, and the log was closed where it says
        let ckpt = json(&out.join("checkpoint.json"));
        let logged = logged_episodes(&out);
        let rollouts = ckpt["state"]["rollouts"].as_u64().unwrap();
        assert!(rollouts > 0, "{ckpt}");
        assert_eq!(logged.len() as u64, rollouts);
        assert!(logged
            .iter()
            .enumerate()
            .all(|(i, (ep, _))| *ep == i as u64));
    };
    let r = std::panic::catch_unwind(check);
    umount();
    if let Err(p) = r {
        std::panic::resume_unwind(p);
    }
}

#[test]
fn a_diverging_model_fails_loudly_and_a_misbuilt_one_is_refused() {
    let dir = scratch("models");
    std::fs::create_dir_all(&dir).unwrap();
    let xml = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/models/reacher.xml"))
        .unwrap();
    let nan = dir.join("nan-damping.xml");
    std::fs::write(&nan, xml.replace("damping=\"1\"", "damping=\"nan\"")).unwrap();
    let out = dir.join("nan-run");
    let mut args = reacher_args(&out, "20");
    args.extend(["--model".into(), nan.display().to_string()]);
    // stderr is a pipe, not a terminal, and --quiet is on: the warnings still arrive
    let o = bin().args(&args).output().unwrap();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("warning: episode 0 diverged"), "{e}");
    assert!(
        e.contains("every evaluation diverged") && e.contains(nan.to_str().unwrap()),
        "{e}"
    );
    let s = json(&out.join("summary.json"));
    assert_eq!(s["reached"], false);
    assert_eq!(s["diverged_episodes"], 20);
    // every evaluation diverged: none of their truncated returns is a "best" one
    assert!(s["best_eval_return"].is_null(), "{s}");
    assert_eq!(
        s["failed_evaluations"],
        json(&out.join("checkpoint.json"))["state"]["curve"]
            .as_array()
            .unwrap()
            .len()
    );
    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    // ...,diverged_episodes,eval_diverged,eval_starts,bq_return: both evaluation episodes
    // diverged (before any batch, so no return estimate)
    assert!(
        curve.lines().nth(1).unwrap().ends_with(",0,2,2,"),
        "{curve}"
    );
    let bytes = std::fs::read(out.join("episodes.mcap")).unwrap();
    let warned = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .any(|m| {
            m.channel.topic == "/log" && String::from_utf8_lossy(&m.data).contains("diverged")
        });
    assert!(warned, "the warnings are in the log's /log topic");

    // an actuator moved onto the target's joint is refused, naming it
    let moved = dir.join("moved.xml");
    std::fs::write(
        &moved,
        xml.replace("joint=\"joint1\" gear", "joint=\"target_x\" gear"),
    )
    .unwrap();
    let out = dir.join("moved-run");
    let mut args = reacher_args(&out, "20");
    args.extend(["--model".into(), moved.display().to_string()]);
    let o = bin().args(&args).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("actuator 1 drives joint 'target_x'"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A finished pendulum run turned back into an unfinished one (its budget raised in both
/// files): a valid checkpoint that resumes with one more update.
fn resumable(dir: &Path, method: &str, extra: &[&str]) -> (serde_json::Value, serde_json::Value) {
    let mut a = pendulum(dir, &["--method", method, "--keep-going"]);
    a.extend(extra.iter().map(|s| s.to_string()));
    let o = bin().args(a).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let mut config = json(&dir.join("config.json"));
    let mut ckpt = json(&dir.join("checkpoint.json"));
    // ars has no samples: its batch is 2 × 4 directions on the pendulum
    let samples = config["method"]["batch"]["samples"].as_u64().unwrap_or(8);
    let budget = config["run"]["budget"].as_u64().unwrap() + samples.max(8);
    config["run"]["budget"] = budget.into();
    ckpt["config"]["run"]["budget"] = budget.into();
    ckpt["state"]["finished"] = false.into();
    // The log's config record names the old budget: it is not this edited run's log (and is
    // refused as such). Without it the run resumes with a new log from the checkpoint.
    std::fs::remove_file(dir.join("episodes.mcap")).unwrap();
    (config, ckpt)
}

fn write_run(dir: &Path, config: &serde_json::Value, ckpt: &str) {
    std::fs::write(
        dir.join("config.json"),
        serde_json::to_string_pretty(config).unwrap(),
    )
    .unwrap();
    std::fs::write(dir.join("checkpoint.json"), ckpt).unwrap();
}

#[test]
fn corrupt_checkpoints_are_refused_by_name_and_never_panic() {
    let base = scratch("corrupt");
    let dir = base.join("run");
    // named faults, each on the method that has the state
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, &[&str], Edit)> = vec![
        (
            "ars",
            &[],
            Box::new(|c| c["state"]["policy"]["normaliser"]["sum"] = serde_json::json!([1.0])),
        ),
        (
            "ars",
            &[],
            Box::new(|c| c["state"]["policy"]["normaliser"]["bias"] = 99.into()),
        ),
        (
            "ars",
            &[],
            Box::new(|c| c["state"]["policy"]["normaliser"]["sum_sq"][0] = (-1.0).into()),
        ),
        (
            "mc",
            &[],
            Box::new(|c| c["state"]["rollouts"] = 1_000_000.into()),
        ),
        ("mc", &[], Box::new(|c| c["state"]["iteration"] = 0.into())),
        (
            "mc",
            &[],
            Box::new(|c| c["state"]["eval_seconds"] = (-1.0).into()),
        ),
        (
            "mc",
            &[],
            Box::new(|c| c["state"]["eval_episodes"] = 1.into()),
        ),
        (
            "mc",
            &[],
            Box::new(|c| {
                c["state"]["pending"] = serde_json::json!([[0, {"ret": 1.0, "length": 3, "terminated": false,
                "truncated": false, "diverged": false, "score": [1.0], "fisher": [], "feat_sum": [],
                "feat_sq": [], "features": []}]]);
            }),
        ),
        (
            "off-bpg",
            &["--reuse", "20"],
            Box::new(|c| {
                c["state"]["estimator"]["entries"][0]["weights"] = serde_json::json!([0.5]);
            }),
        ),
        (
            "off-bpg-se",
            &[],
            Box::new(|c| c["state"]["estimator"]["lengthscales"] = serde_json::json!([1.0, 2.0])),
        ),
        (
            "bpg",
            &["--momentum", "0.5"],
            Box::new(|c| c["state"]["momentum"] = serde_json::json!([1.0, 2.0])),
        ),
    ];
    for (method, extra, edit) in &cases {
        let _ = std::fs::remove_dir_all(&dir);
        let (config, mut ckpt) = resumable(&dir, method, extra);
        edit(&mut ckpt);
        write_run(&dir, &config, &ckpt.to_string());
        let before = files(&dir);
        let o = resume(&dir);
        assert_eq!(o.status.code(), Some(1), "{method}: {}", stderr(&o));
        assert!(stderr(&o).contains("checkpoint.json"), "{}", stderr(&o));
        assert_eq!(files(&dir), before, "nothing written");
    }
    // the method changed in both files: the state no longer fits
    let _ = std::fs::remove_dir_all(&dir);
    let (mut config, mut ckpt) = resumable(&dir, "ars", &[]);
    config["method"]["method"] = "mc".into();
    ckpt["config"]["method"]["method"] = "mc".into();
    write_run(&dir, &config, &ckpt.to_string());
    let o = resume(&dir);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));

    // fuzz: random truncations and mutations of a real checkpoint (with a pending outcome and
    // an estimator state) never panic: every resume either works or fails with exit code 1
    let _ = std::fs::remove_dir_all(&dir);
    let (config, ckpt) = resumable(&dir, "off-bpg-se", &[]);
    let text = serde_json::to_string_pretty(&ckpt).unwrap();
    let bytes = text.as_bytes();
    let mut rng: u64 = 0x2545_f491_4f6c_dd1d;
    let mut next = |n: usize| {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng % n as u64) as usize
    };
    let extremes = [
        "1e308",
        "-1",
        "18446744073709551615",
        "0",
        "99",
        "1e-320",
        "null",
        "[]",
        "\"x\"",
    ];
    let digits: Vec<usize> = (0..bytes.len())
        .filter(|&i| bytes[i].is_ascii_digit())
        .collect();
    let (mut ok, mut refused) = (0, 0);
    for case in 0..160 {
        let mut m = bytes.to_vec();
        match case % 4 {
            0 => m.truncate(next(bytes.len())),
            1 => {
                let i = digits[next(digits.len())];
                m[i] = b"0123456789"[next(10)];
            }
            2 => {
                let i = digits[next(digits.len())];
                let e = extremes[next(extremes.len())];
                let end = (i..m.len())
                    .find(|&j| !(m[j].is_ascii_digit() || b".e-+".contains(&m[j])))
                    .unwrap_or(m.len());
                m.splice(i..end, e.bytes());
            }
            _ => {
                let i = next(m.len());
                m.remove(i);
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        write_run(&dir, &config, &String::from_utf8_lossy(&m));
        let o = resume(&dir);
        match o.status.code() {
            Some(0) => ok += 1,
            Some(1) => refused += 1,
            other => panic!(
                "case {case}: exit {other:?} (a panic or abort)\n{}\n{}",
                stderr(&o),
                String::from_utf8_lossy(&m)
            ),
        }
    }
    assert!(refused > 0 && ok > 0, "{ok} resumed, {refused} refused");
    std::fs::remove_dir_all(&base).unwrap();
}

/// A run killed (SIGKILL) in the middle, its folder copied aside.
fn killed_run(out: &Path, seed: &str) -> PathBuf {
    let mut args = reacher_args(out, "300");
    args.extend(["--seed".into(), seed.into()]);
    let mut a = spawn(&args);
    wait_for(&out.join("checkpoint.json"));
    std::thread::sleep(Duration::from_millis(150));
    a.kill().unwrap();
    a.wait().unwrap();
    let copy = out.with_extension("copy");
    let _ = std::fs::remove_dir_all(&copy);
    copy_dir(out, &copy);
    copy
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

fn restore(copy: &Path, out: &Path) {
    let _ = std::fs::remove_dir_all(out);
    copy_dir(copy, out);
}

fn edit(path: &Path, f: impl Fn(&mut serde_json::Value)) {
    let mut v = json(path);
    f(&mut v);
    std::fs::write(path, v.to_string()).unwrap();
}

/// The log a resumed run continues must be its own: another run's log put in its place, or a
/// seed edited in both files (so that the log's config record disagrees), or a log mark that
/// does not fit the files, is refused before anything is written. A killed run whose unfinished
/// log was deleted resumes with a new log from its checkpoint, as one whose finished log was
/// deleted does (the checkpoint, not the log, holds the run's state).
#[test]
fn a_foreign_log_or_a_mark_that_does_not_fit_is_refused_and_a_deleted_log_is_started_again() {
    let base = scratch("foreign");
    let (a, b) = (base.join("a"), base.join("b"));
    let a0 = killed_run(&a, "0");
    killed_run(&b, "1");
    let partial = "episodes.mcap.partial";
    assert!(a.join(partial).exists() && b.join(partial).exists());
    let refused = |what: &str, want: &[&str]| {
        let before: Vec<(String, Vec<u8>)> = files(&a)
            .into_iter()
            .map(|f| (f.clone(), std::fs::read(a.join(&f)).unwrap()))
            .collect();
        let o = resume(&a);
        assert_eq!(o.status.code(), Some(1), "{what}: {}", stderr(&o));
        for w in want {
            assert!(stderr(&o).contains(w), "{what}: {}", stderr(&o));
        }
        let after: Vec<(String, Vec<u8>)> = files(&a)
            .into_iter()
            .map(|f| (f.clone(), std::fs::read(a.join(&f)).unwrap()))
            .collect();
        assert!(
            before == after,
            "{what}: the refused resume changed the folder"
        );
    };
    std::fs::copy(b.join(partial), a.join(partial)).unwrap();
    refused("foreign log", &[partial, "another run", "seed"]);

    restore(&a0, &a);
    for f in ["config.json", "checkpoint.json"] {
        edit(&a.join(f), |v| {
            let run = if f == "config.json" {
                &mut v["run"]
            } else {
                &mut v["config"]["run"]
            };
            run["seed"] = 1.into();
        });
    }
    refused(
        "seed edited in both files",
        &["another run", "seed 0 in the log"],
    );

    restore(&a0, &a);
    edit(&a.join("checkpoint.json"), |v| {
        v["log"]["bytes"] = serde_json::Value::Null
    });
    refused("log.bytes null", &["checkpoint.json", "bytes null"]);

    // the run's own log resumes and ends with every episode once
    restore(&a0, &a);
    let o = resume(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    let eps: Vec<u64> = logged_episodes(&a).iter().map(|e| e.0).collect();
    assert_eq!(eps, (0..300).collect::<Vec<_>>());

    // the unfinished log deleted: a new log from the checkpoint's rollout on, with a warning
    restore(&a0, &a);
    std::fs::remove_file(a.join(partial)).unwrap();
    let at = json(&a.join("checkpoint.json"))["state"]["rollouts"]
        .as_u64()
        .unwrap();
    let o = run(&["train", "--resume", a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("missing"), "{}", stderr(&o));
    let eps: Vec<u64> = logged_episodes(&a).iter().map(|e| e.0).collect();
    assert_eq!(eps, (at..300).collect::<Vec<_>>());
    assert_eq!(json(&a.join("summary.json"))["rollouts"], 300);
    std::fs::remove_dir_all(&base).unwrap();
}

/// `evaluate --run` checks the run folder as `--resume` does: a checkpoint `--resume` refuses,
/// or one written on a model edited since, is refused by name (never a panic).
/// `offbpg evaluate --run DIR` on two episodes.
fn evaluate(dir: &Path) -> std::process::Output {
    run(&[
        "evaluate",
        "--run",
        dir.to_str().unwrap(),
        "--episodes",
        "2",
        "--quiet",
    ])
}

#[test]
fn evaluate_run_refuses_what_resume_refuses() {
    let base = scratch("eval-run");
    let dir = base.join("run");
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit); 3] = [
        ("ars", |c| {
            c["state"]["policy"]["normaliser"]["bias"] = 99.into()
        }),
        ("mc", |c| {
            c["state"]["policy"]["mean"] = serde_json::json!([0.5])
        }),
        ("mc", |c| c["state"]["iteration"] = 0.into()),
    ];
    for (method, f) in cases {
        let _ = std::fs::remove_dir_all(&dir);
        let o = bin()
            .args(pendulum(&dir, &["--method", method]))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let ok = evaluate(&dir);
        assert!(ok.status.success(), "{}", stderr(&ok));
        edit(&dir.join("checkpoint.json"), f);
        let o = evaluate(&dir);
        assert_eq!(o.status.code(), Some(1), "{method}: {}", stderr(&o));
        assert!(stderr(&o).contains("checkpoint.json"), "{}", stderr(&o));
    }
    // a model edited since the run
    let xml = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/models/pendulum.xml"))
        .unwrap();
    let model = base.join("mine.xml");
    std::fs::write(&model, &xml).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let o = bin()
        .args(pendulum(&dir, &["--model", model.to_str().unwrap()]))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::write(&model, xml.replace("gear=\"100\"", "gear=\"150\"")).unwrap();
    let o = evaluate(&dir);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("changed"), "{}", stderr(&o));
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn a_relative_model_is_stored_absolute_and_an_edited_model_is_refused_on_resume() {
    let dir = scratch("model-edit");
    std::fs::create_dir_all(&dir).unwrap();
    let xml = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/models/pendulum.xml"))
        .unwrap();
    std::fs::write(dir.join("mine.xml"), &xml).unwrap();
    let out = dir.join("run");
    let o = bin()
        .current_dir(&dir)
        .args(pendulum(
            Path::new("run"),
            &["--model", "mine.xml", "--keep-going"],
        ))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let mut config = json(&out.join("config.json"));
    let model = config["task"]["model"].as_str().unwrap().to_string();
    assert!(Path::new(&model).is_absolute(), "{model}");
    // make it resumable (one more update), consistently in both files
    let mut ckpt = json(&out.join("checkpoint.json"));
    config["run"]["budget"] = 15.into();
    ckpt["config"]["run"]["budget"] = 15.into();
    ckpt["state"]["finished"] = false.into();
    write_run(&out, &config, &ckpt.to_string());
    // its log's config record names the old budget (see `resumable`)
    std::fs::remove_file(out.join("episodes.mcap")).unwrap();

    std::fs::write(
        dir.join("mine.xml"),
        xml.replace("gear=\"100\"", "gear=\"150\""),
    )
    .unwrap();
    let o = resume(&out); // from another working folder
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains(&model) && e.contains("changed"), "{e}");
    std::fs::write(dir.join("mine.xml"), &xml).unwrap();
    let o = resume(&out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(json(&out.join("summary.json"))["rollouts"], 15);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn out_of_range_flags_are_refused_up_front_naming_the_flag() {
    let out = scratch("bounds");
    let o = out.to_str().unwrap();
    let cases: [(&[&str], &str); 10] = [
        (&["train", "--threads", "100000", "--out", o], "--threads"),
        (
            &["train", "--log-max-mib", "0", "--out", o],
            "--log-max-mib",
        ),
        (
            &["train", "--log-max-mib", "99999999", "--out", o],
            "--log-max-mib",
        ),
        (
            &["train", "--samples", "1000000000", "--out", o],
            "--samples",
        ),
        (
            &["train", "--eval-episodes", "1000000000000", "--out", o],
            "--eval-episodes",
        ),
        (&["train", "--kl=1e308", "--out", o], "--kl"),
        (&["train", "--init-std=1e308", "--out", o], "--init-std"),
        (
            &["train", "--resume", o, "--threads", "100000"],
            "--threads",
        ),
        (
            &[
                "compare",
                "--env",
                "pendulum",
                "--seeds",
                "18446744073709551615",
                "--out",
                o,
            ],
            "--seeds",
        ),
        (&["bench-pick", "--dim", "100000"], "--dim"),
    ];
    // an arm of 204 joints on its tip chain (34 nested bodies of 6 hinges each: MuJoCo allows
    // at most 6 degrees of freedom per body, and its XML reader limits nesting; no contacts, so
    // that targets are reachable), and controllers of 10⁵–10⁶ weights (its linear servo; the
    // diagonal one has 612): refused before anything is written, naming the flag and the memory
    let arm = scratch("bounds-arm.xml");
    let mut xml = String::from("<mujoco><option timestep=\"0.01\"/><worldbody>");
    for b in 0..34 {
        xml.push_str("<body pos=\"0.01 0 0\">");
        for k in 0..6 {
            xml.push_str(&format!(
                "<joint name=\"j{}\" type=\"hinge\" axis=\"0 0 1\"/>",
                6 * b + k
            ));
        }
        xml.push_str(
            "<geom type=\"capsule\" fromto=\"0 0 0 0.01 0 0\" size=\"0.002\" contype=\"0\" conaffinity=\"0\"/>",
        );
    }
    xml.push_str("<site name=\"fingertip\" pos=\"0.01 0 0\"/>");
    xml.push_str(&"</body>".repeat(34));
    xml.push_str("</worldbody><actuator>");
    for i in 0..204 {
        xml.push_str(&format!("<motor joint=\"j{i}\" gear=\"1\"/>"));
    }
    xml.push_str("</actuator></mujoco>");
    std::fs::write(&arm, xml).unwrap();
    let a = arm.to_str().unwrap();
    let model_cases: [(&[&str], &[&str]); 6] = [
        (
            &[
                "train", "--env", "reach", "--model", a, "--policy", "linear", "--out", o,
            ],
            &["--model", "204 actions", "GiB"],
        ),
        (
            &[
                "train",
                "--env",
                "pendulum",
                "--policy",
                "mlp:100000",
                "--out",
                o,
            ],
            &["--policy", "mlp:100000", "weights"],
        ),
        (
            &[
                "train",
                "--env",
                "pendulum",
                "--policy",
                "gain-schedule:1000000",
                "--out",
                o,
            ],
            &["--policy", "gain-schedule:1000000", "TiB"],
        ),
        (
            &[
                "compare",
                "--env",
                "pendulum",
                "--methods",
                "mc",
                "--seeds",
                "1",
                "--bootstrap-reps",
                "1000000000000",
                "--out",
                o,
            ],
            &["--bootstrap-reps"],
        ),
        (
            &[
                "evaluate",
                "--env",
                "pendulum",
                "--weights",
                "0,0,0,0,0",
                "--episodes",
                "1000000000000",
            ],
            &["--episodes"],
        ),
        (
            &[
                "evaluate",
                "--env",
                "pendulum",
                "--weights",
                "0,0,0,0,0",
                "--threads",
                "100000",
            ],
            &["--threads"],
        ),
    ];
    for (args, want) in model_cases {
        let r = run(args);
        assert_eq!(r.status.code(), Some(1), "{args:?}: {}", stderr(&r));
        for w in want {
            assert!(stderr(&r).contains(w), "{args:?}: {}", stderr(&r));
        }
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    std::fs::remove_file(&arm).unwrap();
    for (args, flag) in cases {
        let t = Instant::now();
        let r = run(args);
        assert_eq!(r.status.code(), Some(1), "{args:?}: {}", stderr(&r));
        assert!(stderr(&r).contains(flag), "{args:?}: {}", stderr(&r));
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "{args:?} was not refused up front"
        );
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
}
