//! The `l2d` binary: command line, wiring of vehicle, agent and console, headless task
//! scripts, the benchmarks and the evaluation.

mod cli;
mod config;
mod controller_bench;
mod eval;
mod headless;
mod logging;
mod roads_cmd;
mod script;
mod sim_cmd;
mod soak_cmd;
mod vae_cmd;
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
    // candle reads the thread count on every matmul unless it is set: set it once.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", n.to_string()) };
    }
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
