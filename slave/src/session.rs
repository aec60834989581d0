//! Who may move the arm: one master at a time, by the session the slave granted it.
//!
//! Why it looks like this: a sequence number says nothing about who sent a command, so any
//! peer that could reach the slave and read `echo_seq` from its states could out-number the
//! real master and take the arm; and a session id alone is a bearer token that anyone who
//! reads one command holds. Authority is instead the session's keys: at an accepted
//! handshake the slave draws a [`SessionId`] (128 bits from the operating system's RNG) and
//! a public [`SessionTag`], agrees on the session's keys with the master
//! ([`teleop_protocol::auth`]), and acts only on commands, probes and releases that carry
//! the current id **and** whose tag verifies under the master-to-slave key. A message of
//! another id is *foreign*, one of the current id with a bad tag *unauthenticated*: both are
//! counted and change nothing (no reset, no re-arm, no echo, no freshness of the holder).
//!
//! The holder is an identity, not a zenoh id: the operator key its hello named (the key
//! agreement proves it holds that key's secret, or its commands never verify), or none in a
//! demo without keys. With `[auth] authorized_operators` set, a hello naming another key (or
//! none) is answered `Unauthorized`; `Busy` names the holder's key. Its presence follows the
//! liveliness token named by the session's keys (`alive/master/<presence name>`,
//! [`teleop_protocol::SessionKeys::presence_name`]), which only the holder of those keys
//! can name before it appears: a token at the holder's zenoh id, which anyone who read a
//! hello or a `Busy` knows, is nobody's.
//!
//! The rules (PROTOCOL.md, "Sessions and authority"):
//! - A valid hello while a master holds the session is answered `Busy` (naming it) as long
//!   as that master is *present*: its session's token lives and its commands are fresh (one
//!   within the command timeout; before its first command, [`FIRST_COMMAND_GRACE_NS`] from
//!   the grant). Otherwise the hello takes over with a new session.
//! - A `Release` of the current session, or the loss of its master's token (seen, then
//!   gone), ends the session: the slave holds and the next hello is granted.
//! - Every new or ended session bumps a generation the control thread watches; the
//!   controller then forgets the sequence and needs a fresh release → press to engage.
//!
//! [`Sessions::admit_command`] and [`Sessions::probe_answer`] run in zenoh's callbacks: one
//! lock-free mailbox read, one HMAC and a few atomics. The handshake, releases and token changes take
//! a mutex, off every real-time thread.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

use teleop_protocol::link::{Admission, Agree, SessionGate};
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::time::monotonic_ns;
use teleop_protocol::{Hello, MacKey, PublicKey, SessionId, SessionKeys, SessionTag, Verdict};

/// How long a granted session counts as present before its first command arrives: the
/// welcome and the first command each cross the link once, so this covers a round trip of
/// well over a second.
pub const FIRST_COMMAND_GRACE_NS: u64 = 2_000_000_000;

/// The current session as the callbacks and the control thread read it (a clone each: its
/// keys are wiped when the clone is dropped).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CurrentSession {
    /// The capability commands must carry ([`SessionId::NONE`]: nobody holds the slave).
    pub id: SessionId,
    /// Its public tag, carried by states and probe replies.
    pub tag: SessionTag,
    /// Bumped at every grant and every end.
    pub generation: u64,
    /// The session's keys (`None` while nobody holds the slave).
    pub keys: Option<SessionKeys>,
}

impl CurrentSession {
    /// Whether a master holds the slave.
    pub fn is_held(&self) -> bool {
        !self.id.is_none()
    }
}

/// The master holding the session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    /// Its program, from its hello.
    pub software: String,
    /// Its zenoh id, from its hello (for the log and `Busy` only).
    pub zid: String,
    /// The name of its session's liveliness token (`alive/master/<token>`), derived from the
    /// session's keys: its presence is that token's.
    pub token: String,
    /// The operator key its hello named ([`PublicKey::NONE`]: none).
    pub operator: PublicKey,
    /// When the session was granted (slave clock), ns.
    pub granted_ns: u64,
}

/// Why a session ended or was replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndReason {
    /// The master released it.
    Released,
    /// The master's liveliness token vanished.
    HolderLost,
    /// Another master's hello took over from a holder that was gone or stale.
    TakenOver,
}

/// Where the holder's liveliness comes from (the zenoh watcher in the program; a fake in
/// tests).
pub trait Presence: Send + Sync {
    /// Whether the master token named `token` is present.
    fn is_alive(&self, token: &str) -> bool;
    /// Whether the master token named `token` was ever seen.
    fn was_seen(&self, token: &str) -> bool;
}

impl Presence for teleop_protocol::link::MasterWatcher {
    fn is_alive(&self, token: &str) -> bool {
        teleop_protocol::link::MasterWatcher::is_alive(self, token)
    }
    fn was_seen(&self, token: &str) -> bool {
        teleop_protocol::link::MasterWatcher::was_seen(self, token)
    }
}

/// The slave's session authority.
pub struct Sessions {
    current: Mailbox<CurrentSession>,
    holder: Mutex<Option<Holder>>,
    /// Receive time of the newest command of the current session (0: none yet).
    last_command_ns: AtomicU64,
    foreign: AtomicU64,
    unauthenticated: AtomicU64,
    unauthorized: AtomicU64,
    authorized: Mutex<Vec<(PublicKey, String)>>,
    generation: AtomicU64,
    cmd_timeout_ns: AtomicU64,
    presence: std::sync::OnceLock<Box<dyn Presence>>,
    ended: Mutex<Option<EndReason>>,
    granted: AtomicU64,
    busy: AtomicU64,
    held: AtomicBool,
}

impl std::fmt::Debug for Sessions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sessions")
            .field("current", &self.current())
            .field("foreign", &self.foreign())
            .finish_non_exhaustive()
    }
}

fn random_session() -> (SessionId, SessionTag) {
    let mut bytes = [0u8; 24];
    // The OS RNG failing is not something to run a robot through.
    getrandom::fill(&mut bytes).expect("the operating system's random number generator works");
    let mut id = [0u8; 16];
    id.copy_from_slice(&bytes[..16]);
    let mut tag = [0u8; 8];
    tag.copy_from_slice(&bytes[16..]);
    // All-zero values mean "none"; 2^-128 and 2^-64 chances, but never grant them.
    id[0] |= (id.iter().all(|b| *b == 0)) as u8;
    let tag = u64::from_le_bytes(tag).max(1);
    (SessionId(id), SessionTag(tag))
}

impl Sessions {
    /// Nobody holds the slave; `cmd_timeout_ns` is the slave's command timeout (freshness of
    /// the holder).
    pub fn new(cmd_timeout_ns: u64) -> Self {
        Sessions {
            current: Mailbox::new(),
            holder: Mutex::new(None),
            last_command_ns: AtomicU64::new(0),
            foreign: AtomicU64::new(0),
            unauthenticated: AtomicU64::new(0),
            unauthorized: AtomicU64::new(0),
            authorized: Mutex::new(Vec::new()),
            generation: AtomicU64::new(0),
            cmd_timeout_ns: AtomicU64::new(cmd_timeout_ns),
            presence: std::sync::OnceLock::new(),
            ended: Mutex::new(None),
            granted: AtomicU64::new(0),
            busy: AtomicU64::new(0),
            held: AtomicBool::new(false),
        }
    }

    /// Sets the command timeout (the holder's freshness).
    pub fn set_cmd_timeout_ns(&self, ns: u64) {
        self.cmd_timeout_ns.store(ns, Ordering::Relaxed);
    }

    /// Connects the holder's liveliness (once; later calls are ignored). Until then every
    /// holder counts as present only through its commands.
    pub fn set_presence(&self, presence: Box<dyn Presence>) {
        let _ = self.presence.set(presence);
    }

    /// The current session (lock-free).
    pub fn current(&self) -> CurrentSession {
        self.current.load().unwrap_or_default()
    }

    /// The master holding the slave, if any.
    pub fn holder(&self) -> Option<Holder> {
        self.lock_holder().clone()
    }

    /// Commands, probes and releases of another session (or none) so far.
    pub fn foreign(&self) -> u64 {
        self.foreign.load(Ordering::Relaxed)
    }

    /// Messages of the current session whose tag did not verify, so far.
    pub fn unauthenticated(&self) -> u64 {
        self.unauthenticated.load(Ordering::Relaxed)
    }

    /// Hellos refused because their operator key is not authorised, so far.
    pub fn unauthorized(&self) -> u64 {
        self.unauthorized.load(Ordering::Relaxed)
    }

    /// Only these operator keys (with their comments, for the log) may hold the slave; an
    /// empty list authorises any hello, with or without a key.
    pub fn set_authorized_operators(&self, operators: Vec<(PublicKey, String)>) {
        *self.authorized.lock().unwrap_or_else(|p| p.into_inner()) = operators;
    }

    /// Sessions granted so far.
    pub fn granted(&self) -> u64 {
        self.granted.load(Ordering::Relaxed)
    }

    /// Hellos answered `Busy` so far.
    pub fn busy(&self) -> u64 {
        self.busy.load(Ordering::Relaxed)
    }

    /// Counts a foreign message.
    pub fn count_foreign(&self) {
        self.foreign.fetch_add(1, Ordering::Relaxed);
    }

    fn lock_holder(&self) -> std::sync::MutexGuard<'_, Option<Holder>> {
        self.holder.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The current session if `payload` (a master-to-slave message naming `session`) is of
    /// it and its tag verifies; counts a foreign or unauthenticated message otherwise.
    fn authentic(&self, session: &SessionId, payload: &[u8]) -> Option<CurrentSession> {
        let current = self.current();
        if !(current.is_held() && current.id == *session) {
            self.count_foreign();
            return None;
        }
        match &current.keys {
            Some(keys) if keys.master_to_slave.verify(payload) => Some(current),
            _ => {
                self.unauthenticated.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    /// From zenoh's command callback: the session generation if the command (`payload`,
    /// naming `session`) is of the current session and authentic (and the holder's
    /// freshness is renewed), `None` (counted as foreign or unauthenticated) otherwise.
    pub fn admit_command(&self, session: &SessionId, payload: &[u8], recv_ns: u64) -> Option<u64> {
        let current = self.authentic(session, payload)?;
        self.last_command_ns
            .fetch_max(recv_ns.max(1), Ordering::AcqRel);
        Some(current.generation)
    }

    /// From zenoh's probe callback: the generation, the tag and the key to answer with, if
    /// the probe is of the current session and authentic; others are counted and not
    /// answered.
    pub fn probe_answer(
        &self,
        session: &SessionId,
        payload: &[u8],
    ) -> Option<(u64, SessionTag, MacKey)> {
        let current = self.authentic(session, payload)?;
        let keys = current.keys?;
        Some((current.generation, current.tag, keys.slave_to_master))
    }

    /// The key to tag a state of session `tag` with: the current session's, if `tag` is it
    /// (a state of a session that just ended goes out untagged, and its master drops it).
    pub fn state_key(&self, tag: SessionTag) -> Option<MacKey> {
        let current = self.current();
        (current.is_held() && current.tag == tag)
            .then_some(current.keys)
            .flatten()
            .map(|k| k.slave_to_master)
    }

    /// Whether the holder is present at `now_ns`: its token alive (or, before it was ever
    /// seen, within the grace of the grant) and its commands fresh.
    fn present(&self, holder: &Holder, now_ns: u64) -> bool {
        let token = match self.presence.get() {
            Some(p) if p.was_seen(&holder.token) => p.is_alive(&holder.token),
            // Not seen yet (the token may still be on its way): the grace decides.
            _ => now_ns.saturating_sub(holder.granted_ns) <= FIRST_COMMAND_GRACE_NS,
        };
        let last = self.last_command_ns.load(Ordering::Acquire);
        let fresh = if last == 0 {
            now_ns.saturating_sub(holder.granted_ns) <= FIRST_COMMAND_GRACE_NS
        } else {
            now_ns.saturating_sub(last) <= self.cmd_timeout_ns.load(Ordering::Relaxed)
        };
        token && fresh
    }

    fn install(&self, next: CurrentSession) {
        self.last_command_ns.store(0, Ordering::Release);
        self.held.store(next.is_held(), Ordering::Release);
        self.current.store(next);
    }

    fn next_generation(&self) -> u64 {
        self.generation.fetch_add(1, Ordering::AcqRel) + 1
    }

    /// Whether `key` may hold the slave: any, with no list; one of the list otherwise.
    fn authorised(&self, key: &PublicKey) -> bool {
        let list = self.authorized.lock().unwrap_or_else(|p| p.into_inner());
        list.is_empty() || (!key.is_none() && list.iter().any(|(k, _)| k == key))
    }

    /// Decides on a valid hello at `now_ns` (see the module's rules); `agree` derives the
    /// keys of a granted session.
    pub fn admit_hello(&self, hello: &Hello, agree: &mut Agree<'_>, now_ns: u64) -> Admission {
        if !self.authorised(&hello.identity_key) {
            self.unauthorized.fetch_add(1, Ordering::Relaxed);
            return Admission::Refused(Verdict::Unauthorized);
        }
        let mut holder = self.lock_holder();
        if let Some(h) = holder.as_ref() {
            if self.present(h, now_ns) {
                self.busy.fetch_add(1, Ordering::Relaxed);
                return Admission::Busy {
                    software: h.software.clone(),
                    zid: h.zid.clone(),
                    key: h.operator,
                };
            }
        }
        let (id, tag) = random_session();
        let keys = match agree(id, tag) {
            Ok(keys) => keys,
            // The handshake server logs it (rate-limited: the sender decides how many).
            Err(_) => return Admission::Refused(Verdict::Malformed),
        };
        if let Some(h) = holder.as_ref() {
            tracing::warn!(
                old = %h.zid,
                old_operator = %h.operator.fingerprint(),
                new = %hello.zid,
                new_operator = %hello.identity_key.fingerprint(),
                "the master holding the session is gone or silent: a new master takes over"
            );
            *self.ended.lock().unwrap_or_else(|p| p.into_inner()) = Some(EndReason::TakenOver);
        }
        *holder = Some(Holder {
            software: hello.software_name.clone(),
            zid: hello.zid.clone(),
            token: keys.presence_name(&id),
            operator: hello.identity_key,
            granted_ns: now_ns,
        });
        self.install(CurrentSession {
            id,
            tag,
            generation: self.next_generation(),
            keys: Some(keys),
        });
        self.granted.fetch_add(1, Ordering::Relaxed);
        Admission::Granted { session: id, tag }
    }

    /// A `Release` (`payload`, naming `session`): ends the current session if it is that
    /// one and authentic (true); counts a foreign or unauthenticated release otherwise.
    pub fn release(&self, session: &SessionId, payload: &[u8]) -> bool {
        let mut holder = self.lock_holder();
        if self.authentic(session, payload).is_none() {
            return false;
        }
        self.end_locked(&mut holder, EndReason::Released);
        true
    }

    fn end_locked(&self, holder: &mut Option<Holder>, reason: EndReason) {
        *holder = None;
        *self.ended.lock().unwrap_or_else(|p| p.into_inner()) = Some(reason);
        self.install(CurrentSession {
            id: SessionId::NONE,
            tag: SessionTag::NONE,
            generation: self.next_generation(),
            keys: None,
        });
    }

    /// Ends the session when its master's token, once seen, is gone (called by the network
    /// task every few milliseconds). Returns the holder that was lost.
    pub fn check_holder(&self) -> Option<Holder> {
        let presence = self.presence.get()?;
        let mut holder = self.lock_holder();
        let h = holder.as_ref()?;
        if presence.was_seen(&h.token) && !presence.is_alive(&h.token) {
            let lost = h.clone();
            self.end_locked(&mut holder, EndReason::HolderLost);
            return Some(lost);
        }
        None
    }

    /// Whether the holder's token is present (for the controller's link status): false
    /// with no holder.
    pub fn holder_alive(&self, now_ns: u64) -> bool {
        let holder = self.lock_holder();
        let Some(h) = holder.as_ref() else {
            return false;
        };
        match self.presence.get() {
            Some(p) if p.was_seen(&h.token) => p.is_alive(&h.token),
            Some(_) => now_ns.saturating_sub(h.granted_ns) <= FIRST_COMMAND_GRACE_NS,
            None => true,
        }
    }

    /// Whether a master holds the slave (lock-free).
    pub fn is_held(&self) -> bool {
        self.held.load(Ordering::Acquire)
    }

    /// The reason the last session ended, taken (for the log).
    pub fn take_end_reason(&self) -> Option<EndReason> {
        self.ended.lock().unwrap_or_else(|p| p.into_inner()).take()
    }
}

/// The handshake server's gate: [`Sessions::admit_hello`] on the slave's clock.
impl SessionGate for Sessions {
    fn admit(&self, hello: &Hello, agree: &mut Agree<'_>) -> Admission {
        self.admit_hello(hello, agree, monotonic_ns())
    }
    fn is_current(&self, session: &SessionId) -> bool {
        !session.is_none() && self.current().id == *session
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;
    use std::sync::Arc;

    #[derive(Default)]
    struct FakePresence(Mutex<HashMap<String, bool>>);

    impl FakePresence {
        fn set(&self, zid: &str, alive: bool) {
            self.0.lock().unwrap().insert(zid.into(), alive);
        }
    }

    impl Presence for Arc<FakePresence> {
        fn is_alive(&self, zid: &str) -> bool {
            self.0.lock().unwrap().get(zid).copied().unwrap_or(false)
        }
        fn was_seen(&self, zid: &str) -> bool {
            self.0.lock().unwrap().contains_key(zid)
        }
    }

    fn hello(zid: &str) -> Hello {
        Hello {
            role: teleop_protocol::Role::Master,
            robot: "baxter".into(),
            arm: "left".into(),
            software_version: "t".into(),
            software_name: "teleop-master".into(),
            zid: zid.into(),
            ephemeral_key: PublicKey::NONE,
            identity_key: PublicKey::NONE,
        }
    }

    const KEYS: SessionKeys = SessionKeys {
        master_to_slave: MacKey::from_bytes([1; 32]),
        slave_to_master: MacKey::from_bytes([2; 32]),
    };

    /// `s.admit_hello` with fixed session keys.
    fn hello_at(s: &Sessions, zid: &str, now_ns: u64) -> Admission {
        s.admit_hello(&hello(zid), &mut |_, _| Ok(KEYS), now_ns)
    }

    /// A command payload of `session`, tagged with the test keys.
    fn sealed(session: SessionId) -> Vec<u8> {
        let mut bytes = teleop_protocol::encode_to_vec(&teleop_protocol::Command {
            session,
            ..Default::default()
        })
        .unwrap();
        KEYS.master_to_slave.seal(&mut bytes);
        bytes
    }

    fn command(s: &Sessions, session: &SessionId, recv_ns: u64) -> Option<u64> {
        s.admit_command(session, &sealed(*session), recv_ns)
    }

    const MS: u64 = 1_000_000;

    fn setup() -> (Sessions, Arc<FakePresence>) {
        let s = Sessions::new(100 * MS);
        let p = Arc::new(FakePresence::default());
        s.set_presence(Box::new(Arc::clone(&p)));
        (s, p)
    }

    fn granted(a: Admission) -> SessionId {
        match a {
            Admission::Granted { session, .. } => session,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn only_the_current_session_is_admitted() {
        let (s, p) = setup();
        assert!(
            command(&s, &SessionId::NONE, 1).is_none(),
            "nobody holds it"
        );
        p.set("a", true);
        let id = granted(hello_at(&s, "a", 10 * MS));
        assert!(!id.is_none());
        assert_eq!(command(&s, &id, 11 * MS), Some(s.current().generation));
        assert!(command(&s, &SessionId([7; 16]), 11 * MS).is_none());
        assert!(command(&s, &SessionId::NONE, 11 * MS).is_none());
        assert!(s.probe_answer(&id, &sealed(id)).is_some());
        assert!(s
            .probe_answer(&SessionId([7; 16]), &sealed(SessionId([7; 16])))
            .is_none());
        assert_eq!(s.foreign(), 4);
    }

    #[test]
    fn a_present_holder_makes_others_busy_and_a_silent_or_lost_one_is_replaced() {
        let (s, p) = setup();
        p.set("a", true);
        p.set("b", true);
        let a = granted(hello_at(&s, "a", 0));
        command(&s, &a, 50 * MS);
        match hello_at(&s, "b", 100 * MS) {
            Admission::Busy { zid, software, .. } => {
                assert_eq!(zid, "a");
                assert_eq!(software, "teleop-master");
            }
            other => panic!("{other:?}"),
        }
        assert!(command(&s, &a, 120 * MS).is_some(), "a keeps it");
        // a's commands stop: 100 ms later it is stale and b takes over.
        let b = granted(hello_at(&s, "b", 221 * MS));
        assert_ne!(a, b);
        assert!(command(&s, &a, 222 * MS).is_none(), "a's session is gone");
        assert_eq!(s.take_end_reason(), Some(EndReason::TakenOver));
        // b's token vanishes: the session ends at once.
        command(&s, &b, 230 * MS);
        p.set(&KEYS.presence_name(&b), false);
        assert_eq!(s.check_holder().map(|h| h.zid), Some("b".into()));
        assert!(!s.is_held());
        assert!(command(&s, &b, 231 * MS).is_none());
    }

    #[test]
    fn presence_follows_the_token_the_session_names_not_the_zenoh_id() {
        let (s, p) = setup();
        let a = granted(hello_at(&s, "a", 0));
        let token = KEYS.presence_name(&a);
        assert_eq!(s.holder().unwrap().token, token);
        assert_eq!(token.len(), 32);
        // The holder's session token is up; one at its zenoh id comes and goes: nothing.
        p.set(&token, true);
        p.set("a", true);
        p.set("a", false);
        assert_eq!(s.check_holder(), None);
        assert!(s.is_held() && s.holder_alive(10 * MS));
        // One at its zenoh id stays up while the session's token goes: the holder is lost.
        p.set("a", true);
        p.set(&token, false);
        assert_eq!(s.check_holder().map(|h| h.zid), Some("a".into()));
        assert!(!s.is_held());
    }

    #[test]
    fn a_fresh_grant_is_held_through_the_grace_then_needs_commands() {
        let (s, p) = setup();
        p.set("a", true);
        let a = granted(hello_at(&s, "a", 0));
        assert!(matches!(
            hello_at(&s, "b", FIRST_COMMAND_GRACE_NS),
            Admission::Busy { .. }
        ));
        let b = granted(hello_at(&s, "b", FIRST_COMMAND_GRACE_NS + 1));
        assert_ne!(a, b);
    }

    #[test]
    fn release_ends_only_its_own_session() {
        let (s, p) = setup();
        p.set("a", true);
        let a = granted(hello_at(&s, "a", 0));
        let g = s.current().generation;
        assert!(!s.release(&SessionId([1; 16]), &sealed(SessionId([1; 16]))));
        assert!(s.is_held());
        assert!(s.release(&a, &sealed(a)));
        assert!(!s.is_held());
        assert!(s.current().generation > g);
        assert!(!s.release(&a, &sealed(a)), "twice is foreign");
        assert_eq!(s.foreign(), 2);
    }

    #[test]
    fn a_message_of_the_session_with_a_bad_tag_changes_nothing() {
        let (s, p) = setup();
        p.set("a", true);
        let a = granted(hello_at(&s, "a", 0));
        let g = s.current().generation;
        let mut forged = sealed(a);
        let last = forged.len() - 1;
        forged[last] ^= 1;
        assert!(s.admit_command(&a, &forged, 10 * MS).is_none());
        assert!(s.probe_answer(&a, &forged).is_none());
        assert!(!s.release(&a, &forged));
        assert!(s.is_held(), "a forged release ends nothing");
        assert_eq!(s.current().generation, g);
        assert_eq!((s.unauthenticated(), s.foreign()), (3, 0));
        // A forged command renews nothing: after the grace the holder is stale.
        assert!(matches!(
            hello_at(&s, "b", FIRST_COMMAND_GRACE_NS + 1),
            Admission::Granted { .. }
        ));
    }

    #[test]
    fn only_authorised_operators_are_admitted() {
        let (s, p) = setup();
        p.set("a", true);
        let alice = teleop_protocol::auth::Identity::generate().public();
        let mallory = teleop_protocol::auth::Identity::generate().public();
        s.set_authorized_operators(vec![(alice, "alice".into())]);
        for key in [PublicKey::NONE, mallory] {
            let h = Hello {
                identity_key: key,
                ..hello("m")
            };
            assert_eq!(
                s.admit_hello(&h, &mut |_, _| Ok(KEYS), 0),
                Admission::Refused(Verdict::Unauthorized)
            );
        }
        let h = Hello {
            identity_key: alice,
            ..hello("a")
        };
        granted(s.admit_hello(&h, &mut |_, _| Ok(KEYS), 0));
        match s.admit_hello(&hello("b"), &mut |_, _| Ok(KEYS), MS) {
            Admission::Refused(Verdict::Unauthorized) => {}
            other => panic!("{other:?}"),
        }
        let h = Hello {
            identity_key: alice,
            ..hello("b")
        };
        match s.admit_hello(&h, &mut |_, _| Ok(KEYS), MS) {
            Admission::Busy { key, .. } => assert_eq!(key, alice, "Busy names the holder's key"),
            other => panic!("{other:?}"),
        }
        assert_eq!(s.unauthorized(), 3);
    }

    #[test]
    fn sessions_are_random_and_never_none() {
        let ids: std::collections::HashSet<_> = (0..1000).map(|_| random_session()).collect();
        assert_eq!(ids.len(), 1000);
        assert!(ids.iter().all(|(id, tag)| !id.is_none() && tag.0 != 0));
    }
}
