//! The `l2d` binary: command line, wiring of vehicle, agent and console, headless task
//! scripts, the benchmarks and the evaluation.

mod sim_cmd;

use clap::{Parser, Subcommand};
use mimalloc::MiMalloc;

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

/// Learning to drive in a day: DDPG from pixels on a simulator or a drive-by-wire car.
#[derive(Debug, Parser)]
#[command(name = "l2d", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The built-in simulator's tools.
    Sim(sim_cmd::SimArgs),
    /// Measure speed (policy steps per second of the simulator).
    Bench(sim_cmd::BenchArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Sim(a) => sim_cmd::run_sim(a),
        Command::Bench(a) => sim_cmd::run_bench(a),
    };
    if let Err(e) = result {
        eprintln!("l2d: {e:#}");
        std::process::exit(2);
    }
}
