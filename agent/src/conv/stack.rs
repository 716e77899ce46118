//! The fused encoder op: a stack of 3×3 stride-2 convolutions, each followed by a ReLU, then
//! flattened per sample in NCHW order — exactly `conv2d → relu → … → flatten(1)` — as one
//! candle `CustomOp2` over (image, all weights and biases concatenated).
//!
//! Inside, activations are NHWC and each sample runs through all layers while it is in cache;
//! the backward walks the layers back per sample with the ReLU masks and the zero borders
//! fused, so candle's gradient store never sees (and never zero-fills and adds) the large
//! intermediate gradients. The forward keeps the intermediate activations for the backward
//! only when a gradient is needed.

use super::common::*;
use super::isa;
use super::kern::{DxOut, Geom, InKind};
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, bail};
use std::sync::Mutex;

const NAME: &str = "conv3x3s2_stack";

/// The op: image channels, the per-layer geometry, and the saved activations.
pub(crate) struct StackOp {
    pub c_in: usize,
    pub geoms: Vec<Geom>,
    pub save: bool,
    /// NHWC activations of every layer but the last, `[n][oh][ow][16]` each.
    saved: Mutex<Option<Vec<Vec<f32>>>>,
}

impl StackOp {
    pub(crate) fn new(c_in: usize, h: usize, w: usize, layers: usize, save: bool) -> Result<Self> {
        let mut geoms = Vec::with_capacity(layers);
        let (mut h, mut w) = (h, w);
        for l in 0..layers {
            if h < 3 || w < 3 {
                bail!("{NAME}: layer {l} input {h}×{w} is smaller than the 3×3 kernel");
            }
            let g = Geom::new(h, w);
            (h, w) = (g.oh, g.ow);
            geoms.push(g);
        }
        Ok(StackOp {
            c_in,
            geoms,
            save,
            saved: Mutex::new(None),
        })
    }

    fn c(&self, l: usize) -> usize {
        if l == 0 { self.c_in } else { 16 }
    }

    /// Offsets of each layer's weight and bias in the flat parameter vector, and its length.
    pub(crate) fn offsets(&self) -> (Vec<(usize, usize)>, usize) {
        let mut o = 0;
        let mut v = Vec::new();
        for l in 0..self.geoms.len() {
            let nw = 16 * self.c(l) * 9;
            v.push((o, o + nw));
            o += nw + 16;
        }
        (v, o)
    }

    /// Features per sample.
    pub(crate) fn feat(&self) -> usize {
        let g = self.geoms.last().expect("at least one layer");
        16 * g.oh * g.ow
    }

    fn q(&self, l: usize) -> usize {
        self.geoms[l].oh * self.geoms[l].ow * 16
    }
}

fn flat_params<'a>(s: &'a [f32], l: &Layout, len: usize) -> Result<std::borrow::Cow<'a, [f32]>> {
    if l.dims() != [len] {
        bail!(
            "{NAME}: parameter vector of shape {:?}, expected [{len}]",
            l.dims()
        );
    }
    let (o, st) = (l.start_offset(), l.stride()[0]);
    Ok(if st == 1 {
        s[o..o + len].into()
    } else {
        (0..len).map(|i| s[o + i * st]).collect::<Vec<_>>().into()
    })
}

impl CustomOp2 for StackOp {
    fn name(&self) -> &'static str {
        NAME
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ps: &CpuStorage,
        pl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = view4(cpu_f32(xs, NAME)?, xl, Order::Nchw, NAME)?;
        let [n, c, h, w] = x.dims;
        if c != self.c_in || h != self.geoms[0].h || w != self.geoms[0].w {
            bail!(
                "{NAME}: input {:?} does not match the op's {}×{}×{}",
                x.dims,
                self.c_in,
                self.geoms[0].h,
                self.geoms[0].w
            );
        }
        let (offs, len) = self.offsets();
        let p = flat_params(cpu_f32(ps, NAME)?, pl, len)?;
        let inp = Input::new(x);
        let nl = self.geoms.len();
        let packed: Vec<Vec<f32>> = (0..nl)
            .map(|l| {
                let kind = if l == 0 {
                    inp.kind
                } else {
                    InKind::Nhwc16 { sh: 0 }
                };
                pack_fwd(&p[offs[l].0..offs[l].1], kind, self.c(l))
            })
            .collect();
        let bias: Vec<&[f32]> = offs.iter().map(|&(_, b)| &p[b..b + 16]).collect();
        let isa = isa::current();
        let feat = self.feat();
        let mut out = uninit(n * feat);
        let outp = SyncPtr(out.as_mut_ptr() as *mut f32);
        let mut saved: Vec<Vec<_>> = if self.save {
            (0..nl - 1).map(|l| uninit(n * self.q(l))).collect()
        } else {
            Vec::new()
        };
        let savedp: Vec<SyncPtr<f32>> = saved
            .iter_mut()
            .map(|v| SyncPtr(v.as_mut_ptr() as *mut f32))
            .collect();
        par_samples(n, |r| {
            let mut scratch: Vec<Vec<_>> = (0..nl)
                .map(|l| {
                    if self.save && l + 1 < nl {
                        Vec::new()
                    } else {
                        uninit(self.q(l))
                    }
                })
                .collect();
            for i in r {
                let mut src = inp.sample(i);
                let mut kind = inp.kind;
                for l in 0..nl {
                    let g = self.geoms[l];
                    let dst = if self.save && l + 1 < nl {
                        // SAFETY: sample i's slice of the saved activation is this task's.
                        unsafe { savedp[l].get().add(i * self.q(l)) }
                    } else {
                        scratch[l].as_mut_ptr() as *mut f32
                    };
                    // SAFETY: src holds layer l's input for sample i, dst q(l) floats.
                    unsafe {
                        isa::fwd_sample(
                            isa,
                            src,
                            kind,
                            g,
                            packed[l].as_ptr(),
                            bias[l].as_ptr(),
                            dst,
                            true,
                        )
                    };
                    src = dst;
                    kind = InKind::Nhwc16 { sh: g.ow * 16 };
                }
                let hw = feat / 16;
                for px in 0..hw {
                    for co in 0..16 {
                        // SAFETY: src is the last layer's output, written above.
                        unsafe {
                            *outp.get().add(i * feat + co * hw + px) = *src.add(px * 16 + co)
                        };
                    }
                }
            }
        });
        if self.save {
            // SAFETY: every sample's activations were written.
            let s = saved
                .into_iter()
                .map(|v| unsafe { assume_init(v) })
                .collect();
            *self.saved.lock().expect("conv stack: poisoned lock") = Some(s);
        }
        // SAFETY: every sample's features were written.
        Ok((
            CpuStorage::F32(unsafe { assume_init(out) }),
            (n, feat).into(),
        ))
    }

    fn bwd(
        &self,
        x: &Tensor,
        p: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let need_dx = x.track_op();
        let need_dp = p.track_op();
        if !need_dx && !need_dp {
            return Ok((None, None));
        }
        let guard = self.saved.lock().expect("conv stack: poisoned lock");
        let Some(saved) = guard.as_ref() else {
            bail!("{NAME}: backward without saved activations");
        };
        let (offs, len) = self.offsets();
        let nl = self.geoms.len();
        let isa = isa::current();
        let (dx, dp) = with_data(x, NAME, |xs, xl| {
            let xv = view4(xs, xl, Order::Nchw, NAME)?;
            let [n, c, h, w] = xv.dims;
            let inp = Input::new(xv);
            with_data(p, NAME, |ps, pl| {
                let pf = flat_params(ps, pl, len)?;
                let w0 = &pf[offs[0].0..offs[0].1];
                let wt: Vec<Vec<f32>> = (0..nl)
                    .map(|l| {
                        if l == 0 {
                            Vec::new()
                        } else {
                            pack_dx(&pf[offs[l].0..offs[l].1])
                        }
                    })
                    .collect();
                with_data(grad, NAME, |gs, gl| {
                    with_data(res, NAME, |rs, rl| {
                        let chw = c * h * w;
                        let mut dx = if need_dx { uninit(n * chw) } else { Vec::new() };
                        let dxp = SyncPtr(dx.as_mut_ptr() as *mut f32);
                        let gl_last = *self.geoms.last().expect("layers");
                        let hw = gl_last.oh * gl_last.ow;
                        fn plane<'s>(
                            s: &'s [f32],
                            l: &Layout,
                            i: usize,
                            hw: usize,
                            ow: usize,
                        ) -> Plane<'s> {
                            let st = l.stride();
                            Plane {
                                data: s,
                                off: l.start_offset() + i * st[0],
                                sc: hw * st[1],
                                sh: ow * st[1],
                                sw: st[1],
                            }
                        }
                        if gl.dims() != [n, self.feat()] || rl.dims() != [n, self.feat()] {
                            bail!(
                                "{NAME}: gradient shape {:?}, expected [{n}, {}]",
                                gl.dims(),
                                self.feat()
                            );
                        }
                        let parts = par_samples(n, |r| {
                            let mut dyp: Vec<Vec<f32>> = self
                                .geoms
                                .iter()
                                .map(|g| vec![0.0; g.padded_len()])
                                .collect();
                            let mut dwp: Vec<Vec<f32>> = (0..nl)
                                .map(|l| vec![0.0; if need_dp { 9 * self.c(l) * 16 } else { 0 }])
                                .collect();
                            let mut db = vec![[0.0f32; 16]; nl];
                            for i in r {
                                fill_padded(
                                    &mut dyp[nl - 1],
                                    gl_last,
                                    plane(gs, gl, i, hw, gl_last.ow),
                                    Some(plane(rs, rl, i, hw, gl_last.ow)),
                                );
                                for l in (0..nl).rev() {
                                    let g = self.geoms[l];
                                    let (xin, kind) = if l == 0 {
                                        (inp.sample(i), inp.kind)
                                    } else {
                                        let gp = self.geoms[l - 1];
                                        (
                                            saved[l - 1][i * self.q(l - 1)..].as_ptr(),
                                            InKind::Nhwc16 { sh: gp.ow * 16 },
                                        )
                                    };
                                    // SAFETY: buffers are sized by the layer geometry; dx of
                                    // sample i is this task's.
                                    unsafe {
                                        if need_dp {
                                            isa::dw_sample(
                                                isa,
                                                xin,
                                                kind,
                                                g,
                                                dyp[l].as_ptr(),
                                                dwp[l].as_mut_ptr(),
                                                db[l].as_mut_ptr(),
                                            );
                                        }
                                        if l > 0 {
                                            let gp = self.geoms[l - 1];
                                            let (lo, hi) = dyp.split_at_mut(l);
                                            let rs = (gp.ow + 2) * 16;
                                            let o = lo[l - 1].as_mut_ptr().add(rs + 16);
                                            isa::dx_sample(
                                                isa,
                                                g,
                                                hi[0].as_ptr(),
                                                wt[l].as_ptr(),
                                                DxOut::nhwc16(o, rs, Some(xin)),
                                            );
                                        } else if need_dx {
                                            dx_scalar(
                                                g,
                                                c,
                                                &dyp[0],
                                                w0,
                                                dxp.get().add(i * chw),
                                                h * w,
                                                w,
                                                1,
                                            );
                                        }
                                    }
                                }
                            }
                            (dwp, db)
                        });
                        let dp = need_dp.then(|| {
                            // sum the tasks' packed partials in order, then unpack once
                            let mut it = parts.into_iter();
                            let (mut dws, mut dbs) = it.next().expect("at least one task");
                            for (dwp, db) in it {
                                for l in 0..nl {
                                    for (a, b) in dws[l].iter_mut().zip(&dwp[l]) {
                                        *a += b;
                                    }
                                    for (a, b) in dbs[l].iter_mut().zip(db[l]) {
                                        *a += b;
                                    }
                                }
                            }
                            let mut dp = vec![0.0f32; len];
                            for l in 0..nl {
                                let kind = if l == 0 {
                                    inp.kind
                                } else {
                                    InKind::Nhwc16 { sh: 0 }
                                };
                                let (wo, bo) = offs[l];
                                unpack_dw_into(&dws[l], kind, self.c(l), &mut dp[wo..bo]);
                                dp[bo..bo + 16].copy_from_slice(&dbs[l]);
                            }
                            dp
                        });
                        // SAFETY: when asked for, every sample's dx was written.
                        let dx = need_dx.then(|| unsafe { assume_init(dx) });
                        Ok((dx, dp))
                    })
                })
            })
        })?;
        drop(guard);
        let dev = x.device();
        let dx = dx
            .map(|v| Tensor::from_vec(v, x.shape(), dev))
            .transpose()?;
        let dp = dp
            .map(|v| Tensor::from_vec(v, p.shape(), dev))
            .transpose()?;
        Ok((dx, dp))
    }
}
