//! Observations on the wire: the learner's [`Obs`] to and from `orla-proto`'s [`Observation`].
//!
//! An experience chunk carries each transition's `obs` and `next_obs` in full, so that a chunk is
//! self-contained and a lost chunk loses nothing else. The receiving side rebuilds the sharing
//! that serial mode has for free: a stacked pixel observation repeats `k − 1` frames of the one
//! before it, and [`ObsDecoder`] (one per actor stream) hands out the same `Arc<Frame>` for a frame
//! whose bytes it has just seen, so a replay buffer again holds about one frame per transition.

use std::collections::VecDeque;
use std::sync::Arc;

use orla_envs::symbolic::Graph;
use orla_envs::{Frame, FrameSize};
use orla_proto::{Observation, SymbolicGraph};

use crate::net::{NetInput, NetSpec};
use crate::state::{Obs, PixelObs};

/// The wire form of an observation.
pub fn to_proto(obs: &Obs) -> Observation {
    match obs {
        Obs::Graph(g) => Observation::Graph(SymbolicGraph {
            num_nodes: g.num_nodes as u16,
            feature_dim: g.feature_dim as u16,
            features: g.features.clone(),
        }),
        Obs::Pixels(p) => {
            let mut data = Vec::with_capacity(p.frames.len() * p.size.rgb_len());
            for f in &p.frames {
                data.extend_from_slice(f.data());
            }
            Observation::Pixels {
                width: p.size.width as u16,
                height: p.size.height as u16,
                channels: p.channels() as u16,
                data,
            }
        }
    }
}

/// Rebuilds observations of one actor's stream, sharing repeated frames.
#[derive(Debug, Default)]
pub struct ObsDecoder {
    recent: VecDeque<Arc<Frame>>,
}

impl ObsDecoder {
    /// Frames remembered for sharing (two stacks of the largest stack orla uses).
    const RECENT: usize = 16;

    /// A decoder with nothing seen yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forget what was seen (the stream restarted).
    pub fn reset(&mut self) {
        self.recent.clear();
    }

    /// The observation `o`, checked against what `spec` reads; the error names the mismatch.
    pub fn decode(&mut self, o: &Observation, spec: &NetSpec) -> Result<Obs, String> {
        match (o, spec.input) {
            (Observation::Graph(g), NetInput::Graph { feature_dim, .. }) => {
                if g.feature_dim as usize != feature_dim {
                    return Err(format!(
                        "graph with {} features a node; the network reads {feature_dim}",
                        g.feature_dim
                    ));
                }
                if g.num_nodes == 0 {
                    return Err("graph with no nodes".into());
                }
                Ok(Obs::Graph(Graph {
                    num_nodes: g.num_nodes as usize,
                    feature_dim: g.feature_dim as usize,
                    features: g.features.clone(),
                }))
            }
            (
                Observation::Pixels {
                    width,
                    height,
                    channels,
                    data,
                },
                NetInput::Pixels {
                    channels: c,
                    height: h,
                    width: w,
                },
            ) => {
                if (*channels as usize, *height as usize, *width as usize) != (c, h, w) {
                    return Err(format!(
                        "pixels {channels}x{height}x{width}; the network reads {c}x{h}x{w}"
                    ));
                }
                let size = FrameSize {
                    width: u32::from(*width),
                    height: u32::from(*height),
                };
                let frames = data
                    .chunks_exact(size.rgb_len())
                    .map(|bytes| self.intern(size, bytes))
                    .collect();
                Ok(Obs::Pixels(PixelObs { size, frames }))
            }
            (Observation::Graph(_), _) => Err("a graph where the network reads pixels".into()),
            (Observation::Pixels { .. }, _) => Err("pixels where the network reads graphs".into()),
        }
    }

    fn intern(&mut self, size: FrameSize, bytes: &[u8]) -> Arc<Frame> {
        if let Some(f) = self.recent.iter().rev().find(|f| f.size() == size && f.data() == bytes) {
            return f.clone();
        }
        let mut frame = Frame::new(size);
        frame.data_mut().copy_from_slice(bytes);
        let f = Arc::new(frame);
        self.recent.push_back(f.clone());
        if self.recent.len() > Self::RECENT {
            self.recent.pop_front();
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::{GoldGraphSource, PixelSource, StateSource};

    fn pixel_spec(channels: usize) -> NetSpec {
        NetSpec {
            input: NetInput::Pixels {
                channels,
                height: 48,
                width: 48,
            },
            num_actions: 3,
        }
    }

    #[test]
    fn pixel_stacks_round_trip_and_share_frames() {
        let mut env = orla_envs::make_str("column-balls:balls=2").unwrap();
        let mut src = PixelSource::new(4);
        env.reset(3).unwrap();
        let o0 = src.reset(env.as_ref());
        env.step(1).unwrap();
        let o1 = src.observe(env.as_ref());
        let mut dec = ObsDecoder::new();
        let spec = pixel_spec(12);
        let d0 = dec.decode(&to_proto(&o0), &spec).unwrap();
        let d1 = dec.decode(&to_proto(&o1), &spec).unwrap();
        assert_eq!(d0, o0);
        assert_eq!(d1, o1);
        let (Obs::Pixels(p0), Obs::Pixels(p1)) = (&d0, &d1) else {
            panic!("pixels")
        };
        assert!(
            Arc::ptr_eq(&p0.frames[0], &p0.frames[3]),
            "a repeated first frame is one frame"
        );
        assert!(
            Arc::ptr_eq(&p1.frames[0], &p0.frames[1]),
            "overlapping stacks share frames"
        );
    }

    #[test]
    fn graphs_round_trip_and_mismatches_are_named() {
        let mut env = orla_envs::make_str("column-balls:balls=3").unwrap();
        let mut src = GoldGraphSource::new(2, env.frame_size(), 10.0, None);
        env.reset(0).unwrap();
        let o = src.reset(env.as_ref());
        let spec = NetSpec {
            input: NetInput::Graph {
                feature_dim: 7,
                num_types: 2,
                hidden: 8,
                heads: 1,
                layers: 1,
                velocity_scale: 10.0,
                relative_to: None,
            },
            num_actions: 3,
        };
        let mut dec = ObsDecoder::new();
        assert_eq!(dec.decode(&to_proto(&o), &spec).unwrap(), o);
        let e = dec.decode(&to_proto(&o), &pixel_spec(12)).unwrap_err();
        assert!(e.contains("graph"), "{e}");
        let mut other = spec;
        if let NetInput::Graph { feature_dim, .. } = &mut other.input {
            *feature_dim = 9;
        }
        let e = dec.decode(&to_proto(&o), &other).unwrap_err();
        assert!(e.contains("7 features") && e.contains("reads 9"), "{e}");
    }
}
