//! The learner's networks (the paper's section IV), as parameter layouts and forward
//! functions over plain tensors, so that the same code runs the online networks (candle
//! [`Var`]s, which record gradients) and the target networks (constant tensors).
//!
//! - [`EncoderDef`]: the paper's 4 conv layers (3×3, stride 2, 16 channels, ReLU, no
//!   padding) over an NCHW image in [0, 1], flattened; or, for vector observations, an MLP
//!   (Linear + ReLU per layer; no layer means the observation itself). Optionally a
//!   LayerNorm (with gain and bias) on the flattened features.
//! - [`HeadDef`]: input → FC `hidden` → ReLU → output (the actor adds a tanh).
//!
//! Initialisation is PyTorch's default (uniform ±1/√fan_in for weights and biases) except
//! the heads' output layers, uniform ±`final_init` as in Lillicrap et al., drawn from the
//! learner's seeded generator on the host.

use anyhow::{Result, bail};
use candle_core::{D, Device, Tensor, Var};
use rand::RngExt;
use rand_pcg::Pcg64Mcg;

use crate::conv::conv_stack;
use crate::kernels;

/// How a parameter starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Uniform in ±bound.
    Uniform(f32),
    /// Every element this value.
    Const(f32),
}

/// A named parameter tensor of a network.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSpec {
    /// Name within its network (`conv0.weight`, `fc1.bias`, ...).
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Initialisation.
    pub init: Init,
}

impl ParamSpec {
    fn new(name: String, shape: Vec<usize>, init: Init) -> Self {
        Self { name, shape, init }
    }

    /// Elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether the parameter has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Draw initial values.
    pub fn init_values(&self, rng: &mut Pcg64Mcg) -> Vec<f32> {
        match self.init {
            Init::Const(c) => vec![c; self.len()],
            Init::Uniform(b) => (0..self.len()).map(|_| rng.random_range(-b..=b)).collect(),
        }
    }
}

fn linear_specs(prefix: &str, input: usize, output: usize, bound: Option<f32>) -> [ParamSpec; 2] {
    let b = bound.unwrap_or(1.0 / (input as f32).sqrt());
    [
        ParamSpec::new(
            format!("{prefix}.weight"),
            vec![output, input],
            Init::Uniform(b),
        ),
        ParamSpec::new(format!("{prefix}.bias"), vec![output], Init::Uniform(b)),
    ]
}

/// `x·wᵀ + b` for `x` `[n, in]`, `w` `[out, in]`, `b` `[out]`.
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    x.matmul(&w.t()?)?.broadcast_add(b)
}

/// LayerNorm over the last dimension with gain `g` and bias `b` (ε = 1e-5).
pub fn layer_norm(x: &Tensor, g: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    let xn = xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?;
    xn.broadcast_mul(g)?.broadcast_add(b)
}

/// What the encoder reads.
#[derive(Clone, Debug, PartialEq)]
pub enum EncoderKind {
    /// Conv layers over a `c×h×w` image.
    Conv {
        /// Image channels, height, width.
        chw: (usize, usize, usize),
        /// Output channels of every layer.
        channels: usize,
        /// Number of layers.
        layers: usize,
    },
    /// An MLP over a vector of `input` values.
    Mlp {
        /// Input size.
        input: usize,
        /// Hidden layer sizes (may be empty).
        hidden: Vec<usize>,
    },
}

/// The shared encoder.
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderDef {
    /// Its input and layers.
    pub kind: EncoderKind,
    /// A LayerNorm on the output features.
    pub layer_norm: bool,
}

impl EncoderDef {
    /// The spatial size after each conv layer, or an error naming the layer that would be
    /// empty.
    fn conv_sizes(chw: (usize, usize, usize), layers: usize) -> Result<Vec<(usize, usize)>> {
        let (_, mut h, mut w) = chw;
        let mut out = vec![];
        for l in 0..layers {
            if h < 3 || w < 3 {
                bail!(
                    "a {}×{}×{} image is too small for {layers} conv layers (3×3, stride 2): \
                     layer {l} gets {h}×{w}",
                    chw.0,
                    chw.1,
                    chw.2
                );
            }
            h = (h - 3) / 2 + 1;
            w = (w - 3) / 2 + 1;
            out.push((h, w));
        }
        Ok(out)
    }

    /// Check that the layout works for its input.
    pub fn validate(&self) -> Result<()> {
        if let EncoderKind::Conv {
            chw,
            layers,
            channels,
        } = &self.kind
        {
            if *layers == 0 || *channels == 0 {
                bail!("the conv encoder needs at least one layer and one channel");
            }
            Self::conv_sizes(*chw, *layers)?;
        }
        Ok(())
    }

    /// Output features (before any scalars are appended).
    pub fn out_dim(&self) -> usize {
        match &self.kind {
            EncoderKind::Conv {
                chw,
                channels,
                layers,
            } => {
                let (h, w) = *Self::conv_sizes(*chw, *layers).unwrap().last().unwrap();
                channels * h * w
            }
            EncoderKind::Mlp { input, hidden } => hidden.last().copied().unwrap_or(*input),
        }
    }

    /// Parameters, in the order [`EncoderDef::forward`] reads them.
    pub fn specs(&self) -> Vec<ParamSpec> {
        let mut s = vec![];
        match &self.kind {
            EncoderKind::Conv {
                chw,
                channels,
                layers,
            } => {
                let mut cin = chw.0;
                for l in 0..*layers {
                    let b = 1.0 / ((cin * 9) as f32).sqrt();
                    s.push(ParamSpec::new(
                        format!("conv{l}.weight"),
                        vec![*channels, cin, 3, 3],
                        Init::Uniform(b),
                    ));
                    s.push(ParamSpec::new(
                        format!("conv{l}.bias"),
                        vec![*channels],
                        Init::Uniform(b),
                    ));
                    cin = *channels;
                }
            }
            EncoderKind::Mlp { input, hidden } => {
                let mut i = *input;
                for (l, &h) in hidden.iter().enumerate() {
                    s.extend(linear_specs(&format!("fc{l}"), i, h, None));
                    i = h;
                }
            }
        }
        if self.layer_norm {
            let n = self.out_dim();
            s.push(ParamSpec::new(
                "ln.weight".into(),
                vec![n],
                Init::Const(1.0),
            ));
            s.push(ParamSpec::new("ln.bias".into(), vec![n], Init::Const(0.0)));
        }
        s
    }

    /// Features `[n, out_dim]` of `x` (`[n, c, h, w]` in [0, 1] or `[n, input]`).
    pub fn forward(&self, p: &[Tensor], x: &Tensor) -> candle_core::Result<Tensor> {
        let mut k = 0;
        let mut x = x.clone();
        match &self.kind {
            EncoderKind::Conv { layers, .. } => {
                // One fused op for all layers (conv → ReLU each, flattened): see crate::conv.
                let pairs: Vec<(&Tensor, &Tensor)> =
                    (0..*layers).map(|l| (&p[2 * l], &p[2 * l + 1])).collect();
                x = conv_stack(&x, &pairs)?;
                k = 2 * layers;
            }
            EncoderKind::Mlp { hidden, .. } => {
                for _ in hidden {
                    x = linear(&x, &p[k], &p[k + 1])?.relu()?;
                    k += 2;
                }
            }
        }
        if self.layer_norm {
            x = layer_norm(&x, &p[k], &p[k + 1])?;
        }
        Ok(x)
    }
}

/// A head: input → FC `hidden` → ReLU → `output`.
#[derive(Clone, Debug, PartialEq)]
pub struct HeadDef {
    /// Input size.
    pub input: usize,
    /// Hidden units.
    pub hidden: usize,
    /// Outputs.
    pub output: usize,
    /// Bound of the uniform initialisation of the output layer.
    pub final_init: f32,
}

impl HeadDef {
    /// Parameters, in the order [`HeadDef::forward`] reads them.
    pub fn specs(&self) -> Vec<ParamSpec> {
        let mut s = linear_specs("fc0", self.input, self.hidden, None).to_vec();
        s.extend(linear_specs(
            "fc1",
            self.hidden,
            self.output,
            Some(self.final_init),
        ));
        s
    }

    /// The head's output `[n, output]` for `x` `[n, input]`.
    pub fn forward(&self, p: &[Tensor], x: &Tensor) -> candle_core::Result<Tensor> {
        let h = linear(x, &p[0], &p[1])?.relu()?;
        linear(&h, &p[2], &p[3])
    }
}

/// A network's parameters as trainable variables.
#[derive(Clone, Debug)]
pub struct VarGroup {
    /// The network's name (`encoder`, `actor`, `critic0`, ...).
    pub name: String,
    /// Parameter layouts.
    pub specs: Vec<ParamSpec>,
    /// The variables, in `specs` order.
    pub vars: Vec<Var>,
}

impl VarGroup {
    /// Fresh variables drawn from `rng`.
    pub fn init(name: &str, specs: Vec<ParamSpec>, rng: &mut Pcg64Mcg) -> Result<Self> {
        let vars = specs
            .iter()
            .map(|s| Var::from_vec(s.init_values(rng), s.shape.clone(), &Device::Cpu))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self {
            name: name.into(),
            specs,
            vars,
        })
    }

    /// The variables as tensors that record gradients.
    pub fn tracked(&self) -> Vec<Tensor> {
        self.vars.iter().map(|v| v.as_tensor().clone()).collect()
    }

    /// The variables as tensors that do not (for inference, and for a critic evaluated in
    /// the actor's loss).
    pub fn detached(&self) -> Vec<Tensor> {
        self.vars.iter().map(|v| v.as_tensor().detach()).collect()
    }

    /// The values, flattened, in `specs` order.
    pub fn values(&self) -> Result<Vec<Vec<f32>>> {
        Ok(self
            .vars
            .iter()
            .map(|v| v.as_tensor().flatten_all()?.to_vec1::<f32>())
            .collect::<candle_core::Result<_>>()?)
    }

    /// Overwrite the values (in `specs` order).
    pub fn set_values(&self, values: &[Vec<f32>]) -> Result<()> {
        for (v, x) in self.vars.iter().zip(values) {
            v.set(&Tensor::from_slice(x, v.shape(), &Device::Cpu)?)?;
        }
        Ok(())
    }
}

/// A target network: constant tensors (no gradient, never shared with the online network),
/// soft-updated in place.
#[derive(Debug)]
pub struct TargetGroup {
    /// The values as tensors, in the online group's `specs` order.
    pub tensors: Vec<Tensor>,
}

impl TargetGroup {
    /// A copy (never shared storage) of `online`.
    pub fn copy_of(online: &VarGroup) -> Result<Self> {
        let tensors = online
            .vars
            .iter()
            .map(|v| v.as_tensor().detach().copy())
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { tensors })
    }

    /// Target tensors shaped like `online`'s parameters holding `values`.
    pub fn from_values(online: &VarGroup, values: &[Vec<f32>]) -> Result<Self> {
        let tensors = online
            .specs
            .iter()
            .zip(values)
            .map(|(s, v)| Tensor::from_slice(v, s.shape.clone(), &Device::Cpu))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { tensors })
    }

    /// The values, flattened, in `specs` order.
    pub fn values(&self) -> Result<Vec<Vec<f32>>> {
        Ok(self
            .tensors
            .iter()
            .map(|t| t.flatten_all()?.to_vec1::<f32>())
            .collect::<candle_core::Result<_>>()?)
    }

    /// `target ← target + τ·(online − target)`, in place.
    pub fn soft_update(&mut self, online: &VarGroup, tau: f32) -> Result<()> {
        let on: Vec<Tensor> = online.vars.iter().map(|v| v.as_tensor().clone()).collect();
        kernels::soft_update(&self.tensors, &on, tau)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;
    use rand::SeedableRng;

    fn paper_encoder(chw: (usize, usize, usize)) -> EncoderDef {
        EncoderDef {
            kind: EncoderKind::Conv {
                chw,
                channels: 16,
                layers: 4,
            },
            layer_norm: false,
        }
    }

    #[test]
    fn the_paper_encoder_has_the_expected_shapes() {
        assert_eq!(paper_encoder((3, 64, 64)).out_dim(), 16 * 3 * 3);
        assert_eq!(paper_encoder((3, 96, 128)).out_dim(), 16 * 5 * 7);
        assert!(paper_encoder((3, 16, 16)).validate().is_err());
        let e = paper_encoder((3, 32, 32));
        let mut rng = Pcg64Mcg::seed_from_u64(0);
        let g = VarGroup::init("encoder", e.specs(), &mut rng).unwrap();
        let x = Tensor::zeros((5, 3, 32, 32), DType::F32, &Device::Cpu).unwrap();
        let y = e.forward(&g.tracked(), &x).unwrap();
        assert_eq!(y.dims(), &[5, 16]);
    }

    #[test]
    fn layer_norm_standardises_features() {
        let x = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 6.0], (1, 4), &Device::Cpu).unwrap();
        let g = Tensor::ones(4, DType::F32, &Device::Cpu).unwrap();
        let b = Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap();
        let y = layer_norm(&x, &g, &b)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let mean: f32 = y.iter().sum::<f32>() / 4.0;
        let var: f32 = y.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 4.0;
        assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-4, "{y:?}");
    }

    #[test]
    fn a_target_copy_does_not_share_storage_and_soft_updates_move_by_tau() {
        let h = HeadDef {
            input: 3,
            hidden: 4,
            output: 1,
            final_init: 3e-3,
        };
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let on = VarGroup::init("critic", h.specs(), &mut rng).unwrap();
        let mut t = TargetGroup::copy_of(&on).unwrap();
        let before = t.values().unwrap();
        let moved: Vec<Vec<f32>> = before
            .iter()
            .map(|v| v.iter().map(|x| x + 1.0).collect())
            .collect();
        on.set_values(&moved).unwrap();
        assert_eq!(
            t.tensors[0]
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap(),
            before[0]
        );
        t.soft_update(&on, 0.25).unwrap();
        let got = t.tensors[0]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for (g, b) in got.iter().zip(&before[0]) {
            assert!((g - (b + 0.25)).abs() < 1e-6);
        }
    }
}
