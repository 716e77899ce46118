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

/// The real-time controller's timing over a run ([`controller_timing`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ControllerTiming {
    /// Median tick period, milliseconds.
    pub period_p50_ms: f64,
    /// 99th percentile of the tick period, milliseconds.
    pub period_p99_ms: f64,
    /// The latest a tick started after its schedule, milliseconds.
    pub max_late_ms: f64,
    /// Ticks that finished after the next one was due.
    pub deadline_misses: u64,
    /// Ticks measured.
    pub ticks: u64,
    /// Policy steps driven meanwhile.
    pub steps: u64,
    /// Episodes driven meanwhile.
    pub episodes: u64,
    /// The scheduling the controller thread got: `SCHED_FIFO <p>` or why not.
    pub priority: String,
}

/// The 100 Hz controller on its own real-time thread, as on a car: over the in-process bus
/// (with real timestamps) to the simulated ECU ticking on a second thread, driven through
/// [`crate::Vehicle`] by the simulator's lane follower from the calling thread for
/// `duration` of wall-clock time. Whatever else runs meanwhile (the caller's load) is what
/// the timing is measured under. Episodes that end are reset and driven again.
pub fn controller_timing(
    can: &CanConfig,
    ctl: &ControlConfig,
    cam: &CameraConfig,
    sim: &SimConfig,
    seed: u64,
    duration: Duration,
) -> anyhow::Result<ControllerTiming> {
    use crate::clock::{Clock, RealClock, SharedClock};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};

    let clock = Arc::new(RealClock::new());
    let (l2d_end, mut car_end) =
        super::SimBus::pair_with_clock("bench", Some(clock.clone() as SharedClock));
    let ecu = Arc::new(Mutex::new(super::ecu::SimEcu::new(
        sim,
        cam,
        seed,
        clock.clone(),
        Duration::from_secs_f32(ctl.policy_step_s),
    )));
    let camera = ecu.lock().expect("ecu lock").camera();
    let stop = Arc::new(AtomicBool::new(false));
    let tick = Duration::from_secs_f32(ctl.tick_s());
    let ecu_thread = {
        let (ecu, stop, clock, can) = (ecu.clone(), stop.clone(), clock.clone(), can.clone());
        std::thread::Builder::new()
            .name("sim-ecu".into())
            .spawn(move || {
                // The simulated car stands for hardware off this computer: it runs at the
                // controller's priority where the OS allows, so that it is not what fails.
                // One below the controller's, so that the controller preempts it.
                if can.realtime_priority > 1 {
                    super::realtime::set_realtime_priority(can.realtime_priority as i32 - 1);
                }
                let mut next = clock.now();
                while !stop.load(Ordering::SeqCst) {
                    ecu.lock().expect("ecu lock").tick(tick, &mut car_end);
                    next += tick;
                    if let Some(w) = next.checked_sub(clock.now()) {
                        std::thread::sleep(w);
                    } else {
                        next = clock.now();
                    }
                }
            })?
    };
    let result = (|| {
        let can = CanConfig {
            interface: "bench".into(),
            log: None,
            ..can.clone()
        };
        let mut car =
            CanVehicle::with_transport(&can, ctl, cam, Box::new(l2d_end), camera, clock.clone())?;
        let start = Instant::now();
        let (mut steps, mut episodes) = (0u64, 0u64);
        let mut measuring = false;
        while start.elapsed() < duration + Duration::from_secs(1) {
            let kind = EpisodeKind::Train { episode: episodes };
            ecu.lock().expect("ecu lock").reset(kind);
            car.wait_for_reset(kind)?;
            episodes += 1;
            let mut truth = ecu
                .lock()
                .expect("ecu lock")
                .world()
                .map(|w| w.truth())
                .unwrap_or_default();
            loop {
                // One second of warm-up, then the measurement.
                if !measuring && start.elapsed() >= Duration::from_secs(1) {
                    car.tick_stats().expect("real-time").0.clear();
                    measuring = true;
                }
                let s = car.step(lane_follower(&truth, ctl.max_setpoint_kmh))?;
                steps += 1;
                truth = ecu
                    .lock()
                    .expect("ecu lock")
                    .world()
                    .map(|w| w.truth())
                    .unwrap_or_default();
                if s.end.is_some() || start.elapsed() >= duration + Duration::from_secs(1) {
                    break;
                }
            }
        }
        let (stats, prio) = car.tick_stats().expect("real-time");
        let ms = |d: Option<Duration>| d.map_or(f64::NAN, |d| d.as_secs_f64() * 1e3);
        let timing = ControllerTiming {
            period_p50_ms: ms(stats.period_quantile(0.5)),
            period_p99_ms: ms(stats.period_quantile(0.99)),
            max_late_ms: stats.max_late().as_secs_f64() * 1e3,
            deadline_misses: stats.misses(),
            ticks: stats.ticks(),
            steps,
            episodes,
            priority: match prio {
                Some(super::realtime::Priority::RealTime(p)) => format!("SCHED_FIFO {p}"),
                Some(super::realtime::Priority::Normal(why)) => format!("normal ({why})"),
                None => "unknown".into(),
            },
        };
        car.stop()?;
        Ok(timing)
    })();
    stop.store(true, Ordering::SeqCst);
    ecu_thread.join().ok();
    result
}
