//! The MiLSD network in burn.
//!
//! `[B, 1, S, S]` (S = 256 in the paper) → five 3x3 conv+BN+ReLU (strides 2, 2, 1, 1, 1;
//! channels 8W, 16W, 32W, 32W, 32W) → 1x1 conv+BN+ReLU to max(8, 8W) → nearest x2 → 3x3
//! head (no BN, no activation) → `[B, maps, S/2, S/2]`. With the context path
//! (`Arch::Context`) some layers read an earlier layer's output, and the 1x1 reduce
//! reads the context nearest-upsampled and concatenated after the backbone's features,
//! as the layer descriptions say.

use crate::ops::{bn_relu_train, conv2d, upsample2x};
use crate::quant::{FakeQuant, QuantScheme, fake_quant_bias, fake_quant_weights, weight_scale};
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Tensor};
use milsd_core::LayerSpec;
use milsd_core::Representation;
use milsd_export::network::{Arch, milsd_topology};

/// A convolution followed by batch norm and ReLU.
#[derive(Module, Debug)]
pub struct ConvBn {
    /// The convolution (no bias: BN supplies it).
    pub conv: Conv2d,
    /// Its batch norm.
    pub bn: BatchNorm,
}

/// The network.
#[derive(Module, Debug)]
pub struct MilsdNet {
    /// Backbone and 1x1 reduce, in order.
    pub layers: Vec<ConvBn>,
    /// The 3x3 head after the nearest x2 upsampling.
    pub head: Conv2d,
    /// What every layer (the head last) computes and reads (from the config, not trained).
    #[module(skip)]
    pub specs: Vec<LayerSpec>,
}

/// Static description kept next to a model (not trained).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NetConfig {
    /// Width multiplier.
    pub width: usize,
    /// Representation name ("v1", "v2", "v6").
    pub repr: ReprName,
    /// Backbone variant ("paper" in configs written before it existed).
    #[serde(default)]
    pub arch: Arch,
    /// Trained on piece targets: GT lines longer than `milsd_core::decode::link::PIECE_LEN`
    /// cells are cut into overlapping pieces, which decoding links back.
    #[serde(default)]
    pub pieces: bool,
    /// Side of the square input frame (a multiple of 4; the head's grid is half of it).
    /// Left out of configs at the paper's 256, so configs (and the study's recipe
    /// hashes) written before it existed stay the same.
    #[serde(default = "paper_input", skip_serializing_if = "is_paper_input")]
    pub input: usize,
}

/// The paper's input side.
fn paper_input() -> usize {
    256
}

fn is_paper_input(side: &usize) -> bool {
    *side == paper_input()
}

/// Representation as stored in configs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ReprName {
    /// Heatmap.
    #[serde(rename = "v1")]
    V1,
    /// Center + displacement.
    #[serde(rename = "v2")]
    V2,
    /// F-Clip.
    #[serde(rename = "v6")]
    V6,
}

impl ReprName {
    /// The core's representation.
    pub fn repr(self) -> Representation {
        match self {
            ReprName::V1 => Representation::Heatmap,
            ReprName::V2 => Representation::CenterDisplacement,
            ReprName::V6 => Representation::FClip,
        }
    }
    /// Parse "v1" / "v2" / "v6".
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "v1" => Some(ReprName::V1),
            "v2" => Some(ReprName::V2),
            "v6" => Some(ReprName::V6),
            _ => None,
        }
    }
}

impl NetConfig {
    /// The paper's network of width `width` with `repr`'s head.
    pub fn paper(width: usize, repr: ReprName) -> Self {
        NetConfig { width, repr, arch: Arch::Paper, pieces: false, input: paper_input() }
    }

    /// The name a trained model of this network gets in its file: width and head, then
    /// the architecture and "pieces" where they are not the paper's, so that two models
    /// of one width and head but different networks do not share a name.
    pub fn model_name(&self) -> String {
        let mut name = format!("milsd-w{}-{}", self.width, self.repr.repr().name());
        if self.arch != Arch::Paper {
            name = format!("{name}-{}", self.arch.name());
        }
        if self.pieces {
            name.push_str("-pieces");
        }
        name
    }

    /// The layers, head included, in order.
    pub fn layers(&self) -> Vec<LayerSpec> {
        milsd_topology(self.width, self.repr.repr(), self.arch)
    }

    /// A freshly initialised network.
    pub fn init(&self, device: &Device) -> MilsdNet {
        let conv = |l: &LayerSpec| {
            let (k, p, d) = (l.kernel(), l.pad(), l.dilation);
            Conv2dConfig::new([l.in_c, l.out_c], [k, k])
                .with_stride([l.stride, l.stride])
                .with_dilation([d, d])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        };
        let specs = self.layers();
        let (last, body) = specs.split_last().expect("topology has a head");
        let layers = body
            .iter()
            .map(|l| ConvBn {
                conv: conv(l).with_bias(false).init(device),
                bn: BatchNormConfig::new(l.out_c).init(device),
            })
            .collect();
        MilsdNet { layers, head: conv(last).init(device), specs: specs.clone() }
    }
}

impl MilsdNet {
    /// Float forward. BN uses batch statistics on an autodiff device in training mode.
    ///
    /// # Shapes
    /// - `x`: `[B, 1, S, S]`, pixel / 255
    /// - output: `[B, maps, S/2, S/2]` (center as a logit)
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut outs: Vec<Tensor<4>> = Vec::with_capacity(self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            let y = bn_relu(&l.bn, conv(&l.conv, self.input_of(i, &x, &outs)));
            outs.push(y);
        }
        let x = self.input_of(self.layers.len(), &x, &outs);
        conv(&self.head, upsample2x(x)) // [B, maps, S/2, S/2]
    }

    /// Fake-quantized forward: every layer's BN folded into its convolution with the
    /// running statistics, weights fake-quantized per `scheme`, and each activation
    /// fake-quantized to the calibrated range in `fq` (the head per map).
    pub fn forward_quant(&self, x: Tensor<4>, scheme: QuantScheme, fq: &FakeQuant) -> Tensor<4> {
        let mut outs: Vec<Tensor<4>> = Vec::with_capacity(self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            let (w, b) = fold_bn(l);
            let b = fake_quant_bias(b, weight_scale(&w, scheme), fq.input_scale(self.buffer(i), scheme));
            let w = fake_quant_weights(w, scheme);
            let y = conv2d(self.input_of(i, &x, &outs), w, Some(b), conv_options(&l.conv));
            outs.push(fq.activation(i, burn::tensor::activation::relu(y), scheme));
        }
        let n = self.layers.len();
        let x = upsample2x(self.input_of(n, &x, &outs));
        let w = self.head.weight.val();
        let s_in = fq.input_scale(self.buffer(n), scheme);
        let b = self.head.bias.as_ref().map(|b| fake_quant_bias(b.val(), weight_scale(&w, scheme), s_in));
        let w = fake_quant_weights(w, scheme);
        let y = conv2d(x, w, b, conv_options(&self.head));
        fq.head(y, scheme)
    }

    /// The buffer layer `i` reads (0 the frame, `k + 1` layer `k`'s output).
    fn buffer(&self, i: usize) -> usize {
        self.specs.get(i).map_or(i, |s| s.input_buffer(i))
    }

    /// What layer `i` reads, given the frame `x` and the outputs so far: its main input,
    /// and with a context the context nearest-upsampled (cut to the input's size)
    /// concatenated after it.
    fn input_of(&self, i: usize, x: &Tensor<4>, outs: &[Tensor<4>]) -> Tensor<4> {
        let buffer = |b: usize| if b == 0 { x.clone() } else { outs[b - 1].clone() };
        let main = buffer(self.buffer(i));
        let Some(c) = self.specs.get(i).and_then(|s| s.context) else { return main };
        let mut ctx = outs[c.layer()].clone();
        for _ in 0..c.shift() {
            ctx = upsample2x(ctx);
        }
        let [_, _, h, w] = main.dims();
        let [b, ch, ..] = ctx.dims();
        Tensor::cat(vec![main, ctx.slice([0..b, 0..ch, 0..h, 0..w])], 1)
    }
}

/// The options of a convolution built by [`NetConfig::init`] (explicit, symmetric padding).
fn conv_options(c: &Conv2d) -> ConvOptions<2> {
    let pad = match c.padding {
        PaddingConfig2d::Explicit(t, _, _, _) => t,
        _ => 0,
    };
    ConvOptions::new(c.stride, [pad, pad], c.dilation, 1)
}

/// A layer's convolution (and bias) through [`conv2d`], which has fast CPU gradients.
fn conv(c: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    conv2d(x, c.weight.val(), c.bias.as_ref().map(|b| b.val()), conv_options(c))
}

/// A layer's BN and ReLU: with the batch's statistics when training (as burn's
/// `BatchNorm::forward` decides), through the fused CPU operation; else the running ones.
fn bn_relu(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    if x.device().is_autodiff() && bn.training.is_enabled() {
        bn_relu_train(bn, x)
    } else {
        burn::tensor::activation::relu(bn.forward(x))
    }
}

/// BN folded into the preceding convolution with the running statistics:
/// `w' = w · γ/σ`, `b' = β − μ · γ/σ` with `σ = sqrt(var + ε)`.
pub fn fold_bn(l: &ConvBn) -> (Tensor<4>, Tensor<1>) {
    let gamma = l.bn.gamma.val();
    let beta = l.bn.beta.val();
    let mean = l.bn.running_mean.value();
    let var = l.bn.running_var.value();
    let device = gamma.device();
    let inv = gamma.clone() / (var.to_device(&device).add_scalar(l.bn.epsilon)).sqrt();
    let w = l.conv.weight.val();
    let [o, _, _, _] = w.dims();
    let w = w * inv.clone().reshape([o, 1, 1, 1]);
    let b = beta - mean.to_device(&device) * inv;
    (w, b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use milsd_core::format::layout::header::NAME_LEN;

    #[test]
    fn model_names_tell_the_networks_apart_and_fit_the_header() {
        let long = NetConfig { arch: Arch::D321, pieces: true, ..NetConfig::paper(4, ReprName::V6) };
        assert_eq!(NetConfig::paper(1, ReprName::V6).model_name(), "milsd-w1-v6");
        assert_eq!(long.model_name(), "milsd-w4-v6-d321-pieces");
        let mut names = Vec::new();
        for width in 1..=9 {
            for repr in [ReprName::V1, ReprName::V2, ReprName::V6] {
                for arch in Arch::ALL {
                    for pieces in [false, true] {
                        let name = NetConfig { arch, pieces, ..NetConfig::paper(width, repr) }.model_name();
                        // The writer keeps at most NAME_LEN − 1 bytes.
                        assert!(name.len() < NAME_LEN, "{name}");
                        names.push(name);
                    }
                }
            }
        }
        let count = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), count, "two networks share a name");
    }
}
