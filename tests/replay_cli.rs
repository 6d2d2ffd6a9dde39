//! `offbpg replay`: clear errors for a missing folder or log, a bad address and a port in use,
//! and a served log that a client can connect to.

mod common;

use std::io::{BufRead, BufReader};
use std::process::Stdio;

#[test]
fn replay_refuses_bad_input_with_clear_errors() {
    let dir = common::scratch("offbpg-replay", "missing");
    let o = common::run(&["replay", dir.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = common::stderr(&o);
    assert!(
        e.contains(dir.to_str().unwrap()) && e.contains("no such folder"),
        "{e}"
    );

    std::fs::create_dir_all(&dir).unwrap();
    let o = common::run(&["replay", dir.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        common::stderr(&o).contains("no episodes.mcap"),
        "{}",
        common::stderr(&o)
    );

    let o = common::run(&["replay", dir.to_str().unwrap(), "localhost:99999"]);
    assert!(!o.status.success());
    let e = common::stderr(&o);
    assert!(e.contains("ADDR \"localhost:99999\""), "{e}");

    let o = common::run(&["replay", dir.to_str().unwrap(), "--speed", "0"]);
    assert!(!o.status.success());
    assert!(
        common::stderr(&o).contains("--speed"),
        "{}",
        common::stderr(&o)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn replay_serves_a_trained_run_and_names_a_port_in_use() {
    let dir = common::scratch("offbpg-replay", "served");
    let o = common::run(&[
        "train",
        "--env",
        "pendulum",
        "--budget",
        "5",
        "--log-every",
        "1",
        "--out",
        dir.to_str().unwrap(),
        "-q",
    ]);
    assert!(o.status.success(), "{}", common::stderr(&o));
    // A port in use.
    let held = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = held.local_addr().unwrap().to_string();
    let o = common::run(&["replay", dir.to_str().unwrap(), &addr]);
    assert!(!o.status.success());
    let e = common::stderr(&o);
    assert!(e.contains(&addr) && e.contains("port is in use"), "{e}");
    drop(held);

    // Served on a free port: the banner names the log and the address, SIGTERM stops it.
    let mut child = common::bin()
        .args(["replay", dir.to_str().unwrap(), "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    out.read_line(&mut line).unwrap();
    assert!(
        line.contains("episodes.mcap") && line.contains("ws://127.0.0.1:"),
        "{line}"
    );
    let port = line.split("ws://127.0.0.1:").nth(1).unwrap();
    let port: u16 = port.split(' ').next().unwrap().parse().unwrap();
    assert!(std::net::TcpStream::connect(("127.0.0.1", port)).is_ok());
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    let mut rest = String::new();
    out.read_line(&mut rest).unwrap();
    assert!(rest.contains("stopped by SIGTERM"), "{rest}");
    assert_eq!(status.code(), Some(143));
    // The signal's note speaks of the replay, not of a run's episodes and checkpoints.
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(err.contains("stopping the replay server"), "{err}");
    assert!(
        !err.contains("checkpoint") && !err.contains("episode"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
