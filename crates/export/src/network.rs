//! The MiLSD network in f32, BN folded. Its forward pass is the float reference.

use milsd_core::format::{INPUT_ZERO_POINT, Model};
use milsd_core::{LayerSpec, Representation};
use rand::{Rng, SeedableRng, rngs::StdRng};

/// One convolution with folded BN.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatLayer {
    /// What it computes.
    pub spec: LayerSpec,
    /// `[out_c][ky][kx][in_c]`.
    pub weights: Vec<f32>,
    /// `[out_c]`.
    pub bias: Vec<f32>,
}

impl FloatLayer {
    /// A fully connected layer (a 1x1 layer on a 1x1 input) with deterministic weights
    /// of about `±1.5 / √in_c` and biases within ±0.1 from a small LCG on `seed`: the
    /// verifier MLPs of tests and fuzz seeds.
    pub fn dense_from_seed(in_c: usize, out_c: usize, relu: bool, seed: &mut u64) -> FloatLayer {
        let mut next = || {
            *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((*seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        };
        let k = 1.5 / (in_c as f32).sqrt();
        let weights = (0..in_c * out_c).map(|_| k * next()).collect();
        let bias = (0..out_c).map(|_| 0.1 * next()).collect();
        FloatLayer { spec: LayerSpec::conv1x1(in_c, out_c, relu), weights, bias }
    }
}

/// A chain of layers on a grayscale input frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatNetwork {
    /// Input `(height, width)`.
    pub input: (usize, usize),
    /// Width multiplier W.
    pub width: u8,
    /// Head representation.
    pub representation: Representation,
    /// Layers in execution order.
    pub layers: Vec<FloatLayer>,
}

/// The backbone variant: the paper's network, or one whose stride-1 3x3 layers are
/// dilated to widen the receptive field (the paper's sees 35 input pixels). A dilated
/// layer's streamed input ring holds `2d + 1` rows, so the larger dilations go first,
/// where rows are half as wide (16W channels against 32W).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Arch {
    /// The paper's network: every 3x3 at dilation 1.
    #[default]
    #[serde(rename = "paper")]
    Paper,
    /// Layers 3–5 at dilations 3, 2, 1 (receptive field 59 px): within the streamed
    /// budgets at W=1 (128 KB with the verifier) and at W=4 (the F746's 320 KB with TTA
    /// and the verifier).
    #[serde(rename = "d321")]
    D321,
    /// Layers 3–5 at dilations 5, 2, 1 (receptive field 75 px): within the W=1 budget only.
    #[serde(rename = "d521")]
    D521,
}

impl Arch {
    /// Every variant, for listings.
    pub const ALL: [Arch; 3] = [Arch::Paper, Arch::D321, Arch::D521];

    /// The name used on the command line and in run configs.
    pub fn name(self) -> &'static str {
        match self {
            Arch::Paper => "paper",
            Arch::D321 => "d321",
            Arch::D521 => "d521",
        }
    }
    /// The variant of a name.
    pub fn parse(name: &str) -> Option<Arch> {
        Arch::ALL.into_iter().find(|a| a.name() == name)
    }
    /// Dilations of the three stride-1 3x3 layers of the backbone.
    pub fn dilations(self) -> [usize; 3] {
        match self {
            Arch::Paper => [1, 1, 1],
            Arch::D321 => [3, 2, 1],
            Arch::D521 => [5, 2, 1],
        }
    }
}

/// The layers of the MiLSD network of width `w` for `repr`'s head: five 3x3 conv+ReLU
/// (strides 2, 2, 1, 1, 1; channels 8W, 16W, 32W, 32W, 32W), a 1x1 reduce to max(8, 8W),
/// then the 3x3 head on the nearest-x2-upsampled features.
pub fn milsd_topology(w: usize, repr: Representation, arch: Arch) -> Vec<LayerSpec> {
    let reduce = (8 * w).max(8);
    let [d3, d4, d5] = arch.dilations();
    vec![
        LayerSpec::conv3x3(1, 8 * w, 2, true),
        LayerSpec::conv3x3(8 * w, 16 * w, 2, true),
        LayerSpec::conv3x3(16 * w, 32 * w, 1, true).dilated(d3),
        LayerSpec::conv3x3(32 * w, 32 * w, 1, true).dilated(d4),
        LayerSpec::conv3x3(32 * w, 32 * w, 1, true).dilated(d5),
        LayerSpec::conv1x1(32 * w, reduce, true),
        LayerSpec::conv3x3(reduce, repr.maps(), 1, false).upsampled(),
    ]
}

impl FloatNetwork {
    /// The MiLSD network (DESIGN.md) with He-initialised weights from `seed`.
    pub fn milsd_random(width: u8, representation: Representation, arch: Arch, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let layers = milsd_topology(width as usize, representation, arch)
            .into_iter()
            .map(|spec| {
                let fan_in = spec.weights_per_channel();
                let bound = (6.0 / fan_in as f32).sqrt();
                let weights = (0..spec.out_c * fan_in).map(|_| rng.random_range(-bound..bound)).collect();
                let bias = (0..spec.out_c).map(|_| rng.random_range(-0.1..0.1)).collect();
                FloatLayer { spec, weights, bias }
            })
            .collect();
        FloatNetwork { input: (256, 256), width, representation, layers }
    }

    /// The float network a `.milsd` model stands for: dequantized weights
    /// (`w = q · s_w[c]`) and biases (`b = q · s_in · s_w[c]`).
    pub fn from_model(model: &Model<'_>) -> Self {
        let layers = model
            .layers()
            .map(|l| {
                let p = model.params(l);
                let per = l.weights_per_channel();
                let weights = p
                    .weights
                    .iter()
                    .enumerate()
                    .map(|(i, &q)| q as f32 * p.weight_scale.get(i / per))
                    .collect();
                let bias = (0..l.spec.out_c)
                    .map(|c| p.bias.get(c) as f32 * l.in_scale * p.weight_scale.get(c))
                    .collect();
                FloatLayer { spec: l.spec, weights, bias }
            })
            .collect();
        FloatNetwork {
            input: model.input_size(),
            width: model.width(),
            representation: model.representation(),
            layers,
        }
    }

    /// The real value of the input frame: pixel `p` → `(p − 128 − Z) / 255 = p / 255`.
    pub fn frame_to_real(pixels: &[u8]) -> Vec<f32> {
        pixels.iter().map(|&p| (p as i32 - 128 - INPUT_ZERO_POINT) as f32 / 255.0).collect()
    }

    /// Forward pass; returns every layer's output `[H, W, C]` with its `(H, W)`.
    pub fn forward_all(&self, input: &[f32]) -> Vec<(Vec<f32>, usize, usize)> {
        let (mut h, mut w) = self.input;
        let mut x = input.to_vec();
        let mut outs = Vec::with_capacity(self.layers.len());
        for l in &self.layers {
            let (y, oh, ow) = conv_f32(l, &x, h, w);
            outs.push((y.clone(), oh, ow));
            x = y;
            h = oh;
            w = ow;
        }
        outs
    }

    /// Head maps `[H, W, maps]` for a u8 frame.
    pub fn forward_frame(&self, pixels: &[u8]) -> Vec<f32> {
        self.forward_all(&Self::frame_to_real(pixels)).pop().map(|o| o.0).unwrap_or_default()
    }

    /// Output `(height, width)` of every layer, in order.
    pub fn shapes(&self) -> Vec<(usize, usize)> {
        let mut hw = self.input;
        self.layers
            .iter()
            .map(|l| {
                hw = l.spec.out_size(hw);
                hw
            })
            .collect()
    }

    /// Multiply-accumulates per frame.
    pub fn macs(&self) -> u64 {
        let inputs = std::iter::once(self.input).chain(self.shapes());
        self.layers.iter().zip(inputs).map(|(l, hw)| l.spec.macs(hw)).sum()
    }
}

/// One float convolution on `[h, w, in_c]` (padding = dilation for 3x3), ReLU if set.
fn conv_f32(l: &FloatLayer, x: &[f32], h: usize, w: usize) -> (Vec<f32>, usize, usize) {
    let spec = &l.spec;
    let up = if spec.upsample { 2 } else { 1 };
    let (vh, vw) = (h * up, w * up);
    let (oh, ow) = spec.out_size((h, w));
    let (k, d, pad) = (spec.kernel(), spec.dilation as isize, spec.pad() as isize);
    let (in_c, out_c) = (spec.in_c, spec.out_c);
    let mut y = vec![0f32; oh * ow * out_c];
    for oy in 0..oh {
        for ox in 0..ow {
            for oc in 0..out_c {
                let mut acc = l.bias[oc];
                for ky in 0..k {
                    for kx in 0..k {
                        let iy = (oy * spec.stride) as isize + ky as isize * d - pad;
                        let ix = (ox * spec.stride) as isize + kx as isize * d - pad;
                        if iy < 0 || ix < 0 || iy >= vh as isize || ix >= vw as isize {
                            continue;
                        }
                        let src = ((iy as usize / up) * w + ix as usize / up) * in_c;
                        let wo = ((oc * k + ky) * k + kx) * in_c;
                        for ic in 0..in_c {
                            acc += x[src + ic] * l.weights[wo + ic];
                        }
                    }
                }
                y[(oy * ow + ox) * out_c + oc] = if spec.relu { acc.max(0.0) } else { acc };
            }
        }
    }
    (y, oh, ow)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Input pixels one output cell of `layers` sees along an axis.
    fn receptive_field(layers: &[LayerSpec]) -> usize {
        // Walk from the input: each layer adds (k − 1)·d input steps of its input's pixel
        // spacing; strides multiply the spacing, an upsampling halves it.
        let (mut field, mut spacing) = (1.0f64, 1.0f64);
        for l in layers {
            if l.upsample {
                spacing /= 2.0;
            }
            field += ((l.kernel() - 1) * l.dilation) as f64 * spacing;
            spacing *= l.stride as f64;
        }
        field.round() as usize
    }

    #[test]
    fn receptive_fields_are_what_the_docs_say() {
        // Input pixels one head cell sees: the paper's 35, the dilated 59 and 75.
        let field = |arch| receptive_field(&milsd_topology(1, Representation::FClip, arch));
        assert_eq!([Arch::Paper, Arch::D321, Arch::D521].map(field), [35, 59, 75]);
    }
}
