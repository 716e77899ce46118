//! The policies the agent thread can drive with: the learned DDPG policy from pixels, DDPG on
//! a VAE's latent ([`VaePolicy`]) and the paper's two baselines, the zero policy (straight
//! ahead at a constant speed) and the random policy (exploration noise alone). A policy maps
//! an [`Observation`] to an [`Action`] and, for exact undo, can be snapshotted and restored;
//! a [`PolicySnapshot`] is serde-serialisable (for checkpoints).

use anyhow::{Result, ensure};
use l2d_vehicle::{Action, Observation};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::noise::OuNoise;
use crate::vae::{FrameStore, Vae, VaeConfig, VaeReport, VaeSnapshot};
use crate::{Learner, LearnerConfig, LearnerSnapshot, Obs, ObsSpec, OptimiseReport, OptimiseStep};

/// Which policy drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// DDPG, learning from the train tasks.
    Learned,
    /// Steering 0 at a constant speed set-point.
    Zero,
    /// Ornstein-Uhlenbeck exploration noise alone.
    Random,
}

impl PolicyKind {
    /// `learned`, `zero` or `random`.
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Learned => "learned",
            PolicyKind::Zero => "zero",
            PolicyKind::Random => "random",
        }
    }
}

/// Maps between the vehicle's actions and the networks' normalised actions in [-1, 1]².
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionScale {
    /// The speed set-point that normalised speed 1 means, km/h (0 is standstill).
    pub max_setpoint_kmh: f32,
}

impl ActionScale {
    /// A normalised action `[steering, speed]` as a vehicle action.
    pub fn to_action(&self, a: &[f32]) -> Action {
        Action {
            steering: a[0],
            speed_setpoint_kmh: (a[1].clamp(-1.0, 1.0) + 1.0) * 0.5 * self.max_setpoint_kmh,
        }
    }

    /// A vehicle action as a normalised `[steering, speed]`.
    pub fn normalise(&self, a: &Action) -> [f32; 2] {
        [
            a.steering.clamp(-1.0, 1.0),
            (a.speed_setpoint_kmh / self.max_setpoint_kmh * 2.0 - 1.0).clamp(-1.0, 1.0),
        ]
    }

    /// The scalar part of the state: measured speed (normalised by the top set-point) and
    /// measured steering.
    pub fn scalars(&self, obs: &Observation) -> [f32; 2] {
        [obs.speed_kmh / self.max_setpoint_kmh, obs.steering]
    }
}

/// The zero policy: straight ahead at a constant set-point.
#[derive(Clone, Debug, PartialEq)]
pub struct ZeroPolicy {
    /// The constant set-point, km/h.
    pub speed_kmh: f32,
}

impl ZeroPolicy {
    /// The action, whatever the observation.
    pub fn act(&self) -> Action {
        Action {
            steering: 0.0,
            speed_setpoint_kmh: self.speed_kmh,
        }
    }
}

/// The random policy: the learner's Ornstein-Uhlenbeck exploration noise alone on both
/// normalised actions, reset to μ at each episode start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RandomPolicy {
    noise: OuNoise,
    rng: Pcg64Mcg,
}

impl RandomPolicy {
    /// A random policy with the OU parameters of `cfg` and a seed.
    pub fn new(cfg: &LearnerConfig, seed: u64) -> Self {
        Self {
            noise: OuNoise::new(2, cfg.ou_theta, cfg.ou_mu, cfg.ou_sigma),
            rng: Pcg64Mcg::seed_from_u64(seed),
        }
    }

    /// Reset the process to its mean.
    pub fn begin_episode(&mut self) {
        self.noise.reset();
    }

    /// The next normalised action.
    pub fn act(&mut self) -> [f32; 2] {
        let x = self.noise.step(&mut self.rng);
        [x[0].clamp(-1.0, 1.0), x[1].clamp(-1.0, 1.0)]
    }
}

/// The learned policy: DDPG's actor (plus exploration noise in training episodes), learning
/// from every training episode.
pub struct LearnedPolicy {
    learner: Learner,
}

impl LearnedPolicy {
    /// A new learner for `width`×`height` RGB frames plus the two measured scalars.
    pub fn new(cfg: &LearnerConfig, width: usize, height: usize, seed: u64) -> Result<Self> {
        let spec = ObsSpec {
            image: Some((3, height, width)),
            scalars: 2,
            action_dim: 2,
        };
        Ok(Self {
            learner: Learner::new(cfg, spec, seed)?,
        })
    }

    /// The learner.
    pub fn learner(&self) -> &Learner {
        &self.learner
    }
}

/// DDPG on the latent mean of a VAE (the paper's "Deep RL from VAE", section III-A; see
/// [`crate::vae`] for the network and why it is frozen):
/// - the first `vae.train_episodes` training episodes (5) are pure exploration (the learner's
///   exploration policy, which ignores the state) and their frames and transitions are kept
///   in a [`FrameStore`]; after each of them the VAE trains on every frame kept so far;
/// - after the last of them the VAE is frozen, every kept transition is encoded (latent
///   means) into DDPG's replay buffer, and DDPG's optimisation starts as it does for pixels
///   after its exploration episodes;
/// - from then on the state is `μ(frame) ‖ speed ‖ steering` for acting and for replay.
pub struct VaePolicy {
    cfg: VaeConfig,
    vae: Vae,
    learner: Learner,
    store: FrameStore,
    /// Rounds of VAE training done (one per exploration episode).
    rounds: u32,
    frozen: bool,
    /// The latest encodings (frame, latent mean): a function of the weights, not state.
    cache: Vec<(Vec<u8>, Vec<f32>)>,
}

/// Everything a [`VaePolicy`] is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VaePolicySnapshot {
    vae: VaeSnapshot,
    learner: LearnerSnapshot,
    store: FrameStore,
    rounds: u32,
    frozen: bool,
}

impl VaePolicySnapshot {
    /// The learner's part.
    pub fn learner(&self) -> &LearnerSnapshot {
        &self.learner
    }
}

impl VaePolicy {
    /// A new VAE and latent DDPG for `width`×`height` RGB frames; the learner's settings are
    /// `cfg` with the overrides of `vae` ([`VaeConfig::learner_config`]).
    pub fn new(
        cfg: &LearnerConfig,
        vae: &VaeConfig,
        width: usize,
        height: usize,
        seed: u64,
    ) -> Result<Self> {
        ensure!(
            vae.train_episodes >= 1,
            "vae.train_episodes must be at least 1: the VAE learns from those episodes' frames"
        );
        let net = Vae::new(vae, (3, height, width), seed)?;
        let spec = ObsSpec {
            image: None,
            scalars: vae.latent + 2,
            action_dim: 2,
        };
        Ok(Self {
            learner: Learner::new(&vae.learner_config(cfg), spec, seed)?,
            store: FrameStore::new(vae.max_frames, 3 * width * height, 2),
            vae: net,
            cfg: vae.clone(),
            rounds: 0,
            frozen: false,
            cache: vec![],
        })
    }

    /// The VAE.
    pub fn vae(&self) -> &Vae {
        &self.vae
    }

    /// The latent DDPG.
    pub fn learner(&self) -> &Learner {
        &self.learner
    }

    /// Whether the VAE has finished training.
    pub fn frozen(&self) -> bool {
        self.frozen
    }

    /// The frames of the VAE's training episodes (emptied when the VAE is frozen).
    pub fn store(&self) -> &FrameStore {
        &self.store
    }

    fn latent(&mut self, frame: &[u8]) -> Result<Vec<f32>> {
        if let Some((_, z)) = self.cache.iter().find(|(f, _)| f == frame) {
            return Ok(z.clone());
        }
        let z = self.vae.encode_frames(&[frame])?.remove(0);
        if self.cache.len() >= 2 {
            self.cache.remove(0);
        }
        self.cache.push((frame.to_vec(), z.clone()));
        Ok(z)
    }

    fn state(&mut self, obs: &Observation, scale: &ActionScale) -> Result<Vec<f32>> {
        let mut v = self.latent(&obs.image.data)?;
        v.extend(scale.scalars(obs));
        Ok(v)
    }

    fn begin_episode(&mut self) {
        self.learner.begin_episode();
        self.store.begin_episode();
    }

    fn act(&mut self, obs: &Observation, explore: bool, scale: &ActionScale) -> Result<Vec<f32>> {
        if explore && self.learner.exploring() {
            // Pure exploration ignores the state: no need to encode.
            let blank = vec![0.0; self.cfg.latent + 2];
            return self.learner.act(&Obs::vector(&blank), true);
        }
        let s = self.state(obs, scale)?;
        self.learner.act(&Obs::vector(&s), explore)
    }

    fn remember(
        &mut self,
        obs: &Observation,
        action: [f32; 2],
        reward: f32,
        next: &Observation,
        done: bool,
        scale: &ActionScale,
    ) -> Result<()> {
        if !self.frozen {
            let (s, s2) = (scale.scalars(obs), scale.scalars(next));
            let kept = self.store.push(
                (&obs.image.data, &s),
                action,
                reward,
                (&next.image.data, &s2),
                done,
            );
            if !kept && self.store.dropped() == 1 {
                tracing::warn!(
                    "the VAE's frame store is full ({} frames, vae.max_frames): later \
                     transitions of its training episodes are dropped",
                    self.store.len()
                );
            }
            return Ok(());
        }
        let (s, s2) = (self.state(obs, scale)?, self.state(next, scale)?);
        self.learner
            .remember(&Obs::vector(&s), &action, reward, &Obs::vector(&s2), done)
    }

    /// Whether the VAE trains after the training episode that just ended.
    fn vae_round_due(&self) -> bool {
        !self.frozen
            && u64::from(self.rounds)
                < self
                    .learner
                    .train_episodes()
                    .min(u64::from(self.cfg.train_episodes))
    }

    fn end_training_episode(&mut self) -> bool {
        self.learner.end_training_episode();
        self.vae_round_due() || !self.learner.exploring()
    }

    /// Encode every kept transition into DDPG's replay and stop training the VAE.
    fn freeze(&mut self) -> Result<()> {
        let frames: Vec<&[u8]> = (0..self.store.len()).map(|i| self.store.frame(i)).collect();
        let z = self.vae.encode_frames(&frames)?;
        let state = |i: u32| -> Vec<f32> {
            let mut v = z[i as usize].clone();
            v.extend_from_slice(self.store.scalars(i as usize));
            v
        };
        let mut pushed = Vec::with_capacity(self.store.transitions().len());
        for t in self.store.transitions() {
            pushed.push((state(t.obs), t.action, t.reward, state(t.next), t.done));
        }
        for (s, a, r, s2, done) in &pushed {
            self.learner
                .remember(&Obs::vector(s), a, *r, &Obs::vector(s2), *done)?;
        }
        tracing::info!(
            "VAE frozen after {} rounds ({} steps): {} transitions of {} frames encoded into the replay buffer",
            self.rounds,
            self.vae.steps(),
            pushed.len(),
            self.store.len()
        );
        self.store = FrameStore::new(self.cfg.max_frames, self.store_frame_len(), 2);
        self.frozen = true;
        self.cache.clear();
        Ok(())
    }

    fn store_frame_len(&self) -> usize {
        let (c, h, w) = self.vae.chw();
        c * h * w
    }

    fn optimise(
        &mut self,
        progress: &mut dyn FnMut(&OptimiseStep) -> bool,
    ) -> Result<PolicyReport> {
        let mut report = PolicyReport::default();
        let vae_steps = if self.vae_round_due() {
            self.cfg.optimise_steps
        } else {
            0
        };
        let ddpg_after = !self.learner.exploring();
        let total = vae_steps
            + if ddpg_after {
                self.learner.config().optimise_steps
            } else {
                0
            };
        if vae_steps > 0 {
            let r = self.vae.train(&self.store, vae_steps, &mut |k, _| {
                progress(&OptimiseStep {
                    step: k,
                    total,
                    batch: 0,
                    fresh: 0,
                    critic_loss: f32::NAN,
                    q_mean: f32::NAN,
                    td_abs_mean: f32::NAN,
                    critic_grad_norm: f32::NAN,
                    actor_loss: None,
                    actor_grad_norm: None,
                    actor_pre_tanh_abs: None,
                })
            })?;
            self.rounds += 1;
            self.cache.clear();
            tracing::info!(
                "VAE round {}/{}: {} steps on {} frames, loss {:.1} (L2 {:.1}, KL {:.1})",
                self.rounds,
                self.cfg.train_episodes,
                r.steps,
                r.frames,
                r.loss,
                r.recon,
                r.kl
            );
            report.vae = Some(r);
            if self.rounds >= self.cfg.train_episodes {
                self.freeze()?;
            }
        }
        if ddpg_after {
            let r = self.learner.optimise(&mut |s| {
                progress(&OptimiseStep {
                    step: vae_steps + s.step,
                    total,
                    ..*s
                })
            })?;
            report.ddpg = Some(r);
        }
        Ok(report)
    }

    fn snapshot(&self) -> Result<VaePolicySnapshot> {
        Ok(VaePolicySnapshot {
            vae: self.vae.snapshot()?,
            learner: self.learner.snapshot()?,
            store: self.store.clone(),
            rounds: self.rounds,
            frozen: self.frozen,
        })
    }

    fn restore(&mut self, s: &VaePolicySnapshot) -> Result<()> {
        self.vae.restore(&s.vae)?;
        self.learner.restore(&s.learner)?;
        self.store = s.store.clone();
        self.rounds = s.rounds;
        self.frozen = s.frozen;
        self.cache.clear();
        Ok(())
    }
}

/// What the optimisation after a training episode did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyReport {
    /// DDPG's optimisation, if it ran.
    pub ddpg: Option<OptimiseReport>,
    /// The VAE's training round, if one ran.
    pub vae: Option<VaeReport>,
}

/// A policy of any kind, with the state an undo restores.
pub enum Policy {
    /// Steering 0 at a constant speed.
    Zero(ZeroPolicy),
    /// Noise alone.
    Random(RandomPolicy),
    /// DDPG from pixels.
    Learned(Box<LearnedPolicy>),
    /// DDPG on a VAE's latent.
    Vae(Box<VaePolicy>),
}

/// An exact copy of a policy's state, serialisable for checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicySnapshot {
    /// The zero policy has no state.
    Zero,
    /// The random policy's noise and generator.
    Random(RandomPolicy),
    /// Everything the learner is.
    Learned(Box<LearnerSnapshot>),
    /// The VAE (weights, Adam, generator, its frames) and the latent learner.
    Vae(Box<VaePolicySnapshot>),
}

impl Policy {
    /// Called when an episode starts.
    pub fn begin_episode(&mut self) {
        match self {
            Policy::Zero(_) => {}
            Policy::Random(p) => p.begin_episode(),
            Policy::Learned(p) => p.learner.begin_episode(),
            Policy::Vae(p) => p.begin_episode(),
        }
    }

    /// The action for `obs`; `explore` adds exploration noise (training episodes).
    pub fn act(&mut self, obs: &Observation, explore: bool, scale: &ActionScale) -> Result<Action> {
        Ok(match self {
            Policy::Zero(p) => p.act(),
            Policy::Random(p) => scale.to_action(&p.act()),
            Policy::Learned(p) => {
                let scalars = scale.scalars(obs);
                let a = p
                    .learner
                    .act(&Obs::with_image(&obs.image, &scalars), explore)?;
                scale.to_action(&a)
            }
            Policy::Vae(p) => scale.to_action(&p.act(obs, explore, scale)?),
        })
    }

    /// Store a training transition (the learning policies only): `applied` is the action the
    /// vehicle actually applied; `done` marks a terminal transition.
    pub fn remember(
        &mut self,
        obs: &Observation,
        applied: &Action,
        reward: f32,
        next: &Observation,
        done: bool,
        scale: &ActionScale,
    ) -> Result<()> {
        match self {
            Policy::Learned(p) => {
                let (s, s2) = (scale.scalars(obs), scale.scalars(next));
                p.learner.remember(
                    &Obs::with_image(&obs.image, &s),
                    &scale.normalise(applied),
                    reward,
                    &Obs::with_image(&next.image, &s2),
                    done,
                )?;
            }
            Policy::Vae(p) => {
                p.remember(obs, scale.normalise(applied), reward, next, done, scale)?
            }
            Policy::Zero(_) | Policy::Random(_) => {}
        }
        Ok(())
    }

    /// Count a finished training episode; returns whether optimisation should follow.
    pub fn end_training_episode(&mut self) -> bool {
        match self {
            Policy::Learned(p) => {
                p.learner.end_training_episode();
                !p.learner.exploring()
            }
            Policy::Vae(p) => p.end_training_episode(),
            _ => false,
        }
    }

    /// Optimise after a training episode: DDPG (250 steps by default), and for the VAE state
    /// first the VAE's round while it still learns; each step is reported to `progress`,
    /// which returns false to stop early.
    pub fn optimise(
        &mut self,
        progress: &mut dyn FnMut(&OptimiseStep) -> bool,
    ) -> Result<PolicyReport> {
        match self {
            Policy::Learned(p) => Ok(PolicyReport {
                ddpg: Some(p.learner.optimise(progress)?),
                vae: None,
            }),
            Policy::Vae(p) => p.optimise(progress),
            _ => Ok(PolicyReport::default()),
        }
    }

    /// The exploration noise scale (1 for the random policy, 0 for the zero policy).
    pub fn noise_scale(&self) -> f32 {
        match self {
            Policy::Zero(_) => 0.0,
            Policy::Random(_) => 1.0,
            Policy::Learned(p) => p.learner.noise_scale(),
            Policy::Vae(p) => p.learner.noise_scale(),
        }
    }

    /// Whether the next training episode is pure exploration.
    pub fn exploring(&self) -> bool {
        match self {
            Policy::Learned(p) => p.learner.exploring(),
            Policy::Vae(p) => p.learner.exploring(),
            _ => true,
        }
    }

    /// The DDPG learner, for the learning policies.
    pub fn learner(&self) -> Option<&Learner> {
        match self {
            Policy::Learned(p) => Some(&p.learner),
            Policy::Vae(p) => Some(&p.learner),
            _ => None,
        }
    }

    /// The VAE, for the VAE state.
    pub fn vae(&self) -> Option<&Vae> {
        match self {
            Policy::Vae(p) => Some(&p.vae),
            _ => None,
        }
    }

    /// An exact copy of the state, for undo.
    pub fn snapshot(&self) -> Result<PolicySnapshot> {
        Ok(match self {
            Policy::Zero(_) => PolicySnapshot::Zero,
            Policy::Random(p) => PolicySnapshot::Random(p.clone()),
            Policy::Learned(p) => PolicySnapshot::Learned(Box::new(p.learner.snapshot()?)),
            Policy::Vae(p) => PolicySnapshot::Vae(Box::new(p.snapshot()?)),
        })
    }

    /// Go back to a snapshot.
    pub fn restore(&mut self, s: &PolicySnapshot) -> Result<()> {
        match (self, s) {
            (Policy::Zero(_), PolicySnapshot::Zero) => {}
            (Policy::Random(p), PolicySnapshot::Random(r)) => *p = r.clone(),
            (Policy::Learned(p), PolicySnapshot::Learned(l)) => p.learner.restore(l)?,
            (Policy::Vae(p), PolicySnapshot::Vae(v)) => p.restore(v)?,
            _ => anyhow::bail!("a snapshot of another policy kind cannot be restored"),
        }
        Ok(())
    }
}
