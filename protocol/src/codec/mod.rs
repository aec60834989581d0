//! The one `encode` and the one `decode` of the protocol.
//!
//! Every payload is `version, kind, body`, all in postcard's encoding (unsigned LEB128
//! varints, little-endian floats, fixed arrays without a length, enums as a varint tag):
//!
//! ```text
//! varint u16  protocol version   (read first: another version is rejected by name)
//! varint u32  message kind tag   (see [`MessageKind`])
//! ...         body               (the message's fields in declaration order)
//! ```
//!
//! Postcard's own `from_bytes` ignores trailing bytes and reports errors without naming the
//! field, so the body is read by a small hand-written reader ([`wire::Reader`]) that follows
//! postcard's format exactly (a test checks the bytes against `postcard::to_slice`) and adds
//! what a control link needs: trailing bytes, truncation, non-canonical varints, unknown enum
//! tags, non-finite floats and out-of-range values are all errors that name the field.
//! Encoding applies the same value checks, so a peer never receives what it would reject.
//!
//! Every message but the `Hello` is *sealed*: its payload ends with a [`TAG_LEN`]-byte tag
//! over all the bytes before it ([`crate::auth::MacKey`]). [`encode`] writes a zero tag
//! (the sender's key fills it in: [`crate::auth::MacKey::seal`]) and [`decode`] requires the
//! tag's bytes without judging them: only a receiver with the session's key can, and a
//! passive observer still reads the message.

pub(crate) mod shared;
pub mod wire;

use serde::{Deserialize, Serialize};
pub use wire::{Reader, Writer};

/// The protocol version this build speaks. It is the first field of every payload and the
/// `v<major>` segment of every key expression; peers of another version are rejected.
pub const PROTOCOL_VERSION: u16 = 6;

/// Bytes of the tag at the end of every sealed payload.
pub const TAG_LEN: usize = 16;

/// Which message a payload holds: the second header field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum MessageKind {
    /// [`crate::Command`], master → slave (tag 0).
    Command = 0,
    /// [`crate::State`], slave → master (tag 1).
    State = 1,
    /// [`crate::Hello`], master → slave (tag 2).
    Hello = 2,
    /// [`crate::Welcome`], slave → master (tag 3).
    Welcome = 3,
    /// [`crate::Probe`], master → slave (tag 4).
    Probe = 4,
    /// [`crate::ProbeReply`], slave → master (tag 5).
    ProbeReply = 5,
    /// [`crate::Release`], master → slave (tag 6).
    Release = 6,
    /// [`crate::SiblingState`], slave → the other slave of the same robot (tag 7).
    SiblingState = 7,
}

impl MessageKind {
    /// The kind with this wire tag, if any.
    pub const fn from_tag(tag: u32) -> Option<MessageKind> {
        Some(match tag {
            0 => MessageKind::Command,
            1 => MessageKind::State,
            2 => MessageKind::Hello,
            3 => MessageKind::Welcome,
            4 => MessageKind::Probe,
            5 => MessageKind::ProbeReply,
            6 => MessageKind::Release,
            7 => MessageKind::SiblingState,
            _ => return None,
        })
    }
}

impl core::fmt::Display for MessageKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        core::fmt::Debug::fmt(self, f)
    }
}

/// The header every payload starts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// The sender's protocol version.
    pub version: u16,
    /// The raw message kind tag (not checked against [`MessageKind`]).
    pub kind_tag: u32,
}

/// A message with a wire form. Implemented by the eight protocol messages.
pub trait WireMessage: Sized {
    /// The header tag of this message.
    const KIND: MessageKind;
    /// An upper bound of the encoded size, header and tag included: a buffer this long
    /// always fits.
    const MAX_ENCODED_LEN: usize;
    /// Whether the payload ends with a [`TAG_LEN`]-byte authentication tag
    /// ([`crate::auth`]): every message after the `Hello`.
    const SEALED: bool = true;
    /// Writes the body (everything after the header), checking values on the way.
    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError>;
    /// Reads the body (everything after the header), checking values on the way.
    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError>;
}

/// Renders `field` or `field[index]`.
fn at(field: &str, index: &Option<usize>) -> String {
    match index {
        Some(i) => format!("{field}[{i}]"),
        None => field.to_owned(),
    }
}

/// A value that the protocol does not allow, found while encoding or decoding.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ValueError {
    /// A float is NaN or infinite.
    #[error("`{}` is not finite", at(.field, .index))]
    NonFinite {
        /// The field, as `Message.path`.
        field: &'static str,
        /// The element, for arrays.
        index: Option<usize>,
    },
    /// A float is outside its allowed range.
    #[error("`{}` = {value} is outside [{min}, {max}]", at(.field, .index))]
    OutOfRange {
        /// The field, as `Message.path`.
        field: &'static str,
        /// The element, for arrays.
        index: Option<usize>,
        /// The offending value.
        value: f64,
        /// The smallest allowed value.
        min: f64,
        /// The largest allowed value.
        max: f64,
    },
    /// An integer does not fit the field's type.
    #[error("`{field}` = {value} exceeds its maximum {max}")]
    IntegerTooLarge {
        /// The field, as `Message.path`.
        field: &'static str,
        /// The offending value.
        value: u64,
        /// The largest allowed value.
        max: u64,
    },
    /// A string or list is longer than the protocol allows.
    #[error("`{field}` has length {len}, more than the maximum {max}")]
    TooLong {
        /// The field, as `Message.path`.
        field: &'static str,
        /// Its length (bytes for strings, elements for lists).
        len: u64,
        /// The maximum.
        max: usize,
    },
}

/// Why a message could not be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// The output buffer is too small.
    #[error("output buffer of {capacity} bytes is too small while writing `{field}`")]
    BufferTooSmall {
        /// The field being written when space ran out.
        field: &'static str,
        /// The buffer's length.
        capacity: usize,
    },
    /// A field holds a value the protocol does not allow.
    #[error("cannot encode: {0}")]
    Invalid(#[from] ValueError),
}

/// Why bytes could not be decoded into a message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The input ends inside a field.
    #[error("input ends inside `{field}`")]
    Truncated {
        /// The field being read.
        field: &'static str,
    },
    /// The peer speaks another protocol version; nothing after the version was read.
    #[error("protocol version mismatch: ours is {ours}, the peer's is {theirs}")]
    VersionMismatch {
        /// [`PROTOCOL_VERSION`] of this build.
        ours: u16,
        /// The version in the payload.
        theirs: u16,
    },
    /// The payload holds another message than the one expected.
    #[error("expected a {expected} message, found message kind tag {found}")]
    WrongMessage {
        /// The message the caller asked for.
        expected: MessageKind,
        /// The tag found in the header.
        found: u32,
    },
    /// An enum tag that the protocol does not define.
    #[error("unknown tag {tag} for `{field}`")]
    UnknownTag {
        /// The enum field.
        field: &'static str,
        /// The tag found.
        tag: u32,
    },
    /// A varint that is longer than its type allows or not in its shortest form.
    #[error("`{field}` is not a canonical varint")]
    BadVarint {
        /// The field being read.
        field: &'static str,
    },
    /// A bool byte other than 0 or 1.
    #[error("`{field}` byte {byte:#04x} is not a bool (0 or 1)")]
    BadBool {
        /// The field being read.
        field: &'static str,
        /// The byte found.
        byte: u8,
    },
    /// A string that is not UTF-8.
    #[error("`{field}` is not valid UTF-8")]
    BadUtf8 {
        /// The field being read.
        field: &'static str,
    },
    /// Bytes left after a complete message.
    #[error("{count} trailing bytes after a complete {kind} message")]
    TrailingBytes {
        /// The message that was complete.
        kind: MessageKind,
        /// How many bytes were left.
        count: usize,
    },
    /// A field holds a value the protocol does not allow.
    #[error("invalid value: {0}")]
    Invalid(#[from] ValueError),
}

/// Encodes `msg` into `buf` and returns the written prefix of `buf`.
///
/// A buffer of [`WireMessage::MAX_ENCODED_LEN`] bytes always fits. No allocation.
pub fn encode<'b, M: WireMessage>(msg: &M, buf: &'b mut [u8]) -> Result<&'b [u8], EncodeError> {
    let mut w = Writer::new(buf);
    w.varint("header.version", u64::from(PROTOCOL_VERSION))?;
    w.varint("header.kind", M::KIND as u64)?;
    msg.encode_body(&mut w)?;
    if M::SEALED {
        w.bytes("tag", &[0u8; TAG_LEN])?;
    }
    Ok(w.into_written())
}

/// Encodes `msg` into a new vector (for the handshake and tests; the control path uses
/// [`encode`] with a stack buffer).
pub fn encode_to_vec<M: WireMessage>(msg: &M) -> Result<Vec<u8>, EncodeError> {
    let mut buf = vec![0u8; M::MAX_ENCODED_LEN];
    let len = encode(msg, &mut buf)?.len();
    buf.truncate(len);
    Ok(buf)
}

/// Reads the header of a payload without looking at the body.
pub fn decode_header(bytes: &[u8]) -> Result<Header, DecodeError> {
    let mut r = Reader::new(bytes);
    read_header(&mut r)
}

fn read_header(r: &mut Reader<'_>) -> Result<Header, DecodeError> {
    let version = r.u16("header.version")?;
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: version,
        });
    }
    let kind_tag = r.u32("header.kind")?;
    Ok(Header { version, kind_tag })
}

/// Decodes one complete message of type `M` from `bytes`.
///
/// The version is checked first, then the kind, then the body field by field; bytes left
/// after the body are an error.
pub fn decode<M: WireMessage>(bytes: &[u8]) -> Result<M, DecodeError> {
    decode_with_tag(bytes).map(|(msg, _)| msg)
}

/// [`decode`], also returning the tag of a sealed kind (all zero for the `Hello`). The tag is
/// not checked: [`crate::auth::MacKey::verify`] does that on the payload.
pub fn decode_with_tag<M: WireMessage>(bytes: &[u8]) -> Result<(M, [u8; TAG_LEN]), DecodeError> {
    let mut r = Reader::new(bytes);
    let header = read_header(&mut r)?;
    if header.kind_tag != M::KIND as u32 {
        return Err(DecodeError::WrongMessage {
            expected: M::KIND,
            found: header.kind_tag,
        });
    }
    let msg = M::decode_body(&mut r)?;
    let tag = if M::SEALED {
        r.bytes::<TAG_LEN>("tag")?
    } else {
        [0; TAG_LEN]
    };
    match r.remaining() {
        0 => Ok((msg, tag)),
        count => Err(DecodeError::TrailingBytes {
            kind: M::KIND,
            count,
        }),
    }
}

/// Longest header this build writes: the version (a `u16` varint, up to 3 bytes) and a kind
/// tag (1 byte, as every kind is below 128).
pub const HEADER_MAX_LEN: usize = 4;
/// Largest accepted magnitude of a position, metres (a sanity bound, not a workspace).
pub const MAX_POSITION_M: f64 = 100.0;
/// Allowed deviation of a quaternion's norm from 1.
pub const QUATERNION_NORM_TOLERANCE: f64 = 0.01;
/// Largest accepted magnitude of a joint angle, radians (two turns).
pub const MAX_ANGLE_RAD: f64 = 4.0 * core::f64::consts::PI;
/// Largest accepted magnitude of a joint velocity, radians per second.
pub const MAX_VELOCITY_RAD_S: f64 = 100.0;
/// Longest string in a handshake message, bytes.
pub const MAX_NAME_LEN: usize = 64;
/// Most joints a [`crate::Welcome`] may list.
pub const MAX_JOINTS: usize = 16;

/// Checks that `value` is finite and within `[min, max]`.
pub(crate) fn check_f64(
    field: &'static str,
    index: Option<usize>,
    value: f64,
    min: f64,
    max: f64,
) -> Result<f64, ValueError> {
    if !value.is_finite() {
        return Err(ValueError::NonFinite { field, index });
    }
    if value < min || value > max {
        return Err(ValueError::OutOfRange {
            field,
            index,
            value,
            min,
            max,
        });
    }
    Ok(value)
}

/// Checks a position vector (each coordinate within ±[`MAX_POSITION_M`]).
pub(crate) fn check_position<const N: usize, F: Into<f64> + Copy>(
    field: &'static str,
    v: &[F; N],
) -> Result<(), ValueError> {
    check_symmetric(field, v, MAX_POSITION_M)
}

/// Checks an array of angles or velocities against `±limit`.
pub(crate) fn check_symmetric<const N: usize, F: Into<f64> + Copy>(
    field: &'static str,
    v: &[F; N],
    limit: f64,
) -> Result<(), ValueError> {
    // One comparison per element in the common case: `|x| ≤ limit` is false for NaN and
    // infinities too. Only a failure looks for the element and the reason.
    if v.iter().all(|x| (*x).into().abs() <= limit) {
        return Ok(());
    }
    for (i, x) in v.iter().enumerate() {
        check_f64(field, Some(i), (*x).into(), -limit, limit)?;
    }
    Ok(())
}

/// Checks a unit quaternion: finite elements, norm within [`QUATERNION_NORM_TOLERANCE`] of 1.
pub(crate) fn check_quaternion(field: &'static str, q: &[f64; 4]) -> Result<(), ValueError> {
    check_symmetric(field, q, 2.0)?;
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    check_f64(
        field,
        None,
        norm,
        1.0 - QUATERNION_NORM_TOLERANCE,
        1.0 + QUATERNION_NORM_TOLERANCE,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests;
