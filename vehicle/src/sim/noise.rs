//! Hash-based value noise for the renderer's textures: pure functions of position and seed
//! (no random-number state), so a frame depends on the seed and the pose only.
//!
//! The lattice values come from a 128 × 128 table of hashes built at compile time (four
//! loads are much cheaper than four hashes per sample); a seed selects an offset into it.

/// Mix a 64-bit seed with a stream tag into a new seed (splitmix64 finaliser).
pub fn mix64(seed: u64, tag: u64) -> u64 {
    let mut z = seed ^ tag.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A 32-bit hash of a lattice point and a seed.
#[inline(always)]
pub const fn hash2(ix: i32, iy: i32, seed: u32) -> u32 {
    let mut h = (ix as u32).wrapping_mul(0x8da6_b343)
        ^ (iy as u32).wrapping_mul(0xd816_3841)
        ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    h
}

/// A hash mapped to [-1, 1).
#[inline(always)]
pub fn hash_signed(ix: i32, iy: i32, seed: u32) -> f32 {
    (hash2(ix, iy, seed) >> 8) as f32 * (2.0 / 16_777_216.0) - 1.0
}

/// A hash mapped to [0, 1).
#[inline(always)]
pub fn hash_unit(ix: i32, iy: i32, seed: u32) -> f32 {
    (hash2(ix, iy, seed) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// `floor` without a libm call (the baseline x86-64 target has no SSE4.1 `roundss`) and
/// without the saturating float-to-int sequence: exact for |x| < 2^22 (the renderer's
/// coordinates stay far below); larger or NaN inputs give some integer, never UB.
#[inline(always)]
pub fn fast_floor(x: f32) -> i32 {
    // Adding 1.5 * 2^23 rounds x to the nearest integer, held in the low mantissa bits.
    let r = ((x + 12_582_912.0).to_bits() as i32).wrapping_sub(0x4b40_0000);
    r - ((r as f32) > x) as i32
}

#[inline(always)]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Side of the lattice table, cells.
pub(crate) const TABLE_N: usize = 128;
pub(crate) const TABLE_MASK: i32 = TABLE_N as i32 - 1;

/// Lattice values in [-1, 1), `TABLE_N × TABLE_N`, row-major.
pub(crate) static TABLE: [f32; TABLE_N * TABLE_N] = build_table();

const fn build_table() -> [f32; TABLE_N * TABLE_N] {
    let mut t = [0.0_f32; TABLE_N * TABLE_N];
    let mut i = 0;
    while i < TABLE_N * TABLE_N {
        let h = hash2((i % TABLE_N) as i32, (i / TABLE_N) as i32, 0x2545_f491);
        t[i] = (h >> 8) as f32 * (2.0 / 16_777_216.0) - 1.0;
        i += 1;
    }
    t
}

/// Where seed `seed` starts in [`TABLE`], `(column, row)` before wrapping.
#[inline(always)]
pub(crate) fn seed_offset(seed: u32) -> (i32, i32) {
    let h = seed.wrapping_mul(0x9e37_79b9);
    ((h >> 18) as i32, (h >> 25) as i32)
}

/// 2-D value noise in [-1, 1] with unit lattice spacing (periodic over 128 cells).
#[inline(always)]
pub fn value2(x: f32, y: f32, seed: u32) -> f32 {
    let ix = fast_floor(x);
    let iy = fast_floor(y);
    let fx = smooth(x - ix as f32);
    let fy = smooth(y - iy as f32);
    let (ox, oy) = seed_offset(seed);
    let (x0, x1) = (
        ((ix + ox) & TABLE_MASK) as usize,
        ((ix + ox + 1) & TABLE_MASK) as usize,
    );
    let (y0, y1) = (
        ((iy + oy) & TABLE_MASK) as usize,
        ((iy + oy + 1) & TABLE_MASK) as usize,
    );
    let (r0, r1) = (y0 * TABLE_N, y1 * TABLE_N);
    let a = TABLE[r0 + x0];
    let b = TABLE[r0 + x1];
    let c = TABLE[r1 + x0];
    let d = TABLE[r1 + x1];
    let top = a + (b - a) * fx;
    let bottom = c + (d - c) * fx;
    top + (bottom - top) * fy
}

/// 1-D value noise in [-1, 1] with unit lattice spacing (periodic over 128 cells).
#[inline(always)]
pub fn value1(x: f32, seed: u32) -> f32 {
    let ix = fast_floor(x);
    let f = smooth(x - ix as f32);
    let (ox, oy) = seed_offset(seed);
    let row = ((oy & TABLE_MASK) as usize) * TABLE_N;
    let a = TABLE[row + ((ix + ox) & TABLE_MASK) as usize];
    let b = TABLE[row + ((ix + ox + 1) & TABLE_MASK) as usize];
    a + (b - a) * f
}

/// The weight of a noise octave of wavelength `lambda` seen through a pixel footprint of
/// `footprint` metres: 1 while the octave is resolved, fading to 0 before it would alias.
#[inline(always)]
pub fn octave_weight(lambda: f32, footprint: f32) -> f32 {
    (lambda / footprint.max(1e-4) - 1.0).clamp(0.0, 1.0)
}

/// Value-noise octaves `(wavelength, amplitude)` summed at `(x, y)`, each faded by
/// [`octave_weight`] so that a distant surface shows its mean instead of shimmering.
#[inline(always)]
pub fn fbm2(x: f32, y: f32, footprint: f32, seed: u32, octaves: &[(f32, f32)]) -> f32 {
    let mut sum = 0.0;
    for (k, &(lambda, amp)) in octaves.iter().enumerate() {
        let w = octave_weight(lambda, footprint);
        if w > 0.0 {
            let inv = 1.0 / lambda;
            sum += w * amp * value2(x * inv, y * inv, seed.wrapping_add(k as u32 * 7919));
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_continuous() {
        for i in 0..1000 {
            let x = i as f32 * 0.37 - 150.0;
            let y = i as f32 * 0.11 + 3.0;
            let v = value2(x, y, 7);
            assert!((-1.0..=1.0).contains(&v));
            assert_eq!(v, value2(x, y, 7));
            assert!((value2(x + 1e-3, y, 7) - v).abs() < 0.01);
        }
        assert_ne!(value2(0.5, 0.5, 1), value2(0.5, 0.5, 2));
        assert_eq!(fast_floor(-0.5), -1);
        assert_eq!(fast_floor(-1.0), -1);
        assert_eq!(fast_floor(2.7), 2);
        for k in -5000..5000 {
            let x = k as f32 * 0.731 + 0.01;
            assert_eq!(fast_floor(x), x.floor() as i32, "{x}");
        }
        let _ = (fast_floor(f32::NAN), fast_floor(1e20)); // some integer, no panic
    }
}
