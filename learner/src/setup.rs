//! Run setup shared by every loop and role: the network spec a config asks for, the state source
//! each instance is read through, how a method-`orla` run reaches its object extractor, and the
//! seed of every training episode. Serial training, the distributed learner, the actors,
//! `orla eval` and `orla coverage` all build their inputs here, so they cannot disagree.

use std::sync::Arc;

use orla_envs::Env;

use crate::config::{AgentType, Method, Resolved};
use crate::error::{LearnerError, Result};
use crate::eval::EVAL_SEED_BASE;
use crate::net::{NetInput, NetSpec};
use crate::records::CheckpointMeta;
use crate::state::{ExtractorGraphSource, GoldGraphSource, ObjectFinder, PixelSource, StateSource};

/// The network spec a method needs on a training instance.
pub fn net_spec(resolved: &Resolved, env: &dyn Env) -> Result<NetSpec> {
    let m = &resolved.config.model;
    let num_types = match resolved.config.method.kind {
        Method::Orla => extractor_type_count(resolved)?,
        _ => env.info().type_names.len(),
    };
    let agent = match m.agent_relative {
        true => Some(agent_type(resolved, env)?),
        false => None,
    };
    if let Some(t) = agent.filter(|t| *t as usize >= num_types) {
        let whose = match resolved.config.method.kind {
            Method::Orla => format!("the extractor {}", extractor_dir(resolved).display()),
            _ => env.spec().to_string(),
        };
        return Err(LearnerError::Unsupported(format!(
            "model.agent_type = {t}: {whose} has {num_types} object types (ids 0..{num_types})"
        )));
    }
    let input = match resolved.config.method.kind {
        Method::Ggat | Method::Random | Method::Orla => NetInput::Graph {
            feature_dim: orla_envs::symbolic::feature_dim(num_types, m.agent_relative),
            relative_to: agent,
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

/// The type agent-relative features are measured from: `model.agent_type` if it names one; with
/// `"auto"`, for method `orla` the type the extractor's `fit-agent` stage found (its
/// `agent.json`), for gold objects the domain's agent; unset, the domain's agent.
pub fn agent_type(resolved: &Resolved, env: &dyn Env) -> Result<u8> {
    match resolved.config.model.agent_type {
        Some(AgentType::Id(t)) => Ok(t),
        Some(AgentType::Auto(_)) if resolved.config.method.kind == Method::Orla => {
            let dir = extractor_dir(resolved);
            let fit = orla_extractor::stages::load_agent(&dir)
                .map_err(|e| LearnerError::Unsupported(format!("model.agent_type = \"auto\": {e}")))?;
            Ok(fit.agent_type)
        }
        Some(AgentType::Auto(_)) | None => Ok(env.info().agent_type),
    }
}

/// The object types a method-`orla` run's graphs carry: the extractor's k-means clusters (its
/// `types.json`), which may outnumber the environment's own types (a real game's score digits
/// are a kind of detection of their own).
pub fn extractor_type_count(resolved: &Resolved) -> Result<usize> {
    let dir = extractor_dir(resolved);
    orla_extractor::kmeans::KMeans::load(&dir).map(|types| types.k()).map_err(|e| {
        LearnerError::Unsupported(format!(
            "method orla reads its object types from the extractor's types.json: {e}; run `orla extractor pipeline` (or `fit-types`) for {}",
            dir.display()
        ))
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
    /// state source gets a client of its own; a request waits at most `timeout`, then asks again
    /// (another replica), until an answer or `stop`.
    Service {
        /// The actor's session.
        session: zenoh::Session,
        /// The run whose service to query.
        run: orla_proto::RunId,
        /// How long one request may wait.
        timeout: std::time::Duration,
        /// The actor's shutdown: a client stops asking again once it is triggered.
        stop: orla_transport::Shutdown,
    },
}

impl ExtractorHandle {
    /// The service of `run` for a method-`orla` run (None for other methods); its clients wait
    /// for a replica until `stop`.
    pub fn service_for(
        resolved: &Resolved,
        session: &zenoh::Session,
        run: &orla_proto::RunId,
        stop: &orla_transport::Shutdown,
    ) -> Option<Self> {
        (resolved.config.method.kind == Method::Orla).then(|| Self::Service {
            session: session.clone(),
            run: run.clone(),
            timeout: EXTRACTOR_TIMEOUT,
            stop: stop.clone(),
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
            Self::Service {
                session,
                run,
                timeout,
                stop,
            } => Ok(Box::new(
                orla_extractor::service::RemoteExtractor::new(session.clone(), run, *timeout).until(stop.clone()),
            )),
        }
    }
}

/// How long an actor's extractor request waits for an answer before it asks again (the service
/// answers in milliseconds; a request to a replica that died goes to another one after this).
pub const EXTRACTOR_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);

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
    meta: &CheckpointMeta,
    dir: Option<&std::path::Path>,
) -> Result<Option<ExtractorHandle>> {
    if meta.method != Method::Orla {
        return Ok(None);
    }
    if let Some(dir) = dir {
        let model = orla_extractor::model::Model::load(dir)
            .map_err(|e| LearnerError::Unsupported(format!("--extractor {}: {e}", dir.display())))?;
        return Ok(Some(ExtractorHandle::Local(Arc::new(model))));
    }
    let resolved = run_config(checkpoint).map_err(|e| {
        LearnerError::Unsupported(format!(
            "a method-`orla` checkpoint reads its run's extractor: {e}; pass --extractor DIR"
        ))
    })?;
    load_extractor(&resolved)
}

/// The configuration of the run a checkpoint belongs to (`config.toml` two folders above the
/// checkpoint folder).
pub fn run_config(checkpoint: &std::path::Path) -> Result<Resolved> {
    let found = crate::rundir::find_checkpoint(checkpoint)?;
    let config = found
        .parent()
        .and_then(|c| c.parent())
        .map(|run| run.join("config.toml"))
        .filter(|c| c.is_file())
        .ok_or_else(|| LearnerError::Checkpoint {
            path: found.clone(),
            reason: "no config.toml of its run two folders up".into(),
        })?;
    Ok(crate::config::TrainConfig::load(&config, &[])?)
}

/// An environment for `instance` and the state source a network `spec` reads it through (graphs
/// from `extractor` for method `orla`): what every loop, evaluator and actor steps.
pub fn instance(
    instance: &orla_envs::EnvSpec,
    spec: &NetSpec,
    extractor: Option<&ExtractorHandle>,
) -> Result<(Box<dyn Env>, Box<dyn StateSource>)> {
    let env = orla_envs::make(instance)?;
    let source = source_with(spec, env.as_ref(), extractor)?;
    Ok((env, source))
}

/// [`source_for`], except that graphs come from `extractor` when one is given (method `orla`).
pub fn source_with(spec: &NetSpec, env: &dyn Env, extractor: Option<&ExtractorHandle>) -> Result<Box<dyn StateSource>> {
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
        return source_for(spec, env);
    };
    // The graphs carry the extractor's types, not the environment's: only the actions must agree.
    check_actions(spec, env)?;
    Ok(Box::new(ExtractorGraphSource::new(
        extractor.finder(env.frame_size())?,
        num_types,
        env.frame_size(),
        velocity_scale,
        relative_to,
    )))
}

/// Refuse an environment whose action count is not the one the network scores.
fn check_actions(spec: &NetSpec, env: &dyn Env) -> Result<()> {
    if env.num_actions() != spec.num_actions {
        return Err(LearnerError::Unsupported(format!(
            "{} has {} actions; the network scores {}",
            env.spec(),
            env.num_actions(),
            spec.num_actions
        )));
    }
    Ok(())
}

/// The state source a network spec reads, for `env`; refuses instances it cannot read (another
/// number of object types, another frame size, another action count).
pub fn source_for(spec: &NetSpec, env: &dyn Env) -> Result<Box<dyn StateSource>> {
    check_actions(spec, env)?;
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
pub fn episode_seed(seed: u64, k: u64) -> u64 {
    let mut z = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(k.wrapping_add(1));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    (z ^ (z >> 31)) % EVAL_SEED_BASE
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use crate::state::Obs;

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
            env.reset(1).unwrap();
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

    /// Method `orla`'s graphs carry the extractor's types, however many k-means made: five on a
    /// domain that lists two; without `types.json` the error names it.
    #[test]
    fn an_orla_spec_takes_the_extractors_type_count() {
        let env = orla_envs::make_str("column-balls:balls=2").unwrap();
        let dir = std::env::temp_dir().join(format!("orla-setup-types-{}", std::process::id()));
        let orla = format!(
            "[run]\nname = \"t\"\n[env]\ndomain = \"column-balls\"\n[method]\nkind = \"orla\"\nextractor = \"{}\"\n",
            dir.display()
        );
        let resolved = TrainConfig::from_toml(&orla, "t.toml", &[]).unwrap();
        let e = net_spec(&resolved, env.as_ref()).unwrap_err().to_string();
        assert!(e.contains("types.json") && e.contains("fit-types"), "{e}");
        let points: Vec<Vec<f32>> = (0..50).map(|i| vec![(i % 5) as f32, 0.0, 0.0, 0.5, 0.5]).collect();
        orla_extractor::KMeans::fit(&points, 5, 1, 20)
            .unwrap()
            .save(&dir)
            .unwrap();
        let spec = net_spec(&resolved, env.as_ref()).unwrap();
        let NetInput::Graph {
            num_types, feature_dim, ..
        } = spec.input
        else {
            panic!("a graph spec")
        };
        assert_eq!(
            (num_types, feature_dim),
            (5, orla_envs::symbolic::feature_dim(5, false))
        );
        // Gold graphs of the same domain still have its two types, and are refused by name.
        let e = source_for(&spec, env.as_ref()).err().unwrap().to_string();
        assert!(e.contains("2 object types"), "{e}");
        let sets = ["model.agent_relative=true".to_string(), "model.agent_type=5".into()];
        let resolved = TrainConfig::from_toml(&orla, "t.toml", &sets).unwrap();
        let e = net_spec(&resolved, env.as_ref()).unwrap_err().to_string();
        assert!(e.contains("the extractor") && e.contains("5 object types"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
