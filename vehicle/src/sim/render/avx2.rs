//! The renderer eight pixels at a time (AVX2), chosen at run time where the CPU has it.
//!
//! Every lane performs the scalar code's IEEE operations in the same order (no fused
//! multiply-adds; `clamp`, `min` and `max` with Rust's NaN rules; divisions kept as
//! divisions), and branches become selects between values the scalar code would have
//! computed, so each pixel's bytes are the scalar path's (`tests.rs` compares them pixel for
//! pixel, `vehicle/tests/sim_bytes.rs` pins them). The road projection stays scalar per lane
//! (its walk is a data-dependent loop); all the shading after it is vectorised.

use std::arch::x86_64::*;

use super::{Camera, FIELDS, Frame, MAX_HILL_RAD, RayLanes, Rgb, Scene, Verge, ground_rgb};
use crate::Image;
use crate::sim::noise::{TABLE, TABLE_MASK, TABLE_N, seed_offset};
use crate::sim::road::SPACING_M;

/// Whether this CPU can run [`render`].
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx2")
}

/// Eight `f32` lanes; comparisons give masks (all bits set where true) of the same type.
#[derive(Clone, Copy)]
struct F(__m256);

/// Eight `i32` lanes.
#[derive(Clone, Copy)]
struct I(__m256i);

/// A colour per lane.
type C = [F; 3];

#[inline]
#[target_feature(enable = "avx2")]
fn splat(v: f32) -> F {
    F(_mm256_set1_ps(v))
}

#[inline]
#[target_feature(enable = "avx2")]
fn splat3(c: Rgb) -> C {
    [splat(c[0]), splat(c[1]), splat(c[2])]
}

#[inline]
#[target_feature(enable = "avx2")]
fn load(s: &[f32], k: usize) -> F {
    let s = &s[k..k + 8];
    // SAFETY: the slice holds eight floats.
    F(unsafe { _mm256_loadu_ps(s.as_ptr()) })
}

#[inline]
#[target_feature(enable = "avx2")]
fn store(v: F) -> [f32; 8] {
    let mut out = [0.0; 8];
    // SAFETY: `out` holds eight floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), v.0) };
    out
}

#[inline]
#[target_feature(enable = "avx2")]
fn add(a: F, b: F) -> F {
    F(_mm256_add_ps(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn sub(a: F, b: F) -> F {
    F(_mm256_sub_ps(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn mul(a: F, b: F) -> F {
    F(_mm256_mul_ps(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn div(a: F, b: F) -> F {
    F(_mm256_div_ps(a.0, b.0))
}

/// `a < b` (false where either is NaN, as in Rust).
#[inline]
#[target_feature(enable = "avx2")]
fn lt(a: F, b: F) -> F {
    F(_mm256_cmp_ps::<_CMP_LT_OQ>(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn gt(a: F, b: F) -> F {
    F(_mm256_cmp_ps::<_CMP_GT_OQ>(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn ge(a: F, b: F) -> F {
    F(_mm256_cmp_ps::<_CMP_GE_OQ>(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn and(a: F, b: F) -> F {
    F(_mm256_and_ps(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn or(a: F, b: F) -> F {
    F(_mm256_or_ps(a.0, b.0))
}

/// `!m & a`.
#[inline]
#[target_feature(enable = "avx2")]
fn andnot(m: F, a: F) -> F {
    F(_mm256_andnot_ps(m.0, a.0))
}

/// `m ? a : b` per lane.
#[inline]
#[target_feature(enable = "avx2")]
fn sel(m: F, a: F, b: F) -> F {
    F(_mm256_blendv_ps(b.0, a.0, m.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn sel3(m: F, a: C, b: C) -> C {
    [sel(m, a[0], b[0]), sel(m, a[1], b[1]), sel(m, a[2], b[2])]
}

/// One bit per lane of a mask.
#[inline]
#[target_feature(enable = "avx2")]
fn bits(m: F) -> i32 {
    _mm256_movemask_ps(m.0)
}

#[inline]
#[target_feature(enable = "avx2")]
fn any(m: F) -> bool {
    bits(m) != 0
}

#[inline]
#[target_feature(enable = "avx2")]
fn abs(a: F) -> F {
    F(_mm256_and_ps(
        a.0,
        _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff)),
    ))
}

/// `f32::clamp`: `if x < lo { lo }`, then `if x > hi { hi }` (NaN stays NaN).
#[inline]
#[target_feature(enable = "avx2")]
fn clamp(x: F, lo: f32, hi: f32) -> F {
    let (l, h) = (splat(lo), splat(hi));
    let x = sel(lt(x, l), l, x);
    sel(gt(x, h), h, x)
}

/// `f32::max` as LLVM lowers it on x86-64 (`maxss b, a`, then `b` where `a` is NaN).
#[inline]
#[target_feature(enable = "avx2")]
fn fmax(a: F, b: F) -> F {
    let m = F(_mm256_max_ps(b.0, a.0));
    sel(F(_mm256_cmp_ps::<_CMP_UNORD_Q>(a.0, a.0)), b, m)
}

/// `f32::min`, as [`fmax`].
#[inline]
#[target_feature(enable = "avx2")]
fn fmin(a: F, b: F) -> F {
    let m = F(_mm256_min_ps(b.0, a.0));
    sel(F(_mm256_cmp_ps::<_CMP_UNORD_Q>(a.0, a.0)), b, m)
}

#[inline]
#[target_feature(enable = "avx2")]
fn mix3(a: C, b: C, t: F) -> C {
    [
        add(a[0], mul(sub(b[0], a[0]), t)),
        add(a[1], mul(sub(b[1], a[1]), t)),
        add(a[2], mul(sub(b[2], a[2]), t)),
    ]
}

#[inline]
#[target_feature(enable = "avx2")]
fn isplat(v: i32) -> I {
    I(_mm256_set1_epi32(v))
}

#[inline]
#[target_feature(enable = "avx2")]
fn iadd(a: I, b: I) -> I {
    I(_mm256_add_epi32(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn iand(a: I, b: I) -> I {
    I(_mm256_and_si256(a.0, b.0))
}

#[inline]
#[target_feature(enable = "avx2")]
fn ixor(a: I, b: I) -> I {
    I(_mm256_xor_si256(a.0, b.0))
}

/// Wrapping `u32` multiplication.
#[inline]
#[target_feature(enable = "avx2")]
fn imul(a: I, b: u32) -> I {
    I(_mm256_mullo_epi32(a.0, _mm256_set1_epi32(b as i32)))
}

/// `i32 as f32`.
#[inline]
#[target_feature(enable = "avx2")]
fn cvt(a: I) -> F {
    F(_mm256_cvtepi32_ps(a.0))
}

/// [`crate::sim::noise::fast_floor`].
#[inline]
#[target_feature(enable = "avx2")]
fn floor(x: F) -> I {
    let t = _mm256_castps_si256(_mm256_add_ps(x.0, _mm256_set1_ps(12_582_912.0)));
    let r = I(_mm256_sub_epi32(t, _mm256_set1_epi32(0x4b40_0000)));
    // `r - (r as f32 > x) as i32`: the mask is -1 where true.
    iadd(r, I(_mm256_castps_si256(gt(cvt(r), x).0)))
}

/// [`crate::sim::noise::hash2`].
#[inline]
#[target_feature(enable = "avx2")]
fn hash2(ix: I, iy: I, seed: u32) -> I {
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
fn mod5(h: I) -> I {
    let m = _mm256_set1_epi32(0xcccc_cccd_u32 as i32);
    let even = _mm256_srli_epi64::<34>(_mm256_mul_epu32(h.0, m));
    let odd = _mm256_srli_epi64::<34>(_mm256_mul_epu32(_mm256_srli_epi64::<32>(h.0), m));
    let q = _mm256_blend_epi32::<0b1010_1010>(even, _mm256_slli_epi64::<32>(odd));
    I(_mm256_sub_epi32(
        h.0,
        _mm256_mullo_epi32(q, _mm256_set1_epi32(5)),
    ))
}

/// [`crate::sim::noise::value2`].
#[inline]
#[target_feature(enable = "avx2")]
fn value2(x: F, y: F, seed: u32) -> F {
    let ix = floor(x);
    let iy = floor(y);
    let smooth = |t: F| mul(mul(t, t), sub(splat(3.0), mul(splat(2.0), t)));
    let fx = smooth(sub(x, cvt(ix)));
    let fy = smooth(sub(y, cvt(iy)));
    let (ox, oy) = seed_offset(seed);
    let mask = isplat(TABLE_MASK);
    let x0 = iand(iadd(ix, isplat(ox)), mask);
    let x1 = iand(iadd(ix, isplat(ox.wrapping_add(1))), mask);
    let r0 = I(_mm256_slli_epi32::<7>(iand(iadd(iy, isplat(oy)), mask).0));
    let r1 = I(_mm256_slli_epi32::<7>(
        iand(iadd(iy, isplat(oy.wrapping_add(1))), mask).0,
    ));
    debug_assert_eq!(TABLE_N, 1 << 7);
    let t = TABLE.as_ptr();
    // SAFETY: every index is below TABLE_N * TABLE_N (masked rows and columns).
    let (a, b, c, d) = unsafe {
        (
            F(_mm256_i32gather_ps::<4>(t, iadd(r0, x0).0)),
            F(_mm256_i32gather_ps::<4>(t, iadd(r0, x1).0)),
            F(_mm256_i32gather_ps::<4>(t, iadd(r1, x0).0)),
            F(_mm256_i32gather_ps::<4>(t, iadd(r1, x1).0)),
        )
    };
    let top = add(a, mul(sub(b, a), fx));
    let bottom = add(c, mul(sub(d, c), fx));
    add(top, mul(sub(bottom, top), fy))
}

/// [`super::coverage_inv`].
#[inline]
#[target_feature(enable = "avx2")]
fn coverage_inv(x: F, f: F, inv_f: F, a: F, b: F) -> F {
    let half = mul(splat(0.5), f);
    let lo = fmax(sub(x, half), a);
    let hi = fmin(add(x, half), b);
    clamp(mul(sub(hi, lo), inv_f), 0.0, 1.0)
}

/// [`super::dash_coverage`].
#[inline]
#[target_feature(enable = "avx2")]
fn dash_coverage(s: F, f: F, dash: f32, period: f32) -> F {
    let cum = |x: F| {
        let k = cvt(floor(div(x, splat(period))));
        add(
            mul(k, splat(dash)),
            clamp(sub(x, mul(k, splat(period))), 0.0, dash),
        )
    };
    let half = mul(splat(0.5), f);
    clamp(div(sub(cum(add(s, half)), cum(sub(s, half))), f), 0.0, 1.0)
}

/// [`super::octave`]; `need` marks the lanes whose value is used (none: skip the lookups).
#[inline]
#[target_feature(enable = "avx2")]
fn octave(x: F, y: F, lambda: f32, inv_foot: F, seed: u32, need: F) -> F {
    let zero = splat(0.0);
    let w = clamp(sub(mul(splat(lambda), inv_foot), splat(1.0)), 0.0, 1.0);
    let m = gt(w, zero);
    if !any(and(m, need)) {
        return zero;
    }
    let k = splat(1.0 / lambda);
    sel(m, mul(w, value2(mul(x, k), mul(y, k), seed)), zero)
}

/// The projection of each ground lane onto the road (scalar, [`crate::sim::road::Road::project_fast`])
/// and the per-segment values the shading reads.
struct Projected {
    /// Lanes with a projection.
    valid: F,
    lat: F,
    s: F,
    /// The segment index as `f32`.
    seg: F,
    dir_x: F,
    dir_y: F,
    wob0: F,
    wob1: F,
    worn0: F,
    worn1: F,
}

#[inline]
#[target_feature(enable = "avx2")]
fn project(sc: &Scene, wx: F, wy: F, lanes: i32) -> Projected {
    let (wx, wy) = (store(wx), store(wy));
    let mut v = [[0.0_f32; 8]; 10];
    for j in 0..8 {
        if lanes >> j & 1 == 0 {
            continue;
        }
        let Some(pr) = sc.road.project_fast([wx[j], wy[j]]) else {
            continue;
        };
        let i = pr.segment;
        let d = sc.road.segment_dir(i);
        let vals = [
            f32::from_bits(u32::MAX),
            pr.lateral_m,
            pr.s,
            i as f32,
            d[0],
            d[1],
            sc.wobble[i],
            sc.wobble[i + 1],
            sc.worn[i],
            sc.worn[i + 1],
        ];
        for (row, val) in v.iter_mut().zip(vals) {
            row[j] = val;
        }
    }
    let l = |r: usize| load(&v[r], 0);
    Projected {
        valid: l(0),
        lat: l(1),
        s: l(2),
        seg: l(3),
        dir_x: l(4),
        dir_y: l(5),
        wob0: l(6),
        wob1: l(7),
        worn0: l(8),
        worn1: l(9),
    }
}

/// The ground's colours of pixels `k..k + 8` ([`Scene::ground`]), `lanes` the ground lanes.
#[inline]
#[target_feature(enable = "avx2")]
fn ground(sc: &Scene, l: &RayLanes, k: usize, fr: &Frame, gmask: F) -> C {
    let (zero, one) = (splat(0.0), splat(1.0));
    let (sy, cy) = (splat(fr.sy), splat(fr.cy));
    let (fwd, left) = (load(&l.fwd, k), load(&l.left, k));
    let wx = sub(add(splat(fr.x), mul(fwd, cy)), mul(left, sy));
    let wy = add(add(splat(fr.y), mul(fwd, sy)), mul(left, cy));
    let inv_foot = load(&l.inv_foot, k);
    let p = project(sc, wx, wy, bits(gmask));
    let v = p.valid;
    let mut need_fields = andnot(v, gmask);
    if !any(v) {
        return fields(sc, wx, wy, inv_foot, need_fields);
    }
    let (foot_u, foot_v) = (load(&l.foot_u, k), load(&l.foot_v, k));
    let lat = p.lat;
    let cs = abs(add(mul(p.dir_x, cy), mul(p.dir_y, sy)));
    let sn = abs(sub(mul(p.dir_y, cy), mul(p.dir_x, sy)));
    let f_lat = add(mul(cs, foot_u), mul(sn, foot_v));
    let inv_f_lat = div(one, f_lat);
    let f_s = add(mul(cs, foot_v), mul(sn, foot_u));
    let f = clamp(
        sub(mul(sub(p.s, splat(sc.s0)), splat(1.0 / SPACING_M)), p.seg),
        0.0,
        1.0,
    );
    let wob = add(p.wob0, mul(sub(p.wob1, p.wob0), f));
    let (al, ar) = (add(splat(sc.asphalt.0), wob), sub(splat(sc.asphalt.1), wob));
    let a = coverage_inv(lat, f_lat, inv_f_lat, al, ar);
    let full = ge(a, one);
    let part = gt(a, zero);
    let need_asphalt = and(v, part);
    let need_out = andnot(full, v);
    let asphalt = if any(need_asphalt) {
        self::asphalt(sc, wx, wy, lat, inv_foot, need_asphalt)
    } else {
        [zero; 3]
    };
    // The roadside (shoulder, verge strip, fields) where the asphalt does not cover all.
    let sh = sc.shoulder_m;
    let edge_gap = sel(lt(lat, al), sub(al, lat), sub(lat, ar));
    let strip_f = add(f_lat, splat(0.4));
    let strip = coverage_inv(
        edge_gap,
        strip_f,
        div(one, strip_f),
        splat(-1.0),
        splat(sh + sc.verge_m),
    );
    let some_fields = lt(strip, one);
    need_fields = or(need_fields, and(need_out, some_fields));
    let field = if any(need_fields) {
        fields(sc, wx, wy, inv_foot, need_fields)
    } else {
        [zero; 3]
    };
    let mut out = [zero; 3];
    if any(need_out) {
        let mut c = sel3(some_fields, field, [zero; 3]);
        let some_strip = gt(strip, zero);
        let need = and(need_out, some_strip);
        if any(need) {
            let m = material(sc, sc.verge_kind, wx, wy, inv_foot, 0.85, need);
            c = sel3(some_strip, sel3(some_fields, mix3(c, m, strip), m), c);
        }
        if sh > 0.0 {
            let cov = coverage_inv(edge_gap, f_lat, inv_f_lat, splat(-1.0), splat(sh));
            let some = gt(cov, zero);
            let need = and(need_out, some);
            if any(need) {
                let m = material(sc, sc.shoulder_kind, wx, wy, inv_foot, 0.95, need);
                c = sel3(some, mix3(c, m, cov), c);
            }
        }
        out = c;
    }
    let mut c = sel3(full, asphalt, sel3(part, mix3(out, asphalt, a), out));
    for line in &sc.lines[..sc.n_lines] {
        let half = mul(splat(0.5), f_lat);
        let skip = or(
            lt(add(lat, half), splat(line.lo)),
            gt(sub(lat, half), splat(line.hi)),
        );
        let on = andnot(skip, v);
        if !any(on) {
            continue;
        }
        let mut cov = coverage_inv(lat, f_lat, inv_f_lat, splat(line.lo), splat(line.hi));
        if line.dashed {
            let dashes = sel(
                ge(f_s, splat(sc.dash_period_m)),
                splat(sc.dash_duty),
                dash_coverage(p.s, f_s, sc.dash_m, sc.dash_period_m),
            );
            cov = mul(cov, dashes);
        }
        if sc.wear > 0.0 {
            let m = and(gt(cov, zero), lt(f_s, splat(1.2)));
            if any(and(m, on)) {
                let w = add(p.worn0, mul(sub(p.worn1, p.worn0), f));
                let fade = fmin(sub(div(splat(1.2), f_s), one), one);
                let worn = mul(cov, sub(one, mul(mul(splat(sc.wear), w), fade)));
                cov = sel(m, worn, cov);
            }
        }
        c = sel3(and(on, gt(cov, zero)), mix3(c, splat3(line.rgb), cov), c);
    }
    sel3(v, c, field)
}

/// [`Scene::asphalt`].
#[inline]
#[target_feature(enable = "avx2")]
fn asphalt(sc: &Scene, wx: F, wy: F, lat: F, inv_foot: F, need: F) -> C {
    let sd = sc.seed ^ 0xa5;
    let n = add(
        mul(splat(0.6), octave(wx, wy, 0.3, inv_foot, sd, need)),
        mul(
            splat(0.5),
            octave(wx, wy, 4.0, inv_foot, sd.wrapping_add(2), need),
        ),
    );
    let one = splat(1.0);
    let d = mul(sub(abs(lat), splat(0.8)), splat(1.0 / 0.4));
    let b = fmax(sub(one, mul(d, d)), splat(0.0));
    let k = sub(
        add(one, mul(mul(n, splat(0.35)), splat(sc.asphalt_texture))),
        mul(mul(splat(0.07), b), b),
    );
    let (rgb, sheen) = (sc.asphalt_rgb, sc.wet_sheen);
    [
        add(mul(splat(rgb[0]), k), splat(sheen[0])),
        add(mul(splat(rgb[1]), k), splat(sheen[1])),
        add(mul(splat(rgb[2]), k), splat(sheen[2])),
    ]
}

/// [`Scene::material`].
#[inline]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn material(sc: &Scene, kind: Verge, wx: F, wy: F, inv_foot: F, tone: f32, need: F) -> C {
    let light = sc.atm.light;
    let (base, n, amp) = match kind {
        Verge::Grass => {
            let n = octave(wx, wy, 0.5, inv_foot, sc.seed ^ 0x31, need);
            let t = clamp(add(splat(0.5), n), 0.0, 1.0);
            let base = mix3(splat3([0.30, 0.46, 0.17]), splat3([0.40, 0.46, 0.20]), t);
            (base, n, 0.45)
        }
        Verge::Gravel => {
            let n = octave(wx, wy, 0.15, inv_foot, sc.seed ^ 0x32, need);
            (splat3(ground_rgb(kind)), n, 0.3)
        }
        Verge::Dirt => {
            let n = octave(wx, wy, 0.8, inv_foot, sc.seed ^ 0x33, need);
            (splat3(ground_rgb(kind)), n, 0.3)
        }
    };
    let k = mul(splat(tone), add(splat(1.0), mul(splat(amp), n)));
    [
        mul(mul(base[0], splat(light[0])), k),
        mul(mul(base[1], splat(light[1])), k),
        mul(mul(base[2], splat(light[2])), k),
    ]
}

/// [`Scene::fields`].
#[inline]
#[target_feature(enable = "avx2")]
fn fields(sc: &Scene, wx: F, wy: F, inv_foot: F, need: F) -> C {
    let (ca, sa) = (splat(sc.field_axes.0), splat(sc.field_axes.1));
    let thousand = splat(1000.0);
    let u = add(add(mul(wx, ca), mul(wy, sa)), thousand);
    let neg_wx = F(_mm256_xor_ps(wx.0, _mm256_set1_ps(-0.0)));
    let v = add(add(mul(neg_wx, sa), mul(wy, ca)), thousand);
    let cu = floor(mul(u, splat(1.0 / 70.0)));
    let cv = floor(mul(v, splat(1.0 / 45.0)));
    let h = hash2(cu, cv, sc.seed ^ 0x43);
    let byte = cvt(iand(I(_mm256_srli_epi32::<8>(h.0)), isplat(0xff)));
    let tone = add(splat(0.9), div(mul(splat(0.2), byte), splat(255.0)));
    let n = octave(wx, wy, 2.5, inv_foot, sc.seed ^ 0x41, need);
    let idx = mod5(h);
    let light = sc.atm.light;
    let k = mul(tone, add(splat(1.0), mul(splat(0.3), n)));
    let lit = |ch: usize| {
        let t: [f32; 8] = std::array::from_fn(|i| FIELDS[i.min(4)][ch] * light[ch]);
        // SAFETY: `t` holds eight floats.
        let t = unsafe { _mm256_loadu_ps(t.as_ptr()) };
        mul(F(_mm256_permutevar8x32_ps(t, idx.0)), k)
    };
    let mut c = [lit(0), lit(1), lit(2)];
    let edge = |w: F, cell: I, size: f32| {
        let size = splat(size);
        fmin(
            sub(w, mul(size, cvt(cell))),
            sub(mul(size, cvt(iadd(cell, isplat(1)))), w),
        )
    };
    let du = edge(u, cu, 70.0);
    let dv = edge(v, cv, 45.0);
    let hedge = coverage_inv(
        fmin(du, dv),
        div(splat(1.0), inv_foot),
        inv_foot,
        splat(-1.0),
        splat(1.0),
    );
    let m = gt(hedge, splat(0.0));
    if any(m) {
        c = sel3(m, mix3(c, splat3(sc.hedge_rgb), mul(hedge, splat(0.9))), c);
    }
    c
}

/// The sky of pixels `k..k + 8` ([`Scene::sky`]), `smask` the sky lanes.
#[inline]
#[target_feature(enable = "avx2")]
fn sky(sc: &Scene, cam: &Camera, k: usize, fr: &Frame, smask: F) -> C {
    let l = &cam.lanes;
    let atm = &sc.atm;
    let (sy, cy) = (splat(fr.sy), splat(fr.cy));
    let elev = load(&l.elev, k);
    let mut c = mix3(
        splat3(atm.sky_horizon),
        splat3(atm.sky_zenith),
        load(&l.sky_t, k),
    );
    let (az_cos, az_sin) = (load(&l.az_cos, k), load(&l.az_sin, k));
    let ca = sub(mul(cy, az_cos), mul(sy, az_sin));
    let sa = add(mul(sy, az_cos), mul(cy, az_sin));
    if atm.cloud_cover > 0.0 {
        let r = load(&l.cloud_r, k);
        let (px, py) = (mul(ca, r), mul(sa, r));
        let mut n = value2(px, py, sc.seed ^ 0x61);
        if cam.fine_clouds {
            let k = splat(2.7);
            let fine = value2(mul(px, k), mul(py, k), sc.seed ^ 0x62);
            n = add(mul(splat(0.6), n), mul(splat(0.4), fine));
        }
        let d = sub(
            add(splat(0.5), mul(splat(0.5), n)),
            splat(1.0 - atm.cloud_cover),
        );
        let cl = clamp(add(mul(d, splat(3.0)), splat(0.5)), 0.0, 1.0);
        c = mix3(c, splat3(atm.cloud), mul(cl, load(&l.cloud_k, k)));
    }
    let low = lt(elev, splat(MAX_HILL_RAD + cam.pixel_rad));
    if any(and(low, smask)) {
        let v1 = value2(mul(ca, splat(2.5)), mul(sa, splat(2.5)), sc.seed ^ 0x71);
        let v2 = value2(mul(ca, splat(14.0)), mul(sa, splat(14.0)), sc.seed ^ 0x72);
        let hill = add(
            add(
                splat(0.012),
                mul(splat(0.030), add(splat(0.5), mul(splat(0.5), v1))),
            ),
            mul(splat(0.012), v2),
        );
        let cov = clamp(
            add(div(sub(hill, elev), splat(cam.pixel_rad)), splat(0.5)),
            0.0,
            1.0,
        );
        let m = and(low, gt(cov, splat(0.0)));
        c = sel3(m, mix3(c, splat3(sc.tree_rgb), cov), c);
    }
    c
}

/// [`super::to_u8`] per lane, as `i32`.
#[inline]
#[target_feature(enable = "avx2")]
fn to_u8(c: F) -> [i32; 8] {
    let v = add(mul(c, splat(255.0)), splat(0.5));
    let zero = splat(0.0);
    let v = sel(gt(v, zero), v, zero);
    let top = splat(255.0);
    let v = sel(lt(v, top), v, top);
    let mut out = [0; 8];
    // SAFETY: `out` holds eight `i32`.
    unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), _mm256_cvttps_epi32(v.0)) };
    out
}

/// [`Scene::render`]'s every pixel, eight at a time (`img` has the camera's size); the last
/// `width × height mod 8` pixels go through the scalar path.
///
/// # Safety
/// The CPU must have AVX2 ([`available`]).
#[target_feature(enable = "avx2")]
pub(super) unsafe fn render(sc: &Scene, cam: &Camera, haze: &[f32], fr: &Frame, img: &mut Image) {
    let n = cam.width * cam.height;
    let full = n / 8 * 8;
    let l = &cam.lanes;
    let rain = sc.atm.rain > 0.0;
    let haze_rgb = splat3(sc.atm.haze);
    for k in (0..full).step_by(8) {
        let gmask = lt(load(&l.dist, k), splat(f32::INFINITY));
        let gbits = bits(gmask);
        let mut c = [splat(0.0); 3];
        if gbits != 0 {
            let surf = ground(sc, l, k, fr, gmask);
            c = mix3(haze_rgb, surf, load(haze, k));
        }
        if gbits != 0xff {
            let smask = F(_mm256_xor_ps(
                gmask.0,
                _mm256_castsi256_ps(_mm256_set1_epi32(-1)),
            ));
            c = sel3(gmask, c, sky(sc, cam, k, fr, smask));
        }
        if rain {
            let mut ch = [store(c[0]), store(c[1]), store(c[2])];
            let [r, g, b] = &mut ch;
            let lanes = r.iter_mut().zip(g.iter_mut()).zip(b.iter_mut());
            for (j, ((r, g), b)) in lanes.enumerate() {
                [*r, *g, *b] = sc.rain([*r, *g, *b], cam, k + j, fr);
            }
            c = [load(&ch[0], 0), load(&ch[1], 0), load(&ch[2], 0)];
        }
        let (r, g, b) = (to_u8(c[0]), to_u8(c[1]), to_u8(c[2]));
        let px = &mut img.data[3 * k..3 * k + 24];
        for j in 0..8 {
            px[3 * j] = r[j] as u8;
            px[3 * j + 1] = g[j] as u8;
            px[3 * j + 2] = b[j] as u8;
        }
    }
    let tail = cam.rays.iter().zip(haze).enumerate().skip(full);
    for (k, (ray, &h)) in tail {
        let c = sc.rain(sc.pixel(cam, ray, h, fr), cam, k, fr);
        let px = &mut img.data[3 * k..3 * k + 3];
        px[0] = super::to_u8(c[0]);
        px[1] = super::to_u8(c[1]);
        px[2] = super::to_u8(c[2]);
    }
}

#[cfg(test)]
mod tests;
