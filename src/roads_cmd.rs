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
use l2d_agent::policy::ActionScale;
use l2d_agent::runfolder::CONFIG_FILE;
use l2d_agent::workflow::StateKind;
use l2d_agent::{Learner, Obs, ObsSpec};
use l2d_vehicle::sim::{SimConfig, SimVehicle};
use l2d_vehicle::{EpisodeEnd, EpisodeKind, Vehicle};
use serde::Serialize;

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

/// The run's config (with `sets` applied over it) and its learner with the saved weights.
pub fn load(run: &Path, sets: &[String]) -> Result<(Config, Learner)> {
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
    let spec = ObsSpec {
        image: Some((3, cfg.camera.height, cfg.camera.width)),
        scalars: 2,
        action_dim: 2,
    };
    let mut learner = Learner::new(&cfg.learner, spec, cfg.seed)?;
    learner.load_weights(&weights)?;
    Ok((cfg, learner))
}

/// Drive the test of route `route` with `learner`'s noise-free policy.
pub fn drive_route(cfg: &Config, learner: &mut Learner, route: u64) -> Result<RouteDrive> {
    let sim = SimConfig {
        test_route_seed: Some(route),
        ..cfg.sim.clone()
    };
    let mut car = SimVehicle::new(&sim, &cfg.camera, &cfg.control, cfg.seed);
    let scale = ActionScale {
        max_setpoint_kmh: cfg.control.max_setpoint_kmh,
    };
    let (mut start_m, mut disengagements, mut first_segment_m) = (0.0f32, 0u32, None);
    let mut weather = String::new();
    for segment in 0..cfg.agent.test_max_disengagements.max(1) {
        let mut obs = car.wait_for_reset(EpisodeKind::Test { start_m })?;
        if segment == 0 {
            weather = car
                .world()
                .context("the simulator has a world after a reset")?
                .weather()
                .to_string();
        }
        learner.begin_episode();
        let mut distance = 0.0f32;
        let end = loop {
            let scalars = scale.scalars(&obs);
            let a = learner.act(&Obs::with_image(&obs.image, &scalars), false)?;
            let step = car.step(scale.to_action(&a))?;
            distance += step.reward_m;
            obs = step.obs;
            if let Some(end) = step.end {
                break end;
            }
        };
        first_segment_m.get_or_insert(distance);
        start_m += distance.max(0.0);
        if end != EpisodeEnd::RouteComplete {
            car.stop()?;
        }
        if !end.is_disengagement() {
            break;
        }
        disengagements += 1;
    }
    Ok(RouteDrive {
        route,
        weather,
        disengagements,
        distance_m: start_m,
        first_segment_m: first_segment_m.unwrap_or(0.0),
    })
}

/// Run `l2d sim roads` with the run's config and `sets` over it (e.g.
/// `sim.weather=rain`): one line per route and a summary on stderr, the JSON if asked.
pub fn run(args: &RoadsArgs, sets: &[String]) -> Result<()> {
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
    let (cfg, mut learner) = load(&args.run, sets)?;
    let mut routes = vec![];
    for route in args.first..=last {
        let d = drive_route(&cfg, &mut learner, route)?;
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
