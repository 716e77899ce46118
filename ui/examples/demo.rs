//! The console on a fake agent, to try it in a real terminal:
//! `cargo run -p l2d-ui --example demo` (add `-- --can` to pretend to be a CAN car,
//! `-- --fast` for quick episodes, `-- --panic` to see the terminal restored when the agent
//! thread panics at the second train task). The log pane shows the demo's tracing lines.

use l2d_ui::fake::{self, FakeOptions};
use l2d_ui::{ConsoleExit, ConsoleOptions};
use tracing_subscriber::prelude::*;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (layer, log) = l2d_ui::log_layer();
    tracing_subscriber::registry().with(layer).init();
    let mut opts = FakeOptions {
        can: args.iter().any(|a| a == "--can"),
        ..FakeOptions::default()
    };
    if args.iter().any(|a| a == "--fast") {
        opts.pace = 0.2;
    }
    if args.iter().any(|a| a == "--panic") {
        // The agent thread panics at the second train task: the terminal must come back.
        opts.panic_after = Some(1);
    }
    let (commands, events, agent) = fake::spawn(opts);
    tracing::info!("a fake agent stands in for the learner");
    let exit = l2d_ui::run_console(
        commands,
        events,
        ConsoleOptions {
            title: "l2d demo".into(),
            log: Some(log),
            ..ConsoleOptions::default()
        },
    )?;
    if exit != ConsoleExit::Aborted {
        let _ = agent.join();
    }
    match exit {
        ConsoleExit::Finished(summary) => eprintln!(
            "demo finished: {} episodes, {:.1} m of training",
            summary.episodes.len(),
            summary.table.train.distance_m
        ),
        other => eprintln!("demo ended: {other:?}"),
    }
    Ok(())
}
