//! A plain reference of fake quantization at any bit width, for the settings the int8
//! engine does not run: 4 bits, and the paper's per-tensor symmetric scheme. Loops over
//! [`FloatNetwork`] with every value put on its integer grid and back, so that the
//! training crate's tensor version (what `milsd study quant` scores) can be checked
//! against code simple enough to read.
//!
//! The rules, per layer `i`:
//! - weights symmetric, `s_w = max|w| / (2^(b−1) − 1)` per output channel (deployed) or
//!   over the whole layer (per-tensor); a scale of 0 becomes 1;
//! - bias on the grid `s_in · s_w[c]`, `s_in` the scale of the layer's input (1/255 for
//!   the frame);
//! - the output of an inner layer (after its ReLU) on one grid for all channels, from
//!   the calibrated range `[0, max]`: asymmetric `[−2^(b−1), 2^(b−1) − 1]` with a zero
//!   point (deployed) or symmetric `[−(2^(b−1) − 1), 2^(b−1) − 1]` (per-tensor);
//! - the head on one grid per map, from each map's calibrated range, by the same rule.
//!
//! Rounding is half to even, as the tensor version's.

use crate::network::{FloatLayer, FloatNetwork, conv_f32, with_context};
use crate::quantize::{Ranges, asymmetric_bits, share_ranges};
use milsd_core::format::INPUT_SCALE;

/// Bits and weight/activation scheme of a fake quantization.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FakeQuantBits {
    /// Bits (2 to 8).
    pub bits: u32,
    /// The paper's study scheme (everything symmetric per tensor) instead of the
    /// deployed one (per-channel weights, asymmetric activations).
    pub per_tensor: bool,
}

/// One activation grid: `(scale, zero point, qmin, qmax)`.
#[derive(Debug, Clone, Copy)]
struct Grid {
    scale: f32,
    zp: f32,
    lo: f32,
    hi: f32,
}

impl Grid {
    fn new(lo: f32, hi: f32, q: FakeQuantBits) -> Grid {
        let qmax = ((1i32 << (q.bits - 1)) - 1) as f32;
        if q.per_tensor {
            let m = lo.abs().max(hi.abs()).max(1e-8);
            Grid { scale: m / qmax, zp: 0.0, lo: -qmax, hi: qmax }
        } else {
            let (scale, zp) = asymmetric_bits(lo, hi, q.bits);
            Grid { scale, zp: zp as f32, lo: -qmax - 1.0, hi: qmax }
        }
    }

    fn apply(&self, x: f32) -> f32 {
        let q = ((x / self.scale).round_ties_even() + self.zp).clamp(self.lo, self.hi);
        (q - self.zp) * self.scale
    }
}

/// The layer with weights and bias on their grids, given its input's scale.
fn quantized_layer(l: &FloatLayer, s_in: f32, q: FakeQuantBits) -> FloatLayer {
    let qmax = ((1i32 << (q.bits - 1)) - 1) as f32;
    let per = l.spec.weights_per_channel().max(1);
    let absmax: Vec<f32> =
        l.weights.chunks(per).map(|c| c.iter().fold(0f32, |m, v| m.max(v.abs()))).collect();
    let all = absmax.iter().fold(0f32, |a, &b| a.max(b));
    let scales: Vec<f32> = absmax
        .iter()
        .map(|&m| {
            let m = if q.per_tensor { all } else { m };
            if m == 0.0 { 1.0 } else { m / qmax }
        })
        .collect();
    let weights = l
        .weights
        .chunks(per)
        .zip(&scales)
        .flat_map(|(c, &s)| c.iter().map(move |&w| (w / s).round_ties_even().clamp(-qmax, qmax) * s))
        .collect();
    let bias =
        l.bias.iter().zip(&scales).map(|(&b, &s)| (b / (s_in * s)).round_ties_even() * (s_in * s)).collect();
    FloatLayer { spec: l.spec, weights, bias }
}

impl FloatNetwork {
    /// Head maps `[H, W, maps]` of a u8 frame, fake-quantized at `q` with the calibrated
    /// `ranges` (per layer, per channel `(min, max)`, as [`crate::calibrate`] gives).
    /// `None` when `ranges` does not hold one entry per layer and channel.
    pub fn forward_fake_quant(&self, pixels: &[u8], ranges: &Ranges, q: FakeQuantBits) -> Option<Vec<f32>> {
        let fits = ranges.len() == self.layers.len()
            && ranges.iter().zip(&self.layers).all(|(r, l)| r.len() == l.spec.out_c)
            && (2..=8).contains(&q.bits);
        if !fits {
            return None;
        }
        let frame = (Self::frame_to_real(pixels), self.input.0, self.input.1);
        let last = self.layers.len() - 1;
        // Layers whose outputs one 1x1 reads together share one grid; after the ReLU the
        // range starts at 0, as the exporter sets it.
        let mut ranges = ranges.clone();
        share_ranges(&self.layers, &mut ranges);
        let grid = |i: usize| Grid::new(0.0, ranges[i].iter().map(|r| r.1).fold(f32::MIN, f32::max), q);
        let mut outs: Vec<(Vec<f32>, usize, usize)> = Vec::with_capacity(self.layers.len());
        for (i, (l, r)) in self.layers.iter().zip(&ranges).enumerate() {
            let b = l.spec.input_buffer(i);
            let ((x, h, w), s_in) =
                if b == 0 { (&frame, INPUT_SCALE) } else { (&outs[b - 1], grid(b - 1).scale) };
            let one = quantized_layer(l, s_in, q);
            let (mut y, oh, ow) = match l.spec.context {
                Some(c) => conv_f32(&one, &with_context(x, (*h, *w), &outs[c.layer()].0, c), *h, *w),
                None => conv_f32(&one, x, *h, *w),
            };
            let c = l.spec.out_c;
            if i == last {
                let grids: Vec<Grid> = r.iter().map(|&(lo, hi)| Grid::new(lo, hi, q)).collect();
                for (k, v) in y.iter_mut().enumerate() {
                    *v = grids[k % c].apply(*v);
                }
            } else {
                let g = grid(i);
                y.iter_mut().for_each(|v| *v = g.apply(*v));
            }
            outs.push((y, oh, ow));
        }
        let x = outs.pop()?.0;
        Some(x)
    }
}
