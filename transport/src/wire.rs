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
    decode_received(sample.key_expr().as_str(), &sample.payload().to_bytes(), counters)
}

/// Decode `bytes` that came on `key`; bytes that do not decode are counted as garbage (with the
/// key and the codec's reason) and give `None`.
fn decode_received<M: Message>(key: &str, bytes: &[u8], counters: &Counters) -> Option<Received<M>> {
    match decode::<M>(bytes) {
        Ok(msg) => Some(Received {
            key: key.to_string(),
            msg,
        }),
        Err(e) => {
            counters.record_garbage(key, &e);
            None
        }
    }
}

/// Hand `r` to a consumer's bounded channel without waiting: a full channel counts one overflow
/// and drops `r`; a consumer that is gone drops it uncounted.
fn deliver<M>(tx: &SyncSender<Received<M>>, r: Received<M>, counters: &Counters) {
    if let Err(TrySendError::Full(_)) = tx.try_send(r) {
        counters.record_overflow();
    }
}

/// Put `m` in `slot` when the slot is empty or `m` is newer by `order` than what it holds (a tie
/// keeps the value already there); whether `m` was kept.
fn keep_newer<M>(slot: &Mutex<Option<M>>, m: M, order: impl Fn(&M) -> u64) -> bool {
    let mut g = slot.lock().unwrap_or_else(|e| e.into_inner());
    let newer = g.as_ref().is_none_or(|old| order(&m) > order(old));
    if newer {
        *g = Some(m);
    }
    newer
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
                deliver(&tx, r, &counters);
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
        keep_newer(&self.slot, m, order);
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
                keep_newer(&s, r.msg, order);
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
    let sub = session
        .liveliness()
        .declare_subscriber(key.to_string())
        .history(true)
        .callback(move |sample| {
            let _ = tx.send(Membership::of(sample.kind(), sample.key_expr().as_str()));
        })
        .wait()
        .map_err(declare_err("a liveliness subscriber", key))?;
    Ok((rx, sub))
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
            ([good.clone(), vec![0]].concat(), "trailing bytes"),
            (good[..good.len() - 1].to_vec(), "malformed"),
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

    #[test]
    fn a_full_channel_counts_overflow_and_keeps_the_oldest_in_order() {
        let c = Counters::new();
        let (tx, rx) = std::sync::mpsc::sync_channel(2);
        for seq in 0..5 {
            deliver(
                &tx,
                Received {
                    key: "k".into(),
                    msg: seq,
                },
                &c,
            );
        }
        assert_eq!(c.overflow(), 3);
        assert_eq!(rx.try_recv().unwrap().msg, 0);
        deliver(
            &tx,
            Received {
                key: "k".into(),
                msg: 5,
            },
            &c,
        );
        assert_eq!(c.overflow(), 3, "a freed slot takes the next message");
        let rest: Vec<u64> = rx.try_iter().map(|r| r.msg).collect();
        assert_eq!(rest, [1, 5]);
        assert_eq!(c.garbage(), 0);
    }

    #[test]
    fn a_consumer_that_is_gone_is_not_overflow() {
        let c = Counters::new();
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        drop(rx);
        deliver(
            &tx,
            Received {
                key: "k".into(),
                msg: 1u8,
            },
            &c,
        );
        assert_eq!(c.overflow(), 0);
    }

    #[test]
    fn the_slot_keeps_the_largest_order_and_a_tie_keeps_the_first() {
        let slot = Mutex::new(None);
        let seq = |h: &Heartbeat| h.seq;
        assert!(keep_newer(&slot, beat(5), seq), "an empty slot takes anything");
        assert!(
            !keep_newer(&slot, beat(3), seq),
            "an older message never replaces a newer one"
        );
        assert!(keep_newer(&slot, beat(7), seq));
        let tie = Heartbeat { id: 99, ..beat(7) };
        assert!(!keep_newer(&slot, tie, seq));
        assert_eq!(slot.lock().unwrap().as_ref(), Some(&beat(7)));
        // The order is the caller's: by `unix_ms` descending the smaller time is newer.
        assert!(keep_newer(&slot, beat(2), |h| u64::MAX - h.unix_ms));
        assert_eq!(slot.lock().unwrap().as_ref().map(|h| h.seq), Some(2));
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
        let inbox = subscribe::<Heartbeat>(&b, key, 2, inbox_counters.clone()).unwrap();
        let latest_counters = Counters::new();
        let latest = subscribe_latest::<Heartbeat>(&b, key, latest_counters.clone(), |h| h.seq).unwrap();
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
        latest.offer(beat(4), |h| h.seq);
        assert_eq!(latest.with(|h| h.map(|h| h.seq)), Some(10), "an older offer is refused");
        latest.offer(beat(11), |h| h.seq);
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
