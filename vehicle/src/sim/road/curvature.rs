//! Random curvature profiles: straights, gentle and sharp bends and S-bends as
//! constant-curvature pieces joined by linear transitions, the heading kept within a wander
//! limit so that a road never loops back over itself.

use rand::RngExt;
use rand_pcg::Pcg64Mcg;

use super::{LEAD_IN_M, MIN_BEND_RADIUS_M};

/// How far the road's direction may wander from the route's initial heading, radians
/// (keeps roads from looping back over themselves).
const MAX_WANDER_RAD: f32 = 75.0 * std::f32::consts::PI / 180.0;

/// Piecewise-linear interpolation of `(s, value)` knots (constant beyond the ends).
pub(super) fn interpolate(knots: &[(f32, f32)], s: f32) -> f32 {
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
pub(super) fn random_curvature_knots(rng: &mut Pcg64Mcg, length_m: f32) -> Vec<(f32, f32)> {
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
