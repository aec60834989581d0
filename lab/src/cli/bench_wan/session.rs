//! The master side of a row: the impairing proxy between the programs, and a real
//! `teleop-master` running experiment A's operator through it, read back from its summary.

use crate::link_model::Impairment;
use crate::netem::{ProxyConfig, TcpProxy, UdpProxy};
use crate::programs::{program, ChildGuard};
use anyhow::Context;
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use super::expected::emulated_command_age_ms;
use super::rows::{SessionRow, WanScenario, COMMAND_RATE_HZ, SLAVE_RATE_HZ};
use super::slave::Transport;

/// A running proxy of either kind.
pub(super) struct RunningProxy {
    pub(super) addr: SocketAddr,
    _udp: Option<UdpProxy>,
    _tcp: Option<TcpProxy>,
}

pub(super) fn start_proxy(
    transport: &Transport,
    impairment: &Impairment,
    max_s: f64,
) -> anyhow::Result<RunningProxy> {
    let cfg = ProxyConfig {
        listen: "127.0.0.1:0".parse()?,
        upstream: transport.upstream,
        forward: impairment.clone(),
        backward: impairment.clone(),
        seed: 3,
        max_duration: Duration::from_secs_f64(max_s),
        tcp_retransmit_s: 0.2,
    };
    Ok(if transport.datagrams {
        let p = UdpProxy::start(cfg)?;
        RunningProxy {
            addr: p.local_addr(),
            _udp: Some(p),
            _tcp: None,
        }
    } else {
        let p = TcpProxy::start(cfg)?;
        RunningProxy {
            addr: p.local_addr(),
            _udp: None,
            _tcp: Some(p),
        }
    })
}

/// Runs a real `teleop-master` with experiment A's operator through `endpoint` and reads its
/// summary.
pub(super) fn master_session(
    endpoint: &str,
    zenoh_config: Option<&Path>,
    sc: &WanScenario,
    realtime: bool,
) -> anyhow::Result<SessionRow> {
    let summary_path = std::env::temp_dir().join(format!(
        "teleop-bench-wan-summary-{}.json",
        std::process::id()
    ));
    let _ = std::fs::remove_file(&summary_path);
    let mut cmd = Command::new(program("teleop-master")?);
    cmd.args([
        "run",
        "--device",
        "sim",
        "--script",
        "experiment-a",
        "--quiet",
    ])
    .args(["--connect", endpoint])
    .arg("--summary-json")
    .arg(&summary_path);
    if let Some(c) = zenoh_config {
        cmd.arg("--zenoh-config").arg(c);
    }
    if realtime {
        cmd.arg("--realtime");
    }
    let mut master = ChildGuard::spawn(
        "teleop-master",
        cmd.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )?;
    let status = master
        .wait_timeout(Duration::from_secs(90))?
        .context("the master did not finish experiment A within 90 s")?;
    let mut stderr = String::new();
    if let Some(mut e) = master.child_mut().stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    // A blackout may end the session with an error (the slave was lost); the summary is still
    // written and is what we report.
    let text = std::fs::read_to_string(&summary_path).with_context(|| {
        format!("the master wrote no summary (exit {status}); its stderr:\n{stderr}")
    })?;
    let _ = std::fs::remove_file(&summary_path);
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let hist = |key: &str| -> anyhow::Result<[f64; 3]> {
        let h = &v[key];
        let f = |k: &str| {
            h[k].as_f64()
                .with_context(|| format!("summary field {key}.{k} missing"))
        };
        Ok([
            f("p50_us")? * 1e-3,
            f("p99_us")? * 1e-3,
            f("max_us")? * 1e-3,
        ])
    };
    let run_s = v["seconds"]
        .as_f64()
        .filter(|s| *s > 0.0)
        .context("summary field seconds missing")?;
    let commands_sent = v["commands_sent"]
        .as_f64()
        .context("summary field commands_sent missing")?;
    let sent = v["states_received"].as_f64().unwrap_or(0.0);
    let lost = v["states_lost"].as_f64().unwrap_or(0.0);
    let imp = &sc.impairment;
    Ok(SessionRow {
        command_age_ms: hist("command_age")?,
        command_age_bound_ms: (imp.delay_s + imp.jitter_s) * 1e3 + 2e3 / COMMAND_RATE_HZ,
        command_age_emulated_ms: emulated_command_age_ms(imp, COMMAND_RATE_HZ, SLAVE_RATE_HZ)?,
        state_age_ms: hist("state_age")?,
        clock_offset_ms: v["clock_offset_ns"].as_f64().map(|ns| ns * 1e-6),
        tracking_mm: [
            v["totals"]["max_tracking_error_m"]
                .as_f64()
                .unwrap_or(f64::NAN)
                * 1e3,
            v["totals"]["rms_tracking_error_m"]
                .as_f64()
                .unwrap_or(f64::NAN)
                * 1e3,
        ],
        engaged_s: v["totals"]["engaged_ticks"]
            .as_f64()
            .context("summary field totals.engaged_ticks missing")?
            * v["loop_timing"]["nominal_period_us"]
                .as_f64()
                .context("summary field loop_timing.nominal_period_us missing")?
            * 1e-6,
        state_loss: if sent + lost > 0.0 {
            lost / (sent + lost)
        } else {
            0.0
        },
        packets_per_s_m2s: commands_sent / run_s,
        packets_per_s_s2m: sent / run_s,
        slave_fault: None,
        slave_tick_max_ms: None,
    })
}
