//! Speed benchmarks, one source of truth for `l2d bench` and the examples.
//!
//! - The real learner ([`learner_optimise`], [`learner_inference_ms`]): [`crate::Learner`]
//!   with the paper's defaults and network (or a given `LearnerConfig`), its replay filled with random transitions, then
//!   a warm-up and the timed optimisation steps (prioritised sampling, batch assembly, both
//!   updates, the soft update: everything `Learner::optimise` does), and the batch-1
//!   [`crate::Learner::policy`] latency. This is what a user's training runs.
//! - The PyTorch mirror ([`run`], [`optimise_250`], [`actor_inference_ms`]), below.
//!
//! The PyTorch mirror: a minimal copy of the paper's networks and one DDPG
//! optimisation step exactly as `shared/bench/torch_ddpg.py` (the PyTorch reference) runs it,
//! timed over 250 steps after 5 warm-up steps, and the batch-1 actor inference latency.
//!
//! Network: encoder 4 × (conv 3×3 stride 2, 16 channels, ReLU) → flatten, shared; actor
//! `[feat ‖ speed, steering] → FC 8 → ReLU → FC 2 → tanh`; critic
//! `[feat ‖ scalars ‖ action] → FC 8 → ReLU → FC 1`. Step: TD target from the target nets
//! (target encoder included) without a graph; critic MSE → clip 10 → Adam (encoder + critic);
//! actor −mean Q on detached features → clip 10 → Adam (actor); Polyak τ = 0.005.
//!
//! The benchmark uses rayon's global pool as configured by the caller (set the thread count
//! once at start-up, e.g. `RAYON_NUM_THREADS=2`, which candle reads too).

use crate::conv::conv_stack;
use crate::kernels::soft_update;
use crate::optim::{Adam, AdamParams};
use candle_core::{Device, Result, Tensor, Var};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;
use std::time::Instant;

/// How to run the benchmark; the defaults are the PyTorch script's.
#[derive(Clone, Debug)]
pub struct BenchConfig {
    /// Timed optimisation steps.
    pub steps: usize,
    /// Untimed steps before.
    pub warmup: usize,
    /// Batch size.
    pub batch: usize,
    /// Timed batch-1 actor inferences (after 50 untimed).
    pub infer: usize,
    /// Time each phase of the step as well.
    pub phases: bool,
    /// Seed of the weights and the random batches.
    pub seed: u64,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            steps: 250,
            warmup: 5,
            batch: 64,
            infer: 1000,
            phases: false,
            seed: 0,
        }
    }
}

/// Seconds spent in each phase of the step, summed over the timed steps.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Phases {
    pub target: f64,
    pub critic_fwd_bwd: f64,
    pub critic_clip_adam: f64,
    pub actor_fwd_bwd: f64,
    pub actor_clip_adam: f64,
    pub soft_update: f64,
}

/// One benchmark result, the same fields as the PyTorch script prints.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    #[serde(rename = "impl")]
    pub implementation: String,
    pub size: String,
    pub feat: usize,
    pub batch: usize,
    pub steps: usize,
    pub threads: usize,
    pub isa: String,
    pub train_s: f64,
    pub infer_median_ms: f64,
    pub last_losses: [f32; 2],
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phases_s: Option<Phases>,
}

/// A linear layer `y = x · w + b` with `w` stored `[in, out]`.
struct Linear {
    w: Tensor,
    b: Tensor,
}

impl Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.w)?.broadcast_add(&self.b)
    }
}

/// PyTorch's default initialisation: U(−1/√fan_in, 1/√fan_in) for weights and biases.
fn uniform(rng: &mut Pcg64Mcg, shape: &[usize], fan_in: usize) -> Result<Tensor> {
    let k = 1.0 / (fan_in as f32).sqrt();
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(-k..k)).collect();
    Tensor::from_vec(v, shape, &Device::Cpu)
}

/// The parameters of one set of networks, in a fixed order: encoder (w, b per layer), actor
/// (fc1 w, b, fc2 w, b), critic (same).
struct Params(Vec<Tensor>);

impl Params {
    fn init(rng: &mut Pcg64Mcg, c: usize, feat: usize) -> Result<Self> {
        let mut v = Vec::new();
        let mut ci = c;
        for _ in 0..4 {
            v.push(uniform(rng, &[16, ci, 3, 3], ci * 9)?);
            v.push(uniform(rng, &[16], ci * 9)?);
            ci = 16;
        }
        for (inp, out) in [(feat + 2, 8), (8, 2), (feat + 4, 8), (8, 1)] {
            v.push(uniform(rng, &[inp, out], inp)?);
            v.push(uniform(rng, &[out], inp)?);
        }
        Ok(Params(v))
    }
    fn enc(&self) -> Vec<(&Tensor, &Tensor)> {
        (0..4)
            .map(|l| (&self.0[2 * l], &self.0[2 * l + 1]))
            .collect()
    }
    fn lin(&self, i: usize) -> Linear {
        Linear {
            w: self.0[8 + 2 * i].clone(),
            b: self.0[9 + 2 * i].clone(),
        }
    }
    fn features(&self, x: &Tensor) -> Result<Tensor> {
        conv_stack(x, &self.enc())
    }
    fn actor(&self, f: &Tensor, sc: &Tensor) -> Result<Tensor> {
        let h = self.lin(0).forward(&Tensor::cat(&[f, sc], 1)?)?.relu()?;
        self.lin(1).forward(&h)?.tanh()
    }
    fn critic(&self, f: &Tensor, sc: &Tensor, a: &Tensor) -> Result<Tensor> {
        let h = self.lin(2).forward(&Tensor::cat(&[f, sc, a], 1)?)?.relu()?;
        self.lin(3).forward(&h)
    }
}

/// One replay batch, as the PyTorch script makes it.
pub struct Batch {
    obs: Tensor,
    sc: Tensor,
    act: Tensor,
    rew: Tensor,
    next_obs: Tensor,
    next_sc: Tensor,
    not_done: Tensor,
}

impl Batch {
    /// A batch of `b` random transitions of `c × h × w` images, as the PyTorch script draws.
    pub fn random(rng: &mut Pcg64Mcg, b: usize, (c, h, w): (usize, usize, usize)) -> Result<Self> {
        let dev = Device::Cpu;
        let mut t = |shape: &[usize], lo: f32, hi: f32| -> Result<Tensor> {
            let n: usize = shape.iter().product();
            Tensor::from_vec(
                (0..n)
                    .map(|_| rng.random_range(lo..hi))
                    .collect::<Vec<f32>>(),
                shape,
                &dev,
            )
        };
        Ok(Batch {
            obs: t(&[b, c, h, w], 0.0, 1.0)?,
            sc: t(&[b, 2], -1.0, 1.0)?,
            act: t(&[b, 2], -1.0, 1.0)?,
            rew: t(&[b, 1], -1.0, 1.0)?,
            next_obs: t(&[b, c, h, w], 0.0, 1.0)?,
            next_sc: t(&[b, 2], -1.0, 1.0)?,
            not_done: Tensor::ones((b, 1), candle_core::DType::F32, &dev)?,
        })
    }
}

/// The learner of the benchmark: online networks (as `Var`s), target networks (plain
/// tensors updated in place) and the two optimisers.
pub struct Agent {
    vars: Vec<Var>,
    online: Params,
    target: Params,
    opt_critic: Adam,
    opt_actor: Adam,
    gamma: f64,
    tau: f32,
}

impl Agent {
    /// Fresh networks for `c × h × w` images.
    pub fn new(seed: u64, (c, h, w): (usize, usize, usize)) -> Result<Self> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let (mut oh, mut ow) = (h, w);
        for _ in 0..4 {
            oh = crate::conv::out_dim(oh);
            ow = crate::conv::out_dim(ow);
        }
        let feat = 16 * oh * ow;
        let init = Params::init(&mut rng, c, feat)?;
        let vars = init
            .0
            .iter()
            .map(Var::from_tensor)
            .collect::<Result<Vec<_>>>()?;
        let online = Params(vars.iter().map(|v| v.as_tensor().clone()).collect());
        let target = Params(
            init.0
                .iter()
                .map(|t| t.copy())
                .collect::<Result<Vec<_>>>()?,
        );
        let cfg = AdamParams {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        // encoder + critic, and the actor
        let critic_vars = (0..8).chain(12..16).map(|i| vars[i].clone()).collect();
        let actor_vars = (8..12).map(|i| vars[i].clone()).collect();
        Ok(Agent {
            opt_critic: Adam::new(critic_vars, cfg),
            opt_actor: Adam::new(actor_vars, cfg),
            vars,
            online,
            target,
            gamma: 0.99,
            tau: 0.005,
        })
    }

    /// Features per image.
    pub fn feat(&self) -> usize {
        self.online.0[8].dim(0).unwrap_or(2) - 2
    }

    /// One DDPG optimisation step; returns the critic and actor losses.
    pub fn step(&mut self, b: &Batch, ph: Option<&mut Phases>) -> Result<[f32; 2]> {
        let mut t = Instant::now();
        let mut laps = [0.0f64; 6];
        let mut lap = |i: usize| {
            let now = Instant::now();
            laps[i] = (now - t).as_secs_f64();
            t = now;
        };
        let tg = &self.target;
        let f2 = tg.features(&b.next_obs)?;
        let a2 = tg.actor(&f2, &b.next_sc)?;
        let q2 = tg.critic(&f2, &b.next_sc, &a2)?;
        let y = b.rew.add(&(q2 * &b.not_done)?.affine(self.gamma, 0.0)?)?;
        lap(0);
        let f = self.online.features(&b.obs)?;
        let q = self.online.critic(&f, &b.sc, &b.act)?;
        let lc = (q - y)?.sqr()?.mean_all()?;
        let g = lc.backward()?;
        lap(1);
        self.opt_critic
            .step(&g, Some(10.0))
            .map_err(|e| candle_core::Error::Msg(format!("{e:#}")))?;
        drop(g);
        lap(2);
        let fa = f.detach();
        let a = self.online.actor(&fa, &b.sc)?;
        let la = self.online.critic(&fa, &b.sc, &a)?.mean_all()?.neg()?;
        let g = la.backward()?;
        lap(3);
        self.opt_actor
            .step(&g, Some(10.0))
            .map_err(|e| candle_core::Error::Msg(format!("{e:#}")))?;
        drop(g);
        lap(4);
        soft_update(&self.target.0, &self.online.0, self.tau)?;
        lap(5);
        if let Some(p) = ph {
            p.target += laps[0];
            p.critic_fwd_bwd += laps[1];
            p.critic_clip_adam += laps[2];
            p.actor_fwd_bwd += laps[3];
            p.actor_clip_adam += laps[4];
            p.soft_update += laps[5];
        }
        Ok([lc.to_scalar::<f32>()?, la.to_scalar::<f32>()?])
    }

    /// The actor's action for one image and its scalars, without any graph.
    pub fn act(&self, x: &Tensor, sc: &Tensor) -> Result<Vec<f32>> {
        let p = Params(self.vars.iter().map(|v| v.as_tensor().detach()).collect());
        self.act_with(&p, x, sc)
    }

    fn act_with(&self, p: &Params, x: &Tensor, sc: &Tensor) -> Result<Vec<f32>> {
        p.actor(&p.features(x)?, sc)?
            .flatten_all()?
            .to_vec1::<f32>()
    }
}

/// `cfg` turned into the paper's DDPG: one critic, no LayerNorm, no image shifts or
/// brightness jitter, no pre-tanh penalty, FC 8 heads, the actor updated every step (the
/// network and step `shared/bench/torch_ddpg.py` mirrors); everything else as in `cfg`.
pub fn paper_ddpg(cfg: &crate::LearnerConfig) -> crate::LearnerConfig {
    crate::LearnerConfig {
        td3: false,
        layer_norm: false,
        augment_pad: 0,
        augment_brightness: 0.0,
        actor_pre_tanh_l2: 0.0,
        hidden: 8,
        policy_delay: 1,
        ..cfg.clone()
    }
}

/// How to run the real learner's benchmark ([`learner_optimise`]).
#[derive(Clone, Debug)]
pub struct LearnerBenchConfig {
    /// Timed optimisation steps (one `Learner::optimise` call).
    pub steps: u32,
    /// Untimed optimisation steps before.
    pub warmup: u32,
    /// Batch size.
    pub batch: usize,
    /// Random transitions put into the replay buffer first (episodes of 500 steps).
    pub fill: usize,
    /// Seed of the learner and of the random transitions.
    pub seed: u64,
    /// The learner's settings (by default [`paper_ddpg`] of the defaults); `optimise_steps`,
    /// `batch_size` and `exploration_episodes` are replaced by the fields above and 0.
    pub learner: crate::LearnerConfig,
}

impl Default for LearnerBenchConfig {
    fn default() -> Self {
        LearnerBenchConfig {
            steps: 250,
            warmup: 5,
            batch: 64,
            fill: 2000,
            seed: 0,
            learner: paper_ddpg(&crate::LearnerConfig::default()),
        }
    }
}

/// What [`learner_optimise`] measured.
#[derive(Clone, Debug, Serialize)]
pub struct LearnerBenchReport {
    /// `CxHxW`.
    pub input: String,
    /// Timed optimisation steps.
    pub steps: u32,
    /// Batch size.
    pub batch: usize,
    /// rayon's thread count.
    pub threads: usize,
    /// Wall-clock seconds of the timed steps.
    pub seconds: f64,
    /// CPU seconds of the whole process (all threads) during the timed steps (Linux
    /// `/proc/self/stat`, 10 ms resolution), where available: on a loaded machine it shows
    /// how much of the wall time the benchmark actually ran.
    pub cpu_seconds: Option<f64>,
    /// The mean critic loss of the timed steps (a sanity check: finite).
    pub critic_loss: f32,
}

/// CPU seconds used by this process so far, all threads (Linux only).
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // After the command name in parentheses: utime is field 14, stime 15 (1-based).
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Pseudo-random bytes (xorshift), cheap enough not to matter next to the learner.
fn noise_bytes(out: &mut [u8], state: &mut u64) {
    for b in out {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *b = (*state >> 24) as u8;
    }
}

/// A learner with the paper's defaults for `c × h × w` images (2 scalars, 2 actions), its
/// replay holding `fill` random transitions.
fn filled_learner(
    (c, h, w): (usize, usize, usize),
    cfg: &LearnerBenchConfig,
) -> anyhow::Result<crate::Learner> {
    use crate::{Learner, LearnerConfig, Obs, ObsSpec};
    let lc = LearnerConfig {
        exploration_episodes: 0,
        optimise_steps: cfg.steps.max(cfg.warmup),
        batch_size: cfg.batch,
        ..cfg.learner.clone()
    };
    let spec = ObsSpec {
        image: Some((c, h, w)),
        scalars: 2,
        action_dim: 2,
    };
    let mut l = Learner::new(&lc, spec, cfg.seed)?;
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed ^ 0xbe7c);
    let mut state = cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut f0 = vec![0u8; c * h * w];
    let mut f1 = f0.clone();
    noise_bytes(&mut f0, &mut state);
    for t in 0..cfg.fill {
        noise_bytes(&mut f1, &mut state);
        let s0 = [
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
        ];
        let s1 = [
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
        ];
        let a = [
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
        ];
        let end = (t + 1) % 500 == 0;
        l.remember(
            &Obs {
                image: Some(&f0),
                scalars: &s0,
            },
            &a,
            rng.random_range(0.0f32..1.0),
            &Obs {
                image: Some(&f1),
                scalars: &s1,
            },
            end && rng.random_bool(0.5),
        )?;
        if end {
            noise_bytes(&mut f1, &mut state);
        }
        std::mem::swap(&mut f0, &mut f1);
    }
    Ok(l)
}

/// A load for timing other threads with rayon's pool saturated: the benchmark's learner
/// ([`learner_optimise`]'s, `cfg.steps` ignored) optimises until `stop` is set; the steps
/// done.
pub fn optimise_until(
    input: (usize, usize, usize),
    cfg: &LearnerBenchConfig,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<u64> {
    let cfg = LearnerBenchConfig {
        steps: u32::MAX / 2,
        ..cfg.clone()
    };
    let mut l = filled_learner(input, &cfg)?;
    let mut done = 0u64;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let rep = l.optimise(&mut |_| !stop.load(std::sync::atomic::Ordering::Relaxed))?;
        done += u64::from(rep.steps);
    }
    Ok(done)
}

/// The real learner's optimisation speed: [`crate::Learner::optimise`] with the paper's
/// network and defaults on `c × h × w` images, `cfg.steps` steps of batch `cfg.batch` timed
/// after `cfg.warmup` untimed ones, the replay holding `cfg.fill` random transitions. Runs on
/// rayon's global pool (set its size, and `RAYON_NUM_THREADS`, once at start-up).
pub fn learner_optimise(
    input: (usize, usize, usize),
    cfg: &LearnerBenchConfig,
) -> anyhow::Result<LearnerBenchReport> {
    let mut l = filled_learner(input, cfg)?;
    if cfg.warmup > 0 {
        l.optimise(&mut |s| s.step < cfg.warmup)?;
    }
    let steps = cfg.steps;
    let cpu0 = process_cpu_seconds();
    let t0 = Instant::now();
    let rep = l.optimise(&mut |s| s.step < steps)?;
    let seconds = t0.elapsed().as_secs_f64();
    let cpu_seconds = match (cpu0, process_cpu_seconds()) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    let (c, h, w) = input;
    Ok(LearnerBenchReport {
        input: format!("{c}x{h}x{w}"),
        steps: rep.steps,
        batch: cfg.batch,
        threads: rayon::current_num_threads(),
        seconds,
        cpu_seconds,
        critic_loss: rep.critic_loss,
    })
}

/// Median milliseconds of one [`crate::Learner::policy`] call (batch 1: the frame's
/// conversion, encoder and actor) over `n` calls after 50 untimed ones, `c × h × w` frames.
pub fn learner_inference_ms(input: (usize, usize, usize), n: usize) -> anyhow::Result<f64> {
    let cfg = LearnerBenchConfig {
        fill: 0,
        ..LearnerBenchConfig::default()
    };
    let l = filled_learner(input, &cfg)?;
    let (c, h, w) = input;
    let mut f = vec![0u8; c * h * w];
    noise_bytes(&mut f, &mut 12345);
    let s = [0.5f32, -0.25];
    let obs = crate::Obs {
        image: Some(&f),
        scalars: &s,
    };
    let mut ts = Vec::with_capacity(n);
    for i in 0..n + 50 {
        let t = Instant::now();
        std::hint::black_box(l.policy(&obs)?);
        if i >= 50 {
            ts.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(median(ts))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Runs the full benchmark for `c × h × w` images: training steps, then batch-1 inference.
pub fn run(input: (usize, usize, usize), cfg: &BenchConfig) -> Result<BenchReport> {
    let mut agent = Agent::new(cfg.seed, input)?;
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed ^ 0x5eed);
    let batches = (0..4)
        .map(|_| Batch::random(&mut rng, cfg.batch, input))
        .collect::<Result<Vec<_>>>()?;
    for i in 0..cfg.warmup {
        agent.step(&batches[i % 4], None)?;
    }
    let mut ph = cfg.phases.then(Phases::default);
    let mut last = [0.0; 2];
    let t0 = Instant::now();
    for i in 0..cfg.steps {
        last = agent.step(&batches[i % 4], ph.as_mut())?;
    }
    let train_s = t0.elapsed().as_secs_f64();
    let infer_median_ms = infer(&agent, &mut rng, input, cfg.infer)?;
    let (c, h, w) = input;
    Ok(BenchReport {
        implementation: "l2d-candle".into(),
        size: format!("{c}x{h}x{w}"),
        feat: agent.feat(),
        batch: cfg.batch,
        steps: cfg.steps,
        threads: rayon::current_num_threads(),
        isa: format!("{:?}", crate::conv::current_isa()).to_lowercase(),
        train_s,
        infer_median_ms,
        last_losses: last,
        phases_s: ph,
    })
}

fn infer(
    agent: &Agent,
    rng: &mut Pcg64Mcg,
    (c, h, w): (usize, usize, usize),
    n: usize,
) -> Result<f64> {
    let dev = Device::Cpu;
    let x: Vec<f32> = (0..c * h * w).map(|_| rng.random_range(0.0..1.0)).collect();
    let x = Tensor::from_vec(x, (1, c, h, w), &dev)?;
    let sc = Tensor::from_vec(
        vec![
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
        ],
        (1, 2),
        &dev,
    )?;
    let p = Params(agent.vars.iter().map(|v| v.as_tensor().detach()).collect());
    let mut ts = Vec::with_capacity(n);
    for i in 0..n + 50 {
        let t = Instant::now();
        let a = agent.act_with(&p, &x, &sc)?;
        std::hint::black_box(a);
        if i >= 50 {
            ts.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(median(ts))
}

/// Seconds for 250 optimisation steps at batch 64 (after 5 warm-up steps) on `c × h × w`
/// images — the figure to compare with PyTorch's `train_s`. Runs on rayon's global pool: set
/// its size (and `RAYON_NUM_THREADS`, which candle reads) once at start-up, as the
/// `bench_step` example does.
pub fn optimise_250(input: (usize, usize, usize)) -> Result<f64> {
    let cfg = BenchConfig {
        infer: 0,
        ..BenchConfig::default()
    };
    Ok(run(input, &cfg)?.train_s)
}

/// Median milliseconds of one batch-1 actor inference (encoder + actor, no graph) over
/// `n` runs after 50 untimed ones.
pub fn actor_inference_ms(input: (usize, usize, usize), n: usize) -> Result<f64> {
    let agent = Agent::new(0, input)?;
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    infer(&agent, &mut rng, input, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learner_benchmark_runs_its_steps() {
        let cfg = LearnerBenchConfig {
            steps: 3,
            warmup: 1,
            batch: 4,
            fill: 20,
            seed: 1,
            ..LearnerBenchConfig::default()
        };
        let r = learner_optimise((3, 31, 35), &cfg).unwrap();
        assert_eq!((r.steps, r.batch, r.input.as_str()), (3, 4, "3x31x35"));
        assert!(r.seconds > 0.0 && r.critic_loss.is_finite());
        assert!(learner_inference_ms((3, 31, 35), 3).unwrap() > 0.0);
    }

    #[test]
    fn a_few_steps_run_and_lower_the_critic_loss() {
        let mut agent = Agent::new(3, (3, 37, 53)).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        let b = Batch::random(&mut rng, 8, (3, 37, 53)).unwrap();
        let first = agent.step(&b, None).unwrap();
        let mut last = first;
        for _ in 0..30 {
            last = agent.step(&b, None).unwrap();
        }
        assert!(last.iter().all(|l| l.is_finite()));
        assert!(last[0] < first[0], "critic loss {} → {}", first[0], last[0]);
        let a = agent
            .act(
                &b.obs.narrow(0, 0, 1).unwrap(),
                &b.sc.narrow(0, 0, 1).unwrap(),
            )
            .unwrap();
        assert_eq!(a.len(), 2);
        assert!(a.iter().all(|x| x.abs() <= 1.0));
    }
}
