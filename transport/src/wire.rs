//! Typed messages on Zenoh: every payload goes through `orla-proto`'s codec both ways.
//!
//! Receiving decodes on Zenoh's thread (microseconds for a chunk) and hands the value to a bounded
//! channel, so a slow consumer never stalls the link. Bytes that do not decode are counted and
//! dropped, with the key and the codec's reason kept for the logs: a garbage publisher costs the
//! receiver a counter, not a crash. Sends use congestion control `Block` (the default, `Drop`,
//! silently loses large messages under load).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use orla_proto::{decode, encode, Message};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::{Result, TransportError};

/// What a role's receivers dropped, shared by all of them.
#[derive(Debug, Default)]
pub struct Counters {
    garbage: AtomicU64,
    overflow: AtomicU64,
    last_garbage: Mutex<Option<String>>,
}

impl Counters {
    /// Fresh counters.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Messages that did not decode (wrong bytes, version, kind, size or invariants).
    pub fn garbage(&self) -> u64 {
        self.garbage.load(Ordering::Relaxed)
    }

    /// Messages dropped because the consumer's channel was full.
    pub fn overflow(&self) -> u64 {
        self.overflow.load(Ordering::Relaxed)
    }

    /// The key and reason of the newest garbage message, taken (so each is logged once).
    pub fn take_last_garbage(&self) -> Option<String> {
        self.last_garbage.lock().unwrap_or_else(|e| e.into_inner()).take()
    }

    /// Count one undecodable message on `key`.
    pub fn record_garbage(&self, key: &str, reason: &dyn std::fmt::Display) {
        self.garbage.fetch_add(1, Ordering::Relaxed);
        *self.last_garbage.lock().unwrap_or_else(|e| e.into_inner()) = Some(format!("{key}: {reason}"));
    }

    fn record_overflow(&self) {
        self.overflow.fetch_add(1, Ordering::Relaxed);
    }
}

/// A decoded message and the key it came on.
#[derive(Debug, Clone)]
pub struct Received<M> {
    /// The sample's key expression.
    pub key: String,
    /// The message.
    pub msg: M,
}

/// A subscription whose messages wait in a bounded channel.
pub struct Inbox<M> {
    rx: Receiver<Received<M>>,
    _subscriber: Subscriber<()>,
}

impl<M> Inbox<M> {
    /// The next message if one is waiting.
    pub fn try_recv(&self) -> Option<Received<M>> {
        self.rx.try_recv().ok()
    }

    /// The next message, waiting up to `d`.
    pub fn recv_timeout(&self, d: Duration) -> Option<Received<M>> {
        self.rx.recv_timeout(d).ok()
    }
}

fn decode_sample<M: Message>(sample: &Sample, counters: &Counters) -> Option<Received<M>> {
    let key = sample.key_expr().as_str().to_string();
    let bytes = sample.payload().to_bytes();
    match decode::<M>(&bytes) {
        Ok(msg) => Some(Received { key, msg }),
        Err(e) => {
            counters.record_garbage(&key, &e);
            None
        }
    }
}

fn declare_err<'a>(what: &'static str, key: &'a str) -> impl FnOnce(zenoh::Error) -> TransportError + 'a {
    move |e| TransportError::Declare {
        what,
        key: key.to_string(),
        reason: e.to_string(),
    }
}

/// Subscribe to `key`; up to `capacity` decoded messages wait for the consumer, more are counted as
/// overflow and dropped (flow control keeps senders well below it).
pub fn subscribe<M: Message + Send + 'static>(
    session: &Session,
    key: &str,
    capacity: usize,
    counters: Arc<Counters>,
) -> Result<Inbox<M>> {
    let (tx, rx): (SyncSender<Received<M>>, _) = std::sync::mpsc::sync_channel(capacity.max(1));
    let subscriber = session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            if let Some(r) = decode_sample::<M>(&sample, &counters) {
                if let Err(TrySendError::Full(_)) = tx.try_send(r) {
                    counters.record_overflow();
                }
            }
        })
        .wait()
        .map_err(declare_err("a subscriber", key))?;
    Ok(Inbox {
        rx,
        _subscriber: subscriber,
    })
}

/// The newest value seen on a key (by the message's own order, so a late, older message never
/// replaces a newer one), shared between Zenoh's thread and the consumer.
pub struct Latest<M> {
    slot: Arc<Mutex<Option<M>>>,
    _subscriber: Subscriber<()>,
}

impl<M: Clone> Latest<M> {
    /// The newest value, if any arrived.
    pub fn get(&self) -> Option<M> {
        self.slot.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Apply `f` to the newest value without cloning it.
    pub fn with<R>(&self, f: impl FnOnce(Option<&M>) -> R) -> R {
        f(self.slot.lock().unwrap_or_else(|e| e.into_inner()).as_ref())
    }

    /// Offer a value obtained otherwise (e.g. by a query); kept if newer than what is held.
    pub fn offer(&self, m: M, order: impl Fn(&M) -> u64) {
        let mut g = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        if g.as_ref().is_none_or(|old| order(&m) > order(old)) {
            *g = Some(m);
        }
    }
}

/// Subscribe to `key`, keeping only the message with the largest `order`.
pub fn subscribe_latest<M: Message + Send + Clone + 'static>(
    session: &Session,
    key: &str,
    counters: Arc<Counters>,
    order: fn(&M) -> u64,
) -> Result<Latest<M>> {
    let slot: Arc<Mutex<Option<M>>> = Arc::new(Mutex::new(None));
    let s = slot.clone();
    let subscriber = session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            if let Some(r) = decode_sample::<M>(&sample, &counters) {
                let mut g = s.lock().unwrap_or_else(|e| e.into_inner());
                if g.as_ref().is_none_or(|old| order(&r.msg) > order(old)) {
                    *g = Some(r.msg);
                }
            }
        })
        .wait()
        .map_err(declare_err("a subscriber", key))?;
    Ok(Latest {
        slot,
        _subscriber: subscriber,
    })
}

/// A publisher of one message type, congestion control `Block`.
pub struct TypedPublisher<M> {
    key: String,
    publisher: Publisher<'static>,
    _m: std::marker::PhantomData<fn(&M)>,
}

impl<M: Message> TypedPublisher<M> {
    /// Declare a publisher on `key`.
    pub fn new(session: &Session, key: &str) -> Result<Self> {
        let publisher = session
            .declare_publisher(key.to_string())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(declare_err("a publisher", key))?;
        Ok(Self {
            key: key.to_string(),
            publisher,
            _m: std::marker::PhantomData,
        })
    }

    /// Encode and send; returns the encoded size.
    pub fn put(&self, msg: &M) -> Result<usize> {
        let bytes = encode(msg)?;
        let n = bytes.len();
        self.put_encoded(bytes)?;
        Ok(n)
    }

    /// Send bytes already encoded as `M`.
    pub fn put_encoded(&self, bytes: Vec<u8>) -> Result<()> {
        self.publisher.put(bytes).wait().map_err(|e| TransportError::Send {
            key: self.key.clone(),
            reason: e.to_string(),
        })
    }
}

/// Put one JSON value on `key` (metrics for watchers: any Zenoh client can read them).
pub fn put_json(session: &Session, key: &str, value: &serde_json::Value) -> Result<()> {
    session
        .put(key.to_string(), value.to_string().into_bytes())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| TransportError::Send {
            key: key.to_string(),
            reason: e.to_string(),
        })
}

/// Bytes a queryable answers with; replaced as newer values are published.
pub type LatestBytes = Arc<Mutex<Option<Arc<Vec<u8>>>>>;

/// Answer every query on `key` with the bytes in `slot` (no reply while it is empty).
pub fn serve_latest(session: &Session, key: &str, slot: LatestBytes) -> Result<Queryable<()>> {
    session
        .declare_queryable(key.to_string())
        .callback(move |query| {
            let bytes = slot.lock().unwrap_or_else(|e| e.into_inner()).clone();
            if let Some(b) = bytes {
                if let Err(e) = query.reply(query.key_expr().clone(), b.as_ref().clone()).wait() {
                    tracing::warn!(key = %query.key_expr(), error = %e, "reply failed");
                }
            }
        })
        .wait()
        .map_err(declare_err("a queryable", key))
}

/// Query `key` once and decode the first reply that decodes as `M`; `None` when nothing answered
/// within `timeout`. Replies that do not decode are counted as garbage.
pub fn query_latest<M: Message>(
    session: &Session,
    key: &str,
    timeout: Duration,
    counters: &Counters,
) -> Result<Option<M>> {
    let replies = session
        .get(key.to_string())
        .timeout(timeout)
        .wait()
        .map_err(|e| TransportError::Send {
            key: key.to_string(),
            reason: e.to_string(),
        })?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            if let Some(r) = decode_sample::<M>(sample, counters) {
                return Ok(Some(r.msg));
            }
        }
    }
    Ok(None)
}

/// Declare the liveliness token `key` (held until dropped or the session closes).
pub fn declare_token(session: &Session, key: &str) -> Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(key.to_string())
        .wait()
        .map_err(declare_err("a liveliness token", key))
}

/// A join or a leave of a liveliness token.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Membership {
    /// A token appeared (or was already there when subscribing).
    Joined(String),
    /// A token went away (a clean close, or the lease after a crash).
    Left(String),
}

/// Watch the liveliness tokens under `key` (those already declared arrive first as joins).
pub fn watch_members(session: &Session, key: &str) -> Result<(Receiver<Membership>, Subscriber<()>)> {
    let (tx, rx) = std::sync::mpsc::channel();
    let sub = session
        .liveliness()
        .declare_subscriber(key.to_string())
        .history(true)
        .callback(move |sample| {
            let k = sample.key_expr().as_str().to_string();
            let m = match sample.kind() {
                zenoh::sample::SampleKind::Put => Membership::Joined(k),
                zenoh::sample::SampleKind::Delete => Membership::Left(k),
            };
            let _ = tx.send(m);
        })
        .wait()
        .map_err(declare_err("a liveliness subscriber", key))?;
    Ok((rx, sub))
}
