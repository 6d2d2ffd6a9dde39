//! Opens N Foxglove WebSocket clients that subscribe to every topic and then never read: the
//! load `scripts/bench-live-stalled.sh` puts on `offbpg train --live`.
//!
//! ```text
//! cargo run --release -p episode-log --example stalled_clients -- ADDR N [SECONDS]
//! ```
//!
//! Connects (retrying while the server is not up yet, for at most 30 s), prints
//! `subscribed M of N in S s` once every client has subscribed or failed (a failure is printed
//! on stderr: the run may have ended meanwhile), then holds the sockets open without reading
//! until standard input closes or SECONDS (default 600) have passed.

use std::io::Read;
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

fn fail(msg: String) -> ! {
    eprintln!("error: {msg}");
    std::process::exit(1)
}

/// One client: handshake, wait for the advertisement, subscribe to every channel.
fn stalled(addr: SocketAddr, deadline: Instant) -> Result<WebSocket<TcpStream>, String> {
    let stream = loop {
        match TcpStream::connect(addr) {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(format!("cannot connect to {addr}: {e}")),
        }
    };
    let mut req = format!("ws://{addr}")
        .into_client_request()
        .unwrap_or_else(|e| fail(format!("bad address {addr}: {e}")));
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("a valid header value"),
    );
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .map_err(|e| format!("socket: {e}"))?;
    let (mut ws, _) =
        tungstenite::client(req, stream).map_err(|e| format!("handshake with {addr}: {e}"))?;
    let channels: Vec<u64> = loop {
        let msg = ws
            .read()
            .map_err(|e| format!("no advertisement from {addr}: {e}"))?;
        let Message::Text(t) = msg else { continue };
        let v: serde_json::Value =
            serde_json::from_str(t.as_str()).map_err(|e| format!("not JSON from {addr}: {e}"))?;
        if v["op"] == "advertise" {
            break v["channels"]
                .as_array()
                .map(|a| a.iter().filter_map(|c| c["id"].as_u64()).collect())
                .unwrap_or_default();
        }
    };
    let subs: Vec<serde_json::Value> = channels
        .iter()
        .enumerate()
        .map(|(i, id)| serde_json::json!({"id": i + 1, "channelId": id}))
        .collect();
    let text = serde_json::json!({"op": "subscribe", "subscriptions": subs}).to_string();
    ws.send(Message::text(text))
        .map_err(|e| format!("subscribe: {e}"))?;
    Ok(ws)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 || args.len() > 3 {
        fail("usage: stalled_clients ADDR N [SECONDS]".into());
    }
    let addr: SocketAddr = args[0]
        .parse()
        .unwrap_or_else(|_| fail(format!("ADDR: expected host:port, got '{}'", args[0])));
    let n: usize = match args[1].parse() {
        Ok(n) if (1..=10_000).contains(&n) => n,
        _ => fail(format!("N: expected 1 to 10000, got '{}'", args[1])),
    };
    let secs: u64 = match args.get(2).map(|s| s.parse()) {
        None => 600,
        Some(Ok(s)) if (1..=86_400).contains(&s) => s,
        Some(_) => fail(format!("SECONDS: expected 1 to 86400, got '{}'", args[2])),
    };
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs(30);
    let mut clients: Vec<WebSocket<TcpStream>> = Vec::new();
    for _ in 0..n {
        match stalled(addr, deadline) {
            Ok(ws) => clients.push(ws),
            Err(e) => eprintln!("error: {e}"),
        }
    }
    println!(
        "subscribed {} of {n} in {:.2} s",
        clients.len(),
        t0.elapsed().as_secs_f64()
    );
    // Hold the sockets, never reading, until stdin closes or the time is up.
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    std::thread::spawn(move || {
        let mut sink = [0u8; 64];
        while matches!(std::io::stdin().read(&mut sink), Ok(k) if k > 0) {}
        let _ = tx.send(());
    });
    let _ = rx.recv_timeout(Duration::from_secs(secs));
    drop(clients);
}
