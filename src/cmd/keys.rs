//! `orla keys init DIR`: the keys directory of the secure profile (`--secure DIR`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

/// The `keys` subcommands.
#[derive(Subcommand)]
pub enum KeysCommand {
    /// Create a CA, a certificate, key and password per role kind (router, learner, actor, eval,
    /// extractor, watcher) and the routers' user dictionary, in a new directory.
    Init {
        /// The directory to create (refused if it already holds keys).
        dir: PathBuf,
        /// A host name or address clients reach a router by (repeatable; `localhost` and
        /// `127.0.0.1` are always included).
        #[arg(long = "router-host", value_name = "HOST")]
        router_hosts: Vec<String>,
        /// Give training actors 0..N one identity each instead of a shared one: the routers then
        /// let each put experience, metrics and its liveliness token only under its own id.
        #[arg(long, value_name = "N")]
        actors: Option<u32>,
    },
}

/// Run a `keys` subcommand.
pub fn run(cmd: KeysCommand) -> Result<()> {
    match cmd {
        KeysCommand::Init {
            dir,
            router_hosts,
            actors,
        } => {
            let files = orla_transport::secure::init(&dir, &router_hosts, actors)?;
            println!("wrote {} files to {}:", files.len(), dir.display());
            for f in files {
                println!("  {}", f.display());
            }
            println!(
                "keys and passwords are readable by their owner only; give each machine the files of the roles it runs, ca.pem, and users.txt to routers"
            );
            Ok(())
        }
    }
}
