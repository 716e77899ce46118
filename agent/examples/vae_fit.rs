//! How well the VAE of the VAE state fits simulator frames, for choosing its settings:
//! trains a [`Vae`] on frames of the first metres of `--roads` training roads (random lateral
//! offsets and headings, as the paper's random exploration episodes see them) and reports the
//! reconstruction error on frames of the test route, and writes them beside their
//! reconstructions.
//!
//! `cargo run --release -p l2d-agent --example vae_fit -- [--steps 2000] [--lr 0.001]
//! [--beta 1] [--latent 32] [--frames 500] [--roads 5] [--out /tmp/vae_fit.png]`

use anyhow::{Context, Result};
use l2d_agent::vae::{FrameStore, Vae, VaeConfig};
use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::sim::{Routes, SimConfig};
use l2d_vehicle::{EpisodeKind, Image};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn arg<T: std::str::FromStr>(name: &str, default: T) -> Result<T> {
    let args: Vec<String> = std::env::args().collect();
    match args.iter().position(|a| a == name) {
        Some(i) => args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .with_context(|| format!("{name} needs a value")),
        None => Ok(default),
    }
}

fn main() -> Result<()> {
    let steps: u32 = arg("--steps", 2000)?;
    let cfg = VaeConfig {
        lr: arg("--lr", 1e-3)?,
        kl_weight: arg("--beta", 1.0)?,
        latent: arg("--latent", 32)?,
        ..VaeConfig::default()
    };
    let n: usize = arg("--frames", 500)?;
    let roads: u64 = arg("--roads", 5)?;
    let out: String = arg("--out", "/tmp/vae_fit.png".to_string())?;
    let (sim, cam) = (SimConfig::default(), CameraConfig::default());
    let mut routes = Routes::new(&sim, 1);
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let mut store = FrameStore::new(n, 3 * cam.width * cam.height, 2);
    let mut img = Image::new(cam.width, cam.height);
    for k in 0..n {
        let mut world = routes.world(
            EpisodeKind::Train {
                episode: k as u64 % roads,
            },
            &cam,
        );
        world.place(
            rng.random_range(0.0..15.0),
            rng.random_range(-0.7..0.7),
            rng.random_range(-0.3..0.3),
        );
        world.render(&mut img);
        store.begin_episode();
        store.push(
            (&img.data, &[0.0, 0.0]),
            [0.0; 2],
            0.0,
            (&img.data, &[0.0, 0.0]),
            true,
        );
    }
    let mut test = vec![];
    for s in [20.0, 60.0, 100.0, 140.0, 180.0, 220.0] {
        let mut world = routes.world(EpisodeKind::Test { start_m: s }, &cam);
        for (lat, head) in [(0.0, 0.0), (-0.6, -0.15), (0.6, 0.15)] {
            world.place(s, lat, head);
            let mut f = Image::new(cam.width, cam.height);
            world.render(&mut f);
            test.push(f);
        }
    }
    let refs: Vec<&[u8]> = test.iter().map(|f| f.data.as_slice()).collect();
    let rms = |vae: &Vae| -> Result<f64> {
        let r = vae.reconstruct_frames(&refs)?;
        let se: f64 = r
            .iter()
            .zip(&refs)
            .flat_map(|(a, b)| a.iter().zip(b.iter()))
            .map(|(&a, &b)| (f64::from(a) - f64::from(b)).powi(2))
            .sum();
        Ok((se / (refs.len() * refs[0].len()) as f64).sqrt())
    };
    let mut vae = Vae::new(&cfg, (3, cam.height, cam.width), 1)?;
    let started = std::time::Instant::now();
    let mut done = 0;
    while done < steps {
        let k = (steps - done).min(250);
        let rep = vae.train(&store, k, &mut |_, _| true)?;
        done += k;
        println!(
            "{done} steps ({:.0} s): loss {:.1} (L2 {:.1}, KL {:.1}); test RMS {:.1} of 255",
            started.elapsed().as_secs_f64(),
            rep.loss,
            rep.recon,
            rep.kl,
            rms(&vae)?
        );
    }
    let r = vae.reconstruct_frames(&refs)?;
    let (w, h, s) = (cam.width, cam.height, 3);
    let mut grid = Image::new(6 * w * s, 6 * h * s);
    for (i, (f, rec)) in test.iter().zip(r).enumerate() {
        let rec = Image {
            width: w,
            height: h,
            data: rec,
        };
        for (j, im) in [f.upscaled(s), rec.upscaled(s)].iter().enumerate() {
            let (x0, y0) = (((i % 3) * 2 + j) * w * s, (i / 3) * h * s);
            for y in 0..h * s {
                let d = ((y0 + y) * grid.width + x0) * 3;
                grid.data[d..d + w * s * 3]
                    .copy_from_slice(&im.data[y * w * s * 3..(y + 1) * w * s * 3]);
            }
        }
    }
    grid.save_png(&out)?;
    println!("wrote {out}");
    Ok(())
}
