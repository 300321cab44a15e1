//! The message types. Each implements [`Message`] with the invariants its receiver relies on.
//!
//! Sizes are bounded twice: by the codec's byte limit, and here by counts that make sense for orla
//! (at most [`MAX_NODES`] objects a graph, [`MAX_FRAME_SIDE`]-pixel frames, [`MAX_NAME_LEN`]-byte
//! names), so that a receiver never sizes a buffer from an unchecked field.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, MessageKind};

/// Most objects in one frame or graph.
pub const MAX_NODES: usize = 64;
/// Most node features.
pub const MAX_FEATURES: usize = 64;
/// Largest frame side in pixels.
pub const MAX_FRAME_SIDE: usize = 1024;
/// Most frames in one batch.
pub const MAX_BATCH: usize = 1024;
/// Most transitions in one experience chunk.
pub const MAX_CHUNK: usize = 4096;
/// Longest env spec, model name, metric name or role id, in bytes.
pub const MAX_NAME_LEN: usize = 256;
/// Most values in one metrics message or eval result.
pub const MAX_VALUES: usize = 4096;

fn check_name(field: &str, s: &str) -> Result<(), String> {
    if s.len() > MAX_NAME_LEN {
        return Err(format!("{field} is {} bytes, more than {MAX_NAME_LEN}", s.len()));
    }
    Ok(())
}

fn check_finite(field: &str, values: &[f32]) -> Result<(), String> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(format!("{field}[{i}] is {}, not finite", values[i])),
        None => Ok(()),
    }
}

fn check_side(field: &str, v: u16) -> Result<(), String> {
    if v == 0 || v as usize > MAX_FRAME_SIDE {
        return Err(format!("{field} is {v}, expected 1..={MAX_FRAME_SIDE}"));
    }
    Ok(())
}

/// RGB frames for the extractor service, row-major, 3 bytes a pixel, frames back to back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameBatch {
    /// Chosen by the requester; echoed in the [`DetectionBatch`].
    pub request_id: u64,
    /// Frame width in pixels.
    pub width: u16,
    /// Frame height in pixels.
    pub height: u16,
    /// Number of frames.
    pub count: u32,
    /// `count * height * width * 3` bytes.
    #[serde(with = "serde_bytes")]
    pub pixels: Vec<u8>,
}

impl Message for FrameBatch {
    const KIND: MessageKind = MessageKind::FrameBatch;
    fn validate(&self) -> Result<(), String> {
        check_side("width", self.width)?;
        check_side("height", self.height)?;
        if self.count as usize > MAX_BATCH {
            return Err(format!("count is {}, more than {MAX_BATCH}", self.count));
        }
        let want = self.count as usize * self.width as usize * self.height as usize * 3;
        if self.pixels.len() != want {
            return Err(format!(
                "pixels has {} bytes, expected count*height*width*3 = {want}",
                self.pixels.len()
            ));
        }
        Ok(())
    }
}

/// One object found by the extractor, in pixels of the frame it was found in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Centre `[x, y]`.
    pub center: [f32; 2],
    /// Box `[x0, y0, x1, y1]`.
    pub bbox: [f32; 4],
    /// Type (cluster) id.
    pub type_id: u8,
    /// Confidence in `[0, 1]`.
    pub score: f32,
}

/// The extractor's answer to a [`FrameBatch`]: the objects of each frame, in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionBatch {
    /// The request's id.
    pub request_id: u64,
    /// One list per frame.
    pub frames: Vec<Vec<Detection>>,
}

impl Message for DetectionBatch {
    const KIND: MessageKind = MessageKind::DetectionBatch;
    fn validate(&self) -> Result<(), String> {
        if self.frames.len() > MAX_BATCH {
            return Err(format!("{} frames, more than {MAX_BATCH}", self.frames.len()));
        }
        for (f, dets) in self.frames.iter().enumerate() {
            if dets.len() > MAX_NODES {
                return Err(format!(
                    "frames[{f}] has {} detections, more than {MAX_NODES}",
                    dets.len()
                ));
            }
            for (i, d) in dets.iter().enumerate() {
                check_finite(&format!("frames[{f}][{i}].center"), &d.center)?;
                check_finite(&format!("frames[{f}][{i}].bbox"), &d.bbox)?;
                if !(0.0..=1.0).contains(&d.score) {
                    return Err(format!("frames[{f}][{i}].score is {}, expected 0..=1", d.score));
                }
            }
        }
        Ok(())
    }
}

/// A symbolic state graph (paper §3.2): one row of features per object, fully connected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SymbolicGraph {
    /// Number of nodes (objects).
    pub num_nodes: u16,
    /// Features per node.
    pub feature_dim: u16,
    /// `num_nodes * feature_dim` values, row-major.
    pub features: Vec<f32>,
}

impl Message for SymbolicGraph {
    const KIND: MessageKind = MessageKind::SymbolicGraph;
    fn validate(&self) -> Result<(), String> {
        if self.num_nodes as usize > MAX_NODES {
            return Err(format!("num_nodes is {}, more than {MAX_NODES}", self.num_nodes));
        }
        if self.feature_dim == 0 || self.feature_dim as usize > MAX_FEATURES {
            return Err(format!(
                "feature_dim is {}, expected 1..={MAX_FEATURES}",
                self.feature_dim
            ));
        }
        let want = self.num_nodes as usize * self.feature_dim as usize;
        if self.features.len() != want {
            return Err(format!(
                "features has {} values, expected num_nodes*feature_dim = {want}",
                self.features.len()
            ));
        }
        check_finite("features", &self.features)
    }
}

/// What a policy saw: a symbolic graph, or stacked pixels for the CNN baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Observation {
    /// Object-centric state.
    Graph(SymbolicGraph),
    /// Stacked frames: `channels / 3` RGB frames, oldest first, each row-major with 3 bytes a pixel
    /// (as rendered).
    Pixels {
        /// Width in pixels.
        width: u16,
        /// Height in pixels.
        height: u16,
        /// Number of planes.
        channels: u16,
        /// `channels * height * width` bytes.
        #[serde(with = "serde_bytes")]
        data: Vec<u8>,
    },
}

impl Observation {
    fn validate(&self, field: &str) -> Result<(), String> {
        match self {
            Observation::Graph(g) => g.validate().map_err(|e| format!("{field}: {e}")),
            Observation::Pixels {
                width,
                height,
                channels,
                data,
            } => {
                check_side(&format!("{field}.width"), *width)?;
                check_side(&format!("{field}.height"), *height)?;
                if *channels == 0 || *channels > 64 || *channels % 3 != 0 {
                    return Err(format!(
                        "{field}.channels is {channels}, expected a multiple of 3 in 3..=63"
                    ));
                }
                let want = *channels as usize * *height as usize * *width as usize;
                if data.len() != want {
                    return Err(format!("{field}.data has {} bytes, expected {want}", data.len()));
                }
                Ok(())
            }
        }
    }
}

/// One `(s, a, r, s')` step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// State before the action.
    pub obs: Observation,
    /// Action index.
    pub action: u16,
    /// Reward.
    pub reward: f32,
    /// The episode ended by the rules at `next_obs` (no bootstrap).
    pub terminated: bool,
    /// The episode was cut by the step limit at `next_obs` (bootstrap, then reset).
    pub truncated: bool,
    /// State after the action.
    pub next_obs: Observation,
}

/// Consecutive transitions from one actor, stamped with the weights version that chose the actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperienceChunk {
    /// The actor's id.
    pub actor_id: u32,
    /// Index of the training instance in the run's suite.
    pub instance: u32,
    /// Spec of the instance (for checking against the learner's suite).
    pub env_spec: String,
    /// Version of the weights that chose the actions (for the policy lag).
    pub weights_version: u64,
    /// Per-actor sequence number, from 0, for loss detection.
    pub seq: u64,
    /// Environment frames the actor has stepped so far, this chunk included.
    pub frames: u64,
    /// The transitions, in order.
    pub transitions: Vec<Transition>,
    /// Returns of the episodes that ended within this chunk.
    pub episode_returns: Vec<f32>,
}

impl Message for ExperienceChunk {
    const KIND: MessageKind = MessageKind::ExperienceChunk;
    fn validate(&self) -> Result<(), String> {
        check_name("env_spec", &self.env_spec)?;
        if self.transitions.len() > MAX_CHUNK {
            return Err(format!("{} transitions, more than {MAX_CHUNK}", self.transitions.len()));
        }
        if self.episode_returns.len() > MAX_CHUNK {
            return Err(format!(
                "{} episode returns, more than {MAX_CHUNK}",
                self.episode_returns.len()
            ));
        }
        check_finite("episode_returns", &self.episode_returns)?;
        for (i, t) in self.transitions.iter().enumerate() {
            t.obs.validate(&format!("transitions[{i}].obs"))?;
            t.next_obs.validate(&format!("transitions[{i}].next_obs"))?;
            if !t.reward.is_finite() {
                return Err(format!("transitions[{i}].reward is {}, not finite", t.reward));
            }
        }
        Ok(())
    }
}

/// A model's weights: the learner incarnation and a version that only increases within it, the
/// learner's counters when it published them, and safetensors bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    /// The publishing learner's incarnation (see [`Credit::incarnation`]).
    pub incarnation: u64,
    /// Monotonic version within the run (publications so far, counting from 1; a resumed learner
    /// continues from its checkpoint's).
    pub version: u64,
    /// Which model the tensors are for (e.g. `gat-dueling`), checked by the receiver.
    pub model: String,
    /// Training frames the learner had ingested when it published (eval results are tagged with it).
    pub frames: u64,
    /// Training episodes the learner had counted.
    pub episodes: u64,
    /// The exploration rate actors use with these weights (the learner owns the ε schedule, so
    /// that it falls per episode of the whole run however many actors there are).
    pub epsilon: f32,
    /// The run's last weights: eval actors evaluate them whatever their cadence, then the run ends.
    pub last: bool,
    /// The tensors, in the safetensors format.
    #[serde(with = "serde_bytes")]
    pub safetensors: Vec<u8>,
}

impl Message for Weights {
    const KIND: MessageKind = MessageKind::Weights;
    fn validate(&self) -> Result<(), String> {
        check_name("model", &self.model)?;
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(format!("epsilon is {}, expected 0..=1", self.epsilon));
        }
        // A safetensors file starts with an 8-byte little-endian header length.
        if self.safetensors.len() < 8 {
            return Err(format!(
                "safetensors has {} bytes, too short for a header",
                self.safetensors.len()
            ));
        }
        Ok(())
    }
}

/// Most actors one credit message accounts for.
pub const MAX_ACTORS: usize = 4096;

/// The learner's flow control (the replay ratio's backpressure): how many training frames the run
/// may have produced so far, and how many of each actor's it has ingested. Each of the `actors`
/// actors may have at most its share, `(frames_allowed − frames_ingested) / actors`, of frames sent
/// but not yet ingested (at least one chunk), so actors wait instead of flooding a learner that is
/// behind on updates, and together they overshoot the allowance by at most a chunk each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Credit {
    /// The learner process that sent it: every learner start, fresh or resumed, is a new
    /// incarnation, named in its liveliness token `orla/<run>/alive/learner/<incarnation>`.
    /// Receivers take credit and weights only from the live incarnation.
    pub incarnation: u64,
    /// Increments by one per credit message of an incarnation (receivers keep the newest).
    pub seq: u64,
    /// Frames the run may have produced by now.
    pub frames_allowed: u64,
    /// Frames ingested from all actors.
    pub frames_ingested: u64,
    /// Training actors that are up (liveliness tokens or streams, whichever is more).
    pub actors: u32,
    /// `(actor id, frames acknowledged from it)`, for the actors that are up: the actor's own
    /// count of frames sent as of its newest chunk ingested, so chunks lost in transit count as
    /// acknowledged.
    pub per_actor: Vec<(u32, u64)>,
    /// The frame budget is spent: training actors stop.
    pub done: bool,
}

impl Message for Credit {
    const KIND: MessageKind = MessageKind::Credit;
    fn validate(&self) -> Result<(), String> {
        if self.per_actor.len() > MAX_ACTORS {
            return Err(format!(
                "per_actor has {} entries, more than {MAX_ACTORS}",
                self.per_actor.len()
            ));
        }
        if self.actors as usize > MAX_ACTORS {
            return Err(format!("actors is {}, more than {MAX_ACTORS}", self.actors));
        }
        Ok(())
    }
}

/// Greedy returns on one test instance with one weights version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// The instance evaluated.
    pub env_spec: String,
    /// Training frames the learner had seen when these weights were published.
    pub frames_seen: u64,
    /// The weights evaluated.
    pub weights_version: u64,
    /// One return per episode.
    pub returns: Vec<f32>,
}

impl Message for EvalResult {
    const KIND: MessageKind = MessageKind::EvalResult;
    fn validate(&self) -> Result<(), String> {
        check_name("env_spec", &self.env_spec)?;
        if self.returns.is_empty() || self.returns.len() > MAX_VALUES {
            return Err(format!("{} returns, expected 1..={MAX_VALUES}", self.returns.len()));
        }
        check_finite("returns", &self.returns)
    }
}

/// The roles of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Role {
    /// Trains and publishes weights.
    Learner,
    /// Steps one training instance.
    Actor,
    /// Runs the test instances greedily.
    EvalActor,
    /// Answers frame batches with detections.
    Extractor,
}

impl Role {
    /// The name used in key expressions.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Learner => "learner",
            Role::Actor => "actor",
            Role::EvalActor => "eval",
            Role::Extractor => "extractor",
        }
    }
}

/// Named numbers from one role at one point of the run (also published as JSON for watchers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Who measured.
    pub role: Role,
    /// The role's id.
    pub id: u32,
    /// Training frames seen so far.
    pub frames: u64,
    /// `(name, value)` pairs, names like `charts/return` or `losses/td`.
    pub values: Vec<(String, f64)>,
}

impl Message for Metrics {
    const KIND: MessageKind = MessageKind::Metrics;
    fn validate(&self) -> Result<(), String> {
        if self.values.len() > MAX_VALUES {
            return Err(format!("{} values, more than {MAX_VALUES}", self.values.len()));
        }
        for (i, (name, v)) in self.values.iter().enumerate() {
            check_name(&format!("values[{i}].name"), name)?;
            if v.is_nan() {
                return Err(format!("values[{i}] ({name}) is NaN"));
            }
        }
        Ok(())
    }
}

/// A sign of life with a sequence number (liveliness tokens are the membership; this carries state).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// Who.
    pub role: Role,
    /// The role's id.
    pub id: u32,
    /// Increments by one per heartbeat.
    pub seq: u64,
    /// Sender's wall clock, ms since the Unix epoch.
    pub unix_ms: u64,
}

impl Message for Heartbeat {
    const KIND: MessageKind = MessageKind::Heartbeat;
    fn validate(&self) -> Result<(), String> {
        Ok(())
    }
}
