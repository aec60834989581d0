//! A small stand-in for the slave, on real zenoh: answers the handshake and probes,
//! declares its liveliness, and follows the commands with a first-order lag (so the master
//! sees a tracking error), engaging bumplessly at each new engage epoch as the contract says.
//! It speaks protocol version 5 like the slave: the handshake's key agreement, commands and
//! probes checked against the session's key, states and probe replies tagged with it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use nalgebra::Vector3;
use teleop_kinematics::baxter::{baxter_arm, joint_names, BaxterLengths, Side};
use teleop_protocol::common::{JointInfo, Role, SlaveMode, Verdict};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{Admission, Agree, Link, LinkConfig, Received, SessionGate};
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::master_to_slave::{Command, Probe};
use teleop_protocol::slave_to_master::{ProbeReply, State, Welcome};
use teleop_protocol::time::monotonic_ns;
use teleop_protocol::{Hello, PublicKey, SessionId, SessionKeys, SessionTag};

#[derive(Debug, Clone)]
pub struct PeerOptions {
    pub listen: String,
    /// Time constant of the follower, s.
    pub lag_s: f64,
    pub state_rate_hz: f64,
    /// Arm whose joints the welcome lists.
    pub welcome_side: Side,
}

#[derive(Debug, Default, Clone)]
pub struct PeerReport {
    pub commands_seen: u64,
    pub epochs_engaged: Vec<u32>,
    pub max_travel_m: f64,
    pub max_error_m: f64,
    pub last_operator_present: Option<bool>,
    pub probes_answered: u64,
}

/// The session this stand-in grants every master (a real slave draws a new one per grant).
pub const SESSION: SessionId = SessionId([0x42; 16]);
/// Its public tag, carried by the stand-in's states and probe replies.
pub const TAG: SessionTag = SessionTag(0x42);

/// Grants every hello [`SESSION`] with [`TAG`], keeping the newest session's keys.
#[derive(Debug, Default)]
pub struct FixedGrant {
    keys: Mailbox<SessionKeys>,
}

impl FixedGrant {
    /// The keys of the newest grant.
    pub fn keys(&self) -> Option<SessionKeys> {
        self.keys.load()
    }
}

impl SessionGate for FixedGrant {
    fn admit(&self, _hello: &Hello, agree: &mut Agree<'_>) -> Admission {
        match agree(SESSION, TAG) {
            Ok(keys) => {
                self.keys.store(keys);
                Admission::Granted {
                    session: SESSION,
                    tag: TAG,
                }
            }
            Err(_) => Admission::Refused(Verdict::Malformed),
        }
    }
}

pub fn welcome(side: Side) -> Welcome {
    let chain = baxter_arm(side, BaxterLengths::Paper);
    let (lo, hi, v) = (
        chain.lower_limits(),
        chain.upper_limits(),
        chain.velocity_limits(),
    );
    Welcome {
        role: Role::Slave,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "test-peer".into(),
        verdict: Verdict::Accepted,
        joints: joint_names(side)
            .iter()
            .enumerate()
            .map(|(i, n)| JointInfo {
                name: n.to_string(),
                lower_rad: lo[i],
                upper_rad: hi[i],
                max_velocity_rad_s: v[i],
            })
            .collect(),
        session: SessionId::NONE,
        session_tag: SessionTag::NONE,
        holder_software: String::new(),
        holder_zid: String::new(),
        holder_key: PublicKey::NONE,
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    }
}

pub async fn run_peer(opts: PeerOptions, stop: Arc<AtomicBool>) -> PeerReport {
    let keys = KeySpace::new("baxter", "left").unwrap();
    let link = Link::open(&LinkConfig {
        listen: vec![opts.listen.clone()],
        ..LinkConfig::default()
    })
    .await
    .unwrap();
    let grant = Arc::new(FixedGrant::default());
    let _hs = link
        .serve_handshake(&keys, welcome(opts.welcome_side), Arc::clone(&grant))
        .await
        .unwrap();
    let _alive = link.declare_slave_alive(&keys).await.unwrap();
    // Only authentic commands of the session are followed.
    let commands = Arc::new(Mailbox::<Received<Command>>::new());
    let (c_grant, c_commands) = (Arc::clone(&grant), Arc::clone(&commands));
    let _commands = link
        .subscribe_raw_with::<Command, _>(&keys.cmd(), move |r, payload| {
            if c_grant
                .keys()
                .is_some_and(|k| k.master_to_slave.verify(payload))
            {
                c_commands.store(*r);
            }
        })
        .await
        .unwrap();
    let states = link.publisher::<State>(&keys.state()).await.unwrap();
    let replies = link
        .publisher::<ProbeReply>(&keys.probe_reply())
        .await
        .unwrap();
    let (ptx, mut prx) = tokio::sync::mpsc::unbounded_channel::<Received<Probe>>();
    let p_grant = Arc::clone(&grant);
    let _probes = link
        .subscribe_raw_with::<Probe, _>(&keys.probe(), move |p, payload| {
            if p_grant
                .keys()
                .is_some_and(|k| k.master_to_slave.verify(payload))
            {
                let _ = ptx.send(*p);
            }
        })
        .await
        .unwrap();

    let mut report = PeerReport::default();
    let dt = 1.0 / opts.state_rate_hz;
    let mut interval = tokio::time::interval(Duration::from_secs_f64(dt));
    let x0 = Vector3::new(0.6, 0.3, 0.2);
    let mut x = x0;
    let mut offset = Vector3::zeros(); // p_slave0 - p_cmd0
    let mut epoch = 0u32;
    let mut seq = 0u64;
    let mut last_cmd_seq = 0;
    while !stop.load(Ordering::Relaxed) {
        interval.tick().await;
        let Some(session_keys) = grant.keys() else {
            continue;
        };
        while let Ok(p) = prx.try_recv() {
            if p.msg.session != SESSION {
                continue;
            }
            let _ = replies.put_sealed(
                &ProbeReply {
                    session_tag: TAG,
                    seq: p.msg.seq,
                    echo_sent_ns: p.msg.sent_ns,
                    recv_ns: p.recv_ns,
                    sent_ns: monotonic_ns(),
                },
                &session_keys.slave_to_master,
            );
            report.probes_answered += 1;
        }
        let Some(Received { msg: cmd, recv_ns }) = commands.load() else {
            continue;
        };
        if cmd.session != SESSION {
            continue;
        }
        if cmd.seq != last_cmd_seq {
            report.commands_seen += 1;
            last_cmd_seq = cmd.seq;
        }
        report.last_operator_present = Some(cmd.buttons.operator_present);
        let fresh = monotonic_ns().saturating_sub(recv_ns) < 100_000_000;
        let engaged = fresh && cmd.buttons.operator_present && !cmd.buttons.clutch;
        let p_cmd = Vector3::from(cmd.pose.position_m);
        if engaged && cmd.engage_epoch != epoch {
            epoch = cmd.engage_epoch;
            offset = x - p_cmd;
            report.epochs_engaged.push(epoch);
        }
        let mode = if engaged && cmd.engage_epoch == epoch {
            let target = p_cmd + offset;
            x += (target - x) * (dt / opts.lag_s).min(1.0);
            SlaveMode::Engaged
        } else {
            SlaveMode::Holding
        };
        let error = x - (p_cmd + offset);
        report.max_travel_m = report.max_travel_m.max((x - x0).norm());
        if mode == SlaveMode::Engaged {
            report.max_error_m = report.max_error_m.max(error.norm());
        }
        seq += 1;
        let mut s = State {
            session_tag: TAG,
            seq,
            echo_seq: cmd.seq,
            echo_sent_ns: cmd.sent_ns,
            slave_recv_ns: recv_ns,
            slave_sent_ns: monotonic_ns(),
            mode,
            ..State::default()
        };
        s.ee_pose.position_m = [x.x, x.y, x.z];
        s.set_position_error_m([error.x, error.y, error.z]);
        let _ = states.put_sealed(&s, &session_keys.slave_to_master);
    }
    let _ = link.close().await;
    report
}

/// A free TCP port on loopback.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}
