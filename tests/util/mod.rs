//! Helpers the integration tests share: running the `orla` binary, reading what it printed, and a
//! scratch directory per test.
//!
//! Each test file includes this with `mod util;` (Cargo builds `tests/util/mod.rs` as a module of
//! the file that names it, not as a test crate of its own). A test file uses only some of these, so
//! the unused ones are allowed rather than warned about in each.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Run the `orla` binary built for these tests with `args` (logging at `warn`) and wait for it;
/// panics only when the binary cannot be started.
pub fn orla(args: &[&str]) -> Output {
    orla_with(args, &[])
}

/// [`orla`] with extra environment variables.
pub fn orla_with(args: &[&str], vars: &[(&str, &str)]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_orla"))
        .args(args)
        .env("RUST_LOG", "warn")
        .envs(vars.iter().copied())
        .output()
        .expect("the orla binary runs")
}

/// What the process printed on stdout (lossy UTF-8).
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// What the process printed on stderr (lossy UTF-8).
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Assert that the process succeeded (showing its stdout and stderr when it did not); its stdout.
pub fn ok(o: &Output) -> String {
    assert!(o.status.success(), "stdout:\n{}\nstderr:\n{}", stdout(o), stderr(o));
    stdout(o)
}

/// An empty directory `orla-<test file>-<pid>-<name>` under the system's temporary directory (one
/// left by an earlier process with the same id is removed first). The test removes it when done.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "orla-{}-{}-{name}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Train a tiny Column-Balls extractor under `root` (a few frames, seconds of training, narrow
/// detector) with `orla extractor collect` then `pipeline`; the pipeline's stdout. Its model is
/// `root/model`: no good detector, but a real one, for tests that need method `orla` to run.
pub fn tiny_extractor(root: &Path) -> String {
    let r = root.to_str().unwrap();
    let out = ok(&orla(&[
        "extractor",
        "collect",
        "--domain",
        "column-balls",
        "--root",
        r,
        "--train-episodes",
        "1",
        "--val-episodes",
        "1",
        "--max-frames",
        "48",
    ]));
    assert_eq!(out.lines().count(), 3, "one line per training instance: {out}");
    ok(&orla(&tiny_pipeline_args(r)))
}

/// The `orla extractor pipeline` arguments of [`tiny_extractor`] for the root `root`.
pub fn tiny_pipeline_args(root: &str) -> [&str; 14] {
    [
        "extractor",
        "pipeline",
        "--domain",
        "column-balls",
        "--root",
        root,
        // Step budgets, not seconds: a loaded machine (tests run side by side) made 50 expert
        // steps in 2 s against the ~120 that find objects here, and the detector then found none.
        "--expert-steps",
        "120",
        "--detector-steps",
        "130",
        "--channels",
        "4,8,8,8",
        "--agent-steps",
        "200",
    ]
}

/// Width and height of the PNG file at `path`, decoding every pixel (so a truncated or corrupt file
/// fails); panics naming the file when it is not a PNG.
pub fn png_size(path: &Path) -> (u32, u32) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{} is not a PNG: {e}", path.display()));
    let mut pixels = vec![0; reader.output_buffer_size().expect("a PNG of sane size")];
    let info = reader
        .next_frame(&mut pixels)
        .unwrap_or_else(|e| panic!("{}'s pixels do not decode: {e}", path.display()));
    (info.width, info.height)
}

/// Width, height and frame count of the GIF file at `path`, decoding every frame; panics naming the
/// file when it is not a GIF.
pub fn gif_size_and_frames(path: &Path) -> (u16, u16, usize) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut decoder = gif::DecodeOptions::new()
        .read_info(std::io::BufReader::new(file))
        .unwrap_or_else(|e| panic!("{} is not a GIF: {e}", path.display()));
    let (width, height) = (decoder.width(), decoder.height());
    let mut frames = 0;
    while decoder
        .read_next_frame()
        .unwrap_or_else(|e| panic!("frame {frames} of {} does not decode: {e}", path.display()))
        .is_some()
    {
        frames += 1;
    }
    (width, height, frames)
}
