//! Small fused CPU kernels for the training step, applied in place on candle tensors so a
//! step creates no temporary tensors for them: Adam with global-norm gradient clipping
//! ([`Adam`]) and the Polyak soft update of target networks ([`soft_update`], [`copy_into`]).
//!
//! candle's `AdamW` and a clipping pass built from tensor ops cost a dozen small tensor
//! allocations per parameter per step; these read the gradients' storage directly.

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp2, Layout, Result, Tensor, Var, bail};
use std::cell::RefCell;

fn f32s<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => bail!("{what}: tensor is not contiguous"),
        _ => bail!("{what}: only f32 is supported"),
    }
}

fn f32s_mut<'a>(s: &'a mut CpuStorage, l: &Layout, what: &str) -> Result<&'a mut [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&mut v[a..b]),
        (CpuStorage::F32(_), None) => bail!("{what}: tensor is not contiguous"),
        _ => bail!("{what}: only f32 is supported"),
    }
}

/// Runs `f` on a contiguous f32 CPU tensor's values.
fn with_f32<R>(t: &Tensor, what: &str, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (s, l) = t.storage_and_layout();
    match &*s {
        candle_core::Storage::Cpu(c) => Ok(f(f32s(c, l, what)?)),
        _ => bail!("{what}: only CPU tensors are supported"),
    }
}

/// Adam's settings (PyTorch's defaults; no weight decay), and the gradient clipping.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to the root of the second moment.
    pub eps: f64,
    /// Scale all gradients together so that their global L2 norm is at most this
    /// (PyTorch's `clip_grad_norm_`), or no clipping.
    pub clip_norm: Option<f64>,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            clip_norm: None,
        }
    }
}

/// Adam (as PyTorch's `torch.optim.Adam`, bias-corrected, no weight decay) with optional
/// global-norm gradient clipping, updating each parameter in place in one pass.
/// Parameters without a gradient in the store are left alone, as PyTorch does.
pub struct Adam {
    vars: Vec<Var>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    t: u64,
    cfg: AdamConfig,
}

struct AdamOp<'a> {
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
    /// gradient scale (clipping)
    scale: f32,
    /// lr / (1 - β1^t)
    step: f32,
    /// 1 / sqrt(1 - β2^t)
    rc2: f32,
    b1: f32,
    b2: f32,
    eps: f32,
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
    ) -> Result<()> {
        let p = f32s_mut(ps, pl, "adam")?;
        let g = f32s(gs, gl, "adam")?;
        let mut m = self.m.borrow_mut();
        let mut v = self.v.borrow_mut();
        if g.len() != p.len() || m.len() != p.len() {
            bail!(
                "adam: gradient of {} values for a parameter of {}",
                g.len(),
                p.len()
            );
        }
        let (b1, b2, c1, c2) = (self.b1, self.b2, 1.0 - self.b1, 1.0 - self.b2);
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g = g * self.scale;
            *m = b1 * *m + c1 * g;
            *v = b2 * *v + c2 * g * g;
            *p -= self.step * *m / (v.sqrt() * self.rc2 + self.eps);
        }
        Ok(())
    }
}

impl Adam {
    /// An optimiser for `vars` (f32, contiguous, CPU).
    pub fn new(vars: Vec<Var>, cfg: AdamConfig) -> Result<Self> {
        let m = vars
            .iter()
            .map(|v| vec![0.0; v.elem_count()])
            .collect::<Vec<_>>();
        let v = m.clone();
        Ok(Adam {
            vars,
            m,
            v,
            t: 0,
            cfg,
        })
    }

    /// The global L2 norm of the gradients of this optimiser's parameters.
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut s = 0.0f64;
        for var in &self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                s += with_f32(g, "adam", |g| {
                    g.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>()
                })?;
            }
        }
        Ok(s.sqrt())
    }

    /// One update from `grads`; returns the gradient norm before clipping.
    pub fn step(&mut self, grads: &GradStore) -> Result<f64> {
        let norm = self.grad_norm(grads)?;
        let scale = match self.cfg.clip_norm {
            Some(c) => (c / (norm + 1e-6)).min(1.0),
            None => 1.0,
        };
        self.t += 1;
        let t = self.t as i32;
        let c = self.cfg;
        for ((var, m), v) in self.vars.iter().zip(&mut self.m).zip(&mut self.v) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.contiguous()?;
            let op = AdamOp {
                m: RefCell::new(m),
                v: RefCell::new(v),
                scale: scale as f32,
                step: (c.lr / (1.0 - c.beta1.powi(t))) as f32,
                rc2: (1.0 / (1.0 - c.beta2.powi(t)).sqrt()) as f32,
                b1: c.beta1 as f32,
                b2: c.beta2 as f32,
                eps: c.eps as f32,
            };
            var.as_tensor().inplace_op2(&g, &op)?;
        }
        Ok(norm)
    }

    /// The parameters.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }
}

struct Lerp(f32);

impl InplaceOp2 for Lerp {
    fn name(&self) -> &'static str {
        "lerp"
    }
    fn cpu_fwd(
        &self,
        ts: &mut CpuStorage,
        tl: &Layout,
        ss: &CpuStorage,
        sl: &Layout,
    ) -> Result<()> {
        let t = f32s_mut(ts, tl, "soft_update")?;
        let s = f32s(ss, sl, "soft_update")?;
        if t.len() != s.len() {
            bail!("soft_update: {} values into {}", s.len(), t.len());
        }
        let tau = self.0;
        if tau == 1.0 {
            t.copy_from_slice(s);
        } else {
            for (t, &s) in t.iter_mut().zip(s) {
                *t += tau * (s - *t);
            }
        }
        Ok(())
    }
}

/// Polyak averaging in place: `target ← target + τ (online − target)` for each pair
/// (PyTorch's `lerp_`). Targets must be contiguous f32 CPU tensors not sharing storage with
/// their sources.
pub fn soft_update(targets: &[Tensor], online: &[Tensor], tau: f32) -> Result<()> {
    if targets.len() != online.len() {
        bail!(
            "soft_update: {} targets for {} sources",
            targets.len(),
            online.len()
        );
    }
    for (t, s) in targets.iter().zip(online) {
        if t.dims() != s.dims() {
            bail!("soft_update: shape {:?} into {:?}", s.dims(), t.dims());
        }
        t.inplace_op2(&s.contiguous()?, &Lerp(tau))?;
    }
    Ok(())
}

/// Copies values in place (`soft_update` with τ = 1): a hard target update.
pub fn copy_into(targets: &[Tensor], online: &[Tensor]) -> Result<()> {
    soft_update(targets, online, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::Optimizer;

    #[test]
    fn adam_matches_candle_adamw_without_decay() {
        let dev = Device::Cpu;
        let init: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin()).collect();
        let a = Var::from_vec(init.clone(), 37, &dev).unwrap();
        let b = Var::from_vec(init, 37, &dev).unwrap();
        let mut ours = Adam::new(vec![a.clone()], AdamConfig::default()).unwrap();
        let params = candle_nn::ParamsAdamW {
            lr: 1e-3,
            weight_decay: 0.0,
            ..Default::default()
        };
        let mut theirs = candle_nn::AdamW::new(vec![b.clone()], params).unwrap();
        for k in 0..20 {
            let la = (a.as_tensor().sqr().unwrap() * (k as f64 + 1.0))
                .unwrap()
                .sum_all()
                .unwrap();
            let lb = (b.as_tensor().sqr().unwrap() * (k as f64 + 1.0))
                .unwrap()
                .sum_all()
                .unwrap();
            ours.step(&la.backward().unwrap()).unwrap();
            theirs.step(&lb.backward().unwrap()).unwrap();
        }
        let d = (a.as_tensor() - b.as_tensor())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert!(d.to_scalar::<f32>().unwrap() < 1e-6);
    }

    #[test]
    fn clipping_scales_the_global_norm() {
        let dev = Device::Cpu;
        let a = Var::from_vec(vec![0.0f32; 4], 4, &dev).unwrap();
        let b = Var::from_vec(vec![0.0f32; 3], 3, &dev).unwrap();
        let cfg = AdamConfig {
            clip_norm: Some(1.0),
            ..Default::default()
        };
        let mut opt = Adam::new(vec![a.clone(), b.clone()], cfg).unwrap();
        // gradients 3 and 4 per element: norm = sqrt(4·9 + 3·16) = sqrt(84)
        let t = Tensor::new(&[3.0f32, 4.0], &dev).unwrap();
        let loss = ((a.as_tensor().sum_all().unwrap() * 3.0).unwrap()
            + (b.as_tensor().sum_all().unwrap() * 4.0).unwrap())
        .unwrap();
        let _ = t;
        let n = opt.step(&loss.backward().unwrap()).unwrap();
        assert!((n - 84f64.sqrt()).abs() < 1e-5);
        // the first Adam step moves every parameter by lr against its gradient's sign,
        // whatever the scale, so clipping shows only in the moments: check m = 0.1·g·scale
        let s = 1.0 / (84f64.sqrt() + 1e-6);
        assert!((opt.m[0][0] as f64 - 0.1 * 3.0 * s).abs() < 1e-6);
        assert!((opt.m[1][0] as f64 - 0.1 * 4.0 * s).abs() < 1e-6);
        let va = a.as_tensor().to_vec1::<f32>().unwrap();
        assert!(va.iter().all(|&x| (x + 1e-3).abs() < 1e-6));
    }

    #[test]
    fn soft_update_lerps_in_place() {
        let dev = Device::Cpu;
        let t = Tensor::new(&[0.0f32, 10.0], &dev).unwrap();
        let s = Tensor::new(&[1.0f32, 0.0], &dev).unwrap();
        soft_update(std::slice::from_ref(&t), std::slice::from_ref(&s), 0.25).unwrap();
        assert_eq!(t.to_vec1::<f32>().unwrap(), vec![0.25, 7.5]);
        copy_into(std::slice::from_ref(&t), std::slice::from_ref(&s)).unwrap();
        assert_eq!(t.to_vec1::<f32>().unwrap(), vec![1.0, 0.0]);
    }
}
