//! # orla-cluster: the one-process cluster of `orla train`
//!
//! A router, the learner, one actor per `distributed.actors_per_instance` and training instance,
//! the eval actor and (method `orla`) the extractor service, each role on its own thread with its
//! own Zenoh session connected to the router over loopback. The roles share nothing but Zenoh, so
//! what runs here is what runs across processes (`deploy/launch.sh`) and machines.
//!
//! [`run_local`] returns when the learner is done (then the other roles are stopped), or fails
//! when every training actor or the extractor service has failed.

use std::sync::mpsc;
use std::thread;
use std::time::Duration;

use orla_actor::{ActorRole, ActorSettings, ActorSummary};
use orla_learner::config::Method;
use orla_learner::distributed::{self, LearnerSettings};
use orla_learner::harness::{Progress, RunSummary};
use orla_transport::secure::{RoleKind, SecureLink};
use orla_transport::{router, Mode, Shutdown, ZenohArgs};
use zenoh::Wait;

/// What the one-process cluster is asked to run.
#[derive(Debug, Clone)]
pub struct LocalRun {
    /// The learner's settings (config, run id, directory, resume).
    pub learner: LearnerSettings,
    /// Zenoh flags for the embedded router (e.g. `--listen tcp/0.0.0.0:7447` so that actors on
    /// other machines can join).
    pub zenoh: ZenohArgs,
}

/// Why the cluster stopped without a learner's summary.
#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    /// The embedded router could not start.
    #[error("embedded router: {0}")]
    Router(String),
    /// A role's thread could not be spawned.
    #[error("could not start the {role} thread: {source}")]
    Spawn {
        /// The role.
        role: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The learner failed.
    #[error(transparent)]
    Learner(#[from] orla_learner::LearnerError),
    /// Every training actor failed.
    #[error("every training actor failed (the last: {role}: {error})")]
    Actors {
        /// The last actor to fail.
        role: String,
        /// Its error.
        error: String,
    },
    /// The extractor service failed.
    #[error("the extractor service failed: {0}")]
    Extractor(String),
    /// The learner's thread ended without a result.
    #[error("the learner thread vanished")]
    LearnerVanished,
}

enum Finished {
    Learner(orla_learner::Result<RunSummary>),
    Actor(String, Result<ActorSummary, orla_actor::ActorError>),
    Extractor(Result<orla_extractor::service::ServiceSummary, orla_extractor::ExtractorError>),
}

/// Run the cluster until the learner is done or `shutdown` is set; `observer` sees the learner's
/// progress.
pub fn run_local(
    run: LocalRun,
    shutdown: &Shutdown,
    observer: impl FnMut(&Progress) + Send + 'static,
) -> Result<RunSummary, ClusterError> {
    let port = router::free_local_port().map_err(|e| ClusterError::Router(format!("no free local port: {e}")))?;
    // Under the secure profile the roles reach the router by the name its certificate carries.
    let local = match run.zenoh.secure {
        Some(_) => SecureLink::default().endpoint("localhost", port),
        None => format!("tcp/127.0.0.1:{port}"),
    };
    let mut router_args = run.zenoh.clone();
    router_args.mode = Some(Mode::Router);
    router_args.connect.clear();
    router_args.listen.push(local.clone());
    let router_session =
        orla_transport::open(&router_args, Mode::Router).map_err(|e| ClusterError::Router(e.to_string()))?;
    tracing::info!(listen = ?router_args.listen, run = %run.learner.run_id, "embedded router up");
    let router_metrics = {
        let (session, run_id, shutdown) = (router_session.clone(), run.learner.run_id.clone(), shutdown.clone());
        thread::Builder::new()
            .name("router-metrics".into())
            .spawn(move || router::publish_metrics(&session, &run_id, &shutdown))
            .map_err(|e| ClusterError::Router(format!("cannot start the router's metrics thread: {e}")))?
    };

    let (tx, rx) = mpsc::channel::<Finished>();
    let client = ZenohArgs {
        secure: run.zenoh.secure.clone(),
        ..ZenohArgs::client_of(&local)
    };
    let mut handles = vec![spawn_learner(&run, &client, shutdown, tx.clone(), observer)?];
    if run.learner.resolved.config.method.kind == Method::Orla {
        handles.push(spawn_extractor(&run, &client, shutdown, tx.clone())?);
    }
    let (actors, training_actors) = spawn_actors(&run, &client, shutdown, &tx)?;
    handles.extend(actors);
    drop(tx);

    let result = wait_for_learner(&rx, shutdown, training_actors);
    shutdown.trigger();
    for h in handles {
        let _ = h.join();
    }
    let _ = router_metrics.join();
    let _ = router_session.close().wait();
    result
}

/// Run `role` on a thread of its own with a client session to the router.
fn spawn_role<T: Send + 'static>(
    name: String,
    client: &ZenohArgs,
    tx: mpsc::Sender<Finished>,
    body: impl FnOnce(&zenoh::Session) -> T + Send + 'static,
    on_open_error: impl FnOnce(orla_transport::TransportError) -> T + Send + 'static,
    wrap: impl FnOnce(String, T) -> Finished + Send + 'static,
) -> Result<thread::JoinHandle<()>, ClusterError> {
    let client = client.clone();
    let role = name.clone();
    thread::Builder::new()
        .name(name.clone())
        .spawn(move || {
            let r = match orla_transport::open(&client, Mode::Client) {
                Ok(session) => {
                    let r = body(&session);
                    let _ = session.close().wait();
                    r
                }
                Err(e) => on_open_error(e),
            };
            let _ = tx.send(wrap(name, r));
        })
        .map_err(|source| ClusterError::Spawn { role, source })
}

fn spawn_learner(
    run: &LocalRun,
    client: &ZenohArgs,
    shutdown: &Shutdown,
    tx: mpsc::Sender<Finished>,
    mut observer: impl FnMut(&Progress) + Send + 'static,
) -> Result<thread::JoinHandle<()>, ClusterError> {
    let (settings, shutdown) = (run.learner.clone(), shutdown.clone());
    spawn_role(
        "learner".into(),
        &client.as_kind(RoleKind::Learner),
        tx,
        move |session| distributed::run(&settings, session, &shutdown, &mut observer),
        |e| Err(e.into()),
        |_, r| Finished::Learner(r),
    )
}

/// Method `orla`: the actors read the extractor service, started here as one more role. The model
/// is loaded first, so that a missing one is the error that says how to make it.
fn spawn_extractor(
    run: &LocalRun,
    client: &ZenohArgs,
    shutdown: &Shutdown,
    tx: mpsc::Sender<Finished>,
) -> Result<thread::JoinHandle<()>, ClusterError> {
    let resolved = &run.learner.resolved;
    orla_learner::setup::load_extractor(resolved)?;
    let settings = orla_extractor::service::ServiceSettings {
        model_dir: orla_learner::setup::extractor_dir(resolved),
        run_id: run.learner.run_id.clone(),
        id: 0,
    };
    let shutdown = shutdown.clone();
    spawn_role(
        "extractor".into(),
        &client.as_kind(RoleKind::Extractor),
        tx,
        move |session| orla_extractor::service::run(&settings, session, &shutdown),
        |e| Err(orla_extractor::ExtractorError::invalid("service", e.to_string())),
        |_, r| Finished::Extractor(r),
    )
}

/// The training actors (`actors_per_instance` per instance, ids in instance order) and the eval
/// actor; returns their threads and the number of training actors.
fn spawn_actors(
    run: &LocalRun,
    client: &ZenohArgs,
    shutdown: &Shutdown,
    tx: &mpsc::Sender<Finished>,
) -> Result<(Vec<thread::JoinHandle<()>>, usize), ClusterError> {
    let resolved = &run.learner.resolved;
    let per = resolved.config.distributed.actors_per_instance;
    let mut roles: Vec<(u32, ActorRole)> = (0..resolved.train.len())
        .flat_map(|i| (0..per).map(move |j| ((i * per + j) as u32, ActorRole::Train { instance: i })))
        .collect();
    roles.push((0, ActorRole::Eval));
    let training_actors = roles.len() - 1;
    let mut handles = Vec::with_capacity(roles.len());
    for (id, role) in roles {
        let settings = ActorSettings {
            resolved: resolved.clone(),
            run_id: run.learner.run_id.clone(),
            id,
            role,
        };
        let name = match role {
            ActorRole::Train { instance } => format!("actor-{id}-instance-{instance}"),
            ActorRole::Eval => "eval-actor".to_string(),
        };
        let shutdown = shutdown.clone();
        handles.push(spawn_role(
            name,
            &actor_session_args(client, role, id),
            tx.clone(),
            move |session| orla_actor::run(&settings, session, &shutdown),
            |e| Err(e.into()),
            Finished::Actor,
        )?);
    }
    Ok((handles, training_actors))
}

/// The session flags of an actor role: under `--secure`, a training actor proves it is actor `id`
/// (its own identity where the keys have one), the eval actor that it is the eval actor.
pub fn actor_session_args(client: &ZenohArgs, role: ActorRole, id: u32) -> ZenohArgs {
    match role {
        ActorRole::Train { .. } => client.as_actor(id),
        ActorRole::Eval => client.as_kind(RoleKind::Eval),
    }
}

/// Wait for the learner's result; stop early when every training actor or the extractor failed.
fn wait_for_learner(
    rx: &mpsc::Receiver<Finished>,
    shutdown: &Shutdown,
    training_actors: usize,
) -> Result<RunSummary, ClusterError> {
    let mut failed_actors = 0;
    loop {
        match rx.recv_timeout(Duration::from_millis(500)) {
            Ok(Finished::Learner(r)) => return r.map_err(ClusterError::from),
            Ok(Finished::Actor(name, Err(e))) => {
                tracing::error!(role = %name, error = %e, "role failed");
                if name.starts_with("actor-") {
                    failed_actors += 1;
                }
                if failed_actors == training_actors {
                    shutdown.trigger();
                    // The learner returns promptly once the flag is set; report the actors' failure.
                    let _ = rx.recv_timeout(Duration::from_secs(30));
                    return Err(ClusterError::Actors {
                        role: name,
                        error: e.to_string(),
                    });
                }
            }
            Ok(Finished::Extractor(Err(e))) => {
                shutdown.trigger();
                let _ = rx.recv_timeout(Duration::from_secs(30));
                return Err(ClusterError::Extractor(e.to_string()));
            }
            Ok(Finished::Extractor(Ok(s))) => tracing::debug!(?s, "extractor service finished"),
            Ok(Finished::Actor(name, Ok(s))) => {
                tracing::debug!(role = %name, frames = s.frames, "role finished");
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => return Err(ClusterError::LearnerVanished),
        }
    }
}
