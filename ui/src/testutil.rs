//! Test helpers: apps built by feeding events, rendering into a `TestBackend`, and finding
//! text in the rendered buffer.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use l2d_agent::messages::{EpisodeTask, Event, OptimiseProgress, RunInfo, Status, Task, Telemetry};
use l2d_agent::summary::EpisodeRecord;
use l2d_vehicle::VehicleStatus;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;

use crate::{App, ConsoleOptions, draw, fake};

pub fn run_info() -> RunInfo {
    RunInfo {
        run_id: "run-42".into(),
        run_dir: "recordings/run-42".into(),
        vehicle: VehicleStatus {
            description: "sim".into(),
            link: None,
        },
        state: "vae".into(),
        policy: "learned".into(),
        noise_half_life: 12.0,
        optimise_steps: 250,
        exploration_episodes: 1,
    }
}

pub fn status(undo_depth: usize) -> Status {
    Status {
        undo_depth,
        train_episodes: 0,
        test_drives: 0,
        noise_scale: 0.71,
        exploring: false,
    }
}

pub fn record(
    task: EpisodeTask,
    index: u64,
    segment: u32,
    metres: f32,
    end: &str,
) -> EpisodeRecord {
    EpisodeRecord {
        task,
        index,
        segment,
        start_m: 0.0,
        distance_m: metres,
        duration_s: metres / 2.0,
        steps: 10,
        end: end.into(),
        disengagement: end.starts_with("disengaged"),
        noise_scale: 1.0,
        exploring: false,
        critic_loss: None,
        actor_loss: None,
        vae_loss: None,
        optimise_s: Some(5.0),
        undone: false,
    }
}

pub fn telemetry(task: EpisodeTask, index: u64) -> Telemetry {
    Telemetry {
        task,
        index,
        segment: 0,
        step: 57,
        t_s: 5.7,
        speed_kmh: 7.5,
        setpoint_kmh: 8.0,
        steering_cmd: 0.5,
        steering_measured: -0.25,
        distance_m: 11.8,
        frame: Some(fake::road_frame(10.0, 0.1, task)),
    }
}

pub fn progress(step: u32) -> OptimiseProgress {
    OptimiseProgress {
        step,
        total: 250,
        critic_loss: 0.0123,
        actor_loss: -1.5,
        elapsed_s: 4.0,
        eta_s: 12.0,
    }
}

/// An app after `Started` and `Idle`.
pub fn idle_app(undo_depth: usize) -> App {
    let mut app = App::new(ConsoleOptions::default());
    app.on_event(Event::Started(run_info()));
    app.on_event(Event::Idle(status(undo_depth)));
    app
}

/// Feed a whole train episode (started, telemetry, ended) and the idle that follows.
pub fn train_episode(app: &mut App, index: u64, metres: f32) {
    app.on_event(Event::TaskStarted {
        task: Task::Train,
        index,
    });
    app.on_event(Event::Telemetry(Box::new(telemetry(
        EpisodeTask::Train,
        index,
    ))));
    app.on_event(Event::EpisodeEnded(record(
        EpisodeTask::Train,
        index,
        0,
        metres,
        "disengaged:left_lane",
    )));
    app.on_event(Event::Idle(status(index as usize + 1)));
}

pub fn render(app: &App, width: u16, height: u16) -> Buffer {
    let mut terminal = Terminal::new(TestBackend::new(width, height)).unwrap();
    terminal.draw(|f| draw(f, app)).unwrap();
    terminal.backend().buffer().clone()
}

/// The buffer's rows as strings (every symbol we draw is one cell wide).
pub fn rows(buf: &Buffer) -> Vec<String> {
    let area = buf.area;
    (0..area.height)
        .map(|y| (0..area.width).map(|x| buf[(x, y)].symbol()).collect())
        .collect()
}

pub fn screen(buf: &Buffer) -> String {
    rows(buf).join("\n")
}

/// Where `needle` first appears: (x, y) of its first cell.
pub fn find(buf: &Buffer, needle: &str) -> Option<(u16, u16)> {
    rows(buf).iter().enumerate().find_map(|(y, row)| {
        row.find(needle)
            .map(|byte| (row[..byte].chars().count() as u16, y as u16))
    })
}

/// Where `needle` first appears inside `area`.
pub fn find_in(buf: &Buffer, needle: &str, area: ratatui::layout::Rect) -> Option<(u16, u16)> {
    rows(buf)
        .iter()
        .enumerate()
        .skip(usize::from(area.y))
        .take(usize::from(area.height))
        .find_map(|(y, row)| {
            let cells: Vec<&str> = row.split("").filter(|s| !s.is_empty()).collect();
            let x0 = usize::from(area.x);
            let x1 = usize::from(area.right()).min(cells.len());
            let part: String = cells.get(x0..x1)?.concat();
            part.find(needle)
                .map(|b| ((x0 + part[..b].chars().count()) as u16, y as u16))
        })
}

pub fn must_find(buf: &Buffer, needle: &str) -> (u16, u16) {
    find(buf, needle).unwrap_or_else(|| panic!("{needle:?} not on screen:\n{}", screen(buf)))
}

pub fn key(c: char) -> KeyEvent {
    KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE)
}

pub fn ctrl(c: char) -> KeyEvent {
    KeyEvent::new(KeyCode::Char(c), KeyModifiers::CONTROL)
}
