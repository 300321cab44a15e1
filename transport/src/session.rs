//! The Zenoh flags every orla subcommand takes, and opening a session from them.
//!
//! Multicast scouting is off unless asked for (it is slow, noisy and absent in containers and
//! clouds): peers and clients find each other through the endpoints given with `--connect`.

use std::path::PathBuf;

use zenoh::Wait;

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
    /// A Zenoh JSON5 configuration file, applied first (flags override it).
    pub config_file: Option<PathBuf>,
    /// Turn multicast scouting on.
    pub multicast_scouting: bool,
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

    /// The Zenoh configuration: the file if any, then the flags; `default_mode` when neither
    /// names a mode.
    pub fn to_config(&self, default_mode: Mode) -> Result<zenoh::Config> {
        let mut c = match &self.config_file {
            Some(p) => {
                zenoh::Config::from_file(p).map_err(|e| TransportError::Config(format!("{}: {e}", p.display())))?
            }
            None => zenoh::Config::default(),
        };
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| TransportError::Config(format!("{key} = {value}: {e}")))
        };
        let mode = self.mode.or(if self.config_file.is_some() {
            None
        } else {
            Some(default_mode)
        });
        if let Some(m) = mode {
            set(&mut c, "mode", format!("\"{}\"", m.as_str()))?;
        }
        let list = |v: &[String]| {
            let quoted: Vec<String> = v.iter().map(|e| format!("\"{}\"", e.replace('"', ""))).collect();
            format!("[{}]", quoted.join(","))
        };
        if !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut c, "listen/endpoints", list(&self.listen))?;
        }
        set(
            &mut c,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        if self.config_file.is_none() {
            // `Block` sends close the whole transport after 5 s without queue progress (zenoh's
            // default): on a loaded 2-core machine a learner busy with a CNN update can stall its
            // receive side that long. A minute keeps the link; a config file decides for itself.
            set(
                &mut c,
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                BLOCK_WAIT_BEFORE_CLOSE_US.to_string(),
            )?;
        }
        // Zenoh reassembles messages of up to 1 GiB by default; orla's codec refuses anything over
        // its own limit, so a larger one is refused by Zenoh before it is copied into memory.
        set(
            &mut c,
            "transport/link/rx/max_message_size",
            orla_proto::MAX_MESSAGE_BYTES.to_string(),
        )?;
        if mode == Some(Mode::Client) || mode == Some(Mode::Peer) {
            // A client or peer with explicit endpoints keeps retrying them rather than failing at
            // once when its router is a moment late (the roles of one launch start together).
            if !self.connect.is_empty() {
                set(&mut c, "connect/timeout_ms", "10000".into())?;
            }
        }
        Ok(c)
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
}
