//! The extractor as a Zenoh service: a queryable on `orla/<run>/extractor/detect` that answers
//! [`FrameBatch`]es with [`DetectionBatch`]es.
//!
//! Why this file exists: actors on machines without the model, or many actors sharing one, send
//! frames instead of running the detector themselves. The queryable's callback only hands each
//! query to a channel (zenoh's receive threads must not run a network); one worker drains
//! everything waiting, runs the detector once over all their frames of one size (batching requests
//! from many actors) and replies to each with its own frames' detections. Several replicas can
//! serve one run: every replica declares the same queryable as *complete*, so a query (Zenoh's
//! default target, best matching) goes to one of them, not to all. A client that gets no answer
//! within its timeout (a replica killed mid-request) asks again, and so reaches another replica;
//! with [`RemoteExtractor::until`] it keeps asking while no replica is up, saying so, so an actor
//! pauses rather than learn from frames without objects.
//!
//! Requests are untrusted: a payload that does not decode as a valid, current-version
//! `FrameBatch` (sizes bounded by `orla-proto`) is counted and answered with nothing; a frame size
//! other than the model's is answered with an error reply naming both sizes.

use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use orla_envs::FrameSize;
use orla_proto::codec::{decode, encode};
use orla_proto::keys::RunId;
use orla_proto::{DetectionBatch, FrameBatch, Role};
use orla_transport::shutdown::Shutdown;
use orla_transport::wire::{declare_token, Counters};
use zenoh::query::Query;
use zenoh::{Session, Wait};

use crate::dataset::FrameSet;
use crate::model::Model;
use crate::{Detection, ExtractorError};

/// Queries waiting for the worker beyond this many are refused (the requester times out).
pub const QUEUE: usize = 1024;

/// What [`run`] needs.
#[derive(Debug, Clone)]
pub struct ServiceSettings {
    /// The extractor to serve (`<root>/model`, or an expert's directory).
    pub model_dir: PathBuf,
    /// The run whose key space it serves.
    pub run_id: RunId,
    /// This replica's id (for its liveliness token).
    pub id: u32,
}

/// What a service did, reported when it stops.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ServiceSummary {
    /// Queries answered with detections.
    pub answered: u64,
    /// Frames run through the model.
    pub frames: u64,
    /// Model calls (each over every query waiting at that moment).
    pub batches: u64,
    /// Queries whose payload was not a valid `FrameBatch`.
    pub garbage: u64,
    /// Queries refused for a frame size the model does not read.
    pub refused: u64,
    /// Time spent in the model, in microseconds.
    pub detect_us: u64,
}

/// One metrics line of a replica, JSON on `orla/<run>/metrics/extractor/<id>` every 2 s (what
/// `orla watch` shows).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExtractorMetrics {
    /// The replica's id.
    pub id: u32,
    /// Queries answered per second since the previous line.
    pub queries_per_s: f64,
    /// Frames run through the model per second since the previous line.
    pub frames_per_s: f64,
    /// Mean frames per model call since the previous line (how much batching the waiting
    /// queries gave).
    pub mean_batch_frames: f64,
    /// Mean model call, in milliseconds, since the previous line.
    pub mean_detect_ms: f64,
    /// Queries answered, undecodable and refused so far.
    pub answered: u64,
    /// Queries whose payload was not a valid `FrameBatch`, so far.
    pub garbage: u64,
    /// Queries refused for their frame size, so far.
    pub refused: u64,
}

/// How often a replica publishes its metrics line.
const METRICS_EVERY: Duration = Duration::from_secs(2);

impl ExtractorMetrics {
    /// The line for the interval from `before` (at `since`) to `now`.
    fn between(id: u32, before: &ServiceSummary, now: &ServiceSummary, seconds: f64) -> Self {
        let batches = now.batches - before.batches;
        let per_batch = |x: f64| if batches == 0 { 0.0 } else { x / batches as f64 };
        Self {
            id,
            queries_per_s: (now.answered - before.answered) as f64 / seconds,
            frames_per_s: (now.frames - before.frames) as f64 / seconds,
            mean_batch_frames: per_batch((now.frames - before.frames) as f64),
            mean_detect_ms: per_batch((now.detect_us - before.detect_us) as f64 / 1e3),
            answered: now.answered,
            garbage: now.garbage,
            refused: now.refused,
        }
    }
}

/// Serve `settings.model_dir` until `shutdown` is triggered.
pub fn run(
    settings: &ServiceSettings,
    session: &Session,
    shutdown: &Shutdown,
) -> Result<ServiceSummary, ExtractorError> {
    let model = Model::load(&settings.model_dir)?;
    let size = model.frame_size();
    let key = settings.run_id.extractor();
    let (tx, rx) = sync_channel::<Query>(QUEUE);
    let _queryable = session
        .declare_queryable(key.clone())
        .complete(true)
        .callback(move |q| {
            let _ = tx.try_send(q);
        })
        .wait()
        .map_err(|e| ExtractorError::invalid("service", format!("cannot declare the queryable {key}: {e}")))?;
    let _token = declare_token(session, &settings.run_id.alive(Role::Extractor, settings.id))
        .map_err(|e| ExtractorError::invalid("service", e.to_string()))?;
    tracing::info!(key = %settings.run_id.extractor(), model = %settings.model_dir.display(), kind = model.kind(), "extractor service up");
    let mut summary = ServiceSummary::default();
    let metrics_key = settings.run_id.metrics(Role::Extractor, settings.id);
    let mut last_line = (Instant::now(), summary.clone());
    while !shutdown.is_triggered() {
        serve_waiting(&model, size, &rx, &mut summary)?;
        let seconds = last_line.0.elapsed().as_secs_f64();
        if seconds >= METRICS_EVERY.as_secs_f64() {
            let line = ExtractorMetrics::between(settings.id, &last_line.1, &summary, seconds);
            let json = serde_json::to_value(&line).unwrap_or_default();
            if let Err(e) = orla_transport::wire::put_json(session, &metrics_key, &json) {
                tracing::debug!(error = %e, "extractor metrics not published");
            }
            last_line = (Instant::now(), summary.clone());
        }
    }
    tracing::info!(?summary, "extractor service down");
    Ok(summary)
}

/// Wait up to 50 ms for a query, then answer it and every other one already waiting.
fn serve_waiting(
    model: &Model,
    size: FrameSize,
    rx: &Receiver<Query>,
    summary: &mut ServiceSummary,
) -> Result<(), ExtractorError> {
    let first = match rx.recv_timeout(Duration::from_millis(50)) {
        Ok(q) => q,
        Err(RecvTimeoutError::Timeout) => return Ok(()),
        Err(RecvTimeoutError::Disconnected) => return Err(ExtractorError::invalid("service", "the queryable closed")),
    };
    let mut queries = vec![first];
    while let Ok(q) = rx.try_recv() {
        queries.push(q);
    }
    let mut accepted: Vec<(Query, FrameBatch)> = Vec::new();
    for q in queries {
        let Some(payload) = q.payload() else {
            summary.garbage += 1;
            continue;
        };
        match decode::<FrameBatch>(&payload.to_bytes()) {
            Ok(batch) if batch.width as u32 == size.width && batch.height as u32 == size.height => {
                accepted.push((q, batch))
            }
            Ok(batch) => {
                summary.refused += 1;
                let why = format!(
                    "frames are {}x{}, the extractor reads {}x{}",
                    batch.width, batch.height, size.width, size.height
                );
                let _ = q.reply_err(why.into_bytes()).wait();
            }
            Err(e) => {
                summary.garbage += 1;
                tracing::debug!(error = %e, "undecodable extractor query");
            }
        }
    }
    if accepted.is_empty() {
        return Ok(());
    }
    let mut set = FrameSet::new(size);
    for (_, b) in &accepted {
        set.pixels.extend_from_slice(&b.pixels);
        set.gold.extend((0..b.count).map(|_| Vec::new()));
    }
    let t0 = Instant::now();
    let found = model.detect(&set)?;
    summary.detect_us += t0.elapsed().as_micros() as u64;
    summary.batches += 1;
    summary.frames += set.len() as u64;
    let mut offset = 0;
    for (q, b) in accepted {
        let frames = found[offset..offset + b.count as usize]
            .iter()
            .map(|d| d.iter().map(to_proto).collect())
            .collect();
        offset += b.count as usize;
        let reply = DetectionBatch {
            request_id: b.request_id,
            frames,
        };
        match encode(&reply) {
            Ok(bytes) => {
                if let Err(e) = q.reply(q.key_expr().clone(), bytes).wait() {
                    tracing::warn!(error = %e, "extractor reply failed");
                } else {
                    summary.answered += 1;
                }
            }
            Err(e) => tracing::error!(error = %e, "extractor reply does not encode"),
        }
    }
    Ok(())
}

fn to_proto(d: &Detection) -> orla_proto::Detection {
    orla_proto::Detection {
        center: d.center,
        bbox: [d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1],
        type_id: d.type_id.unwrap_or(0),
        score: d.score.clamp(0.0, 1.0),
    }
}

/// How often a client waiting for a replica repeats that it waits.
const WAIT_NOTICE: Duration = Duration::from_secs(30);

/// A client of a run's extractor service.
#[derive(Debug, Clone)]
pub struct RemoteExtractor {
    session: Session,
    key: String,
    timeout: Duration,
    counters: Arc<Counters>,
    next_id: u64,
    /// With [`RemoteExtractor::until`]: ask again on no answer until this is triggered.
    stop: Option<Shutdown>,
}

impl RemoteExtractor {
    /// A client of `run`'s service; each request waits at most `timeout`.
    pub fn new(session: Session, run: &RunId, timeout: Duration) -> Self {
        Self {
            session,
            key: run.extractor(),
            timeout,
            counters: Counters::new(),
            next_id: 0,
            stop: None,
        }
    }

    /// Make [`RemoteExtractor::detect_waiting`] (and the finder) ask again whenever no replica
    /// answers, until `stop` is triggered.
    pub fn until(mut self, stop: Shutdown) -> Self {
        self.stop = Some(stop);
        self
    }

    /// [`RemoteExtractor::detect`], asked again while no replica answers (saying so after 2 s and
    /// every 30 s) until the answer or the client's `stop` (then the last `NoAnswer`). Without a
    /// `stop`, one attempt.
    pub fn detect_waiting(&mut self, set: &FrameSet) -> Result<Vec<Vec<Detection>>, ExtractorError> {
        let t0 = Instant::now();
        let mut noticed: Option<Instant> = None;
        loop {
            match self.detect(set) {
                Err(e @ ExtractorError::NoAnswer { .. }) => {
                    if self.stop.as_ref().is_none_or(Shutdown::is_triggered) {
                        return Err(e);
                    }
                    if t0.elapsed() >= Duration::from_secs(2) && noticed.is_none_or(|n| n.elapsed() >= WAIT_NOTICE) {
                        tracing::warn!(key = %self.key, waited_s = t0.elapsed().as_secs(),
                            "no extractor replica answers: waiting (no frame is stepped meanwhile)");
                        noticed = Some(Instant::now());
                    }
                }
                answer => {
                    if noticed.is_some() && answer.is_ok() {
                        tracing::info!(key = %self.key, waited_s = t0.elapsed().as_secs_f64(), "an extractor replica answers again");
                    }
                    return answer;
                }
            }
        }
    }

    /// The detections of every frame of `set`, from whichever replica answers first.
    pub fn detect(&mut self, set: &FrameSet) -> Result<Vec<Vec<Detection>>, ExtractorError> {
        self.next_id += 1;
        let request = FrameBatch {
            request_id: self.next_id,
            width: set.size.width as u16,
            height: set.size.height as u16,
            count: set.len() as u32,
            pixels: set.pixels.clone(),
        };
        let bytes = encode(&request).map_err(|e| ExtractorError::invalid("frames", e.to_string()))?;
        let started = Instant::now();
        let replies = self
            .session
            .get(self.key.clone())
            .payload(bytes)
            .timeout(self.timeout)
            .wait()
            .map_err(|e| ExtractorError::invalid("service", format!("query {}: {e}", self.key)))?;
        while let Ok(reply) = replies.recv() {
            match reply.result() {
                Ok(sample) => match decode::<DetectionBatch>(&sample.payload().to_bytes()) {
                    Ok(batch) if batch.request_id == request.request_id && batch.frames.len() == set.len() => {
                        return Ok(batch
                            .frames
                            .iter()
                            .map(|f| f.iter().map(from_proto).collect())
                            .collect());
                    }
                    Ok(_) => self.counters.record_garbage(&self.key, &"reply for another request"),
                    Err(e) => self.counters.record_garbage(&self.key, &e),
                },
                Err(e) => {
                    return Err(ExtractorError::Refused {
                        key: self.key.clone(),
                        why: String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
                    });
                }
            }
        }
        Err(ExtractorError::NoAnswer {
            key: self.key.clone(),
            waited: started.elapsed(),
        })
    }

    /// Replies that did not decode.
    pub fn garbage(&self) -> u64 {
        self.counters.garbage()
    }
}

fn from_proto(d: &orla_proto::Detection) -> Detection {
    Detection {
        center: d.center,
        bbox: orla_envs::BBox {
            x0: d.bbox[0],
            y0: d.bbox[1],
            x1: d.bbox[2],
            y1: d.bbox[3],
        },
        type_id: Some(d.type_id),
        score: d.score,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_metrics_line_gives_the_interval_s_rates_and_means() {
        let before = ServiceSummary {
            answered: 10,
            frames: 20,
            batches: 5,
            detect_us: 5_000,
            ..ServiceSummary::default()
        };
        let now = ServiceSummary {
            answered: 30,
            frames: 80,
            batches: 15,
            detect_us: 25_000,
            garbage: 1,
            refused: 2,
        };
        let m = ExtractorMetrics::between(3, &before, &now, 2.0);
        assert_eq!((m.queries_per_s, m.frames_per_s), (10.0, 30.0));
        assert_eq!((m.mean_batch_frames, m.mean_detect_ms), (6.0, 2.0));
        assert_eq!((m.answered, m.garbage, m.refused), (30, 1, 2));
        let idle = ExtractorMetrics::between(3, &now, &now, 2.0);
        assert_eq!(
            (idle.mean_batch_frames, idle.mean_detect_ms),
            (0.0, 0.0),
            "no batch: no mean"
        );
    }
    use crate::dataset::collect_frames;
    use crate::detector::{Detector, DetectorConfig};
    use orla_transport::{Mode, ZenohArgs};

    #[test]
    fn frames_round_trip_through_the_service_and_bad_queries_are_refused() {
        // A detector (untrained: its answers are arbitrary but deterministic) in a temp dir.
        let dir = std::env::temp_dir().join(format!("orla-service-{}", std::process::id()));
        let det = Detector::new(
            DetectorConfig {
                score_threshold: 0.0,
                ..DetectorConfig::default()
            },
            7,
        )
        .unwrap();
        det.save(&dir).unwrap();
        let set = collect_frames(&orla_envs::EnvSpec::parse("column-balls:balls=3").unwrap(), 1, 5, 2).unwrap();
        let local = Model::load(&dir).unwrap().detect(&set).unwrap();

        let port = orla_transport::router::free_local_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let router = orla_transport::open(
            &ZenohArgs {
                mode: Some(Mode::Router),
                listen: vec![endpoint.clone()],
                ..ZenohArgs::default()
            },
            Mode::Router,
        )
        .unwrap();
        let client_args = ZenohArgs::client_of(&endpoint);
        let server_session = orla_transport::open(&client_args, Mode::Client).unwrap();
        let run_id = RunId::new("svc-test").unwrap();
        let settings = ServiceSettings {
            model_dir: dir.clone(),
            run_id: run_id.clone(),
            id: 0,
        };
        let shutdown = Shutdown::new();
        let server = {
            let (settings, session, shutdown) = (settings.clone(), server_session.clone(), shutdown.clone());
            std::thread::spawn(move || run(&settings, &session, &shutdown))
        };
        let client_session = orla_transport::open(&client_args, Mode::Client).unwrap();
        let mut remote = RemoteExtractor::new(client_session.clone(), &run_id, Duration::from_secs(5));
        // The queryable may take a moment to propagate.
        let t0 = Instant::now();
        let answer = loop {
            match remote.detect(&set) {
                Ok(a) => break a,
                Err(e) if t0.elapsed() < Duration::from_secs(10) => {
                    let _ = e;
                    std::thread::sleep(Duration::from_millis(100));
                }
                Err(e) => panic!("{e}"),
            }
        };
        assert_eq!(answer.len(), set.len());
        for (a, l) in answer.iter().zip(&local) {
            assert_eq!(a.len(), l.len());
            for (x, y) in a.iter().zip(l) {
                assert_eq!(x.center, y.center);
                assert_eq!(x.score, y.score);
            }
        }
        // Another frame size: an error reply that names both sizes.
        let mut small = FrameSet::new(FrameSize { width: 32, height: 32 });
        small.pixels = vec![0; 32 * 32 * 3];
        small.gold = vec![Vec::new()];
        let err = remote.detect(&small).unwrap_err().to_string();
        assert!(err.contains("32x32") && err.contains("48x48"), "{err}");
        // Garbage bytes: no answer, and the service keeps serving.
        let replies = client_session
            .get(run_id.extractor())
            .payload(vec![1u8, 2, 3])
            .timeout(Duration::from_millis(500))
            .wait()
            .unwrap();
        assert!(replies.recv().is_err(), "garbage gets no reply");
        assert_eq!(remote.detect(&set).unwrap().len(), set.len());

        shutdown.trigger();
        let summary = server.join().unwrap().unwrap();
        assert!(
            summary.answered >= 2 && summary.garbage == 1 && summary.refused == 1,
            "{summary:?}"
        );
        for s in [client_session, server_session, router] {
            let _ = s.close().wait();
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A replica of `run_id`'s service for `dir` on its own session and thread.
    struct Replica {
        session: Session,
        shutdown: Shutdown,
        thread: std::thread::JoinHandle<Result<ServiceSummary, ExtractorError>>,
    }

    fn replica(endpoint: &str, dir: &std::path::Path, run_id: &RunId, id: u32) -> Replica {
        let session = orla_transport::open(&ZenohArgs::client_of(endpoint), Mode::Client).unwrap();
        let settings = ServiceSettings {
            model_dir: dir.to_path_buf(),
            run_id: run_id.clone(),
            id,
        };
        let shutdown = Shutdown::new();
        let thread = {
            let (session, shutdown) = (session.clone(), shutdown.clone());
            std::thread::spawn(move || run(&settings, &session, &shutdown))
        };
        Replica {
            session,
            shutdown,
            thread,
        }
    }

    #[test]
    fn replicas_answer_each_query_once_a_lost_one_is_replaced_and_with_none_a_client_waits() {
        let dir = std::env::temp_dir().join(format!("orla-replicas-{}", std::process::id()));
        Detector::new(DetectorConfig::default(), 7).unwrap().save(&dir).unwrap();
        let set = collect_frames(&orla_envs::EnvSpec::parse("column-balls:balls=3").unwrap(), 1, 1, 2).unwrap();
        let endpoint = format!("tcp/127.0.0.1:{}", orla_transport::router::free_local_port().unwrap());
        let router_args = ZenohArgs {
            mode: Some(Mode::Router),
            listen: vec![endpoint.clone()],
            ..ZenohArgs::default()
        };
        let router = orla_transport::open(&router_args, Mode::Router).unwrap();
        let run_id = RunId::new("replicas").unwrap();
        let (a, b) = (
            replica(&endpoint, &dir, &run_id, 0),
            replica(&endpoint, &dir, &run_id, 1),
        );
        let client_session = orla_transport::open(&ZenohArgs::client_of(&endpoint), Mode::Client).unwrap();
        let stop = Shutdown::new();
        let mut client =
            RemoteExtractor::new(client_session.clone(), &run_id, Duration::from_secs(1)).until(stop.clone());
        // Both replicas' queryables reach the client's router.
        std::thread::sleep(Duration::from_millis(500));
        for _ in 0..20 {
            assert_eq!(client.detect_waiting(&set).unwrap().len(), 1);
        }

        a.shutdown.trigger();
        b.shutdown.trigger();
        let answered_a = a.thread.join().unwrap().unwrap().answered;
        let answered_b = b.thread.join().unwrap().unwrap().answered;
        assert_eq!(
            answered_a + answered_b,
            20,
            "each query answered once ({answered_a} + {answered_b})"
        );
        for session in [&a.session, &b.session] {
            let _ = session.close().wait();
        }

        // Of two new replicas one goes without a word (its session closes under it, and so does
        // its queryable): the other takes over.
        let (c, d) = (
            replica(&endpoint, &dir, &run_id, 2),
            replica(&endpoint, &dir, &run_id, 3),
        );
        std::thread::sleep(Duration::from_millis(500));
        let _ = c.session.close().wait();
        let t0 = Instant::now();
        for _ in 0..5 {
            assert_eq!(client.detect_waiting(&set).unwrap().len(), 1);
        }
        let failover = t0.elapsed();
        eprintln!("five queries right after a replica died: {failover:?}");
        assert!(
            failover < Duration::from_secs(3),
            "five queries after a replica died took {failover:?}"
        );
        assert!(
            c.thread.join().unwrap().is_err(),
            "a replica whose session died stops with an error"
        );
        d.shutdown.trigger();
        assert_eq!(d.thread.join().unwrap().unwrap().answered, 5);
        let _ = d.session.close().wait();

        // No replica: the client waits (no empty answer) until a replica comes back.
        let waiter = {
            let (mut client, set) = (client.clone(), set.clone());
            // Timed from before the spawn: the replica below starts 2.5 s after this at the
            // earliest, however late the thread starts, so the wait cannot measure less.
            let t0 = Instant::now();
            std::thread::spawn(move || (client.detect_waiting(&set).map(|d| d.len()), t0.elapsed()))
        };
        std::thread::sleep(Duration::from_millis(2500));
        assert!(!waiter.is_finished(), "with no replica the client waits");
        let e = replica(&endpoint, &dir, &run_id, 4);
        let (answer, waited) = waiter.join().unwrap();
        assert_eq!(answer.unwrap(), 1, "answered by the replica that came back");
        assert!(waited >= Duration::from_millis(2500), "{waited:?}");
        // Stopped while no replica is up: the last `NoAnswer`, promptly.
        e.shutdown.trigger();
        e.thread.join().unwrap().unwrap();
        let _ = e.session.close().wait();
        stop.trigger();
        let t0 = Instant::now();
        assert!(matches!(
            client.detect_waiting(&set),
            Err(ExtractorError::NoAnswer { .. })
        ));
        assert!(t0.elapsed() < Duration::from_secs(2));
        for s in [client_session, router] {
            let _ = s.close().wait();
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
