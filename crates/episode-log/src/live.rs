//! Serving a log's topics live over the Foxglove WebSocket protocol while it is written.
//!
//! The server is the `foxglove` SDK's, attached to the log's own context: every message written
//! to the file is also offered to the connected clients that subscribed to its topic. With no
//! client connected nothing is encoded twice. The SDK keeps a bounded queue per client (1024
//! messages): a client that cannot keep up loses messages instead of slowing the writer down.

use std::net::SocketAddr;
use std::sync::Arc;

use foxglove::{Context, WebSocketServerHandle};

use crate::error::LogError;

/// Default address of `--live`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Parses `host:port`, naming the flag in the error.
pub fn parse_addr(flag: &'static str, addr: &str) -> Result<SocketAddr, LogError> {
    addr.parse().map_err(|_| LogError::InvalidConfig {
        field: flag,
        value: addr.to_string(),
        reason: "expected an IP address and port such as 127.0.0.1:8765",
    })
}

/// A running WebSocket server; stopped on [`LiveServer::stop`] or drop.
pub struct LiveServer {
    handle: Option<WebSocketServerHandle>,
    addr: SocketAddr,
}

impl LiveServer {
    /// Starts a server on `addr` for the channels of `ctx`.
    pub fn start(ctx: &Arc<Context>, addr: SocketAddr, name: &str) -> Result<Self, LogError> {
        let handle = ctx
            .websocket_server()
            .name(name)
            .bind(addr.ip().to_string(), addr.port())
            .start_blocking()
            .map_err(|source| LogError::Foxglove {
                path: addr.to_string().into(),
                source,
            })?;
        let addr = SocketAddr::new(addr.ip(), handle.port());
        Ok(Self {
            handle: Some(handle),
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

    /// Stops the server and waits for it to shut down.
    pub fn stop(mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}
