//! The distributed roles on the command line: `orla router`, `orla learner`, `orla actor`, and the
//! one-process cluster `orla train` starts (a router, the learner, one actor per training instance
//! and the eval actor, each with its own Zenoh session over loopback: the real protocol).

use std::path::PathBuf;
use std::sync::mpsc;
use std::thread;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use orla_actor::{ActorRole, ActorSettings, ActorSummary};
use orla_learner::config::{Resolved, TrainConfig};
use orla_learner::distributed::{self, LearnerSettings};
use orla_learner::serial::{Progress, RunSummary};
use orla_proto::RunId;
use orla_transport::{router, Mode, Shutdown, ZenohArgs};
use zenoh::Wait;

/// The Zenoh flags every distributed subcommand takes.
#[derive(Args, Clone, Debug, Default)]
pub struct ZenohFlags {
    /// Zenoh mode: `client` (the default for learner and actors: talk through a router), `peer`
    /// or `router`.
    #[arg(long, value_name = "MODE")]
    mode: Option<Mode>,
    /// Endpoint to connect to (repeatable), e.g. `tcp/10.0.0.2:7447`. Learner and actors default
    /// to `tcp/127.0.0.1:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Endpoint to listen on (repeatable), e.g. `tcp/0.0.0.0:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// A Zenoh JSON5 configuration file (TLS, user/password, access control...), applied before
    /// the flags above.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Turn multicast scouting on (off by default: explicit endpoints only).
    #[arg(long)]
    multicast_scouting: bool,
}

impl ZenohFlags {
    fn args(&self) -> ZenohArgs {
        ZenohArgs {
            mode: self.mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            config_file: self.zenoh_config.clone(),
            multicast_scouting: self.multicast_scouting,
        }
    }

    /// The flags of a role that talks through a router (learner, actors).
    pub(crate) fn role_args(&self) -> ZenohArgs {
        let mut a = self.args();
        if a.connect.is_empty() && a.config_file.is_none() && a.mode.unwrap_or(Mode::Client) == Mode::Client {
            a.connect.push("tcp/127.0.0.1:7447".into());
        }
        a
    }
}

/// Set the shutdown flag on Ctrl-C or SIGTERM. A second signal more than 2 s after the first exits
/// at once; one sooner is taken as the same request (a terminal's Ctrl-C reaches every process of
/// the group, and `deploy/launch.sh` then sends SIGTERM too).
pub fn stop_on_signals(shutdown: &Shutdown) {
    let shutdown = shutdown.clone();
    thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() else {
            return;
        };
        rt.block_on(async {
            let mut first: Option<std::time::Instant> = None;
            loop {
                wait_for_signal().await;
                match first {
                    Some(t) if t.elapsed() > Duration::from_secs(2) => std::process::exit(130),
                    Some(_) => {}
                    None => {
                        eprintln!("stopping (a checkpoint is written; signal again to exit at once)");
                        shutdown.trigger();
                        first = Some(std::time::Instant::now());
                    }
                }
            }
        });
    });
}

#[cfg(unix)]
async fn wait_for_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        }
        Err(_) => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

#[cfg(not(unix))]
async fn wait_for_signal() {
    let _ = tokio::signal::ctrl_c().await;
}

/// Arguments of `orla router`.
#[derive(Args)]
pub struct RouterArgs {
    #[command(flatten)]
    zenoh: ZenohFlags,
}

/// Run `orla router` until Ctrl-C.
pub fn router(a: RouterArgs) -> Result<()> {
    let shutdown = Shutdown::new();
    stop_on_signals(&shutdown);
    router::run(&a.zenoh.args(), &shutdown)?;
    Ok(())
}

/// Where a role's configuration comes from.
#[derive(Args, Clone)]
pub struct RunFlags {
    /// The run's configuration (the same file for every role of the run).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override a field: `section.key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// The run's id on the network: every role of one run must use the same. Default: the
    /// config's `run.name`.
    #[arg(long)]
    run_id: Option<String>,
}

impl RunFlags {
    pub fn resolve(&self, default: Option<(&str, &str)>) -> Result<Resolved> {
        Ok(match (&self.config, default) {
            (Some(path), _) => TrainConfig::load(path, &self.set)?,
            (None, Some((text, origin))) => TrainConfig::from_toml(text, origin, &self.set)?,
            (None, None) => bail!("--config FILE is required"),
        })
    }

    fn run_id(&self, resolved: &Resolved) -> Result<RunId> {
        self.run_id_of(Some(resolved))
    }

    /// Whether `--config` was given.
    pub fn config_given(&self) -> bool {
        self.config.is_some()
    }

    /// `--run-id`, else the config's `run.name`; an error if neither is there.
    pub fn run_id_of(&self, resolved: Option<&Resolved>) -> Result<RunId> {
        let id = match (&self.run_id, resolved) {
            (Some(id), _) => id.as_str(),
            (None, Some(r)) => r.config.run.name.as_str(),
            (None, None) => bail!("--run-id ID (or --config FILE) is required"),
        };
        RunId::new(id).with_context(|| "--run-id")
    }
}

/// Arguments of `orla learner`.
#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    run: RunFlags,
    /// The exact run directory to create (default: `<run.out_dir>/<run.name>`, `-2`... if taken).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Continue the run in this directory from its latest checkpoint, with its config.toml (and
    /// any `--set`, e.g. a larger `train.frames`).
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["config", "run_dir"])]
    resume: Option<PathBuf>,
    /// Threads for tensor maths; default: the physical core count (RAYON_NUM_THREADS wins if set).
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    zenoh: ZenohFlags,
}

impl LearnerArgs {
    /// `--threads`, if given.
    pub fn threads(&self) -> Option<usize> {
        self.threads
    }
}

/// The resolved config and learner settings of `--resume DIR` or a fresh run.
fn learner_settings(
    run: &RunFlags,
    run_dir: Option<PathBuf>,
    resume: Option<PathBuf>,
    default: Option<(&str, &str)>,
) -> Result<LearnerSettings> {
    let resolved = match &resume {
        Some(dir) => {
            let path = dir.join("config.toml");
            TrainConfig::load(&path, &run.set).with_context(|| format!("--resume {}", dir.display()))?
        }
        None => run.resolve(default)?,
    };
    let run_id = run.run_id(&resolved)?;
    Ok(LearnerSettings {
        resolved,
        run_id,
        run_dir: resume.clone().or(run_dir),
        resume: resume.is_some(),
    })
}

/// Run `orla learner` until the budget is spent or Ctrl-C.
pub fn learner(a: LearnerArgs) -> Result<()> {
    let settings = learner_settings(&a.run, a.run_dir, a.resume, None)?;
    let shutdown = Shutdown::new();
    stop_on_signals(&shutdown);
    let session = orla_transport::open(&a.zenoh.role_args(), Mode::Client)?;
    let summary = distributed::run(&settings, &session, &shutdown, &mut |_| {});
    let _ = session.close().wait();
    report(&summary?);
    Ok(())
}

/// Print a finished run's frames, speed and final evaluation.
pub fn report(summary: &RunSummary) {
    let here = summary.frames - summary.resumed_from;
    let resumed = if summary.resumed_from > 0 {
        format!(" (resumed at {})", summary.resumed_from)
    } else {
        String::new()
    };
    println!(
        "run {} finished: {} frames{resumed}, {here} in {:.0} s ({:.0} frames/s)",
        summary.dir.display(),
        summary.frames,
        summary.seconds,
        here as f64 / summary.seconds.max(1e-9)
    );
    super::train::print_records(&summary.final_eval, false);
}

/// Arguments of `orla actor`.
#[derive(Args)]
pub struct ActorArgs {
    #[command(flatten)]
    run: RunFlags,
    /// Step this training instance (an index into the config's `env.train`).
    #[arg(long, required_unless_present_any = ["eval", "list_instances"], conflicts_with = "eval")]
    instance: Option<usize>,
    /// Print the config's training instances (`index spec`, one a line) and exit.
    #[arg(long)]
    list_instances: bool,
    /// Evaluate the run's train and test instances with each new weights.
    #[arg(long)]
    eval: bool,
    /// This actor's id, unique among the run's actors (default: the instance index; 0 for --eval).
    #[arg(long)]
    id: Option<u32>,
    #[command(flatten)]
    zenoh: ZenohFlags,
}

/// Run `orla actor` until the run ends or Ctrl-C.
pub fn actor(a: ActorArgs) -> Result<()> {
    let resolved = a.run.resolve(None)?;
    if a.list_instances {
        for (i, s) in resolved.train.iter().enumerate() {
            println!("{i} {s}");
        }
        return Ok(());
    }
    let run_id = a.run.run_id(&resolved)?;
    let role = match a.instance {
        Some(instance) => ActorRole::Train { instance },
        None => ActorRole::Eval,
    };
    let id = a.id.unwrap_or(a.instance.unwrap_or(0) as u32);
    let shutdown = Shutdown::new();
    stop_on_signals(&shutdown);
    let session = orla_transport::open(&a.zenoh.role_args(), Mode::Client)?;
    let settings = ActorSettings {
        resolved,
        run_id,
        id,
        role,
    };
    let result = orla_actor::run(&settings, &session, &shutdown);
    let _ = session.close().wait();
    let s = result?;
    println!(
        "actor {id} done: {} frames, {} messages, weights versions {}..(+{} applied), {} garbage dropped",
        s.frames, s.published, s.first_version, s.weights_applied, s.garbage
    );
    Ok(())
}

/// What `orla train` (distributed) is asked.
pub struct LocalRun {
    /// The learner's settings (config, run id, directory, resume).
    pub learner: LearnerSettings,
    /// Zenoh flags for the embedded router (e.g. `--listen tcp/0.0.0.0:7447` so that actors on
    /// other machines can join).
    pub zenoh: ZenohArgs,
}

enum Finished {
    Learner(orla_learner::Result<RunSummary>),
    Actor(String, Result<ActorSummary, orla_actor::ActorError>),
    Extractor(Result<orla_extractor::service::ServiceSummary, orla_extractor::ExtractorError>),
}

/// The resolved settings of `orla train` without `--serial`.
pub fn local_settings(
    run: &RunFlags,
    resume: Option<PathBuf>,
    zenoh: &ZenohFlags,
    default: (&str, &str),
) -> Result<LocalRun> {
    Ok(LocalRun {
        learner: learner_settings(run, None, resume, Some(default))?,
        zenoh: zenoh.args(),
    })
}

/// Start a router, the learner, the actors and the eval actor in this process, each role on its
/// own thread with its own Zenoh session connected to the router over loopback; return when the
/// learner is done (then the others are stopped).
pub fn run_local(run: LocalRun, observer: impl FnMut(&Progress) + Send + 'static) -> Result<RunSummary> {
    let shutdown = Shutdown::new();
    stop_on_signals(&shutdown);
    let port = router::free_local_port().context("no free local port for the embedded router")?;
    let local = format!("tcp/127.0.0.1:{port}");
    let mut router_args = run.zenoh.clone();
    router_args.mode = Some(Mode::Router);
    router_args.connect.clear();
    router_args.listen.push(local.clone());
    let router_session = orla_transport::open(&router_args, Mode::Router).context("embedded router")?;
    tracing::info!(listen = ?router_args.listen, run = %run.learner.run_id, "embedded router up");

    let (tx, rx) = mpsc::channel::<Finished>();
    let resolved = run.learner.resolved.clone();
    let client = ZenohArgs::client_of(&local);
    let mut handles = Vec::new();
    {
        let (tx, settings, shutdown, client) = (tx.clone(), run.learner.clone(), shutdown.clone(), client.clone());
        let mut observer = observer;
        handles.push(thread::Builder::new().name("learner".into()).spawn(move || {
            let r = orla_transport::open(&client, Mode::Client)
                .map_err(orla_learner::LearnerError::from)
                .and_then(|session| {
                    let r = distributed::run(&settings, &session, &shutdown, &mut observer);
                    let _ = session.close().wait();
                    r
                });
            let _ = tx.send(Finished::Learner(r));
        })?);
    }
    if resolved.config.method.kind == orla_learner::config::Method::Orla {
        // Method `orla`: the actors read the extractor service, started here as one more role.
        // Loading the model first turns a missing one into the error that says how to make it.
        orla_learner::serial::load_extractor(&resolved)?;
        let settings = orla_extractor::service::ServiceSettings {
            model_dir: orla_learner::serial::extractor_dir(&resolved),
            run_id: run.learner.run_id.clone(),
            id: 0,
        };
        let (tx, shutdown, client) = (tx.clone(), shutdown.clone(), client.clone());
        handles.push(thread::Builder::new().name("extractor".into()).spawn(move || {
            let r = orla_transport::open(&client, Mode::Client)
                .map_err(|e| orla_extractor::ExtractorError::invalid("service", e.to_string()))
                .and_then(|session| {
                    let r = orla_extractor::service::run(&settings, &session, &shutdown);
                    let _ = session.close().wait();
                    r
                });
            let _ = tx.send(Finished::Extractor(r));
        })?);
    }
    let per = resolved.config.distributed.actors_per_instance;
    let mut roles: Vec<(u32, ActorRole)> = (0..resolved.train.len())
        .flat_map(|i| (0..per).map(move |j| ((i * per + j) as u32, ActorRole::Train { instance: i })))
        .collect();
    roles.push((0, ActorRole::Eval));
    let training_actors = roles.len() - 1;
    for (id, role) in roles {
        let settings = ActorSettings {
            resolved: resolved.clone(),
            run_id: run.learner.run_id.clone(),
            id,
            role,
        };
        let (tx, shutdown, client) = (tx.clone(), shutdown.clone(), client.clone());
        let name = match role {
            ActorRole::Train { instance } => format!("actor-{id}-instance-{instance}"),
            ActorRole::Eval => "eval-actor".to_string(),
        };
        handles.push(thread::Builder::new().name(name.clone()).spawn(move || {
            let r = orla_transport::open(&client, Mode::Client)
                .map_err(orla_actor::ActorError::from)
                .and_then(|session| {
                    let r = orla_actor::run(&settings, &session, &shutdown);
                    let _ = session.close().wait();
                    r
                });
            let _ = tx.send(Finished::Actor(name, r));
        })?);
    }
    drop(tx);

    let mut failed_actors = 0;
    let result = loop {
        match rx.recv_timeout(Duration::from_millis(500)) {
            Ok(Finished::Learner(r)) => break r.map_err(anyhow::Error::from),
            Ok(Finished::Actor(name, Err(e))) => {
                tracing::error!(role = %name, error = %e, "role failed");
                if name.starts_with("actor-") {
                    failed_actors += 1;
                }
                if failed_actors == training_actors {
                    shutdown.trigger();
                    // The learner returns promptly once the flag is set; report the actors' failure.
                    let _ = rx.recv_timeout(Duration::from_secs(30));
                    break Err(anyhow::anyhow!("every training actor failed (the last: {name}: {e})"));
                }
            }
            Ok(Finished::Extractor(Err(e))) => {
                shutdown.trigger();
                let _ = rx.recv_timeout(Duration::from_secs(30));
                break Err(anyhow::anyhow!("the extractor service failed: {e}"));
            }
            Ok(Finished::Extractor(Ok(s))) => tracing::debug!(?s, "extractor service finished"),
            Ok(Finished::Actor(name, Ok(s))) => {
                tracing::debug!(role = %name, frames = s.frames, "role finished");
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break Err(anyhow::anyhow!("the learner thread vanished")),
        }
    };
    shutdown.trigger();
    for h in handles {
        let _ = h.join();
    }
    let _ = router_session.close().wait();
    result
}
