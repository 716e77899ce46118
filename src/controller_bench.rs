//! `l2d bench --only controller`: the 100 Hz CAN controller's timing on its own real-time
//! thread (the simulated ECU on another), driven by the lane follower, while learners
//! optimise on every core. When the OS refuses the controller a real-time priority, the
//! fallback is applied as in a run: the optimisation pool's threads are niced (+10).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use l2d_vehicle::can::realtime::{Priority, probe_realtime};

use crate::config::Config;

/// How much the optimisation pool's threads are niced when the controller has no real-time
/// priority.
pub const OPTIMISER_NICE: i32 = 10;

/// Lower the priority of rayon's global pool threads (the optimisation) by
/// [`OPTIMISER_NICE`], so that the controller thread wins the cores; how many threads.
pub fn nice_optimiser_pool() -> usize {
    rayon::broadcast(|_| {
        // SAFETY: setpriority on the calling thread (who = 0 is this thread on Linux).
        unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, OPTIMISER_NICE) == 0 }
    })
    .into_iter()
    .filter(|ok| *ok)
    .count()
}

/// Run the controller benchmark for `seconds`; its JSON keys into `v` and a text line.
pub fn run(seconds: f64, cfg: &Config, v: &mut serde_json::Value) -> anyhow::Result<String> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let prio = probe_realtime(cfg.can.realtime_priority);
    let fallback = match &prio {
        Priority::RealTime(_) => None,
        Priority::Normal(_) => Some(nice_optimiser_pool()),
    };
    // The load: one learner per core optimising on rayon's pool (as the ensemble does).
    let stop = Arc::new(AtomicBool::new(false));
    let input = (3, cfg.camera.height, cfg.camera.width);
    let loads: Vec<_> = (0..cores)
        .map(|i| {
            let stop = stop.clone();
            let normal = fallback.is_some();
            let bc = l2d_agent::bench::LearnerBenchConfig {
                learner: cfg.learner.clone(),
                seed: i as u64,
                ..Default::default()
            };
            std::thread::spawn(move || {
                if normal {
                    // SAFETY: as in nice_optimiser_pool, for this thread.
                    unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, OPTIMISER_NICE) };
                }
                l2d_agent::bench::optimise_until(input, &bc, &stop)
            })
        })
        .collect();
    // Let the learners fill their replays and start optimising.
    std::thread::sleep(Duration::from_secs(2));
    let cpu0 = l2d_agent::bench::process_cpu_seconds();
    let t0 = Instant::now();
    let timing = l2d_vehicle::can::bench::controller_timing(
        &cfg.can,
        &cfg.control,
        &cfg.camera,
        &cfg.sim,
        cfg.seed,
        Duration::from_secs_f64(seconds),
    );
    let wall = t0.elapsed().as_secs_f64();
    let cpu = l2d_agent::bench::process_cpu_seconds()
        .zip(cpu0)
        .map(|(b, a)| b - a);
    stop.store(true, Ordering::SeqCst);
    let mut opt_steps = 0;
    for l in loads {
        opt_steps += l
            .join()
            .map_err(|_| anyhow::anyhow!("a load thread panicked"))?
            .context("the optimisation load failed")?;
    }
    let t = timing.context("the controller benchmark failed")?;
    let busy = cpu.map(|c| c / (wall * cores as f64));
    v["controller_period_p50_ms"] = serde_json::json!(t.period_p50_ms);
    v["controller_period_p99_ms"] = serde_json::json!(t.period_p99_ms);
    v["controller_max_late_ms"] = serde_json::json!(t.max_late_ms);
    v["controller_deadline_misses"] = serde_json::json!(t.deadline_misses);
    v["controller_ticks"] = serde_json::json!(t.ticks);
    v["controller_priority"] = serde_json::json!(t.priority);
    v["controller_optimiser_niced_threads"] = serde_json::json!(fallback);
    v["controller_load_optimise_steps"] = serde_json::json!(opt_steps);
    if let Some(b) = busy {
        v["controller_load_cpu_fraction"] = serde_json::json!((b * 100.0).round() / 100.0);
    }
    Ok(format!(
        "controller: period p50 {:.2} ms, p99 {:.2} ms, max late {:.2} ms, {} deadline misses \
         in {} ticks ({}; {} policy steps, {} optimisation steps on {cores} cores{})",
        t.period_p50_ms,
        t.period_p99_ms,
        t.max_late_ms,
        t.deadline_misses,
        t.ticks,
        t.priority,
        t.steps,
        opt_steps,
        busy.map_or(String::new(), |b| format!(", CPU {:.0}% busy", b * 100.0))
    ))
}
