//! A role's watch on its router: a client or peer session opened with `--connect` endpoints logs
//! a warning when it has had no session with any router for [`WARN_AFTER`], and says when one is
//! back. Zenoh reconnects by itself, but a session the router closes while it is still being
//! opened is never retried (see `router`'s module doc); a role left so waits for its learner or
//! actors with every process up, and this line is what tells the two apart in its log.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::Wait;

use crate::{open, Mode, Result, ZenohArgs};

/// How long a role may be without a router before it says so.
pub const WARN_AFTER: Duration = Duration::from_secs(30);

/// How often the watch looks.
const EVERY: Duration = Duration::from_secs(2);

/// What the watch has seen; shared with its thread.
#[derive(Debug, Clone, Default)]
pub struct LinkWatch(Arc<Mutex<Option<Instant>>>);

impl LinkWatch {
    /// How long the session has been without any router, as of the watch's last look (`None`
    /// while it has one).
    pub fn alone_for(&self) -> Option<Duration> {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .map(|since| since.elapsed())
    }
}

/// [`crate::open`], and for a client or peer with `--connect` endpoints, a [`watch`] of the
/// session (for a router, or without endpoints, a watch that never looks). Keep the watch as long
/// as the session: once it is dropped, or the session closed, its thread ends.
pub fn open_watched(args: &ZenohArgs, default_mode: Mode) -> Result<(zenoh::Session, LinkWatch)> {
    let session = open(args, default_mode)?;
    let mode = args.mode.unwrap_or(default_mode);
    let watch = if mode == Mode::Router || args.connect.is_empty() {
        LinkWatch::default()
    } else {
        watch(&session, args.connect.clone(), WARN_AFTER)
    };
    Ok((session, watch))
}

/// Watch `session` (opened with `endpoints`) on a thread of its own until the session is closed
/// or the returned watch dropped, warning once it has been alone for `warn_after`.
pub fn watch(session: &zenoh::Session, endpoints: Vec<String>, warn_after: Duration) -> LinkWatch {
    let watch = LinkWatch::default();
    let (session, state) = (session.clone(), watch.clone());
    let spawned = std::thread::Builder::new()
        .name("orla-link-watch".into())
        .spawn(move || {
            let mut warned = false;
            // The thread's own clone of the state is the last one once the watch is dropped.
            while !session.is_closed() && Arc::strong_count(&state.0) > 1 {
                let routers = session.info().routers_zid().wait().count();
                let alone = {
                    let mut since = state.0.lock().unwrap_or_else(|e| e.into_inner());
                    match (*since, routers) {
                        (None, 0) => *since = Some(Instant::now()),
                        (Some(t), n) if n > 0 => {
                            if warned {
                                tracing::info!(?endpoints, alone_s = t.elapsed().as_secs(), "a router session is back");
                            }
                            warned = false;
                            *since = None;
                        }
                        _ => {}
                    }
                    since.map(|t| t.elapsed())
                };
                if let Some(alone) = alone.filter(|a| *a >= warn_after && !warned) {
                    tracing::warn!(
                        ?endpoints,
                        alone_s = alone.as_secs(),
                        "no session with any router: Zenoh has not reconnected (restart this role if it stays so; a supervisor does)"
                    );
                    warned = true;
                }
                std::thread::sleep(EVERY);
            }
        });
    if let Err(e) = spawned {
        tracing::warn!(error = %e, "no thread to watch the router session");
    }
    watch
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{router, Shutdown};

    /// A client whose router goes away is seen alone, and no longer once the router is back on
    /// the same endpoint.
    #[test]
    fn a_client_is_seen_alone_while_its_router_is_gone_and_not_once_it_is_back() {
        let endpoint = format!("tcp/127.0.0.1:{}", router::free_local_port().unwrap());
        let start_router = || {
            let shutdown = Shutdown::new();
            let args = ZenohArgs {
                listen: vec![endpoint.clone()],
                ..ZenohArgs::default()
            };
            let s = shutdown.clone();
            (shutdown, std::thread::spawn(move || router::run(&args, None, &s)))
        };
        let wait_for = |what: &str, cond: &dyn Fn() -> bool| {
            let t0 = Instant::now();
            while !cond() {
                assert!(t0.elapsed() < Duration::from_secs(30), "{what}");
                std::thread::sleep(Duration::from_millis(100));
            }
        };
        let (stop, first) = start_router();
        let client = open(&ZenohArgs::client_of(&endpoint), Mode::Client).unwrap();
        let w = watch(&client, vec![endpoint.clone()], Duration::from_secs(1));
        std::thread::sleep(EVERY + Duration::from_millis(500));
        assert_eq!(w.alone_for(), None, "connected");
        stop.trigger();
        first.join().unwrap().unwrap();
        wait_for("alone once the router is gone", &|| w.alone_for().is_some());
        let (stop, second) = start_router();
        wait_for("not alone once the router is back", &|| w.alone_for().is_none());
        client.close().wait().unwrap();
        stop.trigger();
        second.join().unwrap().unwrap();
    }
}
