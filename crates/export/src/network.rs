//! The MiLSD network in f32, BN folded. Its forward pass is the float reference.

use milsd_core::format::{INPUT_ZERO_POINT, Model};
use milsd_core::{LayerKind, Representation};
use rand::{Rng, SeedableRng, rngs::StdRng};

/// One convolution with folded BN.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatLayer {
    /// 3x3 (pad 1) or 1x1.
    pub kind: LayerKind,
    /// 1 or 2.
    pub stride: usize,
    /// ReLU after the convolution.
    pub relu: bool,
    /// Nearest x2 upsampling of the input before the convolution.
    pub upsample: bool,
    /// Input channels.
    pub in_c: usize,
    /// Output channels.
    pub out_c: usize,
    /// `[out_c][ky][kx][in_c]`.
    pub weights: Vec<f32>,
    /// `[out_c]`.
    pub bias: Vec<f32>,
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

/// Channel plan of the MiLSD network for width `w`: `(kind, stride, relu, upsample, in, out)`.
pub fn milsd_topology(w: usize, repr: Representation) -> Vec<(LayerKind, usize, bool, bool, usize, usize)> {
    use LayerKind::*;
    let reduce = (8 * w).max(8);
    vec![
        (Conv3x3, 2, true, false, 1, 8 * w),
        (Conv3x3, 2, true, false, 8 * w, 16 * w),
        (Conv3x3, 1, true, false, 16 * w, 32 * w),
        (Conv3x3, 1, true, false, 32 * w, 32 * w),
        (Conv3x3, 1, true, false, 32 * w, 32 * w),
        (Conv1x1, 1, true, false, 32 * w, reduce),
        (Conv3x3, 1, false, true, reduce, repr.maps()),
    ]
}

impl FloatNetwork {
    /// The MiLSD network (DESIGN.md) with He-initialised weights from `seed`.
    pub fn milsd_random(width: u8, representation: Representation, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let layers = milsd_topology(width as usize, representation)
            .into_iter()
            .map(|(kind, stride, relu, upsample, in_c, out_c)| {
                let fan_in = kind.kernel() * kind.kernel() * in_c;
                let bound = (6.0 / fan_in as f32).sqrt();
                let weights = (0..out_c * fan_in).map(|_| rng.random_range(-bound..bound)).collect();
                let bias = (0..out_c).map(|_| rng.random_range(-0.1..0.1)).collect();
                FloatLayer { kind, stride, relu, upsample, in_c, out_c, weights, bias }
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
                let bias =
                    (0..l.out_c).map(|c| p.bias.get(c) as f32 * l.in_scale * p.weight_scale.get(c)).collect();
                FloatLayer {
                    kind: l.kind,
                    stride: l.stride,
                    relu: l.relu,
                    upsample: l.upsample,
                    in_c: l.in_c,
                    out_c: l.out_c,
                    weights,
                    bias,
                }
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

    /// Multiply-accumulates per frame.
    pub fn macs(&self) -> usize {
        let (mut h, mut w) = self.input;
        let mut total = 0;
        for l in &self.layers {
            let up = if l.upsample { 2 } else { 1 };
            h = (h * up).div_ceil(l.stride);
            w = (w * up).div_ceil(l.stride);
            total += h * w * l.out_c * l.kind.kernel() * l.kind.kernel() * l.in_c;
        }
        total
    }
}

/// One float convolution on `[h, w, in_c]` (pad 1 for 3x3), ReLU if set.
fn conv_f32(l: &FloatLayer, x: &[f32], h: usize, w: usize) -> (Vec<f32>, usize, usize) {
    let up = if l.upsample { 2 } else { 1 };
    let (vh, vw) = (h * up, w * up);
    let (oh, ow) = (vh.div_ceil(l.stride), vw.div_ceil(l.stride));
    let k = l.kind.kernel();
    let pad = (k / 2) as isize;
    let mut y = vec![0f32; oh * ow * l.out_c];
    for oy in 0..oh {
        for ox in 0..ow {
            for oc in 0..l.out_c {
                let mut acc = l.bias[oc];
                for ky in 0..k {
                    for kx in 0..k {
                        let iy = (oy * l.stride + ky) as isize - pad;
                        let ix = (ox * l.stride + kx) as isize - pad;
                        if iy < 0 || ix < 0 || iy >= vh as isize || ix >= vw as isize {
                            continue;
                        }
                        let src = ((iy as usize / up) * w + ix as usize / up) * l.in_c;
                        let wo = ((oc * k + ky) * k + kx) * l.in_c;
                        for ic in 0..l.in_c {
                            acc += x[src + ic] * l.weights[wo + ic];
                        }
                    }
                }
                y[(oy * ow + ox) * l.out_c + oc] = if l.relu { acc.max(0.0) } else { acc };
            }
        }
    }
    (y, oh, ow)
}
