//! The policies the agent thread can drive with: the learned DDPG policy and the paper's two
//! baselines, the zero policy (straight ahead at a constant speed) and the random policy
//! (exploration noise alone). A policy maps an [`Observation`] to an [`Action`] and, for
//! exact undo, can be snapshotted and restored.
//! DDPG on a VAE's latent (`agent.state = "vae"`) is [`VaePolicy`], in [`crate::vae`].

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use anyhow::{Context, Result};
use l2d_vehicle::{Action, Observation};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::noise::OuNoise;
use crate::vae::policy::{VaePolicy, VaePolicySnapshot};
use crate::vae::{Vae, VaeReport};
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
/// from every training episode. With `LearnerConfig::ensemble` K > 1 it is K learners, each
/// with its own networks, optimiser, replay priorities and generators (member `i` seeded
/// from the run's seed and `i`; member 0 is the single learner's), all storing the same
/// transitions, whose frames and other slot data they hold once between them
/// ([`Learner::remember_group`]), and optimised after each training episode; the action is
/// the mean of their actors' actions, plus member 0's exploration noise in training
/// episodes.
pub struct LearnedPolicy {
    members: Vec<Learner>,
}

impl LearnedPolicy {
    /// A new learner (or `cfg.ensemble` of them) for `width`×`height` RGB frames plus the
    /// two measured scalars.
    pub fn new(cfg: &LearnerConfig, width: usize, height: usize, seed: u64) -> Result<Self> {
        let spec = ObsSpec {
            image: Some((3, height, width)),
            scalars: 2,
            action_dim: 2,
        };
        let members = (0..cfg.ensemble.max(1) as u64)
            .map(|i| Learner::new(cfg, spec, member_seed(seed, i)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { members })
    }

    /// The learner (member 0 of an ensemble: its counters, noise and losses stand for all).
    pub fn learner(&self) -> &Learner {
        &self.members[0]
    }

    /// Write every member's networks to `path` (safetensors): member 0's under the names
    /// of [`Learner::save_weights`], member `i`'s prefixed `member{i}.`.
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        let mut all = HashMap::new();
        for (i, m) in self.members.iter().enumerate() {
            all.extend(m.named_tensors(&member_prefix(i)));
        }
        candle_core::safetensors::save(&all, path)
            .with_context(|| format!("writing the network weights to {}", path.display()))
    }

    /// Load network weights a run saved (`checkpoint/model.safetensors`, written by
    /// [`LearnedPolicy::save_weights`]); the replay, noise and optimiser state stay as they
    /// are. The file must hold this ensemble's members.
    pub fn load_weights(&mut self, path: &Path) -> Result<()> {
        let mut file = candle_core::safetensors::load(path, &candle_core::Device::Cpu)
            .with_context(|| format!("reading the network weights from {}", path.display()))?;
        for (i, m) in self.members.iter_mut().enumerate() {
            m.take_weights(&mut file, &member_prefix(i), &path.display().to_string())?;
        }
        anyhow::ensure!(
            file.is_empty(),
            "{}: holds networks this policy does not have (a larger ensemble? `learner.ensemble` is {})",
            path.display(),
            self.members.len()
        );
        Ok(())
    }

    fn act(&mut self, obs: &Obs, explore: bool) -> Result<Vec<f32>> {
        let (first, rest) = self.members.split_first_mut().expect("one member");
        if rest.is_empty() || (explore && first.exploring()) {
            return first.act(obs, explore);
        }
        let mut a = first.policy(obs)?;
        for m in rest.iter() {
            for (x, y) in a.iter_mut().zip(m.policy(obs)?) {
                *x += y;
            }
        }
        let k = self.members.len() as f32;
        a.iter_mut().for_each(|x| *x /= k);
        if explore {
            let first = &mut self.members[0];
            for (x, n) in a.iter_mut().zip(first.noise_step()) {
                *x = (*x + n).clamp(-1.0, 1.0);
            }
        }
        Ok(a)
    }

    /// Optimise every member, in parallel on rayon's pool (each member's result is the same
    /// bits as optimising it alone: the members share nothing but the replay's read-only
    /// frames); `progress` runs on the calling thread and sees the steps counted over all
    /// of them. When it returns false every member stops after its current step. The
    /// report is member 0's.
    fn optimise(
        &mut self,
        progress: &mut dyn FnMut(&OptimiseStep) -> bool,
    ) -> Result<OptimiseReport> {
        if self.members.len() == 1 {
            return self.members[0].optimise(progress);
        }
        let k = self.members.len() as u32;
        let stop = AtomicBool::new(false);
        let (tx, rx) = mpsc::channel::<OptimiseStep>();
        let members = &mut self.members;
        let reports = std::thread::scope(|scope| {
            let stop = &stop;
            let worker = scope.spawn(move || {
                members
                    .par_iter_mut()
                    .map_with(tx, |tx, m| {
                        m.optimise(&mut |s: &OptimiseStep| {
                            tx.send(*s).ok();
                            !stop.load(Ordering::Relaxed)
                        })
                    })
                    .collect::<Vec<_>>()
            });
            // Ends when every member has finished (the last sender is dropped).
            for (done, s) in (1u32..).zip(rx.iter()) {
                let all = OptimiseStep {
                    step: done,
                    total: s.total * k,
                    ..s
                };
                if !progress(&all) {
                    stop.store(true, Ordering::Relaxed);
                }
            }
            worker.join()
        });
        let reports = match reports {
            Ok(r) => r,
            Err(panic) => std::panic::resume_unwind(panic),
        };
        let mut first = None;
        for r in reports {
            first.get_or_insert(r?);
        }
        Ok(first.expect("one member"))
    }
}

/// The seed of ensemble member `i` (member 0: the run's seed itself).
fn member_seed(seed: u64, i: u64) -> u64 {
    if i == 0 {
        seed
    } else {
        seed.wrapping_add(i.wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }
}

/// The weight-name prefix of ensemble member `i`.
fn member_prefix(i: usize) -> String {
    if i == 0 {
        String::new()
    } else {
        format!("member{i}.")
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

/// An exact copy of a policy's state; serialisable, for checkpoints (its parts must stay
/// serde types).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum PolicySnapshot {
    /// The zero policy has no state.
    Zero,
    /// The random policy's noise and generator.
    Random(RandomPolicy),
    /// Everything the learner is.
    Learned(Box<LearnerSnapshot>),
    /// The VAE (weights, Adam, generator, its frames) and the latent learner.
    Vae(Box<VaePolicySnapshot>),
    /// Every member of an ensemble (`learner.ensemble` > 1), in order.
    Ensemble(Vec<LearnerSnapshot>),
}

impl Policy {
    /// Called when an episode starts.
    pub fn begin_episode(&mut self) {
        match self {
            Policy::Zero(_) => {}
            Policy::Random(p) => p.begin_episode(),
            Policy::Learned(p) => p.members.iter_mut().for_each(Learner::begin_episode),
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
                let a = p.act(&Obs::with_image(&obs.image, &scalars), explore)?;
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
                Learner::remember_group(
                    &mut p.members,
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
                p.members.iter_mut().for_each(Learner::end_training_episode);
                !p.learner().exploring()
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
                ddpg: Some(p.optimise(progress)?),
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
            Policy::Learned(p) => p.learner().noise_scale(),
            Policy::Vae(p) => p.learner().noise_scale(),
        }
    }

    /// Whether the next training episode is pure exploration.
    pub fn exploring(&self) -> bool {
        match self {
            Policy::Learned(p) => p.learner().exploring(),
            Policy::Vae(p) => p.learner().exploring(),
            _ => true,
        }
    }

    /// The DDPG learner, for the learning policies.
    pub fn learner(&self) -> Option<&Learner> {
        match self {
            Policy::Learned(p) => Some(p.learner()),
            Policy::Vae(p) => Some(p.learner()),
            _ => None,
        }
    }

    /// Write the learned networks to `path` as safetensors (every member of an ensemble; the
    /// VAE state's latent learner); nothing for the zero and random policies.
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        match self {
            Policy::Learned(p) => p.save_weights(path),
            Policy::Vae(p) => p.learner().save_weights(path),
            Policy::Zero(_) | Policy::Random(_) => Ok(()),
        }
    }

    /// The VAE, for the VAE state.
    pub fn vae(&self) -> Option<&Vae> {
        match self {
            Policy::Vae(p) => Some(p.vae()),
            _ => None,
        }
    }

    /// An exact copy of the state, for undo.
    pub fn snapshot(&self) -> Result<PolicySnapshot> {
        Ok(match self {
            Policy::Zero(_) => PolicySnapshot::Zero,
            Policy::Random(p) => PolicySnapshot::Random(p.clone()),
            Policy::Learned(p) if p.members.len() == 1 => {
                PolicySnapshot::Learned(Box::new(p.members[0].snapshot()?))
            }
            Policy::Learned(p) => PolicySnapshot::Ensemble(
                p.members
                    .iter()
                    .map(Learner::snapshot)
                    .collect::<Result<_>>()?,
            ),
            Policy::Vae(p) => PolicySnapshot::Vae(Box::new(p.snapshot()?)),
        })
    }

    /// Go back to a snapshot.
    pub fn restore(&mut self, s: &PolicySnapshot) -> Result<()> {
        match (self, s) {
            (Policy::Zero(_), PolicySnapshot::Zero) => {}
            (Policy::Random(p), PolicySnapshot::Random(r)) => *p = r.clone(),
            (Policy::Learned(p), PolicySnapshot::Learned(l)) if p.members.len() == 1 => {
                p.members[0].restore(l)?
            }
            (Policy::Learned(p), PolicySnapshot::Ensemble(e)) if p.members.len() == e.len() => {
                for (m, l) in p.members.iter_mut().zip(e) {
                    m.restore(l)?;
                }
            }
            (Policy::Vae(p), PolicySnapshot::Vae(v)) => p.restore(v)?,
            _ => anyhow::bail!("a snapshot of another policy kind cannot be restored"),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three members optimised together (in parallel) end with the same bits as each
    /// optimised alone; progress counts the steps of all of them; a stop stops all.
    #[test]
    fn an_ensemble_optimises_its_members_as_each_would_alone() {
        let cfg = LearnerConfig {
            optimise_steps: 6,
            batch_size: 8,
            replay_capacity: 200,
            exploration_episodes: 0,
            ..LearnerConfig::default()
        };
        let (w, h) = (32, 32);
        let mut p = LearnedPolicy::new(
            &LearnerConfig {
                ensemble: 3,
                ..cfg.clone()
            },
            w,
            h,
            4,
        )
        .unwrap();
        let mut alone: Vec<Learner> = (0..3)
            .map(|i| Learner::new(&cfg, p.members[0].spec(), member_seed(4, i)).unwrap())
            .collect();
        let frame = |k: usize| -> Vec<u8> {
            (0..w * h * 3)
                .map(|j| ((j * 7 + k * 13) % 251) as u8)
                .collect()
        };
        for k in 0..40 {
            let (f0, f1) = (frame(k), frame(k + 1));
            let (s0, s1) = ([k as f32 * 0.01, 0.0], [(k + 1) as f32 * 0.01, 0.0]);
            let o = Obs {
                image: Some(&f0),
                scalars: &s0,
            };
            let n = Obs {
                image: Some(&f1),
                scalars: &s1,
            };
            let a = [(k as f32).sin() * 0.5, 0.2];
            Learner::remember_group(&mut p.members, &o, &a, 0.1, &n, k == 39).unwrap();
            for m in &mut alone {
                m.remember(&o, &a, 0.1, &n, k == 39).unwrap();
            }
        }
        let mut seen = vec![];
        let rep = p
            .optimise(&mut |s| {
                seen.push((s.step, s.total));
                true
            })
            .unwrap();
        assert_eq!(seen.len(), 18);
        assert!(
            seen.iter()
                .enumerate()
                .all(|(i, &s)| s == (i as u32 + 1, 18)),
            "{seen:?}"
        );
        let alone_reps: Vec<_> = alone
            .iter_mut()
            .map(|m| m.optimise(&mut |_| true).unwrap())
            .collect();
        assert_eq!(rep, alone_reps[0]);
        for (i, (m, a)) in p.members.iter().zip(&alone).enumerate() {
            assert!(m.snapshot().unwrap() == a.snapshot().unwrap(), "member {i}");
        }
        assert!(p.members[1].snapshot().unwrap() != p.members[2].snapshot().unwrap());
        // Stopped at the 4th step overall: every member stops after its current step.
        let mut calls = 0;
        let rep = p
            .optimise(&mut |_| {
                calls += 1;
                calls < 4
            })
            .unwrap();
        assert!(rep.stopped_early && rep.steps < 6, "{rep:?}");
        assert!(calls < 18, "{calls}");
    }
}
