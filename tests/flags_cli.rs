//! `train` and `compare` take the same training flags: both help texts list every one of them
//! (each defined once, in its settings type's flag group).

mod common;

use std::collections::BTreeSet;

use common::run;

/// The long flags of a help text.
fn flags(help: &str) -> BTreeSet<String> {
    help.lines()
        .filter_map(|l| {
            let l = l.trim_start();
            // a short form first: "-q, --quiet"
            let l = match l.as_bytes() {
                [b'-', c, b',', b' ', ..] if c.is_ascii_alphabetic() => &l[4..],
                _ => l,
            };
            l.strip_prefix("--").map(|rest| {
                rest.split([' ', '=', '[', ','])
                    .next()
                    .unwrap_or("")
                    .to_string()
            })
        })
        .collect()
}

fn help(cmd: &str) -> String {
    let out = run(&[cmd, "--help"]);
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn train_and_compare_list_the_same_training_flags() {
    let train = flags(&help("train"));
    let compare = flags(&help("compare"));
    // What only says where and how a command runs, or which runs it makes.
    let train_only: BTreeSet<String> = [
        "method",
        "seed",
        "threads",
        "out",
        "resume",
        "force",
        "live",
        "live-max-clients",
        "log-every",
        "log-max-mib",
        "log-step-every",
        "log-observations",
        "log-primitives-only",
        "log-joints-every",
        "quiet",
        "help",
    ]
    .map(String::from)
    .into();
    let compare_only: BTreeSet<String> = [
        "methods",
        "seeds",
        "first-seed",
        "seed-role",
        "reference",
        "bootstrap-reps",
        "bootstrap-seed",
        "confidence",
        "x-max",
        "log-x",
        "out",
        "shard",
        "resume",
        "force",
        "threads",
        "quiet",
        "help",
    ]
    .map(String::from)
    .into();
    let a: BTreeSet<_> = train.difference(&train_only).cloned().collect();
    let b: BTreeSet<_> = compare.difference(&compare_only).cloned().collect();
    assert!(a.len() > 30, "too few training flags found: {a:?}");
    assert_eq!(
        a.symmetric_difference(&b).collect::<Vec<_>>(),
        Vec::<&String>::new(),
        "flags of only one of train and compare"
    );
    // Each command-specific list names flags the command really has.
    assert!(
        train_only.is_subset(&train),
        "{:?}",
        train_only.difference(&train)
    );
    assert!(
        compare_only.is_subset(&compare),
        "{:?}",
        compare_only.difference(&compare)
    );
}

#[test]
fn a_flag_of_another_method_is_refused_by_name() {
    let out = run(&[
        "train",
        "--method",
        "bpg",
        "--sampler-starts",
        "3",
        "--out",
        "/nonexistent/x",
    ]);
    assert!(!out.status.success());
    let err = common::stderr(&out);
    assert!(
        err.contains("--sampler-starts does not apply to method bpg"),
        "{err}"
    );
    let out = run(&[
        "compare",
        "--env",
        "pendulum",
        "--methods",
        "mc,bpg",
        "--ars-top",
        "2",
        "--out",
        "/nonexistent/x",
    ]);
    assert!(!out.status.success());
    let err = common::stderr(&out);
    assert!(
        err.contains("--ars-top applies to none of --methods mc,bpg"),
        "{err}"
    );
}
