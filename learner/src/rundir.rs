//! The run directory: everything a run leaves behind, and checkpoints.
//!
//! ```text
//! <out_dir>/<name>/
//!   config.toml          the resolved configuration
//!   baselines.json       oracle and random returns of every instance on the evaluation seeds (records::Baselines)
//!   metrics.jsonl        one records::MetricsLine per `train.log_every` frames
//!   events.out.tfevents.*  the same scalars for TensorBoard (step = frames)
//!   eval.jsonl           one records::EvalRecord per instance per evaluation
//!   checkpoints/
//!     latest             the name of the newest checkpoint folder
//!     frames-<N>/        model.safetensors, target.safetensors, optimizer.safetensors, checkpoint.json
//! ```
//!
//! Replay buffers are not checkpointed: a resumed run refills them.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{io_err, LearnerError, Result};
use crate::net::{is_policy_weights, PolicyNetwork, QNetwork};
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

/// Write `checkpoints/frames-<N>/` and point `checkpoints/latest` at it.
pub fn write_checkpoint(run: &Path, meta: &CheckpointMeta, files: CheckpointFiles<'_>) -> Result<PathBuf> {
    let name = format!("frames-{}", meta.frames);
    let dir = run.join("checkpoints").join(&name);
    std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
    let put = |file: &str, bytes: &[u8]| -> Result<()> {
        let p = dir.join(file);
        std::fs::write(&p, bytes).map_err(io_err(&p))
    };
    put("model.safetensors", files.model)?;
    if !files.target.is_empty() {
        put("target.safetensors", files.target)?;
    }
    put("optimizer.safetensors", files.optimizer)?;
    let json = serde_json::to_vec_pretty(meta).map_err(|e| LearnerError::Unsupported(e.to_string()))?;
    put("checkpoint.json", &json)?;
    let latest = run.join("checkpoints").join("latest");
    std::fs::write(&latest, name.as_bytes()).map_err(io_err(&latest))?;
    Ok(dir)
}

/// Resolve a checkpoint folder: a folder with `checkpoint.json`, or a run directory (its latest).
pub fn find_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.join("checkpoint.json").is_file() {
        return Ok(path.to_path_buf());
    }
    let latest = path.join("checkpoints").join("latest");
    let name = std::fs::read_to_string(&latest).map_err(|_| LearnerError::Checkpoint {
        path: path.to_path_buf(),
        reason: "neither a checkpoint folder (no checkpoint.json) nor a run directory (no checkpoints/latest)".into(),
    })?;
    let dir = path.join("checkpoints").join(name.trim());
    if !dir.join("checkpoint.json").is_file() {
        return Err(LearnerError::Checkpoint {
            path: dir,
            reason: "checkpoints/latest names a folder without checkpoint.json".into(),
        });
    }
    Ok(dir)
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
