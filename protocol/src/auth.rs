//! Who is talking: the key agreement of the handshake and the tag on every later message.
//!
//! Why it exists: a session id is a bearer token, and whoever reads one command holds it. In
//! version 4 a peer that could read `cmd` (a zenoh client on an open network, or a slave's
//! certificate behind the router) could move the arm, end the operator's session and take
//! it over. Since version 5 the `Hello` and the `Welcome` carry ephemeral X25519 public keys
//! and, where configured, each program's long-term X25519 identity; both ends derive two
//! per-direction keys from the agreement (HKDF-SHA-256 over the handshake's transcript), and
//! every later message carries a 16-byte HMAC-SHA-256 tag over all its bytes. Reading the
//! wire gives no key; a forged, altered or replayed message fails its tag or its sequence
//! check and changes nothing.
//!
//! The design is Noise's (`NK`/`KK`-like patterns, as WireGuard's handshake): the keys come
//! from `DH(e_m, e_s)`, plus `DH(e_m, S_s)` when the slave has an identity and `DH(S_m, e_s)`
//! when the master has one, so only the holder of an identity's private key can compute the
//! session keys that identity's role uses. The `Welcome` of an accepted hello is itself
//! tagged with the slave-to-master key: a master that verifies it knows it speaks with the
//! holder of the robot key it pinned. Per-message tags take an explicit sequence number
//! inside the tagged bytes instead of a chained state, so loss and reordering do not break
//! them; the receivers' sequence filters refuse replays.
//!
//! Nothing here is hand-made cryptography: X25519 is `x25519-dalek`, HKDF and HMAC are the
//! RustCrypto `hkdf` and `hmac` crates over `sha2`. PROTOCOL.md section 6 gives the exact
//! inputs, and `tests/vectors/v6_handshake.txt` the keys and bytes of one handshake.
//!
//! Key material is wiped when it goes: the identities' and ephemeral X25519 secrets
//! (`x25519-dalek`'s own zeroize on drop), the Diffie–Hellman outputs and HKDF output of a
//! handshake, and both session keys ([`MacKey`] is not `Copy`, and every copy of one, the
//! mailboxes' included, is zeroed by [`zeroize`] when dropped). None has a `Debug` that
//! prints it. What stays unwiped is inside the RustCrypto crates, which have no zeroize
//! support at the versions in the tree: the HKDF extractor's pseudo-random key and an HMAC's
//! keyed state on the stack of the thread that tagged or checked a message.
//!
//! This module is pure computation (no zenoh, no clock) except [`files`], which reads and
//! writes the key files.

pub mod files;

use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;
use x25519_dalek::{PublicKey as DalekPublic, StaticSecret};
use zeroize::{Zeroize, ZeroizeOnDrop, Zeroizing};

use crate::codec::{decode, encode_to_vec, DecodeError, EncodeError};
use crate::common::{hex, Role, Verdict};
use crate::master_to_slave::Hello;
use crate::slave_to_master::Welcome;

// The sizes and the key type the messages carry are the wire's (the codec frames the tag, the
// handshake messages carry the keys), so they are declared below the messages, and named here
// too, where the handshake and the tag use them.
pub use crate::codec::TAG_LEN;
pub use crate::common::{PublicKey, KEY_LEN};

/// The HKDF `info` of the session keys: 64 bytes, master → slave then slave → master.
pub const SESSION_KEYS_INFO: &[u8] = b"teleop v5 session keys";

/// The HKDF `info` of the key the slaves of one robot tag their sibling states with
/// ([`Identity::sibling_key`]).
pub const SIBLING_KEY_INFO: &[u8] = b"teleop v6 sibling states";

/// The HMAC input's prefix of the holder's liveliness token name
/// ([`SessionKeys::presence_name`]); no message payload starts with these bytes (a payload's
/// first byte is its version, 5).
pub const PRESENCE_INFO: &[u8] = b"teleop v5 presence";

/// Bytes of the HMAC output that name the holder's token (32 hex characters).
pub const PRESENCE_LEN: usize = 16;

/// A long-term identity: an X25519 key pair, the operator's or the robot's.
#[derive(Clone)]
pub struct Identity {
    secret: StaticSecret,
    public: PublicKey,
}

impl core::fmt::Debug for Identity {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Identity")
            .field("public", &self.public)
            .finish_non_exhaustive()
    }
}

/// Two identities are the same when their public keys are (the secret determines it).
impl PartialEq for Identity {
    fn eq(&self, other: &Identity) -> bool {
        self.public == other.public
    }
}

impl Eq for Identity {}

impl Identity {
    /// The identity with this 32-byte secret (X25519 clamps it). The argument's bytes are
    /// wiped once the key holds them (the caller's own copies are the caller's to wipe).
    pub fn from_secret(mut secret: [u8; KEY_LEN]) -> Identity {
        let key = StaticSecret::from(secret);
        secret.zeroize();
        let public = PublicKey(DalekPublic::from(&key).to_bytes());
        Identity {
            secret: key,
            public,
        }
    }

    /// A new identity from the operating system's RNG.
    pub fn generate() -> Identity {
        Identity::from_secret(*random_secret())
    }

    /// Its public key.
    pub fn public(&self) -> PublicKey {
        self.public
    }

    /// The secret's 32 bytes (for writing the key file), wiped when dropped.
    pub fn secret_bytes(&self) -> Zeroizing<[u8; KEY_LEN]> {
        Zeroizing::new(self.secret.to_bytes())
    }

    /// The key that tags the states the slaves of robot `robot` tell each other
    /// ([`crate::slave_to_slave::SiblingState`]): HKDF-SHA-256 with the robot's name as salt,
    /// this identity's secret as input and [`SIBLING_KEY_INFO`], 32 bytes.
    ///
    /// Why derived from the robot's identity: both slaves of one robot already hold it (the
    /// deployment gives the robot one key file), no master ever does, and no second secret
    /// has to be issued, stored or rotated for the two arms to trust each other's states.
    pub fn sibling_key(&self, robot: &str) -> MacKey {
        let secret = self.secret_bytes();
        let hk = hkdf::Hkdf::<Sha256>::new(Some(robot.as_bytes()), &secret[..]);
        let mut key = MacKey([0; KEY_LEN]);
        hk.expand(SIBLING_KEY_INFO, &mut key.0)
            .expect("32 bytes is a valid HKDF-SHA-256 output length");
        key
    }

    /// Appends `DH(self, peer)` to `ikm`; `None` for a low-order peer key (it gives an
    /// all-zero secret anyone can compute). The shared secret is wiped on return
    /// (`x25519-dalek`'s `SharedSecret` zeroizes on drop).
    fn dh_into(&self, peer: &PublicKey, ikm: &mut Vec<u8>) -> Option<()> {
        let shared = self.secret.diffie_hellman(&DalekPublic::from(peer.0));
        if !shared.was_contributory() {
            return None;
        }
        ikm.extend_from_slice(shared.as_bytes());
        Some(())
    }
}

/// 32 bytes from the operating system's RNG (an ephemeral secret), wiped when dropped.
fn random_secret() -> Zeroizing<[u8; KEY_LEN]> {
    let mut bytes = Zeroizing::new([0u8; KEY_LEN]);
    // The OS RNG failing is not something to run a robot through.
    getrandom::fill(&mut bytes[..]).expect("the operating system's random number generator works");
    bytes
}

/// The input keying material of one handshake: up to three Diffie–Hellman outputs in a
/// buffer allocated once at their full size (so no partial copy is left behind by a
/// reallocation) and wiped when dropped.
fn ikm_buffer() -> Zeroizing<Vec<u8>> {
    Zeroizing::new(Vec::with_capacity(3 * KEY_LEN))
}

/// One direction's key: tags the sender's messages, checks them at the receiver.
///
/// Not `Copy`: a copy is made on purpose (`clone`, no allocation: the mailboxes hand the
/// 1 kHz paths their own), and each is zeroed when dropped. Its `Debug` prints no byte, and
/// two keys compare in constant time.
#[derive(Clone)]
pub struct MacKey([u8; KEY_LEN]);

impl core::fmt::Debug for MacKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("MacKey(..)")
    }
}

impl Drop for MacKey {
    fn drop(&mut self) {
        self.0.zeroize();
    }
}

impl ZeroizeOnDrop for MacKey {}

impl PartialEq for MacKey {
    fn eq(&self, other: &MacKey) -> bool {
        self.0.ct_eq(&other.0).into()
    }
}

impl Eq for MacKey {}

impl MacKey {
    /// The key with these bytes (golden vectors, tests; the handshake derives real ones).
    pub const fn from_bytes(bytes: [u8; KEY_LEN]) -> MacKey {
        MacKey(bytes)
    }

    /// The key's bytes (to print a golden vector; nothing else needs them).
    pub fn as_bytes(&self) -> &[u8; KEY_LEN] {
        &self.0
    }

    fn mac(&self) -> Hmac<Sha256> {
        // HMAC takes keys of any length; 32 bytes never fails.
        <Hmac<Sha256> as Mac>::new_from_slice(&self.0).expect("HMAC accepts a 32-byte key")
    }

    /// The tag of `data`: HMAC-SHA-256 with this key, its first [`TAG_LEN`] bytes.
    pub fn tag(&self, data: &[u8]) -> [u8; TAG_LEN] {
        let mut mac = self.mac();
        mac.update(data);
        let full = mac.finalize().into_bytes();
        let mut tag = [0u8; TAG_LEN];
        tag.copy_from_slice(&full[..TAG_LEN]);
        tag
    }

    /// Writes the tag of everything before the payload's last [`TAG_LEN`] bytes into them
    /// (the payload of a sealed kind as [`crate::encode`] wrote it, with a zero tag).
    pub fn seal(&self, payload: &mut [u8]) {
        let Some(split) = payload.len().checked_sub(TAG_LEN) else {
            return;
        };
        let tag = self.tag(&payload[..split]);
        payload[split..].copy_from_slice(&tag);
    }

    /// Whether the payload's last [`TAG_LEN`] bytes are the tag of the rest (compared in
    /// constant time).
    pub fn verify(&self, payload: &[u8]) -> bool {
        let Some(split) = payload.len().checked_sub(TAG_LEN) else {
            return false;
        };
        let mut mac = self.mac();
        mac.update(&payload[..split]);
        mac.verify_truncated_left(&payload[split..]).is_ok()
    }
}

/// The two keys of a session, one per direction (each wiped when dropped; `Debug` prints
/// neither).
#[derive(Clone, PartialEq, Eq)]
pub struct SessionKeys {
    /// Tags Command, Probe and Release.
    pub master_to_slave: MacKey,
    /// Tags Welcome, State and ProbeReply.
    pub slave_to_master: MacKey,
}

impl SessionKeys {
    /// The name of the liveliness token by which the master holding session `session` is
    /// present (the last segment of `alive/master/<name>`): the first [`PRESENCE_LEN`] bytes
    /// of HMAC-SHA-256(`master_to_slave`, [`PRESENCE_INFO`] ‖ the session id's 16 bytes), in
    /// lower-case hex.
    ///
    /// Why: a token named by the zenoh id (or by a public key) can be declared by anyone who
    /// reads that id; this name is known only to the two ends of the key agreement until the
    /// master declares it, so no other peer can stand for the holder beforehand, and a token
    /// at any other name (the holder's zenoh id included) is nobody's.
    pub fn presence_name(&self, session: &crate::common::SessionId) -> String {
        let mut mac = self.master_to_slave.mac();
        mac.update(PRESENCE_INFO);
        mac.update(&session.0);
        hex(&mac.finalize().into_bytes()[..PRESENCE_LEN])
    }
}

impl core::fmt::Debug for SessionKeys {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SessionKeys").finish_non_exhaustive()
    }
}

/// Why a handshake's key agreement failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AuthError {
    /// A public key is of low order (it would give a secret anyone can compute).
    #[error("the {which} public key is not a valid X25519 key (low order)")]
    WeakKey {
        /// Which key (`the master's ephemeral`, ...).
        which: &'static str,
    },
    /// The Welcome's tag does not verify under the agreed keys.
    #[error(
        "the Welcome is not authentic: its tag does not verify under the agreed keys \
         (altered on the way, or the answering slave does not hold the private key of robot key {robot_key})"
    )]
    BadWelcomeTag {
        /// The robot key the Welcome names (fingerprint).
        robot_key: String,
    },
    /// The robot's key is not the pinned one.
    #[error(
        "the slave's robot key {found} is not the pinned robot key {pinned}: another machine \
         answers for this robot (or its key was replaced; if so, update the pin)"
    )]
    WrongRobotKey {
        /// The pinned key (hex).
        pinned: String,
        /// The key in the Welcome (hex, or `none`).
        found: String,
    },
    /// The answer does not decode.
    #[error("the Welcome does not decode: {0}")]
    Decode(#[from] DecodeError),
    /// The hello could not be encoded.
    #[error("the Hello cannot be encoded: {0}")]
    Encode(#[from] EncodeError),
}

/// The keys both ends derive from one handshake (PROTOCOL.md section 6.2).
///
/// `hello` is the Hello payload as sent, `welcome` the Welcome payload without its trailing
/// tag. `ikm` = `DH(e_m, e_s) ‖ [DH(e_m, S_s)] ‖ [DH(S_m, e_s)]` (each bracketed term only
/// when that identity is in the messages), salt = SHA-256(`hello` ‖ `welcome`), 64 bytes of
/// HKDF-Expand with [`SESSION_KEYS_INFO`].
fn derive(hello: &[u8], welcome: &[u8], ikm: &[u8]) -> SessionKeys {
    let salt = Sha256::new()
        .chain_update(hello)
        .chain_update(welcome)
        .finalize();
    let hk = hkdf::Hkdf::<Sha256>::new(Some(&salt), ikm);
    let mut okm = Zeroizing::new([0u8; 2 * KEY_LEN]);
    hk.expand(SESSION_KEYS_INFO, &mut okm[..])
        .expect("64 bytes is a valid HKDF-SHA-256 output length");
    let mut keys = SessionKeys {
        master_to_slave: MacKey([0; KEY_LEN]),
        slave_to_master: MacKey([0; KEY_LEN]),
    };
    keys.master_to_slave.0.copy_from_slice(&okm[..KEY_LEN]);
    keys.slave_to_master.0.copy_from_slice(&okm[KEY_LEN..]);
    keys
}

/// The master's side of one handshake: its ephemeral key, its identity (if any) and the
/// robot key it pinned (if any).
pub struct Initiator {
    ephemeral: Identity,
    identity: Option<Identity>,
    robot_key: Option<PublicKey>,
    hello: Hello,
    hello_bytes: Vec<u8>,
}

impl core::fmt::Debug for Initiator {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Initiator")
            .field("ephemeral", &self.ephemeral.public)
            .field("identity", &self.identity.as_ref().map(Identity::public))
            .field("robot_key", &self.robot_key)
            .finish_non_exhaustive()
    }
}

impl Initiator {
    /// A handshake with a fresh ephemeral key. `hello`'s key fields are filled in here.
    pub fn new(
        hello: Hello,
        identity: Option<Identity>,
        robot_key: Option<PublicKey>,
    ) -> Result<Initiator, AuthError> {
        Initiator::with_ephemeral(hello, identity, robot_key, *random_secret())
    }

    /// [`Initiator::new`] with a given ephemeral secret (golden vectors, tests).
    pub fn with_ephemeral(
        mut hello: Hello,
        identity: Option<Identity>,
        robot_key: Option<PublicKey>,
        ephemeral_secret: [u8; KEY_LEN],
    ) -> Result<Initiator, AuthError> {
        let ephemeral = Identity::from_secret(ephemeral_secret);
        hello.ephemeral_key = ephemeral.public;
        hello.identity_key = identity.as_ref().map_or(PublicKey::NONE, Identity::public);
        let hello_bytes = encode_to_vec(&hello)?;
        Ok(Initiator {
            ephemeral,
            identity,
            robot_key,
            hello,
            hello_bytes,
        })
    }

    /// The Hello as sent.
    pub fn hello(&self) -> &Hello {
        &self.hello
    }

    /// The Hello's payload.
    pub fn hello_bytes(&self) -> &[u8] {
        &self.hello_bytes
    }

    /// Checks an accepted Welcome's payload and derives the session keys: the robot key
    /// against the pin, then the key agreement, then the Welcome's tag.
    pub fn finish(&self, welcome_bytes: &[u8]) -> Result<(Welcome, SessionKeys), AuthError> {
        let welcome = decode::<Welcome>(welcome_bytes)?;
        if let Some(pinned) = self.robot_key {
            if welcome.identity_key != pinned {
                return Err(AuthError::WrongRobotKey {
                    pinned: pinned.to_hex(),
                    found: if welcome.identity_key.is_none() {
                        "none".to_owned()
                    } else {
                        welcome.identity_key.to_hex()
                    },
                });
            }
        }
        let weak = |which| AuthError::WeakKey { which };
        let mut ikm = ikm_buffer();
        self.ephemeral
            .dh_into(&welcome.ephemeral_key, &mut ikm)
            .ok_or(weak("slave's ephemeral"))?;
        if !welcome.identity_key.is_none() {
            self.ephemeral
                .dh_into(&welcome.identity_key, &mut ikm)
                .ok_or(weak("robot identity"))?;
        }
        if let Some(id) = &self.identity {
            id.dh_into(&welcome.ephemeral_key, &mut ikm)
                .ok_or(weak("slave's ephemeral"))?;
        }
        let split = welcome_bytes.len() - TAG_LEN;
        let keys = derive(&self.hello_bytes, &welcome_bytes[..split], &ikm);
        if !keys.slave_to_master.verify(welcome_bytes) {
            return Err(AuthError::BadWelcomeTag {
                robot_key: welcome.identity_key.fingerprint(),
            });
        }
        Ok((welcome, keys))
    }
}

/// The slave's side of one handshake: answers an accepted Hello with a tagged Welcome.
pub struct Responder<'a> {
    identity: Option<&'a Identity>,
    ephemeral: Identity,
}

impl core::fmt::Debug for Responder<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Responder")
            .field("identity", &self.identity.map(Identity::public))
            .field("ephemeral", &self.ephemeral.public)
            .finish()
    }
}

impl<'a> Responder<'a> {
    /// A responder with a fresh ephemeral key.
    pub fn new(identity: Option<&'a Identity>) -> Responder<'a> {
        Responder::with_ephemeral(identity, *random_secret())
    }

    /// [`Responder::new`] with a given ephemeral secret (golden vectors, tests).
    pub fn with_ephemeral(
        identity: Option<&'a Identity>,
        ephemeral_secret: [u8; KEY_LEN],
    ) -> Responder<'a> {
        Responder {
            identity,
            ephemeral: Identity::from_secret(ephemeral_secret),
        }
    }

    /// Whether the hello's keys can be agreed with (checked before a session is granted).
    pub fn check_hello(&self, hello: &Hello) -> Result<(), AuthError> {
        self.ikm(hello).map(|_| ())
    }

    fn ikm(&self, hello: &Hello) -> Result<Zeroizing<Vec<u8>>, AuthError> {
        let weak = |which| AuthError::WeakKey { which };
        let mut ikm = ikm_buffer();
        self.ephemeral
            .dh_into(&hello.ephemeral_key, &mut ikm)
            .ok_or(weak("master's ephemeral"))?;
        if let Some(id) = self.identity {
            id.dh_into(&hello.ephemeral_key, &mut ikm)
                .ok_or(weak("master's ephemeral"))?;
        }
        if !hello.identity_key.is_none() {
            self.ephemeral
                .dh_into(&hello.identity_key, &mut ikm)
                .ok_or(weak("operator identity"))?;
        }
        Ok(ikm)
    }

    /// The accepted Welcome's payload (its key fields filled in, tagged) and the session
    /// keys, for the Hello whose payload was `hello_bytes`.
    pub fn accept(
        &self,
        hello_bytes: &[u8],
        hello: &Hello,
        mut welcome: Welcome,
    ) -> Result<(Vec<u8>, SessionKeys), AuthError> {
        debug_assert_eq!(welcome.verdict, Verdict::Accepted);
        debug_assert_eq!(welcome.role, Role::Slave);
        let ikm = self.ikm(hello)?;
        welcome.ephemeral_key = self.ephemeral.public;
        welcome.identity_key = self.identity.map_or(PublicKey::NONE, Identity::public);
        let mut bytes = encode_to_vec(&welcome)?;
        let split = bytes.len() - TAG_LEN;
        let keys = derive(hello_bytes, &bytes[..split], &ikm);
        keys.slave_to_master.seal(&mut bytes);
        Ok((bytes, keys))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hello() -> Hello {
        Hello {
            role: Role::Master,
            robot: "baxter".into(),
            arm: "left".into(),
            software_version: "t".into(),
            software_name: "teleop-master".into(),
            zid: "a1".into(),
            ephemeral_key: PublicKey::NONE,
            identity_key: PublicKey::NONE,
        }
    }

    fn welcome() -> Welcome {
        Welcome {
            role: Role::Slave,
            robot: "baxter".into(),
            arm: "left".into(),
            software_version: "t".into(),
            verdict: Verdict::Accepted,
            joints: vec![],
            session: crate::common::SessionId([3; 16]),
            session_tag: crate::common::SessionTag(9),
            holder_software: String::new(),
            holder_zid: String::new(),
            holder_key: PublicKey::NONE,
            ephemeral_key: PublicKey::NONE,
            identity_key: PublicKey::NONE,
        }
    }

    fn agree(
        operator: Option<Identity>,
        robot: Option<&Identity>,
        pin: Option<PublicKey>,
    ) -> Result<(SessionKeys, SessionKeys), AuthError> {
        let init = Initiator::new(hello(), operator, pin)?;
        let sent = decode::<Hello>(init.hello_bytes())?;
        let resp = Responder::new(robot);
        let (bytes, slave_keys) = resp.accept(init.hello_bytes(), &sent, welcome())?;
        let (_, master_keys) = init.finish(&bytes)?;
        Ok((master_keys, slave_keys))
    }

    #[test]
    fn both_ends_agree_with_and_without_identities() {
        let op = Identity::generate();
        let robot = Identity::generate();
        for (o, r) in [(false, false), (true, false), (false, true), (true, true)] {
            let (m, s) = agree(
                o.then(|| op.clone()),
                r.then_some(&robot),
                r.then(|| robot.public()),
            )
            .unwrap();
            assert_eq!(m, s, "operator {o}, robot {r}");
            assert_ne!(m.master_to_slave, m.slave_to_master);
        }
    }

    #[test]
    fn a_pinned_robot_key_must_answer() {
        let robot = Identity::generate();
        let impostor = Identity::generate();
        match agree(None, Some(&impostor), Some(robot.public())) {
            Err(AuthError::WrongRobotKey { .. }) => {}
            other => panic!("{other:?}"),
        }
        // An impostor that names the pinned key but lacks its secret fails the tag.
        let init = Initiator::new(hello(), None, Some(robot.public())).unwrap();
        let sent = decode::<Hello>(init.hello_bytes()).unwrap();
        let (mut bytes, _) = Responder::new(Some(&impostor))
            .accept(init.hello_bytes(), &sent, welcome())
            .unwrap();
        // Replace the identity field (32 bytes before the tag) with the pinned key, re-tag
        // with what the impostor can compute: it cannot compute the master's keys.
        let at = bytes.len() - TAG_LEN - KEY_LEN;
        bytes[at..at + KEY_LEN].copy_from_slice(&robot.public().0);
        match init.finish(&bytes) {
            Err(AuthError::BadWelcomeTag { .. }) => {}
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn an_operator_key_without_its_secret_gets_other_keys() {
        let op = Identity::generate();
        let thief = Identity::generate();
        // The thief's hello names the operator's public key; it holds only its own secret.
        let ephemeral = Identity::generate();
        let mut h = hello();
        h.ephemeral_key = ephemeral.public();
        h.identity_key = op.public();
        let forged = encode_to_vec(&h).unwrap();
        let (bytes, _) = Responder::new(None).accept(&forged, &h, welcome()).unwrap();
        let thief_side = Initiator {
            ephemeral,
            identity: Some(thief),
            robot_key: None,
            hello: h,
            hello_bytes: forged,
        };
        match thief_side.finish(&bytes) {
            Err(AuthError::BadWelcomeTag { .. }) => {}
            other => panic!("the thief agreed on the keys: {other:?}"),
        }
    }

    #[test]
    fn tags_cover_every_byte_and_reject_a_flip() {
        let key = MacKey::from_bytes([7; 32]);
        let mut payload = vec![5, 0, 1, 2, 3, 4, 5, 6, 7, 8];
        payload.extend_from_slice(&[0; TAG_LEN]);
        assert!(!key.verify(&payload), "a zero tag is not a tag");
        key.seal(&mut payload);
        assert!(key.verify(&payload));
        for i in 0..payload.len() {
            let mut flipped = payload.clone();
            flipped[i] ^= 1;
            assert!(!key.verify(&flipped), "byte {i}");
        }
        assert!(!MacKey::from_bytes([8; 32]).verify(&payload));
        assert!(!key.verify(&payload[..TAG_LEN - 1]));
    }

    #[test]
    fn a_dropped_key_leaves_zeros_behind() {
        let mut slot = core::mem::ManuallyDrop::new(MacKey::from_bytes([0xa5; KEY_LEN]));
        let at: *mut MacKey = &mut *slot;
        // SAFETY: the key is dropped once, in place, and its storage (still ours, never
        // freed: `ManuallyDrop` on the stack) is then read as the plain bytes it holds.
        let left = unsafe {
            core::ptr::drop_in_place(at);
            core::ptr::read(at.cast::<[u8; KEY_LEN]>())
        };
        assert_eq!(left, [0; KEY_LEN]);
    }

    #[test]
    fn no_debug_prints_a_key() {
        let keys = SessionKeys {
            master_to_slave: MacKey::from_bytes([0xab; KEY_LEN]),
            slave_to_master: MacKey::from_bytes([0xcd; KEY_LEN]),
        };
        let text = format!("{keys:?} {:?}", keys.master_to_slave);
        assert!(!text.contains("ab") && !text.contains("cd") && !text.contains("171"));
    }

    #[test]
    fn low_order_keys_are_refused() {
        let mut h = hello();
        h.ephemeral_key = PublicKey::NONE; // the point of order 1 in X25519's encoding
        assert!(matches!(
            Responder::new(None).check_hello(&h),
            Err(AuthError::WeakKey { .. })
        ));
    }
}
