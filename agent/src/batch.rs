//! Turning stored observations into network inputs: u8 HWC frames into f32 NCHW tensors in
//! [0, 1], with DrQ's random-shift augmentation (Kostrikov et al. 2020: pad by `pad` pixels
//! replicating the border, crop back at a random offset — done here as one clamped shift
//! per image, without building the padded image) and a per-image tone change (a gain, a
//! gain per colour channel and a bias: the learner's brightness jitter is a gain, its
//! optional grey-world colour constancy the channel gains), all in the one pass that
//! converts the bytes.

use std::mem::MaybeUninit;

use candle_core::{Device, Result, Tensor};
use rand::RngExt;
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

/// `v / 255` for every byte value, computed as `f32::from(v) / 255.0` (the same bits).
const UNIT: [f32; 256] = {
    let mut t = [0.0f32; 256];
    let mut i = 0;
    while i < 256 {
        t[i] = i as f32 / 255.0;
        i += 1;
    }
    t
};

/// The mean each colour channel of a frame has after [`grey_world`]'s gains.
pub const GREY_WORLD_MEAN: f32 = 0.4;

/// How one image of a batch is looked at: where it is cropped and how its tone changes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// The shift `(dy, dx)`, each in `0..=2·pad` (`(pad, pad)`: none).
    pub shift: (usize, usize),
    /// Every value `v / 255` of channel `k` becomes `v / 255 · (gain · channel_gain[k]) +
    /// bias`.
    pub gain: f32,
    /// See `gain`.
    pub bias: f32,
    /// A gain per colour channel (RGB frames only: other channel counts need all three 1),
    /// e.g. [`grey_world`]'s.
    pub channel_gain: [f32; 3],
}

impl View {
    /// No shift and no tone change.
    pub fn plain(pad: usize) -> Self {
        Self {
            shift: (pad, pad),
            gain: 1.0,
            bias: 0.0,
            channel_gain: [1.0; 3],
        }
    }

    /// This view with `channel_gain` set to `g`.
    pub fn with_channel_gain(self, g: [f32; 3]) -> Self {
        Self {
            channel_gain: g,
            ..self
        }
    }

    /// `shifts` (or none, if empty) with `gains` (or 1, if empty), `n` views.
    pub fn zip(n: usize, pad: usize, shifts: &[(usize, usize)], gains: &[f32]) -> Vec<Self> {
        (0..n)
            .map(|i| Self {
                shift: shifts.get(i).copied().unwrap_or((pad, pad)),
                gain: gains.get(i).copied().unwrap_or(1.0),
                bias: 0.0,
                channel_gain: [1.0; 3],
            })
            .collect()
    }
}

/// Grey-world colour constancy: the gain per channel of an RGB frame (`h·w·3` bytes, HWC)
/// that makes each channel's mean over the frame [`GREY_WORLD_MEAN`] (in units of
/// `v / 255`). The light of the scene multiplies every surface's colour channel by
/// channel; these gains undo that, whatever the light's level and tint. A channel that is
/// black throughout gets the gain of a mean of 1/255.
pub fn grey_world(frame: &[u8]) -> [f32; 3] {
    let mut sum = [0u64; 3];
    for px in frame.as_chunks::<3>().0 {
        for k in 0..3 {
            sum[k] += u64::from(px[k]);
        }
    }
    let px = (frame.len() / 3).max(1) as f64;
    sum.map(|s| (f64::from(GREY_WORLD_MEAN) * 255.0 * px / (s as f64).max(px)) as f32)
}

/// Frames (`h·w·c` bytes each, HWC) as a `[n, c, h, w]` tensor scaled to [0, 1], image `i`
/// looked at through `views[i]` (`views` empty: [`View::plain`] for all). A plain view gives
/// exactly `f32::from(v) / 255.0`; a gain `k` (bias 0) exactly that times `k`.
pub fn images(
    frames: &[&[u8]],
    chw: (usize, usize, usize),
    pad: usize,
    views: &[View],
) -> Result<Tensor> {
    let (c, h, w) = chw;
    let len = c * h * w;
    for (i, f) in frames.iter().enumerate() {
        if f.len() != len {
            candle_core::bail!("frame {i} has {} bytes, expected {c}×{h}×{w}", f.len());
        }
    }
    if c != 3 && views.iter().any(|v| v.channel_gain != [1.0; 3]) {
        candle_core::bail!("a gain per colour channel needs RGB frames, not {c} channels");
    }
    let mut out: Vec<f32> = Vec::with_capacity(frames.len() * len);
    let n = frames.len();
    // One image per task, on rayon's pool (frames are independent; the result does not
    // depend on the split).
    let one = |(i, dst): (usize, &mut [MaybeUninit<f32>])| {
        let view = views.get(i).copied().unwrap_or(View::plain(pad));
        image(frames[i], (c, h, w), pad, view, dst);
    };
    let dst = &mut out.spare_capacity_mut()[..n * len];
    if n == 1 {
        one((0, dst));
    } else {
        dst.par_chunks_mut(len).enumerate().for_each(one);
    }
    // SAFETY: every image's `len` values were written above.
    unsafe { out.set_len(n * len) };
    Tensor::from_vec(out, (frames.len(), c, h, w), &Device::Cpu)
}

/// One RGB row (`3·w` bytes) into three plane rows of `w` values, vectorised where the CPU
/// allows (the same bits either way: the division is exact IEEE arithmetic).
fn rgb_row(
    row: &[u8],
    r: &mut [MaybeUninit<f32>],
    g: &mut [MaybeUninit<f32>],
    b: &mut [MaybeUninit<f32>],
) {
    #[inline(always)]
    fn body(
        row: &[u8],
        r: &mut [MaybeUninit<f32>],
        g: &mut [MaybeUninit<f32>],
        b: &mut [MaybeUninit<f32>],
    ) {
        for (((px, r), g), b) in row.as_chunks::<3>().0.iter().zip(r).zip(g).zip(b) {
            r.write(f32::from(px[0]) / 255.0);
            g.write(f32::from(px[1]) / 255.0);
            b.write(f32::from(px[2]) / 255.0);
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
        fn wide(
            row: &[u8],
            r: &mut [MaybeUninit<f32>],
            g: &mut [MaybeUninit<f32>],
            b: &mut [MaybeUninit<f32>],
        ) {
            body(row, r, g, b)
        }
        static WIDE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        if *WIDE.get_or_init(|| {
            is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512bw")
                && is_x86_feature_detected!("avx512vbmi")
        }) {
            // SAFETY: the CPU has the features `wide` is compiled for.
            return unsafe { wide(row, r, g, b) };
        }
    }
    body(row, r, g, b)
}

/// One HWC frame into its CHW `dst`, looked at through `view`.
fn image(
    f: &[u8],
    (c, h, w): (usize, usize, usize),
    pad: usize,
    view: View,
    dst: &mut [MaybeUninit<f32>],
) {
    let (dy, dx) = view.shift;
    let toned = (view.gain, view.bias, view.channel_gain) != (1.0, 0.0, [1.0; 3]);
    // each byte value's result per channel, `v / 255 · (gain · channel_gain) + bias`: one
    // table lookup per value (without AVX-512 a lookup is cheaper than the division it
    // replaces); untoned, that is `UNIT` itself, and no table is built
    let toned_luts: [[f32; 256]; 3];
    let luts: [&[f32; 256]; 3] = if toned {
        toned_luts = view.channel_gain.map(|k| {
            let gain = view.gain * k;
            std::array::from_fn(|v| UNIT[v] * gain + view.bias)
        });
        [&toned_luts[0], &toned_luts[1], &toned_luts[2]]
    } else {
        [&UNIT; 3]
    };
    let plane = h * w;
    let cols: Vec<usize> = (0..w)
        .map(|x| (x + dx).saturating_sub(pad).min(w - 1) * c)
        .collect();
    for y in 0..h {
        let sy = (y + dy).saturating_sub(pad).min(h - 1);
        let row = &f[sy * w * c..(sy + 1) * w * c];
        if c == 3 {
            // the camera's RGB: one pass over the row, three plane rows written together
            let (r, rest) = dst[y * w..].split_at_mut(plane);
            let (g, b) = rest.split_at_mut(plane);
            let (r, g, b) = (&mut r[..w], &mut g[..w], &mut b[..w]);
            if dx == pad && !toned {
                rgb_row(row, r, g, b);
            } else {
                for (((&col, r), g), b) in cols.iter().zip(r).zip(g).zip(b) {
                    let px = &row[col..col + 3];
                    r.write(luts[0][usize::from(px[0])]);
                    g.write(luts[1][usize::from(px[1])]);
                    b.write(luts[2][usize::from(px[2])]);
                }
            }
        } else {
            for ch in 0..c {
                let d = &mut dst[ch * plane + y * w..ch * plane + (y + 1) * w];
                for (d, &col) in d.iter_mut().zip(&cols) {
                    d.write(luts[0][usize::from(row[col + ch])]);
                }
            }
        }
    }
}

/// `n` random shifts `(dy, dx)` in `0..=2·pad` (none if `pad` is 0); without `horizontal`
/// every `dx` is `pad` (no sideways shift). `dx` is drawn either way, so that the random
/// stream, and with it every other draw of a run, does not depend on `horizontal`.
pub fn random_shifts(
    n: usize,
    pad: usize,
    horizontal: bool,
    rng: &mut Pcg64Mcg,
) -> Vec<(usize, usize)> {
    if pad == 0 {
        return vec![];
    }
    (0..n)
        .map(|_| {
            let (dy, dx) = (rng.random_range(0..=2 * pad), rng.random_range(0..=2 * pad));
            (dy, if horizontal { dx } else { pad })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, one value at a time.
    fn reference(f: &[u8], (c, h, w): (usize, usize, usize), pad: usize, v: View) -> Vec<f32> {
        let (dy, dx) = v.shift;
        let mut out = vec![0f32; c * h * w];
        for y in 0..h {
            let sy = (y + dy).saturating_sub(pad).min(h - 1);
            for x in 0..w {
                let sx = (x + dx).saturating_sub(pad).min(w - 1);
                for ch in 0..c {
                    let unit = f32::from(f[(sy * w + sx) * c + ch]) / 255.0;
                    let k = if c == 3 { v.channel_gain[ch] } else { 1.0 };
                    out[(ch * h + y) * w + x] = unit * (v.gain * k) + v.bias;
                }
            }
        }
        out
    }

    #[test]
    fn batches_match_the_definition_bit_for_bit() {
        let mut rng = rand_pcg::Pcg64Mcg::new(7);
        for (c, h, w, pad) in [(3, 9, 37, 0), (3, 9, 37, 2), (1, 5, 6, 1), (2, 4, 19, 3)] {
            for tone in [false, true] {
                let frames: Vec<Vec<u8>> = (0..5)
                    .map(|_| (0..c * h * w).map(|_| rng.random::<u8>()).collect())
                    .collect();
                let refs: Vec<&[u8]> = frames.iter().map(|f| &f[..]).collect();
                let shifts = random_shifts(5, pad, true, &mut rng);
                let mut views = View::zip(5, pad, &shifts, &[]);
                if tone {
                    for v in &mut views {
                        (v.gain, v.bias) =
                            (rng.random_range(0.5..1.5), rng.random_range(-0.2..0.2));
                        if c == 3 {
                            v.channel_gain = [(); 3].map(|_| rng.random_range(0.3..3.0));
                        }
                    }
                }
                let got = images(&refs, (c, h, w), pad, &views).unwrap();
                assert_eq!(got.dims(), &[5, c, h, w]);
                let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                let want: Vec<f32> = frames
                    .iter()
                    .zip(&views)
                    .flat_map(|(f, &v)| reference(f, (c, h, w), pad, v))
                    .collect();
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "{c}x{h}x{w} pad {pad} tone {tone}");
            }
        }
    }

    #[test]
    fn a_gain_is_the_plain_image_times_the_gain_bit_for_bit() {
        // What the learner's brightness jitter relies on: converting with gain k gives the
        // same bits as converting plainly and multiplying by k afterwards.
        let f: Vec<u8> = (0..=255).flat_map(|v| [v, 255 - v, v / 2]).collect();
        let plain = images(&[&f], (3, 16, 16), 0, &[]).unwrap();
        for k in [0.8f32, 0.93, 1.0, 1.17] {
            let v = View {
                gain: k,
                ..View::plain(0)
            };
            let got = images(&[&f], (3, 16, 16), 0, &[v]).unwrap();
            let kt = Tensor::from_vec(vec![k], (1, 1, 1, 1), &Device::Cpu).unwrap();
            let want = plain.broadcast_mul(&kt).unwrap();
            let bits = |t: &Tensor| {
                let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            };
            assert_eq!(bits(&got), bits(&want), "gain {k}");
        }
    }

    #[test]
    fn the_table_is_the_division() {
        for v in 0..=255u8 {
            assert_eq!(
                UNIT[usize::from(v)].to_bits(),
                (f32::from(v) / 255.0).to_bits()
            );
        }
    }

    #[test]
    fn hwc_bytes_become_nchw_in_unit_range() {
        // 2×2 RGB: pixel (x, y) has r = 10·(2y + x), g = 255, b = 0.
        let f: Vec<u8> = (0..4).flat_map(|p| [10 * p as u8, 255, 0]).collect();
        let t = images(&[&f], (3, 2, 2), 0, &[]).unwrap();
        assert_eq!(t.dims(), &[1, 3, 2, 2]);
        let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let r: Vec<f32> = (0..4).map(|p| 10.0 * p as f32 / 255.0).collect();
        assert_eq!(&v[0..4], &r[..]);
        assert!(v[4..8].iter().all(|&g| g == 1.0) && v[8..].iter().all(|&b| b == 0.0));
    }

    #[test]
    fn a_shift_moves_the_image_and_replicates_the_border() {
        // 1 channel would not be RGB; the layout code is the same for any c.
        let f: Vec<u8> = (0..9).collect(); // 3×3, value = 3y + x
        let at = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let same = at(&images(&[&f], (1, 3, 3), 2, &View::zip(1, 2, &[(2, 2)], &[])).unwrap());
        assert_eq!(same, (0..9).map(|v| v as f32 / 255.0).collect::<Vec<_>>());
        // dy = 3, dx = 2: each row reads the row below; the last row repeats.
        let down = at(&images(&[&f], (1, 3, 3), 2, &View::zip(1, 2, &[(3, 2)], &[])).unwrap());
        let want: Vec<f32> = [3, 4, 5, 6, 7, 8, 6, 7, 8]
            .iter()
            .map(|&v| v as f32 / 255.0)
            .collect();
        assert_eq!(down, want);
        // dx = 0: shift right by 2, the first column repeats.
        let right = at(&images(&[&f], (1, 3, 3), 2, &View::zip(1, 2, &[(2, 0)], &[])).unwrap());
        let want: Vec<f32> = [0, 0, 0, 3, 3, 3, 6, 6, 6]
            .iter()
            .map(|&v| v as f32 / 255.0)
            .collect();
        assert_eq!(right, want);
    }

    #[test]
    fn grey_world_gives_every_channel_the_same_mean_whatever_the_light() {
        let mut rng = rand_pcg::Pcg64Mcg::new(11);
        // a scene of random surfaces, and the same scene under a dim reddish light
        let scene: Vec<u8> = (0..3 * 16 * 16)
            .map(|_| rng.random_range(20..=240))
            .collect();
        let light = [0.62f32, 0.47, 0.40];
        let lit: Vec<u8> = scene
            .iter()
            .enumerate()
            .map(|(i, &v)| (f32::from(v) * light[i % 3]).round() as u8)
            .collect();
        let norm = |f: &[u8]| {
            let v = View::plain(0).with_channel_gain(grey_world(f));
            let t = images(&[f], (3, 16, 16), 0, &[v]).unwrap();
            t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        };
        let (a, b) = (norm(&scene), norm(&lit));
        for ch in 0..3 {
            let mean = a[ch * 256..(ch + 1) * 256].iter().sum::<f32>() / 256.0;
            assert!(
                (mean - GREY_WORLD_MEAN).abs() < 1e-4,
                "channel {ch}: {mean}"
            );
        }
        // the light is gone up to the rounding of the dimmed bytes (half a level of ~100)
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(worst < 0.01, "largest difference {worst}");
        // a black frame gets a finite gain
        assert!(grey_world(&[0; 12]).iter().all(|g| g.is_finite()));
    }

    #[test]
    fn a_gain_per_channel_needs_rgb() {
        let v = View::plain(0).with_channel_gain([2.0, 1.0, 1.0]);
        let err = images(&[&[0u8; 4]], (1, 2, 2), 0, &[v]).unwrap_err();
        assert!(err.to_string().contains("RGB"), "{err}");
    }
}
