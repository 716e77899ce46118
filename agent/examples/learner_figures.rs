//! Measured figures of the learner with the default settings: replay memory,
//! the cost of an undo snapshot across a training task, 250 optimisation steps, and actor
//! inference at batch 1. Synthetic frames; the numbers do not depend on their content.
//!
//! `cargo run --release -p l2d-agent --example learner_figures -- [--input 3x64x64]
//! [--threads 1] [--episodes 8] [--steps 500] [--optimise-steps 250]`

use std::time::Instant;

use anyhow::{Context, Result, bail};
use l2d_agent::{Learner, LearnerConfig, Obs, ObsSpec};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn frame(chw: (usize, usize, usize), ep: u32, t: u32) -> Vec<u8> {
    let n = chw.0 * chw.1 * chw.2;
    let mut x = (u64::from(ep) << 32 | u64::from(t)).wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

fn episode(l: &mut Learner, chw: (usize, usize, usize), ep: u32, steps: u32) -> Result<()> {
    l.begin_episode();
    let mut f = frame(chw, ep, 0);
    for t in 0..steps {
        let f2 = frame(chw, ep, t + 1);
        let s = [0.5, 0.0];
        let o = Obs {
            image: Some(&f),
            scalars: &s,
        };
        let a = l.act(&o, true)?;
        l.remember(
            &o,
            &a,
            0.2,
            &Obs {
                image: Some(&f2),
                scalars: &s,
            },
            t + 1 == steps,
        )?;
        f = f2;
    }
    l.end_training_episode();
    Ok(())
}

fn main() -> Result<()> {
    let mut chw = (3, 64, 64);
    let mut threads = "1".to_string();
    let mut episodes = 8u32;
    let mut steps = 500u32;
    let mut opt_steps = 250u32;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--input" => {
                let v: Vec<usize> = val()?
                    .split('x')
                    .map(str::parse)
                    .collect::<Result<_, _>>()?;
                let [c, h, w] = v[..] else {
                    bail!("--input wants CxHxW")
                };
                chw = (c, h, w);
            }
            "--threads" => threads = val()?,
            "--episodes" => episodes = val()?.parse()?,
            "--steps" => steps = val()?.parse()?,
            "--optimise-steps" => opt_steps = val()?.parse()?,
            _ => bail!("unknown argument {a}"),
        }
    }
    // SAFETY: no other thread exists yet.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", &threads) };
    let cfg = LearnerConfig {
        exploration_episodes: 0,
        optimise_steps: opt_steps,
        ..LearnerConfig::default()
    };
    let spec = ObsSpec {
        image: Some(chw),
        scalars: 2,
        action_dim: 2,
    };
    let mut l = Learner::new(&cfg, spec, 1)?;
    println!(
        "input {}x{}x{}, {} parameters, RAYON_NUM_THREADS={threads}",
        chw.0,
        chw.1,
        chw.2,
        l.parameter_count()
    );
    let per_slot = l.replay_bytes_per_slot();
    println!(
        "replay: {per_slot:.0} bytes per slot; {:.1} MB at the capacity of {} slots",
        per_slot * cfg.replay_capacity as f64 / 1e6,
        cfg.replay_capacity
    );

    for ep in 0..episodes {
        episode(&mut l, chw, ep, steps)?;
    }
    let t = Instant::now();
    l.optimise(&mut |_| true)?;
    println!(
        "optimise: {} steps of batch {} in {:.2} s (first call, {} fresh transitions)",
        cfg.optimise_steps,
        cfg.batch_size,
        t.elapsed().as_secs_f64(),
        u32::min(episodes * steps, cfg.optimise_steps * cfg.batch_size as u32)
    );

    let snap = l.snapshot()?;
    let m0 = snap.memory();
    episode(&mut l, chw, 1000, steps)?;
    let t = Instant::now();
    l.optimise(&mut |_| true)?;
    let opt_s = t.elapsed().as_secs_f64();
    let m1 = snap.memory();
    println!(
        "snapshot of {} transitions: networks {} B, replay tables {} B; exclusive {:.2} MB \
         right after it, {:.2} MB after one more episode of {steps} steps and its optimisation \
         (replay reachable {:.1} MB)",
        episodes * steps,
        m0.networks,
        m0.replay.fixed,
        m0.exclusive() as f64 / 1e6,
        m1.exclusive() as f64 / 1e6,
        m1.replay.reachable as f64 / 1e6
    );
    println!(
        "optimise: {} steps in {opt_s:.2} s (second call)",
        cfg.optimise_steps
    );

    let f = frame(chw, 7, 7);
    let o = Obs {
        image: Some(&f),
        scalars: &[0.5, 0.0],
    };
    let mut times = vec![];
    for _ in 0..300 {
        let t = Instant::now();
        std::hint::black_box(l.policy(&o)?);
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "actor inference at batch 1: median {:.3} ms",
        times[times.len() / 2]
    );
    Ok(())
}
