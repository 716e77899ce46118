//! A stand-in agent for the demo and the tests: a thread that answers [`Command`]s with
//! plausible [`Event`]s (episodes that get longer as it "learns", 10 Hz telemetry with a
//! drawn road as the camera frame, 250 optimisation steps, undo, refusals), without a model
//! or a vehicle. Deterministic: the same commands give the same events.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::thread::{self, JoinHandle};
use std::time::Duration;

use l2d_agent::messages::{
    Command, EpisodeTask, Event, OptimiseProgress, RunInfo, Status, Task, Telemetry,
};
use l2d_agent::summary::{EpisodeRecord, Summary, Table};
use l2d_vehicle::{Image, LinkStatus, VehicleStatus};

/// How the fake agent behaves.
#[derive(Clone, Debug)]
pub struct FakeOptions {
    /// Wall-clock seconds per simulated second: 1 drives at real pace (10 telemetry reports a
    /// second), 0 as fast as possible (tests).
    pub pace: f32,
    /// Pretend to be a CAN car (a CAN panel, a reset wait) instead of the simulator.
    pub can: bool,
    /// Training episodes of pure exploration (no optimisation after them).
    pub exploration_episodes: u32,
    /// Optimisation steps after each training episode.
    pub optimise_steps: u32,
    /// Longest episode, metres (episodes grow towards it as the fake agent "learns").
    pub max_episode_m: f32,
    /// Panic after this many training episodes (to try the console's panic handling).
    pub panic_after: Option<u64>,
}

impl Default for FakeOptions {
    fn default() -> Self {
        Self {
            pace: 1.0,
            can: false,
            exploration_episodes: 1,
            optimise_steps: 250,
            max_episode_m: 250.0,
            panic_after: None,
        }
    }
}

/// Start the fake agent; returns the command sender, the event receiver and its thread,
/// which ends after sending [`Event::Finished`] (or when the command channel closes).
pub fn spawn(opts: FakeOptions) -> (Sender<Command>, Receiver<Event>, JoinHandle<()>) {
    let (cmd_tx, cmd_rx) = mpsc::channel();
    let (ev_tx, ev_rx) = mpsc::channel();
    let handle = thread::Builder::new()
        .name("fake-agent".into())
        .spawn(move || {
            let mut agent = Fake::new(opts, cmd_rx, ev_tx);
            agent.run();
        })
        .expect("spawning the fake agent thread");
    (cmd_tx, ev_rx, handle)
}

const HALF_LIFE: f32 = 10.0;
const ROUTE_M: f32 = 250.0;

struct Fake {
    opts: FakeOptions,
    commands: Receiver<Command>,
    events: Sender<Event>,
    episodes: Vec<EpisodeRecord>,
    /// The tasks undo can revert: (task, index).
    undo: Vec<(EpisodeTask, u64)>,
    train: u64,
    tests: u64,
    quit: bool,
}

/// How an episode ended.
enum End {
    Reached(String),
    Operator,
    Quit,
}

impl Fake {
    fn new(opts: FakeOptions, commands: Receiver<Command>, events: Sender<Event>) -> Self {
        Self {
            opts,
            commands,
            events,
            episodes: Vec::new(),
            undo: Vec::new(),
            train: 0,
            tests: 0,
            quit: false,
        }
    }

    fn send(&self, event: Event) {
        let _ = self.events.send(event);
    }

    fn vehicle(&self, engaged: bool) -> VehicleStatus {
        if self.opts.can {
            VehicleStatus {
                description: "can vcan0".into(),
                link: Some(LinkStatus {
                    interface: "vcan0".into(),
                    rx_frames_per_s: 500.0,
                    tx_frames_per_s: 300.0,
                    decode_errors: 0,
                    engaged,
                }),
            }
        } else {
            VehicleStatus {
                description: "sim".into(),
                link: None,
            }
        }
    }

    fn noise_scale(&self) -> f32 {
        0.5f32.powf(self.train as f32 / HALF_LIFE)
    }

    fn status(&self) -> Status {
        Status {
            undo_depth: self.undo.len(),
            train_episodes: self.train,
            test_drives: self.tests,
            noise_scale: self.noise_scale(),
            exploring: self.train < u64::from(self.opts.exploration_episodes),
        }
    }

    fn sleep(&self, simulated_s: f32) {
        if self.opts.pace > 0.0 {
            thread::sleep(Duration::from_secs_f32(simulated_s * self.opts.pace));
        }
    }

    fn run(&mut self) {
        self.send(Event::Started(RunInfo {
            run_id: "demo-0001".into(),
            run_dir: "recordings/demo-0001".into(),
            vehicle: self.vehicle(false),
            state: "pixels".into(),
            policy: "learned".into(),
            noise_half_life: HALF_LIFE,
            optimise_steps: self.opts.optimise_steps,
            exploration_episodes: self.opts.exploration_episodes,
        }));
        self.send(Event::Idle(self.status()));
        loop {
            let command = match self.commands.recv_timeout(Duration::from_millis(500)) {
                Ok(c) => c,
                Err(RecvTimeoutError::Timeout) => {
                    if self.opts.can {
                        self.send(Event::Vehicle(self.vehicle(false)));
                    }
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => return,
            };
            match command {
                Command::Run(Task::Train) => self.train_task(),
                Command::Run(Task::Test) => self.test_task(),
                Command::Run(Task::Undo) => self.undo_task(),
                Command::Run(Task::Done) => {
                    self.send(Event::TaskStarted {
                        task: Task::Done,
                        index: 0,
                    });
                    self.quit = true;
                }
                Command::Quit => self.quit = true,
                Command::Disengage => self.send(Event::Refused("no episode is running".into())),
            }
            if self.quit {
                self.sleep(0.5);
                let summary = Summary {
                    run_id: "demo-0001".into(),
                    config: Default::default(),
                    episodes: self.episodes.clone(),
                    table: Table::from_episodes(&self.episodes),
                };
                self.send(Event::Finished(Box::new(summary)));
                return;
            }
            self.send(Event::Idle(self.status()));
        }
    }

    /// Commands that arrive while a task runs: the takeover, quit, or a refusal.
    fn poll_busy(&mut self, what: &str) -> Option<End> {
        loop {
            match self.commands.try_recv() {
                Ok(Command::Disengage) if what == "episode" => return Some(End::Operator),
                Ok(Command::Disengage) => self.send(Event::Refused("no episode is running".into())),
                Ok(Command::Quit) => {
                    self.quit = true;
                    return Some(End::Quit);
                }
                Ok(Command::Run(task)) => self.send(Event::Refused(format!(
                    "{} while {what} runs: wait until idle",
                    task.name()
                ))),
                Err(TryRecvError::Empty) => return None,
                Err(TryRecvError::Disconnected) => {
                    self.quit = true;
                    return Some(End::Quit);
                }
            }
        }
    }

    fn train_task(&mut self) {
        let index = self.train;
        if self.opts.panic_after.is_some_and(|n| index >= n) {
            panic!("fake agent: panicking on purpose before train episode {index}");
        }
        self.send(Event::TaskStarted {
            task: Task::Train,
            index,
        });
        let noise = self.noise_scale();
        let exploring = self.status().exploring;
        // Episodes grow as the fake agent "learns", with some wobble.
        let target = (4.0 + 7.0 * index as f32 + 6.0 * unit(index, 1)).min(self.opts.max_episode_m);
        let Some(mut rec) = self.episode(EpisodeTask::Train, index, 0, 0.0, target, noise) else {
            return;
        };
        self.train += 1;
        if !exploring && !self.quit {
            let total = self.opts.optimise_steps;
            for step in 1..=total {
                self.sleep(0.012);
                if step % 5 == 0 || step == total {
                    let elapsed = step as f32 * 0.012;
                    self.send(Event::Optimising(OptimiseProgress {
                        step,
                        total,
                        critic_loss: 0.5 / (1.0 + step as f32 / 50.0) + 0.02 * unit(step as u64, 2),
                        actor_loss: -1.0 - step as f32 / 250.0,
                        elapsed_s: elapsed,
                        eta_s: (total - step) as f32 * 0.012,
                    }));
                }
                if let Some(End::Quit) = self.poll_busy("optimisation") {
                    break;
                }
            }
            rec.critic_loss = Some(0.1);
            rec.actor_loss = Some(-1.5);
            rec.optimise_s = Some(total as f32 * 0.012);
        }
        self.episodes.push(rec.clone());
        self.undo.push((EpisodeTask::Train, index));
        // The record was sent when the episode ended; the optimisation figures only go to
        // the summary.
    }

    fn test_task(&mut self) {
        let index = self.tests;
        self.send(Event::TaskStarted {
            task: Task::Test,
            index,
        });
        let mut start = 0.0;
        let mut segment = 0;
        while start < ROUTE_M && !self.quit {
            let target = (20.0
                + 40.0 * self.train as f32 * unit(index * 31 + u64::from(segment), 3))
            .min(ROUTE_M - start);
            let Some(rec) = self.episode(EpisodeTask::Test, index, segment, start, target, 0.0)
            else {
                break;
            };
            start += rec.distance_m.max(1.0);
            segment += 1;
            self.episodes.push(rec);
        }
        self.tests += 1;
        self.undo.push((EpisodeTask::Test, index));
    }

    fn undo_task(&mut self) {
        let Some((task, index)) = self.undo.pop() else {
            self.send(Event::Refused("nothing to undo".into()));
            return;
        };
        self.send(Event::TaskStarted {
            task: Task::Undo,
            index: 0,
        });
        self.sleep(0.3);
        for e in self
            .episodes
            .iter_mut()
            .filter(|e| e.task == task && e.index == index)
        {
            e.undone = true;
        }
        match task {
            EpisodeTask::Train => self.train -= 1,
            EpisodeTask::Test => self.tests -= 1,
        }
        self.send(Event::Undone { task, index });
    }

    /// Drive one episode towards `target` metres; `None` when quit stopped it before the end.
    fn episode(
        &mut self,
        task: EpisodeTask,
        index: u64,
        segment: u32,
        start_m: f32,
        target: f32,
        noise: f32,
    ) -> Option<EpisodeRecord> {
        self.send(Event::WaitingForReset {
            task,
            index,
            segment,
            start_m,
        });
        if self.opts.can {
            // The safety driver resets the car and engages the automation.
            self.sleep(1.5);
            self.send(Event::Vehicle(self.vehicle(true)));
        }
        let (mut distance, mut speed, mut t) = (0.0f32, 0.0f32, 0.0f32);
        let mut steering = 0.0f32;
        let mut step = 0u32;
        let end = loop {
            if let Some(end) = self.poll_busy("episode") {
                break end;
            }
            step += 1;
            t += 0.1;
            let setpoint = 8.0;
            speed += (setpoint - speed) * 0.15;
            distance += speed / 3.6 * 0.1;
            let wobble = (t * 0.9 + index as f32).sin() * 0.3 + noise * 0.4 * (t * 3.1).sin();
            let command = (wobble + 0.05 * unit(u64::from(step), 4)).clamp(-1.0, 1.0);
            steering += (command - steering) * 0.4;
            let frame = road_frame(distance + start_m, steering, task);
            self.send(Event::Telemetry(Box::new(Telemetry {
                task,
                index,
                segment,
                step,
                t_s: t,
                speed_kmh: speed,
                setpoint_kmh: setpoint,
                steering_cmd: command,
                steering_measured: steering,
                distance_m: distance,
                frame: Some(frame),
            })));
            self.sleep(0.1);
            if distance >= target {
                let complete = task == EpisodeTask::Test && start_m + distance >= ROUTE_M - 0.5;
                break End::Reached(
                    if complete {
                        "route_complete"
                    } else {
                        "disengaged:left_lane"
                    }
                    .into(),
                );
            }
        };
        let end = match end {
            End::Reached(label) => label,
            End::Operator => "disengaged:operator".into(),
            End::Quit => "stopped".into(),
        };
        let rec = EpisodeRecord {
            task,
            index,
            segment,
            start_m,
            distance_m: distance,
            duration_s: t,
            steps: step,
            disengagement: end.starts_with("disengaged"),
            end,
            noise_scale: noise,
            exploring: task == EpisodeTask::Train && self.status().exploring,
            critic_loss: None,
            actor_loss: None,
            vae_loss: None,
            optimise_s: None,
            undone: false,
        };
        if self.opts.can {
            self.send(Event::Vehicle(self.vehicle(false)));
        }
        self.send(Event::EpisodeEnded(rec.clone()));
        if self.quit {
            self.episodes.push(rec);
            return None;
        }
        Some(rec)
    }
}

/// A deterministic number in 0..1 from `(n, salt)` (splitmix64).
fn unit(n: u64, salt: u64) -> f32 {
    let mut z = n
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(salt.wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u64 << 24) as f32
}

/// A 64×64 camera frame: sky, grass and a grey road in perspective whose centre line moves
/// with the distance driven and which shifts against the steering.
pub fn road_frame(distance_m: f32, steering: f32, task: EpisodeTask) -> Image {
    const W: usize = 64;
    const H: usize = 64;
    let mut img = Image::new(W, H);
    let horizon = 22usize;
    let curve = (distance_m * 0.03).sin() * 0.6;
    for y in 0..H {
        for x in 0..W {
            let rgb = if y < horizon {
                let k = y as f32 / horizon as f32;
                [(90.0 + 80.0 * k) as u8, (140.0 + 70.0 * k) as u8, 235]
            } else {
                // 0 at the horizon, 1 at the bottom of the frame.
                let depth = (y - horizon) as f32 / (H - horizon) as f32;
                let centre = W as f32 / 2.0
                    + (curve * (1.0 - depth) * (1.0 - depth) - steering * depth) * 24.0;
                let half = 3.0 + depth * 30.0;
                let dx = x as f32 - centre;
                let ground_z = 1.0 / (depth + 0.05);
                if dx.abs() < half {
                    let dash = ((distance_m * 1.5 + ground_z * 4.0) as i64).rem_euclid(4) < 2;
                    if dx.abs() < 0.6 + depth && dash {
                        [235, 235, 220]
                    } else if half - dx.abs() < 0.8 + depth * 1.5 {
                        match task {
                            EpisodeTask::Train => [230, 230, 230],
                            EpisodeTask::Test => [240, 200, 60],
                        }
                    } else {
                        let g = 95 + (20.0 * depth) as u8;
                        [g, g, g + 5]
                    }
                } else {
                    let stripe = ((ground_z * 3.0) as i64).rem_euclid(2) == 0;
                    if stripe { [70, 140, 60] } else { [60, 125, 52] }
                }
            };
            let i = (y * W + x) * 3;
            img.data[i..i + 3].copy_from_slice(&rgb);
        }
    }
    img
}
