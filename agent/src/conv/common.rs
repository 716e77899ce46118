//! Helpers shared by the per-layer and the fused stack op: reading candle storage, weight
//! packing, the zero-bordered gradient buffer, uninitialised output vectors and the batch
//! parallelism (rayon's global pool, whose size is fixed once at start-up).

use super::kern::{Geom, InKind};
use candle_core::{CpuStorage, Layout, Result, Storage, Tensor, bail};
use rayon::prelude::*;
use std::mem::MaybeUninit;
use std::ops::Range;

/// A raw pointer that may cross threads: every task writes a disjoint part.
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr<T>(pub *mut T);
unsafe impl<T> Send for SyncPtr<T> {}
unsafe impl<T> Sync for SyncPtr<T> {}

impl<T> SyncPtr<T> {
    pub(crate) fn get(self) -> *mut T {
        self.0
    }
}

/// Samples per task: a fixed split, so that results (the order of the weight-gradient sums)
/// do not depend on the number of threads.
const CHUNK: usize = 8;

/// Runs `f` over contiguous ranges of `CHUNK` samples covering `0..n`, in parallel on rayon's
/// pool when it has more than one thread, and returns the results in order. A single range
/// or a single thread runs inline, without a pool round trip.
pub(crate) fn par_samples<R: Send>(n: usize, f: impl Fn(Range<usize>) -> R + Sync) -> Vec<R> {
    let tasks = n.div_ceil(CHUNK).max(1);
    let range = |t: usize| t * CHUNK..((t + 1) * CHUNK).min(n);
    if tasks == 1 || rayon::current_num_threads() <= 1 {
        return (0..tasks).map(|t| f(range(t))).collect();
    }
    (0..tasks).into_par_iter().map(|t| f(range(t))).collect()
}

/// A vector of `len` uninitialised floats, to be filled through its pointer.
pub(crate) fn uninit(len: usize) -> Vec<MaybeUninit<f32>> {
    let mut v = Vec::with_capacity(len);
    // SAFETY: MaybeUninit needs no initialisation.
    unsafe { v.set_len(len) };
    v
}

/// # Safety
/// Every element of `v` must have been written.
pub(crate) unsafe fn assume_init(v: Vec<MaybeUninit<f32>>) -> Vec<f32> {
    let mut v = std::mem::ManuallyDrop::new(v);
    unsafe { Vec::from_raw_parts(v.as_mut_ptr() as *mut f32, v.len(), v.capacity()) }
}

/// A 4-d f32 tensor seen as logical NCHW: the slice, the element offset, dims and strides.
#[derive(Clone, Copy, Debug)]
pub(crate) struct View4<'a> {
    pub data: &'a [f32],
    pub off: usize,
    /// n, c, h, w
    pub dims: [usize; 4],
    /// strides of n, c, h, w
    pub st: [usize; 4],
}

/// How a 4-d tensor's dimensions are ordered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Order {
    /// `[n, c, h, w]` (candle's and PyTorch's convention).
    #[default]
    Nchw,
    /// `[n, h, w, c]`.
    Nhwc,
}

pub(crate) fn cpu_f32<'a>(s: &'a CpuStorage, what: &str) -> Result<&'a [f32]> {
    match s {
        CpuStorage::F32(v) => Ok(v),
        _ => bail!("{what}: only f32 is supported"),
    }
}

pub(crate) fn view4<'a>(s: &'a [f32], l: &Layout, order: Order, what: &str) -> Result<View4<'a>> {
    let d = l.dims();
    let st = l.stride();
    if d.len() != 4 {
        bail!("{what}: expected a 4-d tensor, got shape {d:?}");
    }
    let (dims, st) = match order {
        Order::Nchw => ([d[0], d[1], d[2], d[3]], [st[0], st[1], st[2], st[3]]),
        Order::Nhwc => ([d[0], d[3], d[1], d[2]], [st[0], st[3], st[1], st[2]]),
    };
    Ok(View4 {
        data: s,
        off: l.start_offset(),
        dims,
        st,
    })
}

/// Runs `f` on the f32 CPU data of a tensor.
pub(crate) fn with_data<R>(
    t: &Tensor,
    what: &str,
    f: impl FnOnce(&[f32], &Layout) -> Result<R>,
) -> Result<R> {
    let (st, l) = t.storage_and_layout();
    match &*st {
        Storage::Cpu(c) => f(cpu_f32(c, what)?, l),
        _ => bail!("{what}: only CPU tensors are supported"),
    }
}

/// The conv input as the kernels read it: in place when its strides allow, else a planar copy.
pub(crate) struct Input<'a> {
    pub data: std::borrow::Cow<'a, [f32]>,
    pub off: usize,
    pub sn: usize,
    pub kind: InKind,
}

impl<'a> Input<'a> {
    pub(crate) fn new(v: View4<'a>) -> Self {
        let [n, c, h, w] = v.dims;
        let [sn, sc, sh, sw] = v.st;
        if c == 16 && sc == 1 && sw == 16 {
            return Input {
                data: v.data.into(),
                off: v.off,
                sn,
                kind: InKind::Nhwc16 { sh },
            };
        }
        if sw == 1 {
            return Input {
                data: v.data.into(),
                off: v.off,
                sn,
                kind: InKind::Planar { c, sc, sh },
            };
        }
        let mut out = Vec::with_capacity(n * c * h * w);
        for i in 0..n {
            for ci in 0..c {
                for y in 0..h {
                    for x in 0..w {
                        out.push(v.data[v.off + i * sn + ci * sc + y * sh + x * sw]);
                    }
                }
            }
        }
        Input {
            data: out.into(),
            off: 0,
            sn: c * h * w,
            kind: InKind::Planar {
                c,
                sc: h * w,
                sh: w,
            },
        }
    }

    /// Pointer to sample `i`.
    pub(crate) fn sample(&self, i: usize) -> *const f32 {
        self.data[self.off + i * self.sn..].as_ptr()
    }
}

/// Reads candle's weight `[16][c][3][3]` (any strides) as a dense vector in that order.
pub(crate) fn dense_weight(s: &[f32], l: &Layout, c: usize, what: &str) -> Result<Vec<f32>> {
    let d = l.dims();
    if d != [16, c, 3, 3] {
        bail!("{what}: weight shape {d:?}, expected [16, {c}, 3, 3]");
    }
    let st = l.stride();
    let o = l.start_offset();
    let mut w = Vec::with_capacity(16 * c * 9);
    for co in 0..16 {
        for ci in 0..c {
            for kh in 0..3 {
                for kw in 0..3 {
                    w.push(s[o + co * st[0] + ci * st[1] + kh * st[2] + kw * st[3]]);
                }
            }
        }
    }
    Ok(w)
}

/// Reads a bias `[16]`.
pub(crate) fn dense_bias(s: &[f32], l: &Layout, what: &str) -> Result<[f32; 16]> {
    if l.dims() != [16] {
        bail!("{what}: bias shape {:?}, expected [16]", l.dims());
    }
    let st = l.stride()[0];
    let o = l.start_offset();
    Ok(std::array::from_fn(|i| s[o + i * st]))
}

/// The packed row index of weight tap `(ci, kh, kw)` for input kind `kind`.
#[inline]
pub(crate) fn k_index(kind: InKind, ci: usize, kh: usize, kw: usize) -> usize {
    match kind {
        InKind::Nhwc16 { .. } => (kh * 3 + kw) * 16 + ci,
        InKind::Planar { .. } => (ci * 3 + kh) * 3 + kw,
    }
}

/// Packs a dense `[16][c][3][3]` weight into the forward's `[k][co]`.
pub(crate) fn pack_fwd(w: &[f32], kind: InKind, c: usize) -> Vec<f32> {
    let mut p = vec![0.0; 9 * c * 16];
    for co in 0..16 {
        for ci in 0..c {
            for kh in 0..3 {
                for kw in 0..3 {
                    p[k_index(kind, ci, kh, kw) * 16 + co] = w[((co * c + ci) * 3 + kh) * 3 + kw];
                }
            }
        }
    }
    p
}

/// Unpacks a weight gradient `[k][co]` into candle's `[16][c][3][3]`, adding to `dst`.
pub(crate) fn unpack_dw_into(dwp: &[f32], kind: InKind, c: usize, dst: &mut [f32]) {
    for co in 0..16 {
        for ci in 0..c {
            for kh in 0..3 {
                for kw in 0..3 {
                    dst[((co * c + ci) * 3 + kh) * 3 + kw] +=
                        dwp[k_index(kind, ci, kh, kw) * 16 + co];
                }
            }
        }
    }
}

/// Packs a dense `[16][16][3][3]` weight for the input gradient: `[(kh·3+kw)·16+co][ci]`.
pub(crate) fn pack_dx(w: &[f32]) -> Vec<f32> {
    let mut p = vec![0.0; 9 * 256];
    for co in 0..16 {
        for ci in 0..16 {
            for kh in 0..3 {
                for kw in 0..3 {
                    p[((kh * 3 + kw) * 16 + co) * 16 + ci] = w[((co * 16 + ci) * 3 + kh) * 3 + kw];
                }
            }
        }
    }
    p
}

/// A gradient (or activation) of one sample in logical `[c=16][h][w]` with strides.
#[derive(Clone, Copy)]
pub(crate) struct Plane<'a> {
    pub data: &'a [f32],
    pub off: usize,
    pub sc: usize,
    pub sh: usize,
    pub sw: usize,
}

/// Writes the zero-bordered NHWC buffer `dyp` (`g.padded_len()` floats) from the output
/// gradient `dy`, multiplied by `y > 0` when the ReLU's output `y` is given.
pub(crate) fn fill_padded(dyp: &mut [f32], g: Geom, dy: Plane<'_>, y: Option<Plane<'_>>) {
    let owp = g.ow + 2;
    dyp[..owp * 16].fill(0.0);
    dyp[(g.oh + 1) * owp * 16..].fill(0.0);
    for oh in 0..g.oh {
        let row = &mut dyp[(oh + 1) * owp * 16..(oh + 2) * owp * 16];
        row[..16].fill(0.0);
        row[(owp - 1) * 16..].fill(0.0);
        let row = &mut row[16..(owp - 1) * 16];
        if dy.sc == 1 && dy.sw == 16 && y.is_none_or(|y| y.sc == 1 && y.sw == 16) {
            let s = &dy.data[dy.off + oh * dy.sh..][..g.ow * 16];
            match y {
                None => row.copy_from_slice(s),
                Some(y) => {
                    let m = &y.data[y.off + oh * y.sh..][..g.ow * 16];
                    for ((d, &s), &m) in row.iter_mut().zip(s).zip(m) {
                        *d = if m > 0.0 { s } else { 0.0 };
                    }
                }
            }
        } else {
            for c in 0..16 {
                for ow in 0..g.ow {
                    let v = dy.data[dy.off + c * dy.sc + oh * dy.sh + ow * dy.sw];
                    let keep =
                        y.is_none_or(|y| y.data[y.off + c * y.sc + oh * y.sh + ow * y.sw] > 0.0);
                    row[ow * 16 + c] = if keep { v } else { 0.0 };
                }
            }
        }
    }
}

/// Input gradient for any channel count, scalar: from the zero-bordered `dyp` and the dense
/// weight `[16][c][3][3]`, writes `dx[ci][ih][iw]` at `out[ci·sc + ih·sh + iw·sw]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn dx_scalar(
    g: Geom,
    c: usize,
    dyp: &[f32],
    w: &[f32],
    out: *mut f32,
    sc: usize,
    sh: usize,
    sw: usize,
) {
    let owp = g.ow + 2;
    for ih in 0..g.h {
        let a = ih / 2;
        let rows: &[(usize, usize)] = if ih % 2 == 0 {
            &[(0, a + 1), (2, a)]
        } else {
            &[(1, a + 1)]
        };
        for iw in 0..g.w {
            let b = iw / 2;
            let cols: &[(usize, usize)] = if iw % 2 == 0 {
                &[(0, b + 1), (2, b)]
            } else {
                &[(1, b + 1)]
            };
            for ci in 0..c {
                let mut s = 0.0;
                for &(kh, ohp) in rows {
                    for &(kw, owq) in cols {
                        let d = &dyp[(ohp * owp + owq) * 16..][..16];
                        for (co, &dv) in d.iter().enumerate() {
                            s += dv * w[((co * c + ci) * 3 + kh) * 3 + kw];
                        }
                    }
                }
                // SAFETY: the caller sized `out` for c × h × w with these strides.
                unsafe { *out.add(ci * sc + ih * sh + iw * sw) = s };
            }
        }
    }
}
