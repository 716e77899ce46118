//! The simulator's command-line tools: `l2d sim render` (one camera frame to a PNG) and the
//! simulator part of `l2d bench`. Argument checking happens here so that a bad value gives
//! one line on stderr and exit code 2.

use std::path::PathBuf;
use std::time::Duration;

use crate::config::Config;
use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use l2d_vehicle::sim::{Routes, SimConfig, Weather};
use l2d_vehicle::{EpisodeKind, Image};

/// `l2d sim ...`
#[derive(Debug, Args)]
pub struct SimArgs {
    #[command(subcommand)]
    pub command: SimCommand,
}

/// The simulator's subcommands.
#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Write one camera frame of the test route of a seed to a PNG file.
    Render(RenderArgs),
}

/// `l2d sim render`
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The run seed (its test route is drawn).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Light and weather: clear, overcast, dusk, fog or rain (default: the seed's choice).
    #[arg(long)]
    pub weather: Option<String>,
    /// Frame size WxH in pixels (default: the model's input size, 64x64).
    #[arg(long)]
    pub size: Option<String>,
    /// Where along the route the car stands, metres.
    #[arg(long, default_value_t = 0.0)]
    pub progress: f32,
    /// Enlarge the written image this many times (nearest neighbour), for looking at it.
    #[arg(long, default_value_t = 1)]
    pub scale: usize,
    /// The PNG file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// `l2d bench`
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Run only this benchmark (`sim`).
    #[arg(long)]
    pub only: Option<String>,
    /// Seconds each benchmark runs.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
}

/// Parse `WxH` (both at least 1, at most 8192).
pub fn parse_size(s: &str) -> anyhow::Result<(usize, usize)> {
    let bad = || {
        anyhow::anyhow!("invalid --size '{s}': expected WxH with W, H from 1 to 8192, e.g. 64x64")
    };
    let (w, h) = s.trim().split_once(['x', 'X']).ok_or_else(bad)?;
    let w: usize = w.trim().parse().map_err(|_| bad())?;
    let h: usize = h.trim().parse().map_err(|_| bad())?;
    if !(1..=8192).contains(&w) || !(1..=8192).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

/// Run `l2d sim ...`.
pub fn run_sim(args: &SimArgs, cfg: &Config) -> anyhow::Result<()> {
    match &args.command {
        SimCommand::Render(r) => render(r, cfg),
    }
}

fn render(args: &RenderArgs, cfg: &Config) -> anyhow::Result<()> {
    let weather = match &args.weather {
        Some(w) => Some(w.parse::<Weather>()?),
        None => None,
    };
    let mut cam = cfg.camera.clone();
    if let Some(size) = &args.size {
        (cam.width, cam.height) = parse_size(size)?;
    }
    if !args.progress.is_finite() || args.progress < 0.0 {
        bail!(
            "invalid --progress {}: expected metres from 0",
            args.progress
        );
    }
    if args.scale == 0 || args.scale > 64 {
        bail!("invalid --scale {}: expected 1 to 64", args.scale);
    }
    let sim = SimConfig {
        weather: weather.or(cfg.sim.weather),
        ..cfg.sim.clone()
    };
    let mut routes = Routes::new(&sim, args.seed);
    let world = routes.world(
        EpisodeKind::Test {
            start_m: args.progress,
        },
        &cam,
    );
    let mut img = Image::new(cam.width, cam.height);
    world.render(&mut img);
    let img = if args.scale > 1 {
        img.upscaled(args.scale)
    } else {
        img
    };
    img.save_png(&args.out)?;
    eprintln!(
        "l2d: wrote {} ({}x{}, seed {}, {}, {:.1} m along the route)",
        args.out.display(),
        img.width,
        img.height,
        args.seed,
        world.weather(),
        world.progress_m()
    );
    Ok(())
}

/// Run the simulator benchmark of `l2d bench` and print its figure.
pub fn run_bench(args: &BenchArgs, cfg: &Config) -> anyhow::Result<()> {
    if let Some(only) = &args.only
        && only != "sim"
    {
        return Err(crate::usage(format!(
            "unknown benchmark '{only}' (valid: sim)"
        )));
    }
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err(crate::usage(format!(
            "invalid --seconds {}: expected a positive number",
            args.seconds
        )));
    }
    let r = l2d_vehicle::sim::bench::steps_per_second(
        &cfg.sim,
        &cfg.camera,
        &cfg.control,
        cfg.seed,
        Duration::from_secs_f64(args.seconds),
    )
    .context("the simulator benchmark failed")?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let per_cpu = r.steps_per_cpu_s();
    if args.json {
        let mut v = serde_json::json!({ "sim_steps_per_s": r.steps_per_s.round(), "cores": cores });
        if let Some(c) = per_cpu {
            v["sim_steps_per_cpu_s"] = serde_json::json!(c.round());
        }
        println!("{v}");
    } else {
        let cpu = per_cpu.map_or(String::new(), |c| format!(", {c:.0} per CPU-second"));
        println!(
            "sim: {:.0} policy steps/s on one thread{cpu} (64x64 frames, {} steps, {} episodes, {:.1} s; {} cores)",
            r.steps_per_s, r.steps, r.episodes, r.seconds, cores
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_bad_sizes_are_refused() {
        assert_eq!(parse_size("64x48").unwrap(), (64, 48));
        assert_eq!(parse_size("512X384").unwrap(), (512, 384));
        for bad in ["0x64", "64x0", "64", "ax4", "-1x4", "9000x10"] {
            let e = parse_size(bad).unwrap_err().to_string();
            assert!(e.contains("--size") && !e.contains('\n'), "{bad}: {e}");
        }
    }
}
