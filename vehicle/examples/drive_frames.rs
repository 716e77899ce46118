//! Drive a road with the ground-truth lane keeper and save every n-th camera frame, to look
//! at what the agent sees along a drive:
//! `cargo run --release -p l2d-vehicle --example drive_frames -- SEED EPISODE EVERY OUT_DIR [WxH]`
//! (EPISODE `test` drives the test route).

use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::bench::lane_follower;
use l2d_vehicle::sim::{SimConfig, SimVehicle};
use l2d_vehicle::{EpisodeKind, GroundTruth, Vehicle};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let seed: u64 = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let kind = match a.get(2).map(String::as_str) {
        None | Some("test") => EpisodeKind::Test { start_m: 0.0 },
        Some(e) => EpisodeKind::Train {
            episode: e.parse()?,
        },
    };
    let every: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(20);
    let out = std::path::PathBuf::from(a.get(4).map_or("frames", String::as_str));
    let mut cam = CameraConfig::default();
    if let Some((w, h)) = a.get(5).and_then(|s| s.split_once('x')) {
        (cam.width, cam.height) = (w.parse()?, h.parse()?);
    }
    std::fs::create_dir_all(&out)?;
    let mut car = SimVehicle::new(&SimConfig::default(), &cam, &ControlConfig::default(), seed);
    car.wait_for_reset(kind)?;
    let mut truth = GroundTruth::default();
    for k in 0.. {
        let step = car.step(lane_follower(&truth, 10.0))?;
        truth = step.truth.unwrap_or_default();
        if k % every == 0 {
            step.obs.image.save_png(out.join(format!("{k:05}.png")))?;
        }
        if let Some(end) = step.end {
            eprintln!("{} after {:.1} m", end.label(), truth.progress_m);
            break;
        }
    }
    Ok(())
}
