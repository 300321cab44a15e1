//! `orla router`: a Zenoh router from the library (a session in router mode is a router), so a
//! deployment needs no other binary; `zenohd` works as well.

use std::time::Duration;

use zenoh::Wait;

use crate::{open, Mode, Result, Shutdown, ZenohArgs};

/// Route on `args.listen` until `shutdown` is set, then close.
pub fn run(args: &ZenohArgs, shutdown: &Shutdown) -> Result<()> {
    let mut args = args.clone();
    args.mode = Some(Mode::Router);
    let session = open(&args, Mode::Router)?;
    tracing::info!(listen = ?args.listen, zid = %session.zid(), "router up");
    while !shutdown.wait_timeout(Duration::from_millis(200)) {}
    let _ = session.close().wait();
    tracing::info!("router closed");
    Ok(())
}

/// A free TCP port on 127.0.0.1 (bound and released, so another process could in principle take
/// it first; good enough for a router started right after).
pub fn free_local_port() -> std::io::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}
