//! The producer side never allocates: a real-time thread may call `ChannelWriter::record` every
//! tick. Counted with a global allocator that tallies allocations per thread.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use teleop_record::messages::{ForceRecord, StateRecord, TOPIC_FORCE, TOPIC_STATE};
use teleop_record::{read_recording, RecorderBuilder, RecorderConfig};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the counter is a const-initialised thread local,
// which never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|a| a.get())
}

#[test]
fn recording_allocates_nothing_on_the_producer_thread() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("n.mcap");
    let mut b = RecorderBuilder::new(RecorderConfig::default());
    let forces = b.channel::<ForceRecord>(TOPIC_FORCE).unwrap();
    let states = b.channel::<StateRecord>(TOPIC_STATE).unwrap();
    let rec = b.start(&path).unwrap();
    let state = StateRecord::from(&teleop_protocol::State::default());
    let before = allocations();
    for i in 0..5_000u64 {
        // As a 1 kHz loop would, while the writer drains and flushes on its own thread.
        forces.record(
            i,
            ForceRecord {
                norm_n: i as f64,
                ..ForceRecord::default()
            },
        );
        states.record(i, state);
        if i % 500 == 0 {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let during = allocations() - before;
    let summary = rec.finish().unwrap();
    assert_eq!(during, 0, "the producer thread allocated {during} times");
    assert_eq!(summary.messages[TOPIC_FORCE], 5_000);
    assert_eq!(read_recording(&path).unwrap().messages.len(), 10_000);
}
