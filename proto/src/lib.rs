//! # orla-proto: everything that crosses a process boundary
//!
//! orla's roles (learner, actors, extractor service) talk over Zenoh. Every payload they exchange is a
//! type of this crate, encoded by the one codec in [`codec`]: an 8-byte header (magic `ORLA`, schema
//! version, message kind, reserved byte) followed by a bincode body with a size limit. Decoding
//! checks the header, the limit, that the body is consumed exactly, and then the message's own
//! invariants ([`Message::validate`]), so a value that comes out of [`decode`] is safe to use.
//! Messages off the network are untrusted: malformed, truncated, oversized or wrong-version bytes
//! give a typed [`CodecError`], never a panic or an unbounded allocation.
//!
//! Key expressions (`orla/<run>/...`) are built only by the functions of [`keys`].
//!
//! This crate depends on neither zenoh nor candle: it is plain data.

pub mod codec;
pub mod keys;
mod messages;

pub use codec::{decode, encode, CodecError, Message, MessageKind, MAX_MESSAGE_BYTES, SCHEMA_VERSION};
pub use keys::{KeyError, RunId};
pub use messages::*;
