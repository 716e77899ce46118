//! `l2d soak`: the fault-injection soak of the simulated CAN rig
//! (`l2d_vehicle::can::soak`), its table printed, optionally written as JSON; exit 1 when
//! any fault was missed or handled late.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Args;

use crate::config::Config;

/// `l2d soak`
#[derive(Debug, Args)]
pub struct SoakArgs {
    /// Simulated minutes to drive under faults (fractions allowed: 0.5 is 30 s).
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// The seed of the faults, their moments and the roads.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also write the report (the table as `rows[]`) to this JSON file.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// Run `l2d soak`.
pub fn run(args: &SoakArgs, cfg: &Config) -> anyhow::Result<ExitCode> {
    if !(args.minutes.is_finite() && args.minutes > 0.0 && args.minutes <= 24.0 * 60.0) {
        return Err(crate::usage(format!(
            "invalid --minutes {}: expected a positive number of minutes, at most a day",
            args.minutes
        )));
    }
    if let Some(p) = &args.json
        && let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        return Err(crate::usage(format!(
            "--json {}: the folder {} does not exist",
            p.display(),
            dir.display()
        )));
    }
    let wall = std::time::Instant::now();
    let r = l2d_vehicle::can::soak::soak(
        &cfg.can,
        &cfg.control,
        &cfg.camera,
        &cfg.sim,
        Duration::from_secs_f64(args.minutes * 60.0),
        args.seed,
    )
    .context("the soak failed")?;
    println!(
        "soak: seed {}, {:.0} simulated seconds, {} episodes, {:.1} s of wall-clock time",
        r.seed,
        r.sim_seconds,
        r.episodes,
        wall.elapsed().as_secs_f64()
    );
    println!(
        "{:<24} {:>5}  {:<34} {:>11} {:>11} {:>9} {:>6}",
        "fault", "count", "reaction", "deadline_ms", "worst_ms", "stop_ms", "misses"
    );
    for row in &r.rows {
        println!(
            "{:<24} {:>5}  {:<34} {:>11.0} {:>11.0} {:>9.0} {:>6}",
            row.fault,
            row.count,
            row.reaction,
            row.deadline_ms,
            row.worst_latency_ms,
            row.worst_stop_ms,
            row.misses
        );
    }
    println!("frames lost in full bus queues: {}", r.queue_drops);
    if let Some(p) = &args.json {
        let text = serde_json::to_string_pretty(&r).expect("plain data serialises");
        std::fs::write(p, text + "\n").with_context(|| format!("cannot write {}", p.display()))?;
    }
    if r.passed() {
        Ok(ExitCode::SUCCESS)
    } else {
        let missed: Vec<&str> = r
            .rows
            .iter()
            .filter(|row| row.misses > 0)
            .map(|row| row.fault.as_str())
            .collect();
        eprintln!(
            "error: the soak found faults missed or handled late: {}{}",
            missed.join(", "),
            if r.queue_drops > 0 {
                " (and frames lost in full queues)"
            } else {
                ""
            }
        );
        Ok(ExitCode::from(1))
    }
}
