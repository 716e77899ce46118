//! The task workflow of the paper's Figure 2 and the agent thread that runs it.
//!
//! The agent thread owns the policy (learner, replay buffer, noise, random state), the
//! vehicle, the undo stack and the run folder. It waits for a [`Command`], runs the task
//! (request task → wait for the reset → run it), and reports everything as [`Event`]s.
//!
//! Invariants:
//! - An undo snapshot is taken before every train and test task; undo restores it exactly,
//!   so `train, undo, train` ends in the same state as `train`.
//! - A task that does not finish (quit during an episode, a vehicle error) is rolled back to
//!   its snapshot: the run's state only ever holds finished tasks.
//! - After every finished task (train, test, undo, done) one line is appended to
//!   `events.jsonl`, then a checkpoint is written ([`crate::checkpoint`]) holding the whole
//!   state: the policy (learner, replay, noise, generators), the counters, the episode
//!   records, the undo stack (all of it, up to `agent.undo_depth`) and the remaining task
//!   script; then `summary.json` and the weights. A run killed at any instant resumes
//!   from its last finished task and ends bit-identical to the run that was not killed.
//! - Quit (the console's quit, SIGINT/SIGTERM headless) during an episode stops the car and
//!   drops the episode's task (rolled back; a headless script runs it again on resume);
//!   during the optimisation after a training episode it lets the optimisation finish, so
//!   the task completes and is saved. Nothing needs saving at a quit: the state on disk is
//!   the state after the last finished task.
//! - A checkpoint that cannot be written (full disk, unwritable folder) ends the run with
//!   an error: the car is stopped and the previous checkpoint stays as it was.
//! - The car is stopped whenever an episode ends early, on any error, and before exit.
//!
//! # Task scripts
//! Headless runs give the agent their task script ([`AgentSetup::script`]): at each idle
//! point it takes the next task itself (then `done`), so that the checkpoint after each
//! task records exactly what remains. Commands other than quit and take-over are refused.

use std::collections::VecDeque;
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use l2d_vehicle::{DisengageReason, EpisodeEnd, EpisodeKind, Observation, Vehicle};
use serde::{Deserialize, Serialize};

use crate::LearnerConfig;
use crate::checkpoint::{self, Checkpointer};
use crate::messages::{
    Command, EpisodeTask, Event, OptimiseProgress, RunInfo, Status, Task, Telemetry,
};
use crate::policy::{
    ActionScale, LearnedPolicy, Policy, PolicyKind, PolicyReport, PolicySnapshot, RandomPolicy,
    ZeroPolicy,
};
use crate::runfolder::RunFolder;
use crate::summary::{EpisodeRecord, Summary, Table};
use crate::vae::{VaeConfig, policy::VaePolicy};

/// The file name of the VAE's weights in the checkpoint folder (`l2d vae show` reads it).
pub const VAE_WEIGHTS_FILE: &str = "vae.safetensors";

/// The state representation the learner sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateKind {
    /// The camera image itself, through the conv encoder.
    Pixels,
    /// The latent mean of a VAE trained on the first exploration episodes.
    Vae,
}

impl StateKind {
    /// `pixels` or `vae`.
    pub fn name(self) -> &'static str {
        match self {
            StateKind::Pixels => "pixels",
            StateKind::Vae => "vae",
        }
    }
}

/// Settings of the task workflow.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Which policy drives: `learned`, `zero` or `random`.
    pub policy: PolicyKind,
    /// The state representation: `pixels` or `vae`.
    pub state: StateKind,
    /// How many tasks undo can revert (older snapshots are dropped).
    pub undo_depth: usize,
    /// A test drive ends after this many disengagements even if the route is not done.
    pub test_max_disengagements: u32,
    /// The zero policy's constant speed set-point, km/h.
    pub zero_speed_kmh: f32,
    /// Telemetry events per second of wall-clock time, at most.
    pub telemetry_hz: f32,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            policy: PolicyKind::Learned,
            state: StateKind::Pixels,
            undo_depth: 20,
            test_max_disengagements: 100,
            zero_speed_kmh: 8.0,
            telemetry_hz: 10.0,
        }
    }
}

/// The test task's rule for one drive over the test route: the first segment starts at
/// the route's start; after a disengagement the next starts where the car was taken over,
/// until the route is complete, `max_disengagements` segments have been driven (at least
/// one), or a segment ends for another reason (the time limit). The agent's test task and
/// `l2d sim roads` both follow it.
#[derive(Clone, Copy, Debug)]
pub struct TestDrive {
    max_segments: u32,
    segment: u32,
    start_m: f32,
    disengagements: u32,
}

impl TestDrive {
    /// A test drive of at most `max_disengagements` segments (at least one).
    pub fn new(max_disengagements: u32) -> Self {
        Self {
            max_segments: max_disengagements.max(1),
            segment: 0,
            start_m: 0.0,
            disengagements: 0,
        }
    }

    /// The segment to drive next, from 0.
    pub fn segment(&self) -> u32 {
        self.segment
    }

    /// Where the next segment starts, metres along the route (after the whole drive: the
    /// metres driven over all its segments).
    pub fn start_m(&self) -> f32 {
        self.start_m
    }

    /// The episode to reset the vehicle for: the test route from [`TestDrive::start_m`].
    pub fn kind(&self) -> EpisodeKind {
        EpisodeKind::Test {
            start_m: self.start_m,
        }
    }

    /// The disengagements so far.
    pub fn disengagements(&self) -> u32 {
        self.disengagements
    }

    /// Record the segment just driven (`distance_m` metres, ended by a disengagement or
    /// not); `true` when another segment follows.
    pub fn finished(&mut self, distance_m: f32, disengagement: bool) -> bool {
        self.start_m += distance_m.max(0.0);
        self.disengagements += u32::from(disengagement);
        let go_on = disengagement && self.segment + 1 < self.max_segments;
        if go_on {
            self.segment += 1;
        }
        go_on
    }
}

/// End a segment on `vehicle`: stop the car unless it completed the route (where it rolls
/// to rest under its own controller).
pub fn end_segment(vehicle: &mut dyn Vehicle, end: EpisodeEnd) -> Result<()> {
    if end != EpisodeEnd::RouteComplete {
        vehicle.stop()?;
    }
    Ok(())
}

/// Everything the agent thread needs to start.
pub struct AgentSetup {
    /// Workflow settings.
    pub config: AgentConfig,
    /// The learner's settings (the random policy uses its noise settings).
    pub learner: LearnerConfig,
    /// The VAE's settings (`config.state = vae`).
    pub vae: VaeConfig,
    /// The camera frame's width and height (the model's input).
    pub image: (usize, usize),
    /// The run's seed.
    pub seed: u64,
    /// The effective config of the whole run, recorded in the summary.
    pub config_json: serde_json::Value,
    /// The vehicle to drive.
    pub vehicle: Box<dyn Vehicle>,
    /// The run folder (already created and locked).
    pub run: RunFolder,
    /// Action scaling (the top speed set-point).
    pub scale: ActionScale,
    /// Length of one policy step, seconds (for pacing).
    pub policy_step_s: f32,
    /// Simulated seconds per wall-clock second; 0 runs as fast as possible.
    pub realtime: f32,
    /// A new run, or one to continue.
    pub start: Start,
    /// Headless: the tasks to run, in order, then `done`. `None`: take tasks from the
    /// commands (the console).
    pub script: Option<Vec<Task>>,
}

/// How the agent thread starts.
pub enum Start {
    /// A new run: its first checkpoint is written, then `config.json`.
    New,
    /// Continue a run read back by [`Resumed::load`].
    Resume(Box<Resumed>),
}

/// A run read back from its last checkpoint, ready to continue.
pub struct Resumed {
    saved: SavedRun,
    checkpointer: Checkpointer,
    generation: u64,
    tasks_finished: u64,
    dropped_event_bytes: u64,
}

impl Resumed {
    /// Read the last checkpoint of `run`, checking every file (see [`crate::checkpoint`]).
    /// Cuts `events.jsonl` back to the lines the checkpoint covers.
    pub fn load(run: &mut RunFolder) -> Result<Resumed> {
        let l = checkpoint::load::<SavedRun>(run)?;
        Ok(Resumed {
            saved: l.state,
            checkpointer: l.checkpointer,
            generation: l.generation,
            tasks_finished: run.events_mark().lines,
            dropped_event_bytes: l.dropped_event_bytes,
        })
    }

    /// The headless task script's remaining tasks (`None` if the console wrote the
    /// checkpoint).
    pub fn script(&self) -> Option<&[Task]> {
        self.saved.script.as_deref()
    }

    /// The checkpoint's generation.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Tasks finished (lines of `events.jsonl`).
    pub fn tasks_finished(&self) -> u64 {
        self.tasks_finished
    }

    /// Bytes of `events.jsonl` written after the checkpoint, cut off.
    pub fn dropped_event_bytes(&self) -> u64 {
        self.dropped_event_bytes
    }

    /// The episode records so far.
    pub fn episodes(&self) -> &[EpisodeRecord] {
        &self.saved.records
    }
}

/// What a checkpoint holds (see [`crate::checkpoint`] for the files).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedRun {
    run_id: String,
    counters: Counters,
    records: Vec<EpisodeRecord>,
    policy: PolicySnapshot,
    undo: Vec<Snapshot>,
    script: Option<Vec<Task>>,
}

/// [`SavedRun`], borrowed from the agent, for writing.
#[derive(Serialize)]
struct SavedRunRef<'a> {
    run_id: &'a str,
    counters: Counters,
    records: &'a [EpisodeRecord],
    policy: &'a PolicySnapshot,
    undo: &'a [Snapshot],
    script: Option<&'a VecDeque<Task>>,
}

/// The driver's side of a running agent thread.
pub struct AgentHandle {
    /// Send commands here.
    pub commands: Sender<Command>,
    /// Events arrive here.
    pub events: Receiver<Event>,
    /// The thread; it returns the final summary.
    pub thread: JoinHandle<Result<Summary>>,
}

/// The tracing target of the "run failed" log line: `l2d.log` records it, and a terminal
/// logger may leave it out because the caller prints the error returned by [`join`].
pub const RUN_FAILED_TARGET: &str = "l2d::run_failed";

/// Wait for the agent thread to end: the run's final summary, or why it failed.
pub fn join(thread: JoinHandle<Result<Summary>>) -> Result<Summary> {
    thread
        .join()
        .map_err(|_| anyhow::anyhow!("the agent thread panicked"))?
        .context("the run failed")
}

/// Start the agent thread.
pub fn spawn(setup: AgentSetup) -> Result<AgentHandle> {
    let (cmd_tx, cmd_rx) = mpsc::channel();
    let (ev_tx, ev_rx) = mpsc::channel();
    let agent = Agent::new(setup, cmd_rx, ev_tx)?;
    let thread = std::thread::Builder::new()
        .name("agent".into())
        .spawn(move || agent.run())
        .context("cannot start the agent thread")?;
    Ok(AgentHandle {
        commands: cmd_tx,
        events: ev_rx,
        thread,
    })
}

/// Counters that an undo restores.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Counters {
    train_episodes: u64,
    test_drives: u64,
}

/// What an undo goes back to.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Snapshot {
    task: EpisodeTask,
    index: u64,
    policy: PolicySnapshot,
    counters: Counters,
    records: usize,
}

/// How a task ended.
enum Outcome {
    Finished,
    /// Quit during an episode: roll back and finish the run.
    Interrupted,
}

/// How an episode ended.
enum Driven {
    Ended(EpisodeRecord),
    Interrupted,
}

struct Agent {
    config: AgentConfig,
    learner_config: LearnerConfig,
    kind: PolicyKind,
    config_json: serde_json::Value,
    vehicle: Box<dyn Vehicle>,
    run: RunFolder,
    run_id: String,
    checkpointer: Checkpointer,
    script: Option<VecDeque<Task>>,
    /// Resumed from a checkpoint whose last task was `done`: that `done` is not run again
    /// (a kill after it was saved would otherwise append it twice to events.jsonl).
    resumed_done: bool,
    scale: ActionScale,
    policy_step: Duration,
    realtime: f32,
    policy: Policy,
    counters: Counters,
    records: Vec<EpisodeRecord>,
    undo: Vec<Snapshot>,
    commands: Receiver<Command>,
    events: Sender<Event>,
    quit: bool,
}

impl Agent {
    fn new(s: AgentSetup, commands: Receiver<Command>, events: Sender<Event>) -> Result<Agent> {
        let policy = match s.config.policy {
            PolicyKind::Zero => Policy::Zero(ZeroPolicy {
                speed_kmh: s.config.zero_speed_kmh,
            }),
            PolicyKind::Random => Policy::Random(RandomPolicy::new(&s.learner, s.seed)),
            PolicyKind::Learned => match s.config.state {
                StateKind::Pixels => Policy::Learned(Box::new(LearnedPolicy::new(
                    &s.learner, s.image.0, s.image.1, s.seed,
                )?)),
                StateKind::Vae => Policy::Vae(Box::new(VaePolicy::new(
                    &s.learner, &s.vae, s.image.0, s.image.1, s.seed,
                )?)),
            },
        };
        let mut agent = Agent {
            learner_config: s.learner,
            kind: s.config.policy,
            config: s.config,
            config_json: s.config_json,
            vehicle: s.vehicle,
            run_id: s.run.run_id(),
            checkpointer: Checkpointer::new(&s.run),
            run: s.run,
            script: s.script.map(VecDeque::from),
            resumed_done: false,
            scale: s.scale,
            policy_step: Duration::from_secs_f32(s.policy_step_s),
            realtime: s.realtime,
            policy,
            counters: Counters::default(),
            records: Vec::new(),
            undo: Vec::new(),
            commands,
            events,
            quit: false,
        };
        match s.start {
            Start::New => {
                agent
                    .save()
                    .context("cannot write the run's first checkpoint")?;
                agent.run.commit_config()?;
            }
            Start::Resume(r) => agent.resume(*r)?,
        }
        Ok(agent)
    }

    /// Take over the state of a loaded checkpoint.
    fn resume(&mut self, r: Resumed) -> Result<()> {
        let Resumed {
            saved,
            checkpointer,
            generation,
            ..
        } = r;
        self.policy.restore(&saved.policy).with_context(|| {
            format!(
                "checkpoint generation {generation} does not fit this run's {} policy",
                self.kind.name()
            )
        })?;
        self.counters = saved.counters;
        self.records = saved.records;
        self.undo = saved.undo;
        let excess = self.undo.len().saturating_sub(self.config.undo_depth);
        self.undo.drain(..excess);
        self.run_id = saved.run_id;
        self.checkpointer = checkpointer;
        // events.jsonl is cut to the checkpoint here: its last line is the last saved task.
        self.resumed_done =
            std::fs::read_to_string(self.run.dir().join(crate::runfolder::EVENTS_FILE))
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(t.lines().last()?).ok())
                .is_some_and(|v| v["task"] == "done");
        let summary = self.summary_bytes()?;
        let model = self.model_bytes()?;
        self.checkpointer
            .refresh_derived(&self.run, &summary, model.as_deref())?;
        tracing::info!(
            "resumed {} at checkpoint generation {generation}: {} train episodes, {} test drives, undo depth {}",
            self.run.dir().display(),
            self.counters.train_episodes,
            self.counters.test_drives,
            self.undo.len()
        );
        Ok(())
    }

    fn emit(&self, e: Event) {
        // The driver may have gone (console closed); the agent still finishes and saves.
        self.events.send(e).ok();
    }

    fn refuse(&self, why: String) {
        tracing::warn!("refused: {why}");
        self.emit(Event::Refused(why));
    }

    fn status(&self) -> Status {
        Status {
            undo_depth: self.undo.len(),
            train_episodes: self.counters.train_episodes,
            test_drives: self.counters.test_drives,
            noise_scale: self.policy.noise_scale(),
            exploring: self.policy.exploring(),
        }
    }

    fn info(&self) -> RunInfo {
        RunInfo {
            run_id: self.run_id.clone(),
            run_dir: self.run.dir().display().to_string(),
            vehicle: self.vehicle.status(),
            state: self.config.state.name().into(),
            policy: self.kind.name().into(),
            noise_half_life: self.learner_config.noise_half_life,
            optimise_steps: self.learner_config.optimise_steps,
            exploration_episodes: self.learner_config.exploration_episodes,
        }
    }

    fn summary(&self) -> Summary {
        Summary {
            run_id: self.run_id.clone(),
            config: self.config_json.clone(),
            episodes: self.records.clone(),
            table: Table::from_episodes(&self.records),
        }
    }

    /// `summary.json`'s bytes.
    fn summary_bytes(&self) -> Result<Vec<u8>> {
        Ok((serde_json::to_string_pretty(&self.summary())? + "\n").into_bytes())
    }

    /// `model.safetensors`'s bytes (the learned policy only: every member of an ensemble;
    /// the VAE state's latent learner).
    fn model_bytes(&self) -> Result<Option<Vec<u8>>> {
        if self.policy.learner().is_none() {
            return Ok(None);
        }
        let dir = self.run.checkpoint_dir();
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let tmp = dir.join(".model.safetensors.tmp");
        let bytes = self
            .policy
            .save_weights(&tmp)
            .and_then(|()| std::fs::read(&tmp).with_context(|| format!("{}", tmp.display())));
        std::fs::remove_file(&tmp).ok();
        Ok(Some(bytes?))
    }

    /// `checkpoint/vae.safetensors`, the VAE's weights for `l2d vae show` (derived: the
    /// checkpoint's state holds the VAE too); nothing without a VAE.
    fn write_vae_weights(&self) -> Result<()> {
        let Some(vae) = self.policy.vae() else {
            return Ok(());
        };
        let dir = self.run.checkpoint_dir();
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let tmp = dir.join(".vae.safetensors.tmp");
        vae.save_weights(&tmp)?;
        let bytes = std::fs::read(&tmp).with_context(|| format!("{}", tmp.display()));
        std::fs::remove_file(&tmp).ok();
        crate::runfolder::write_atomic(&dir.join(VAE_WEIGHTS_FILE), &bytes?)
    }

    /// Write a checkpoint of the state as it is now.
    fn save(&mut self) -> Result<u64> {
        let policy = self.policy.snapshot()?;
        let state = SavedRunRef {
            run_id: &self.run_id,
            counters: self.counters,
            records: &self.records,
            policy: &policy,
            undo: &self.undo,
            script: self.script.as_ref(),
        };
        let summary = self.summary_bytes()?;
        let model = self.model_bytes()?;
        self.checkpointer
            .save(&self.run, &state, &summary, model.as_deref())
    }

    fn run(mut self) -> Result<Summary> {
        self.emit(Event::Started(self.info()));
        // A resumed run: the console shows the episodes so far.
        for r in &self.records {
            self.emit(Event::EpisodeEnded(r.clone()));
        }
        let result = self.serve();
        // Whatever happened, bring the car to rest. The summary on disk is the one of the
        // last checkpoint: the state after the last finished task.
        if let Err(e) = self.vehicle.stop() {
            tracing::error!("stopping the vehicle failed: {e:#}");
        }
        let summary = self.summary();
        match result {
            Ok(()) => {
                tracing::info!("run finished: {}", self.run.dir().display());
                self.emit(Event::Finished(Box::new(summary.clone())));
                Ok(summary)
            }
            Err(e) => {
                // The binary prints the run's error itself; this line is for l2d.log.
                tracing::error!(target: RUN_FAILED_TARGET, "run failed: {e:#}");
                self.emit(Event::Error(format!("{e:#}")));
                self.emit(Event::Finished(Box::new(summary)));
                Err(e)
            }
        }
    }

    /// The next command: from the driver, or in a headless run the next task of the script
    /// (unless a quit has come).
    fn next_command(&mut self) -> Command {
        if self.script.is_none() {
            return self.commands.recv().unwrap_or(Command::Quit);
        }
        loop {
            match self.commands.try_recv() {
                Ok(Command::Run(t)) => self.refuse(format!(
                    "{} refused: this run follows its task script",
                    t.name()
                )),
                Ok(cmd) => return cmd,
                Err(TryRecvError::Disconnected) => return Command::Quit,
                Err(TryRecvError::Empty) => {
                    let next = self.script.as_mut().and_then(VecDeque::pop_front);
                    return Command::Run(next.unwrap_or(Task::Done));
                }
            }
        }
    }

    /// Take commands until done.
    fn serve(&mut self) -> Result<()> {
        loop {
            self.emit(Event::Idle(self.status()));
            let cmd = self.next_command();
            if !matches!(cmd, Command::Run(Task::Done)) {
                self.resumed_done = false;
            }
            match cmd {
                Command::Run(task @ (Task::Train | Task::Test)) => self.task(task)?,
                Command::Run(Task::Undo) => self.undo()?,
                Command::Run(Task::Done) => {
                    self.emit(Event::TaskStarted {
                        task: Task::Done,
                        index: 0,
                    });
                    if std::mem::take(&mut self.resumed_done) {
                        tracing::info!("the run was already done: nothing left to run");
                        return Ok(());
                    }
                    return self.after_task(Task::Done);
                }
                Command::Quit => {
                    self.emit(Event::TaskStarted {
                        task: Task::Done,
                        index: 0,
                    });
                    return Ok(());
                }
                Command::Disengage => {
                    self.refuse("no episode is running: nothing to take over".into())
                }
            }
            if self.quit {
                return Ok(());
            }
        }
    }

    fn snapshot(&self, task: EpisodeTask) -> Result<Snapshot> {
        let index = match task {
            EpisodeTask::Train => self.counters.train_episodes,
            EpisodeTask::Test => self.counters.test_drives,
        };
        Ok(Snapshot {
            task,
            index,
            policy: self.policy.snapshot()?,
            counters: self.counters,
            records: self.records.len(),
        })
    }

    fn restore(&mut self, s: &Snapshot) -> Result<()> {
        self.policy.restore(&s.policy)?;
        self.counters = s.counters;
        Ok(())
    }

    /// Run a train or test task with its undo snapshot, roll it back if it does not finish.
    fn task(&mut self, task: Task) -> Result<()> {
        let kind = if task == Task::Train {
            EpisodeTask::Train
        } else {
            EpisodeTask::Test
        };
        let snap = self.snapshot(kind)?;
        self.emit(Event::TaskStarted {
            task,
            index: snap.index,
        });
        tracing::info!("{} {} started", task.name(), snap.index);
        let outcome = match kind {
            EpisodeTask::Train => self.train(),
            EpisodeTask::Test => self.test(),
        };
        match outcome {
            Ok(Outcome::Finished) => {
                self.undo.push(snap);
                if self.undo.len() > self.config.undo_depth {
                    self.undo.remove(0);
                }
                self.after_task(task)
            }
            Ok(Outcome::Interrupted) => {
                tracing::warn!(
                    "{} {} interrupted: rolled back, it is not part of the run",
                    task.name(),
                    snap.index
                );
                self.rollback(&snap)?;
                if let Some(script) = &mut self.script {
                    script.push_front(task);
                }
                self.quit = true;
                Ok(())
            }
            Err(e) => {
                self.vehicle.stop().ok();
                self.rollback(&snap)?;
                let msg = format!(
                    "{} {} failed and was rolled back: {e:#}",
                    task.name(),
                    snap.index
                );
                tracing::error!("{msg}");
                self.emit(Event::Error(msg));
                Ok(())
            }
        }
    }

    fn rollback(&mut self, snap: &Snapshot) -> Result<()> {
        self.restore(snap)?;
        if self.records.len() > snap.records {
            self.records.truncate(snap.records);
            self.emit(Event::Undone {
                task: snap.task,
                index: snap.index,
            });
        }
        Ok(())
    }

    /// Record a finished task in the run folder: its line in `events.jsonl`, then the
    /// checkpoint (which covers that line).
    fn after_task(&mut self, task: Task) -> Result<()> {
        let table = Table::from_episodes(&self.records);
        let n = self.run.events_mark().lines + 1;
        let saved = self
            .run
            .append_event(&serde_json::json!({
                "n": n,
                "task": task.name(),
                "train_episodes": self.counters.train_episodes,
                "test_drives": self.counters.test_drives,
                "table": table,
            }))
            .and_then(|()| {
                crate::pause::point("event");
                self.save()
            })
            .and_then(|generation| self.write_vae_weights().map(|()| generation));
        match saved {
            Ok(generation) => {
                tracing::info!("{} saved: checkpoint generation {generation}", task.name());
                Ok(())
            }
            Err(e) => {
                self.vehicle.stop().ok();
                Err(e.context(format!(
                    "cannot save the run after {} (the car is stopped; the last complete \
                     checkpoint{} is intact: `l2d run --resume {}` continues from it)",
                    task.name(),
                    self.checkpointer
                        .generation()
                        .map(|g| format!(", generation {g},"))
                        .unwrap_or_default(),
                    self.run.dir().display()
                )))
            }
        }
    }

    fn undo(&mut self) -> Result<()> {
        let Some(snap) = self.undo.pop() else {
            self.refuse("nothing to undo".into());
            return Ok(());
        };
        self.emit(Event::TaskStarted {
            task: Task::Undo,
            index: snap.index,
        });
        self.restore(&snap)?;
        for r in &mut self.records[snap.records..] {
            r.undone = true;
        }
        tracing::info!("undid {} {}", snap.task.name(), snap.index);
        self.emit(Event::Undone {
            task: snap.task,
            index: snap.index,
        });
        self.after_task(Task::Undo)
    }

    fn train(&mut self) -> Result<Outcome> {
        let index = self.counters.train_episodes;
        self.emit(Event::WaitingForReset {
            task: EpisodeTask::Train,
            index,
            segment: 0,
            start_m: 0.0,
        });
        let obs = self
            .vehicle
            .wait_for_reset(EpisodeKind::Train { episode: index })?;
        let exploring = self.policy.exploring();
        let noise = self.policy.noise_scale();
        self.policy.begin_episode();
        let mut record = match self.drive(obs, EpisodeTask::Train, index, 0, 0.0, true)? {
            Driven::Ended(r) => r,
            Driven::Interrupted => return Ok(Outcome::Interrupted),
        };
        record.noise_scale = noise;
        record.exploring = exploring;
        self.counters.train_episodes += 1;
        self.emit(Event::EpisodeEnded(record.clone()));
        if self.policy.end_training_episode() {
            let started = Instant::now();
            let report = self.optimise()?;
            if let Some(r) = &report.ddpg {
                record.critic_loss = Some(r.critic_loss);
                record.actor_loss = r.actor_loss;
            }
            record.vae_loss = report.vae.map(|v| v.loss);
            if report.ddpg.is_some() || report.vae.is_some() {
                record.optimise_s = Some(started.elapsed().as_secs_f32());
            }
        }
        self.records.push(record);
        Ok(Outcome::Finished)
    }

    /// Optimise after a training episode, reporting progress and answering commands (a quit
    /// lets the optimisation finish first, so the task completes).
    fn optimise(&mut self) -> Result<PolicyReport> {
        let started = Instant::now();
        let mut last_event: Option<Instant> = None;
        let every = Duration::from_millis(50);
        let (commands, events, quit) = (&self.commands, &self.events, &mut self.quit);
        let refuse = |why: String| {
            tracing::warn!("refused: {why}");
            events.send(Event::Refused(why)).ok();
        };
        let report = self.policy.optimise(&mut |s| {
            crate::pause::point("optimise");
            loop {
                match commands.try_recv() {
                    Ok(Command::Quit | Command::Run(Task::Done))
                    | Err(TryRecvError::Disconnected) => {
                        if !*quit {
                            tracing::info!("finishing the optimisation, then saving and exiting");
                        }
                        *quit = true;
                    }
                    Ok(Command::Disengage) => {
                        refuse("optimising: no episode is running to take over".into())
                    }
                    Ok(Command::Run(t)) => refuse(format!(
                        "{} refused: optimising {}/{}",
                        t.name(),
                        s.step,
                        s.total
                    )),
                    Err(TryRecvError::Empty) => break,
                }
            }
            let now = Instant::now();
            if s.step == s.total || last_event.is_none_or(|t| now.duration_since(t) >= every) {
                last_event = Some(now);
                let elapsed_s = started.elapsed().as_secs_f32();
                events
                    .send(Event::Optimising(OptimiseProgress {
                        step: s.step,
                        total: s.total,
                        critic_loss: s.critic_loss,
                        actor_loss: s.actor_loss.unwrap_or(f32::NAN),
                        elapsed_s,
                        eta_s: elapsed_s / s.step as f32 * (s.total - s.step) as f32,
                    }))
                    .ok();
            }
            true
        })?;
        if let Some(r) = &report.ddpg {
            tracing::info!(
                "optimised {} steps in {:.1} s: critic {:.4}, actor {:?}, |pre-tanh| {:?}, recon {:?}",
                r.steps,
                started.elapsed().as_secs_f32(),
                r.critic_loss,
                r.actor_loss,
                r.actor_pre_tanh_abs,
                r.recon_loss
            );
        }
        Ok(report)
    }

    fn test(&mut self) -> Result<Outcome> {
        let index = self.counters.test_drives;
        let mut test = TestDrive::new(self.config.test_max_disengagements);
        loop {
            let (segment, start_m) = (test.segment(), test.start_m());
            self.emit(Event::WaitingForReset {
                task: EpisodeTask::Test,
                index,
                segment,
                start_m,
            });
            let obs = self.vehicle.wait_for_reset(test.kind())?;
            self.policy.begin_episode();
            let record = match self.drive(obs, EpisodeTask::Test, index, segment, start_m, false)? {
                Driven::Ended(r) => r,
                Driven::Interrupted => return Ok(Outcome::Interrupted),
            };
            self.emit(Event::EpisodeEnded(record.clone()));
            let go_on = test.finished(record.distance_m, record.disengagement);
            self.records.push(record);
            if !go_on {
                break;
            }
        }
        self.counters.test_drives += 1;
        Ok(Outcome::Finished)
    }

    /// Drive one episode from `obs` until it ends.
    fn drive(
        &mut self,
        mut obs: Observation,
        task: EpisodeTask,
        index: u64,
        segment: u32,
        start_m: f32,
        explore: bool,
    ) -> Result<Driven> {
        let started = Instant::now();
        let telemetry_every = Duration::from_secs_f32(1.0 / self.config.telemetry_hz.max(0.1));
        let mut last_telemetry: Option<Instant> = None;
        let mut distance = 0.0f32;
        let mut steps = 0u32;
        let end = loop {
            if let Some(end) = self.poll_during_episode(task, index)? {
                match end {
                    Some(end) => break end,
                    None => return Ok(Driven::Interrupted),
                }
            }
            let action = self.policy.act(&obs, explore, &self.scale)?;
            let step = self.vehicle.step(action)?;
            crate::pause::point("step");
            steps += 1;
            distance += step.reward_m;
            if task == EpisodeTask::Train {
                let terminal = step.end.is_some_and(|e| e.is_terminal());
                self.policy.remember(
                    &obs,
                    &step.applied,
                    step.reward_m,
                    &step.obs,
                    terminal,
                    &self.scale,
                )?;
            }
            if self.realtime > 0.0 {
                let due = started + self.policy_step.mul_f32(steps as f32 / self.realtime);
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            let now = Instant::now();
            if step.end.is_some()
                || last_telemetry.is_none_or(|t| now.duration_since(t) >= telemetry_every)
            {
                last_telemetry = Some(now);
                let status = self.vehicle.status();
                if status.link.is_some() {
                    self.emit(Event::Vehicle(status));
                }
                self.emit(Event::Telemetry(Box::new(Telemetry {
                    task,
                    index,
                    segment,
                    step: steps,
                    t_s: steps as f32 * self.policy_step.as_secs_f32(),
                    speed_kmh: step.obs.speed_kmh,
                    setpoint_kmh: step.applied.speed_setpoint_kmh,
                    steering_cmd: step.applied.steering,
                    steering_measured: step.obs.steering,
                    distance_m: distance,
                    frame: Some(step.obs.image.clone()),
                })));
            }
            obs = step.obs;
            if let Some(end) = step.end {
                break end;
            }
        };
        end_segment(self.vehicle.as_mut(), end)?;
        let record = EpisodeRecord {
            task,
            index,
            segment,
            start_m,
            distance_m: distance,
            duration_s: steps as f32 * self.policy_step.as_secs_f32(),
            steps,
            end: end.label(),
            disengagement: end.is_disengagement(),
            noise_scale: 0.0,
            exploring: false,
            critic_loss: None,
            actor_loss: None,
            vae_loss: None,
            optimise_s: None,
            undone: false,
        };
        tracing::info!(
            "{} {index}.{segment}: {:.1} m in {:.1} s, {}",
            task.name(),
            record.distance_m,
            record.duration_s,
            record.end
        );
        Ok(Driven::Ended(record))
    }

    /// Handle the commands that arrived during an episode: `Some(Some(end))` ends it (the
    /// driver took over), `Some(None)` interrupts it (quit), `None` drives on.
    #[allow(clippy::option_option)]
    fn poll_during_episode(
        &mut self,
        task: EpisodeTask,
        index: u64,
    ) -> Result<Option<Option<EpisodeEnd>>> {
        loop {
            match self.commands.try_recv() {
                Ok(Command::Disengage) => {
                    tracing::info!("operator took over");
                    return Ok(Some(Some(EpisodeEnd::Disengaged(
                        DisengageReason::Operator,
                    ))));
                }
                Ok(Command::Quit | Command::Run(Task::Done)) => {
                    self.vehicle.stop()?;
                    return Ok(Some(None));
                }
                Ok(Command::Run(t)) => self.refuse(format!(
                    "{} refused: {} episode {index} is running (space takes over)",
                    t.name(),
                    task.name()
                )),
                Err(TryRecvError::Empty) => return Ok(None),
                Err(TryRecvError::Disconnected) => return Ok(Some(None)),
            }
        }
    }
}
