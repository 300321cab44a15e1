//! N instances stepped in one call (`orla.OrlaVectorEnv` wraps it in `gymnasium.vector.VectorEnv`).
//!
//! Episodes restart the way Gymnasium's default (`AutoresetMode.NEXT_STEP`) says: the step after
//! an episode ended resets that instance, ignores its action and returns reward 0 with neither flag
//! set. The seed of each restarted episode is the SplitMix64 successor of the instance's last one,
//! so a vector run is a pure function of the seeds given to `reset` and the actions.

use std::sync::Mutex;

use orla_envs::{Frame, GoldObject};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes};

use crate::single::{objects_bytes, ObjectBytes};
use crate::{action_index, env_error};

/// The seed of an instance's next episode after one seeded `seed` (SplitMix64's output function).
fn next_episode_seed(seed: u64) -> u64 {
    let mut z = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// N environments with one frame size and one action set.
#[pyclass(module = "orla._orla")]
pub struct VecEnv {
    /// Behind a mutex only so that the class is `Sync`; methods reach it with `get_mut`.
    inner: Mutex<Inner>,
}

struct Slot {
    env: Box<dyn orla_envs::Env>,
    frame: Frame,
    episode_seed: u64,
    /// The episode ended at the last step: the next step resets instead.
    ended: bool,
}

struct Inner {
    slots: Vec<Slot>,
    started: bool,
    objects: Vec<GoldObject>,
}

impl VecEnv {
    fn inner(&mut self) -> &mut Inner {
        self.inner.get_mut().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

impl Inner {
    /// Every instance's current frame, back to back, as one bytearray.
    fn observations<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyByteArray>> {
        let frame_len = self.slots[0].frame.data().len();
        for slot in &mut self.slots {
            slot.env.render(&mut slot.frame);
        }
        PyByteArray::new_with(py, frame_len * self.slots.len(), |out| {
            for (chunk, slot) in out.chunks_exact_mut(frame_len).zip(&self.slots) {
                chunk.copy_from_slice(slot.frame.data());
            }
            Ok(())
        })
    }
}

/// What one vector step returns: observations, then `f32` rewards and `u8` terminated and
/// truncated flags as little-endian bytes.
type StepBytes<'py> = (
    Bound<'py, PyByteArray>,
    Bound<'py, PyBytes>,
    Bound<'py, PyBytes>,
    Bound<'py, PyBytes>,
);

#[pymethods]
impl VecEnv {
    /// One instance per spec; every spec must give the same frame size and action count.
    #[new]
    fn new(specs: Vec<String>) -> PyResult<Self> {
        if specs.is_empty() {
            return Err(PyValueError::new_err("a vector environment needs at least one spec"));
        }
        let mut slots: Vec<Slot> = Vec::with_capacity(specs.len());
        for spec in &specs {
            let env = crate::make_builtin(spec)?;
            if let Some(first) = slots.first() {
                let (a, b) = (first.env.as_ref(), env.as_ref());
                if a.frame_size() != b.frame_size() || a.num_actions() != b.num_actions() {
                    return Err(PyValueError::new_err(format!(
                        "`{}` ({}×{}, {} actions) cannot share a vector with `{}` ({}×{}, {} actions)",
                        b.spec(),
                        b.frame_size().width,
                        b.frame_size().height,
                        b.num_actions(),
                        a.spec(),
                        a.frame_size().width,
                        a.frame_size().height,
                        a.num_actions()
                    )));
                }
            }
            let frame = Frame::new(env.frame_size());
            slots.push(Slot {
                env,
                frame,
                episode_seed: 0,
                ended: false,
            });
        }
        Ok(Self {
            inner: Mutex::new(Inner {
                slots,
                started: false,
                objects: Vec::new(),
            }),
        })
    }

    /// Number of instances.
    #[getter]
    fn num_envs(&mut self) -> usize {
        self.inner().slots.len()
    }

    /// The canonical spec of each instance.
    #[getter]
    fn specs(&mut self) -> Vec<String> {
        self.inner().slots.iter().map(|s| s.env.spec().to_string()).collect()
    }

    /// `(height, width)` of a frame in pixels.
    #[getter]
    fn frame_shape(&mut self) -> (u32, u32) {
        let size = self.inner().slots[0].env.frame_size();
        (size.height, size.width)
    }

    /// Number of actions.
    #[getter]
    fn num_actions(&mut self) -> usize {
        self.inner().slots[0].env.num_actions()
    }

    /// The seed of each instance's current episode.
    #[getter]
    fn episode_seeds(&mut self) -> Vec<u64> {
        self.inner().slots.iter().map(|s| s.episode_seed).collect()
    }

    /// Start an episode in every instance, instance `i` seeded `seeds[i]`: the observations.
    fn reset<'py>(&mut self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Bound<'py, PyByteArray>> {
        let inner = self.inner();
        if seeds.len() != inner.slots.len() {
            return Err(PyValueError::new_err(format!(
                "{} seeds for {} instances",
                seeds.len(),
                inner.slots.len()
            )));
        }
        for (slot, seed) in inner.slots.iter_mut().zip(seeds) {
            slot.env.reset(seed).map_err(env_error)?;
            slot.episode_seed = seed;
            slot.ended = false;
        }
        inner.started = true;
        inner.observations(py)
    }

    /// Apply `actions[i]` to instance `i` (or restart it, if its episode ended at the last step).
    fn step<'py>(&mut self, py: Python<'py>, actions: Vec<i64>) -> PyResult<StepBytes<'py>> {
        let inner = self.inner();
        if !inner.started {
            return Err(pyo3::exceptions::PyRuntimeError::new_err(
                "the vector environment stepped before reset: call reset first",
            ));
        }
        if actions.len() != inner.slots.len() {
            return Err(PyValueError::new_err(format!(
                "{} actions for {} instances",
                actions.len(),
                inner.slots.len()
            )));
        }
        // Check every action before any instance moves, so a refused call changes nothing.
        let num_actions = inner.slots[0].env.num_actions();
        let mut indices = Vec::with_capacity(actions.len());
        for &action in &actions {
            let index = action_index(action)?;
            if index >= num_actions {
                return Err(env_error(orla_envs::EnvError::InvalidAction {
                    domain: inner.slots[0].env.info().name,
                    action: index,
                    num_actions,
                }));
            }
            indices.push(index);
        }
        let n = inner.slots.len();
        let (mut rewards, mut terminated, mut truncated) = (Vec::with_capacity(4 * n), vec![0u8; n], vec![0u8; n]);
        for (i, (slot, action)) in inner.slots.iter_mut().zip(indices).enumerate() {
            if slot.ended {
                slot.episode_seed = next_episode_seed(slot.episode_seed);
                slot.env.reset(slot.episode_seed).map_err(env_error)?;
                slot.ended = false;
                rewards.extend_from_slice(&0f32.to_le_bytes());
                continue;
            }
            let step = slot.env.step(action).map_err(env_error)?;
            rewards.extend_from_slice(&step.reward.to_le_bytes());
            terminated[i] = u8::from(step.terminated);
            truncated[i] = u8::from(step.truncated);
            slot.ended = step.done();
        }
        Ok((
            inner.observations(py)?,
            PyBytes::new(py, &rewards),
            PyBytes::new(py, &terminated),
            PyBytes::new(py, &truncated),
        ))
    }

    /// The gold objects of instance `index`'s current state.
    fn objects<'py>(&mut self, py: Python<'py>, index: usize) -> PyResult<ObjectBytes<'py>> {
        let inner = self.inner();
        let Some(slot) = inner.slots.get(index) else {
            return Err(PyValueError::new_err(format!(
                "instance {index} does not exist ({} instances)",
                inner.slots.len()
            )));
        };
        inner.objects.clear();
        slot.env.objects(&mut inner.objects);
        Ok(objects_bytes(py, &inner.objects))
    }

    /// The oracle's action in every instance.
    fn oracle_actions(&mut self) -> PyResult<Vec<usize>> {
        self.inner()
            .slots
            .iter_mut()
            .map(|s| {
                s.env.oracle_action().ok_or_else(|| {
                    env_error(orla_envs::EnvError::NoOracle {
                        spec: s.env.spec().to_string(),
                    })
                })
            })
            .collect()
    }
}
