//! The live and replay servers seen by a real WebSocket client speaking the Foxglove protocol
//! (subprotocol `foxglove.sdk.v1`, messages parsed with the SDK's own protocol types).

use std::collections::{BTreeMap, HashMap};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use episode_log::replay::LoggedMessage;
use episode_log::{
    EpisodeSummary, Geom, GeomKind, LiveOptions, McapLogConfig, McapLogger, Pose, ReplayLog,
    ReplayOptions, ReplayServer, Scene, StepRecord, TOPIC_EPISODE, TOPIC_JOINTS, TOPIC_SCENE,
    TOPIC_TRANSFORMS,
};
use foxglove::websocket::PlaybackStatus;
use foxglove::ws_protocol::client::{
    PlaybackCommand, PlaybackControlRequest, Subscribe, Subscription,
};
use foxglove::ws_protocol::server::{PlaybackState, ServerMessage};
use foxglove::ws_protocol::{BinaryMessage, JsonMessage};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

const DT: u64 = 20_000_000;

/// A data message as received: topic, log time, payload.
type Data = (String, u64, Vec<u8>);

struct TempDir(PathBuf);
impl TempDir {
    fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("offbpg-ws-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn scene() -> Scene {
    Scene {
        joints: vec!["hinge".into()],
        parents: vec![0, 0],
        fixed: Vec::new(),
        meshes: Vec::new(),
        bodies: vec!["world".into(), "arm".into()],
        geoms: vec![Geom {
            name: "tip".into(),
            body: 1,
            kind: GeomKind::Sphere,
            size: [0.01, 0.0, 0.0],
            pos: [0.1, 0.0, 0.0],
            quat: [1.0, 0.0, 0.0, 0.0],
            rgba: [0.9, 0.2, 0.2, 1.0],
            group: 0,
            contype: 1,
            conaffinity: 1,
            mesh: None,
        }],
    }
}

fn poses(e: u64, t: usize) -> Vec<Pose> {
    let a = 0.05 * t as f64 + e as f64;
    vec![
        Pose {
            pos: [0.0; 3],
            quat: [1.0, 0.0, 0.0, 0.0],
        },
        Pose {
            pos: [0.0, 0.0, 0.01],
            quat: [(a / 2.0).cos(), 0.0, 0.0, (a / 2.0).sin()],
        },
    ]
}

/// Logs episodes `range` of `len` steps into `log`.
fn log_episodes(log: &mut McapLogger, range: std::ops::Range<u64>, len: usize) {
    let scene = scene();
    for e in range {
        log.begin_episode(e, &scene, Some(&poses(e, 0))).unwrap();
        for t in 0..len {
            let p = poses(e, t + 1);
            log.step(&StepRecord {
                t,
                observation: &[t as f64, 1.0],
                action: &[0.5],
                reward: -(t as f64),
                poses: &p,
                joint_positions: &[0.1 * t as f64],
                joint_velocities: &[0.2],
                joint_efforts: &[0.3],
            })
            .unwrap();
        }
        log.end_episode(&EpisodeSummary {
            episode: e,
            iteration: e / 2,
            ret: -(e as f64),
            length: len,
            terminated: false,
            truncated: true,
            diverged: false,
            active_pick: false,
        })
        .unwrap();
    }
}

fn write_log(path: &Path, episodes: u64, len: usize) {
    let mut cfg = McapLogConfig::new(DT);
    cfg.metadata = BTreeMap::from([("env".to_string(), "test".to_string())]);
    let mut log = McapLogger::create(path, cfg).unwrap();
    log_episodes(&mut log, 0..episodes, len);
    log.finish().unwrap();
}

/// A Foxglove protocol client over a blocking socket.
struct Client {
    ws: WebSocket<TcpStream>,
    /// topic -> channel id
    channels: HashMap<String, u64>,
    /// subscription id -> topic
    subs: HashMap<u32, String>,
    capabilities: Option<Vec<String>>,
    range: Option<(u64, u64)>,
    /// Playback states that arrived while connecting.
    early_states: Vec<PlaybackState>,
}

/// What the server sent, in the order received.
#[derive(Debug)]
enum Got {
    Data {
        topic: String,
        log_time: u64,
        data: Vec<u8>,
    },
    State(PlaybackState),
    Time,
    /// A status message's text.
    Status(String),
}

impl Client {
    fn connect(addr: SocketAddr) -> Self {
        let mut req = format!("ws://{addr}").into_client_request().unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        let stream = TcpStream::connect(addr).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let (ws, resp) = tungstenite::client(req, stream).unwrap();
        assert_eq!(
            resp.headers()["sec-websocket-protocol"].to_str().unwrap(),
            "foxglove.sdk.v1"
        );
        let mut c = Client {
            ws,
            channels: HashMap::new(),
            subs: HashMap::new(),
            capabilities: None,
            range: None,
            early_states: Vec::new(),
        };
        // serverInfo, then the advertisement of every channel.
        let deadline = Instant::now() + Duration::from_secs(10);
        while c.channels.len() < 2 || c.capabilities.is_none() {
            assert!(Instant::now() < deadline, "no serverInfo/advertise");
            if let Some(Got::State(s)) = c.next() {
                c.early_states.push(s);
            }
        }
        c
    }

    /// Everything but time updates, in the order received, until `n` data messages came after
    /// the confirmation of request `id` (or 20 s passed).
    fn until_confirmed_and(&mut self, id: &str, n: usize) -> (Vec<Data>, Vec<Data>) {
        let deadline = Instant::now() + Duration::from_secs(20);
        let (mut before, mut after, mut confirmed) = (Vec::new(), Vec::new(), false);
        while after.len() < n && Instant::now() < deadline {
            match self.next() {
                Some(Got::Data {
                    topic,
                    log_time,
                    data,
                }) => {
                    let d = (topic, log_time, data);
                    if confirmed {
                        after.push(d)
                    } else {
                        before.push(d)
                    }
                }
                Some(Got::State(s)) if s.request_id.as_deref() == Some(id) && s.did_seek => {
                    assert!(!confirmed, "seek {id} confirmed twice");
                    confirmed = true;
                }
                _ => {}
            }
        }
        assert!(confirmed, "seek {id} never confirmed");
        (before, after)
    }

    /// Reads one frame (None on timeout) and records what it says.
    fn next(&mut self) -> Option<Got> {
        let msg = match self.ws.read() {
            Ok(m) if std::env::var("WS_DEBUG").is_ok() => {
                eprintln!(
                    "frame: {:?}",
                    &m.to_string().chars().take(300).collect::<String>()
                );
                m
            }
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return None
            }
            Err(e) => panic!("websocket: {e}"),
        };
        match msg {
            Message::Text(t) => match ServerMessage::parse_json(t.as_str()).unwrap() {
                ServerMessage::ServerInfo(info) => {
                    let v = serde_json::to_value(&info).unwrap();
                    self.capabilities = Some(
                        v["capabilities"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|c| c.as_str().unwrap().to_string())
                            .collect(),
                    );
                    if let (Some(s), Some(e)) = (v.get("dataStartTime"), v.get("dataEndTime")) {
                        let ns = |x: &serde_json::Value| {
                            x["sec"].as_u64().unwrap() * 1_000_000_000 + x["nsec"].as_u64().unwrap()
                        };
                        self.range = Some((ns(s), ns(e)));
                    }
                    None
                }
                ServerMessage::Advertise(a) => {
                    for ch in a.channels {
                        self.channels.insert(ch.topic.to_string(), ch.id);
                    }
                    None
                }
                ServerMessage::Status(s) => Some(Got::Status(s.message)),
                _ => None,
            },
            Message::Binary(b) => match ServerMessage::parse_binary(&b).unwrap() {
                ServerMessage::MessageData(m) => Some(Got::Data {
                    topic: self.subs[&m.subscription_id].clone(),
                    log_time: m.log_time,
                    data: m.data.to_vec(),
                }),
                ServerMessage::PlaybackState(s) => Some(Got::State(s)),
                ServerMessage::Time(_) => Some(Got::Time),
                _ => None,
            },
            _ => None,
        }
    }

    fn subscribe(&mut self, topics: &[&str]) {
        let subs: Vec<Subscription> = topics
            .iter()
            .enumerate()
            .map(|(i, t)| {
                self.subs.insert(i as u32 + 1, t.to_string());
                Subscription {
                    id: i as u32 + 1,
                    channel_id: self.channels[*t],
                }
            })
            .collect();
        let text = Subscribe::new(subs).to_string();
        self.ws.send(Message::text(text)).unwrap();
    }

    fn unsubscribe_all(&mut self) {
        let ids: Vec<u32> = self.subs.drain().map(|(id, _)| id).collect();
        let text = serde_json::json!({"op": "unsubscribe", "subscriptionIds": ids}).to_string();
        self.ws.send(Message::text(text)).unwrap();
    }

    fn control(&mut self, command: PlaybackCommand, speed: f32, seek: Option<u64>) {
        let req = PlaybackControlRequest {
            playback_command: command,
            playback_speed: speed,
            seek_time: seek,
            request_id: format!("req-{seek:?}"),
        };
        self.ws.send(Message::binary(req.to_bytes())).unwrap();
    }

    /// Collects data messages until none came for a second.
    fn until_quiet(&mut self) -> Vec<Data> {
        let mut out = Vec::new();
        let mut last = Instant::now();
        while last.elapsed() < Duration::from_secs(1) {
            if let Some(Got::Data {
                topic,
                log_time,
                data,
            }) = self.next()
            {
                out.push((topic, log_time, data));
                last = Instant::now();
            }
        }
        out
    }

    /// Collects data messages until `n` arrived (or 20 s passed); returns them and the
    /// playback states seen.
    fn collect(&mut self, n: usize) -> (Vec<Data>, Vec<PlaybackState>) {
        self.collect_for(n, Duration::from_secs(20))
    }

    fn collect_for(&mut self, n: usize, wait: Duration) -> (Vec<Data>, Vec<PlaybackState>) {
        let deadline = Instant::now() + wait;
        let (mut data, mut states) = (Vec::new(), Vec::new());
        while data.len() < n && Instant::now() < deadline {
            match self.next() {
                Some(Got::Data {
                    topic,
                    log_time,
                    data: d,
                }) => data.push((topic, log_time, d)),
                Some(Got::State(s)) => states.push(s),
                _ => {}
            }
        }
        (data, states)
    }
}

fn expected(log: &ReplayLog, from: u64, topics: &[&str]) -> Vec<Data> {
    let names: HashMap<u16, String> = {
        // The file's channel ids, via its messages' topics.
        let f = mcap::read::Summary::read(&std::fs::read(log.path()).unwrap())
            .unwrap()
            .unwrap();
        f.channels
            .iter()
            .map(|(id, c)| (*id, c.topic.clone()))
            .collect()
    };
    log.messages_from(from)
        .unwrap()
        .into_iter()
        .filter(|m: &LoggedMessage| topics.contains(&names[&m.channel].as_str()))
        .map(|m| (names[&m.channel].clone(), m.log_time, m.data))
        .collect()
}

#[test]
fn replay_serves_the_log_in_order_and_seeks() {
    let dir = TempDir::new("replay");
    let path = dir.0.join("episodes.mcap");
    write_log(&path, 6, 10);
    let log = ReplayLog::open_dir(&dir.0).unwrap();
    let (start, end) = log.time_range();
    assert!(end > start);
    let topics = [TOPIC_EPISODE, TOPIC_TRANSFORMS];
    // Seek to the middle of episode 3: its reset and first steps are skipped.
    let episode_len = 10 * DT + 200_000_000;
    let seek = start + 3 * episode_len + 4 * DT + 1;
    let mut after_seek = backfill(&log, seek, &topics);
    // The backfill: the latest summary (episode 2's), then episode 3's transforms from its
    // reset (its scene's time) to the seek.
    let names: Vec<&str> = after_seek.iter().map(|(t, _, _)| t.as_str()).collect();
    assert_eq!(names[0], TOPIC_EPISODE, "{names:?}");
    assert_eq!(
        after_seek[1].1,
        start + 3 * episode_len,
        "episode 3's reset"
    );
    assert!(
        names[1..].iter().all(|t| *t == TOPIC_TRANSFORMS),
        "{names:?}"
    );
    assert!(after_seek.iter().all(|(_, t, _)| *t <= seek));
    after_seek.extend(expected(&log, seek, &topics));
    let from_start = expected(&log, start, &topics);
    assert!(after_seek.len() > 10 && after_seek.len() < from_start.len());

    let server = ReplayServer::start(
        log,
        "127.0.0.1:0".parse().unwrap(),
        ReplayOptions {
            speed: 1.0,
            paused: true,
        },
    )
    .unwrap();
    let mut c = Client::connect(server.addr());
    let caps = c.capabilities.clone().unwrap();
    assert!(caps.iter().any(|x| x == "playbackControl"), "{caps:?}");
    assert!(caps.iter().any(|x| x == "time"), "{caps:?}");
    assert_eq!(c.range, Some((start, end)));
    c.subscribe(&topics);
    // Paused: nothing arrives.
    let (idle, _) = c.collect(1);
    assert!(idle.is_empty(), "paused replay sent {idle:?}");

    // Seek and play fast: the backfill, then exactly the file's messages from the seek time on,
    // bytes and stamps.
    c.control(PlaybackCommand::Play, 200.0, Some(seek));
    let (got, states) = c.collect(after_seek.len());
    assert_eq!(got, after_seek);
    let first = &states[0];
    assert_eq!(first.status, PlaybackStatus::Playing);
    assert!(first.did_seek);
    assert_eq!(first.current_time, seek);
    assert_eq!(first.playback_speed, 200.0);
    assert_eq!(
        first.request_id.as_deref(),
        Some(format!("req-{:?}", Some(seek)).as_str())
    );
    // The end is announced.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut ended = states.iter().any(|s| s.status == PlaybackStatus::Ended);
    while !ended && Instant::now() < deadline {
        if let Some(Got::State(s)) = c.next() {
            ended = s.status == PlaybackStatus::Ended;
        }
    }
    assert!(ended, "no Ended playback state");

    // Seek back to the start: the whole log again (what is stamped at the start comes as the
    // backfill, the rest as played).
    c.control(PlaybackCommand::Play, 500.0, Some(start));
    let (again, _) = c.collect(from_start.len());
    assert_eq!(again, from_start);
    server.stop().unwrap();
}

/// What a seek to `t` sends on `topics` before playing on.
fn backfill(log: &ReplayLog, t: u64, topics: &[&str]) -> Vec<Data> {
    let f = mcap::read::Summary::read(&std::fs::read(log.path()).unwrap())
        .unwrap()
        .unwrap();
    let names: HashMap<u16, String> = f
        .channels
        .iter()
        .map(|(id, c)| (*id, c.topic.clone()))
        .collect();
    log.backfill(t)
        .unwrap()
        .into_iter()
        .filter(|m| topics.contains(&names[&m.channel].as_str()))
        .map(|m| (names[&m.channel].clone(), m.log_time, m.data))
        .collect()
}

#[test]
fn replay_confirms_every_seek_before_what_follows_it_and_backfills_the_scene() {
    let dir = TempDir::new("seeks");
    write_log(&dir.0.join("episodes.mcap"), 6, 10);
    let log = ReplayLog::open_dir(&dir.0).unwrap();
    let (start, end) = log.time_range();
    let topics = [TOPIC_SCENE, TOPIC_TRANSFORMS, TOPIC_JOINTS, TOPIC_EPISODE];
    // Twelve seeks during play, each back to an earlier point than the last one played.
    let targets: Vec<u64> = (0..12u64)
        .map(|i| start + (end - start) * (11 - i) / 13 + i * 7)
        .collect();
    let wanted: Vec<Vec<Data>> = targets
        .iter()
        .map(|&t| {
            let mut w = backfill(&log, t, &topics);
            w.extend(expected(&log, t + 1, &topics).into_iter().take(3));
            w
        })
        .collect();
    let server = ReplayServer::start(
        log,
        "127.0.0.1:0".parse().unwrap(),
        ReplayOptions::default(),
    )
    .unwrap();
    let mut c = Client::connect(server.addr());
    c.subscribe(&topics);
    let (first, _) = c.collect(5);
    let mut last_time = first.last().unwrap().1;
    for (t, want) in targets.iter().zip(&wanted) {
        let id = format!("req-{:?}", Some(*t));
        c.control(PlaybackCommand::Play, 1.0, Some(*t));
        // Messages played before the seek that were still queued for the socket may come
        // just after the confirmation (the SDK's sender picks between its control and data
        // queues): they continue the old sequence (later than anything the seek sends, every
        // seek here going back). Nothing of the seek comes before its confirmation.
        let (before, mut after) = c.until_confirmed_and(&id, want.len());
        for (_, time, _) in &before {
            assert!(
                *time >= last_time,
                "a message of the seek to {t} came before its reply"
            );
            last_time = *time;
        }
        let stale = after
            .iter()
            .take_while(|d| d.1 >= last_time && d.1 > *t)
            .count();
        after.drain(..stale);
        while after.len() < want.len() {
            let (more, _) = c.collect(want.len() - after.len());
            assert!(!more.is_empty(), "seek to {t}: the rest never came");
            after.extend(more);
        }
        after.truncate(want.len());
        assert_eq!(&after, want, "seek to {t}");
        let scene = after.iter().position(|d| d.0 == TOPIC_SCENE);
        let tf = after.iter().position(|d| d.0 == TOPIC_TRANSFORMS);
        assert!(
            scene.is_some() && scene < tf,
            "scene first, then poses: seek to {t}"
        );
        last_time = after.last().unwrap().1;
    }
    server.stop().unwrap();
}

#[test]
fn replay_sends_the_playback_state_to_a_client_that_connects() {
    let dir = TempDir::new("state");
    write_log(&dir.0.join("episodes.mcap"), 2, 10);
    for paused in [true, false] {
        let log = ReplayLog::open_dir(&dir.0).unwrap();
        let server = ReplayServer::start(
            log,
            "127.0.0.1:0".parse().unwrap(),
            ReplayOptions { speed: 2.0, paused },
        )
        .unwrap();
        let c = Client::connect(server.addr());
        let s = c.early_states.first().expect("a playback state on connect");
        let want = if paused {
            PlaybackStatus::Paused
        } else {
            PlaybackStatus::Playing
        };
        assert_eq!((s.status, s.playback_speed, s.did_seek), (want, 2.0, false));
        server.stop().unwrap();
    }
}

#[test]
fn replay_pauses_and_resumes_where_it_was() {
    let dir = TempDir::new("pause");
    write_log(&dir.0.join("episodes.mcap"), 4, 10);
    let log = ReplayLog::open_dir(&dir.0).unwrap();
    let (start, _) = log.time_range();
    let all = expected(&log, start, &[TOPIC_EPISODE]);
    assert_eq!(all.len(), 4);
    let server = ReplayServer::start(
        log,
        "127.0.0.1:0".parse().unwrap(),
        ReplayOptions {
            speed: 1.0,
            paused: true,
        },
    )
    .unwrap();
    let mut c = Client::connect(server.addr());
    c.subscribe(&[TOPIC_EPISODE]);
    // At 1x the first episode summary is 0.2 s of sim time in; then pause after it.
    c.control(PlaybackCommand::Play, 1.0, None);
    let (first, _) = c.collect(1);
    assert_eq!(first, all[..1]);
    c.control(PlaybackCommand::Pause, 1.0, None);
    let (paused, states) = c.collect(1);
    // A message already due when pause arrived may still come; nothing beyond it.
    assert!(paused.len() <= 1, "{paused:?}");
    assert!(states.iter().any(|s| s.status == PlaybackStatus::Paused));
    let resumed_from = 1 + paused.len();
    c.control(PlaybackCommand::Play, 100.0, None);
    let (rest, _) = c.collect(all.len() - resumed_from);
    assert_eq!(rest, all[resumed_from..]);
    server.stop().unwrap();
}

#[test]
fn replay_errors_name_the_folder_and_file() {
    let dir = TempDir::new("errors");
    let missing = dir.0.join("nope");
    let e = ReplayLog::open_dir(&missing).err().unwrap().to_string();
    assert!(e.contains("nope") && e.contains("no such folder"), "{e}");
    let e = ReplayLog::open_dir(&dir.0).err().unwrap().to_string();
    assert!(e.contains("no episodes.mcap"), "{e}");
    std::fs::write(dir.0.join("episodes.mcap.partial"), b"x").unwrap();
    let e = ReplayLog::open_dir(&dir.0).err().unwrap().to_string();
    assert!(e.contains("--resume"), "{e}");
    std::fs::write(dir.0.join("episodes.mcap"), b"not an mcap file").unwrap();
    let e = ReplayLog::open_dir(&dir.0).err().unwrap().to_string();
    assert!(
        e.contains("episodes.mcap") && e.contains("not a readable MCAP"),
        "{e}"
    );
    // A port in use.
    write_log(&dir.0.join("episodes.mcap"), 1, 2);
    let held = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = held.local_addr().unwrap();
    let log = ReplayLog::open_dir(&dir.0).unwrap();
    let e = ReplayServer::start(log, addr, ReplayOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains(&addr.to_string()) && e.contains("in use"), "{e}");
}

#[test]
fn live_serves_what_is_logged_while_it_is_written() {
    let dir = TempDir::new("live");
    let mut cfg = McapLogConfig::new(DT);
    cfg.metadata = BTreeMap::from([("env".to_string(), "test".to_string())]);
    cfg.step_every = 1;
    let path = dir.0.join("episodes.mcap");
    let mut log = McapLogger::create(&path, cfg).unwrap();
    let server = log
        .serve_live(LiveOptions::new("127.0.0.1:0".parse().unwrap()))
        .unwrap();
    let mut c = Client::connect(server.addr());
    c.subscribe(&[TOPIC_EPISODE, TOPIC_TRANSFORMS]);
    // The subscription reaches the server asynchronously: log until the first message arrives.
    let mut e = 0;
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut got = Vec::new();
    while got.is_empty() {
        assert!(Instant::now() < deadline, "nothing served live");
        log_episodes(&mut log, e..e + 1, 5);
        e += 1;
        let (g, _) = c.collect_for(1, Duration::from_millis(300));
        got = g;
    }
    // From the first message on, everything logged on those topics arrives, in order.
    log_episodes(&mut log, e..e + 3, 5);
    got.extend(c.until_quiet());
    let stats = server.stop();
    log.finish().unwrap();
    assert_eq!(stats.dropped, 0);
    let file = ReplayLog::open(&path).unwrap();
    let in_file = expected(&file, 0, &[TOPIC_EPISODE, TOPIC_TRANSFORMS]);
    // At least the last three episodes: 1 reset + 5 steps of transforms and 1 summary each.
    assert!(got.len() >= 3 * 7, "{} messages", got.len());
    assert_eq!(got[..], in_file[in_file.len() - got.len()..]);
    assert_eq!(stats.relayed, got.len() as u64);
}

#[test]
fn live_with_a_client_that_never_reads_does_not_block_and_counts() {
    let dir = TempDir::new("stalled");
    let path = dir.0.join("episodes.mcap");
    let mut log = McapLogger::create(&path, McapLogConfig::new(DT)).unwrap();
    let server = log
        .serve_live(LiveOptions::new("127.0.0.1:0".parse().unwrap()))
        .unwrap();
    let mut c = Client::connect(server.addr());
    c.subscribe(&[TOPIC_TRANSFORMS]);
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut e = 0;
    while server.stats().relayed == 0 {
        assert!(Instant::now() < deadline, "subscription never arrived");
        log_episodes(&mut log, e..e + 1, 1);
        e += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    let before = server.stats();
    // The client stops reading: 2000 episodes of 50 steps, poses at reset and every 2nd step,
    // = 52 000 transforms, more than the relay queue, the server's queue and the socket's
    // buffers together hold.
    log_episodes(&mut log, e..e + 2000, 50);
    // Stopping does not hang on the stalled socket either.
    let after = server.stop();
    log.finish().unwrap();
    let offered = (after.relayed + after.dropped) - (before.relayed + before.dropped);
    assert_eq!(
        offered,
        2000 * (1 + 50 / episode_log::DEFAULT_STEP_EVERY),
        "every transform message is relayed or counted as dropped"
    );
    drop(c);
}

#[test]
fn live_sends_the_scene_written_once_to_a_client_that_subscribes_later() {
    let dir = TempDir::new("live-scene");
    let path = dir.0.join("episodes.mcap");
    let mut log = McapLogger::create(&path, McapLogConfig::new(DT)).unwrap();
    let server = log
        .serve_live(LiveOptions::new("127.0.0.1:0".parse().unwrap()))
        .unwrap();
    // The scene goes out with episode 0, before any client is there.
    log_episodes(&mut log, 0..3, 2);
    let mut c = Client::connect(server.addr());
    c.subscribe(&[TOPIC_SCENE]);
    let (got, _) = c.collect(1);
    let stats = server.stop();
    log.finish().unwrap();
    let file = ReplayLog::open(&path).unwrap();
    let in_file = expected(&file, 0, &[TOPIC_SCENE]);
    assert_eq!(in_file.len(), 1, "the scene once per log");
    assert_eq!(got, in_file, "the scene, as logged");
    assert_eq!(stats.relayed, 1);
}

/// A client that subscribes to every topic of `addr` and never reads again.
fn stalled_client(addr: SocketAddr) -> Client {
    let mut c = Client::connect(addr);
    let topics: Vec<String> = c.channels.keys().cloned().collect();
    let topics: Vec<&str> = topics.iter().map(String::as_str).collect();
    c.subscribe(&topics);
    c
}

#[test]
fn live_serves_at_most_max_clients_and_stalled_ones_leave_the_log_unchanged() {
    let dir = TempDir::new("capped");
    let plain = dir.0.join("plain.mcap");
    let served = dir.0.join("served.mcap");
    let mut log = McapLogger::create(&plain, McapLogConfig::new(DT)).unwrap();
    log_episodes(&mut log, 0..300, 50);
    log.finish().unwrap();

    let mut log = McapLogger::create(&served, McapLogConfig::new(DT)).unwrap();
    let opts = LiveOptions {
        addr: "127.0.0.1:0".parse().unwrap(),
        max_clients: 2,
    };
    let server = log.serve_live(opts).unwrap();
    // Two stalled clients take the two places: the server relays to them once their
    // subscriptions arrive (logging one episode at a time until it does).
    let stalled: Vec<Client> = (0..2).map(|_| stalled_client(server.addr())).collect();
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut e = 0;
    while server.stats().relayed == 0 {
        assert!(Instant::now() < deadline, "the subscriptions never arrived");
        log_episodes(&mut log, e..e + 1, 50);
        e += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    // Twenty more stalled clients, and one that reads: all beyond the cap.
    let extra: Vec<Client> = (0..20).map(|_| stalled_client(server.addr())).collect();
    let mut reader = Client::connect(server.addr());
    reader.subscribe(&[TOPIC_EPISODE, TOPIC_TRANSFORMS]);
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut warning = None;
    while warning.is_none() && Instant::now() < deadline {
        match reader.next() {
            Some(Got::Status(s)) => warning = Some(s),
            Some(Got::Data { topic, .. }) => panic!("a client beyond the cap got {topic}"),
            _ => {}
        }
    }
    let warning = warning.expect("no status to the refused client");
    assert!(warning.contains("at most 2 live clients"), "{warning}");
    while server.stats().refused < 21 {
        assert!(Instant::now() < deadline, "refused {:?}", server.stats());
        std::thread::sleep(Duration::from_millis(20));
    }
    // Most of the log, with 22 stalled clients connected.
    log_episodes(&mut log, e..200, 50);
    let (got, _) = reader.collect_for(1, Duration::from_millis(500));
    assert!(
        got.is_empty(),
        "the refused client got {} messages",
        got.len()
    );
    // The two served clients leave: a new client takes a place (the refused one stays
    // refused until it has no subscription left).
    drop(stalled);
    let mut late = Client::connect(server.addr());
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut e = 200;
    loop {
        late.subscribe(&[TOPIC_EPISODE]);
        log_episodes(&mut log, e..e + 1, 50);
        e += 1;
        let (got, _) = late.collect_for(1, Duration::from_millis(200));
        if !got.is_empty() {
            break;
        }
        assert!(e < 300 && Instant::now() < deadline, "no place freed");
        // Refused meanwhile (the served ones had not left yet): unsubscribe and try again.
        late.unsubscribe_all();
    }
    log_episodes(&mut log, e..300, 50);
    let stats = server.stop();
    log.finish().unwrap();
    assert!(stats.refused >= 21, "{stats:?}");
    assert!(stats.relayed > 0, "{stats:?}");
    assert_eq!(
        std::fs::read(&served).unwrap(),
        std::fs::read(&plain).unwrap(),
        "the log is the same with stalled clients"
    );
    drop(extra);
}
