//! The run records: one Rust type for each line or file a run writes, used both to write it and
//! to read it back (curves, eval, resume, reports), so each format has exactly one definition.
//!
//! - [`MetricsLine`]: a line of `metrics.jsonl` (and of the TensorBoard scalars beside it). Names
//!   follow CleanRL's `charts/...`, `losses/...` convention; every line carries a UTC timestamp
//!   and the wall-clock seconds since the process started.
//! - [`EvalRecord`]: a line of `eval.jsonl`, one instance's evaluation of one weights version.
//! - [`CheckpointMeta`]: `checkpoint.json`, the counters and network of a checkpoint.
//! - [`Baselines`]: `baselines.json`, the oracle and random ends of every evaluated instance.
//!
//! The metrics' wall-clock fields (`time`, `wall_s`, `charts/fps`, `charts/updates_per_s`) are the
//! only ones that differ between two runs of one serial config ([`MetricsLine::WALL_CLOCK_FIELDS`]);
//! eval records carry none, so a serial run's eval.jsonl is byte-for-byte repeatable.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::SystemTime;

use orla_envs::baseline::{normalised_score, Stats};
use orla_envs::EnvSpec;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config::Method;
use crate::error::{io_err, LearnerError, Result};
use crate::net::NetSpec;

/// The current UTC time as RFC 3339 with milliseconds (`2026-12-17T14:20:50.123Z`).
pub fn utc_now() -> String {
    humantime::format_rfc3339_millis(SystemTime::now()).to_string()
}

/// Where a run's clock started, for the `time` and `wall_s` of its records.
#[derive(Debug, Clone, Copy)]
pub struct RunClock(std::time::Instant);

impl RunClock {
    /// A clock starting now.
    pub fn start() -> Self {
        Self(std::time::Instant::now())
    }

    /// Seconds since the start.
    pub fn seconds(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}

/// The losses and statistics of the latest update, by algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UpdateFields {
    /// DQN: mean Huber TD loss.
    #[serde(rename = "losses/td", default, skip_serializing_if = "Option::is_none")]
    pub td_loss: Option<f64>,
    /// DQN: mean `Q(s, a)` of the batch.
    #[serde(rename = "charts/mean_q", default, skip_serializing_if = "Option::is_none")]
    pub mean_q: Option<f64>,
    /// PPO: clipped surrogate loss.
    #[serde(rename = "losses/policy", default, skip_serializing_if = "Option::is_none")]
    pub policy_loss: Option<f64>,
    /// PPO: value loss.
    #[serde(rename = "losses/value", default, skip_serializing_if = "Option::is_none")]
    pub value_loss: Option<f64>,
    /// PPO: policy entropy.
    #[serde(rename = "losses/entropy", default, skip_serializing_if = "Option::is_none")]
    pub entropy: Option<f64>,
    /// PPO: estimated KL between the old and new policy.
    #[serde(rename = "charts/approx_kl", default, skip_serializing_if = "Option::is_none")]
    pub approx_kl: Option<f64>,
    /// PPO: share of clipped ratios.
    #[serde(rename = "charts/clipfrac", default, skip_serializing_if = "Option::is_none")]
    pub clipfrac: Option<f64>,
    /// Gradient norm before clipping (both algorithms).
    #[serde(rename = "charts/grad_norm", default, skip_serializing_if = "Option::is_none")]
    pub grad_norm: Option<f64>,
}

/// What only the distributed learner measures: membership, network health, policy lag.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DistributedFields {
    /// Newest weights version published.
    #[serde(rename = "weights/version")]
    pub weights_version: u64,
    /// Updates per second over the interval (wall clock).
    #[serde(rename = "charts/updates_per_s")]
    pub updates_per_s: f64,
    /// Mean weights-version difference between the learner and the chunks it ingested.
    #[serde(rename = "charts/policy_lag")]
    pub policy_lag: f64,
    /// Actors with a live stream.
    #[serde(rename = "members/actors")]
    pub actors: u64,
    /// Eval actors up.
    #[serde(rename = "members/eval")]
    pub eval_actors: u64,
    /// Messages that did not decode.
    #[serde(rename = "net/garbage")]
    pub garbage: u64,
    /// Messages dropped because a receive queue was full.
    #[serde(rename = "net/overflow")]
    pub overflow: u64,
    /// Messages that decoded but were refused, in all.
    #[serde(rename = "net/rejected")]
    pub rejected: u64,
    /// Chunks missing from actors' sequences.
    #[serde(rename = "net/lost_chunks")]
    pub lost_chunks: u64,
}

/// Refused messages by reason (`net/rejected/<reason>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Rejected {
    /// Chunks for an instance the run does not train.
    #[serde(rename = "net/rejected/instance")]
    pub instance: u64,
    /// Chunks older than their stream's next sequence number.
    #[serde(rename = "net/rejected/stale")]
    pub stale: u64,
    /// Transitions the network cannot read.
    #[serde(rename = "net/rejected/transition")]
    pub transition: u64,
    /// Chunks on another actor's or instance's key.
    #[serde(rename = "net/rejected/key")]
    pub key: u64,
    /// Eval results not from an eval actor of the run, or for no instance of it.
    #[serde(rename = "net/rejected/eval")]
    pub eval: u64,
}

impl Rejected {
    /// Every refusal.
    pub fn total(&self) -> u64 {
        self.instance + self.stale + self.transition + self.key + self.eval
    }
}

/// Per-training-instance values, keyed by the instance's spec string.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PerInstance {
    /// Mean of the recent training returns (`charts/return/<instance>`).
    pub returns: BTreeMap<String, f64>,
    /// Replay fill, 0..=1 (`buffer/fill/<instance>`, distributed).
    pub buffer_fill: BTreeMap<String, f64>,
    /// Replay length (`buffer/len/<instance>`, distributed).
    pub buffer_len: BTreeMap<String, u64>,
}

const RETURN_PREFIX: &str = "charts/return/";
const FILL_PREFIX: &str = "buffer/fill/";
const LEN_PREFIX: &str = "buffer/len/";

impl Serialize for PerInstance {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = s.serialize_map(Some(
            self.returns.len() + self.buffer_fill.len() + self.buffer_len.len(),
        ))?;
        for (k, v) in &self.buffer_fill {
            map.serialize_entry(&format!("{FILL_PREFIX}{k}"), v)?;
        }
        for (k, v) in &self.buffer_len {
            map.serialize_entry(&format!("{LEN_PREFIX}{k}"), v)?;
        }
        for (k, v) in &self.returns {
            map.serialize_entry(&format!("{RETURN_PREFIX}{k}"), v)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for PerInstance {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error;
        let raw = BTreeMap::<String, serde_json::Value>::deserialize(d)?;
        let mut out = Self::default();
        for (key, value) in raw {
            let number = || {
                value
                    .as_f64()
                    .ok_or_else(|| D::Error::custom(format!("{key}: not a number")))
            };
            if let Some(name) = key.strip_prefix(RETURN_PREFIX) {
                out.returns.insert(name.to_string(), number()?);
            } else if let Some(name) = key.strip_prefix(FILL_PREFIX) {
                out.buffer_fill.insert(name.to_string(), number()?);
            } else if let Some(name) = key.strip_prefix(LEN_PREFIX) {
                let len = value
                    .as_u64()
                    .ok_or_else(|| D::Error::custom(format!("{key}: not a count")))?;
                out.buffer_len.insert(name.to_string(), len);
            } else {
                return Err(D::Error::custom(format!("unknown metrics field `{key}`")));
            }
        }
        Ok(out)
    }
}

/// One line of `metrics.jsonl`: the counters of a run at one moment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsLine {
    /// Environment frames so far.
    pub frames: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Updates (optimiser steps) done.
    pub updates: u64,
    /// PPO iterations (rollout + update) done.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iterations: Option<u64>,
    /// UTC time of the line (RFC 3339).
    pub time: String,
    /// Wall-clock seconds since the process started.
    pub wall_s: f64,
    /// Frames per second over the interval since the previous line (wall clock).
    #[serde(rename = "charts/fps")]
    pub fps: f64,
    /// Exploration rate (DQN).
    #[serde(rename = "charts/epsilon", default, skip_serializing_if = "Option::is_none")]
    pub epsilon: Option<f64>,
    /// The latest update's statistics (absent before the first).
    #[serde(flatten)]
    pub update: UpdateFields,
    /// The distributed learner's fields.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub distributed: Option<DistributedFields>,
    /// The distributed learner's refusals by reason.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub rejected_by: Option<Rejected>,
    /// Returns and buffers per training instance.
    #[serde(flatten)]
    pub per_instance: PerInstance,
}

impl MetricsLine {
    /// The fields that depend on the wall clock, and so differ between two runs of one config.
    pub const WALL_CLOCK_FIELDS: [&'static str; 4] = ["time", "wall_s", "charts/fps", "charts/updates_per_s"];

    /// A line with the counters, stamped now; the optional parts start empty.
    pub fn new(frames: u64, episodes: u64, updates: u64, clock: &RunClock, fps: f64) -> Self {
        Self {
            frames,
            episodes,
            updates,
            iterations: None,
            time: utc_now(),
            wall_s: clock.seconds(),
            fps,
            epsilon: None,
            update: UpdateFields::default(),
            distributed: None,
            rejected_by: None,
            per_instance: PerInstance::default(),
        }
    }

    /// Every numeric field under its metrics name except `frames` (the step), as TensorBoard's
    /// scalars are written.
    pub fn scalars(&self) -> Vec<(String, f64)> {
        let Ok(serde_json::Value::Object(map)) = serde_json::to_value(self) else {
            return Vec::new();
        };
        map.into_iter()
            .filter(|(k, _)| k != "frames")
            .filter_map(|(k, v)| v.as_f64().map(|x| (k, x)))
            .collect()
    }
}

/// One evaluation of one instance: a line of `eval.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    /// Training frames seen when evaluated.
    pub frames: u64,
    /// The weights version evaluated: the learner's publication counter in a distributed run, the
    /// number of updates in a serial one (every update makes new weights).
    #[serde(default)]
    pub weights_version: u64,
    /// The instance.
    pub env: String,
    /// `train`, `test`, or `eval` outside a run.
    pub split: Split,
    /// Episodes.
    pub episodes: usize,
    /// Mean return.
    pub mean: f64,
    /// Standard deviation of the returns.
    pub std: f64,
    /// Standard error of the mean.
    pub sem: f64,
    /// Median return.
    pub median: f64,
    /// `(mean − random) / (oracle − random)`, if the ends differ.
    pub normalised: Option<f64>,
    /// Oracle mean on the same seeds.
    pub oracle: f64,
    /// Random mean on the same seeds.
    pub random: f64,
    /// How often the policy took each action (by index) over the episodes: a policy stuck on one
    /// action shows here. Counted by `orla eval` (so in a campaign's `final.jsonl`); empty where
    /// not counted (the in-run evaluations).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub action_counts: Vec<u64>,
}

/// Whether an instance is trained on or only tested.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// One of the run's training instances.
    Train,
    /// A zero-shot test instance.
    Test,
    /// An instance evaluated outside a run (`orla eval`).
    Eval,
}

impl Split {
    /// `train`, `test` or `eval`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Test => "test",
            Self::Eval => "eval",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Oracle and random returns of an instance on the evaluation seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ends {
    /// Mean oracle return.
    pub oracle: f64,
    /// Mean uniform-random return.
    pub random: f64,
}

impl EvalRecord {
    /// The record of `returns` on `env`, evaluated with weights `weights_version` after `frames`.
    pub fn new(frames: u64, weights_version: u64, env: &EnvSpec, split: Split, returns: &[f64], ends: Ends) -> Self {
        let s = Stats::of(returns);
        Self {
            frames,
            weights_version,
            env: env.to_string(),
            split,
            episodes: s.n,
            mean: s.mean,
            std: s.std,
            sem: s.sem,
            median: s.median,
            normalised: normalised_score(s.mean, ends.random, ends.oracle),
            oracle: ends.oracle,
            random: ends.random,
            action_counts: Vec::new(),
        }
    }

    /// The share of each action in [`Self::action_counts`] (empty where not counted).
    pub fn action_shares(&self) -> Vec<f64> {
        let total: u64 = self.action_counts.iter().sum();
        if total == 0 {
            return Vec::new();
        }
        self.action_counts.iter().map(|&c| c as f64 / total as f64).collect()
    }
}

/// `baselines.json`: the ends of every evaluated instance, by spec string.
pub type Baselines = BTreeMap<String, Ends>;

/// The counters and network description saved with every checkpoint (`checkpoint.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// The network (enough to rebuild it for evaluation).
    pub net: NetSpec,
    /// The method that trained it.
    pub method: Method,
    /// Domain the run trained on.
    pub domain: String,
    /// Environment frames seen.
    pub frames: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Updates done.
    pub updates: u64,
    /// Exploration rate at the time.
    pub epsilon: f64,
    /// Weights versions published so far (distributed runs; 0 in serial mode).
    #[serde(default)]
    pub weights_version: u64,
    /// The learner incarnation that wrote it (distributed runs; 0 in serial mode): a resumed
    /// learner's is larger.
    #[serde(default)]
    pub incarnation: u64,
}

/// Read every line of a JSON-lines file as `T`, naming the file and line of the first bad one. A
/// last line without its newline that does not read is skipped: a writer is appending it, or died
/// mid-write (a resume sets such a line aside, see `rundir::set_aside_after`).
pub fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let last = text.lines().count();
    let mut records = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(l) {
            Ok(r) => records.push(r),
            Err(_) if i + 1 == last && !text.ends_with('\n') => {
                tracing::debug!(file = %path.display(), line = i + 1, "a last line still being written: skipped");
            }
            Err(e) => {
                return Err(LearnerError::Record {
                    path: path.to_path_buf(),
                    line: i + 1,
                    reason: e.to_string(),
                })
            }
        }
    }
    Ok(records)
}

/// Serialise a record as one JSON line (without the newline).
pub fn to_json_line(record: &impl Serialize) -> Result<String> {
    serde_json::to_string(record).map_err(|e| LearnerError::Unsupported(format!("a record did not serialise: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn action_counts_are_omitted_when_not_counted_and_read_as_shares() {
        let spec = EnvSpec::parse("column-balls:balls=2").unwrap();
        let ends = Ends {
            oracle: 1.0,
            random: 0.0,
        };
        let mut r = EvalRecord::new(10, 1, &spec, Split::Eval, &[0.5, 1.0], ends);
        let line = serde_json::to_string(&r).unwrap();
        assert!(!line.contains("action_counts"), "{line}");
        assert_eq!(
            serde_json::from_str::<EvalRecord>(&line).unwrap(),
            r,
            "older records read"
        );
        assert!(r.action_shares().is_empty());
        r.action_counts = vec![6, 0, 2];
        let back: EvalRecord = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(back.action_counts, [6, 0, 2]);
        assert_eq!(back.action_shares(), [0.75, 0.0, 0.25]);
    }

    fn line() -> MetricsLine {
        let mut m = MetricsLine::new(5000, 12, 1000, &RunClock::start(), 123.5);
        m.epsilon = Some(0.88);
        m.update.td_loss = Some(f64::from(0.25f32));
        m.update.grad_norm = Some(1.5);
        m.per_instance.returns.insert("column-balls:balls=2".into(), -1.5);
        m
    }

    #[test]
    fn a_metrics_line_reads_back_as_written_with_its_flat_names() {
        let m = line();
        let text = to_json_line(&m).unwrap();
        for key in [
            "\"charts/epsilon\"",
            "\"losses/td\"",
            "\"charts/return/column-balls:balls=2\"",
            "\"time\"",
        ] {
            assert!(text.contains(key), "{key} in {text}");
        }
        assert!(!text.contains("losses/policy"), "absent fields are left out: {text}");
        let back: MetricsLine = serde_json::from_str(&text).unwrap();
        assert_eq!(back, m);

        let mut d = line();
        d.distributed = Some(DistributedFields {
            weights_version: 7,
            actors: 2,
            ..DistributedFields::default()
        });
        d.rejected_by = Some(Rejected {
            key: 3,
            ..Rejected::default()
        });
        d.per_instance.buffer_len.insert("column-balls:balls=2".into(), 640);
        d.per_instance.buffer_fill.insert("column-balls:balls=2".into(), 0.5);
        let back: MetricsLine = serde_json::from_str(&to_json_line(&d).unwrap()).unwrap();
        assert_eq!(back, d);
    }

    #[test]
    fn an_unknown_metrics_field_is_refused_by_name() {
        let mut v = serde_json::to_value(line()).unwrap();
        v["charts/made_up"] = 1.0.into();
        let e = serde_json::from_value::<MetricsLine>(v).unwrap_err();
        assert!(e.to_string().contains("charts/made_up"), "{e}");
    }

    #[test]
    fn scalars_are_every_number_but_the_step() {
        let names: Vec<String> = line().scalars().into_iter().map(|(k, _)| k).collect();
        assert!(names.contains(&"charts/epsilon".to_string()));
        assert!(names.contains(&"charts/return/column-balls:balls=2".to_string()));
        assert!(!names.contains(&"frames".to_string()));
        assert!(!names.contains(&"time".to_string()));
    }

    #[test]
    fn records_written_before_versions_and_times_still_read() {
        let old = r#"{"frames":25000,"env":"column-balls:balls=2","split":"train","episodes":20,"mean":1.0,"std":0.0,"sem":0.0,"median":1.0,"normalised":0.5,"oracle":2.0,"random":0.0}"#;
        let r: EvalRecord = serde_json::from_str(old).unwrap();
        assert_eq!((r.weights_version, r.split), (0, Split::Train));
        let meta = r#"{"net":{"input":{"input":"pixels","channels":6,"height":48,"width":48},"num_actions":3},"method":"cnn","domain":"column-balls","frames":1,"episodes":0,"updates":0,"epsilon":1.0}"#;
        let m: CheckpointMeta = serde_json::from_str(meta).unwrap();
        assert_eq!(m.method, Method::Cnn);
    }

    #[test]
    fn a_bad_line_names_its_file_and_line() {
        let dir = std::env::temp_dir().join(format!("orla-records-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("eval.jsonl");
        std::fs::write(&p, "\n{\"frames\": 1}\n").unwrap();
        let e = read_jsonl::<EvalRecord>(&p).unwrap_err().to_string();
        assert!(e.contains("eval.jsonl") && e.contains("line 2"), "{e}");
        // A last line without its newline (being appended, or cut by a crash) is skipped; with
        // its newline it is a bad line like any other.
        let m = to_json_line(&line()).unwrap();
        std::fs::write(&p, format!("{m}\n{{\"frames\": 50")).unwrap();
        assert_eq!(read_jsonl::<MetricsLine>(&p).unwrap().len(), 1);
        std::fs::write(&p, format!("{m}\n{{\"frames\": 50\n")).unwrap();
        let e = read_jsonl::<MetricsLine>(&p).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
