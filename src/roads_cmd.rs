//! `l2d sim roads`: how a run's policy drives roads it never saw. It loads the weights a run
//! saved (`checkpoint/model.safetensors`, rewritten after every task) into a learner built
//! from the run's `config.json`, and drives a test on each of `--count` simulator routes
//! (route seeds `--first`, `--first + 1`, ...) exactly as a test task does: noise-free,
//! continued after each disengagement from where it happened, up to
//! `agent.test_max_disengagements` segments. The run folder is only read; `--set` changes
//! the run's settings for these drives only (say `sim.weather=rain`), `--config` is refused.
//!
//! One test route decides the benchmark; a clean drive on it is one draw. Over many routes
//! the share driven clean measures the policy itself, and which routes fail shows the
//! weather or bend it cannot handle.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use l2d_agent::checkpoint::MODEL;
use l2d_agent::policy::{ActionScale, LearnedPolicy, Policy};
use l2d_agent::runfolder::CONFIG_FILE;
use l2d_agent::workflow::{StateKind, TestDrive, end_segment};
use l2d_vehicle::Vehicle;
use l2d_vehicle::sim::{SimConfig, SimVehicle};
use serde::Serialize;

use crate::cli::ConfigArgs;
use crate::config::Config;

/// `l2d sim roads`
#[derive(Debug, Args)]
pub struct RoadsArgs {
    /// The run folder whose policy drives (its config.json and checkpoint/model.safetensors).
    #[arg(long, value_name = "DIR")]
    pub run: PathBuf,
    /// The first route seed (`l2d sim render --seed N` shows route N).
    #[arg(long, default_value_t = 500_000)]
    pub first: u64,
    /// How many routes, from `--first` on.
    #[arg(long, default_value_t = 20)]
    pub count: u64,
    /// Also write the result as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// One route's test drive.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RouteDrive {
    /// The route seed.
    pub route: u64,
    /// The route's light and weather.
    pub weather: String,
    /// Disengagements over the route (0: driven clean).
    pub disengagements: u32,
    /// Metres driven over all segments.
    pub distance_m: f32,
    /// Metres driven before the first disengagement (the whole route if clean).
    pub first_segment_m: f32,
}

/// The result of `l2d sim roads`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RoadsReport {
    /// The run folder.
    pub run: String,
    /// Routes driven without a disengagement.
    pub clean: usize,
    /// Every route, in seed order.
    pub routes: Vec<RouteDrive>,
}

/// The run's config (with `sets` applied over it) and its policy with the saved weights.
pub fn load(run: &Path, sets: &[String]) -> Result<(Config, Policy)> {
    let cfg_path = run.join(CONFIG_FILE);
    if !cfg_path.exists() {
        bail!("{} holds no run: {} is missing", run.display(), CONFIG_FILE);
    }
    let cfg = Config::load(Some(&cfg_path), sets)?;
    if cfg.agent.state != StateKind::Pixels {
        bail!(
            "{}: the run learned from agent.state = {}; `l2d sim roads` drives pixel policies",
            run.display(),
            cfg.agent.state.name()
        );
    }
    let weights = run.join("checkpoint").join(MODEL);
    if !weights.exists() {
        bail!(
            "{} is missing: the run has finished no task yet",
            weights.display()
        );
    }
    let mut policy =
        LearnedPolicy::new(&cfg.learner, cfg.camera.width, cfg.camera.height, cfg.seed)?;
    policy.load_weights(&weights)?;
    Ok((cfg, Policy::Learned(Box::new(policy))))
}

/// Drive the test of route `route` with `policy`, noise-free, as the test task does.
pub fn drive_route(cfg: &Config, policy: &mut Policy, route: u64) -> Result<RouteDrive> {
    let sim = SimConfig {
        test_route_seed: Some(route),
        ..cfg.sim.clone()
    };
    let mut car = SimVehicle::new(&sim, &cfg.camera, &cfg.control, cfg.seed);
    let scale = ActionScale {
        max_setpoint_kmh: cfg.control.max_setpoint_kmh,
    };
    let mut test = TestDrive::new(cfg.agent.test_max_disengagements);
    let (mut first_segment_m, mut weather) = (None, String::new());
    loop {
        let mut obs = car.wait_for_reset(test.kind())?;
        if test.segment() == 0 {
            weather = car
                .world()
                .context("the simulator has a world after a reset")?
                .weather()
                .to_string();
        }
        policy.begin_episode();
        let mut distance = 0.0f32;
        let end = loop {
            let step = car.step(policy.act(&obs, false, &scale)?)?;
            distance += step.reward_m;
            obs = step.obs;
            if let Some(end) = step.end {
                break end;
            }
        };
        first_segment_m.get_or_insert(distance);
        end_segment(&mut car, end)?;
        if !test.finished(distance, end.is_disengagement()) {
            break;
        }
    }
    Ok(RouteDrive {
        route,
        weather,
        disengagements: test.disengagements(),
        distance_m: test.start_m(),
        first_segment_m: first_segment_m.unwrap_or(0.0),
    })
}

/// Run `l2d sim roads` with the run's config and the command line's `--set` over it (e.g.
/// `sim.weather=rain`; `--config` is refused): one line per route and a summary on stderr,
/// the JSON if asked.
pub fn run(args: &RoadsArgs, config: &ConfigArgs) -> Result<()> {
    if let Some(f) = &config.config {
        return Err(crate::usage(format!(
            "`l2d sim roads` drives with the run's config.json: drop --config {} \
             (--set still applies over it)",
            f.display()
        )));
    }
    if args.count == 0 || args.count > 10_000 {
        return Err(crate::usage(format!(
            "invalid --count {}: expected 1 to 10000",
            args.count
        )));
    }
    let Some(last) = args.first.checked_add(args.count - 1) else {
        return Err(crate::usage(
            "--first + --count is past the last route seed",
        ));
    };
    let (cfg, mut policy) = load(&args.run, &config.set)?;
    let mut routes = vec![];
    for route in args.first..=last {
        let d = drive_route(&cfg, &mut policy, route)?;
        let how = if d.disengagements == 0 {
            "clean".to_string()
        } else {
            format!(
                "{} disengagements, {:.1} m per disengagement, first after {:.1} m",
                d.disengagements,
                d.distance_m / d.disengagements as f32,
                d.first_segment_m
            )
        };
        eprintln!("route {route} ({}): {how}", d.weather);
        routes.push(d);
    }
    let clean = routes.iter().filter(|d| d.disengagements == 0).count();
    eprintln!(
        "{}: {clean} of {} routes ({}..={last}) driven without a disengagement",
        args.run.display(),
        routes.len(),
        args.first
    );
    let report = RoadsReport {
        run: args.run.display().to_string(),
        clean,
        routes,
    };
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
