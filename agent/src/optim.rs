//! The learner's optimiser: Adam over candle [`Var`]s with state that can be read and
//! restored exactly ([`AdamState`]), and global-norm gradient clipping over a [`GradStore`].
//!
//! candle's own `AdamW` keeps its moments private, so undo and resume could not restore it;
//! this Adam keeps the first and second moments and the step count as plain `f32`/`u64`
//! values and does its arithmetic on the host, which is also bit-deterministic.

use anyhow::{Context, Result, ensure};
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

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

impl Adam {
    /// An optimiser for `vars` with zeroed moments.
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
        self.state = state.clone();
        Ok(())
    }

    /// One Adam step with the gradients in `grads` (a variable without a gradient counts as
    /// a zero gradient, which still decays its moments).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        let AdamParams {
            lr,
            beta1,
            beta2,
            eps,
        } = self.params;
        self.state.t += 1;
        let t = self.state.t as i32;
        let bc1 = 1.0 - beta1.powi(t);
        let bc2 = 1.0 - beta2.powi(t);
        let (b1, b2) = (beta1 as f32, beta2 as f32);
        let step_size = (lr / bc1) as f32;
        let bc2_sqrt = bc2.sqrt() as f32;
        let eps = eps as f32;
        for (i, var) in self.vars.iter().enumerate() {
            let g = match grads.get(var.as_tensor()) {
                Some(g) => g.flatten_all()?.to_vec1::<f32>()?,
                None => vec![0.0; var.elem_count()],
            };
            let mut p = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            let m = &mut self.state.m[i];
            let v = &mut self.state.v[i];
            for j in 0..p.len() {
                m[j] = b1 * m[j] + (1.0 - b1) * g[j];
                v[j] = b2 * v[j] + (1.0 - b2) * g[j] * g[j];
                p[j] -= step_size * m[j] / (v[j].sqrt() / bc2_sqrt + eps);
            }
            let new = Tensor::from_vec(p, var.shape(), var.device())?;
            var.set(&new)
                .context("writing an Adam update into its variable")?;
        }
        Ok(())
    }
}

/// The global L2 norm of the gradients of `vars` in `grads` (missing gradients count as 0).
pub fn grad_norm(grads: &GradStore, vars: &[Var]) -> Result<f64> {
    let mut sum = 0.0f64;
    for var in vars {
        if let Some(g) = grads.get(var.as_tensor()) {
            for x in g.flatten_all()?.to_vec1::<f32>()? {
                sum += f64::from(x) * f64::from(x);
            }
        }
    }
    Ok(sum.sqrt())
}

/// Clip the gradients of `vars` in `grads` to a global L2 norm of at most `max_norm`, as
/// PyTorch's `clip_grad_norm_` does: when the norm exceeds `max_norm`, every gradient is
/// multiplied by `max_norm / (norm + 1e-6)`. Returns the norm before clipping.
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
        opt.step(&g).unwrap();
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
            opt.step(&store(std::slice::from_ref(&a), &[&[k as f32, 1.0]]))
                .unwrap();
        }
        let (saved_p, saved_s) = (a.as_tensor().to_vec1::<f32>().unwrap(), opt.state().clone());
        opt.step(&store(std::slice::from_ref(&a), &[&[0.25, -2.0]]))
            .unwrap();
        let once = a.as_tensor().to_vec1::<f32>().unwrap();
        a.set(&Tensor::from_slice(&saved_p, 2, &Device::Cpu).unwrap())
            .unwrap();
        opt.set_state(&saved_s).unwrap();
        opt.step(&store(std::slice::from_ref(&a), &[&[0.25, -2.0]]))
            .unwrap();
        assert_eq!(a.as_tensor().to_vec1::<f32>().unwrap(), once);
    }
}
