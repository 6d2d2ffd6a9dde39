//! A sharded comparison on a real one-node Slurm cluster (munged, slurmctld and slurmd of
//! Debian's slurm-wlm, started by scripts/slurm/local-cluster.sh as root): the job array of
//! scripts/slurm/compare.sbatch and its dependent merge, submitted with `sbatch --wait`, give
//! the same files as a single-process `offbpg compare`; a shard stopped by SIGTERM is requeued
//! and resumes. Skipped, with a message, where it cannot run (not root, no slurm-wlm and no
//! apt-get to install it).

mod common;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{bin, scratch, stderr};
// Every file a whole comparison writes besides config.json and runs/.
use experiments::compare::OUTPUTS;

const SWEEP: [&str; 10] = [
    "--env",
    "pendulum",
    "--methods",
    "bpg,off-bpg",
    "--seeds",
    "2",
    "--budget",
    "100",
    "--threshold",
    "300",
];

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sh(cmd: &str) -> Output {
    Command::new("sh").args(["-c", cmd]).output().unwrap()
}

/// Why the test cannot run here, if it cannot.
fn unable() -> Option<String> {
    if !cfg!(target_os = "linux") {
        return Some("not Linux".into());
    }
    let uid = String::from_utf8_lossy(&sh("id -u").stdout)
        .trim()
        .to_string();
    if uid != "0" {
        return Some(format!(
            "not root (uid {uid}); slurmd and slurmctld need root"
        ));
    }
    let have = |p: &str| sh(&format!("command -v {p}")).status.success();
    let installed = have("slurmctld") && have("munged");
    if !installed && !have("apt-get") {
        return Some("slurm-wlm is not installed and apt-get is not available".into());
    }
    None
}

/// The daemons of one test; stopped (by the PIDs in their pid files) when dropped.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    pids: Vec<String>,
}

impl Cluster {
    fn start(dir: &Path, port: u16) -> Cluster {
        let o = Command::new("bash")
            .arg(repo().join("scripts/slurm/local-cluster.sh"))
            .args(["start", dir.to_str().unwrap()])
            .env("SLURM_LOCAL_PORT", port.to_string())
            .output()
            .unwrap();
        let mut c = Cluster {
            dir: dir.to_path_buf(),
            conf: dir.join("slurm.conf"),
            pids: Vec::new(),
        };
        for f in ["slurmctld.pid", "slurmd.pid", "munge/munged.pid"] {
            if let Ok(p) = std::fs::read_to_string(dir.join(f)) {
                c.pids.push(p.trim().to_string());
            }
        }
        assert!(o.status.success(), "local-cluster.sh start: {}", stderr(&o));
        assert_eq!(c.pids.len(), 3, "three daemons started");
        c
    }

    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let o = Command::new("bash")
            .arg(repo().join("scripts/slurm/local-cluster.sh"))
            .args(["stop", self.dir.to_str().unwrap()])
            .output()
            .unwrap();
        eprintln!("slurm test: {}", String::from_utf8_lossy(&o.stderr).trim());
        for p in &self.pids {
            let alive = Command::new("kill")
                .args(["-0", p])
                .stderr(Stdio::null())
                .status();
            assert!(
                !alive.unwrap().success(),
                "daemon {p} still runs after stop"
            );
        }
    }
}

#[test]
fn slurm_array_and_merge_equal_one_process_and_a_requeued_shard_resumes() {
    if let Some(why) = unable() {
        eprintln!("SKIPPED slurm test: {why}");
        return;
    }
    let t0 = Instant::now();
    let state = scratch("slurm", "state");
    let port = 17000 + (std::process::id() % 500) as u16 * 2;
    let cluster = Cluster::start(&state, port);
    let t_up = t0.elapsed();

    // the reference: one process
    let single = scratch("slurm", "single");
    let mut a: Vec<&str> = vec!["--quiet", "compare"];
    a.extend(SWEEP);
    a.extend(["--out", single.to_str().unwrap()]);
    let o = bin().args(&a).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));

    // the sweep: 2 shards and a merge, submitted with --wait
    let sweep = scratch("slurm", "sweep");
    let t1 = Instant::now();
    let mut submit = cluster.cmd("bash");
    submit
        .arg(repo().join("scripts/slurm/compare.sbatch"))
        .args(["--wait", "2", sweep.to_str().unwrap(), "--"])
        .args(SWEEP)
        .env("OFFBPG", env!("CARGO_BIN_EXE_offbpg"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = submit.spawn().unwrap();

    // as soon as shard 0 has started its first run, send its batch script SIGTERM (what
    // --signal=B:TERM@120 does before a time limit): it checkpoints and requeues itself
    let started = sweep.join("part-0").join("config.json");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !started.exists() {
        assert!(Instant::now() < deadline, "shard 0 never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    let q = cluster
        .cmd("squeue")
        .args(["-h", "-r", "-o", "%i", "-n", "offbpg-compare"])
        .output()
        .unwrap();
    let jobs = String::from_utf8_lossy(&q.stdout).into_owned();
    let task0 = jobs
        .lines()
        .map(str::trim)
        .find(|j| j.ends_with("_0"))
        .unwrap_or_else(|| panic!("array task 0 not in squeue: {jobs:?}"))
        .to_string();
    let o = cluster
        .cmd("scancel")
        .args(["--signal=TERM", "--batch", &task0])
        .output()
        .unwrap();
    assert!(o.status.success(), "scancel: {}", stderr(&o));

    let status = child.wait().unwrap();
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let t_sweep = t1.elapsed();
    let logs = |f: &str| std::fs::read_to_string(sweep.join("logs").join(f)).unwrap_or_default();
    assert!(
        status.success(),
        "compare.sbatch --wait: {out}\n{err}\nshard 0:\n{}\nmerge:\n{}",
        logs("shard-0.out"),
        logs("merge.out")
    );
    let shard0 = logs("shard-0.out");
    assert!(
        shard0.contains("SIGTERM") && shard0.contains("restart 1") && shard0.contains("--resume"),
        "shard 0 was not requeued and resumed:\n{shard0}"
    );

    let merged = sweep.join("merged");
    for f in OUTPUTS {
        let x = std::fs::read(single.join(f)).unwrap();
        let y = std::fs::read(merged.join(f)).unwrap_or_else(|e| panic!("{f}: {e}\n{out}"));
        assert!(
            x == y,
            "{f} differs between one process and the Slurm sweep"
        );
    }
    drop(cluster);
    eprintln!(
        "slurm test ran: cluster up in {:.1} s, array (2 shards, one requeued) + merge in {:.1} s, \
         merged files identical to one process",
        t_up.as_secs_f64(),
        t_sweep.as_secs_f64()
    );
    for d in [&state, &single, &sweep] {
        let _ = std::fs::remove_dir_all(d);
    }
}
