//! Answering probes: the slave side of the raw link measurement.
//!
//! The answer is published from zenoh's callback. This is the one exception to "callbacks
//! only store": an express put with `Drop` congestion control never blocks, and answering
//! in place keeps the probe path free of any scheduling delay that would hide the link's own.

use super::{Link, LinkError, TypedPublisher};
use crate::auth::MacKey;
use crate::codec::decode;
use crate::keys::KeySpace;
use crate::throttle::LogThrottle;
use crate::time::monotonic_ns;
use crate::{throttled, Probe, ProbeReply, SessionTag};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

#[derive(Debug, Default)]
struct ProbeCounts {
    answered: AtomicU64,
    invalid: AtomicU64,
    refused: AtomicU64,
    /// The malformed-probe warning, at most once a second: the sender decides how many.
    invalid_log: LogThrottle,
}

/// Answers each [`Probe`] on `probe` that its gate admits with a [`ProbeReply`] on
/// `probe_reply`; dropping it stops answering. Malformed probes are dropped, counted and
/// logged (at most once a second); probes the gate refuses are counted and not answered.
#[derive(Debug)]
pub struct ProbeResponder {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    counts: Arc<ProbeCounts>,
}

impl ProbeResponder {
    /// Probes answered.
    pub fn answered(&self) -> u64 {
        self.counts.answered.load(Ordering::Relaxed)
    }

    /// Payloads on the probe key that did not decode (or whose answer could not be sent).
    pub fn invalid(&self) -> u64 {
        self.counts.invalid.load(Ordering::Relaxed)
    }

    /// Probes the gate refused (another session's), not answered.
    pub fn refused(&self) -> u64 {
        self.counts.refused.load(Ordering::Relaxed)
    }
}

impl Link {
    /// Starts answering probes of `keys`. `gate` decides from zenoh's callback (so it must
    /// not block) whether a probe (decoded, and its payload to verify) is answered, with
    /// which session tag and tagged with which key (`None`: a zero tag): the slave answers
    /// only its current session's authentic probes; a bare link benchmark answers all.
    pub async fn serve_probes<G>(
        &self,
        keys: &KeySpace,
        gate: G,
    ) -> Result<ProbeResponder, LinkError>
    where
        G: Fn(&Probe, &[u8]) -> Option<(SessionTag, Option<MacKey>)> + Send + Sync + 'static,
    {
        let replies: Arc<TypedPublisher<ProbeReply>> =
            Arc::new(self.publisher(&keys.probe_reply()).await?);
        let counts = Arc::new(ProbeCounts::default());
        let cb_counts = Arc::clone(&counts);
        let key = keys.probe();
        let subscriber = self
            .session()
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let recv_ns = monotonic_ns();
                let bytes = sample.payload().to_bytes();
                let probe = match decode::<Probe>(&bytes) {
                    Ok(p) => p,
                    Err(e) => {
                        cb_counts.invalid.fetch_add(1, Ordering::Relaxed);
                        throttled!(
                            cb_counts.invalid_log,
                            warn,
                            error = %e,
                            "malformed probe dropped"
                        );
                        return;
                    }
                };
                let Some((session_tag, key)) = gate(&probe, &bytes) else {
                    cb_counts.refused.fetch_add(1, Ordering::Relaxed);
                    return;
                };
                let reply = ProbeReply {
                    session_tag,
                    seq: probe.seq,
                    echo_sent_ns: probe.sent_ns,
                    recv_ns,
                    sent_ns: monotonic_ns(),
                };
                let sent = match key {
                    Some(key) => replies.put_sealed(&reply, &key),
                    None => replies.put(&reply),
                };
                match sent {
                    Ok(()) => cb_counts.answered.fetch_add(1, Ordering::Relaxed),
                    Err(_) => cb_counts.invalid.fetch_add(1, Ordering::Relaxed),
                };
            })
            .await
            .map_err(|e| LinkError::Declare {
                what: "probe subscriber",
                key,
                reason: crate::link::zenoh_reason(e),
            })?;
        Ok(ProbeResponder {
            _subscriber: subscriber,
            counts,
        })
    }
}
