//! The Foxglove WebSocket server (the Foxglove SDK's), with the view's channels advertised.
//!
//! The SDK queues each client's messages in a bounded queue that drops the oldest when the
//! client does not read (`message_backlog_size`), so a stalled viewer costs memory up to that
//! bound and nothing else: the publisher's `log` never waits for a socket.

use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::Arc;

use anyhow::{bail, Context as _};
use foxglove::{
    Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};

use super::publish::{Topic, ViewSink};

/// Messages a client may lag behind before the oldest are dropped: about two seconds of the
/// view at 60 Hz (four messages an update).
const BACKLOG_MESSAGES: usize = 512;

/// Resolves `--foxglove HOST:PORT`, with an error that says what is expected.
pub fn parse_address(text: &str) -> anyhow::Result<SocketAddr> {
    let mut addrs = text.to_socket_addrs().with_context(|| {
        format!("--foxglove {text:?}: not an address of the form HOST:PORT (e.g. 127.0.0.1:8765)")
    })?;
    match addrs.next() {
        Some(a) => Ok(a),
        None => bail!("--foxglove {text:?}: the host resolves to no address"),
    }
}

/// A running server.
pub struct FoxgloveServer {
    /// The channels live as long as their context.
    _context: Arc<Context>,
    handle: Option<WebSocketServerHandle>,
    channels: Vec<(Topic, Arc<RawChannel>)>,
    addr: SocketAddr,
}

impl std::fmt::Debug for FoxgloveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FoxgloveServer")
            .field("addr", &self.addr)
            .finish()
    }
}

impl FoxgloveServer {
    /// Listens on `addr` (port 0: any free port) and advertises the view's channels; `name`
    /// is what viewers show as the server's name. Must be called inside a tokio runtime.
    pub async fn start(addr: SocketAddr, name: &str) -> anyhow::Result<Self> {
        let context = Context::new();
        let mut channels = Vec::with_capacity(Topic::ALL.len());
        for topic in Topic::ALL {
            let schema = serde_json::to_vec(&topic.schema()).expect("a JSON value serialises");
            let channel = context
                .channel_builder(topic.name())
                .message_encoding("json")
                .schema(Schema::new(topic.schema_name(), "jsonschema", schema))
                .build_raw()
                .with_context(|| format!("view: channel {}", topic.name()))?;
            channels.push((topic, channel));
        }
        let handle = WebSocketServer::new()
            .context(&context)
            .name(name)
            .bind(addr.ip().to_string(), addr.port())
            .message_backlog_size(BACKLOG_MESSAGES)
            .start()
            .await
            .map_err(|e| match e {
                foxglove::FoxgloveError::Bind(io) => {
                    let hint = if io.kind() == std::io::ErrorKind::AddrInUse {
                        " (the port is taken: is another view running? pick another with --foxglove)"
                    } else {
                        ""
                    };
                    anyhow::anyhow!("cannot listen for Foxglove on {addr}: {io}{hint}")
                }
                e => anyhow::anyhow!("cannot start the Foxglove server on {addr}: {e}"),
            })?;
        let bound = SocketAddr::new(addr.ip(), handle.port());
        Ok(Self {
            _context: context,
            handle: Some(handle),
            channels,
            addr: bound,
        })
    }

    /// Where it listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Viewers connected.
    pub fn client_count(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// A sink that logs into the server's channels, stamping with the model's clock plus
    /// `stamp_offset_ns` (to Unix time: [`super::unix_offset_ns`] for a live session).
    pub fn sink(&self, stamp_offset_ns: i64) -> FoxgloveSink {
        FoxgloveSink {
            channels: self.channels.clone(),
            stamp_offset_ns,
        }
    }

    /// Closes the connections and stops listening.
    pub async fn stop(mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait().await;
        }
    }
}

/// Logs into the server's channels; log times are the stamps (Unix time, ns).
#[derive(Clone)]
pub struct FoxgloveSink {
    channels: Vec<(Topic, Arc<RawChannel>)>,
    stamp_offset_ns: i64,
}

impl std::fmt::Debug for FoxgloveSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FoxgloveSink").finish_non_exhaustive()
    }
}

impl ViewSink for FoxgloveSink {
    fn stamp_offset_ns(&self) -> i64 {
        self.stamp_offset_ns
    }
    fn log(&mut self, topic: Topic, stamp_ns: u64, json: &[u8]) {
        if let Some((_, c)) = self.channels.iter().find(|(t, _)| *t == topic) {
            c.log_with_meta(json, PartialMetadata::with_log_time(stamp_ns));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_address_says_what_is_expected() {
        let e = parse_address("8765").unwrap_err().to_string();
        assert!(e.contains("HOST:PORT"), "{e}");
        assert_eq!(parse_address("127.0.0.1:8765").unwrap().port(), 8765);
    }

    #[test]
    fn a_taken_port_is_reported_as_such() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let first = FoxgloveServer::start("127.0.0.1:0".parse().unwrap(), "a")
                .await
                .unwrap();
            let e = FoxgloveServer::start(first.local_addr(), "b")
                .await
                .unwrap_err()
                .to_string();
            assert!(e.contains("the port is taken"), "{e}");
            first.stop().await;
        });
    }
}
