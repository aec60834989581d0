//! The datagram proxy: one listening socket facing the connecting side, one socket per client
//! facing upstream, so that each client keeps its own flow as it would on a real path.

use super::{io, ns_since, NetemError, ProxyConfig, ProxyCounters, Scheduler};
use crate::link_model::{Fate, Impairer};
use std::collections::HashMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const POLL: Duration = Duration::from_millis(20);
const MAX_DATAGRAM: usize = 65_536;

/// A running UDP proxy. Stops when dropped or at its deadline.
#[derive(Debug)]
pub struct UdpProxy {
    local: SocketAddr,
    counters: ProxyCounters,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl UdpProxy {
    /// Binds `config.listen` and starts forwarding.
    pub fn start(config: ProxyConfig) -> Result<Self, NetemError> {
        config.validate()?;
        let origin = Instant::now();
        let deadline = origin + config.max_duration;
        let listen = Arc::new(
            UdpSocket::bind(config.listen).map_err(io(format!("bind udp {}", config.listen)))?,
        );
        listen
            .set_read_timeout(Some(POLL))
            .map_err(io("set read timeout"))?;
        let local = listen.local_addr().map_err(io("local address"))?;
        let counters = ProxyCounters::default();
        let stop = Arc::new(AtomicBool::new(false));

        let back_sock = listen.try_clone().map_err(io("clone socket"))?;
        let back_counters = counters.backward.clone();
        let backward = Arc::new(
            Scheduler::start(
                "netem-udp-back",
                origin,
                move |(to, buf): (SocketAddr, Vec<u8>)| {
                    if back_sock.send_to(&buf, to).is_ok() {
                        back_counters.delivered.fetch_add(1, Ordering::Relaxed);
                        back_counters
                            .bytes
                            .fetch_add(buf.len() as u64, Ordering::Relaxed);
                    }
                },
            )
            .map_err(io("start scheduler"))?,
        );
        let fwd_counters = counters.forward.clone();
        let forward = Arc::new(
            Scheduler::start(
                "netem-udp-fwd",
                origin,
                move |(sock, buf): (Arc<UdpSocket>, Vec<u8>)| {
                    if sock.send(&buf).is_ok() {
                        fwd_counters.delivered.fetch_add(1, Ordering::Relaxed);
                        fwd_counters
                            .bytes
                            .fetch_add(buf.len() as u64, Ordering::Relaxed);
                    }
                },
            )
            .map_err(io("start scheduler"))?,
        );

        let mut fwd_imp =
            Impairer::new(config.forward.clone(), config.seed, 0).map_err(|source| {
                NetemError::Impairment {
                    direction: "forward",
                    source,
                }
            })?;
        let (stop2, counters2) = (stop.clone(), counters.clone());
        let accept = std::thread::Builder::new()
            .name("netem-udp-in".into())
            .spawn(move || {
                let mut clients: HashMap<SocketAddr, Arc<UdpSocket>> = HashMap::new();
                let mut readers: Vec<JoinHandle<()>> = Vec::new();
                let mut buf = vec![0u8; MAX_DATAGRAM];
                while !stop2.load(Ordering::Acquire) && Instant::now() < deadline {
                    let Ok((n, from)) = listen.recv_from(&mut buf) else {
                        continue;
                    };
                    counters2.forward.received.fetch_add(1, Ordering::Relaxed);
                    let sock = match clients.get(&from) {
                        Some(s) => s.clone(),
                        None => match client_socket(
                            &config,
                            from,
                            ClientCtx {
                                origin,
                                deadline,
                                listen: listen.clone(),
                                backward: backward.clone(),
                                counters: counters2.clone(),
                                stop: stop2.clone(),
                                seed: config.seed.wrapping_add(1 + clients.len() as u64),
                            },
                        ) {
                            Ok((s, h)) => {
                                readers.push(h);
                                clients.insert(from, s.clone());
                                s
                            }
                            Err(e) => {
                                tracing::warn!(error = %e, "netem: cannot open an upstream socket");
                                continue;
                            }
                        },
                    };
                    release(
                        &mut fwd_imp,
                        origin,
                        &forward,
                        &counters2.forward,
                        buf[..n].to_vec(),
                        |payload| (sock.clone(), payload),
                        |(s, p)| {
                            if s.send(&p).is_ok() {
                                counters2.forward.delivered.fetch_add(1, Ordering::Relaxed);
                                counters2
                                    .forward
                                    .bytes
                                    .fetch_add(p.len() as u64, Ordering::Relaxed);
                            }
                        },
                    );
                }
                stop2.store(true, Ordering::Release);
                for h in readers {
                    let _ = h.join();
                }
            })
            .map_err(io("spawn"))?;
        Ok(Self {
            local,
            counters,
            stop,
            threads: vec![accept],
        })
    }

    /// The address clients connect to.
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// Live counters.
    pub fn counters(&self) -> &ProxyCounters {
        &self.counters
    }
}

impl Drop for UdpProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        for h in self.threads.drain(..) {
            let _ = h.join();
        }
    }
}

/// Decides a packet's fate and either sends it now (when due already: no scheduler hop, so
/// a zero-delay proxy adds only the socket round) or queues it.
fn release<P: Send + 'static>(
    imp: &mut Impairer,
    origin: Instant,
    scheduler: &Scheduler<P>,
    counters: &super::DirectionCounters,
    payload: Vec<u8>,
    wrap: impl Fn(Vec<u8>) -> P,
    send_now: impl Fn(P),
) {
    let now_ns = ns_since(origin);
    match imp.decide(now_ns, payload.len()) {
        Fate::Lost => {
            counters.lost.fetch_add(1, Ordering::Relaxed);
        }
        Fate::Deliver { at_ns, copies } => {
            for _ in 0..copies {
                let p = wrap(payload.clone());
                if at_ns <= now_ns {
                    send_now(p);
                } else {
                    scheduler.push(at_ns, p);
                }
            }
        }
    }
}

struct ClientCtx {
    origin: Instant,
    deadline: Instant,
    listen: Arc<UdpSocket>,
    backward: Arc<Scheduler<(SocketAddr, Vec<u8>)>>,
    counters: ProxyCounters,
    stop: Arc<AtomicBool>,
    seed: u64,
}

/// Opens the upstream-facing socket of a new client and starts its backward reader.
fn client_socket(
    config: &ProxyConfig,
    client: SocketAddr,
    ctx: ClientCtx,
) -> Result<(Arc<UdpSocket>, JoinHandle<()>), NetemError> {
    let bind: SocketAddr = if config.upstream.is_ipv4() {
        "127.0.0.1:0".parse().expect("literal")
    } else {
        "[::1]:0".parse().expect("literal")
    };
    let sock = UdpSocket::bind(bind).map_err(io("bind upstream-facing socket"))?;
    sock.connect(config.upstream)
        .map_err(io(format!("connect {}", config.upstream)))?;
    sock.set_read_timeout(Some(POLL))
        .map_err(io("set read timeout"))?;
    let sock = Arc::new(sock);
    let mut imp = Impairer::new(config.backward.clone(), ctx.seed, 0).map_err(|source| {
        NetemError::Impairment {
            direction: "backward",
            source,
        }
    })?;
    let reader_sock = sock.clone();
    let h = std::thread::Builder::new()
        .name("netem-udp-up".into())
        .spawn(move || {
            let mut buf = vec![0u8; MAX_DATAGRAM];
            while !ctx.stop.load(Ordering::Acquire) && Instant::now() < ctx.deadline {
                let Ok(n) = reader_sock.recv(&mut buf) else {
                    continue;
                };
                ctx.counters
                    .backward
                    .received
                    .fetch_add(1, Ordering::Relaxed);
                let listen = ctx.listen.clone();
                let counters = ctx.counters.backward.clone();
                release(
                    &mut imp,
                    ctx.origin,
                    &ctx.backward,
                    &ctx.counters.backward,
                    buf[..n].to_vec(),
                    |payload| (client, payload),
                    move |(to, p)| {
                        if listen.send_to(&p, to).is_ok() {
                            counters.delivered.fetch_add(1, Ordering::Relaxed);
                            counters.bytes.fetch_add(p.len() as u64, Ordering::Relaxed);
                        }
                    },
                );
            }
        })
        .map_err(io("spawn"))?;
    Ok((sock, h))
}
