//! `orla router`: a Zenoh router from the library (a session in router mode is a router), so a
//! deployment needs no other binary; `zenohd` works as well. Given a run id, it also says what it
//! routes: every 2 s a [`RouterMetrics`] line (its clients, and the routers it links to over which
//! endpoints) on `orla/<run>/metrics/router/<zid>`, read from its own Zenoh admin space.
//!
//! A router given `--connect` endpoints also watches that it has a session with another router:
//! Zenoh 1.10 retries a configured endpoint only when a session opened through it closes, and a
//! session the other side closes while it is still being opened is never retried (the router then
//! stays alone for good). After [`RELINK_AFTER`] without any router session, it reopens its own
//! session, which connects afresh; its clients reconnect to it by themselves.

use std::time::{Duration, Instant};

use orla_proto::RunId;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::{open, Mode, Result, Shutdown, ZenohArgs};

/// How often a router publishes its line (and looks at its links).
pub const METRICS_EVERY: Duration = Duration::from_secs(2);

/// How long a router with `--connect` endpoints stays without a session to any router before it
/// reopens its own (module doc). Longer than Zenoh's 10 s lease, so that a link that is only
/// slow to come back is given the time.
pub const RELINK_AFTER: Duration = Duration::from_secs(30);

/// How many times, a second apart, a reopening router tries to open its session again (its
/// listening port may take a moment to be free).
const REOPEN_TRIES: u32 = 10;

/// One router's sessions, as its admin space (`@/<zid>/router`) lists them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RouterMetrics {
    /// The router's Zenoh id.
    pub zid: String,
    /// Client sessions (orla's roles).
    pub clients: usize,
    /// Peer sessions.
    pub peers: usize,
    /// The routers it has a session with.
    pub routers: Vec<RouterLink>,
}

/// A session with another router and its links.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RouterLink {
    /// The other router's Zenoh id.
    pub zid: String,
    /// Each link as `src -> dst` (locators, e.g. `tls/10.0.0.2:51234 -> tls/10.0.0.1:7447`).
    pub links: Vec<String>,
}

impl RouterMetrics {
    /// Read from the admin space's `@/<zid>/router` document (`zid` and a `sessions` list of
    /// `peer`, `whatami`, `links: [{src, dst}]`); `None` if it is not one.
    pub fn from_admin(doc: &serde_json::Value) -> Option<Self> {
        let zid = doc["zid"].as_str()?.to_string();
        let sessions = doc["sessions"].as_array()?;
        let whatami = |s: &serde_json::Value| s["whatami"].as_str().unwrap_or("").to_string();
        let count = |kind: &str| sessions.iter().filter(|s| whatami(s) == kind).count();
        let routers = sessions
            .iter()
            .filter(|s| whatami(s) == "router")
            .map(|s| RouterLink {
                zid: s["peer"].as_str().unwrap_or("unknown").to_string(),
                links: s["links"]
                    .as_array()
                    .map(|links| {
                        links
                            .iter()
                            .map(|l| {
                                format!(
                                    "{} -> {}",
                                    l["src"].as_str().unwrap_or("?"),
                                    l["dst"].as_str().unwrap_or("?")
                                )
                            })
                            .collect()
                    })
                    .unwrap_or_default(),
            })
            .collect();
        Some(Self {
            zid,
            clients: count("client"),
            peers: count("peer"),
            routers,
        })
    }
}

/// Route on `args.listen` until `shutdown` is set, then close; with `run`, publish the router's
/// [`RouterMetrics`] for that run meanwhile. With `args.connect`, a router left without any
/// router session for [`RELINK_AFTER`] reopens its session (module doc).
pub fn run(args: &ZenohArgs, run: Option<&RunId>, shutdown: &Shutdown) -> Result<()> {
    route(args, run, RELINK_AFTER, shutdown)
}

/// [`run`], reopening after `relink_after` alone.
fn route(args: &ZenohArgs, run: Option<&RunId>, relink_after: Duration, shutdown: &Shutdown) -> Result<()> {
    let mut args = args.clone();
    args.mode = Some(Mode::Router);
    let relink_after = (!args.connect.is_empty()).then_some(relink_after);
    let mut session = open(&args, Mode::Router)?;
    loop {
        tracing::info!(listen = ?args.listen, connect = ?args.connect, zid = %session.zid(), run = ?run.map(|r| r.to_string()), "router up");
        let ended = serve(&session, run, relink_after, shutdown);
        let _ = session.close().wait();
        match ended {
            Served::Shutdown => break,
            Served::Unlinked(alone) => {
                tracing::warn!(connect = ?args.connect, alone_s = alone.as_secs(), "no session with any router: reopening the router's session");
                session = match reopen(&args, shutdown)? {
                    Some(s) => s,
                    None => break,
                };
            }
        }
    }
    tracing::info!("router closed");
    Ok(())
}

/// Open the router's session again, [`REOPEN_TRIES`] times a second apart; `None` if `shutdown`
/// is set meanwhile.
fn reopen(args: &ZenohArgs, shutdown: &Shutdown) -> Result<Option<zenoh::Session>> {
    let mut tries = 0;
    loop {
        if shutdown.wait_timeout(Duration::from_secs(1)) {
            return Ok(None);
        }
        match open(args, Mode::Router) {
            Ok(s) => return Ok(Some(s)),
            Err(e) if tries + 1 < REOPEN_TRIES => {
                tries += 1;
                tracing::warn!(error = %e, tries, "the router's session did not reopen: trying again");
            }
            Err(e) => return Err(e),
        }
    }
}

/// Why [`serve`] returned.
#[derive(Debug, PartialEq, Eq)]
enum Served {
    /// `shutdown` was set.
    Shutdown,
    /// No session with any router for this long (at least the `relink_after` given).
    Unlinked(Duration),
}

/// Until `shutdown`: every [`METRICS_EVERY`], read the router `session`'s own admin space and put
/// its [`RouterMetrics`] as JSON on `orla/<run>/metrics/router/<zid>`. A read that fails is logged
/// and tried again at the next tick; it never stops the router.
pub fn publish_metrics(session: &zenoh::Session, run: &RunId, shutdown: &Shutdown) {
    serve(session, Some(run), None, shutdown);
}

/// [`publish_metrics`] when `run` is given, and with `relink_after`, return once the admin space
/// has shown no router session for that long (a failed read says nothing either way).
fn serve(session: &zenoh::Session, run: Option<&RunId>, relink_after: Option<Duration>, shutdown: &Shutdown) -> Served {
    let zid = session.zid().to_string();
    let admin = format!("@/{zid}/router");
    let key = run.map(|run| run.router_metrics(&zid));
    let mut alone_since = None;
    loop {
        if run.is_some() || relink_after.is_some() {
            match read_admin(session, &admin) {
                Some(m) => {
                    alone_since = alone_since_after(alone_since, &m, Instant::now());
                    if let Some(key) = &key {
                        let line = serde_json::to_vec(&m).expect("plain data serialises");
                        if let Err(e) = session.put(key, line).wait() {
                            tracing::warn!(%key, error = %e, "router metrics not published");
                        }
                    }
                }
                None => tracing::debug!(%admin, "no admin-space answer"),
            }
        }
        if let (Some(after), Some(since)) = (relink_after, alone_since) {
            let alone = since.elapsed();
            if alone >= after {
                return Served::Unlinked(alone);
            }
        }
        if shutdown.wait_timeout(METRICS_EVERY) {
            return Served::Shutdown;
        }
    }
}

/// Since when the router has been without a router session, given what it was (`since`) and the
/// admin document `m` read `now`: cleared by a router session with a link, kept while alone. A
/// session listed without any link is one whose close never finished (`link_watch`'s
/// `linked_routers` says where that was seen): it counts as none.
fn alone_since_after(since: Option<Instant>, m: &RouterMetrics, now: Instant) -> Option<Instant> {
    if m.routers.iter().all(|r| r.links.is_empty()) {
        Some(since.unwrap_or(now))
    } else {
        None
    }
}

/// The router's own admin document, read within a second.
fn read_admin(session: &zenoh::Session, admin: &str) -> Option<RouterMetrics> {
    let replies = session.get(admin).timeout(Duration::from_secs(1)).wait().ok()?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            let doc: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).ok()?;
            return RouterMetrics::from_admin(&doc);
        }
    }
    None
}

/// A free TCP port on 127.0.0.1 (bound and released, so another process could in principle take
/// it first; good enough for a router started right after).
pub fn free_local_port() -> std::io::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_routers_admin_document_reads_as_its_clients_and_router_links() {
        let doc = serde_json::json!({
            "zid": "aa11",
            "sessions": [
                {"peer": "c1", "whatami": "client", "links": [{"src": "tcp/127.0.0.1:7447", "dst": "tcp/127.0.0.1:50000"}]},
                {"peer": "c2", "whatami": "client", "links": []},
                {"peer": "bb22", "whatami": "router", "links": [{"src": "tls/10.0.0.1:7447", "dst": "tls/10.0.0.2:40000"}]},
            ],
        });
        let m = RouterMetrics::from_admin(&doc).unwrap();
        assert_eq!((m.zid.as_str(), m.clients, m.peers), ("aa11", 2, 0));
        assert_eq!(
            m.routers,
            vec![RouterLink {
                zid: "bb22".into(),
                links: vec!["tls/10.0.0.1:7447 -> tls/10.0.0.2:40000".into()],
            }]
        );
        assert_eq!(RouterMetrics::from_admin(&serde_json::json!({"zid": 3})), None);
    }

    #[test]
    fn a_router_is_alone_from_its_first_lonely_reading_until_a_router_session() {
        let t0 = Instant::now();
        let later = t0 + Duration::from_secs(5);
        let alone = RouterMetrics {
            zid: "aa".into(),
            clients: 3,
            peers: 0,
            routers: vec![],
        };
        let linked = RouterMetrics {
            routers: vec![RouterLink {
                zid: "bb".into(),
                links: vec!["quic/10.0.0.2:40000 -> quic/10.0.0.1:7447".into()],
            }],
            ..alone.clone()
        };
        let listed_without_a_link = RouterMetrics {
            routers: vec![RouterLink {
                zid: "cc".into(),
                links: vec![],
            }],
            ..alone.clone()
        };
        assert_eq!(alone_since_after(None, &alone, t0), Some(t0));
        assert_eq!(
            alone_since_after(Some(t0), &listed_without_a_link, later),
            Some(t0),
            "a router session without a link does not count"
        );
        assert_eq!(
            alone_since_after(Some(t0), &alone, later),
            Some(t0),
            "clients do not count"
        );
        assert_eq!(alone_since_after(Some(t0), &linked, later), None);
        assert_eq!(alone_since_after(None, &linked, later), None);
    }

    /// A client of the router at `endpoint` and the router lines of `run` it receives (the
    /// session must be kept for them to come).
    fn router_lines(endpoint: &str, run: &str) -> (zenoh::Session, std::sync::mpsc::Receiver<RouterMetrics>) {
        let client = open(&ZenohArgs::client_of(endpoint), Mode::Client).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        client
            .declare_subscriber(format!("orla/{run}/metrics/router/*"))
            .callback(move |s| {
                let m = serde_json::from_slice(&s.payload().to_bytes()).expect("a router line");
                let _ = tx.send(m);
            })
            .background()
            .wait()
            .unwrap();
        (client, rx)
    }

    /// A router whose `--connect` router is not there reopens its session after `relink_after`
    /// (a new zid), its client finds it again on the same endpoint, and once the other router is
    /// up the two link and the reopening stops.
    #[test]
    fn a_router_left_alone_reopens_its_session_and_links_once_the_other_is_up() {
        let (port_a, port_b) = (free_local_port().unwrap(), free_local_port().unwrap());
        let (endpoint_a, endpoint_b) = (format!("tcp/127.0.0.1:{port_a}"), format!("tcp/127.0.0.1:{port_b}"));
        let run_id = RunId::new("relink").unwrap();
        let shutdown = Shutdown::new();
        let router_b = {
            let args = ZenohArgs {
                listen: vec![endpoint_b.clone()],
                connect: vec![endpoint_a.clone()],
                ..ZenohArgs::default()
            };
            let (shutdown, run_id) = (shutdown.clone(), run_id.clone());
            std::thread::spawn(move || route(&args, Some(&run_id), Duration::from_secs(3), &shutdown))
        };
        let (_client, lines) = router_lines(&endpoint_b, "relink");
        let next = || {
            lines
                .recv_timeout(Duration::from_secs(30))
                .expect("a router metrics line")
        };
        let first = next().zid;
        let reopened = loop {
            let m = next();
            if m.zid != first {
                break m;
            }
        };
        assert!(reopened.routers.is_empty(), "{reopened:?}");
        let router_a = {
            let args = ZenohArgs {
                listen: vec![endpoint_a],
                ..ZenohArgs::default()
            };
            let shutdown = shutdown.clone();
            std::thread::spawn(move || run(&args, None, &shutdown))
        };
        let t0 = Instant::now();
        let linked = loop {
            let m = next();
            if !m.routers.is_empty() {
                break m;
            }
            assert!(t0.elapsed() < Duration::from_secs(30), "never linked: {m:?}");
        };
        // Linked, it stays the same session for longer than `relink_after`.
        let t1 = Instant::now();
        while t1.elapsed() < Duration::from_secs(5) {
            assert_eq!(next().zid, linked.zid);
        }
        shutdown.trigger();
        router_b.join().unwrap().unwrap();
        router_a.join().unwrap().unwrap();
    }

    #[test]
    fn a_router_with_a_run_id_publishes_its_own_line() {
        let port = free_local_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let shutdown = Shutdown::new();
        let router = {
            let args = ZenohArgs {
                listen: vec![endpoint.clone()],
                ..ZenohArgs::default()
            };
            let shutdown = shutdown.clone();
            std::thread::spawn(move || run(&args, Some(&RunId::new("r1").unwrap()), &shutdown))
        };
        let (_client, lines) = router_lines(&endpoint, "r1");
        let m = lines
            .recv_timeout(Duration::from_secs(10))
            .expect("a router metrics line");
        assert!(m.clients >= 1, "{m:?}");
        shutdown.trigger();
        router.join().unwrap().unwrap();
    }
}
