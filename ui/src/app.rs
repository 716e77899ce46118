//! The console's state: plain data built from the agent's [`Event`]s ([`App::on_event`]) and
//! from the operator's keys once [`on_key`](crate::on_key) has turned them into
//! [`Action`]s ([`App::apply`]). Drawing reads it and nothing else.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use l2d_agent::messages::{
    Command, EpisodeTask, Event, OptimiseProgress, RunInfo, Status, Task, Telemetry,
};
use l2d_agent::summary::{EpisodeRecord, Summary, Table};
use l2d_vehicle::VehicleStatus;
use tracing::Level;

use crate::ConsoleOptions;
use crate::keys::{Action, Confirm};
use crate::log::LogLine;

/// Lines of log the app keeps for the log pane.
pub const LOG_LINES: usize = 200;

/// How long an informational or warning message stays in the status line.
pub const MESSAGE_TTL: Duration = Duration::from_secs(10);

/// Where the run stands, as the console understands it from the agent's events.
#[derive(Clone, Debug, PartialEq)]
pub enum Phase {
    /// No [`Event::Started`] yet.
    Connecting,
    /// No task runs; the driver chooses one.
    Idle,
    /// The console has sent `Run(task)` and waits for the agent's answer.
    Requested(Task),
    /// The agent has begun a train or test task.
    Starting {
        /// Train or test.
        task: EpisodeTask,
        /// Its number.
        index: u64,
    },
    /// The agent waits for the car (or the simulator) to be reset.
    WaitingForReset {
        /// Train or test.
        task: EpisodeTask,
        /// Its number.
        index: u64,
        /// Test drives: the segment about to start.
        segment: u32,
    },
    /// An episode is being driven.
    Running {
        /// Train or test.
        task: EpisodeTask,
        /// Its number.
        index: u64,
        /// Test drives: the segment.
        segment: u32,
    },
    /// An episode has ended; the task is not over yet (optimisation or a next segment follows).
    Ended {
        /// Train or test.
        task: EpisodeTask,
        /// Its number.
        index: u64,
    },
    /// Optimising after a training episode.
    Optimising {
        /// The training episode just driven.
        index: u64,
        /// The latest progress report.
        progress: OptimiseProgress,
    },
    /// An undo is being done.
    Undoing,
    /// Done or quit was asked for; the agent stops the car and saves.
    Finishing,
    /// The agent has finished; the console is about to close.
    Finished,
    /// The agent reported an error and stopped the car.
    Stopped,
}

impl Phase {
    /// Whether a task is under way (so no other task may start).
    pub fn is_busy(&self) -> bool {
        !matches!(self, Phase::Idle | Phase::Stopped)
    }
}

/// How serious a status-line message is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MessageLevel {
    /// Something the driver asked for happened.
    Info,
    /// A key or command was refused.
    Refused,
    /// The driver took over.
    Takeover,
    /// Something failed.
    Error,
}

/// The status line's message.
#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    /// How serious it is (its colour).
    pub level: MessageLevel,
    /// The words.
    pub text: String,
    /// When it was posted (errors stay; others fade after [`MESSAGE_TTL`]).
    pub at: Instant,
}

/// A popup over the screen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Overlay {
    /// The help popup listing every key.
    Help,
    /// A yes/no question before done or quit.
    Confirm(Confirm),
}

/// Everything the console draws, built from events and keys.
#[derive(Clone, Debug)]
pub struct App {
    /// Static options (title, speed scale).
    pub opts: ConsoleOptions,
    /// The run's facts, once [`Event::Started`] has come.
    pub info: Option<RunInfo>,
    /// The latest [`Event::Idle`] status.
    pub status: Option<Status>,
    /// The latest vehicle status.
    pub vehicle: VehicleStatus,
    /// Where the run stands.
    pub phase: Phase,
    /// Every episode ended so far, in order (undone ones marked).
    pub episodes: Vec<EpisodeRecord>,
    /// The latest telemetry of the current (or last) episode.
    pub telemetry: Option<Box<Telemetry>>,
    /// The latest optimisation progress.
    pub optimise: Option<OptimiseProgress>,
    /// What the last episode did, in words (`train episode 3: 42.1 m ...`).
    pub last_result: Option<String>,
    /// The task the last undo reverted (until the next task starts).
    pub undone: Option<(EpisodeTask, u64)>,
    /// The status-line message.
    pub message: Option<Message>,
    /// The log pane's lines, oldest first.
    pub log: VecDeque<LogLine>,
    /// An open popup.
    pub overlay: Option<Overlay>,
    /// Whether `Quit` or `Done` has been sent (every task key is refused from then on).
    pub finishing: bool,
    /// The agent's summary once it has finished.
    pub summary: Option<Box<Summary>>,
    /// The console's clock, advanced by the run loop ([`App::tick`]).
    pub now: Instant,
}

impl App {
    /// A fresh console, waiting for the agent.
    pub fn new(opts: ConsoleOptions) -> Self {
        Self {
            opts,
            info: None,
            status: None,
            vehicle: VehicleStatus::default(),
            phase: Phase::Connecting,
            episodes: Vec::new(),
            telemetry: None,
            optimise: None,
            last_result: None,
            undone: None,
            message: None,
            log: VecDeque::new(),
            overlay: None,
            finishing: false,
            summary: None,
            now: Instant::now(),
        }
    }

    /// Advance the console's clock (messages fade by it).
    pub fn tick(&mut self, now: Instant) {
        self.now = now;
    }

    /// The totals in the paper's Table I shape, from the episodes so far.
    pub fn table(&self) -> Table {
        Table::from_episodes(&self.episodes)
    }

    /// How many tasks undo can revert (0 before the first status).
    pub fn undo_depth(&self) -> usize {
        self.status.as_ref().map_or(0, |s| s.undo_depth)
    }

    /// The status-line message if it is still current.
    pub fn current_message(&self) -> Option<&Message> {
        self.message.as_ref().filter(|m| {
            m.level == MessageLevel::Error || self.now.saturating_duration_since(m.at) < MESSAGE_TTL
        })
    }

    /// Post a status-line message.
    pub fn post(&mut self, level: MessageLevel, text: impl Into<String>) {
        self.message = Some(Message {
            level,
            text: text.into(),
            at: self.now,
        });
    }

    /// Append lines to the log pane, keeping the latest [`LOG_LINES`].
    pub fn push_log(&mut self, lines: impl IntoIterator<Item = LogLine>) {
        self.log.extend(lines);
        let excess = self.log.len().saturating_sub(LOG_LINES);
        self.log.drain(..excess);
    }

    /// Update the state from one agent event.
    pub fn on_event(&mut self, event: Event) {
        match event {
            Event::Started(info) => {
                self.vehicle = info.vehicle.clone();
                self.info = Some(info);
                if self.phase == Phase::Connecting {
                    self.phase = Phase::Idle;
                }
            }
            Event::Idle(status) => {
                self.status = Some(status);
                if !matches!(self.phase, Phase::Finishing | Phase::Finished) {
                    self.phase = Phase::Idle;
                }
            }
            Event::TaskStarted { task, index } => {
                // A new task makes the previous messages (requests, refusals, errors) stale.
                self.message = None;
                self.undone = None;
                if task == Task::Done {
                    self.finishing = true;
                }
                self.phase = match task {
                    Task::Train => Phase::Starting {
                        task: EpisodeTask::Train,
                        index,
                    },
                    Task::Test => Phase::Starting {
                        task: EpisodeTask::Test,
                        index,
                    },
                    Task::Undo => Phase::Undoing,
                    Task::Done => Phase::Finishing,
                };
                if matches!(task, Task::Train | Task::Test) {
                    self.telemetry = None;
                    self.optimise = None;
                }
            }
            Event::WaitingForReset {
                task,
                index,
                segment,
                ..
            } => {
                self.phase = Phase::WaitingForReset {
                    task,
                    index,
                    segment,
                };
            }
            Event::Telemetry(t) => {
                if !matches!(self.phase, Phase::Finishing | Phase::Finished) {
                    self.phase = Phase::Running {
                        task: t.task,
                        index: t.index,
                        segment: t.segment,
                    };
                }
                // Keep the last camera frame when a report comes without one.
                let frame = match (&t.frame, self.telemetry.as_mut()) {
                    (None, Some(old)) => old.frame.take(),
                    _ => None,
                };
                self.telemetry = Some(t);
                if let (Some(frame), Some(t)) = (frame, self.telemetry.as_mut()) {
                    t.frame = Some(frame);
                }
            }
            Event::EpisodeEnded(record) => {
                self.last_result = Some(describe_episode(&record));
                if !matches!(self.phase, Phase::Finishing | Phase::Finished) {
                    self.phase = Phase::Ended {
                        task: record.task,
                        index: record.index,
                    };
                }
                self.episodes.push(record);
            }
            Event::Optimising(progress) => {
                self.optimise = Some(progress);
                if !matches!(self.phase, Phase::Finishing | Phase::Finished) {
                    let index = match &self.phase {
                        Phase::Ended { index, .. } | Phase::Optimising { index, .. } => *index,
                        _ => self.last_train_index().unwrap_or_default(),
                    };
                    self.phase = Phase::Optimising { index, progress };
                }
            }
            Event::Undone { task, index } => {
                for e in self
                    .episodes
                    .iter_mut()
                    .filter(|e| e.task == task && e.index == index)
                {
                    e.undone = true;
                }
                self.undone = Some((task, index));
                self.post(
                    MessageLevel::Info,
                    format!("undone: {} {}", episode_noun(task), index),
                );
            }
            Event::Refused(reason) => {
                if matches!(self.phase, Phase::Requested(_)) {
                    self.phase = Phase::Idle;
                }
                self.push_log([LogLine::new(
                    Level::WARN,
                    format!("agent refused: {reason}"),
                )]);
                self.post(MessageLevel::Refused, format!("agent refused: {reason}"));
            }
            Event::Error(error) => {
                if !matches!(self.phase, Phase::Finishing | Phase::Finished) {
                    self.phase = Phase::Stopped;
                }
                self.log_own(Level::ERROR, format!("agent error: {error}"));
                self.post(MessageLevel::Error, format!("error: {error}"));
            }
            Event::Vehicle(status) => self.vehicle = status,
            Event::Finished(summary) => {
                self.phase = Phase::Finished;
                self.summary = Some(summary);
            }
        }
    }

    /// Update the state after the run loop carried out an [`Action`] (a command is sent by
    /// the loop itself; this records that it was).
    pub fn apply(&mut self, action: &Action) {
        match action {
            Action::None | Action::ForceExit => {}
            Action::Send(command) => {
                self.overlay = None;
                match command {
                    Command::Run(Task::Done) => {
                        self.finishing = true;
                        self.phase = Phase::Finishing;
                        self.post(MessageLevel::Info, "done: saving and writing the summary…");
                    }
                    Command::Run(task) => {
                        self.phase = Phase::Requested(*task);
                        self.post(MessageLevel::Info, format!("{} requested", task.name()));
                    }
                    Command::Disengage => {
                        self.post(
                            MessageLevel::Takeover,
                            "TAKE OVER sent: the episode ends here",
                        );
                    }
                    Command::Quit => {
                        self.finishing = true;
                        self.phase = Phase::Finishing;
                        self.post(MessageLevel::Info, "quit: stopping the car and saving…");
                    }
                }
            }
            Action::Refuse(reason) => self.post(MessageLevel::Refused, reason.clone()),
            Action::ToggleHelp => {
                self.overlay = match self.overlay {
                    Some(Overlay::Help) => None,
                    _ => Some(Overlay::Help),
                };
            }
            Action::CloseOverlay => self.overlay = None,
            Action::Confirm(kind) => self.overlay = Some(Overlay::Confirm(*kind)),
        }
    }

    /// A log line of the console's own, when no tracing layer feeds the pane (the agent logs
    /// its refusals and errors through tracing, so with a layer they would show twice).
    fn log_own(&mut self, level: Level, text: String) {
        if self.opts.log.is_none() {
            self.push_log([LogLine::new(level, text)]);
        }
    }

    fn last_train_index(&self) -> Option<u64> {
        self.episodes
            .iter()
            .rev()
            .find(|e| e.task == EpisodeTask::Train)
            .map(|e| e.index)
    }
}

/// `train episode` or `test drive`.
pub fn episode_noun(task: EpisodeTask) -> &'static str {
    match task {
        EpisodeTask::Train => "train episode",
        EpisodeTask::Test => "test drive",
    }
}

/// `train episode 3: 42.1 m, disengaged: left lane`.
pub fn describe_episode(e: &EpisodeRecord) -> String {
    let segment = match e.task {
        EpisodeTask::Test => format!(" segment {}", e.segment),
        EpisodeTask::Train => String::new(),
    };
    format!(
        "{} {}{segment}: {:.1} m in {:.1} s, {}",
        episode_noun(e.task),
        e.index,
        e.distance_m,
        e.duration_s,
        e.end.replace('_', " ").replace(':', ": ")
    )
}
