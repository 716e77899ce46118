//! The simulator benchmark: policy steps per second on one thread, rendering included, and
//! the ground-truth lane follower it drives with (also a reference driver for tests).

use std::time::{Duration, Instant};

use serde::Serialize;

use super::{SimConfig, SimVehicle};
use crate::camera::CameraConfig;
use crate::control::ControlConfig;
use crate::{Action, EpisodeKind, GroundTruth, Vehicle};

/// A reference driver that sees the ground truth: steering from lateral offset and heading
/// error (a proportional lane keeper). It shows that a road is drivable; the agent never
/// gets the truth.
pub fn lane_follower(truth: &GroundTruth, speed_setpoint_kmh: f32) -> Action {
    let steering = -(1.0 * truth.lateral_offset_m + 2.5 * truth.heading_error_rad);
    Action {
        steering: steering.clamp(-1.0, 1.0),
        speed_setpoint_kmh,
    }
}

/// The result of [`steps_per_second`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BenchResult {
    /// Policy steps simulated (10 controller ticks and one rendered frame each).
    pub steps: u64,
    /// Episodes started (each builds a new training road).
    pub episodes: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Policy steps per second of wall-clock time.
    pub steps_per_s: f64,
    /// CPU seconds this thread used (Linux; `None` elsewhere). On a loaded machine the
    /// thread gets less than a core and `steps / cpu_seconds` is the one-core figure.
    pub cpu_seconds: Option<f64>,
}

impl BenchResult {
    /// Policy steps per second of this thread's CPU time, when known.
    pub fn steps_per_cpu_s(&self) -> Option<f64> {
        self.cpu_seconds
            .filter(|&c| c > 0.0)
            .map(|c| self.steps as f64 / c)
    }
}

/// CPU time used by the calling thread so far, seconds (Linux `/proc/thread-self/stat`,
/// 10 ms resolution); `None` where that file is missing.
pub fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the command name in parentheses: state is field 3, utime 14, stime 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Drive training episodes with [`lane_follower`] on this thread for at least `duration`
/// (and 200 steps) and count policy steps per second, road generation at each reset and
/// rendering at every step included.
pub fn steps_per_second(
    sim: &SimConfig,
    cam: &CameraConfig,
    ctl: &ControlConfig,
    seed: u64,
    duration: Duration,
) -> anyhow::Result<BenchResult> {
    let mut car = SimVehicle::new(sim, cam, ctl, seed);
    let cpu0 = thread_cpu_seconds();
    let start = Instant::now();
    let (mut steps, mut episodes) = (0_u64, 0_u64);
    let mut checksum = 0_u64;
    'outer: loop {
        let mut obs = car.wait_for_reset(EpisodeKind::Train { episode: episodes })?;
        episodes += 1;
        let mut truth = GroundTruth::default();
        loop {
            let step = car.step(lane_follower(&truth, ctl.max_setpoint_kmh))?;
            steps += 1;
            truth = step.truth.unwrap_or_default();
            obs.image = step.obs.image;
            checksum = checksum.wrapping_add(obs.image.data[obs.image.data.len() / 2] as u64);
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
    tracing::debug!(checksum, "sim bench done");
    Ok(BenchResult {
        steps,
        episodes,
        seconds,
        steps_per_s: steps as f64 / seconds,
        cpu_seconds,
    })
}
