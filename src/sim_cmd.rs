//! The simulator's command-line tools: `l2d sim render` (one camera frame to a PNG; `l2d
//! sim roads`, a run's policy over other routes, is [`crate::roads_cmd`]), and
//! `l2d bench` (the simulator's steps/s here; the learner's figures measured by
//! `l2d_agent::bench`). Argument checking happens here so that a bad value gives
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
    /// Drive a run's policy over other routes of the simulator, a test on each (how it does
    /// on roads it never saw).
    Roads(crate::roads_cmd::RoadsArgs),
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
    /// Run only this benchmark: `sim` (simulator steps/s), `optimise` (250 optimisation
    /// steps of the learner), `inference` (the actor at batch 1) or `controller` (the CAN
    /// controller's timing with every core optimising; only when asked).
    #[arg(long)]
    pub only: Option<String>,
    /// Seconds the simulator (or controller) benchmark runs.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    /// The learner's input for `optimise` and `inference`, CxHxW (default: 3 channels at the
    /// camera's size, 3x64x64 by default).
    #[arg(long, value_name = "CxHxW")]
    pub input: Option<String>,
    /// Optimisation steps timed (for quick checks; the figure is for 250).
    #[arg(long, default_value_t = 250, hide = true)]
    pub optimise_steps: u32,
}

/// Parse `CxHxW` (C from 1 to 16, H and W from 3 to 4096: the encoder needs 3×3 at least).
pub fn parse_input(s: &str) -> anyhow::Result<(usize, usize, usize)> {
    let bad = || {
        crate::usage(format!(
            "invalid --input '{s}': expected CxHxW with C from 1 to 16 and H, W from 3 to 4096, e.g. 3x64x64"
        ))
    };
    let v: Vec<usize> = s
        .trim()
        .split(['x', 'X'])
        .map(|p| p.trim().parse().map_err(|_| bad()))
        .collect::<anyhow::Result<_>>()?;
    let [c, h, w] = v[..] else {
        return Err(bad());
    };
    if !(1..=16).contains(&c) || !(3..=4096).contains(&h) || !(3..=4096).contains(&w) {
        return Err(bad());
    }
    Ok((c, h, w))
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

/// Run `l2d sim ...` with the command line's config options: `render` loads the config
/// they give, `roads` the run's own `config.json` with their `--set` over it.
pub fn run_sim(args: &SimArgs, config: &crate::cli::ConfigArgs) -> anyhow::Result<()> {
    match &args.command {
        SimCommand::Render(r) => {
            let cfg = crate::cli::load_config(config, None)?;
            render(r, &cfg).map_err(|e| crate::usage(format!("{e:#}")))
        }
        SimCommand::Roads(r) => crate::roads_cmd::run(r, config),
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

/// Run `l2d bench`: the asked benchmarks (all by default), one JSON object or text lines.
pub fn run_bench(args: &BenchArgs, cfg: &Config) -> anyhow::Result<()> {
    const VALID: [&str; 4] = ["sim", "optimise", "inference", "controller"];
    if let Some(only) = &args.only
        && !VALID.contains(&only.as_str())
    {
        return Err(crate::usage(format!(
            "unknown benchmark '{only}' (valid: {})",
            VALID.join(", ")
        )));
    }
    // The controller's timing runs only when asked: it loads every core for `--seconds`.
    let want = |b: &str| match args.only.as_deref() {
        None => b != "controller",
        Some(o) => o == b,
    };
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err(crate::usage(format!(
            "invalid --seconds {}: expected a positive number",
            args.seconds
        )));
    }
    if args.optimise_steps == 0 {
        return Err(crate::usage(
            "invalid --optimise-steps 0: expected at least 1",
        ));
    }
    let input = match &args.input {
        Some(s) => parse_input(s)?,
        None => (3, cfg.camera.height, cfg.camera.width),
    };
    let (c, h, w) = input;
    let input_s = format!("{c}x{h}x{w}");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut v = serde_json::json!({ "cores": cores });
    let mut text = Vec::new();
    if want("sim") {
        let r = l2d_vehicle::sim::bench::steps_per_second(
            &cfg.sim,
            &cfg.camera,
            &cfg.control,
            cfg.seed,
            Duration::from_secs_f64(args.seconds),
        )
        .context("the simulator benchmark failed")?;
        let per_cpu = r.steps_per_cpu_s();
        v["sim_steps_per_s"] = serde_json::json!(r.steps_per_s.round());
        if let Some(c) = per_cpu {
            v["sim_steps_per_cpu_s"] = serde_json::json!(c.round());
        }
        let cpu = per_cpu.map_or(String::new(), |c| format!(", {c:.0} per CPU-second"));
        text.push(format!(
            "sim: {:.0} policy steps/s on one thread{cpu} (64x64 frames, {} steps, {} episodes, {:.1} s)",
            r.steps_per_s, r.steps, r.episodes, r.seconds
        ));
    }
    if want("optimise") || want("inference") {
        v["input"] = serde_json::json!(input_s);
    }
    if want("optimise") {
        // The paper's DDPG (one critic, no LayerNorm, no shifts: the network and step that
        // `shared/bench/torch_ddpg.py` runs), then the learner as configured (`--set
        // learner.…`; by default TD3's twin critics, LayerNorm, shifted images, FC 64 heads
        // and the actor every second step).
        let paper = l2d_agent::bench::paper_ddpg(&cfg.learner);
        let runs = [("", paper.clone()), ("_configured", cfg.learner.clone())];
        for (suffix, learner) in runs {
            if suffix == "_configured" && same_network(&learner, &paper) {
                continue;
            }
            let bc = l2d_agent::bench::LearnerBenchConfig {
                steps: args.optimise_steps,
                learner,
                ..Default::default()
            };
            let r = l2d_agent::bench::learner_optimise(input, &bc)
                .context("the optimisation benchmark failed")?;
            let key = format!("optimise_{}_steps{suffix}_s", r.steps);
            v[key.as_str()] = serde_json::json!(r.seconds);
            v["threads"] = serde_json::json!(r.threads);
            let cpu = match r.cpu_seconds {
                Some(s) => {
                    v[format!("optimise{suffix}_cpu_s").as_str()] = serde_json::json!(s);
                    format!(", {s:.2} CPU-seconds")
                }
                None => String::new(),
            };
            let what = if suffix.is_empty() {
                "the paper's DDPG network"
            } else {
                "the configured learner"
            };
            text.push(format!(
                "optimise: {} steps of batch {} in {:.2} s{cpu} ({input_s}, {what}, {} threads)",
                r.steps, r.batch, r.seconds, r.threads
            ));
        }
    }
    if want("inference") {
        let ms = l2d_agent::bench::learner_inference_ms(input, 1000)
            .context("the inference benchmark failed")?;
        v["actor_inference_ms"] = serde_json::json!(ms);
        text.push(format!(
            "inference: actor at batch 1, median {ms:.3} ms of 1000 ({input_s})"
        ));
    }
    if want("controller") {
        text.push(crate::controller_bench::run(args.seconds, cfg, &mut v)?);
    }
    if args.json {
        println!("{v}");
    } else {
        for t in text {
            println!("{t}");
        }
        println!("cores: {cores}");
    }
    Ok(())
}

/// Whether two learner configs train the same network with the same step.
fn same_network(a: &l2d_agent::LearnerConfig, b: &l2d_agent::LearnerConfig) -> bool {
    serde_json::to_value(a).ok() == serde_json::to_value(b).ok()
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
