//! The console's run loop end to end, on a `TestBackend`, against the fake agent: keys are
//! pressed when the screen shows a given state (never after a fixed delay).

use std::time::{Duration, Instant};

use crossterm::event::{Event as TermEvent, KeyCode, KeyEvent, KeyModifiers};
use l2d_agent::messages::EpisodeTask;
use l2d_ui::fake::{self, FakeOptions};
use l2d_ui::run::Input;
use l2d_ui::{App, ConsoleExit, ConsoleOptions, Phase, run_loop};
use ratatui::Terminal;
use ratatui::backend::TestBackend;

type Condition = Box<dyn Fn(&App) -> bool>;

/// Presses each key once the app satisfies its condition; records the screen just before
/// each key (drawn from the same app at 100×30) and the status-line message right after it.
struct Script {
    steps: Vec<(Condition, KeyEvent)>,
    next: usize,
    pressed: bool,
    seen: Vec<String>,
    screens: Vec<Vec<String>>,
    deadline: Instant,
}

fn screen_of(app: &App) -> Vec<String> {
    let mut terminal = Terminal::new(TestBackend::new(100, 30)).unwrap();
    terminal.draw(|f| l2d_ui::draw(f, app)).unwrap();
    let buf = terminal.backend().buffer();
    (0..30)
        .map(|y| (0..100).map(|x| buf[(x, y)].symbol()).collect())
        .collect()
}

impl Script {
    fn new(steps: Vec<(Condition, KeyEvent)>) -> Self {
        // A guard against a hang, not a timing assertion.
        let deadline = Instant::now() + Duration::from_secs(60);
        Self {
            steps,
            next: 0,
            pressed: false,
            seen: Vec::new(),
            screens: Vec::new(),
            deadline,
        }
    }
}

impl Input for Script {
    fn next_event(&mut self, app: &App, timeout: Duration) -> anyhow::Result<Option<TermEvent>> {
        if self.pressed {
            self.pressed = false;
            self.seen.push(
                app.current_message()
                    .map(|m| m.text.clone())
                    .unwrap_or_default(),
            );
        }
        assert!(
            Instant::now() < self.deadline,
            "script stuck at step {}: {:?}",
            self.next,
            app.phase
        );
        match self.steps.get(self.next) {
            Some((ready, key)) if ready(app) => {
                self.next += 1;
                self.screens.push(screen_of(app));
                self.pressed = true;
                Ok(Some(TermEvent::Key(*key)))
            }
            _ => {
                std::thread::sleep(timeout.min(Duration::from_millis(5)));
                Ok(None)
            }
        }
    }
}

fn key(c: char) -> KeyEvent {
    KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE)
}

fn fast() -> FakeOptions {
    FakeOptions {
        pace: 0.0,
        optimise_steps: 20,
        max_episode_m: 12.0,
        ..FakeOptions::default()
    }
}

fn idle_with(n: usize) -> Condition {
    Box::new(move |app: &App| app.phase == Phase::Idle && app.episodes.len() == n)
}

#[test]
fn a_train_episode_lands_on_the_chart_and_quit_finishes_the_run() {
    let (commands, events, agent) = fake::spawn(fast());
    let mut terminal = Terminal::new(TestBackend::new(100, 30)).unwrap();
    let mut script = Script::new(vec![
        (idle_with(0), key('u')),
        (idle_with(0), key('t')),
        (idle_with(1), key('q')),
        (Box::new(|app: &App| app.overlay.is_some()), key('y')),
    ]);
    let exit = run_loop(
        &mut terminal,
        &mut script,
        &commands,
        &events,
        ConsoleOptions::default(),
    )
    .unwrap();
    agent.join().unwrap();
    let ConsoleExit::Finished(summary) = exit else {
        panic!("{exit:?}")
    };
    assert_eq!(summary.episodes.len(), 1);
    assert_eq!(summary.episodes[0].task, EpisodeTask::Train);
    assert!(
        script.seen[0].contains("nothing to undo"),
        "{:?}",
        script.seen
    );
    // Before q, the screen shows the episode's bar, labelled 0, with its metres.
    let screen = &script.screens[2];
    let label_row = screen
        .iter()
        .position(|r| r.contains("││ 0 "))
        .unwrap_or_else(|| {
            panic!("no bar labelled 0:\n{}", screen.join("\n"));
        });
    let m = summary.episodes[0].distance_m;
    let metres = if m < 9.95 {
        format!("{m:.1}")
    } else {
        format!("{m:.0}")
    };
    assert!(
        screen[label_row - 1].contains(&metres),
        "{}",
        screen.join("\n")
    );
    assert!(
        screen.iter().any(|r| r.contains("episodes  1")),
        "{}",
        screen.join("\n")
    );
    assert!(screen[1].contains("IDLE"), "{}", screen.join("\n"));
}

#[test]
fn ctrl_c_after_undo_finishes_with_the_episode_marked_undone() {
    let (commands, events, agent) = fake::spawn(fast());
    let mut terminal = Terminal::new(TestBackend::new(80, 24)).unwrap();
    let mut script = Script::new(vec![
        (idle_with(0), key('t')),
        (idle_with(1), key('u')),
        (
            Box::new(|app: &App| app.phase == Phase::Idle && app.episodes.iter().all(|e| e.undone)),
            KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL),
        ),
    ]);
    let exit = run_loop(
        &mut terminal,
        &mut script,
        &commands,
        &events,
        ConsoleOptions::default(),
    )
    .unwrap();
    agent.join().unwrap();
    let ConsoleExit::Finished(summary) = exit else {
        panic!("{exit:?}")
    };
    assert_eq!(summary.episodes.len(), 1);
    assert!(summary.episodes[0].undone);
    assert_eq!(summary.table.train.episodes, 0);
}

#[test]
fn the_console_returns_when_the_agent_goes_away() {
    let (commands, events) = (std::sync::mpsc::channel().0, {
        let (tx, rx) = std::sync::mpsc::channel::<l2d_agent::messages::Event>();
        drop(tx);
        rx
    });
    let mut terminal = Terminal::new(TestBackend::new(100, 30)).unwrap();
    let mut script = Script::new(vec![]);
    let exit = run_loop(
        &mut terminal,
        &mut script,
        &commands,
        &events,
        ConsoleOptions::default(),
    )
    .unwrap();
    assert_eq!(exit, ConsoleExit::Disconnected);
}
