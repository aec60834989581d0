//! `teleop-lab bench fleet`: what one zenohd costs as sessions are added, and what a mesh of
//! two routers (the robot's site and the operator's) costs against one.
//!
//! Each row runs `n` sessions at once through one router on loopback TCP: up to
//! `--programs` (default 4: two robots × two arms) real `teleop-slave` + `teleop-master`
//! pairs, and beyond them lightweight generated sessions (`generator`) that keep the router's
//! load — commands at 1 kHz, states at 500 Hz, the programs' message sizes and QoS — without
//! the programs' loops. A row reports the command age at the slave (p50 / p99 per session;
//! the row's p99 is its worst session's), how much it adds to the direct peer-to-peer pair's
//! (the same programs with no router), command and state loss, and the router's CPU and
//! memory over the measured window, next to the whole machine's busy share: on a small
//! machine everything shares its cores, and that column says when the machine, not the
//! router, is the limit.
//!
//! The mesh rows put the lab's user-space emulator (`crate::netem`, delay and jitter on TCP)
//! between the sites: once with one router at the robot's site and the masters reaching it
//! across the WAN, once with a router at each site and only the router-to-router link across
//! it. Traffic stays on 127.0.0.0/8; no access control or TLS, which `deploy_tls.rs` and
//! `policy.rs` test: this measures routing.

mod generator;
mod pairs;
mod router;

pub use router::RouterCost;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context as _;
use serde::Serialize;
use teleop_protocol::keys::KeySpace;

use crate::link_model::Impairment;
use crate::netem::{ProxyConfig, TcpProxy};
use crate::programs::{build_siblings, free_tcp_port};
use generator::{GenResult, GenWiring, Generator};
use pairs::{Pair, PairResult, Wiring};
use router::{client_config, Router, Window};

/// The most real pairs a row runs: two Baxters, both arms.
pub const MAX_PROGRAMS: usize = 4;

/// Arguments of `teleop-lab bench fleet`.
#[derive(Debug, clap::Args)]
pub struct FleetArgs {
    /// Session counts, one row each.
    #[arg(long, value_delimiter = ',', default_value = "1,2,5,10,25")]
    pub sessions: Vec<usize>,
    /// Real program pairs per row (at most 4); generated sessions make up the rest.
    #[arg(long, default_value_t = MAX_PROGRAMS)]
    pub programs: usize,
    /// Measured seconds per row (after the warm-up).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Unmeasured seconds first (sessions open, handshakes, engagement).
    #[arg(long, default_value_t = 3.0)]
    pub warmup_s: f64,
    /// The generated sessions' command rate (the master's default).
    #[arg(long, default_value_t = 1000.0)]
    pub command_rate_hz: f64,
    /// The generated sessions' state rate (the slave's default control rate).
    #[arg(long, default_value_t = 500.0)]
    pub state_rate_hz: f64,
    /// Skip the mesh rows.
    #[arg(long)]
    pub no_mesh: bool,
    /// Real pairs in each mesh row.
    #[arg(long, default_value_t = 2)]
    pub mesh_sessions: usize,
    /// The emulated WAN's one-way delay between the sites, ms.
    #[arg(long, default_value_t = 10.0)]
    pub wan_delay_ms: f64,
    /// Its jitter, ms.
    #[arg(long, default_value_t = 1.0)]
    pub wan_jitter_ms: f64,
    /// zenohd (default: `TELEOP_ZENOHD`, else `zenohd` on PATH or in cargo's bin folder).
    #[arg(long)]
    pub zenohd: Option<PathBuf>,
    /// Write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One session's figures.
#[derive(Debug, Clone, Serialize)]
pub struct SessionFigures {
    /// `program` (a real pair) or `generator`.
    pub kind: &'static str,
    /// Its robot and arm in the key space.
    pub robot: String,
    /// Its arm.
    pub arm: String,
    /// Command age at the slave, median, ms.
    pub command_age_p50_ms: f64,
    /// Command age at the slave, 99th percentile, ms.
    pub command_age_p99_ms: f64,
    /// Commands sent.
    pub commands_sent: u64,
    /// Share of commands lost (generated sessions: counted at both ends; real pairs: not
    /// measured, `null`).
    pub command_loss: Option<f64>,
    /// Share of states lost.
    pub state_loss: f64,
}

/// One row: a setup at a session count.
#[derive(Debug, Clone, Serialize)]
pub struct FleetRow {
    /// `direct`, `one router`, `WAN: one router`, `WAN: two routers`.
    pub setup: String,
    /// Sessions at once.
    pub sessions: usize,
    /// Of which real program pairs.
    pub programs: usize,
    /// Of which generated.
    pub generated: usize,
    /// The median of the sessions' p50 command ages, ms.
    pub command_age_p50_ms: f64,
    /// The worst session's p99 command age, ms.
    pub command_age_p99_ms: f64,
    /// The real pairs' worst p99, ms (the figure the direct row is measured by).
    pub program_command_age_p99_ms: Option<f64>,
    /// The generated sessions' worst p99, ms.
    pub generator_command_age_p99_ms: Option<f64>,
    /// `program_command_age_p99_ms` minus the direct row's, ms.
    pub added_p99_over_direct_ms: Option<f64>,
    /// `generator_command_age_p99_ms` minus the direct row's, ms.
    pub generator_added_p99_over_direct_ms: Option<f64>,
    /// Commands lost over all generated sessions.
    pub command_loss: Option<f64>,
    /// States lost over all sessions.
    pub state_loss: f64,
    /// The routers' cost over the measured window (`None` for direct).
    pub cost: Option<RouterCost>,
    /// Every session.
    pub per_session: Vec<SessionFigures>,
}

/// The emulated WAN of the mesh rows.
#[derive(Debug, Clone, Serialize)]
pub struct Wan {
    /// One-way delay, ms.
    pub delay_ms: f64,
    /// Jitter, ms.
    pub jitter_ms: f64,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct FleetReport {
    /// Measured seconds per row.
    pub seconds: f64,
    /// The generated sessions' rates.
    pub command_rate_hz: f64,
    /// The generated sessions' state rate.
    pub state_rate_hz: f64,
    /// The machine's CPUs.
    pub cpus: usize,
    /// One real pair peer to peer.
    pub direct: FleetRow,
    /// Through one router, per session count.
    pub rows: Vec<FleetRow>,
    /// The mesh rows (empty with `--no-mesh`).
    pub mesh: Vec<FleetRow>,
    /// Their WAN.
    pub wan: Wan,
}

/// The zenohd to run.
fn find_zenohd(given: Option<PathBuf>) -> anyhow::Result<PathBuf> {
    if let Some(p) = given.or_else(|| std::env::var_os("TELEOP_ZENOHD").map(PathBuf::from)) {
        return Ok(p);
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    let mut dirs: Vec<PathBuf> = std::env::split_paths(&path).collect();
    if let Some(home) = std::env::var_os("HOME") {
        dirs.push(PathBuf::from(home).join(".cargo/bin"));
    }
    dirs.into_iter()
        .map(|d| d.join("zenohd"))
        .find(|p| p.is_file())
        .context("zenohd is not on PATH nor in ~/.cargo/bin (bash .ci/setup installs it; or --zenohd FILE)")
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn max_of(v: impl Iterator<Item = f64>) -> Option<f64> {
    v.fold(None, |m, x| Some(m.map_or(x, |m: f64| m.max(x))))
}

/// The row's figures from its sessions.
fn row(
    setup: &str,
    pairs: Vec<PairResult>,
    gens: Vec<GenResult>,
    cost: Option<RouterCost>,
    direct: Option<&FleetRow>,
) -> FleetRow {
    let mut per_session: Vec<SessionFigures> = pairs
        .iter()
        .map(|p| SessionFigures {
            kind: "program",
            robot: p.robot.clone(),
            arm: p.arm.clone(),
            command_age_p50_ms: p.command_age_p50_ms,
            command_age_p99_ms: p.command_age_p99_ms,
            commands_sent: p.commands_sent,
            command_loss: None,
            state_loss: p.states_lost as f64 / (p.states_received + p.states_lost).max(1) as f64,
        })
        .collect();
    per_session.extend(gens.iter().map(|g| SessionFigures {
        kind: "generator",
        robot: g.robot.clone(),
        arm: g.arm.clone(),
        command_age_p50_ms: g.command_age_p50_ms,
        command_age_p99_ms: g.command_age_p99_ms,
        commands_sent: g.commands_sent,
        command_loss: Some(
            1.0 - g.commands_received.min(g.commands_sent) as f64 / g.commands_sent.max(1) as f64,
        ),
        state_loss: 1.0 - g.states_received.min(g.states_sent) as f64 / g.states_sent.max(1) as f64,
    }));
    let program_p99 = max_of(pairs.iter().map(|p| p.command_age_p99_ms));
    let generator_p99 = max_of(gens.iter().map(|g| g.command_age_p99_ms));
    let (sent, received) = gens.iter().fold((0u64, 0u64), |(s, r), g| {
        (
            s + g.commands_sent,
            r + g.commands_received.min(g.commands_sent),
        )
    });
    let states_lost: f64 = pairs.iter().map(|p| p.states_lost as f64).sum::<f64>()
        + gens
            .iter()
            .map(|g| g.states_sent.saturating_sub(g.states_received) as f64)
            .sum::<f64>();
    let states_all: f64 = pairs
        .iter()
        .map(|p| (p.states_received + p.states_lost) as f64)
        .sum::<f64>()
        + gens.iter().map(|g| g.states_sent as f64).sum::<f64>();
    FleetRow {
        setup: setup.to_owned(),
        sessions: pairs.len() + gens.len(),
        programs: pairs.len(),
        generated: gens.len(),
        command_age_p50_ms: median(per_session.iter().map(|s| s.command_age_p50_ms).collect()),
        command_age_p99_ms: max_of(per_session.iter().map(|s| s.command_age_p99_ms))
            .unwrap_or(f64::NAN),
        program_command_age_p99_ms: program_p99,
        generator_command_age_p99_ms: generator_p99,
        added_p99_over_direct_ms: program_p99
            .zip(direct.and_then(|d| d.program_command_age_p99_ms))
            .map(|(a, d)| a - d),
        generator_added_p99_over_direct_ms: generator_p99
            .zip(direct.and_then(|d| d.generator_command_age_p99_ms))
            .map(|(a, d)| a - d),
        command_loss: (sent > 0).then(|| 1.0 - received as f64 / sent as f64),
        state_loss: if states_all > 0.0 {
            states_lost / states_all
        } else {
            0.0
        },
        cost,
        per_session,
    }
}

/// The key spaces of the real pairs (`fleet0/left`, `fleet0/right`, `fleet1/left`, …) and of
/// the generated sessions (`gen<i>/left`).
fn real_arm(i: usize) -> (String, &'static str) {
    (
        format!("fleet{}", i / 2),
        if i.is_multiple_of(2) { "left" } else { "right" },
    )
}

/// Settings every row shares.
struct Run<'a> {
    args: &'a FleetArgs,
    zenohd: &'a Path,
    dir: &'a Path,
}

impl Run<'_> {
    /// Runs `programs` real pairs (wired by `wiring(i)`) and `generated` sessions on the
    /// router endpoint `gen_endpoint`, measuring the routers `pids` over the window.
    fn sessions(
        &self,
        programs: usize,
        wiring: &dyn Fn(usize) -> anyhow::Result<Wiring>,
        generated: usize,
        gen_wiring: Option<GenWiring>,
        pids: &[u32],
    ) -> anyhow::Result<(Vec<PairResult>, Vec<GenResult>, Option<RouterCost>)> {
        let a = self.args;
        let generator = match (generated, gen_wiring) {
            (0, _) | (_, None) => None,
            (n, Some(wiring)) => Some(Generator::start(
                &wiring,
                (0..n)
                    .map(|i| KeySpace::new(&format!("gen{i}"), "left"))
                    .collect::<Result<_, _>>()?,
            )?),
        };
        let run_s = a.warmup_s + a.seconds;
        let pairs = (0..programs)
            .map(|i| {
                let (robot, arm) = real_arm(i);
                Pair::start(self.dir, &robot, arm, &wiring(i)?, run_s)
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let pids_w = pids.to_vec();
        let warmup = Duration::from_secs_f64(a.warmup_s);
        let window = std::thread::spawn(move || {
            std::thread::sleep(warmup);
            if pids_w.is_empty() {
                Ok(None)
            } else {
                Window::open(&pids_w).map(Some)
            }
        });
        let gens = match &generator {
            Some(g) => g.run(a.seconds, a.warmup_s, a.command_rate_hz, a.state_rate_hz),
            None => {
                std::thread::sleep(Duration::from_secs_f64(run_s));
                Vec::new()
            }
        };
        let window = window
            .join()
            .map_err(|_| anyhow::anyhow!("the window thread panicked"))??;
        let cost = window.map(|w| w.close(pids)).transpose()?;
        drop(generator);
        let pairs = pairs
            .into_iter()
            .map(|p| p.finish(self.dir, Duration::from_secs(60)))
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok((pairs, gens, cost))
    }

    fn direct(&self) -> anyhow::Result<FleetRow> {
        let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
        // One real pair and one generated session, each peer to peer: the references of the
        // routed rows' two kinds of sessions.
        let (pairs, gens, _) = self.sessions(
            1,
            &|_| {
                Ok(Wiring::Direct {
                    endpoint: endpoint.clone(),
                })
            },
            1,
            Some(GenWiring::Direct),
            &[],
        )?;
        Ok(row("direct", pairs, gens, None, None))
    }

    fn one_router(&self, n: usize, direct: &FleetRow) -> anyhow::Result<FleetRow> {
        let r = Router::start(self.zenohd, self.dir, &format!("zenohd-{n}"), &[])?;
        let cfg = client_config(self.dir, &format!("client-{n}"), &r.endpoint)?;
        let programs = n.min(self.args.programs.min(MAX_PROGRAMS));
        let result = self.sessions(
            programs,
            &|_| {
                Ok(Wiring::Routed {
                    slave: cfg.clone(),
                    master: cfg.clone(),
                })
            },
            n - programs,
            Some(GenWiring::Router(r.endpoint.clone())),
            &[r.pid()],
        );
        r.stop();
        let (pairs, gens, cost) = result?;
        Ok(row("one router", pairs, gens, cost, Some(direct)))
    }

    /// The WAN between the sites: a TCP proxy in front of `upstream_port`.
    fn wan(&self, upstream_port: u16) -> anyhow::Result<TcpProxy> {
        let a = self.args;
        let imp = Impairment::delay(a.wan_delay_ms * 1e-3, a.wan_jitter_ms * 1e-3);
        Ok(TcpProxy::start(ProxyConfig {
            listen: "127.0.0.1:0".parse()?,
            upstream: format!("127.0.0.1:{upstream_port}").parse()?,
            forward: imp.clone(),
            backward: imp,
            seed: 28,
            max_duration: Duration::from_secs_f64(a.warmup_s + a.seconds + 120.0),
            tcp_retransmit_s: 0.2,
        })?)
    }

    fn mesh(&self, two_routers: bool, direct: &FleetRow) -> anyhow::Result<FleetRow> {
        let n = self.args.mesh_sessions.min(MAX_PROGRAMS);
        let robot = Router::start(self.zenohd, self.dir, "zenohd-robot-site", &[])?;
        let slave_cfg = client_config(self.dir, "client-robot-site", &robot.endpoint)?;
        let wan = self.wan(robot.port)?;
        let across = format!("tcp/{}", wan.local_addr());
        let operator = if two_routers {
            Some(Router::start(
                self.zenohd,
                self.dir,
                "zenohd-operator-site",
                std::slice::from_ref(&across),
            )?)
        } else {
            None
        };
        let master_endpoint = operator
            .as_ref()
            .map_or(across.clone(), |o| o.endpoint.clone());
        let master_cfg = client_config(self.dir, "client-operator-site", &master_endpoint)?;
        let mut pids = vec![robot.pid()];
        pids.extend(operator.as_ref().map(Router::pid));
        let result = self.sessions(
            n,
            &|_| {
                Ok(Wiring::Routed {
                    slave: slave_cfg.clone(),
                    master: master_cfg.clone(),
                })
            },
            0,
            None,
            &pids,
        );
        robot.stop();
        if let Some(o) = operator {
            o.stop();
        }
        drop(wan);
        let (pairs, gens, cost) = result?;
        let setup = if two_routers {
            "WAN: two routers"
        } else {
            "WAN: one router"
        };
        Ok(row(setup, pairs, gens, cost, Some(direct)))
    }
}

/// Runs the benchmark and returns its report.
pub fn measure(args: &FleetArgs) -> anyhow::Result<FleetReport> {
    anyhow::ensure!(
        args.seconds > 0.0 && args.warmup_s >= 0.0,
        "--seconds must be positive"
    );
    anyhow::ensure!(
        !args.sessions.is_empty() && !args.sessions.contains(&0),
        "--sessions: counts of at least 1"
    );
    anyhow::ensure!(
        args.command_rate_hz > 0.0
            && args.state_rate_hz > 0.0
            && args.state_rate_hz <= args.command_rate_hz,
        "rates must be positive, the state rate at most the command rate"
    );
    let zenohd = find_zenohd(args.zenohd.clone())?;
    build_siblings(&["teleop-slave", "teleop-master"], !cfg!(debug_assertions))?;
    let dir = tempdir()?;
    let run = Run {
        args,
        zenohd: &zenohd,
        dir: &dir,
    };
    let result = (|| {
        eprintln!("direct: one pair peer to peer");
        let direct = run.direct()?;
        let mut rows = Vec::new();
        for &n in &args.sessions {
            eprintln!("one router: {n} session(s)");
            let r = run.one_router(n, &direct)?;
            eprintln!("  {}", line(&r));
            rows.push(r);
        }
        let mut mesh = Vec::new();
        if !args.no_mesh {
            for two in [false, true] {
                eprintln!(
                    "WAN: {} router(s), {} session(s)",
                    if two { 2 } else { 1 },
                    args.mesh_sessions
                );
                let r = run.mesh(two, &direct)?;
                eprintln!("  {}", line(&r));
                mesh.push(r);
            }
        }
        anyhow::Ok(FleetReport {
            seconds: args.seconds,
            command_rate_hz: args.command_rate_hz,
            state_rate_hz: args.state_rate_hz,
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            direct,
            rows,
            mesh,
            wan: Wan {
                delay_ms: args.wan_delay_ms,
                jitter_ms: args.wan_jitter_ms,
            },
        })
    })();
    if result.is_ok() {
        let _ = std::fs::remove_dir_all(&dir);
    } else {
        eprintln!("the run's files are kept in {}", dir.display());
    }
    result
}

fn tempdir() -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("teleop-bench-fleet-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

/// A row as one line of text.
pub fn line(r: &FleetRow) -> String {
    let cost = r.cost.as_ref().map_or(String::from("-"), |c| {
        format!(
            "router CPU {} %, RSS {} MiB, machine {:.0} %",
            c.cpu_percent
                .iter()
                .map(|x| format!("{x:.1}"))
                .collect::<Vec<_>>()
                .join("+"),
            c.rss_mib
                .iter()
                .map(|x| format!("{x:.1}"))
                .collect::<Vec<_>>()
                .join("+"),
            c.machine_busy_percent
        )
    });
    format!(
        "{:<17} {:>3} sessions ({} programs): command age p50 {:.3} ms, p99 {:.3} ms (programs {}, {} over direct; generated {}, {} over direct), command loss {}, state loss {:.4}; {cost}",
        r.setup,
        r.sessions,
        r.programs,
        r.command_age_p50_ms,
        r.command_age_p99_ms,
        r.program_command_age_p99_ms.map_or("-".into(), |x| format!("{x:.3}")),
        r.added_p99_over_direct_ms.map_or("-".into(), |x| format!("{x:+.3}")),
        r.generator_command_age_p99_ms.map_or("-".into(), |x| format!("{x:.3}")),
        r.generator_added_p99_over_direct_ms.map_or("-".into(), |x| format!("{x:+.3}")),
        r.command_loss.map_or("-".into(), |x| format!("{x:.4}")),
        r.state_loss,
    )
}

/// Runs `teleop-lab bench fleet`.
pub fn run(args: FleetArgs) -> anyhow::Result<()> {
    let report = measure(&args)?;
    println!("{}", line(&report.direct));
    for r in report.rows.iter().chain(&report.mesh) {
        println!("{}", line(r));
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
