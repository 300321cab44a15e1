//! The distributed runtime with real processes on localhost, as `deploy/launch.sh` runs it: a
//! router, a learner and actor processes, each its own `orla` process with its own Zenoh session.
//!
//! Every test takes free ports and a unique run id, bounds every wait, and kills its children
//! when dropped (a failing assertion leaves no process behind). The tests take turns (one lock):
//! on two cores, several runs at once would only make each slower.

mod util;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::Wait;

use util::scratch;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A child process killed (SIGKILL) when dropped; its stderr is collected line by line.
struct Proc {
    name: String,
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
}

impl Proc {
    fn start(name: &str, args: &[String]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_orla"))
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .env("NO_COLOR", "1")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the orla binary starts");
        let log = Arc::new(Mutex::new(Vec::new()));
        for stream in [
            Box::new(child.stderr.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stdout.take().unwrap()),
        ] {
            let log = log.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    log.lock().unwrap().push(line);
                }
            });
        }
        Self {
            name: name.to_string(),
            child,
            log,
        }
    }

    fn log_text(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }

    /// Wait for the process to exit (bounded); its status.
    fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(
                t0.elapsed() < limit,
                "{} still running after {limit:?}; its log:\n{}",
                self.name,
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn is_running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    fn sigterm(&self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    orla_transport::router::free_local_port().unwrap()
}

/// Wait until `cond` holds, polling; panics with `what` and the logs after `limit`.
fn wait_until(limit: Duration, what: &str, procs: &[&Proc], mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        if t0.elapsed() > limit {
            let logs: Vec<String> = procs
                .iter()
                .map(|p| format!("--- {} ---\n{}", p.name, p.log_text()))
                .collect();
            panic!("timed out after {limit:?} waiting for {what}\n{}", logs.join("\n"));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn metrics(run_dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn evals(run_dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("eval.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// One run of the tiny G-GAT Column-Balls configuration: its flags and processes.
struct Run {
    id: String,
    endpoint: String,
    dir: PathBuf,
    sets: Vec<String>,
    /// More flags for every role (e.g. `--secure DIR`).
    flags: Vec<String>,
    /// The configuration every role reads.
    config: String,
}

impl Run {
    fn new(id: &str, endpoint: &str, dir: &Path, frames: u64) -> Self {
        let sets = vec![
            format!("train.frames={frames}"),
            "train.eval_every=3000".into(),
            "train.eval_episodes=2".into(),
            "train.baseline_episodes=2".into(),
            "train.log_every=300".into(),
            format!("train.checkpoint_every={frames}"),
            "dqn.learning_starts=200".into(),
            "dqn.target_sync=50".into(),
            "distributed.chunk=32".into(),
            "distributed.final_eval_timeout_s=120".into(),
        ];
        Self {
            id: format!("{id}-{}", std::process::id()),
            endpoint: endpoint.to_string(),
            dir: dir.to_path_buf(),
            sets,
            flags: Vec::new(),
            config: "configs/column-balls/ggat-dqn.toml".into(),
        }
    }

    fn common(&self) -> Vec<String> {
        let mut a = vec![
            "--config".into(),
            self.config.clone(),
            "--run-id".into(),
            self.id.clone(),
            "--connect".into(),
            self.endpoint.clone(),
        ];
        for s in &self.sets {
            a.push("--set".into());
            a.push(s.clone());
        }
        a.extend(self.flags.iter().cloned());
        a
    }

    /// Start the learner, one actor per training instance and the eval actor, and wait (bounded)
    /// for the learner to finish successfully; every process is gone when this returns.
    fn run_to_end(&self) {
        let mut learner = self.learner();
        let _actors: Vec<Proc> = (0..3).map(|i| self.actor(i)).collect();
        let _eval = self.eval_actor();
        assert!(
            learner.wait(Duration::from_secs(240)).success(),
            "{}",
            learner.log_text()
        );
    }

    fn learner(&self) -> Proc {
        let mut a = vec![
            "learner".to_string(),
            "--run-dir".into(),
            self.dir.display().to_string(),
        ];
        a.extend(self.common());
        Proc::start(&format!("learner {}", self.id), &a)
    }

    fn actor(&self, instance: usize) -> Proc {
        let mut a = vec!["actor".to_string(), "--instance".into(), instance.to_string()];
        a.extend(self.common());
        Proc::start(&format!("actor {instance} {}", self.id), &a)
    }

    fn eval_actor(&self) -> Proc {
        let mut a = vec!["actor".to_string(), "--eval".into()];
        a.extend(self.common());
        Proc::start(&format!("eval actor {}", self.id), &a)
    }
}

/// A router listening on `port`, once it accepts connections: a role started before it listens
/// would spend its 10 s connect retry on a loaded machine.
fn router(port: u16) -> Proc {
    let mut router = Proc::start(
        "router",
        &["router".into(), "--listen".into(), format!("tcp/127.0.0.1:{port}")],
    );
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(router.is_running(), "the router exited:\n{}", router.log_text());
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the router does not listen on {port} after 30 s:\n{}",
            router.log_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    router
}

/// A router, the learner, one actor per training instance and the eval actor of a fresh run
/// named `name` with a budget of `frames` (and `extra` settings). Bind every field: each process
/// is killed when its field is dropped.
struct Started {
    _router: Proc,
    endpoint: String,
    run: Run,
    learner: Proc,
    actors: Vec<Proc>,
    eval: Proc,
}

fn start_run(name: &str, frames: u64, extra: &[&str]) -> Started {
    let port = free_port();
    let router = router(port);
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut run = Run::new(name, &endpoint, &scratch(name).join("run"), frames);
    run.sets.extend(extra.iter().map(|s| s.to_string()));
    Started {
        _router: router,
        learner: run.learner(),
        actors: (0..3).map(|i| run.actor(i)).collect(),
        eval: run.eval_actor(),
        endpoint,
        run,
    }
}

/// The number before `what` in an actor's ` done: ` line (`..., 3 garbage dropped, ...`).
fn done_count(p: &Proc, what: &str) -> u64 {
    let log = p.log_text();
    let done = log
        .lines()
        .find(|l| l.contains(" done: "))
        .unwrap_or_else(|| panic!("{log}"));
    done.split(", ")
        .flat_map(|part| part.split(" and "))
        .find(|part| part.ends_with(what))
        .and_then(|part| part.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no `{what}` in {done}"))
}

fn last_u64(m: &[serde_json::Value], key: &str) -> u64 {
    m.last().and_then(|l| l[key].as_u64()).unwrap_or(0)
}

#[test]
fn learner_and_three_actor_processes_train_and_evaluate() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let _router = router(port);
    let out = scratch("three");
    let run = Run::new("three", &format!("tcp/127.0.0.1:{port}"), &out.join("run"), 6000);
    let mut learner = run.learner();
    let mut actors: Vec<Proc> = (0..3).map(|i| run.actor(i)).collect();
    let mut eval = run.eval_actor();
    let status = learner.wait(Duration::from_secs(240));
    assert!(status.success(), "learner failed:\n{}", learner.log_text());

    let m = metrics(&run.dir);
    assert!(m.len() >= 5, "metrics lines: {}", m.len());
    let versions: Vec<u64> = m.iter().map(|l| l["weights/version"].as_u64().unwrap()).collect();
    assert!(
        versions.windows(2).all(|w| w[0] <= w[1]),
        "versions never go back: {versions:?}"
    );
    assert!(versions.last() > versions.first(), "versions increase: {versions:?}");
    let last = m.last().unwrap();
    // Every actor's experience reaches its own instance's buffer. How the frames split between
    // the actors depends on how soon each process started (an actor started late on a loaded
    // machine contributed 574 of 6,000), so each share is bounded loosely and the sum tightly.
    let lens: Vec<u64> = ["balls=1", "balls=2", "balls=3"]
        .iter()
        .map(|b| last[format!("buffer/len/column-balls:{b}")].as_u64().unwrap())
        .collect();
    assert!(
        lens.iter().all(|&len| len >= 100),
        "every instance's buffer fills: {lens:?}"
    );
    let stored: u64 = lens.iter().sum();
    let counted = last_u64(&m, "frames");
    assert!(
        stored <= counted && stored + 3 * 64 >= counted,
        "the buffers hold the frames counted: {lens:?} vs {counted}"
    );
    assert_eq!(last["net/garbage"], 0);
    assert_eq!(last["net/rejected"], 0);
    // The replay ratio held: one update per 4 frames after learning starts, whatever the actors did.
    let (frames, updates) = (last_u64(&m, "frames"), last_u64(&m, "updates"));
    assert!(
        updates * 4 <= frames && updates * 4 + 1600 >= frames,
        "frames {frames}, updates {updates}"
    );

    let e = evals(&run.dir);
    let final_frames = e.iter().map(|r| r["frames"].as_u64().unwrap()).max().unwrap();
    assert!(final_frames >= 6000);
    let at_end: Vec<&str> = e
        .iter()
        .filter(|r| r["frames"].as_u64() == Some(final_frames))
        .map(|r| r["env"].as_str().unwrap())
        .collect();
    assert_eq!(
        at_end.len(),
        5,
        "the 3 train and 2 test instances at the end: {at_end:?}"
    );
    assert!(e.iter().all(|r| r["normalised"].is_number()));

    for a in &mut actors {
        assert!(a.wait(Duration::from_secs(60)).success(), "{}", a.log_text());
        assert!(a.log_text().contains("actor done"), "{}", a.log_text());
    }
    assert!(eval.wait(Duration::from_secs(60)).success(), "{}", eval.log_text());
    let ckpt = std::fs::read_to_string(run.dir.join("checkpoints/latest")).unwrap();
    assert!(run
        .dir
        .join("checkpoints")
        .join(ckpt.trim())
        .join("model.safetensors")
        .is_file());
}

#[test]
fn a_killed_actor_leaves_the_learner_training_and_a_restarted_one_starts_from_the_latest_weights() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let _router = router(port);
    let out = scratch("kill");
    let run = Run::new("kill", &format!("tcp/127.0.0.1:{port}"), &out.join("run"), 10_000_000);
    let learner = run.learner();
    let mut actors: Vec<Option<Proc>> = (0..3).map(|i| Some(run.actor(i))).collect();
    let procs = || -> Vec<&Proc> { vec![&learner] };
    wait_until(Duration::from_secs(120), "three actors training", &procs(), || {
        let m = metrics(&run.dir);
        last_u64(&m, "updates") > 100 && last_u64(&m, "members/actors") == 3
    });

    // kill -9: no clean close, the router sees the connection drop.
    actors[1].take().unwrap().child.kill().unwrap();
    let updates_at_kill = last_u64(&metrics(&run.dir), "updates");
    wait_until(
        Duration::from_secs(60),
        "the learner noticing the dead actor",
        &procs(),
        || learner.log_text().contains("actor left"),
    );
    wait_until(
        Duration::from_secs(60),
        "training going on with two actors",
        &procs(),
        || {
            let m = metrics(&run.dir);
            last_u64(&m, "members/actors") == 2 && last_u64(&m, "updates") > updates_at_kill + 100
        },
    );

    // A restarted actor (same id) acts with the newest weights at once.
    let version_now = last_u64(&metrics(&run.dir), "weights/version");
    let t0 = Instant::now();
    let restarted = run.actor(1);
    wait_until(Duration::from_secs(30), "the restarted actor up", &[&restarted], || {
        restarted.log_text().contains("actor up")
    });
    let startup = t0.elapsed();
    let log = restarted.log_text();
    let line = log.lines().find(|l| l.contains("actor up")).unwrap();
    let version: u64 = line
        .split("version=")
        .nth(1)
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no version in {line}"));
    assert!(
        version >= version_now,
        "started from version {version}, the learner had {version_now}"
    );
    assert!(startup < Duration::from_secs(15), "restart took {startup:?}");
    wait_until(
        Duration::from_secs(60),
        "three actors again",
        &[&learner, &restarted],
        || last_u64(&metrics(&run.dir), "members/actors") == 3,
    );

    // SIGTERM: the learner checkpoints and exits cleanly.
    learner.sigterm();
    let mut learner = learner;
    assert!(
        learner.wait(Duration::from_secs(60)).success(),
        "{}",
        learner.log_text()
    );
    assert!(run.dir.join("checkpoints/latest").is_file());
    actors.clear();
}

#[test]
fn two_runs_on_one_router_never_see_each_other() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let _router = router(port);
    let out = scratch("two");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let a = Run::new("run-a", &endpoint, &out.join("a"), 3000);
    let mut b = Run::new("run-b", &endpoint, &out.join("b"), 3000);
    // Run b trains on other instances, so a message crossing over would be refused and counted.
    b.sets
        .push("env.train=[\"column-balls:balls=2\",\"column-balls:balls=3\",\"column-balls:balls=1\"]".into());
    let mut learners = [a.learner(), b.learner()];
    let _actors: Vec<Proc> = (0..3).flat_map(|i| [a.actor(i), b.actor(i)]).collect();
    let _evals = [a.eval_actor(), b.eval_actor()];
    for l in &mut learners {
        assert!(l.wait(Duration::from_secs(240)).success(), "{}", l.log_text());
    }
    for run in [&a, &b] {
        let m = metrics(&run.dir);
        let last = m.last().unwrap();
        assert_eq!(last["net/rejected"], 0, "{}: {last}", run.id);
        assert_eq!(last["net/lost_chunks"], 0, "{}: {last}", run.id);
        assert!(
            m.iter().all(|l| l["members/actors"].as_u64().unwrap() <= 3),
            "{}",
            run.id
        );
        assert!(m.iter().all(|l| l["members/eval"].as_u64().unwrap() <= 1), "{}", run.id);
        assert_eq!(
            evals(&run.dir)
                .iter()
                .filter(|e| e["frames"].as_u64() >= Some(3000))
                .count(),
            5
        );
    }
    for l in &learners {
        assert!(!l.log_text().contains("restarted"), "{}", l.log_text());
    }
}

#[test]
fn garbage_on_every_key_is_counted_and_dropped() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Started {
        endpoint,
        run,
        mut learner,
        mut actors,
        mut eval,
        _router,
    } = start_run("garbage", 4000, &[]);

    // A hostile client on the same router.
    let args = orla_transport::ZenohArgs::client_of(&endpoint);
    let session = orla_transport::open(&args, orla_transport::Mode::Client).unwrap();
    let root = format!("orla/{}", run.id);
    let keys = [
        "experience/0/0",
        "experience/1/77",
        "experience/9/9",
        "weights",
        "weights/latest",
        "credit",
        "eval/0",
        "metrics/learner/0",
        "heartbeat/actor/0",
        "extractor/detect",
    ];
    let mut header_ok = b"ORLA".to_vec();
    header_ok.extend_from_slice(&orla_proto::SCHEMA_VERSION.to_le_bytes());
    let payloads: Vec<Vec<u8>> = vec![
        vec![],
        b"not an orla message".to_vec(),
        [header_ok.clone(), vec![4, 0, 0xff, 0xff, 0xff]].concat(), // an experience header, a broken body
        [header_ok.clone(), vec![5, 0, 0xfd], vec![0xff; 8]].concat(), // weights with a huge length
        [header_ok, vec![9, 0], vec![7; 64]].concat(),              // credit with a random body
        vec![0xAB; 70_000],
    ];
    // Garbage for at least 3 s; between rounds, ask the latest-weights queryable until it answers
    // with real weights after garbage has been sent. Asking during the stream (not after it)
    // matters: a 4,000-frame run can finish, and its queryable go, soon after the garbage stops.
    let t0 = Instant::now();
    let mut sent = 0;
    let mut reply = None;
    while reply.is_none() || t0.elapsed() < Duration::from_secs(3) {
        for k in &keys {
            for p in &payloads {
                session.put(format!("{root}/{k}"), p.clone()).wait().unwrap();
                sent += 1;
            }
        }
        if reply.is_none() {
            let replies = session
                .get(format!("{root}/weights/latest"))
                .timeout(Duration::from_secs(1))
                .wait()
                .unwrap();
            reply = replies.recv().ok();
        }
        assert!(
            reply.is_some() || learner.is_running(),
            "the learner exited without answering for its weights:\n{}",
            learner.log_text()
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the learner never answered for its weights:\n{}",
            learner.log_text()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let reply = reply.expect("answered");
    let bytes = reply.result().expect("a sample").payload().to_bytes();
    let w: orla_proto::Weights = orla_proto::decode(&bytes).expect("real weights");
    assert!(w.version >= 1);
    session.close().wait().unwrap();

    assert!(
        learner.wait(Duration::from_secs(240)).success(),
        "{}",
        learner.log_text()
    );
    let m = metrics(&run.dir);
    let garbage = last_u64(&m, "net/garbage");
    assert!(garbage > 0, "the learner counted the garbage ({sent} sent)");
    assert_eq!(
        evals(&run.dir)
            .iter()
            .filter(|e| e["frames"].as_u64() >= Some(4000))
            .count(),
        5
    );
    for a in actors.iter_mut().chain(std::iter::once(&mut eval)) {
        assert!(a.wait(Duration::from_secs(60)).success(), "{}", a.log_text());
        assert!(done_count(a, "garbage dropped") > 0, "{}", a.log_text());
    }
}

#[test]
fn a_resumed_run_continues_counters_weights_and_files_without_overwriting() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let _router = router(port);
    let out = scratch("resume");
    let run = Run::new("resume", &format!("tcp/127.0.0.1:{port}"), &out.join("run"), 2000);
    run.run_to_end();
    let config_before = std::fs::read(run.dir.join("config.toml")).unwrap();
    let metrics_before = std::fs::read_to_string(run.dir.join("metrics.jsonl")).unwrap();
    let eval_before = std::fs::read_to_string(run.dir.join("eval.jsonl")).unwrap();
    let first_ckpt = std::fs::read_to_string(run.dir.join("checkpoints/latest")).unwrap();
    let model_before = std::fs::read(
        run.dir
            .join("checkpoints")
            .join(first_ckpt.trim())
            .join("model.safetensors"),
    )
    .unwrap();
    let meta: serde_json::Value = serde_json::from_slice(
        &std::fs::read(
            run.dir
                .join("checkpoints")
                .join(first_ckpt.trim())
                .join("checkpoint.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let (frames_before, version_before) = (
        meta["frames"].as_u64().unwrap(),
        meta["weights_version"].as_u64().unwrap(),
    );

    // As if the learner had gone on past its checkpoint and crashed: a metrics and an eval line
    // past the checkpoint's frames (resuming sets them aside), and an unfinished checkpoint folder
    // (never read, removed by the next checkpoint).
    let past = |text: &str| -> String {
        let mut v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
        v["frames"] = (frames_before + 1).into();
        format!("{v}\n")
    };
    let (metrics_past, eval_past) = (past(&metrics_before), past(&eval_before));
    for (file, line) in [("metrics.jsonl", &metrics_past), ("eval.jsonl", &eval_past)] {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(run.dir.join(file))
            .unwrap();
        std::io::Write::write_all(&mut f, line.as_bytes()).unwrap();
    }
    let unfinished = run.dir.join(format!("checkpoints/.frames-{}.tmp", frames_before + 1));
    std::fs::create_dir(&unfinished).unwrap();
    std::fs::write(unfinished.join("checkpoint.json"), b"{").unwrap();

    // Resume with a larger budget; the actors read the run's own config.toml.
    let resumed = Run {
        sets: vec!["train.frames=4000".into()],
        ..Run::new("resume", &format!("tcp/127.0.0.1:{port}"), &run.dir, 4000)
    };
    let mut args = vec!["learner".to_string(), "--resume".into(), run.dir.display().to_string()];
    args.extend([
        "--run-id".into(),
        resumed.id.clone(),
        "--connect".into(),
        resumed.endpoint.clone(),
    ]);
    args.extend(["--set".into(), "train.frames=4000".into()]);
    let mut learner = Proc::start("resumed learner", &args);
    let actor_args = |extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = vec!["actor".into()];
        a.extend(extra.iter().map(|s| s.to_string()));
        a.extend([
            "--config".into(),
            run.dir.join("config.toml").display().to_string(),
            "--set".into(),
            "train.frames=4000".into(),
            "--run-id".into(),
            resumed.id.clone(),
            "--connect".into(),
            resumed.endpoint.clone(),
        ]);
        a
    };
    let _actors: Vec<Proc> = (0..3)
        .map(|i| Proc::start(&format!("actor {i}"), &actor_args(&["--instance", &i.to_string()])))
        .collect();
    let _eval = Proc::start("eval", &actor_args(&["--eval"]));
    assert!(
        learner.wait(Duration::from_secs(240)).success(),
        "{}",
        learner.log_text()
    );
    assert!(learner.log_text().contains("resumed"), "{}", learner.log_text());

    assert_eq!(
        std::fs::read(run.dir.join("config.toml")).unwrap(),
        config_before,
        "config.toml kept"
    );
    // The lines past the checkpoint were set aside, as they were; the history goes on from it.
    for (file, line) in [
        ("metrics.discarded.jsonl", &metrics_past),
        ("eval.discarded.jsonl", &eval_past),
    ] {
        assert_eq!(&std::fs::read_to_string(run.dir.join(file)).unwrap(), line, "{file}");
    }
    assert!(!unfinished.exists(), "the unfinished checkpoint is cleared");
    let metrics_after = std::fs::read_to_string(run.dir.join("metrics.jsonl")).unwrap();
    assert!(metrics_after.starts_with(&metrics_before) && metrics_after.len() > metrics_before.len());
    let eval_after = std::fs::read_to_string(run.dir.join("eval.jsonl")).unwrap();
    assert!(eval_after.starts_with(&eval_before) && eval_after.len() > eval_before.len());
    let new_lines: Vec<serde_json::Value> = metrics_after[metrics_before.len()..]
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(new_lines.iter().all(|l| l["frames"].as_u64().unwrap() > frames_before));
    assert!(new_lines
        .iter()
        .all(|l| l["weights/version"].as_u64().unwrap() > version_before));
    assert!(new_lines
        .iter()
        .all(|l| l["updates"].as_u64().unwrap() >= meta["updates"].as_u64().unwrap()));
    // The first checkpoint is still there, unchanged, beside the new one.
    let old = run
        .dir
        .join("checkpoints")
        .join(first_ckpt.trim())
        .join("model.safetensors");
    assert_eq!(std::fs::read(old).unwrap(), model_before);
    let latest = std::fs::read_to_string(run.dir.join("checkpoints/latest")).unwrap();
    assert_ne!(latest.trim(), first_ckpt.trim());
    let m: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.dir.join("checkpoints").join(latest.trim()).join("checkpoint.json")).unwrap(),
    )
    .unwrap();
    assert!(m["frames"].as_u64().unwrap() >= 4000);
}

#[test]
fn orla_train_runs_the_whole_cluster_in_one_process_for_graphs_pixels_and_random() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("one-process");
    for (config, name, frames) in [
        ("configs/column-balls/ggat-dqn.toml", "ggat", 3000u64),
        ("configs/column-balls/cnn-dqn.toml", "cnn", 600),
        ("configs/column-balls/random.toml", "random", 1000),
    ] {
        let sets = [
            format!("run.out_dir={}", out.display()),
            format!("run.name={name}"),
            format!("train.frames={frames}"),
            format!("train.eval_every={frames}"),
            "train.eval_episodes=1".into(),
            "train.baseline_episodes=2".into(),
            format!("train.log_every={}", frames / 3),
            "dqn.learning_starts=200".into(),
            "dqn.batch_size=8".into(),
            "distributed.chunk=16".into(),
        ];
        let mut args: Vec<String> = vec!["train".into(), "--quiet".into(), "--config".into(), config.into()];
        for s in &sets {
            args.extend(["--set".into(), s.clone()]);
        }
        let mut p = Proc::start(&format!("orla train {name}"), &args);
        assert!(p.wait(Duration::from_secs(300)).success(), "{name}:\n{}", p.log_text());
        let dir = out.join(name);
        let m = metrics(&dir);
        assert!(last_u64(&m, "frames") >= frames, "{name}: {:?}", m.last());
        if name != "random" {
            assert!(last_u64(&m, "updates") > 0, "{name} learned: {:?}", m.last());
        }
        let e = evals(&dir);
        assert_eq!(
            e.iter().filter(|r| r["frames"].as_u64() >= Some(frames)).count(),
            5,
            "{name}: the final evaluation of every instance"
        );
        assert!(p.log_text().contains("finished"), "{}", p.log_text());
    }
}

#[test]
fn the_secure_profile_runs_separate_processes_over_tls_and_orla_train_in_one() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("secure");
    let keys = out.join("keys");
    let keys_arg = keys.display().to_string();
    let made = util::orla(&["keys", "init", &keys_arg]);
    assert!(made.status.success(), "{}", util::stderr(&made));
    let again = util::orla(&["keys", "init", &keys_arg]);
    assert!(!again.status.success() && util::stderr(&again).contains("already holds keys"));

    // Router, learner, three actors and the eval actor, each a process proving its role over TLS.
    let port = free_port();
    // Long enough (about 10 s) for the watcher below to see it running.
    let mut run = Run::new("secure", &format!("tls/localhost:{port}"), &out.join("run"), 12000);
    run.flags = vec!["--secure".into(), keys_arg.clone()];
    // With the run's id the router publishes its own line (its sessions, from its admin space).
    let _router = Proc::start(
        "router",
        &[
            "router".into(),
            "--secure".into(),
            keys_arg.clone(),
            "--listen".into(),
            format!("tls/localhost:{port}"),
            "--run-id".into(),
            run.id.clone(),
        ],
    );
    let mut learner = run.learner();
    let _actors: Vec<Proc> = (0..3).map(|i| run.actor(i)).collect();
    let _eval = run.eval_actor();
    // A watcher (the kind that may read only metrics and membership) sees the run.
    let watch = util::orla(&[
        "watch",
        "--once",
        "--secure",
        &keys_arg,
        "--connect",
        &run.endpoint,
        "--run-id",
        &run.id,
    ]);
    let view = util::stdout(&watch);
    assert!(watch.status.success(), "{view}{}", util::stderr(&watch));
    // The metrics lines stay in the view even if this short run ends while the watcher listens.
    assert!(
        view.contains("learner/0: frames") && view.contains("actor 0 (instance 0): frames"),
        "{view}"
    );
    assert!(
        view.contains("router ") && view.contains(" clients, 0 peers, routers none"),
        "{view}"
    );
    assert!(
        learner.wait(Duration::from_secs(240)).success(),
        "{}",
        learner.log_text()
    );
    let m = metrics(&run.dir);
    assert!(
        last_u64(&m, "frames") >= 12000 && last_u64(&m, "updates") > 0,
        "{:?}",
        m.last()
    );
    assert_eq!(m.last().unwrap()["net/garbage"], 0);
    let final_evals = evals(&run.dir)
        .iter()
        .filter(|r| r["frames"].as_u64() >= Some(12000))
        .count();
    assert_eq!(final_evals, 5, "the final evaluation of every instance");

    // `orla train --secure`: every in-process role with its own credentials.
    let mut args: Vec<String> = [
        "train",
        "--quiet",
        "--secure",
        &keys_arg,
        "--config",
        "configs/column-balls/ggat-dqn.toml",
    ]
    .map(String::from)
    .to_vec();
    for s in [
        format!("run.out_dir={}", out.display()),
        "run.name=one-process".into(),
        "train.frames=3000".into(),
        "train.eval_every=3000".into(),
        "train.eval_episodes=1".into(),
        "train.baseline_episodes=2".into(),
        "dqn.learning_starts=200".into(),
    ] {
        args.extend(["--set".into(), s]);
    }
    let mut p = Proc::start("orla train --secure", &args);
    assert!(p.wait(Duration::from_secs(300)).success(), "{}", p.log_text());
    let e = evals(&out.join("one-process"));
    assert_eq!(e.iter().filter(|r| r["frames"].as_u64() >= Some(3000)).count(), 5);
}

/// Run a check script of `deploy/` (root-only checks exit 77 when they cannot run here, and say
/// why) with the test binary and the environment variables `vars`: `None` when it skipped, else its stdout and stderr once it passed.
fn run_check_script(script: &str, arg: &str, vars: &[(&str, &str)], what: &str) -> Option<String> {
    try_check_script(script, arg, vars).unwrap_or_else(|log| panic!("{what}:\n{log}"))
}

/// [`run_check_script`] for the network-namespace checks, which may fail inside Zenoh's links
/// (its TLS link is unsound upstream, eclipse-zenoh/zenoh#2557, and one CI run stalled after the
/// router kill with the learner up, which runs here did not reproduce: deploy/README.md): one
/// second attempt is allowed, printing the first one's output; two failures in a row panic with
/// both.
fn run_netns_check_twice(arg: &str, vars: &[(&str, &str)], what: &str) -> Option<String> {
    let attempt = || try_check_script("deploy/netns-check.sh", arg, vars);
    attempt()
        .or_else(|first| {
            eprintln!("netns-check: the first attempt failed; trying once more. Its output:\n{first}");
            attempt().map_err(|second| format!("the first attempt:\n{first}\nthe second:\n{second}"))
        })
        .unwrap_or_else(|logs| panic!("{what} did not survive twice:\n{logs}"))
}

/// [`run_check_script`], with the script's output as the error when it failed.
fn try_check_script(script: &str, arg: &str, vars: &[(&str, &str)]) -> Result<Option<String>, String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(script);
    let out = Command::new(&path)
        .arg(arg)
        .envs(vars.iter().copied())
        .env("ORLA", env!("CARGO_BIN_EXE_orla"))
        .output()
        .unwrap_or_else(|e| panic!("{script} does not run: {e}"));
    let log = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    match out.status.code() {
        Some(77) => {
            eprintln!("{log}");
            Ok(None)
        }
        Some(0) => Ok(Some(log)),
        _ => Err(log),
    }
}

#[test]
fn two_hosts_in_network_namespaces_survive_a_cut_link_and_a_killed_router_under_the_secure_profile() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // Two hosts, gold objects (HOSTS=2, the script's default), over TLS (the default link): over
    // QUIC this variant survives the router kill only through a learner restart, 100 s more
    // (deploy/README.md); the three-host test below runs over QUIC, where TLS fails.
    if let Some(log) = run_netns_check_twice("30000", &[("HOSTS", "2")], "the two-host run") {
        for phase in ["2 routers linked", "link down 20 s", "router killed"] {
            assert!(log.contains(phase), "no `{phase}` in\n{log}");
        }
        assert!(log.contains("finished") && log.contains("final evaluation"), "{log}");
    }
}

#[test]
fn three_hosts_over_quic_with_an_extractor_replica_on_the_third_survive_a_cut_link_and_kills() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // Method `orla`: the actors on B get their objects from the extractor replicas on C, routed
    // B -> A -> C; a tiny extractor is trained first. Over QUIC: over TLS this traffic aborts
    // processes inside Zenoh's TLS link (deploy/README.md).
    if let Some(log) = run_netns_check_twice("20000", &[("HOSTS", "3"), ("LINK", "quic")], "the three-host run") {
        for phase in [
            "3 routers linked",
            "(quic/",
            "link down 20 s",
            "router killed",
            "replica 0 on host C killed",
        ] {
            assert!(log.contains(phase), "no `{phase}` in\n{log}");
        }
        assert!(log.contains("finished") && log.contains("final evaluation"), "{log}");
    }
}

#[test]
fn a_slurm_job_trains_stops_on_scancel_with_a_checkpoint_and_resumes() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let failed = "the Slurm job did not train, stop on scancel and resume";
    if let Some(log) = run_check_script("deploy/slurm/check.sh", "3000", &[], failed) {
        assert!(log.contains("all held") && log.contains("first update"), "{log}");
    }
}

/// The `checkpoint.json` the run's `checkpoints/latest` names, if there is one.
fn latest_checkpoint(run_dir: &Path) -> Option<serde_json::Value> {
    let name = std::fs::read_to_string(run_dir.join("checkpoints/latest")).ok()?;
    let meta = std::fs::read(run_dir.join("checkpoints").join(name.trim()).join("checkpoint.json")).ok()?;
    serde_json::from_slice(&meta).ok()
}

/// `key` of every record, in file order.
fn column(records: &[serde_json::Value], key: &str) -> Vec<u64> {
    records.iter().map(|r| r[key].as_u64().unwrap()).collect()
}

#[test]
fn a_learner_killed_with_its_actors_up_is_resumed_and_followed_at_once() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Started {
        endpoint,
        run,
        mut learner,
        mut actors,
        mut eval,
        _router,
    } = start_run("crash", 9000, &["train.checkpoint_every=1000"]);
    // Every actor up first: on a loaded machine two actors can reach the checkpoint before the
    // third has its first weights, and an actor that never followed this learner cannot pause.
    let up: Vec<&Proc> = actors.iter().chain([&eval]).collect();
    wait_until(
        Duration::from_secs(180),
        "every actor up and a checkpoint at 2,000 frames",
        &[&learner, up[0], up[1], up[2], up[3]],
        || {
            up.iter().all(|p| p.log_text().contains("actor up"))
                && latest_checkpoint(&run.dir).is_some_and(|m| m["frames"].as_u64() >= Some(2000))
        },
    );

    // kill -9: no checkpoint, no goodbye; the actors stay up.
    learner.child.kill().unwrap();
    learner.wait(Duration::from_secs(10));
    let killed_at = Instant::now();
    let frames_at_kill = last_u64(&metrics(&run.dir), "frames");
    let procs: Vec<&Proc> = actors.iter().chain([&eval]).collect();
    wait_until(Duration::from_secs(30), "every actor pausing", &procs, || {
        procs
            .iter()
            .all(|p| p.log_text().contains("the learner went away: pausing"))
    });
    let checkpoint_frames = latest_checkpoint(&run.dir).unwrap()["frames"].as_u64().unwrap();

    let args = [
        "learner",
        "--resume",
        &run.dir.display().to_string(),
        "--run-id",
        &run.id,
        "--connect",
        &endpoint,
    ]
    .map(String::from);
    let mut resumed = Proc::start("resumed learner", &args);
    let restarted_at = Instant::now();
    // Past anything the killed learner wrote (its lines past the checkpoint are set aside).
    let past = checkpoint_frames.max(frames_at_kill) + 300;
    wait_until(
        Duration::from_secs(30),
        "frames past the checkpoint",
        &[&resumed],
        || last_u64(&metrics(&run.dir), "frames") > past,
    );
    eprintln!(
        "learner killed at {frames_at_kill} frames, checkpoint at {checkpoint_frames}: training again {:.1} s after the restart ({:.1} s after the kill)",
        restarted_at.elapsed().as_secs_f64(),
        killed_at.elapsed().as_secs_f64()
    );

    // While it is up, a second learner on the run id and a second actor 0 are refused.
    let mut second = Run::new("crash", &endpoint, &scratch("crash-second"), 9000);
    second.id.clone_from(&run.id);
    let mut second = second.learner();
    assert!(!second.wait(Duration::from_secs(60)).success());
    assert!(
        second.log_text().contains("already has a live learner"),
        "{}",
        second.log_text()
    );
    let mut duplicate = run.actor(0);
    assert!(!duplicate.wait(Duration::from_secs(60)).success());
    assert!(duplicate.log_text().contains("already up"), "{}", duplicate.log_text());

    assert!(
        resumed.wait(Duration::from_secs(240)).success(),
        "{}",
        resumed.log_text()
    );
    for a in actors.iter_mut().chain([&mut eval]) {
        assert!(a.wait(Duration::from_secs(60)).success(), "{}", a.log_text());
        assert!(a.log_text().contains("following a new learner"), "{}", a.log_text());
    }
    // One history: the lines past the checkpoint were set aside, frames never go back.
    let frames = column(&metrics(&run.dir), "frames");
    assert!(frames.windows(2).all(|w| w[0] <= w[1]), "{frames:?}");
    assert!(*frames.last().unwrap() >= 9000);
    let e = evals(&run.dir);
    let eval_frames = column(&e, "frames");
    assert!(eval_frames.windows(2).all(|w| w[0] <= w[1]), "{eval_frames:?}");
    assert_eq!(eval_frames.iter().filter(|f| **f >= 9000).count(), 5, "{eval_frames:?}");
}

#[test]
fn forged_and_corrupted_control_messages_leave_the_run_its_ratio_and_its_records() {
    use orla_proto::{encode, Credit, EvalResult, ExperienceChunk, Weights};
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Started {
        endpoint,
        run,
        mut learner,
        mut actors,
        mut eval,
        _router,
    } = start_run("forged", 6000, &[]);
    wait_until(Duration::from_secs(120), "training", &[&learner], || {
        last_u64(&metrics(&run.dir), "updates") > 50
    });

    let session = orla_transport::open(
        &orla_transport::ZenohArgs::client_of(&endpoint),
        orla_transport::Mode::Client,
    )
    .unwrap();
    let root = format!("orla/{}", run.id);
    let tokens =
        orla_transport::wire::live_tokens(&session, &format!("{root}/alive/learner/*"), Duration::from_secs(2))
            .unwrap();
    let live: u64 = tokens[0].rsplit('/').next().unwrap().parse().unwrap();
    // A real credit message, to corrupt.
    let real = {
        // Dropped at once: an undrained subscriber would fill and hold up Zenoh's receive thread.
        let sub = session.declare_subscriber(format!("{root}/credit")).wait().unwrap();
        let sample = sub.recv_timeout(Duration::from_secs(10)).unwrap().unwrap();
        sample.payload().to_bytes().to_vec()
    };
    let credit = |incarnation: u64, seq: u64, allowed: u64, done: bool| Credit {
        incarnation,
        seq,
        frames_allowed: allowed,
        frames_ingested: 0,
        actors: 1,
        per_actor: vec![],
        done,
    };
    let mut corrupted = real.clone();
    for i in [14, 17, 20] {
        let i = i.min(corrupted.len() - 1);
        corrupted[i] ^= 0x5a;
    }
    let forged: Vec<(&str, Vec<u8>)> = vec![
        // A stray learner's done and a huge allowance, and the live one's out of bounds.
        ("credit", encode(&credit(live - 1, 1, 10, true)).unwrap()),
        ("credit", encode(&credit(1, u64::MAX, u64::MAX / 2, false)).unwrap()),
        ("credit", encode(&credit(live, u64::MAX, 60_000_000, false)).unwrap()),
        ("credit", corrupted),
        (
            "weights",
            encode(&Weights {
                incarnation: u64::MAX,
                version: u64::MAX,
                model: "gat-dueling".into(),
                frames: 0,
                episodes: 0,
                epsilon: 1.0,
                last: true,
                safetensors: vec![0; 16],
            })
            .unwrap(),
        ),
        (
            "eval/99",
            encode(&EvalResult {
                env_spec: "column-balls:balls=1".into(),
                frames_seen: 424_242,
                weights_version: 424_242,
                returns: vec![9999.0],
            })
            .unwrap(),
        ),
        (
            "experience/0/7",
            encode(&ExperienceChunk {
                actor_id: 0,
                instance: 0,
                env_spec: "column-balls:balls=1".into(),
                weights_version: 1,
                seq: 1_000_000,
                frames: 1,
                transitions: vec![],
                episode_returns: vec![],
            })
            .unwrap(),
        ),
    ];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) && learner.is_running() {
        for (key, bytes) in &forged {
            session.put(format!("{root}/{key}"), bytes.clone()).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    session.close().wait().unwrap();

    assert!(
        learner.wait(Duration::from_secs(240)).success(),
        "{}",
        learner.log_text()
    );
    let m = metrics(&run.dir);
    let (frames, updates) = (last_u64(&m, "frames"), last_u64(&m, "updates"));
    assert!(
        (6000..6000 + 3 * 64).contains(&frames),
        "the budget held: {frames} frames"
    );
    assert!(
        updates * 4 <= frames && updates * 4 + 1600 >= frames,
        "the ratio held: {frames} frames, {updates} updates"
    );
    assert!(last_u64(&m, "net/rejected/key") >= 1, "{:?}", m.last());
    assert!(last_u64(&m, "net/rejected/eval") >= 1, "{:?}", m.last());
    let e = evals(&run.dir);
    assert!(e
        .iter()
        .all(|r| r["frames"].as_u64() != Some(424_242) && r["mean"].as_f64() != Some(9999.0)));
    assert_eq!(e.iter().filter(|r| r["frames"].as_u64() >= Some(6000)).count(), 5);
    for a in &mut actors {
        assert!(a.wait(Duration::from_secs(60)).success(), "{}", a.log_text());
        let count = |what: &str| done_count(a, what);
        assert!(count("garbage dropped") >= 1, "the corrupted credit: {}", a.log_text());
        assert!(count("credit") >= 3, "{}", a.log_text());
        assert!(count("weights refused") >= 1, "{}", a.log_text());
    }
    assert!(eval.wait(Duration::from_secs(60)).success(), "{}", eval.log_text());
}

#[test]
fn a_killed_router_is_replaced_and_every_role_reconnects_and_finishes() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Started {
        endpoint,
        run,
        mut learner,
        mut actors,
        mut eval,
        _router,
    } = start_run("router-kill", 12_000, &[]);
    let port: u16 = endpoint.rsplit(':').next().unwrap().parse().unwrap();
    wait_until(Duration::from_secs(120), "training", &[&learner], || {
        last_u64(&metrics(&run.dir), "updates") > 100
    });
    let mut dead = _router;
    dead.child.kill().unwrap();
    dead.wait(Duration::from_secs(10));
    let frames_at_kill = last_u64(&metrics(&run.dir), "frames");
    std::thread::sleep(Duration::from_secs(2));
    let _new_router = router(port);
    let t0 = Instant::now();
    let procs: Vec<&Proc> = [&learner].into_iter().chain(&actors).chain([&eval]).collect();
    wait_until(
        Duration::from_secs(60),
        "training again through the new router",
        &procs,
        || last_u64(&metrics(&run.dir), "frames") > frames_at_kill + 1000,
    );
    eprintln!(
        "router killed at {frames_at_kill} frames: training again {:.1} s after the new router started",
        t0.elapsed().as_secs_f64()
    );
    assert!(
        learner.wait(Duration::from_secs(240)).success(),
        "{}",
        learner.log_text()
    );
    for a in actors.iter_mut().chain([&mut eval]) {
        assert!(a.wait(Duration::from_secs(60)).success(), "{}", a.log_text());
    }
    let e = evals(&run.dir);
    assert_eq!(e.iter().filter(|r| r["frames"].as_u64() >= Some(12_000)).count(), 5);
}

#[test]
fn with_exit_alone_after_a_role_left_without_its_router_checkpoints_and_exits_with_an_error() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    let mut router = router(port);
    let mut run = Run::new(
        "alone",
        &format!("tcp/127.0.0.1:{port}"),
        &scratch("alone").join("run"),
        1_000_000,
    );
    run.flags.extend(["--exit-alone-after".to_string(), "10".to_string()]);
    let mut learner = run.learner();
    let mut actors: Vec<Proc> = (0..3).map(|i| run.actor(i)).collect();
    wait_until(Duration::from_secs(120), "training", &[&learner], || {
        last_u64(&metrics(&run.dir), "updates") > 100
    });
    // No router comes back: without the flag every role would wait for good.
    router.child.kill().unwrap();
    router.wait(Duration::from_secs(10));
    let frames_at_kill = last_u64(&metrics(&run.dir), "frames");
    let status = learner.wait(Duration::from_secs(90));
    assert!(!status.success(), "the learner exited 0:\n{}", learner.log_text());
    let log = learner.log_text();
    assert!(log.contains("--exit-alone-after"), "{log}");
    let checkpoint = latest_checkpoint(&run.dir).expect("a checkpoint before the exit");
    assert!(checkpoint["frames"].as_u64().unwrap() >= frames_at_kill, "{checkpoint}");
    for a in &mut actors {
        assert!(!a.wait(Duration::from_secs(60)).success(), "{}", a.log_text());
        assert!(
            a.log_text().contains("stopped so that a supervisor restarts"),
            "{}",
            a.log_text()
        );
    }
}

#[test]
fn a_killed_eval_actor_is_replaced_and_the_run_still_ends_with_its_final_evaluation() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Started {
        run,
        mut learner,
        mut actors,
        eval,
        _router,
        ..
    } = start_run("eval-kill", 9000, &[]);
    wait_until(Duration::from_secs(120), "a first evaluation", &[&learner], || {
        !evals(&run.dir).is_empty()
    });
    let mut dead = eval;
    dead.child.kill().unwrap();
    dead.wait(Duration::from_secs(10));
    wait_until(Duration::from_secs(30), "the learner noticing", &[&learner], || {
        learner.log_text().contains("eval actor left")
    });
    let mut replaced = run.eval_actor();
    assert!(
        learner.wait(Duration::from_secs(240)).success(),
        "{}",
        learner.log_text()
    );
    assert!(
        replaced.wait(Duration::from_secs(60)).success(),
        "{}",
        replaced.log_text()
    );
    for a in &mut actors {
        assert!(a.wait(Duration::from_secs(60)).success(), "{}", a.log_text());
    }
    let e = evals(&run.dir);
    assert_eq!(
        e.iter().filter(|r| r["frames"].as_u64() >= Some(9000)).count(),
        5,
        "{e:?}"
    );
}

/// `orla extractor serve` for `run`'s extractor model `model`, replica `id`.
fn extractor_replica(run: &Run, model: &Path, id: u32) -> Proc {
    let mut a = vec![
        "extractor".to_string(),
        "serve".into(),
        "--model".into(),
        model.display().to_string(),
        "--id".into(),
        id.to_string(),
    ];
    a.extend(run.common());
    Proc::start(&format!("extractor replica {id}"), &a)
}

#[test]
fn a_killed_extractor_replica_is_replaced_by_another_and_with_none_the_actors_wait() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = scratch("replica-kill");
    util::tiny_extractor(&root);
    let model = root.join("model");
    // Seconds of training leave the tiny detector's heatmap under its 0.3 threshold everywhere, so
    // it would find no object (and the learner refuses empty graphs): with a threshold of 0 every
    // local peak is one, and no frame's graph is empty.
    let detector = model.join("detector.json");
    let mut shape: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&detector).unwrap()).unwrap();
    shape["score_threshold"] = 0.0.into();
    std::fs::write(&detector, shape.to_string()).unwrap();
    let port = free_port();
    let _router = router(port);
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut run = Run::new("replica-kill", &endpoint, &root.join("run"), 9000);
    run.config = "configs/column-balls/orla-dqn.toml".into();
    run.sets.extend([
        format!("method.extractor={}", model.display()),
        "dqn.batch_size=8".into(),
    ]);
    let replicas = vec![extractor_replica(&run, &model, 0), extractor_replica(&run, &model, 1)];
    let mut learner = run.learner();
    let mut actors: Vec<Proc> = (0..3).map(|i| run.actor(i)).collect();
    let mut eval = run.eval_actor();
    let frames = || last_u64(&metrics(&run.dir), "frames");
    wait_until(Duration::from_secs(120), "training", &[&learner], || {
        last_u64(&metrics(&run.dir), "updates") > 50
    });

    // One replica dies: the other answers every query from then on.
    let mut replicas = replicas.into_iter();
    let mut dead = replicas.next().unwrap();
    let survivor = replicas.next().unwrap();
    dead.child.kill().unwrap();
    dead.wait(Duration::from_secs(10));
    let (at_kill, t0) = (frames(), Instant::now());
    let procs: Vec<&Proc> = [&learner, &survivor].into_iter().chain(&actors).collect();
    wait_until(Duration::from_secs(30), "a metrics line past the kill", &procs, || {
        frames() > at_kill
    });
    let first = t0.elapsed();
    wait_until(
        Duration::from_secs(30),
        "frames through the surviving replica",
        &procs,
        || frames() > at_kill + 600,
    );
    eprintln!(
        "replica 0 killed at {at_kill} frames: the next metrics line {:.2} s after, {} frames more {:.2} s after",
        first.as_secs_f64(),
        frames() - at_kill,
        t0.elapsed().as_secs_f64()
    );

    // No replica at all: the actors wait and say so, and the learner counts no frame meanwhile.
    let mut last = survivor;
    last.child.kill().unwrap();
    last.wait(Duration::from_secs(10));
    let procs: Vec<&Proc> = [&learner].into_iter().chain(&actors).collect();
    wait_until(Duration::from_secs(30), "the actors saying they wait", &procs, || {
        actors
            .iter()
            .all(|a| a.log_text().contains("no extractor replica answers"))
    });
    let paused = frames();
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(frames(), paused, "frames counted while no replica answers");
    assert!(learner.is_running() && actors.iter_mut().all(Proc::is_running));

    // A new replica: training goes on and the run ends with its final evaluations.
    let _back = extractor_replica(&run, &model, 2);
    let procs: Vec<&Proc> = [&learner].into_iter().chain(&actors).collect();
    wait_until(
        Duration::from_secs(60),
        "frames through the new replica",
        &procs,
        || frames() > paused + 600,
    );
    assert!(
        learner.wait(Duration::from_secs(240)).success(),
        "{}",
        learner.log_text()
    );
    for a in actors.iter_mut().chain([&mut eval]) {
        assert!(a.wait(Duration::from_secs(60)).success(), "{}", a.log_text());
    }
    assert!(actors[0].log_text().contains("an extractor replica answers again"));
    let e = evals(&run.dir);
    assert_eq!(
        e.iter().filter(|r| r["frames"].as_u64() >= Some(9000)).count(),
        5,
        "{e:?}"
    );
    let _ = std::fs::remove_dir_all(&root);
}
