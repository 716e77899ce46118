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
