//! The `l2d` binary: command line, wiring of vehicle, agent and console, headless task
//! scripts, the benchmarks and the evaluation.

mod cli;
mod config;
mod headless;
mod logging;
mod script;
mod sim_cmd;
mod vehicles;

use std::process::ExitCode;

use clap::Parser;
use mimalloc::MiMalloc;

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

/// An error in what the user asked for (exit code 2), as opposed to a failure while doing it
/// (exit code 1).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Build a [`UsageError`].
pub fn usage(msg: impl Into<String>) -> anyhow::Error {
    UsageError(msg.into()).into()
}

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    match cli::dispatch(cli) {
        Ok(code) => code,
        Err(e) => {
            let usage = e.downcast_ref::<UsageError>().is_some()
                || e.chain()
                    .any(|c| c.downcast_ref::<script::ScriptError>().is_some())
                || e.chain()
                    .any(|c| c.downcast_ref::<config::ConfigError>().is_some());
            eprintln!("error: {e:#}");
            ExitCode::from(if usage { 2 } else { 1 })
        }
    }
}
