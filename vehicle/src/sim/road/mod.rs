//! Procedural country roads: the lane centre line built from curvature segments (straights,
//! gentle and sharp bends, S-bends with linear curvature transitions) integrated into a
//! polyline, the road's look ([`RoadStyle`]: layout, lane width, markings, asphalt, verge),
//! and the geometry queries (world point → progress, lateral offset, road heading).
//!
//! Frames and signs: the world frame has x east, y north, headings counter-clockwise from
//! +x (radians). The route starts at the origin heading along +x (s = 0). Along the road,
//! `s` is metres along the lane centre line; lateral offsets are metres from the lane centre,
//! **positive to the right** (as in [`crate::GroundTruth`]).
//!
//! The car drives in one lane: on a two-lane road it keeps to the left lane, as on the
//! paper's British road (`Traffic::Right` mirrors that), with the centre line on its right
//! and the oncoming lane beyond; on a single-track road the lane is the whole asphalt strip.
//!
//! Here: the polyline and its queries ([`Road`]); in [`style`] the look, in `curvature` the
//! random curvature profile, in `grid` the nearest-segment lookup.

mod curvature;
mod grid;
pub mod style;

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use super::noise::mix64;
use curvature::{interpolate, random_curvature_knots};
use grid::Grid;
pub use style::{Layout, Line, Marking, Paint, RoadStyle, Traffic, Verge};

/// Distance between polyline samples along the lane centre, metres.
pub const SPACING_M: f32 = 0.5;
/// Road generated before the route start (so the first frames show road behind the start).
pub const LEAD_IN_M: f32 = 30.0;
/// Road generated beyond the route end (what the camera sees ahead near the end).
pub const RUN_OUT_M: f32 = 120.0;
/// The sharpest bend the generator makes, metres of radius (drivable on full lock with
/// margin: the Twizy turns on 3.4 m).
pub const MIN_BEND_RADIUS_M: f32 = 12.0;

/// A point on the lane centre line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoadPose {
    /// World x, metres.
    pub x: f32,
    /// World y, metres.
    pub y: f32,
    /// Direction of travel, radians counter-clockwise from +x.
    pub heading_rad: f32,
}

/// A world point seen from the road.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// Metres along the lane centre from the route start (negative before it).
    pub s: f32,
    /// Signed distance from the lane centre line, metres, positive to the right.
    pub lateral_m: f32,
    /// The road's direction of travel at `s`, radians counter-clockwise from +x.
    pub heading_rad: f32,
    /// The polyline segment of the nearest point (a hint for [`Road::project_near`]).
    pub segment: usize,
}

/// Wrap an angle into (-π, π].
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let mut a = a % TAU;
    if a > PI {
        a -= TAU;
    } else if a <= -PI {
        a += TAU;
    }
    a
}

/// A road: the lane centre polyline, its style and a lookup grid for fast projection.
#[derive(Clone, Debug)]
pub struct Road {
    seed: u64,
    style: RoadStyle,
    route_length_m: f32,
    /// `s` of the first sample.
    s0: f32,
    px: Vec<f32>,
    py: Vec<f32>,
    heading: Vec<f32>,
    curvature: Vec<f32>,
    /// The segments `i → i+1`, packed for the per-pixel queries.
    segs: Vec<Seg>,
    grid: Grid,
}

/// One polyline segment, everything the projection reads in one place (`repr(C)`: nine
/// `f32` without padding, read as such by [`Road::packed_segments`]).
#[derive(Clone, Copy, Debug)]
#[repr(C)]
struct Seg {
    x: f32,
    y: f32,
    ux: f32,
    uy: f32,
    len: f32,
    inv_len: f32,
    heading: f32,
    d_heading: f32,
    kappa: f32,
}

/// Floats per segment in [`Road::packed_segments`]: x, y, ux, uy (the unit direction), len,
/// 1 / len, heading, heading change, curvature.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) const SEG_FLOATS: usize = 9;
const _: () = assert!(std::mem::size_of::<Seg>() == SEG_FLOATS * 4);

/// The nearest-segment grid as plain data (see [`Road::grid_parts`]).
#[derive(Clone, Copy, Debug)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) struct GridParts<'a> {
    /// World position of the first cell's corner, metres (cells are 1 m).
    pub x0: f32,
    pub y0: f32,
    /// Cells across x and y.
    pub nx: usize,
    pub ny: usize,
    /// Row-major, the segment nearest each cell or `u32::MAX`.
    pub cells: &'a [u32],
}

impl Road {
    /// The road of `seed`: a random style and a random centre line, `route_length_m` long
    /// from s = 0 (plus [`LEAD_IN_M`] before and [`RUN_OUT_M`] after).
    pub fn generate(seed: u64, route_length_m: f32, traffic: Traffic) -> Road {
        let mut rng = Pcg64Mcg::seed_from_u64(mix64(seed, 0x524f_4144));
        let style = RoadStyle::random(&mut rng, traffic);
        let knots = random_curvature_knots(&mut rng, route_length_m.max(0.0) + RUN_OUT_M);
        let mut road = Road::with_curvature(style, route_length_m, |s| interpolate(&knots, s));
        road.seed = seed;
        road
    }

    /// A road of the given style whose lane centre has curvature `curvature(s)` (1/m,
    /// positive bending left), starting at the origin heading +x at s = 0.
    pub fn with_curvature(
        style: RoadStyle,
        route_length_m: f32,
        curvature: impl Fn(f32) -> f32,
    ) -> Road {
        let route_length_m = route_length_m.max(0.0);
        let s0 = -LEAD_IN_M;
        let n = ((LEAD_IN_M + route_length_m + RUN_OUT_M) / SPACING_M).ceil() as usize + 1;
        let i0 = (LEAD_IN_M / SPACING_M).round() as usize;
        let kappa: Vec<f32> = (0..n)
            .map(|i| curvature(s0 + i as f32 * SPACING_M))
            .collect();
        // Integrate forward from s = 0 and backward to the lead-in start, in f64.
        let mut px = vec![0.0_f32; n];
        let mut py = vec![0.0_f32; n];
        let mut heading = vec![0.0_f32; n];
        let ds = SPACING_M as f64;
        let (mut x, mut y, mut th) = (0.0_f64, 0.0_f64, 0.0_f64);
        for i in i0 + 1..n {
            let th1 = th + ds * 0.5 * (kappa[i - 1] + kappa[i]) as f64;
            let tm = 0.5 * (th + th1);
            x += ds * tm.cos();
            y += ds * tm.sin();
            th = th1;
            (px[i], py[i], heading[i]) = (x as f32, y as f32, th as f32);
        }
        let (mut x, mut y, mut th) = (0.0_f64, 0.0_f64, 0.0_f64);
        for i in (0..i0).rev() {
            let th1 = th - ds * 0.5 * (kappa[i + 1] + kappa[i]) as f64;
            let tm = 0.5 * (th + th1);
            x -= ds * tm.cos();
            y -= ds * tm.sin();
            th = th1;
            (px[i], py[i], heading[i]) = (x as f32, y as f32, th as f32);
        }
        let segs: Vec<Seg> = (0..n - 1)
            .map(|i| {
                let (dx, dy) = (px[i + 1] - px[i], py[i + 1] - py[i]);
                let len = (dx * dx + dy * dy).sqrt().max(1e-6);
                Seg {
                    x: px[i],
                    y: py[i],
                    ux: dx / len,
                    uy: dy / len,
                    len,
                    inv_len: 1.0 / len,
                    heading: heading[i],
                    d_heading: heading[i + 1] - heading[i],
                    kappa: 0.5 * (kappa[i] + kappa[i + 1]),
                }
            })
            .collect();
        let band_m = style.extent_m() + 0.5;
        let grid = Grid::build(&px, &py, &segs, band_m);
        Road {
            seed: 0,
            style,
            route_length_m,
            s0,
            px,
            py,
            heading,
            curvature: kappa,
            segs,
            grid,
        }
    }

    /// The seed this road was generated from (0 for [`Road::with_curvature`]).
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The road's look and layout.
    pub fn style(&self) -> &RoadStyle {
        &self.style
    }

    /// Width of the car's lane, metres.
    pub fn lane_width_m(&self) -> f32 {
        self.style.lane_width_m
    }

    /// Length of the route (from s = 0 to its end), metres.
    pub fn route_length_m(&self) -> f32 {
        self.route_length_m
    }

    /// `s` range of the generated polyline (lead-in to run-out), metres.
    pub fn s_range(&self) -> (f32, f32) {
        (self.s0, self.s0 + (self.px.len() - 1) as f32 * SPACING_M)
    }

    /// Number of polyline segments.
    pub fn segments(&self) -> usize {
        self.segs.len()
    }

    /// The segment containing `s` (clamped to the polyline).
    pub fn segment_at(&self, s: f32) -> usize {
        let i = ((s - self.s0) / SPACING_M).floor();
        (i.max(0.0) as usize).min(self.segments() - 1)
    }

    /// The lane centre at `s` (clamped to the polyline), interpolated between samples.
    pub fn pose_at(&self, s: f32) -> RoadPose {
        let i = self.segment_at(s);
        let t = ((s - self.s0) / SPACING_M - i as f32).clamp(0.0, 1.0);
        let x = self.px[i] + (self.px[i + 1] - self.px[i]) * t;
        let y = self.py[i] + (self.py[i + 1] - self.py[i]) * t;
        let h = self.heading[i] + (self.heading[i + 1] - self.heading[i]) * t;
        RoadPose {
            x,
            y,
            heading_rad: h,
        }
    }

    /// The world point `lateral_m` to the right of the lane centre at `s`.
    pub fn point_at(&self, s: f32, lateral_m: f32) -> [f32; 2] {
        let p = self.pose_at(s);
        let (sin, cos) = p.heading_rad.sin_cos();
        [p.x + lateral_m * sin, p.y - lateral_m * cos]
    }

    /// Curvature of the lane centre at `s`, 1/m, positive bending left (counter-clockwise).
    pub fn curvature_at(&self, s: f32) -> f32 {
        let i = self.segment_at(s);
        let t = ((s - self.s0) / SPACING_M - i as f32).clamp(0.0, 1.0);
        self.curvature[i] + (self.curvature[i + 1] - self.curvature[i]) * t
    }

    /// The largest |curvature| within `s` in `[from, to]`, 1/m.
    pub fn max_curvature(&self, from: f32, to: f32) -> f32 {
        let (a, b) = (self.segment_at(from), self.segment_at(to) + 1);
        self.curvature[a..=b]
            .iter()
            .fold(0.0, |m, k| m.max(k.abs()))
    }

    #[inline(always)]
    fn seg_d2(&self, x: f32, y: f32, i: usize) -> f32 {
        let g = &self.segs[i];
        let (dx, dy) = (x - g.x, y - g.y);
        let t = (dx * g.ux + dy * g.uy).clamp(0.0, g.len);
        let (ex, ey) = (dx - t * g.ux, dy - t * g.uy);
        ex * ex + ey * ey
    }

    #[inline(always)]
    fn on_segment(&self, x: f32, y: f32, i: usize) -> Projection {
        let g = &self.segs[i];
        let (dx, dy) = (x - g.x, y - g.y);
        let along = dx * g.ux + dy * g.uy;
        let t = along.clamp(0.0, g.len);
        let cross = g.ux * dy - g.uy * dx; // positive: left of the segment
        let lateral_m = if t == along {
            -cross
        } else {
            let (ex, ey) = (dx - t * g.ux, dy - t * g.uy);
            let d = (ex * ex + ey * ey).sqrt();
            if cross > 0.0 { -d } else { d }
        };
        // Along a bent centre line the radial lines through the segment's ends are not
        // perpendicular to the chord: scale the offset from the chord's middle by the offset
        // curve's length factor (1 - n κ, n the left offset) to get the arc parameter.
        let stretch = (1.0 + lateral_m * g.kappa).max(0.1);
        let half = 0.5 * g.len;
        let f = ((half + (along - half) / stretch) * g.inv_len).clamp(0.0, 1.0);
        Projection {
            s: self.s0 + (i as f32 + f) * SPACING_M,
            lateral_m,
            heading_rad: g.heading + g.d_heading * f,
            segment: i,
        }
    }

    /// Walk from segment `i` towards the point's foot: forward while the point lies beyond
    /// the segment's end, backward while it lies before its start. From a start near the
    /// answer (the grid's seed, the previous tick's segment) this takes one or two steps.
    #[inline(always)]
    fn walk(&self, x: f32, y: f32, i: usize) -> usize {
        let segs = &self.segs[..];
        let last = segs.len() - 1;
        let mut i = i.min(last);
        let along = |g: &Seg| (x - g.x) * g.ux + (y - g.y) * g.uy;
        let a = along(&segs[i]);
        if a > segs[i].len {
            while i < last && along(&segs[i]) > segs[i].len {
                i += 1;
            }
        } else if a < 0.0 {
            while i > 0 && along(&segs[i]) < 0.0 {
                i -= 1;
            }
        }
        i
    }

    /// From segment `i`, move to neighbours while they are nearer: the exact local nearest.
    #[inline(always)]
    fn climb(&self, x: f32, y: f32, mut i: usize) -> usize {
        let last = self.segments() - 1;
        let mut best = self.seg_d2(x, y, i);
        let mut moved = false;
        while i < last {
            let d = self.seg_d2(x, y, i + 1);
            if d >= best {
                break;
            }
            (best, i, moved) = (d, i + 1, true);
        }
        while !moved && i > 0 {
            let d = self.seg_d2(x, y, i - 1);
            if d >= best {
                break;
            }
            (best, i) = (d, i - 1);
        }
        i
    }

    /// Project a point near the segment `hint` (a previous [`Projection::segment`]): the
    /// locally nearest point of the centre line, found by walking from the hint. Exact when
    /// the point moved little since the hint (the car between ticks).
    pub fn project_near(&self, p: [f32; 2], hint: usize) -> Projection {
        let i = self.walk(p[0], p[1], hint);
        let i = self.climb(p[0], p[1], i);
        self.on_segment(p[0], p[1], i)
    }

    /// Project a point within the road's rendered extent ([`RoadStyle::extent_m`] plus a
    /// margin) through the lookup grid; `None` farther away. Used per pixel by the renderer:
    /// where two segments' perpendicular strips overlap (inside bends) it may answer with
    /// either, a few centimetres off the exact [`Road::project`] at large offsets.
    #[inline(always)]
    pub fn project_fast(&self, p: [f32; 2]) -> Option<Projection> {
        let seed = self.grid.lookup(p[0], p[1])?;
        let i = self.walk(p[0], p[1], seed as usize);
        Some(self.on_segment(p[0], p[1], i))
    }

    /// Project any world point exactly: the nearest point of the lane centre polyline
    /// (through the grid near the road, by a full search elsewhere).
    pub fn project(&self, p: [f32; 2]) -> Projection {
        match self.grid.lookup(p[0], p[1]) {
            Some(seed) => {
                let i = self.walk(p[0], p[1], seed as usize);
                let i = self.climb(p[0], p[1], i);
                self.on_segment(p[0], p[1], i)
            }
            None => self.project_brute_force(p),
        }
    }

    /// The nearest point of the polyline by checking every segment (for tests, far points).
    pub fn project_brute_force(&self, p: [f32; 2]) -> Projection {
        let mut best = (f32::INFINITY, 0);
        for i in 0..self.segments() {
            let d = self.seg_d2(p[0], p[1], i);
            if d < best.0 {
                best = (d, i);
            }
        }
        self.on_segment(p[0], p[1], best.1)
    }

    /// Unit direction `[x, y]` of polyline segment `i` (see [`Projection::segment`]).
    #[inline(always)]
    pub fn segment_dir(&self, i: usize) -> [f32; 2] {
        let g = &self.segs[i];
        [g.ux, g.uy]
    }

    /// The segments as [`SEG_FLOATS`] floats each, for the renderer's SIMD version of
    /// [`Road::project_fast`].
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn packed_segments(&self) -> &[f32] {
        // SAFETY: `Seg` is `repr(C)` with nine `f32` fields and no padding (asserted above),
        // so the vector's memory is `segs.len() * SEG_FLOATS` initialised floats.
        unsafe {
            std::slice::from_raw_parts(self.segs.as_ptr().cast(), self.segs.len() * SEG_FLOATS)
        }
    }

    /// The lookup grid of [`Road::project_fast`] as plain data, for the same.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn grid_parts(&self) -> GridParts<'_> {
        self.grid.parts()
    }

    /// `s` of the polyline's first sample (see [`Road::s_range`]).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn s0(&self) -> f32 {
        self.s0
    }

    /// Distance from the lane centre within which [`Road::project_fast`] answers, metres.
    pub fn band_m(&self) -> f32 {
        self.grid.band_m
    }
}

#[cfg(test)]
mod tests;
