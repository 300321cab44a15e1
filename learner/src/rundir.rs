//! The run directory: everything a run leaves behind, and checkpoints.
//!
//! ```text
//! <out_dir>/<name>/
//!   config.toml          the resolved configuration
//!   baselines.json       oracle and random returns of every instance on the evaluation seeds (records::Baselines)
//!   metrics.jsonl        one records::MetricsLine per `train.log_every` frames
//!   events.out.tfevents.*  the same scalars for TensorBoard (step = frames)
//!   eval.jsonl           one records::EvalRecord per instance per evaluation
//!   metrics.discarded.jsonl, eval.discarded.jsonl
//!                        lines past the checkpoint a resumed run restarted from (set_aside_after)
//!   checkpoints/
//!     latest             the name of the newest checkpoint folder
//!     frames-<N>/        model.safetensors, target.safetensors, optimizer.safetensors, checkpoint.json
//!     .frames-<N>.tmp/   a checkpoint being written (never read)
//! ```
//!
//! Replay buffers are not checkpointed: a resumed run refills them.
//!
//! What survives a crash (of the process or the machine) at any point:
//!
//! - **Checkpoints are whole or absent.** [`write_checkpoint`] writes `checkpoints/.frames-<N>.tmp/`
//!   (every file fsynced, `checkpoint.json` last, then the folder), renames it to `frames-<N>` (a
//!   folder of that name already there is first set aside as `.frames-<N>.old`, deleted once
//!   `latest` is written), fsyncs `checkpoints/`, and only then replaces `latest` (temporary file,
//!   fsync, rename, fsync). So `latest` names a complete checkpoint: the new one, the previous one,
//!   or none yet. [`find_checkpoint`] never reads a `.tmp` folder and, if `latest` is missing or
//!   names no complete folder, warns and takes the newest complete one (a set-aside `.old` folder
//!   counts); the next write removes `.tmp` leftovers and puts a lone `.old` folder back.
//! - **metrics.jsonl and eval.jsonl lose at most their last lines.** They are appended a line at a
//!   time, not fsynced: a crash can lose the last lines or cut the last one short.
//! - **A resumed run has one monotonic history.** Lines written after the checkpoint a run resumes
//!   from (frames past it) are moved by [`set_aside_after`] to `metrics.discarded.jsonl` /
//!   `eval.discarded.jsonl` (appended and fsynced first), and the kept lines rewritten atomically
//!   (temporary file, fsync, rename). A crash in between leaves the set-aside lines in both files
//!   (the next resume sets them aside again, so the discarded file may hold them twice); no line
//!   is lost. A line that does not read as its record is kept where it was, with a warning.
//!   (TensorBoard event files are not rewritten: they keep the steps past the checkpoint.)

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{io_err, LearnerError, Result};
use crate::net::{is_policy_weights, NetSpec, PolicyNetwork, QNetwork};
use crate::records::{to_json_line, Baselines, CheckpointMeta, EvalRecord, MetricsLine};
use crate::tensorboard::EventWriter;

/// An open run directory.
pub struct RunDir {
    path: PathBuf,
    metrics: std::fs::File,
    eval: std::fs::File,
    events: EventWriter,
}

impl RunDir {
    /// Create `<out_dir>/<name>`, or `<name>-2`, `<name>-3`... if taken; never overwrites.
    pub fn create(out_dir: &Path, name: &str) -> Result<Self> {
        std::fs::create_dir_all(out_dir).map_err(io_err(out_dir))?;
        let mut k = 1;
        let path = loop {
            let p = if k == 1 {
                out_dir.join(name)
            } else {
                out_dir.join(format!("{name}-{k}"))
            };
            match std::fs::create_dir(&p) {
                Ok(()) => break p,
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => k += 1,
                Err(e) => return Err(io_err(&p)(e)),
            }
        };
        Self::open(path)
    }

    /// Open an existing run directory for appending (a new TensorBoard event file each time).
    pub fn open(path: PathBuf) -> Result<Self> {
        let append = |name: &str| -> Result<std::fs::File> {
            let p = path.join(name);
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&p)
                .map_err(io_err(&p))
        };
        let metrics = append("metrics.jsonl")?;
        let eval = append("eval.jsonl")?;
        std::fs::create_dir_all(path.join("checkpoints")).map_err(io_err(&path))?;
        let events = EventWriter::create(&path).map_err(|e| LearnerError::Io {
            path: path.clone(),
            source: std::io::Error::other(e.to_string()),
        })?;
        Ok(Self {
            path,
            metrics,
            eval,
            events,
        })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write a whole file in the run directory.
    pub fn write(&self, name: &str, contents: &[u8]) -> Result<()> {
        let p = self.path.join(name);
        std::fs::write(&p, contents).map_err(io_err(&p))
    }

    /// Write `baselines.json`.
    pub fn write_baselines(&self, baselines: &Baselines) -> Result<()> {
        let text = serde_json::to_string_pretty(baselines)
            .map_err(|e| LearnerError::Unsupported(format!("baselines did not serialise: {e}")))?;
        self.write("baselines.json", text.as_bytes())
    }

    /// Append a line to metrics.jsonl and its scalars to the TensorBoard events (step = frames).
    pub fn metrics(&mut self, line: &MetricsLine) -> Result<()> {
        let p = self.path.join("metrics.jsonl");
        writeln!(self.metrics, "{}", to_json_line(line)?).map_err(io_err(&p))?;
        let scalars = line.scalars();
        let named: Vec<(&str, f64)> = scalars.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        let wall_time = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        self.events
            .scalars(line.frames as i64, wall_time, &named)
            .and_then(|()| self.events.flush())
            .map_err(|e| LearnerError::Io {
                path: self.events.path().to_path_buf(),
                source: std::io::Error::other(e.to_string()),
            })
    }

    /// Append one record to eval.jsonl.
    pub fn eval(&mut self, record: &EvalRecord) -> Result<()> {
        let p = self.path.join("eval.jsonl");
        writeln!(self.eval, "{}", to_json_line(record)?).map_err(io_err(&p))
    }
}

/// The files of one checkpoint.
pub struct CheckpointFiles<'a> {
    /// Online weights.
    pub model: &'a [u8],
    /// Target weights (DQN) or empty.
    pub target: &'a [u8],
    /// Optimiser state.
    pub optimizer: &'a [u8],
}

/// Write `checkpoints/frames-<N>/` and point `checkpoints/latest` at it, crash-safely (see the
/// module doc): a checkpoint already there at the same frame count is replaced.
pub fn write_checkpoint(run: &Path, meta: &CheckpointMeta, files: CheckpointFiles<'_>) -> Result<PathBuf> {
    let checkpoints = run.join("checkpoints");
    std::fs::create_dir_all(&checkpoints).map_err(io_err(&checkpoints))?;
    recover(&checkpoints)?;
    let name = format!("frames-{}", meta.frames);
    let tmp = checkpoints.join(format!(".{name}{TMP_SUFFIX}"));
    std::fs::create_dir(&tmp).map_err(io_err(&tmp))?;
    let put = |file: &str, bytes: &[u8]| write_synced(&tmp.join(file), bytes);
    put("model.safetensors", files.model)?;
    if !files.target.is_empty() {
        put("target.safetensors", files.target)?;
    }
    put("optimizer.safetensors", files.optimizer)?;
    let json = serde_json::to_vec_pretty(meta).map_err(|e| LearnerError::Unsupported(e.to_string()))?;
    // Last: a folder with checkpoint.json is complete.
    put(META, &json)?;
    sync_dir(&tmp)?;
    let dir = checkpoints.join(&name);
    let aside = checkpoints.join(format!(".{name}{OLD_SUFFIX}"));
    let replacing = dir.exists();
    if replacing {
        std::fs::rename(&dir, &aside).map_err(io_err(&dir))?;
    }
    std::fs::rename(&tmp, &dir).map_err(io_err(&dir))?;
    sync_dir(&checkpoints)?;
    replace_file(&checkpoints.join(LATEST), name.as_bytes())?;
    if replacing {
        std::fs::remove_dir_all(&aside).map_err(io_err(&aside))?;
    }
    Ok(dir)
}

const META: &str = "checkpoint.json";
const LATEST: &str = "latest";
const TMP_SUFFIX: &str = ".tmp";
const OLD_SUFFIX: &str = ".old";

/// The frame count of a checkpoint folder's name, and whether it is a set-aside `.frames-<N>.old`
/// (`.tmp` folders and other names are none).
fn checkpoint_name(name: &str) -> Option<(u64, bool)> {
    if let Some(n) = name.strip_prefix("frames-") {
        return n.parse().ok().map(|n| (n, false));
    }
    let n = name.strip_prefix(".frames-")?.strip_suffix(OLD_SUFFIX)?;
    n.parse().ok().map(|n| (n, true))
}

/// The newest complete checkpoint folder under `checkpoints/` (highest frame count; at equal
/// counts `frames-<N>` before a set-aside `.frames-<N>.old`).
fn newest_complete(checkpoints: &Path) -> Option<PathBuf> {
    std::fs::read_dir(checkpoints)
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let (frames, aside) = checkpoint_name(e.file_name().to_str()?)?;
            let dir = e.path();
            dir.join(META).is_file().then_some(((frames, !aside), dir))
        })
        .max_by_key(|(key, _)| *key)
        .map(|(_, dir)| dir)
}

/// Clear what an interrupted [`write_checkpoint`] left in `checkpoints/`: `.tmp` folders are
/// removed; a set-aside `.frames-<N>.old` is removed if `frames-<N>` is complete, else put back.
fn recover(checkpoints: &Path) -> Result<()> {
    let entries = std::fs::read_dir(checkpoints).map_err(io_err(checkpoints))?;
    let mut changed = false;
    for e in entries {
        let e = e.map_err(io_err(checkpoints))?;
        let Some(name) = e.file_name().to_str().map(str::to_string) else {
            continue;
        };
        let path = e.path();
        if !path.is_dir() {
            continue;
        }
        if name.starts_with(".frames-") && name.ends_with(TMP_SUFFIX) {
            tracing::warn!(folder = %path.display(), "removing an unfinished checkpoint");
            std::fs::remove_dir_all(&path).map_err(io_err(&path))?;
            changed = true;
        } else if let Some((frames, true)) = checkpoint_name(&name) {
            let dir = checkpoints.join(format!("frames-{frames}"));
            if dir.join(META).is_file() {
                std::fs::remove_dir_all(&path).map_err(io_err(&path))?;
            } else {
                tracing::warn!(folder = %dir.display(), "putting back a checkpoint set aside by an unfinished replacement");
                if dir.exists() {
                    std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
                }
                std::fs::rename(&path, &dir).map_err(io_err(&dir))?;
            }
            changed = true;
        }
    }
    if changed {
        sync_dir(checkpoints)?;
    }
    Ok(())
}

/// Resolve a checkpoint folder: a folder with `checkpoint.json`, or a run directory (the folder
/// `checkpoints/latest` names; if that is missing or incomplete, with a warning, the newest
/// complete checkpoint folder). Unfinished `.tmp` folders are never returned.
pub fn find_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.join(META).is_file() {
        return Ok(path.to_path_buf());
    }
    let checkpoints = path.join("checkpoints");
    let named = std::fs::read_to_string(checkpoints.join(LATEST))
        .ok()
        .map(|s| s.trim().to_string());
    if let Some(name) = &named {
        let dir = checkpoints.join(name);
        if !name.is_empty() && !name.ends_with(TMP_SUFFIX) && dir.join(META).is_file() {
            return Ok(dir);
        }
    }
    let Some(found) = newest_complete(&checkpoints) else {
        return Err(match named {
            None => LearnerError::Checkpoint {
                path: path.to_path_buf(),
                reason: "neither a checkpoint folder (no checkpoint.json) nor a run directory (no checkpoints/latest)"
                    .into(),
            },
            Some(name) => LearnerError::Checkpoint {
                path: checkpoints.join(name),
                reason:
                    "checkpoints/latest names a folder without checkpoint.json, and no other checkpoint is complete"
                        .into(),
            },
        });
    };
    tracing::warn!(
        latest = named.as_deref().unwrap_or("(missing)"),
        using = %found.display(),
        "checkpoints/latest names no complete checkpoint (a crash while checkpointing?): using the newest complete one"
    );
    Ok(found)
}

/// Write `bytes` to a new file at `path` and fsync it.
fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = std::fs::File::create(path).map_err(io_err(path))?;
    f.write_all(bytes).and_then(|()| f.sync_all()).map_err(io_err(path))
}

/// Fsync a folder, so the names created or renamed in it are durable (a no-op off Unix).
fn sync_dir(dir: &Path) -> Result<()> {
    #[cfg(unix)]
    std::fs::File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(io_err(dir))?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Replace the file at `path` whole: a temporary file beside it (`.<name>.tmp`), fsynced, renamed
/// over it, the folder fsynced. A crash leaves the old contents or the new, never a mix.
pub fn replace_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else {
        return Err(io_err(path)(std::io::Error::other("not a file path")));
    };
    let tmp = dir.join(format!(".{}{TMP_SUFFIX}", name.to_string_lossy()));
    write_synced(&tmp, bytes)?;
    std::fs::rename(&tmp, path).map_err(io_err(path))?;
    sync_dir(dir)
}

/// What [`set_aside_after`] did to one record file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SetAside {
    /// Lines kept (their `frames` at most the checkpoint's).
    pub kept: usize,
    /// Lines moved to the `.discarded.jsonl` file beside it.
    pub discarded: usize,
    /// Lines (numbered from 1) that did not read as their record, kept where they were.
    pub unreadable: Vec<usize>,
    /// The file ended in a line cut short (no newline, not a record: a crash mid-write). It is
    /// moved aside with the lines past the checkpoint (counted in `discarded`), so the next line
    /// appended does not join it.
    pub torn: bool,
}

/// Make the run's history end at a checkpoint of `frames` frames (on resume): every line of
/// metrics.jsonl and eval.jsonl whose `frames` is greater moves, as it was, to the end of
/// `metrics.discarded.jsonl` / `eval.discarded.jsonl`, and the kept lines are rewritten atomically
/// in their order. Files with nothing to set aside are left untouched. Returns what was done to
/// `(metrics.jsonl, eval.jsonl)`. Call it before [`RunDir::open`] (which appends to the files).
pub fn set_aside_after(run: &Path, frames: u64) -> Result<(SetAside, SetAside)> {
    let metrics = set_aside_lines::<MetricsLine>(run, "metrics", frames, |m| m.frames)?;
    let eval = set_aside_lines::<EvalRecord>(run, "eval", frames, |r| r.frames)?;
    Ok((metrics, eval))
}

fn set_aside_lines<T: serde::de::DeserializeOwned>(
    run: &Path,
    stem: &str,
    frames: u64,
    frames_of: fn(&T) -> u64,
) -> Result<SetAside> {
    let path = run.join(format!("{stem}.jsonl"));
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(SetAside::default()),
        Err(e) => return Err(io_err(&path)(e)),
    };
    let mut done = SetAside::default();
    let (mut kept, mut past) = (String::new(), String::new());
    let last = text.lines().count();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let to = match serde_json::from_str::<T>(line) {
            Ok(r) if frames_of(&r) > frames => {
                done.discarded += 1;
                &mut past
            }
            Ok(_) => {
                done.kept += 1;
                &mut kept
            }
            Err(_) if i + 1 == last && !text.ends_with('\n') => {
                tracing::warn!(file = %path.display(), line = i + 1,
                    "the last line was cut short (a crash mid-write): set aside");
                done.torn = true;
                done.discarded += 1;
                &mut past
            }
            Err(e) => {
                tracing::warn!(file = %path.display(), line = i + 1, error = %e,
                    "a line that does not read as its record is kept as it is");
                done.unreadable.push(i + 1);
                done.kept += 1;
                &mut kept
            }
        };
        to.push_str(line);
        to.push('\n');
    }
    if done.discarded == 0 {
        return Ok(done);
    }
    let aside = run.join(format!("{stem}.discarded.jsonl"));
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&aside)
        .map_err(io_err(&aside))?;
    f.write_all(past.as_bytes())
        .and_then(|()| f.sync_all())
        .map_err(io_err(&aside))?;
    replace_file(&path, kept.as_bytes())?;
    tracing::warn!(file = %path.display(), checkpoint_frames = frames, kept = done.kept, set_aside = done.discarded,
        to = %aside.display(), "lines written after the checkpoint set aside");
    Ok(done)
}

/// Read a checkpoint's metadata.
pub fn read_meta(dir: &Path) -> Result<CheckpointMeta> {
    let p = dir.join("checkpoint.json");
    let text = std::fs::read(&p).map_err(io_err(&p))?;
    serde_json::from_slice(&text).map_err(|e| LearnerError::Checkpoint {
        path: p,
        reason: format!("bad checkpoint.json: {e}"),
    })
}

/// A checkpoint file and what loads its bytes into a network (`restore_checkpoint`).
pub type NetworkFile<'a> = (&'a str, &'a dyn Fn(&[u8]) -> Result<()>);

/// Restore a checkpoint folder `dir` (its `meta` read): each `(file, load)` of `networks` gets
/// the bytes of its file, `adam` the optimiser's state. Refused, naming the checkpoint, when the
/// checkpoint's network is not `spec` or a file does not load.
pub fn restore_checkpoint(
    dir: &Path,
    meta: &CheckpointMeta,
    spec: &NetSpec,
    networks: &[NetworkFile],
    adam: &mut orla_models::optim::Adam,
) -> Result<()> {
    let refused = |reason: String| LearnerError::Checkpoint {
        path: dir.to_path_buf(),
        reason,
    };
    if meta.net != *spec {
        return Err(refused(format!(
            "network {:?} differs from the configuration's {spec:?}",
            meta.net
        )));
    }
    for (file, load) in networks {
        load(&read_file(dir, file)?).map_err(|e| refused(e.to_string()))?;
    }
    adam.load_state_safetensors(&read_file(dir, "optimizer.safetensors")?)
        .map_err(|e| refused(e.to_string()))
}

/// Read one file of a checkpoint.
pub fn read_file(dir: &Path, name: &str) -> Result<Vec<u8>> {
    let p = dir.join(name);
    std::fs::read(&p).map_err(io_err(&p))
}

/// Rebuild the online network of a checkpoint (a checkpoint folder or a run directory). A PPO
/// checkpoint (told by its weight names, see [`is_policy_weights`]) loads as its policy, whose
/// logits then stand for the Q-values: `greedy` is the policy's greedy action.
pub fn load_network(path: &Path) -> Result<(QNetwork, CheckpointMeta)> {
    let dir = find_checkpoint(path)?;
    let meta = read_meta(&dir)?;
    let bytes = read_file(&dir, "model.safetensors")?;
    let bad = |e: LearnerError| LearnerError::Checkpoint {
        path: dir.clone(),
        reason: e.to_string(),
    };
    let device = candle_core::Device::Cpu;
    let net = if is_policy_weights(&bytes).map_err(bad)? {
        QNetwork::from_policy(PolicyNetwork::new(meta.net, 0, &device)?)
    } else {
        QNetwork::new(meta.net, 0, &device)?
    };
    net.load_bytes(&bytes).map_err(bad)?;
    Ok((net, meta))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("orla-rundir-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(dir.join("checkpoints")).unwrap();
        dir
    }

    fn meta(frames: u64) -> CheckpointMeta {
        let text = format!(
            r#"{{"net":{{"input":{{"input":"pixels","channels":6,"height":48,"width":48}},"num_actions":3}},"method":"cnn","domain":"column-balls","frames":{frames},"episodes":0,"updates":0,"epsilon":1.0}}"#
        );
        serde_json::from_str(&text).unwrap()
    }

    fn write(run: &Path, frames: u64, model: &[u8]) -> PathBuf {
        let files = CheckpointFiles {
            model,
            target: b"target",
            optimizer: b"adam",
        };
        write_checkpoint(run, &meta(frames), files).unwrap()
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_checkpoint_is_complete_and_named_by_latest_with_nothing_left_over() {
        let run = scratch("write");
        let dir = write(&run, 100, b"m100");
        assert_eq!(dir, run.join("checkpoints/frames-100"));
        assert_eq!(find_checkpoint(&run).unwrap(), dir);
        assert_eq!(read_meta(&dir).unwrap().frames, 100);
        assert_eq!(
            names(&dir),
            [
                "checkpoint.json",
                "model.safetensors",
                "optimizer.safetensors",
                "target.safetensors"
            ]
        );
        assert_eq!(names(&run.join("checkpoints")), ["frames-100", "latest"]);
        std::fs::remove_dir_all(&run).ok();
    }

    #[test]
    fn a_crash_mid_write_leaves_the_previous_checkpoint_found() {
        let run = scratch("crash");
        let ck = run.join("checkpoints");
        write(&run, 100, b"m100");
        // A crash while writing frames-200: its .tmp folder, complete or not, and latest unchanged.
        std::fs::create_dir(ck.join(".frames-200.tmp")).unwrap();
        std::fs::write(ck.join(".frames-200.tmp/model.safetensors"), b"half").unwrap();
        std::fs::write(ck.join(".frames-200.tmp/checkpoint.json"), b"{}").unwrap();
        assert_eq!(find_checkpoint(&run).unwrap(), ck.join("frames-100"));

        // latest names a folder that is gone, or that lacks checkpoint.json: the newest complete.
        write(&run, 300, b"m300");
        std::fs::create_dir(ck.join("frames-400")).unwrap();
        std::fs::write(ck.join("latest"), "frames-400").unwrap();
        assert_eq!(find_checkpoint(&run).unwrap(), ck.join("frames-300"));
        std::fs::write(ck.join("latest"), "frames-999").unwrap();
        assert_eq!(find_checkpoint(&run).unwrap(), ck.join("frames-300"));
        std::fs::remove_file(ck.join("latest")).unwrap();
        assert_eq!(find_checkpoint(&run).unwrap(), ck.join("frames-300"));
        // latest never names an unfinished folder.
        std::fs::write(ck.join("latest"), ".frames-200.tmp").unwrap();
        assert_eq!(find_checkpoint(&run).unwrap(), ck.join("frames-300"));

        // The next write clears the leftovers.
        write(&run, 500, b"m500");
        assert_eq!(
            names(&ck),
            ["frames-100", "frames-300", "frames-400", "frames-500", "latest"]
        );
        assert_eq!(find_checkpoint(&run).unwrap(), ck.join("frames-500"));
        std::fs::remove_dir_all(&run).ok();
    }

    #[test]
    fn no_complete_checkpoint_is_an_error() {
        let run = scratch("none");
        assert!(find_checkpoint(&run).is_err());
        std::fs::create_dir(run.join("checkpoints/.frames-100.tmp")).unwrap();
        std::fs::write(run.join("checkpoints/.frames-100.tmp/checkpoint.json"), b"{}").unwrap();
        std::fs::write(run.join("checkpoints/latest"), "frames-100").unwrap();
        let e = find_checkpoint(&run).unwrap_err().to_string();
        assert!(e.contains("frames-100") && e.contains("no other checkpoint"), "{e}");
        std::fs::remove_dir_all(&run).ok();
    }

    #[test]
    fn a_second_write_at_the_same_frames_replaces_the_first() {
        let run = scratch("replace");
        let ck = run.join("checkpoints");
        write(&run, 100, b"first");
        let dir = write(&run, 100, b"second");
        assert_eq!(read_file(&dir, "model.safetensors").unwrap(), b"second");
        assert_eq!(names(&ck), ["frames-100", "latest"]);
        assert_eq!(find_checkpoint(&run).unwrap(), dir);

        // A crash between setting the old folder aside and renaming the new one in: the set-aside
        // folder is still found, and the next write puts it back before going on.
        std::fs::rename(&dir, ck.join(".frames-100.old")).unwrap();
        assert_eq!(find_checkpoint(&run).unwrap(), ck.join(".frames-100.old"));
        write(&run, 50, b"fifty");
        assert_eq!(names(&ck), ["frames-100", "frames-50", "latest"]);
        assert_eq!(read_file(&dir, "model.safetensors").unwrap(), b"second");
        // A crash after the new one is in, before the set-aside one is deleted.
        std::fs::create_dir(ck.join(".frames-100.old")).unwrap();
        std::fs::write(ck.join(".frames-100.old/checkpoint.json"), b"{}").unwrap();
        write(&run, 100, b"third");
        assert_eq!(names(&ck), ["frames-100", "frames-50", "latest"]);
        assert_eq!(read_file(&dir, "model.safetensors").unwrap(), b"third");
        std::fs::remove_dir_all(&run).ok();
    }

    fn eval_line(frames: u64, env: &str) -> String {
        format!(
            r#"{{"frames":{frames},"weights_version":1,"env":"{env}","split":"train","episodes":2,"mean":1.0,"std":0.0,"sem":0.0,"median":1.0,"normalised":0.5,"oracle":2.0,"random":0.0}}"#
        )
    }

    fn metrics_line(frames: u64) -> String {
        to_json_line(&MetricsLine::new(frames, 1, 2, &crate::records::RunClock::start(), 1.0)).unwrap()
    }

    #[test]
    fn resuming_sets_aside_the_lines_past_the_checkpoint() {
        let run = scratch("aside");
        let m: Vec<String> = [300, 600, 900, 1200].iter().map(|f| metrics_line(*f)).collect();
        std::fs::write(run.join("metrics.jsonl"), format!("{}\n", m.join("\n"))).unwrap();
        let e = [
            eval_line(0, "a"),
            eval_line(600, "a"),
            eval_line(1200, "a"),
            eval_line(600, "b"),
            "{\"frames\": 9000, cut".to_string(),
        ];
        std::fs::write(run.join("eval.jsonl"), e.join("\n")).unwrap();
        std::fs::write(
            run.join("eval.discarded.jsonl"),
            format!("{}\n", eval_line(5, "earlier")),
        )
        .unwrap();

        let (metrics, eval) = set_aside_after(&run, 600).unwrap();
        assert_eq!((metrics.kept, metrics.discarded), (2, 2));
        // The cut last line (no newline) goes aside with the lines past the checkpoint.
        assert_eq!((eval.kept, eval.discarded, eval.torn), (3, 2, true));
        assert!(eval.unreadable.is_empty());
        let read = |name: &str| std::fs::read_to_string(run.join(name)).unwrap();
        assert_eq!(read("metrics.jsonl"), format!("{}\n{}\n", m[0], m[1]));
        assert_eq!(read("metrics.discarded.jsonl"), format!("{}\n{}\n", m[2], m[3]));
        assert_eq!(read("eval.jsonl"), format!("{}\n{}\n{}\n", e[0], e[1], e[3]));
        assert_eq!(
            read("eval.discarded.jsonl"),
            format!("{}\n{}\n{}\n", eval_line(5, "earlier"), e[2], e[4])
        );
        // The kept metrics read back as records, in order.
        let back: Vec<MetricsLine> = crate::records::read_jsonl(&run.join("metrics.jsonl")).unwrap();
        assert_eq!(back.iter().map(|l| l.frames).collect::<Vec<_>>(), [300, 600]);

        // Nothing past the checkpoint: the files are left as they are; no temporary file stays.
        let (metrics, _) = set_aside_after(&run, 600).unwrap();
        assert_eq!((metrics.kept, metrics.discarded), (2, 0));
        assert_eq!(read("metrics.discarded.jsonl"), format!("{}\n{}\n", m[2], m[3]));
        assert!(!names(&run).iter().any(|n| n.ends_with(".tmp")), "{:?}", names(&run));
        // A line that does not read, in the middle (it ends in a newline), stays where it is.
        let middle = format!("{}\nnot a record\n{}\n", m[0], m[1]);
        std::fs::write(run.join("metrics.jsonl"), &middle).unwrap();
        let (metrics, _) = set_aside_after(&run, 600).unwrap();
        assert_eq!(
            (metrics.kept, metrics.unreadable.clone(), metrics.torn),
            (3, vec![2], false)
        );
        assert_eq!(read("metrics.jsonl"), middle);
        // A cut last line alone (nothing past the checkpoint) still goes aside, so that the next
        // line appended starts a line of its own.
        std::fs::write(run.join("metrics.jsonl"), format!("{}\n{{\"frames\": 6", m[0])).unwrap();
        let (metrics, _) = set_aside_after(&run, 600).unwrap();
        assert_eq!((metrics.kept, metrics.discarded, metrics.torn), (1, 1, true));
        assert_eq!(read("metrics.jsonl"), format!("{}\n", m[0]));
        // A run directory without records yet.
        let empty = scratch("aside-empty");
        assert_eq!(set_aside_after(&empty, 0).unwrap(), Default::default());
        std::fs::remove_dir_all(&run).ok();
        std::fs::remove_dir_all(&empty).ok();
    }
}
