//! An image decoder that mirrors the conv encoder: linear `input → channels·h·w` of the
//! encoder's last layer, ReLU, reshaped, then one transposed convolution (3×3, stride 2, with
//! the [`mirror_padding`] that gives back each encoder layer's input size) per encoder layer,
//! ReLU after all but the last, which has the image's channels. Its output is logits; a
//! sigmoid makes them an image in [0, 1] (fused with the loss in [`sigmoid_sq_error`]).
//!
//! Used by the VAE and by the pixel learner's auxiliary reconstruction loss.
//!
//! [`sigmoid_sq_error`]: crate::vae::sigmoid_sq_error

use anyhow::{Result, ensure};
use candle_core::Tensor;

use crate::conv::{Order, Spec, conv_transpose3x3s2_with, mirror_padding, out_dim};
use crate::nets::{Init, ParamSpec, linear};

/// The decoder's layout.
#[derive(Clone, Debug, PartialEq)]
pub struct DecoderDef {
    /// The image it produces, channels, height and width.
    pub chw: (usize, usize, usize),
    /// Channels of every hidden layer (the encoder's).
    pub channels: usize,
    /// Transposed conv layers (the encoder's conv layers).
    pub layers: usize,
    /// Size of the code it decodes.
    pub input: usize,
    /// Spatial size of each encoder layer's input, first layer first.
    sizes: Vec<(usize, usize)>,
}

impl DecoderDef {
    /// The decoder of `input` values into `c×h×w` images mirroring `layers` conv layers of
    /// `channels` channels.
    pub fn new(
        chw: (usize, usize, usize),
        channels: usize,
        layers: usize,
        input: usize,
    ) -> Result<Self> {
        ensure!(
            layers > 0 && channels > 0 && input > 0,
            "the decoder needs a layer, a channel and an input"
        );
        let (_, mut h, mut w) = chw;
        let mut sizes = vec![];
        for l in 0..layers {
            ensure!(
                h >= 3 && w >= 3,
                "a {}×{}×{} image is too small for {layers} conv layers: layer {l} gets {h}×{w}",
                chw.0,
                chw.1,
                chw.2
            );
            sizes.push((h, w));
            (h, w) = (out_dim(h), out_dim(w));
        }
        Ok(Self {
            chw,
            channels,
            layers,
            input,
            sizes,
        })
    }

    /// The spatial size of the encoder's output (the decoder's first feature map).
    fn bottom(&self) -> (usize, usize) {
        let (h, w) = self.sizes[self.layers - 1];
        (out_dim(h), out_dim(w))
    }

    /// Parameters, in the order [`DecoderDef::logits`] reads them: `dec_fc.weight`,
    /// `dec_fc.bias`, then `deconv{l}.weight` (`[channels, c_out, 3, 3]`) and
    /// `deconv{l}.bias`. PyTorch's default initialisation (for the transposed convolutions
    /// fan-in from `c_out · 9`, as its ConvTranspose2d).
    pub fn specs(&self) -> Vec<ParamSpec> {
        let (h, w) = self.bottom();
        let feat = self.channels * h * w;
        let p = |name: String, shape: Vec<usize>, bound: f32| ParamSpec {
            name,
            shape,
            init: Init::Uniform(bound),
        };
        let b = 1.0 / (self.input as f32).sqrt();
        let mut s = vec![
            p("dec_fc.weight".into(), vec![feat, self.input], b),
            p("dec_fc.bias".into(), vec![feat], b),
        ];
        for l in 0..self.layers {
            let cout = if l + 1 == self.layers {
                self.chw.0
            } else {
                self.channels
            };
            let b = 1.0 / ((cout * 9) as f32).sqrt();
            s.push(p(
                format!("deconv{l}.weight"),
                vec![self.channels, cout, 3, 3],
                b,
            ));
            s.push(p(format!("deconv{l}.bias"), vec![cout], b));
        }
        s
    }

    /// Logits `[n, c, h, w]` of the codes `z` `[n, input]`, parameters `p` in
    /// [`DecoderDef::specs`] order.
    pub fn logits(&self, p: &[Tensor], z: &Tensor) -> candle_core::Result<Tensor> {
        let n = z.dim(0)?;
        let (h4, w4) = self.bottom();
        let mut x = linear(z, &p[0], &p[1])?
            .relu()?
            .reshape((n, self.channels, h4, w4))?;
        for l in 0..self.layers {
            let (h, w) = self.sizes[self.layers - 1 - l];
            let last = l + 1 == self.layers;
            let spec = Spec {
                input: if l == 0 { Order::Nchw } else { Order::Nhwc },
                output: if last { Order::Nchw } else { Order::Nhwc },
                relu: !last,
            };
            let (w_, b_) = (&p[2 + 2 * l], &p[3 + 2 * l]);
            x = conv_transpose3x3s2_with(&x, w_, b_, mirror_padding(h, w), spec)?;
        }
        Ok(x)
    }
}
