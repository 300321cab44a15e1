//! The actor's copy of the learner's network, and which weights it has applied.

use orla_learner::net::{NetSpec, QNetwork};
use orla_proto::Weights;
use orla_transport::wire::Latest;

use crate::ActorError;

/// The network and the newest weights it has applied.
pub struct LocalPolicy {
    pub net: QNetwork,
    pub spec: NetSpec,
    /// `(incarnation, version)` of the weights applied (or refused as unloadable) last.
    pub applied_id: (u64, u64),
    pub epsilon: f64,
    /// Training frames the learner had when it published them.
    pub frames: u64,
    pub last: bool,
    /// Weights applied so far.
    pub applied: u64,
    pub first_version: u64,
}

impl LocalPolicy {
    pub fn new(spec: NetSpec) -> Result<Self, ActorError> {
        Ok(Self {
            net: QNetwork::new(spec, 0, &candle_core::Device::Cpu)?,
            spec,
            applied_id: (0, 0),
            epsilon: 1.0,
            frames: 0,
            last: false,
            applied: 0,
            first_version: 0,
        })
    }

    /// The version of the weights applied last.
    pub fn version(&self) -> u64 {
        self.applied_id.1
    }

    /// Load the newest weights in `latest` if they are other than the applied ones (a new
    /// learner incarnation's, or a later version). Weights for another model, or that do not
    /// load, are logged and skipped (the network is unchanged).
    pub fn refresh(&mut self, latest: &Latest<Weights>) -> bool {
        let spec = self.spec;
        let mut changed = false;
        latest.with(|w| {
            let Some(w) = w.filter(|w| w.incarnation != self.applied_id.0 || w.version > self.applied_id.1) else {
                return;
            };
            self.applied_id = (w.incarnation, w.version);
            if w.model != spec.model_name() {
                tracing::error!(model = %w.model, expected = spec.model_name(), "weights for another model: ignored");
                return;
            }
            match self.net.load_bytes(&w.safetensors) {
                Ok(()) => {
                    if self.applied == 0 {
                        self.first_version = w.version;
                    }
                    self.epsilon = f64::from(w.epsilon);
                    self.frames = w.frames;
                    self.last = w.last;
                    self.applied += 1;
                    changed = true;
                }
                Err(e) => {
                    tracing::error!(version = w.version, error = %e, "weights do not load: ignored");
                }
            }
        });
        changed
    }
}
