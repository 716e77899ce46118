//! Turning stored observations into network inputs: u8 HWC frames into f32 NCHW tensors in
//! [0, 1], with DrQ's random-shift augmentation (Kostrikov et al. 2020: pad by `pad` pixels
//! replicating the border, crop back at a random offset — done here as one clamped shift
//! per image, without building the padded image).

use candle_core::{Device, Result, Tensor};
use rand::RngExt;
use rand_pcg::Pcg64Mcg;

/// Frames (`h·w·c` bytes each, HWC) as a `[n, c, h, w]` tensor scaled to [0, 1], each
/// shifted by its `(dy, dx)` in `0..=2·pad` (`shifts` empty: no shift).
pub fn images(
    frames: &[&[u8]],
    chw: (usize, usize, usize),
    pad: usize,
    shifts: &[(usize, usize)],
) -> Result<Tensor> {
    let (c, h, w) = chw;
    let mut out = vec![0f32; frames.len() * c * h * w];
    for (i, f) in frames.iter().enumerate() {
        debug_assert_eq!(f.len(), c * h * w);
        let dst = &mut out[i * c * h * w..(i + 1) * c * h * w];
        let (dy, dx) = shifts.get(i).copied().unwrap_or((pad, pad));
        for y in 0..h {
            let sy = (y + dy).saturating_sub(pad).min(h - 1);
            for x in 0..w {
                let sx = (x + dx).saturating_sub(pad).min(w - 1);
                let src = &f[(sy * w + sx) * c..(sy * w + sx + 1) * c];
                for (ch, &v) in src.iter().enumerate() {
                    dst[(ch * h + y) * w + x] = f32::from(v) / 255.0;
                }
            }
        }
    }
    Tensor::from_vec(out, (frames.len(), c, h, w), &Device::Cpu)
}

/// `n` random shifts in `0..=2·pad` (none if `pad` is 0).
pub fn random_shifts(n: usize, pad: usize, rng: &mut Pcg64Mcg) -> Vec<(usize, usize)> {
    if pad == 0 {
        return vec![];
    }
    (0..n)
        .map(|_| (rng.random_range(0..=2 * pad), rng.random_range(0..=2 * pad)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let same = at(&images(&[&f], (1, 3, 3), 2, &[(2, 2)]).unwrap());
        assert_eq!(same, (0..9).map(|v| v as f32 / 255.0).collect::<Vec<_>>());
        // dy = 3, dx = 2: each row reads the row below; the last row repeats.
        let down = at(&images(&[&f], (1, 3, 3), 2, &[(3, 2)]).unwrap());
        let want: Vec<f32> = [3, 4, 5, 6, 7, 8, 6, 7, 8]
            .iter()
            .map(|&v| v as f32 / 255.0)
            .collect();
        assert_eq!(down, want);
        // dx = 0: shift right by 2, the first column repeats.
        let right = at(&images(&[&f], (1, 3, 3), 2, &[(2, 0)]).unwrap());
        let want: Vec<f32> = [0, 0, 0, 3, 3, 3, 6, 6, 6]
            .iter()
            .map(|&v| v as f32 / 255.0)
            .collect();
        assert_eq!(right, want);
    }
}
