//! The training-step benchmark, printing one JSON line per size like
//! `shared/bench/torch_ddpg.py`:
//!
//! `cargo run --release -p l2d-agent --example bench_step -- --input 3x64x64 [--threads 2]
//!  [--steps 250] [--batch 64] [--infer 1000] [--phases] [--isa avx512|avx2|portable]`
//!
//! `--input` takes a comma-separated list of sizes.

use mimalloc::MiMalloc;

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

fn main() -> anyhow::Result<()> {
    let mut sizes = "3x64x64".to_string();
    let mut threads = 2usize;
    let mut cfg = l2d_agent::bench::BenchConfig::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || {
            args.next()
                .ok_or_else(|| anyhow::anyhow!("{a} needs a value"))
        };
        match a.as_str() {
            "--input" | "--sizes" => sizes = val()?,
            "--threads" => threads = val()?.parse()?,
            "--steps" => cfg.steps = val()?.parse()?,
            "--batch" => cfg.batch = val()?.parse()?,
            "--infer" => cfg.infer = val()?.parse()?,
            "--phases" => cfg.phases = true,
            "--isa" => {
                use l2d_agent::conv::Isa;
                let isa = match val()?.as_str() {
                    "avx512" => Isa::Avx512,
                    "avx2" => Isa::Avx2,
                    "portable" => Isa::Portable,
                    o => anyhow::bail!("unknown ISA {o}"),
                };
                l2d_agent::conv::force_isa(Some(isa));
            }
            o => anyhow::bail!("unknown argument {o}"),
        }
    }
    // One thread count for everything, set before any pool or candle call: rayon's global
    // pool, and the variable candle reads on every matmul.
    // SAFETY: no other thread exists yet.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", threads.to_string()) };
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()?;
    for size in sizes.split(',') {
        let d: Vec<usize> = size.split('x').map(str::parse).collect::<Result<_, _>>()?;
        let [c, h, w] = d[..] else {
            anyhow::bail!("size {size}: expected CxHxW")
        };
        let r = l2d_agent::bench::run((c, h, w), &cfg)?;
        println!("{}", serde_json::to_string(&r)?);
    }
    Ok(())
}
