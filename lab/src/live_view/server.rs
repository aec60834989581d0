//! The Foxglove WebSocket server (the Foxglove SDK's), with the view's channels advertised,
//! behind a small negotiator that also accepts the protocol's older subprotocol name.
//!
//! The SDK queues each client's messages in a bounded queue that drops the oldest when the
//! client does not read (`message_backlog_size`), so a stalled viewer costs memory up to that
//! bound and nothing else: the publisher's `log` never waits for a socket.
//!
//! Why a negotiator: the SDK accepts only the protocol's current subprotocol names
//! (`foxglove.sdk.v1`, `foxglove.sdk.v1.1`) and answers any other offer with a bare HTTP 400
//! (its log says only "handshake failed"), while Lichtblick, Foxglove Studio before the
//! rename and most client code offer the older name, `foxglove.websocket.v1`, of the same
//! protocol. So the address the user gives is this module's listener: it reads each
//! connection's upgrade request, renames an offer of the older name to the current one for
//! the SDK's server (on an ephemeral loopback port), names the older one back in the answer
//! (a WebSocket client requires the name it offered), then copies bytes both ways. A client
//! that offers neither name gets a 400 whose body names the subprotocols wanted, and the view
//! logs what it offered.

use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context as _};
use foxglove::{
    Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

use super::publish::{Topic, ViewSink};

/// Messages a client may lag behind before the oldest are dropped: about two seconds of the
/// view at 60 Hz (four messages an update).
const BACKLOG_MESSAGES: usize = 512;

/// The protocol's older subprotocol name (Lichtblick, Foxglove Studio, most client code).
pub const OLD_SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// The names the SDK's server accepts (the protocol's current ones).
pub const SDK_SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.sdk.v1.1"];
/// The longest upgrade request or answer head read, bytes (a browser's is under 2 KiB).
const MAX_HEAD_BYTES: usize = 16 * 1024;
/// How long a connection may take to send its upgrade request.
const HEAD_TIMEOUT: Duration = Duration::from_secs(10);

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
    /// The listener's task (see the module's documentation).
    negotiator: Option<tokio::task::JoinHandle<()>>,
    /// Each channel with the index of the arm it belongs to (see [`FoxgloveServer::start_arms`]).
    channels: Vec<(usize, Topic, Arc<RawChannel>)>,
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
        FoxgloveServer::start_arms(addr, name, &[""]).await
    }

    /// One server for several arms' sessions (both arms of a Baxter): arm `i`'s channels are
    /// the view's topics under `prefixes[i]` (`/left` gives `/left/arm/transforms`, …), so
    /// each arm's plots and log stay apart, while the arms' frames, already named by side
    /// under one base frame, compose in one 3-D panel. [`FoxgloveServer::sink_of`] gives
    /// each arm's sink. Prefixes must differ.
    pub async fn start_arms(
        addr: SocketAddr,
        name: &str,
        prefixes: &[&str],
    ) -> anyhow::Result<Self> {
        let context = Context::new();
        let mut channels = Vec::with_capacity(Topic::ALL.len() * prefixes.len());
        for (arm, prefix) in prefixes.iter().enumerate() {
            if prefixes[..arm].contains(prefix) {
                anyhow::bail!("view: the arm prefix {prefix:?} is given twice");
            }
            for topic in Topic::ALL {
                let schema = serde_json::to_vec(&topic.schema()).expect("a JSON value serialises");
                let name = format!("{prefix}{}", topic.name());
                let channel = context
                    .channel_builder(name.as_str())
                    .message_encoding("json")
                    .schema(Schema::new(topic.schema_name(), "jsonschema", schema))
                    .build_raw()
                    .with_context(|| format!("view: channel {name}"))?;
                channels.push((arm, topic, channel));
            }
        }
        let listener = TcpListener::bind(addr).await.map_err(|io| {
            let hint = if io.kind() == std::io::ErrorKind::AddrInUse {
                " (the port is taken: is another view running? pick another with --foxglove)"
            } else {
                ""
            };
            anyhow::anyhow!("cannot listen for Foxglove on {addr}: {io}{hint}")
        })?;
        let bound = listener
            .local_addr()
            .with_context(|| format!("the Foxglove listener on {addr}"))?;
        let handle = WebSocketServer::new()
            .context(&context)
            .name(name)
            .bind("127.0.0.1", 0)
            .message_backlog_size(BACKLOG_MESSAGES)
            .start()
            .await
            .map_err(|e| anyhow::anyhow!("cannot start the Foxglove server for {addr}: {e}"))?;
        let inner = SocketAddr::from(([127, 0, 0, 1], handle.port()));
        let negotiator = tokio::spawn(negotiate_all(listener, inner));
        Ok(Self {
            _context: context,
            handle: Some(handle),
            negotiator: Some(negotiator),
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
        self.sink_of(0, stamp_offset_ns)
    }

    /// The sink of arm `arm` of a server started with [`FoxgloveServer::start_arms`] (one
    /// with no channels for an arm it was not started with).
    pub fn sink_of(&self, arm: usize, stamp_offset_ns: i64) -> FoxgloveSink {
        FoxgloveSink {
            channels: self
                .channels
                .iter()
                .filter(|(a, _, _)| *a == arm)
                .map(|(_, t, c)| (*t, Arc::clone(c)))
                .collect(),
            stamp_offset_ns,
        }
    }

    /// Closes the connections and stops listening.
    pub async fn stop(mut self) {
        if let Some(n) = self.negotiator.take() {
            n.abort();
        }
        if let Some(h) = self.handle.take() {
            h.stop().wait().await;
        }
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        if let Some(n) = self.negotiator.take() {
            n.abort();
        }
    }
}

/// Accepts connections on `listener` and negotiates each with the SDK's server at `inner`.
async fn negotiate_all(listener: TcpListener, inner: SocketAddr) {
    loop {
        match listener.accept().await {
            Ok((client, peer)) => {
                tokio::spawn(async move {
                    if let Err(e) = negotiate(client, inner).await {
                        tracing::warn!("view: a viewer at {peer}: {e:#}");
                    }
                });
            }
            Err(e) => {
                // Out of descriptors, most likely: wait rather than spin.
                tracing::warn!("view: cannot accept a viewer: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// Reads an HTTP head (up to the blank line) from `s`: the head and the bytes after it.
async fn read_head(s: &mut TcpStream) -> anyhow::Result<(String, Vec<u8>)> {
    let mut buf = Vec::with_capacity(2048);
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            let head = String::from_utf8(buf).context("the HTTP head is not UTF-8")?;
            return Ok((head, rest));
        }
        anyhow::ensure!(
            buf.len() < MAX_HEAD_BYTES,
            "an HTTP head longer than {MAX_HEAD_BYTES} bytes"
        );
        let n = s.read(&mut chunk).await?;
        anyhow::ensure!(n > 0, "the connection closed before its HTTP head ended");
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// The subprotocols a request head offers, in order.
pub fn offered_subprotocols(head: &str) -> Vec<String> {
    head.lines()
        .filter_map(|l| l.split_once(':'))
        .filter(|(k, _)| k.trim().eq_ignore_ascii_case("sec-websocket-protocol"))
        .flat_map(|(_, v)| v.split(','))
        .map(|t| t.trim().to_owned())
        .filter(|t| !t.is_empty())
        .collect()
}

/// `head` with its `Sec-WebSocket-Protocol` lines replaced by one naming `value`.
fn with_subprotocol(head: &str, value: &str) -> String {
    let mut out = String::with_capacity(head.len() + 32);
    let mut lines = head.split("\r\n").filter(|l| !l.is_empty());
    if let Some(first) = lines.next() {
        out.push_str(first);
        out.push_str("\r\n");
    }
    for l in lines {
        let is_protocol = l
            .split_once(':')
            .is_some_and(|(k, _)| k.trim().eq_ignore_ascii_case("sec-websocket-protocol"));
        if !is_protocol {
            out.push_str(l);
            out.push_str("\r\n");
        }
    }
    out.push_str("Sec-WebSocket-Protocol: ");
    out.push_str(value);
    out.push_str("\r\n\r\n");
    out
}

/// The refusal of a client that offers none of the protocol's names: an HTTP 400 whose body
/// says which names to offer.
pub fn refusal_body(offered: &[String]) -> String {
    format!(
        "this is a Foxglove WebSocket server (a teleop live view): offer the subprotocol {} \
         (or {} or the older name {OLD_SUBPROTOCOL}); this request offered {}\n",
        SDK_SUBPROTOCOLS[0],
        SDK_SUBPROTOCOLS[1],
        if offered.is_empty() {
            "none".to_owned()
        } else {
            offered.join(", ")
        }
    )
}

/// One viewer's connection: the upgrade negotiated (see the module's documentation), then
/// the bytes copied both ways until either side closes.
async fn negotiate(mut client: TcpStream, inner: SocketAddr) -> anyhow::Result<()> {
    client.set_nodelay(true)?;
    let (head, rest) = tokio::time::timeout(HEAD_TIMEOUT, read_head(&mut client))
        .await
        .map_err(|_| anyhow::anyhow!("no upgrade request within {HEAD_TIMEOUT:?}"))??;
    let offered = offered_subprotocols(&head);
    let current = offered
        .iter()
        .any(|t| SDK_SUBPROTOCOLS.contains(&t.as_str()));
    let old_only = !current && offered.iter().any(|t| t == OLD_SUBPROTOCOL);
    if !current && !old_only {
        let body = refusal_body(&offered);
        let answer = format!(
            "HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain; charset=utf-8\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        client.write_all(answer.as_bytes()).await?;
        client.shutdown().await?;
        bail!("refused: {}", body.trim_end());
    }
    let mut server = TcpStream::connect(inner)
        .await
        .with_context(|| format!("cannot reach the view's server on {inner}"))?;
    server.set_nodelay(true)?;
    let request = if old_only {
        with_subprotocol(&head, SDK_SUBPROTOCOLS[0])
    } else {
        head
    };
    server.write_all(request.as_bytes()).await?;
    server.write_all(&rest).await?;
    let (answer, rest) = read_head(&mut server).await?;
    let answer = if old_only && answer.starts_with("HTTP/1.1 101") {
        with_subprotocol(&answer, OLD_SUBPROTOCOL)
    } else {
        answer
    };
    client.write_all(answer.as_bytes()).await?;
    client.write_all(&rest).await?;
    // A viewer that closes, or the server stopping, ends the copy: both are normal ends.
    let _ = tokio::io::copy_bidirectional(&mut client, &mut server).await;
    Ok(())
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
    fn an_offer_of_the_older_name_is_renamed_for_the_sdk() {
        let head = "GET / HTTP/1.1\r\nHost: x\r\nsec-websocket-protocol: foxglove.websocket.v1\r\n\
                    Upgrade: websocket\r\n\r\n";
        assert_eq!(offered_subprotocols(head), [OLD_SUBPROTOCOL]);
        let renamed = with_subprotocol(head, SDK_SUBPROTOCOLS[0]);
        assert_eq!(offered_subprotocols(&renamed), [SDK_SUBPROTOCOLS[0]]);
        assert!(
            renamed.starts_with("GET / HTTP/1.1\r\nHost: x\r\n"),
            "{renamed}"
        );
        assert!(renamed.contains("Upgrade: websocket\r\n"), "{renamed}");
        assert!(renamed.ends_with("\r\n\r\n"), "{renamed}");
        let body = refusal_body(&["x.v9".to_owned()]);
        assert!(
            body.contains("foxglove.sdk.v1") && body.contains("x.v9"),
            "{body}"
        );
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
