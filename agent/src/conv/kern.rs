//! The convolution kernels for one sample, for a 16-lane vector type (`simd.rs`): forward,
//! weight gradient and input gradient of a 3×3, stride-2, unpadded convolution with 16 output
//! channels. Activations are NHWC with the 16 channels of a pixel in one vector; the input of
//! the first layer may instead be planar (NCHW, unit stride along a row), read in place.
//!
//! The kernels are written once, in the macro `kernels!`, and instantiated in the modules
//! [`avx512`], [`avx2`] and [`portable`] with that vector type and every function compiled with
//! its `#[target_feature]`, so all of it inlines into straight vector code. Pointers are raw: the callers in `op.rs` and
//! `stack.rs` check every shape before calling, and each function says what it reads/writes.

/// Where and how `dx_sample` writes its result.
#[derive(Clone, Copy, Debug)]
pub(crate) struct DxOut {
    /// Pixel (0, 0), channel 0.
    pub ptr: *mut f32,
    /// Row stride (floats).
    pub rs: usize,
    /// Pixel stride (floats).
    pub ps: usize,
    /// Channels written per pixel (≤ 16).
    pub c: usize,
    /// Initial value per channel (16 floats), else zero.
    pub bias: Option<*const f32>,
    /// Multiply by `mask > 0` (NHWC `[h][w][16]`), else not.
    pub mask: Option<*const f32>,
}

impl DxOut {
    /// Plain NHWC16 output of row stride `rs`.
    pub(crate) fn nhwc16(ptr: *mut f32, rs: usize, mask: Option<*const f32>) -> Self {
        DxOut {
            ptr,
            rs,
            ps: 16,
            c: 16,
            bias: None,
            mask,
        }
    }
}

/// Calls `$body` with the const `$P` set to the runtime value `$len` (1..=16).
macro_rules! by_len {
    ($len:expr, |$P:ident| $body:expr) => {
        match $len {
            1 => {
                const $P: usize = 1;
                $body
            }
            2 => {
                const $P: usize = 2;
                $body
            }
            3 => {
                const $P: usize = 3;
                $body
            }
            4 => {
                const $P: usize = 4;
                $body
            }
            5 => {
                const $P: usize = 5;
                $body
            }
            6 => {
                const $P: usize = 6;
                $body
            }
            7 => {
                const $P: usize = 7;
                $body
            }
            8 => {
                const $P: usize = 8;
                $body
            }
            9 => {
                const $P: usize = 9;
                $body
            }
            10 => {
                const $P: usize = 10;
                $body
            }
            11 => {
                const $P: usize = 11;
                $body
            }
            12 => {
                const $P: usize = 12;
                $body
            }
            13 => {
                const $P: usize = 13;
                $body
            }
            14 => {
                const $P: usize = 14;
                $body
            }
            15 => {
                const $P: usize = 15;
                $body
            }
            16 => {
                const $P: usize = 16;
                $body
            }
            _ => unreachable!("block length out of range"),
        }
    };
}

/// How one sample's input is laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum InKind {
    /// NHWC with exactly 16 channels: channel stride 1, pixel stride 16, row stride `sh`.
    Nhwc16 { sh: usize },
    /// Planar: `c` channels of stride `sc`, rows of stride `sh`, unit stride along a row.
    Planar { c: usize, sc: usize, sh: usize },
}

impl InKind {
    /// Number of packed weight rows (`9 * c_in`).
    pub(crate) fn k(self) -> usize {
        match self {
            InKind::Nhwc16 { .. } => 144,
            InKind::Planar { c, .. } => 9 * c,
        }
    }
}

/// Spatial geometry of one layer: input `h × w`, output `oh × ow`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Geom {
    pub h: usize,
    pub w: usize,
    pub oh: usize,
    pub ow: usize,
}

impl Geom {
    pub(crate) fn new(h: usize, w: usize) -> Self {
        Geom {
            h,
            w,
            oh: (h - 3) / 2 + 1,
            ow: (w - 3) / 2 + 1,
        }
    }
    /// Floats in the zero-bordered NHWC gradient buffer `(oh+2) × (ow+2) × 16`.
    pub(crate) fn padded_len(&self) -> usize {
        (self.oh + 2) * (self.ow + 2) * 16
    }
}

/// Defines the kernels for vector type `$V` with blocks of up to `$pmax` pixels, every function
/// compiled with target feature `$feat` when given.
macro_rules! kernels {
    ($V:ty, $pmax:expr $(, $feat:literal)?) => {

use super::{DxOut, Geom, InKind};
type V = $V;
/// The largest block of pixels computed at once (accumulators in registers).
const PMAX: usize = $pmax;

// ---------------------------------------------------------------- forward

/// `P` output pixels of one row, NHWC16 input. `x` points at input (2·oh, 2·ow0, 0); `wp` is
/// packed `[(kh·3+kw)·16+ci][co]`; writes `P` pixels of 16 floats at `out` (stride 16).
$( #[target_feature(enable = $feat)] )?
#[inline]
unsafe fn fwd_nhwc16_blk<const P: usize>(
    x: *const f32,
    sh: usize,
    wp: *const f32,
    bias: V,
    out: *mut f32,
    relu: bool,
) {
    unsafe {
        let mut acc = [bias; P];
        for kh in 0..3 {
            let r = x.add(kh * sh);
            for kw in 0..3 {
                let wk = wp.add((kh * 3 + kw) * 256);
                let rk = r.add(kw * 16);
                for ci in 0..16 {
                    let wv = V::load(wk.add(ci * 16));
                    for (p, a) in acc.iter_mut().enumerate() {
                        *a = V::fma(V::splat(*rk.add(p * 32 + ci)), wv, *a);
                    }
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            let v = if relu { a.relu() } else { *a };
            v.store(out.add(p * 16));
        }
    }
}

/// `P` output pixels of one row, planar input. `x` points at input (ci 0, 2·oh, 2·ow0); `wp`
/// is packed `[(ci·3+kh)·3+kw][co]`.
$( #[target_feature(enable = $feat)] )?
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn fwd_planar_blk<const P: usize>(
    x: *const f32,
    c: usize,
    sc: usize,
    sh: usize,
    wp: *const f32,
    bias: V,
    out: *mut f32,
    relu: bool,
) {
    unsafe {
        let mut acc = [bias; P];
        for ci in 0..c {
            for kh in 0..3 {
                let r = x.add(ci * sc + kh * sh);
                for kw in 0..3 {
                    let wv = V::load(wp.add(((ci * 3 + kh) * 3 + kw) * 16));
                    for (p, a) in acc.iter_mut().enumerate() {
                        *a = V::fma(V::splat(*r.add(2 * p + kw)), wv, *a);
                    }
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            let v = if relu { a.relu() } else { *a };
            v.store(out.add(p * 16));
        }
    }
}

/// Forward of one sample: reads the input at `x` (layout `kind`), writes the NHWC output
/// `[oh][ow][16]` at `out`, with bias and optionally the ReLU.
$( #[target_feature(enable = $feat)] )?
#[inline]
#[allow(clippy::too_many_arguments)]
pub unsafe fn fwd_sample(
    x: *const f32,
    kind: InKind,
    g: Geom,
    wp: *const f32,
    bias: *const f32,
    out: *mut f32,
    relu: bool,
) {
    unsafe {
        let b = V::load(bias);
        for oh in 0..g.oh {
            let nb = g.ow.div_ceil(PMAX);
            let mut ow0 = 0;
            for bi in 0..nb {
                let len = (g.ow - ow0).div_ceil(nb - bi);
                let o = out.add((oh * g.ow + ow0) * 16);
                match kind {
                    InKind::Nhwc16 { sh } => {
                        let xr = x.add(2 * oh * sh + 2 * ow0 * 16);
                        by_len!(len, |P| fwd_nhwc16_blk::<P>(xr, sh, wp, b, o, relu))
                    }
                    InKind::Planar { c, sc, sh } => {
                        let xr = x.add(2 * oh * sh + 2 * ow0);
                        by_len!(len, |P| fwd_planar_blk::<P>(xr, c, sc, sh, wp, b, o, relu))
                    }
                }
                ow0 += len;
            }
        }
    }
}

// ---------------------------------------------------------------- weight gradient

/// Accumulates one sample's weight and bias gradients: `dw[k][co] += Σ x_patch[k] · dy[co]`
/// (same packed `k` order as the forward's weights) and `db[co] += Σ dy[co]`. `dyp` is the
/// zero-bordered, already ReLU-masked NHWC output gradient `[(oh+2)][(ow+2)][16]`.
$( #[target_feature(enable = $feat)] )?
#[inline]
pub unsafe fn dw_sample(
    x: *const f32,
    kind: InKind,
    g: Geom,
    dyp: *const f32,
    dw: *mut f32,
    db: *mut f32,
) {
    unsafe {
        let owp = g.ow + 2;
        let dy_row = |oh: usize| dyp.add(((oh + 1) * owp + 1) * 16);
        // bias
        let mut sb = [V::zero(); 4];
        for oh in 0..g.oh {
            let d = dy_row(oh);
            let mut i = 0;
            while i + 4 <= g.ow {
                for (j, s) in sb.iter_mut().enumerate() {
                    *s = V::add(*s, V::load(d.add((i + j) * 16)));
                }
                i += 4;
            }
            while i < g.ow {
                sb[0] = V::add(sb[0], V::load(d.add(i * 16)));
                i += 1;
            }
        }
        let s = V::add(V::add(sb[0], sb[1]), V::add(sb[2], sb[3]));
        V::add(s, V::load(db)).store(db);

        match kind {
            InKind::Nhwc16 { sh } => {
                // row by row, so that the three input rows stay in L1; 16 accumulators (one
                // per input channel) per tap, flushed into dw after each row
                for oh in 0..g.oh {
                    let d = dy_row(oh);
                    for kh in 0..3 {
                        for kw in 0..3 {
                            let xr = x.add((2 * oh + kh) * sh + kw * 16);
                            let mut acc = [V::zero(); 16];
                            for ow in 0..g.ow {
                                let dyv = V::load(d.add(ow * 16));
                                let xp = xr.add(ow * 32);
                                for (ci, a) in acc.iter_mut().enumerate() {
                                    *a = V::fma(V::splat(*xp.add(ci)), dyv, *a);
                                }
                            }
                            let base = dw.add((kh * 3 + kw) * 256);
                            for (ci, a) in acc.iter().enumerate() {
                                let p = base.add(ci * 16);
                                V::add(*a, V::load(p)).store(p);
                            }
                        }
                    }
                }
            }
            InKind::Planar { c, sc, sh } => {
                let mut ci = 0;
                while ci < c {
                    if PMAX >= 16 && ci + 3 <= c {
                        dw_planar::<3, 27>(x.add(ci * sc), sc, sh, g, dyp, dw.add(ci * 9 * 16));
                        ci += 3;
                    } else {
                        dw_planar::<1, 9>(x.add(ci * sc), sc, sh, g, dyp, dw.add(ci * 9 * 16));
                        ci += 1;
                    }
                }
            }
        }
    }
}

/// Weight gradient of `CB` consecutive planar input channels (`K = 9·CB` accumulators, all
/// in registers): `dw[(ci·3+kh)·3+kw][co] += Σ x[ci][2oh+kh][2ow+kw] · dy[oh][ow][co]`.
$( #[target_feature(enable = $feat)] )?
#[inline]
unsafe fn dw_planar<const CB: usize, const K: usize>(
    x: *const f32,
    sc: usize,
    sh: usize,
    g: Geom,
    dyp: *const f32,
    dw: *mut f32,
) {
    unsafe {
        let owp = g.ow + 2;
        let mut acc = [V::zero(); K];
        for oh in 0..g.oh {
            let d = dyp.add(((oh + 1) * owp + 1) * 16);
            let r = x.add(2 * oh * sh);
            for ow in 0..g.ow {
                let dyv = V::load(d.add(ow * 16));
                let o = r.add(2 * ow);
                for c in 0..CB {
                    for kh in 0..3 {
                        let rr = o.add(c * sc + kh * sh);
                        for kw in 0..3 {
                            let k = (c * 3 + kh) * 3 + kw;
                            acc[k] = V::fma(V::splat(*rr.add(kw)), dyv, acc[k]);
                        }
                    }
                }
            }
        }
        for (k, a) in acc.iter().enumerate() {
            let p = dw.add(k * 16);
            V::add(*a, V::load(p)).store(p);
        }
    }
}

// ---------------------------------------------------------------- input gradient

/// One kernel tap of the input gradient: `acc[p] += Σ_co d[p·16 + co] · wk[co]`.
$( #[target_feature(enable = $feat)] )?
#[inline]
unsafe fn dx_tap<const P: usize>(acc: &mut [V; P], d: *const f32, wk: *const f32) {
    unsafe {
        for co in 0..16 {
            let wv = V::load(wk.add(co * 16));
            for (p, a) in acc.iter_mut().enumerate() {
                *a = V::fma(V::splat(*d.add(p * 16 + co)), wv, *a);
            }
        }
    }
}

/// `P` input pixels of one row and one column parity: `dyp` zero-bordered output gradient,
/// `owp` its padded width; `taps` the (kh, padded output row) pairs of this input row; the
/// first input column is `2·j0 + par`. `wt` is packed `[(kh·3+kw)·16+co][ci]`. Writes `P`
/// pixels at `o.ptr` (every other pixel: stride `2·o.ps`), masked by `o.mask` (stride 32).
$( #[target_feature(enable = $feat)] )?
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn dx_blk<const P: usize>(
    dyp: *const f32,
    owp: usize,
    taps: &[(usize, usize)],
    par: usize,
    j0: usize,
    wt: *const f32,
    o: DxOut,
) {
    unsafe {
        let init = match o.bias {
            Some(b) => V::load(b),
            None => V::zero(),
        };
        let mut acc = [init; P];
        for &(kh, ohp) in taps {
            if par == 0 {
                dx_tap::<P>(&mut acc, dyp.add((ohp * owp + j0 + 1) * 16), wt.add(kh * 3 * 256));
                dx_tap::<P>(&mut acc, dyp.add((ohp * owp + j0) * 16), wt.add((kh * 3 + 2) * 256));
            } else {
                dx_tap::<P>(&mut acc, dyp.add((ohp * owp + j0 + 1) * 16), wt.add((kh * 3 + 1) * 256));
            }
        }
        for (p, a) in acc.iter().enumerate() {
            let v = match o.mask {
                Some(m) => a.mask_pos(V::load(m.add(p * 32))),
                None => *a,
            };
            let dst = o.ptr.add(p * 2 * o.ps);
            if o.c == 16 {
                v.store(dst);
            } else {
                let mut t = [0.0f32; 16];
                v.store(t.as_mut_ptr());
                std::ptr::copy_nonoverlapping(t.as_ptr(), dst, o.c);
            }
        }
    }
}

/// Input gradient of one sample whose output gradient has 16 channels (equivalently: the
/// transposed convolution of `dyp`): from the zero-bordered `dyp`, writes pixel `(ih, iw)` of
/// the `g.h × g.w` result at `out.ptr + ih·out.rs + iw·out.ps` (`out.c` ≤ 16 channels),
/// starting from `out.bias` when given and multiplied by `y > 0` where `out.mask` (NHWC
/// `[h][w][16]` values of the layer below) is given — the ReLU backward, fused.
$( #[target_feature(enable = $feat)] )?
#[inline]
pub unsafe fn dx_sample(g: Geom, dyp: *const f32, wt: *const f32, out: DxOut) {
    unsafe {
        let owp = g.ow + 2;
        for ih in 0..g.h {
            let a = ih / 2;
            let taps_even = [(0usize, a + 1), (2usize, a)];
            let taps_odd = [(1usize, a + 1)];
            let taps: &[(usize, usize)] = if ih % 2 == 0 { &taps_even } else { &taps_odd };
            for par in 0..2 {
                let ncol = if par == 0 { g.w.div_ceil(2) } else { g.w / 2 };
                let nb = ncol.div_ceil(PMAX);
                let mut j0 = 0;
                for bi in 0..nb {
                    let len = (ncol - j0).div_ceil(nb - bi);
                    let iw = 2 * j0 + par;
                    let o = DxOut {
                        ptr: out.ptr.add(ih * out.rs + iw * out.ps),
                        mask: out.mask.map(|m| m.add((ih * g.w + iw) * 16)),
                        ..out
                    };
                    by_len!(len, |P| dx_blk::<P>(dyp, owp, taps, par, j0, wt, o));
                    j0 += len;
                }
            }
        }
    }
}
    };
}

/// AVX-512F kernels.
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512 {
    kernels!(super::super::simd::Avx512, 16, "avx512f");
}

/// AVX2 + FMA kernels.
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2 {
    kernels!(super::super::simd::Avx2, 6, "avx2,fma");
}

/// Portable kernels for the baseline target.
pub(crate) mod portable {
    kernels!(super::super::simd::Portable, 2);
}
