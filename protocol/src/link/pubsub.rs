//! Typed publishers with the control QoS; typed subscriptions that decode in zenoh's callback
//! and hand each message to a closure, or store it into a latest-value mailbox.
//!
//! Sealed messages ([`crate::auth`]) go out through [`TypedPublisher::put_sealed`], which
//! tags the encoded bytes with the sender's session key on the publishing thread; a
//! subscriber that checks tags takes the payload next to the decoded message
//! ([`Link::subscribe_raw_with`]) and verifies it before it acts.

use super::{Link, LinkError};
use crate::auth::MacKey;
use crate::codec::{decode, encode, encode_to_vec, DecodeError, WireMessage};
use crate::mailbox::Mailbox;
use crate::throttle::{LogThrottle, Tally};
use crate::time::monotonic_ns;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Messages up to this size are encoded on the stack (the control messages, Command and
/// State, fit: checked at compile time in the codec tests).
const STACK_BUF_LEN: usize = 320;

/// A publisher of one message type with the control QoS: express (no batching),
/// [`Priority::RealTime`], [`CongestionControl::Drop`].
#[derive(Debug)]
pub struct TypedPublisher<M> {
    publisher: zenoh::pubsub::Publisher<'static>,
    key: String,
    sent: AtomicU64,
    _message: PhantomData<fn(&M)>,
}

impl<M: WireMessage> TypedPublisher<M> {
    /// Encodes and sends `msg` (zenoh drops it rather than queue it when congested).
    pub fn put(&self, msg: &M) -> Result<(), LinkError> {
        let mut stack = [0u8; STACK_BUF_LEN];
        let heap;
        let bytes: &[u8] = if M::MAX_ENCODED_LEN <= STACK_BUF_LEN {
            encode(msg, &mut stack)?
        } else {
            heap = encode_to_vec(msg)?;
            &heap
        };
        self.put_bytes(bytes)
    }

    /// Encodes `msg`, tags it with `key` ([`MacKey::seal`]) and sends it.
    pub fn put_sealed(&self, msg: &M, key: &MacKey) -> Result<(), LinkError> {
        let mut stack = [0u8; STACK_BUF_LEN];
        let mut heap;
        let bytes: &mut [u8] = if M::MAX_ENCODED_LEN <= STACK_BUF_LEN {
            let len = encode(msg, &mut stack)?.len();
            &mut stack[..len]
        } else {
            heap = encode_to_vec(msg)?;
            &mut heap
        };
        key.seal(bytes);
        self.put_bytes(bytes)
    }

    /// Sends already encoded bytes (benchmarks and misbehaving-peer tests use it).
    pub fn put_bytes(&self, bytes: &[u8]) -> Result<(), LinkError> {
        self.publisher
            .put(bytes)
            .wait()
            .map_err(|e| LinkError::Publish {
                key: self.key.clone(),
                reason: crate::link::zenoh_reason(e),
            })?;
        self.sent.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Whether a subscriber matching this key is known (declarations propagate
    /// asynchronously: messages published before the peer's subscriber is known are lost).
    pub async fn has_subscribers(&self) -> bool {
        self.publisher
            .matching_status()
            .await
            .is_ok_and(|status| status.matching())
    }

    /// Waits until [`TypedPublisher::has_subscribers`] holds; false if `timeout` passed.
    pub async fn wait_for_subscribers(&self, timeout: std::time::Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            if self.has_subscribers().await {
                return true;
            }
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(std::time::Duration::from_millis(2)).await;
        }
    }

    /// How many messages were handed to zenoh.
    pub fn sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }

    /// The key expression.
    pub fn key(&self) -> &str {
        &self.key
    }
}

/// A decoded message and when it arrived (the receiver's [`monotonic_ns`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<M> {
    /// The message.
    pub msg: M,
    /// Receiver clock when zenoh delivered it, nanoseconds.
    pub recv_ns: u64,
}

/// What a subscriber counted (a snapshot).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct SubscriberCounts {
    /// Payloads delivered by zenoh.
    pub received: u64,
    /// Payloads decoded and stored.
    pub decoded: u64,
    /// Payloads that failed to decode (all reasons, version mismatches included).
    pub decode_errors: u64,
    /// Of those, payloads of another protocol version.
    pub version_mismatches: u64,
}

#[derive(Debug, Default)]
struct Counters {
    received: AtomicU64,
    decoded: AtomicU64,
    decode_errors: AtomicU64,
    version_mismatches: AtomicU64,
    /// The decode-error warning, at most once a second: the sender decides how many.
    log: LogThrottle,
}

impl Counters {
    fn snapshot(&self) -> SubscriberCounts {
        SubscriberCounts {
            received: self.received.load(Ordering::Relaxed),
            decoded: self.decoded.load(Ordering::Relaxed),
            decode_errors: self.decode_errors.load(Ordering::Relaxed),
            version_mismatches: self.version_mismatches.load(Ordering::Relaxed),
        }
    }

    /// Counts a decode error and logs it unless one was logged within the last second;
    /// what the line said, if one was written.
    fn decode_error(&self, key: &str, err: &DecodeError, now_ns: u64) -> Option<Tally> {
        self.decode_errors.fetch_add(1, Ordering::Relaxed);
        if matches!(err, DecodeError::VersionMismatch { .. }) {
            self.version_mismatches.fetch_add(1, Ordering::Relaxed);
        }
        let tally = self.log.hit(now_ns)?;
        tracing::warn!(
            key,
            error = %err,
            suppressed = tally.suppressed,
            total = tally.total,
            "dropping undecodable payload"
        );
        Some(tally)
    }
}

/// A subscription that decodes every payload in zenoh's callback and hands it to a closure
/// ([`Link::subscribe_with`]); what it counted, and its undeclaration.
///
/// Dropping it undeclares the subscription.
#[derive(Debug)]
pub struct Subscription {
    subscriber: zenoh::pubsub::Subscriber<()>,
    counters: Arc<Counters>,
    key: String,
}

impl Subscription {
    /// What was counted so far.
    pub fn counts(&self) -> SubscriberCounts {
        self.counters.snapshot()
    }

    /// The key expression.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Undeclares the subscription and waits until zenoh has done it. Do this before closing
    /// the session: the peers then stop sending, whereas a session closed with the data still
    /// flowing can receive a sample after its tables are gone (zenoh logs an error for it).
    pub async fn undeclare(self) -> Result<(), LinkError> {
        let key = self.key;
        self.subscriber
            .undeclare()
            .await
            .map_err(|e| LinkError::Declare {
                what: "subscriber (undeclare)",
                key,
                reason: crate::link::zenoh_reason(e),
            })
    }
}

/// A subscription that stores every decoded message into a latest-value mailbox
/// ([`Link::subscribe`]).
///
/// Dropping it undeclares the subscription.
#[derive(Debug)]
pub struct TypedSubscriber<M: Copy> {
    subscription: Subscription,
    mailbox: Arc<Mailbox<Received<M>>>,
}

impl<M: Copy> TypedSubscriber<M> {
    /// The mailbox the subscriber writes; hand a clone to the loop that reads it.
    pub fn mailbox(&self) -> &Arc<Mailbox<Received<M>>> {
        &self.mailbox
    }

    /// The newest message, if any arrived.
    pub fn latest(&self) -> Option<Received<M>> {
        self.mailbox.load()
    }

    /// What was counted so far.
    pub fn counts(&self) -> SubscriberCounts {
        self.subscription.counts()
    }

    /// The key expression.
    pub fn key(&self) -> &str {
        self.subscription.key()
    }

    /// See [`Subscription::undeclare`].
    pub async fn undeclare(self) -> Result<(), LinkError> {
        self.subscription.undeclare().await
    }
}

impl Link {
    /// Declares a publisher of `M` on `key` with the control QoS.
    pub async fn publisher<M: WireMessage>(
        &self,
        key: &str,
    ) -> Result<TypedPublisher<M>, LinkError> {
        let publisher = self
            .session()
            .declare_publisher(key.to_owned())
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::RealTime)
            .express(true)
            .await
            .map_err(|e| LinkError::Declare {
                what: "publisher",
                key: key.to_owned(),
                reason: crate::link::zenoh_reason(e),
            })?;
        Ok(TypedPublisher {
            publisher,
            key: key.to_owned(),
            sent: AtomicU64::new(0),
            _message: PhantomData,
        })
    }

    /// Declares a subscriber of `M` on `key` that stores into a new mailbox.
    pub async fn subscribe<M>(&self, key: &str) -> Result<TypedSubscriber<M>, LinkError>
    where
        M: WireMessage + Copy + Send + Sync + 'static,
    {
        let mailbox = Arc::new(Mailbox::new());
        let store = Arc::clone(&mailbox);
        let subscription = self
            .subscribe_with(key, move |r: &Received<M>| store.store(*r))
            .await?;
        Ok(TypedSubscriber {
            subscription,
            mailbox,
        })
    }

    /// Declares a subscriber of `M` on `key` that calls `on_message` with every decoded
    /// message (the caller decides what to keep: a filter in front of its own mailbox, a
    /// count, a reply).
    ///
    /// `on_message` runs on zenoh's thread: it must only store or count (no zenoh calls, no
    /// blocking, no waiting for a lock held by a slow thread).
    pub async fn subscribe_with<M, F>(
        &self,
        key: &str,
        on_message: F,
    ) -> Result<Subscription, LinkError>
    where
        M: WireMessage + Copy + Send + 'static,
        F: Fn(&Received<M>) + Send + Sync + 'static,
    {
        self.subscribe_raw_with(key, move |r: &Received<M>, _: &[u8]| on_message(r))
            .await
    }

    /// [`Link::subscribe_with`], handing the closure the payload too (to verify its tag).
    pub async fn subscribe_raw_with<M, F>(
        &self,
        key: &str,
        on_message: F,
    ) -> Result<Subscription, LinkError>
    where
        M: WireMessage + Copy + Send + 'static,
        F: Fn(&Received<M>, &[u8]) + Send + Sync + 'static,
    {
        let counters = Arc::new(Counters::default());
        let (cb_counters, cb_key) = (Arc::clone(&counters), key.to_owned());
        let subscriber = self
            .session()
            .declare_subscriber(key.to_owned())
            .callback(move |sample| {
                let recv_ns = monotonic_ns();
                cb_counters.received.fetch_add(1, Ordering::Relaxed);
                let bytes = sample.payload().to_bytes();
                match decode::<M>(&bytes) {
                    Ok(msg) => {
                        cb_counters.decoded.fetch_add(1, Ordering::Relaxed);
                        on_message(&Received { msg, recv_ns }, &bytes);
                    }
                    Err(err) => {
                        cb_counters.decode_error(&cb_key, &err, recv_ns);
                    }
                }
            })
            .await
            .map_err(|e| LinkError::Declare {
                what: "subscriber",
                key: key.to_owned(),
                reason: crate::link::zenoh_reason(e),
            })?;
        Ok(Subscription {
            subscriber,
            counters,
            key: key.to_owned(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_errors_are_counted_and_logs_rate_limited() {
        let c = Counters::default();
        let err = DecodeError::Truncated { field: "x" };
        let version = DecodeError::VersionMismatch { ours: 1, theirs: 2 };
        assert!(
            c.decode_error("k", &err, 10).is_some(),
            "the first is logged"
        );
        // Within the second after the first line: counted, not logged.
        assert_eq!(c.decode_error("k", &version, 20), None);
        assert_eq!(c.decode_error("k", &err, 30), None);
        let next = c.decode_error("k", &err, 10 + crate::throttle::LOG_INTERVAL_NS);
        assert_eq!(
            next,
            Some(Tally {
                suppressed: 2,
                total: 4
            })
        );
        let s = c.snapshot();
        assert_eq!(s.decode_errors, 4);
        assert_eq!(s.version_mismatches, 1);
    }
}
