//! Liveliness: the slave declares `alive/slave`, the master holding a session
//! `alive/master/<name>`, `name` derived from the session's keys
//! ([`crate::auth::SessionKeys::presence_name`]); the master watches the slave's token
//! ([`PeerWatcher`]), the slave every master's ([`MasterWatcher`]), so that it knows whether
//! the one holding its session is still there.
//!
//! Why the session names the master's token, not its zenoh id: zenoh does not authenticate
//! tokens, and a zenoh id is on the wire (in the hello, in every `Busy`), so a peer that read
//! one could declare the holder's token too and keep it up after the holder was gone (zenoh
//! reports one key's tokens as one: the slave never saw the holder leave, and kept its
//! session). The session's name
//! is known to the two ends of the key agreement only, until the master declares it; the
//! slave looks the holder up by that name, so a token anywhere else is nobody's. A master
//! declares its token after the handshake, one per session.
//!
//! A token vanishes at once when its session closes cleanly and after the link lease when
//! the peer crashes or the network breaks ([`super::LinkConfig::lease_ms`]). Losing the
//! peer's token is an event both sides act on (the slave holds, the master fades force).
//!
//! The slave watches a wildcard (`alive/master/*`), so any peer that reaches it decides how
//! many tokens come and go there: each is counted ([`MasterWatcher::losses`]), and their
//! log lines go through a [`LogThrottle`] (the first at once, then one a second with the
//! count), so that a peer declaring tokens in a loop cannot write the slave's log at its pace.

use super::{Link, LinkError};
use crate::common::Role;
use crate::keys::KeySpace;
use crate::throttle::LogThrottle;
use crate::throttled;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use zenoh::sample::SampleKind;

/// This side's liveliness token; dropping it withdraws the token.
#[derive(Debug)]
pub struct AliveToken {
    _token: zenoh::liveliness::LivelinessToken,
    key: String,
}

impl AliveToken {
    /// The token's key expression.
    pub fn key(&self) -> &str {
        &self.key
    }
}

/// What is known of the peer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum PeerPresence {
    /// The peer's token was never seen.
    NeverSeen,
    /// The peer's token is present.
    Alive,
    /// The peer's token was present and has vanished.
    Lost,
}

#[derive(Debug, Default)]
struct Presence {
    appeared: AtomicU64,
    lost: AtomicU64,
}

impl Presence {
    fn get(&self) -> PeerPresence {
        let lost = self.lost.load(Ordering::Acquire);
        let appeared = self.appeared.load(Ordering::Acquire);
        if appeared == 0 {
            PeerPresence::NeverSeen
        } else if appeared > lost {
            PeerPresence::Alive
        } else {
            PeerPresence::Lost
        }
    }
}

/// Watches the peer's liveliness token. Reads are lock-free; a tokio `watch` channel
/// ([`PeerWatcher::subscribe`]) wakes async code on every change.
#[derive(Debug)]
pub struct PeerWatcher {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    presence: Arc<Presence>,
    changes: tokio::sync::watch::Receiver<PeerPresence>,
}

impl PeerWatcher {
    /// The peer's presence now.
    pub fn presence(&self) -> PeerPresence {
        self.presence.get()
    }

    /// Whether the peer's token is present.
    pub fn is_alive(&self) -> bool {
        self.presence() == PeerPresence::Alive
    }

    /// How many times the token appeared.
    pub fn appearances(&self) -> u64 {
        self.presence.appeared.load(Ordering::Acquire)
    }

    /// How many times it vanished.
    pub fn losses(&self) -> u64 {
        self.presence.lost.load(Ordering::Acquire)
    }

    /// A receiver that is notified at every change.
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<PeerPresence> {
        self.changes.clone()
    }

    /// Waits until the presence is `wanted`; false if `timeout` passed first.
    pub async fn wait_for(&self, wanted: PeerPresence, timeout: Duration) -> bool {
        let mut rx = self.changes.clone();
        tokio::time::timeout(timeout, rx.wait_for(|p| *p == wanted))
            .await
            .is_ok_and(|r| r.is_ok())
    }
}

impl Link {
    /// Declares the slave's liveliness token, `alive/slave`.
    pub async fn declare_slave_alive(&self, keys: &KeySpace) -> Result<AliveToken, LinkError> {
        self.declare_token(keys.alive(Role::Slave)).await
    }

    /// Declares the token of the master holding `session` (whose keys are `session_keys`):
    /// `alive/master/<SessionKeys::presence_name>`. Dropping it (at the session's end, before
    /// the next handshake) withdraws it.
    pub async fn declare_holder_alive(
        &self,
        keys: &KeySpace,
        session: &crate::SessionId,
        session_keys: &crate::auth::SessionKeys,
    ) -> Result<AliveToken, LinkError> {
        let key = keys.alive_master(&session_keys.presence_name(session))?;
        self.declare_token(key).await
    }

    async fn declare_token(&self, key: String) -> Result<AliveToken, LinkError> {
        let token = self
            .session()
            .liveliness()
            .declare_token(key.clone())
            .await
            .map_err(|e| LinkError::Declare {
                what: "liveliness token",
                key: key.clone(),
                reason: crate::link::zenoh_reason(e),
            })?;
        Ok(AliveToken { _token: token, key })
    }

    /// Watches the liveliness token of `peer` (history on: a token already present counts as
    /// an appearance).
    pub async fn watch_peer(&self, keys: &KeySpace, peer: Role) -> Result<PeerWatcher, LinkError> {
        let key = keys.alive(peer);
        let presence = Arc::new(Presence::default());
        let (tx, rx) = tokio::sync::watch::channel(PeerPresence::NeverSeen);
        let cb_presence = Arc::clone(&presence);
        let cb_key = key.clone();
        let subscriber = self
            .watch_tokens(key, move |sample| {
                match sample.kind() {
                    SampleKind::Put => {
                        cb_presence.appeared.fetch_add(1, Ordering::AcqRel);
                        tracing::info!(key = %cb_key, "peer appeared");
                    }
                    SampleKind::Delete => {
                        cb_presence.lost.fetch_add(1, Ordering::AcqRel);
                        // A peer that stops cleanly goes the same way: the owner of the
                        // watcher warns when the loss was not its own stop's doing.
                        tracing::info!(key = %cb_key, "peer lost");
                    }
                }
                tx.send_replace(cb_presence.get());
            })
            .await?;
        Ok(PeerWatcher {
            _subscriber: subscriber,
            presence,
            changes: rx,
        })
    }
}

/// Every master token seen: its name (the last key segment) → present now. Updated from
/// zenoh's callback; read by the slave's network task (never by its control thread).
#[derive(Debug)]
pub struct MasterWatcher {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    masters: Arc<std::sync::Mutex<std::collections::HashMap<String, bool>>>,
    lost: TokenLosses,
}

/// How many master tokens vanished so far (a handle that outlives a boxed watcher).
#[derive(Debug, Clone, Default)]
pub struct TokenLosses(Arc<AtomicU64>);

impl TokenLosses {
    /// The count now.
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Acquire)
    }
}

impl MasterWatcher {
    /// How many master tokens vanished so far (any master's: a clean exit counts too).
    pub fn losses(&self) -> TokenLosses {
        self.lost.clone()
    }

    /// Whether the master token named `name` (`alive/master/<name>`) is present.
    pub fn is_alive(&self, name: &str) -> bool {
        self.masters
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(name)
            .copied()
            .unwrap_or(false)
    }

    /// Whether the master token named `name` was ever seen (present or gone).
    pub fn was_seen(&self, name: &str) -> bool {
        self.masters
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .contains_key(name)
    }

    /// How many master tokens are present.
    pub fn alive_count(&self) -> usize {
        self.masters
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .values()
            .filter(|a| **a)
            .count()
    }
}

impl Link {
    /// Watches every master's token under `alive/master/*` (history on).
    pub async fn watch_masters(&self, keys: &KeySpace) -> Result<MasterWatcher, LinkError> {
        let key = keys.alive_masters();
        let masters: Arc<std::sync::Mutex<std::collections::HashMap<String, bool>>> =
            Arc::default();
        let cb_masters = Arc::clone(&masters);
        let lost = TokenLosses::default();
        let cb_lost = lost.clone();
        let (appeared_log, lost_log) = (LogThrottle::per_second(), LogThrottle::per_second());
        let subscriber = self
            .watch_tokens(key, move |sample| {
                let Some(name) = sample.key_expr().as_str().rsplit('/').next() else {
                    return;
                };
                let alive = sample.kind() == SampleKind::Put;
                if alive {
                    throttled!(appeared_log, info, token = name, "master token appeared");
                } else {
                    cb_lost.0.fetch_add(1, Ordering::AcqRel);
                    // Every master's token, the holder's or not, ends like this at a clean
                    // exit too: the slave's session authority warns when it was the
                    // holder's and no release came first.
                    throttled!(lost_log, info, token = name, "master token lost");
                }
                cb_masters
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(name.to_owned(), alive);
            })
            .await?;
        Ok(MasterWatcher {
            _subscriber: subscriber,
            masters,
            lost,
        })
    }

    /// A liveliness subscriber on `key` with history (a token already present is reported as
    /// it appears), calling `on_sample` from zenoh's callback.
    async fn watch_tokens(
        &self,
        key: String,
        on_sample: impl Fn(zenoh::sample::Sample) + Send + Sync + 'static,
    ) -> Result<zenoh::pubsub::Subscriber<()>, LinkError> {
        self.session()
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .callback(on_sample)
            .await
            .map_err(|e| LinkError::Declare {
                what: "liveliness subscriber",
                key,
                reason: crate::link::zenoh_reason(e),
            })
    }
}
