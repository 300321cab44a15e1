//! A role's watch on its router: a client or peer session opened with `--connect` endpoints logs
//! a warning when it has had no session with any router for [`WARN_AFTER`], and says when one is
//! back. Zenoh reconnects by itself, but a session the router closes while it is still being
//! opened is never retried (see `router`'s module doc); a role left so waits for its learner or
//! actors with every process up, and this line is what tells the two apart in its log. With a
//! give-up time ([`GiveUp`]) the watch then stops the role, so that its supervisor restarts it
//! with a fresh session. A router counts only while the session has a link to it
//! ([`linked_routers`]).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::session::ZenohId;
use zenoh::Wait;

use crate::{open, Mode, Result, Shutdown, ZenohArgs};

/// How long a role may be without a router before it says so.
pub const WARN_AFTER: Duration = Duration::from_secs(30);

/// How often the watch looks.
const EVERY: Duration = Duration::from_secs(2);

/// When to give up on a session left without routers: after `after`, trigger `shutdown` (the
/// role's own flag: it stops as on Ctrl-C, the learner after a checkpoint).
#[derive(Debug, Clone)]
pub struct GiveUp {
    /// How long the session may be alone.
    pub after: Duration,
    /// The role's flag.
    pub shutdown: Shutdown,
}

/// What the watch has seen; shared with its thread.
#[derive(Debug, Default)]
struct Seen {
    /// Since when the session has been alone (`None` while it has a router).
    alone_since: Option<Instant>,
    /// Whether the watch gave up on the session (and triggered the role's shutdown).
    gave_up: bool,
}

/// A handle on the watch of one session.
#[derive(Debug, Clone, Default)]
pub struct LinkWatch(Arc<Mutex<Seen>>);

impl LinkWatch {
    fn seen(&self) -> std::sync::MutexGuard<'_, Seen> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// How long the session has been without any router, as of the watch's last look (`None`
    /// while it has one).
    pub fn alone_for(&self) -> Option<Duration> {
        self.seen().alone_since.map(|since| since.elapsed())
    }

    /// Whether the watch gave up on the session and stopped the role ([`GiveUp`]): the role
    /// should then exit with an error, so that a supervisor restarts it.
    pub fn gave_up(&self) -> bool {
        self.seen().gave_up
    }
}

/// [`crate::open`], and for a client or peer with `--connect` endpoints, a [`watch`] of the
/// session (for a router, or without endpoints, a watch that never looks). Keep the watch as long
/// as the session: once it is dropped, or the session closed, its thread ends.
pub fn open_watched(
    args: &ZenohArgs,
    default_mode: Mode,
    give_up: Option<GiveUp>,
) -> Result<(zenoh::Session, LinkWatch)> {
    let session = open(args, default_mode)?;
    let mode = args.mode.unwrap_or(default_mode);
    let watch = if mode == Mode::Router || args.connect.is_empty() {
        LinkWatch::default()
    } else {
        watch(&session, args.connect.clone(), WARN_AFTER, give_up)
    };
    Ok((session, watch))
}

/// Watch `session` (opened with `endpoints`) on a thread of its own until the session is closed
/// or the returned watch dropped, warning once it has been alone for `warn_after` and, with
/// `give_up`, stopping the role once it has been alone for `give_up.after`.
pub fn watch(
    session: &zenoh::Session,
    endpoints: Vec<String>,
    warn_after: Duration,
    give_up: Option<GiveUp>,
) -> LinkWatch {
    let watch = LinkWatch::default();
    let (session, state) = (session.clone(), watch.clone());
    let spawned = std::thread::Builder::new()
        .name("orla-link-watch".into())
        .spawn(move || {
            let mut warned = false;
            // The thread's own clone of the state is the last one once the watch is dropped.
            while !session.is_closed() && Arc::strong_count(&state.0) > 1 {
                let routers = linked_routers(&session);
                let alone = {
                    let mut seen = state.seen();
                    match (seen.alone_since, routers) {
                        (None, 0) => seen.alone_since = Some(Instant::now()),
                        (Some(t), n) if n > 0 => {
                            if warned {
                                tracing::info!(?endpoints, alone_s = t.elapsed().as_secs(), "a router session is back");
                            }
                            warned = false;
                            seen.alone_since = None;
                        }
                        _ => {}
                    }
                    seen.alone_since.map(|t| t.elapsed())
                };
                if let Some(alone) = alone.filter(|a| *a >= warn_after && !warned) {
                    tracing::warn!(
                        ?endpoints,
                        alone_s = alone.as_secs(),
                        "no session with any router: Zenoh has not reconnected (restart this role if it stays so; a supervisor does)"
                    );
                    warned = true;
                }
                if let Some(g) = give_up.as_ref().filter(|g| alone.is_some_and(|a| a >= g.after)) {
                    tracing::error!(
                        ?endpoints,
                        alone_s = g.after.as_secs(),
                        "no session with any router: stopping this role so that its supervisor restarts it"
                    );
                    state.seen().gave_up = true;
                    g.shutdown.trigger();
                    return;
                }
                std::thread::sleep(EVERY);
            }
        });
    if let Err(e) = spawned {
        tracing::warn!(error = %e, "no thread to watch the router session");
    }
    watch
}

/// How many routers the session has a live link to. Zenoh's own list of routers is not enough: a
/// transport whose close never finished (seen over QUIC, after the router it led to was killed
/// under a fast learner: deploy/README.md) stays listed, with its links gone, and refuses every
/// new link from the restarted router with `Transport ... is closed`. A router counts here only
/// while its transport still has a link, so that such a role is seen alone and can be restarted.
fn linked_routers(session: &zenoh::Session) -> usize {
    let info = session.info();
    let linked: Vec<ZenohId> = info.links().wait().map(|l| *l.zid()).collect();
    let listed: Vec<ZenohId> = info.routers_zid().wait().collect();
    let (with_link, without) = split_by_link(&listed, &linked);
    if without > 0 {
        tracing::debug!(
            listed = listed.len(),
            unlinked = without,
            "Zenoh lists a router session without a link"
        );
    }
    with_link
}

/// How many of the `listed` routers have a link among `linked` (the remote ends of the session's
/// links), and how many have none.
fn split_by_link(listed: &[ZenohId], linked: &[ZenohId]) -> (usize, usize) {
    let with_link = listed.iter().filter(|z| linked.contains(z)).count();
    (with_link, listed.len() - with_link)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{router, Shutdown};

    /// A router Zenoh lists without a link (a session whose close never finished) does not count.
    #[test]
    fn a_listed_router_counts_only_with_a_link() {
        let id = |s: &str| s.parse::<ZenohId>().unwrap();
        let (a, b) = (id("a1"), id("b2"));
        assert_eq!(split_by_link(&[a, b], &[a, a]), (1, 1), "two links to a, none to b");
        assert_eq!(split_by_link(&[b], &[]), (0, 1));
        assert_eq!(split_by_link(&[], &[a]), (0, 0), "a link to a peer that is no router");
    }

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
        let w = watch(&client, vec![endpoint.clone()], Duration::from_secs(1), None);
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

    /// With a give-up time, a client left alone that long triggers its role's shutdown and says
    /// it gave up; one with its router does not.
    #[test]
    fn a_client_alone_past_its_give_up_time_stops_its_role() {
        let endpoint = format!("tcp/127.0.0.1:{}", router::free_local_port().unwrap());
        let stop = Shutdown::new();
        let args = ZenohArgs {
            listen: vec![endpoint.clone()],
            ..ZenohArgs::default()
        };
        let s = stop.clone();
        let r = std::thread::spawn(move || router::run(&args, None, &s));
        let client = open(&ZenohArgs::client_of(&endpoint), Mode::Client).unwrap();
        let role = Shutdown::new();
        let give_up = GiveUp {
            after: Duration::from_secs(1),
            shutdown: role.clone(),
        };
        let w = watch(&client, vec![endpoint.clone()], Duration::from_secs(30), Some(give_up));
        std::thread::sleep(2 * EVERY + Duration::from_millis(500));
        assert!(!role.is_triggered() && !w.gave_up(), "gave up with a router");
        stop.trigger();
        r.join().unwrap().unwrap();
        assert!(role.wait_timeout(Duration::from_secs(30)), "the role was not stopped");
        assert!(w.gave_up());
        client.close().wait().unwrap();
    }
}
