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

/// Layers on a grayscale input frame: a chain, or with branches (a context path).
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
    /// The paper's backbone plus a context path: from layer 2's output (1/4 of the
    /// input), two stride-2 3x3 layers down to 1/16, two 3x3 there (the second at
    /// dilation 2), nearest-upsampled x4 into the 1x1 reduce beside the backbone's
    /// features. Receptive field 131 px; every tensor still streams by rows.
    #[serde(rename = "ctx")]
    Context,
}

impl Arch {
    /// Every variant, for listings.
    pub const ALL: [Arch; 4] = [Arch::Paper, Arch::D321, Arch::D521, Arch::Context];

    /// The name used on the command line and in run configs.
    pub fn name(self) -> &'static str {
        match self {
            Arch::Paper => "paper",
            Arch::D321 => "d321",
            Arch::D521 => "d521",
            Arch::Context => "ctx",
        }
    }
    /// The variant of a name.
    pub fn parse(name: &str) -> Option<Arch> {
        Arch::ALL.into_iter().find(|a| a.name() == name)
    }
    /// Dilations of the three stride-1 3x3 layers of the backbone.
    pub fn dilations(self) -> [usize; 3] {
        match self {
            Arch::Paper | Arch::Context => [1, 1, 1],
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
    if arch == Arch::Context {
        return vec![
            LayerSpec::conv3x3(1, 8 * w, 2, true),
            LayerSpec::conv3x3(8 * w, 16 * w, 2, true),
            // The context path, at 1/8 and 1/16 of the input.
            LayerSpec::conv3x3(16 * w, 32 * w, 2, true),
            LayerSpec::conv3x3(32 * w, 32 * w, 2, true),
            LayerSpec::conv3x3(32 * w, 32 * w, 1, true),
            LayerSpec::conv3x3(32 * w, 32 * w, 1, true).dilated(2),
            // The backbone goes on from layer 1's output.
            LayerSpec::conv3x3(16 * w, 32 * w, 1, true).reading(1),
            LayerSpec::conv3x3(32 * w, 32 * w, 1, true),
            LayerSpec::conv3x3(32 * w, 32 * w, 1, true),
            LayerSpec::conv1x1(32 * w, reduce, true).with_context(5, 2, 32 * w),
            LayerSpec::conv3x3(reduce, repr.maps(), 1, false).upsampled(),
        ];
    }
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
        let frame = (input.to_vec(), self.input.0, self.input.1);
        let mut outs: Vec<(Vec<f32>, usize, usize)> = Vec::with_capacity(self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            let b = l.spec.input_buffer(i);
            let (x, h, w) = if b == 0 { &frame } else { &outs[b - 1] };
            let y = match l.spec.context {
                Some(c) => conv_f32(l, &with_context(x, (*h, *w), &outs[c.layer()].0, c), *h, *w),
                None => conv_f32(l, x, *h, *w),
            };
            outs.push(y);
        }
        outs
    }

    /// Head maps `[H, W, maps]` for a u8 frame.
    pub fn forward_frame(&self, pixels: &[u8]) -> Vec<f32> {
        self.forward_all(&Self::frame_to_real(pixels)).pop().map(|o| o.0).unwrap_or_default()
    }

    /// Stored input `(height, width)` of every layer, in order.
    pub fn input_shapes(&self) -> Vec<(usize, usize)> {
        let mut outs: Vec<(usize, usize)> = Vec::with_capacity(self.layers.len());
        let mut ins = Vec::with_capacity(self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            let hw = match l.spec.input_buffer(i) {
                0 => self.input,
                b => outs[b - 1],
            };
            ins.push(hw);
            outs.push(l.spec.out_size(hw));
        }
        ins
    }

    /// Output `(height, width)` of every layer, in order.
    pub fn shapes(&self) -> Vec<(usize, usize)> {
        self.layers.iter().zip(self.input_shapes()).map(|(l, hw)| l.spec.out_size(hw)).collect()
    }

    /// Multiply-accumulates per frame.
    pub fn macs(&self) -> u64 {
        self.layers.iter().zip(self.input_shapes()).map(|(l, hw)| l.spec.macs(hw)).sum()
    }
}

/// The input of a 1x1 with a context: each pixel's `x` channels, then its context
/// pixel's (`(y >> shift, x >> shift)` of `ctx`).
pub(crate) fn with_context(
    x: &[f32],
    (h, w): (usize, usize),
    ctx: &[f32],
    c: milsd_core::Context,
) -> Vec<f32> {
    let main = x.len() / (h * w).max(1);
    let cw = c.coarse(w);
    let mut out = Vec::with_capacity(h * w * (main + c.channels()));
    for y in 0..h {
        for px in 0..w {
            out.extend_from_slice(&x[(y * w + px) * main..][..main]);
            let at = ((y >> c.shift()) * cw + (px >> c.shift())) * c.channels();
            out.extend_from_slice(&ctx[at..at + c.channels()]);
        }
    }
    out
}

/// One float convolution on `[h, w, in_c]` (padding = dilation for 3x3), ReLU if set.
pub(crate) fn conv_f32(l: &FloatLayer, x: &[f32], h: usize, w: usize) -> (Vec<f32>, usize, usize) {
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

    /// Input pixels one output cell of `layers` sees along an axis: per layer output,
    /// the field and the pixel spacing, from the input it reads (a context adds its
    /// field at its own spacing, shrunk by its upsampling).
    fn receptive_field(layers: &[LayerSpec]) -> usize {
        let mut at: Vec<(f64, f64)> = Vec::new();
        for (i, l) in layers.iter().enumerate() {
            let (mut field, mut spacing) = match l.input_buffer(i) {
                0 => (1.0, 1.0),
                b => at[b - 1],
            };
            if let Some(c) = l.context {
                let (f, s) = at[c.layer()];
                (field, spacing) = (field.max(f), spacing.min(s / (1 << c.shift()) as f64));
            }
            if l.upsample {
                spacing /= 2.0;
            }
            field += ((l.kernel() - 1) * l.dilation) as f64 * spacing;
            at.push((field, spacing * l.stride as f64));
        }
        at.last().map_or(1, |a| a.0.round() as usize)
    }

    #[test]
    fn receptive_fields_are_what_the_docs_say() {
        // Input pixels one head cell sees: the paper's 35, the dilated 59 and 75, and
        // through the context path 131.
        let field = |arch| receptive_field(&milsd_topology(1, Representation::FClip, arch));
        assert_eq!(Arch::ALL.map(field), [35, 59, 75, 131]);
    }
}
