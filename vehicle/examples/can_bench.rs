//! Policy steps per second of the simulator driven directly and over the simulated CAN bus.
//!
//! `cargo run --release -p l2d-vehicle --example can_bench [SECONDS]`

use std::time::Duration;

use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::can::CanConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::SimConfig;

fn main() -> anyhow::Result<()> {
    let secs: f64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(10.0);
    let d = Duration::from_secs_f64(secs);
    let (sim, cam, ctl, can) = (
        SimConfig::default(),
        CameraConfig::default(),
        ControlConfig::default(),
        CanConfig::default(),
    );
    for round in 0..3 {
        let direct = l2d_vehicle::sim::bench::steps_per_second(&sim, &cam, &ctl, 1, d)?;
        let over_can = l2d_vehicle::can::bench::steps_per_second(&can, &ctl, &cam, &sim, 1, d)?;
        let per_cpu = |r: &l2d_vehicle::sim::bench::BenchResult| {
            r.steps_per_cpu_s()
                .map_or_else(|| "?".into(), |v| format!("{v:.0}"))
        };
        println!(
            "round {round}: direct {:.0} steps/s ({} per CPU second, {} steps); over the sim CAN bus {:.0} steps/s ({} per CPU second, {} steps)",
            direct.steps_per_s,
            per_cpu(&direct),
            direct.steps,
            over_can.steps_per_s,
            per_cpu(&over_can),
            over_can.steps
        );
    }
    Ok(())
}
