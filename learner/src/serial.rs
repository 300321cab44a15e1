//! Serial mode: every component in one loop, in one thread, deterministic for a seed.
//!
//! This is the reference the distributed runtime must match. The loop:
//!
//! - episodes are generated on the training instances in turn (episode `k` on instance
//!   `k mod n`, paper §3.3), each with the state source of the method;
//! - every transition goes to its instance's replay buffer;
//! - after `learning_starts` frames, every `train_every` frames one update draws a batch from the
//!   buffers in round-robin order;
//! - ε falls by `eps_decay` per finished episode;
//! - every `eval_every` frames (and at the end) the greedy policy is evaluated on every train and
//!   test instance with fixed seeds, and every `checkpoint_every` frames (and at the end) a
//!   checkpoint is written.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use orla_envs::{Env, EnvSpec};
use rand::{Rng, SeedableRng};

use crate::config::{Algo, Method, Resolved};
use crate::dqn::Dqn;
use crate::error::{LearnerError, Result};
use crate::eval::{ends, episode_returns, Ends, EvalRecord, EVAL_SEED_BASE};
use crate::net::{NetInput, NetSpec};
use crate::replay::{InstanceReplays, NStep, Transition};
use crate::rundir::{CheckpointMeta, RunDir};
use crate::state::{ExtractorGraphSource, GoldGraphSource, ObjectFinder, Obs, PixelSource, StateSource};

/// What the progress display is told after every episode and evaluation.
#[derive(Debug, Clone)]
pub struct Progress {
    /// Frames so far.
    pub frames: u64,
    /// Frame budget.
    pub total_frames: u64,
    /// Exploration rate.
    pub epsilon: f64,
    /// Mean of the last 10 training returns, per training instance.
    pub recent_returns: Vec<(String, f64)>,
    /// The latest evaluation (empty before the first).
    pub last_eval: Vec<EvalRecord>,
}

/// What a finished run returns.
#[derive(Debug)]
pub struct RunSummary {
    /// The run directory.
    pub dir: std::path::PathBuf,
    /// The final evaluation.
    pub final_eval: Vec<EvalRecord>,
    /// Frames trained (in all, a resumed run's earlier frames included).
    pub frames: u64,
    /// Frames the run had when this process resumed it (0 for a fresh run).
    pub resumed_from: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// The network spec a method needs on a training instance.
pub fn net_spec(resolved: &Resolved, env: &dyn Env) -> Result<NetSpec> {
    let m = &resolved.config.model;
    let num_types = env.info().type_names.len();
    if let Some(t) = m.agent_type.filter(|t| *t as usize >= num_types) {
        return Err(LearnerError::Unsupported(format!(
            "model.agent_type = {t}: {} has {num_types} object types (ids 0..{num_types})",
            env.spec()
        )));
    }
    let input = match resolved.config.method.kind {
        Method::Ggat | Method::Random | Method::Orla => NetInput::Graph {
            feature_dim: orla_envs::symbolic::feature_dim(num_types, m.agent_relative),
            relative_to: m.agent_relative.then(|| m.agent_type.unwrap_or(env.info().agent_type)),
            num_types,
            hidden: m.hidden,
            heads: m.heads,
            layers: m.layers,
            velocity_scale: m.velocity_scale,
        },
        Method::Cnn => NetInput::Pixels {
            channels: 3 * m.frame_stack,
            height: env.frame_size().height as usize,
            width: env.frame_size().width as usize,
        },
    };
    Ok(NetSpec {
        input,
        num_actions: env.num_actions(),
    })
}

/// The extractor directory of a method-`orla` run: `method.extractor`, or the pipeline's default
/// for the domain.
pub fn extractor_dir(resolved: &Resolved) -> std::path::PathBuf {
    let cfg = &resolved.config;
    cfg.method.extractor.clone().unwrap_or_else(|| {
        orla_extractor::layout::Layout::new(orla_extractor::layout::Layout::default_root(&cfg.env.domain)).model()
    })
}

/// How a method-`orla` run reaches its object extractor.
#[derive(Clone)]
pub enum ExtractorHandle {
    /// The model, loaded in this process (serial mode).
    Local(Arc<orla_extractor::model::Model>),
    /// The run's extractor service (`orla extractor serve`; actors of a distributed run): each
    /// state source gets a client of its own, and a request waits at most `timeout`.
    Service {
        /// The actor's session.
        session: zenoh::Session,
        /// The run whose service to query.
        run: orla_proto::RunId,
        /// How long one request may wait.
        timeout: std::time::Duration,
    },
}

impl ExtractorHandle {
    /// The service of `run` for a method-`orla` run (None for other methods).
    pub fn service_for(resolved: &Resolved, session: &zenoh::Session, run: &orla_proto::RunId) -> Option<Self> {
        (resolved.config.method.kind == Method::Orla).then(|| Self::Service {
            session: session.clone(),
            run: run.clone(),
            timeout: EXTRACTOR_TIMEOUT,
        })
    }

    /// A finder for a source reading `size` frames; a local model must read that size.
    fn finder(&self, size: orla_envs::FrameSize) -> Result<Box<dyn ObjectFinder>> {
        match self {
            Self::Local(model) => {
                if model.frame_size() != size {
                    return Err(LearnerError::Unsupported(format!(
                        "the extractor reads {}x{} frames, the environment renders {}x{}",
                        model.frame_size().width,
                        model.frame_size().height,
                        size.width,
                        size.height
                    )));
                }
                Ok(Box::new(model.clone()))
            }
            Self::Service { session, run, timeout } => Ok(Box::new(orla_extractor::service::RemoteExtractor::new(
                session.clone(),
                run,
                *timeout,
            ))),
        }
    }
}

/// How long an actor's extractor request waits for the service before the frame counts as
/// showing no objects (the service answers in milliseconds; this covers a replica restarting).
pub const EXTRACTOR_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// Load the extractor a method-`orla` run reads (None for other methods), with an error that says
/// how to make one when it is missing.
pub fn load_extractor(resolved: &Resolved) -> Result<Option<ExtractorHandle>> {
    if resolved.config.method.kind != Method::Orla {
        return Ok(None);
    }
    let dir = extractor_dir(resolved);
    let model = orla_extractor::model::Model::load(&dir).map_err(|e| {
        LearnerError::Unsupported(format!(
            "method `orla` reads the object extractor in {}: {e}; train it with `orla extractor pipeline --domain {}` or set method.extractor",
            dir.display(),
            resolved.config.env.domain
        ))
    })?;
    Ok(Some(ExtractorHandle::Local(Arc::new(model))))
}

/// The extractor a method-`orla` checkpoint's policy reads (None for other methods): `dir` if
/// given, else the one its run's `config.toml` (two folders above the checkpoint) names. The
/// policy learnt the extractor's type ids, so it must be evaluated through the same extractor,
/// never through gold objects.
pub fn checkpoint_extractor(
    checkpoint: &std::path::Path,
    meta: &crate::rundir::CheckpointMeta,
    dir: Option<&std::path::Path>,
) -> Result<Option<ExtractorHandle>> {
    if meta.method != "orla" {
        return Ok(None);
    }
    if let Some(dir) = dir {
        let model = orla_extractor::model::Model::load(dir)
            .map_err(|e| LearnerError::Unsupported(format!("--extractor {}: {e}", dir.display())))?;
        return Ok(Some(ExtractorHandle::Local(Arc::new(model))));
    }
    let found = crate::rundir::find_checkpoint(checkpoint)?;
    let config = found
        .parent()
        .and_then(|c| c.parent())
        .map(|run| run.join("config.toml"))
        .filter(|c| c.is_file())
        .ok_or_else(|| {
            LearnerError::Unsupported(format!(
                "{} is a method-`orla` checkpoint without its run's config.toml two folders up: pass --extractor DIR",
                found.display()
            ))
        })?;
    let resolved = crate::config::TrainConfig::load(&config, &[])?;
    load_extractor(&resolved)
}

/// [`source_for`], except that graphs come from `extractor` when one is given (method `orla`).
pub fn source_with(spec: &NetSpec, env: &dyn Env, extractor: Option<&ExtractorHandle>) -> Result<Box<dyn StateSource>> {
    let source = source_for(spec, env)?;
    let (
        Some(extractor),
        NetInput::Graph {
            num_types,
            velocity_scale,
            relative_to,
            ..
        },
    ) = (extractor, spec.input)
    else {
        return Ok(source);
    };
    Ok(Box::new(ExtractorGraphSource::new(
        extractor.finder(env.frame_size())?,
        num_types,
        env.frame_size(),
        velocity_scale,
        relative_to,
    )))
}

/// The state source a network spec reads, for `env`; refuses instances it cannot read (another
/// number of object types, another frame size, another action count).
pub fn source_for(spec: &NetSpec, env: &dyn Env) -> Result<Box<dyn StateSource>> {
    if env.num_actions() != spec.num_actions {
        return Err(LearnerError::Unsupported(format!(
            "{} has {} actions; the network scores {}",
            env.spec(),
            env.num_actions(),
            spec.num_actions
        )));
    }
    match spec.input {
        NetInput::Graph {
            num_types,
            velocity_scale,
            relative_to,
            ..
        } => {
            let n = env.info().type_names.len();
            if n != num_types {
                return Err(LearnerError::Unsupported(format!(
                    "{} has {n} object types; the network was trained on {num_types}",
                    env.spec()
                )));
            }
            Ok(Box::new(GoldGraphSource::new(
                num_types,
                env.frame_size(),
                velocity_scale,
                relative_to,
            )))
        }
        NetInput::Pixels {
            channels,
            height,
            width,
        } => {
            let s = env.frame_size();
            if (s.height as usize, s.width as usize) != (height, width) {
                return Err(LearnerError::Unsupported(format!(
                    "{} renders {}x{}; the network reads {width}x{height}",
                    env.spec(),
                    s.width,
                    s.height
                )));
            }
            Ok(Box::new(PixelSource::new(channels / 3)))
        }
    }
}

/// The seed of training episode `k` of a run seeded `seed` (SplitMix64, far from eval seeds).
pub(crate) fn episode_seed(seed: u64, k: u64) -> u64 {
    let mut z = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(k.wrapping_add(1));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    (z ^ (z >> 31)) % EVAL_SEED_BASE
}

struct Instance {
    spec: EnvSpec,
    split: &'static str,
    env: Box<dyn Env>,
    source: Box<dyn StateSource>,
    ends: Ends,
}

/// Train serially as `resolved` says, writing the run directory. `observer` is told the progress.
pub fn run(resolved: &Resolved, observer: &mut dyn FnMut(&Progress)) -> Result<RunSummary> {
    let cfg = &resolved.config;
    if cfg.method.algo == Algo::Ppo && cfg.method.kind != Method::Random {
        return crate::ppo::run(resolved, observer);
    }
    let started = Instant::now();
    let mut dir = RunDir::create(&cfg.run.out_dir, &cfg.run.name)?;
    dir.write("config.toml", cfg.to_toml().as_bytes())?;
    tracing::info!(dir = %dir.path().display(), method = ?cfg.method.kind, algo = ?cfg.method.algo, "serial run");

    let first = orla_envs::make(&resolved.train[0])?;
    let spec = net_spec(resolved, first.as_ref())?;
    let extractor = load_extractor(resolved)?;
    let make_instance = |s: &EnvSpec, split: &'static str| -> Result<Instance> {
        let env = orla_envs::make(s)?;
        let source = source_with(&spec, env.as_ref(), extractor.as_ref())?;
        Ok(Instance {
            spec: s.clone(),
            split,
            env,
            source,
            ends: ends(s, cfg.train.baseline_episodes.max(1))?,
        })
    };
    let mut train: Vec<Instance> = resolved
        .train
        .iter()
        .map(|s| make_instance(s, "train"))
        .collect::<Result<_>>()?;
    let train_names: Vec<String> = resolved.train.iter().map(ToString::to_string).collect();
    let mut evals: Vec<Instance> = resolved
        .train
        .iter()
        .map(|s| make_instance(s, "train"))
        .chain(resolved.test.iter().map(|s| make_instance(s, "test")))
        .collect::<Result<_>>()?;
    let baselines: serde_json::Map<String, serde_json::Value> = evals
        .iter()
        .map(|i| (i.spec.to_string(), serde_json::json!(i.ends)))
        .collect();
    dir.write(
        "baselines.json",
        serde_json::to_string_pretty(&baselines).unwrap_or_default().as_bytes(),
    )?;

    let learn = cfg.method.kind != Method::Random;
    let mut dqn = Dqn::new(spec, cfg.dqn.clone(), cfg.run.seed)?;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(cfg.run.seed ^ 0x00c0_ffee);
    let mut replays = InstanceReplays::new(train.len(), cfg.dqn.buffer_size);
    let mut nstep: Vec<NStep> = train
        .iter()
        .map(|_| NStep::new(cfg.dqn.n_step, cfg.dqn.gamma))
        .collect();
    let mut ready: Vec<Transition> = Vec::new();
    let num_actions = spec.num_actions;

    let mut frames: u64 = 0;
    let mut episodes: u64 = 0;
    let mut eps = cfg.dqn.eps_start;
    let mut recent: Vec<VecDeque<f64>> = vec![VecDeque::new(); train.len()];
    let mut last_stats = None;
    let mut last_eval: Vec<EvalRecord> = Vec::new();
    let mut next_log = cfg.train.log_every;
    let mut next_eval = cfg.train.eval_every;
    let mut next_ckpt = cfg.train.checkpoint_every;
    let mut log_clock = (Instant::now(), 0u64);

    let evaluate =
        |dqn: &Dqn, evals: &mut [Instance], frames: u64, rng: &mut rand::rngs::SmallRng| -> Result<Vec<EvalRecord>> {
            let mut out = Vec::new();
            for inst in evals.iter_mut() {
                let mut policy = |o: &Obs| -> Result<usize> {
                    if learn {
                        dqn.greedy(o)
                    } else {
                        Ok(rng.random_range(0..num_actions))
                    }
                };
                let r = episode_returns(
                    inst.env.as_mut(),
                    inst.source.as_mut(),
                    &mut policy,
                    cfg.train.eval_episodes,
                    EVAL_SEED_BASE,
                )?;
                out.push(EvalRecord::new(frames, &inst.spec, inst.split, &r, inst.ends));
            }
            Ok(out)
        };
    let checkpoint = |dqn: &Dqn, frames: u64, episodes: u64, eps: f64, path: &std::path::Path| -> Result<()> {
        let meta = CheckpointMeta {
            net: spec,
            method: format!("{:?}", cfg.method.kind).to_lowercase(),
            domain: resolved.domain.name().to_string(),
            frames,
            episodes,
            updates: dqn.updates(),
            epsilon: eps,
            weights_version: 0,
        };
        dqn.write_checkpoint(path, &meta)?;
        Ok(())
    };

    'training: while frames < cfg.train.frames {
        let k = (episodes % train.len() as u64) as usize;
        let inst = &mut train[k];
        inst.env.reset(episode_seed(cfg.run.seed, episodes));
        let mut obs = inst.source.reset(inst.env.as_ref());
        let mut ep_return = 0.0;
        loop {
            let action = if learn {
                dqn.act(&obs, eps, &mut rng)?
            } else {
                rng.random_range(0..num_actions)
            };
            let step = inst.env.step(action)?;
            let next_obs = inst.source.observe(inst.env.as_ref());
            ep_return += f64::from(step.reward);
            frames += 1;
            let done = step.done();
            if learn {
                let prev = std::mem::replace(&mut obs, next_obs);
                nstep[k].push(
                    (prev, action, step.reward),
                    &obs,
                    step.terminated,
                    step.truncated,
                    &mut ready,
                );
                for t in ready.drain(..) {
                    replays.push(k, t);
                }
                if frames >= cfg.dqn.learning_starts && frames % cfg.dqn.train_every == 0 {
                    if let Some(i) = replays.next_instance(cfg.dqn.batch_size, |_| true) {
                        let batch = replays.buffer(i).sample(cfg.dqn.batch_size, &mut rng);
                        last_stats = Some(dqn.update(&batch)?);
                    }
                }
            } else {
                obs = next_obs;
            }
            if frames >= next_log {
                next_log += cfg.train.log_every;
                let (t0, f0) = log_clock;
                let fps = (frames - f0) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
                log_clock = (Instant::now(), frames);
                let mut line = serde_json::json!({
                    "frames": frames, "episodes": episodes, "updates": dqn.updates(),
                    "charts/epsilon": eps, "charts/fps": fps,
                });
                if let Some(s) = last_stats {
                    line["losses/td"] = s.loss.into();
                    line["charts/mean_q"] = s.mean_q.into();
                    line["charts/grad_norm"] = s.grad_norm.into();
                }
                for (i, r) in recent.iter().enumerate() {
                    if !r.is_empty() {
                        line[format!("charts/return/{}", train_names[i])] =
                            (r.iter().sum::<f64>() / r.len() as f64).into();
                    }
                }
                dir.metrics(&line)?;
            }
            if frames >= next_eval {
                next_eval += cfg.train.eval_every;
                last_eval = evaluate(&dqn, &mut evals, frames, &mut rng)?;
                for r in &last_eval {
                    dir.eval(r)?;
                }
                observer(&progress(
                    frames,
                    cfg.train.frames,
                    eps,
                    &train_names,
                    &recent,
                    &last_eval,
                ));
            }
            if frames >= next_ckpt {
                next_ckpt += cfg.train.checkpoint_every;
                checkpoint(&dqn, frames, episodes, eps, dir.path())?;
            }
            if frames >= cfg.train.frames && !done {
                break 'training;
            }
            if done {
                break;
            }
        }
        let inst_recent = &mut recent[k];
        inst_recent.push_back(ep_return);
        if inst_recent.len() > 10 {
            inst_recent.pop_front();
        }
        episodes += 1;
        eps = (eps - cfg.dqn.eps_decay).max(cfg.dqn.eps_min);
        observer(&progress(
            frames,
            cfg.train.frames,
            eps,
            &train_names,
            &recent,
            &last_eval,
        ));
    }

    if last_eval.first().map(|r| r.frames) != Some(frames) {
        last_eval = evaluate(&dqn, &mut evals, frames, &mut rng)?;
        for r in &last_eval {
            dir.eval(r)?;
        }
    }
    checkpoint(&dqn, frames, episodes, eps, dir.path())?;
    observer(&progress(
        frames,
        cfg.train.frames,
        eps,
        &train_names,
        &recent,
        &last_eval,
    ));
    Ok(RunSummary {
        dir: dir.path().to_path_buf(),
        final_eval: last_eval,
        frames,
        resumed_from: 0,
        seconds: started.elapsed().as_secs_f64(),
    })
}

pub(crate) fn progress(
    frames: u64,
    total: u64,
    eps: f64,
    train: &[String],
    recent: &[VecDeque<f64>],
    last_eval: &[EvalRecord],
) -> Progress {
    Progress {
        frames,
        total_frames: total,
        epsilon: eps,
        recent_returns: train
            .iter()
            .zip(recent)
            .filter(|(_, r)| !r.is_empty())
            .map(|(name, r)| (name.clone(), r.iter().sum::<f64>() / r.len() as f64))
            .collect(),
        last_eval: last_eval.to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;

    const GGAT: &str = "[run]\nname = \"t\"\n[env]\ndomain = \"column-balls\"\n[method]\nkind = \"ggat\"\n";

    /// The spec, the state source and a checkpoint's record agree on the agent-relative features.
    #[test]
    fn agent_relative_features_reach_the_spec_and_the_graphs() {
        let mut env = orla_envs::make_str("column-balls:balls=2").unwrap();
        for on in [false, true] {
            let sets = [format!("model.agent_relative={on}")];
            let resolved = TrainConfig::from_toml(GGAT, "t.toml", &sets).unwrap();
            let spec = net_spec(&resolved, env.as_ref()).unwrap();
            let NetInput::Graph {
                feature_dim,
                relative_to,
                ..
            } = spec.input
            else {
                panic!("a graph spec")
            };
            assert_eq!((feature_dim, relative_to), (if on { 9 } else { 7 }, on.then_some(0)));
            let mut source = source_for(&spec, env.as_ref()).unwrap();
            env.reset(1);
            let Obs::Graph(g) = source.reset(env.as_ref()) else {
                panic!("a graph")
            };
            assert_eq!(g.feature_dim, feature_dim);
            if on {
                // The paddle (type 0, one-hot at 7) sits at its own origin; a ball does not.
                let nodes: Vec<&[f32]> = (0..g.num_nodes).map(|i| g.node(i)).collect();
                let paddle = nodes.iter().find(|n| n[7] == 1.0).unwrap();
                assert_eq!(&paddle[5..7], &[0.0, 0.0]);
                assert!(nodes.iter().any(|n| n[8] == 1.0 && n[6] != 0.0));
            }
        }
        // A checkpoint written before the field existed reads as without it.
        let old =
            r#"{"input":"graph","feature_dim":7,"num_types":2,"hidden":8,"heads":1,"layers":1,"velocity_scale":10.0}"#;
        let input: NetInput = serde_json::from_str(old).unwrap();
        assert!(matches!(input, NetInput::Graph { relative_to: None, .. }));
        // A named agent type must exist.
        let sets = ["model.agent_relative=true".to_string(), "model.agent_type=2".into()];
        let resolved = TrainConfig::from_toml(GGAT, "t.toml", &sets).unwrap();
        let e = net_spec(&resolved, env.as_ref()).unwrap_err();
        assert!(e.to_string().contains("model.agent_type = 2"), "{e}");
    }
}
