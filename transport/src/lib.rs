//! # orla-transport: the Zenoh plumbing every role shares
//!
//! orla's roles (learner, actors, eval actors, the extractor service) are libraries with a
//! `run(config, session, shutdown)` entry. This crate gives them what sits between that entry and
//! Zenoh, so no role repeats it:
//!
//! - [`session`]: the Zenoh flags every subcommand takes (`--mode`, `--connect`, `--listen`,
//!   `--zenoh-config`), turned into a [`zenoh::Config`] with multicast scouting off unless asked.
//! - [`wire`]: typed publishers (congestion control `Block`), subscribers that decode with
//!   `orla-proto`'s codec on Zenoh's thread and hand values to a bounded channel, counting
//!   (never crashing on) bytes that do not decode, and a typed "latest value" query.
//! - [`shutdown`]: a flag with a wait, shared by the roles of one process and set by Ctrl-C.
//! - [`router`]: a Zenoh router from the library, so no other binary is needed.
//! - [`link_watch`]: a role's warning when it has been without any router for 30 s, and its
//!   optional give-up (stop, so that a supervisor restarts it).
//! - [`secure`]: the secure profile (`orla keys init`, `--secure DIR`): TLS with role
//!   certificates, user/password and the routers' access control.
//!
//! The roles use Zenoh's synchronous API (`.wait()`) from their own threads: learning and acting
//! are CPU-bound loops, and Zenoh runs its own runtime underneath.

pub mod link_watch;
pub mod router;
pub mod secure;
pub mod session;
pub mod shutdown;
pub mod wire;

pub use link_watch::open_watched;
pub use session::{open, Mode, ZenohArgs};
pub use shutdown::Shutdown;
pub use wire::{Counters, Inbox, Received, TypedPublisher};

/// Why a Zenoh operation failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The Zenoh configuration (a flag or the `--zenoh-config` file) was refused.
    #[error("zenoh config: {0}")]
    Config(String),
    /// Opening the session failed (e.g. the port to listen on is taken, or no router answers).
    #[error("cannot open a zenoh session ({mode}): {reason}")]
    Open {
        /// The mode asked for.
        mode: String,
        /// Zenoh's reason.
        reason: String,
    },
    /// Declaring a publisher, subscriber, queryable or token on `key` failed.
    #[error("cannot declare {what} on `{key}`: {reason}")]
    Declare {
        /// What was declared.
        what: &'static str,
        /// The key expression.
        key: String,
        /// Zenoh's reason.
        reason: String,
    },
    /// A put or reply on `key` failed (e.g. the session closed).
    #[error("cannot send on `{key}`: {reason}")]
    Send {
        /// The key expression.
        key: String,
        /// Zenoh's reason.
        reason: String,
    },
    /// A message could not be encoded.
    #[error(transparent)]
    Codec(#[from] orla_proto::CodecError),
}

/// Result with [`TransportError`].
pub type Result<T> = std::result::Result<T, TransportError>;
