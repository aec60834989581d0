//! The cost of authentication per message (issue #25's target: tagging at the sender plus
//! checking at the receiver within 1 µs per message each side), for the two messages of the
//! control loop at their real sizes, and the cost of one handshake's key agreement (once per
//! session, on tokio, never on a control thread). The baseline arm is the encode alone
//! (`codec` bench), which a sealed send adds the tag to.
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use samples::{command, state};
use teleop_protocol::auth::{Identity, Initiator, Responder};
use teleop_protocol::{decode, encode, encode_to_vec, Hello, MacKey, Role, Verdict, Welcome};

#[path = "common/mod.rs"]
mod samples;

fn per_message(c: &mut Criterion) {
    let key = MacKey::from_bytes([0x5a; 32]);
    for (name, mut bytes) in [
        ("Command", encode_to_vec(&command()).unwrap()),
        ("State", encode_to_vec(&state()).unwrap()),
    ] {
        c.bench_function(&format!("seal {name} ({} bytes)", bytes.len()), |b| {
            b.iter(|| key.seal(black_box(&mut bytes)))
        });
        key.seal(&mut bytes);
        c.bench_function(&format!("verify {name}"), |b| {
            b.iter(|| assert!(key.verify(black_box(&bytes))))
        });
    }
    // What the command publisher does per command: encode and seal into its stack buffer.
    let cmd = command();
    let mut buf = [0u8; 256];
    c.bench_function("encode + seal Command", |b| {
        b.iter(|| {
            let n = encode(black_box(&cmd), &mut buf).unwrap().len();
            key.seal(&mut buf[..n]);
            n
        })
    });
    // What the master's state callback does per state: decode and verify.
    let mut st = encode_to_vec(&state()).unwrap();
    key.seal(&mut st);
    c.bench_function("decode + verify State", |b| {
        b.iter(|| {
            let s = decode::<teleop_protocol::State>(black_box(&st)).unwrap();
            assert!(key.verify(&st));
            s
        })
    });
}

fn handshake(c: &mut Criterion) {
    let operator = Identity::generate();
    let robot = Identity::generate();
    let hello = Hello {
        role: Role::Master,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "0.1.0".into(),
        software_name: "teleop-master".into(),
        zid: "a1b2c3d4".into(),
        ephemeral_key: Default::default(),
        identity_key: Default::default(),
    };
    let welcome = Welcome {
        role: Role::Slave,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "0.1.0".into(),
        verdict: Verdict::Accepted,
        joints: vec![],
        session: teleop_protocol::SessionId([1; 16]),
        session_tag: teleop_protocol::SessionTag(2),
        holder_software: String::new(),
        holder_zid: String::new(),
        holder_key: Default::default(),
        ephemeral_key: Default::default(),
        identity_key: Default::default(),
    };
    c.bench_function("handshake with both identities (both ends)", |b| {
        b.iter(|| {
            let init = Initiator::new(hello.clone(), Some(operator.clone()), Some(robot.public()))
                .unwrap();
            let sent = decode::<Hello>(init.hello_bytes()).unwrap();
            let (bytes, _) = Responder::new(Some(&robot))
                .accept(init.hello_bytes(), &sent, welcome.clone())
                .unwrap();
            init.finish(&bytes).unwrap()
        })
    });
}

criterion_group!(benches, per_message, handshake);
criterion_main!(benches);
