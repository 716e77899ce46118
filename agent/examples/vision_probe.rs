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
//!  [--size 64] [--layers 4] [--channels 16] [--features flat|keypoints|both] [--standardize]
//!  [--grey-world] [--gray] [--mask-top ROWS] [--hold-out WEATHER] [--pretrain FRAMES
//!  [--pretrain-steps 4000] [--freeze]]` (the camera's downward
//!  pitch and horizontal field of view, default 18° and 80°; brightness and contrast
//!  jitter; conv layers and their channels; what the head reads: the flattened features
//!  with LayerNorm, a spatial softmax's expected x, y per channel, or both without
//!  LayerNorm; each frame's values mapped to mean 0.5 and standard deviation 0.25; the
//!  learner's grey-world colour gains (`LearnerConfig::grey_world`); every pixel's colour
//!  replaced by its grey; the top rows of every frame set to grey 128; training frames in
//!  the four other weathers, a quarter each, and test frames all in WEATHER; the encoder
//!  first pre-trained as an autoencoder, with the learner's decoder and the summed squared
//!  error of the sigmoid's image, on FRAMES unlabelled frames of random driving on other
//!  roads (10000, 10001, ...), then fine-tuned with the head or, with `--freeze`, kept as
//!  it is while only the head learns)

use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use l2d_agent::LearnerConfig;
use l2d_agent::batch::{View, grey_world as grey_world_gains, images, random_shifts};
use l2d_agent::nets::{EncoderDef, EncoderKind, HeadDef, VarGroup};
use l2d_agent::optim::{Adam, AdamParams};
use l2d_agent::policy::{ActionScale, Policy, RandomPolicy};
use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::{SimConfig, SimVehicle, Weather};
use l2d_vehicle::{EpisodeKind, Vehicle};
use rand::{RngExt, SeedableRng};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const STEPS: u32 = 4000;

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

/// `view` with the tone that maps the frame's mean to 0.5 and its standard deviation to 0.25.
fn std_view(frame: &[u8], view: View) -> View {
    let n = frame.len() as f32;
    let m = frame.iter().map(|&v| f32::from(v)).sum::<f32>() / n / 255.0;
    let var = frame
        .iter()
        .map(|&v| (f32::from(v) / 255.0 - m).powi(2))
        .sum::<f32>()
        / n;
    let gain = 0.25 / var.sqrt().max(1e-3);
    View {
        gain,
        bias: 0.5 - m * gain,
        ..view
    }
}

fn main() -> Result<()> {
    let (mut n, mut shifts, mut sim) = (750usize, "vertical".to_string(), SimConfig::default());
    let mut cam = CameraConfig::default();
    let mut px = 64usize;
    let mut jitter = 0.0f32;
    let mut standardize = false;
    let mut mask_top = 0usize;
    let mut gray = false;
    let mut channels = 16usize;
    let mut hold_out: Option<Weather> = None;
    let mut grey_world = false;
    let (mut layers, mut features) = (4usize, "flat".to_string());
    let (mut pretrain, mut pretrain_steps, mut freeze) = (0usize, 4000u32, false);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().context("missing value");
        match a.as_str() {
            "--frames" => n = val()?.parse()?,
            "--shifts" => shifts = val()?,
            "--weather" => sim.weather = Some(val()?.parse()?),
            "--pitch" => cam.pitch_deg = val()?.parse()?,
            "--hfov" => cam.hfov_deg = val()?.parse()?,
            "--size" => px = val()?.parse()?,
            "--jitter" => jitter = val()?.parse()?,
            "--standardize" => standardize = true,
            "--mask-top" => mask_top = val()?.parse()?,
            "--gray" => gray = true,
            "--channels" => channels = val()?.parse()?,
            "--hold-out" => hold_out = Some(val()?.parse()?),
            "--grey-world" => grey_world = true,
            "--layers" => layers = val()?.parse()?,
            "--features" => features = val()?,
            "--pretrain" => pretrain = val()?.parse()?,
            "--pretrain-steps" => pretrain_steps = val()?.parse()?,
            "--freeze" => freeze = true,
            _ => bail!("unknown argument {a}"),
        }
    }
    if standardize && grey_world {
        bail!("--standardize and --grey-world are alternatives");
    }
    let (pad, horizontal) = match shifts.as_str() {
        "both" => (4, true),
        "vertical" => (4, false),
        "none" => (0, false),
        s => bail!("--shifts is both, vertical or none, not {s}"),
    };
    (cam.width, cam.height) = (px, px);
    let chw = (3, px, px);
    let ctl = ControlConfig::default();
    let mut pol = Policy::Random(RandomPolicy::new(&LearnerConfig::default(), 3));
    let (mut tf, ty, mut ef, ey) = match hold_out {
        None => {
            let mut veh = SimVehicle::new(&sim, &cam, &ctl, 1);
            let (tf, ty) = collect(&mut veh, &mut pol, 0, n)?;
            let (ef, ey) = collect(&mut veh, &mut pol, 5000, 1000)?;
            (tf, ty, ef, ey)
        }
        Some(w) => {
            // training frames in the other weathers (n/4 each, on different roads), test
            // frames in `w` only
            let (mut tf, mut ty) = (vec![], vec![]);
            let others = Weather::ALL.iter().filter(|&&o| o != w);
            for (i, &o) in others.enumerate() {
                let one = SimConfig {
                    weather: Some(o),
                    ..sim.clone()
                };
                let mut veh = SimVehicle::new(&one, &cam, &ctl, 1);
                let (f, y) = collect(&mut veh, &mut pol, 1000 * i as u64, n / 4)?;
                tf.extend(f);
                ty.extend(y);
            }
            let one = SimConfig {
                weather: Some(w),
                ..sim.clone()
            };
            let mut veh = SimVehicle::new(&one, &cam, &ctl, 1);
            let (ef, ey) = collect(&mut veh, &mut pol, 5000, 1000)?;
            (tf, ty, ef, ey)
        }
    };
    for f in tf.iter_mut().chain(ef.iter_mut()) {
        f[..mask_top * chw.2 * chw.0].fill(128);
        if gray {
            for px in f.chunks_mut(3) {
                let m = ((u16::from(px[0]) + u16::from(px[1]) + u16::from(px[2])) / 3) as u8;
                px.fill(m);
            }
        }
    }
    let enc = EncoderDef {
        kind: EncoderKind::Conv {
            chw,
            channels,
            layers,
        },
        layer_norm: features == "flat",
    };
    let size = |n: usize| (0..layers).fold(n, |n, _| l2d_agent::conv::out_dim(n));
    let (fh, fw) = (size(chw.1), size(chw.2));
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
        let sm = candle_nn::ops::softmax_last_dim(&f.reshape((n * channels, fh * fw))?)?;
        Ok(sm.matmul(&grid)?.reshape((n, 2 * channels))?)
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
            "keypoints" => 2 * channels,
            "both" => enc.out_dim() + 2 * channels,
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
    let params = AdamParams {
        lr: 1e-3,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
    };
    if pretrain > 0 {
        // an autoencoder on unlabelled frames of other roads (10000, 10001, ...)
        let mut veh = SimVehicle::new(&sim, &cam, &ctl, 1);
        let (pf, _) = collect(&mut veh, &mut pol, 10_000, pretrain)?;
        let dec = l2d_agent::decoder::DecoderDef::new(chw, channels, layers, enc.out_dim())?;
        let gd = VarGroup::init("decoder", dec.specs(), &mut rng)?;
        let vars = ge.vars.iter().chain(&gd.vars).cloned().collect();
        let mut opt = Adam::new(vars, params);
        for step in 0..pretrain_steps {
            let idx: Vec<usize> = (0..64).map(|_| rng.random_range(0..pf.len())).collect();
            let refs: Vec<&[u8]> = idx.iter().map(|&i| &pf[i][..]).collect();
            let sh = random_shifts(64, pad, horizontal, &mut rng);
            let views = View::zip(64, pad, &sh, &[]);
            let x = images(&refs, chw, pad, &views)?;
            let h = enc.forward(&ge.tracked(), &x)?;
            let l = l2d_agent::vae::sigmoid_sq_error(&dec.logits(&gd.tracked(), &h)?, &x)?
                .mean_all()?;
            if step % 1000 == 0 {
                println!("pretrain step {step}: recon {:.1}", l.to_scalar::<f32>()?);
            }
            opt.step(&l.backward()?, None)?;
        }
    }
    let vars = if freeze {
        gh.vars.clone()
    } else {
        ge.vars.iter().chain(&gh.vars).cloned().collect()
    };
    let mut opt = Adam::new(vars, params);
    // the learner's grey world, then the standardisation
    let tone = |f: &[u8], v: View| {
        let v = if grey_world {
            v.with_channel_gain(grey_world_gains(f))
        } else {
            v
        };
        if standardize { std_view(f, v) } else { v }
    };
    let r2 = |frames: &[Vec<u8>], y: &[[f32; 2]]| -> Result<[f32; 2]> {
        let refs: Vec<&[u8]> = frames.iter().map(|f| &f[..]).collect();
        let views: Vec<View> = refs.iter().map(|f| tone(f, View::plain(0))).collect();
        let x = images(&refs, chw, 0, &views)?;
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
        for (v, f) in views.iter_mut().zip(&refs) {
            *v = tone(f, *v);
        }
        let x = images(&refs, chw, pad, &views)?;
        let y: Vec<f32> = idx.iter().flat_map(|&i| ty[i]).collect();
        let y = Tensor::from_vec(y, (64, 2), &Device::Cpu)?;
        let p = head.forward(&gh.tracked(), &feats(enc.forward(&ge.tracked(), &x)?)?)?;
        let loss = (p - y)?.sqr()?.mean_all()?;
        opt.step(&loss.backward()?, Some(0.005))?;
    }
    Ok(())
}
