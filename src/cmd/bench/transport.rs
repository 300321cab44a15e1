//! `orla bench transport`: what the distributed runtime costs on top of Zenoh, each figure beside
//! the raw Zenoh figure measured in the same sitting over the same loopback router.
//!
//! - **Experience ingest**: G-GAT chunks (64 transitions of Column-Balls 3) published as fast as
//!   congestion control `Block` allows; orla decodes, validates and ingests them into the replay
//!   buffers with the learner's own [`Intake`]; raw Zenoh only counts the samples.
//! - **Weights broadcast** (GAT and Nature-CNN sizes): publish until each of 3 actor sessions has
//!   decoded the weights and loaded them into its network; raw Zenoh: until each has the bytes.
//! - **Latest-weights query**: `get` on the learner's queryable until the weights are decoded;
//!   raw Zenoh: a `get` answered with bytes of the same size, and with 8 bytes.
//!
//! With `--secure` every session uses the secure profile (fresh keys in a temporary directory,
//! TLS over TCP or, with `--link quic`, QUIC to the router, the learner's and actors'
//! credentials, the router's access control), and the figures are named `transport-tls/...` or
//! `transport-quic/...`. Every key is one the access control lets the learner
//! and actors use (`orla/<run>/experience/...`, `.../weights`, `.../weights/latest`), so raw and
//! orla figures cross the same rules.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use orla_learner::config::DqnConfig;
use orla_learner::distributed::Intake;
use orla_learner::net::{NetInput, NetSpec, QNetwork};
use orla_learner::state::{GoldGraphSource, StateSource};
use orla_learner::wire::to_proto;
use orla_proto::{encode, ExperienceChunk, Transition, Weights};
use orla_transport::secure::{RoleKind, SecureLink, SecureProfile};
use orla_transport::wire::{self, LatestBytes};
use orla_transport::{router, Counters, Mode, ZenohArgs};
use rand::{Rng, SeedableRng};
use zenoh::{Session, Wait};

use super::report::{median_of, Report};

const CHUNK: usize = 64;
const ACTORS: usize = 3;

/// The Column-Balls G-GAT (gold objects: 7 features, 2 types).
pub(super) fn gat_spec() -> NetSpec {
    shipped_gat(7, 2)
}

/// The shipped G-GAT's network (hidden 128, 4 heads, 2 layers) over graphs of `feature_dim`
/// features and `num_types` types.
pub(super) fn shipped_gat(feature_dim: usize, num_types: usize) -> NetSpec {
    NetSpec {
        input: NetInput::Graph {
            feature_dim,
            num_types,
            hidden: 128,
            heads: 4,
            layers: 2,
            velocity_scale: 10.0,
            relative_to: None,
        },
        num_actions: 3,
    }
}

pub(super) fn cnn_spec() -> NetSpec {
    NetSpec {
        input: NetInput::Pixels {
            channels: 12,
            height: 48,
            width: 48,
        },
        num_actions: 3,
    }
}

/// A chunk of real Column-Balls 3 experience under a random policy.
fn sample_chunk(seq: u64) -> Result<ExperienceChunk> {
    let mut env = orla_envs::make_str("column-balls:balls=3")?;
    let mut src = GoldGraphSource::new(2, env.frame_size(), 10.0, None);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seq);
    env.reset(seq)?;
    let mut obs = to_proto(&src.reset(env.as_ref()));
    let mut transitions = Vec::with_capacity(CHUNK);
    while transitions.len() < CHUNK {
        let action = rng.random_range(0..3);
        let step = env.step(action)?;
        let next = to_proto(&src.observe(env.as_ref()));
        transitions.push(Transition {
            obs: std::mem::replace(&mut obs, next.clone()),
            action: action as u16,
            reward: step.reward,
            terminated: step.terminated,
            truncated: step.truncated,
            next_obs: next,
        });
        if step.done() {
            env.reset(seq + 1)?;
            obs = to_proto(&src.reset(env.as_ref()));
        }
    }
    Ok(ExperienceChunk {
        actor_id: 0,
        instance: 0,
        env_spec: "column-balls:balls=3".into(),
        weights_version: 1,
        seq,
        frames: CHUNK as u64 * (seq + 1),
        transitions,
        episode_returns: Vec::new(),
    })
}

/// A router on a free loopback port (with the secure profile and fresh keys if asked), and the
/// client sessions the benches open on it.
pub(super) struct Loopback {
    router: Session,
    endpoint: String,
    /// The secure profile's keys directory (removed at close).
    keys: Option<std::path::PathBuf>,
}

impl Loopback {
    /// Start the router.
    pub(super) fn start(secure: Option<SecureLink>) -> Result<Self> {
        let keys = std::env::temp_dir().join(format!("orla-bench-keys-{}", std::process::id()));
        if secure.is_some() {
            let _ = std::fs::remove_dir_all(&keys);
            orla_transport::secure::init(&keys, &[], None)?;
        }
        let port = router::free_local_port()?;
        let endpoint = match secure {
            Some(link) => link.endpoint("localhost", port),
            None => format!("tcp/127.0.0.1:{port}"),
        };
        let keys = secure.map(|_| keys);
        let router_args = ZenohArgs {
            mode: Some(Mode::Router),
            listen: vec![endpoint.clone()],
            secure: keys.as_ref().map(|k| SecureProfile::new(k, RoleKind::Router)),
            ..ZenohArgs::default()
        };
        let router = orla_transport::open(&router_args, Mode::Router).context("bench router")?;
        Ok(Self { router, endpoint, keys })
    }

    /// A client session of role `kind` (its credentials when secure).
    pub(super) fn client(&self, kind: RoleKind) -> Result<Session> {
        let client = ZenohArgs {
            secure: self.keys.as_ref().map(|k| SecureProfile::new(k, kind)),
            ..ZenohArgs::client_of(&self.endpoint)
        };
        Ok(orla_transport::open(&client, Mode::Client)?)
    }

    /// Close `sessions` and the router; remove the keys.
    pub(super) fn close(self, sessions: impl IntoIterator<Item = Session>) {
        for s in sessions.into_iter().chain([self.router]) {
            let _ = s.close().wait();
        }
        if let Some(keys) = self.keys {
            let _ = std::fs::remove_dir_all(keys);
        }
    }
}

/// Run the transport benches, with the secure profile over `secure`'s link if given.
pub fn run(report: &Report, seconds: f64, secure: Option<SecureLink>) -> Result<()> {
    let prefix = match secure {
        Some(link) => format!("transport-{}/", link.scheme()),
        None => "transport/".to_string(),
    };
    let report = &report.renamed("transport/", &prefix);
    let net = Loopback::start(secure)?;
    let learner = net.client(RoleKind::Learner)?;
    let actors: Vec<Session> = (0..ACTORS)
        .map(|_| net.client(RoleKind::Actor))
        .collect::<Result<_>>()?;

    ingest(report, &actors[0], &learner, seconds)?;
    for (name, spec) in [("gat", gat_spec()), ("cnn", cnn_spec())] {
        broadcast(report, name, spec, &learner, &actors, seconds)?;
    }
    query(report, &learner, &actors[0], seconds)?;
    net.close(actors.into_iter().chain([learner]));
    Ok(())
}

/// Experience ingest, raw and through the learner's intake.
fn ingest(report: &Report, actor: &Session, learner: &Session, seconds: f64) -> Result<()> {
    let chunks: Vec<Vec<u8>> = (0..16)
        .map(|k| encode(&sample_chunk(k)?).map_err(anyhow::Error::from))
        .collect::<Result<_>>()?;
    report.figure(
        "transport/experience_chunk_bytes",
        chunks[0].len() as f64,
        "bytes (64 transitions)",
    );

    // Raw Zenoh: count the samples.
    let key = "orla/bench-raw/experience/0/0";
    let got = Arc::new(AtomicU64::new(0));
    let g = got.clone();
    let sub = learner
        .declare_subscriber(key)
        .callback(move |_s| {
            g.fetch_add(1, Ordering::Relaxed);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let publisher = orla_transport::TypedPublisher::<ExperienceChunk>::new(actor, key)?;
    std::thread::sleep(Duration::from_millis(200));
    let raw = pump(&publisher, &chunks, seconds, || got.load(Ordering::Relaxed));
    drop(sub);
    report.figure("transport/ingest_raw_zenoh", raw * CHUNK as f64, "transitions/s");

    // orla: decode + validate on Zenoh's thread, then the learner's intake.
    let key = "orla/bench/experience/0/0";
    let counters = Counters::new();
    let inbox = wire::subscribe::<ExperienceChunk>(learner, key, wire::Bound::messages(1 << 16), counters.clone())?;
    let ingested = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let consumer = {
        let (ingested, stop) = (ingested.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut intake = Intake::new(
                gat_spec(),
                vec!["column-balls:balls=3".into()],
                true,
                &DqnConfig::default(),
            );
            let mut seq = 0;
            while !stop.load(Ordering::Relaxed) {
                if let Some(mut r) = inbox.recv_timeout(Duration::from_millis(10)) {
                    // Every sample is the same few chunks again: renumber them into one stream.
                    r.msg.seq = seq;
                    seq += 1;
                    intake.ingest(r.msg, 1);
                    ingested.store(intake.frames() / CHUNK as u64, Ordering::Relaxed);
                }
            }
            intake.replays().buffer(0).len()
        })
    };
    let publisher = orla_transport::TypedPublisher::<ExperienceChunk>::new(actor, key)?;
    std::thread::sleep(Duration::from_millis(200));
    let ours = pump(&publisher, &chunks, seconds, || ingested.load(Ordering::Relaxed));
    stop.store(true, Ordering::Relaxed);
    let held = consumer.join().map_err(|_| anyhow::anyhow!("ingest thread panicked"))?;
    report.figure("transport/ingest_orla", ours * CHUNK as f64, "transitions/s");
    report.figure("transport/ingest_orla_vs_raw", ours / raw.max(1e-9), "ratio");
    if counters.garbage() + counters.overflow() > 0 || held == 0 {
        anyhow::bail!(
            "ingest bench lost data: {} garbage, {} overflow, {held} held",
            counters.garbage(),
            counters.overflow()
        );
    }
    Ok(())
}

/// Publish `chunks` round and round for `seconds`; the rate at which `received` grows, counted
/// until what was sent has arrived (at most 5 s more).
fn pump(
    publisher: &orla_transport::TypedPublisher<ExperienceChunk>,
    chunks: &[Vec<u8>],
    seconds: f64,
    received: impl Fn() -> u64,
) -> f64 {
    let start = received();
    let t0 = Instant::now();
    let mut sent = 0u64;
    while t0.elapsed().as_secs_f64() < seconds {
        if publisher
            .put_encoded(chunks[sent as usize % chunks.len()].clone())
            .is_err()
        {
            break;
        }
        sent += 1;
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    while received() - start < sent && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(1));
    }
    (received() - start) as f64 / t0.elapsed().as_secs_f64()
}

/// Weights broadcast latency to every actor, raw and decoded + loaded.
fn broadcast(
    report: &Report,
    name: &str,
    spec: NetSpec,
    learner: &Session,
    actors: &[Session],
    seconds: f64,
) -> Result<()> {
    let bytes = encode(&weights_message(spec)?)?;
    report.figure(&format!("transport/weights_{name}_bytes"), bytes.len() as f64, "bytes");
    for orla in [false, true] {
        let p50 = broadcast_p50(spec, name, learner, actors, seconds, orla)?;
        let figure = format!(
            "transport/weights_{name}_broadcast_{}_p50",
            if orla { "orla" } else { "raw_zenoh" }
        );
        report.figure(&figure, p50, "µs to 3 actors");
    }
    Ok(())
}

/// A weights message of a fresh network of `spec` (version 1).
pub(super) fn weights_message(spec: NetSpec) -> Result<Weights> {
    let net = QNetwork::new(spec, 1, &candle_core::Device::Cpu)?;
    Ok(Weights {
        incarnation: 1,
        version: 1,
        model: spec.model_name().into(),
        frames: 0,
        episodes: 0,
        epsilon: 0.1,
        last: false,
        safetensors: net.to_bytes()?,
    })
}

/// The median time (µs) from the learner's put of a weights version until every one of `actors`
/// has it: with `orla`, decoded and loaded into a network of `spec` (as an actor does); raw Zenoh,
/// the bytes arrived. Versions are sent one at a time, for about `seconds` (5 to 200 of them).
/// `tag` gives the measurement keys of its own: an earlier measurement's subscribers linger.
pub(super) fn broadcast_p50(
    spec: NetSpec,
    tag: &str,
    learner: &Session,
    actors: &[Session],
    seconds: f64,
    orla: bool,
) -> Result<f64> {
    let weights = weights_message(spec)?;
    let rounds = ((seconds * 20.0) as usize).clamp(5, 200);
    let key = format!("orla/bench-{}-{tag}/weights", if orla { "orla" } else { "raw" });
    // Each actor records when it has the version (raw: the bytes; orla: decoded and loaded).
    let seen: Arc<Mutex<Vec<u64>>> = Arc::new(Mutex::new(vec![0; actors.len()]));
    let mut keep = Vec::new();
    let mut appliers = Vec::new();
    for (i, a) in actors.iter().enumerate() {
        if orla {
            let inbox = wire::subscribe::<Weights>(a, &key, wire::Bound::messages(4), Counters::new())?;
            let seen = seen.clone();
            let local = QNetwork::new(spec, 2, &candle_core::Device::Cpu)?;
            appliers.push(std::thread::spawn(move || {
                while let Some(r) = inbox.recv_timeout(Duration::from_secs(10)) {
                    if local.load_bytes(&r.msg.safetensors).is_ok() {
                        seen.lock().unwrap_or_else(|e| e.into_inner())[i] = r.msg.version;
                    }
                }
            }));
        } else {
            let seen = seen.clone();
            keep.push(
                a.declare_subscriber(key.clone())
                    .callback(move |s| {
                        let b = s.payload().to_bytes();
                        let v = u64::from(b.len() > 8);
                        let mut g = seen.lock().unwrap_or_else(|e| e.into_inner());
                        g[i] += v;
                    })
                    .wait()
                    .map_err(|e| anyhow::anyhow!("{e}"))?,
            );
        }
    }
    let publisher = orla_transport::TypedPublisher::<Weights>::new(learner, &key)?;
    std::thread::sleep(Duration::from_millis(300));
    let mut lat = Vec::new();
    for v in 1..=rounds as u64 {
        let mut w = weights.clone();
        w.version = v;
        let payload = encode(&w)?;
        let t0 = Instant::now();
        publisher.put_encoded(payload)?;
        let deadline = t0 + Duration::from_secs(10);
        while seen.lock().unwrap_or_else(|e| e.into_inner()).iter().any(|s| *s < v) {
            if Instant::now() > deadline {
                anyhow::bail!("weights version {v} did not reach every actor within 10 s");
            }
            // Yield rather than spin: with more actors than cores, they need this core.
            std::thread::yield_now();
        }
        lat.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    drop(publisher);
    drop(keep);
    // The appliers end when their inbox has been quiet for 10 s; do not wait for that.
    drop(appliers);
    median_of(&lat, &format!("weights broadcast on {key}"))
}

/// Latest-weights query round trip against raw `get`s.
fn query(report: &Report, learner: &Session, actor: &Session, seconds: f64) -> Result<()> {
    let bytes = encode(&Weights {
        version: 7,
        ..weights_message(gat_spec())?
    })?;
    let size = bytes.len();
    let slot: LatestBytes = Arc::new(Mutex::new(Some(Arc::new(bytes))));
    let _q = wire::serve_latest(learner, "orla/bench/weights/latest", slot)?;
    let small: LatestBytes = Arc::new(Mutex::new(Some(Arc::new(vec![0u8; 8]))));
    let _q8 = wire::serve_latest(learner, "orla/bench-raw-small/weights/latest", small)?;
    let same: LatestBytes = Arc::new(Mutex::new(Some(Arc::new(vec![0u8; size]))));
    let _qs = wire::serve_latest(learner, "orla/bench-raw-same/weights/latest", same)?;
    std::thread::sleep(Duration::from_millis(300));
    let rounds = ((seconds * 200.0) as usize).clamp(20, 2000);
    let raw = |key: &str| -> Result<f64> {
        let mut lat = Vec::with_capacity(rounds);
        for _ in 0..rounds {
            let t0 = Instant::now();
            let replies = actor
                .get(key)
                .timeout(Duration::from_secs(5))
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let r = replies.recv().map_err(|e| anyhow::anyhow!("no reply on {key}: {e}"))?;
            let _ = r.result().map_err(|e| anyhow::anyhow!("{e:?}"))?.payload().to_bytes();
            lat.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        median_of(&lat, &format!("raw zenoh queries on {key}"))
    };
    let raw8 = raw("orla/bench-raw-small/weights/latest")?;
    let raw_same = raw("orla/bench-raw-same/weights/latest")?;
    let counters = Counters::new();
    let mut lat = Vec::with_capacity(rounds);
    for _ in 0..rounds {
        let t0 = Instant::now();
        let w = wire::query_latest::<Weights>(actor, "orla/bench/weights/latest", Duration::from_secs(5), &counters)?
            .context("the queryable did not answer")?;
        std::hint::black_box(w);
        lat.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let ours = median_of(&lat, "orla weights queries")?;
    report.figure("transport/query_raw_zenoh_8B_p50", raw8, "µs");
    report.figure("transport/query_raw_zenoh_weights_size_p50", raw_same, "µs");
    report.figure("transport/query_orla_weights_p50", ours, "µs (decoded)");
    report.figure("transport/query_orla_vs_raw_same_size", ours / raw_same, "ratio");
    Ok(())
}
