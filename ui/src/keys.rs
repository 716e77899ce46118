//! Key handling: [`on_key`] maps one key press, given the console's state, to an [`Action`]:
//! a command for the agent, a refusal with its reason, or a change of popup. It is pure, so
//! every key is tested as key → action without a terminal.
//!
//! The keys (also in the help popup, [`KEYS`]):
//! - `t` train, `e` test, `u` undo: refused while a task runs, `u` also with nothing to undo.
//! - `d` done and `q` quit ask for confirmation (`y`/`n`); `d` only between tasks, `q` at any
//!   time (the agent stops the car first).
//! - `space` takes over (sends [`Command::Disengage`]) in every state and under every popup:
//!   a takeover is never swallowed by the console.
//! - `Ctrl-C` quits at once, without confirmation (sends [`Command::Quit`]); a second `Ctrl-C`
//!   while the agent is still saving leaves the console without waiting for it.
//! - `?` toggles the help popup; `Esc` closes a popup.
//!
//! Letters work in either case, so Caps Lock does not lock the driver out.

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use l2d_agent::messages::{Command, Task};

use crate::app::{App, Overlay, Phase, episode_noun};

/// What to confirm with `y`/`n`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Confirm {
    /// `d`: finish the run (save, write the summary, exit).
    Done,
    /// `q`: stop whatever runs, then finish as done does.
    Quit,
}

impl Confirm {
    /// The command sent on `y`.
    pub fn command(self) -> Command {
        match self {
            Confirm::Done => Command::Run(Task::Done),
            Confirm::Quit => Command::Quit,
        }
    }
}

/// What a key press asks for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Action {
    /// Nothing (a key release, a modifier alone).
    None,
    /// Send this command to the agent.
    Send(Command),
    /// The key makes no sense now; the reason is shown in the status line.
    Refuse(String),
    /// Open or close the help popup.
    ToggleHelp,
    /// Close the open popup.
    CloseOverlay,
    /// Ask the driver to confirm with `y`/`n`.
    Confirm(Confirm),
    /// Leave the console now, without waiting for the agent to finish.
    ForceExit,
}

/// Every key, as listed in the help popup: (key, what it does).
pub const KEYS: &[(&str, &str)] = &[
    (
        "t",
        "train: drive an episode with the noisy policy, then optimise",
    ),
    ("e", "test: drive the test route with the noise-free policy"),
    ("u", "undo: revert the previous train or test task exactly"),
    ("d", "done: save, write the summary and exit (asks y/n)"),
    (
        "space",
        "TAKE OVER: end the running episode as a disengagement",
    ),
    ("q", "quit: stop the car, then finish as done (asks y/n)"),
    (
        "Ctrl-C",
        "quit at once, no question; twice: leave without waiting",
    ),
    ("?", "this help"),
    ("Esc", "close a popup"),
];

/// Map a key press to an action, given the console's state.
pub fn on_key(app: &App, key: KeyEvent) -> Action {
    if key.kind == KeyEventKind::Release {
        return Action::None;
    }
    let ctrl = key.modifiers.contains(KeyModifiers::CONTROL);
    if ctrl && matches!(key.code, KeyCode::Char('c' | 'C')) {
        return if app.finishing || app.phase == Phase::Finished {
            Action::ForceExit
        } else {
            Action::Send(Command::Quit)
        };
    }
    if key.code == KeyCode::Char(' ') {
        // The takeover is never refused by the console: the agent knows best whether an
        // episode runs, and a stale screen must not swallow the driver's takeover.
        return Action::Send(Command::Disengage);
    }
    if ctrl {
        return Action::None;
    }
    let ch = match key.code {
        KeyCode::Char(c) => Some(c.to_ascii_lowercase()),
        _ => None,
    };
    match app.overlay {
        Some(Overlay::Confirm(kind)) => {
            return match (ch, key.code) {
                (Some('y'), _) => {
                    if app.finishing {
                        Action::Refuse("already finishing: waiting for the agent to save".into())
                    } else if kind == Confirm::Done && app.phase.is_busy() {
                        Action::Refuse(busy_reason(app, "done"))
                    } else {
                        Action::Send(kind.command())
                    }
                }
                (Some('n'), _) | (_, KeyCode::Esc) => Action::CloseOverlay,
                _ => Action::Refuse("answer y (yes) or n (no)".into()),
            };
        }
        Some(Overlay::Help) => return Action::CloseOverlay,
        None => {}
    }
    if key.code == KeyCode::Esc {
        return Action::None;
    }
    let Some(ch) = ch else {
        return Action::Refuse(format!(
            "{} does nothing here: ? lists the keys",
            key_name(key)
        ));
    };
    match ch {
        '?' => Action::ToggleHelp,
        't' => run_task(app, Task::Train),
        'e' => run_task(app, Task::Test),
        'u' => run_task(app, Task::Undo),
        'd' => match refusal(app, "done") {
            Some(reason) => Action::Refuse(reason),
            None => Action::Confirm(Confirm::Done),
        },
        'q' if app.finishing => {
            Action::Refuse("already finishing: waiting for the agent to save".into())
        }
        'q' => Action::Confirm(Confirm::Quit),
        other => Action::Refuse(format!("'{other}' does nothing: ? lists the keys")),
    }
}

fn run_task(app: &App, task: Task) -> Action {
    if let Some(reason) = refusal(app, task.name()) {
        return Action::Refuse(reason);
    }
    if task == Task::Undo && app.undo_depth() == 0 {
        return Action::Refuse("undo refused: nothing to undo".into());
    }
    Action::Send(Command::Run(task))
}

/// Why a task key cannot be acted on now, if it cannot.
fn refusal(app: &App, what: &str) -> Option<String> {
    if app.finishing || matches!(app.phase, Phase::Finishing | Phase::Finished) {
        return Some(format!("{what} refused: the run is finishing"));
    }
    if app.phase == Phase::Connecting {
        return Some(format!("{what} refused: the agent has not started yet"));
    }
    app.phase.is_busy().then(|| busy_reason(app, what))
}

fn busy_reason(app: &App, what: &str) -> String {
    let why = match &app.phase {
        Phase::Requested(task) => format!("{} was asked for, waiting for the agent", task.name()),
        Phase::Starting { task, index } => format!("{} {index} is starting", episode_noun(*task)),
        Phase::WaitingForReset { task, index, .. } => {
            format!("{} {index} waits for the reset", episode_noun(*task))
        }
        Phase::Running { task, index, .. } => {
            format!(
                "{} {index} is running (space takes over)",
                episode_noun(*task)
            )
        }
        Phase::Ended { task, index } => format!("{} {index} is finishing", episode_noun(*task)),
        Phase::Optimising { progress, .. } => {
            format!("optimising, step {}/{}", progress.step, progress.total)
        }
        Phase::Undoing => "an undo is under way".into(),
        Phase::Connecting | Phase::Idle | Phase::Stopped | Phase::Finishing | Phase::Finished => {
            "the agent is busy".into()
        }
    };
    format!("{what} refused: {why}")
}

fn key_name(key: KeyEvent) -> String {
    match key.code {
        KeyCode::Enter => "Enter".into(),
        KeyCode::Tab => "Tab".into(),
        KeyCode::Backspace => "Backspace".into(),
        KeyCode::F(n) => format!("F{n}"),
        other => format!("{other:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::*;
    use crossterm::event::KeyEventState;
    use l2d_agent::messages::{EpisodeTask, Event};

    fn press(app: &mut App, k: KeyEvent) -> Action {
        let action = on_key(app, k);
        app.apply(&action);
        action
    }

    fn refused(action: &Action, words: &str) -> bool {
        matches!(action, Action::Refuse(r) if r.contains(words))
    }

    #[test]
    fn task_keys_send_their_commands_when_idle() {
        let app = idle_app(1);
        assert_eq!(
            on_key(&app, key('t')),
            Action::Send(Command::Run(Task::Train))
        );
        assert_eq!(
            on_key(&app, key('e')),
            Action::Send(Command::Run(Task::Test))
        );
        assert_eq!(
            on_key(&app, key('u')),
            Action::Send(Command::Run(Task::Undo))
        );
        assert_eq!(
            on_key(&app, key('T')),
            Action::Send(Command::Run(Task::Train)),
            "caps lock"
        );
        let release = KeyEvent {
            kind: KeyEventKind::Release,
            state: KeyEventState::NONE,
            ..key('t')
        };
        assert_eq!(on_key(&app, release), Action::None);
    }

    #[test]
    fn task_keys_are_refused_while_an_episode_runs_or_optimises() {
        let mut app = idle_app(1);
        app.on_event(Event::TaskStarted {
            task: Task::Train,
            index: 3,
        });
        app.on_event(Event::Telemetry(Box::new(telemetry(EpisodeTask::Train, 3))));
        for c in ['t', 'e', 'u', 'd'] {
            let a = on_key(&app, key(c));
            assert!(refused(&a, "train episode 3 is running"), "{c}: {a:?}");
        }
        app.on_event(Event::Optimising(progress(120)));
        let a = on_key(&app, key('e'));
        assert!(refused(&a, "optimising, step 120/250"), "{a:?}");
        app.on_event(Event::WaitingForReset {
            task: EpisodeTask::Test,
            index: 0,
            segment: 1,
            start_m: 40.0,
        });
        assert!(refused(&on_key(&app, key('t')), "waits for the reset"));
    }

    #[test]
    fn undo_is_refused_with_nothing_to_undo() {
        let app = idle_app(0);
        assert!(refused(&on_key(&app, key('u')), "nothing to undo"));
    }

    #[test]
    fn a_second_request_is_refused_until_the_agent_answers() {
        let mut app = idle_app(1);
        assert_eq!(
            press(&mut app, key('t')),
            Action::Send(Command::Run(Task::Train))
        );
        assert!(refused(&press(&mut app, key('t')), "train was asked for"));
        // The agent refuses: the console is idle again and says why.
        app.on_event(Event::Refused("the car is not ready".into()));
        assert_eq!(app.phase, crate::Phase::Idle);
        assert!(
            app.current_message()
                .unwrap()
                .text
                .contains("the car is not ready")
        );
        assert_eq!(
            on_key(&app, key('t')),
            Action::Send(Command::Run(Task::Train))
        );
    }

    #[test]
    fn quit_asks_for_confirmation_then_sends_quit() {
        let mut app = idle_app(1);
        assert_eq!(press(&mut app, key('q')), Action::Confirm(Confirm::Quit));
        assert_eq!(app.overlay, Some(Overlay::Confirm(Confirm::Quit)));
        assert!(
            refused(&press(&mut app, key('t')), "answer y"),
            "other keys wait"
        );
        assert_eq!(press(&mut app, key('n')), Action::CloseOverlay);
        assert_eq!(app.overlay, None);
        press(&mut app, key('q'));
        assert_eq!(press(&mut app, key('y')), Action::Send(Command::Quit));
        assert!(app.finishing);
        assert!(refused(&press(&mut app, key('t')), "finishing"));
        assert!(refused(&press(&mut app, key('q')), "already finishing"));
    }

    #[test]
    fn quit_works_while_an_episode_runs_but_done_does_not() {
        let mut app = idle_app(1);
        app.on_event(Event::TaskStarted {
            task: Task::Test,
            index: 0,
        });
        assert!(refused(&press(&mut app, key('d')), "refused"));
        assert_eq!(press(&mut app, key('q')), Action::Confirm(Confirm::Quit));
        assert_eq!(press(&mut app, key('y')), Action::Send(Command::Quit));
    }

    #[test]
    fn done_asks_for_confirmation_then_sends_done() {
        let mut app = idle_app(1);
        assert_eq!(press(&mut app, key('d')), Action::Confirm(Confirm::Done));
        assert_eq!(
            press(&mut app, KeyEvent::from(KeyCode::Esc)),
            Action::CloseOverlay
        );
        press(&mut app, key('d'));
        assert_eq!(
            press(&mut app, key('Y')),
            Action::Send(Command::Run(Task::Done))
        );
        assert_eq!(app.phase, crate::Phase::Finishing);
    }

    #[test]
    fn space_takes_over_in_every_state_and_under_every_popup() {
        let mut app = idle_app(1);
        app.on_event(Event::TaskStarted {
            task: Task::Train,
            index: 0,
        });
        app.on_event(Event::Telemetry(Box::new(telemetry(EpisodeTask::Train, 0))));
        assert_eq!(press(&mut app, key(' ')), Action::Send(Command::Disengage));
        press(&mut app, key('?'));
        assert_eq!(app.overlay, Some(Overlay::Help));
        assert_eq!(on_key(&app, key(' ')), Action::Send(Command::Disengage));
        press(&mut app, key('x'));
        press(&mut app, key('q'));
        assert_eq!(on_key(&app, key(' ')), Action::Send(Command::Disengage));
        // Even when the console believes nothing runs: the agent decides.
        assert_eq!(
            on_key(&idle_app(0), key(' ')),
            Action::Send(Command::Disengage)
        );
    }

    #[test]
    fn ctrl_c_quits_at_once_and_a_second_one_leaves() {
        let mut app = idle_app(1);
        assert_eq!(press(&mut app, ctrl('c')), Action::Send(Command::Quit));
        assert_eq!(press(&mut app, ctrl('c')), Action::ForceExit);
    }

    #[test]
    fn help_opens_and_any_key_closes_it_without_acting() {
        let mut app = idle_app(1);
        assert_eq!(press(&mut app, key('?')), Action::ToggleHelp);
        assert_eq!(app.overlay, Some(Overlay::Help));
        assert_eq!(
            press(&mut app, key('t')),
            Action::CloseOverlay,
            "t only closes the help"
        );
        assert_eq!(app.overlay, None);
    }

    #[test]
    fn unknown_keys_say_so() {
        let app = idle_app(1);
        assert!(refused(&on_key(&app, key('x')), "? lists the keys"));
        assert!(refused(
            &on_key(&app, KeyEvent::from(KeyCode::Enter)),
            "Enter does nothing"
        ));
    }

    #[test]
    fn task_keys_wait_for_the_agent_to_start() {
        let app = App::new(crate::ConsoleOptions::default());
        assert!(refused(&on_key(&app, key('t')), "not started"));
        assert_eq!(on_key(&app, key('q')), Action::Confirm(Confirm::Quit));
    }
}
