//! Issue #17: the live view of a real demo, opened in a Foxglove-compatible viewer (the offline
//! viewer of `deploy/foxglove/viewer/`: Foxglove Studio's app from the npm registry, with the
//! shipped layout) in headless Chromium, driven over the DevTools protocol. The test saves a
//! screenshot and checks that the 3-D panel draws the arm and the force: the arm's red, absent
//! while the viewer has no live view to show, covers a good part of the panel once the demo
//! serves one, and the force arrow's orange shows while the operator feels a force. The viewer
//! is the unpatched bundle, which offers the protocol's older subprotocol name
//! (`foxglove.websocket.v1`): the test also shows that the live view accepts it.
//!
//! Needs `chromium` and the viewer's packages (`.ci/setup` installs both); without them the test
//! fails, naming `.ci/setup`, unless `TELEOP_SKIP` names `chromium` or `viewer` (then it skips, loudly).

mod deploy_common;

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine;
use deploy_common::{deploy, tool_or_skip, which};
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use teleop_lab::programs::{free_tcp_port, program, ChildGuard};
use tokio_tungstenite::tungstenite::Message;

const TEST: &str = "live_view_screenshot";
/// The viewport of the screenshots, CSS pixels (one device pixel each).
const WIDTH: u32 = 1280;
const HEIGHT: u32 = 720;
/// The force arrow's orange pixels the kept screenshot must hold: 954 measured (a 1.75 N
/// arrow, 0.44 m, on the contact script); the bound is under half of it (an arrow of about 0.7 N).
const MIN_ORANGE_PIXELS: usize = 400;

/// Runs `viewer.sh prepare` into `site`: the folder to serve, or why it cannot be made.
fn prepare_viewer(site: &Path) -> Result<PathBuf, String> {
    let out = Command::new("bash")
        .arg(deploy("foxglove/viewer/viewer.sh"))
        .arg("prepare")
        .arg(site)
        .output()
        .expect("bash runs");
    match out.status.code() {
        Some(0) => Ok(site.to_path_buf()),
        // The script's status for packages not fetched: a missing tool, not a broken script.
        Some(3) => Err(format!(
            "packages are not fetched ({})",
            String::from_utf8_lossy(&out.stderr).trim()
        )),
        _ => panic!(
            "viewer.sh prepare failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ),
    }
}

/// A static file server on a free loopback port, serving `root` (a thread per connection, as
/// many as the viewer opens); returns the port.
fn serve(root: PathBuf) -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let root = root.clone();
            std::thread::spawn(move || respond(stream, &root));
        }
    });
    port
}

fn respond(mut stream: TcpStream, root: &Path) -> std::io::Result<()> {
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut request = String::new();
    reader.read_line(&mut request)?;
    let mut header = String::new();
    while reader.read_line(&mut header)? > 2 {
        header.clear();
    }
    let target = request.split_whitespace().nth(1).unwrap_or("/");
    let rel = target
        .split('?')
        .next()
        .unwrap_or("/")
        .trim_start_matches('/');
    let rel = if rel.is_empty() { "index.html" } else { rel };
    let body = (!rel.split('/').any(|c| c == ".."))
        .then(|| std::fs::read(root.join(rel)).ok())
        .flatten();
    let Some(body) = body else {
        return stream.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n");
    };
    // WebAssembly is compiled only when served as such.
    let kind = match rel.rsplit('.').next() {
        Some("html") => "text/html",
        Some("js") => "text/javascript",
        Some("json") => "application/json",
        Some("wasm") => "application/wasm",
        Some("png") => "image/png",
        Some("ttf") => "font/ttf",
        _ => "application/octet-stream",
    };
    write!(
        stream,
        "HTTP/1.1 200 OK\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    stream.write_all(&body)
}

/// A child in a process group of its own, the whole group killed when dropped: Chromium's
/// helper processes, the demo's slave and master.
struct Group(ChildGuard);

impl Group {
    fn spawn(name: &str, cmd: &mut Command) -> Self {
        Self(ChildGuard::spawn(name, cmd.process_group(0)).unwrap())
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        let pgid = self.0.id() as i32;
        // SAFETY: kill(2) has no memory effects; the group is our own child's.
        unsafe { libc::kill(-pgid, libc::SIGKILL) };
    }
}

/// `GET path` on a loopback port: the body. Chromium's DevTools answer HTTP/1.1 only, keep
/// the connection open, and build the URLs they list from the Host header.
fn http_get(port: u16, path: &str) -> std::io::Result<String> {
    let s = TcpStream::connect(("127.0.0.1", port))?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    write!(&s, "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n")?;
    let mut reader = BufReader::new(s);
    let mut length = 0;
    let mut line = String::new();
    while reader.read_line(&mut line)? > 2 {
        if let Some((k, v)) = line.split_once(':') {
            if k.eq_ignore_ascii_case("content-length") {
                length = v.trim().parse().unwrap_or(0);
            }
        }
        line.clear();
    }
    let mut body = vec![0; length];
    reader.read_exact(&mut body)?;
    Ok(String::from_utf8_lossy(&body).into_owned())
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A DevTools protocol session with one page.
struct Cdp {
    ws: Ws,
    id: u64,
}

impl Cdp {
    /// The first page of the browser whose DevTools listen on `port` (within 20 s).
    async fn connect(port: u16) -> Self {
        let deadline = Instant::now() + Duration::from_secs(20);
        let url = loop {
            let page = http_get(port, "/json/list").ok().and_then(|body| {
                let targets: Vec<Value> = serde_json::from_str(&body).ok()?;
                targets
                    .into_iter()
                    .find(|t| t["type"] == "page")
                    .and_then(|t| t["webSocketDebuggerUrl"].as_str().map(str::to_owned))
            });
            if let Some(url) = page {
                break url;
            }
            assert!(
                Instant::now() < deadline,
                "Chromium's DevTools never listed a page"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        let (ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        Self { ws, id: 0 }
    }

    /// Calls `method`, returns its result (events in between are dropped).
    async fn call(&mut self, method: &str, params: Value) -> Value {
        self.id += 1;
        let msg = json!({ "id": self.id, "method": method, "params": params });
        self.ws.send(Message::Text(msg.to_string())).await.unwrap();
        loop {
            let m = tokio::time::timeout(Duration::from_secs(60), self.ws.next())
                .await
                .unwrap_or_else(|_| panic!("{method}: no answer within 60 s"))
                .expect("the DevTools connection stays open")
                .unwrap();
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["id"] == self.id {
                    assert!(v.get("error").is_none(), "{method}: {}", v["error"]);
                    return v["result"].clone();
                }
            }
        }
    }

    /// A JavaScript expression's value.
    async fn eval(&mut self, expression: &str) -> Value {
        let r = self
            .call(
                "Runtime.evaluate",
                json!({ "expression": expression, "returnByValue": true }),
            )
            .await;
        r["result"]["value"].clone()
    }

    /// A PNG of the page.
    async fn screenshot(&mut self) -> Vec<u8> {
        let r = self
            .call("Page.captureScreenshot", json!({ "format": "png" }))
            .await;
        base64::engine::general_purpose::STANDARD
            .decode(r["data"].as_str().unwrap())
            .unwrap()
    }
}

/// The 3-D panel's canvas on the page, in CSS pixels: `[x, y, width, height]`, or null before
/// the app has laid out the shipped layout (its panel `3D!arm`).
const PANEL_RECT_JS: &str = r#"(() => {
  const c = document.querySelector('[data-testid^="panel-mouseenter-container 3D"] canvas');
  if (!c) return null;
  const r = c.getBoundingClientRect();
  return r.width > 0 && r.height > 0 ? [r.x, r.y, r.width, r.height] : null;
})()"#;

/// Pixels of the arm's red and of the force arrow's orange within `rect` of the PNG `png`,
/// and the pixels `rect` holds. The links are drawn in RGB (0.75, 0.12, 0.12) and the arrow in
/// (1.0, 0.55, 0.0) (`record/src/foxglove/scene.rs`), shaded by the panel's lights; nothing
/// else in the scene is that red but the frames' x axes (also drawn from the live view), and
/// nothing else is orange (the table's wood has far more blue). Red: bright, with green and
/// blue well under half of it. Orange: bright, green between a third and four fifths of red,
/// little blue.
fn pixels(png_bytes: &[u8], rect: [f64; 4]) -> (usize, usize, usize) {
    let mut decoder = png::Decoder::new(png_bytes);
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let (w, h) = (info.width as usize, info.height as usize);
    let x0 = (rect[0].ceil() as usize).min(w);
    let y0 = (rect[1].ceil() as usize).min(h);
    let x1 = ((rect[0] + rect[2]).floor() as usize).min(w);
    let y1 = ((rect[1] + rect[3]).floor() as usize).min(h);
    let (mut red, mut orange) = (0, 0);
    for y in y0..y1 {
        for x in x0..x1 {
            let p = &buf[(y * w + x) * channels..][..3];
            let (r, g, b) = (u32::from(p[0]), u32::from(p[1]), u32::from(p[2]));
            if r >= 90 && 2 * g < r && 2 * b < r {
                red += 1;
            } else if r >= 150 && 3 * g >= r && 5 * g <= 4 * r && 4 * b < r {
                orange += 1;
            }
        }
    }
    (red, orange, (x1 - x0) * (y1 - y0))
}

#[test]
fn issue_17_the_viewer_draws_the_arm_of_a_live_demo() {
    let found = which("chromium", &[])
        .or_else(|| which("chromium-browser", &[]))
        .ok_or_else(|| "is not on PATH".to_owned());
    let Some(chromium) = tool_or_skip("chromium", found, TEST) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let Some(site) = tool_or_skip("viewer", prepare_viewer(&dir.path().join("site")), TEST) else {
        return;
    };
    let lab = program("teleop-lab").unwrap();
    let http_port = serve(site);
    // The live view's port: nothing listens there until the demo starts; the viewer retries.
    let ws_port = free_tcp_port().unwrap();
    let debug_port = free_tcp_port().unwrap();
    let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));

    let started = Instant::now();
    let mut browser = Group::spawn(
        "chromium",
        Command::new(chromium)
            .args([
                "--headless",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
            ])
            // As root (CI) Chromium runs only without its sandbox; the pages are our own.
            .args([
                "--no-sandbox",
                "--no-first-run",
                "--no-default-browser-check",
            ])
            .args(["--hide-scrollbars", "--mute-audio"])
            .arg(format!("--window-size={WIDTH},{HEIGHT}"))
            .arg(format!("--remote-debugging-port={debug_port}"))
            .arg(format!(
                "--user-data-dir={}",
                dir.path().join("profile").display()
            ))
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(dir.path().join("chromium.log")).unwrap()),
    );
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut cdp = Cdp::connect(debug_port).await;
        cdp.call(
            "Emulation.setDeviceMetricsOverride",
            json!({ "width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": false }),
        )
        .await;
        let url = format!("http://127.0.0.1:{http_port}/?ws=ws://127.0.0.1:{ws_port}");
        cdp.call("Page.navigate", json!({ "url": url })).await;

        // The app up, with the layout's 3-D panel (the bundle is 54 MB of JavaScript): 6.4 to
        // 9.1 s measured; the deadlines here are generous, for software WebGL on a busy CI.
        let deadline = Instant::now() + Duration::from_secs(60);
        let rect = loop {
            let v = cdp.eval(PANEL_RECT_JS).await;
            if let Some(r) = v.as_array() {
                break [0, 1, 2, 3].map(|i| r[i].as_f64().unwrap());
            }
            let err = cdp
                .eval("document.getElementById('viewer-error')?.textContent ?? null")
                .await;
            assert!(err.is_null(), "the viewer failed: {err}");
            assert!(Instant::now() < deadline, "no 3-D panel within 60 s");
            tokio::time::sleep(Duration::from_millis(250)).await;
        };
        let app_s = started.elapsed().as_secs_f64();
        // A few frames of the empty scene (the grid), then the screenshot without a live view.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let before = cdp.screenshot().await;
        std::fs::write(shots.join("live-view-before.png"), &before).unwrap();
        let (red_before, orange_before, panel_px) = pixels(&before, rect);
        eprintln!(
            "viewer up with its 3-D panel {rect:?} after {app_s:.1} s; without a live view: \
             {red_before} red and {orange_before} orange pixels of {panel_px}"
        );

        // The demo with its live view on the port the viewer keeps trying; its operator
        // starts when the viewer connects.
        let demo_started = Instant::now();
        let mut demo = Group::spawn(
            "teleop-lab demo",
            Command::new(&lab)
                // The contact script: the arm pressed into the table for 20 s, a steady
                // force of about 0.9 N for the arrow (experiment A's is under 0.1 N most of
                // its 10 s, a few pixels).
                .args(["demo", "--view", "--script", "contact", "--seconds", "30"])
                .args(["--view-wait-s", "60"])
                .args(["--foxglove", &format!("127.0.0.1:{ws_port}")])
                .arg("--out")
                .arg(dir.path().join("demo"))
                // The sibling programs come from this build; no nested cargo build.
                .env_remove("CARGO")
                .env("RUST_LOG", "warn")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(File::create(dir.path().join("demo.log")).unwrap()),
        );
        // The viewer opens with its sidebars closed (the shipped index.html), so the sign of
        // its connection is the arm in the 3-D panel. The operator starts as the viewer
        // connects, engages, and from 2 s on presses the arm into the table: screenshots
        // every half second from the first drawing of the arm until 4 s have passed and the
        // force arrow shows (or until the demo ends); the one with the most orange is kept.
        let mut connected = None;
        let mut slowest_shot = Duration::ZERO;
        let mut best: Option<(Vec<u8>, usize, usize)> = None;
        loop {
            let asked = Instant::now();
            let shot = cdp.screenshot().await;
            slowest_shot = slowest_shot.max(asked.elapsed());
            let (red, orange, _) = pixels(&shot, rect);
            if red > panel_px / 100 {
                let since = *connected.get_or_insert_with(Instant::now);
                if best.as_ref().is_none_or(|b| orange > b.2) {
                    best = Some((shot, red, orange));
                }
                let enough = best.as_ref().is_some_and(|b| b.2 >= MIN_ORANGE_PIXELS);
                // A screenshot of software WebGL takes up to 8 s on a loaded machine: the
                // session's end, not a fixed time, is the last chance.
                if since.elapsed() >= Duration::from_secs(4) && enough || !demo.0.running() {
                    break;
                }
            } else {
                assert!(
                    demo_started.elapsed() < Duration::from_secs(90) && demo.0.running(),
                    "the 3-D panel did not draw the arm before the demo ended or within 90 s \
                     of its start ({red} red pixels); demo log: {}",
                    std::fs::read_to_string(dir.path().join("demo.log")).unwrap_or_default()
                );
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        let connected = connected.expect("the arm was drawn");
        let arm_s = (connected - demo_started).as_secs_f64();
        let (shot, red, orange) = best.expect("a screenshot with the arm");
        let path = shots.join("live-view-screenshot.png");
        std::fs::write(&path, &shot).unwrap();
        eprintln!(
            "the viewer drew the arm {arm_s:.1} s after the demo started; kept: {red} red and \
             {orange} orange pixels of {panel_px} (the slowest screenshot took {:.1} s); \
             screenshot: {}",
            slowest_shot.as_secs_f64(),
            path.display()
        );
        // Measured: no red pixel at all without a live view; with it, 12,700 to 13,800 (3.7 to
        // 4 % of the panel) in five runs. The bounds: a few stray pixels before, and half the
        // arm after (with the links hidden, the frames' red axes alone gave 922).
        assert!(
            red_before <= 100,
            "{red_before} red pixels without a live view"
        );
        assert!(red >= 6_000, "only {red} red pixels of the arm");
        // The force arrow (orange, 0.25 m/N from the end-effector sphere's surface).
        assert!(
            orange >= MIN_ORANGE_PIXELS,
            "only {orange} orange pixels of the force arrow in the 3-D panel (a screenshot took \
             up to {:.1} s: on a machine that slow the 20 s the arm is pressed into the table \
             may pass between two)",
            slowest_shot.as_secs_f64()
        );
        let status = demo.0.wait_timeout(Duration::from_secs(60)).unwrap();
        assert!(status.is_some_and(|s| s.success()), "demo: {status:?}");
        eprintln!(
            "the demo ended {:.1} s after it started",
            demo_started.elapsed().as_secs_f64()
        );
        // An orderly close, so that Chromium ends its own helpers (the connection drops
        // before any answer).
        let close = json!({ "id": 0, "method": "Browser.close" });
        let _ = cdp.ws.send(Message::Text(close.to_string())).await;
    });
    let closed = browser.0.wait_timeout(Duration::from_secs(10)).unwrap();
    assert!(closed.is_some(), "Chromium did not close within 10 s");
    eprintln!("{:.1} s in all", started.elapsed().as_secs_f64());
}
