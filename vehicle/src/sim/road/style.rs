//! A road's look and layout: lanes and traffic side, markings and paint, asphalt, shoulder
//! and verge ([`RoadStyle`], drawn at random per road or [`RoadStyle::plain`]), and the
//! lateral bounds the renderer and the safety driver read from it.

use rand::RngExt;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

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
