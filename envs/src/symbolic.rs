//! The symbolic state graph of the paper's §3.2, built from a list of objects.
//!
//! One builder serves training, acting and evaluation alike, whether the objects are the
//! environment's gold list (G-GAT) or the extractor's detections (ORLA): both are reduced to
//! [`ObjectObs`] (type and centre in pixels) first.
//!
//! For each object at time t, its *history object* is the nearest object of the same type at t−1
//! (Euclidean distance; several objects may share one history object, as in the paper). Its node
//! features are
//!
//! `[x, y, dx, dy, θ, one-hot(type)]`
//!
//! with `x = cx / width` and `y = cy / height` (positions normalised to `[0, 1]`),
//! `dx, dy` the change of the normalised position since the history object, multiplied by
//! [`GraphConfig::velocity_scale`] (a choice of ours, default 10, so that one step of a ball at
//! speed 2 on 48 px reads ≈ 0.4 rather than 0.04), and `θ = atan2(dy, dx)` in radians. An object with
//! no history object (the first frame of an episode, or a type absent at t−1) has zero velocity and
//! `θ = 0`. The graph is fully connected; the model adds self-loops.
//!
//! With [`GraphConfig::relative_to`] set to the agent's type (our addition, off by default), every
//! node also carries its position relative to the agent's object, `[x − x_a, y − y_a]`, between θ
//! and the one-hot (zeros when no object of that type is in the frame; the first one when there are
//! several). Why: the test instances put objects where training never did (Column-Balls' random
//! columns). With absolute positions only, what the paddle must do depends on the difference of two
//! inputs that training saw at five ball columns; with the offset as an input of its own the policy
//! transfers (measured in `docs/results/column-balls.md`).

use crate::{FrameSize, GoldObject};

/// One object as the state builder sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectObs {
    /// Type id (gold type, or k-means cluster for the extractor).
    pub type_id: u8,
    /// Centre `[x, y]` in pixels.
    pub center: [f32; 2],
}

impl From<&GoldObject> for ObjectObs {
    fn from(o: &GoldObject) -> Self {
        Self {
            type_id: o.type_id,
            center: o.center,
        }
    }
}

/// Options of the graph builder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraphConfig {
    /// Number of object types (length of the one-hot part).
    pub num_types: usize,
    /// Factor on the normalised velocity `dx, dy`.
    pub velocity_scale: f32,
    /// Objects beyond this many are dropped (in list order).
    pub max_nodes: usize,
    /// The agent's type id, when nodes also carry their position relative to the agent's object
    /// (module doc).
    pub relative_to: Option<u8>,
}

impl GraphConfig {
    /// The defaults for a domain with `num_types` types.
    pub fn new(num_types: usize) -> Self {
        Self {
            num_types,
            velocity_scale: 10.0,
            max_nodes: 64,
            relative_to: None,
        }
    }

    /// Features per node: `[x, y, dx, dy, θ]`, `[x − x_a, y − y_a]` with [`Self::relative_to`],
    /// and the one-hot type.
    pub fn feature_dim(&self) -> usize {
        feature_dim(self.num_types, self.relative_to.is_some())
    }

    /// Where the one-hot type starts in a node's features.
    fn type_offset(&self) -> usize {
        self.feature_dim() - self.num_types
    }
}

/// Features per node for `num_types` object types, with or without the agent-relative position.
pub fn feature_dim(num_types: usize, agent_relative: bool) -> usize {
    5 + if agent_relative { 2 } else { 0 } + num_types
}

/// A symbolic state graph: `num_nodes` rows of `feature_dim` features (fully connected).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Graph {
    /// Number of nodes.
    pub num_nodes: usize,
    /// Features per node.
    pub feature_dim: usize,
    /// `num_nodes * feature_dim` values, row-major.
    pub features: Vec<f32>,
}

impl Graph {
    /// Row `i`'s features.
    pub fn node(&self, i: usize) -> &[f32] {
        &self.features[i * self.feature_dim..(i + 1) * self.feature_dim]
    }
}

/// Builds graphs frame after frame, remembering the previous frame's objects for the velocities.
#[derive(Debug, Clone)]
pub struct GraphBuilder {
    cfg: GraphConfig,
    size: FrameSize,
    prev: Vec<ObjectObs>,
    has_prev: bool,
}

impl GraphBuilder {
    /// A builder for frames of `size`.
    pub fn new(cfg: GraphConfig, size: FrameSize) -> Self {
        Self {
            cfg,
            size,
            prev: Vec::new(),
            has_prev: false,
        }
    }

    /// The builder's options.
    pub fn config(&self) -> &GraphConfig {
        &self.cfg
    }

    /// Forget the history: call at the start of every episode.
    pub fn reset(&mut self) {
        self.prev.clear();
        self.has_prev = false;
    }

    /// The graph of `objects` (this frame), using the previous call's objects as history; then
    /// remember `objects` for the next call. Types at or beyond `num_types` are clamped to the last.
    pub fn build(&mut self, objects: &[ObjectObs], out: &mut Graph) {
        let n = objects.len().min(self.cfg.max_nodes);
        let dim = self.cfg.feature_dim();
        out.num_nodes = n;
        out.feature_dim = dim;
        out.features.clear();
        out.features.resize(n * dim, 0.0);
        let (w, h) = (self.size.width as f32, self.size.height as f32);
        let agent = self
            .cfg
            .relative_to
            .and_then(|t| objects.iter().find(|o| o.type_id == t))
            .map(|a| (a.center[0] / w, a.center[1] / h));
        let type_offset = self.cfg.type_offset();
        for (i, o) in objects[..n].iter().enumerate() {
            let row = &mut out.features[i * dim..(i + 1) * dim];
            let (x, y) = (o.center[0] / w, o.center[1] / h);
            row[0] = x;
            row[1] = y;
            let history = if self.has_prev {
                nearest_same_type(&self.prev, o)
            } else {
                None
            };
            if let Some(p) = history {
                let dx = (x - p.center[0] / w) * self.cfg.velocity_scale;
                let dy = (y - p.center[1] / h) * self.cfg.velocity_scale;
                row[2] = dx;
                row[3] = dy;
                row[4] = dy.atan2(dx);
            }
            if let Some((ax, ay)) = agent {
                row[5] = x - ax;
                row[6] = y - ay;
            }
            let t = (o.type_id as usize).min(self.cfg.num_types.saturating_sub(1));
            row[type_offset + t] = 1.0;
        }
        self.prev.clear();
        self.prev.extend_from_slice(objects);
        self.has_prev = true;
    }
}

fn nearest_same_type<'a>(prev: &'a [ObjectObs], o: &ObjectObs) -> Option<&'a ObjectObs> {
    let d2 = |p: &ObjectObs| (p.center[0] - o.center[0]).powi(2) + (p.center[1] - o.center[1]).powi(2);
    prev.iter()
        .filter(|p| p.type_id == o.type_id)
        .min_by(|a, b| d2(a).total_cmp(&d2(b)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(t: u8, x: f32, y: f32) -> ObjectObs {
        ObjectObs {
            type_id: t,
            center: [x, y],
        }
    }

    #[test]
    fn features_are_position_velocity_angle_and_type() {
        let mut b = GraphBuilder::new(GraphConfig::new(2), FrameSize::DEFAULT);
        let mut g = Graph::default();
        b.build(&[obj(0, 24.0, 45.0), obj(1, 12.0, 10.0)], &mut g);
        assert_eq!((g.num_nodes, g.feature_dim), (2, 7));
        assert_eq!(
            g.node(0),
            &[0.5, 45.0 / 48.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            "no history on the first frame"
        );
        // The ball moves down 2 px, the paddle right 3 px.
        b.build(&[obj(1, 12.0, 12.0), obj(0, 27.0, 45.0)], &mut g);
        let ball = g.node(0);
        assert!((ball[2]).abs() < 1e-6 && (ball[3] - 20.0 / 48.0).abs() < 1e-6);
        assert!(
            (ball[4] - std::f32::consts::FRAC_PI_2).abs() < 1e-6,
            "moving down is +π/2"
        );
        assert_eq!(&ball[5..], &[0.0, 1.0]);
        let paddle = g.node(1);
        assert!((paddle[2] - 30.0 / 48.0).abs() < 1e-6 && paddle[4].abs() < 1e-6);
    }

    #[test]
    fn agent_relative_positions_sit_between_angle_and_type() {
        let mut cfg = GraphConfig::new(2);
        cfg.relative_to = Some(0);
        let mut b = GraphBuilder::new(cfg, FrameSize::DEFAULT);
        let mut g = Graph::default();
        b.build(&[obj(1, 12.0, 12.0), obj(0, 24.0, 45.0)], &mut g);
        assert_eq!(g.feature_dim, 9);
        let ball = g.node(0);
        assert!((ball[5] - (12.0 - 24.0) / 48.0).abs() < 1e-6 && (ball[6] - (12.0 - 45.0) / 48.0).abs() < 1e-6);
        assert_eq!(&ball[7..], &[0.0, 1.0]);
        assert_eq!(
            &g.node(1)[5..],
            &[0.0, 0.0, 1.0, 0.0],
            "the agent sits at its own origin"
        );
        // No agent in the frame: zero offsets, the rest unchanged.
        b.build(&[obj(1, 12.0, 14.0)], &mut g);
        assert_eq!(&g.node(0)[5..], &[0.0, 0.0, 0.0, 1.0]);
        assert!((g.node(0)[3] - 20.0 / 48.0).abs() < 1e-6);
    }

    #[test]
    fn history_is_the_nearest_object_of_the_same_type() {
        let mut b = GraphBuilder::new(GraphConfig::new(2), FrameSize::DEFAULT);
        let mut g = Graph::default();
        // Two balls, and a paddle right next to the second one: it must not be its history.
        b.build(&[obj(1, 10.0, 10.0), obj(1, 30.0, 30.0), obj(0, 31.0, 31.0)], &mut g);
        b.build(&[obj(1, 29.0, 32.0)], &mut g);
        let n = g.node(0);
        let scale = 10.0 / 48.0;
        assert!(
            (n[2] + scale).abs() < 1e-6 && (n[3] - 2.0 * scale).abs() < 1e-6,
            "{n:?}"
        );
        b.reset();
        b.build(&[obj(1, 0.0, 0.0)], &mut g);
        assert_eq!(&g.node(0)[2..5], &[0.0, 0.0, 0.0], "reset forgets the history");
    }

    #[test]
    fn node_count_is_capped() {
        let mut cfg = GraphConfig::new(1);
        cfg.max_nodes = 2;
        let mut b = GraphBuilder::new(cfg, FrameSize::DEFAULT);
        let mut g = Graph::default();
        b.build(&[obj(0, 1.0, 1.0), obj(0, 2.0, 2.0), obj(0, 3.0, 3.0)], &mut g);
        assert_eq!(g.num_nodes, 2);
        assert_eq!(g.features.len(), 2 * 6);
    }
}
