//! The CAN car's benchmark: policy steps per second over `--can-interface sim` (controller,
//! frames both ways, strict decoding, the simulated ECU and the renderer, in lock-step
//! simulated time on one thread), with the simulator's lane follower driving.

use std::time::{Duration, Instant};

use super::{CanConfig, CanVehicle};
use crate::camera::CameraConfig;
use crate::control::ControlConfig;
use crate::sim::SimConfig;
use crate::sim::bench::{BenchResult, lane_follower, thread_cpu_seconds};
use crate::{EpisodeKind, GroundTruth, Vehicle};

/// Drive training episodes over the simulated CAN bus for at least `duration` (and 200
/// steps) and count policy steps per second (resets, road generation and rendering
/// included). `can.interface` is forced to `sim`.
pub fn steps_per_second(
    can: &CanConfig,
    ctl: &ControlConfig,
    cam: &CameraConfig,
    sim: &SimConfig,
    seed: u64,
    duration: Duration,
) -> anyhow::Result<BenchResult> {
    let can = CanConfig {
        interface: super::SIM_INTERFACE.into(),
        ..can.clone()
    };
    let mut car = CanVehicle::new(&can, ctl, cam, sim, seed)?;
    let cpu0 = thread_cpu_seconds();
    let start = Instant::now();
    let (mut steps, mut episodes) = (0_u64, 0_u64);
    'outer: loop {
        car.wait_for_reset(EpisodeKind::Train { episode: episodes })?;
        episodes += 1;
        let mut truth = GroundTruth::default();
        loop {
            let step = car.step(lane_follower(&truth, ctl.max_setpoint_kmh))?;
            steps += 1;
            truth = step.truth.unwrap_or_default();
            if steps >= 200 && start.elapsed() >= duration {
                break 'outer;
            }
            if step.end.is_some() {
                break;
            }
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let cpu_seconds = match (cpu0, thread_cpu_seconds()) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    Ok(BenchResult {
        steps,
        episodes,
        seconds,
        steps_per_s: steps as f64 / seconds,
        cpu_seconds,
    })
}
