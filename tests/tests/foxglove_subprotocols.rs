//! Issue #26: the live view's Foxglove server accepts the protocol under both of its
//! subprotocol names: the current `foxglove.sdk.v1` (and `foxglove.sdk.v1.1`) and the older
//! `foxglove.websocket.v1` that Lichtblick, older Foxglove Studio and most client code offer.
//! A real WebSocket client (tungstenite, not the SDK's) offers each name alone against the
//! real server and must get that name back and the view's channels advertised; a client that
//! offers neither gets an HTTP 400 whose body names the subprotocol wanted.

use std::collections::BTreeSet;
use std::io::{Read, Write};
use std::time::Duration;

use futures_util::StreamExt;
use serde_json::Value;
use teleop_lab::live_view::{FoxgloveServer, Topic};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::Message;

/// Connects offering only `name`; returns the name the server chose and the topics of its
/// first `advertise`.
async fn advertised(port: u16, name: &str) -> (String, BTreeSet<String>) {
    let mut req = format!("ws://127.0.0.1:{port}/")
        .into_client_request()
        .unwrap();
    req.headers_mut().insert(
        "sec-websocket-protocol",
        HeaderValue::from_str(name).unwrap(),
    );
    let (mut ws, resp) = tokio::time::timeout(
        Duration::from_secs(10),
        tokio_tungstenite::connect_async(req),
    )
    .await
    .unwrap_or_else(|_| panic!("{name}: no handshake within 10 s"))
    .unwrap_or_else(|e| panic!("{name}: the handshake failed: {e}"));
    let chosen = resp
        .headers()
        .get("sec-websocket-protocol")
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default();
    let mut topics = BTreeSet::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while topics.is_empty() {
        let m = tokio::time::timeout_at(deadline, ws.next())
            .await
            .unwrap_or_else(|_| panic!("{name}: no advertise within 10 s"))
            .expect("the connection stays open")
            .unwrap();
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    topics.insert(c["topic"].as_str().unwrap().to_owned());
                }
            }
        }
    }
    let _ = ws.close(None).await;
    (chosen, topics)
}

#[test]
fn issue_26_both_subprotocol_names_are_accepted_and_others_refused_with_the_name_wanted() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let server = FoxgloveServer::start("127.0.0.1:0".parse().unwrap(), "subprotocols")
            .await
            .unwrap();
        let port = server.local_addr().port();
        let expected: BTreeSet<String> = Topic::ALL.iter().map(|t| t.name().to_owned()).collect();
        for name in [
            "foxglove.websocket.v1",
            "foxglove.sdk.v1",
            "foxglove.sdk.v1.1",
        ] {
            let (chosen, topics) = advertised(port, name).await;
            assert_eq!(chosen, name, "the server answers with the name offered");
            assert_eq!(topics, expected, "{name}: the view's channels");
            eprintln!("{name}: accepted, {} channels advertised", topics.len());
        }

        // Neither name: a 400 that says what to offer (a plain socket, to read the body).
        let answer = tokio::task::spawn_blocking(move || {
            let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
            s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
            write!(
                s,
                "GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n\
                 Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n\
                 Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\
                 Sec-WebSocket-Protocol: example.v9\r\n\r\n"
            )
            .unwrap();
            let mut text = String::new();
            s.read_to_string(&mut text).unwrap();
            text
        })
        .await
        .unwrap();
        assert!(answer.starts_with("HTTP/1.1 400"), "{answer}");
        assert!(
            answer.contains("offer the subprotocol foxglove.sdk.v1")
                && answer.contains("example.v9"),
            "{answer}"
        );
        eprintln!("refused: {}", answer.lines().last().unwrap_or_default());
        server.stop().await;
    });
}
