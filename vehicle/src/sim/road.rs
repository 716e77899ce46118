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

use rand::RngExt;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::noise::mix64;

/// Distance between polyline samples along the lane centre, metres.
pub const SPACING_M: f32 = 0.5;
/// Road generated before the route start (so the first frames show road behind the start).
pub const LEAD_IN_M: f32 = 30.0;
/// Road generated beyond the route end (what the camera sees ahead near the end).
pub const RUN_OUT_M: f32 = 120.0;
/// Grid cell size of the nearest-segment lookup, metres.
const CELL_M: f32 = 1.0;
/// The sharpest bend the generator makes, metres of radius (drivable on full lock with
/// margin: the Twizy turns on 3.4 m).
pub const MIN_BEND_RADIUS_M: f32 = 12.0;
/// How far the road's direction may wander from the route's initial heading, radians
/// (keeps roads from looping back over themselves).
const MAX_WANDER_RAD: f32 = 75.0 * std::f32::consts::PI / 180.0;

/// Which side of a two-lane road the car keeps to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Traffic {
    /// Keep left (the paper's road in the UK): the centre line is on the car's right.
    #[default]
    Left,
    /// Keep right: the centre line is on the car's left.
    Right,
}

/// How many lanes the road has.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// Two lanes; the car drives in one of them.
    TwoLane,
    /// A single-track road; the car's lane is the whole asphalt strip.
    SingleLane,
}

/// A lane marking's pattern.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Marking {
    /// No line.
    None,
    /// A continuous line.
    Solid,
    /// Dashes ([`RoadStyle::dash_m`] long every [`RoadStyle::dash_period_m`]).
    Dashed,
}

/// A lane marking's paint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Paint {
    /// White paint.
    White,
    /// Yellow paint.
    Yellow,
}

/// What lies beside the asphalt.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verge {
    /// Grass and fields.
    Grass,
    /// Loose gravel.
    Gravel,
    /// Bare earth.
    Dirt,
}

/// One painted line along the road.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Line {
    /// Lateral position of the line's centre from the lane centre, metres (positive right).
    pub lateral_m: f32,
    /// Line width, metres.
    pub width_m: f32,
    /// Solid or dashed (never `None` in [`RoadStyle::lines`]).
    pub marking: Marking,
    /// Colour.
    pub paint: Paint,
}

/// The look and layout of a road.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoadStyle {
    /// Two lanes or a single track.
    pub layout: Layout,
    /// Which lane the car keeps to on a two-lane road.
    pub traffic: Traffic,
    /// Width of the car's lane, metres.
    pub lane_width_m: f32,
    /// The centre line between the lanes (two-lane roads; `None` on single-track roads).
    pub centre_marking: Marking,
    /// The centre line's colour.
    pub centre_paint: Paint,
    /// The edge lines at both sides of the asphalt.
    pub edge_marking: Marking,
    /// The edge lines' colour.
    pub edge_paint: Paint,
    /// Width of painted lines, metres.
    pub line_width_m: f32,
    /// Length of a dash, metres.
    pub dash_m: f32,
    /// Distance from the start of one dash to the next, metres.
    pub dash_period_m: f32,
    /// Asphalt beyond the outer lines, metres.
    pub asphalt_pad_m: f32,
    /// Asphalt colour (before light).
    pub asphalt_rgb: [f32; 3],
    /// Strength of the asphalt texture, 0..1.
    pub asphalt_texture: f32,
    /// How worn the paint is, 0 (fresh) .. 1 (patchy).
    pub wear: f32,
    /// What lies beside the road.
    pub verge: Verge,
    /// A strip of gravel or dirt between asphalt and verge, metres (0: none).
    pub shoulder_m: f32,
    /// The shoulder's material (gravel or dirt).
    pub shoulder: Verge,
    /// Width of the verge strip beyond the shoulder before the fields begin, metres.
    pub verge_m: f32,
}

impl RoadStyle {
    /// A random style drawn from `rng`.
    pub fn random(rng: &mut Pcg64Mcg, traffic: Traffic) -> RoadStyle {
        let two_lane = rng.random::<f32>() < 0.7;
        let paint = |rng: &mut Pcg64Mcg, p_yellow: f32| {
            if rng.random::<f32>() < p_yellow {
                Paint::Yellow
            } else {
                Paint::White
            }
        };
        let (layout, lane_width_m, centre_marking) = if two_lane {
            let m = if rng.random::<f32>() < 0.65 {
                Marking::Dashed
            } else {
                Marking::Solid
            };
            (Layout::TwoLane, rng.random_range(2.8..3.4), m)
        } else {
            (
                Layout::SingleLane,
                rng.random_range(3.3..4.0),
                Marking::None,
            )
        };
        let centre_paint = paint(rng, 0.3);
        let u: f32 = rng.random();
        let edge_marking = match u {
            u if u < 0.35 => Marking::None,
            u if u < 0.8 => Marking::Solid,
            _ => Marking::Dashed,
        };
        // A single-track road without edge lines still shows its lane: the asphalt itself.
        let edge_paint = paint(rng, 0.2);
        let tone: f32 = rng.random_range(0.24..0.42);
        let tint: f32 = rng.random_range(-0.03..0.03);
        let u: f32 = rng.random();
        let verge = match u {
            u if u < 0.6 => Verge::Grass,
            u if u < 0.8 => Verge::Gravel,
            _ => Verge::Dirt,
        };
        let shoulder_m = if rng.random::<f32>() < 0.6 {
            rng.random_range(0.2..0.9)
        } else {
            0.0
        };
        let shoulder = if rng.random::<f32>() < 0.5 {
            Verge::Gravel
        } else {
            Verge::Dirt
        };
        RoadStyle {
            layout,
            traffic,
            lane_width_m,
            centre_marking,
            centre_paint,
            edge_marking,
            edge_paint,
            line_width_m: rng.random_range(0.10..0.16),
            dash_m: rng.random_range(2.0..4.0),
            dash_period_m: rng.random_range(6.0..10.0),
            asphalt_pad_m: rng.random_range(0.15..0.4),
            asphalt_rgb: [tone + tint, tone, tone - tint * 0.5],
            asphalt_texture: rng.random_range(0.3..1.0),
            wear: rng.random_range(0.0..0.5),
            verge,
            shoulder_m,
            shoulder,
            verge_m: rng.random_range(1.5..4.0),
        }
    }

    /// A plain two-lane road with a dashed white centre line and solid edge lines
    /// (for tests and examples).
    pub fn plain(lane_width_m: f32) -> RoadStyle {
        RoadStyle {
            layout: Layout::TwoLane,
            traffic: Traffic::Left,
            lane_width_m,
            centre_marking: Marking::Dashed,
            centre_paint: Paint::White,
            edge_marking: Marking::Solid,
            edge_paint: Paint::White,
            line_width_m: 0.12,
            dash_m: 3.0,
            dash_period_m: 9.0,
            asphalt_pad_m: 0.25,
            asphalt_rgb: [0.33, 0.33, 0.33],
            asphalt_texture: 0.6,
            wear: 0.2,
            verge: Verge::Grass,
            shoulder_m: 0.4,
            shoulder: Verge::Gravel,
            verge_m: 2.5,
        }
    }

    /// +1 when the rest of a two-lane road lies to the car's right (keep left), else -1.
    fn road_side(&self) -> f32 {
        match self.traffic {
            Traffic::Left => 1.0,
            Traffic::Right => -1.0,
        }
    }

    /// The car's lane, `(left, right)` lateral bounds from the lane centre, metres.
    pub fn lane_bounds(&self) -> (f32, f32) {
        (-0.5 * self.lane_width_m, 0.5 * self.lane_width_m)
    }

    /// The asphalt, `(left, right)` lateral bounds from the lane centre, metres.
    pub fn asphalt_bounds(&self) -> (f32, f32) {
        let w = self.lane_width_m;
        let pad = self.asphalt_pad_m;
        match self.layout {
            Layout::SingleLane => (-0.5 * w - pad, 0.5 * w + pad),
            Layout::TwoLane => {
                let (near, far) = (-0.5 * w - pad, 1.5 * w + pad);
                if self.road_side() > 0.0 {
                    (near, far)
                } else {
                    (-far, -near)
                }
            }
        }
    }

    /// The painted lines, outer edges first.
    pub fn lines(&self) -> Vec<Line> {
        let w = self.lane_width_m;
        let mut out = Vec::new();
        let mut push = |lateral_m: f32, marking: Marking, paint: Paint| {
            if marking != Marking::None {
                out.push(Line {
                    lateral_m,
                    width_m: self.line_width_m,
                    marking,
                    paint,
                });
            }
        };
        let (l, r) = self.asphalt_bounds();
        let inset = self.asphalt_pad_m;
        push(l + inset, self.edge_marking, self.edge_paint);
        push(r - inset, self.edge_marking, self.edge_paint);
        if self.layout == Layout::TwoLane {
            push(
                0.5 * w * self.road_side(),
                self.centre_marking,
                self.centre_paint,
            );
        }
        out
    }

    /// Farthest lateral distance from the lane centre at which the road still looks
    /// different from the fields beyond (asphalt, lines, shoulder, verge strip), metres.
    pub fn extent_m(&self) -> f32 {
        let (l, r) = self.asphalt_bounds();
        l.abs().max(r.abs()) + self.shoulder_m + self.verge_m + 0.3
    }
}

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

/// One polyline segment, everything the projection reads in one place.
#[derive(Clone, Copy, Debug)]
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

#[derive(Clone, Debug)]
struct Grid {
    x0: f32,
    y0: f32,
    nx: usize,
    ny: usize,
    /// Per cell, the segment nearest to its centre if within reach, else `u32::MAX`.
    cells: Vec<u32>,
    /// Distance from the lane centre covered by the grid, metres.
    band_m: f32,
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

    /// Distance from the lane centre within which [`Road::project_fast`] answers, metres.
    pub fn band_m(&self) -> f32 {
        self.grid.band_m
    }
}

impl Grid {
    fn build(px: &[f32], py: &[f32], segs: &[Seg], band_m: f32) -> Grid {
        let reach = band_m + CELL_M * std::f32::consts::FRAC_1_SQRT_2;
        let margin = reach + 2.0 * CELL_M;
        let min_x = px.iter().cloned().fold(f32::INFINITY, f32::min) - margin;
        let min_y = py.iter().cloned().fold(f32::INFINITY, f32::min) - margin;
        let max_x = px.iter().cloned().fold(f32::NEG_INFINITY, f32::max) + margin;
        let max_y = py.iter().cloned().fold(f32::NEG_INFINITY, f32::max) + margin;
        let nx = ((max_x - min_x) / CELL_M).ceil() as usize + 1;
        let ny = ((max_y - min_y) / CELL_M).ceil() as usize + 1;
        let mut best = vec![f32::INFINITY; nx * ny];
        let mut cells = vec![u32::MAX; nx * ny];
        let r2 = reach * reach;
        for (i, g) in segs.iter().enumerate() {
            let (ax, ay) = (px[i], py[i]);
            let (bx, by) = (px[i + 1], py[i + 1]);
            let cx0 = (((ax.min(bx) - reach - min_x) / CELL_M).floor().max(0.0)) as usize;
            let cx1 = ((((ax.max(bx) + reach - min_x) / CELL_M).ceil()) as usize).min(nx - 1);
            let cy0 = (((ay.min(by) - reach - min_y) / CELL_M).floor().max(0.0)) as usize;
            let cy1 = ((((ay.max(by) + reach - min_y) / CELL_M).ceil()) as usize).min(ny - 1);
            for cy in cy0..=cy1 {
                let y = min_y + (cy as f32 + 0.5) * CELL_M;
                for cx in cx0..=cx1 {
                    let x = min_x + (cx as f32 + 0.5) * CELL_M;
                    let (dx, dy) = (x - ax, y - ay);
                    let t = (dx * g.ux + dy * g.uy).clamp(0.0, g.len);
                    let (ex, ey) = (dx - t * g.ux, dy - t * g.uy);
                    let d2 = ex * ex + ey * ey;
                    let k = cy * nx + cx;
                    if d2 <= r2 && d2 < best[k] {
                        best[k] = d2;
                        cells[k] = i as u32;
                    }
                }
            }
        }
        Grid {
            x0: min_x,
            y0: min_y,
            nx,
            ny,
            cells,
            band_m,
        }
    }

    #[inline(always)]
    fn lookup(&self, x: f32, y: f32) -> Option<u32> {
        let cx = super::noise::fast_floor((x - self.x0) * (1.0 / CELL_M));
        let cy = super::noise::fast_floor((y - self.y0) * (1.0 / CELL_M));
        // Negative cells wrap to huge unsigned values and fail the bounds test.
        if (cx as u32 as usize) >= self.nx || (cy as u32 as usize) >= self.ny {
            return None;
        }
        let v = self.cells[cy as usize * self.nx + cx as usize];
        (v != u32::MAX).then_some(v)
    }
}

/// Piecewise-linear interpolation of `(s, value)` knots (constant beyond the ends).
fn interpolate(knots: &[(f32, f32)], s: f32) -> f32 {
    match knots.iter().position(|k| k.0 > s) {
        None => knots.last().map_or(0.0, |k| k.1),
        Some(0) => knots[0].1,
        Some(j) => {
            let (a, b) = (knots[j - 1], knots[j]);
            a.1 + (b.1 - a.1) * (s - a.0) / (b.0 - a.0).max(1e-6)
        }
    }
}

/// The curvature profile of a random road as knots `(s, κ)`: constant-curvature pieces
/// joined by linear transitions (a clothoid-like easing), from the lead-in to `length_m`.
fn random_curvature_knots(rng: &mut Pcg64Mcg, length_m: f32) -> Vec<(f32, f32)> {
    use std::f32::consts::PI;
    let deg = PI / 180.0;
    // Pieces of (length, curvature); the heading change of a piece is length × curvature.
    let mut pieces: Vec<(f32, f32)> = vec![(LEAD_IN_M + rng.random_range(6.0..18.0), 0.0)];
    let mut heading = 0.0_f32;
    let mut total = pieces[0].0 - LEAD_IN_M;
    // Choose a turn direction that keeps the heading within the wander limit.
    let fit = |heading: f32, sign: f32, angle: f32| -> (f32, f32) {
        if (heading + sign * angle).abs() <= MAX_WANDER_RAD {
            return (sign, angle);
        }
        if (heading - sign * angle).abs() <= MAX_WANDER_RAD {
            return (-sign, angle);
        }
        let s = if heading > 0.0 { -1.0 } else { 1.0 };
        (s, angle.min(MAX_WANDER_RAD + heading.abs()))
    };
    while total < length_m {
        let u: f32 = rng.random();
        let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let bend = |rng: &mut Pcg64Mcg, r: (f32, f32), a: (f32, f32), sign: f32, heading: f32| {
            let radius = rng.random_range(r.0..r.1);
            let angle = rng.random_range(a.0..a.1) * deg;
            let (sign, angle) = fit(heading, sign, angle);
            (radius * angle, sign / radius)
        };
        let new: Vec<(f32, f32)> = if u < 0.22 {
            vec![(rng.random_range(8.0..35.0), 0.0)]
        } else if u < 0.57 {
            vec![bend(rng, (35.0, 100.0), (15.0, 60.0), sign, heading)]
        } else if u < 0.79 {
            vec![bend(
                rng,
                (MIN_BEND_RADIUS_M, 25.0),
                (40.0, 100.0),
                sign,
                heading,
            )]
        } else {
            let first = bend(rng, (18.0, 45.0), (25.0, 60.0), sign, heading);
            let mid = heading + first.0 * first.1;
            let second = bend(rng, (18.0, 45.0), (25.0, 60.0), -first.1.signum(), mid);
            vec![first, second]
        };
        for p in new {
            heading += p.0 * p.1;
            total += p.0;
            pieces.push(p);
        }
    }
    // Knots: each piece keeps its curvature over its middle and eases into the next one.
    let mut knots = Vec::with_capacity(pieces.len() * 2);
    let mut start = -LEAD_IN_M;
    for (k, &(l, kappa)) in pieces.iter().enumerate() {
        let ramp_in = if k == 0 {
            0.0
        } else {
            ramp(pieces[k - 1], (l, kappa))
        };
        let ramp_out = pieces
            .get(k + 1)
            .map_or(0.0, |&next| ramp((l, kappa), next));
        knots.push((start + 0.5 * ramp_in, kappa));
        knots.push((start + l - 0.5 * ramp_out, kappa));
        start += l;
    }
    knots
}

/// Length of the curvature transition between two pieces, metres.
fn ramp(a: (f32, f32), b: (f32, f32)) -> f32 {
    (3.0 + 60.0 * (a.1 - b.1).abs()).min(0.5 * a.0.min(b.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight() -> Road {
        Road::with_curvature(RoadStyle::plain(3.0), 100.0, |_| 0.0)
    }

    #[test]
    fn straight_road_projection_is_exact() {
        let r = straight();
        let p = r.project([12.3, -0.8]);
        assert!((p.s - 12.3).abs() < 1e-4, "{p:?}");
        assert!(
            (p.lateral_m - 0.8).abs() < 1e-4,
            "right of the road is positive: {p:?}"
        );
        assert!(p.heading_rad.abs() < 1e-6);
        let p = r.project([50.0, 1.25]);
        assert!((p.lateral_m + 1.25).abs() < 1e-4);
        assert!((p.s - 50.0).abs() < 1e-4);
        // Before the route start, the lead-in.
        let p = r.project([-10.0, 0.0]);
        assert!((p.s + 10.0).abs() < 1e-4);
        assert_eq!(
            r.pose_at(20.0),
            RoadPose {
                x: 20.0,
                y: 0.0,
                heading_rad: 0.0
            }
        );
        let q = r.point_at(20.0, 1.0);
        assert!((q[0] - 20.0).abs() < 1e-5 && (q[1] + 1.0).abs() < 1e-5);
    }

    #[test]
    fn circular_road_projection_matches_the_circle() {
        // A left-hand circle of radius 20 m from s = 0: centre at (0, 20).
        let radius = 20.0_f32;
        // Three radians of circle, then straight (a longer circle would overlap itself).
        let r = Road::with_curvature(RoadStyle::plain(3.0), 50.0, |s| {
            if (0.0..=60.0).contains(&s) {
                1.0 / radius
            } else {
                0.0
            }
        });
        for &(angle, lat) in &[(0.3_f32, 0.5_f32), (1.2, -1.1), (2.0, 0.0), (2.5, 1.4)] {
            // A point at `lat` right of the circle (outside for a left bend) at this angle.
            let rr = radius + lat;
            let p = [rr * angle.sin(), radius - rr * angle.cos()];
            let pr = r.project(p);
            assert!(
                (pr.s - radius * angle).abs() < 0.01,
                "s {} vs {}",
                pr.s,
                radius * angle
            );
            assert!(
                (pr.lateral_m - lat).abs() < 0.005,
                "lateral {} vs {lat}",
                pr.lateral_m
            );
            assert!((wrap_angle(pr.heading_rad - angle)).abs() < 0.01);
            let pose = r.pose_at(radius * angle);
            assert!((pose.x - radius * angle.sin()).abs() < 0.01);
            assert!((pose.y - radius * (1.0 - angle.cos())).abs() < 0.01);
        }
    }

    #[test]
    fn fast_projection_agrees_with_brute_force_on_random_roads() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        for seed in 0..6 {
            let r = Road::generate(seed, 250.0, Traffic::Left);
            let (a, b) = r.s_range();
            for _ in 0..2000 {
                let s = rng.random_range(a..b);
                let lat = rng.random_range(-r.band_m()..r.band_m()) * 0.95;
                let p = r.point_at(s, lat);
                assert!(r.project_fast(p).is_some(), "within the band");
                let fast = r.project(p);
                let slow = r.project_brute_force(p);
                assert!((fast.lateral_m.abs() - slow.lateral_m.abs()).abs() < 1e-3);
                let render = r.project_fast(p).unwrap();
                assert!(
                    (render.lateral_m - slow.lateral_m).abs() < 0.05,
                    "{render:?} vs {slow:?}"
                );
                assert!(
                    (render.s - slow.s).abs() < 0.02 + 0.03 * lat.abs(),
                    "{lat} {render:?} vs {slow:?}"
                );
                // Polyline joins: the two segments at a vertex agree to ~ spacing × offset × κ.
                let tol = 0.01 + 0.01 * lat.abs();
                assert!(
                    (fast.s - slow.s).abs() < tol,
                    "seed {seed}: {fast:?} vs {slow:?}"
                );
                let near = r.project_near(p, r.segment_at(s));
                assert!(
                    (near.s - slow.s).abs() < tol,
                    "seed {seed}: {near:?} vs {slow:?}"
                );
            }
        }
    }

    #[test]
    fn same_seed_same_road_and_roads_are_drivable() {
        let a = Road::generate(42, 250.0, Traffic::Left);
        let b = Road::generate(42, 250.0, Traffic::Left);
        assert_eq!(a.px, b.px);
        assert_eq!(a.style, b.style);
        let c = Road::generate(43, 250.0, Traffic::Left);
        assert_ne!(a.px, c.px);
        let mut bends = 0;
        for seed in 0..50 {
            let r = Road::generate(seed, 500.0, Traffic::Left);
            assert!(r.max_curvature(-LEAD_IN_M, 600.0) <= 1.0 / MIN_BEND_RADIUS_M + 1e-4);
            // The road never turns back on itself.
            assert!(r.heading.iter().all(|h| h.abs() < 100f32.to_radians()));
            if r.max_curvature(0.0, 250.0) > 1.0 / 100.0 {
                bends += 1;
            }
        }
        assert_eq!(bends, 50, "every route has real bends in its first 250 m");
    }

    #[test]
    fn layout_puts_the_centre_line_on_the_traffic_side() {
        let mut style = RoadStyle::plain(3.0);
        assert_eq!(style.lane_bounds(), (-1.5, 1.5));
        let centre = *style.lines().last().unwrap();
        assert!(
            centre.lateral_m > 0.0,
            "keep left: centre line on the right"
        );
        assert!(style.asphalt_bounds().1 > 4.0);
        style.traffic = Traffic::Right;
        assert!(style.asphalt_bounds().0 < -4.0);
        style.layout = Layout::SingleLane;
        assert_eq!(style.lines().len(), 2);
    }
}
