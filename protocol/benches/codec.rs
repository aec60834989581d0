//! Encode and decode of the control messages (target: ≤ 200 ns each), with postcard's own
//! serde path as the baseline arm.
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use samples::{command, state};
use teleop_protocol::{decode, encode, WireMessage};

#[path = "common/mod.rs"]
mod samples;

fn bench_message<M: WireMessage + serde::Serialize + serde::de::DeserializeOwned>(
    c: &mut Criterion,
    name: &str,
    msg: M,
) {
    let mut buf = [0u8; 256];
    let bytes = encode(&msg, &mut buf).unwrap().to_vec();
    c.bench_function(&format!("encode {name}"), |b| {
        b.iter(|| encode(black_box(&msg), &mut buf).unwrap().len())
    });
    c.bench_function(&format!("decode {name}"), |b| {
        b.iter(|| decode::<M>(black_box(&bytes)).unwrap())
    });
    // Baseline: postcard's serde path on the same struct (no header, no checks).
    let mut pbuf = [0u8; 256];
    let pbytes = postcard::to_slice(&msg, &mut pbuf).unwrap().to_vec();
    c.bench_function(&format!("postcard baseline encode {name}"), |b| {
        b.iter(|| {
            postcard::to_slice(black_box(&msg), &mut pbuf)
                .unwrap()
                .len()
        })
    });
    c.bench_function(&format!("postcard baseline decode {name}"), |b| {
        b.iter(|| postcard::from_bytes::<M>(black_box(&pbytes)).unwrap())
    });
}

fn codec(c: &mut Criterion) {
    bench_message(c, "Command", command());
    bench_message(c, "State", state());
}

criterion_group!(benches, codec);
criterion_main!(benches);
