//! The simulator through its public API: determinism, weather, the safety driver, the
//! controller in the loop, routes, and the difficulty of the roads (zero and random policies
//! must fail early, a lane keeper must get through).

use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::bench::lane_follower;
use l2d_vehicle::sim::render::Surface;
use l2d_vehicle::sim::{Routes, SimConfig, SimVehicle, Weather};
use l2d_vehicle::{Action, DisengageReason, EpisodeEnd, EpisodeKind, GroundTruth, Vehicle};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

fn car(seed: u64) -> SimVehicle {
    SimVehicle::new(
        &SimConfig::default(),
        &CameraConfig::default(),
        &ControlConfig::default(),
        seed,
    )
}

fn act(steering: f32, speed_setpoint_kmh: f32) -> Action {
    Action {
        steering,
        speed_setpoint_kmh,
    }
}

#[test]
fn same_seed_same_bytes_and_different_seeds_differ() {
    let drive = |seed: u64| {
        let mut v = car(seed);
        let mut frames = vec![
            v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
                .unwrap()
                .image,
        ];
        for k in 0..40 {
            let s = v.step(act(0.3 * ((k as f32) * 0.2).sin(), 8.0)).unwrap();
            frames.push(s.obs.image);
            if s.end.is_some() {
                break;
            }
        }
        frames
    };
    let a = drive(11);
    assert_eq!(a, drive(11));
    assert_eq!(a[0].data.len(), 64 * 64 * 3);
    assert_ne!(a[0], drive(12)[0]);
    // The car moves, so the frames change.
    assert_ne!(a[0], a[10]);
}

#[test]
fn different_weather_gives_different_frames() {
    let mut frames = Vec::new();
    for w in Weather::ALL {
        let sim = SimConfig {
            weather: Some(w),
            ..Default::default()
        };
        let world = Routes::new(&sim, 5).world(
            EpisodeKind::Test { start_m: 10.0 },
            &CameraConfig::default(),
        );
        assert_eq!(world.weather(), w);
        let mut img = l2d_vehicle::Image::default();
        world.render(&mut img);
        frames.push(img);
    }
    for i in 0..frames.len() {
        for j in i + 1..frames.len() {
            let diff: u64 = frames[i]
                .data
                .iter()
                .zip(&frames[j].data)
                .map(|(a, b)| (*a as i32 - *b as i32).unsigned_abs() as u64)
                .sum();
            let mean = diff as f64 / frames[i].data.len() as f64;
            assert!(
                mean > 4.0,
                "{:?} and {:?} look alike (mean diff {mean})",
                Weather::ALL[i],
                Weather::ALL[j]
            );
        }
    }
}

/// Mean colour of the pixels of a kind within `max_dist` metres.
fn mean_colour(
    img: &l2d_vehicle::Image,
    surf: &[Surface],
    pick: impl Fn(&Surface) -> bool,
) -> Option<[f32; 3]> {
    let mut sum = [0.0_f64; 3];
    let mut n = 0;
    for (k, s) in surf.iter().enumerate() {
        if pick(s) {
            for (acc, v) in sum.iter_mut().zip(&img.data[3 * k..3 * k + 3]) {
                *acc += *v as f64;
            }
            n += 1;
        }
    }
    (n >= 8).then(|| {
        [
            (sum[0] / n as f64) as f32,
            (sum[1] / n as f64) as f32,
            (sum[2] / n as f64) as f32,
        ]
    })
}

#[test]
fn the_lane_stands_out_in_every_weather() {
    let cam = CameraConfig::default();
    for w in Weather::ALL {
        for seed in 0..8 {
            let sim = SimConfig {
                weather: Some(w),
                ..Default::default()
            };
            let world = Routes::new(&sim, seed).world(EpisodeKind::Test { start_m: 3.0 }, &cam);
            let mut img = l2d_vehicle::Image::default();
            world.render(&mut img);
            let surf = world.surfaces();
            let near = 12.0;
            let lane = mean_colour(
                &img,
                &surf,
                |s| matches!(s, Surface::Lane { dist_m } if *dist_m < near),
            )
            .expect("the lane is in view");
            // Its boundary: the lines, or the roadside where there are none.
            let edge = mean_colour(&img, &surf, |s| {
                matches!(s, Surface::Marking { dist_m } | Surface::Roadside { dist_m } if *dist_m < near)
            })
            .expect("the lane's boundary is in view");
            let d = ((lane[0] - edge[0]).powi(2)
                + (lane[1] - edge[1]).powi(2)
                + (lane[2] - edge[2]).powi(2))
            .sqrt();
            assert!(
                d > 20.0,
                "{w} seed {seed}: lane {lane:?} vs boundary {edge:?} (distance {d})"
            );
            let lane_px = surf
                .iter()
                .filter(|s| matches!(s, Surface::Lane { .. }))
                .count();
            assert!(
                lane_px > 64 * 64 / 5,
                "{w} seed {seed}: the lane fills only {lane_px} pixels"
            );
        }
    }
}

#[test]
fn test_episodes_start_at_the_lane_centre_where_asked() {
    let mut v = car(3);
    v.wait_for_reset(EpisodeKind::Test { start_m: 120.0 })
        .unwrap();
    let t = v.world().unwrap().truth();
    assert!((t.progress_m - 120.0).abs() < 0.01, "{t:?}");
    assert!(
        t.lateral_offset_m.abs() < 1e-3 && t.heading_error_rad.abs() < 1e-3,
        "{t:?}"
    );
    let s = v.step(act(0.0, 5.0)).unwrap();
    assert!(s.reward_m >= 0.0 && s.reward_m < 0.2, "{}", s.reward_m);
    let t = s.truth.unwrap();
    assert!((t.progress_m - 120.0 - s.reward_m).abs() < 1e-3);
}

#[test]
fn leaving_the_lane_is_a_disengagement() {
    let mut v = car(4);
    v.wait_for_reset(EpisodeKind::Test { start_m: 10.0 })
        .unwrap();
    let w = v.world_mut().unwrap();
    assert_eq!(w.safety_driver(), None);
    // Lane half-width minus half the car, plus the margin: just inside, then just outside.
    let lane = w.road().lane_width_m();
    let limit = 0.5 * lane - 0.62 + 0.25;
    w.place(10.0, limit - 0.05, 0.0);
    assert_eq!(w.safety_driver(), None);
    w.place(10.0, -(limit + 0.05), 0.0);
    assert_eq!(w.safety_driver(), Some(DisengageReason::LeftLane));
    w.place(10.0, limit + 0.05, 0.0);
    w.set_speed_mps(2.0);
    let s = v.step(act(0.0, 8.0)).unwrap();
    assert_eq!(
        s.end,
        Some(EpisodeEnd::Disengaged(DisengageReason::LeftLane))
    );
    assert!(s.end.unwrap().is_disengagement());
    assert_eq!(
        v.world().unwrap().speed_kmh(),
        0.0,
        "the safety driver stops the car"
    );
    assert!(v.step(act(0.0, 8.0)).is_err(), "no steps after the end");
}

#[test]
fn a_training_margin_ends_training_episodes_only() {
    // Conservative termination: with a training margin of -0.3 m the safety driver takes
    // over in training where a test drive keeps going.
    let sim = SimConfig {
        train_lane_exit_margin_m: Some(-0.3),
        ..Default::default()
    };
    let mut v = SimVehicle::new(&sim, &CameraConfig::default(), &ControlConfig::default(), 4);
    let mut check = |kind: EpisodeKind, start: f32| {
        v.wait_for_reset(kind).unwrap();
        let w = v.world_mut().unwrap();
        let lane = w.road().lane_width_m();
        let (test_limit, train_limit) = (0.5 * lane - 0.62 + 0.25, 0.5 * lane - 0.62 - 0.3);
        w.place(start, train_limit - 0.05, 0.0);
        assert_eq!(w.safety_driver(), None, "{kind:?}");
        w.place(start, train_limit + 0.05, 0.0);
        let between = w.safety_driver();
        w.place(start, test_limit + 0.05, 0.0);
        assert_eq!(w.safety_driver(), Some(DisengageReason::LeftLane));
        between
    };
    assert_eq!(
        check(EpisodeKind::Train { episode: 0 }, 10.0),
        Some(DisengageReason::LeftLane)
    );
    assert_eq!(check(EpisodeKind::Test { start_m: 10.0 }, 10.0), None);
}

#[test]
fn pointing_off_the_road_is_a_disengagement() {
    let mut v = car(4);
    v.wait_for_reset(EpisodeKind::Test { start_m: 10.0 })
        .unwrap();
    let w = v.world_mut().unwrap();
    w.place(10.0, 0.0, 30f32.to_radians());
    assert_eq!(
        w.safety_driver(),
        None,
        "30° in the lane centre is still in the lane"
    );
    w.place(10.0, 0.0, -40f32.to_radians());
    // At 40° the car's corners may also cross the lane edge; either way the driver takes over.
    let r = w.safety_driver();
    assert!(r.is_some());
    // A wider lane margin isolates the heading check.
    let sim = SimConfig {
        lane_exit_margin_m: 5.0,
        ..Default::default()
    };
    let mut v = SimVehicle::new(&sim, &CameraConfig::default(), &ControlConfig::default(), 4);
    v.wait_for_reset(EpisodeKind::Test { start_m: 10.0 })
        .unwrap();
    v.world_mut().unwrap().place(10.0, 0.0, 40f32.to_radians());
    let s = v.step(act(0.0, 5.0)).unwrap();
    assert_eq!(
        s.end,
        Some(EpisodeEnd::Disengaged(DisengageReason::HeadingOff))
    );
}

#[test]
fn actions_are_clamped_and_nan_stops_the_car() {
    let mut v = car(6);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let s = v.step(act(5.0, 99.0)).unwrap();
    assert_eq!(s.applied, act(1.0, 10.0));
    let s = v.step(act(-5.0, -3.0)).unwrap();
    assert_eq!(s.applied, act(-1.0, 0.0));
    let mut v = car(6);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    for _ in 0..20 {
        v.step(act(0.0, 8.0)).unwrap();
    }
    assert!(v.world().unwrap().speed_kmh() > 5.0);
    let s = v.step(act(f32::NAN, 8.0)).unwrap();
    assert_eq!(s.end, Some(EpisodeEnd::InvalidAction));
    assert_eq!(s.obs.speed_kmh, 0.0, "the car is stopped");
    assert_eq!(s.reward_m, 0.0);
    assert_eq!(s.applied.speed_setpoint_kmh, 0.0);
    assert!(v.step(act(0.0, 8.0)).is_err());
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let s = v.step(act(0.0, f32::INFINITY)).unwrap();
    assert_eq!(s.end, Some(EpisodeEnd::InvalidAction));
}

#[test]
fn speed_controller_in_the_loop_holds_the_limit() {
    let mut v = car(8);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let mut truth = GroundTruth::default();
    let mut max = 0.0_f32;
    let mut speeds = Vec::new();
    for _ in 0..150 {
        let s = v.step(lane_follower(&truth, 10.0)).unwrap();
        truth = s.truth.unwrap();
        max = max.max(s.obs.speed_kmh);
        speeds.push(s.obs.speed_kmh);
        assert_eq!(s.end, None);
    }
    assert!(max <= 10.5, "speed reached {max} km/h");
    let settled = &speeds[40..];
    assert!(
        settled.iter().all(|v| (v - 10.0).abs() < 0.3),
        "not settled at 10 km/h: {settled:?}"
    );
    // A set-point above the limit (allowed by a looser config) ends the episode.
    let ctl = ControlConfig {
        max_setpoint_kmh: 20.0,
        ..Default::default()
    };
    let mut v = SimVehicle::new(&SimConfig::default(), &CameraConfig::default(), &ctl, 8);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let mut truth = GroundTruth::default();
    let end = (0..100)
        .find_map(|_| {
            let s = v.step(lane_follower(&truth, 20.0)).unwrap();
            truth = s.truth.unwrap();
            s.end
        })
        .unwrap();
    assert_eq!(end, EpisodeEnd::SpeedLimit);
}

#[test]
fn time_limit_and_route_end_end_episodes() {
    let sim = SimConfig {
        time_limit_s: 3.0,
        ..Default::default()
    };
    let mut v = SimVehicle::new(&sim, &CameraConfig::default(), &ControlConfig::default(), 2);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let mut n = 0;
    let end = loop {
        n += 1;
        if let Some(e) = v.step(act(0.0, 3.0)).unwrap().end {
            break e;
        }
    };
    assert_eq!(end, EpisodeEnd::TimeLimit);
    assert_eq!(n, 30);
    assert!(!end.is_disengagement());
    // Near the end of the route, with a lane keeper.
    let mut v = car(2);
    v.wait_for_reset(EpisodeKind::Test { start_m: 245.0 })
        .unwrap();
    let mut truth = v.world().unwrap().truth();
    let end = (0..200)
        .find_map(|_| {
            let s = v.step(lane_follower(&truth, 8.0)).unwrap();
            truth = s.truth.unwrap();
            s.end
        })
        .unwrap();
    assert_eq!(end, EpisodeEnd::RouteComplete);
    assert!(truth.progress_m >= 250.0);
}

#[test]
fn training_roads_depend_only_on_the_episode_index() {
    let run = |v: &mut SimVehicle, episode: u64| {
        let mut frames = vec![
            v.wait_for_reset(EpisodeKind::Train { episode })
                .unwrap()
                .image,
        ];
        for k in 0..15 {
            frames.push(v.step(act(0.1 * (k as f32).cos(), 7.0)).unwrap().obs.image);
        }
        (frames, v.world().unwrap().road().seed())
    };
    let mut v = car(21);
    let (a3, seed3) = run(&mut v, 3);
    let (a4, seed4) = run(&mut v, 4);
    assert_ne!(seed3, seed4);
    assert_ne!(a3[0], a4[0]);
    // Undo and redo: episode 3 again, on the same vehicle or a fresh one.
    assert_eq!(run(&mut v, 3), (a3.clone(), seed3));
    assert_eq!(run(&mut car(21), 3).0, a3);
    // A configured training seed overrides the run seed.
    let sim = SimConfig {
        train_road_seed: Some(77),
        ..Default::default()
    };
    let mut w = SimVehicle::new(
        &sim,
        &CameraConfig::default(),
        &ControlConfig::default(),
        21,
    );
    assert_ne!(run(&mut w, 3).1, seed3);
}

/// `train_on_test_route`: every training episode is the test route, from its start.
#[test]
fn training_on_the_test_route() {
    let sim = SimConfig {
        train_on_test_route: true,
        ..Default::default()
    };
    let (cam, ctl) = (CameraConfig::default(), ControlConfig::default());
    let mut v = SimVehicle::new(&sim, &cam, &ctl, 21);
    let test = v
        .wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let test_seed = v.world().unwrap().road().seed();
    assert_eq!(test_seed, v.routes().test_seed());
    for episode in [0, 3] {
        let obs = v.wait_for_reset(EpisodeKind::Train { episode }).unwrap();
        assert_eq!(v.world().unwrap().road().seed(), test_seed);
        assert!(v.world().unwrap().truth().progress_m.abs() < 0.1);
        assert_eq!(obs.image, test.image);
    }
    // Without it, the training roads are not the test route.
    let mut w = SimVehicle::new(&SimConfig::default(), &cam, &ctl, 21);
    w.wait_for_reset(EpisodeKind::Train { episode: 0 }).unwrap();
    assert_ne!(w.world().unwrap().road().seed(), test_seed);
}

/// Drive the test route as the paper's Table I does: after a disengagement the next test
/// episode continues from where the car stopped. Returns metres per disengagement and the
/// distance of the first episode.
fn test_drive(seed: u64, mut policy: impl FnMut(&GroundTruth) -> Action) -> (f32, f32, usize) {
    // The policies here never look at the frame: a tiny one keeps the test fast.
    let cam = CameraConfig {
        width: 8,
        height: 8,
        ..Default::default()
    };
    let mut v = SimVehicle::new(&SimConfig::default(), &cam, &ControlConfig::default(), seed);
    let mut start = 0.0_f32;
    let mut disengagements = 0;
    let mut first = None;
    for _ in 0..200 {
        v.wait_for_reset(EpisodeKind::Test { start_m: start })
            .unwrap();
        let mut truth = v.world().unwrap().truth();
        let end = loop {
            let s = v.step(policy(&truth)).unwrap();
            truth = s.truth.unwrap();
            if let Some(e) = s.end {
                break e;
            }
        };
        first.get_or_insert(truth.progress_m);
        if end == EpisodeEnd::RouteComplete {
            break;
        }
        assert!(end.is_disengagement(), "{end:?}");
        disengagements += 1;
        // Continue a little further on (the safety driver re-centres the car there).
        start = truth.progress_m + 0.5;
    }
    (
        250.0 / disengagements.max(1) as f32,
        first.unwrap(),
        disengagements,
    )
}

#[test]
fn zero_and_random_policies_fail_early_and_a_lane_keeper_gets_through() {
    let mut zero_fail = 0;
    let mut random_fail = 0;
    let (mut zero_mpd, mut random_mpd) = (0.0, 0.0);
    for seed in 0..10 {
        let (mpd, first, _) = test_drive(seed, |_| act(0.0, 8.0));
        zero_mpd += mpd / 10.0;
        if first < 250.0 {
            zero_fail += 1;
        }
        // Ornstein-Uhlenbeck steering noise, θ 0.6, σ 0.4, one update per policy step.
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut x = 0.0_f32;
        let (mpd, first, _) = test_drive(seed, |_| {
            let n: f32 = StandardNormal.sample(&mut rng);
            x += 0.6 * (0.0 - x) + 0.4 * n;
            act(x, 8.0)
        });
        random_mpd += mpd / 10.0;
        if first < 250.0 {
            random_fail += 1;
        }
        let (_, first, dis) = test_drive(seed, |t| lane_follower(t, 10.0));
        assert_eq!(
            dis, 0,
            "seed {seed}: the lane keeper was taken over at {first} m"
        );
    }
    eprintln!("zero policy: {zero_mpd:.1} m per disengagement; random: {random_mpd:.1} m");
    assert!(
        zero_fail >= 8,
        "the zero policy drove the whole route on {} of 10 seeds",
        10 - zero_fail
    );
    assert!(
        random_fail >= 8,
        "the random policy drove the whole route on {} of 10 seeds",
        10 - random_fail
    );
    assert!(
        zero_mpd < 80.0 && random_mpd < 40.0,
        "zero {zero_mpd}, random {random_mpd}"
    );
}
