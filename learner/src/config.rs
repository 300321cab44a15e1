//! The training configuration: one TOML file per domain and method under `configs/`, with
//! `--set section.key=value` overrides, every field documented where it is declared.
//!
//! Unknown sections or keys are refused (`deny_unknown_fields`), values are validated after
//! parsing, and the resolved configuration is written into the run directory, so a run can always
//! be repeated from its own directory.

use std::path::{Path, PathBuf};

use orla_envs::{Domain, EnvSpec};
use serde::{Deserialize, Serialize};

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not TOML, or a field of the wrong type, or an unknown key.
    #[error("config {origin}: {message}")]
    Parse {
        /// The file, or `--set`.
        origin: String,
        /// The parser's message (names the key and line).
        message: String,
    },
    /// A `--set` that is not `section.key=value`.
    #[error("--set `{0}` must be `section.key=value`")]
    BadOverride(String),
    /// A value out of its range or inconsistent with another.
    #[error("config field `{field}` = {value}: {reason}")]
    Invalid {
        /// Dotted field name.
        field: &'static str,
        /// The value, as text.
        value: String,
        /// What is expected.
        reason: String,
    },
    /// An env spec in the config.
    #[error("config field `{field}`: {source}")]
    Spec {
        /// Dotted field name.
        field: &'static str,
        /// The spec error.
        source: orla_envs::SpecError,
    },
}

/// Which state the policy sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Uniformly random actions (no learning): the lower end of the normalised score.
    Random,
    /// The Nature CNN over stacked frames.
    Cnn,
    /// Gold-GAT: the GAT over the environment's gold objects.
    Ggat,
    /// ORLA: the GAT over the extractor's objects.
    Orla,
}

impl Method {
    /// The name configs use (`random`, `cnn`, `ggat`, `orla`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Cnn => "cnn",
            Self::Ggat => "ggat",
            Self::Orla => "orla",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which object type is the agent's, for agent-relative features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum AgentType {
    /// This type id.
    Id(u8),
    /// The type the extractor's `fit-agent` stage found (`"auto"`).
    Auto(Auto),
}

/// The word `auto`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Auto {
    /// `"auto"`.
    Auto,
}

/// The learning algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Double Dueling DQN with one replay buffer per training instance.
    Dqn,
    /// PPO (clipped objective, GAE).
    Ppo,
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Naming, seeding and output.
    pub run: RunConfig,
    /// Which instances to train and test on.
    pub env: EnvConfig,
    /// State source and algorithm.
    pub method: MethodConfig,
    /// Frame budget, evaluation and checkpoint cadence.
    #[serde(default)]
    pub train: TrainLoopConfig,
    /// Network sizes and the state builder.
    #[serde(default)]
    pub model: ModelConfig,
    /// DQN hyperparameters.
    #[serde(default)]
    pub dqn: DqnConfig,
    /// PPO hyperparameters.
    #[serde(default)]
    pub ppo: PpoConfig,
    /// The distributed runtime (`orla train`, `orla learner`, `orla actor`); serial mode ignores it.
    #[serde(default)]
    pub distributed: DistributedConfig,
}

/// `[run]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Name of the run; its directory is `<out_dir>/<name>` (with `-2`, `-3`... if taken).
    pub name: String,
    /// Parent folder of run directories.
    #[serde(default = "default_out_dir")]
    pub out_dir: PathBuf,
    /// Seed of every random draw of the run (weights, exploration, replay sampling, episodes).
    #[serde(default)]
    pub seed: u64,
}

fn default_out_dir() -> PathBuf {
    PathBuf::from("runs")
}

/// `[env]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// The domain; its suites are the defaults of `train` and `test`.
    pub domain: String,
    /// Training instances (spec strings), taken round-robin. Default: the domain's train suite.
    #[serde(default)]
    pub train: Vec<String>,
    /// Zero-shot test instances. Default: the domain's test suite.
    #[serde(default)]
    pub test: Vec<String>,
}

/// `[method]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodConfig {
    /// `random`, `cnn`, `ggat` or `orla`.
    pub kind: Method,
    /// `dqn` or `ppo`.
    #[serde(default = "default_algo")]
    pub algo: Algo,
    /// Method `orla` only: the trained extractor's directory (what `orla extractor pipeline`
    /// writes; default `runs/extractor/<domain>/model`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extractor: Option<std::path::PathBuf>,
}

fn default_algo() -> Algo {
    Algo::Dqn
}

/// `[train]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainLoopConfig {
    /// Environment frames to train for, over all instances together.
    pub frames: u64,
    /// Evaluate on every train and test instance after every this many frames (and at the end).
    pub eval_every: u64,
    /// Greedy episodes per instance at each evaluation (seeds fixed across evaluations).
    pub eval_episodes: usize,
    /// Write a checkpoint after every this many frames (and at the end).
    pub checkpoint_every: u64,
    /// Also write a checkpoint when this many seconds of wall clock have passed since the last one
    /// and the run has moved on (frames or updates) since; 0 turns it off. The distributed learner
    /// only (serial loops checkpoint by frames): it bounds the work a learner crash loses when
    /// frames come slowly.
    pub checkpoint_every_s: f64,
    /// Episodes per instance used to measure the oracle and random returns for normalising.
    pub baseline_episodes: usize,
    /// Write a metrics line after every this many frames.
    pub log_every: u64,
}

impl Default for TrainLoopConfig {
    fn default() -> Self {
        Self {
            frames: 500_000,
            eval_every: 25_000,
            eval_episodes: 20,
            checkpoint_every: 100_000,
            checkpoint_every_s: 0.0,
            baseline_episodes: 100,
            log_every: 5_000,
        }
    }
}

/// `[model]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// GAT width and global-embedding size (the paper's 128).
    pub hidden: usize,
    /// Attention heads per GAT layer, concatenated (the paper is silent). On a fully connected graph
    /// one GATConv head scores every neighbour by the same linear function for every node, so it can
    /// only soft-select one kind of object; 4 heads learnt Column-Balls 3 in our runs where 1 did not.
    pub heads: usize,
    /// GAT layers (the paper's 2).
    pub layers: usize,
    /// Factor on normalised velocities in node features (see `orla_envs::symbolic`).
    pub velocity_scale: f32,
    /// Node features also carry each object's position relative to the agent's object (`[x − x_a,
    /// y − y_a]`; our addition, see `orla_envs::symbolic`). Off by default; the Column-Balls and
    /// Diagonal-Balls G-GAT configs turn it on (its measured effect: `docs/results/column-balls.md`). Graph methods
    /// only; method `orla` must also name the agent's type in `agent_type`.
    pub agent_relative: bool,
    /// The type the agent-relative offsets are measured from. Default: the domain's agent type
    /// (the paddle, the robot), right for gold objects. Method `orla` reads the extractor's types,
    /// k-means clusters whose ids say nothing: `"auto"` takes the cluster that the extractor's
    /// `fit-agent` stage found the actions to move (`model/agent.json`, no human label); a number
    /// names a cluster by hand.
    pub agent_type: Option<AgentType>,
    /// Frames stacked for the CNN.
    pub frame_stack: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            hidden: 128,
            heads: 4,
            layers: 2,
            velocity_scale: 10.0,
            agent_relative: false,
            agent_type: None,
            frame_stack: 4,
        }
    }
}

/// `[dqn]`: Double Dueling DQN (paper appendix A.1 where it gives a value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DqnConfig {
    /// Adam learning rate (paper: 2.5e-4).
    pub lr: f64,
    /// Discount.
    pub gamma: f64,
    /// Transitions per update.
    pub batch_size: usize,
    /// Capacity of each instance's replay buffer, in transitions.
    pub buffer_size: usize,
    /// Frames (all instances) before the first update.
    pub learning_starts: u64,
    /// Frames per update: the replay ratio is `1 / train_every` updates per frame.
    pub train_every: u64,
    /// Updates between copies of the online network into the target network.
    pub target_sync: u64,
    /// Initial exploration rate (paper: 1.0).
    pub eps_start: f64,
    /// Decrease of ε after every episode (paper: 0.01).
    pub eps_decay: f64,
    /// Floor of ε.
    pub eps_min: f64,
    /// Global gradient-norm clip (0 disables).
    pub grad_clip: f64,
    /// Huber loss threshold.
    pub huber_delta: f64,
    /// Rewards summed before bootstrapping (n-step returns; 1 is the paper's plain DQN). A ball
    /// takes ~20 steps to fall after the move that decides it is caught: 3 steps speed up that
    /// credit assignment (our choice; the paper is silent).
    pub n_step: usize,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            lr: 2.5e-4,
            gamma: 0.99,
            batch_size: 32,
            buffer_size: 100_000,
            learning_starts: 2_000,
            train_every: 4,
            target_sync: 1_000,
            eps_start: 1.0,
            eps_decay: 0.01,
            eps_min: 0.05,
            grad_clip: 10.0,
            huber_delta: 1.0,
            n_step: 3,
        }
    }
}

/// `[ppo]`: PPO with the clipped objective and GAE.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Adam learning rate.
    pub lr: f64,
    /// Discount.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Clip range ε of the probability ratio.
    pub clip: f64,
    /// Steps collected per instance before each update (instances round-robin).
    pub rollout: usize,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Minibatch size.
    pub minibatch: usize,
    /// Entropy bonus coefficient.
    pub ent_coef: f64,
    /// Value loss coefficient.
    pub vf_coef: f64,
    /// Global gradient-norm clip.
    pub grad_clip: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            lr: 2.5e-4,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            rollout: 512,
            epochs: 4,
            minibatch: 128,
            ent_coef: 0.01,
            vf_coef: 0.5,
            grad_clip: 0.5,
        }
    }
}

/// `[distributed]`: how the actor–learner runtime moves experience and weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistributedConfig {
    /// Transitions per experience chunk an actor publishes.
    pub chunk: usize,
    /// Updates between weight publications (acting lags the learner by at most this many updates).
    pub weights_every: u64,
    /// How far, in frames, the actors together may run ahead of what the replay ratio
    /// (`1 / dqn.train_every` updates a frame) has paid for; beyond it they wait for the learner.
    pub ahead_frames: u64,
    /// Actor processes per training instance that `orla train` and `deploy/launch.sh` start.
    pub actors_per_instance: usize,
    /// Chunks the learner's inbox holds (flow control keeps it far below this).
    pub queue: usize,
    /// Encoded MiB the learner's inbox holds at most (chunks past it are dropped and counted as
    /// `net/overflow`, so many actors cannot grow the learner's memory without bound).
    pub queue_mib: u64,
    /// Seconds the learner waits, after the budget is spent, for the eval actor's last results.
    pub final_eval_timeout_s: u64,
    /// Seconds actors and eval actors wait for a learner (none up yet, or it went away) before
    /// they give up with an error; 0 waits for ever.
    pub learner_timeout_s: u64,
}

impl Default for DistributedConfig {
    fn default() -> Self {
        Self {
            chunk: 64,
            weights_every: 10,
            ahead_frames: 1_000,
            actors_per_instance: 1,
            queue: 4_096,
            queue_mib: 1_024,
            final_eval_timeout_s: 600,
            learner_timeout_s: 600,
        }
    }
}

/// A validated configuration with its instances parsed.
#[derive(Debug, Clone)]
pub struct Resolved {
    /// The configuration (train/test filled in from the domain's suites where empty).
    pub config: TrainConfig,
    /// The domain.
    pub domain: Domain,
    /// Training instances.
    pub train: Vec<EnvSpec>,
    /// Test instances.
    pub test: Vec<EnvSpec>,
}

impl TrainConfig {
    /// Read `path`, apply `overrides` (`section.key=value`, the value read as TOML, else as a
    /// string), parse and validate.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Resolved, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, &path.display().to_string(), overrides)
    }

    /// Parse TOML text (`origin` names it in errors), apply overrides, validate.
    pub fn from_toml(text: &str, origin: &str, overrides: &[String]) -> Result<Resolved, ConfigError> {
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        for o in overrides {
            apply_override(&mut table, o)?;
        }
        let config: TrainConfig = table.try_into().map_err(|e: toml::de::Error| ConfigError::Parse {
            origin: if overrides.is_empty() {
                origin.to_string()
            } else {
                format!("{origin} with --set {}", overrides.join(" "))
            },
            message: e.to_string(),
        })?;
        config.resolve()
    }

    /// Validate and fill the suites in.
    pub fn resolve(mut self) -> Result<Resolved, ConfigError> {
        let domain = Domain::from_name(&self.env.domain).ok_or_else(|| ConfigError::Invalid {
            field: "env.domain",
            value: self.env.domain.clone(),
            reason: format!(
                "unknown domain (known: {})",
                Domain::ALL
                    .iter()
                    .chain(&Domain::EXTERNAL)
                    .map(|d| d.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })?;
        if self.env.train.is_empty() {
            self.env.train = domain.train_suite().iter().map(ToString::to_string).collect();
        }
        if self.env.test.is_empty() {
            self.env.test = domain.test_suite().iter().map(ToString::to_string).collect();
        }
        let parse = |field: &'static str, v: &[String]| -> Result<Vec<EnvSpec>, ConfigError> {
            v.iter()
                .map(|s| EnvSpec::parse(s).map_err(|source| ConfigError::Spec { field, source }))
                .collect()
        };
        let train = parse("env.train", &self.env.train)?;
        let test = parse("env.test", &self.env.test)?;
        if train.is_empty() {
            return Err(ConfigError::Invalid {
                field: "env.train",
                value: String::new(),
                reason: format!(
                    "`{}` has no built-in suites: list the training instances",
                    domain.name()
                ),
            });
        }
        // Build each built-in instance once, so a bad value fails here. External instances are
        // only parsed: building one starts its Python process, which the run does anyway.
        for spec in train.iter().chain(&test).filter(|s| !s.domain().is_external()) {
            orla_envs::make(spec).map_err(|source| ConfigError::Spec { field: "env", source })?;
        }
        orla_proto::RunId::new(&self.run.name).map_err(|e| ConfigError::Invalid {
            field: "run.name",
            value: self.run.name.clone(),
            reason: e.to_string(),
        })?;
        self.validate()?;
        Ok(Resolved {
            config: self,
            domain,
            train,
            test,
        })
    }

    fn validate(&self) -> Result<(), ConfigError> {
        self.validate_train()?;
        self.validate_model()?;
        self.validate_dqn()?;
        self.validate_ppo()?;
        self.validate_distributed()
    }

    /// Check the `[train]` section.
    fn validate_train(&self) -> Result<(), ConfigError> {
        let t = &self.train;
        check(t.frames > 0, "train.frames", t.frames, "must be at least 1")?;
        check(t.eval_every > 0, "train.eval_every", t.eval_every, "must be at least 1")?;
        check(
            t.eval_episodes > 0,
            "train.eval_episodes",
            t.eval_episodes,
            "must be at least 1",
        )?;
        check(
            t.checkpoint_every > 0,
            "train.checkpoint_every",
            t.checkpoint_every,
            "must be at least 1",
        )?;
        check(
            t.checkpoint_every_s.is_finite() && t.checkpoint_every_s >= 0.0,
            "train.checkpoint_every_s",
            t.checkpoint_every_s,
            "must be a number of seconds, at least 0 (0 turns it off)",
        )?;
        check(t.log_every > 0, "train.log_every", t.log_every, "must be at least 1")?;
        Ok(())
    }

    /// Check the `[model]` section.
    fn validate_model(&self) -> Result<(), ConfigError> {
        let m = &self.model;
        check(
            m.hidden > 0 && m.hidden <= 4096,
            "model.hidden",
            m.hidden,
            "must be in 1..=4096",
        )?;
        check(
            m.heads > 0 && m.heads <= 16,
            "model.heads",
            m.heads,
            "must be in 1..=16",
        )?;
        check(
            m.layers > 0 && m.layers <= 8,
            "model.layers",
            m.layers,
            "must be in 1..=8",
        )?;
        check(
            m.frame_stack > 0 && m.frame_stack <= 16,
            "model.frame_stack",
            m.frame_stack,
            "must be in 1..=16",
        )?;
        check(
            m.velocity_scale.is_finite(),
            "model.velocity_scale",
            m.velocity_scale,
            "must be finite",
        )?;
        check(
            !m.agent_relative || self.method.kind != Method::Cnn,
            "model.agent_relative",
            m.agent_relative,
            "is for graph methods: the CNN reads pixels",
        )?;
        check(
            !m.agent_relative || self.method.kind != Method::Orla || m.agent_type.is_some(),
            "model.agent_type",
            "unset",
            "must name the agent's type with method orla and model.agent_relative: the extractor's types are clusters whose ids do not say which is the agent",
        )?;
        Ok(())
    }

    /// Check the `[dqn]` section.
    fn validate_dqn(&self) -> Result<(), ConfigError> {
        let d = &self.dqn;
        check(d.lr > 0.0 && d.lr < 1.0, "dqn.lr", d.lr, "must be in (0, 1)")?;
        check(
            (0.0..=1.0).contains(&d.gamma),
            "dqn.gamma",
            d.gamma,
            "must be in [0, 1]",
        )?;
        check(d.batch_size > 0, "dqn.batch_size", d.batch_size, "must be at least 1")?;
        check(
            d.buffer_size >= d.batch_size,
            "dqn.buffer_size",
            d.buffer_size,
            "must hold a batch",
        )?;
        check(
            d.train_every > 0,
            "dqn.train_every",
            d.train_every,
            "must be at least 1",
        )?;
        check(
            d.target_sync > 0,
            "dqn.target_sync",
            d.target_sync,
            "must be at least 1",
        )?;
        check(
            (0.0..=1.0).contains(&d.eps_start),
            "dqn.eps_start",
            d.eps_start,
            "must be in [0, 1]",
        )?;
        check(
            (0.0..=1.0).contains(&d.eps_min),
            "dqn.eps_min",
            d.eps_min,
            "must be in [0, 1]",
        )?;
        check(d.eps_decay >= 0.0, "dqn.eps_decay", d.eps_decay, "must be non-negative")?;
        check(
            d.grad_clip >= 0.0,
            "dqn.grad_clip",
            d.grad_clip,
            "must be non-negative (0 disables)",
        )?;
        check(
            d.huber_delta > 0.0,
            "dqn.huber_delta",
            d.huber_delta,
            "must be positive",
        )?;
        Ok(())
    }

    /// Check the `[ppo]` section.
    fn validate_ppo(&self) -> Result<(), ConfigError> {
        let p = &self.ppo;
        check(p.lr > 0.0 && p.lr < 1.0, "ppo.lr", p.lr, "must be in (0, 1)")?;
        check(
            (0.0..=1.0).contains(&p.gamma),
            "ppo.gamma",
            p.gamma,
            "must be in [0, 1]",
        )?;
        check(
            (0.0..=1.0).contains(&p.gae_lambda),
            "ppo.gae_lambda",
            p.gae_lambda,
            "must be in [0, 1]",
        )?;
        check(p.clip > 0.0, "ppo.clip", p.clip, "must be positive")?;
        check(p.rollout > 0, "ppo.rollout", p.rollout, "must be at least 1")?;
        check(p.epochs > 0, "ppo.epochs", p.epochs, "must be at least 1")?;
        check(p.minibatch > 0, "ppo.minibatch", p.minibatch, "must be at least 1")?;
        Ok(())
    }

    /// Check the `[distributed]` section.
    fn validate_distributed(&self) -> Result<(), ConfigError> {
        let x = &self.distributed;
        check(
            x.chunk > 0 && x.chunk <= orla_proto::MAX_CHUNK,
            "distributed.chunk",
            x.chunk,
            "must be in 1..=4096",
        )?;
        check(
            x.weights_every > 0,
            "distributed.weights_every",
            x.weights_every,
            "must be at least 1",
        )?;
        check(
            x.ahead_frames >= x.chunk as u64,
            "distributed.ahead_frames",
            x.ahead_frames,
            "must be at least one chunk",
        )?;
        check(
            x.actors_per_instance > 0 && x.actors_per_instance <= 64,
            "distributed.actors_per_instance",
            x.actors_per_instance,
            "must be in 1..=64",
        )?;
        check(x.queue > 0, "distributed.queue", x.queue, "must be at least 1")?;
        check(
            (64..=1 << 20).contains(&x.queue_mib),
            "distributed.queue_mib",
            x.queue_mib,
            "must be in 64..=1048576 (one largest message, 64 MiB, must fit)",
        )?;
        Ok(())
    }

    /// The configuration as TOML (what the run directory keeps).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialise config: {e}\n"))
    }
}

/// `Ok` if `ok`, else the error naming `field`, its `value` and why it is refused.
fn check(ok: bool, field: &'static str, value: impl ToString, reason: &str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field,
            value: value.to_string(),
            reason: reason.to_string(),
        })
    }
}

fn apply_override(table: &mut toml::Table, o: &str) -> Result<(), ConfigError> {
    let (path, raw) = o
        .split_once('=')
        .ok_or_else(|| ConfigError::BadOverride(o.to_string()))?;
    let keys: Vec<&str> = path.trim().split('.').collect();
    if keys.len() != 2 || keys.iter().any(|k| k.is_empty()) {
        return Err(ConfigError::BadOverride(o.to_string()));
    }
    // Read the value as a TOML literal (numbers, booleans, arrays, quoted strings), else a string.
    let value = format!("v = {}", raw.trim())
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.trim().to_string()));
    let section = table
        .entry(keys[0].to_string())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let toml::Value::Table(section) = section else {
        return Err(ConfigError::BadOverride(format!(
            "{o} (`{}` is not a section)",
            keys[0]
        )));
    };
    section.insert(keys[1].to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
[run]
name = "t"
[env]
domain = "column-balls"
[method]
kind = "ggat"
"#;

    #[test]
    fn defaults_fill_the_suites_and_the_paper_values() {
        let r = TrainConfig::from_toml(MINIMAL, "t.toml", &[]).unwrap();
        assert_eq!(r.train.len(), 3);
        assert_eq!(r.test.len(), 2);
        assert_eq!(r.config.dqn.lr, 2.5e-4);
        assert_eq!(r.config.dqn.eps_decay, 0.01);
        assert_eq!(r.config.model.hidden, 128);
        assert_eq!(r.config.method.algo, Algo::Dqn);
        // The resolved form parses back to the same thing.
        let again = TrainConfig::from_toml(&r.config.to_toml(), "resolved", &[]).unwrap();
        assert_eq!(again.config, r.config);
    }

    #[test]
    fn the_wall_clock_checkpoint_interval_is_off_by_default_checked_and_kept() {
        let r = TrainConfig::from_toml(MINIMAL, "t.toml", &[]).unwrap();
        assert_eq!(r.config.train.checkpoint_every_s, 0.0);
        for (set, want) in [
            ("train.checkpoint_every_s=600", 600.0),
            ("train.checkpoint_every_s=1.5", 1.5),
        ] {
            let r = TrainConfig::from_toml(MINIMAL, "t.toml", &[set.to_string()]).unwrap();
            assert_eq!(r.config.train.checkpoint_every_s, want);
            let again = TrainConfig::from_toml(&r.config.to_toml(), "resolved", &[]).unwrap();
            assert_eq!(again.config, r.config);
        }
        for bad in ["-1", "nan", "inf"] {
            let e =
                TrainConfig::from_toml(MINIMAL, "t.toml", &[format!("train.checkpoint_every_s={bad}")]).unwrap_err();
            assert!(e.to_string().contains("train.checkpoint_every_s"), "{bad}: {e}");
        }
    }

    #[test]
    fn overrides_set_typed_values() {
        let sets = [
            "dqn.lr=1e-3".to_string(),
            "train.frames=1000".into(),
            "method.algo=ppo".into(),
        ];
        let r = TrainConfig::from_toml(MINIMAL, "t.toml", &sets).unwrap();
        assert_eq!(r.config.dqn.lr, 1e-3);
        assert_eq!(r.config.train.frames, 1000);
        assert_eq!(r.config.method.algo, Algo::Ppo);
    }

    #[test]
    fn errors_name_the_field() {
        let e = TrainConfig::from_toml(MINIMAL, "t.toml", &["dqn.lr=0".into()]).unwrap_err();
        assert!(e.to_string().contains("dqn.lr"), "{e}");
        let e = TrainConfig::from_toml(MINIMAL, "t.toml", &["dqn.learning_rate=0.1".into()]).unwrap_err();
        assert!(e.to_string().contains("learning_rate"), "{e}");
        let e = TrainConfig::from_toml(MINIMAL, "t.toml", &["lr".into()]).unwrap_err();
        assert!(matches!(e, ConfigError::BadOverride(_)), "{e}");
        let e = TrainConfig::from_toml(&MINIMAL.replace("column-balls", "colum"), "t.toml", &[]).unwrap_err();
        assert!(e.to_string().contains("env.domain"), "{e}");
        let bad_spec = format!("{MINIMAL}\n");
        let e =
            TrainConfig::from_toml(&bad_spec, "t.toml", &["env.test=[\"column-balls:balls=99\"]".into()]).unwrap_err();
        assert!(e.to_string().contains("balls"), "{e}");
        let e = TrainConfig::from_toml("[run\n", "broken.toml", &[]).unwrap_err();
        assert!(e.to_string().contains("broken.toml"), "{e}");
    }

    #[test]
    fn agent_relative_features_are_for_graphs_and_orla_names_its_agent() {
        let on = ["model.agent_relative=true".to_string()];
        assert!(
            TrainConfig::from_toml(MINIMAL, "t.toml", &on)
                .unwrap()
                .config
                .model
                .agent_relative
        );
        let e = TrainConfig::from_toml(&MINIMAL.replace("ggat", "cnn"), "t.toml", &on).unwrap_err();
        assert!(e.to_string().contains("model.agent_relative"), "{e}");
        let orla = MINIMAL.replace("ggat", "orla");
        let e = TrainConfig::from_toml(&orla, "t.toml", &on).unwrap_err();
        assert!(e.to_string().contains("model.agent_type"), "{e}");
        let named = [on[0].clone(), "model.agent_type=1".into()];
        let r = TrainConfig::from_toml(&orla, "t.toml", &named).unwrap();
        assert_eq!(r.config.model.agent_type, Some(AgentType::Id(1)));
        let auto = [on[0].clone(), "model.agent_type=auto".into()];
        let r = TrainConfig::from_toml(&orla, "t", &auto).unwrap();
        assert_eq!(r.config.model.agent_type, Some(AgentType::Auto(Auto::Auto)));
        let toml = r.config.to_toml();
        assert!(toml.contains("agent_type = \"auto\""), "{toml}");
        let e = TrainConfig::from_toml(&orla, "t", &[on[0].clone(), "model.agent_type=paddle".into()]).unwrap_err();
        assert!(e.to_string().contains("agent_type"), "{e}");
    }
}
