//! One direction of a link on a virtual clock: messages go in with a send time and come out
//! when their arrival time has passed, impaired by an [`Impairer`].

use super::{Fate, Impairer, Impairment, ImpairmentError};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

#[derive(Debug)]
struct InFlight<T> {
    at_ns: u64,
    order: u64,
    msg: T,
}

impl<T> PartialEq for InFlight<T> {
    fn eq(&self, other: &Self) -> bool {
        (self.at_ns, self.order) == (other.at_ns, other.order)
    }
}
impl<T> Eq for InFlight<T> {}
impl<T> PartialOrd for InFlight<T> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl<T> Ord for InFlight<T> {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.at_ns, self.order).cmp(&(other.at_ns, other.order))
    }
}

/// Counters of a [`VirtualLink`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Messages handed to the link.
    pub sent: u64,
    /// Messages the model lost.
    pub lost: u64,
    /// Extra copies the model delivered.
    pub duplicated: u64,
    /// Messages delivered (copies included).
    pub delivered: u64,
}

/// One direction of a virtual link carrying messages of type `T`.
#[derive(Debug)]
pub struct VirtualLink<T> {
    impairer: Impairer,
    queue: BinaryHeap<Reverse<InFlight<T>>>,
    order: u64,
    counters: LinkCounters,
}

impl<T: Clone> VirtualLink<T> {
    /// A link with the given impairment and seed, its clock starting at `origin_ns`.
    pub fn new(config: Impairment, seed: u64, origin_ns: u64) -> Result<Self, ImpairmentError> {
        Ok(Self {
            impairer: Impairer::new(config, seed, origin_ns)?,
            queue: BinaryHeap::new(),
            order: 0,
            counters: LinkCounters::default(),
        })
    }

    /// Sends `msg` of `size_bytes` at `now_ns`.
    pub fn send(&mut self, now_ns: u64, msg: T, size_bytes: usize) {
        self.counters.sent += 1;
        match self.impairer.decide(now_ns, size_bytes) {
            Fate::Lost => self.counters.lost += 1,
            Fate::Deliver { at_ns, copies } => {
                for copy in 0..copies {
                    if copy > 0 {
                        self.counters.duplicated += 1;
                    }
                    self.order += 1;
                    self.queue.push(Reverse(InFlight {
                        at_ns,
                        order: self.order,
                        msg: msg.clone(),
                    }));
                }
            }
        }
    }

    /// The next message whose arrival time is at or before `now_ns`, in arrival order.
    pub fn recv(&mut self, now_ns: u64) -> Option<T> {
        if self.queue.peek().is_some_and(|m| m.0.at_ns <= now_ns) {
            self.counters.delivered += 1;
            self.queue.pop().map(|m| m.0.msg)
        } else {
            None
        }
    }

    /// Messages in flight.
    pub fn in_flight(&self) -> usize {
        self.queue.len()
    }

    /// Counters so far.
    pub fn counters(&self) -> LinkCounters {
        self.counters
    }
}
