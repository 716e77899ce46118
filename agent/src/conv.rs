//! The encoder's convolution: 3×3 kernels, stride 2, no padding, 16 output channels, f32 on
//! the CPU — this module owns its implementation and its speed.
//!
//! Every network in l2d calls [`conv3x3s2`] (one layer, NCHW in and out, as candle's
//! `conv2d`) or, faster, [`conv_stack`] (the whole encoder: conv → ReLU per layer, then
//! flattened per sample, in one op). Both are candle custom ops with their own backward, so
//! autograd works as with candle's conv2d; the kernels are vectorised (AVX-512F or AVX2+FMA
//! chosen at run time, portable code otherwise; see [`Isa`]) and parallel over the batch on
//! rayon's global pool (fix its size once at start-up, e.g. `RAYON_NUM_THREADS`, which candle
//! reads too). The input gradient is computed only when the input needs one, so the image
//! layer costs no input gradient. Shapes the kernels do not cover (output channels other than
//! 16, non-f32, non-CPU) fall back to candle's own conv2d with the same results.
//!
//! For a learner, in order of what it saves:
//! - Call [`conv_stack`] for the encoder instead of chaining [`conv3x3s2`] + `relu`: one op
//!   per forward, NHWC inside, no layout conversions, and the intermediate gradients never go
//!   through candle's gradient store (which zero-fills and adds every one of them).
//! - Use `detach()`ed parameters (or plain tensors) for target networks and inference: the
//!   op then records no graph and keeps no activations.
//! - Set the thread count once at start-up (rayon's global pool and `RAYON_NUM_THREADS`) and
//!   use mimalloc as the global allocator in the binary.
//! - [`crate::kernels`] has in-place Adam with clipping and the Polyak update.
//!
//! Results are bit-identical for any thread count (the batch is split in fixed chunks of 8
//! samples) and between the AVX-512 and AVX2 paths; the portable path (no FMA) differs in
//! the last bits.

mod common;
mod isa;
mod kern;
mod op;
mod simd;
mod stack;
mod transpose;

pub use common::Order;
pub use isa::{Isa, current as current_isa, detected as detected_isa, force as force_isa};

use candle_core::{DType, Device, Result, Tensor, bail};

/// The output size of one layer along a dimension of size `n` (≥ 3): `(n - 3) / 2 + 1`.
pub fn out_dim(n: usize) -> usize {
    (n - 3) / 2 + 1
}

/// A 3×3, stride-2, unpadded convolution with bias: `x` is `[n, c_in, h, w]`, `w` is
/// `[c_out, c_in, 3, 3]`, `b` is `[c_out]`; the result is `[n, c_out, (h-3)/2+1, (w-3)/2+1]`.
pub fn conv3x3s2(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    conv3x3s2_with(x, w, b, Spec::default())
}

/// [`conv3x3s2`] followed by a ReLU, fused (no separate ReLU pass and backward).
pub fn conv3x3s2_relu(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    conv3x3s2_with(
        x,
        w,
        b,
        Spec {
            relu: true,
            ..Spec::default()
        },
    )
}

/// Options of [`conv3x3s2_with`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Spec {
    /// Dim order of `x`: `[n, c, h, w]` or `[n, h, w, c]`.
    pub input: Order,
    /// Dim order of the result. NHWC chains layers without any layout conversion.
    pub output: Order,
    /// Apply a ReLU to the result.
    pub relu: bool,
}

/// One convolution layer with a choice of dim orders and an optional fused ReLU.
pub fn conv3x3s2_with(x: &Tensor, w: &Tensor, b: &Tensor, spec: Spec) -> Result<Tensor> {
    if fast_ok(x, w, b)? {
        let op = op::ConvOp {
            input: spec.input,
            output: spec.output,
            relu: spec.relu,
        };
        return op::apply(op, x, w, b);
    }
    // candle's conv2d on NCHW
    let xin = match spec.input {
        Order::Nchw => x.clone(),
        Order::Nhwc => x.permute((0, 3, 1, 2))?,
    };
    let mut y = reference_conv3x3s2(&xin, w, b)?;
    if spec.relu {
        y = y.relu()?;
    }
    match spec.output {
        Order::Nchw => Ok(y),
        Order::Nhwc => y.permute((0, 2, 3, 1))?.contiguous(),
    }
}

/// candle's own `conv2d` plus bias: the reference the kernels are tested against, and the
/// fallback for shapes they do not cover.
///
/// The input is first cropped to the rows and columns the kernel reaches (a no-op when
/// `h` and `w` are odd): candle 0.11's conv2d backward derives the input gradient's output
/// padding from the height alone and fails with a shape error when `h` and `w` differ in
/// parity (e.g. 4×5). The crop gives the same output and the correct, zero, gradient for
/// the unreached last row or column.
pub fn reference_conv3x3s2(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (_, _, h, wd) = x.dims4()?;
    let (hc, wc) = (2 * out_dim(h) + 1, 2 * out_dim(wd) + 1);
    let mut x = x.clone();
    if hc != h {
        x = x.narrow(2, 0, hc)?;
    }
    if wc != wd {
        x = x.narrow(3, 0, wc)?;
    }
    if hc != h || wc != wd {
        // candle's conv2d backward also mishandles a strided input's weight gradient
        x = x.contiguous()?;
    }
    // Tensor::conv2d(kernel, padding, stride, dilation, groups)
    let y = x.conv2d(w, 0, 2, 1, 1)?;
    y.broadcast_add(&b.reshape((1, b.dim(0)?, 1, 1))?)
}

fn fast_ok(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<bool> {
    if w.rank() != 4 || x.rank() != 4 {
        bail!(
            "conv3x3s2: x {:?} and w {:?} must be 4-d",
            x.dims(),
            w.dims()
        );
    }
    let wd = w.dims();
    if wd[2] != 3 || wd[3] != 3 {
        bail!("conv3x3s2: kernel {:?} is not 3×3", wd);
    }
    Ok(wd[0] == 16
        && b.dims() == [16]
        && [x, w, b]
            .iter()
            .all(|t| t.dtype() == DType::F32 && matches!(t.device(), Device::Cpu)))
}

/// The whole encoder in one op: for each `(w, b)` in `layers`, a 3×3 stride-2 convolution and
/// a ReLU, then the result flattened per sample — the same values and gradients as
/// `conv2d → relu → … → flatten(1)` with candle, `[n, 16 · oh · ow]` in NCHW order.
/// `x` is `[n, c, h, w]`; the first weight is `[16, c, 3, 3]`, the others `[16, 16, 3, 3]`.
/// The intermediate activations are kept for the backward only when a gradient is needed.
pub fn conv_stack(x: &Tensor, layers: &[(&Tensor, &Tensor)]) -> Result<Tensor> {
    if layers.is_empty() {
        bail!("conv_stack: no layers");
    }
    let mut fast = true;
    for (l, (w, b)) in layers.iter().enumerate() {
        fast &= fast_ok(x, w, b)?;
        if l > 0 {
            fast &= w.dim(1)? == 16;
        }
    }
    let (n, c, h, wd) = x.dims4()?;
    fast &= layers[0].0.dim(1)? == c;
    if !fast {
        let mut y = x.clone();
        for (w, b) in layers {
            y = reference_conv3x3s2(&y, w, b)?.relu()?;
        }
        return y.flatten_from(1);
    }
    let track = x.track_op() || layers.iter().any(|(w, b)| w.track_op() || b.track_op());
    let op = stack::StackOp::new(c, h, wd, layers.len(), track)?;
    let mut parts = Vec::with_capacity(2 * layers.len());
    for (w, b) in layers {
        parts.push(w.flatten_all()?);
        parts.push((*b).clone());
    }
    let p = Tensor::cat(&parts, 0)?;
    let y = if track {
        x.apply_op2(&p, op)?
    } else {
        x.apply_op2_no_bwd(&p, &op)?
    };
    debug_assert_eq!(y.dims(), [n, y.dim(1)?]);
    Ok(y)
}

/// The output padding that makes [`conv_transpose3x3s2`] mirror an encoder layer whose input
/// was `h × w`: the transposed conv of its `out_dim(h) × out_dim(w)` output is `h × w` again.
pub fn mirror_padding(h: usize, w: usize) -> (usize, usize) {
    ((h - 3) % 2, (w - 3) % 2)
}

/// The transposed convolution, 3×3, stride 2, no padding, with bias: `x` is `[n, c_in, h, w]`,
/// `w` is `[c_in, c_out, 3, 3]` (candle's and PyTorch's layout), `b` is `[c_out]`; the result is
/// `[n, c_out, 2h + 1 + pad.0, 2w + 1 + pad.1]` (`pad` is PyTorch's `output_padding`, 0 or 1
/// per dimension; see [`mirror_padding`]). Fast for 16 input and at most 16 output channels,
/// else candle's `conv_transpose2d`.
pub fn conv_transpose3x3s2(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    pad: (usize, usize),
) -> Result<Tensor> {
    conv_transpose3x3s2_with(x, w, b, pad, Spec::default())
}

/// [`conv_transpose3x3s2`] with a choice of dim orders and an optional fused ReLU.
pub fn conv_transpose3x3s2_with(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    pad: (usize, usize),
    spec: Spec,
) -> Result<Tensor> {
    if pad.0 > 1 || pad.1 > 1 {
        bail!("conv_transpose3x3s2: output padding {pad:?} must be 0 or 1");
    }
    if w.rank() != 4 || w.dim(2)? != 3 || w.dim(3)? != 3 {
        bail!(
            "conv_transpose3x3s2: kernel {:?} is not [c_in, c_out, 3, 3]",
            w.dims()
        );
    }
    let c_in = match spec.input {
        Order::Nchw => x.dim(1)?,
        Order::Nhwc => x.dim(3)?,
    };
    let fast = c_in == 16
        && w.dim(0)? == 16
        && w.dim(1)? <= 16
        && b.dims() == [w.dim(1)?]
        && [x, w, b]
            .iter()
            .all(|t| t.dtype() == DType::F32 && matches!(t.device(), Device::Cpu));
    if fast {
        let op = transpose::ConvTOp {
            input: spec.input,
            output: spec.output,
            relu: spec.relu,
            pad,
        };
        return transpose::apply(op, x, w, b);
    }
    let xin = match spec.input {
        Order::Nchw => x.clone(),
        Order::Nhwc => x.permute((0, 3, 1, 2))?,
    };
    let mut y = reference_conv_transpose3x3s2(&xin, w, b, pad)?;
    if spec.relu {
        y = y.relu()?;
    }
    match spec.output {
        Order::Nchw => Ok(y),
        Order::Nhwc => y.permute((0, 2, 3, 1))?.contiguous(),
    }
}

/// candle's `conv_transpose2d` plus bias, with the output padding per dimension done by
/// zero-padding (candle takes one output padding for both): the reference of the tests and
/// the fallback.
pub fn reference_conv_transpose3x3s2(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    pad: (usize, usize),
) -> Result<Tensor> {
    // conv_transpose2d(kernel, padding, output_padding, stride, dilation)
    let y = x.conv_transpose2d(w, 0, 0, 2, 1)?;
    let y = y.pad_with_zeros(2, 0, pad.0)?.pad_with_zeros(3, 0, pad.1)?;
    y.broadcast_add(&b.reshape((1, b.dim(0)?, 1, 1))?)
}

#[cfg(test)]
mod tests;
