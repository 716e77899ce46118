//! The simulator's output pinned to the byte: hashes of rendered frames (seeds, weathers,
//! poses, frame sizes, camera mounts) and of driven trajectories (every tick's car state,
//! reward, end and ground truth) recorded with the code of 2026-12-20, before the renderer
//! and dynamics were optimised. The project's measured record and other tests depend on these
//! exact bytes, so a speed-up that changes one of them is not taken.
//!
//! When one of these fails, the simulator's output changed: find out why before touching the
//! expected value.

use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::bench::lane_follower;
use l2d_vehicle::sim::{Routes, SimConfig, SimVehicle, Traffic, Weather};
use l2d_vehicle::{Action, EpisodeKind, Image, Step, Vehicle};

/// FNV-1a over bytes, enough to tell any change.
#[derive(Clone, Copy)]
struct Fnv(u64);

impl Fnv {
    fn new() -> Fnv {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= u64::from(x);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn f32(&mut self, v: f32) {
        self.bytes(&v.to_bits().to_le_bytes());
    }
    fn image(&mut self, img: &Image) {
        self.bytes(&(img.width as u64).to_le_bytes());
        self.bytes(&(img.height as u64).to_le_bytes());
        self.bytes(&img.data);
    }
}

fn frame(seed: u64, weather: Option<Weather>, start_m: f32, cam: &CameraConfig) -> Image {
    frame_with(
        &SimConfig {
            weather,
            ..Default::default()
        },
        seed,
        start_m,
        cam,
    )
}

fn frame_with(sim: &SimConfig, seed: u64, start_m: f32, cam: &CameraConfig) -> Image {
    let mut routes = Routes::new(sim, seed);
    let world = routes.world(EpisodeKind::Test { start_m }, cam);
    let mut img = Image::new(cam.width, cam.height);
    world.render(&mut img);
    img
}

fn cam(width: usize, height: usize) -> CameraConfig {
    CameraConfig {
        width,
        height,
        ..Default::default()
    }
}

/// The test-route frames of `sim render`: every weather, several seeds and places along the
/// route, at the model's 64×64 and at other sizes and camera mounts.
#[test]
fn rendered_frames_are_unchanged() {
    let mut h = Fnv::new();
    let mut per_weather = Vec::new();
    for w in Weather::ALL {
        let mut hw = Fnv::new();
        for seed in [0_u64, 1, 4, 17, 123_456_789] {
            for start_m in [0.0_f32, 37.5, 181.25] {
                hw.image(&frame(seed, Some(w), start_m, &cam(64, 64)));
            }
        }
        per_weather.push((w.name(), hw.0));
        h.bytes(&hw.0.to_le_bytes());
    }
    // Each seed's own weather, other frame sizes (odd, wide, tall, large) and mounts.
    for seed in [2_u64, 3, 5] {
        for (w, hgt) in [(64, 64), (96, 72), (33, 47), (160, 120), (7, 5)] {
            h.image(&frame(seed, None, 12.0, &cam(w, hgt)));
        }
        let odd = CameraConfig {
            mount_height_m: 1.1,
            pitch_deg: 7.0,
            hfov_deg: 120.0,
            ..cam(80, 60)
        };
        h.image(&frame(seed, None, 99.0, &odd));
    }
    // Keep-right roads and a training road.
    let right = SimConfig {
        traffic: Traffic::Right,
        ..Default::default()
    };
    h.image(&frame_with(&right, 8, 20.0, &cam(64, 64)));
    let mut routes = Routes::new(&SimConfig::default(), 9);
    let world = routes.world(EpisodeKind::Train { episode: 3 }, &cam(64, 64));
    let mut img = Image::new(64, 64);
    world.render(&mut img);
    h.image(&img);
    let expected_per_weather: [(&str, u64); 5] = [
        ("clear", 0x9ee172427d935c19),
        ("overcast", 0x4781d7faaac1d615),
        ("dusk", 0x93bbe3b3ff9dddb7),
        ("fog", 0x8665ede014d174e1),
        ("rain", 0xe4d60688403605e7),
    ];
    assert_eq!(per_weather, expected_per_weather, "frames per weather");
    assert_eq!(h.0, 0x4c87_9751_ecac_b100, "all frames: {:#x}", h.0);
}

fn hash_step(h: &mut Fnv, v: &SimVehicle, s: &Step) {
    let c = v.world().unwrap().car();
    for x in [c.x, c.y, c.yaw, c.speed_mps, c.steering, c.pedal_force_n] {
        h.f32(x);
    }
    h.f32(s.reward_m);
    h.f32(s.applied.steering);
    h.f32(s.applied.speed_setpoint_kmh);
    h.f32(s.obs.speed_kmh);
    h.f32(s.obs.steering);
    let t = s.truth.unwrap();
    h.f32(t.lateral_offset_m);
    h.f32(t.heading_error_rad);
    h.f32(t.progress_m);
    h.bytes(s.end.map(|e| e.label()).unwrap_or_default().as_bytes());
}

/// Trajectories through the whole vehicle (limiter, PID, 10 ticks, safety driver): a lane
/// keeper, a weaving open-loop driver and full lock, on training roads and the test route,
/// every frame hashed on the way (rendered at the moving poses).
#[test]
fn trajectories_are_unchanged() {
    let ctl = ControlConfig::default();
    let mut all = Fnv::new();
    let mut per_seed = Vec::new();
    for seed in [1_u64, 4, 29] {
        let mut h = Fnv::new();
        let mut frames = Fnv::new();
        let mut v = SimVehicle::new(&SimConfig::default(), &cam(64, 64), &ctl, seed);
        let kinds = [
            EpisodeKind::Train { episode: 0 },
            EpisodeKind::Train { episode: 5 },
            EpisodeKind::Test { start_m: 0.0 },
            EpisodeKind::Test { start_m: 120.0 },
        ];
        for (k, kind) in kinds.into_iter().enumerate() {
            let obs = v.wait_for_reset(kind).unwrap();
            frames.image(&obs.image);
            let mut truth = v.world().unwrap().truth();
            for n in 0..300 {
                let a = match k {
                    0 | 2 => lane_follower(&truth, 10.0),
                    1 => Action {
                        steering: 0.6 * (n as f32 * 0.15).sin(),
                        speed_setpoint_kmh: 6.0 + 4.0 * (n as f32 * 0.05).cos(),
                    },
                    _ => Action {
                        steering: if n < 20 { 0.0 } else { -1.0 },
                        speed_setpoint_kmh: 9.0,
                    },
                };
                let s = v.step(a).unwrap();
                hash_step(&mut h, &v, &s);
                frames.image(&s.obs.image);
                truth = s.truth.unwrap();
                if s.end.is_some() {
                    break;
                }
            }
        }
        per_seed.push((seed, h.0, frames.0));
        all.bytes(&h.0.to_le_bytes());
        all.bytes(&frames.0.to_le_bytes());
    }
    let expected: [(u64, u64, u64); 3] = [
        (1, 0xc5e124351206324, 0x8c9b88e1f9f6cebb),
        (4, 0x78f470d2db3cc58c, 0xf8d379114902da25),
        (29, 0xc1b6fee25909dc21, 0x906cf51e74b9e3c2),
    ];
    assert_eq!(per_seed, expected, "(seed, trajectory, frames)");
}
