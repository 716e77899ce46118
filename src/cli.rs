//! The command line: subcommands, their options, and how options become config values.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::config::{Config, VehicleKind};

/// l2d learns to drive a car by deep reinforcement learning in a handful of episodes.
/// With no subcommand it opens the console on the built-in simulator.
#[derive(Debug, Parser)]
#[command(name = "l2d", version, about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    config: ConfigArgs,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Open the operator console (the default).
    Console(RunArgs),
    /// Run a task script headless, e.g. `l2d run --tasks "train*10,test"`.
    Run {
        /// Comma-separated train, test, undo, done, each optionally `*N`.
        #[arg(long)]
        tasks: Option<String>,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Print the full default config (with --config/--set applied) as JSON.
    Config,
    /// The built-in simulator's tools (`l2d sim render`).
    Sim(crate::sim_cmd::SimArgs),
    /// Measure speed: simulator steps/s, 250 optimisation steps, actor inference.
    Bench(crate::sim_cmd::BenchArgs),
    /// The paper's Table I: random, zero, DDPG from pixels and from the VAE over seeds.
    Eval(crate::eval::EvalArgs),
    /// The VAE state's tools (`l2d vae show`).
    Vae(crate::vae_cmd::VaeArgs),
    /// Drive the simulated CAN rig under random injected faults and print the fault table.
    Soak(crate::soak_cmd::SoakArgs),
}

/// Options of the config, accepted by every subcommand.
#[derive(Debug, Args, Clone, Default)]
pub struct ConfigArgs {
    /// Load settings from this JSON file (any subset of `l2d config`).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one setting, e.g. `--set agent.undo_depth=5` (repeatable).
    #[arg(long = "set", global = true, value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
}

/// Policy choices on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum PolicyArg {
    /// DDPG, learning from the train tasks.
    Learned,
    /// Straight ahead at a constant speed.
    Zero,
    /// Exploration noise alone.
    Random,
}

/// State representations on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum StateArg {
    /// The camera image through the conv encoder.
    Pixels,
    /// A VAE's latent mean.
    Vae,
}

/// Options of a run, shared by the console and headless runs. Each is a shorthand for a
/// `--set` of the config key named in its help.
#[derive(Debug, Args, Clone, Default)]
pub struct RunArgs {
    /// The run's seed [seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// The run folder (default: recordings/<time>-s<seed>).
    #[arg(long, value_name = "DIR", conflicts_with = "resume")]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in DIR from its last finished task, with its config.json (no other
    /// config option may be given). `run` runs the tasks it had left, then `--tasks`.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// State representation [agent.state].
    #[arg(long, value_enum)]
    pub state: Option<StateArg>,
    /// Which vehicle [vehicle.kind].
    #[arg(long, value_enum)]
    pub vehicle: Option<VehicleKind>,
    /// CAN interface, or `sim` for the simulated ECU [can.interface].
    #[arg(long, value_name = "IFACE")]
    pub can_interface: Option<String>,
    /// Write every CAN frame to this candump log [can.log].
    #[arg(long, value_name = "FILE")]
    pub can_log: Option<PathBuf>,
    /// V4L2 camera index of a real car [camera.device].
    #[arg(long, value_name = "N")]
    pub camera: Option<u32>,
    /// Which policy drives [agent.policy].
    #[arg(long, value_enum)]
    pub policy: Option<PolicyArg>,
    /// Pace the simulator: simulated seconds per second (1 = real time, 0 = flat out)
    /// [run.realtime]. Bare `--realtime` means 1.
    #[arg(long, value_name = "FACTOR", num_args = 0..=1, default_missing_value = "1")]
    pub realtime: Option<f32>,
}

impl RunArgs {
    /// The `--set` overrides these options stand for.
    fn sets(&self) -> Vec<String> {
        let mut s = Vec::new();
        let q = |v: &str| serde_json::Value::String(v.to_string()).to_string();
        if let Some(v) = self.seed {
            s.push(format!("seed={v}"));
        }
        if let Some(v) = self.state {
            s.push(format!(
                "agent.state={}",
                q(&format!("{v:?}").to_lowercase())
            ));
        }
        if let Some(v) = self.vehicle {
            s.push(format!(
                "vehicle.kind={}",
                q(&format!("{v:?}").to_lowercase())
            ));
        }
        if let Some(v) = &self.can_interface {
            s.push(format!("can.interface={}", q(v)));
        }
        if let Some(v) = &self.can_log {
            s.push(format!("can.log={}", q(&v.display().to_string())));
        }
        if let Some(v) = self.camera {
            s.push(format!("camera.device={v}"));
        }
        if let Some(v) = self.policy {
            s.push(format!(
                "agent.policy={}",
                q(&format!("{v:?}").to_lowercase())
            ));
        }
        if let Some(v) = self.realtime {
            s.push(format!("run.realtime={v}"));
        }
        s
    }
}

/// Load the config: defaults, `--config`, the run options, then `--set` (which wins).
pub fn load_config(config: &ConfigArgs, run: Option<&RunArgs>) -> Result<Config> {
    let mut sets = run.map(RunArgs::sets).unwrap_or_default();
    sets.extend(config.set.iter().cloned());
    Ok(Config::load(config.config.as_deref(), &sets)?)
}

/// Where a run starts: `--resume DIR`, or a new run with the loaded config. A resumed run
/// keeps its config: other config options are refused.
fn origin(config: &ConfigArgs, run: &RunArgs) -> Result<crate::headless::Origin> {
    if let Some(dir) = &run.resume {
        if config.config.is_some() || !config.set.is_empty() || !run.sets().is_empty() {
            return Err(crate::usage(format!(
                "--resume {} keeps the run's config ({}/config.json): drop --config, --set and \
                 the options that stand for settings",
                dir.display(),
                dir.display()
            )));
        }
        return Ok(crate::headless::Origin::Resume(dir.clone()));
    }
    Ok(crate::headless::Origin::New(Box::new(load_config(
        config,
        Some(run),
    )?)))
}

/// Run the command line.
pub fn dispatch(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        None => crate::headless::console(origin(&cli.config, &cli.run)?, &cli.run),
        Some(Cmd::Console(run)) => crate::headless::console(origin(&cli.config, &run)?, &run),
        Some(Cmd::Run { tasks, run }) => {
            let origin = origin(&cli.config, &run)?;
            // A resumed run continues its own script; `--tasks` adds to it.
            let default = if run.resume.is_some() {
                ""
            } else {
                "train*10,test"
            };
            let tasks = match tasks.as_deref().unwrap_or(default) {
                "" => Vec::new(),
                t => crate::script::parse(t)?,
            };
            crate::headless::run(origin, tasks, &run)
        }
        Some(Cmd::Sim(a)) => {
            crate::sim_cmd::run_sim(&a, &cli.config)?;
            Ok(ExitCode::SUCCESS)
        }
        Some(Cmd::Bench(a)) => {
            let cfg = load_config(&cli.config, None)?;
            crate::sim_cmd::run_bench(&a, &cfg)?;
            Ok(ExitCode::SUCCESS)
        }
        Some(Cmd::Eval(a)) => {
            let cfg = load_config(&cli.config, None)?;
            crate::eval::run(&a, &cfg)?;
            Ok(ExitCode::SUCCESS)
        }
        Some(Cmd::Vae(a)) => {
            crate::vae_cmd::run(&a)?;
            Ok(ExitCode::SUCCESS)
        }
        Some(Cmd::Soak(a)) => {
            let cfg = load_config(&cli.config, None)?;
            crate::soak_cmd::run(&a, &cfg)
        }
        Some(Cmd::Config) => {
            println!("{}", load_config(&cli.config, None)?.to_json());
            Ok(ExitCode::SUCCESS)
        }
    }
}
