//! The encoder's convolution: 3×3 kernels, stride 2, no padding, NCHW.
//!
//! Every network in l2d calls [`conv3x3s2`]; this is the one place its implementation lives.

use candle_core::{Result, Tensor};

/// A 3×3, stride-2, unpadded convolution with bias: `x` is `[n, c_in, h, w]`, `w` is
/// `[c_out, c_in, 3, 3]`, `b` is `[c_out]`; the result is `[n, c_out, (h-3)/2+1, (w-3)/2+1]`.
pub fn conv3x3s2(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    // Tensor::conv2d(kernel, padding, stride, dilation, groups)
    let y = x.conv2d(w, 0, 2, 1, 1)?;
    y.broadcast_add(&b.reshape((1, b.dim(0)?, 1, 1))?)
}
