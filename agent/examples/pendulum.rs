//! The learner on gymnasium's Pendulum-v1, written here in Rust: a check that DDPG,
//! prioritised replay, the OU noise and the optimiser are right, on a task where known
//! results exist (Stable-Baselines3's DDPG: −152 mean return).
//!
//! `cargo run --release -p l2d-agent --example pendulum -- [--seed N] [--episodes N]
//! [--td3] [--threads N]`: trains for 100 episodes of 200 steps (20,000 environment steps),
//! with 200 optimisation steps after each episode (SB3's schedule: `train_freq` one episode,
//! as many gradient steps as environment steps), and evaluates the noise-free policy on 10
//! episodes every 10 training episodes.

use std::f32::consts::PI;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use l2d_agent::{ExplorationPolicy, Learner, LearnerConfig, Obs, ObsSpec};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Pendulum-v1: dt 0.05, g 10, m 1, l 1, max torque 2, max speed 8.
struct Pendulum {
    th: f32,
    thdot: f32,
}

impl Pendulum {
    const DT: f32 = 0.05;
    const G: f32 = 10.0;
    const M: f32 = 1.0;
    const L: f32 = 1.0;
    const MAX_TORQUE: f32 = 2.0;
    const MAX_SPEED: f32 = 8.0;
    const STEPS: usize = 200;

    fn reset(rng: &mut Pcg64Mcg) -> Self {
        Self {
            th: rng.random_range(-PI..=PI),
            thdot: rng.random_range(-1.0..=1.0),
        }
    }

    fn obs(&self) -> [f32; 3] {
        [self.th.cos(), self.th.sin(), self.thdot]
    }

    /// Apply torque `2·a` (a in [−1, 1]); returns the reward.
    fn step(&mut self, a: f32) -> f32 {
        let u = (a * Self::MAX_TORQUE).clamp(-Self::MAX_TORQUE, Self::MAX_TORQUE);
        let th_n = (self.th + PI).rem_euclid(2.0 * PI) - PI;
        let cost = th_n * th_n + 0.1 * self.thdot * self.thdot + 0.001 * u * u;
        let (g, m, l, dt) = (Self::G, Self::M, Self::L, Self::DT);
        let thdot = self.thdot + (3.0 * g / (2.0 * l) * self.th.sin() + 3.0 / (m * l * l) * u) * dt;
        self.thdot = thdot.clamp(-Self::MAX_SPEED, Self::MAX_SPEED);
        self.th += self.thdot * dt;
        -cost
    }
}

fn config(td3: bool) -> LearnerConfig {
    LearnerConfig {
        gamma: 0.99,
        optimise_steps: Pendulum::STEPS as u32,
        batch_size: 128,
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        grad_clip: None,
        tau: 0.005,
        replay_capacity: 50_000,
        per_beta_steps: 20_000,
        ou_theta: 0.15,
        ou_sigma: 0.2,
        noise_half_life: 0.0,
        exploration_episodes: 1,
        exploration: ExplorationPolicy::Uniform,
        mlp_encoder: vec![128],
        hidden: 128,
        td3,
        policy_delay: 1,
        // Swing-up needs full torque; the driving default's pull towards 0 does not apply.
        actor_pre_tanh_l2: 0.0,
        // The LayerNorm default is for the conv encoder's features.
        layer_norm: false,
        ..LearnerConfig::default()
    }
}

fn evaluate(learner: &Learner, episodes: usize, rng: &mut Pcg64Mcg) -> Result<f32> {
    let mut total = 0.0;
    for _ in 0..episodes {
        let mut env = Pendulum::reset(rng);
        for _ in 0..Pendulum::STEPS {
            let o = env.obs();
            let a = learner.policy(&Obs {
                image: None,
                scalars: &o,
            })?;
            total += env.step(a[0]);
        }
    }
    Ok(total / episodes as f32)
}

fn main() -> Result<()> {
    let mut seed = 0u64;
    let mut episodes = 100usize;
    let mut td3 = false;
    let mut delay = None;
    let mut target_noise = None;
    let mut threads = "1".to_string();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--seed" => seed = val()?.parse()?,
            "--episodes" => episodes = val()?.parse()?,
            "--threads" => threads = val()?,
            "--td3" => td3 = true,
            "--policy-delay" => delay = Some(val()?.parse()?),
            "--target-noise" => target_noise = Some(val()?.parse()?),
            _ => bail!("unknown argument {a}; use --seed N, --episodes N, --threads N, --td3"),
        }
    }
    // SAFETY: no other thread exists yet.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", &threads) };

    let mut cfg = config(td3);
    if let Some(d) = delay {
        cfg.policy_delay = d;
    }
    if let Some(n) = target_noise {
        cfg.target_noise = n;
    }
    let spec = ObsSpec {
        image: None,
        scalars: 3,
        action_dim: 1,
    };
    let mut learner = Learner::new(&cfg, spec, seed)?;
    let mut env_rng = Pcg64Mcg::seed_from_u64(seed.wrapping_add(1000));
    let mut eval_rng = Pcg64Mcg::seed_from_u64(seed.wrapping_add(2000));
    println!(
        "pendulum: seed {seed}, {} DDPG{}, {} parameters, {episodes} episodes of {} steps",
        if td3 { "TD3" } else { "plain" },
        if td3 {
            " (clipped double Q, target smoothing)"
        } else {
            ""
        },
        learner.parameter_count(),
        Pendulum::STEPS
    );
    let t0 = Instant::now();
    let mut last_eval = f32::NAN;
    for ep in 1..=episodes {
        let mut env = Pendulum::reset(&mut env_rng);
        learner.begin_episode();
        let mut ret = 0.0;
        for _ in 0..Pendulum::STEPS {
            let o = env.obs();
            let a = learner.act(
                &Obs {
                    image: None,
                    scalars: &o,
                },
                true,
            )?;
            let r = env.step(a[0]);
            ret += r;
            let o2 = env.obs();
            let (obs, next) = (
                Obs {
                    image: None,
                    scalars: &o,
                },
                Obs {
                    image: None,
                    scalars: &o2,
                },
            );
            // Pendulum episodes end by the time limit only: never a terminal state.
            learner.remember(&obs, &a, r, &next, false)?;
        }
        learner.end_training_episode();
        let rep = if learner.exploring() {
            None
        } else {
            Some(learner.optimise(&mut |_| true)?)
        };
        if ep % 10 == 0 || ep == episodes {
            last_eval = evaluate(&learner, 10, &mut eval_rng)?;
            let (cl, q) = rep.map_or((f32::NAN, f32::NAN), |r| (r.critic_loss, r.q_mean));
            println!(
                "episode {ep:4}  steps {:6}  train return {ret:8.1}  eval (10 ep) {last_eval:8.1}  \
                 critic loss {cl:8.3}  mean Q {q:8.1}  {:6.1} s",
                ep * Pendulum::STEPS,
                t0.elapsed().as_secs_f32()
            );
        }
    }
    println!(
        "final: mean return {last_eval:.1} over 10 noise-free episodes after {} steps, {:.1} s",
        episodes * Pendulum::STEPS,
        t0.elapsed().as_secs_f32()
    );
    Ok(())
}
