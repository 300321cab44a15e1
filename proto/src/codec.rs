//! The one codec: header + bounded bincode body + validation.
//!
//! Layout of every encoded message:
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | magic `b"ORLA"` |
//! | 4..6 | schema version, u16 little-endian ([`SCHEMA_VERSION`]) |
//! | 6 | message kind ([`MessageKind`]) |
//! | 7 | reserved, must be 0 |
//! | 8..12 | CRC-32 (IEEE) of the body, u32 little-endian |
//! | 12.. | bincode 2 body, standard config (varint integers), at most [`MAX_MESSAGE_BYTES`] |
//!
//! A change to any message type's fields bumps [`SCHEMA_VERSION`]: peers of different versions
//! refuse each other's bytes with [`CodecError::WrongVersion`] instead of misreading them. The
//! checksum catches bytes corrupted in transit or in a buggy peer before they are decoded: a
//! message whose body still decodes after a few flipped bytes (a credit with another allowance)
//! would otherwise be acted on. It is no defence against a forger, who can compute it too.

use serde::de::DeserializeOwned;
use serde::Serialize;

/// The schema version written into and required of every message.
pub const SCHEMA_VERSION: u16 = 3;

/// The largest encoded message accepted or produced, header included (64 MiB: a CNN's weights are
/// ~7 MiB, a batch of 256 48×48 frames ~1.7 MiB).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

const MAGIC: [u8; 4] = *b"ORLA";
const HEADER_LEN: usize = 12;

/// The kind byte of the header: which message type the body holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// [`crate::FrameBatch`]
    FrameBatch = 1,
    /// [`crate::DetectionBatch`]
    DetectionBatch = 2,
    /// [`crate::SymbolicGraph`]
    SymbolicGraph = 3,
    /// [`crate::ExperienceChunk`]
    ExperienceChunk = 4,
    /// [`crate::Weights`]
    Weights = 5,
    /// [`crate::EvalResult`]
    EvalResult = 6,
    /// [`crate::Metrics`]
    Metrics = 7,
    /// [`crate::Heartbeat`]
    Heartbeat = 8,
    /// [`crate::Credit`]
    Credit = 9,
}

impl MessageKind {
    fn from_byte(b: u8) -> Option<Self> {
        use MessageKind::*;
        [
            FrameBatch,
            DetectionBatch,
            SymbolicGraph,
            ExperienceChunk,
            Weights,
            EvalResult,
            Metrics,
            Heartbeat,
            Credit,
        ]
        .into_iter()
        .find(|k| *k as u8 == b)
    }
}

/// Why bytes could not be decoded (or a message encoded).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    /// Fewer bytes than the header.
    #[error("message of {len} bytes is shorter than the {HEADER_LEN}-byte header")]
    Truncated {
        /// Bytes received.
        len: usize,
    },
    /// The first four bytes are not `ORLA`.
    #[error("not an orla message (bad magic {found:02x?})")]
    BadMagic {
        /// The four bytes found.
        found: [u8; 4],
    },
    /// A peer speaking another schema version.
    #[error("schema version {found} is not this build's {expected}")]
    WrongVersion {
        /// Version in the header.
        found: u16,
        /// [`SCHEMA_VERSION`].
        expected: u16,
    },
    /// The header names another message type than the one asked for (or none).
    #[error("message kind {found} where {expected:?} was expected")]
    WrongKind {
        /// Kind byte found.
        found: u8,
        /// Kind asked for.
        expected: MessageKind,
    },
    /// The kind byte names no message type of this schema.
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    /// The body's CRC-32 is not the header's: bytes were corrupted.
    #[error("{kind:?} body checksum {computed:08x} is not the header's {found:08x}: corrupted bytes")]
    Checksum {
        /// Kind asked for.
        kind: MessageKind,
        /// The header's checksum.
        found: u32,
        /// The body's.
        computed: u32,
    },
    /// The reserved header byte is not zero.
    #[error("reserved header byte is {0}, expected 0")]
    Reserved(u8),
    /// More bytes than [`MAX_MESSAGE_BYTES`].
    #[error("message of {len} bytes exceeds the limit of {limit} bytes")]
    Oversized {
        /// Encoded size.
        len: usize,
        /// The limit.
        limit: usize,
    },
    /// The body does not decode as the message type (truncated, bad tag, bad UTF-8, over limit...).
    #[error("malformed {kind:?} body: {reason}")]
    Malformed {
        /// Kind asked for.
        kind: MessageKind,
        /// bincode's description.
        reason: String,
    },
    /// The body decoded but bytes were left over.
    #[error("{extra} trailing bytes after a {kind:?} body")]
    TrailingBytes {
        /// Kind asked for.
        kind: MessageKind,
        /// Bytes left.
        extra: usize,
    },
    /// The body decoded but breaks the message's invariants.
    #[error("invalid {kind:?}: {reason}")]
    Invalid {
        /// Kind asked for.
        kind: MessageKind,
        /// Which invariant, with the offending field and value.
        reason: String,
    },
    /// Encoding failed (a message that does not validate, or bincode's own failure).
    #[error("cannot encode {kind:?}: {reason}")]
    Encode {
        /// Kind being encoded.
        kind: MessageKind,
        /// Why.
        reason: String,
    },
}

/// A message type: serialisable, with a kind byte and invariants checked on both ends.
pub trait Message: Serialize + DeserializeOwned {
    /// The header's kind byte for this type.
    const KIND: MessageKind;

    /// Check invariants that the type system does not (lengths agree, values finite and in range).
    /// The error names the field and value.
    fn validate(&self) -> Result<(), String>;
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Encode `msg` with the header. Refuses messages that do not validate or that exceed the limit.
pub fn encode<M: Message>(msg: &M) -> Result<Vec<u8>, CodecError> {
    msg.validate()
        .map_err(|reason| CodecError::Encode { kind: M::KIND, reason })?;
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
    out.push(M::KIND as u8);
    out.push(0);
    out.extend_from_slice(&[0; 4]);
    bincode::serde::encode_into_std_write(msg, &mut out, config()).map_err(|e| CodecError::Encode {
        kind: M::KIND,
        reason: e.to_string(),
    })?;
    let crc = crc32fast::hash(&out[HEADER_LEN..]);
    out[8..HEADER_LEN].copy_from_slice(&crc.to_le_bytes());
    if out.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::Oversized {
            len: out.len(),
            limit: MAX_MESSAGE_BYTES,
        });
    }
    Ok(out)
}

/// Read the header only: the message kind, if the bytes are a message of this schema version.
pub fn peek_kind(bytes: &[u8]) -> Result<MessageKind, CodecError> {
    check_header(bytes)?;
    MessageKind::from_byte(bytes[6]).ok_or(CodecError::UnknownKind(bytes[6]))
}

fn check_header(bytes: &[u8]) -> Result<(), CodecError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::Oversized {
            len: bytes.len(),
            limit: MAX_MESSAGE_BYTES,
        });
    }
    if bytes.len() < HEADER_LEN {
        return Err(CodecError::Truncated { len: bytes.len() });
    }
    let magic: [u8; 4] = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != MAGIC {
        return Err(CodecError::BadMagic { found: magic });
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != SCHEMA_VERSION {
        return Err(CodecError::WrongVersion {
            found: version,
            expected: SCHEMA_VERSION,
        });
    }
    if bytes[7] != 0 {
        return Err(CodecError::Reserved(bytes[7]));
    }
    Ok(())
}

/// Decode a message of type `M`, checking header, size limit, exact length and invariants.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, CodecError> {
    check_header(bytes)?;
    if bytes[6] != M::KIND as u8 {
        return Err(CodecError::WrongKind {
            found: bytes[6],
            expected: M::KIND,
        });
    }
    let body = &bytes[HEADER_LEN..];
    let found = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    let computed = crc32fast::hash(body);
    if found != computed {
        return Err(CodecError::Checksum {
            kind: M::KIND,
            found,
            computed,
        });
    }
    let (msg, used): (M, usize) =
        bincode::serde::decode_from_slice(body, config()).map_err(|e| CodecError::Malformed {
            kind: M::KIND,
            reason: e.to_string(),
        })?;
    if used != body.len() {
        return Err(CodecError::TrailingBytes {
            kind: M::KIND,
            extra: body.len() - used,
        });
    }
    msg.validate()
        .map_err(|reason| CodecError::Invalid { kind: M::KIND, reason })?;
    Ok(msg)
}
