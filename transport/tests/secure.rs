//! The secure profile against hostile clients, on a real TLS (and one QUIC) router: each test has a
//! positive control (the allowed sender's message arrives), so a refusal is the router's, not a
//! broken link.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use orla_transport::secure::{self, RoleKind, SecureLink, SecureProfile};
use orla_transport::{open, Mode, ZenohArgs};
use zenoh::Wait;

/// A keys directory and a secure router on a free port, for one test.
struct Secure {
    keys: PathBuf,
    endpoint: String,
    _router: zenoh::Session,
}

impl Secure {
    fn start(name: &str) -> Secure {
        Self::start_with(name, None)
    }

    /// A router over keys made with `own_actors` (`orla keys init --actors`).
    fn start_with(name: &str, own_actors: Option<u32>) -> Secure {
        Self::start_on(name, own_actors, SecureLink::Tls)
    }

    /// A router listening on `link`.
    fn start_on(name: &str, own_actors: Option<u32>, link: SecureLink) -> Secure {
        let keys = std::env::temp_dir().join(format!("orla-secure-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&keys);
        secure::init(&keys, &[], own_actors).unwrap();
        let port = orla_transport::router::free_local_port().unwrap();
        let endpoint = link.endpoint("localhost", port);
        let router = open(
            &ZenohArgs {
                mode: Some(Mode::Router),
                listen: vec![endpoint.clone()],
                secure: Some(SecureProfile::new(&keys, RoleKind::Router)),
                ..ZenohArgs::default()
            },
            Mode::Router,
        )
        .unwrap();
        Secure {
            keys,
            endpoint,
            _router: router,
        }
    }

    fn client_args(&self, kind: RoleKind, keys: &Path) -> ZenohArgs {
        ZenohArgs {
            mode: Some(Mode::Client),
            connect: vec![self.endpoint.clone()],
            secure: Some(SecureProfile::new(keys, kind)),
            ..ZenohArgs::default()
        }
    }

    fn client(&self, kind: RoleKind) -> zenoh::Session {
        open(&self.client_args(kind, &self.keys), Mode::Client).unwrap()
    }

    /// A training actor proving it is actor `id`.
    fn actor(&self, id: u32) -> zenoh::Session {
        open(
            &self.client_args(RoleKind::Actor, &self.keys).as_actor(id),
            Mode::Client,
        )
        .unwrap()
    }
}

impl Drop for Secure {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.keys);
    }
}

/// A subscriber on `key` whose payloads arrive on the returned channel.
fn listen(session: &zenoh::Session, key: &str) -> (zenoh::pubsub::Subscriber<()>, mpsc::Receiver<Vec<u8>>) {
    let (tx, rx) = mpsc::channel();
    let sub = session
        .declare_subscriber(key)
        .callback(move |s| {
            let _ = tx.send(s.payload().to_bytes().to_vec());
        })
        .wait()
        .unwrap();
    (sub, rx)
}

/// Put `payload` on `key` from `session` until `rx` sees `payload` or `wait` passes (declarations
/// take a moment to reach the router); whether it arrived.
fn delivered(
    session: &zenoh::Session,
    key: &str,
    payload: &[u8],
    rx: &mpsc::Receiver<Vec<u8>>,
    wait: Duration,
) -> bool {
    let deadline = std::time::Instant::now() + wait;
    while std::time::Instant::now() < deadline {
        session.put(key, payload.to_vec()).wait().unwrap();
        while let Ok(got) = rx.recv_timeout(Duration::from_millis(100)) {
            if got == payload {
                return true;
            }
        }
    }
    false
}

const ARRIVES: Duration = Duration::from_secs(5);
const REFUSED: Duration = Duration::from_secs(2);

/// The allowed sender's message arrives (within [`ARRIVES`]).
fn arrives(session: &zenoh::Session, key: &str, payload: &[u8], rx: &mpsc::Receiver<Vec<u8>>) -> bool {
    delivered(session, key, payload, rx, ARRIVES)
}

/// A forbidden sender's message does not arrive (in [`REFUSED`] of trying).
fn blocked(session: &zenoh::Session, key: &str, payload: &[u8], rx: &mpsc::Receiver<Vec<u8>>) -> bool {
    !delivered(session, key, payload, rx, REFUSED)
}

#[test]
fn only_the_learner_may_put_weights_and_credit() {
    let s = Secure::start("control");
    let actor = s.client(RoleKind::Actor);
    let (_w, weights) = listen(&actor, "orla/run/weights");
    let (_c, credit) = listen(&actor, "orla/run/credit");
    let learner = s.client(RoleKind::Learner);
    assert!(arrives(&learner, "orla/run/weights", b"learner weights", &weights));
    assert!(arrives(&learner, "orla/run/credit", b"learner credit", &credit));
    for kind in [RoleKind::Actor, RoleKind::Eval, RoleKind::Extractor, RoleKind::Watcher] {
        let hostile = s.client(kind);
        assert!(
            blocked(&hostile, "orla/run/weights", b"forged weights", &weights),
            "{kind:?} put weights"
        );
        assert!(
            blocked(&hostile, "orla/run/credit", b"forged credit", &credit),
            "{kind:?} put credit"
        );
    }
}

#[test]
fn only_the_eval_actor_may_put_eval_results_and_only_actors_experience() {
    let s = Secure::start("eval");
    let learner = s.client(RoleKind::Learner);
    let (_e, evals) = listen(&learner, "orla/run/eval/**");
    let (_x, experience) = listen(&learner, "orla/run/experience/**");
    let eval = s.client(RoleKind::Eval);
    let actor = s.client(RoleKind::Actor);
    assert!(arrives(&eval, "orla/run/eval/0", b"real eval", &evals));
    assert!(arrives(&actor, "orla/run/experience/0/0", b"real chunk", &experience));
    assert!(blocked(&actor, "orla/run/eval/0", b"forged eval", &evals));
    let watcher = s.client(RoleKind::Watcher);
    assert!(blocked(&watcher, "orla/run/eval/0", b"forged eval", &evals));
    assert!(blocked(&eval, "orla/run/experience/0/0", b"forged chunk", &experience));
}

#[test]
fn a_watcher_reads_metrics_and_nothing_else() {
    let s = Secure::start("watcher");
    let watcher = s.client(RoleKind::Watcher);
    let (_m, metrics) = listen(&watcher, "orla/run/metrics/**");
    let (_w, weights) = listen(&watcher, "orla/run/weights");
    let (_x, experience) = listen(&watcher, "orla/run/experience/**");
    let learner = s.client(RoleKind::Learner);
    assert!(arrives(&learner, "orla/run/metrics/learner/0", b"metrics", &metrics));
    assert!(blocked(&learner, "orla/run/weights", b"weights", &weights));
    let actor = s.client(RoleKind::Actor);
    assert!(blocked(&actor, "orla/run/experience/0/0", b"chunk", &experience));
}

/// A client session that must not open, with a short connect timeout (so the refusal is quick)
/// and `extra` more JSON5 settings; Zenoh's reason.
fn refused(args: &ZenohArgs, dir: &Path, extra: &str) -> String {
    let file = dir.join("refused.json5");
    std::fs::write(&file, format!("{{ connect: {{ timeout_ms: 1500 }}, {extra} }}")).unwrap();
    let args = ZenohArgs {
        config_file: Some(file),
        ..args.clone()
    };
    match open(&args, Mode::Client) {
        Ok(_) => panic!("a session opened with {args:?}"),
        Err(e) => e.to_string(),
    }
}

/// A client that trusts the run's CA but presents no certificate is refused by `s`'s router.
fn refused_without_a_certificate(s: &Secure, scratch: &Path) {
    let e = refused(
        &ZenohArgs {
            mode: Some(Mode::Client),
            connect: vec![s.endpoint.clone()],
            ..ZenohArgs::default()
        },
        scratch,
        &format!(
            "transport: {{ link: {{ tls: {{ root_ca_certificate: '{}' }} }} }}",
            s.keys.join("ca.pem").display()
        ),
    );
    assert!(e.contains("cannot open"), "{e}");
}

#[test]
fn no_certificate_a_wrong_password_or_plain_tcp_cannot_connect() {
    let s = Secure::start("refused");
    let scratch = std::env::temp_dir().join(format!("orla-secure-scratch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    std::fs::create_dir_all(&scratch).unwrap();

    // The control: the same short timeout with the right credentials opens.
    let file = scratch.join("short.json5");
    std::fs::write(&file, "{ connect: { timeout_ms: 1500 } }").unwrap();
    let good = ZenohArgs {
        config_file: Some(file),
        ..s.client_args(RoleKind::Actor, &s.keys)
    };
    open(&good, Mode::Client).unwrap();

    // A wrong password: the actor's files with another password.
    let wrong = scratch.join("wrong-password");
    std::fs::create_dir_all(&wrong).unwrap();
    for f in ["ca.pem", "actor.pem", "actor.key"] {
        std::fs::copy(s.keys.join(f), wrong.join(f)).unwrap();
    }
    std::fs::write(wrong.join("actor.password"), "not-the-password").unwrap();
    refused(&s.client_args(RoleKind::Actor, &wrong), &scratch, "");

    // No client certificate: TLS that trusts the CA but presents nothing.
    refused_without_a_certificate(&s, &scratch);

    // Plain TCP to the TLS port.
    let tcp = s.endpoint.replacen("tls/", "tcp/", 1);
    refused(
        &ZenohArgs {
            mode: Some(Mode::Client),
            connect: vec![tcp],
            ..ZenohArgs::default()
        },
        &scratch,
        "",
    );

    // And a secure session refuses to be pointed at a plain endpoint at all.
    let e = open(
        &ZenohArgs {
            connect: vec!["tcp/localhost:7447".into()],
            ..s.client_args(RoleKind::Actor, &s.keys)
        },
        Mode::Client,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("TLS only"), "{e}");
    std::fs::remove_dir_all(&scratch).unwrap();
}

#[test]
fn over_quic_the_rules_hold_and_a_client_without_a_certificate_is_refused() {
    let s = Secure::start_on("quic", None, SecureLink::Quic);
    assert!(s.endpoint.starts_with("quic/"), "{}", s.endpoint);
    let actor = s.client(RoleKind::Actor);
    let (_w, weights) = listen(&actor, "orla/run/weights");
    let learner = s.client(RoleKind::Learner);
    assert!(arrives(&learner, "orla/run/weights", b"learner weights", &weights));
    let hostile = s.client(RoleKind::Actor);
    assert!(blocked(&hostile, "orla/run/weights", b"forged weights", &weights));

    let scratch = std::env::temp_dir().join(format!("orla-secure-quic-scratch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    std::fs::create_dir_all(&scratch).unwrap();
    refused_without_a_certificate(&s, &scratch);
    std::fs::remove_dir_all(&scratch).unwrap();
}

/// The Python that runs `hostile_client.py`: `ORLA_PYTHON`, else the repository's `.venv` (what
/// `make venv` and .ci/run make); `None` when neither has the Zenoh binding.
fn python_with_zenoh() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("ORLA_PYTHON").map(PathBuf::from),
        Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python")),
    ];
    candidates.into_iter().flatten().find(|p| {
        std::process::Command::new(p)
            .args(["-c", "import zenoh"])
            .output()
            .is_ok_and(|o| o.status.success())
    })
}

/// Run the Python client as `kind`, putting `puts` (`KEY=PAYLOAD`); what it printed.
fn python_client(python: &Path, s: &Secure, kind: RoleKind, puts: &[&str]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/hostile_client.py");
    let out = std::process::Command::new(python)
        .arg(script)
        .args([s.endpoint.as_str(), &s.keys.display().to_string(), kind.name()])
        .args(puts)
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr)
}

#[test]
fn a_python_zenoh_client_with_actor_credentials_is_refused_weights_credit_and_evals() {
    let Some(python) = python_with_zenoh() else {
        eprintln!("SKIPPED: no Python with eclipse-zenoh (run `make venv` or set ORLA_PYTHON)");
        return;
    };
    let s = Secure::start("python");
    let actor = s.client(RoleKind::Actor);
    let (_w, weights) = listen(&actor, "orla/run/weights");
    let (_c, credit) = listen(&actor, "orla/run/credit");
    let learner = s.client(RoleKind::Learner);
    let (_e, evals) = listen(&learner, "orla/run/eval/**");
    // Wait until the subscriptions are in place: orla's own learner gets through.
    assert!(arrives(&learner, "orla/run/weights", b"warm-up", &weights));
    let drain = |rx: &mpsc::Receiver<Vec<u8>>| while rx.recv_timeout(Duration::from_millis(200)).is_ok() {};
    drain(&weights);

    let puts = [
        "orla/run/weights=forged-weights",
        "orla/run/credit=forged-credit",
        "orla/run/eval/0=forged-eval",
    ];
    let log = python_client(&python, &s, RoleKind::Actor, &puts);
    assert!(log.contains("opened") && log.contains("put orla/run/eval/0"), "{log}");
    let got: Vec<Vec<u8>> = [&weights, &credit, &evals]
        .iter()
        .flat_map(|rx| std::iter::from_fn(|| rx.recv_timeout(Duration::from_millis(300)).ok()))
        .collect();
    assert!(
        got.iter().all(|p| !p.starts_with(b"forged")),
        "forged messages arrived: {got:?}"
    );

    // The control: the same client with the learner's and the eval actor's credentials gets through.
    let log = python_client(&python, &s, RoleKind::Learner, &["orla/run/weights=python-learner"]);
    assert!(log.contains("opened"), "{log}");
    let w: Vec<Vec<u8>> = std::iter::from_fn(|| weights.recv_timeout(Duration::from_millis(300)).ok()).collect();
    assert!(w.iter().any(|p| p == b"python-learner"), "{log}");
    let log = python_client(&python, &s, RoleKind::Eval, &["orla/run/eval/0=python-eval"]);
    assert!(log.contains("opened"), "{log}");
    let e: Vec<Vec<u8>> = std::iter::from_fn(|| evals.recv_timeout(Duration::from_millis(300)).ok()).collect();
    assert!(e.iter().any(|p| p == b"python-eval"), "{log}");

    // And with a wrong password it never connects.
    let wrong = std::env::temp_dir().join(format!("orla-secure-python-wrong-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&wrong);
    std::fs::create_dir_all(&wrong).unwrap();
    for f in ["ca.pem", "actor.pem", "actor.key"] {
        std::fs::copy(s.keys.join(f), wrong.join(f)).unwrap();
    }
    std::fs::write(wrong.join("actor.password"), "guess").unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/hostile_client.py");
    let out = std::process::Command::new(&python)
        .arg(script)
        .args([
            s.endpoint.as_str(),
            &wrong.display().to_string(),
            "actor",
            "orla/run/weights=x",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(3), "{}", String::from_utf8_lossy(&out.stdout));
    std::fs::remove_dir_all(&wrong).unwrap();
}

#[test]
fn with_per_actor_keys_an_actor_puts_experience_metrics_and_its_token_only_under_its_own_id() {
    let s = Secure::start_with("own-actors", Some(2));
    let learner = s.client(RoleKind::Learner);
    let (_own, own) = listen(&learner, "orla/run/experience/0/0");
    let (_other, other) = listen(&learner, "orla/run/experience/1/1");
    let watcher = s.client(RoleKind::Watcher);
    let (_m0, metrics0) = listen(&watcher, "orla/run/metrics/actor/0");
    let (_m1, metrics1) = listen(&watcher, "orla/run/metrics/actor/1");
    let actor0 = s.actor(0);
    let actor1 = s.actor(1);
    // Positive controls: each actor's own keys.
    assert!(arrives(&actor0, "orla/run/experience/0/0", b"actor 0's chunk", &own));
    assert!(arrives(&actor1, "orla/run/experience/1/1", b"actor 1's chunk", &other));
    assert!(arrives(
        &actor0,
        "orla/run/metrics/actor/0",
        b"actor 0's metrics",
        &metrics0
    ));
    // Another actor's keys, whatever the instance.
    assert!(blocked(&actor0, "orla/run/experience/1/1", b"forged chunk", &other));
    assert!(blocked(&actor1, "orla/run/experience/0/0", b"forged chunk", &own));
    assert!(blocked(
        &actor0,
        "orla/run/metrics/actor/1",
        b"forged metrics",
        &metrics1
    ));
    // Liveliness: actor 0 may declare its own token, not actor 1's.
    let seen = |key: &'static str| {
        let (tx, rx) = mpsc::channel();
        let sub = learner
            .liveliness()
            .declare_subscriber(key)
            // With history the router also sends the tokens it already holds, so a token that
            // reaches the router before this subscriber's interest does is not missed.
            .history(true)
            .callback(move |s| {
                let _ = tx.send(s.key_expr().to_string());
            })
            .wait()
            .unwrap();
        (sub, rx)
    };
    let (_t0, token0) = seen("orla/run/alive/actor/0");
    let (_t1, token1) = seen("orla/run/alive/actor/1");
    let _mine = actor0
        .liveliness()
        .declare_token("orla/run/alive/actor/0")
        .wait()
        .unwrap();
    assert!(
        token0.recv_timeout(ARRIVES).is_ok(),
        "actor 0's own token did not arrive"
    );
    let _forged = actor0
        .liveliness()
        .declare_token("orla/run/alive/actor/1")
        .wait()
        .unwrap();
    assert!(
        token1.recv_timeout(REFUSED).is_err(),
        "actor 0 declared actor 1's token"
    );
    // An actor id the keys do not cover is refused before it connects, with the ids there are.
    let Err(e) = open(&s.client_args(RoleKind::Actor, &s.keys).as_actor(2), Mode::Client) else {
        panic!("actor 2 has no keys but connected");
    };
    let e = e.to_string();
    assert!(
        e.contains("no identity for actor 2") && e.contains("actors 0..=1"),
        "{e}"
    );
}
