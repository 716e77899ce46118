//! DDPG on a VAE's latent: the policy of the VAE state (`agent.state = "vae"`). It owns the
//! VAE, the latent learner and the frames of the VAE's training episodes; [`crate::policy`]
//! dispatches to it.

use anyhow::{Result, ensure};
use l2d_vehicle::Observation;
use serde::{Deserialize, Serialize};

use super::{FrameStore, Vae, VaeConfig, VaeSnapshot};
use crate::policy::{ActionScale, PolicyReport};
use crate::{Learner, LearnerConfig, LearnerSnapshot, Obs, ObsSpec, OptimiseStep};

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

    pub(crate) fn begin_episode(&mut self) {
        self.learner.begin_episode();
        self.store.begin_episode();
    }

    pub(crate) fn act(
        &mut self,
        obs: &Observation,
        explore: bool,
        scale: &ActionScale,
    ) -> Result<Vec<f32>> {
        if explore && self.learner.exploring() {
            // Pure exploration ignores the state: no need to encode.
            let blank = vec![0.0; self.cfg.latent + 2];
            return self.learner.act(&Obs::vector(&blank), true);
        }
        let s = self.state(obs, scale)?;
        self.learner.act(&Obs::vector(&s), explore)
    }

    pub(crate) fn remember(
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

    pub(crate) fn end_training_episode(&mut self) -> bool {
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

    pub(crate) fn optimise(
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
                    recon_loss: None,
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

    pub(crate) fn snapshot(&self) -> Result<VaePolicySnapshot> {
        Ok(VaePolicySnapshot {
            vae: self.vae.snapshot()?,
            learner: self.learner.snapshot()?,
            store: self.store.clone(),
            rounds: self.rounds,
            frozen: self.frozen,
        })
    }

    pub(crate) fn restore(&mut self, s: &VaePolicySnapshot) -> Result<()> {
        self.vae.restore(&s.vae)?;
        self.learner.restore(&s.learner)?;
        self.store = s.store.clone();
        self.rounds = s.rounds;
        self.frozen = s.frozen;
        self.cache.clear();
        Ok(())
    }
}
