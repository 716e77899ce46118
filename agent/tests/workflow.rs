//! The task workflow against a scripted vehicle: task order, undo, refusals, test drives
//! that continue after a disengagement, and the run folder's files.

use std::time::Duration;

use l2d_agent::messages::{Command, EpisodeTask, Event, Task};
use l2d_agent::policy::{ActionScale, PolicyKind};
use l2d_agent::runfolder::RunFolder;
use l2d_agent::summary::Summary;
use l2d_agent::workflow::{self, AgentConfig, AgentHandle, AgentSetup};
use l2d_vehicle::{
    Action, DisengageReason, EpisodeEnd, EpisodeKind, Image, Observation, Step, Vehicle,
    VehicleStatus,
};

/// A straight 50 m road: the car moves 0.25 m per step and leaves its lane once the
/// accumulated steering exceeds a threshold.
struct Scripted {
    pos: f32,
    drift: f32,
    route_m: f32,
}

impl Scripted {
    fn obs(&self) -> Observation {
        Observation {
            image: Image::new(4, 4),
            speed_kmh: 9.0,
            steering: 0.0,
        }
    }
}

impl Vehicle for Scripted {
    fn wait_for_reset(&mut self, kind: EpisodeKind) -> anyhow::Result<Observation> {
        self.pos = match kind {
            EpisodeKind::Train { .. } => 0.0,
            EpisodeKind::Test { start_m } => start_m,
        };
        self.drift = 0.0;
        Ok(self.obs())
    }

    fn step(&mut self, action: Action) -> anyhow::Result<Step> {
        self.pos += 0.25;
        self.drift += action.steering;
        let end = if self.drift.abs() > 1.5 {
            Some(EpisodeEnd::Disengaged(DisengageReason::LeftLane))
        } else if self.pos >= self.route_m {
            Some(EpisodeEnd::RouteComplete)
        } else {
            None
        };
        Ok(Step {
            obs: self.obs(),
            reward_m: 0.25,
            end,
            applied: action,
            truth: None,
        })
    }

    fn stop(&mut self) -> anyhow::Result<()> {
        Ok(())
    }

    fn status(&self) -> VehicleStatus {
        VehicleStatus {
            description: "scripted".into(),
            link: None,
        }
    }
}

fn start(name: &str, policy: PolicyKind) -> (AgentHandle, std::path::PathBuf) {
    start_paced(name, policy, 0.0)
}

fn start_paced(name: &str, policy: PolicyKind, realtime: f32) -> (AgentHandle, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("l2d-wf-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let run = RunFolder::create(&dir, &serde_json::json!({"test": name})).unwrap();
    let config = AgentConfig {
        policy,
        ..AgentConfig::default()
    };
    let handle = workflow::spawn(AgentSetup {
        config,
        learner: l2d_agent::LearnerConfig::default(),
        vae: l2d_agent::vae::VaeConfig::default(),
        image: (4, 4),
        seed: 7,
        config_json: serde_json::json!({}),
        vehicle: Box::new(Scripted {
            pos: 0.0,
            drift: 0.0,
            route_m: 50.0,
        }),
        run,
        scale: ActionScale {
            max_setpoint_kmh: 10.0,
        },
        policy_step_s: 0.1,
        realtime,
        start: workflow::Start::New,
        script: None,
    })
    .unwrap();
    (handle, dir)
}

/// Send each command when the agent is idle; collect every event until it finishes.
fn script(handle: AgentHandle, tasks: &[Command]) -> (Vec<Event>, Summary) {
    let mut next = tasks.iter();
    let mut events = Vec::new();
    loop {
        let e = handle
            .events
            .recv_timeout(Duration::from_secs(20))
            .expect("agent stalled");
        if matches!(e, Event::Idle(_)) {
            handle
                .commands
                .send(*next.next().unwrap_or(&Command::Run(Task::Done)))
                .unwrap();
        }
        let done = matches!(e, Event::Finished(_));
        events.push(e);
        if done {
            break;
        }
    }
    let summary = handle.thread.join().unwrap().unwrap();
    (events, summary)
}

#[test]
fn train_undo_train_replays_the_same_episode() {
    let (h, dir) = start("undo", PolicyKind::Random);
    let (_, once) = script(h, &[Command::Run(Task::Train)]);
    let (h, _) = start("undo", PolicyKind::Random);
    let (events, redo) = script(
        h,
        &[
            Command::Run(Task::Train),
            Command::Run(Task::Undo),
            Command::Run(Task::Train),
        ],
    );
    assert!(events.iter().any(|e| matches!(
        e,
        Event::Undone {
            task: EpisodeTask::Train,
            index: 0
        }
    )));
    assert_eq!(redo.episodes.len(), 2);
    assert!(redo.episodes[0].undone && !redo.episodes[1].undone);
    let mut first = redo.episodes[0].clone();
    first.undone = false;
    assert_eq!(first, once.episodes[0]);
    assert_eq!(redo.episodes[1], once.episodes[0]);
    assert_eq!(redo.table.train.episodes, 1);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn undo_twice_goes_back_two_tasks_and_then_refuses() {
    let (h, dir) = start("undo2", PolicyKind::Random);
    let (events, s) = script(
        h,
        &[
            Command::Run(Task::Train),
            Command::Run(Task::Train),
            Command::Run(Task::Undo),
            Command::Run(Task::Undo),
            Command::Run(Task::Undo),
            Command::Disengage,
        ],
    );
    assert!(s.episodes.iter().all(|e| e.undone));
    let refused: Vec<_> = events
        .iter()
        .filter_map(|e| {
            if let Event::Refused(w) = e {
                Some(w.as_str())
            } else {
                None
            }
        })
        .collect();
    assert_eq!(
        refused,
        [
            "nothing to undo",
            "no episode is running: nothing to take over"
        ]
    );
    let undo_depths: Vec<_> = events
        .iter()
        .filter_map(|e| {
            if let Event::Idle(s) = e {
                Some(s.undo_depth)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(undo_depths, [0, 1, 2, 1, 0, 0, 0]);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn a_test_drive_continues_after_each_disengagement_until_the_route_ends() {
    let (h, dir) = start("test", PolicyKind::Random);
    let (_, s) = script(h, &[Command::Run(Task::Test)]);
    assert!(
        s.episodes.len() > 1,
        "the random policy should disengage on 50 m"
    );
    let total: f32 = s.episodes.iter().map(|e| e.distance_m).sum();
    assert!(
        (total - 50.0).abs() < 0.3,
        "segments cover the route: {total}"
    );
    for (k, e) in s.episodes.iter().enumerate() {
        assert_eq!(
            (e.task, e.index, e.segment),
            (EpisodeTask::Test, 0, k as u32)
        );
    }
    assert_eq!(s.episodes.last().unwrap().end, "route_complete");
    assert_eq!(s.table.test.disengagements as usize, s.episodes.len() - 1);
    // The run folder: a summary identical to the returned one, a line per finished task
    // (the test drive, then done).
    let on_disk: Summary =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(on_disk, s);
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    let tasks: Vec<String> = events
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["task"].to_string())
        .collect();
    assert_eq!(tasks, ["\"test\"", "\"done\""]);
    std::fs::remove_dir_all(dir).ok();
}

/// The test task's continuation rule, on its own: each segment starts where the last was
/// taken over; the drive ends at the segment limit or an end that is no disengagement.
#[test]
fn a_test_drive_stops_at_its_segment_limit_or_a_clean_end() {
    use l2d_vehicle::EpisodeKind;
    let mut t = workflow::TestDrive::new(3);
    assert_eq!(
        (t.segment(), t.kind()),
        (0, EpisodeKind::Test { start_m: 0.0 })
    );
    assert!(t.finished(10.0, true));
    assert_eq!((t.segment(), t.start_m()), (1, 10.0));
    assert!(t.finished(5.0, true));
    assert!(!t.finished(7.0, true), "the third segment is the last");
    assert_eq!((t.disengagements(), t.start_m()), (3, 22.0));

    let mut clean = workflow::TestDrive::new(3);
    assert!(clean.finished(4.0, true));
    assert!(!clean.finished(246.0, false), "the route is complete");
    assert_eq!((clean.disengagements(), clean.start_m()), (1, 250.0));

    // No limit set still drives one segment; a negative distance moves nothing.
    let mut one = workflow::TestDrive::new(0);
    assert!(!one.finished(-0.1, true));
    assert_eq!((one.disengagements(), one.start_m()), (1, 0.0));
}

#[test]
fn the_zero_policy_drives_straight_through() {
    let (h, dir) = start("zero", PolicyKind::Zero);
    let (_, s) = script(h, &[Command::Run(Task::Test), Command::Run(Task::Train)]);
    assert_eq!(s.episodes.len(), 2);
    assert!(
        s.episodes
            .iter()
            .all(|e| e.end == "route_complete" && !e.disengagement)
    );
    assert_eq!(s.table.test.meters_per_disengagement, None);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn space_takes_over_and_quit_mid_episode_rolls_the_task_back() {
    let (h, dir) = start_paced("takeover", PolicyKind::Zero, 10.0);
    let mut sent = 0;
    let mut ends = Vec::new();
    let mut refused = Vec::new();
    loop {
        match h
            .events
            .recv_timeout(Duration::from_secs(20))
            .expect("agent stalled")
        {
            Event::Idle(_) if sent == 0 => {
                sent = 1;
                h.commands.send(Command::Run(Task::Train)).unwrap();
            }
            Event::Telemetry(_) if sent == 1 => {
                sent = 2;
                h.commands.send(Command::Run(Task::Test)).unwrap();
                h.commands.send(Command::Disengage).unwrap();
            }
            Event::EpisodeEnded(r) => ends.push(r.end.clone()),
            Event::Refused(w) => refused.push(w),
            Event::Idle(_) if sent == 2 => {
                sent = 3;
                h.commands.send(Command::Run(Task::Train)).unwrap();
            }
            Event::Telemetry(_) if sent == 3 => {
                sent = 4;
                h.commands.send(Command::Quit).unwrap();
            }
            Event::Finished(_) => break,
            _ => {}
        }
    }
    let s = h.thread.join().unwrap().unwrap();
    assert_eq!(ends, ["disengaged:operator"]);
    assert_eq!(refused.len(), 1);
    assert!(
        refused[0].contains("test refused: train episode 0 is running"),
        "{}",
        refused[0]
    );
    // The interrupted second episode is not part of the run.
    assert_eq!(s.episodes.len(), 1);
    assert_eq!(s.table.train.episodes, 1);
    std::fs::remove_dir_all(dir).ok();
}
