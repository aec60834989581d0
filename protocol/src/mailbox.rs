//! A lock-free, allocation-free "latest value" slot between the network and a 1 kHz loop.
//!
//! The network side stores every message it receives; the control loop loads the newest one
//! once per tick and never waits for the writer. Old values are overwritten, never queued: a
//! late control message is worthless.
//!
//! # How it works
//! The mailbox holds [`SLOTS`] buffers, a `published` word (store count and the index of the
//! buffer holding the newest value) and one reader count per buffer. The writer copies a new
//! value into a buffer that is neither published nor being read, then publishes it with one
//! atomic store. A reader announces itself on the published buffer, checks that the buffer is
//! still the published one (otherwise it retries), copies the value and leaves. The writer
//! therefore never writes a buffer a reader is copying: there are no torn reads and no data
//! races, only atomics and plain copies of `T: Copy`. Readers are lock-free (a retry needs a
//! new store in between); the writer never waits unless more than `SLOTS - 1` loads are in
//! flight at the same instant.
//!
//! The mailbox is designed for one writer. Concurrent stores are still safe: they are
//! serialized by a flag (the second writer spins until the first has published).

use core::cell::UnsafeCell;
use core::mem::MaybeUninit;
use core::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// Number of buffers of a mailbox.
pub const SLOTS: usize = 4;
const INDEX_BITS: u32 = 2;
const INDEX_MASK: u64 = (1 << INDEX_BITS) - 1;

/// A single-slot latest-value mailbox for `Copy` values.
pub struct Mailbox<T: Copy> {
    /// `(stores << INDEX_BITS) | index`; 0 while nothing was stored.
    published: AtomicU64,
    writing: AtomicBool,
    readers: [AtomicU32; SLOTS],
    slots: [UnsafeCell<MaybeUninit<T>>; SLOTS],
}

// SAFETY: a buffer is written only while it is neither published nor counted by a reader,
// and read only while counted and published (see the module docs), so shared access never
// races; `T: Send` because values move between threads by copy.
unsafe impl<T: Copy + Send> Sync for Mailbox<T> {}
// SAFETY: the mailbox owns plain copies of `T`.
unsafe impl<T: Copy + Send> Send for Mailbox<T> {}

impl<T: Copy> core::fmt::Debug for Mailbox<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Mailbox")
            .field("stores", &self.stores())
            .finish_non_exhaustive()
    }
}

impl<T: Copy> Default for Mailbox<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Copy> Mailbox<T> {
    /// An empty mailbox.
    pub const fn new() -> Self {
        Mailbox {
            published: AtomicU64::new(0),
            writing: AtomicBool::new(false),
            readers: [const { AtomicU32::new(0) }; SLOTS],
            slots: [const { UnsafeCell::new(MaybeUninit::uninit()) }; SLOTS],
        }
    }

    /// How many values were stored so far (the version of the newest value).
    #[inline]
    pub fn stores(&self) -> u64 {
        self.published.load(Ordering::Acquire) >> INDEX_BITS
    }

    /// Replaces the newest value. Never allocates; never waits for readers in practice.
    pub fn store(&self, value: T) {
        while self
            .writing
            .compare_exchange_weak(false, true, Ordering::Acquire, Ordering::Relaxed)
            .is_err()
        {
            core::hint::spin_loop();
        }
        // Only the writer holding the flag changes `published`.
        let current = self.published.load(Ordering::Relaxed);
        let stores = current >> INDEX_BITS;
        let current_index = if stores == 0 {
            usize::MAX
        } else {
            (current & INDEX_MASK) as usize
        };
        let index = loop {
            let free = (1..=SLOTS)
                .map(|k| (current_index.wrapping_add(k)) % SLOTS)
                .find(|&i| i != current_index && self.readers[i].load(Ordering::SeqCst) == 0);
            match free {
                Some(i) => break i,
                None => core::hint::spin_loop(),
            }
        };
        // SAFETY: buffer `index` is not published and no reader counts it; a reader that
        // counts it later re-checks `published`, sees another index and leaves it untouched.
        unsafe { (*self.slots[index].get()).write(value) };
        self.published.store(
            ((stores + 1) << INDEX_BITS) | index as u64,
            Ordering::SeqCst,
        );
        self.writing.store(false, Ordering::Release);
    }

    /// The newest value, if any was stored. Never blocks.
    #[inline]
    pub fn load(&self) -> Option<T> {
        self.load_versioned().map(|(_, v)| v)
    }

    /// The newest value and its version (the store count when it was stored, from 1), so a
    /// reader can tell a new value from one it has seen.
    pub fn load_versioned(&self) -> Option<(u64, T)> {
        loop {
            let seen = self.published.load(Ordering::SeqCst);
            if seen == 0 {
                return None;
            }
            let index = (seen & INDEX_MASK) as usize;
            self.readers[index].fetch_add(1, Ordering::SeqCst);
            let now = self.published.load(Ordering::SeqCst);
            if (now & INDEX_MASK) as usize == index {
                // SAFETY: buffer `index` is published (so fully written before the store we
                // just read) and counted by us, so the writer will not pick it until we leave.
                let value = unsafe { (*self.slots[index].get()).assume_init_read() };
                self.readers[index].fetch_sub(1, Ordering::Release);
                return Some((now >> INDEX_BITS, value));
            }
            self.readers[index].fetch_sub(1, Ordering::Release);
        }
    }

    /// The newest value if its version is above `seen_version`, with its version.
    #[inline]
    pub fn load_newer(&self, seen_version: u64) -> Option<(u64, T)> {
        if self.stores() <= seen_version {
            return None;
        }
        self.load_versioned().filter(|(v, _)| *v > seen_version)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn empty_then_latest_value_with_versions() {
        let m = Mailbox::<u32>::new();
        assert_eq!(m.load(), None);
        assert_eq!(m.stores(), 0);
        m.store(7);
        assert_eq!(m.load_versioned(), Some((1, 7)));
        m.store(8);
        m.store(9);
        assert_eq!(m.load_versioned(), Some((3, 9)));
        assert_eq!(m.load_newer(3), None);
        assert_eq!(m.load_newer(2), Some((3, 9)));
        for i in 0..100 {
            m.store(i);
            assert_eq!(m.load(), Some(i));
        }
    }

    /// A value that shows a torn copy: every word must equal the first.
    #[derive(Clone, Copy)]
    struct Wide {
        words: [u64; 32],
        flag: bool,
    }

    #[test]
    fn concurrent_writer_and_readers_never_see_torn_values() {
        let m = Arc::new(Mailbox::<Wide>::new());
        const N: u64 = 200_000;
        let writer = {
            let m = Arc::clone(&m);
            std::thread::spawn(move || {
                for i in 1..=N {
                    m.store(Wide {
                        words: [i; 32],
                        flag: i % 2 == 0,
                    });
                }
            })
        };
        let readers: Vec<_> = (0..3)
            .map(|_| {
                let m = Arc::clone(&m);
                std::thread::spawn(move || {
                    let mut last_version = 0;
                    let mut last_value = 0;
                    let mut reads = 0u64;
                    loop {
                        if let Some((version, w)) = m.load_versioned() {
                            let first = w.words[0];
                            assert!(w.words.iter().all(|x| *x == first), "torn read");
                            assert_eq!(w.flag, first % 2 == 0, "torn read");
                            // Value i is stored i-th: version and value agree and never go back.
                            assert_eq!(version, first);
                            assert!(version >= last_version);
                            assert!(first >= last_value);
                            last_version = version;
                            last_value = first;
                            reads += 1;
                            if first == N {
                                return reads;
                            }
                        }
                    }
                })
            })
            .collect();
        writer.join().unwrap();
        for r in readers {
            assert!(r.join().unwrap() > 0);
        }
        assert_eq!(m.stores(), N);
    }

    #[test]
    fn concurrent_writers_are_serialized() {
        let m = Arc::new(Mailbox::<[u64; 8]>::new());
        let writers: Vec<_> = (0..2u64)
            .map(|w| {
                let m = Arc::clone(&m);
                std::thread::spawn(move || {
                    for i in 0..50_000u64 {
                        m.store([w * 1_000_000 + i; 8]);
                        let v = m.load().unwrap();
                        assert!(v.iter().all(|x| *x == v[0]));
                    }
                })
            })
            .collect();
        for w in writers {
            w.join().unwrap();
        }
        assert_eq!(m.stores(), 100_000);
    }
}
