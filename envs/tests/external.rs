//! The external-environment bridge against a stand-in server (`tests/fake/envserver.py`, stdlib
//! Python only): a well-behaved episode, and every way a server can fail named in the error.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use orla_envs::external::{ExternalEnv, Launch};
use orla_envs::{Env, EnvError, EnvSpec, Frame, SpecError};

/// A launcher that runs the stand-in server whatever module orla asks for (one script per test,
/// so that no test rewrites a script another is running).
fn fake_launch(test: &str, step_timeout: Duration) -> Launch {
    let dir = std::env::temp_dir().join(format!("orla-fake-envserver-{}-{test}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let script = dir.join("python");
    let server = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fake/envserver.py");
    std::fs::write(
        &script,
        format!("#!/bin/sh\nexec python3 {} \"$@\"\n", server.display()),
    )
    .unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    Launch {
        python: script.display().to_string(),
        start_timeout: Duration::from_secs(20),
        step_timeout,
    }
}

fn start(id: &str, step_timeout: Duration) -> Result<ExternalEnv, SpecError> {
    let spec = EnvSpec::parse(&format!("gym:{id},width=16,height=16")).unwrap();
    ExternalEnv::start_with(&spec, &fake_launch(id, step_timeout))
}

fn reason(e: EnvError) -> String {
    match e {
        EnvError::External { reason, .. } => reason,
        other => panic!("not an external failure: {other}"),
    }
}

#[test]
fn a_well_behaved_server_plays_an_episode() {
    let mut env = start("ok", Duration::from_secs(20)).unwrap();
    assert_eq!(env.info().action_names, ["left", "right"]);
    assert_eq!(env.info().type_names, ["dot"]);
    assert!(
        matches!(env.step(0), Err(EnvError::NotRunning { .. })),
        "no episode before reset"
    );
    env.reset(5).unwrap();
    let mut objects = Vec::new();
    env.objects(&mut objects);
    assert_eq!(objects.len(), 1);
    assert_eq!(objects[0].center, [3.0, 3.0]);
    let mut frame = Frame::new(env.frame_size());
    env.render(&mut frame);
    assert!(frame.data().iter().all(|&b| b == 9), "the server's frame, copied");
    assert!(matches!(
        env.step(2),
        Err(EnvError::InvalidAction { num_actions: 2, .. })
    ));
    let steps: Vec<_> = (0..3).map(|_| env.step(1).unwrap()).collect();
    assert!(steps[..2].iter().all(|s| !s.done()) && steps[2].terminated);
    assert_eq!(steps.iter().map(|s| s.reward).sum::<f32>(), 3.0);
    assert_eq!(env.steps(), 3);
    objects.clear();
    env.objects(&mut objects);
    assert_eq!(objects[0].center, [6.0, 3.0], "the last step's objects");
    assert!(
        matches!(env.step(1), Err(EnvError::NotRunning { .. })),
        "the episode ended"
    );
    assert_eq!(env.oracle_action(), None);
}

#[test]
fn a_server_that_exits_gives_its_status_and_stderr() {
    let e = start("exit-at-start", Duration::from_secs(20))
        .err()
        .expect("must fail")
        .to_string();
    assert!(
        e.contains("exit status: 3") && e.contains("fake server: no such game"),
        "{e}"
    );
}

#[test]
fn a_missing_interpreter_is_named() {
    let spec = EnvSpec::parse("gym:ok,width=16,height=16").unwrap();
    let launch = Launch {
        python: "/nonexistent/python".into(),
        ..Launch::from_env()
    };
    let e = ExternalEnv::start_with(&spec, &launch)
        .err()
        .expect("must fail")
        .to_string();
    assert!(e.contains("/nonexistent/python") && e.contains("ORLA_PYTHON"), "{e}");
}

#[test]
fn out_of_protocol_replies_are_refused() {
    let e = start("bad-length", Duration::from_secs(20))
        .err()
        .expect("must fail")
        .to_string();
    assert!(e.contains("announced a message of 4294967280 bytes"), "{e}");
    let e = start("garbage-hello", Duration::from_secs(20))
        .err()
        .expect("must fail")
        .to_string();
    assert!(e.contains("malformed hello"), "{e}");

    let mut env = start("bad-box", Duration::from_secs(20)).unwrap();
    env.reset(0).unwrap();
    let e = reason(env.step(0).unwrap_err());
    assert!(e.contains("not inside the 16x16 frame"), "{e}");
}

#[test]
fn a_hung_server_times_out_and_stays_failed() {
    let mut env = start("hang-on-step", Duration::from_millis(500)).unwrap();
    env.reset(0).unwrap();
    let t = Instant::now();
    let e = reason(env.step(0).unwrap_err());
    assert!(t.elapsed() < Duration::from_secs(10), "the deadline holds");
    assert!(
        e.contains("no answer within 0.5 s") && e.contains("still running"),
        "{e}"
    );
    let again = reason(env.reset(1).unwrap_err());
    assert!(
        again.contains("failed earlier"),
        "a late reply must not answer the next request: {again}"
    );
}

#[test]
fn bad_values_are_refused_before_any_process_starts() {
    let launch = Launch {
        python: "/nonexistent/python".into(),
        ..Launch::from_env()
    };
    for (spec, key) in [
        ("ocatari:Pong,frameskip=0", "frameskip"),
        ("ocatari:Pong,sticky=2", "sticky"),
        ("ocatari:Pong,episodic_life=yes", "episodic_life"),
        ("hackatari:Pong,modifs=lazy_enemy+", "modifs"),
        ("hackatari:Pong,modifs=a;rm", "modifs"),
        ("ocatari:Pong,hide=Enemy+", "hide"),
        ("gym:ALE/Pong-v5,width=100", "width"),
    ] {
        let e = ExternalEnv::start_with(&EnvSpec::parse(spec).unwrap(), &launch)
            .err()
            .expect("must be refused");
        assert!(
            matches!(&e, SpecError::BadValue { key: k, .. } if k == key),
            "{spec}: {e}"
        );
    }
}
