//! The VAE state representation of the paper's section III-A: a variational autoencoder whose
//! encoder is the paper's encoder and whose latent mean, with the measured speed and steering,
//! is the state DDPG learns from. This module owns the network, its loss, its training on a
//! store of camera frames, and its weights file; [`crate::policy::VaePolicy`] drives it.
//!
//! # Network
//! - Encoder: the paper's 4 convolutions (3×3, stride 2, no padding, 16 channels, ReLU; one
//!   fused [`conv_stack`] op), flattened (16·3·3 = 144 features at 64×64), then two linear
//!   heads to the latent mean μ and log-variance log σ² (`latent` each, 32 by default).
//! - Decoder, the same size mirrored: linear `latent → 144`, ReLU, reshaped to 16×3×3, then 4
//!   transposed convolutions (3×3, stride 2, [`conv_transpose3x3s2`] with the
//!   [`mirror_padding`] that gives back each encoder layer's input size), ReLU after the first
//!   three, a sigmoid after the last (3 channels), so a reconstruction is an image in [0, 1]
//!   of the input's size.
//!
//! # Loss (Kingma & Welling; the paper: "a KL loss and a L2 reconstruction loss")
//! Per frame, `L = Σ_pixels (x̂ − x)² + β · KL(N(μ, σ²) ‖ N(0, I))` with
//! `KL = −½ Σ_latent (1 + log σ² − μ² − σ²)`, averaged over the batch; `x` in [0, 1], all
//! 3·h·w values summed (12,288 at 64×64). With β = 1 this is the negative ELBO of a
//! Gaussian decoder of variance ½ up to a constant; the default β ([`VaeConfig::kl_weight`])
//! is 0.1, which lets the latent keep more of the pixels (the road edge, the bend) — with
//! β = 1 and few steps the decoder gave the same mean road for every frame — while the KL
//! still keeps the code compact and centred. The sample is the reparameterised
//! `z = μ + σ ⊙ ε`, `ε ~ N(0, I)` from the VAE's own seeded generator. The reconstruction
//! term is one fused op over the decoder's logits (`recon`).
//!
//! # Training and freezing
//! The VAE learns online from the frames of the first `train_episodes` (5, as in the paper)
//! training episodes, which are pure exploration (no actor, the learner's exploration
//! policy): after each of them, `optimise_steps` Adam steps on batches drawn uniformly from
//! every frame stored so far. Then it is frozen for the rest of the run: DDPG's replay holds
//! latent means, and a VAE that kept changing would leave every stored latent stale (the
//! critic would learn on codes the encoder no longer produces) and move the actor's input
//! under it; re-encoding stored frames at every batch would cost the conv encoder per
//! sample again, which is what the VAE state is there to save. The paper's real car drove
//! one road whose look the 5 random episodes cover; see the README for how well this
//! transfers between the simulator's roads.

pub mod policy;
mod recon;

pub use recon::sigmoid_sq_error;

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, ensure};
use candle_core::{D, Device, Tensor};
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::batch;
use crate::conv::{conv_stack, out_dim};
use crate::decoder::DecoderDef;
use crate::nets::{Init, ParamSpec, VarGroup, linear};
use crate::optim::{Adam, AdamParams, AdamState};
use crate::slots::SlotVec;

/// Settings of the VAE state (`agent.state = "vae"`) and of the DDPG learner that reads its
/// latent. The learner's other settings are the `learner` section's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VaeConfig {
    /// Size of the latent code (μ and log σ² each).
    pub latent: usize,
    /// The first this many training episodes are pure exploration and their frames train the
    /// VAE, which is then frozen (paper: 5). At least 1; the learner's
    /// `exploration_episodes` is raised to this if smaller.
    pub train_episodes: u32,
    /// Adam steps on the VAE after each of those episodes (default 1,200: 6,000 in all, about
    /// 30 ms each on one core at 64×64). Why: with 400 (2,000 in all) the decoder still gave
    /// the mean road for every frame; see `kl_weight`.
    pub optimise_steps: u32,
    /// Frames per VAE step.
    pub batch_size: usize,
    /// Adam learning rate of the VAE (default 0.002).
    pub lr: f64,
    /// β, the weight of the KL term against the summed squared error (1: the ELBO; default
    /// 0.1, a β-VAE with β < 1 that keeps more detail). Measured with `cargo run --release -p
    /// l2d-agent --example vae_fit` (frames of 5 training roads, test-route frames): β 1, lr
    /// 0.001, 2,000 steps gave RMS 18.9 of 255 and the same blurred mean road for every
    /// frame; β 0.1, lr 0.002, 6,000 steps gave RMS 16.2 and draws the left road edge line
    /// where it is (not yet the dashed centre line).
    pub kl_weight: f32,
    /// Most frames kept from the VAE's training episodes (12 KB each at 64×64; 5 episodes at
    /// the default time limit need at most 9,005); transitions beyond are dropped, for the
    /// VAE and DDPG alike, with a warning.
    pub max_frames: usize,
    /// The latent DDPG's actor learning rate (`null`: `learner.actor_lr`).
    pub actor_lr: Option<f64>,
    /// The latent DDPG's critic learning rate (`null`: `learner.critic_lr`).
    pub critic_lr: Option<f64>,
    /// Hidden layers of the MLP the latent DDPG puts before its heads (`null`:
    /// `learner.mlp_encoder`, by default none: the heads read latent ‖ speed ‖ steering).
    pub mlp_encoder: Option<Vec<usize>>,
    /// Hidden units of the latent DDPG's heads (default 8, the paper's; `null`:
    /// `learner.hidden`, 64). The pixel learner's 64 were measured on its conv features, not
    /// on the latent; with 8 the VAE's figures in the README stand as measured.
    pub hidden: Option<usize>,
    /// LayerNorm on the latent DDPG's encoder output (`null`: `learner.layer_norm`).
    pub layer_norm: Option<bool>,
    /// Optimisation steps of the latent DDPG after each training episode (`null`:
    /// `learner.optimise_steps`).
    pub ddpg_optimise_steps: Option<u32>,
    /// The latent DDPG's discount factor (default 0.9, the paper's; `null`:
    /// `learner.gamma`, 0.98). Why not the pixel learner's 0.98: on the VAE's latent it was
    /// worse. `l2d run --state vae --tasks "train*10,test"`, seeds 1–5: with 0.98 one seed
    /// drove the route clean (125.0, 3.7, clean, 27.8, 3.5 m per disengagement), with 0.9 two
    /// (clean, 7.1, 16.7, 6.9, clean); in `l2d eval` (seeds 1–3, up to 30 episodes) 0.98
    /// solved seed 1 after 12 episodes and left seed 2 at 2.4 m per disengagement after 30,
    /// 0.9 solved seed 1 after 10 and left seed 2 at 13.2.
    pub gamma: Option<f32>,
    /// The latent DDPG's actor update interval (default 1, DDPG's; `null`:
    /// `learner.policy_delay`, 2). Kept at 1 for the same reason as `hidden`.
    pub policy_delay: Option<u32>,
}

impl Default for VaeConfig {
    fn default() -> Self {
        Self {
            latent: 32,
            train_episodes: 5,
            optimise_steps: 1200,
            batch_size: 64,
            lr: 2e-3,
            kl_weight: 0.1,
            max_frames: 20_000,
            actor_lr: None,
            critic_lr: None,
            mlp_encoder: None,
            hidden: Some(8),
            layer_norm: None,
            ddpg_optimise_steps: None,
            gamma: Some(0.9),
            policy_delay: Some(1),
        }
    }
}

impl VaeConfig {
    /// The learner settings of the DDPG that reads the latent: `base` with this section's
    /// overrides, and at least `train_episodes` exploration episodes.
    pub fn learner_config(&self, base: &crate::LearnerConfig) -> crate::LearnerConfig {
        let mut c = base.clone();
        if let Some(v) = self.actor_lr {
            c.actor_lr = v;
        }
        if let Some(v) = self.critic_lr {
            c.critic_lr = v;
        }
        if let Some(v) = &self.mlp_encoder {
            c.mlp_encoder = v.clone();
        }
        if let Some(v) = self.hidden {
            c.hidden = v;
        }
        if let Some(v) = self.layer_norm {
            c.layer_norm = v;
        }
        if let Some(v) = self.ddpg_optimise_steps {
            c.optimise_steps = v;
        }
        if let Some(v) = self.gamma {
            c.gamma = v;
        }
        if let Some(v) = self.policy_delay {
            c.policy_delay = v;
        }
        c.exploration_episodes = c.exploration_episodes.max(self.train_episodes);
        c
    }
}

/// `KL(N(μ, σ²) ‖ N(0, I))` per row: `−½ Σ (1 + log σ² − μ² − σ²)`, `[n]` for `[n, latent]`.
pub fn kl_divergence(mu: &Tensor, logvar: &Tensor) -> candle_core::Result<Tensor> {
    let inner = ((logvar + 1.0)? - mu.sqr()?)?.sub(&logvar.exp()?)?;
    inner.sum(D::Minus1)?.affine(-0.5, 0.0)
}

/// The VAE's loss terms, means over the batch.
#[derive(Clone, Debug)]
pub struct VaeLoss {
    /// `mean(recon + β · kl)`, a scalar tensor (backward from it).
    pub loss: Tensor,
    /// Mean summed squared error per frame.
    pub recon: f32,
    /// Mean KL per frame.
    pub kl: f32,
}

/// The loss of reconstructions `x_hat` of `x` (both `[n, c, h, w]`) with posterior `mu`,
/// `logvar` (`[n, latent]`) and KL weight `beta` (see the module documentation).
pub fn vae_loss(
    x: &Tensor,
    x_hat: &Tensor,
    mu: &Tensor,
    logvar: &Tensor,
    beta: f32,
) -> Result<VaeLoss> {
    let recon = (x_hat - x)?.sqr()?.flatten_from(1)?.sum(1)?;
    loss_of(recon, mu, logvar, beta)
}

/// The loss from the per-frame reconstruction errors `recon` `[n]`.
fn loss_of(recon: Tensor, mu: &Tensor, logvar: &Tensor, beta: f32) -> Result<VaeLoss> {
    let kl = kl_divergence(mu, logvar)?;
    let loss = (&recon + kl.affine(f64::from(beta), 0.0)?)?.mean_all()?;
    Ok(VaeLoss {
        loss,
        recon: recon.mean_all()?.to_scalar::<f32>()?,
        kl: kl.mean_all()?.to_scalar::<f32>()?,
    })
}

/// What one round of VAE training did (means over its steps).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VaeReport {
    /// Steps done.
    pub steps: u32,
    /// Frames the batches were drawn from.
    pub frames: usize,
    /// Mean loss per frame.
    pub loss: f32,
    /// Mean summed squared error per frame.
    pub recon: f32,
    /// Mean KL per frame.
    pub kl: f32,
}

/// Everything a [`Vae`] is, to go back to exactly: weights, Adam state, generator, steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VaeSnapshot {
    values: Vec<Vec<f32>>,
    opt: AdamState,
    rng: Pcg64Mcg,
    steps: u64,
}

/// The VAE: network, optimiser and the generator of its samples and batches.
pub struct Vae {
    chw: (usize, usize, usize),
    latent: usize,
    /// The decoder (from the latent).
    decoder: DecoderDef,
    params: VarGroup,
    opt: Adam,
    rng: Pcg64Mcg,
    steps: u64,
    batch_size: usize,
    kl_weight: f32,
}

const LAYERS: usize = 4;
const CH: usize = 16;

impl Vae {
    /// A fresh VAE for `c×h×w` frames, all randomness from `seed`.
    pub fn new(cfg: &VaeConfig, chw: (usize, usize, usize), seed: u64) -> Result<Self> {
        ensure!(cfg.latent > 0, "vae.latent must be at least 1");
        ensure!(cfg.batch_size > 0, "vae.batch_size must be at least 1");
        let (c, mut h, mut w) = chw;
        ensure!(
            c > 0 && c <= CH,
            "the VAE reads 1 to {CH} channels, not {c}"
        );
        for l in 0..LAYERS {
            ensure!(
                h >= 3 && w >= 3,
                "a {c}×{}×{} frame is too small for the VAE's {LAYERS} conv layers: layer {l} gets {h}×{w}",
                chw.1,
                chw.2
            );
            (h, w) = (out_dim(h), out_dim(w));
        }
        let feat = CH * h * w;
        let mut specs = vec![];
        let p = |name: String, shape: Vec<usize>, bound: f32| ParamSpec {
            name,
            shape,
            init: Init::Uniform(bound),
        };
        let mut cin = c;
        for l in 0..LAYERS {
            let b = 1.0 / ((cin * 9) as f32).sqrt();
            specs.push(p(format!("conv{l}.weight"), vec![CH, cin, 3, 3], b));
            specs.push(p(format!("conv{l}.bias"), vec![CH], b));
            cin = CH;
        }
        let lin = |specs: &mut Vec<ParamSpec>, name: &str, i: usize, o: usize| {
            let b = 1.0 / (i as f32).sqrt();
            specs.push(p(format!("{name}.weight"), vec![o, i], b));
            specs.push(p(format!("{name}.bias"), vec![o], b));
        };
        lin(&mut specs, "mu", feat, cfg.latent);
        lin(&mut specs, "logvar", feat, cfg.latent);
        let decoder = DecoderDef::new(chw, CH, LAYERS, cfg.latent)?;
        specs.extend(decoder.specs());
        let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x5641_455f_494e_4954);
        let params = VarGroup::init("vae", specs, &mut rng)?;
        let opt = Adam::new(
            params.vars.clone(),
            AdamParams {
                lr: cfg.lr,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
            },
        );
        Ok(Self {
            chw,
            latent: cfg.latent,
            decoder,
            params,
            opt,
            rng,
            steps: 0,
            batch_size: cfg.batch_size,
            kl_weight: cfg.kl_weight,
        })
    }

    /// The frame shape it reads, `(c, h, w)`.
    pub fn chw(&self) -> (usize, usize, usize) {
        self.chw
    }

    /// The latent size.
    pub fn latent(&self) -> usize {
        self.latent
    }

    /// Adam steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Trainable parameters.
    pub fn parameter_count(&self) -> usize {
        self.params.vars.iter().map(|v| v.elem_count()).sum()
    }

    /// `(μ, log σ²)`, each `[n, latent]`, of frames `x` `[n, c, h, w]` in [0, 1].
    pub fn encode(&self, p: &[Tensor], x: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let layers: Vec<(&Tensor, &Tensor)> =
            (0..LAYERS).map(|l| (&p[2 * l], &p[2 * l + 1])).collect();
        let f = conv_stack(x, &layers)?;
        let k = 2 * LAYERS;
        Ok((
            linear(&f, &p[k], &p[k + 1])?,
            linear(&f, &p[k + 2], &p[k + 3])?,
        ))
    }

    /// Reconstructions `[n, c, h, w]` in [0, 1] of latent codes `z` `[n, latent]`.
    pub fn decode(&self, p: &[Tensor], z: &Tensor) -> candle_core::Result<Tensor> {
        candle_nn::ops::sigmoid(&self.decode_logits(p, z)?)
    }

    /// The decoder before its final sigmoid: logits `[n, c, h, w]` of latent codes `z`.
    fn decode_logits(&self, p: &[Tensor], z: &Tensor) -> candle_core::Result<Tensor> {
        self.decoder.logits(&p[2 * LAYERS + 4..], z)
    }

    /// The latent means of `frames` (u8 HWC, as the camera sends them), one `Vec` per frame.
    pub fn encode_frames(&self, frames: &[&[u8]]) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(frames.len());
        let p = self.params.detached();
        for chunk in frames.chunks(256) {
            let x = batch::images(chunk, self.chw, 0, &[])?;
            let (mu, _) = self.encode(&p, &x)?;
            out.extend(mu.to_vec2::<f32>()?);
        }
        Ok(out)
    }

    /// The reconstructions (decoded latent means) of `frames`, as u8 HWC frames.
    pub fn reconstruct_frames(&self, frames: &[&[u8]]) -> Result<Vec<Vec<u8>>> {
        let p = self.params.detached();
        let x = batch::images(frames, self.chw, 0, &[])?;
        let (mu, _) = self.encode(&p, &x)?;
        let y = self.decode(&p, &mu)?.permute((0, 2, 3, 1))?.contiguous()?;
        let v = y.flatten_from(1)?.to_vec2::<f32>()?;
        Ok(v.into_iter()
            .map(|f| {
                f.into_iter()
                    .map(|x| (x * 255.0).round().clamp(0.0, 255.0) as u8)
                    .collect()
            })
            .collect())
    }

    /// The loss of a batch of frames `x` `[n, c, h, w]` with posterior samples drawn from the
    /// VAE's generator, on parameters `p` (tracked for training).
    fn batch_loss(&mut self, p: &[Tensor], x: &Tensor) -> Result<VaeLoss> {
        let (mu, logvar) = self.encode(p, x)?;
        let n = x.dim(0)?;
        let eps: Vec<f32> = (0..n * self.latent)
            .map(|_| self.rng.sample::<f32, _>(StandardNormal))
            .collect();
        let eps = Tensor::from_vec(eps, (n, self.latent), &Device::Cpu)?;
        let z = (&mu + logvar.affine(0.5, 0.0)?.exp()?.mul(&eps)?)?;
        // the same value as `vae_loss(x, &self.decode(p, &z)?, ...)`, fused (see `recon`)
        let recon = sigmoid_sq_error(&self.decode_logits(p, &z)?, x)?;
        loss_of(recon, &mu, &logvar, self.kl_weight)
    }

    /// One Adam step on `frames` (u8 HWC).
    pub fn train_step(&mut self, frames: &[&[u8]]) -> Result<VaeLoss> {
        let x = batch::images(frames, self.chw, 0, &[])?;
        let p = self.params.tracked();
        let l = self.batch_loss(&p, &x)?;
        let grads = l.loss.backward()?;
        self.opt.step(&grads, None)?;
        self.steps += 1;
        Ok(l)
    }

    /// `steps` Adam steps on batches drawn uniformly (with replacement) from `store`,
    /// reporting each step's loss to `progress` (which returns false to stop early).
    pub fn train(
        &mut self,
        store: &FrameStore,
        steps: u32,
        progress: &mut dyn FnMut(u32, &VaeLoss) -> bool,
    ) -> Result<VaeReport> {
        let mut rep = VaeReport {
            frames: store.len(),
            ..VaeReport::default()
        };
        if store.is_empty() {
            return Ok(rep);
        }
        let (mut loss, mut recon, mut kl) = (0.0f64, 0.0f64, 0.0f64);
        for k in 1..=steps {
            let idx: Vec<usize> = (0..self.batch_size)
                .map(|_| self.rng.random_range(0..store.len()))
                .collect();
            let frames: Vec<&[u8]> = idx.iter().map(|&i| store.frame(i)).collect();
            let l = self.train_step(&frames)?;
            rep.steps = k;
            loss += f64::from(l.loss.to_scalar::<f32>()?);
            recon += f64::from(l.recon);
            kl += f64::from(l.kl);
            if !progress(k, &l) {
                break;
            }
        }
        let n = f64::from(rep.steps.max(1));
        rep.loss = (loss / n) as f32;
        rep.recon = (recon / n) as f32;
        rep.kl = (kl / n) as f32;
        Ok(rep)
    }

    /// Everything, exactly.
    pub fn snapshot(&self) -> Result<VaeSnapshot> {
        Ok(VaeSnapshot {
            values: self.params.values()?,
            opt: self.opt.state().clone(),
            rng: self.rng.clone(),
            steps: self.steps,
        })
    }

    /// Go back to a snapshot of a VAE of the same shape.
    pub fn restore(&mut self, s: &VaeSnapshot) -> Result<()> {
        ensure!(
            s.values.len() == self.params.specs.len()
                && self
                    .params
                    .specs
                    .iter()
                    .zip(&s.values)
                    .all(|(p, v)| p.len() == v.len()),
            "the VAE snapshot does not fit this VAE (another latent size or frame size?)"
        );
        self.opt.set_state(&s.opt)?;
        self.params.set_values(&s.values)?;
        self.rng = s.rng.clone();
        self.steps = s.steps;
        Ok(())
    }

    /// Write the weights to `path` as safetensors, named `vae.conv0.weight`, `vae.mu.bias`,
    /// `vae.deconv3.weight`, ...
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        let m: HashMap<String, Tensor> = self
            .params
            .specs
            .iter()
            .zip(&self.params.vars)
            .map(|(p, v)| (format!("vae.{}", p.name), v.as_tensor().detach()))
            .collect();
        candle_core::safetensors::save(&m, path)
            .with_context(|| format!("writing the VAE weights to {}", path.display()))
    }

    /// Read the weights from a file written by [`Vae::save_weights`].
    pub fn load_weights(&mut self, path: &Path) -> Result<()> {
        let mut file = candle_core::safetensors::load(path, &Device::Cpu)
            .with_context(|| format!("reading the VAE weights from {}", path.display()))?;
        let mut values = vec![];
        for p in &self.params.specs {
            let name = format!("vae.{}", p.name);
            let t = file
                .remove(&name)
                .with_context(|| format!("{}: no tensor {name}", path.display()))?;
            ensure!(
                t.dims() == p.shape.as_slice(),
                "{}: {name} has shape {:?}, this VAE needs {:?} (another latent or frame size?)",
                path.display(),
                t.dims(),
                p.shape
            );
            values.push(t.flatten_all()?.to_vec1::<f32>()?);
        }
        self.params.set_values(&values)
    }
}

/// One stored transition of an exploration episode, by frame index.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredTransition {
    /// The observation's frame.
    pub obs: u32,
    /// The next observation's frame.
    pub next: u32,
    /// The normalised action applied.
    pub action: [f32; 2],
    /// The reward.
    pub reward: f32,
    /// Whether `next` is terminal.
    pub done: bool,
}

/// The frames of the VAE's training episodes and their transitions (which DDPG gets once
/// the VAE is frozen). Each frame is stored once (an episode of `n` steps stores `n + 1`),
/// in copy-on-write chunks, so an undo snapshot of the store costs a pointer table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameStore {
    frames: SlotVec<u8>,
    scalars: SlotVec<f32>,
    len: usize,
    transitions: Vec<StoredTransition>,
    /// The newest frame, while an episode can continue from it.
    last: Option<u32>,
    /// Transitions whose frames did not fit (`max_frames`).
    dropped: usize,
}

impl FrameStore {
    /// An empty store for up to `capacity` frames of `frame_len` bytes with `scalars` scalars.
    pub fn new(capacity: usize, frame_len: usize, scalars: usize) -> Self {
        Self {
            frames: SlotVec::new(capacity, frame_len),
            scalars: SlotVec::new(capacity, scalars),
            len: 0,
            transitions: vec![],
            last: None,
            dropped: 0,
        }
    }

    /// Frames stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no frame is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Frame `i` (u8 HWC).
    pub fn frame(&self, i: usize) -> &[u8] {
        self.frames.get(i)
    }

    /// The scalars of frame `i`.
    pub fn scalars(&self, i: usize) -> &[f32] {
        self.scalars.get(i)
    }

    /// The transitions, in the order they were stored.
    pub fn transitions(&self) -> &[StoredTransition] {
        &self.transitions
    }

    /// Whether `frame` and `scalars` fit: false when the store is full.
    pub fn has_room(&self, extra: usize) -> bool {
        self.len + extra <= self.frames.capacity()
    }

    /// A new episode starts: the next transition starts a new chain.
    pub fn begin_episode(&mut self) {
        self.last = None;
    }

    fn push_frame(&mut self, frame: &[u8], scalars: &[f32]) -> u32 {
        let i = self.len;
        self.frames.set(i, frame);
        self.scalars.set(i, scalars);
        self.len += 1;
        i as u32
    }

    /// Store `obs —action→ next`; returns false (and stores nothing) when the frames do not
    /// fit.
    pub fn push(
        &mut self,
        obs: (&[u8], &[f32]),
        action: [f32; 2],
        reward: f32,
        next: (&[u8], &[f32]),
        done: bool,
    ) -> bool {
        let cont = self.last.filter(|&i| {
            self.frames.get(i as usize) == obs.0 && self.scalars.get(i as usize) == obs.1
        });
        if !self.has_room(1 + usize::from(cont.is_none())) {
            self.dropped += 1;
            self.last = None;
            return false;
        }
        let o = match cont {
            Some(i) => i,
            None => self.push_frame(obs.0, obs.1),
        };
        let n = self.push_frame(next.0, next.1);
        self.transitions.push(StoredTransition {
            obs: o,
            next: n,
            action,
            reward,
            done,
        });
        self.last = (!done).then_some(n);
        true
    }

    /// Transitions that did not fit.
    pub fn dropped(&self) -> usize {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32], n: usize) -> Tensor {
        Tensor::from_slice(v, (n, v.len() / n), &Device::Cpu).unwrap()
    }

    #[test]
    fn kl_of_a_standard_normal_posterior_is_zero_and_positive_otherwise() {
        let zero = kl_divergence(&t(&[0.0; 8], 2), &t(&[0.0; 8], 2)).unwrap();
        assert_eq!(zero.to_vec1::<f32>().unwrap(), vec![0.0, 0.0]);
        // μ = 1, σ² = 1 in one dimension: ½ μ² = 0.5.
        let k = kl_divergence(&t(&[1.0, 0.0], 1), &t(&[0.0, 0.0], 1)).unwrap();
        assert!((k.to_vec1::<f32>().unwrap()[0] - 0.5).abs() < 1e-6);
        // μ = 0, log σ² = ln 2: ½ (σ² − 1 − log σ²) = ½ (1 − ln 2).
        let l2 = 2f32.ln();
        let k = kl_divergence(&t(&[0.0], 1), &t(&[l2], 1)).unwrap();
        assert!((k.to_vec1::<f32>().unwrap()[0] - 0.5 * (1.0 - l2)).abs() < 1e-6);
    }

    #[test]
    fn the_loss_sums_squared_error_and_weights_the_kl() {
        let x = Tensor::zeros((2, 3, 2, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        let x_hat = (x.ones_like().unwrap() * 0.5).unwrap();
        let mu = t(&[1.0, 0.0, 1.0, 0.0], 2);
        let lv = mu.zeros_like().unwrap();
        let l = vae_loss(&x, &x_hat, &mu, &lv, 2.0).unwrap();
        assert!((l.recon - 12.0 * 0.25).abs() < 1e-6, "{}", l.recon);
        assert!((l.kl - 0.5).abs() < 1e-6);
        let total = l.loss.to_scalar::<f32>().unwrap();
        assert!((total - (3.0 + 2.0 * 0.5)).abs() < 1e-5, "{total}");
    }

    #[test]
    fn the_latent_ddpg_takes_the_overrides_and_the_learner_otherwise() {
        let base = crate::LearnerConfig::default();
        let c = VaeConfig::default().learner_config(&base);
        assert_eq!((c.gamma, base.gamma), (0.9, 0.98));
        assert_eq!((c.hidden, base.hidden), (8, 64));
        assert_eq!((c.policy_delay, base.policy_delay), (1, 2));
        assert_eq!(c.exploration_episodes, 5);
        assert_eq!(c.optimise_steps, base.optimise_steps);
        let c = VaeConfig {
            gamma: None,
            hidden: None,
            policy_delay: None,
            ddpg_optimise_steps: Some(7),
            ..VaeConfig::default()
        }
        .learner_config(&base);
        assert_eq!((c.gamma, c.optimise_steps), (0.98, 7));
        assert_eq!((c.hidden, c.policy_delay), (64, 2));
    }

    fn small() -> VaeConfig {
        VaeConfig {
            latent: 4,
            batch_size: 8,
            lr: 3e-3,
            ..VaeConfig::default()
        }
    }

    #[test]
    fn decoding_gives_back_the_frame_size() {
        for (h, w) in [(64, 64), (33, 40), (31, 48)] {
            let vae = Vae::new(&small(), (3, h, w), 1).unwrap();
            let f = vec![100u8; 3 * h * w];
            let r = vae.reconstruct_frames(&[&f, &f]).unwrap();
            assert_eq!(r.len(), 2);
            assert_eq!(r[0].len(), 3 * h * w, "{h}×{w}");
            let z = vae.encode_frames(&[&f]).unwrap();
            assert_eq!(z[0].len(), 4);
        }
        assert!(Vae::new(&small(), (3, 16, 16), 1).is_err());
    }

    #[test]
    fn reconstruction_of_a_constant_image_improves_with_training() {
        let (h, w) = (32, 32);
        let mut vae = Vae::new(&small(), (3, h, w), 7).unwrap();
        let frame: Vec<u8> = (0..h * w).flat_map(|_| [200u8, 60, 30]).collect();
        let mut store = FrameStore::new(16, frame.len(), 2);
        store.push(
            (&frame, &[0.0, 0.0]),
            [0.0; 2],
            1.0,
            (&frame, &[0.1, 0.0]),
            false,
        );
        let err = |vae: &Vae| -> f32 {
            let r = vae.reconstruct_frames(&[&frame]).unwrap();
            r[0].iter()
                .zip(&frame)
                .map(|(&a, &b)| (f32::from(a) - f32::from(b)).powi(2))
                .sum::<f32>()
                / frame.len() as f32
        };
        let before = err(&vae);
        let rep = vae.train(&store, 150, &mut |_, _| true).unwrap();
        let after = err(&vae);
        assert_eq!(rep.steps, 150);
        assert!(
            after < before / 10.0,
            "mean squared error {before} → {after}"
        );
    }

    #[test]
    fn snapshot_restore_continues_bit_identically() {
        let (h, w) = (32, 32);
        let mut vae = Vae::new(&small(), (3, h, w), 3).unwrap();
        let frames: Vec<Vec<u8>> = (0..4u8).map(|k| vec![k * 50; 3 * h * w]).collect();
        let mut store = FrameStore::new(16, 3 * h * w, 2);
        for f in frames.windows(2) {
            store.push(
                (&f[0], &[0.0, 0.0]),
                [0.0; 2],
                1.0,
                (&f[1], &[0.0, 0.0]),
                false,
            );
        }
        assert_eq!(store.len(), 4, "a chain stores each frame once");
        vae.train(&store, 3, &mut |_, _| true).unwrap();
        let snap = vae.snapshot().unwrap();
        let a = vae.train(&store, 4, &mut |_, _| true).unwrap();
        let wa = vae.snapshot().unwrap();
        vae.restore(&snap).unwrap();
        let b = vae.train(&store, 4, &mut |_, _| true).unwrap();
        assert_eq!(a, b);
        assert_eq!(wa, vae.snapshot().unwrap());
        let json = serde_json::to_string(&snap).unwrap();
        let back: VaeSnapshot = serde_json::from_str(&json).unwrap();
        assert_eq!(back, snap);
    }

    #[test]
    fn weights_round_trip_through_safetensors() {
        let dir = std::env::temp_dir().join(format!("l2d-vae-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("vae.safetensors");
        let a = Vae::new(&small(), (3, 32, 32), 1).unwrap();
        a.save_weights(&path).unwrap();
        let mut b = Vae::new(&small(), (3, 32, 32), 2).unwrap();
        b.load_weights(&path).unwrap();
        let f = vec![77u8; 3 * 32 * 32];
        assert_eq!(
            a.reconstruct_frames(&[&f]).unwrap(),
            b.reconstruct_frames(&[&f]).unwrap()
        );
        let mut c = Vae::new(
            &VaeConfig {
                latent: 5,
                ..small()
            },
            (3, 32, 32),
            2,
        )
        .unwrap();
        let e = format!("{:#}", c.load_weights(&path).unwrap_err());
        assert!(e.contains("vae.mu.weight") && e.contains("shape"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_full_store_drops_transitions_and_breaks_the_chain() {
        let mut s = FrameStore::new(3, 2, 1);
        assert!(s.push((&[1, 1], &[0.0]), [0.0; 2], 1.0, (&[2, 2], &[0.0]), false));
        assert!(s.push((&[2, 2], &[0.0]), [0.0; 2], 1.0, (&[3, 3], &[0.0]), false));
        assert!(!s.push((&[3, 3], &[0.0]), [0.0; 2], 1.0, (&[4, 4], &[0.0]), false));
        assert_eq!((s.len(), s.transitions().len(), s.dropped()), (3, 2, 1));
        assert_eq!(s.transitions()[1].obs, 1);
    }
}
