//! One environment instance, stepped from Python (`orla.OrlaEnv` wraps it in `gymnasium.Env`).

use std::sync::Mutex;

use orla_envs::{Frame, GoldObject};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes};

use crate::{action_index, env_error};

/// One instance of a domain, named by its spec string.
#[pyclass(module = "orla._orla")]
pub struct Env {
    /// Behind a mutex only so that the class is `Sync` as pyo3 requires; every method has
    /// `&mut self` and reaches it with `get_mut`, which never locks.
    inner: Mutex<Inner>,
}

struct Inner {
    env: Box<dyn orla_envs::Env>,
    frame: Frame,
    objects: Vec<GoldObject>,
}

impl Env {
    fn inner(&mut self) -> &mut Inner {
        self.inner.get_mut().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// Gold objects as Python sees them: `u8` type ids, `[x, y]` centres and `[x0, y0, x1, y1]` boxes
/// in pixels, each as little-endian bytes that numpy reads with `frombuffer`.
pub(crate) type ObjectBytes<'py> = (Bound<'py, PyBytes>, Bound<'py, PyBytes>, Bound<'py, PyBytes>);

/// The gold objects as [`ObjectBytes`].
pub(crate) fn objects_bytes<'py>(py: Python<'py>, objects: &[GoldObject]) -> ObjectBytes<'py> {
    let types: Vec<u8> = objects.iter().map(|o| o.type_id).collect();
    let centres: Vec<u8> = objects
        .iter()
        .flat_map(|o| o.center)
        .flat_map(f32::to_le_bytes)
        .collect();
    let boxes: Vec<u8> = objects
        .iter()
        .flat_map(|o| [o.bbox.x0, o.bbox.y0, o.bbox.x1, o.bbox.y1])
        .flat_map(f32::to_le_bytes)
        .collect();
    (
        PyBytes::new(py, &types),
        PyBytes::new(py, &centres),
        PyBytes::new(py, &boxes),
    )
}

#[pymethods]
impl Env {
    /// Build the instance `spec` names (`ValueError` with the domain's message if it is refused).
    #[new]
    fn new(spec: &str) -> PyResult<Self> {
        let env = crate::make_builtin(spec)?;
        let frame = Frame::new(env.frame_size());
        Ok(Self {
            inner: Mutex::new(Inner {
                env,
                frame,
                objects: Vec::new(),
            }),
        })
    }

    /// The canonical spec string.
    #[getter]
    fn spec(&mut self) -> String {
        self.inner().env.spec().to_string()
    }

    /// The domain's name.
    #[getter]
    fn domain(&mut self) -> &'static str {
        self.inner().env.info().name
    }

    /// `(height, width)` of a frame in pixels.
    #[getter]
    fn frame_shape(&mut self) -> (u32, u32) {
        let size = self.inner().env.frame_size();
        (size.height, size.width)
    }

    /// Number of actions.
    #[getter]
    fn num_actions(&mut self) -> usize {
        self.inner().env.num_actions()
    }

    /// Steps taken in the current episode.
    #[getter]
    fn steps(&mut self) -> u32 {
        self.inner().env.steps()
    }

    /// Start an episode whose random draws all come from `seed`.
    fn reset(&mut self, seed: u64) -> PyResult<()> {
        self.inner().env.reset(seed).map_err(env_error)
    }

    /// Apply `action`: `(reward, terminated, truncated)`.
    fn step(&mut self, action: i64) -> PyResult<(f32, bool, bool)> {
        let action = action_index(action)?;
        let step = self.inner().env.step(action).map_err(env_error)?;
        Ok((step.reward, step.terminated, step.truncated))
    }

    /// The current frame, `height × width × 3` RGB bytes, row-major.
    fn render<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyByteArray> {
        let inner = self.inner();
        inner.env.render(&mut inner.frame);
        PyByteArray::new(py, inner.frame.data())
    }

    /// The gold objects of the current state, in draw order, as `(types, centres, boxes)` bytes.
    fn objects<'py>(&mut self, py: Python<'py>) -> ObjectBytes<'py> {
        let inner = self.inner();
        inner.objects.clear();
        inner.env.objects(&mut inner.objects);
        objects_bytes(py, &inner.objects)
    }

    /// The action the domain's scripted oracle takes now.
    fn oracle_action(&mut self) -> PyResult<usize> {
        let env = &mut self.inner().env;
        env.oracle_action().ok_or_else(|| {
            env_error(orla_envs::EnvError::NoOracle {
                spec: env.spec().to_string(),
            })
        })
    }
}
