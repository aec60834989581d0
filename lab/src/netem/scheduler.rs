//! Releases queued packets at their arrival times, in arrival order, from one thread.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

struct Item<T> {
    at_ns: u64,
    order: u64,
    payload: T,
}

impl<T> PartialEq for Item<T> {
    fn eq(&self, o: &Self) -> bool {
        (self.at_ns, self.order) == (o.at_ns, o.order)
    }
}
impl<T> Eq for Item<T> {}
impl<T> PartialOrd for Item<T> {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl<T> Ord for Item<T> {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (self.at_ns, self.order).cmp(&(o.at_ns, o.order))
    }
}

struct Queue<T> {
    heap: BinaryHeap<Reverse<Item<T>>>,
    order: u64,
}

/// A delivery thread: `push(at_ns, payload)` from any thread; the scheduler calls `deliver`
/// with each payload once `at_ns` (on the proxy's clock) has passed.
///
/// It sleeps until shortly before the next release and spins the last stretch, so packets
/// leave within a few microseconds of their time without burning a core when idle.
pub struct Scheduler<T: Send + 'static> {
    shared: Arc<(Mutex<Queue<T>>, Condvar)>,
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl<T: Send + 'static> std::fmt::Debug for Scheduler<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scheduler").finish_non_exhaustive()
    }
}

/// How long before a release the scheduler stops sleeping and starts spinning.
const SPIN_WINDOW: Duration = Duration::from_micros(200);

impl<T: Send + 'static> Scheduler<T> {
    /// Starts the thread; `origin` is the clock `at_ns` is measured on.
    pub fn start(
        name: &str,
        origin: Instant,
        mut deliver: impl FnMut(T) + Send + 'static,
    ) -> std::io::Result<Self> {
        let shared = Arc::new((
            Mutex::new(Queue {
                heap: BinaryHeap::new(),
                order: 0,
            }),
            Condvar::new(),
        ));
        let stop = Arc::new(AtomicBool::new(false));
        let (s2, stop2) = (shared.clone(), stop.clone());
        let handle = std::thread::Builder::new()
            .name(name.to_owned())
            .spawn(move || {
                let (lock, cv) = &*s2;
                let mut q = lock.lock().expect("scheduler queue poisoned");
                while !stop2.load(Ordering::Acquire) {
                    let now_ns = super::ns_since(origin);
                    match q.heap.peek().map(|i| i.0.at_ns) {
                        Some(at) if at <= now_ns => {
                            let item = q.heap.pop().expect("peeked").0;
                            drop(q);
                            deliver(item.payload);
                            q = lock.lock().expect("scheduler queue poisoned");
                        }
                        Some(at) => {
                            let wait = Duration::from_nanos(at - now_ns);
                            if wait > SPIN_WINDOW {
                                q = cv
                                    .wait_timeout(q, wait - SPIN_WINDOW)
                                    .expect("scheduler queue poisoned")
                                    .0;
                            } else {
                                drop(q);
                                std::hint::spin_loop();
                                std::thread::yield_now();
                                q = lock.lock().expect("scheduler queue poisoned");
                            }
                        }
                        None => {
                            q = cv
                                .wait_timeout(q, Duration::from_millis(50))
                                .expect("scheduler queue poisoned")
                                .0;
                        }
                    }
                }
            })?;
        Ok(Self {
            shared,
            stop,
            handle: Some(handle),
        })
    }

    /// Queues `payload` for release at `at_ns`.
    pub fn push(&self, at_ns: u64, payload: T) {
        let (lock, cv) = &*self.shared;
        let mut q = lock.lock().expect("scheduler queue poisoned");
        q.order += 1;
        let order = q.order;
        q.heap.push(Reverse(Item {
            at_ns,
            order,
            payload,
        }));
        cv.notify_one();
    }
}

impl<T: Send + 'static> Drop for Scheduler<T> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        self.shared.1.notify_all();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
