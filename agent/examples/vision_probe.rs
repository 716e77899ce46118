//! How well can the paper's encoder see the lane pose in a few episodes' frames? Fits the
//! encoder (4 conv, 3×3 stride 2, 16 channels, LayerNorm) and an FC-8 head to the true
//! lateral offset and heading error of `--frames` frames of random driving (the OU
//! exploration noise alone, on training roads 0, 1, ...), with the learner's image shifts,
//! then scores it (R²) on 1,000 frames of other roads (5000, 5001, ...). Supervised, with
//! perfect labels: an upper bound on what the critic's TD signal can teach the encoder from
//! the same frames.
//!
//! `cargo run --release -p l2d-agent --example vision_probe -- [--frames 750]
//!  [--shifts both|vertical|none] [--weather clear] [--pitch DEG] [--hfov DEG] [--jitter J]
//!  [--layers 4] [--features flat|keypoints|both]` (the camera's downward pitch and
//!  horizontal field of view, default 18° and 80°; brightness and contrast jitter; conv
//!  layers; what the head reads: the flattened features with LayerNorm, a spatial softmax's
//!  expected x, y per channel, or both without LayerNorm)

use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use l2d_agent::LearnerConfig;
use l2d_agent::batch::{View, images, random_shifts};
use l2d_agent::nets::{EncoderDef, EncoderKind, HeadDef, VarGroup};
use l2d_agent::optim::{Adam, AdamParams};
use l2d_agent::policy::{ActionScale, Policy, RandomPolicy};
use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::{SimConfig, SimVehicle};
use l2d_vehicle::{EpisodeKind, Vehicle};
use rand::{RngExt, SeedableRng};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const CHW: (usize, usize, usize) = (3, 64, 64);
const STEPS: u32 = 4000;
const CHANNELS: usize = 16;

/// Frames and their labels (lateral offset / 1.5 m, heading error / 0.6 rad).
type Data = (Vec<Vec<u8>>, Vec<[f32; 2]>);

fn collect(veh: &mut SimVehicle, pol: &mut Policy, first_road: u64, n: usize) -> Result<Data> {
    let scale = ActionScale {
        max_setpoint_kmh: ControlConfig::default().max_setpoint_kmh,
    };
    let (mut frames, mut labels) = (vec![], vec![]);
    for episode in first_road.. {
        let mut obs = veh.wait_for_reset(EpisodeKind::Train { episode })?;
        pol.begin_episode();
        loop {
            let step = veh.step(pol.act(&obs, true, &scale)?)?;
            let t = step.truth.context("the simulator reports the lane pose")?;
            frames.push(step.obs.image.data.clone());
            labels.push([t.lateral_offset_m / 1.5, t.heading_error_rad / 0.6]);
            if frames.len() == n {
                return Ok((frames, labels));
            }
            obs = step.obs;
            if step.end.is_some() {
                break;
            }
        }
    }
    unreachable!()
}

fn main() -> Result<()> {
    let (mut n, mut shifts, mut sim) = (750usize, "vertical".to_string(), SimConfig::default());
    let mut cam = CameraConfig::default();
    let mut jitter = 0.0f32;
    let (mut layers, mut features) = (4usize, "flat".to_string());
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().context("missing value");
        match a.as_str() {
            "--frames" => n = val()?.parse()?,
            "--shifts" => shifts = val()?,
            "--weather" => sim.weather = Some(val()?.parse()?),
            "--pitch" => cam.pitch_deg = val()?.parse()?,
            "--hfov" => cam.hfov_deg = val()?.parse()?,
            "--jitter" => jitter = val()?.parse()?,
            "--layers" => layers = val()?.parse()?,
            "--features" => features = val()?,
            _ => bail!("unknown argument {a}"),
        }
    }
    let (pad, horizontal) = match shifts.as_str() {
        "both" => (4, true),
        "vertical" => (4, false),
        "none" => (0, false),
        s => bail!("--shifts is both, vertical or none, not {s}"),
    };
    let ctl = ControlConfig::default();
    let mut veh = SimVehicle::new(&sim, &cam, &ctl, 1);
    let mut pol = Policy::Random(RandomPolicy::new(&LearnerConfig::default(), 3));
    let (tf, ty) = collect(&mut veh, &mut pol, 0, n)?;
    let (ef, ey) = collect(&mut veh, &mut pol, 5000, 1000)?;
    let enc = EncoderDef {
        kind: EncoderKind::Conv {
            chw: CHW,
            channels: CHANNELS,
            layers,
        },
        layer_norm: features == "flat",
    };
    let size = |n: usize| (0..layers).fold(n, |n, _| l2d_agent::conv::out_dim(n));
    let (fh, fw) = (size(CHW.1), size(CHW.2));
    // keypoints: a spatial softmax per channel, then the expected (x, y) in [-1, 1]
    let grid = {
        let mut g = vec![];
        for i in 0..fh * fw {
            let (y, x) = (i / fw, i % fw);
            g.push(2.0 * x as f32 / (fw - 1).max(1) as f32 - 1.0);
            g.push(2.0 * y as f32 / (fh - 1).max(1) as f32 - 1.0);
        }
        Tensor::from_vec(g, (fh * fw, 2), &Device::Cpu)?
    };
    let keypoints = |f: &Tensor| -> Result<Tensor> {
        let n = f.dim(0)?;
        let sm = candle_nn::ops::softmax_last_dim(&f.reshape((n * CHANNELS, fh * fw))?)?;
        Ok(sm.matmul(&grid)?.reshape((n, 2 * CHANNELS))?)
    };
    let feats = |f: Tensor| -> Result<Tensor> {
        Ok(match features.as_str() {
            "keypoints" => keypoints(&f)?,
            "both" => Tensor::cat(&[&f, &keypoints(&f)?], 1)?,
            _ => f,
        })
    };
    let head = HeadDef {
        input: match features.as_str() {
            "keypoints" => 2 * CHANNELS,
            "both" => enc.out_dim() + 2 * CHANNELS,
            "flat" => enc.out_dim(),
            s => bail!("--features is flat, keypoints or both, not {s}"),
        },
        hidden: 8,
        output: 2,
        final_init: 3e-3,
    };
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let ge = VarGroup::init("encoder", enc.specs(), &mut rng)?;
    let gh = VarGroup::init("head", head.specs(), &mut rng)?;
    let vars = ge.vars.iter().chain(&gh.vars).cloned().collect();
    let params = AdamParams {
        lr: 1e-3,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
    };
    let mut opt = Adam::new(vars, params);
    let r2 = |frames: &[Vec<u8>], y: &[[f32; 2]]| -> Result<[f32; 2]> {
        let refs: Vec<&[u8]> = frames.iter().map(|f| &f[..]).collect();
        let x = images(&refs, CHW, 0, &[])?;
        let p = head
            .forward(&gh.detached(), &feats(enc.forward(&ge.detached(), &x)?)?)?
            .to_vec2::<f32>()?;
        Ok([0, 1].map(|k| {
            let m = y.iter().map(|v| v[k]).sum::<f32>() / y.len() as f32;
            let tot: f32 = y.iter().map(|v| (v[k] - m).powi(2)).sum();
            let res: f32 = y.iter().zip(&p).map(|(v, q)| (v[k] - q[k]).powi(2)).sum();
            1.0 - res / tot
        }))
    };
    println!(
        "{} training frames, 1000 test frames, shifts {shifts}, {layers} layers, features {features}",
        tf.len()
    );
    for step in 0..=STEPS {
        if step % 1000 == 0 {
            let (a, b) = (r2(&tf, &ty)?, r2(&ef, &ey)?);
            println!(
                "step {step:4}: R² lateral offset {:.2} (test {:.2}), heading error {:.2} (test {:.2})",
                a[0], b[0], a[1], b[1]
            );
        }
        let idx: Vec<usize> = (0..64).map(|_| rng.random_range(0..tf.len())).collect();
        let refs: Vec<&[u8]> = idx.iter().map(|&i| &tf[i][..]).collect();
        let sh = random_shifts(64, pad, horizontal, &mut rng);
        let mut views = View::zip(64, pad, &sh, &[]);
        if jitter > 0.0 {
            // per frame: contrast 1 ± jitter, brightness ± jitter/2
            let gains: Vec<f32> = (0..64)
                .map(|_| 1.0 + rng.random_range(-jitter..=jitter))
                .collect();
            for (v, k) in views.iter_mut().zip(gains) {
                (v.gain, v.bias) = (k, rng.random_range(-jitter..=jitter) * 0.5);
            }
        }
        let x = images(&refs, CHW, pad, &views)?;
        let y: Vec<f32> = idx.iter().flat_map(|&i| ty[i]).collect();
        let y = Tensor::from_vec(y, (64, 2), &Device::Cpu)?;
        let p = head.forward(&gh.tracked(), &feats(enc.forward(&ge.tracked(), &x)?)?)?;
        let loss = (p - y)?.sqr()?.mean_all()?;
        opt.step(&loss.backward()?, Some(0.005))?;
    }
    Ok(())
}
