//! Exploration noise: the discrete Ornstein-Uhlenbeck process of the paper's equation (1),
//! one independent process per action dimension, and the noise scale's half-life schedule.

use rand::RngExt;
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// `x ← x + θ(μ − x) + σ ε`, `ε ~ N(0, 1)`, per action dimension.
///
/// For 0 < θ < 2 the process is stationary with mean μ and variance σ² / (1 − (1 − θ)²)
/// (0.19 for the paper's θ 0.6, σ 0.4, a standard deviation of 0.44).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OuNoise {
    /// Mean reversion rate θ.
    pub theta: f32,
    /// Mean μ.
    pub mu: f32,
    /// Step standard deviation σ.
    pub sigma: f32,
    /// The current value per dimension.
    pub x: Vec<f32>,
}

impl OuNoise {
    /// A process of `dim` dimensions, started at μ.
    pub fn new(dim: usize, theta: f32, mu: f32, sigma: f32) -> Self {
        Self {
            theta,
            mu,
            sigma,
            x: vec![mu; dim],
        }
    }

    /// Back to μ (at the start of an episode).
    pub fn reset(&mut self) {
        self.x.iter_mut().for_each(|x| *x = self.mu);
    }

    /// Advance one step and return the new value.
    pub fn step(&mut self, rng: &mut Pcg64Mcg) -> &[f32] {
        for x in &mut self.x {
            let e: f32 = rng.sample(StandardNormal);
            *x += self.theta * (self.mu - *x) + self.sigma * e;
        }
        &self.x
    }

    /// The stationary variance σ² / (1 − (1 − θ)²).
    pub fn stationary_variance(&self) -> f32 {
        self.sigma * self.sigma / (1.0 - (1.0 - self.theta).powi(2))
    }
}

/// The noise scale after `episodes` training episodes with the given half-life (in
/// training episodes): `0.5^(episodes / half_life)`, continuous, 1 at the start. A
/// half-life of 0 or less (or infinite) keeps the scale at 1.
pub fn noise_scale(episodes: u64, half_life: f32) -> f32 {
    if half_life.is_finite() && half_life > 0.0 {
        0.5f64.powf(episodes as f64 / f64::from(half_life)) as f32
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ou_has_the_stationary_mean_and_variance_of_the_discrete_process() {
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let mut ou = OuNoise::new(2, 0.6, 0.0, 0.4);
        for _ in 0..100 {
            ou.step(&mut rng);
        }
        let n = 200_000;
        let (mut s, mut s2) = ([0.0f64; 2], [0.0f64; 2]);
        for _ in 0..n {
            let x = ou.step(&mut rng);
            for d in 0..2 {
                s[d] += f64::from(x[d]);
                s2[d] += f64::from(x[d]).powi(2);
            }
        }
        let want = f64::from(ou.stationary_variance());
        assert!((want - 0.16 / 0.84).abs() < 1e-6);
        for d in 0..2 {
            let mean = s[d] / n as f64;
            let var = s2[d] / n as f64 - mean * mean;
            // Autocorrelation 0.4 per step: the effective sample count is about n·0.6/1.4.
            assert!(mean.abs() < 0.005, "dim {d}: mean {mean}");
            assert!(
                (var / want - 1.0).abs() < 0.02,
                "dim {d}: variance {var}, want {want}"
            );
        }
    }

    #[test]
    fn ou_reverts_to_mu_and_reset_returns_there() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut ou = OuNoise::new(1, 0.6, 0.5, 0.0);
        ou.x[0] = 2.0;
        ou.step(&mut rng);
        assert!((ou.x[0] - (2.0 + 0.6 * (0.5 - 2.0))).abs() < 1e-6);
        ou.reset();
        assert_eq!(ou.x, vec![0.5]);
    }

    #[test]
    fn noise_scale_halves_every_half_life() {
        assert_eq!(noise_scale(0, 250.0), 1.0);
        assert!((noise_scale(250, 250.0) - 0.5).abs() < 1e-7);
        assert!((noise_scale(500, 250.0) - 0.25).abs() < 1e-7);
        assert!((noise_scale(125, 250.0) - 0.5f32.sqrt()).abs() < 1e-6);
        assert_eq!(noise_scale(1000, 0.0), 1.0);
    }
}
