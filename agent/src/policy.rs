//! The policies the agent thread can drive with: the learned DDPG policy and the paper's two
//! baselines, the zero policy (straight ahead at a constant speed) and the random policy
//! (exploration noise alone). A policy maps an [`Observation`] to an [`Action`] and, for
//! exact undo, can be snapshotted and restored.

use anyhow::Result;
use l2d_vehicle::{Action, Observation};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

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

/// The random policy: discrete Ornstein-Uhlenbeck noise on both normalised actions,
/// `x += θ(μ − x) + σ ε`, reset to μ at each episode start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RandomPolicy {
    theta: f32,
    sigma: f32,
    x: [f32; 2],
    rng: Pcg64Mcg,
}

impl RandomPolicy {
    /// A random policy with the given OU parameters (μ = 0) and seed.
    pub fn new(theta: f32, sigma: f32, seed: u64) -> Self {
        Self {
            theta,
            sigma,
            x: [0.0; 2],
            rng: Pcg64Mcg::seed_from_u64(seed),
        }
    }

    /// Reset the process to its mean.
    pub fn begin_episode(&mut self) {
        self.x = [0.0; 2];
    }

    /// The next normalised action.
    pub fn act(&mut self) -> [f32; 2] {
        for x in &mut self.x {
            let e: f32 = StandardNormal.sample(&mut self.rng);
            *x += self.theta * (0.0 - *x) + self.sigma * e;
        }
        self.x.map(|x| x.clamp(-1.0, 1.0))
    }
}

/// A policy of any kind, with the state an undo restores.
#[derive(Clone, Debug)]
pub enum Policy {
    /// Steering 0 at a constant speed.
    Zero(ZeroPolicy),
    /// Noise alone.
    Random(RandomPolicy),
}

/// An exact copy of a policy's state.
#[derive(Clone, Debug)]
pub struct PolicySnapshot(Policy);

impl Policy {
    /// Called when an episode starts.
    pub fn begin_episode(&mut self) {
        match self {
            Policy::Zero(_) => {}
            Policy::Random(p) => p.begin_episode(),
        }
    }

    /// The action for `obs`; `explore` adds exploration noise (training episodes).
    pub fn act(
        &mut self,
        _obs: &Observation,
        _explore: bool,
        scale: &ActionScale,
    ) -> Result<Action> {
        Ok(match self {
            Policy::Zero(p) => p.act(),
            Policy::Random(p) => scale.to_action(&p.act()),
        })
    }

    /// The exploration noise scale (1 for the random policy, 0 for the zero policy).
    pub fn noise_scale(&self) -> f32 {
        match self {
            Policy::Zero(_) => 0.0,
            Policy::Random(_) => 1.0,
        }
    }

    /// Whether training episodes are still pure exploration (never optimised).
    pub fn exploring(&self) -> bool {
        true
    }

    /// An exact copy of the state, for undo.
    pub fn snapshot(&self) -> Result<PolicySnapshot> {
        Ok(PolicySnapshot(self.clone()))
    }

    /// Go back to a snapshot.
    pub fn restore(&mut self, s: &PolicySnapshot) -> Result<()> {
        *self = s.0.clone();
        Ok(())
    }
}
