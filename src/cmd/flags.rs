//! The command-line flags several subcommands share: where a run's configuration comes from
//! ([`RunFlags`]), the Zenoh flags of every distributed role ([`ZenohFlags`], [`GiveUpFlags`]),
//! and the learner settings they resolve to.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use orla_learner::config::{Resolved, TrainConfig};
use orla_learner::distributed::LearnerSettings;
use orla_proto::RunId;
use orla_transport::link_watch::{GiveUp, LinkWatch};
use orla_transport::secure::{RoleKind, SecureLink, SecureProfile};
use orla_transport::{Mode, Shutdown, ZenohArgs};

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
    /// A Zenoh JSON5 configuration file, merged over orla's defaults key by key (what it sets
    /// wins; the flags above win over it).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Turn multicast scouting on (off by default: explicit endpoints only).
    #[arg(long)]
    multicast_scouting: bool,
    /// The secure profile: the keys directory of `orla keys init` (TLS with this role's
    /// certificate, its password, access control on routers; endpoints must be `tls/` or `quic/`).
    #[arg(long, value_name = "DIR")]
    secure: Option<PathBuf>,
}

impl ZenohFlags {
    /// The flags as the transport takes them, for a session of `kind` (what it proves under
    /// `--secure`).
    pub fn args(&self, kind: RoleKind) -> ZenohArgs {
        ZenohArgs {
            mode: self.mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            config_file: self.zenoh_config.clone(),
            multicast_scouting: self.multicast_scouting,
            secure: self.secure.as_ref().map(|dir| SecureProfile::new(dir, kind)),
        }
    }

    /// The flags of a role of `kind` that talks through a router (learner, actors, extractor):
    /// with no endpoint given, the local router (`tls/localhost:7447` under `--secure`).
    pub(crate) fn role_args(&self, kind: RoleKind) -> ZenohArgs {
        let mut a = self.args(kind);
        if a.connect.is_empty() && a.config_file.is_none() && a.mode.unwrap_or(Mode::Client) == Mode::Client {
            a.connect.push(default_router_endpoint(a.secure.is_some()));
        }
        a
    }
}

/// The give-up flag of the roles that talk through a router (learner, actors, extractor replicas).
#[derive(Args, Clone, Debug, Default)]
pub struct GiveUpFlags {
    /// Stop (the learner after a checkpoint) and exit with an error once this role has had no
    /// link to any router for SECS seconds, so that its supervisor restarts it: Zenoh 1.10 never
    /// retries a link its router closed while it was being opened, which leaves a client alone
    /// for good, and over QUIC it can keep a killed router's session without links, refusing the
    /// restarted router (deploy/README.md). Keep it above the 60 s the blocked sends wait. Off by
    /// default; `deploy/launch.sh` and Slurm pass 90.
    #[arg(long, value_name = "SECS", value_parser = clap::value_parser!(u64).range(10..))]
    exit_alone_after: Option<u64>,
}

impl GiveUpFlags {
    /// Open the role's session from `args`, watched, stopping `shutdown` if it gives up.
    pub fn open(&self, args: &ZenohArgs, shutdown: &Shutdown) -> Result<(zenoh::Session, LinkWatch)> {
        let give_up = self.exit_alone_after.map(|secs| GiveUp {
            after: Duration::from_secs(secs),
            shutdown: shutdown.clone(),
        });
        Ok(orla_transport::open_watched(args, Mode::Client, give_up)?)
    }

    /// The error a role that `watch` gave up on exits with, once it has stopped.
    pub fn check(&self, watch: &LinkWatch) -> Result<()> {
        match (watch.gave_up(), self.exit_alone_after) {
            (true, Some(secs)) => bail!(
                "no link to any router for {secs} s (--exit-alone-after): stopped so that a supervisor restarts this role"
            ),
            _ => Ok(()),
        }
    }
}

/// Where a role finds the local router when no endpoint is given (under the secure profile by
/// the name its certificate carries, over [`SecureLink`]'s default).
pub fn default_router_endpoint(secure: bool) -> String {
    if secure {
        SecureLink::default().endpoint("localhost", 7447)
    } else {
        "tcp/127.0.0.1:7447".to_string()
    }
}

/// Where a role's configuration comes from.
#[derive(Args, Clone)]
pub struct RunFlags {
    /// The run's configuration (the same file for every role of the run).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Override a field: `section.key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<String>,
    /// The run's id on the network: every role of one run must use the same. Default: the
    /// config's `run.name`.
    #[arg(long)]
    run_id: Option<String>,
}

impl RunFlags {
    /// The config of `--config` (or `default`, `(text, origin)`) with `--set` applied.
    pub fn resolve(&self, default: Option<(&str, &str)>) -> Result<Resolved> {
        Ok(match (&self.config, default) {
            (Some(path), _) => TrainConfig::load(path, &self.set)?,
            (None, Some((text, origin))) => TrainConfig::from_toml(text, origin, &self.set)?,
            (None, None) => bail!("--config FILE is required"),
        })
    }

    /// `--run-id`, else the config's `run.name`.
    pub fn run_id(&self, resolved: &Resolved) -> Result<RunId> {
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

/// The configuration a run trains with: with `resume`, that run directory's `config.toml` with
/// `--set` on top; otherwise the flags' config (or `default`).
pub fn resolve_run(run: &RunFlags, resume: Option<&Path>, default: Option<(&str, &str)>) -> Result<Resolved> {
    match resume {
        Some(dir) => {
            TrainConfig::load(&dir.join("config.toml"), &run.set).with_context(|| format!("--resume {}", dir.display()))
        }
        None => run.resolve(default),
    }
}

/// The resolved config and learner settings of `--resume DIR` or a fresh run.
pub fn learner_settings(
    run: &RunFlags,
    run_dir: Option<PathBuf>,
    resume: Option<PathBuf>,
    default: Option<(&str, &str)>,
) -> Result<LearnerSettings> {
    let resolved = resolve_run(run, resume.as_deref(), default)?;
    let run_id = run.run_id(&resolved)?;
    Ok(LearnerSettings {
        resolved,
        run_id,
        run_dir: resume.clone().or(run_dir),
        resume: resume.is_some(),
    })
}
