//! The Zenoh flags every orla subcommand takes, and opening a session from them.
//!
//! A session's configuration is built in layers, each winning over the ones before only where it
//! sets a value ([`ZenohArgs::to_config`]):
//!
//! 1. orla's defaults ([`orla_defaults`]): the role's mode; multicast scouting off (it is slow,
//!    noisy and absent in containers and clouds: peers and clients find each other through the
//!    endpoints given with `--connect`); a minute, not 5 s, before a blocked send closes the link;
//!    Zenoh's reassembly limit set to the codec's message limit; a 10 s connect retry for clients
//!    and peers with endpoints.
//! 2. the secure profile of `--secure DIR` ([`crate::secure`]), if any;
//! 3. the `--zenoh-config` file, merged key by key: what the file sets wins, what it leaves out
//!    keeps the layers above;
//! 4. the flags (`--mode`, `--connect`, `--listen`, `--multicast-scouting`).

use std::path::{Path, PathBuf};

use zenoh::Wait;

use crate::secure::SecureProfile;
use crate::{Result, TransportError};

/// The Zenoh mode of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Talks through the router it connects to.
    Client,
    /// Talks to other peers directly, and to routers.
    Peer,
    /// Routes for clients and peers (what `orla router` runs).
    Router,
}

impl Mode {
    /// The name Zenoh's configuration uses.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Client => "client",
            Mode::Peer => "peer",
            Mode::Router => "router",
        }
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "client" => Ok(Mode::Client),
            "peer" => Ok(Mode::Peer),
            "router" => Ok(Mode::Router),
            _ => Err(format!("zenoh mode `{s}`: expected client, peer or router")),
        }
    }
}

/// Where and how a role joins the Zenoh network.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ZenohArgs {
    /// The mode; `None` keeps the config file's (or the role's default).
    pub mode: Option<Mode>,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.2:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// A Zenoh JSON5 configuration file, merged over orla's defaults (flags override it).
    pub config_file: Option<PathBuf>,
    /// Turn multicast scouting on.
    pub multicast_scouting: bool,
    /// The secure profile: TLS with this kind's certificate, its password, access control on
    /// routers.
    pub secure: Option<SecureProfile>,
}

/// How long (µs) a `Block` send may wait for queue space before zenoh closes the transport.
pub const BLOCK_WAIT_BEFORE_CLOSE_US: u64 = 60_000_000;

impl ZenohArgs {
    /// Flags for a client of the router at `endpoint` (what `orla train` gives its roles).
    pub fn client_of(endpoint: &str) -> Self {
        Self {
            mode: Some(Mode::Client),
            connect: vec![endpoint.to_string()],
            ..Self::default()
        }
    }

    /// The same flags for a session of another kind (the roles of `orla train` share flags but
    /// each proves its own kind).
    pub fn as_kind(&self, kind: crate::secure::RoleKind) -> Self {
        let mut a = self.clone();
        if let Some(p) = &mut a.secure {
            p.kind = kind;
            p.actor_id = None;
        }
        a
    }

    /// The same flags for training actor `id`, which proves it is that actor where the keys give
    /// actors their own identities (`orla keys init --actors`).
    pub fn as_actor(&self, id: u32) -> Self {
        let mut a = self.as_kind(crate::secure::RoleKind::Actor);
        if let Some(p) = &mut a.secure {
            p.actor_id = Some(id);
        }
        a
    }

    /// The Zenoh configuration, in the layers of the module doc; `default_mode` when no layer
    /// names a mode.
    pub fn to_config(&self, default_mode: Mode) -> Result<zenoh::Config> {
        let mode = self.mode.unwrap_or(default_mode);
        let mut c = orla_defaults(mode, !self.connect.is_empty())?;
        if let Some(profile) = &self.secure {
            crate::secure::check_endpoints(&self.connect)?;
            crate::secure::check_endpoints(&self.listen)?;
            profile.apply(&mut c)?;
        }
        if let Some(path) = &self.config_file {
            merge_file(&mut c, path)?;
        }
        let list = |v: &[String]| {
            let quoted: Vec<String> = v.iter().map(|e| format!("\"{}\"", e.replace('"', ""))).collect();
            format!("[{}]", quoted.join(","))
        };
        if let Some(m) = self.mode {
            set(&mut c, "mode", format!("\"{}\"", m.as_str()))?;
        }
        if !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut c, "listen/endpoints", list(&self.listen))?;
        }
        if self.multicast_scouting {
            set(&mut c, "scouting/multicast/enabled", "true".into())?;
        }
        Ok(c)
    }
}

fn set(c: &mut zenoh::Config, key: &str, value: String) -> Result<()> {
    c.insert_json5(key, &value)
        .map_err(|e| TransportError::Config(format!("{key} = {value}: {e}")))
}

/// orla's layer under every session (module doc, layer 1): the Zenoh settings orla changes from
/// Zenoh's own defaults, for a session of `mode` (`with_endpoints`: it connects to given ones).
pub fn orla_defaults(mode: Mode, with_endpoints: bool) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    set(&mut c, "mode", format!("\"{}\"", mode.as_str()))?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    if mode == Mode::Router {
        // A router reads its own sessions and links from its admin space (`router::publish_metrics`);
        // under `--secure` no client may query it (the access control allows `orla/**` only).
        set(&mut c, "adminspace/enabled", "true".into())?;
    }
    // `Block` sends close the whole transport after 5 s without queue progress (zenoh's default):
    // on a loaded 2-core machine a learner busy with a CNN update can stall its receive side that
    // long. A minute keeps the link.
    set(
        &mut c,
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        BLOCK_WAIT_BEFORE_CLOSE_US.to_string(),
    )?;
    // Zenoh reassembles messages of up to 1 GiB by default; orla's codec refuses anything over its
    // own limit, so a larger one is refused by Zenoh before it is copied into memory.
    set(
        &mut c,
        "transport/link/rx/max_message_size",
        orla_proto::MAX_MESSAGE_BYTES.to_string(),
    )?;
    if with_endpoints && mode != Mode::Router {
        // A client or peer with explicit endpoints keeps retrying them rather than failing at once
        // when its router is a moment late (the roles of one launch start together).
        set(&mut c, "connect/timeout_ms", "10000".into())?;
    }
    Ok(c)
}

/// Merge the JSON5 file at `path` into `c` key by key: every leaf the file sets (a value that is
/// not an object; a list is one value) replaces that key, everything else stays.
fn merge_file(c: &mut zenoh::Config, path: &Path) -> Result<()> {
    let bad = |reason: String| TransportError::Config(format!("{}: {reason}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let tree: serde_json::Value = json5::from_str(&text).map_err(|e| bad(e.to_string()))?;
    if !tree.is_object() {
        return Err(bad("a Zenoh configuration is a JSON5 object".into()));
    }
    let mut leaves = Vec::new();
    flatten(String::new(), &tree, &mut leaves);
    for (key, value) in leaves {
        c.insert_json5(&key, &value.to_string())
            .map_err(|e| bad(format!("{key} = {value}: {e}")))?;
    }
    Ok(())
}

fn flatten(prefix: String, v: &serde_json::Value, out: &mut Vec<(String, serde_json::Value)>) {
    match v.as_object() {
        Some(map) if !map.is_empty() || prefix.is_empty() => {
            for (k, child) in map {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}/{k}")
                };
                flatten(key, child, out);
            }
        }
        _ => out.push((prefix, v.clone())),
    }
}

/// Open a session as `args` say (`default_mode` when they name none).
pub fn open(args: &ZenohArgs, default_mode: Mode) -> Result<zenoh::Session> {
    let config = args.to_config(default_mode)?;
    let mode = args.mode.unwrap_or(default_mode).as_str().to_string();
    zenoh::open(config).wait().map_err(|e| TransportError::Open {
        mode,
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_become_zenoh_config() {
        let a = ZenohArgs {
            mode: Some(Mode::Client),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec![],
            config_file: None,
            multicast_scouting: false,
            secure: None,
        };
        let c = a.to_config(Mode::Peer).unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
        assert!(c.get_json("connect/endpoints").unwrap().contains("tcp/127.0.0.1:7447"));
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(
            c.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close")
                .unwrap(),
            BLOCK_WAIT_BEFORE_CLOSE_US.to_string()
        );
        assert_eq!(
            c.get_json("transport/link/rx/max_message_size").unwrap(),
            orla_proto::MAX_MESSAGE_BYTES.to_string()
        );
    }

    #[test]
    fn a_bad_endpoint_or_file_is_named() {
        let a = ZenohArgs {
            connect: vec!["nonsense".into()],
            ..ZenohArgs::default()
        };
        let e = a.to_config(Mode::Client).unwrap_err().to_string();
        assert!(e.contains("connect/endpoints"), "{e}");
        let b = ZenohArgs {
            config_file: Some("/nonexistent/z.json5".into()),
            ..ZenohArgs::default()
        };
        let e = b.to_config(Mode::Client).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/z.json5"), "{e}");
    }

    #[test]
    fn a_config_file_merges_over_the_defaults_and_flags_win_over_it() {
        let path = std::env::temp_dir().join(format!("orla-merge-{}.json5", std::process::id()));
        std::fs::write(
            &path,
            "{ // a user's file\n  mode: 'peer', transport: { link: { rx: { max_message_size: 1048576 } } },\n  connect: { endpoints: ['tcp/10.0.0.9:7447'] },\n}",
        )
        .unwrap();
        let a = ZenohArgs {
            config_file: Some(path.clone()),
            ..ZenohArgs::default()
        };
        let c = a.to_config(Mode::Client).unwrap();
        // What the file sets wins...
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(c.get_json("transport/link/rx/max_message_size").unwrap(), "1048576");
        // ...what it leaves out keeps orla's defaults.
        assert_eq!(
            c.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close")
                .unwrap(),
            BLOCK_WAIT_BEFORE_CLOSE_US.to_string()
        );
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        // Flags win over the file.
        let b = ZenohArgs {
            mode: Some(Mode::Client),
            connect: vec!["tcp/127.0.0.1:7000".into()],
            ..a
        };
        let c = b.to_config(Mode::Client).unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
        assert!(c.get_json("connect/endpoints").unwrap().contains("7000"));
        // A key Zenoh does not know is named.
        std::fs::write(&path, "{ transport: { link: { rx: { max_mesage_size: 1 } } } }").unwrap();
        let e = ZenohArgs {
            config_file: Some(path.clone()),
            ..ZenohArgs::default()
        }
        .to_config(Mode::Client)
        .unwrap_err()
        .to_string();
        assert!(e.contains("max_mesage_size"), "{e}");
        std::fs::remove_file(path).unwrap();
    }
}
