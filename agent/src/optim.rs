//! The learner's optimiser: Adam over candle [`Var`]s with state that can be read and
//! restored exactly ([`AdamState`]), fused with global-norm gradient clipping, updating each
//! parameter in place.
//!
//! candle's own `AdamW` keeps its moments private, so undo and resume could not restore it;
//! this Adam keeps the first and second moments and the step count as plain `f32`/`u64`
//! values. One [`Adam::step`] reads every gradient's storage once for the global norm, then
//! once more for the update, written straight into the parameter's storage: no temporary
//! tensors, and the same arithmetic in the same order on every run (bit-deterministic).

use anyhow::{Result, ensure};
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp1, InplaceOp2, Layout, Storage, Tensor, Var, bail};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;

/// Adam's hyperparameters (Kingma & Ba), without weight decay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to the square root of the second moment.
    pub eps: f64,
}

/// Everything Adam remembers between steps: restoring it continues bit-identically.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    /// Steps taken.
    pub t: u64,
    /// First moment per parameter tensor (flattened, in the optimiser's parameter order).
    pub m: Vec<Vec<f32>>,
    /// Second moment per parameter tensor.
    pub v: Vec<Vec<f32>>,
}

/// Adam over a fixed list of variables.
pub struct Adam {
    vars: Vec<Var>,
    params: AdamParams,
    state: AdamState,
}

/// The f32 values of a contiguous CPU storage under `l`.
fn f32s<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => bail!("adam: tensor is not contiguous"),
        _ => bail!("adam: only f32 is supported"),
    }
}

fn f32s_mut<'a>(s: &'a mut CpuStorage, l: &Layout) -> candle_core::Result<&'a mut [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&mut v[a..b]),
        (CpuStorage::F32(_), None) => bail!("adam: parameter is not contiguous"),
        _ => bail!("adam: only f32 is supported"),
    }
}

/// Runs `f` on a CPU f32 tensor's values (copied first only if it is not contiguous).
fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (s, l) = t.storage_and_layout();
    match &*s {
        Storage::Cpu(c) => Ok(f(f32s(c, l)?)),
        _ => anyhow::bail!("adam: only CPU tensors are supported"),
    }
}

/// The constants of one Adam step.
#[derive(Clone, Copy)]
struct Consts {
    /// Gradient scale (clipping), applied only when below 1.
    scale: Option<f32>,
    b1: f32,
    b2: f32,
    /// lr / (1 − β1^t)
    step_size: f32,
    /// √(1 − β2^t)
    bc2_sqrt: f32,
    eps: f32,
}

/// The update of one parameter tensor, PyTorch's `Adam` arithmetic:
/// `m ← β1·m + (1−β1)·g`, `v ← β2·v + (1−β2)·g²`, `p ← p − step·m / (√v / √(1−β2^t) + ε)`.
fn update(p: &mut [f32], g: Option<&[f32]>, m: &mut [f32], v: &mut [f32], k: Consts) {
    let (c1, c2) = (1.0 - k.b1, 1.0 - k.b2);
    let one = |p: &mut f32, m: &mut f32, v: &mut f32, g: f32| {
        *m = k.b1 * *m + c1 * g;
        *v = k.b2 * *v + c2 * g * g;
        *p -= k.step_size * *m / (v.sqrt() / k.bc2_sqrt + k.eps);
    };
    let pmv = p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut());
    match (g, k.scale) {
        (Some(g), Some(s)) => pmv.zip(g).for_each(|(((p, m), v), &g)| one(p, m, v, g * s)),
        (Some(g), None) => pmv.zip(g).for_each(|(((p, m), v), &g)| one(p, m, v, g)),
        (None, _) => pmv.for_each(|((p, m), v)| one(p, m, v, 0.0)),
    }
}

/// The in-place update as a candle op on the parameter's storage (with or without a
/// gradient tensor).
struct AdamOp<'a> {
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
    k: Consts,
}

impl AdamOp<'_> {
    fn run(&self, p: &mut [f32], g: Option<&[f32]>) -> candle_core::Result<()> {
        let mut m = self.m.borrow_mut();
        let mut v = self.v.borrow_mut();
        if g.is_some_and(|g| g.len() != p.len()) || m.len() != p.len() {
            bail!(
                "adam: a gradient of {:?} values or moments of {} for a parameter of {}",
                g.map(<[f32]>::len),
                m.len(),
                p.len()
            );
        }
        update(p, g, &mut m, &mut v, self.k);
        Ok(())
    }
}

impl InplaceOp2 for AdamOp<'_> {
    fn name(&self) -> &'static str {
        "adam"
    }
    fn cpu_fwd(
        &self,
        ps: &mut CpuStorage,
        pl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<()> {
        self.run(f32s_mut(ps, pl)?, Some(f32s(gs, gl)?))
    }
}

impl InplaceOp1 for AdamOp<'_> {
    fn name(&self) -> &'static str {
        "adam"
    }
    fn cpu_fwd(&self, ps: &mut CpuStorage, pl: &Layout) -> candle_core::Result<()> {
        self.run(f32s_mut(ps, pl)?, None)
    }
}

impl Adam {
    /// An optimiser for `vars` (contiguous f32 CPU variables) with zeroed moments.
    pub fn new(vars: Vec<Var>, params: AdamParams) -> Self {
        let m: Vec<Vec<f32>> = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        let state = AdamState {
            t: 0,
            v: m.clone(),
            m,
        };
        Self {
            vars,
            params,
            state,
        }
    }

    /// The variables this optimiser updates, in order.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// The moments and the step count.
    pub fn state(&self) -> &AdamState {
        &self.state
    }

    /// Replace the moments and step count (from [`Adam::state`] of an optimiser of the same
    /// shape).
    pub fn set_state(&mut self, state: &AdamState) -> Result<()> {
        ensure!(
            state.m.len() == self.vars.len()
                && state.v.len() == self.vars.len()
                && self
                    .vars
                    .iter()
                    .zip(state.m.iter().zip(&state.v))
                    .all(|(var, (m, v))| m.len() == var.elem_count() && v.len() == m.len()),
            "Adam state does not fit this optimiser's parameters"
        );
        self.state.t = state.t;
        for (dst, src) in self.state.m.iter_mut().zip(&state.m) {
            dst.copy_from_slice(src);
        }
        for (dst, src) in self.state.v.iter_mut().zip(&state.v) {
            dst.copy_from_slice(src);
        }
        Ok(())
    }

    /// One Adam step with the gradients in `grads`, first clipped to a global L2 norm of
    /// `max_norm` if given (as [`clip_grad_norm`] does, without changing `grads`). A variable
    /// without a gradient counts as a zero gradient, which still decays its moments. Returns
    /// the global gradient norm before clipping.
    pub fn step(&mut self, grads: &GradStore, max_norm: Option<f64>) -> Result<f64> {
        let norm = grad_norm(grads, &self.vars)?;
        let scale = max_norm.and_then(|max| {
            let coef = max / (norm + 1e-6);
            (coef < 1.0).then_some(coef as f32)
        });
        let AdamParams {
            lr,
            beta1,
            beta2,
            eps,
        } = self.params;
        self.state.t += 1;
        let t = self.state.t as i32;
        let k = Consts {
            scale,
            b1: beta1 as f32,
            b2: beta2 as f32,
            step_size: (lr / (1.0 - beta1.powi(t))) as f32,
            bc2_sqrt: (1.0 - beta2.powi(t)).sqrt() as f32,
            eps: eps as f32,
        };
        for (i, var) in self.vars.iter().enumerate() {
            let op = AdamOp {
                m: RefCell::new(&mut self.state.m[i]),
                v: RefCell::new(&mut self.state.v[i]),
                k,
            };
            let p = var.as_tensor();
            match grads.get(p) {
                Some(g) if g.is_contiguous() => p.inplace_op2(g, &op)?,
                Some(g) => p.inplace_op2(&g.contiguous()?, &op)?,
                None => p.inplace_op1(&op)?,
            }
        }
        Ok(norm)
    }
}

/// The global L2 norm of the gradients of `vars` in `grads` (missing gradients count as 0),
/// summed in f64.
pub fn grad_norm(grads: &GradStore, vars: &[Var]) -> Result<f64> {
    let mut sum = 0.0f64;
    for var in vars {
        if let Some(g) = grads.get(var.as_tensor()) {
            sum += with_values(g, |g| {
                g.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>()
            })?;
        }
    }
    Ok(sum.sqrt())
}

/// Clip the gradients of `vars` in `grads` to a global L2 norm of at most `max_norm`, as
/// PyTorch's `clip_grad_norm_` does: when the norm exceeds `max_norm`, every gradient is
/// multiplied by `max_norm / (norm + 1e-6)`. Returns the norm before clipping.
/// ([`Adam::step`] clips on the fly; this is for gradients used otherwise.)
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let norm = grad_norm(grads, vars)?;
    let coef = max_norm / (norm + 1e-6);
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
    use candle_core::{DType, Device};

    fn store(vars: &[Var], grads: &[&[f32]]) -> GradStore {
        // Build a GradStore holding exactly the given gradients: backward of sum(var * g).
        let mut loss = Tensor::zeros((), DType::F32, &Device::Cpu).unwrap();
        for (v, g) in vars.iter().zip(grads) {
            let g = Tensor::from_slice(g, v.shape(), &Device::Cpu).unwrap();
            loss = (loss + (v.as_tensor() * g).unwrap().sum_all().unwrap()).unwrap();
        }
        loss.backward().unwrap()
    }

    #[test]
    fn clipping_scales_to_the_global_norm_computed_by_hand() {
        let a = Var::from_slice(&[1.0f32, 2.0], 2, &Device::Cpu).unwrap();
        let b = Var::from_slice(&[0.5f32, 0.5, 0.5], 3, &Device::Cpu).unwrap();
        let vars = [a.clone(), b.clone()];
        // Gradients (3, 4) and (0, 0, 12): global norm sqrt(9 + 16 + 144) = 13.
        let mut g = store(&vars, &[&[3.0, 4.0], &[0.0, 0.0, 12.0]]);
        let norm = clip_grad_norm(&mut g, &vars, 0.005).unwrap();
        assert!((norm - 13.0).abs() < 1e-9, "norm {norm}");
        let coef = 0.005 / (13.0 + 1e-6);
        let ga = g.get(a.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        let gb = g.get(b.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        let want_a = [3.0 * coef, 4.0 * coef];
        let want_b = [0.0, 0.0, 12.0 * coef];
        for (x, w) in ga.iter().zip(want_a).chain(gb.iter().zip(want_b)) {
            assert!((f64::from(*x) - w).abs() < 1e-9, "{x} vs {w}");
        }
        assert!((grad_norm(&g, &vars).unwrap() - 0.005).abs() < 1e-8);
    }

    #[test]
    fn clipping_leaves_small_gradients_alone() {
        let a = Var::from_slice(&[1.0f32, 2.0], 2, &Device::Cpu).unwrap();
        let vars = [a.clone()];
        let mut g = store(&vars, &[&[0.0003, 0.0004]]);
        let norm = clip_grad_norm(&mut g, &vars, 0.005).unwrap();
        assert!((norm - 0.0005).abs() < 1e-9);
        assert_eq!(
            g.get(a.as_tensor()).unwrap().to_vec1::<f32>().unwrap(),
            vec![0.0003, 0.0004]
        );
    }

    #[test]
    fn adam_first_step_moves_each_parameter_by_lr_against_its_gradient_sign() {
        let a = Var::from_slice(&[1.0f32, -1.0, 0.0], 3, &Device::Cpu).unwrap();
        let params = AdamParams {
            lr: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let mut opt = Adam::new(vec![a.clone()], params);
        let g = store(std::slice::from_ref(&a), &[&[2.0, -0.5, 0.0]]);
        opt.step(&g, None).unwrap();
        let p = a.as_tensor().to_vec1::<f32>().unwrap();
        // Bias-corrected first step: update = lr * g / (|g| + eps) = ±lr.
        assert!(
            (p[0] - 0.9).abs() < 1e-6 && (p[1] + 0.9).abs() < 1e-6 && p[2] == 0.0,
            "{p:?}"
        );
        assert_eq!(opt.state().t, 1);
    }

    #[test]
    fn restored_adam_state_continues_bit_identically() {
        let params = AdamParams {
            lr: 0.01,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let a = Var::from_slice(&[0.3f32, -0.7], 2, &Device::Cpu).unwrap();
        let mut opt = Adam::new(vec![a.clone()], params);
        for k in 0..3 {
            opt.step(&store(std::slice::from_ref(&a), &[&[k as f32, 1.0]]), None)
                .unwrap();
        }
        let (saved_p, saved_s) = (a.as_tensor().to_vec1::<f32>().unwrap(), opt.state().clone());
        opt.step(&store(std::slice::from_ref(&a), &[&[0.25, -2.0]]), None)
            .unwrap();
        let once = a.as_tensor().to_vec1::<f32>().unwrap();
        a.set(&Tensor::from_slice(&saved_p, 2, &Device::Cpu).unwrap())
            .unwrap();
        opt.set_state(&saved_s).unwrap();
        opt.step(&store(std::slice::from_ref(&a), &[&[0.25, -2.0]]), None)
            .unwrap();
        assert_eq!(a.as_tensor().to_vec1::<f32>().unwrap(), once);
    }

    #[test]
    fn adam_matches_candle_adamw_without_decay() {
        let dev = Device::Cpu;
        let init: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin()).collect();
        let a = Var::from_vec(init.clone(), 37, &dev).unwrap();
        let b = Var::from_vec(init, 37, &dev).unwrap();
        let params = AdamParams {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let mut ours = Adam::new(vec![a.clone()], params);
        let theirs_params = candle_nn::ParamsAdamW {
            lr: 1e-3,
            weight_decay: 0.0,
            ..Default::default()
        };
        let mut theirs =
            <candle_nn::AdamW as candle_nn::Optimizer>::new(vec![b.clone()], theirs_params)
                .unwrap();
        for k in 0..20 {
            let loss = |v: &Var| {
                (v.as_tensor().sqr().unwrap() * (k as f64 + 1.0))
                    .unwrap()
                    .sum_all()
                    .unwrap()
            };
            ours.step(&loss(&a).backward().unwrap(), None).unwrap();
            candle_nn::Optimizer::step(&mut theirs, &loss(&b).backward().unwrap()).unwrap();
        }
        let (pa, pb) = (
            a.as_tensor().to_vec1::<f32>().unwrap(),
            b.as_tensor().to_vec1::<f32>().unwrap(),
        );
        for (x, y) in pa.iter().zip(&pb) {
            assert!((x - y).abs() < 1e-6, "{x} vs {y}");
        }
    }

    /// The fused clipping gives the same bits as clipping the gradient store first (the
    /// reference, PyTorch's `clip_grad_norm_` order) and then stepping.
    #[test]
    fn fused_clipping_equals_clip_then_step() {
        let params = AdamParams {
            lr: 0.01,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let init = [0.3f32, -0.7, 0.1];
        let (a, b) = (
            Var::from_slice(&init, 3, &Device::Cpu).unwrap(),
            Var::from_slice(&init, 3, &Device::Cpu).unwrap(),
        );
        let (mut fused, mut reference) = (
            Adam::new(vec![a.clone()], params),
            Adam::new(vec![b.clone()], params),
        );
        for (k, g) in [
            [3.0f32, -4.0, 12.0],
            [0.001, 0.002, -0.001],
            [-7.0, 0.5, 0.25],
        ]
        .iter()
        .enumerate()
        {
            let n1 = fused
                .step(&store(std::slice::from_ref(&a), &[g]), Some(0.5))
                .unwrap();
            let mut gs = store(std::slice::from_ref(&b), &[g]);
            let n2 = clip_grad_norm(&mut gs, std::slice::from_ref(&b), 0.5).unwrap();
            reference.step(&gs, None).unwrap();
            assert_eq!(n1, n2, "step {k}");
            assert_eq!(
                a.as_tensor().to_vec1::<f32>().unwrap(),
                b.as_tensor().to_vec1::<f32>().unwrap(),
                "step {k}"
            );
            assert_eq!(fused.state(), reference.state(), "step {k}");
        }
    }

    #[test]
    fn a_missing_gradient_decays_the_moments_without_moving_far() {
        let a = Var::from_slice(&[1.0f32], 1, &Device::Cpu).unwrap();
        let b = Var::from_slice(&[2.0f32], 1, &Device::Cpu).unwrap();
        let params = AdamParams {
            lr: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let mut opt = Adam::new(vec![a.clone(), b.clone()], params);
        opt.step(&store(std::slice::from_ref(&a), &[&[1.0]]), None)
            .unwrap();
        // Only a has a gradient: b's moments stay zero and b does not move.
        assert_eq!(b.as_tensor().to_vec1::<f32>().unwrap(), vec![2.0]);
        assert_eq!((opt.state().m[1][0], opt.state().v[1][0]), (0.0, 0.0));
        let m = opt.state().m[0][0];
        opt.step(&store(std::slice::from_ref(&b), &[&[1.0]]), None)
            .unwrap();
        assert!((opt.state().m[0][0] - 0.9 * m).abs() < 1e-9);
    }
}
