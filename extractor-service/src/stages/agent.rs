//! The `fit-agent` stage: random play on every training instance through the finished extractor
//! (detector and types), the actions recorded beside the frames, and [`crate::agent::fit_agent`]
//! naming the type the actions move. Saved as `model/agent.json`, which `model.agent_type =
//! "auto"` reads, so agent-relative features need no human label.

use serde::{Deserialize, Serialize};

use crate::agent::{fit_agent, AgentFit, PlayStep};
use crate::dataset::FrameSet;
use crate::layout::Layout;
use crate::model::Model;
use crate::suite::Suite;
use crate::ExtractorError;

use super::StageProgress;

/// The file the fit is saved to, in the extractor's model folder.
pub const AGENT_FILE: &str = "agent.json";

/// Options of [`fit_agent_stage`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AgentStage {
    /// Random steps on each training instance.
    pub steps: usize,
    /// Seed of the play and of the control's shuffle.
    pub seed: u64,
}

impl Default for AgentStage {
    /// 2,000 steps per instance, seed 4.
    fn default() -> Self {
        Self { steps: 2000, seed: 4 }
    }
}

/// Fit the agent's type of the extractor in `layout` on `suite`'s training instances and save it.
pub fn fit_agent_stage(
    suite: &Suite,
    layout: &Layout,
    stage: &AgentStage,
    on: &mut dyn FnMut(StageProgress<'_>),
) -> Result<AgentFit, ExtractorError> {
    let model = Model::load(&layout.model())?;
    let mut steps = Vec::new();
    for (k, spec) in suite.train().iter().enumerate() {
        steps.extend(play(&model, spec, stage.steps, stage.seed.wrapping_add(k as u64))?);
    }
    let fit = fit_agent(&steps, suite.actions(), stage.seed)?;
    let path = layout.model().join(AGENT_FILE);
    let json = serde_json::to_string_pretty(&fit).map_err(|e| ExtractorError::invalid("agent", e.to_string()))?;
    std::fs::write(&path, json).map_err(|e| ExtractorError::invalid("agent", format!("{}: {e}", path.display())))?;
    on(StageProgress::AgentFitted(&fit));
    Ok(fit)
}

/// The fitted agent type saved in the extractor folder `model_dir`.
pub fn load_agent(model_dir: &std::path::Path) -> Result<AgentFit, ExtractorError> {
    let path = model_dir.join(AGENT_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        ExtractorError::invalid(
            "agent",
            format!(
                "{}: {e}; run `orla extractor fit-agent` (or `pipeline`) first",
                path.display()
            ),
        )
    })?;
    serde_json::from_str(&text).map_err(|e| ExtractorError::invalid("agent", format!("{}: {e}", path.display())))
}

/// `steps` random steps on `spec`, each frame's objects found by `model`.
fn play(model: &Model, spec: &orla_envs::EnvSpec, steps: usize, seed: u64) -> Result<Vec<PlayStep>, ExtractorError> {
    let mut env = orla_envs::make(spec).map_err(|e| ExtractorError::invalid("env", e.to_string()))?;
    let mut rng = seed;
    let mut next = move || {
        rng = rng
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        rng >> 33
    };
    let mut set = FrameSet::new(env.frame_size());
    let mut actions = Vec::with_capacity(steps);
    // Frame i is followed by frame i + 1 unless an episode ended between them.
    let mut continues = Vec::with_capacity(steps);
    env.reset(seed)
        .map_err(|e| ExtractorError::invalid("env", e.to_string()))?;
    set.push(&env.render_new(), Vec::new());
    for _ in 0..steps {
        let action = (next() % env.num_actions() as u64) as usize;
        let step = env
            .step(action)
            .map_err(|e| ExtractorError::invalid("env", e.to_string()))?;
        actions.push(action);
        continues.push(!step.done());
        if step.done() {
            env.reset(next())
                .map_err(|e| ExtractorError::invalid("env", e.to_string()))?;
        }
        set.push(&env.render_new(), Vec::new());
    }
    let found = model.detect(&set)?;
    Ok((0..steps)
        .filter(|&i| continues[i])
        .map(|i| PlayStep {
            before: found[i].clone(),
            after: found[i + 1].clone(),
            action: actions[i],
            previous_action: (i > 0 && continues[i - 1]).then(|| actions[i - 1]),
        })
        .collect())
}
