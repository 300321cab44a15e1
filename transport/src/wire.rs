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
use zenoh::sample::{Sample, SampleKind};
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
    /// Its encoded size in bytes.
    pub bytes: usize,
}

/// How much may wait in an [`Inbox`]: at most `messages` messages of at most `bytes` encoded bytes
/// in all (a message larger than that on its own still gets in when the inbox is empty).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bound {
    /// Most messages waiting.
    pub messages: usize,
    /// Most encoded bytes waiting.
    pub bytes: usize,
}

impl Bound {
    /// At most `messages` messages, of any size.
    pub fn messages(messages: usize) -> Self {
        Self {
            messages,
            bytes: usize::MAX,
        }
    }
}

/// A subscription whose messages wait in a bounded channel.
pub struct Inbox<M> {
    rx: Receiver<Received<M>>,
    held: Arc<AtomicU64>,
    _subscriber: Subscriber<()>,
}

impl<M> Inbox<M> {
    /// The next message if one is waiting.
    pub fn try_recv(&self) -> Option<Received<M>> {
        self.rx.try_recv().ok().inspect(|r| self.release(r))
    }

    /// The next message, waiting up to `d`.
    pub fn recv_timeout(&self, d: Duration) -> Option<Received<M>> {
        self.rx.recv_timeout(d).ok().inspect(|r| self.release(r))
    }

    /// Encoded bytes waiting.
    pub fn bytes_waiting(&self) -> u64 {
        self.held.load(Ordering::Relaxed)
    }

    fn release(&self, r: &Received<M>) {
        self.held.fetch_sub(r.bytes as u64, Ordering::Relaxed);
    }
}

fn decode_sample<M: Message>(sample: &Sample, counters: &Counters) -> Option<Received<M>> {
    decode_received(sample.key_expr().as_str(), &sample.payload().to_bytes(), counters)
}

/// Decode `bytes` that came on `key`; bytes that do not decode are counted as garbage (with the
/// key and the codec's reason) and give `None`.
fn decode_received<M: Message>(key: &str, bytes: &[u8], counters: &Counters) -> Option<Received<M>> {
    match decode::<M>(bytes) {
        Ok(msg) => Some(Received {
            key: key.to_string(),
            msg,
            bytes: bytes.len(),
        }),
        Err(e) => {
            counters.record_garbage(key, &e);
            None
        }
    }
}

/// Hand `r` to a consumer's bounded channel without waiting: a full channel, or `held` bytes plus
/// `r`'s past `max_bytes` (unless nothing is held), counts one overflow and drops `r`; a consumer
/// that is gone drops it uncounted.
fn deliver<M>(tx: &SyncSender<Received<M>>, r: Received<M>, held: &AtomicU64, max_bytes: usize, counters: &Counters) {
    let size = r.bytes as u64;
    let before = held.fetch_add(size, Ordering::Relaxed);
    if before > 0 && before.saturating_add(size) > max_bytes as u64 {
        held.fetch_sub(size, Ordering::Relaxed);
        counters.record_overflow();
        return;
    }
    match tx.try_send(r) {
        Ok(()) => {}
        Err(e) => {
            held.fetch_sub(size, Ordering::Relaxed);
            if let TrySendError::Full(_) = e {
                counters.record_overflow();
            }
        }
    }
}

/// A message's place in a [`Keep`]'s order.
type OrderFn<M> = dyn Fn(&M) -> (u64, u64) + Send + Sync;

/// Which messages a [`Latest`] keeps: those `accept` allows, the newest by `order` (a pair such as
/// `(incarnation, seq)`, compared lexicographically). A held message that `accept` no longer
/// allows (its sender is gone) is not handed out and gives way to any allowed one.
pub struct Keep<M> {
    order: Box<OrderFn<M>>,
    accept: Box<dyn Fn(&M) -> bool + Send + Sync>,
    refused: Box<dyn Fn(&M) + Send + Sync>,
}

impl<M> Keep<M> {
    /// Keep every message, the newest by `order`.
    pub fn newest(order: impl Fn(&M) -> (u64, u64) + Send + Sync + 'static) -> Self {
        Self {
            order: Box::new(order),
            accept: Box::new(|_| true),
            refused: Box::new(|_| {}),
        }
    }

    /// Keep only the messages `accept` allows (asked again whenever the held one is read).
    pub fn only(self, accept: impl Fn(&M) -> bool + Send + Sync + 'static) -> Self {
        Self {
            accept: Box::new(accept),
            ..self
        }
    }

    /// Call `f` on each arriving message `accept` refuses (not on reads of the held one).
    pub fn on_refused(self, f: impl Fn(&M) + Send + Sync + 'static) -> Self {
        Self {
            refused: Box::new(f),
            ..self
        }
    }

    /// Whether `m` is allowed now.
    pub fn accepts(&self, m: &M) -> bool {
        (self.accept)(m)
    }
}

/// Put `m` in `slot` when `keep` allows it and the slot is empty, holds a message no longer
/// allowed, or holds an older one by `keep`'s order (a tie keeps the value already there);
/// whether `m` was kept.
fn keep_newer<M>(slot: &Mutex<Option<M>>, m: M, keep: &Keep<M>) -> bool {
    if !keep.accepts(&m) {
        (keep.refused)(&m);
        return false;
    }
    let mut g = slot.lock().unwrap_or_else(|e| e.into_inner());
    let newer = g
        .as_ref()
        .is_none_or(|old| !keep.accepts(old) || (keep.order)(&m) > (keep.order)(old));
    if newer {
        *g = Some(m);
    }
    newer
}

fn send_err(key: &str) -> impl FnOnce(zenoh::Error) -> TransportError + '_ {
    move |e| TransportError::Send {
        key: key.to_string(),
        reason: e.to_string(),
    }
}

fn declare_err<'a>(what: &'static str, key: &'a str) -> impl FnOnce(zenoh::Error) -> TransportError + 'a {
    move |e| TransportError::Declare {
        what,
        key: key.to_string(),
        reason: e.to_string(),
    }
}

/// Subscribe to `key`; decoded messages wait for the consumer within `bound`, more are counted as
/// overflow and dropped (flow control keeps senders well below it).
pub fn subscribe<M: Message + Send + 'static>(
    session: &Session,
    key: &str,
    bound: Bound,
    counters: Arc<Counters>,
) -> Result<Inbox<M>> {
    let (tx, rx): (SyncSender<Received<M>>, _) = std::sync::mpsc::sync_channel(bound.messages.max(1));
    let held = Arc::new(AtomicU64::new(0));
    let h = held.clone();
    let subscriber = session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            if let Some(r) = decode_sample::<M>(&sample, &counters) {
                deliver(&tx, r, &h, bound.bytes, &counters);
            }
        })
        .wait()
        .map_err(declare_err("a subscriber", key))?;
    Ok(Inbox {
        rx,
        held,
        _subscriber: subscriber,
    })
}

/// The newest value seen on a key (by the message's own order, so a late, older message never
/// replaces a newer one), shared between Zenoh's thread and the consumer. What it keeps is
/// decided by a [`Keep`].
pub struct Latest<M> {
    slot: Arc<Mutex<Option<M>>>,
    keep: Arc<Keep<M>>,
    _subscriber: Subscriber<()>,
}

impl<M: Clone> Latest<M> {
    /// The newest value, if one arrived that is still allowed.
    pub fn get(&self) -> Option<M> {
        self.with(|m| m.cloned())
    }

    /// Apply `f` to the newest value still allowed, without cloning it.
    pub fn with<R>(&self, f: impl FnOnce(Option<&M>) -> R) -> R {
        let g = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        f(g.as_ref().filter(|m| self.keep.accepts(m)))
    }

    /// Offer a value obtained otherwise (e.g. by a query); kept on the same rule as the
    /// subscription's.
    pub fn offer(&self, m: M) {
        keep_newer(&self.slot, m, &self.keep);
    }
}

/// Subscribe to `key`, keeping what `keep` says.
pub fn subscribe_latest<M: Message + Send + Clone + 'static>(
    session: &Session,
    key: &str,
    counters: Arc<Counters>,
    keep: Keep<M>,
) -> Result<Latest<M>> {
    let slot: Arc<Mutex<Option<M>>> = Arc::new(Mutex::new(None));
    let keep = Arc::new(keep);
    let (s, k) = (slot.clone(), keep.clone());
    let subscriber = session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            if let Some(r) = decode_sample::<M>(&sample, &counters) {
                keep_newer(&s, r.msg, &k);
            }
        })
        .wait()
        .map_err(declare_err("a subscriber", key))?;
    Ok(Latest {
        slot,
        keep,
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
        self.publisher.put(bytes).wait().map_err(send_err(&self.key))
    }
}

/// Put one JSON value on `key` (metrics for watchers: any Zenoh client can read them).
pub fn put_json(session: &Session, key: &str, value: &serde_json::Value) -> Result<()> {
    session
        .put(key.to_string(), value.to_string().into_bytes())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(send_err(key))
}

/// Bytes a queryable answers with; replaced as newer values are published.
pub type LatestBytes = Arc<Mutex<Option<Arc<Vec<u8>>>>>;

/// Queries a [`serve_latest`] holds for its replier; more are dropped (their askers ask again).
const QUERIES_WAITING: usize = 256;

/// Answer every query on `key` with the bytes in `slot` (no reply while it is empty).
///
/// The replies are sent from a thread of their own, never from Zenoh's receive thread: a reply
/// blocks while the link to the router is full, and a receive thread blocked in it stops reading
/// that router, whose own receive threads may then block forwarding to us. (With the replies in
/// the callback, a 12-actor CNN run under `deploy/launch.sh` stopped moving for the full
/// blocked-send timeout right after its start.) The thread ends when the queryable is dropped.
pub fn serve_latest(session: &Session, key: &str, slot: LatestBytes) -> Result<Queryable<()>> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<zenoh::query::Query>(QUERIES_WAITING);
    let queryable = session
        .declare_queryable(key.to_string())
        .callback(move |query| {
            let _ = tx.try_send(query);
        })
        .wait()
        .map_err(declare_err("a queryable", key))?;
    let name = format!("reply {key}");
    std::thread::Builder::new()
        .name(name.chars().take(15).collect())
        .spawn(move || {
            for query in rx {
                let bytes = slot.lock().unwrap_or_else(|e| e.into_inner()).clone();
                if let Some(b) = bytes {
                    if let Err(e) = query.reply(query.key_expr().clone(), b.as_ref().clone()).wait() {
                        tracing::warn!(key = %query.key_expr(), error = %e, "reply failed");
                    }
                }
            }
        })
        .map_err(|e| TransportError::Declare {
            what: "a replier thread",
            key: key.to_string(),
            reason: e.to_string(),
        })?;
    Ok(queryable)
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
        .map_err(send_err(key))?;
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

impl Membership {
    /// What a liveliness sample of `kind` on `key` means: a put is a join, a delete a leave.
    fn of(kind: SampleKind, key: &str) -> Self {
        match kind {
            SampleKind::Put => Membership::Joined(key.to_string()),
            SampleKind::Delete => Membership::Left(key.to_string()),
        }
    }
}

/// Watch the liveliness tokens under `key` (those already declared arrive first as joins).
pub fn watch_members(session: &Session, key: &str) -> Result<(Receiver<Membership>, Subscriber<()>)> {
    let (tx, rx) = std::sync::mpsc::channel();
    let sub = on_members(session, key, move |m| {
        let _ = tx.send(m);
    })?;
    Ok((rx, sub))
}

/// Call `f` on Zenoh's thread for every join and leave of a liveliness token under `key` (those
/// already declared arrive first as joins).
pub fn on_members(
    session: &Session,
    key: &str,
    f: impl Fn(Membership) + Send + Sync + 'static,
) -> Result<Subscriber<()>> {
    session
        .liveliness()
        .declare_subscriber(key.to_string())
        .history(true)
        .callback(move |sample| f(Membership::of(sample.kind(), sample.key_expr().as_str())))
        .wait()
        .map_err(declare_err("a liveliness subscriber", key))
}

/// The keys of the liveliness tokens under `key` that answer within `timeout`.
pub fn live_tokens(session: &Session, key: &str, timeout: Duration) -> Result<Vec<String>> {
    let replies = session
        .liveliness()
        .get(key.to_string())
        .timeout(timeout)
        .wait()
        .map_err(send_err(key))?;
    let mut keys = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            keys.push(sample.key_expr().as_str().to_string());
        }
    }
    Ok(keys)
}

#[cfg(test)]
mod tests {
    //! The pure paths (decoding and counting garbage, overflow, newest-by-order, membership) run
    //! without Zenoh; the rest on two peer sessions joined over loopback TCP (multicast scouting
    //! off, a free port each), every wait bounded.

    use std::time::Instant;

    use orla_proto::{Credit, Heartbeat, Role};

    use super::*;
    use crate::session::{open, Mode, ZenohArgs};

    fn beat(seq: u64) -> Heartbeat {
        Heartbeat {
            role: Role::Actor,
            id: 3,
            seq,
            unix_ms: 1_700_000_000_000 + seq,
        }
    }

    /// Poll `cond` every 20 ms until it holds; panics naming `what` after `limit`.
    fn wait_for(limit: Duration, what: &str, mut cond: impl FnMut() -> bool) {
        let t0 = Instant::now();
        while !cond() {
            assert!(t0.elapsed() < limit, "timed out after {limit:?} waiting for {what}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    #[test]
    fn counters_start_at_zero_and_the_last_garbage_is_taken_once() {
        let c = Counters::new();
        assert_eq!((c.garbage(), c.overflow()), (0, 0));
        assert_eq!(c.take_last_garbage(), None);
        c.record_garbage("orla/a", &"first");
        c.record_garbage("orla/b", &"second");
        assert_eq!(c.garbage(), 2);
        assert_eq!(c.take_last_garbage().as_deref(), Some("orla/b: second"));
        assert_eq!(c.take_last_garbage(), None);
        assert_eq!(c.garbage(), 2, "taking the reason leaves the count");
    }

    #[test]
    fn a_message_that_decodes_is_received_with_its_key_and_counts_nothing() {
        let c = Counters::new();
        let r = decode_received::<Heartbeat>("orla/run/heartbeat/actor/3", &encode(&beat(9)).unwrap(), &c)
            .expect("decodes");
        assert_eq!(r.key, "orla/run/heartbeat/actor/3");
        assert_eq!(r.msg, beat(9));
        assert_eq!((c.garbage(), c.overflow()), (0, 0));
        assert_eq!(c.take_last_garbage(), None);
    }

    #[test]
    fn bytes_that_do_not_decode_are_counted_and_dropped_with_key_and_reason() {
        let c = Counters::new();
        let good = encode(&beat(1)).unwrap();
        let credit = encode(&Credit {
            incarnation: 1,
            seq: 1,
            frames_allowed: 10,
            frames_ingested: 0,
            actors: 1,
            per_actor: vec![(0, 0)],
            done: false,
        })
        .unwrap();
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (vec![], "shorter than"),
            (b"not an orla message".to_vec(), "not an orla message"),
            (credit, "message kind"),
            ([good.clone(), vec![0]].concat(), "corrupted bytes"),
            (good[..good.len() - 1].to_vec(), "corrupted bytes"),
        ];
        for (i, (bytes, reason)) in cases.iter().enumerate() {
            let key = format!("orla/run/heartbeat/{i}");
            assert!(decode_received::<Heartbeat>(&key, bytes, &c).is_none(), "case {i}");
            assert_eq!(c.garbage(), i as u64 + 1);
            let last = c.take_last_garbage().unwrap();
            assert!(
                last.starts_with(&format!("{key}: ")) && last.contains(reason),
                "case {i}: {last}"
            );
        }
        assert_eq!(c.overflow(), 0);
    }

    fn received<M>(msg: M, bytes: usize) -> Received<M> {
        Received {
            key: "k".into(),
            msg,
            bytes,
        }
    }

    #[test]
    fn a_full_channel_counts_overflow_and_keeps_the_oldest_in_order() {
        let (c, held) = (Counters::new(), AtomicU64::new(0));
        let (tx, rx) = std::sync::mpsc::sync_channel(2);
        for seq in 0..5 {
            deliver(&tx, received(seq, 10), &held, usize::MAX, &c);
        }
        assert_eq!((c.overflow(), held.load(Ordering::Relaxed)), (3, 20));
        assert_eq!(rx.try_recv().unwrap().msg, 0);
        held.fetch_sub(10, Ordering::Relaxed);
        deliver(&tx, received(5, 10), &held, usize::MAX, &c);
        assert_eq!(c.overflow(), 3, "a freed slot takes the next message");
        let rest: Vec<u64> = rx.try_iter().map(|r| r.msg).collect();
        assert_eq!(rest, [1, 5]);
        assert_eq!(c.garbage(), 0);
    }

    #[test]
    fn the_bytes_waiting_are_bounded_but_one_large_message_still_gets_in() {
        let (c, held) = (Counters::new(), AtomicU64::new(0));
        let (tx, rx) = std::sync::mpsc::sync_channel(100);
        deliver(&tx, received(0, 5_000), &held, 1_000, &c);
        assert_eq!(
            (c.overflow(), held.load(Ordering::Relaxed)),
            (0, 5_000),
            "alone, over the bound"
        );
        deliver(&tx, received(1, 10), &held, 1_000, &c);
        assert_eq!(c.overflow(), 1, "nothing more while over the bound");
        rx.try_recv().unwrap();
        held.fetch_sub(5_000, Ordering::Relaxed);
        for seq in 2..20 {
            deliver(&tx, received(seq, 100), &held, 1_000, &c);
        }
        assert_eq!(
            (c.overflow(), held.load(Ordering::Relaxed)),
            (9, 1_000),
            "ten of 100 bytes fit in 1,000"
        );
    }

    #[test]
    fn a_consumer_that_is_gone_is_not_overflow() {
        let (c, held) = (Counters::new(), AtomicU64::new(0));
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        drop(rx);
        deliver(&tx, received(1u8, 10), &held, usize::MAX, &c);
        assert_eq!((c.overflow(), held.load(Ordering::Relaxed)), (0, 0));
    }

    #[test]
    fn the_slot_keeps_the_largest_order_and_a_tie_keeps_the_first() {
        let slot = Mutex::new(None);
        let seq = Keep::newest(|h: &Heartbeat| (0, h.seq));
        assert!(keep_newer(&slot, beat(5), &seq), "an empty slot takes anything");
        assert!(
            !keep_newer(&slot, beat(3), &seq),
            "an older message never replaces a newer one"
        );
        assert!(keep_newer(&slot, beat(7), &seq));
        let tie = Heartbeat { id: 99, ..beat(7) };
        assert!(!keep_newer(&slot, tie, &seq));
        assert_eq!(slot.lock().unwrap().as_ref(), Some(&beat(7)));
        // The order is the caller's, compared as a pair: the first element decides first.
        let by_id = Keep::newest(|h: &Heartbeat| (u64::from(h.id), h.seq));
        assert!(keep_newer(&slot, Heartbeat { id: 4, ..beat(1) }, &by_id));
        assert_eq!(slot.lock().unwrap().as_ref().map(|h| (h.id, h.seq)), Some((4, 1)));
    }

    #[test]
    fn a_held_message_no_longer_allowed_gives_way_and_is_not_handed_out() {
        // Allowed: heartbeats of the id in `live` (as actors allow only the live learner's).
        let live = Arc::new(AtomicU64::new(3));
        let l = live.clone();
        let refusals = Arc::new(AtomicU64::new(0));
        let r = refusals.clone();
        let keep = Keep::newest(|h: &Heartbeat| (0, h.seq))
            .only(move |h| u64::from(h.id) == l.load(Ordering::SeqCst))
            .on_refused(move |_| {
                r.fetch_add(1, Ordering::SeqCst);
            });
        let slot = Mutex::new(None);
        assert!(
            !keep_newer(&slot, Heartbeat { id: 9, ..beat(1) }, &keep),
            "a stranger's is refused"
        );
        assert!(keep_newer(&slot, beat(50), &keep));
        live.store(4, Ordering::SeqCst);
        assert!(
            keep_newer(&slot, Heartbeat { id: 4, ..beat(1) }, &keep),
            "the new sender's first message replaces the gone sender's, whatever its order"
        );
        assert!(
            !keep_newer(&slot, beat(60), &keep),
            "the gone sender's later messages are refused"
        );
        live.store(5, Ordering::SeqCst);
        let g = slot.lock().unwrap();
        assert!(
            g.as_ref().is_some_and(|h| !keep.accepts(h)),
            "held, but not allowed any more"
        );
        assert_eq!(
            refusals.load(Ordering::SeqCst),
            2,
            "arrivals refused, not reads of the held one"
        );
    }

    #[test]
    fn a_put_is_a_join_and_a_delete_a_leave() {
        assert_eq!(
            Membership::of(SampleKind::Put, "orla/run/alive/actor/1"),
            Membership::Joined("orla/run/alive/actor/1".into())
        );
        assert_eq!(
            Membership::of(SampleKind::Delete, "orla/run/alive/actor/1"),
            Membership::Left("orla/run/alive/actor/1".into())
        );
    }

    /// Two peer sessions: the first listens on a free loopback port, the second connects to it
    /// (and listens on loopback only).
    fn linked_peers() -> (Session, Session) {
        let endpoint = format!("tcp/127.0.0.1:{}", crate::router::free_local_port().unwrap());
        let peer = |listen: &str, connect: Vec<String>| {
            let args = ZenohArgs {
                mode: Some(Mode::Peer),
                listen: vec![listen.to_string()],
                connect,
                ..ZenohArgs::default()
            };
            open(&args, Mode::Peer).unwrap()
        };
        let listener = peer(&endpoint, vec![]);
        (listener, peer("tcp/127.0.0.1:0", vec![endpoint.clone()]))
    }

    const LIMIT: Duration = Duration::from_secs(5);

    #[test]
    fn a_message_over_the_codec_limit_is_refused_by_zenoh_before_it_reaches_a_subscriber() {
        let (a, b) = linked_peers();
        let key = "orla/test/wire/big";
        let sizes = Arc::new(Mutex::new(Vec::<usize>::new()));
        let seen = sizes.clone();
        let _sub = b
            .declare_subscriber(key)
            .callback(move |s: Sample| seen.lock().unwrap().push(s.payload().len()))
            .wait()
            .unwrap();
        let t0 = Instant::now();
        while sizes.lock().unwrap().is_empty() {
            a.put(key, vec![1u8; 16]).wait().unwrap();
            std::thread::sleep(Duration::from_millis(50));
            assert!(t0.elapsed() < LIMIT, "no message crossed the link in {LIMIT:?}");
        }
        let big = orla_proto::MAX_MESSAGE_BYTES + 4096;
        a.put(key, vec![0u8; big])
            .congestion_control(CongestionControl::Block)
            .wait()
            .unwrap();
        // A small message after it: once it arrives, the big one had its chance (one publisher's
        // messages arrive in order).
        a.put(key, vec![2u8; 8])
            .congestion_control(CongestionControl::Block)
            .wait()
            .unwrap();
        let t0 = Instant::now();
        while !sizes.lock().unwrap().contains(&8) && t0.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(50));
        }
        let got = sizes.lock().unwrap().clone();
        assert!(
            got.iter().all(|n| *n <= orla_proto::MAX_MESSAGE_BYTES),
            "delivered sizes: {got:?}"
        );
        assert!(got.contains(&8), "the link survives the refused message: {got:?}");
    }

    #[test]
    fn typed_messages_cross_the_link_and_garbage_overflow_and_older_messages_are_dropped() {
        let (a, b) = linked_peers();
        let key = "orla/test/wire/heartbeat";
        let inbox_counters = Counters::new();
        let inbox = subscribe::<Heartbeat>(&b, key, Bound::messages(2), inbox_counters.clone()).unwrap();
        let latest_counters = Counters::new();
        let latest = subscribe_latest::<Heartbeat>(
            &b,
            key,
            latest_counters.clone(),
            Keep::newest(|h: &Heartbeat| (0, h.seq)),
        )
        .unwrap();
        let publisher = TypedPublisher::<Heartbeat>::new(&a, key).unwrap();

        // Until the subscription has reached the publisher's side, puts go nowhere: repeat one.
        let t0 = Instant::now();
        let first = loop {
            assert!(publisher.put(&beat(1)).unwrap() > 0);
            if let Some(r) = inbox.recv_timeout(Duration::from_millis(100)) {
                break r;
            }
            assert!(t0.elapsed() < LIMIT, "no message crossed the link in {LIMIT:?}");
        };
        assert_eq!((first.key.as_str(), first.msg), (key, beat(1)));
        // Let repeats still in flight land, then empty the inbox.
        std::thread::sleep(Duration::from_millis(300));
        while inbox.try_recv().is_some() {}
        let overflow_before = inbox_counters.overflow();

        // Newest by order: 10 then 3 leaves 10.
        publisher.put(&beat(10)).unwrap();
        publisher.put(&beat(3)).unwrap();
        let mut got = Vec::new();
        wait_for(LIMIT, "both heartbeats in the inbox", || {
            got.extend(std::iter::from_fn(|| inbox.try_recv()).map(|r| r.msg.seq));
            got.len() >= 2
        });
        assert_eq!(got, [10, 3], "one publisher's messages arrive in order");
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(latest.get().map(|h| h.seq), Some(10));
        latest.offer(beat(4));
        assert_eq!(latest.with(|h| h.map(|h| h.seq)), Some(10), "an older offer is refused");
        latest.offer(beat(11));
        assert_eq!(latest.get().map(|h| h.seq), Some(11));

        // Garbage on the key: counted by both receivers, never delivered.
        a.put(key, b"garbage".to_vec()).wait().unwrap();
        wait_for(LIMIT, "the garbage counted", || {
            inbox_counters.garbage() >= 1 && latest_counters.garbage() >= 1
        });
        assert!(inbox_counters.take_last_garbage().unwrap().starts_with(key));
        assert_eq!(latest.get().map(|h| h.seq), Some(11));

        // Six messages into a channel of two, unread: four overflow, the first two wait.
        for seq in 20..26 {
            publisher.put(&beat(seq)).unwrap();
        }
        wait_for(LIMIT, "four overflows", || {
            inbox_counters.overflow() - overflow_before >= 4
        });
        assert_eq!(inbox_counters.overflow() - overflow_before, 4);
        let kept: Vec<u64> = std::iter::from_fn(|| inbox.try_recv()).map(|r| r.msg.seq).collect();
        assert_eq!(kept, [20, 21]);
        assert_eq!(latest.get().map(|h| h.seq), Some(25));
        assert_eq!(inbox_counters.garbage(), 1);
    }

    #[test]
    fn a_query_gets_the_served_bytes_decoded_nothing_when_empty_and_counts_garbage() {
        let (a, b) = linked_peers();
        let key = "orla/test/wire/latest";
        let slot: LatestBytes = Arc::new(Mutex::new(Some(Arc::new(encode(&beat(7)).unwrap()))));
        let _queryable = serve_latest(&a, key, slot.clone()).unwrap();
        let c = Counters::new();
        let short = Duration::from_millis(300);
        let t0 = Instant::now();
        let answer = loop {
            if let Some(h) = query_latest::<Heartbeat>(&b, key, short, &c).unwrap() {
                break h;
            }
            assert!(t0.elapsed() < LIMIT, "the queryable did not answer in {LIMIT:?}");
        };
        assert_eq!(answer, beat(7));
        assert_eq!(c.garbage(), 0);

        *slot.lock().unwrap() = Some(Arc::new(encode(&beat(8)).unwrap()));
        assert_eq!(query_latest::<Heartbeat>(&b, key, LIMIT, &c).unwrap(), Some(beat(8)));

        *slot.lock().unwrap() = Some(Arc::new(b"garbage".to_vec()));
        assert_eq!(query_latest::<Heartbeat>(&b, key, short, &c).unwrap(), None);
        assert_eq!(c.garbage(), 1);
        assert!(c.take_last_garbage().unwrap().starts_with(key));

        *slot.lock().unwrap() = None;
        assert_eq!(query_latest::<Heartbeat>(&b, key, short, &c).unwrap(), None);
        assert_eq!(c.garbage(), 1, "an empty slot answers nothing, not garbage");
    }

    #[test]
    fn liveliness_tokens_are_seen_joining_and_leaving_across_the_link() {
        let (a, b) = linked_peers();
        let before = declare_token(&a, "orla/test/wire/alive/0").unwrap();
        let (members, _watch) = watch_members(&b, "orla/test/wire/alive/**").unwrap();
        let next = || {
            members
                .recv_timeout(LIMIT)
                .expect("a membership change within the limit")
        };
        assert_eq!(next(), Membership::Joined("orla/test/wire/alive/0".into()));
        let after = declare_token(&a, "orla/test/wire/alive/1").unwrap();
        assert_eq!(next(), Membership::Joined("orla/test/wire/alive/1".into()));
        drop(before);
        assert_eq!(next(), Membership::Left("orla/test/wire/alive/0".into()));
        drop(after);
        assert_eq!(next(), Membership::Left("orla/test/wire/alive/1".into()));
        assert!(members.try_recv().is_err(), "no other change");
    }
}
