//! The transposed convolution (the VAE decoder's upsampling): 3×3, stride 2, no padding, 16
//! input channels and up to 16 output channels, with output padding, as a candle
//! `CustomOp3` over (input, weight `[16, c_out, 3, 3]`, bias `[c_out]`) with its backward.
//!
//! It is the encoder convolution's input gradient, so it reuses the same three kernels: the
//! forward runs the input-gradient kernel on the zero-bordered input, the input's gradient is
//! the forward convolution of the output gradient, and the weight gradient is the encoder's
//! weight-gradient kernel with the roles of input and output swapped.

use super::common::*;
use super::isa;
use super::kern::{DxOut, Geom};
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor, bail};

const NAME: &str = "conv_transpose3x3s2";

/// The op's configuration.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConvTOp {
    pub input: Order,
    pub output: Order,
    pub relu: bool,
    /// Extra rows and columns at the bottom and right (0 or 1 each).
    pub pad: (usize, usize),
}

/// Packs a dense `[16][c][3][3]` weight for the input-gradient kernel with `c ≤ 16` lanes:
/// `[(kh·3+kw)·16+i][j]`, lanes `j ≥ c` zero.
fn pack_lanes(w: &[f32], c: usize) -> Vec<f32> {
    let mut p = vec![0.0; 9 * 256];
    for i in 0..16 {
        for j in 0..c {
            for kh in 0..3 {
                for kw in 0..3 {
                    p[((kh * 3 + kw) * 16 + i) * 16 + j] = w[((i * c + j) * 3 + kh) * 3 + kw];
                }
            }
        }
    }
    p
}

/// Reads the transposed conv's weight `[16][c][3][3]`.
fn dense_wt(s: &[f32], l: &Layout, what: &str) -> Result<(Vec<f32>, usize)> {
    let d = l.dims();
    if d.len() != 4 || d[0] != 16 || d[2] != 3 || d[3] != 3 || d[1] > 16 {
        bail!("{what}: weight shape {d:?}, expected [16, c_out ≤ 16, 3, 3]");
    }
    let c = d[1];
    let st = l.stride();
    let o = l.start_offset();
    let mut w = Vec::with_capacity(16 * c * 9);
    for i in 0..16 {
        for j in 0..c {
            for kh in 0..3 {
                for kw in 0..3 {
                    w.push(s[o + i * st[0] + j * st[1] + kh * st[2] + kw * st[3]]);
                }
            }
        }
    }
    Ok((w, c))
}

fn plane<'a>(v: &View4<'a>, i: usize) -> Plane<'a> {
    Plane {
        data: v.data,
        off: v.off + i * v.st[0],
        sc: v.st[1],
        sh: v.st[2],
        sw: v.st[3],
    }
}

impl ConvTOp {
    fn out_geom(&self, h: usize, w: usize) -> Geom {
        // input h × w is the "output" of the mirrored encoder layer
        let g = Geom::new(2 * h + 1 + self.pad.0, 2 * w + 1 + self.pad.1);
        debug_assert_eq!((g.oh, g.ow), (h, w));
        g
    }

    fn shape(&self, n: usize, c: usize, g: Geom) -> Shape {
        match self.output {
            Order::Nchw => (n, c, g.h, g.w).into(),
            Order::Nhwc => (n, g.h, g.w, c).into(),
        }
    }
}

impl CustomOp3 for ConvTOp {
    fn name(&self) -> &'static str {
        NAME
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = view4(cpu_f32(xs, NAME)?, xl, self.input, NAME)?;
        let [n, ci, h, w] = x.dims;
        if ci != 16 {
            bail!("{NAME}: {ci} input channels, expected 16");
        }
        let (wd, c) = dense_wt(cpu_f32(ws, NAME)?, wl, NAME)?;
        let bsl = cpu_f32(bs, NAME)?;
        if bl.dims() != [c] {
            bail!("{NAME}: bias shape {:?}, expected [{c}]", bl.dims());
        }
        let mut bias = [0.0f32; 16];
        for (j, b) in bias.iter_mut().enumerate().take(c) {
            *b = bsl[bl.start_offset() + j * bl.stride()[0]];
        }
        let g = self.out_geom(h, w);
        let wt = pack_lanes(&wd, c);
        let isa = isa::current();
        let q = g.h * g.w * c;
        let mut out = uninit(n * q);
        let op = SyncPtr(out.as_mut_ptr() as *mut f32);
        let nchw = self.output == Order::Nchw;
        par_samples(n, |r| {
            let mut xp = vec![0.0f32; g.padded_len()];
            let mut tmp = if nchw { vec![0.0f32; q] } else { Vec::new() };
            for i in r {
                fill_padded(&mut xp, g, plane(&x, i), None);
                // SAFETY: sample i's output is this task's; buffers sized by g.
                unsafe {
                    let dst = op.get().add(i * q);
                    let o = if nchw { tmp.as_mut_ptr() } else { dst };
                    let out = DxOut {
                        ptr: o,
                        rs: g.w * c,
                        ps: c,
                        c,
                        bias: Some(bias.as_ptr()),
                        mask: None,
                    };
                    isa::dx_sample(isa, g, xp.as_ptr(), wt.as_ptr(), out);
                    if nchw {
                        let hw = g.h * g.w;
                        for p in 0..hw {
                            for j in 0..c {
                                *dst.add(j * hw + p) = tmp[p * c + j];
                            }
                        }
                    }
                    if self.relu {
                        for k in 0..q {
                            let v = dst.add(k);
                            *v = v.read().max(0.0);
                        }
                    }
                }
            }
        });
        // SAFETY: every sample was written.
        Ok((
            CpuStorage::F32(unsafe { assume_init(out) }),
            self.shape(n, c, g),
        ))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (need_dx, need_dw, need_db) = (x.track_op(), w.track_op(), b.track_op());
        let grad = if self.relu {
            (grad * res.gt(0.0)?.to_dtype(DType::F32)?)?
        } else {
            grad.clone()
        };
        let db = if need_db {
            // One pass on the host: candle's sum over the non-last dims walks the tensor with
            // strides and took 46% of a VAE step (perf, `vae_fit`).
            let g = grad.contiguous()?;
            let (_, d1, d2, d3) = g.dims4()?;
            let v = g.flatten_all()?.to_vec1::<f32>()?;
            let db = match self.output {
                Order::Nchw => {
                    let (c, hw) = (d1, d2 * d3);
                    let mut db = vec![0f32; c];
                    for (k, plane) in v.chunks_exact(hw).enumerate() {
                        db[k % c] += plane.iter().sum::<f32>();
                    }
                    db
                }
                Order::Nhwc => {
                    let c = d3;
                    let mut db = vec![0f32; c];
                    for px in v.chunks_exact(c) {
                        for (b, &x) in db.iter_mut().zip(px) {
                            *b += x;
                        }
                    }
                    db
                }
            };
            let c = db.len();
            Some(Tensor::from_vec(db, c, grad.device())?)
        } else {
            None
        };
        if !need_dx && !need_dw {
            return Ok((None, None, db));
        }
        let dev = x.device().clone();
        let (dx, dw) = with_data(x, NAME, |xs, xl| {
            let xv = view4(xs, xl, self.input, NAME)?;
            let [n, _, h, wdt] = xv.dims;
            let g = self.out_geom(h, wdt);
            let (wd, c) = with_data(w, NAME, |s, l| dense_wt(s, l, NAME))?;
            with_data(&grad, NAME, |gs, gl| {
                let gin = Input::new(view4(gs, gl, self.output, NAME)?);
                let wp = pack_fwd(&wd, gin.kind, c);
                let zero = [0.0f32; 16];
                let isa = isa::current();
                let q = h * wdt * 16;
                let mut dx = if need_dx { uninit(n * q) } else { Vec::new() };
                let dxp = SyncPtr(dx.as_mut_ptr() as *mut f32);
                let nhwc_in = self.input == Order::Nhwc;
                let parts = par_samples(n, |r| {
                    let mut xp = vec![0.0f32; g.padded_len()];
                    let mut dwp = vec![0.0f32; if need_dw { 9 * c * 16 } else { 0 }];
                    let mut dbd = [0.0f32; 16];
                    let mut tmp = if nhwc_in { Vec::new() } else { vec![0.0f32; q] };
                    for i in r {
                        // SAFETY: sizes follow g; sample i's dx is this task's.
                        unsafe {
                            if need_dw {
                                fill_padded(&mut xp, g, plane(&xv, i), None);
                                isa::dw_sample(
                                    isa,
                                    gin.sample(i),
                                    gin.kind,
                                    g,
                                    xp.as_ptr(),
                                    dwp.as_mut_ptr(),
                                    dbd.as_mut_ptr(),
                                );
                            }
                            if need_dx {
                                let dst = dxp.get().add(i * q);
                                let o = if nhwc_in { dst } else { tmp.as_mut_ptr() };
                                isa::fwd_sample(
                                    isa,
                                    gin.sample(i),
                                    gin.kind,
                                    g,
                                    wp.as_ptr(),
                                    zero.as_ptr(),
                                    o,
                                    false,
                                );
                                if !nhwc_in {
                                    let hw = h * wdt;
                                    for p in 0..hw {
                                        for j in 0..16 {
                                            *dst.add(j * hw + p) = tmp[p * 16 + j];
                                        }
                                    }
                                }
                            }
                        }
                    }
                    dwp
                });
                let dw = need_dw.then(|| {
                    let mut dw = vec![0.0f32; 16 * c * 9];
                    for p in &parts {
                        unpack_dw_into(p, gin.kind, c, &mut dw);
                    }
                    dw
                });
                // SAFETY: written for every sample when asked for.
                let dx = need_dx.then(|| unsafe { assume_init(dx) });
                Ok((dx, dw))
            })
        })?;
        let dx = dx
            .map(|v| Tensor::from_vec(v, x.shape(), &dev))
            .transpose()?;
        let dw = dw
            .map(|v| Tensor::from_vec(v, w.shape(), &dev))
            .transpose()?;
        Ok((dx, dw, db))
    }
}

/// Applies the op, recording the backward only when an argument needs a gradient.
pub(crate) fn apply(op: ConvTOp, x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    if x.track_op() || w.track_op() || b.track_op() {
        x.apply_op3(w, b, op)
    } else {
        x.apply_op3_no_bwd(w, b, &op)
    }
}
