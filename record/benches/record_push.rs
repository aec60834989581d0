//! What recording costs a real-time loop: one `ChannelWriter::record` of a force record, with
//! the writer thread draining and flushing the queue as in a session.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::time::{Duration, Instant};
use teleop_record::messages::{ForceRecord, TOPIC_FORCE};
use teleop_record::{RecorderBuilder, RecorderConfig};

fn push(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let mut b = RecorderBuilder::new(RecorderConfig::default());
    let forces = b.channel::<ForceRecord>(TOPIC_FORCE).unwrap();
    let rec = b.start(&dir.path().join("bench.mcap")).unwrap();
    let mut t = 0u64;
    c.bench_function("record one force (writer draining)", |bench| {
        bench.iter_custom(|iters| {
            // Timed in blocks of 1024 pushes with an untimed 6 ms pause between blocks (the
            // writer polls every 5 ms), so that the writer keeps up as it does at 1 kHz and
            // the pushes measured are the ones that succeed.
            let mut total = Duration::ZERO;
            let mut left = iters;
            while left > 0 {
                let n = left.min(1024);
                let start = Instant::now();
                for _ in 0..n {
                    t += 1;
                    black_box(forces.record(
                        t,
                        ForceRecord {
                            norm_n: t as f64,
                            ..ForceRecord::default()
                        },
                    ));
                }
                total += start.elapsed();
                left -= n;
                std::thread::sleep(Duration::from_millis(6));
            }
            total
        })
    });
    eprintln!("dropped while benchmarking: {}", forces.dropped());
    rec.finish().unwrap();
}

criterion_group!(benches, push);
criterion_main!(benches);
