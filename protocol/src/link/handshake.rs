//! The `Hello → Welcome` handshake, as a zenoh query on the `hello` key.
//!
//! The slave declares a queryable ([`Link::serve_handshake`]); the master queries it
//! ([`Link::handshake`]). The slave answers every hello with a `Welcome` in its own protocol
//! version carrying a [`Verdict`], so a master of another version fails with
//! [`HandshakeError::VersionMismatch`] naming both versions, and the slave records the
//! rejection (with the same two versions) as a [`HandshakeEvent`]. No motion before an
//! accepted handshake: the slave's control reads [`HandshakeServer::accepted`].
//!
//! Who gets the arm is not this module's decision: a hello that passes the protocol's checks
//! (version, role, robot, arm) goes to the slave's [`SessionGate`], which grants a new
//! session ([`Admission::Granted`], a fresh [`SessionId`] in the `Welcome`) or names the
//! master that holds it ([`Admission::Busy`]). A master takes the first answer to its hello
//! and counts any further one ([`Link::extra_welcomes`]) without acting on it.
//!
//! Since protocol version 5 the handshake is also a key agreement ([`crate::auth`]): the
//! server answers an accepted hello with a `Welcome` carrying its ephemeral (and identity)
//! key and tagged with the new session's slave-to-master key, which the gate installs with
//! the session; [`Link::handshake_as`] checks the robot's key and the tag and returns the
//! session keys. A hello whose keys cannot be agreed with is `Malformed` (found only when a
//! session would be granted: a `Busy` answer costs no key agreement); a gate that does not
//! authorise the operator's key answers `Unauthorized`.
//!
//! Every hello is counted ([`HandshakeServer::accepted`], [`HandshakeServer::busy`],
//! [`HandshakeServer::rejected`]), but the warnings of the busy, rejected and unanswerable
//! ones, and of the extra answers a master ignores, go through a
//! [`LogThrottle`](crate::throttle::LogThrottle): any peer that reaches `hello` decides how
//! many of those there are, and one line per hello let a flood write the log at its rate.

use super::{Link, LinkError};
use crate::auth::{AuthError, Identity, Initiator, PublicKey, Responder, SessionKeys};
use crate::codec::{decode, encode_to_vec, DecodeError};
use crate::common::{Role, SessionId, SessionTag, Verdict};
use crate::keys::KeySpace;
use crate::throttle::LogThrottle;
use crate::{throttled, Hello, Welcome, PROTOCOL_VERSION};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Why the master's handshake failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum HandshakeError {
    /// The slave speaks another protocol version.
    #[error("protocol version mismatch: ours is {ours}, the peer's is {theirs}")]
    VersionMismatch {
        /// [`PROTOCOL_VERSION`] of this build.
        ours: u16,
        /// The slave's version.
        theirs: u16,
    },
    /// No slave answered in time.
    #[error("no answer to the hello on `{key}` within {timeout_ms} ms")]
    NoAnswer {
        /// The hello key.
        key: String,
        /// The timeout.
        timeout_ms: u64,
    },
    /// Another master holds the slave's session and is still there.
    #[error("the slave is busy: {software} (zenoh id {zid}, operator key {}) holds the session", .key.fingerprint())]
    Busy {
        /// The holder's program.
        software: String,
        /// The holder's zenoh id.
        zid: String,
        /// The holder's operator key ([`PublicKey::NONE`]: it has none).
        key: PublicKey,
    },
    /// The slave does not authorise this operator key.
    #[error(
        "the slave ({robot}/{arm}) does not authorise operator key {}: add this master's public key line \
         (`teleop-master keygen --show FILE` prints it) to the slave's [auth] authorized_operators",
        .key.fingerprint()
    )]
    Unauthorized {
        /// The slave's robot.
        robot: String,
        /// The slave's arm.
        arm: String,
        /// The key the hello named.
        key: PublicKey,
    },
    /// The accepted Welcome failed the key agreement: not the pinned robot, or altered.
    #[error("the handshake is not authentic: {0}")]
    Auth(#[from] AuthError),
    /// The slave refused the hello.
    #[error("the slave ({robot}/{arm}) rejected the hello: {verdict:?}")]
    Rejected {
        /// The slave's verdict.
        verdict: Verdict,
        /// The slave's robot.
        robot: String,
        /// The slave's arm.
        arm: String,
    },
    /// The answer came from something else than the expected slave.
    #[error("the answer is from a {role} for {robot}/{arm}, expected the slave of {expected}")]
    WrongPeer {
        /// The answering role.
        role: Role,
        /// Its robot.
        robot: String,
        /// Its arm.
        arm: String,
        /// `robot/arm` expected.
        expected: String,
    },
    /// The answer does not decode.
    #[error("the answer to the hello does not decode: {0}")]
    Malformed(DecodeError),
    /// The slave's queryable answered with an error.
    #[error("the hello query failed: {reason}")]
    Query {
        /// What zenoh or the peer said.
        reason: String,
    },
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// The slave's decision on a hello that passed the protocol's checks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Admission {
    /// A new session for this master.
    Granted {
        /// The capability its commands must carry.
        session: SessionId,
        /// The public tag its states will carry.
        tag: SessionTag,
    },
    /// Another master holds the session.
    Busy {
        /// The holder's program.
        software: String,
        /// The holder's zenoh id.
        zid: String,
        /// The holder's operator key.
        key: PublicKey,
    },
    /// Refused with this verdict (`Unauthorized`: the operator's key is not authorised).
    Refused(Verdict),
}

/// Derives the keys of a session the gate grants: `(session, tag)` go into the Welcome,
/// whose bytes the keys depend on. Fails only if the Welcome cannot be encoded.
pub type Agree<'a> = dyn FnMut(SessionId, SessionTag) -> Result<SessionKeys, AuthError> + 'a;

/// Decides who holds the slave (implemented by the slave; called from a tokio task, one
/// hello at a time).
pub trait SessionGate: Send + Sync + 'static {
    /// The decision on `hello`, which already passed version, role, robot, arm and the
    /// keys' validity. A gate that grants calls `agree` with the new session's id and tag
    /// and installs the keys it returns with the session.
    fn admit(&self, hello: &Hello, agree: &mut Agree<'_>) -> Admission;

    /// Whether `session` (granted by this gate) is still the current one: a repeated hello
    /// of that grant is then answered with the same Welcome. A gate that keeps no sessions
    /// says no, and every hello is decided afresh.
    fn is_current(&self, _session: &SessionId) -> bool {
        false
    }
}

impl<T: SessionGate + ?Sized> SessionGate for Arc<T> {
    fn admit(&self, hello: &Hello, agree: &mut Agree<'_>) -> Admission {
        (**self).admit(hello, agree)
    }
    fn is_current(&self, session: &SessionId) -> bool {
        (**self).is_current(session)
    }
}

/// A gate that grants every hello a session of zero id and tag (tools that stand in for a
/// slave and do not check what they receive).
#[derive(Debug, Clone, Copy, Default)]
pub struct GrantAll;

impl SessionGate for GrantAll {
    fn admit(&self, _hello: &Hello, agree: &mut Agree<'_>) -> Admission {
        match agree(SessionId::NONE, SessionTag::NONE) {
            Ok(_) => Admission::Granted {
                session: SessionId::NONE,
                tag: SessionTag::NONE,
            },
            Err(_) => Admission::Refused(Verdict::Malformed),
        }
    }
}

/// A session a [`GrantEach`] gate granted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Granted {
    /// Its id.
    pub session: SessionId,
    /// Its public tag.
    pub tag: SessionTag,
    /// Its keys.
    pub keys: SessionKeys,
}

/// A gate that grants every hello a new random session and keeps the newest one (tests'
/// stand-in slaves that check and tag what they exchange).
#[derive(Debug, Default)]
pub struct GrantEach {
    last: Mutex<Option<Granted>>,
}

impl GrantEach {
    /// The newest session granted.
    pub fn last(&self) -> Option<Granted> {
        self.last.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

impl SessionGate for GrantEach {
    fn admit(&self, _hello: &Hello, agree: &mut Agree<'_>) -> Admission {
        let mut id = [0u8; 24];
        getrandom::fill(&mut id).expect("the operating system's random number generator works");
        let mut session = [0u8; 16];
        session.copy_from_slice(&id[..16]);
        let session = SessionId(session);
        let tag = SessionTag(u64::from_le_bytes(id[16..].try_into().unwrap_or([1; 8])).max(1));
        match agree(session, tag) {
            Ok(keys) => {
                *self.last.lock().unwrap_or_else(|p| p.into_inner()) =
                    Some(Granted { session, tag, keys });
                Admission::Granted { session, tag }
            }
            Err(_) => Admission::Refused(Verdict::Malformed),
        }
    }
}

/// What the slave's handshake server saw.
#[derive(Debug, Clone, PartialEq)]
pub enum HandshakeEvent {
    /// A hello was accepted.
    Accepted(Hello),
    /// A valid hello was answered `Busy`: another master holds the session.
    Busy {
        /// The hello.
        hello: Hello,
        /// The holder's zenoh id.
        holder_zid: String,
    },
    /// A hello was rejected.
    Rejected {
        /// The verdict sent back.
        verdict: Verdict,
        /// The decoded hello, when it decoded.
        hello: Option<Hello>,
        /// The decode error, when it did not (a version mismatch names both versions).
        error: Option<DecodeError>,
    },
}

/// How long the first hello query waits before it is repeated; each repeat waits twice as
/// long as the one before, up to [`HELLO_ATTEMPT_MAX`], so that a path of a second's round
/// trip or more (a satellite, the ISS) still gets its answer while a LAN handshakes at once.
pub const HELLO_ATTEMPT: Duration = Duration::from_millis(500);

/// The longest a single hello query waits.
pub const HELLO_ATTEMPT_MAX: Duration = Duration::from_secs(4);

#[derive(Debug, Default)]
struct ServerState {
    accepted: AtomicU64,
    rejected: AtomicU64,
    busy: AtomicU64,
    repeated: AtomicU64,
    last: Mutex<Option<HandshakeEvent>>,
}

/// The newest grant: the hello's bytes and the sealed Welcome that answered them.
struct LastGrant {
    hello: Vec<u8>,
    welcome: Vec<u8>,
    session: SessionId,
}

/// The slave's side of the handshake; dropping it stops answering.
#[derive(Debug)]
pub struct HandshakeServer {
    state: Arc<ServerState>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for HandshakeServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl HandshakeServer {
    /// How many hellos were accepted.
    pub fn accepted(&self) -> u64 {
        self.state.accepted.load(Ordering::Acquire)
    }

    /// How many hellos were rejected (busy ones not included).
    pub fn rejected(&self) -> u64 {
        self.state.rejected.load(Ordering::Acquire)
    }

    /// How many valid hellos were answered `Busy`.
    pub fn busy(&self) -> u64 {
        self.state.busy.load(Ordering::Acquire)
    }

    /// How many hellos repeated the one of the current session, and were answered with its
    /// Welcome again (not counted as accepted).
    pub fn repeated(&self) -> u64 {
        self.state.repeated.load(Ordering::Acquire)
    }

    /// The most recent event.
    pub fn last_event(&self) -> Option<HandshakeEvent> {
        self.state
            .last
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .clone()
    }
}

/// The slave's verdict on a hello payload.
fn judge(keys: &KeySpace, payload: &[u8]) -> HandshakeEvent {
    match decode::<Hello>(payload) {
        Err(error) => HandshakeEvent::Rejected {
            verdict: if matches!(error, DecodeError::VersionMismatch { .. }) {
                Verdict::VersionMismatch
            } else {
                Verdict::Malformed
            },
            hello: None,
            error: Some(error),
        },
        Ok(hello) => {
            let verdict = if hello.role != Role::Master {
                Verdict::WrongRole
            } else if hello.robot != keys.robot() {
                Verdict::WrongRobot
            } else if hello.arm != keys.arm() {
                Verdict::WrongArm
            } else {
                return HandshakeEvent::Accepted(hello);
            };
            HandshakeEvent::Rejected {
                verdict,
                hello: Some(hello),
                error: None,
            }
        }
    }
}

impl Link {
    /// Starts answering hellos on `keys.hello()` with `welcome` (its `verdict`, session and
    /// holder fields are filled in for each hello; `gate` decides on the valid ones). Needs
    /// a tokio runtime: answers are sent from a task, never from zenoh's callback.
    pub async fn serve_handshake<G: SessionGate>(
        &self,
        keys: &KeySpace,
        welcome: Welcome,
        gate: G,
    ) -> Result<HandshakeServer, LinkError> {
        self.serve_handshake_as(keys, welcome, None, gate).await
    }

    /// [`Link::serve_handshake`] as the robot `identity` (its public key goes into every
    /// Welcome and into the key agreement; `None`: ephemeral keys only).
    pub async fn serve_handshake_as<G: SessionGate>(
        &self,
        keys: &KeySpace,
        welcome: Welcome,
        identity: Option<Identity>,
        gate: G,
    ) -> Result<HandshakeServer, LinkError> {
        // A Welcome that cannot be encoded (a bad joint list) would fail every hello.
        encode_to_vec(&welcome)?;
        let key = keys.hello();
        let queryable = self
            .session()
            .declare_queryable(key.clone())
            .await
            .map_err(|e| LinkError::Declare {
                what: "queryable",
                key: key.clone(),
                reason: crate::link::zenoh_reason(e),
            })?;
        let state = Arc::new(ServerState::default());
        let task_state = Arc::clone(&state);
        let keys = keys.clone();
        let task = tokio::spawn(async move {
            // One line a second per kind at most (the counters above count every hello).
            let (busy_log, rejected_log, reply_log, agree_log) = (
                LogThrottle::per_second(),
                LogThrottle::per_second(),
                LogThrottle::per_second(),
                LogThrottle::per_second(),
            );
            let mut last_grant: Option<LastGrant> = None;
            while let Ok(query) = queryable.recv_async().await {
                let payload = query
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                // A master repeats its hello (the same bytes, the same ephemeral key) until an
                // answer reaches it; on a path of a second's round trip the answer to the
                // first is still on its way when the second arrives. The same Welcome goes
                // back: the master's first answer completes the key agreement, and a reader
                // who replays the hello learns nothing (the keys need the master's secret).
                if let Some(g) = last_grant
                    .as_ref()
                    .filter(|g| g.hello == payload && gate.is_current(&g.session))
                {
                    task_state.repeated.fetch_add(1, Ordering::AcqRel);
                    tracing::debug!("a repeated hello of the current session: its Welcome again");
                    if let Err(e) = query
                        .reply(query.key_expr().clone(), g.welcome.clone())
                        .await
                    {
                        throttled!(reply_log, warn, error = %e, "cannot answer a hello");
                    }
                    continue;
                }
                let mut granted_session = None;
                let mut event = judge(&keys, &payload);
                let mut answer = Welcome {
                    session: SessionId::NONE,
                    session_tag: SessionTag::NONE,
                    holder_software: String::new(),
                    holder_zid: String::new(),
                    holder_key: PublicKey::NONE,
                    ephemeral_key: PublicKey::NONE,
                    identity_key: identity.as_ref().map_or(PublicKey::NONE, Identity::public),
                    ..welcome.clone()
                };
                let mut sealed: Option<Vec<u8>> = None;
                if let HandshakeEvent::Accepted(hello) = &event {
                    // The key agreement runs only for a hello the gate grants: a Busy
                    // answer costs no Diffie–Hellman, so a flood of hellos stays cheap. A key
                    // that cannot be agreed with fails there (the gate answers Malformed).
                    let responder = Responder::new(identity.as_ref());
                    {
                        let mut agree = |session, session_tag| {
                            let granted = Welcome {
                                session,
                                session_tag,
                                verdict: Verdict::Accepted,
                                ..answer.clone()
                            };
                            let (bytes, keys) = responder
                                .accept(&payload, hello, granted)
                                .inspect_err(|e| {
                                    throttled!(agree_log, warn, error = %e, "handshake rejected");
                                })?;
                            sealed = Some(bytes);
                            Ok(keys)
                        };
                        match gate.admit(hello, &mut agree) {
                            Admission::Granted { session, .. } => granted_session = Some(session),
                            Admission::Busy { software, zid, key } => {
                                event = HandshakeEvent::Busy {
                                    hello: hello.clone(),
                                    holder_zid: zid.clone(),
                                };
                                answer.holder_software = software;
                                answer.holder_zid = zid;
                                answer.holder_key = key;
                            }
                            Admission::Refused(verdict) => {
                                event = HandshakeEvent::Rejected {
                                    verdict,
                                    hello: Some(hello.clone()),
                                    error: None,
                                };
                            }
                        }
                    }
                }
                let verdict = match &event {
                    HandshakeEvent::Accepted(hello) => {
                        tracing::info!(
                            robot = %hello.robot,
                            arm = %hello.arm,
                            software = %hello.software_name,
                            version = %hello.software_version,
                            zid = %hello.zid,
                            operator_key = %hello.identity_key.fingerprint(),
                            "handshake accepted: a new session"
                        );
                        task_state.accepted.fetch_add(1, Ordering::AcqRel);
                        Verdict::Accepted
                    }
                    HandshakeEvent::Busy { hello, holder_zid } => {
                        throttled!(
                            busy_log,
                            warn,
                            software = %hello.software_name,
                            zid = %hello.zid,
                            holder = %holder_zid,
                            "hello answered busy: another master holds the session"
                        );
                        task_state.busy.fetch_add(1, Ordering::AcqRel);
                        Verdict::Busy
                    }
                    HandshakeEvent::Rejected { verdict, error, .. } => {
                        match error {
                            Some(e) => {
                                throttled!(rejected_log, warn, error = %e, "handshake rejected")
                            }
                            None => throttled!(rejected_log, warn, ?verdict, "handshake rejected"),
                        }
                        task_state.rejected.fetch_add(1, Ordering::AcqRel);
                        *verdict
                    }
                };
                *task_state
                    .last
                    .lock()
                    .unwrap_or_else(|poisoned| poisoned.into_inner()) = Some(event);
                answer.verdict = verdict;
                let bytes = match sealed.filter(|_| verdict == Verdict::Accepted) {
                    Some(bytes) => {
                        last_grant = granted_session.map(|session| LastGrant {
                            hello: payload,
                            welcome: bytes.clone(),
                            session,
                        });
                        Ok(bytes)
                    }
                    None => encode_to_vec(&answer),
                };
                match bytes {
                    Ok(bytes) => {
                        if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                            throttled!(reply_log, warn, error = %e, "cannot answer a hello");
                        }
                    }
                    Err(e) => tracing::error!(error = %e, "cannot encode the welcome"),
                }
            }
        });
        Ok(HandshakeServer { state, task })
    }

    /// Sends `hello` to the slave of `keys` and waits up to `timeout` for its welcome.
    pub async fn handshake(
        &self,
        keys: &KeySpace,
        hello: &Hello,
        timeout: Duration,
    ) -> Result<Welcome, HandshakeError> {
        let payload = encode_to_vec(hello).map_err(LinkError::from)?;
        self.handshake_raw(keys, payload, timeout).await
    }

    /// [`Link::handshake`] with an already encoded hello (tests of misbehaving peers).
    ///
    /// Queries are repeated (the first waiting [`HELLO_ATTEMPT`], each next one twice as long,
    /// up to [`HELLO_ATTEMPT_MAX`]) until an answer comes or `timeout` passes, so a master may
    /// start before its slave. The slave answers only with a welcome: an error reply is the
    /// query's own timeout (zenoh's), and is retried like silence.
    pub async fn handshake_raw(
        &self,
        keys: &KeySpace,
        payload: Vec<u8>,
        timeout: Duration,
    ) -> Result<Welcome, HandshakeError> {
        self.query_welcome(keys, payload, timeout)
            .await
            .map(|(welcome, _)| welcome)
    }

    /// The authenticated handshake: sends `initiator`'s hello and, on `Accepted`, checks the
    /// robot's key and the Welcome's tag and derives the session keys
    /// ([`Initiator::finish`]). Retried like [`Link::handshake_raw`].
    pub async fn handshake_as(
        &self,
        keys: &KeySpace,
        initiator: &Initiator,
        timeout: Duration,
    ) -> Result<(Welcome, SessionKeys), HandshakeError> {
        let (_, bytes) = self
            .query_welcome(keys, initiator.hello_bytes().to_vec(), timeout)
            .await
            .map_err(|e| match e {
                HandshakeError::Rejected {
                    verdict: Verdict::Unauthorized,
                    robot,
                    arm,
                } => HandshakeError::Unauthorized {
                    robot,
                    arm,
                    key: initiator.hello().identity_key,
                },
                other => other,
            })?;
        Ok(initiator.finish(&bytes)?)
    }

    /// Queries `hello` until a Welcome answers; a verdict other than `Accepted` is the error.
    /// Returns the Welcome and its payload.
    async fn query_welcome(
        &self,
        keys: &KeySpace,
        payload: Vec<u8>,
        timeout: Duration,
    ) -> Result<(Welcome, Vec<u8>), HandshakeError> {
        let key = keys.hello();
        let deadline = tokio::time::Instant::now() + timeout;
        let mut window = HELLO_ATTEMPT;
        let sample = loop {
            let now = tokio::time::Instant::now();
            if now >= deadline {
                return Err(HandshakeError::NoAnswer {
                    key,
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            let attempt = (deadline - now).min(window);
            window = (window * 2).min(HELLO_ATTEMPT_MAX);
            let replies = self
                .session()
                .get(key.clone())
                .payload(payload.clone())
                .timeout(attempt)
                .await
                .map_err(|e| HandshakeError::Query {
                    reason: crate::link::zenoh_reason(e),
                })?;
            if let Ok(Ok(reply)) = tokio::time::timeout(attempt, replies.recv_async()).await {
                if let Ok(sample) = reply.into_result() {
                    // Any further answer to this hello is another peer on `hello`: counted
                    // and ignored (only the slave may answer there where the ACL is on).
                    let extra = std::sync::Arc::clone(&self.extra_welcomes);
                    let log = std::sync::Arc::clone(&self.extra_welcome_log);
                    tokio::spawn(async move {
                        while replies.recv_async().await.is_ok() {
                            extra.fetch_add(1, Ordering::AcqRel);
                            throttled!(log, warn, "a second answer to the hello was ignored");
                        }
                    });
                    break sample;
                }
            }
            // No reply, the attempt timed out or zenoh answered with its own timeout: retry
            // after a short pause so that an absent slave is not flooded.
            tokio::time::sleep(Duration::from_millis(20).min(attempt)).await;
        };
        let bytes = sample.payload().to_bytes().into_owned();
        let welcome = match decode::<Welcome>(&bytes) {
            Ok(w) => w,
            Err(DecodeError::VersionMismatch { ours, theirs }) => {
                tracing::error!(ours, theirs, "slave speaks another protocol version");
                return Err(HandshakeError::VersionMismatch { ours, theirs });
            }
            Err(e) => return Err(HandshakeError::Malformed(e)),
        };
        if welcome.role != Role::Slave || welcome.robot != keys.robot() || welcome.arm != keys.arm()
        {
            return Err(HandshakeError::WrongPeer {
                role: welcome.role,
                robot: welcome.robot,
                arm: welcome.arm,
                expected: format!("{}/{}", keys.robot(), keys.arm()),
            });
        }
        if welcome.verdict == Verdict::Busy {
            return Err(HandshakeError::Busy {
                software: welcome.holder_software,
                zid: welcome.holder_zid,
                key: welcome.holder_key,
            });
        }
        if welcome.verdict != Verdict::Accepted {
            if welcome.verdict == Verdict::VersionMismatch {
                // Same version in the welcome's header, so the hello must have been altered.
                tracing::error!(ours = PROTOCOL_VERSION, "slave reports a version mismatch");
            }
            return Err(HandshakeError::Rejected {
                verdict: welcome.verdict,
                robot: welcome.robot,
                arm: welcome.arm,
            });
        }
        Ok((welcome, bytes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::encode_to_vec;

    fn hello() -> Hello {
        Hello {
            role: Role::Master,
            robot: "baxter".into(),
            arm: "left".into(),
            software_version: "t".into(),
            software_name: "teleop-master".into(),
            zid: "a1".into(),
            ephemeral_key: PublicKey::NONE,
            identity_key: PublicKey::NONE,
        }
    }

    #[test]
    fn the_slave_judges_hellos() {
        let keys = KeySpace::new("baxter", "left").unwrap();
        let ok = encode_to_vec(&hello()).unwrap();
        assert!(matches!(judge(&keys, &ok), HandshakeEvent::Accepted(_)));
        let mut v1 = ok.clone();
        v1[0] = 1;
        match judge(&keys, &v1) {
            HandshakeEvent::Rejected {
                verdict: Verdict::VersionMismatch,
                error: Some(DecodeError::VersionMismatch { ours: 6, theirs: 1 }),
                ..
            } => {}
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            judge(&keys, &[PROTOCOL_VERSION as u8, 2, 0xff]),
            HandshakeEvent::Rejected {
                verdict: Verdict::Malformed,
                ..
            }
        ));
        for (h, expected) in [
            (
                Hello {
                    role: Role::Slave,
                    ..hello()
                },
                Verdict::WrongRole,
            ),
            (
                Hello {
                    robot: "other".into(),
                    ..hello()
                },
                Verdict::WrongRobot,
            ),
            (
                Hello {
                    arm: "right".into(),
                    ..hello()
                },
                Verdict::WrongArm,
            ),
        ] {
            match judge(&keys, &encode_to_vec(&h).unwrap()) {
                HandshakeEvent::Rejected { verdict, .. } => assert_eq!(verdict, expected),
                other => panic!("{other:?}"),
            }
        }
    }
}
