//! Plain Adam fused over host buffers, and global-norm gradient clipping.
//!
//! Why not `candle_nn::AdamW`: on the CPU backend every tensor op costs an allocation and a
//! dispatch, and `AdamW::step` spends about ten ops per variable; a small model (the GAT Dueling
//! DQN has 16 variables) is dominated by that overhead, a large one by the extra passes over
//! memory. Here the moments `m` and `v` are plain `Vec<f32>` per variable; each step updates the
//! parameter's storage in place (a candle in-place op reading the gradient's storage), in one loop
//! over parameter, gradient and moments, parallel in chunks for large variables, with no copy into
//! host vectors and back (`to_vec1`, `Var::set`: three extra passes over memory). The update is
//! PyTorch's `torch.optim.Adam` (no weight decay, no amsgrad), including where `eps` sits:
//!
//! ```text
//! m ← β1·m + (1−β1)·g        v ← β2·v + (1−β2)·g²
//! p ← p − (lr / (1−β1ᵗ)) · m / (sqrt(v) / sqrt(1−β2ᵗ) + eps)
//! ```
//!
//! One step counter is shared by all variables; a variable without a gradient in the
//! `GradStore` is skipped (its moments are left as they are), as PyTorch does for `grad = None`.
//!
//! Optimiser state can be saved beside the weights as safetensors ([`Adam::state_to_safetensors`]):
//! tensors `m.<var name>` and `v.<var name>` in the variable's shape, and the step count in the
//! file's metadata under `step`.

use std::collections::HashMap;

use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, Layout, Storage, Tensor, Var};
use rayon::prelude::*;

use crate::error::ModelError;
use crate::simd::{vectorized, Kernel};

/// Format tag written into the metadata of saved optimiser state.
const STATE_FORMAT: &str = "orla-adam-v1";

/// Adam's hyperparameters; [`Default`] is the paper's DQN setting (lr 2.5e-4) with PyTorch's betas and eps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first-moment average (PyTorch default 0.9).
    pub beta1: f64,
    /// Decay of the second-moment average (PyTorch default 0.999).
    pub beta2: f64,
    /// Added to the bias-corrected sqrt of the second moment (PyTorch default 1e-8).
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 2.5e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam's state: the step count and the moments, named after the variables.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamState {
    /// Number of steps taken so far.
    pub step: u64,
    /// First moments, `(variable name, flattened values)`, in the optimiser's variable order.
    pub m: Vec<(String, Vec<f32>)>,
    /// Second moments, same layout as `m`.
    pub v: Vec<(String, Vec<f32>)>,
}

/// Plain Adam over a fixed list of named `f32` variables (see the module doc).
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    step: u64,
    cfg: AdamConfig,
}

impl std::fmt::Debug for Adam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Adam")
            .field("vars", &self.vars.len())
            .field("step", &self.step)
            .field("cfg", &self.cfg)
            .finish()
    }
}

/// Reads a tensor's values as a flat `Vec<f32>`, requiring dtype f32.
fn host_f32(name: &str, t: &Tensor) -> Result<Vec<f32>, ModelError> {
    check_f32(name, t)?;
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

/// Fails unless `t` is f32.
fn check_f32(name: &str, t: &Tensor) -> Result<(), ModelError> {
    if t.dtype() == DType::F32 {
        Ok(())
    } else {
        Err(ModelError::DTypeMismatch {
            name: name.to_string(),
            expected: "F32".into(),
            found: format!("{:?}", t.dtype()),
        })
    }
}

/// Runs `f` on the values of an f32 tensor: in place for a contiguous CPU tensor, on a host copy
/// otherwise.
fn with_host_f32<R>(name: &str, t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R, ModelError> {
    check_f32(name, t)?;
    {
        let (storage, layout) = t.storage_and_layout();
        if let (Storage::Cpu(CpuStorage::F32(v)), Some((a, b))) = (&*storage, layout.contiguous_offsets()) {
            return Ok(f(&v[a..b]));
        }
    }
    Ok(f(&host_f32(name, t)?))
}

/// One step's constants of the update in the module doc.
#[derive(Debug, Clone, Copy)]
struct AdamUpdate {
    /// Factor on the gradient (clipping), 1 otherwise.
    scale: f32,
    /// `lr / (1 − β1ᵗ)`.
    step_size: f32,
    /// `sqrt(1 − β2ᵗ)`.
    bc2_sqrt: f32,
    b1: f32,
    b2: f32,
    eps: f32,
}

impl AdamUpdate {
    /// Updates `p`, `m` and `v` (equal lengths) element by element with the gradient `g`.
    #[inline(always)]
    fn apply(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        let k = p.len();
        let (g, m, v) = (&g[..k], &mut m[..k], &mut v[..k]);
        let AdamUpdate {
            scale,
            step_size,
            bc2_sqrt,
            b1,
            b2,
            eps,
        } = *self;
        // Index loop over equal-length slices: no bounds checks, vectorised.
        for j in 0..k {
            let g = g[j] * scale;
            m[j] = b1 * m[j] + (1.0 - b1) * g;
            v[j] = b2 * v[j] + (1.0 - b2) * g * g;
            p[j] -= step_size * m[j] / (v[j].sqrt() / bc2_sqrt + eps);
        }
    }
}

/// [`AdamUpdate::apply`] on one run of elements, as a [`Kernel`].
struct UpdateKernel<'a> {
    u: AdamUpdate,
    p: &'a mut [f32],
    g: &'a [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
}

impl Kernel for UpdateKernel<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        self.u.apply(self.p, self.g, self.m, self.v)
    }
}

/// Elements per parallel chunk of the update: below two of them a variable updates on one thread.
const UPDATE_CHUNK: usize = 1 << 14;

/// The update of one variable, applied to its storage in place (`Tensor::inplace_op2` with the
/// gradient as the second argument): no host copy of the parameter or of the gradient, no new
/// parameter tensor. Large variables update in parallel chunks on rayon; every element's
/// arithmetic is the same either way, so the result does not depend on the thread count.
struct InPlace<'a> {
    update: AdamUpdate,
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
}

impl InPlace<'_> {
    /// The update on host values `p` with gradient `g`.
    fn apply(&self, p: &mut [f32], g: &[f32]) {
        let (mut m, mut v) = (self.m.borrow_mut(), self.v.borrow_mut());
        let u = self.update;
        if p.len() >= 2 * UPDATE_CHUNK && rayon::current_num_threads() > 1 {
            p.par_chunks_mut(UPDATE_CHUNK)
                .zip(g.par_chunks(UPDATE_CHUNK))
                .zip(m.par_chunks_mut(UPDATE_CHUNK))
                .zip(v.par_chunks_mut(UPDATE_CHUNK))
                .for_each(|(((p, g), m), v)| vectorized(UpdateKernel { u, p, g, m, v }));
        } else {
            vectorized(UpdateKernel {
                u,
                p,
                g,
                m: &mut m,
                v: &mut v,
            });
        }
    }
}

impl candle_core::InplaceOp2 for InPlace<'_> {
    fn name(&self) -> &'static str {
        "orla-adam"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> candle_core::Result<()> {
        let (CpuStorage::F32(p), CpuStorage::F32(g)) = (s1, s2) else {
            candle_core::bail!("orla-adam: parameter and gradient must be f32")
        };
        let (Some((pa, pb)), Some((ga, gb))) = (l1.contiguous_offsets(), l2.contiguous_offsets()) else {
            candle_core::bail!("orla-adam: parameter and gradient must be contiguous")
        };
        if pb - pa != gb - ga || pb - pa != self.m.borrow().len() {
            candle_core::bail!("orla-adam: parameter, gradient and moments differ in length")
        }
        self.apply(&mut p[pa..pb], &g[ga..gb]);
        Ok(())
    }
}

impl Adam {
    /// An optimiser for `vars` (e.g. [`crate::sorted_vars`] of the online network's `VarMap`),
    /// with zero moments and step 0. Every variable must be `f32` (checked at each step).
    pub fn new(vars: Vec<(String, Var)>, cfg: AdamConfig) -> Self {
        let m = vars.iter().map(|(_, v)| vec![0f32; v.elem_count()]).collect();
        let v = vars.iter().map(|(_, v)| vec![0f32; v.elem_count()]).collect();
        Self {
            vars,
            m,
            v,
            step: 0,
            cfg,
        }
    }

    /// The variables this optimiser updates, in its order.
    pub fn vars(&self) -> &[(String, Var)] {
        &self.vars
    }

    /// The hyperparameters in force.
    pub fn config(&self) -> AdamConfig {
        self.cfg
    }

    /// The current learning rate.
    pub fn lr(&self) -> f64 {
        self.cfg.lr
    }

    /// Changes the learning rate for the following steps (schedules).
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// Number of steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// One Adam step with the gradients in `grads`.
    pub fn step(&mut self, grads: &GradStore) -> Result<(), ModelError> {
        self.step_scaled(grads, |_| Ok(1.0)).map(|_| ())
    }

    /// Global-norm clipping and one Adam step, reading each gradient only once: the same result as
    /// [`clip_grad_norm`] followed by [`Adam::step`], faster. Returns the pre-clip global L2 norm.
    pub fn step_clipped(&mut self, grads: &GradStore, max_norm: f64) -> Result<f64, ModelError> {
        let mut norm = 0.0;
        self.step_scaled(grads, |gs| {
            norm = global_norm(gs)?;
            Ok(clip_coef(norm, max_norm))
        })?;
        Ok(norm)
    }

    /// Reads every gradient, asks `scale` for a factor given all of them, then updates.
    fn step_scaled(
        &mut self,
        grads: &GradStore,
        scale: impl FnOnce(&[Option<&Tensor>]) -> Result<f64, ModelError>,
    ) -> Result<(), ModelError> {
        let gs: Vec<Option<&Tensor>> = self.vars.iter().map(|(_, var)| grads.get(var.as_tensor())).collect();
        let s = scale(&gs)? as f32;
        self.step += 1;
        let AdamConfig { lr, beta1, beta2, eps } = self.cfg;
        let t = self.step as i32;
        let update = AdamUpdate {
            scale: s,
            step_size: (lr / (1.0 - beta1.powi(t))) as f32,
            bc2_sqrt: (1.0 - beta2.powi(t)).sqrt() as f32,
            b1: beta1 as f32,
            b2: beta2 as f32,
            eps: eps as f32,
        };
        for (i, g) in gs.into_iter().enumerate() {
            let Some(g) = g else { continue };
            let (name, var) = &self.vars[i];
            check_f32(name, g)?;
            check_f32(name, var.as_tensor())?;
            if g.elem_count() != var.elem_count() {
                return Err(ModelError::ShapeMismatch {
                    name: name.clone(),
                    expected: var.dims().to_vec(),
                    found: g.dims().to_vec(),
                });
            }
            let moments = InPlace {
                update,
                m: RefCell::new(&mut self.m[i]),
                v: RefCell::new(&mut self.v[i]),
            };
            if var.device().is_cpu() {
                var.as_tensor().inplace_op2(g, &moments)?;
            } else {
                let mut p = host_f32(name, var.as_tensor())?;
                moments.apply(&mut p, &host_f32(name, g)?);
                var.set(&Tensor::from_vec(p, var.shape(), var.device())?)?;
            }
        }
        Ok(())
    }

    /// A copy of the step count and the moments.
    pub fn state(&self) -> AdamState {
        let named = |xs: &[Vec<f32>]| {
            self.vars
                .iter()
                .zip(xs)
                .map(|((n, _), x)| (n.clone(), x.clone()))
                .collect()
        };
        AdamState {
            step: self.step,
            m: named(&self.m),
            v: named(&self.v),
        }
    }

    /// Replaces the step count and the moments. `state` must name exactly this optimiser's
    /// variables (in any order), each with its element count; checked before anything changes.
    pub fn load_state(&mut self, state: AdamState) -> Result<(), ModelError> {
        let m = self.match_moments(state.m)?;
        let v = self.match_moments(state.v)?;
        self.m = m;
        self.v = v;
        self.step = state.step;
        Ok(())
    }

    /// Orders `named` like `self.vars`, checking names and lengths.
    fn match_moments(&self, named: Vec<(String, Vec<f32>)>) -> Result<Vec<Vec<f32>>, ModelError> {
        let mut by_name: HashMap<String, Vec<f32>> = named.into_iter().collect();
        let mut out = Vec::with_capacity(self.vars.len());
        for (name, var) in &self.vars {
            let x = by_name
                .remove(name)
                .ok_or_else(|| ModelError::MissingTensor { name: name.clone() })?;
            if x.len() != var.elem_count() {
                return Err(ModelError::ShapeMismatch {
                    name: name.clone(),
                    expected: vec![var.elem_count()],
                    found: vec![x.len()],
                });
            }
            out.push(x);
        }
        let mut extra: Vec<String> = by_name.into_keys().collect();
        extra.sort();
        match extra.into_iter().next() {
            Some(name) => Err(ModelError::UnexpectedTensor { name }),
            None => Ok(out),
        }
    }

    /// The state as safetensors bytes: `m.<name>` and `v.<name>` (f32, the variable's shape),
    /// metadata `step` and `format`.
    pub fn state_to_safetensors(&self) -> Result<Vec<u8>, ModelError> {
        let bytes = |x: &[f32]| x.iter().flat_map(|f| f.to_le_bytes()).collect::<Vec<u8>>();
        let mut buffers: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(2 * self.vars.len());
        for (i, (name, var)) in self.vars.iter().enumerate() {
            buffers.push((format!("m.{name}"), var.dims().to_vec(), bytes(&self.m[i])));
            buffers.push((format!("v.{name}"), var.dims().to_vec(), bytes(&self.v[i])));
        }
        buffers.sort_by(|a, b| a.0.cmp(&b.0));
        let views = buffers
            .iter()
            .map(|(n, shape, data)| {
                Ok((
                    n.as_str(),
                    safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), data)?,
                ))
            })
            .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()?;
        let meta = HashMap::from([
            ("step".to_string(), self.step.to_string()),
            ("format".into(), STATE_FORMAT.into()),
        ]);
        Ok(safetensors::serialize(views, Some(meta))?)
    }

    /// Loads state written by [`Adam::state_to_safetensors`] (strict, like [`Adam::load_state`];
    /// shapes must match the variables exactly).
    pub fn load_state_safetensors(&mut self, bytes: &[u8]) -> Result<(), ModelError> {
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)?;
        let meta = header.metadata().clone().unwrap_or_default();
        match meta.get("format") {
            Some(f) if f == STATE_FORMAT => {}
            other => {
                return Err(ModelError::InvalidState(format!(
                    "format is {other:?}, expected {STATE_FORMAT}"
                )))
            }
        }
        let step = meta
            .get("step")
            .and_then(|s| s.parse::<u64>().ok())
            .ok_or_else(|| ModelError::InvalidState("metadata `step` missing or not an integer".into()))?;
        let st = safetensors::SafeTensors::deserialize(bytes)?;
        let shapes: HashMap<&str, &[usize]> = self.vars.iter().map(|(n, v)| (n.as_str(), v.dims())).collect();
        let (mut m, mut v) = (Vec::new(), Vec::new());
        let mut tensors = st.tensors();
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        for (key, view) in tensors {
            let (which, name) = match key.split_once('.') {
                Some(("m", name)) => (&mut m, name),
                Some(("v", name)) => (&mut v, name),
                _ => return Err(ModelError::UnexpectedTensor { name: key }),
            };
            let expected = *shapes
                .get(name)
                .ok_or_else(|| ModelError::UnexpectedTensor { name: key.clone() })?;
            if view.shape() != expected {
                return Err(ModelError::ShapeMismatch {
                    name: key,
                    expected: expected.to_vec(),
                    found: view.shape().to_vec(),
                });
            }
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(ModelError::DTypeMismatch {
                    name: key,
                    expected: "F32".into(),
                    found: format!("{:?}", view.dtype()),
                });
            }
            let x = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            which.push((name.to_string(), x));
        }
        // Missing names surface here as `MissingTensor { name: <var name> }`.
        self.load_state(AdamState { step, m, v })
    }
}

/// Global L2 norm of the gradients, accumulated in f64 (eight partial sums per tensor, in a fixed
/// order).
fn global_norm(gs: &[Option<&Tensor>]) -> Result<f64, ModelError> {
    let mut total = 0.0;
    for g in gs.iter().flatten() {
        total += with_host_f32("gradient", g, |x| vectorized(SumOfSquares(x)))?;
    }
    Ok(total.sqrt())
}

/// `Σ x²` in f64 with eight partial sums (a fixed order, so the same on every SIMD level).
struct SumOfSquares<'a>(&'a [f32]);

impl Kernel for SumOfSquares<'_> {
    type Output = f64;

    #[inline(always)]
    fn run(self) -> f64 {
        let mut acc = [0f64; 8];
        let chunks = self.0.chunks_exact(8);
        let tail: f64 = chunks.remainder().iter().map(|&v| (v as f64) * (v as f64)).sum();
        for c in chunks {
            for k in 0..8 {
                acc[k] += (c[k] as f64) * (c[k] as f64);
            }
        }
        acc.iter().sum::<f64>() + tail
    }
}

/// PyTorch's `clip_grad_norm_` factor: `max_norm / (norm + 1e-6)`, at most 1.
fn clip_coef(norm: f64, max_norm: f64) -> f64 {
    (max_norm / (norm + 1e-6)).min(1.0)
}

/// Global-norm gradient clipping, like PyTorch's `clip_grad_norm_` (L2): if the norm of all the
/// gradients of `vars` together exceeds `max_norm`, every gradient is multiplied by
/// `max_norm / (norm + 1e-6)`. Returns the norm before clipping. Variables without a gradient
/// are ignored.
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64, ModelError> {
    let gs: Vec<Option<&Tensor>> = vars.iter().map(|var| grads.get(var.as_tensor())).collect();
    let norm = global_norm(&gs)?;
    let coef = clip_coef(norm, max_norm);
    if coef < 1.0 {
        for var in vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                let scaled = g.affine(coef, 0.0)?;
                grads.insert(var.as_tensor(), scaled);
            }
        }
    }
    Ok(norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// p = [[1, -2], [0.5, 3]], loss = sum(c ⊙ p) + sum(p²)/2 ⇒ g = c + p.
    fn problem() -> (Var, Tensor) {
        let p = Var::from_slice(&[1f32, -2.0, 0.5, 3.0], (2, 2), &Device::Cpu).unwrap();
        let c = Tensor::from_slice(&[0.5f32, 0.1, -1.0, 0.0], (2, 2), &Device::Cpu).unwrap();
        (p, c)
    }

    fn loss_grads(p: &Var, c: &Tensor) -> GradStore {
        let l = ((p.as_tensor() * c).unwrap().sum_all().unwrap()
            + (p.as_tensor().sqr().unwrap().sum_all().unwrap() * 0.5).unwrap())
        .unwrap();
        l.backward().unwrap()
    }

    fn values(p: &Var) -> Vec<f32> {
        p.as_tensor().flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn matches_hand_computed_adam_steps() {
        let (p, c) = problem();
        let cfg = AdamConfig {
            lr: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let mut opt = Adam::new(vec![("p".into(), p.clone())], cfg);
        // Reference: the same recurrence in f64 by hand.
        let (mut rp, rc) = (vec![1f64, -2.0, 0.5, 3.0], [0.5f64, 0.1, -1.0, 0.0]);
        let (mut rm, mut rv) = (vec![0f64; 4], vec![0f64; 4]);
        for t in 1..=3 {
            let g = loss_grads(&p, &c);
            opt.step(&g).unwrap();
            for i in 0..4 {
                let gi = rc[i] + rp[i];
                rm[i] = 0.9 * rm[i] + 0.1 * gi;
                rv[i] = 0.999 * rv[i] + 0.001 * gi * gi;
                let denom = (rv[i].sqrt() / (1.0 - 0.999f64.powi(t)).sqrt()) + 1e-8;
                rp[i] -= 0.1 / (1.0 - 0.9f64.powi(t)) * rm[i] / denom;
            }
            for (a, b) in values(&p).iter().zip(&rp) {
                assert!((*a as f64 - b).abs() < 1e-5, "step {t}: {a} vs {b}");
            }
        }
        assert_eq!(opt.step_count(), 3);
    }

    /// A variable large enough for the parallel update: the same values on one thread and on two,
    /// and as the recurrence on the host (with clipping, so the gradient scale enters as well).
    #[test]
    fn a_large_variable_updates_alike_on_one_and_on_two_threads() {
        let n = 5 * UPDATE_CHUNK + 7;
        let init: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01).collect();
        let run = |threads: usize| -> (Vec<f32>, f64) {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let p = Var::from_vec(init.clone(), n, &Device::Cpu).unwrap();
                let mut opt = Adam::new(vec![("p".into(), p.clone())], AdamConfig::default());
                let mut norm = 0.0;
                for _ in 0..2 {
                    // loss = sum(p²)/2 ⇒ g = p.
                    let g = (p.as_tensor().sqr().unwrap().sum_all().unwrap() * 0.5)
                        .unwrap()
                        .backward()
                        .unwrap();
                    norm = opt.step_clipped(&g, 1.0).unwrap();
                }
                (values(&p), norm)
            })
        };
        let (one, norm1) = run(1);
        let (two, norm2) = run(2);
        assert_eq!(one, two, "one thread and two disagree");
        assert_eq!(norm1, norm2);
        let (mut rp, mut rm, mut rv): (Vec<f64>, _, _) =
            (init.iter().map(|&x| x as f64).collect(), vec![0f64; n], vec![0f64; n]);
        for t in 1..=2 {
            let norm = rp.iter().map(|x| x * x).sum::<f64>().sqrt();
            let coef = (1.0 / (norm + 1e-6)).min(1.0);
            if t == 2 {
                assert!((norm - norm2).abs() < 1e-6 * norm, "norm {norm2} vs {norm}");
            }
            for i in 0..n {
                let g = rp[i] * coef;
                rm[i] = 0.9 * rm[i] + 0.1 * g;
                rv[i] = 0.999 * rv[i] + 0.001 * g * g;
                let denom = rv[i].sqrt() / (1.0 - 0.999f64.powi(t)).sqrt() + 1e-8;
                rp[i] -= 2.5e-4 / (1.0 - 0.9f64.powi(t)) * rm[i] / denom;
            }
        }
        for (i, (a, b)) in one.iter().zip(&rp).enumerate() {
            assert!((*a as f64 - b).abs() < 1e-6, "element {i}: {a} vs {b}");
        }
    }

    #[test]
    fn matches_pytorch_adam() {
        // torch 2.15: p = tensor([[1,-2],[.5,3]], requires_grad); Adam([p], lr=0.1); three steps of
        // loss = (c*p).sum() + (p**2).sum()/2 with c = [[.5,.1],[-1,0]] (models/reference/gat_reference.py).
        let torch = [0.7009028, -1.700665, 0.7951287, 2.700382];
        let (p, c) = problem();
        let mut opt = Adam::new(
            vec![("p".into(), p.clone())],
            AdamConfig {
                lr: 0.1,
                ..Default::default()
            },
        );
        for _ in 0..3 {
            opt.step(&loss_grads(&p, &c)).unwrap();
        }
        for (a, b) in values(&p).iter().zip(torch) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn clipping_scales_exactly_and_returns_pre_clip_norm() {
        let (p, c) = problem();
        let mut g = loss_grads(&p, &c);
        let before: Vec<f32> = g.get(p.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let norm_ref = before.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        let norm = clip_grad_norm(&mut g, std::slice::from_ref(&p), 1.0).unwrap();
        assert!((norm - norm_ref).abs() < 1e-6);
        let after: Vec<f32> = g.get(p.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let coef = 1.0 / (norm_ref + 1e-6);
        for (a, b) in after.iter().zip(&before) {
            assert!((*a as f64 - *b as f64 * coef).abs() < 1e-6);
        }
        // Below the threshold nothing changes.
        let mut g = loss_grads(&p, &c);
        let n = clip_grad_norm(&mut g, std::slice::from_ref(&p), 1e3).unwrap();
        assert!((n - norm_ref).abs() < 1e-6);
        let same: Vec<f32> = g.get(p.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(same, before);
    }

    #[test]
    fn step_clipped_equals_clip_then_step() {
        let (p1, c) = problem();
        let (p2, _) = problem();
        let cfg = AdamConfig {
            lr: 0.01,
            ..Default::default()
        };
        let mut a = Adam::new(vec![("p".into(), p1.clone())], cfg);
        let mut b = Adam::new(vec![("p".into(), p2.clone())], cfg);
        for _ in 0..3 {
            let mut g = loss_grads(&p1, &c);
            let n1 = clip_grad_norm(&mut g, std::slice::from_ref(&p1), 0.5).unwrap();
            a.step(&g).unwrap();
            let n2 = b.step_clipped(&loss_grads(&p2, &c), 0.5).unwrap();
            assert!((n1 - n2).abs() < 1e-9);
        }
        for (x, y) in values(&p1).iter().zip(values(&p2)) {
            assert!((x - y).abs() < 1e-7);
        }
    }

    #[test]
    fn state_round_trips_through_safetensors() {
        let (p, c) = problem();
        let mut opt = Adam::new(vec![("w".into(), p.clone())], AdamConfig::default());
        opt.step(&loss_grads(&p, &c)).unwrap();
        opt.step(&loss_grads(&p, &c)).unwrap();
        let bytes = opt.state_to_safetensors().unwrap();
        let (q, _) = problem();
        let mut fresh = Adam::new(vec![("w".into(), q)], AdamConfig::default());
        fresh.load_state_safetensors(&bytes).unwrap();
        assert_eq!(fresh.state(), opt.state());
        assert_eq!(fresh.step_count(), 2);

        // A state for other variables is refused with the name.
        let r = Var::zeros((3,), DType::F32, &Device::Cpu).unwrap();
        let mut other = Adam::new(vec![("w".into(), r)], AdamConfig::default());
        assert!(
            matches!(other.load_state_safetensors(&bytes), Err(ModelError::ShapeMismatch { name, .. }) if name == "m.w")
        );
        let s = Var::zeros((2, 2), DType::F32, &Device::Cpu).unwrap();
        let mut renamed = Adam::new(vec![("x".into(), s)], AdamConfig::default());
        assert!(matches!(
            renamed.load_state_safetensors(&bytes),
            Err(ModelError::UnexpectedTensor { .. })
        ));
        assert!(matches!(renamed.load_state(opt.state()), Err(ModelError::MissingTensor { name }) if name == "x"));
    }

    #[test]
    fn variable_without_gradient_is_skipped() {
        let (p, c) = problem();
        let idle = Var::from_slice(&[5f32], (1,), &Device::Cpu).unwrap();
        let mut opt = Adam::new(
            vec![("p".into(), p.clone()), ("idle".into(), idle.clone())],
            AdamConfig::default(),
        );
        opt.step(&loss_grads(&p, &c)).unwrap();
        assert_eq!(idle.as_tensor().to_vec1::<f32>().unwrap(), vec![5.0]);
    }
}
