//! Ctrl-C and SIGTERM as a clean stop: the shutdown flag every role watches.

use std::thread;
use std::time::Duration;

use orla_transport::Shutdown;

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
