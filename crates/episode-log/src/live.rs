//! Serving a log's topics live over the Foxglove WebSocket protocol while it is written.
//!
//! The server is the `foxglove` SDK's, on a context of its own, fed by a relay:
//!
//! ```text
//! trainer ── log context ─┬─ MCAP file
//!                         └─ tap ──(bounded queue)── relay thread ── server context ── clients
//! ```
//!
//! The tap is a sink of the log's context. For a topic no client subscribed to it returns at
//! once (one atomic load), so with no client connected training does no extra work. For a
//! subscribed topic it copies the encoded message into a bounded queue without waiting: when
//! the queue is full the message is dropped and counted, so a slow client or a busy server
//! never blocks training. The relay thread hands the queued messages, with their sim-time
//! stamps, to the SDK's server.
//!
//! The SDK keeps a second bounded queue per client ([`DEFAULT_BACKLOG`] messages here): when a
//! client's socket stalls, the server drops the oldest messages queued for it. Those drops are
//! not visible through the SDK's API (0.30), so [`LiveStats::dropped`] counts the messages the
//! trainer could not hand to the server; a client that reads too slowly for the server may
//! lose more.
//!
//! Handing one message to the server costs the relay thread a copy and a queue operation for
//! every subscribed client, whether the client reads or not, so the number of clients served
//! at once is capped ([`LiveOptions::max_clients`], [`DEFAULT_MAX_CLIENTS`]): the SDK cannot
//! refuse a connection, so a client beyond the cap is connected and sees the topics, but its
//! subscriptions are taken back at once (it gets a warning status saying why) and it receives
//! no messages; it is counted in [`LiveStats::refused`]. A client's fate is settled by its first
//! subscription and holds until it has none left (it disconnects or unsubscribes everything).
//!
//! A log writes its scene once: the tap keeps the latest `/sim/scene` message, and a served
//! client that subscribes to the scene is sent it.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, Weak};
use std::thread::JoinHandle;

use foxglove::websocket::{ChannelView, Client, ServerListener, Status};
use foxglove::{
    ChannelBuilder, ChannelId, Context, FoxgloveError, Metadata, PartialMetadata, RawChannel, Sink,
    SinkId, WebSocketServerHandle,
};

use crate::error::LogError;

/// Default address of `--live` and `replay`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages the relay queue holds before the trainer starts dropping them.
pub const RELAY_QUEUE: usize = 4096;

/// Messages the SDK's server queues per client before dropping the oldest.
pub const DEFAULT_BACKLOG: usize = 4096;

/// Clients `train --live` serves at once unless told otherwise (`--live-max-clients`).
pub const DEFAULT_MAX_CLIENTS: usize = 4;

/// Largest `--live-max-clients`.
pub const MAX_CLIENTS: usize = 1024;

/// Where and to how many clients a live server serves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LiveOptions {
    /// Address to bind (port 0: the system picks one).
    pub addr: SocketAddr,
    /// Clients served at once (1 to [`MAX_CLIENTS`]); later ones receive nothing.
    pub max_clients: usize,
}

impl LiveOptions {
    /// `addr` with the default cap on clients.
    pub fn new(addr: SocketAddr) -> Self {
        Self {
            addr,
            max_clients: DEFAULT_MAX_CLIENTS,
        }
    }
}

/// Parses `host:port`, naming the flag in the error.
pub fn parse_addr(flag: &'static str, addr: &str) -> Result<SocketAddr, LogError> {
    addr.parse().map_err(|_| LogError::InvalidConfig {
        field: flag,
        value: addr.to_string(),
        reason: "expected an IP address and port such as 127.0.0.1:8765",
    })
}

/// Starts the SDK's WebSocket server on `addr` for the channels of `ctx`; `configure` adds
/// capabilities or a listener.
pub(crate) fn start_server(
    ctx: &Arc<Context>,
    addr: SocketAddr,
    name: &str,
    configure: impl FnOnce(foxglove::WebSocketServer) -> foxglove::WebSocketServer,
) -> Result<WebSocketServerHandle, LogError> {
    let server = ctx
        .websocket_server()
        .name(name)
        .bind(addr.ip().to_string(), addr.port())
        .message_backlog_size(DEFAULT_BACKLOG);
    configure(server)
        .start_blocking()
        .map_err(|source| LogError::Serve { addr, source })
}

/// How long [`stop_server`] waits for the server's tasks (a client whose socket is stalled
/// never takes the final close frame: it is then left to the process's exit).
pub const STOP_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// Stops the SDK's server, waiting at most [`STOP_WAIT`] for its tasks to end.
pub(crate) fn stop_server(handle: WebSocketServerHandle) {
    let shutdown = handle.stop();
    let (tx, rx) = sync_channel::<()>(1);
    let waiter = std::thread::Builder::new()
        .name("offbpg-ws-stop".into())
        .spawn(move || {
            shutdown.wait_blocking();
            let _ = tx.send(());
        });
    if waiter.is_ok() {
        let _ = rx.recv_timeout(STOP_WAIT);
    }
}

/// What the live server relayed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LiveStats {
    /// Messages handed to the server (for topics a client subscribed to).
    pub relayed: u64,
    /// Messages dropped because the relay queue was full (the server fell behind). The SDK's
    /// own per-client drops are not included: see the [module docs](self).
    pub dropped: u64,
    /// Clients that subscribed while [`LiveOptions::max_clients`] others were served, and so
    /// received nothing.
    pub refused: u64,
}

/// The server's listener that keeps at most `max` clients subscribed (see the
/// [module docs](self)).
struct Gate {
    max: usize,
    /// The server's context (the server itself holds it weakly too).
    ctx: Weak<Context>,
    clients: Mutex<Clients>,
    refused: AtomicU64,
    /// The log's tap, which sends a newly served client the latest scene.
    tap: Arc<Tap>,
}

/// Subscriptions per client (by its sink), served or refused.
#[derive(Default)]
struct Clients {
    served: HashMap<SinkId, usize>,
    refused: HashMap<SinkId, usize>,
}

impl Gate {
    fn new(max: usize, ctx: &Arc<Context>, tap: Arc<Tap>) -> Self {
        Self {
            max: max.max(1),
            ctx: Arc::downgrade(ctx),
            clients: Mutex::new(Clients::default()),
            refused: AtomicU64::new(0),
            tap,
        }
    }
}

impl ServerListener for Gate {
    /// Called by the SDK after it subscribed the client's sink to `channel`: a client beyond
    /// the cap is unsubscribed again (our lock is not held then, and the SDK holds none).
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let Some(sink) = client.sink_id() else {
            return;
        };
        let first_refusal = {
            let mut c = self.clients.lock().unwrap_or_else(|p| p.into_inner());
            let served = if let Some(n) = c.served.get_mut(&sink) {
                *n += 1;
                true
            } else if c.refused.contains_key(&sink) {
                false
            } else if c.served.len() < self.max {
                c.served.insert(sink, 1);
                true
            } else {
                false
            };
            if served {
                drop(c);
                if channel.topic() == crate::TOPIC_SCENE {
                    self.tap.send_scene();
                }
                return;
            }
            if let Some(n) = c.refused.get_mut(&sink) {
                *n += 1;
                false
            } else {
                c.refused.insert(sink, 1);
                true
            }
        };
        if let Some(ctx) = self.ctx.upgrade() {
            ctx.unsubscribe_channels(sink, &[channel.id()]);
        }
        if first_refusal {
            self.refused.fetch_add(1, Ordering::Relaxed);
            client.send_status(Status::warning(format!(
                "offbpg serves at most {} live clients at once (--live-max-clients) and that \
                 many are connected: this one receives no messages; reconnect when one has left",
                self.max
            )));
        }
    }

    /// Also called when a client disconnects, and possibly under the SDK's context lock (a
    /// channel removed): only our own bookkeeping is done here.
    fn on_unsubscribe(&self, client: Client, _channel: ChannelView) {
        let Some(sink) = client.sink_id() else {
            return;
        };
        let mut guard = self.clients.lock().unwrap_or_else(|p| p.into_inner());
        let c = &mut *guard;
        for map in [&mut c.served, &mut c.refused] {
            if let Some(n) = map.get_mut(&sink) {
                *n = n.saturating_sub(1);
                if *n == 0 {
                    map.remove(&sink);
                }
                return;
            }
        }
    }
}

/// One message on its way to the server.
struct Queued {
    channel: Arc<RawChannel>,
    data: Vec<u8>,
    log_time: u64,
}

/// The sink on the log's context that copies subscribed topics into the relay queue.
struct Tap {
    id: SinkId,
    server_ctx: Arc<Context>,
    /// The server's channel for each of the log's channels.
    mirrors: Mutex<HashMap<ChannelId, Arc<RawChannel>>>,
    /// Taken (closing the queue) when the server stops.
    queue: Mutex<Option<SyncSender<Queued>>>,
    relayed: AtomicU64,
    dropped: AtomicU64,
    /// The latest `/sim/scene` message and its stamp, kept whether or not a client subscribed:
    /// a log writes its scene once, so a client that subscribes later gets this one.
    scene: Mutex<Option<(Vec<u8>, u64)>>,
}

impl Tap {
    /// A tap with a relay queue of `capacity` messages, its receiving end and the server's
    /// context it mirrors the log's channels on.
    fn new(capacity: usize) -> (Arc<Tap>, Receiver<Queued>, Arc<Context>) {
        let server_ctx = Context::new();
        let (tx, rx) = sync_channel(capacity);
        let tap = Arc::new(Tap {
            id: SinkId::next(),
            server_ctx: server_ctx.clone(),
            mirrors: Mutex::new(HashMap::new()),
            queue: Mutex::new(Some(tx)),
            relayed: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            scene: Mutex::new(None),
        });
        (tap, rx, server_ctx)
    }
}

impl Tap {
    fn mirror(&self, channel: &RawChannel) -> Option<Arc<RawChannel>> {
        let mut mirrors = self.mirrors.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(m) = mirrors.get(&channel.id()) {
            return Some(m.clone());
        }
        let built = ChannelBuilder::new(channel.topic())
            .message_encoding(channel.message_encoding())
            .schema(channel.schema().cloned())
            .context(&self.server_ctx)
            .build_raw()
            .ok()?;
        mirrors.insert(channel.id(), built.clone());
        Some(built)
    }
}

impl Sink for Tap {
    fn id(&self) -> SinkId {
        self.id
    }

    fn log(
        &self,
        channel: &RawChannel,
        msg: &[u8],
        metadata: &Metadata,
    ) -> Result<(), FoxgloveError> {
        if channel.topic() == crate::TOPIC_SCENE {
            *self.scene.lock().unwrap_or_else(|p| p.into_inner()) =
                Some((msg.to_vec(), metadata.log_time));
        }
        let Some(mirror) = self
            .mirrors
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&channel.id())
            .cloned()
        else {
            return Ok(());
        };
        // No client subscribed to this topic: nothing to do.
        if !mirror.has_sinks() {
            return Ok(());
        }
        self.queue(Queued {
            channel: mirror,
            data: msg.to_vec(),
            log_time: metadata.log_time,
        });
        Ok(())
    }

    fn add_channels(&self, channels: &[&Arc<RawChannel>]) -> Option<Vec<ChannelId>> {
        // Mirror every channel up front, so that clients see all topics advertised at once.
        for c in channels {
            let _ = self.mirror(c);
        }
        None
    }
}

impl Tap {
    /// Hands a message to the relay without waiting; counts it relayed or dropped.
    fn queue(&self, queued: Queued) {
        let sent = match &*self.queue.lock().unwrap_or_else(|p| p.into_inner()) {
            Some(q) => match q.try_send(queued) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => false,
            },
            None => false,
        };
        let counter = if sent { &self.relayed } else { &self.dropped };
        counter.fetch_add(1, Ordering::Relaxed);
    }
}

impl Tap {
    /// Sends the latest scene again on the scene's channel, for a client that has just
    /// subscribed to `/sim/scene` (the clients subscribed before get it again, which changes
    /// nothing they draw).
    fn send_scene(&self) {
        let Some((data, log_time)) = self.scene.lock().unwrap_or_else(|p| p.into_inner()).clone()
        else {
            return;
        };
        let mirror = self
            .mirrors
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .values()
            .find(|m| m.topic() == crate::TOPIC_SCENE)
            .cloned();
        if let Some(channel) = mirror {
            self.queue(Queued {
                channel,
                data,
                log_time,
            });
        }
    }
}

fn relay(rx: Receiver<Queued>) {
    while let Ok(q) = rx.recv() {
        q.channel.log_with_meta(
            &q.data,
            PartialMetadata {
                log_time: Some(q.log_time),
            },
        );
    }
}

/// A running live server; stopped on [`LiveServer::stop`] or drop.
pub struct LiveServer {
    handle: Option<WebSocketServerHandle>,
    log_ctx: Arc<Context>,
    tap: Arc<Tap>,
    gate: Arc<Gate>,
    relay: Option<JoinHandle<()>>,
    addr: SocketAddr,
}

impl LiveServer {
    /// Starts a server on `opts.addr` serving the channels of the log context `ctx` to at most
    /// `opts.max_clients` clients at once. `scene`: the latest `/sim/scene` message logged
    /// before (its encoding and stamp), for the clients that subscribe to the scene before the
    /// log writes another.
    pub fn start(
        ctx: &Arc<Context>,
        opts: LiveOptions,
        name: &str,
        scene: Option<(Vec<u8>, u64)>,
    ) -> Result<Self, LogError> {
        let addr = opts.addr;
        let (tap, rx, server_ctx) = Tap::new(RELAY_QUEUE);
        *tap.scene.lock().unwrap_or_else(|p| p.into_inner()) = scene;
        let gate = Arc::new(Gate::new(opts.max_clients, &server_ctx, tap.clone()));
        // Registering the tap mirrors the log's channels on the server's context.
        ctx.add_sink(tap.clone());
        let listener = gate.clone();
        let handle = match start_server(&server_ctx, addr, name, |s| s.listener(listener)) {
            Ok(h) => h,
            Err(e) => {
                ctx.remove_sink(tap.id);
                return Err(e);
            }
        };
        let relay = std::thread::Builder::new()
            .name("offbpg-live-relay".into())
            .spawn(move || relay(rx))
            .map_err(|source| LogError::Io {
                action: "start the live relay for",
                path: addr.to_string().into(),
                source,
            });
        let relay = match relay {
            Ok(r) => r,
            Err(e) => {
                ctx.remove_sink(tap.id);
                stop_server(handle);
                return Err(e);
            }
        };
        let addr = SocketAddr::new(addr.ip(), handle.port());
        Ok(Self {
            handle: Some(handle),
            log_ctx: ctx.clone(),
            tap,
            gate,
            relay: Some(relay),
            addr,
        })
    }

    /// The address served (with the port the system chose if 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// Messages relayed and dropped so far.
    pub fn stats(&self) -> LiveStats {
        LiveStats {
            relayed: self.tap.relayed.load(Ordering::Relaxed),
            dropped: self.tap.dropped.load(Ordering::Relaxed),
            refused: self.gate.refused.load(Ordering::Relaxed),
        }
    }

    /// Stops the server (after relaying what is queued) and returns what it relayed.
    pub fn stop(mut self) -> LiveStats {
        self.shutdown();
        self.stats()
    }

    fn shutdown(&mut self) {
        self.log_ctx.remove_sink(self.tap.id);
        // Closing the queue lets the relay finish what is queued and return.
        self.tap
            .queue
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        if let Some(relay) = self.relay.take() {
            let _ = relay.join();
        }
        if let Some(h) = self.handle.take() {
            stop_server(h);
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sink that takes everything (stands for a subscribed client).
    struct Taker(SinkId);
    impl Sink for Taker {
        fn id(&self) -> SinkId {
            self.0
        }
        fn log(&self, _: &RawChannel, _: &[u8], _: &Metadata) -> Result<(), FoxgloveError> {
            Ok(())
        }
        fn auto_subscribe(&self) -> bool {
            false
        }
    }

    #[test]
    fn a_full_relay_queue_drops_and_counts_and_unwatched_topics_cost_nothing() {
        let log_ctx = Context::new();
        let watched = ChannelBuilder::new("/watched")
            .message_encoding("raw")
            .context(&log_ctx)
            .build_raw()
            .unwrap();
        let unwatched = ChannelBuilder::new("/unwatched")
            .message_encoding("raw")
            .context(&log_ctx)
            .build_raw()
            .unwrap();
        let (tap, rx, server_ctx) = Tap::new(3);
        log_ctx.add_sink(tap.clone());
        let mirrors = tap.mirrors.lock().unwrap().clone();
        assert_eq!(mirrors.len(), 2, "every log channel is mirrored");
        // Nobody subscribed: nothing is queued or counted.
        for i in 0..5u8 {
            watched.log_with_meta(
                &[i],
                PartialMetadata {
                    log_time: Some(i.into()),
                },
            );
        }
        assert_eq!(
            (
                tap.relayed.load(Ordering::Relaxed),
                tap.dropped.load(Ordering::Relaxed)
            ),
            (0, 0)
        );
        // A subscriber on the server side of /watched only.
        let taker = Arc::new(Taker(SinkId::next()));
        server_ctx.add_sink(taker.clone());
        server_ctx.subscribe_channels(taker.0, &[mirrors[&watched.id()].id()]);
        for i in 0..10u8 {
            watched.log_with_meta(
                &[i],
                PartialMetadata {
                    log_time: Some(100 + u64::from(i)),
                },
            );
            unwatched.log(&[i]);
        }
        // The queue holds 3 (nobody drains it here): 3 relayed, 7 dropped, none for /unwatched.
        assert_eq!(tap.relayed.load(Ordering::Relaxed), 3);
        assert_eq!(tap.dropped.load(Ordering::Relaxed), 7);
        let queued: Vec<(Vec<u8>, u64)> = rx.try_iter().map(|q| (q.data, q.log_time)).collect();
        assert_eq!(queued, [(vec![0], 100), (vec![1], 101), (vec![2], 102)]);
    }
}
