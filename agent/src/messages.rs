//! The messages between the agent thread and whoever drives it (the console's UI thread or
//! the headless task runner): [`Command`]s in, [`Event`]s out. Nothing else crosses.

use l2d_vehicle::{Image, VehicleStatus};
use serde::{Deserialize, Serialize};

use crate::summary::{EpisodeRecord, Summary};

/// A task of the paper's Figure 2, chosen by the safety driver.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// An episode with the noisy policy, then (after the exploration episodes) optimisation.
    Train,
    /// A drive over the test route with the noise-free policy, no optimisation.
    Test,
    /// Revert the previous train or test task exactly.
    Undo,
    /// Save, write the summary and exit.
    Done,
}

impl Task {
    /// The task's name as written in task scripts and summaries.
    pub fn name(self) -> &'static str {
        match self {
            Task::Train => "train",
            Task::Test => "test",
            Task::Undo => "undo",
            Task::Done => "done",
        }
    }
}

/// What the console or the runner asks of the agent thread.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// Run a task. Refused (with [`Event::Refused`]) while another task runs.
    Run(Task),
    /// The safety driver takes over: the running episode ends as a disengagement.
    Disengage,
    /// Stop what runs (the car is brought to rest), save and finish as [`Task::Done`] does.
    Quit,
}

/// Which kind of episode an event is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeTask {
    /// A training episode.
    Train,
    /// A test episode (one segment of a test drive over the route).
    Test,
}

impl EpisodeTask {
    /// `train` or `test`.
    pub fn name(self) -> &'static str {
        match self {
            EpisodeTask::Train => "train",
            EpisodeTask::Test => "test",
        }
    }
}

/// Facts about the run that do not change while it runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// The run's id (its folder's name).
    pub run_id: String,
    /// The run folder.
    pub run_dir: String,
    /// The vehicle (sim, or the CAN interface).
    pub vehicle: VehicleStatus,
    /// The state representation: `pixels` or `vae`.
    pub state: String,
    /// The policy: `learned`, `zero` or `random`.
    pub policy: String,
    /// Training episodes over which the exploration noise scale halves.
    pub noise_half_life: f32,
    /// Optimisation steps after each training episode.
    pub optimise_steps: u32,
    /// Training episodes of pure exploration before optimisation starts.
    pub exploration_episodes: u32,
}

/// Where the run stands between tasks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// How many tasks `undo` can revert now.
    pub undo_depth: usize,
    /// Training episodes run (not undone).
    pub train_episodes: u64,
    /// Test drives run (not undone).
    pub test_drives: u64,
    /// The exploration noise's current scale (1 at the start, halving every half-life).
    pub noise_scale: f32,
    /// Whether the next training episode is still a pure exploration episode.
    pub exploring: bool,
}

/// Live data of a running episode, sent at most 10 times a second.
#[derive(Clone, Debug, PartialEq)]
pub struct Telemetry {
    /// Train or test.
    pub task: EpisodeTask,
    /// The training episode's or test drive's number.
    pub index: u64,
    /// Test drives: the segment (0 until the first disengagement).
    pub segment: u32,
    /// Policy steps so far in this episode.
    pub step: u32,
    /// Time since the episode started, seconds.
    pub t_s: f32,
    /// Measured speed, km/h.
    pub speed_kmh: f32,
    /// Speed set-point sent to the controller, km/h.
    pub setpoint_kmh: f32,
    /// Steering command sent (after limits), -1..1.
    pub steering_cmd: f32,
    /// Measured steering angle, -1..1.
    pub steering_measured: f32,
    /// Metres driven so far in this episode.
    pub distance_m: f32,
    /// The latest camera frame.
    pub frame: Option<Image>,
}

/// Progress of the optimisation after a training episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OptimiseProgress {
    /// Steps done.
    pub step: u32,
    /// Steps in all (250 by default).
    pub total: u32,
    /// Critic loss of the latest step.
    pub critic_loss: f32,
    /// Actor loss of the latest step.
    pub actor_loss: f32,
    /// Seconds since optimisation started.
    pub elapsed_s: f32,
    /// Estimated seconds left.
    pub eta_s: f32,
}

/// What the agent thread tells its driver.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// The run has started (or resumed).
    Started(RunInfo),
    /// No task runs; the agent waits for the next command.
    Idle(Status),
    /// A task has begun.
    TaskStarted {
        /// The task.
        task: Task,
        /// The training episode's or test drive's number (0 for undo and done).
        index: u64,
    },
    /// Waiting for the safety driver to reset the car (the simulator resets at once).
    WaitingForReset {
        /// Train or test.
        task: EpisodeTask,
        /// The training episode's or test drive's number.
        index: u64,
        /// Test drives: the segment about to start.
        segment: u32,
        /// Where along the route the episode starts, metres.
        start_m: f32,
    },
    /// Live data of the running episode.
    Telemetry(Box<Telemetry>),
    /// An episode ended.
    EpisodeEnded(EpisodeRecord),
    /// Optimisation progress.
    Optimising(OptimiseProgress),
    /// A task was undone; its episodes are now marked undone.
    Undone {
        /// The task that was reverted.
        task: EpisodeTask,
        /// Its number.
        index: u64,
    },
    /// A command was refused, with the reason in words.
    Refused(String),
    /// Something failed; the agent has stopped the car.
    Error(String),
    /// The vehicle's status changed (CAN link figures, automation state).
    Vehicle(VehicleStatus),
    /// The run is finished and saved; the agent thread exits after this.
    Finished(Box<Summary>),
}
