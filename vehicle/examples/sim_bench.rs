//! Simulator speed without building the whole program (handy under `perf`):
//! `cargo run --release -p l2d-vehicle --example sim_bench [seconds]`.

use std::time::Duration;

use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::SimConfig;
use l2d_vehicle::sim::bench::steps_per_second;

fn main() -> anyhow::Result<()> {
    let secs: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let r = steps_per_second(
        &SimConfig::default(),
        &CameraConfig::default(),
        &ControlConfig::default(),
        0,
        Duration::from_secs_f64(secs),
    )?;
    let cpu = r
        .steps_per_cpu_s()
        .map_or(String::new(), |c| format!(", {c:.0} per CPU-second"));
    eprintln!(
        "{:.0} policy steps/s{cpu} ({} steps, {} episodes, {:.2} s)",
        r.steps_per_s, r.steps, r.episodes, r.seconds
    );
    Ok(())
}
