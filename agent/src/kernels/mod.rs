//! Small in-place CPU kernels for the training step: the Polyak soft update of target
//! networks ([`soft_update`], [`copy_into`]), written straight into the targets' storage so a
//! step creates no temporary tensors for it. (Adam with fused global-norm clipping, also in
//! place, is [`crate::optim::Adam`].)

use candle_core::{CpuStorage, InplaceOp2, Layout, Result, Tensor, bail};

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
