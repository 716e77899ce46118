//! The `l2d` binary: command line, wiring of vehicle, agent and console, headless task
//! scripts, the benchmarks and the evaluation.

use mimalloc::MiMalloc;

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

fn main() {
    eprintln!("l2d: not yet wired");
    std::process::exit(2);
}
