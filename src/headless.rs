//! Running a run: preparing its folder, logging, vehicle and agent thread, then either
//! feeding it a task script (headless) or handing it to the console.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use l2d_agent::messages::{Command, EpisodeTask, Event, Task};
use l2d_agent::policy::ActionScale;
use l2d_agent::runfolder::RunFolder;
use l2d_agent::summary::{EpisodeRecord, Summary};
use l2d_agent::workflow::{self, AgentHandle, AgentSetup};

use crate::cli::RunArgs;
use crate::config::Config;

/// The run folder for `args`: `--run-dir`, or a new folder under `run.recordings`.
fn run_dir(cfg: &Config, args: &RunArgs) -> PathBuf {
    if let Some(d) = &args.run_dir {
        return d.clone();
    }
    let now = humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string();
    let stamp: String = now
        .chars()
        .filter(|c| c.is_ascii_digit() || *c == 'T')
        .collect();
    PathBuf::from(&cfg.run.recordings).join(format!("{}-s{}", stamp.replace('T', "-"), cfg.seed))
}

/// Create the run folder `dir`, start logging into it, build the vehicle and start the agent
/// thread. `realtime_default` paces the simulator unless `run.realtime` is set (0 = flat
/// out); with 0 warnings also go to stderr.
pub fn start_in(
    cfg: &Config,
    dir: &Path,
    log_layer: Option<crate::logging::BoxedLayer>,
    realtime_default: f32,
) -> Result<AgentHandle> {
    // Through text, so f32 settings read as written (0.4, not 0.4000000059604645).
    let config_json: serde_json::Value = serde_json::from_str(&serde_json::to_string(cfg)?)?;
    let run = RunFolder::create(dir, &config_json)?;
    crate::logging::init(&run.log_path(), log_layer, realtime_default == 0.0)?;
    tracing::info!("run folder {}", dir.display());
    let vehicle = crate::vehicles::build(cfg)?;
    workflow::spawn(AgentSetup {
        config: cfg.agent.clone(),
        learner: cfg.learner.clone(),
        vae: cfg.vae.clone(),
        image: (cfg.camera.width, cfg.camera.height),
        seed: cfg.seed,
        config_json,
        vehicle,
        run,
        scale: ActionScale {
            max_setpoint_kmh: cfg.control.max_setpoint_kmh,
        },
        policy_step_s: cfg.control.policy_step_s,
        realtime: cfg.run.realtime.unwrap_or(realtime_default),
    })
}

fn start(
    cfg: &Config,
    args: &RunArgs,
    log_layer: Option<crate::logging::BoxedLayer>,
    realtime_default: f32,
) -> Result<AgentHandle> {
    start_in(cfg, &run_dir(cfg, args), log_layer, realtime_default)
}

/// Open the console on a run; it returns when the driver is done.
pub fn console(cfg: Config, args: &RunArgs) -> Result<ExitCode> {
    use tracing_subscriber::Layer;
    let (layer, log) = l2d_ui::log_layer();
    let handle = start(&cfg, args, Some(layer.boxed()), 1.0)?;
    let opts = l2d_ui::ConsoleOptions {
        title: "l2d".into(),
        log: Some(log),
        speed_limit_kmh: cfg.control.speed_limit_kmh,
    };
    let exit = l2d_ui::run_console(handle.commands, handle.events, opts)?;
    match exit {
        l2d_ui::ConsoleExit::Aborted => {
            eprintln!("left before the agent finished saving; the last finished task is saved");
            return Ok(ExitCode::from(130));
        }
        l2d_ui::ConsoleExit::Finished(_) | l2d_ui::ConsoleExit::Disconnected => {}
    }
    let summary = handle
        .thread
        .join()
        .map_err(|_| anyhow::anyhow!("the agent thread panicked"))?
        .context("the run failed")?;
    eprintln!("{}", done_line(&summary));
    Ok(ExitCode::SUCCESS)
}

/// The last line of a run.
fn done_line(summary: &Summary) -> String {
    let t = &summary.table;
    format!(
        "done: {} training episodes, {:.1} m, {:.0} s; test {:.1} m, {} disengagements{}",
        t.train.episodes,
        t.train.distance_m,
        t.train.time_s,
        t.test.distance_m,
        t.test.disengagements,
        t.test
            .meters_per_disengagement
            .map(|m| format!(", {m:.1} m per disengagement"))
            .unwrap_or_default()
    )
}

/// One progress line for an episode.
fn progress_line(r: &EpisodeRecord) -> String {
    let name = match r.task {
        EpisodeTask::Train => format!("train {}", r.index),
        EpisodeTask::Test => format!("test {}.{}", r.index, r.segment),
    };
    let mut line = format!(
        "{name:<10} {:>7.1} m {:>6.1} s  {:<24}",
        r.distance_m, r.duration_s, r.end
    );
    if r.task == EpisodeTask::Train {
        line += &format!(" noise {:.2}", r.noise_scale);
        if r.exploring {
            line += " (exploring)";
        }
    }
    line
}

/// A progress bar for one optimisation phase of `total` steps.
fn optimise_bar(total: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    let style = indicatif::ProgressStyle::with_template(
        "  optimising [{bar:30}] {pos}/{len} {eta} left  {msg}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    .progress_chars("=> ");
    bar.set_style(style);
    bar
}

/// Run `tasks` headless, printing one line per episode to stderr.
pub fn run(cfg: Config, tasks: Vec<Task>, args: &RunArgs) -> Result<ExitCode> {
    let handle = start(&cfg, args, None, 0.0)?;
    let mut script = tasks.into_iter();
    let tty = std::io::stderr().is_terminal();
    // The optimisation progress bar, drawn only when stderr is a terminal.
    let mut bar: Option<indicatif::ProgressBar> = None;
    let mut failed = false;
    for event in handle.events.iter() {
        match event {
            Event::Idle(_) => {
                let next = script.next().unwrap_or(Task::Done);
                handle.commands.send(Command::Run(next)).ok();
            }
            Event::EpisodeEnded(r) => eprintln!("{}", progress_line(&r)),
            Event::Optimising(p) if p.step == p.total => {
                if let Some(b) = bar.take() {
                    b.finish_and_clear();
                }
                eprintln!(
                    "  optimised {} steps in {:.1} s, critic {:.4}, actor {:.4}",
                    p.total, p.elapsed_s, p.critic_loss, p.actor_loss
                );
            }
            Event::Optimising(p) if tty => {
                let b = bar.get_or_insert_with(|| optimise_bar(p.total as u64));
                b.set_position(p.step as u64);
                b.set_message(format!(
                    "critic {:.4} actor {:.4}",
                    p.critic_loss, p.actor_loss
                ));
            }
            Event::Undone { task, index } => eprintln!("undone: {} {index}", task.name()),
            Event::Refused(why) => eprintln!("refused: {why}"),
            Event::Error(e) => {
                eprintln!("error: {e}");
                failed = true;
            }
            _ => {}
        }
    }
    let result = handle
        .thread
        .join()
        .map_err(|_| anyhow::anyhow!("the agent thread panicked"))?;
    let summary = result.context("the run failed")?;
    eprintln!("{}", done_line(&summary));
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}
