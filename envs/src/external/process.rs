//! The environment server as a child process: started, spoken to over its stdin and stdout,
//! watched, and killed when dropped.
//!
//! A reader thread turns the server's stdout into whole messages on a channel, so every wait for a
//! reply has a deadline: a server that dies gives its exit status and the last lines it wrote to
//! stderr, and one that hangs gives a timeout, never a blocked actor.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::protocol::Request;

/// The interpreter run when `ORLA_PYTHON` is not set.
pub const DEFAULT_PYTHON: &str = "python3";
/// How many of the server's last stderr lines an error quotes.
const STDERR_LINES: usize = 12;

/// A running environment server.
pub struct ServerProcess {
    child: Child,
    stdin: ChildStdin,
    replies: Receiver<Result<Vec<u8>, String>>,
    stderr: Arc<Mutex<Vec<String>>>,
    program: String,
}

impl ServerProcess {
    /// Start `program -m orla.envserver SPEC`; replies longer than `max_reply` bytes are refused.
    pub fn spawn(program: &str, spec: &str, max_reply: usize) -> Result<Self, String> {
        let mut child = Command::new(program)
            .args(["-m", "orla.envserver", spec])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                format!(
                    "could not start `{program} -m orla.envserver`: {e} (set ORLA_PYTHON to a Python with the orla package)"
                )
            })?;
        let stdin = child.stdin.take().expect("stdin was piped");
        let stdout = child.stdout.take().expect("stdout was piped");
        let stderr_pipe = child.stderr.take().expect("stderr was piped");

        let stderr = Arc::new(Mutex::new(Vec::new()));
        let tail = Arc::clone(&stderr);
        std::thread::Builder::new()
            .name("envserver-stderr".into())
            .spawn(move || {
                for line in BufReader::new(stderr_pipe).lines() {
                    let Ok(line) = line else { break };
                    tracing::debug!(target: "orla_envs::external", "{line}");
                    let mut tail = tail.lock().unwrap_or_else(|p| p.into_inner());
                    if tail.len() == STDERR_LINES {
                        tail.remove(0);
                    }
                    tail.push(line);
                }
            })
            .map_err(|e| format!("could not start the stderr reader: {e}"))?;

        let (tx, replies) = mpsc::sync_channel(1);
        std::thread::Builder::new()
            .name("envserver-stdout".into())
            .spawn(move || {
                let mut stdout = BufReader::new(stdout);
                loop {
                    let message = read_message(&mut stdout, max_reply);
                    let end = message.is_err();
                    if tx.send(message).is_err() || end {
                        break;
                    }
                }
            })
            .map_err(|e| format!("could not start the stdout reader: {e}"))?;

        Ok(Self {
            child,
            stdin,
            replies,
            stderr,
            program: program.to_string(),
        })
    }

    /// Send one request.
    pub fn send(&mut self, request: Request) -> Result<(), String> {
        let bytes = request.encode();
        if let Err(e) = self.stdin.write_all(&bytes).and_then(|()| self.stdin.flush()) {
            return Err(self.failure(&format!("could not write to the server: {e}")));
        }
        Ok(())
    }

    /// The next message body, waiting at most `timeout`.
    pub fn receive(&mut self, timeout: Duration) -> Result<Vec<u8>, String> {
        match self.replies.recv_timeout(timeout) {
            Ok(Ok(body)) => Ok(body),
            Ok(Err(e)) => Err(self.failure(&e)),
            Err(RecvTimeoutError::Timeout) => {
                Err(self.failure(&format!("no answer within {:.1} s", timeout.as_secs_f64())))
            }
            Err(RecvTimeoutError::Disconnected) => Err(self.failure("the server's output ended")),
        }
    }

    /// `what` with the server's exit status, if it has exited, and its last stderr lines.
    pub fn failure(&mut self, what: &str) -> String {
        // A process that just closed its pipes may take a moment to be reaped.
        let mut status = None;
        for _ in 0..20 {
            if let Ok(Some(s)) = self.child.try_wait() {
                status = Some(s);
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let status = match status {
            Some(s) => format!(
                "; `{} -m orla.envserver` (pid {}) exited with {s}",
                self.program,
                self.child.id()
            ),
            None => format!(
                "; `{} -m orla.envserver` (pid {}) is still running",
                self.program,
                self.child.id()
            ),
        };
        let tail = self.stderr.lock().unwrap_or_else(|p| p.into_inner()).join("\n    ");
        if tail.is_empty() {
            format!("{what}{status}")
        } else {
            format!("{what}{status}; its last stderr lines:\n    {tail}")
        }
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.stdin.write_all(&Request::Close.encode());
        let _ = self.stdin.flush();
        for _ in 0..50 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One length-prefixed message from `r`.
fn read_message(r: &mut impl Read, max: usize) -> Result<Vec<u8>, String> {
    let mut len = [0u8; 4];
    r.read_exact(&mut len).map_err(|e| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => "the server closed its output".to_string(),
        _ => format!("reading from the server: {e}"),
    })?;
    let len = u32::from_le_bytes(len) as usize;
    if len == 0 || len > max {
        return Err(format!(
            "the server announced a message of {len} bytes (1..={max} allowed)"
        ));
    }
    let mut body = vec![0u8; len];
    r.read_exact(&mut body)
        .map_err(|e| format!("the server's message of {len} bytes was cut short: {e}"))?;
    Ok(body)
}
