//! `orla watch`: a live view of a distributed run from any machine that reaches a router: which
//! roles are up (liveliness tokens) and what the learner's metrics say, refreshed every interval.
//! Under `--secure` it joins as a watcher, the kind that may read metrics and membership only.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use orla_actor::metrics::{ActorMetrics, EvalMetrics};
use orla_extractor::service::ExtractorMetrics;
use orla_learner::records::MetricsLine;
use orla_proto::{Role, RunId};
use orla_transport::router::RouterMetrics;
use orla_transport::secure::RoleKind;
use orla_transport::wire::{self, Membership};
use orla_transport::{Mode, Shutdown};
use zenoh::Wait;

use super::flags::ZenohFlags;
use super::signals::stop_on_signals;

/// How long `--once` watches at least, so that every actor's line (every 2 s) has arrived.
const ONCE_AFTER: Duration = Duration::from_secs(3);
/// How long `--once` waits past [`ONCE_AFTER`] for a live actor whose line is late (a loaded
/// machine delays them); after it, the view is printed without that line.
const ONCE_LATE_ACTORS: Duration = Duration::from_secs(10);

/// Arguments of `orla watch`.
#[derive(Args)]
pub struct WatchArgs {
    /// The run to watch.
    #[arg(long)]
    run_id: String,
    /// Seconds between two views.
    #[arg(long, default_value_t = 2.0)]
    interval: f64,
    /// Print one view once the learner's metrics and token have been seen and the actors have
    /// had 3 s to report (they publish every 2 s; up to 10 s more for a live actor not yet
    /// heard from), then exit (an error after --wait seconds without the learner).
    #[arg(long)]
    once: bool,
    /// With --once: how long to wait for the learner.
    #[arg(long, default_value_t = 30.0)]
    wait: f64,
    #[command(flatten)]
    zenoh: ZenohFlags,
}

/// What the watcher has seen: the live tokens and the newest metrics line of each role.
#[derive(Default)]
struct Seen {
    alive: BTreeSet<String>,
    metrics: BTreeMap<String, MetricsLine>,
    actors: BTreeMap<String, ActorMetrics>,
    extractors: BTreeMap<String, ExtractorMetrics>,
    evals: BTreeMap<String, EvalMetrics>,
    routers: BTreeMap<String, RouterMetrics>,
}

/// Run `orla watch` until Ctrl-C (or once).
pub fn run(a: WatchArgs) -> Result<()> {
    let run = RunId::new(&a.run_id).context("--run-id")?;
    let shutdown = Shutdown::new();
    stop_on_signals(&shutdown);
    let session = orla_transport::open(&a.zenoh.role_args(RoleKind::Watcher), Mode::Client)?;
    let seen = Arc::new(Mutex::new(Seen::default()));
    let members = {
        let seen = seen.clone();
        wire::on_members(&session, &run.alive_all(), move |m| {
            let mut s = seen.lock().unwrap_or_else(|e| e.into_inner());
            match m {
                Membership::Joined(k) => s.alive.insert(k),
                Membership::Left(k) => s.alive.remove(&k),
            };
        })?
    };
    let metrics = {
        let seen = seen.clone();
        session
            .declare_subscriber(run.metrics_all())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let key = sample.key_expr().as_str().to_string();
                // The key names the role (`.../metrics/<role>/<id>`), and so which line type to
                // read; a line that does not read as its role's is not shown.
                let role = key.rsplit('/').nth(1).unwrap_or("").to_string();
                let mut s = seen.lock().unwrap_or_else(|e| e.into_inner());
                let shown = match role.as_str() {
                    r if r == Role::Learner.as_str() => serde_json::from_slice(&bytes).map(|v| {
                        s.metrics.insert(key, v);
                    }),
                    r if r == Role::Actor.as_str() => serde_json::from_slice(&bytes).map(|v| {
                        s.actors.insert(key, v);
                    }),
                    r if r == Role::EvalActor.as_str() => serde_json::from_slice(&bytes).map(|v| {
                        s.evals.insert(key, v);
                    }),
                    r if r == Role::Extractor.as_str() => serde_json::from_slice(&bytes).map(|v| {
                        s.extractors.insert(key, v);
                    }),
                    "router" => serde_json::from_slice(&bytes).map(|v| {
                        s.routers.insert(key, v);
                    }),
                    _ => return,
                };
                if let Err(e) = shown {
                    tracing::debug!(%role, error = %e, "a metrics line that is not its role's");
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", run.metrics_all()))?
    };
    let interval = Duration::from_secs_f64(a.interval.max(0.1));
    let started = Instant::now();
    let mut learner_seen = false;
    let result = loop {
        if shutdown.wait_timeout(if a.once { Duration::from_millis(100) } else { interval }) {
            break Ok(());
        }
        let s = seen.lock().unwrap_or_else(|e| e.into_inner());
        // Once seen, seen: a short run may end while --once is still listening to its actors.
        learner_seen |= s.alive.iter().any(|k| run.parse_learner_alive(k).is_some()) && !s.metrics.is_empty();
        let waiting_for_actors =
            !every_live_actor_reported(&run, &s) && started.elapsed() < ONCE_AFTER + ONCE_LATE_ACTORS;
        if a.once && (!learner_seen || started.elapsed() < ONCE_AFTER || waiting_for_actors) {
            if started.elapsed().as_secs_f64() > a.wait {
                break Err(anyhow::anyhow!(
                    "no learner of run `{run}` seen in {} s (its token and metrics)",
                    a.wait
                ));
            }
            continue;
        }
        print!("{}", view(&run, &s));
        if a.once {
            break Ok(());
        }
    };
    drop((members, metrics));
    let _ = session.close().wait();
    result
}

/// Whether every actor with a liveliness token has had a metrics line seen.
fn every_live_actor_reported(run: &RunId, s: &Seen) -> bool {
    s.alive
        .iter()
        .filter_map(|key| run.parse_alive(key))
        .filter(|(role, _)| *role == Role::Actor)
        .all(|(_, id)| s.actors.contains_key(&run.metrics(Role::Actor, id)))
}

/// One view: the roles up, then the learner's counters and rates.
fn view(run: &RunId, s: &Seen) -> String {
    let mut roles: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    for key in &s.alive {
        if let Some(incarnation) = run.parse_learner_alive(key) {
            roles
                .entry("learner")
                .or_default()
                .push(format!("incarnation {incarnation}"));
        } else if let Some((role, id)) = run.parse_alive(key) {
            roles.entry(role.as_str()).or_default().push(id.to_string());
        }
    }
    let mut out = format!("run {run}: ");
    let up: Vec<String> = roles
        .iter()
        .map(|(role, ids)| format!("{role} {} ({})", ids.len(), ids.join(", ")))
        .collect();
    out.push_str(&if up.is_empty() {
        "no role up".to_string()
    } else {
        up.join("; ")
    });
    out.push('\n');
    for (key, m) in &s.metrics {
        let role = key.rsplit_once("/metrics/").map_or(key.as_str(), |(_, r)| r);
        let mut line = format!("  {role}: frames {} ({:.0}/s), updates {}", m.frames, m.fps, m.updates);
        if let Some(eps) = m.epsilon {
            line.push_str(&format!(", ε {eps:.3}"));
        }
        if let Some(d) = &m.distributed {
            line.push_str(&format!(
                " ({:.1}/s), weights {}, policy lag {:.2}, actors {}, eval {}, garbage {}, rejected {}, overflow {}",
                d.updates_per_s,
                d.weights_version,
                d.policy_lag,
                d.actors,
                d.eval_actors,
                d.garbage,
                d.rejected,
                d.overflow
            ));
        }
        out.push_str(&line);
        out.push('\n');
    }
    for e in s.evals.values() {
        out.push_str(&format!(
            "  eval {}: {} evaluations, the last of weights {} at {} frames in {:.1} s{}\n",
            e.id,
            e.evaluations,
            e.weights_version,
            e.frames,
            e.seconds,
            if e.last { " (the run's last)" } else { "" }
        ));
    }
    for x in s.extractors.values() {
        out.push_str(&format!(
            "  extractor {}: {:.0} queries/s, {:.0} frames/s, {:.1} frames a batch, {:.2} ms a batch; answered {}, garbage {}, refused {}\n",
            x.id, x.queries_per_s, x.frames_per_s, x.mean_batch_frames, x.mean_detect_ms, x.answered, x.garbage, x.refused
        ));
    }
    for r in s.routers.values() {
        let links: Vec<String> = r
            .routers
            .iter()
            .map(|l| format!("{} ({})", short(&l.zid), l.links.join(", ")))
            .collect();
        out.push_str(&format!(
            "  router {}: {} clients, {} peers, routers {}\n",
            short(&r.zid),
            r.clients,
            r.peers,
            if links.is_empty() {
                "none".to_string()
            } else {
                links.join("; ")
            }
        ));
    }
    for a in s.actors.values() {
        out.push_str(&format!(
            "  actor {} (instance {}): frames {} ({:.0}/s), chunk send {:.2} ms, weights {} ({:.1} s old), refused {} credit {} weights\n",
            a.id, a.instance, a.frames, a.frames_per_s, a.chunk_send_ms, a.weights_version, a.weights_age_s, a.refused.0, a.refused.1
        ));
    }
    out
}

/// The first 8 characters of a Zenoh id, enough to tell a run's routers apart.
fn short(zid: &str) -> &str {
    zid.get(..8).unwrap_or(zid)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(id: u32) -> ActorMetrics {
        ActorMetrics {
            id,
            instance: 0,
            frames: 0,
            frames_per_s: 0.0,
            chunk_send_ms: 0.0,
            weights_version: 0,
            weights_age_s: 0.0,
            refused: (0, 0),
        }
    }

    #[test]
    fn a_live_actor_without_a_line_is_waited_for_and_a_departed_one_is_not() {
        let run = RunId::new("w-1").unwrap();
        let mut s = Seen::default();
        assert!(every_live_actor_reported(&run, &s), "no actor up: nothing to wait for");
        s.alive.insert(run.alive(Role::Actor, 0));
        s.alive.insert(run.alive(Role::Actor, 1));
        s.alive.insert(run.learner_alive(7));
        s.alive.insert(run.alive(Role::EvalActor, 0));
        s.actors.insert(run.metrics(Role::Actor, 1), line(1));
        assert!(
            !every_live_actor_reported(&run, &s),
            "actor 0 is up and has not reported"
        );
        s.actors.insert(run.metrics(Role::Actor, 0), line(0));
        assert!(every_live_actor_reported(&run, &s));
        s.alive.insert(run.alive(Role::Actor, 2));
        assert!(!every_live_actor_reported(&run, &s), "actor 2 joined without a line");
        s.alive.remove(&run.alive(Role::Actor, 2));
        assert!(every_live_actor_reported(&run, &s), "actor 2 left: not waited for");
    }
}
