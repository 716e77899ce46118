//! Running a run: preparing its folder, logging, vehicle and agent thread, then either
//! feeding it a task script (headless) or handing it to the console.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicI32, Ordering};

use anyhow::{Context, Result};
use l2d_agent::messages::{Command, EpisodeTask, Event, Task};
use l2d_agent::policy::ActionScale;
use l2d_agent::runfolder::RunFolder;
use l2d_agent::summary::{EpisodeRecord, Summary};
use l2d_agent::workflow::{self, AgentHandle, AgentSetup, Resumed, Start};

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

/// What a run starts from: a new run with this config, or the run folder to resume.
pub enum Origin {
    /// A new run.
    New(Box<Config>),
    /// `--resume DIR`: its `config.json` is the config.
    Resume(PathBuf),
}

/// Create (or open, to resume) the run folder, start logging, build the vehicle and start
/// the agent thread with `tasks` (headless) or none (the console). A resumed headless run
/// runs the tasks its checkpoint has left, then `tasks`.
fn start(
    origin: Origin,
    args: &RunArgs,
    tasks: Option<Vec<Task>>,
    log_layer: Option<crate::logging::BoxedLayer>,
    realtime_default: f32,
) -> Result<(AgentHandle, Config)> {
    let (cfg, config_json, run, start, script) = match origin {
        Origin::New(cfg) => {
            let dir = run_dir(&cfg, args);
            // Through text, so f32 settings read as written (0.4, not 0.4000000059604645).
            let config_json: serde_json::Value =
                serde_json::from_str(&serde_json::to_string(&cfg)?)?;
            let run = RunFolder::create(&dir, &config_json)?;
            (*cfg, config_json, run, Start::New, tasks)
        }
        Origin::Resume(dir) => {
            let mut run = RunFolder::open(&dir)?;
            let resumed = Resumed::load(&mut run)?;
            let config_json = run.config_json()?;
            let cfg = Config::load(Some(&dir.join(l2d_agent::runfolder::CONFIG_FILE)), &[])?;
            let script = tasks.map(|t| {
                let mut s = resumed.script().map(<[Task]>::to_vec).unwrap_or_default();
                s.extend(t);
                s
            });
            (
                cfg,
                config_json,
                run,
                Start::Resume(Box::new(resumed)),
                script,
            )
        }
    };
    crate::logging::init(&run.log_path(), log_layer, realtime_default == 0.0)?;
    if let Start::Resume(r) = &start {
        tracing::info!(
            "resuming {} after {} finished tasks (checkpoint generation {})",
            run.dir().display(),
            r.tasks_finished(),
            r.generation()
        );
        if r.dropped_event_bytes() > 0 {
            tracing::warn!(
                "{} bytes of events.jsonl after the checkpoint were cut (a task that had not finished saving runs again)",
                r.dropped_event_bytes()
            );
        }
    } else {
        tracing::info!("run folder {}", run.dir().display());
    }
    let vehicle = crate::vehicles::build(&cfg)?;
    let handle = workflow::spawn(AgentSetup {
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
        start,
        script,
    })?;
    Ok((handle, cfg))
}

/// Create the run folder `dir` for a new run of `cfg` and start it without a script (the
/// caller sends the commands), flat out unless `run.realtime` says otherwise.
pub fn start_in(cfg: &Config, dir: &Path) -> Result<AgentHandle> {
    let args = RunArgs {
        run_dir: Some(dir.to_path_buf()),
        ..RunArgs::default()
    };
    let (handle, _) = start(Origin::New(Box::new(cfg.clone())), &args, None, None, 0.0)?;
    Ok(handle)
}

/// Open the console on a run; it returns when the driver is done.
pub fn console(origin: Origin, args: &RunArgs) -> Result<ExitCode> {
    use tracing_subscriber::Layer;
    let (layer, log) = l2d_ui::log_layer();
    let (handle, cfg) = start(origin, args, None, Some(layer.boxed()), 1.0)?;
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
    let summary = workflow::join(handle.thread)?;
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

/// SIGINT and SIGTERM: the first one asks the agent to quit (it stops the car; the state
/// on disk is the one after the last finished task) and sets the exit code, 130 or 143.
fn watch_signals(commands: std::sync::mpsc::Sender<Command>) -> Result<Arc<AtomicI32>> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let caught = Arc::new(AtomicI32::new(0));
    let mut signals =
        signal_hook::iterator::Signals::new([SIGINT, SIGTERM]).context("cannot catch signals")?;
    let flag = caught.clone();
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            for sig in signals.forever() {
                if flag.swap(sig, Ordering::SeqCst) == 0 {
                    tracing::warn!("signal {sig}: stopping after the current step");
                    commands.send(Command::Quit).ok();
                }
            }
        })
        .context("cannot start the signal thread")?;
    Ok(caught)
}

/// Run `tasks` headless (a new run, or after what a resumed run has left), printing one
/// line per episode to stderr. SIGINT/SIGTERM end it as `done` would, exit code 130/143.
pub fn run(origin: Origin, tasks: Vec<Task>, args: &RunArgs) -> Result<ExitCode> {
    let (handle, _cfg) = start(origin, args, Some(tasks), None, 0.0)?;
    let caught = watch_signals(handle.commands.clone())?;
    let tty = std::io::stderr().is_terminal();
    // The optimisation progress bar, drawn only when stderr is a terminal.
    let mut bar: Option<indicatif::ProgressBar> = None;
    let mut failed = false;
    for event in handle.events.iter() {
        match event {
            Event::EpisodeEnded(r) => eprintln!("{}", progress_line(&r)),
            Event::Optimising(p) if p.step == p.total => {
                if let Some(b) = bar.take() {
                    b.finish_and_clear();
                }
                // A VAE round without DDPG steps after it has no critic or actor loss.
                let losses = if p.critic_loss.is_nan() {
                    "the VAE only".to_string()
                } else {
                    format!("critic {:.4}, actor {:.4}", p.critic_loss, p.actor_loss)
                };
                eprintln!(
                    "  optimised {} steps in {:.1} s, {losses}",
                    p.total, p.elapsed_s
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
            // Printed once: a task rolled back is logged (to stderr too), the run's own
            // failure is returned by `join` and printed by `main`.
            Event::Error(_) => failed = true,
            _ => {}
        }
    }
    let summary = workflow::join(handle.thread)?;
    eprintln!("{}", done_line(&summary));
    let sig = caught.load(Ordering::SeqCst);
    if sig != 0 {
        eprintln!("stopped by signal {sig}: the run is saved up to its last finished task");
        return Ok(ExitCode::from(128 + sig as u8));
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}
