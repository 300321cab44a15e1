//! What a policy observes: the state sources that turn an environment's current frame into an
//! observation, used identically by training, acting and evaluation.
//!
//! - [`GoldGraphSource`]: the symbolic graph of the gold objects (G-GAT).
//! - [`PixelSource`]: the last `k` RGB frames stacked channel-wise (the Nature-CNN baseline).
//! - [`ExtractorGraphSource`]: the symbolic graph of what the object extractor finds in the
//!   rendered frame (ORLA), built by the same [`orla_envs::symbolic::GraphBuilder`] as the gold one.

use orla_envs::symbolic::{Graph, GraphBuilder, GraphConfig, ObjectObs};
use std::sync::Arc;

use orla_envs::{Env, Frame, FrameSize, GoldObject};
use orla_extractor::dataset::FrameSet;
use orla_extractor::model::Model;
use orla_extractor::service::RemoteExtractor;
use orla_extractor::{Detection, ExtractorError};

/// One observation.
#[derive(Debug, Clone, PartialEq)]
pub enum Obs {
    /// A symbolic state graph.
    Graph(Graph),
    /// `channels` planes of `height × width`, values 0..=255, plane-major (`k` frames × RGB).
    Pixels(PixelObs),
}

/// Stacked frames, oldest first. Frames are shared between the overlapping stacks of consecutive
/// observations, so a replay buffer holds about one frame per transition, not `2k`.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelObs {
    /// Frame size.
    pub size: FrameSize,
    /// The stacked frames (RGB, row-major HWC as rendered).
    pub frames: Vec<Arc<Frame>>,
}

impl PixelObs {
    /// Number of planes: 3 per frame.
    pub fn channels(&self) -> usize {
        3 * self.frames.len()
    }

    /// Append the stack as CHW planes scaled to `[0, 1]` (what the CNN reads).
    pub fn extend_chw(&self, out: &mut Vec<f32>) {
        let plane = self.size.width as usize * self.size.height as usize;
        for f in &self.frames {
            let src = f.data();
            for c in 0..3 {
                out.extend((0..plane).map(|i| f32::from(src[i * 3 + c]) * (1.0 / 255.0)));
            }
        }
    }
}

/// Turns the environment's current state into observations, keeping whatever history it needs.
pub trait StateSource: Send {
    /// Start of an episode (after `env.reset`): forget the history and observe the first frame.
    fn reset(&mut self, env: &dyn Env) -> Obs;
    /// Observe the state after a step.
    fn observe(&mut self, env: &dyn Env) -> Obs;
}

/// The gold objects' symbolic graph.
pub struct GoldGraphSource {
    builder: GraphBuilder,
    gold: Vec<GoldObject>,
    objects: Vec<ObjectObs>,
}

impl GoldGraphSource {
    /// A source for an environment with `num_types` object types and frames of `size`; with
    /// `relative_to` (the agent's type) nodes also carry their offset from the agent's object.
    pub fn new(num_types: usize, size: FrameSize, velocity_scale: f32, relative_to: Option<u8>) -> Self {
        let mut cfg = GraphConfig::new(num_types);
        cfg.velocity_scale = velocity_scale;
        cfg.relative_to = relative_to;
        Self {
            builder: GraphBuilder::new(cfg, size),
            gold: Vec::new(),
            objects: Vec::new(),
        }
    }

    fn graph(&mut self, env: &dyn Env) -> Obs {
        self.gold.clear();
        env.objects(&mut self.gold);
        self.objects.clear();
        self.objects.extend(self.gold.iter().map(ObjectObs::from));
        let mut g = Graph::default();
        self.builder.build(&self.objects, &mut g);
        Obs::Graph(g)
    }
}

impl StateSource for GoldGraphSource {
    fn reset(&mut self, env: &dyn Env) -> Obs {
        self.builder.reset();
        self.graph(env)
    }
    fn observe(&mut self, env: &dyn Env) -> Obs {
        self.graph(env)
    }
}

/// Where an [`ExtractorGraphSource`] gets its detections: the model in this process (serial
/// mode), or a run's extractor service over Zenoh (actors of a distributed run).
pub trait ObjectFinder: Send {
    /// The detections of every frame of `set`.
    fn find(&mut self, set: &FrameSet) -> Result<Vec<Vec<Detection>>, ExtractorError>;
}

impl ObjectFinder for Arc<Model> {
    fn find(&mut self, set: &FrameSet) -> Result<Vec<Vec<Detection>>, ExtractorError> {
        self.detect(set)
    }
}

impl ObjectFinder for RemoteExtractor {
    fn find(&mut self, set: &FrameSet) -> Result<Vec<Vec<Detection>>, ExtractorError> {
        self.detect_waiting(set)
    }
}

/// The graph of the objects a trained extractor finds in each rendered frame (method `orla`): the
/// policy never sees gold objects, only pixels through the extractor.
pub struct ExtractorGraphSource {
    finder: Box<dyn ObjectFinder>,
    builder: GraphBuilder,
    frame: Frame,
    set: FrameSet,
    objects: Vec<ObjectObs>,
    failures: u64,
}

impl ExtractorGraphSource {
    /// A source reading frames of `size` through `finder`, for `num_types` object types; with
    /// `relative_to` (the extractor's type id of the agent) nodes also carry their offset from it.
    pub fn new(
        finder: Box<dyn ObjectFinder>,
        num_types: usize,
        size: FrameSize,
        velocity_scale: f32,
        relative_to: Option<u8>,
    ) -> Self {
        let mut cfg = GraphConfig::new(num_types);
        cfg.velocity_scale = velocity_scale;
        cfg.relative_to = relative_to;
        let frame = Frame::new(size);
        Self {
            finder,
            builder: GraphBuilder::new(cfg, size),
            set: FrameSet::single(&frame),
            frame,
            objects: Vec::new(),
            failures: 0,
        }
    }

    /// Detect the objects of `env`'s current frame into `self.objects`.
    fn detect(&mut self, env: &dyn Env) -> Result<(), ExtractorError> {
        env.render(&mut self.frame);
        self.set.pixels.copy_from_slice(self.frame.data());
        self.objects.clear();
        let found = self.finder.find(&self.set)?;
        if let Some(frame) = found.first() {
            self.objects.extend(frame.iter().map(|d| ObjectObs {
                type_id: d.type_id.unwrap_or(0),
                center: d.center,
            }));
        }
        Ok(())
    }

    fn graph(&mut self, env: &dyn Env) -> Obs {
        // Frame sizes are checked before acting (a local model when the source is made, the
        // service by the actor's first query), and a service client waits for a replica until
        // its actor stops, so a failure is an actor stopping (which sends nothing of this step)
        // or a replica's error reply; the frame then shows no objects (logged, throttled by
        // count) rather than stopping the actor.
        if let Err(e) = self.detect(env) {
            self.failures += 1;
            self.objects.clear();
            if self.failures.is_power_of_two() {
                tracing::error!(error = %e, failures = self.failures, "extractor failed on a frame: no objects");
            }
        }
        let mut g = Graph::default();
        self.builder.build(&self.objects, &mut g);
        Obs::Graph(g)
    }
}

impl StateSource for ExtractorGraphSource {
    fn reset(&mut self, env: &dyn Env) -> Obs {
        self.builder.reset();
        self.graph(env)
    }
    fn observe(&mut self, env: &dyn Env) -> Obs {
        self.graph(env)
    }
}

/// The last `stack` frames, oldest first; at an episode's start the first frame is repeated.
pub struct PixelSource {
    stack: usize,
    frames: std::collections::VecDeque<Arc<Frame>>,
}

impl PixelSource {
    /// A source stacking `stack` frames.
    pub fn new(stack: usize) -> Self {
        Self {
            stack: stack.max(1),
            frames: std::collections::VecDeque::new(),
        }
    }

    fn obs(&self) -> Obs {
        Obs::Pixels(PixelObs {
            size: self.frames[0].size(),
            frames: self.frames.iter().cloned().collect(),
        })
    }
}

impl StateSource for PixelSource {
    fn reset(&mut self, env: &dyn Env) -> Obs {
        let f = Arc::new(env.render_new());
        self.frames.clear();
        for _ in 0..self.stack {
            self.frames.push_back(f.clone());
        }
        self.obs()
    }
    fn observe(&mut self, env: &dyn Env) -> Obs {
        self.frames.pop_front();
        self.frames.push_back(Arc::new(env.render_new()));
        self.obs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gold_graph_has_one_node_per_object_and_velocities_after_a_step() {
        let mut env = orla_envs::make_str("column-balls:balls=3").unwrap();
        let mut src = GoldGraphSource::new(2, env.frame_size(), 10.0, None);
        env.reset(0).unwrap();
        let Obs::Graph(g0) = src.reset(env.as_ref()) else {
            panic!("graph")
        };
        assert_eq!((g0.num_nodes, g0.feature_dim), (4, 7));
        assert!(g0.features.chunks(7).all(|r| r[2] == 0.0 && r[3] == 0.0));
        env.step(0).unwrap();
        let Obs::Graph(g1) = src.observe(env.as_ref()) else {
            panic!("graph")
        };
        assert!(g1.features.chunks(7).skip(1).all(|r| r[3] != 0.0), "balls move: {g1:?}");
    }

    #[test]
    fn pixel_stack_is_chw_oldest_first() {
        let mut env = orla_envs::make_str("navigation:goal=7:5").unwrap();
        let mut src = PixelSource::new(2);
        env.reset(0).unwrap();
        let Obs::Pixels(p0) = src.reset(env.as_ref()) else {
            panic!("pixels")
        };
        assert_eq!(p0.channels(), 6);
        let plane = 48 * 48;
        let mut c0 = Vec::new();
        p0.extend_chw(&mut c0);
        assert_eq!(c0.len(), 6 * plane);
        assert_eq!(&c0[..3 * plane], &c0[3 * plane..], "first frame repeated");
        env.step(3).unwrap();
        let Obs::Pixels(p1) = src.observe(env.as_ref()) else {
            panic!("pixels")
        };
        assert!(
            Arc::ptr_eq(&p1.frames[0], &p0.frames[1]),
            "frames are shared, oldest first"
        );
        let mut c1 = Vec::new();
        p1.extend_chw(&mut c1);
        assert_ne!(&c1[..3 * plane], &c1[3 * plane..]);
        let f = env.render_new();
        let (x, y) = (7, 5);
        let want = f32::from(f.data()[(y * 48 + x) * 3]) * (1.0 / 255.0);
        assert_eq!(c1[3 * plane + y * 48 + x], want, "R plane of the newest frame");
    }
}
