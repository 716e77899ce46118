//! The road's geometry, generation and style.

use super::*;
use rand::RngExt;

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
