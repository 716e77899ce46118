//! The renderer eight pixels at a time (AVX2), chosen at run time where the CPU has it.
//!
//! Every lane performs the scalar code's IEEE operations in the same order (no fused
//! multiply-adds; `clamp`, `min` and `max` with Rust's NaN rules; divisions kept as
//! divisions), and branches become selects between values the scalar code would have
//! computed, so each pixel's bytes are the scalar path's (`tests.rs` compares them pixel for
//! pixel, `vehicle/tests/sim_bytes.rs` pins them). The road projection walks the polyline
//! for all lanes at once until none moves.

use std::arch::x86_64::*;

use super::{Camera, FIELDS, Frame, MAX_HILL_RAD, RayLanes, Scene, Verge, ground_rgb};
use crate::Image;
use crate::sim::noise::{TABLE, TABLE_MASK, TABLE_N, seed_offset};
use crate::sim::road::{SEG_FLOATS, SPACING_M};
use lanes::*;

mod lanes;

/// Whether this CPU can run [`render`].
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx2")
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

/// [`crate::sim::road::Road::project_fast`] of the `gmask` lanes, and the per-segment values
/// the shading reads.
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
fn project(sc: &Scene, x: F, y: F, gmask: F) -> Projected {
    let road = &*sc.road;
    let segs = road.packed_segments();
    let g = road.grid_parts();
    let (zero, one, izero) = (splat(0.0), splat(1.0), isplat(0));
    let last = isplat((segs.len() / SEG_FLOATS) as i32 - 1);
    // The grid's cell (1 m: the scalar code's `* (1.0 / CELL_M)` is exact), in bounds.
    let cx = floor(sub(x, splat(g.x0)));
    let cy = floor(sub(y, splat(g.y0)));
    let inside = |c: I, n: usize| and(igt(c, isplat(-1)), igt(isplat(n as i32), c));
    let inb = and(gmask, and(inside(cx, g.nx), inside(cy, g.ny)));
    let cell = iadd(I(_mm256_mullo_epi32(cy.0, isplat(g.nx as i32).0)), cx);
    // SAFETY: the lanes in bounds index a cell; the others are not read.
    let seed = unsafe { gather_u32(g.cells, cell, inb) };
    let valid = and(
        inb,
        not(F(_mm256_castsi256_ps(_mm256_cmpeq_epi32(
            seed.0,
            isplat(-1).0,
        )))),
    );
    // Every lane's segment is below `last + 1` from here on (0 where not valid), so every
    // gather below stays within the packed segments.
    let mut i = isel(valid, I(_mm256_min_epi32(seed.0, last.0)), izero);
    let field = |i: I, k: usize| {
        // SAFETY: i <= last and k < SEG_FLOATS, so the index is within `segs`.
        unsafe { gather(segs, imul(i, SEG_FLOATS as u32), k) }
    };
    let along = |i: I| {
        let a = add(
            mul(sub(x, field(i, 0)), field(i, 2)),
            mul(sub(y, field(i, 1)), field(i, 3)),
        );
        (a, field(i, 4))
    };
    // Road::walk: forward while beyond the segment's end, backward while before its start.
    let (mut a, mut len) = along(i);
    let mut fwd = and(valid, gt(a, len));
    let mut back = andnot(fwd, and(valid, lt(a, zero)));
    loop {
        fwd = and(fwd, and(igt(last, i), gt(a, len)));
        back = and(back, and(igt(i, izero), lt(a, zero)));
        if !any(or(fwd, back)) {
            break;
        }
        i = iadd(isub(i, mask_i(fwd)), mask_i(back));
        (a, len) = along(i);
    }
    // Road::on_segment.
    let (gx, gy, ux, uy) = (field(i, 0), field(i, 1), field(i, 2), field(i, 3));
    let (len, inv_len, kappa) = (field(i, 4), field(i, 5), field(i, 8));
    let (dx, dy) = (sub(x, gx), sub(y, gy));
    let along = add(mul(dx, ux), mul(dy, uy));
    let t = sel(lt(along, zero), zero, along);
    let t = sel(gt(t, len), len, t);
    let cross = sub(mul(ux, dy), mul(uy, dx));
    let (ex, ey) = (sub(dx, mul(t, ux)), sub(dy, mul(t, uy)));
    let d = F(_mm256_sqrt_ps(add(mul(ex, ex), mul(ey, ey)).0));
    let lat = sel(eq(t, along), neg(cross), sel(gt(cross, zero), neg(d), d));
    let stretch = fmax(add(one, mul(lat, kappa)), splat(0.1));
    let half = mul(splat(0.5), len);
    let f = clamp(
        mul(add(half, div(sub(along, half), stretch)), inv_len),
        0.0,
        1.0,
    );
    let seg = cvt(i);
    let s = add(splat(road.s0()), mul(add(seg, f), splat(SPACING_M)));
    // SAFETY: i + 1 <= segments, the last index of the per-sample tables.
    let per_sample = |t: &[f32], k: usize| unsafe { gather(t, i, k) };
    Projected {
        valid,
        lat,
        s,
        seg,
        dir_x: ux,
        dir_y: uy,
        wob0: per_sample(&sc.wobble, 0),
        wob1: per_sample(&sc.wobble, 1),
        worn0: per_sample(&sc.worn, 0),
        worn1: per_sample(&sc.worn, 1),
    }
}

/// The ground's colours of pixels `k..k + 8` ([`Scene::ground`]), `gmask` the ground lanes.
#[inline]
#[target_feature(enable = "avx2")]
fn ground(sc: &Scene, l: &RayLanes, k: usize, fr: &Frame, gmask: F) -> C {
    let (zero, one) = (splat(0.0), splat(1.0));
    let (sy, cy) = (splat(fr.sy), splat(fr.cy));
    let (fwd, left) = (load(&l.fwd, k), load(&l.left, k));
    let wx = sub(add(splat(fr.x), mul(fwd, cy)), mul(left, sy));
    let wy = add(add(splat(fr.y), mul(fwd, sy)), mul(left, cy));
    let inv_foot = load(&l.inv_foot, k);
    let p = project(sc, wx, wy, gmask);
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
    let neg_wx = neg(wx);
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
            let smask = not(gmask);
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
