//! Answering probes: the slave side of the raw link measurement.
//!
//! The answer is published from zenoh's callback. This is the one exception to "callbacks
//! only store": an express put with `Drop` congestion control never blocks, and answering
//! in place keeps the probe path free of any scheduling delay that would hide the link's own.

use super::{Link, LinkError, TypedPublisher};
use crate::codec::decode;
use crate::keys::KeySpace;
use crate::time::monotonic_ns;
use crate::{Probe, ProbeReply};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

#[derive(Debug, Default)]
struct ProbeCounts {
    answered: AtomicU64,
    invalid: AtomicU64,
}

/// Answers every [`Probe`] on `probe` with a [`ProbeReply`] on `probe_reply`; dropping it
/// stops answering.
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
}

impl Link {
    /// Starts answering probes of `keys`.
    pub async fn serve_probes(&self, keys: &KeySpace) -> Result<ProbeResponder, LinkError> {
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
                let answered = decode::<Probe>(&sample.payload().to_bytes()).map(|probe| {
                    replies.put(&ProbeReply {
                        seq: probe.seq,
                        echo_sent_ns: probe.sent_ns,
                        recv_ns,
                        sent_ns: monotonic_ns(),
                    })
                });
                match answered {
                    Ok(Ok(())) => cb_counts.answered.fetch_add(1, Ordering::Relaxed),
                    _ => cb_counts.invalid.fetch_add(1, Ordering::Relaxed),
                };
            })
            .await
            .map_err(|e| LinkError::Declare {
                what: "probe subscriber",
                key,
                reason: e.to_string(),
            })?;
        Ok(ProbeResponder {
            _subscriber: subscriber,
            counts,
        })
    }
}
