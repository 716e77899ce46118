//! The run loop: owns the terminal, reads keys with a short poll, drains the agent's events
//! without ever blocking on them, redraws at least every [`REDRAW`], and returns when the
//! agent has finished (or is gone). [`run_console`] opens the real terminal; [`run_loop`]
//! runs on any backend and [`Input`] so that tests drive it with a `TestBackend`.

use std::io::{IsTerminal as _, stdout};
use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use crossterm::event::{self, Event as TermEvent};
use crossterm::execute;
use crossterm::terminal::{
    EnterAlternateScreen, LeaveAlternateScreen, disable_raw_mode, enable_raw_mode,
};
use l2d_agent::messages::{Command, Event};
use ratatui::Terminal;
use ratatui::backend::{Backend, CrosstermBackend};

use crate::app::{App, MessageLevel, Phase};
use crate::keys::{Action, on_key};
use crate::{ConsoleExit, ConsoleOptions, draw};

/// The longest the screen goes without a redraw (so at least 10 redraws a second).
pub const REDRAW: Duration = Duration::from_millis(100);

/// How long one wait for a key lasts; a key is acted on within this (plus a draw).
pub const POLL: Duration = Duration::from_millis(40);

/// Events taken from the agent per loop turn, so a flood cannot starve the keys.
const EVENTS_PER_TURN: usize = 256;

/// Where terminal events (keys, resizes) come from.
pub trait Input {
    /// The next terminal event, waiting at most `timeout`; `None` when there was none.
    /// `app` is the state on screen (a scripted input in a test waits for a state before it
    /// presses its next key; the terminal ignores it).
    fn next_event(&mut self, app: &App, timeout: Duration) -> anyhow::Result<Option<TermEvent>>;
}

/// Terminal events from crossterm.
#[derive(Debug, Default)]
pub struct CrosstermInput;

impl Input for CrosstermInput {
    fn next_event(&mut self, _app: &App, timeout: Duration) -> anyhow::Result<Option<TermEvent>> {
        if event::poll(timeout).context("reading the terminal's keys")? {
            Ok(Some(event::read().context("reading the terminal's keys")?))
        } else {
            Ok(None)
        }
    }
}

/// Open the console in this terminal and run it until the agent sends [`Event::Finished`] or
/// its channel closes. Commands go out on `commands`; events come in on `events`.
///
/// The terminal (raw mode, alternate screen, cursor) is restored when this returns, with a
/// result or an error, and on a panic in any thread (a panic hook restores it before the
/// message prints, and the console then returns an error).
/// Keys are described in [`keys`](crate::keys); Ctrl-C quits without confirmation, and a
/// second Ctrl-C returns [`ConsoleExit::Aborted`] without waiting for the agent.
pub fn run_console(
    commands: Sender<Command>,
    events: Receiver<Event>,
    opts: ConsoleOptions,
) -> anyhow::Result<ConsoleExit> {
    if !stdout().is_terminal() {
        anyhow::bail!("the console needs a terminal on stdout (headless runs: `l2d run`)");
    }
    install_panic_hook();
    PANICKED.store(false, Ordering::SeqCst);
    enable_raw_mode().context("switching the terminal to raw mode")?;
    ACTIVE.store(true, Ordering::SeqCst);
    let _restore = RestoreOnDrop;
    execute!(stdout(), EnterAlternateScreen).context("entering the alternate screen")?;
    let mut terminal =
        Terminal::new(CrosstermBackend::new(stdout())).context("opening the console")?;
    terminal.clear().context("clearing the terminal")?;
    run_loop(&mut terminal, &mut CrosstermInput, &commands, &events, opts)
}

/// Whether the console holds the terminal (raw mode, alternate screen).
static ACTIVE: AtomicBool = AtomicBool::new(false);
/// Set by the panic hook when a thread panicked while the console held the terminal.
static PANICKED: AtomicBool = AtomicBool::new(false);

/// Give the terminal back: cooked mode, main screen, visible cursor (once).
fn restore_terminal() {
    if ACTIVE.swap(false, Ordering::SeqCst) {
        let _ = disable_raw_mode();
        let _ = execute!(stdout(), LeaveAlternateScreen, crossterm::cursor::Show);
    }
}

/// A panic in any thread (the UI's or the agent's) restores the terminal before the panic
/// message prints, so the message is readable; the run loop then stops with an error.
fn install_panic_hook() {
    static HOOK: Once = Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if ACTIVE.load(Ordering::SeqCst) {
                PANICKED.store(true, Ordering::SeqCst);
                restore_terminal();
            }
            previous(info);
        }));
    });
}

/// Restores the terminal when dropped (normal return, error return, unwinding).
struct RestoreOnDrop;

impl Drop for RestoreOnDrop {
    fn drop(&mut self) {
        restore_terminal();
    }
}

/// The console's loop on any backend and input; [`run_console`] calls it with the real
/// terminal. Returns like [`run_console`].
pub fn run_loop<B: Backend>(
    terminal: &mut Terminal<B>,
    input: &mut impl Input,
    commands: &Sender<Command>,
    events: &Receiver<Event>,
    opts: ConsoleOptions,
) -> anyhow::Result<ConsoleExit>
where
    B::Error: Send + Sync + 'static,
{
    let log = opts.log.clone();
    let mut app = App::new(opts);
    let mut last_draw: Option<Instant> = None;
    let mut dirty = true;
    loop {
        if PANICKED.load(Ordering::SeqCst) {
            anyhow::bail!("a thread panicked while the console ran (its message is above)");
        }
        for _ in 0..EVENTS_PER_TURN {
            match events.try_recv() {
                Ok(event) => {
                    app.on_event(event);
                    dirty = true;
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    tracing::warn!("the agent's channel closed before it finished");
                    return Ok(ConsoleExit::Disconnected);
                }
            }
            if app.phase == Phase::Finished {
                break;
            }
        }
        if app.phase == Phase::Finished
            && let Some(summary) = app.summary.take()
        {
            return Ok(ConsoleExit::Finished(summary));
        }
        if let Some(log) = &log {
            let lines = log.drain();
            if !lines.is_empty() {
                app.push_log(lines);
                dirty = true;
            }
        }
        let now = Instant::now();
        app.tick(now);
        if dirty || last_draw.is_none_or(|t| now.duration_since(t) >= REDRAW) {
            terminal
                .draw(|frame| draw(frame, &app))
                .context("drawing the console")?;
            last_draw = Some(now);
            dirty = false;
        }
        let timeout = last_draw.map_or(POLL, |t| REDRAW.saturating_sub(t.elapsed()).min(POLL));
        match input.next_event(&app, timeout)? {
            Some(TermEvent::Key(key)) => {
                let action = on_key(&app, key);
                match &action {
                    Action::Send(command) => {
                        tracing::info!("operator: {}", describe(*command));
                        if commands.send(*command).is_err() {
                            app.post(MessageLevel::Error, "the agent is gone: its channel closed");
                            dirty = true;
                            continue;
                        }
                    }
                    Action::ForceExit => {
                        tracing::warn!("operator: left the console before the agent finished");
                        return Ok(ConsoleExit::Aborted);
                    }
                    _ => {}
                }
                app.apply(&action);
                dirty = true;
            }
            Some(TermEvent::Resize(..)) => dirty = true,
            Some(_) | None => {}
        }
    }
}

fn describe(command: Command) -> String {
    match command {
        Command::Run(task) => task.name().to_string(),
        Command::Disengage => "take over".into(),
        Command::Quit => "quit".into(),
    }
}
