//! The WAN deployment's security holds: with certificates from `deploy/certs/make-certs.sh`,
//! a zenoh listener with mutual TLS accepts a client holding a certificate of the project's
//! CA and carries its messages, and refuses a client without one. Real sessions, real TLS,
//! loopback only.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn make_certs(dir: &Path) {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/certs/make-certs.sh");
    let out = Command::new("bash")
        .arg(&script)
        .arg("localhost")
        .arg(dir)
        .output()
        .expect("bash runs (openssl is installed by .ci/setup)");
    assert!(
        out.status.success(),
        "make-certs.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn config(json5: &str) -> zenoh::Config {
    zenoh::Config::from_json5(json5).unwrap_or_else(|e| panic!("config: {e}\n{json5}"))
}

fn listener_config(dir: &Path, port: u16) -> zenoh::Config {
    config(&format!(
        r#"{{
          mode: "peer",
          listen: {{ endpoints: ["tls/localhost:{port}"] }},
          scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
          transport: {{ link: {{ tls: {{
            root_ca_certificate: "{d}/ca.pem",
            listen_private_key: "{d}/router-key.pem",
            listen_certificate: "{d}/router.pem",
            enable_mtls: true,
          }} }} }},
        }}"#,
        d = dir.display()
    ))
}

fn client_config(dir: &Path, port: u16, with_cert: bool) -> zenoh::Config {
    let cert = if with_cert {
        format!(
            r#"connect_private_key: "{d}/master-key.pem", connect_certificate: "{d}/master.pem","#,
            d = dir.display()
        )
    } else {
        String::new()
    };
    config(&format!(
        r#"{{
          mode: "client",
          connect: {{ endpoints: ["tls/localhost:{port}"], timeout_ms: 3000, exit_on_failure: true }},
          scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
          transport: {{ link: {{ tls: {{
            root_ca_certificate: "{d}/ca.pem",
            enable_mtls: true,
            {cert}
          }} }} }},
        }}"#,
        d = dir.display()
    ))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_admits_certified_clients_only() {
    let dir = tempfile::tempdir().unwrap();
    make_certs(dir.path());
    let port = free_port();
    let server = zenoh::open(listener_config(dir.path(), port))
        .await
        .expect("the listener opens with the generated certificates");
    let sub = server.declare_subscriber("teleop/test/tls").await.unwrap();

    let client = tokio::time::timeout(
        Duration::from_secs(10),
        zenoh::open(client_config(dir.path(), port, true)),
    )
    .await
    .expect("bounded")
    .expect("a client with a CA-signed certificate connects");
    let mut got = None;
    for _ in 0..50 {
        client.put("teleop/test/tls", "over mTLS").await.unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await
        {
            got = Some(sample.payload().try_to_string().unwrap().into_owned());
            break;
        }
    }
    assert_eq!(got.as_deref(), Some("over mTLS"));
    client.close().await.unwrap();

    let refused = tokio::time::timeout(
        Duration::from_secs(10),
        zenoh::open(client_config(dir.path(), port, false)),
    )
    .await
    .expect("bounded");
    assert!(
        refused.is_err(),
        "a client without a certificate must not get a session"
    );
    server.close().await.unwrap();
}
