//! `l2d vae show`: what a run's VAE keeps. It loads the VAE a run saved in its checkpoint
//! folder and writes a PNG grid of camera frames of the run's test route next to their
//! reconstructions (decoded latent means), enlarged for a person to look at: each row is a
//! place along the route, each pair of columns the car at the lane centre, then shifted
//! left and right in the lane and turned, original left, reconstruction right.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use l2d_agent::runfolder::CONFIG_FILE;
use l2d_agent::vae::Vae;
use l2d_agent::workflow::VAE_WEIGHTS_FILE;
use l2d_vehicle::sim::Routes;
use l2d_vehicle::{EpisodeKind, Image};

use crate::config::Config;

/// `l2d vae ...`
#[derive(Debug, Args)]
pub struct VaeArgs {
    #[command(subcommand)]
    pub command: VaeCommand,
}

/// The VAE's subcommands.
#[derive(Debug, Subcommand)]
pub enum VaeCommand {
    /// Write originals and reconstructions of the run's test route side by side to a PNG.
    Show(ShowArgs),
}

/// `l2d vae show`
#[derive(Debug, Args)]
pub struct ShowArgs {
    /// The run folder (trained with `--state vae`).
    #[arg(long, value_name = "DIR")]
    pub run: PathBuf,
    /// The PNG file to write.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Places along the test route (rows).
    #[arg(long, default_value_t = 6)]
    pub rows: usize,
    /// Enlarge every frame this many times (nearest neighbour).
    #[arg(long, default_value_t = 4)]
    pub scale: usize,
}

/// The lateral offsets (metres right of the lane centre) and heading errors (radians) of
/// the columns.
const POSES: [(f32, f32); 3] = [(0.0, 0.0), (-0.6, -0.15), (0.6, 0.15)];
/// Gap between frames, pixels (before nothing: after scaling).
const GAP: usize = 6;

/// Run `l2d vae show`.
pub fn run(args: &VaeArgs) -> Result<()> {
    match &args.command {
        VaeCommand::Show(s) => show(s),
    }
}

/// The run's config and VAE.
pub fn load(run: &Path) -> Result<(Config, Vae)> {
    let cfg_path = run.join(CONFIG_FILE);
    if !cfg_path.exists() {
        bail!("{} holds no run: {} is missing", run.display(), CONFIG_FILE);
    }
    let cfg = Config::load(Some(&cfg_path), &[])?;
    let weights = run.join("checkpoint").join(VAE_WEIGHTS_FILE);
    if !weights.exists() {
        bail!(
            "{} is missing: the run has no VAE (it ran with agent.state = {}; train with --state vae)",
            weights.display(),
            cfg.agent.state.name()
        );
    }
    let mut vae = Vae::new(&cfg.vae, (3, cfg.camera.height, cfg.camera.width), cfg.seed)?;
    vae.load_weights(&weights)?;
    Ok((cfg, vae))
}

/// Frames of the run's test route: `rows` places, each at every pose of [`POSES`].
pub fn route_frames(cfg: &Config, rows: usize) -> Vec<Image> {
    let mut routes = Routes::new(&cfg.sim, cfg.seed);
    let len = cfg.sim.test_route_length_m;
    let mut out = vec![];
    for r in 0..rows {
        let s = len * (r as f32 + 0.5) / rows as f32;
        let mut world = routes.world(EpisodeKind::Test { start_m: s }, &cfg.camera);
        for &(lat, head) in &POSES {
            world.place(s, lat, head);
            let mut img = Image::new(cfg.camera.width, cfg.camera.height);
            world.render(&mut img);
            out.push(img);
        }
    }
    out
}

/// The grid: per row, `(original, reconstruction)` pairs, each frame scaled by `scale`.
pub fn grid(pairs: &[(Image, Image)], per_row: usize, scale: usize) -> Image {
    let (w, h) = (pairs[0].0.width * scale, pairs[0].0.height * scale);
    let rows = pairs.len().div_ceil(per_row);
    let width = per_row * (2 * w + 3 * GAP) + GAP;
    let height = rows * (h + GAP) + GAP;
    let mut out = Image::new(width, height);
    out.data.fill(255);
    let mut blit = |img: &Image, x0: usize, y0: usize| {
        let big = img.upscaled(scale);
        for y in 0..big.height {
            let src = &big.data[y * big.width * 3..(y + 1) * big.width * 3];
            let d = ((y0 + y) * width + x0) * 3;
            out.data[d..d + src.len()].copy_from_slice(src);
        }
    };
    for (i, (orig, rec)) in pairs.iter().enumerate() {
        let (r, c) = (i / per_row, i % per_row);
        let x = GAP + c * (2 * w + 3 * GAP);
        let y = GAP + r * (h + GAP);
        blit(orig, x, y);
        blit(rec, x + w + GAP, y);
    }
    out
}

fn show(args: &ShowArgs) -> Result<()> {
    if args.rows == 0 || args.rows > 50 {
        return Err(crate::usage(format!(
            "invalid --rows {}: expected 1 to 50",
            args.rows
        )));
    }
    if args.scale == 0 || args.scale > 16 {
        return Err(crate::usage(format!(
            "invalid --scale {}: expected 1 to 16",
            args.scale
        )));
    }
    let (cfg, vae) = load(&args.run)?;
    let frames = route_frames(&cfg, args.rows);
    let refs: Vec<&[u8]> = frames.iter().map(|f| f.data.as_slice()).collect();
    let recs = vae.reconstruct_frames(&refs)?;
    let pairs: Vec<(Image, Image)> = frames
        .iter()
        .zip(recs)
        .map(|(f, r)| {
            (
                f.clone(),
                Image {
                    width: f.width,
                    height: f.height,
                    data: r,
                },
            )
        })
        .collect();
    let img = grid(&pairs, POSES.len(), args.scale);
    img.save_png(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let err: f64 = frames
        .iter()
        .zip(&pairs)
        .map(|(f, (_, r))| {
            f.data
                .iter()
                .zip(&r.data)
                .map(|(&a, &b)| (f64::from(a) - f64::from(b)).powi(2))
                .sum::<f64>()
                / f.data.len() as f64
        })
        .sum::<f64>()
        / frames.len() as f64;
    eprintln!(
        "l2d: wrote {} ({}x{}: {} frames of the test route of seed {} beside their reconstructions; RMS error {:.1} of 255)",
        args.out.display(),
        img.width,
        img.height,
        frames.len(),
        cfg.seed,
        err.sqrt()
    );
    Ok(())
}
