//! `orla router`: a Zenoh router from the library (a session in router mode is a router), so a
//! deployment needs no other binary; `zenohd` works as well. Given a run id, it also says what it
//! routes: every 2 s a [`RouterMetrics`] line (its clients, and the routers it links to over which
//! endpoints) on `orla/<run>/metrics/router/<zid>`, read from its own Zenoh admin space.

use std::time::Duration;

use orla_proto::RunId;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::{open, Mode, Result, Shutdown, ZenohArgs};

/// How often a router publishes its line.
pub const METRICS_EVERY: Duration = Duration::from_secs(2);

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
/// [`RouterMetrics`] for that run meanwhile.
pub fn run(args: &ZenohArgs, run: Option<&RunId>, shutdown: &Shutdown) -> Result<()> {
    let mut args = args.clone();
    args.mode = Some(Mode::Router);
    let session = open(&args, Mode::Router)?;
    tracing::info!(listen = ?args.listen, zid = %session.zid(), run = ?run.map(|r| r.to_string()), "router up");
    match run {
        Some(run) => publish_metrics(&session, run, shutdown),
        None => while !shutdown.wait_timeout(Duration::from_millis(200)) {},
    }
    let _ = session.close().wait();
    tracing::info!("router closed");
    Ok(())
}

/// Until `shutdown`: every [`METRICS_EVERY`], read the router `session`'s own admin space and put
/// its [`RouterMetrics`] as JSON on `orla/<run>/metrics/router/<zid>`. A read that fails is logged
/// and tried again at the next tick; it never stops the router.
pub fn publish_metrics(session: &zenoh::Session, run: &RunId, shutdown: &Shutdown) {
    let zid = session.zid().to_string();
    let admin = format!("@/{zid}/router");
    let key = run.router_metrics(&zid);
    loop {
        match read_admin(session, &admin) {
            Some(m) => {
                let line = serde_json::to_vec(&m).expect("plain data serialises");
                if let Err(e) = session.put(&key, line).wait() {
                    tracing::warn!(%key, error = %e, "router metrics not published");
                }
            }
            None => tracing::debug!(%admin, "no admin-space answer"),
        }
        if shutdown.wait_timeout(METRICS_EVERY) {
            return;
        }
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
        let client = open(&ZenohArgs::client_of(&endpoint), Mode::Client).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let _sub = client
            .declare_subscriber("orla/r1/metrics/router/*")
            .callback(move |s| {
                let _ = tx.send(s.payload().to_bytes().to_vec());
            })
            .wait()
            .unwrap();
        let line = rx.recv_timeout(Duration::from_secs(10)).expect("a router metrics line");
        let m: RouterMetrics = serde_json::from_slice(&line).unwrap();
        assert!(m.clients >= 1, "{m:?}");
        shutdown.trigger();
        router.join().unwrap().unwrap();
    }
}
