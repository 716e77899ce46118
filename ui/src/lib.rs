//! l2d-ui: the operator console, the safety driver's only interface. The app state ([`App`])
//! is plain data built from the agent's events; drawing ([`draw()`]) is a pure function of it;
//! key handling ([`on_key`]) maps keys to commands; [`run_console`] owns the terminal and
//! ties them together. It never touches a model or a vehicle: it sends
//! [`Command`](l2d_agent::messages::Command)s and draws [`Event`](l2d_agent::messages::Event)s.
//!
//! The binary calls [`run_console`] with the two channel ends and [`ConsoleOptions`], and adds
//! [`log_layer`] to its tracing subscriber so the log pane shows the run's log. [`fake`] is a
//! stand-in agent for the demo (`cargo run -p l2d-ui --example demo`) and the tests.
//!
//! ```no_run
//! use tracing_subscriber::prelude::*;
//! # fn agent_thread() -> (std::sync::mpsc::Sender<l2d_agent::messages::Command>,
//! #     std::sync::mpsc::Receiver<l2d_agent::messages::Event>) { unimplemented!() }
//! let (layer, log) = l2d_ui::log_layer();
//! tracing_subscriber::registry().with(layer).init(); // plus the run folder's file layer
//! let (commands, events) = agent_thread(); // the agent's command sender, event receiver
//! let opts = l2d_ui::ConsoleOptions { log: Some(log), ..Default::default() };
//! match l2d_ui::run_console(commands, events, opts)? {
//!     l2d_ui::ConsoleExit::Finished(summary) => println!("{} episodes", summary.episodes.len()),
//!     l2d_ui::ConsoleExit::Disconnected => eprintln!("the agent stopped without finishing"),
//!     l2d_ui::ConsoleExit::Aborted => eprintln!("left before the agent finished saving"),
//! }
//! # anyhow::Ok(())
//! ```

pub mod app;
pub mod camera;
pub mod draw;
pub mod fake;
pub mod keys;
pub mod log;
pub mod run;
#[cfg(test)]
mod testutil;

use l2d_agent::summary::Summary;

pub use app::{App, Phase};
pub use draw::draw;
pub use keys::{Action, on_key};
pub use log::{LogBuffer, LogLayer, LogLine, log_layer};
pub use run::{run_console, run_loop};

/// What the console needs that does not change while it runs.
#[derive(Clone, Debug)]
pub struct ConsoleOptions {
    /// Shown first in the header line.
    pub title: String,
    /// The buffer [`log_layer`] fills; `None`: the log pane shows the console's own lines only.
    pub log: Option<LogBuffer>,
    /// The speed limit, km/h: the speed bars run to 1.25 times it, with a mark at it.
    pub speed_limit_kmh: f32,
}

impl Default for ConsoleOptions {
    fn default() -> Self {
        Self {
            title: "l2d".into(),
            log: None,
            speed_limit_kmh: 10.0,
        }
    }
}

/// How the console ended.
#[derive(Clone, Debug, PartialEq)]
pub enum ConsoleExit {
    /// The agent finished (after done, quit or Ctrl-C) and sent its summary.
    Finished(Box<Summary>),
    /// The agent's event channel closed without [`Finished`](ConsoleExit::Finished) (the
    /// agent thread ended or died).
    Disconnected,
    /// The driver pressed Ctrl-C a second time while the agent was still finishing: the
    /// console left without waiting; the agent may still be saving.
    Aborted,
}
