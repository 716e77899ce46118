//! The reconstruction term `Σ_pixels (σ(ℓ) − x)²` per frame as one fused CPU op over the
//! decoder's logits `ℓ`, with its backward `∂/∂ℓ = 2 (σ(ℓ) − x) σ(ℓ) (1 − σ(ℓ))`.
//!
//! The same value as `sigmoid(ℓ)` followed by `(x̂ − x)²` summed, but in one pass over the
//! 64 × 12,288 values of a batch instead of one candle op (and tensor) each for the sigmoid,
//! the difference, the square, the sum and each of their backward steps. Measured with
//! `vae_fit --steps 500` on one core: 15–19 s fused, 18–19 s unfused, a small gain (the big
//! saving was the transposed convolution's bias gradient, see `conv::transpose`).

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

struct SigmoidSqError;

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// The two inputs as contiguous f32 slices of the same `[n, ...]` shape: (logits, targets,
/// rows, values per row).
fn inputs<'a>(
    s1: &'a CpuStorage,
    l1: &Layout,
    s2: &'a CpuStorage,
    l2: &Layout,
) -> Result<(&'a [f32], &'a [f32], usize, usize)> {
    if l1.dims() != l2.dims() || l1.dims().is_empty() {
        bail!(
            "sigmoid_sq_error: shapes {:?} and {:?}",
            l1.dims(),
            l2.dims()
        );
    }
    let (CpuStorage::F32(a), CpuStorage::F32(b)) = (s1, s2) else {
        bail!("sigmoid_sq_error: f32 only");
    };
    let (Some((a0, a1)), Some((b0, b1))) = (l1.contiguous_offsets(), l2.contiguous_offsets())
    else {
        bail!("sigmoid_sq_error: contiguous inputs only");
    };
    let n = l1.dims()[0];
    let len = a1 - a0;
    Ok((&a[a0..a1], &b[b0..b1], n, len / n.max(1)))
}

impl CustomOp2 for SigmoidSqError {
    fn name(&self) -> &'static str {
        "sigmoid_sq_error"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (l, x, n, per) = inputs(s1, l1, s2, l2)?;
        let out: Vec<f32> = (0..n)
            .into_par_iter()
            .map(|i| {
                let r = i * per..(i + 1) * per;
                l[r.clone()]
                    .iter()
                    .zip(&x[r])
                    .map(|(&l, &x)| (sigmoid(l) - x).powi(2))
                    .sum()
            })
            .collect();
        Ok((CpuStorage::F32(out), Shape::from(n)))
    }

    fn bwd(
        &self,
        logits: &Tensor,
        target: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (l, x) = (logits.contiguous()?, target.contiguous()?);
        let g = grad_res.to_vec1::<f32>()?;
        let (lv, xv) = (
            l.flatten_all()?.to_vec1::<f32>()?,
            x.flatten_all()?.to_vec1::<f32>()?,
        );
        let per = lv.len() / g.len().max(1);
        let mut d = vec![0f32; lv.len()];
        d.par_chunks_mut(per.max(1)).enumerate().for_each(|(i, d)| {
            let r = i * per..(i + 1) * per;
            for ((d, &l), &x) in d.iter_mut().zip(&lv[r.clone()]).zip(&xv[r]) {
                let s = sigmoid(l);
                *d = g[i] * 2.0 * (s - x) * s * (1.0 - s);
            }
        });
        Ok((
            Some(Tensor::from_vec(d, logits.shape(), logits.device())?),
            None,
        ))
    }
}

/// `Σ (σ(logits) − target)²` over every value of each row: `[n]` for two `[n, ...]` tensors.
/// Differentiable in `logits` (the target gets no gradient).
pub fn sigmoid_sq_error(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    logits.apply_op2(target, SigmoidSqError)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// Value and gradient match the unfused composition.
    #[test]
    fn matches_sigmoid_then_summed_squared_error() -> Result<()> {
        let dev = &Device::Cpu;
        let n = 2 * 3 * 4 * 5;
        let l: Vec<f32> = (0..n)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) / 3.0)
            .collect();
        let x: Vec<f32> = (0..n).map(|i| (i * 13 % 17) as f32 / 16.0).collect();
        let lv = Var::from_vec(l, (2, 3, 4, 5), dev)?;
        let x = Tensor::from_vec(x, (2, 3, 4, 5), dev)?;
        let fused = sigmoid_sq_error(lv.as_tensor(), &x)?;
        let plain = (candle_nn::ops::sigmoid(lv.as_tensor())? - &x)?
            .sqr()?
            .flatten_from(1)?
            .sum(1)?;
        for (a, b) in fused.to_vec1::<f32>()?.iter().zip(plain.to_vec1::<f32>()?) {
            assert!((a - b).abs() < 1e-4 * b.abs().max(1.0), "{a} vs {b}");
        }
        // Rows weighted differently, so that each row's upstream gradient matters.
        let w = Tensor::new(&[1.0f32, -2.0], dev)?;
        let grad = |t: &Tensor| -> Result<Vec<f32>> {
            let g = t.mul(&w)?.sum_all()?.backward()?;
            g.get(lv.as_tensor())
                .unwrap()
                .flatten_all()?
                .to_vec1::<f32>()
        };
        for (a, b) in grad(&fused)?.iter().zip(grad(&plain)?) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        Ok(())
    }
}
