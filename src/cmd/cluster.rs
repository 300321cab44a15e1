//! The distributed roles on the command line: `orla router`, `orla learner`, `orla actor`. The
//! one-process cluster that `orla train` starts is `orla_cluster::run_local`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use orla_actor::{ActorRole, ActorSettings};
use orla_learner::distributed;
use orla_proto::RunId;
use orla_transport::secure::RoleKind;
use orla_transport::{router, Shutdown};
use zenoh::Wait;

use super::flags::{learner_settings, GiveUpFlags, RunFlags, ZenohFlags};
use super::print::report;
use super::signals::stop_on_signals;

/// Arguments of `orla router`.
#[derive(Args)]
pub struct RouterArgs {
    /// Publish this router's sessions and links every 2 s on `orla/<run>/metrics/router/<zid>`
    /// (for `orla watch`).
    #[arg(long)]
    run_id: Option<String>,
    #[command(flatten)]
    zenoh: ZenohFlags,
}

/// Run `orla router` until Ctrl-C.
pub fn router(a: RouterArgs) -> Result<()> {
    let run = a.run_id.as_deref().map(RunId::new).transpose().context("--run-id")?;
    let shutdown = Shutdown::new();
    stop_on_signals(&shutdown);
    router::run(&a.zenoh.args(RoleKind::Router), run.as_ref(), &shutdown)?;
    Ok(())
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
    #[command(flatten)]
    give_up: GiveUpFlags,
}

impl LearnerArgs {
    /// `--threads`, if given.
    pub fn threads(&self) -> Option<usize> {
        self.threads
    }
}

/// Run `orla learner` until the budget is spent or Ctrl-C.
pub fn learner(a: LearnerArgs) -> Result<()> {
    let settings = learner_settings(&a.run, a.run_dir, a.resume, None)?;
    let shutdown = Shutdown::new();
    stop_on_signals(&shutdown);
    let (session, watch) = a.give_up.open(&a.zenoh.role_args(RoleKind::Learner), &shutdown)?;
    let summary = distributed::run(&settings, &session, &shutdown, &mut |_| {});
    let _ = session.close().wait();
    a.give_up.check(&watch)?;
    report(&summary?);
    Ok(())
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
    #[command(flatten)]
    give_up: GiveUpFlags,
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
    let kind = match role {
        ActorRole::Train { .. } => RoleKind::Actor,
        ActorRole::Eval => RoleKind::Eval,
    };
    let args = orla_cluster::actor_session_args(&a.zenoh.role_args(kind), role, id);
    let (session, watch) = a.give_up.open(&args, &shutdown)?;
    let settings = ActorSettings {
        resolved,
        run_id,
        id,
        role,
    };
    let result = orla_actor::run(&settings, &session, &shutdown);
    let _ = session.close().wait();
    a.give_up.check(&watch)?;
    let s = result?;
    println!(
        "actor {id} done: {} frames, {} messages, weights versions {}..(+{} applied), {} garbage dropped, {} credit and {} weights refused",
        s.frames, s.published, s.first_version, s.weights_applied, s.garbage, s.refused.0, s.refused.1
    );
    Ok(())
}
