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
//! races, only atomics and clones of `T` (plain copies for the `Copy` values of the control
//! loops). Readers are lock-free (a retry needs a new store in between); the writer never
//! waits unless more than `SLOTS - 1` loads are in flight at the same instant.
//!
//! `T` need only be `Clone`, so that a value that must not be copied implicitly (a
//! session's keys, wiped on drop) can travel too: a load hands out a clone (no allocation
//! for such a value), and the writer drops, right after each store, the older values no
//! reader is cloning, so a mailbox of secrets holds the newest one only (plus, for as long
//! as it takes, one being read). For a `Copy` type none of that code is compiled in.
//!
//! The mailbox is designed for one writer. Concurrent stores are still safe: they are
//! serialized by a flag (the second writer spins until the first has published).

use core::cell::UnsafeCell;
use core::mem::MaybeUninit;
use core::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering};

/// Number of buffers of a mailbox.
pub const SLOTS: usize = 4;
const INDEX_BITS: u32 = 2;
const INDEX_MASK: u64 = (1 << INDEX_BITS) - 1;

/// A single-slot latest-value mailbox.
pub struct Mailbox<T> {
    /// `(stores << INDEX_BITS) | index`; 0 while nothing was stored.
    published: AtomicU64,
    writing: AtomicBool,
    /// Bit `i`: buffer `i` holds a value. Changed only by the writer holding `writing`.
    filled: AtomicU8,
    readers: [AtomicU32; SLOTS],
    slots: [UnsafeCell<MaybeUninit<T>>; SLOTS],
}

// SAFETY: a buffer is written or dropped only while it is neither published nor counted by
// a reader, and read (cloned through a shared reference) only while counted and published
// (see the module docs), so shared access never races; `T: Send + Sync` because values move
// between threads and readers on several threads clone the same value.
unsafe impl<T: Clone + Send + Sync> Sync for Mailbox<T> {}
// SAFETY: the mailbox owns its values of `T`.
unsafe impl<T: Send> Send for Mailbox<T> {}

impl<T> Drop for Mailbox<T> {
    fn drop(&mut self) {
        if !core::mem::needs_drop::<T>() {
            return;
        }
        let filled = *self.filled.get_mut();
        for (i, slot) in self.slots.iter_mut().enumerate() {
            if filled & (1 << i) != 0 {
                // SAFETY: a filled buffer holds an initialised value, dropped once here.
                unsafe { slot.get_mut().assume_init_drop() };
            }
        }
    }
}

impl<T: Clone> core::fmt::Debug for Mailbox<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Mailbox")
            .field("stores", &self.stores())
            .finish_non_exhaustive()
    }
}

impl<T: Clone> Default for Mailbox<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Clone> Mailbox<T> {
    /// An empty mailbox.
    pub const fn new() -> Self {
        Mailbox {
            published: AtomicU64::new(0),
            writing: AtomicBool::new(false),
            filled: AtomicU8::new(0),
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
        let mut filled = self.filled.load(Ordering::Relaxed);
        // SAFETY: buffer `index` is not published and no reader counts it; a reader that
        // counts it later re-checks `published`, sees another index and leaves it untouched.
        // Its older value, if any, is dropped before it is overwritten.
        unsafe {
            let slot = &mut *self.slots[index].get();
            if core::mem::needs_drop::<T>() && filled & (1 << index) != 0 {
                slot.assume_init_drop();
            }
            slot.write(value);
        }
        filled |= 1 << index;
        self.published.store(
            ((stores + 1) << INDEX_BITS) | index as u64,
            Ordering::SeqCst,
        );
        if core::mem::needs_drop::<T>() {
            // Drop the values older than the one just published that nobody is cloning. A
            // reader counting buffer `i` from now on re-checks `published` (SeqCst, after
            // the store above), sees `index` and leaves `i` untouched.
            let older = filled & !(1 << index);
            for i in (0..SLOTS).filter(|&i| older & (1 << i) != 0) {
                if self.readers[i].load(Ordering::SeqCst) == 0 {
                    // SAFETY: buffer `i` is filled, not published, and counted by no reader.
                    unsafe { (*self.slots[i].get()).assume_init_drop() };
                    filled &= !(1 << i);
                }
            }
        }
        self.filled.store(filled, Ordering::Relaxed);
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
                // Leaves the buffer even if a `clone` panics, so the writer can pick it again.
                struct Leave<'a>(&'a AtomicU32);
                impl Drop for Leave<'_> {
                    fn drop(&mut self) {
                        self.0.fetch_sub(1, Ordering::Release);
                    }
                }
                let _leave = Leave(&self.readers[index]);
                // SAFETY: buffer `index` is published (so fully written before the store we
                // just read) and counted by us, so the writer will neither overwrite nor drop
                // it until we leave.
                let value = unsafe { (*self.slots[index].get()).assume_init_ref().clone() };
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

    /// Counts its live values: a mailbox of values that must be dropped (wiped keys) keeps
    /// only the newest, and drops every one in the end.
    #[derive(Debug)]
    struct Counted(Arc<core::sync::atomic::AtomicI64>, u64);

    impl Counted {
        fn new(live: &Arc<core::sync::atomic::AtomicI64>, n: u64) -> Counted {
            live.fetch_add(1, Ordering::SeqCst);
            Counted(Arc::clone(live), n)
        }
    }

    impl Clone for Counted {
        fn clone(&self) -> Counted {
            Counted::new(&self.0, self.1)
        }
    }

    impl Drop for Counted {
        fn drop(&mut self) {
            self.0.fetch_sub(1, Ordering::SeqCst);
        }
    }

    #[test]
    fn values_that_need_dropping_are_dropped_once_and_only_the_newest_is_kept() {
        let live = Arc::new(core::sync::atomic::AtomicI64::new(0));
        let m = Mailbox::new();
        for n in 1..=10 {
            m.store(Counted::new(&live, n));
            assert_eq!(live.load(Ordering::SeqCst), 1, "after store {n}");
            let got = m.load().unwrap();
            assert_eq!(got.1, n);
            assert_eq!(live.load(Ordering::SeqCst), 2, "the clone handed out");
        }
        assert_eq!(live.load(Ordering::SeqCst), 1);
        // Concurrent readers: every clone is dropped, nothing is dropped twice.
        let m = Arc::new(m);
        let readers: Vec<_> = (0..2)
            .map(|_| {
                let m = Arc::clone(&m);
                std::thread::spawn(move || {
                    for _ in 0..20_000 {
                        let v = m.load().unwrap();
                        assert!(v.1 >= 10);
                    }
                })
            })
            .collect();
        for n in 11..20_000 {
            m.store(Counted::new(&live, n));
        }
        for r in readers {
            r.join().unwrap();
        }
        assert!(live.load(Ordering::SeqCst) >= 1);
        drop(m);
        assert_eq!(
            live.load(Ordering::SeqCst),
            0,
            "the mailbox dropped all it held"
        );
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
