//! Eight-lane `f32` and `i32` values (AVX2) and the operations the renderer needs, each a
//! single IEEE operation per lane or a scalar function's exact lane-wise equivalent.

use std::arch::x86_64::*;

use crate::sim::weather::Rgb;

/// Eight `f32` lanes; comparisons give masks (all bits set where true) of the same type.
#[derive(Clone, Copy)]
pub(super) struct F(pub(super) __m256);

/// Eight `i32` lanes.
#[derive(Clone, Copy)]
pub(super) struct I(pub(super) __m256i);

/// A colour per lane.
pub(super) type C = [F; 3];

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn splat(v: f32) -> F {
    F(_mm256_set1_ps(v))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn splat3(c: Rgb) -> C {
    [splat(c[0]), splat(c[1]), splat(c[2])]
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn load(s: &[f32], k: usize) -> F {
    let s = &s[k..k + 8];
    // SAFETY: the slice holds eight floats.
    F(unsafe { _mm256_loadu_ps(s.as_ptr()) })
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn store(v: F) -> [f32; 8] {
    let mut out = [0.0; 8];
    // SAFETY: `out` holds eight floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), v.0) };
    out
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn add(a: F, b: F) -> F {
    F(_mm256_add_ps(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn sub(a: F, b: F) -> F {
    F(_mm256_sub_ps(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn mul(a: F, b: F) -> F {
    F(_mm256_mul_ps(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn div(a: F, b: F) -> F {
    F(_mm256_div_ps(a.0, b.0))
}

/// `a < b` (false where either is NaN, as in Rust).
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn lt(a: F, b: F) -> F {
    F(_mm256_cmp_ps::<_CMP_LT_OQ>(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn gt(a: F, b: F) -> F {
    F(_mm256_cmp_ps::<_CMP_GT_OQ>(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn ge(a: F, b: F) -> F {
    F(_mm256_cmp_ps::<_CMP_GE_OQ>(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn and(a: F, b: F) -> F {
    F(_mm256_and_ps(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn or(a: F, b: F) -> F {
    F(_mm256_or_ps(a.0, b.0))
}

/// `!m & a`.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn andnot(m: F, a: F) -> F {
    F(_mm256_andnot_ps(m.0, a.0))
}

/// `m ? a : b` per lane.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn sel(m: F, a: F, b: F) -> F {
    F(_mm256_blendv_ps(b.0, a.0, m.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn sel3(m: F, a: C, b: C) -> C {
    [sel(m, a[0], b[0]), sel(m, a[1], b[1]), sel(m, a[2], b[2])]
}

/// One bit per lane of a mask.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn bits(m: F) -> i32 {
    _mm256_movemask_ps(m.0)
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn any(m: F) -> bool {
    bits(m) != 0
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn abs(a: F) -> F {
    F(_mm256_and_ps(
        a.0,
        _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff)),
    ))
}

/// `f32::clamp`: `if x < lo { lo }`, then `if x > hi { hi }` (NaN stays NaN).
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn clamp(x: F, lo: f32, hi: f32) -> F {
    let (l, h) = (splat(lo), splat(hi));
    let x = sel(lt(x, l), l, x);
    sel(gt(x, h), h, x)
}

/// `f32::max` as LLVM lowers it on x86-64 (`maxss b, a`, then `b` where `a` is NaN).
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn fmax(a: F, b: F) -> F {
    let m = F(_mm256_max_ps(b.0, a.0));
    sel(F(_mm256_cmp_ps::<_CMP_UNORD_Q>(a.0, a.0)), b, m)
}

/// `f32::min`, as [`fmax`].
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn fmin(a: F, b: F) -> F {
    let m = F(_mm256_min_ps(b.0, a.0));
    sel(F(_mm256_cmp_ps::<_CMP_UNORD_Q>(a.0, a.0)), b, m)
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn mix3(a: C, b: C, t: F) -> C {
    [
        add(a[0], mul(sub(b[0], a[0]), t)),
        add(a[1], mul(sub(b[1], a[1]), t)),
        add(a[2], mul(sub(b[2], a[2]), t)),
    ]
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn isplat(v: i32) -> I {
    I(_mm256_set1_epi32(v))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn iadd(a: I, b: I) -> I {
    I(_mm256_add_epi32(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn iand(a: I, b: I) -> I {
    I(_mm256_and_si256(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn ixor(a: I, b: I) -> I {
    I(_mm256_xor_si256(a.0, b.0))
}

/// Wrapping `u32` multiplication.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn imul(a: I, b: u32) -> I {
    I(_mm256_mullo_epi32(a.0, _mm256_set1_epi32(b as i32)))
}

/// `i32 as f32`.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn cvt(a: I) -> F {
    F(_mm256_cvtepi32_ps(a.0))
}

/// [`crate::sim::noise::fast_floor`].
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn floor(x: F) -> I {
    let t = _mm256_castps_si256(_mm256_add_ps(x.0, _mm256_set1_ps(12_582_912.0)));
    let r = I(_mm256_sub_epi32(t, _mm256_set1_epi32(0x4b40_0000)));
    // `r - (r as f32 > x) as i32`: the mask is -1 where true.
    iadd(r, I(_mm256_castps_si256(gt(cvt(r), x).0)))
}

/// [`crate::sim::noise::hash2`].
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn hash2(ix: I, iy: I, seed: u32) -> I {
    let mut h = ixor(
        ixor(imul(ix, 0x8da6_b343), imul(iy, 0xd816_3841)),
        isplat(seed.wrapping_mul(0xcb1a_b31f) as i32),
    );
    h = ixor(h, I(_mm256_srli_epi32::<15>(h.0)));
    h = imul(h, 0x2c1b_3c6d);
    h = ixor(h, I(_mm256_srli_epi32::<12>(h.0)));
    h = imul(h, 0x297a_2d39);
    ixor(h, I(_mm256_srli_epi32::<15>(h.0)))
}

/// `h % 5` for `u32` lanes (the quotient by multiplication with `2^34 / 5`, rounded up).
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn mod5(h: I) -> I {
    let m = _mm256_set1_epi32(0xcccc_cccd_u32 as i32);
    let even = _mm256_srli_epi64::<34>(_mm256_mul_epu32(h.0, m));
    let odd = _mm256_srli_epi64::<34>(_mm256_mul_epu32(_mm256_srli_epi64::<32>(h.0), m));
    let q = _mm256_blend_epi32::<0b1010_1010>(even, _mm256_slli_epi64::<32>(odd));
    I(_mm256_sub_epi32(
        h.0,
        _mm256_mullo_epi32(q, _mm256_set1_epi32(5)),
    ))
}

/// `a == b` (false where either is NaN).
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn eq(a: F, b: F) -> F {
    F(_mm256_cmp_ps::<_CMP_EQ_OQ>(a.0, b.0))
}

/// `-a` (the sign flipped, as Rust's negation).
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn neg(a: F) -> F {
    F(_mm256_xor_ps(a.0, _mm256_set1_ps(-0.0)))
}

/// `!m`.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn not(m: F) -> F {
    F(_mm256_xor_ps(
        m.0,
        _mm256_castsi256_ps(_mm256_set1_epi32(-1)),
    ))
}

#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn isub(a: I, b: I) -> I {
    I(_mm256_sub_epi32(a.0, b.0))
}

/// Signed `a > b` as a float mask.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn igt(a: I, b: I) -> F {
    F(_mm256_castsi256_ps(_mm256_cmpgt_epi32(a.0, b.0)))
}

/// `m ? a : b` per `i32` lane.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn isel(m: F, a: I, b: I) -> I {
    I(_mm256_castps_si256(_mm256_blendv_ps(
        _mm256_castsi256_ps(b.0),
        _mm256_castsi256_ps(a.0),
        m.0,
    )))
}

/// A mask's lanes as `i32` (-1 where set, 0 elsewhere).
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn mask_i(m: F) -> I {
    I(_mm256_castps_si256(m.0))
}

/// `t[idx[j] * stride + offset]` per lane.
///
/// # Safety
/// Every such index must be within `t`.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn gather(t: &[f32], idx: I, offset: usize) -> F {
    debug_assert!(offset <= t.len());
    // SAFETY: the caller keeps every index within `t`.
    unsafe { F(_mm256_i32gather_ps::<4>(t.as_ptr().add(offset), idx.0)) }
}

/// `t[idx[j]]` where `m` is set, `u32::MAX` elsewhere (those lanes are not read).
///
/// # Safety
/// Every index of a set lane must be within `t`.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn gather_u32(t: &[u32], idx: I, m: F) -> I {
    // SAFETY: the caller keeps the indices of the set lanes within `t`.
    unsafe {
        I(_mm256_mask_i32gather_epi32::<4>(
            _mm256_set1_epi32(-1),
            t.as_ptr().cast(),
            idx.0,
            _mm256_castps_si256(m.0),
        ))
    }
}
