//! The stream proxy: each accepted connection gets its own upstream connection and two pumps.
//!
//! Each read is treated as a segment. Bytes are never dropped (that would corrupt the stream);
//! a segment the model loses arrives after the retransmission timeout instead, and because a
//! stream is in order, every later segment waits behind it. That is TCP's head-of-line
//! blocking, which is what a control link over TCP suffers on a lossy path.

use super::{io, ns_since, DirectionCounters, NetemError, ProxyConfig, ProxyCounters, Scheduler};
use crate::link_model::{Fate, Impairer, Impairment};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const POLL: Duration = Duration::from_millis(20);

/// A running TCP proxy. Stops when dropped or at its deadline.
#[derive(Debug)]
pub struct TcpProxy {
    local: SocketAddr,
    counters: ProxyCounters,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

struct Pump {
    name: &'static str,
    from: TcpStream,
    to: TcpStream,
    impairment: Impairment,
    seed: u64,
    retransmit_ns: u64,
    counters: Arc<DirectionCounters>,
}

impl TcpProxy {
    /// Binds `config.listen` and starts accepting.
    pub fn start(config: ProxyConfig) -> Result<Self, NetemError> {
        config.validate()?;
        let origin = Instant::now();
        let deadline = origin + config.max_duration;
        let listener =
            TcpListener::bind(config.listen).map_err(io(format!("bind tcp {}", config.listen)))?;
        listener
            .set_nonblocking(true)
            .map_err(io("set non-blocking"))?;
        let local = listener.local_addr().map_err(io("local address"))?;
        let counters = ProxyCounters::default();
        let stop = Arc::new(AtomicBool::new(false));
        let (stop2, counters2) = (stop.clone(), counters.clone());
        let accept = std::thread::Builder::new()
            .name("netem-tcp-accept".into())
            .spawn(move || {
                let mut pumps = Vec::new();
                let mut n_conn = 0u64;
                while !stop2.load(Ordering::Acquire) && Instant::now() < deadline {
                    match listener.accept() {
                        Ok((down, _)) => {
                            n_conn += 1;
                            match connect_pair(&config, down, &counters2, n_conn) {
                                Ok([a, b]) => {
                                    for p in [a, b] {
                                        let stop = stop2.clone();
                                        if let Ok(h) = std::thread::Builder::new()
                                            .name(p.name.into())
                                            .spawn(move || pump(p, origin, deadline, stop))
                                        {
                                            pumps.push(h);
                                        }
                                    }
                                }
                                Err(e) => {
                                    tracing::warn!(error = %e, "netem: upstream connect failed")
                                }
                            }
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            std::thread::sleep(Duration::from_millis(5));
                        }
                        Err(e) => {
                            tracing::warn!(error = %e, "netem: accept failed");
                            std::thread::sleep(Duration::from_millis(5));
                        }
                    }
                }
                stop2.store(true, Ordering::Release);
                for h in pumps {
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

impl Drop for TcpProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        for h in self.threads.drain(..) {
            let _ = h.join();
        }
    }
}

fn connect_pair(
    config: &ProxyConfig,
    down: TcpStream,
    counters: &ProxyCounters,
    n_conn: u64,
) -> Result<[Pump; 2], NetemError> {
    let up = TcpStream::connect_timeout(&config.upstream, Duration::from_secs(2))
        .map_err(io(format!("connect {}", config.upstream)))?;
    for s in [&down, &up] {
        s.set_nodelay(true).map_err(io("set nodelay"))?;
        s.set_nonblocking(false).map_err(io("set blocking"))?;
        s.set_read_timeout(Some(POLL))
            .map_err(io("set read timeout"))?;
    }
    let retransmit_ns = (config.tcp_retransmit_s.max(0.0) * 1e9) as u64;
    let seed = config.seed.wrapping_add(2 * n_conn);
    Ok([
        Pump {
            name: "netem-tcp-fwd",
            from: down.try_clone().map_err(io("clone stream"))?,
            to: up.try_clone().map_err(io("clone stream"))?,
            impairment: config.forward.clone(),
            seed,
            retransmit_ns,
            counters: counters.forward.clone(),
        },
        Pump {
            name: "netem-tcp-back",
            from: up,
            to: down,
            impairment: config.backward.clone(),
            seed: seed + 1,
            retransmit_ns,
            counters: counters.backward.clone(),
        },
    ])
}

fn pump(p: Pump, origin: Instant, deadline: Instant, stop: Arc<AtomicBool>) {
    let Pump {
        mut from,
        to,
        impairment,
        seed,
        retransmit_ns,
        counters,
        name,
    } = p;
    // Order is the stream's: the model's jitter never reorders here.
    let impairment = Impairment {
        reorder: false,
        duplicate_probability: 0.0,
        ..impairment
    };
    let Ok(mut imp) = Impairer::new(impairment, seed, 0) else {
        return;
    };
    let out_counters = counters.clone();
    let mut writer = to;
    let sched = Scheduler::start(name, origin, move |buf: Vec<u8>| {
        if writer.write_all(&buf).is_ok() {
            out_counters.delivered.fetch_add(1, Ordering::Relaxed);
            out_counters
                .bytes
                .fetch_add(buf.len() as u64, Ordering::Relaxed);
        }
    });
    let Ok(sched) = sched else { return };
    let mut last_at = 0u64;
    let mut buf = vec![0u8; 64 * 1024];
    while !stop.load(Ordering::Acquire) && Instant::now() < deadline {
        match from.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                counters.received.fetch_add(1, Ordering::Relaxed);
                let now_ns = ns_since(origin);
                let at = match imp.decide(now_ns, n) {
                    Fate::Deliver { at_ns, .. } => at_ns,
                    Fate::Lost => {
                        counters.lost.fetch_add(1, Ordering::Relaxed);
                        retransmitted_at(&imp, now_ns, retransmit_ns)
                    }
                };
                last_at = last_at.max(at);
                sched.push(last_at, buf[..n].to_vec());
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => break,
        }
    }
    // Let what is in flight arrive before the scheduler (and the stream) close.
    let drain_until = Instant::now() + Duration::from_millis(10);
    while Instant::now() < drain_until && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// When a lost segment finally arrives: retransmitted after `rto_ns`, then with the timeout
/// doubling (as TCP backs off) while the link is still blacked out, at most 10 times.
fn retransmitted_at(imp: &Impairer, sent_ns: u64, rto_ns: u64) -> u64 {
    let delay_ns = (imp.config().delay_s * 1e9) as u64;
    let mut rto = rto_ns.max(1_000_000);
    let mut t = sent_ns + rto;
    for _ in 0..10 {
        if !imp.in_blackout(t) {
            break;
        }
        rto *= 2;
        t += rto;
    }
    t + delay_ns
}
