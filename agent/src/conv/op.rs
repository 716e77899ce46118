//! The per-layer op: one 3×3 stride-2 convolution (+ bias, optionally + ReLU) as a candle
//! `CustomOp3` over (input, weight, bias) with its backward, for any input/output dim order.

use super::common::*;
use super::isa::{self, Isa};
use super::kern::{DxOut, Geom};
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, bail};

/// The op's configuration.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConvOp {
    pub input: Order,
    pub output: Order,
    pub relu: bool,
}

const NAME: &str = "conv3x3s2";

fn out_shape(order: Order, n: usize, g: Geom) -> Shape {
    match order {
        Order::Nchw => (n, 16, g.oh, g.ow).into(),
        Order::Nhwc => (n, g.oh, g.ow, 16).into(),
    }
}

/// The output (or its gradient) of sample `i` as a 16-channel plane, given its layout.
fn out_plane<'a>(s: &'a [f32], l: &Layout, order: Order, i: usize) -> Result<Plane<'a>> {
    let v = view4(s, l, order, NAME)?;
    Ok(Plane {
        data: v.data,
        off: v.off + i * v.st[0],
        sc: v.st[1],
        sh: v.st[2],
        sw: v.st[3],
    })
}

impl ConvOp {
    fn forward(&self, x: View4<'_>, w: &[f32], b: &[f32; 16]) -> Result<(Vec<f32>, Geom)> {
        let [n, c, h, wd] = x.dims;
        if h < 3 || wd < 3 {
            bail!("{NAME}: input {h}×{wd} is smaller than the 3×3 kernel");
        }
        let g = Geom::new(h, wd);
        let inp = Input::new(x);
        let wp = pack_fwd(w, inp.kind, c);
        let isa = isa::current();
        let q = g.oh * g.ow * 16;
        let mut out = uninit(n * q);
        let op = SyncPtr(out.as_mut_ptr() as *mut f32);
        let nchw = self.output == Order::Nchw;
        par_samples(n, |r| {
            let mut tmp = if nchw { uninit(q) } else { Vec::new() };
            for i in r {
                // SAFETY: sample i's output slice is disjoint from every other task's.
                unsafe {
                    let dst = op.get().add(i * q);
                    let o = if nchw {
                        tmp.as_mut_ptr() as *mut f32
                    } else {
                        dst
                    };
                    isa::fwd_sample(
                        isa,
                        inp.sample(i),
                        inp.kind,
                        g,
                        wp.as_ptr(),
                        b.as_ptr(),
                        o,
                        self.relu,
                    );
                    if nchw {
                        let hw = g.oh * g.ow;
                        for p in 0..hw {
                            for co in 0..16 {
                                *dst.add(co * hw + p) = tmp[p * 16 + co].assume_init();
                            }
                        }
                    }
                }
            }
        });
        // SAFETY: every sample's output was written above.
        Ok((unsafe { assume_init(out) }, g))
    }
}

impl CustomOp3 for ConvOp {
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
        let w = dense_weight(cpu_f32(ws, NAME)?, wl, x.dims[1], NAME)?;
        let b = dense_bias(cpu_f32(bs, NAME)?, bl, NAME)?;
        let (out, g) = self.forward(x, &w, &b)?;
        Ok((CpuStorage::F32(out), out_shape(self.output, x.dims[0], g)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let need_dx = x.track_op();
        let need_dw = w.track_op() || b.track_op();
        if !need_dx && !need_dw {
            return Ok((None, None, None));
        }
        let dev = x.device().clone();
        let (dx, dw, db) = with_data(x, NAME, |xs, xl| {
            let xv = view4(xs, xl, self.input, NAME)?;
            let [n, c, h, wd] = xv.dims;
            let g = Geom::new(h, wd);
            let wdense = with_data(w, NAME, |s, l| dense_weight(s, l, c, NAME))?;
            with_data(grad, NAME, |gs, gl| {
                with_data(res, NAME, |rs, rl| {
                    let inp = Input::new(xv);
                    backward(
                        self,
                        &inp,
                        n,
                        c,
                        g,
                        &wdense,
                        (gs, gl),
                        (rs, rl),
                        need_dx,
                        need_dw,
                    )
                })
            })
        })?;
        let dx = match dx {
            Some(v) => Some(Tensor::from_vec(v, x.shape(), &dev)?),
            None => None,
        };
        let (dw, db) = match (dw, db) {
            (Some(dw), Some(db)) => (
                w.track_op()
                    .then(|| Tensor::from_vec(dw, w.shape(), &dev))
                    .transpose()?,
                b.track_op()
                    .then(|| Tensor::from_vec(db, b.shape(), &dev))
                    .transpose()?,
            ),
            _ => (None, None),
        };
        Ok((dx, dw, db))
    }
}

type Grads = (Option<Vec<f32>>, Option<Vec<f32>>, Option<Vec<f32>>);

/// The backward pass over the batch: weight/bias gradients summed over samples, and the
/// input gradient in the input's own dim order when asked for.
#[allow(clippy::too_many_arguments)]
fn backward(
    op: &ConvOp,
    inp: &Input<'_>,
    n: usize,
    c: usize,
    g: Geom,
    w: &[f32],
    (gs, gl): (&[f32], &Layout),
    (rs, rl): (&[f32], &Layout),
    need_dx: bool,
    need_dw: bool,
) -> Result<Grads> {
    let isa = isa::current();
    let k = inp.kind.k();
    let wt = (c == 16).then(|| pack_dx(w));
    let hw_in = g.h * g.w;
    let mut dx = if need_dx {
        uninit(n * c * hw_in)
    } else {
        Vec::new()
    };
    let dxp = SyncPtr(dx.as_mut_ptr() as *mut f32);
    // dx's strides in its own declared order, as logical (c, h, w)
    let (dsn, dsc, dsh, dsw) = match op.input {
        Order::Nchw => (c * hw_in, hw_in, g.w, 1),
        Order::Nhwc => (c * hw_in, 1, g.w * c, c),
    };
    let partials = par_samples(n, |r| -> Result<(Vec<f32>, [f32; 16])> {
        let mut dyp = vec![0.0f32; g.padded_len()];
        let mut dwp = vec![0.0f32; if need_dw { k * 16 } else { 0 }];
        let mut db = [0.0f32; 16];
        let mut tmp = Vec::new();
        for i in r {
            let dy = out_plane(gs, gl, op.output, i)?;
            let y = if op.relu {
                Some(out_plane(rs, rl, op.output, i)?)
            } else {
                None
            };
            fill_padded(&mut dyp, g, dy, y);
            // SAFETY: shapes were checked by the caller; sample i's dx is disjoint.
            unsafe {
                if need_dw {
                    isa::dw_sample(
                        isa,
                        inp.sample(i),
                        inp.kind,
                        g,
                        dyp.as_ptr(),
                        dwp.as_mut_ptr(),
                        db.as_mut_ptr(),
                    );
                }
                if need_dx {
                    let base = dxp.get().add(i * dsn);
                    match (&wt, op.input) {
                        (Some(wt), Order::Nhwc) => isa::dx_sample(
                            isa,
                            g,
                            dyp.as_ptr(),
                            wt.as_ptr(),
                            DxOut::nhwc16(base, g.w * 16, None),
                        ),
                        (Some(wt), Order::Nchw) => {
                            tmp.resize(hw_in * 16, 0.0);
                            isa::dx_sample(
                                isa,
                                g,
                                dyp.as_ptr(),
                                wt.as_ptr(),
                                DxOut::nhwc16(tmp.as_mut_ptr(), g.w * 16, None),
                            );
                            for p in 0..hw_in {
                                for ci in 0..16 {
                                    *base.add(ci * hw_in + p) = tmp[p * 16 + ci];
                                }
                            }
                        }
                        (None, _) => dx_scalar(g, c, &dyp, w, base, dsc, dsh, dsw),
                    }
                }
            }
        }
        Ok((dwp, db))
    });
    let (dw, db) = if need_dw {
        let mut dw = vec![0.0f32; 16 * c * 9];
        let mut db = vec![0.0f32; 16];
        for p in partials {
            let (dwp, dbp) = p?;
            unpack_dw_into(&dwp, inp.kind, c, &mut dw);
            for (a, b) in db.iter_mut().zip(dbp) {
                *a += b;
            }
        }
        (Some(dw), Some(db))
    } else {
        for p in partials {
            p?;
        }
        (None, None)
    };
    // SAFETY: when asked for, every sample's dx was written.
    let dx = need_dx.then(|| unsafe { assume_init(dx) });
    Ok((dx, dw, db))
}

/// Applies the op, recording the backward only when an argument needs a gradient.
pub(crate) fn apply(op: ConvOp, x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    if x.track_op() || w.track_op() || b.track_op() {
        x.apply_op3(w, b, op)
    } else {
        x.apply_op3_no_bwd(w, b, &op)
    }
}

#[allow(dead_code)]
pub(crate) fn isa_name(i: Isa) -> &'static str {
    match i {
        Isa::Avx512 => "avx512",
        Isa::Avx2 => "avx2",
        Isa::Portable => "portable",
    }
}
