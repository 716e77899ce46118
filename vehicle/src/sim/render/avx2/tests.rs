use std::sync::Arc;

use super::*;
use crate::camera::CameraConfig;
use crate::sim::noise;
use crate::sim::road::{Road, Traffic};
use crate::sim::weather::{Atmosphere, Weather};

fn lanes_u32(v: I) -> [u32; 8] {
    let mut out = [0_u32; 8];
    // SAFETY: `out` holds eight `u32`.
    unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), v.0) };
    out
}

/// The lane helpers against the scalar functions they replace, over awkward inputs.
#[test]
fn lane_helpers_match_scalar() {
    if !available() {
        eprintln!("no AVX2 on this CPU: the SIMD path is never taken here");
        return;
    }
    let xs: Vec<f32> = (0..4096)
        .map(|i| {
            let h = noise::hash2(i, 7, 99);
            match i % 4 {
                0 => (h >> 8) as f32 * 1e-3 - 8000.0,
                1 => (i - 2048) as f32 * 0.5,
                2 => f32::from_bits(h & 0x4fff_ffff) * if h & 1 == 0 { 1.0 } else { -1.0 },
                _ => (i as f32 - 2000.0) * 1e-4,
            }
        })
        .collect();
    for (c, x8) in xs.chunks_exact(8).enumerate() {
        let y8: Vec<f32> = x8.iter().map(|x| x * 0.37 + 3.1).collect();
        let h8: [u32; 8] = std::array::from_fn(|j| noise::hash2(c as i32, j as i32, 5));
        // SAFETY: the CPU has AVX2, checked above.
        let (fl, v2, hs, m5) = unsafe {
            let (x, y) = (load(x8, 0), load(&y8, 0));
            let h = I(_mm256_loadu_si256(h8.as_ptr().cast()));
            (
                lanes_u32(floor(x)),
                store(value2(x, y, 0x5eed + c as u32)),
                lanes_u32(hash2(floor(x), floor(y), c as u32)),
                lanes_u32(mod5(h)),
            )
        };
        for j in 0..8 {
            let (x, y) = (x8[j], y8[j]);
            assert_eq!(fl[j] as i32, noise::fast_floor(x), "floor {x}");
            let want = noise::value2(x, y, 0x5eed + c as u32);
            assert_eq!(v2[j].to_bits(), want.to_bits(), "value2 {x} {y}");
            let want = noise::hash2(noise::fast_floor(x), noise::fast_floor(y), c as u32);
            assert_eq!(hs[j], want);
            assert_eq!(m5[j], h8[j] % 5, "{}", h8[j]);
        }
    }
    for h in [
        0,
        1,
        4,
        5,
        6,
        u32::MAX,
        u32::MAX - 1,
        0x8000_0000,
        0xcccc_cccc,
    ] {
        // SAFETY: as above.
        let m = unsafe { lanes_u32(mod5(isplat(h as i32))) };
        assert_eq!(m, [h % 5; 8]);
    }
}

/// Whole frames from the SIMD path and the scalar path, byte for byte: roads of every
/// style the seeds give, every weather, on and off the road, heading along and across it,
/// at several frame sizes (including ones that are not a multiple of eight pixels).
#[test]
fn simd_frames_equal_scalar_frames() {
    if !available() {
        eprintln!("no AVX2 on this CPU: the SIMD path is never taken here");
        return;
    }
    let cams = [
        CameraConfig::default(),
        CameraConfig {
            width: 33,
            height: 47,
            ..Default::default()
        },
        CameraConfig {
            width: 160,
            height: 120,
            mount_height_m: 1.1,
            pitch_deg: 7.0,
            hfov_deg: 120.0,
            ..Default::default()
        },
        // Pixels small enough for the clouds' fine octave.
        CameraConfig {
            width: 320,
            height: 64,
            hfov_deg: 30.0,
            pitch_deg: -1.0,
            ..Default::default()
        },
    ];
    let mut frames = 0;
    for seed in 0..15_u64 {
        let traffic = if seed % 3 == 2 {
            Traffic::Right
        } else {
            Traffic::Left
        };
        let road = Arc::new(Road::generate(seed, 300.0, traffic));
        let weather = Weather::ALL[seed as usize % 5];
        let scene = Scene::new(road.clone(), Atmosphere::new(weather, seed));
        for (ci, cfg) in cams.iter().enumerate() {
            let cam = Camera::new(cfg);
            let haze = scene.haze(&cam);
            let (mut a, mut b) = (
                Image::new(cam.width, cam.height),
                Image::new(cam.width, cam.height),
            );
            for s in [0.0, 61.3, 187.9] {
                for lat in [-5.0, -1.2, 0.0, 0.9, 3.5, 45.0] {
                    for dyaw in [-0.7, 0.0, 0.2, 1.9] {
                        if ci >= 2 && dyaw != 0.2 {
                            continue;
                        }
                        let p = road.point_at(s, lat);
                        let yaw = road.pose_at(s).heading_rad + dyaw;
                        let fr = scene.frame(&cam, p[0], p[1], yaw);
                        scene.render_scalar(&cam, &haze, &fr, &mut a);
                        // SAFETY: the CPU has AVX2, checked above.
                        unsafe { render(&scene, &cam, &haze, &fr, &mut b) };
                        if let Some(i) = (0..a.data.len()).find(|&i| a.data[i] != b.data[i]) {
                            panic!(
                                "seed {seed} {weather} camera {ci} s {s} lat {lat} dyaw {dyaw}: \
                                 pixel {} channel {}: scalar {} simd {}",
                                i / 3,
                                i % 3,
                                a.data[i],
                                b.data[i]
                            );
                        }
                        frames += 1;
                    }
                }
            }
        }
    }
    assert!(frames > 500);
}
