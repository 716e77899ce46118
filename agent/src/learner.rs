//! The learner: DDPG (Lillicrap et al.) as the paper's section III-B sets it up — actor and
//! critic sharing one encoder, target networks, prioritised replay with new samples drawn
//! first, Ornstein-Uhlenbeck exploration with a noise half-life — plus the options the
//! literature recommends for pixels (LayerNorm, DrQ shifts, TD3 with its delayed actor
//! updates, heads of 64 units instead of the paper's 8: on by default, each measured at its
//! [`LearnerConfig`] field; a SAC-AE reconstruction loss: off).
//!
//! # Who trains the shared encoder
//! The critic's loss only (as in SAC-AE and DrQ): the actor reads the encoder's features
//! detached, so the policy gradient never moves the encoder. The features of a batch are
//! computed once per step, before the critic update, and reused (detached) for the actor
//! update, as DrQ-v2 does. The target networks have their own copy of the encoder, updated
//! by the same soft update as the heads. With `aux_recon_lr` > 0 (off by default) a
//! reconstruction loss trains the encoder too (SAC-AE), with its own Adam.
//!
//! # One optimisation step
//! 1. Draw a batch (never-sampled transitions first, then by priority; see [`crate::replay`])
//!    and, with `augment_pad` > 0, shift every observation and next observation at random;
//!    with `augment_brightness` > 0, scale each one's brightness by a random factor; with
//!    `grey_world` (off by default) scale each colour channel of each frame to a fixed
//!    mean, as every image the actor acts on is.
//! 2. TD target `y = r + γ (1 − done) Q'(s', π'(s'))` from the target networks (with TD3:
//!    the smaller of two target critics, at a target action with clipped Gaussian noise).
//! 3. Critic loss `mean(w · (Q(s, a) − y)²)` with the importance-sampling weights `w`;
//!    clip the gradient of encoder + critic(s) to a global norm of `grad_clip`; Adam.
//! 4. Priorities of the batch from `|Q(s, a) − y|` of the first critic. With
//!    `aux_recon_lr` > 0: the decoder reconstructs the batch's (shifted) observations from
//!    the same features; the summed squared error trains decoder and encoder (Adam, no clip).
//! 5. Every `policy_delay` steps: actor loss `−mean(Q(s, π(s)))` on the detached features
//!    and the freshly updated critic; clip the actor's gradient; Adam; soft-update every
//!    target network by `tau`.
//!
//! # Exploration
//! Training episodes act with `π(s) + scale·x` clamped to [−1, 1], `x` the OU process
//! (reset to μ at each [`Learner::begin_episode`]) and `scale = 0.5^(episodes / half-life)`.
//! The first `exploration_episodes` training episodes ignore the actor: `exploration =
//! ou_noise` acts with `scale·x` alone (the zero policy plus noise), `uniform` with uniform
//! random actions in [−1, 1]. Test episodes act with `π(s)`.
//!
//! # Undo
//! [`Learner::snapshot`] captures every bit of state (weights, targets, Adam moments and
//! steps, replay contents and priorities and the never-sampled queue, OU state, every random
//! generator, counters); [`Learner::restore`] puts it back so that what follows is
//! bit-identical. The replay part is copy-on-write ([`crate::replay`]), so a snapshot does
//! not copy the buffer. It costs:
//! - the networks, copied: weights, targets and both Adam moments, 16 bytes per parameter
//!   (156,848 bytes for the paper's network at 3×64×64, 9,803 parameters; 582,976 bytes,
//!   36,436 parameters, for the default one: FC 64 heads, twin critics, LayerNorm);
//! - the replay's pointer tables, counters and never-sampled queue (16 KB at the default
//!   capacity, plus 4 bytes per never-sampled transition);
//! - then, while the snapshot is kept, the replay chunks (≤ 128 KB each) the live buffer
//!   rewrites: after one training episode and its optimisation about 0.6 MB (the partly
//!   filled chunks of frames, scalars, actions, rewards, flags, and the priorities), and once
//!   the ring wraps, the overwritten frames as well (one slot, 12.3 KB at 3×64×64, per
//!   transition stored). Measured by `cargo run --release -p l2d-agent --example
//!   learner_figures`: 0.17 MB right after the snapshot, 0.79 MB after one more 500-step
//!   episode and 250 optimisation steps. [`LearnerSnapshot::memory`] reports it live.
//!
//! # Threads and determinism
//! Everything random comes from `Pcg64Mcg` streams derived from the seed; Adam, clipping and
//! the soft update run on the host. candle's CPU matmul splits work over
//! `RAYON_NUM_THREADS` threads (re-reading the variable on every call when unset): set it
//! once at start-up, before the first tensor operation.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use candle_core::{Device, Tensor};
use l2d_vehicle::Image;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::batch;
use crate::decoder::DecoderDef;
use crate::nets::{EncoderDef, EncoderKind, HeadDef, TargetGroup, VarGroup};
use crate::noise::{OuNoise, noise_scale};
use crate::optim::{Adam, AdamParams, AdamState};
use crate::replay::{Replay, ReplaySnapshot, SlotSpec, SnapshotMemory};
use crate::vae::sigmoid_sq_error;

/// How the pure exploration episodes act.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExplorationPolicy {
    /// The OU noise alone (times the noise scale), clamped to [−1, 1].
    OuNoise,
    /// Independent uniform random actions in [−1, 1].
    Uniform,
}

/// Every hyperparameter of the learner. Defaults are the paper's (section IV-A) where it
/// gives one; the rest are marked with their source.
///
/// The measurements quoted at a field were taken with the other defaults of their time: all
/// but `gamma`'s, `optimise_steps`' second and `aux_recon_lr`'s with γ 0.9, the default before
/// 2026-12-12.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Discount factor γ (paper: 0.9; default 0.98). Why: at 10 policy steps a second, γ
    /// 0.9 looks about 10 steps (under 2 m at 6.5 km/h) ahead, so a disengagement lowers the
    /// value of only the last metre or two before it and the critic barely ranks steering.
    /// Truth-state proxy (`cargo run --release -p l2d-agent --example drive_diag -- --truth
    /// --seed N --episodes 10 --learner
    /// '{"mlp_encoder":[64],"layer_norm":false,"hidden":8,"policy_delay":1,"gamma":G}'`, the
    /// other settings the defaults), seeds 1–10, test route driven without
    /// disengagement: γ 0.9 on 4 of 10, 0.95 on 8, 0.98 on 10, 0.99 on 9. From pixels
    /// (`benches/learning.sh 1 2 3 4 5`), seeds that drove the route clean after 10 / 20 /
    /// 30 episodes: 0 / 0 / 0 of 5 with 0.9, 0 / 2 / 3 of 5 with 0.98 (mean metres per
    /// disengagement 16.0 / 41.1 / 59.4 and 17.2 / 166.7 / 161.0).
    pub gamma: f32,
    /// Optimisation steps per call of `optimise`, i.e. after each training episode (paper:
    /// 250; default 500). Why 500: with 250 the critic's values have not settled after a
    /// short episode's data arrives. Measured on the simulator with the true lane pose as
    /// state (`cargo run --release -p l2d-agent --example drive_diag -- --truth`, seeds 1–5,
    /// 10 training episodes, TD3, τ 0.05, pre-tanh penalty 0.3): 250 steps drove the 250 m
    /// test route without disengagement on 2 of 5 seeds, 500 on 4 of 5, 1000 on 1 of 5 (at
    /// γ 0.9 then); with γ 0.98, seeds 1–10: 250 steps on 4 of 10, 500 and 1000 on 10.
    pub optimise_steps: u32,
    /// Transitions per optimisation step (paper: 64). From pixels, seeds 1–10 clean after 10
    /// episodes: 64 on 7, 128 on 7 (at twice the optimisation time).
    pub batch_size: usize,
    /// Adam learning rate of the actor (not in the paper; Lillicrap et al.: 1e-4).
    pub actor_lr: f64,
    /// Adam learning rate of the critic and the shared encoder (Lillicrap et al.: 1e-3).
    pub critic_lr: f64,
    /// Adam β₁.
    pub adam_beta1: f64,
    /// Adam β₂.
    pub adam_beta2: f64,
    /// Adam ε.
    pub adam_eps: f64,
    /// Clip each loss's gradient to this global L2 norm, over the parameters that loss
    /// trains (paper: 0.005); `null` for no clipping. From pixels, seeds 1–10 clean after 10
    /// episodes (`benches/learning.sh`, `L2D_BENCH_ROUNDS=1`): 0.005 on 7, 1.0 on 5, none on 5.
    pub grad_clip: Option<f64>,
    /// Soft target update rate τ: `target ← τ·online + (1 − τ)·target` after each actor
    /// update (not in the paper; TD3 and Stable-Baselines3: 0.005; default 0.05). Why 0.05:
    /// with 0.005 the targets lag about 200 steps, so after each episode's few hundred
    /// optimisation steps the TD values have barely propagated (the mean Q was still rising
    /// by ~0.1 per episode after 10 episodes) and the critic ranks neither states nor
    /// steering. Truth-state proxy as above (500 steps): τ 0.005 drove the route on 1 of 5
    /// seeds, τ 0.05 on 4 of 5.
    pub tau: f64,
    /// Replay buffer capacity in observation slots (≈ transitions; one extra slot per
    /// episode). Memory: see `l2d_agent::replay`.
    pub replay_capacity: usize,
    /// Priority exponent α: `p = (|δ| + ε)^α` (Schaul et al.: 0.6; 0 is uniform replay).
    /// From pixels, seeds 1–10 clean after 10 episodes: 0.6 on 7, uniform on 6.
    pub per_alpha: f64,
    /// Importance-sampling exponent β at the start (Schaul et al.: 0.4).
    pub per_beta: f64,
    /// Optimisation steps over which β rises linearly to 1 (0: β stays constant).
    pub per_beta_steps: u64,
    /// Priority offset ε, so that no transition has zero priority.
    pub per_eps: f64,
    /// OU mean reversion θ (paper: 0.6).
    pub ou_theta: f32,
    /// OU step standard deviation σ (paper: 0.4), the same for each action dimension.
    /// From pixels after 10 episodes, seeds 1–20, each policy driven over the same 20 other
    /// routes (`benches/learning.sh` with `L2D_BENCH_ROUNDS=1`, then `benches/roads.sh`):
    /// σ 0.2 drove 48.2% of the 400 drives clean, 0.4 59.0%, 0.6 45.0% (with θ 0.3 and σ
    /// 0.311, noise as large but smoother, 59.5%); σ 0.2's training episodes drove twice as
    /// far as 0.4's, so the noise's states matter more than the distance.
    pub ou_sigma: f32,
    /// OU mean μ.
    pub ou_mu: f32,
    /// Training episodes over which the noise scale halves (paper: 250); 0 keeps it at 1.
    /// From pixels, seeds 1–10 clean after 10 episodes: 250 on 7, 15 on 4, 10 on 8, 5 on 5
    /// (on seeds 11–20: 250 on 5, 10 on 3), so no clear gain from less noise late.
    pub noise_half_life: f32,
    /// Training episodes of pure exploration before optimisation starts (not in the paper
    /// for pixels; it trains its VAE on 5). From pixels, seeds 1–20 clean after 10 episodes:
    /// 1 on 12, 2 on 12.
    pub exploration_episodes: u32,
    /// How the pure exploration episodes act.
    pub exploration: ExplorationPolicy,
    /// Output channels of each conv layer (paper: 16).
    pub conv_channels: usize,
    /// Conv layers, 3×3 stride 2 (paper: 4).
    pub conv_layers: usize,
    /// Vector observations only: hidden layer sizes of the MLP encoder (empty: the heads
    /// read the observation itself).
    pub mlp_encoder: Vec<usize>,
    /// Hidden units of the actor's and the critic's fully connected layer (paper: 8;
    /// default 64). Why: with 8 units the heads could not tell states apart from the
    /// encoder's 144 features after 10 episodes. From pixels, 10 training episodes
    /// (`benches/learning.sh` with `L2D_BENCH_ROUNDS=1`, 500 steps, γ 0.98, policy delay 1),
    /// seeds that drove the 250 m test route without disengagement: 8 units 0 of 5 (seeds
    /// 1–5), 16 units 1 of 5, 32 units 5 of 10 (seeds 1–10), 64 units 9 of 20 (seeds 1–20),
    /// 128 units 2 of 5; with `policy_delay` 2 (the default now), 32 units 5 of 10 and 64
    /// units 12 of 20. The figures quoted at the other fields were measured with 8.
    pub hidden: usize,
    /// Members of the learned policy from pixels (`agent.state = "pixels"`): K learners,
    /// each with its own networks, Adam, replay priorities and generators (member 0 is the
    /// single learner), all storing the same transitions (their frames held once for all:
    /// [`Learner::remember_group`]) and optimised after each training episode, in parallel
    /// on the rayon pool; the policy drives with the mean of their actions
    /// ([`crate::policy::LearnedPolicy`]). K multiplies the optimisation's work and the
    /// networks' part of memory and of an undo snapshot (0.58 MB each); each member past the
    /// first adds about 34 bytes per replay slot (its priorities and sum tree), not another
    /// copy of the frames. 1: one learner; default 5 (not in the paper).
    /// Why 5: a road never seen in training. 10 training episodes per seed, each policy then
    /// driven over the 20 routes 500000–500019 (`benches/learning.sh` with
    /// `L2D_BENCH_ROUNDS=1`, then `benches/roads.sh`; measured 2026-12-18 and 19): over seeds
    /// 1–60 five learners drove 876 of the 1,200 drives clean (73.0%), one learner 720
    /// (60.0%); on seeds 31–60, where all three were run, five drove 3.2 more of the 20 roads
    /// per seed than one (standard error 0.95) and three 0.6 more (1.2). The seeds' own test
    /// routes: 46, 43 and 47 of 60 clean with five, one and three. The price is optimisation
    /// time: 500 steps per member after an episode took 8.5–9.0 s with five members on two
    /// threads against 2.4–2.6 s with one (14.7–15.7 s with five on one thread). Ten
    /// members (measured 2026-12-20 on seeds 1–5 and 41–60) drove 368 of 500 road drives
    /// clean against five's 386, at 15.6–16.7 s on two threads.
    pub ensemble: usize,
    /// Bound of the uniform initialisation of the heads' output layers (Lillicrap et al.:
    /// 3e-3).
    pub final_init: f32,
    /// A LayerNorm on the encoder's flattened features (SAC-AE; off in the paper; on by
    /// default). Measured from pixels with `augment_pad` 4, 10 training episodes (the other
    /// defaults as here; `cargo run --release -p l2d-agent --example drive_diag -- --seed N
    /// --episodes 10`): without both, the test drive's first segment was 11.5 m (seed 1) and
    /// 11.3 m (seed 2, 19 disengagements over the 250 m route); with both 64.0 m (8
    /// disengagements) and 103.0 m (3). The zero policy: 26.1 m (23) and 22.4 m (24).
    /// (`benches/learning.sh`, through `l2d run`, did not reproduce those two seeds' figures
    /// after 10 episodes: the harness ran at another `RAYON_NUM_THREADS`, which changes the
    /// matmul's rounding and so the run; the bench's curve over 30 episodes is in the README.)
    pub layer_norm: bool,
    /// DrQ random-shift augmentation: pad observations and next observations by this many
    /// pixels (replicating the border) and crop back at random (DrQ: 4; 0 = off, the paper;
    /// default 4, measured together with `layer_norm`, see there).
    pub augment_pad: usize,
    /// Shift horizontally too (DrQ shifts both ways; default off: vertical only). Why: for
    /// lane keeping a horizontal shift is what a change of heading looks like, so it
    /// corrupts the very signal the policy needs. Measured by fitting the paper's encoder to
    /// the true heading error on 750 frames of random driving and scoring it on 1,000 frames
    /// of other roads (R², `cargo run --release -p l2d-agent --example vision_probe --
    /// --shifts both|vertical|none`): 0.15 with shifts both ways, 0.70 vertical only, 0.49
    /// none. `benches/learning.sh`, 10 episodes, mean metres per disengagement over 5 seeds:
    /// 12.2 both ways, 16.0 vertical only (the zero policy: 13.7).
    pub augment_horizontal: bool,
    /// Brightness augmentation: every image of a batch (observation and next observation
    /// apart) is multiplied by its own factor drawn uniformly from `[1 − b, 1 + b]`, after
    /// the shift (0: off, the paper; default 0.2). Test drives and the policy see the frames
    /// as they are. Why: in 10 episodes the encoder sees a few hundred metres of 10 roads
    /// under different lights; varying the light of each frame asks it to read the lane
    /// rather than the brightness. From pixels, 10 training episodes (`benches/learning.sh`,
    /// `L2D_BENCH_ROUNDS=1`), seeds that drove the 250 m test route clean: off on 12 of seeds
    /// 1–20 (7 of 1–10, 5 of 11–20; mean 158.1 m per disengagement), 0.2 on 14 (9 and 5;
    /// mean 207.7; seeds 1–10 were where it was chosen, on 11–20 it raised the mean from
    /// 133.7 to 188.5 m with the same count). The vision probe's brightness-and-contrast
    /// jitter (`vision_probe --jitter 0.2|0.4`) raised the encoder's held-out heading R² from
    /// 0.70 to 0.74–0.76.
    pub augment_brightness: f32,
    /// Grey-world colour constancy on every image the networks see (replayed, acted on and
    /// tested): each colour channel of a frame is scaled so that its mean over the frame is
    /// [`batch::GREY_WORLD_MEAN`] (RGB images only; vector observations ignore it; off in
    /// the paper; off by default). The idea: the light of a scene multiplies every surface's
    /// colour channel by channel, and the light is what changes most between weathers, so a
    /// weather none of the 10 training roads had looks new to the encoder (seed 4's test
    /// route is in rain, its training roads are clear and overcast). The vision probe,
    /// trained on frames of four weathers and scored on the fifth (`vision_probe --hold-out
    /// rain|dusk|fog [--grey-world]`), gave held-out R² of lateral offset and heading error
    /// without / with: rain 0.34 / 0.58 and 0.56 / 0.67, dusk 0.58 / 0.84 and 0.43 / 0.56, fog
    /// 0.46 / 0.55 and 0.37 / 0.39 (all weathers, no hold-out: 0.65 / 0.77 and 0.70 / 0.66).
    /// But it did not drive better: from pixels after 10 episodes (`benches/learning.sh`,
    /// `L2D_BENCH_ROUNDS=1`, seeds 1–20) 12 clean, mean 188.6 m per disengagement, against
    /// 14 and 207.7 without. Seed 4 drove 308, 162 and 155 m in training episodes 7–9 (noise
    /// on), and its noise-free test drive in rain left the lane after 3.2 m in every segment.
    pub grey_world: bool,
    /// TD3 (Fujimoto et al.): two critics with the clipped double-Q target and target
    /// policy smoothing (off in the paper; on by default). Why: with DDPG's single critic
    /// the critic was nearly linear in steering with a slope of one sign for every state,
    /// and the actor followed it to full lock within 5 episodes (test drives of 1.6 m).
    /// Truth-state proxy (τ 0.05, 500 steps, penalty 0.3): without TD3 2 of 5 seeds drove
    /// the route, with it 4 of 5.
    pub td3: bool,
    /// TD3 target policy smoothing: standard deviation of the target action noise (TD3:
    /// 0.2, the default). Measured 2026-12-17, from pixels, clean after 10 episodes
    /// (`benches/learning.sh`, `L2D_BENCH_ROUNDS=1`): 0.1 on 16 of seeds 1–20 and 18 of
    /// 21–40 (means 205.1 and 225.9 m per disengagement), 0.2 on 14 and 15 (207.7 and
    /// 215.5). On seeds 41–60 (2026-12-18) 0.1 gave 12 (174.4) and 0.2 14 (212.5), so 46
    /// against 43 of 60; of the 21 seeds where the two differ, 12 favour 0.1 and 9 favour
    /// 0.2. Over 20 other routes per policy (seeds 1–20, `benches/roads.sh`) 0.1 drove 54.8%
    /// of the 400 drives clean, 0.2 59.0%. The default stays.
    pub target_noise: f32,
    /// TD3 target policy smoothing: the noise is clipped to ± this.
    pub target_noise_clip: f32,
    /// Update the actor and the targets every this many critic updates (DDPG: 1; the TD3
    /// paper: 2, which `td3` does not imply; default 2). From pixels with 64 hidden units
    /// (see `hidden`), seeds 1–20 clean after 10 episodes: delay 1 on 9, delay 2 on 12
    /// (mean metres per disengagement 130.5 and 158.1). On Pendulum within 20,000 steps, seed
    /// 0, TD3 with delay 2 did not learn (−1500) while delay 1 reached −167, so the pendulum
    /// example sets 1.
    pub policy_delay: u32,
    /// Weight λ of a penalty `λ·mean(u²)` on the actor's pre-tanh outputs `u`, added to the
    /// actor loss (as OpenAI Baselines' DDPG/HER `action_l2`; 0: off, the paper; default
    /// 0.3). Why: Adam moves the actor at its learning rate whatever the gradient's size, so
    /// a critic that is still nearly flat in steering (early, with little data) drives the
    /// actor to saturation (|pre-tanh| ≈ 5 after 10 episodes, steering at ±1, test drives of
    /// 1.6 m on every seed). The penalty keeps the actor where the critic has no clear
    /// preference. Truth-state proxy: without it one seed of five still saturated. From
    /// pixels, seeds 1–20 after 10 episodes, each policy over 20 other routes
    /// (`benches/roads.sh`): 0.3 drove 59.0% of the 400 drives clean, 0.1 63.2%; on seeds
    /// 21–27 67.1% and 55.7%, so over seeds 1–27 the same (330 and 331 of 540).
    pub actor_pre_tanh_l2: f32,
    /// Pixels only: the learning rate of an auxiliary reconstruction loss (SAC-AE, Yarats et
    /// al.; 0: off, the paper). A decoder mirroring the conv encoder
    /// ([`crate::decoder::DecoderDef`]) reconstructs each batch's observations, as the
    /// encoder saw them (shifted), from the encoder's features; after every critic update
    /// the summed squared error per frame trains the decoder and the encoder with their own
    /// Adam at this rate. It gives the encoder a signal about the whole image from the first
    /// batch on, where the critic's TD error says little until values have spread. Measured
    /// (`benches/learning.sh`-style runs of `train*10,test`, seeds 1–5, one thread each, two
    /// at a time, γ 0.98): with rate 0.001, 22.7 / 4.8 / 11.4 / 6.6 / 31.3 m per
    /// disengagement (mean 15.3) against 11.9 / 12.5 / 3.7 / 8.1 / 50.0 (mean 17.2) without,
    /// no gain after 10 episodes, while 500 optimisation steps took 39.6 s instead of 4.4 s
    /// (the decoder's transposed convolutions over 64 frames per step). Off by default.
    pub aux_recon_lr: f64,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            gamma: 0.98,
            optimise_steps: 500,
            batch_size: 64,
            actor_lr: 1e-4,
            critic_lr: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            grad_clip: Some(0.005),
            tau: 0.05,
            replay_capacity: 20_000,
            per_alpha: 0.6,
            per_beta: 0.4,
            per_beta_steps: 25_000,
            per_eps: 1e-6,
            ou_theta: 0.6,
            ou_sigma: 0.4,
            ou_mu: 0.0,
            noise_half_life: 250.0,
            exploration_episodes: 1,
            exploration: ExplorationPolicy::OuNoise,
            conv_channels: 16,
            conv_layers: 4,
            mlp_encoder: vec![],
            hidden: 64,
            ensemble: 5,
            final_init: 3e-3,
            layer_norm: true,
            augment_pad: 4,
            augment_horizontal: false,
            augment_brightness: 0.2,
            grey_world: false,
            td3: true,
            target_noise: 0.2,
            target_noise_clip: 0.5,
            policy_delay: 2,
            actor_pre_tanh_l2: 0.3,
            aux_recon_lr: 0.0,
        }
    }
}

/// The shape of observations and actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObsSpec {
    /// The image's channels, height and width (`None`: vector observations only).
    pub image: Option<(usize, usize, usize)>,
    /// Scalars per observation (with an image: appended to the flattened features, e.g.
    /// measured speed and steering, best scaled to about [−1, 1]; without: the observation).
    pub scalars: usize,
    /// Action dimensions; actions are in [−1, 1] each.
    pub action_dim: usize,
}

impl ObsSpec {
    /// The spec for RGB frames shaped like `image`, with `scalars` scalars.
    pub fn for_image(image: &Image, scalars: usize, action_dim: usize) -> Self {
        Self {
            image: Some((3, image.height, image.width)),
            scalars,
            action_dim,
        }
    }
}

/// One observation as the learner reads it.
#[derive(Clone, Copy, Debug)]
pub struct Obs<'a> {
    /// The image, u8 HWC RGB as in `l2d_vehicle::Image::data` (when the spec has one).
    pub image: Option<&'a [u8]>,
    /// The scalars.
    pub scalars: &'a [f32],
}

impl<'a> Obs<'a> {
    /// A camera frame and the scalars.
    pub fn with_image(image: &'a Image, scalars: &'a [f32]) -> Self {
        Self {
            image: Some(&image.data),
            scalars,
        }
    }

    /// Scalars only (vector observations).
    pub fn vector(scalars: &'a [f32]) -> Self {
        Self {
            image: None,
            scalars,
        }
    }
}

/// What one optimisation step did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OptimiseStep {
    /// Steps done in this call, this one included.
    pub step: u32,
    /// Steps this call will do if not stopped.
    pub total: u32,
    /// Transitions in the batch.
    pub batch: usize,
    /// Of them, never sampled before.
    pub fresh: usize,
    /// Critic loss (importance-weighted mean squared TD error, summed over TD3's critics).
    pub critic_loss: f32,
    /// Mean Q(s, a) of the batch (first critic).
    pub q_mean: f32,
    /// Mean |TD error| (first critic).
    pub td_abs_mean: f32,
    /// Global gradient norm of the critic loss before clipping.
    pub critic_grad_norm: f32,
    /// Actor loss `−mean Q(s, π(s))`, if the actor was updated this step.
    pub actor_loss: Option<f32>,
    /// The actor's gradient norm before clipping, if updated.
    pub actor_grad_norm: Option<f32>,
    /// Mean |pre-tanh output| of the actor on the batch, if updated (saturation watch: far
    /// above 2 means the policy sits at ±1).
    pub actor_pre_tanh_abs: Option<f32>,
    /// The auxiliary reconstruction loss of the batch (before its update), with
    /// `aux_recon_lr` > 0.
    #[serde(default)]
    pub recon_loss: Option<f32>,
}

/// What an `optimise` call did: means over its steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OptimiseReport {
    /// Steps done.
    pub steps: u32,
    /// Whether the progress callback stopped it early.
    pub stopped_early: bool,
    /// Mean critic loss.
    pub critic_loss: f32,
    /// Mean actor loss over the steps that updated the actor.
    pub actor_loss: Option<f32>,
    /// Mean Q(s, a).
    pub q_mean: f32,
    /// Mean |TD error|.
    pub td_abs_mean: f32,
    /// Mean critic gradient norm before clipping.
    pub critic_grad_norm: f32,
    /// Mean |pre-tanh| actor output.
    pub actor_pre_tanh_abs: Option<f32>,
    /// Mean auxiliary reconstruction loss (summed squared error per frame, pixel values in
    /// [0, 1]), with `aux_recon_lr` > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recon_loss: Option<f32>,
    /// Never-sampled transitions drawn.
    pub fresh: usize,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
struct Counters {
    train_episodes: u64,
    optimise_steps: u64,
    actor_updates: u64,
}

/// One network's parameter values, flattened, in layout order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct GroupValues {
    name: String,
    values: Vec<Vec<f32>>,
}

/// Everything a [`Learner`] is, to go back to with [`Learner::restore`]. Serialisable for
/// checkpoints (the replay part through its chunks, without copying them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnerSnapshot {
    spec: ObsSpec,
    online: Vec<GroupValues>,
    targets: Vec<GroupValues>,
    critic_opt: AdamState,
    actor_opt: AdamState,
    replay: ReplaySnapshot,
    noise: OuNoise,
    rng_noise: Pcg64Mcg,
    rng_sample: Pcg64Mcg,
    rng_aug: Pcg64Mcg,
    counters: Counters,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    aux: Option<AuxValues>,
}

/// The auxiliary decoder's weights and its optimiser's state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct AuxValues {
    decoder: GroupValues,
    opt: AdamState,
}

/// What a snapshot costs, in bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SnapshotCost {
    /// Network weights, targets and Adam moments (copied into every snapshot).
    pub networks: usize,
    /// The replay part.
    pub replay: SnapshotMemory,
}

impl SnapshotCost {
    /// The memory dropping the snapshot would free.
    pub fn exclusive(&self) -> usize {
        self.networks + self.replay.fixed + self.replay.exclusive
    }
}

impl LearnerSnapshot {
    /// What this snapshot costs in memory now (the replay part grows while the live buffer
    /// overwrites chunks the snapshot still holds).
    pub fn memory(&self) -> SnapshotCost {
        let floats = |g: &[GroupValues]| -> usize {
            g.iter()
                .flat_map(|g| &g.values)
                .map(Vec::len)
                .sum::<usize>()
        };
        let adam = |s: &AdamState| -> usize { s.m.iter().chain(&s.v).map(Vec::len).sum::<usize>() };
        let aux = self.aux.as_ref().map_or(0, |a| {
            floats(std::slice::from_ref(&a.decoder)) + adam(&a.opt)
        });
        let n = floats(&self.online)
            + floats(&self.targets)
            + adam(&self.critic_opt)
            + adam(&self.actor_opt)
            + aux;
        SnapshotCost {
            networks: 4 * n,
            replay: self.replay.memory(),
        }
    }

    /// Training episodes counted when the snapshot was taken.
    pub fn train_episodes(&self) -> u64 {
        self.counters.train_episodes
    }
}

/// A batch ready for the networks.
struct Batch {
    slots: Vec<usize>,
    fresh: usize,
    img: Option<Tensor>,
    next_img: Option<Tensor>,
    s: Tensor,
    next_s: Tensor,
    a: Tensor,
    r: Tensor,
    gamma_nd: Tensor,
    w: Tensor,
}

/// The learner (see the module documentation).
pub struct Learner {
    cfg: LearnerConfig,
    spec: ObsSpec,
    encoder: EncoderDef,
    actor_head: HeadDef,
    critic_head: HeadDef,
    enc: VarGroup,
    actor: VarGroup,
    critics: Vec<VarGroup>,
    t_enc: TargetGroup,
    t_actor: TargetGroup,
    t_critics: Vec<TargetGroup>,
    critic_opt: Adam,
    actor_opt: Adam,
    replay: Replay,
    noise: OuNoise,
    rng_noise: Pcg64Mcg,
    rng_sample: Pcg64Mcg,
    rng_aug: Pcg64Mcg,
    counters: Counters,
    aux: Option<Aux>,
}

/// The auxiliary reconstruction loss's decoder and its optimiser (over decoder and encoder).
struct Aux {
    def: DecoderDef,
    dec: VarGroup,
    opt: Adam,
}

fn stream(seed: u64, k: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

impl Learner {
    /// A fresh learner for observations and actions shaped by `spec`, all randomness from
    /// `seed`.
    pub fn new(cfg: &LearnerConfig, spec: ObsSpec, seed: u64) -> Result<Self> {
        let cfg = cfg.clone();
        ensure!(
            spec.action_dim > 0,
            "the learner needs at least one action dimension"
        );
        ensure!(cfg.batch_size > 0, "batch_size must be at least 1");
        ensure!(cfg.hidden > 0, "hidden must be at least 1");
        ensure!(cfg.policy_delay > 0, "policy_delay must be at least 1");
        ensure!(
            (0.0..1.0).contains(&cfg.augment_brightness),
            "augment_brightness must be in [0, 1), not {}",
            cfg.augment_brightness
        );
        ensure!(
            !cfg.grey_world || spec.image.is_none_or(|(c, _, _)| c == 3),
            "grey_world needs RGB images, not {} channels",
            spec.image.map_or(0, |(c, _, _)| c)
        );
        ensure!(
            (0.0..=1.0).contains(&cfg.tau),
            "tau must be in [0, 1], not {}",
            cfg.tau
        );
        let kind = match spec.image {
            Some(chw) => {
                ensure!(chw.0 > 0, "the image needs at least one channel");
                EncoderKind::Conv {
                    chw,
                    channels: cfg.conv_channels,
                    layers: cfg.conv_layers,
                }
            }
            None => {
                ensure!(
                    spec.scalars > 0,
                    "vector observations need at least one scalar"
                );
                EncoderKind::Mlp {
                    input: spec.scalars,
                    hidden: cfg.mlp_encoder.clone(),
                }
            }
        };
        let encoder = EncoderDef {
            kind,
            layer_norm: cfg.layer_norm,
        };
        encoder.validate()?;
        let feat = encoder.out_dim()
            + if spec.image.is_some() {
                spec.scalars
            } else {
                0
            };
        let actor_head = HeadDef {
            input: feat,
            hidden: cfg.hidden,
            output: spec.action_dim,
            final_init: cfg.final_init,
        };
        let critic_head = HeadDef {
            input: feat + spec.action_dim,
            hidden: cfg.hidden,
            output: 1,
            final_init: cfg.final_init,
        };
        let mut rng_init = stream(seed, 0);
        let enc = VarGroup::init("encoder", encoder.specs(), &mut rng_init)?;
        let actor = VarGroup::init("actor", actor_head.specs(), &mut rng_init)?;
        let critics = (0..if cfg.td3 { 2 } else { 1 })
            .map(|i| VarGroup::init(&format!("critic{i}"), critic_head.specs(), &mut rng_init))
            .collect::<Result<Vec<_>>>()?;
        let t_enc = TargetGroup::copy_of(&enc)?;
        let t_actor = TargetGroup::copy_of(&actor)?;
        let t_critics = critics
            .iter()
            .map(TargetGroup::copy_of)
            .collect::<Result<_>>()?;
        let adam = |lr| AdamParams {
            lr,
            beta1: cfg.adam_beta1,
            beta2: cfg.adam_beta2,
            eps: cfg.adam_eps,
        };
        let mut critic_vars = enc.vars.clone();
        critics
            .iter()
            .for_each(|c| critic_vars.extend(c.vars.iter().cloned()));
        let critic_opt = Adam::new(critic_vars, adam(cfg.critic_lr));
        let actor_opt = Adam::new(actor.vars.clone(), adam(cfg.actor_lr));
        let slot = SlotSpec {
            frame_len: spec.image.map_or(0, |(c, h, w)| c * h * w),
            scalars: spec.scalars,
            action_dim: spec.action_dim,
        };
        let replay = Replay::new(slot, cfg.replay_capacity, cfg.per_alpha, cfg.per_eps)?;
        let noise = OuNoise::new(spec.action_dim, cfg.ou_theta, cfg.ou_mu, cfg.ou_sigma);
        let aux = match spec.image {
            Some(chw) if cfg.aux_recon_lr > 0.0 => {
                let def =
                    DecoderDef::new(chw, cfg.conv_channels, cfg.conv_layers, encoder.out_dim())?;
                let dec = VarGroup::init("decoder", def.specs(), &mut stream(seed, 4))?;
                let mut vars = enc.vars.clone();
                vars.extend(dec.vars.iter().cloned());
                let opt = Adam::new(vars, adam(cfg.aux_recon_lr));
                Some(Aux { def, dec, opt })
            }
            _ => None,
        };
        Ok(Self {
            aux,
            spec,
            encoder,
            actor_head,
            critic_head,
            enc,
            actor,
            critics,
            t_enc,
            t_actor,
            t_critics,
            critic_opt,
            actor_opt,
            replay,
            noise,
            rng_noise: stream(seed, 1),
            rng_sample: stream(seed, 2),
            rng_aug: stream(seed, 3),
            counters: Counters::default(),
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }

    /// The observation and action shapes.
    pub fn spec(&self) -> ObsSpec {
        self.spec
    }

    /// Trainable parameters of the online networks (encoder, actor, critics, and the
    /// auxiliary decoder if there is one).
    pub fn parameter_count(&self) -> usize {
        self.groups()
            .chain(self.aux.as_ref().map(|a| &a.dec))
            .flat_map(|g| &g.vars)
            .map(|v| v.elem_count())
            .sum()
    }

    /// Transitions in the replay buffer.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// Transitions in the replay buffer never sampled yet.
    pub fn replay_fresh(&self) -> usize {
        self.replay.fresh_len()
    }

    /// Bytes one replay slot costs (≈ one transition) when the buffer is full.
    pub fn replay_bytes_per_slot(&self) -> f64 {
        Replay::bytes_per_slot(self.replay.spec(), self.replay.capacity())
    }

    /// Training episodes counted by [`Learner::end_training_episode`].
    pub fn train_episodes(&self) -> u64 {
        self.counters.train_episodes
    }

    /// Optimisation steps done in all.
    pub fn optimise_steps_done(&self) -> u64 {
        self.counters.optimise_steps
    }

    /// Whether training episodes are still pure exploration: true while fewer than
    /// `exploration_episodes` training episodes have ended. The agent thread optimises after
    /// a training episode once its [`Learner::end_training_episode`] has made this false, so
    /// the first optimisation follows the last exploration episode.
    pub fn exploring(&self) -> bool {
        self.counters.train_episodes < u64::from(self.cfg.exploration_episodes)
    }

    /// The exploration noise's scale: `0.5^(training episodes / half-life)`.
    pub fn noise_scale(&self) -> f32 {
        noise_scale(self.counters.train_episodes, self.cfg.noise_half_life)
    }

    /// Start an episode: the OU process goes back to μ.
    pub fn begin_episode(&mut self) {
        self.noise.reset();
    }

    /// Count a finished training episode (for the exploration episodes and the half-life).
    pub fn end_training_episode(&mut self) {
        self.counters.train_episodes += 1;
    }

    fn check_obs(&self, obs: &Obs) -> Result<()> {
        match (self.spec.image, obs.image) {
            (Some((c, h, w)), Some(img)) => ensure!(
                img.len() == c * h * w,
                "the observation image has {} bytes, the learner expects {c}×{h}×{w} = {}",
                img.len(),
                c * h * w
            ),
            (Some(_), None) => bail!("the learner expects an image in every observation"),
            (None, Some(_)) => bail!("the learner was built for vector observations, not images"),
            (None, None) => {}
        }
        ensure!(
            obs.scalars.len() == self.spec.scalars,
            "the observation has {} scalars, the learner expects {}",
            obs.scalars.len(),
            self.spec.scalars
        );
        Ok(())
    }

    /// The action for `obs`, each component in [−1, 1]. With `explore` (training episodes):
    /// during the exploration episodes the exploration policy alone, afterwards the actor's
    /// action plus OU noise times [`Learner::noise_scale`], clamped. Without: the actor's
    /// action. A network gone bad yields NaN, which the vehicle layer treats as a stop.
    pub fn act(&mut self, obs: &Obs, explore: bool) -> Result<Vec<f32>> {
        self.check_obs(obs)?;
        let scale = self.noise_scale();
        if explore && self.exploring() {
            return Ok(match self.cfg.exploration {
                ExplorationPolicy::OuNoise => self
                    .noise
                    .step(&mut self.rng_noise)
                    .iter()
                    .map(|x| (scale * x).clamp(-1.0, 1.0))
                    .collect(),
                ExplorationPolicy::Uniform => (0..self.spec.action_dim)
                    .map(|_| self.rng_noise.random_range(-1.0f32..=1.0))
                    .collect(),
            });
        }
        let mut a = self.policy(obs)?;
        if explore {
            let x = self.noise.step(&mut self.rng_noise);
            for (a, x) in a.iter_mut().zip(x) {
                *a = (*a + scale * x).clamp(-1.0, 1.0);
            }
        }
        Ok(a)
    }

    /// `v` with `frame`'s grey-world colour gains if `grey_world` is on (every image the
    /// networks see goes through this).
    fn colour(&self, v: batch::View, frame: &[u8]) -> batch::View {
        if self.cfg.grey_world {
            v.with_channel_gain(batch::grey_world(frame))
        } else {
            v
        }
    }

    /// `obs`'s image as the networks see it outside the optimiser (no shift, no jitter).
    fn obs_image(&self, obs: &Obs) -> Result<Option<Tensor>> {
        Ok(match (self.spec.image, obs.image) {
            (Some(chw), Some(f)) => {
                let v = self.colour(batch::View::plain(0), f);
                Some(batch::images(&[f], chw, 0, &[v])?)
            }
            _ => None,
        })
    }

    /// One step of the exploration noise times [`Learner::noise_scale`], as
    /// [`Learner::act`] adds it to the actor's action (an ensemble adds member 0's to the
    /// members' mean action).
    pub fn noise_step(&mut self) -> Vec<f32> {
        let scale = self.noise_scale();
        self.noise
            .step(&mut self.rng_noise)
            .iter()
            .map(|x| scale * x)
            .collect()
    }

    /// The actor's noise-free action for `obs`.
    pub fn policy(&self, obs: &Obs) -> Result<Vec<f32>> {
        self.check_obs(obs)?;
        let img = self.obs_image(obs)?;
        let s = Tensor::from_slice(obs.scalars, (1, self.spec.scalars), &Device::Cpu)?;
        let f = self.features(&self.enc.detached(), img.as_ref(), &s)?;
        let a = self
            .actor_head
            .forward(&self.actor.detached(), &f)?
            .tanh()?;
        Ok(a.flatten_all()?.to_vec1::<f32>()?)
    }

    /// The first critic's estimate `Q(obs, action)` (diagnostics: how the critic ranks
    /// actions in a state).
    pub fn q_value(&self, obs: &Obs, action: &[f32]) -> Result<f32> {
        self.check_obs(obs)?;
        ensure!(
            action.len() == self.spec.action_dim,
            "the action has {} dimensions, the learner expects {}",
            action.len(),
            self.spec.action_dim
        );
        let img = self.obs_image(obs)?;
        let dev = &Device::Cpu;
        let s = Tensor::from_slice(obs.scalars, (1, self.spec.scalars), dev)?;
        let f = self.features(&self.enc.detached(), img.as_ref(), &s)?;
        let a = Tensor::from_slice(action, (1, self.spec.action_dim), dev)?;
        let q = self
            .critic_head
            .forward(&self.critics[0].detached(), &Tensor::cat(&[&f, &a], 1)?)?;
        Ok(q.flatten_all()?.to_vec1::<f32>()?[0])
    }

    /// Store a transition `obs —action→ next` with its reward; `done` marks a terminal state
    /// (no bootstrapping from `next`), not a time limit.
    pub fn remember(
        &mut self,
        obs: &Obs,
        action: &[f32],
        reward: f32,
        next: &Obs,
        done: bool,
    ) -> Result<()> {
        Self::remember_group(std::slice::from_mut(self), obs, action, reward, next, done)
    }

    /// [`Learner::remember`] for every member of an ensemble (learners of one spec that
    /// have stored the same transitions): the replay's slot data (frames, scalars, actions,
    /// rewards) is kept once for all of them ([`Replay::push_group`]); each keeps its own
    /// priorities and never-sampled queue. Each member ends as `remember` on its own would
    /// leave it.
    pub fn remember_group(
        members: &mut [Learner],
        obs: &Obs,
        action: &[f32],
        reward: f32,
        next: &Obs,
        done: bool,
    ) -> Result<()> {
        for m in members.iter() {
            m.check_obs(obs)?;
            m.check_obs(next)?;
        }
        let mut group: Vec<&mut Replay> = members.iter_mut().map(|m| &mut m.replay).collect();
        Replay::push_group(
            &mut group,
            (obs.image.unwrap_or(&[]), obs.scalars),
            action,
            reward,
            (next.image.unwrap_or(&[]), next.scalars),
            done,
        )
    }

    /// Whether this learner's replay holds its slot data in the same memory as `other`'s
    /// (members of an ensemble, after [`Learner::remember_group`]).
    pub fn shares_replay_data_with(&self, other: &Learner) -> bool {
        self.replay.shares_data_with(&other.replay)
    }

    /// Run `optimise_steps` optimisation steps (fewer if `progress` returns false after a
    /// step). Does nothing on an empty buffer.
    pub fn optimise(
        &mut self,
        progress: &mut dyn FnMut(&OptimiseStep) -> bool,
    ) -> Result<OptimiseReport> {
        let total = self.cfg.optimise_steps;
        let mut rep = OptimiseReport::default();
        if self.replay.is_empty() {
            return Ok(rep);
        }
        let (mut actor_loss, mut pre_tanh, mut actor_n) = (0.0f64, 0.0f64, 0u32);
        let (mut cl, mut q, mut td, mut gn) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut recon = 0.0f64;
        for k in 1..=total {
            let st = self.optimise_step(k, total)?;
            rep.steps = k;
            rep.fresh += st.fresh;
            cl += f64::from(st.critic_loss);
            q += f64::from(st.q_mean);
            td += f64::from(st.td_abs_mean);
            gn += f64::from(st.critic_grad_norm);
            recon += f64::from(st.recon_loss.unwrap_or(0.0));
            if let (Some(l), Some(p)) = (st.actor_loss, st.actor_pre_tanh_abs) {
                actor_loss += f64::from(l);
                pre_tanh += f64::from(p);
                actor_n += 1;
            }
            if !progress(&st) {
                rep.stopped_early = k < total;
                break;
            }
        }
        let n = f64::from(rep.steps.max(1));
        rep.critic_loss = (cl / n) as f32;
        rep.q_mean = (q / n) as f32;
        rep.td_abs_mean = (td / n) as f32;
        rep.critic_grad_norm = (gn / n) as f32;
        if self.aux.is_some() {
            rep.recon_loss = Some((recon / n) as f32);
        }
        if actor_n > 0 {
            rep.actor_loss = Some((actor_loss / f64::from(actor_n)) as f32);
            rep.actor_pre_tanh_abs = Some((pre_tanh / f64::from(actor_n)) as f32);
        }
        Ok(rep)
    }

    fn features(
        &self,
        enc: &[Tensor],
        img: Option<&Tensor>,
        s: &Tensor,
    ) -> candle_core::Result<Tensor> {
        match img {
            Some(img) => {
                let f = self.encoder.forward(enc, img)?;
                if self.spec.scalars > 0 {
                    Tensor::cat(&[&f, s], 1)
                } else {
                    Ok(f)
                }
            }
            None => self.encoder.forward(enc, s),
        }
    }

    fn beta(&self) -> f64 {
        let b0 = self.cfg.per_beta;
        if self.cfg.per_beta_steps == 0 {
            return b0;
        }
        let frac = (self.counters.optimise_steps as f64 / self.cfg.per_beta_steps as f64).min(1.0);
        b0 + (1.0 - b0) * frac
    }

    fn make_batch(&mut self) -> Result<Batch> {
        let beta = self.beta();
        let sampled = self
            .replay
            .sample(self.cfg.batch_size, beta, &mut self.rng_sample)
            .context("sampling from an empty replay buffer")?;
        let n = sampled.slots.len();
        let next: Vec<usize> = sampled
            .slots
            .iter()
            .map(|&s| self.replay.next_slot(s))
            .collect();
        let r = &self.replay;
        let (img, next_img) = match self.spec.image {
            Some(chw) => {
                let pad = self.cfg.augment_pad;
                let side = self.cfg.augment_horizontal;
                let sh0 = batch::random_shifts(n, pad, side, &mut self.rng_aug);
                let sh1 = batch::random_shifts(n, pad, side, &mut self.rng_aug);
                let b = self.cfg.augment_brightness;
                let mut gains = || -> Vec<f32> {
                    if b > 0.0 {
                        (0..n)
                            .map(|_| self.rng_aug.random_range(1.0 - b..=1.0 + b))
                            .collect()
                    } else {
                        vec![]
                    }
                };
                let (k0, k1) = (gains(), gains());
                let f0: Vec<&[u8]> = sampled.slots.iter().map(|&s| r.frame(s)).collect();
                let f1: Vec<&[u8]> = next.iter().map(|&s| r.frame(s)).collect();
                let views = |f: &[&[u8]], sh: &[(usize, usize)], k: &[f32]| -> Vec<_> {
                    let v = batch::View::zip(n, pad, sh, k);
                    v.into_iter()
                        .zip(f)
                        .map(|(v, f)| self.colour(v, f))
                        .collect()
                };
                let (i0, i1) = (
                    batch::images(&f0, chw, pad, &views(&f0, &sh0, &k0))?,
                    batch::images(&f1, chw, pad, &views(&f1, &sh1, &k1))?,
                );
                (Some(i0), Some(i1))
            }
            None => (None, None),
        };
        let ns = self.spec.scalars;
        let scalars = |slots: &[usize]| -> Vec<f32> {
            slots
                .iter()
                .flat_map(|&s| r.scalars(s).iter().copied())
                .collect()
        };
        let actions: Vec<f32> = sampled
            .slots
            .iter()
            .flat_map(|&s| r.action(s).iter().copied())
            .collect();
        let dev = &Device::Cpu;
        let s = Tensor::from_vec(scalars(&sampled.slots), (n, ns), dev)?;
        let next_s = Tensor::from_vec(scalars(&next), (n, ns), dev)?;
        let a = Tensor::from_vec(actions, (n, self.spec.action_dim), dev)?;
        let rew: Vec<f32> = sampled.slots.iter().map(|&i| r.reward(i)).collect();
        let g = self.cfg.gamma;
        let gnd: Vec<f32> = sampled
            .slots
            .iter()
            .map(|&i| if r.done(i) { 0.0 } else { g })
            .collect();
        Ok(Batch {
            fresh: sampled.fresh,
            img,
            next_img,
            s,
            next_s,
            a,
            r: Tensor::from_vec(rew, (n, 1), dev)?,
            gamma_nd: Tensor::from_vec(gnd, (n, 1), dev)?,
            w: Tensor::from_vec(sampled.weights, (n, 1), dev)?,
            slots: sampled.slots,
        })
    }

    fn optimise_step(&mut self, step: u32, total: u32) -> Result<OptimiseStep> {
        let b = self.make_batch()?;
        let n = b.slots.len();
        // TD target from the target networks (constant tensors: no graph is recorded).
        let nf = self.features(&self.t_enc.tensors, b.next_img.as_ref(), &b.next_s)?;
        let mut na = self
            .actor_head
            .forward(&self.t_actor.tensors, &nf)?
            .tanh()?;
        if self.cfg.td3 {
            let (sd, c) = (self.cfg.target_noise, self.cfg.target_noise_clip);
            let eps: Vec<f32> = (0..n * self.spec.action_dim)
                .map(|_| (sd * self.rng_aug.sample::<f32, _>(StandardNormal)).clamp(-c, c))
                .collect();
            let eps = Tensor::from_vec(eps, na.shape(), &Device::Cpu)?;
            na = (na + eps)?.clamp(-1f32, 1f32)?;
        }
        let nq_in = Tensor::cat(&[&nf, &na], 1)?;
        let mut nq = self
            .critic_head
            .forward(&self.t_critics[0].tensors, &nq_in)?;
        for t in &self.t_critics[1..] {
            nq = nq.minimum(&self.critic_head.forward(&t.tensors, &nq_in)?)?;
        }
        let y = (nq.mul(&b.gamma_nd)? + &b.r)?.detach();

        // Critic (and encoder) update.
        let enc = self.enc.tracked();
        let (f, h) = match b.img.as_ref() {
            Some(img) => {
                let h = self.encoder.forward(&enc, img)?;
                let f = if self.spec.scalars > 0 {
                    Tensor::cat(&[&h, &b.s], 1)?
                } else {
                    h.clone()
                };
                (f, Some(h))
            }
            None => (self.encoder.forward(&enc, &b.s)?, None),
        };
        let q_in = Tensor::cat(&[&f, &b.a], 1)?;
        let mut loss = None::<Tensor>;
        let mut td0 = None;
        for c in &self.critics {
            let q = self.critic_head.forward(&c.tracked(), &q_in)?;
            let td = (q - &y)?;
            let l = td.sqr()?.mul(&b.w)?.mean_all()?;
            loss = Some(match loss {
                Some(prev) => (prev + l)?,
                None => l,
            });
            if td0.is_none() {
                td0 = Some(td);
            }
        }
        let loss = loss.expect("at least one critic");
        let td0 = td0
            .expect("at least one critic")
            .flatten_all()?
            .to_vec1::<f32>()?;
        let critic_loss = loss.to_scalar::<f32>()?;
        let grads = loss.backward()?;
        let critic_grad_norm = self.critic_opt.step(&grads, self.cfg.grad_clip)?;
        drop(grads);
        self.replay.update_priorities(&b.slots, &td0);
        // Auxiliary reconstruction: decoder and encoder, from the same (pre-update) features.
        let mut recon_loss = None;
        if let (Some(aux), Some(h), Some(img)) = (self.aux.as_mut(), &h, &b.img) {
            let logits = aux.def.logits(&aux.dec.tracked(), h)?;
            let l = sigmoid_sq_error(&logits, img)?.mean_all()?;
            recon_loss = Some(l.to_scalar::<f32>()?);
            let grads = l.backward()?;
            aux.opt.step(&grads, None)?;
        }
        let q_mean = (y.sum_all()?.to_scalar::<f32>()? + td0.iter().sum::<f32>()) / n as f32;
        let td_abs_mean = td0.iter().map(|d| d.abs()).sum::<f32>() / n as f32;
        self.counters.optimise_steps += 1;

        // Actor update on detached features and the updated critic, then the targets.
        let mut out = OptimiseStep {
            step,
            total,
            batch: n,
            fresh: b.fresh,
            critic_loss,
            q_mean,
            td_abs_mean,
            critic_grad_norm: critic_grad_norm as f32,
            actor_loss: None,
            actor_grad_norm: None,
            actor_pre_tanh_abs: None,
            recon_loss,
        };
        if self
            .counters
            .optimise_steps
            .is_multiple_of(u64::from(self.cfg.policy_delay))
        {
            let fd = f.detach();
            let pre = self.actor_head.forward(&self.actor.tracked(), &fd)?;
            let a = pre.tanh()?;
            let q = self
                .critic_head
                .forward(&self.critics[0].detached(), &Tensor::cat(&[&fd, &a], 1)?)?;
            let mut loss = q.mean_all()?.neg()?;
            if self.cfg.actor_pre_tanh_l2 > 0.0 {
                let pen = (pre.sqr()?.mean_all()? * f64::from(self.cfg.actor_pre_tanh_l2))?;
                loss = (loss + pen)?;
            }
            let grads = loss.backward()?;
            let norm = self.actor_opt.step(&grads, self.cfg.grad_clip)?;
            out.actor_loss = Some(loss.to_scalar::<f32>()?);
            out.actor_grad_norm = Some(norm as f32);
            out.actor_pre_tanh_abs = Some(pre.abs()?.mean_all()?.to_scalar::<f32>()?);
            self.counters.actor_updates += 1;
            let tau = self.cfg.tau as f32;
            self.t_enc.soft_update(&self.enc, tau)?;
            self.t_actor.soft_update(&self.actor, tau)?;
            for (t, c) in self.t_critics.iter_mut().zip(&self.critics) {
                t.soft_update(c, tau)?;
            }
        }
        Ok(out)
    }

    fn groups(&self) -> impl Iterator<Item = &VarGroup> {
        [&self.enc, &self.actor].into_iter().chain(&self.critics)
    }

    fn targets(&self) -> impl Iterator<Item = &TargetGroup> {
        [&self.t_enc, &self.t_actor]
            .into_iter()
            .chain(&self.t_critics)
    }

    /// Everything, exactly (see the module documentation for what it costs).
    pub fn snapshot(&self) -> Result<LearnerSnapshot> {
        let online = self
            .groups()
            .map(|g| {
                Ok(GroupValues {
                    name: g.name.clone(),
                    values: g.values()?,
                })
            })
            .collect::<Result<_>>()?;
        let targets = self
            .groups()
            .zip(self.targets())
            .map(|(g, t)| {
                Ok(GroupValues {
                    name: g.name.clone(),
                    values: t.values()?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(LearnerSnapshot {
            spec: self.spec,
            online,
            targets,
            critic_opt: self.critic_opt.state().clone(),
            actor_opt: self.actor_opt.state().clone(),
            replay: self.replay.snapshot(),
            noise: self.noise.clone(),
            rng_noise: self.rng_noise.clone(),
            rng_sample: self.rng_sample.clone(),
            rng_aug: self.rng_aug.clone(),
            counters: self.counters,
            aux: match &self.aux {
                Some(a) => Some(AuxValues {
                    decoder: GroupValues {
                        name: a.dec.name.clone(),
                        values: a.dec.values()?,
                    },
                    opt: a.opt.state().clone(),
                }),
                None => None,
            },
        })
    }

    /// Go back to `s`, a snapshot of a learner with the same spec and configuration: what
    /// follows is bit-identical to what followed the snapshot.
    pub fn restore(&mut self, s: &LearnerSnapshot) -> Result<()> {
        ensure!(
            s.spec == self.spec,
            "the snapshot is for {:?}, this learner has {:?}",
            s.spec,
            self.spec
        );
        let fits = |vals: &[GroupValues]| {
            vals.len() == self.groups().count()
                && self.groups().zip(vals).all(|(g, v)| {
                    g.name == v.name
                        && g.specs.len() == v.values.len()
                        && g.specs
                            .iter()
                            .zip(&v.values)
                            .all(|(p, x)| p.len() == x.len())
                })
        };
        ensure!(
            fits(&s.online) && fits(&s.targets),
            "the snapshot's networks do not fit this learner (another configuration?)"
        );
        ensure!(
            s.aux.is_some() == self.aux.is_some(),
            "the snapshot was taken {} the auxiliary decoder, this learner has {} (learner.aux_recon_lr)",
            if s.aux.is_some() { "with" } else { "without" },
            if self.aux.is_some() { "one" } else { "none" }
        );
        if let (Some(a), Some(v)) = (self.aux.as_mut(), &s.aux) {
            a.opt.set_state(&v.opt)?;
            a.dec.set_values(&v.decoder.values)?;
        }
        self.critic_opt.set_state(&s.critic_opt)?;
        self.actor_opt.set_state(&s.actor_opt)?;
        self.replay.restore(&s.replay)?;
        let groups: Vec<VarGroup> = self.groups().cloned().collect();
        for (g, v) in groups.iter().zip(&s.online) {
            g.set_values(&v.values)?;
        }
        let mut targets: Vec<TargetGroup> = groups
            .iter()
            .zip(&s.targets)
            .map(|(g, v)| TargetGroup::from_values(g, &v.values))
            .collect::<Result<_>>()?;
        self.t_critics = targets.split_off(2);
        self.t_actor = targets.pop().expect("actor target");
        self.t_enc = targets.pop().expect("encoder target");
        self.noise = s.noise.clone();
        self.rng_noise = s.rng_noise.clone();
        self.rng_sample = s.rng_sample.clone();
        self.rng_aug = s.rng_aug.clone();
        self.counters = s.counters;
        Ok(())
    }

    /// Every network (online and target) by name, each name after `prefix` (see
    /// [`Learner::save_weights`]).
    pub fn named_tensors(&self, prefix: &str) -> HashMap<String, Tensor> {
        let mut m = HashMap::new();
        for (g, t) in self.groups().zip(self.targets()) {
            for ((p, v), tt) in g.specs.iter().zip(&g.vars).zip(&t.tensors) {
                m.insert(
                    format!("{prefix}{}.{}", g.name, p.name),
                    v.as_tensor().detach(),
                );
                m.insert(format!("{prefix}target.{}.{}", g.name, p.name), tt.clone());
            }
        }
        if let Some(a) = &self.aux {
            for (p, v) in a.dec.specs.iter().zip(&a.dec.vars) {
                m.insert(
                    format!("{prefix}{}.{}", a.dec.name, p.name),
                    v.as_tensor().detach(),
                );
            }
        }
        m
    }

    /// Write every network (online and target) to `path` as safetensors, named
    /// `encoder.conv0.weight`, `actor.fc1.bias`, `critic0.fc0.weight`,
    /// `target.encoder.conv0.weight`, ... (and `decoder.dec_fc.weight`, ... with the
    /// auxiliary decoder, which has no target).
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        candle_core::safetensors::save(&self.named_tensors(""), path)
            .with_context(|| format!("writing the network weights to {}", path.display()))
    }

    /// Read every network from a file written by [`Learner::save_weights`] (optimiser,
    /// replay and counters are untouched).
    pub fn load_weights(&mut self, path: &Path) -> Result<()> {
        let ctx = || format!("reading the network weights from {}", path.display());
        let mut file = candle_core::safetensors::load(path, &Device::Cpu).with_context(ctx)?;
        self.take_weights(&mut file, "", &path.display().to_string())
    }

    /// Set every network from the tensors named `prefix` + [`Learner::save_weights`]'s
    /// names, removing them from `file` (`source` names the file in errors).
    pub fn take_weights(
        &mut self,
        file: &mut HashMap<String, Tensor>,
        prefix: &str,
        source: &str,
    ) -> Result<()> {
        let mut take = |name: String, shape: &[usize]| -> Result<Vec<f32>> {
            let name = format!("{prefix}{name}");
            let t = file
                .remove(&name)
                .with_context(|| format!("{source}: no tensor {name}"))?;
            ensure!(
                t.dims() == shape,
                "{source}: {name} has shape {:?}, this learner needs {shape:?}",
                t.dims()
            );
            Ok(t.flatten_all()?.to_vec1::<f32>()?)
        };
        let groups: Vec<VarGroup> = self.groups().cloned().collect();
        let mut online = vec![];
        let mut targets = vec![];
        for g in &groups {
            let mut on = vec![];
            let mut tv = vec![];
            for p in &g.specs {
                on.push(take(format!("{}.{}", g.name, p.name), &p.shape)?);
                tv.push(take(format!("target.{}.{}", g.name, p.name), &p.shape)?);
            }
            online.push(on);
            targets.push(TargetGroup::from_values(g, &tv)?);
        }
        let decoder = match &self.aux {
            Some(a) => Some(
                a.dec
                    .specs
                    .iter()
                    .map(|p| take(format!("{}.{}", a.dec.name, p.name), &p.shape))
                    .collect::<Result<Vec<_>>>()?,
            ),
            None => None,
        };
        for (g, v) in groups.iter().zip(&online) {
            g.set_values(v)?;
        }
        if let (Some(a), Some(v)) = (&self.aux, &decoder) {
            a.dec.set_values(v)?;
        }
        self.t_critics = targets.split_off(2);
        self.t_actor = targets.pop().expect("actor target");
        self.t_enc = targets.pop().expect("encoder target");
        Ok(())
    }
}

#[cfg(test)]
#[path = "learner_tests.rs"]
mod tests;
