//! Serving a finished log over the Foxglove WebSocket protocol, with playback control.
//!
//! [`ReplayLog::open`] reads an MCAP file's summary (channels, schemas, chunk indexes) and keeps
//! the compressed file in memory; chunks are decompressed one at a time as playback reaches
//! them. [`ReplayServer::start`] serves every channel of the file through the `foxglove` SDK's
//! server, with the `PlaybackControl` and `Time` capabilities and the file's time range:
//!
//! - messages go out in log-time order, stamped with their log time (the run's simulated
//!   time), paced so that simulated time advances at `speed` × wall-clock time;
//! - a client's playback request sets play or pause, the speed, and seeks. The reply that
//!   confirms a seek to `t` (a playback state with `did_seek`) goes out before any message
//!   that follows it (nothing is sent for [`SEEK_GRACE`] after it: the SDK's sender may take a
//!   data message before a control message queued earlier); then the server *backfills*, as Foxglove's own file player does: it sends
//!   the latest message at or before `t` of every topic (the scene, which a log writes once,
//!   included), and for `/sim/transforms` every message since the start of the latest logged
//!   episode at or before `t` (transforms are sent only for the frames that moved), so that a
//!   client has the scene and every body's pose at `t` before playback goes on with the first
//!   message logged after `t`;
//! - a client that connects receives the playback state (playing or paused) at once;
//! - the server broadcasts its current time while playing and a playback state (`Ended`) when
//!   the log is exhausted; `Play` after the end starts again from the beginning;
//! - playback waits while no client is subscribed to any topic, so a client that connects late
//!   starts where the server left off (at the start, unless a client moved it).
//!
//! Chunks are taken in the order of their first message time and their messages sorted by log
//! time (a stable sort: messages logged at the same time keep their order in the file), which
//! is the log's own order for the files `McapLogger` writes.

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use foxglove::websocket::{
    Capability, PlaybackCommand, PlaybackControlRequest, PlaybackState, PlaybackStatus,
    ServerListener,
};
use foxglove::{
    ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle,
};
use mcap::read::Summary;
use mcap::records::ChunkIndex;

use crate::error::LogError;

/// Name of a run folder's log.
pub const EPISODES_FILE: &str = "episodes.mcap";

/// How often the server's time is broadcast while playing.
const TIME_EVERY: Duration = Duration::from_millis(50);
/// Longest wait before the player looks at its controls again.
const POLL: Duration = Duration::from_millis(100);
/// How long the player sends nothing after a seek's confirmation. The SDK's sender takes a
/// client's control messages (playback states) and data messages from two queues and, when
/// both hold one, picks either; with the data queue left empty meanwhile, the confirmation
/// goes out first to any client that keeps up.
pub const SEEK_GRACE: Duration = Duration::from_millis(100);

/// One message of the log.
#[derive(Clone, Debug, PartialEq)]
pub struct LoggedMessage {
    /// Log time (ns).
    pub log_time: u64,
    /// Channel id in the file.
    pub channel: u16,
    /// Encoded payload.
    pub data: Vec<u8>,
}

/// A finished MCAP log opened for replay.
pub struct ReplayLog {
    path: PathBuf,
    bytes: Vec<u8>,
    summary: Summary,
    /// Chunk indexes in the order of their first message.
    chunks: Vec<ChunkIndex>,
    start_ns: u64,
    end_ns: u64,
    messages: u64,
}

fn bad(path: &Path, reason: impl Into<String>) -> LogError {
    LogError::Replay {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

impl ReplayLog {
    /// Opens the log of a run folder (`DIR/episodes.mcap`).
    pub fn open_dir(dir: &Path) -> Result<Self, LogError> {
        if !dir.exists() {
            return Err(bad(dir, "no such folder"));
        }
        if !dir.is_dir() {
            return Err(bad(
                dir,
                "not a folder (give the run's folder, e.g. logs/reacher-bpg-0)",
            ));
        }
        let path = dir.join(EPISODES_FILE);
        if !path.is_file() {
            let partial = crate::sink::partial_path(&path).filter(|p| p.is_file());
            let reason = match partial {
                Some(_) => format!(
                    "no {EPISODES_FILE} in it, only an unfinished {EPISODES_FILE}.partial \
                     (`offbpg train --resume DIR` closes it)"
                ),
                None => format!("no {EPISODES_FILE} in it (was the run trained with logging?)"),
            };
            return Err(bad(dir, reason));
        }
        Self::open(&path)
    }

    /// Opens an MCAP file written with a summary and chunk indexes.
    pub fn open(path: &Path) -> Result<Self, LogError> {
        let bytes = std::fs::read(path).map_err(|source| LogError::Io {
            action: "read",
            path: path.to_path_buf(),
            source,
        })?;
        let summary = Summary::read(&bytes)
            .map_err(|e| bad(path, format!("not a readable MCAP file ({e})")))?
            .ok_or_else(|| bad(path, "the MCAP file has no summary section"))?;
        let mut chunks = summary.chunk_indexes.clone();
        if chunks.is_empty() && summary.stats.as_ref().is_some_and(|s| s.message_count > 0) {
            return Err(bad(path, "the MCAP file has messages but no chunk index"));
        }
        chunks.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
        let start_ns = chunks
            .iter()
            .map(|c| c.message_start_time)
            .min()
            .unwrap_or(0);
        let end_ns = chunks.iter().map(|c| c.message_end_time).max().unwrap_or(0);
        let messages = summary.stats.as_ref().map_or(0, |s| s.message_count);
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
            summary,
            chunks,
            start_ns,
            end_ns,
            messages,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Log time of the first and the last message (0, 0 for an empty log).
    pub fn time_range(&self) -> (u64, u64) {
        (self.start_ns, self.end_ns)
    }

    /// Messages in the file (from its statistics record).
    pub fn message_count(&self) -> u64 {
        self.messages
    }

    /// The topic of a channel id (as in [`LoggedMessage::channel`]).
    pub fn topic(&self, channel: u16) -> Option<&str> {
        self.summary
            .channels
            .get(&channel)
            .map(|c| c.topic.as_str())
    }

    /// Topics of the file, sorted.
    pub fn topics(&self) -> Vec<String> {
        let mut t: Vec<String> = self
            .summary
            .channels
            .values()
            .map(|c| c.topic.clone())
            .collect();
        t.sort();
        t
    }

    /// The messages of chunk `i` (in [`Self::chunks`] order), sorted by log time.
    fn chunk(&self, i: usize) -> Result<Vec<LoggedMessage>, LogError> {
        let c = &self.chunks[i];
        let at = c.chunk_start_offset;
        let err = |e: String| bad(&self.path, format!("chunk {i} (at byte {at}): {e}"));
        // The chunk record where the index says, every offset checked against the file.
        let record = at
            .checked_add(c.chunk_length)
            .filter(|&end| end <= self.bytes.len() as u64 && c.chunk_length >= 9)
            .map(|end| &self.bytes[at as usize..end as usize])
            .ok_or_else(|| {
                err(format!(
                    "its index entry points past the file's {} bytes",
                    self.bytes.len()
                ))
            })?;
        let (header, data) = match mcap::parse_record(record[0], &record[9..]) {
            Ok(mcap::records::Record::Chunk { header, data }) => (header, data),
            Ok(_) => return Err(err("its index entry does not point at a chunk".into())),
            Err(e) => return Err(err(format!("it is malformed ({e})"))),
        };
        let mut out = Vec::new();
        for rec in crate::recover::chunk_records(&header, &data).map_err(err)? {
            if let mcap::records::Record::Message { header, data } = rec {
                if !self.summary.channels.contains_key(&header.channel_id) {
                    return Err(err(format!(
                        "a message is on channel {}, which the summary does not list",
                        header.channel_id
                    )));
                }
                out.push(LoggedMessage {
                    log_time: header.log_time,
                    channel: header.channel_id,
                    data: data.into_owned(),
                });
            }
        }
        out.sort_by_key(|m| m.log_time);
        Ok(out)
    }

    /// What a seek to `t` sends before playback goes on: the latest message at or before `t`
    /// of every channel, and instead of the latest `/sim/transforms` every one since the start
    /// of the latest logged episode at or before `t` (the first transforms after an episode
    /// summary or a scene: an episode's first transforms place every body), in log-time order.
    /// Chunks whose message index lists none of the channels still looked for are not read.
    pub fn backfill(&self, t: u64) -> Result<Vec<LoggedMessage>, LogError> {
        let id_of = |topic: &str| {
            self.summary
                .channels
                .iter()
                .find(|(_, c)| c.topic == topic)
                .map(|(id, _)| *id)
        };
        let (scene, transforms, episode) = (
            id_of(crate::TOPIC_SCENE),
            id_of(crate::TOPIC_TRANSFORMS),
            id_of(crate::TOPIC_EPISODE),
        );
        let others = self.summary.channels.len() - usize::from(transforms.is_some());
        // Each with its place in the file (chunk, index), to keep file order at equal times.
        let mut latest: HashMap<u16, (usize, usize, LoggedMessage)> = HashMap::new();
        let mut poses: Vec<(usize, usize, LoggedMessage)> = Vec::new();
        // Whether the start of the episode's transforms is found.
        let mut poses_done = transforms.is_none();
        let wanted = |latest: &HashMap<u16, _>, poses_done: bool, ch: u16| {
            !latest.contains_key(&ch)
                || (!poses_done && [transforms, scene, episode].contains(&Some(ch)))
        };
        // Back from the last chunk that starts at or before `t` until every channel has its
        // latest message and the episode's first transforms are found.
        let last = self.chunks.partition_point(|c| c.message_start_time <= t);
        for i in (0..last).rev() {
            let index = &self.chunks[i].message_index_offsets;
            if !index.is_empty() && !index.keys().any(|&ch| wanted(&latest, poses_done, ch)) {
                continue;
            }
            let msgs = self.chunk(i)?;
            for (j, m) in msgs.into_iter().enumerate().rev() {
                if m.log_time > t {
                    continue;
                }
                if Some(m.channel) == transforms {
                    if !poses_done {
                        poses.push((i, j, m));
                    }
                    continue;
                }
                if !poses_done
                    && (Some(m.channel) == scene
                        || (Some(m.channel) == episode && !poses.is_empty()))
                {
                    poses_done = true;
                }
                latest.entry(m.channel).or_insert((i, j, m));
            }
            if poses_done && latest.len() == others {
                break;
            }
        }
        let mut out: Vec<(usize, usize, LoggedMessage)> =
            latest.into_values().chain(poses).collect();
        // In log-time order, and in file order at equal times (chunks are in time order and
        // each chunk's messages sorted stably).
        out.sort_by_key(|(i, j, m)| (m.log_time, *i, *j));
        Ok(out.into_iter().map(|(_, _, m)| m).collect())
    }

    /// Every message logged at `from` or later, in replay order (for tests and tools).
    pub fn messages_from(&self, from: u64) -> Result<Vec<LoggedMessage>, LogError> {
        let mut cursor = Cursor::default();
        cursor.seek(self, from, false)?;
        let mut out = Vec::new();
        while let Some(m) = cursor.pop(self)? {
            out.push(m);
        }
        Ok(out)
    }
}

/// Where playback is in the file.
#[derive(Default)]
struct Cursor {
    next_chunk: usize,
    buffer: VecDeque<LoggedMessage>,
}

impl Cursor {
    /// Moves to the first message logged at `t` or later (`after`: later than `t`).
    fn seek(&mut self, log: &ReplayLog, t: u64, after: bool) -> Result<(), LogError> {
        self.buffer.clear();
        let keep = |m: &LoggedMessage| m.log_time > t || (!after && m.log_time == t);
        self.next_chunk = log
            .chunks
            .iter()
            .position(|c| c.message_end_time >= t)
            .unwrap_or(log.chunks.len());
        while self.buffer.is_empty() && self.next_chunk < log.chunks.len() {
            let msgs = log.chunk(self.next_chunk)?;
            self.next_chunk += 1;
            self.buffer.extend(msgs.into_iter().filter(keep));
        }
        Ok(())
    }

    fn peek(&mut self, log: &ReplayLog) -> Result<Option<u64>, LogError> {
        while self.buffer.is_empty() && self.next_chunk < log.chunks.len() {
            self.buffer.extend(log.chunk(self.next_chunk)?);
            self.next_chunk += 1;
        }
        Ok(self.buffer.front().map(|m| m.log_time))
    }

    fn pop(&mut self, log: &ReplayLog) -> Result<Option<LoggedMessage>, LogError> {
        self.peek(log)?;
        Ok(self.buffer.pop_front())
    }
}

/// How a replay starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayOptions {
    /// Simulated seconds per wall-clock second (a client can change it).
    pub speed: f32,
    /// Start paused (a client presses play) instead of playing.
    pub paused: bool,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            speed: 1.0,
            paused: false,
        }
    }
}

/// The playback controls, shared by the player thread and the server's listener.
struct Control {
    status: PlaybackStatus,
    speed: f32,
    /// Current playback time (ns).
    current: u64,
    /// A seek not yet carried out by the player, and whether it backfills (a client's seek)
    /// or starts at the first message at that time (the start, and play after the end).
    seek: Option<(u64, bool)>,
    /// Wall-clock instant and playback time at which pacing was last anchored.
    anchor: (Instant, u64),
    stop: bool,
}

struct Shared {
    ctl: Mutex<Control>,
    wake: Condvar,
    range: (u64, u64),
    /// The server, once started (the listener sends playback states through it).
    server: std::sync::OnceLock<Arc<WebSocketServerHandle>>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Control> {
        self.ctl.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn state(c: &Control, did_seek: bool) -> PlaybackState {
        PlaybackState {
            status: c.status,
            current_time: c.current,
            playback_speed: c.speed,
            did_seek,
            request_id: None,
        }
    }
}

struct Listener(Arc<Shared>);

impl ServerListener for Listener {
    /// A client that connects learns at once whether playback runs or is paused.
    fn on_client_connect(&self) {
        let shared = &self.0;
        let c = shared.lock();
        if let Some(server) = shared.server.get() {
            server.broadcast_playback_state(Shared::state(&c, false));
        }
    }

    fn on_playback_control_request(&self, req: PlaybackControlRequest) -> Option<PlaybackState> {
        let shared = &self.0;
        let mut c = shared.lock();
        if req.playback_speed.is_finite() && req.playback_speed > 0.0 {
            c.speed = req.playback_speed;
        }
        let (start, end) = shared.range;
        let mut did_seek = false;
        if let Some(t) = req.seek_time {
            let t = t.clamp(start, end);
            c.seek = Some((t, true));
            c.current = t;
            did_seek = true;
        }
        c.status = match req.playback_command {
            PlaybackCommand::Pause => PlaybackStatus::Paused,
            PlaybackCommand::Play => {
                if c.status == PlaybackStatus::Ended && !did_seek {
                    // Play at the end starts again.
                    c.seek = Some((start, false));
                    c.current = start;
                    did_seek = true;
                }
                PlaybackStatus::Playing
            }
        };
        c.anchor = (Instant::now(), c.current);
        if did_seek {
            if let Some(server) = shared.server.get() {
                // The confirmation goes out now, under the lock the player needs to carry out
                // the seek: no message that follows the seek can overtake it. The SDK then
                // sends the listener's reply as well (with the request's id): the same state,
                // the seek already confirmed.
                server.broadcast_playback_state(PlaybackState {
                    request_id: Some(req.request_id.clone()),
                    ..Shared::state(&c, true)
                });
                did_seek = false;
            }
        }
        shared.wake.notify_all();
        Some(Shared::state(&c, did_seek))
    }
}

/// A running replay server; stopped on [`ReplayServer::stop`] or drop.
pub struct ReplayServer {
    /// The server only holds a weak reference to its context.
    _ctx: Arc<Context>,
    handle: Option<Arc<WebSocketServerHandle>>,
    shared: Arc<Shared>,
    player: Option<JoinHandle<Result<(), LogError>>>,
    addr: SocketAddr,
}

impl ReplayServer {
    /// Serves `log` on `addr` (port 0: the system picks one, see [`Self::addr`]).
    pub fn start(log: ReplayLog, addr: SocketAddr, opts: ReplayOptions) -> Result<Self, LogError> {
        if !(opts.speed.is_finite() && opts.speed > 0.0) {
            return Err(LogError::InvalidConfig {
                field: "--speed",
                value: opts.speed.to_string(),
                reason: "must be a positive number",
            });
        }
        let ctx = Context::new();
        let mut channels: HashMap<u16, Arc<RawChannel>> = HashMap::new();
        let mut ids: Vec<u16> = log.summary.channels.keys().copied().collect();
        ids.sort();
        for id in ids {
            let c = &log.summary.channels[&id];
            let schema = c.schema.as_ref().map(|s| {
                Schema::new(
                    s.name.clone(),
                    s.encoding.clone(),
                    s.data.clone().into_owned(),
                )
            });
            let raw = ChannelBuilder::new(c.topic.clone())
                .message_encoding(c.message_encoding.clone())
                .schema(schema)
                .context(&ctx)
                .build_raw()
                .map_err(|source| LogError::Serve { addr, source })?;
            channels.insert(id, raw);
        }
        let range = log.time_range();
        let start = Instant::now();
        let shared = Arc::new(Shared {
            ctl: Mutex::new(Control {
                status: if opts.paused {
                    PlaybackStatus::Paused
                } else {
                    PlaybackStatus::Playing
                },
                speed: opts.speed,
                current: range.0,
                seek: Some((range.0, false)),
                anchor: (start, range.0),
                stop: false,
            }),
            wake: Condvar::new(),
            range,
            server: std::sync::OnceLock::new(),
        });
        let listener = Arc::new(Listener(shared.clone()));
        let handle = crate::live::start_server(&ctx, addr, "offbpg replay", |s| {
            s.capabilities([Capability::Time])
                .playback_time_range(range.0, range.1)
                .listener(listener)
        })?;
        let bound = SocketAddr::new(addr.ip(), handle.port());
        let handle = Arc::new(handle);
        let _ = shared.server.set(handle.clone());
        let player = {
            let (shared, handle) = (shared.clone(), handle.clone());
            std::thread::Builder::new()
                .name("offbpg-replay".into())
                .spawn(move || play(&log, &channels, &shared, &handle))
        };
        let player = match player {
            Ok(p) => p,
            Err(source) => {
                if let Ok(h) = Arc::try_unwrap(handle) {
                    crate::live::stop_server(h);
                }
                return Err(LogError::Io {
                    action: "start the replay player for",
                    path: bound.to_string().into(),
                    source,
                });
            }
        };
        Ok(Self {
            _ctx: ctx,
            handle: Some(handle),
            shared,
            player: Some(player),
            addr: bound,
        })
    }

    /// The address served.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// Waits until the player stops: on [`Self::stop`], or on a read error of the file.
    /// Returns early (`Ok(false)`) when `keep_going` turns false.
    pub fn wait(&mut self, keep_going: impl Fn() -> bool) -> Result<bool, LogError> {
        while self.player.as_ref().is_some_and(|p| !p.is_finished()) {
            if !keep_going() {
                return Ok(false);
            }
            std::thread::sleep(POLL);
        }
        self.join().map(|()| true)
    }

    fn join(&mut self) -> Result<(), LogError> {
        match self.player.take().map(|p| p.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(bad(Path::new("replay"), "the player thread panicked")),
            None => Ok(()),
        }
    }

    /// Stops playback and the server; returns a read error the player met, if any.
    pub fn stop(mut self) -> Result<(), LogError> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<(), LogError> {
        {
            let mut c = self.shared.lock();
            c.stop = true;
            self.shared.wake.notify_all();
        }
        let result = self.join();
        if let Some(h) = self.handle.take() {
            if let Ok(h) = Arc::try_unwrap(h) {
                crate::live::stop_server(h);
            }
        }
        result
    }
}

impl Drop for ReplayServer {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// The player: sends the messages in order, paced, following the controls.
fn play(
    log: &ReplayLog,
    channels: &HashMap<u16, Arc<RawChannel>>,
    shared: &Shared,
    server: &WebSocketServerHandle,
) -> Result<(), LogError> {
    let mut cursor = Cursor::default();
    let mut last_time_sent: Option<Instant> = None;
    // A seek's backfill, due once its confirmation had time to go out.
    let mut backfill_due: Option<(u64, Instant)> = None;
    let subscribed = || channels.values().any(|c| c.has_sinks());
    let mut c = shared.lock();
    loop {
        if c.stop {
            return Ok(());
        }
        if let Some((t, backfill)) = c.seek.take() {
            cursor.seek(log, t, backfill)?;
            c.current = t;
            c.anchor = (Instant::now(), t);
            server.broadcast_time(t);
            backfill_due = backfill.then(|| (t, Instant::now() + SEEK_GRACE));
        }
        if let Some((t, due)) = backfill_due {
            let now = Instant::now();
            if due > now {
                c = wait(shared, c, due - now);
                continue;
            }
            // Sent under the lock, as every message: a seek that comes in meanwhile is
            // confirmed after these.
            for m in log.backfill(t)? {
                send(channels, &m);
            }
            backfill_due = None;
            c.anchor = (Instant::now(), c.current);
        }
        if c.status != PlaybackStatus::Playing || !subscribed() {
            // Time stands still while paused, ended, or watched by nobody.
            c.anchor = (Instant::now(), c.current);
            c = wait(shared, c, POLL);
            continue;
        }
        let Some(next) = cursor.peek(log)? else {
            c.status = PlaybackStatus::Ended;
            c.current = shared.range.1;
            server.broadcast_time(c.current);
            server.broadcast_playback_state(Shared::state(&c, false));
            continue;
        };
        let (wall0, sim0) = c.anchor;
        let ahead_s = next.saturating_sub(sim0) as f64 * 1e-9 / f64::from(c.speed);
        let due = wall0 + Duration::from_secs_f64(ahead_s.min(1e9));
        let now = Instant::now();
        if due > now {
            c = wait(shared, c, (due - now).min(POLL));
            continue;
        }
        let Some(m) = cursor.pop(log)? else { continue };
        c.current = m.log_time;
        // Sent while holding the controls (the SDK only queues it), so that a seek's
        // confirmation never comes between a message and the seek that should skip it.
        send(channels, &m);
        if last_time_sent.is_none_or(|t| t.elapsed() >= TIME_EVERY) {
            server.broadcast_time(m.log_time);
            last_time_sent = Some(Instant::now());
        }
        // Let a waiting request in between two messages.
        drop(c);
        c = shared.lock();
    }
}

/// Hands `m` to its channel's subscribers, stamped with its log time.
fn send(channels: &HashMap<u16, Arc<RawChannel>>, m: &LoggedMessage) {
    if let Some(ch) = channels.get(&m.channel) {
        ch.log_with_meta(
            &m.data,
            PartialMetadata {
                log_time: Some(m.log_time),
            },
        );
    }
}

fn wait<'a>(
    shared: &'a Shared,
    c: MutexGuard<'a, Control>,
    d: Duration,
) -> MutexGuard<'a, Control> {
    match shared.wake.wait_timeout(c, d) {
        Ok((g, _)) => g,
        Err(p) => p.into_inner().0,
    }
}
