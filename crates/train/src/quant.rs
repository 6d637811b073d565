//! Fake quantization with the straight-through estimator (STE): the forward pass
//! sees quantized values, the backward pass the identity.
//!
//! Two schemes: the deployed one (weights symmetric per output channel, activations
//! asymmetric per tensor, the head per map) and the paper's study setting (everything
//! symmetric per tensor), each at 8 or 4 bits.

use burn::tensor::Tensor;
use milsd_export::{Ranges, asymmetric_bits};

/// How weights and activations are quantized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct QuantScheme {
    /// Bits (8 or 4).
    pub bits: u32,
    /// Per-output-channel weight scales and asymmetric activations (deployed) when
    /// true; per-tensor symmetric everything (the paper's study) when false.
    pub deployed: bool,
}

impl QuantScheme {
    /// The scheme the engine runs: int8, per-channel weights, asymmetric activations.
    pub const DEPLOYED: QuantScheme = QuantScheme { bits: 8, deployed: true };
}

/// `x + (q(x) − x).detach()`: forward `q(x)`, gradient 1.
fn ste<const D: usize>(x: Tensor<D>, q: Tensor<D>) -> Tensor<D> {
    x.clone() + (q - x).detach()
}

/// Symmetric weight scale `max|w| / (2^(b−1) − 1)` of conv weights `[O, I, kh, kw]`, as
/// `[O, 1, 1, 1]`: per output channel in the deployed scheme, one value broadcast in the
/// study scheme. A channel of zeros gets scale 1 (as the exporter does).
pub fn weight_scale(w: &Tensor<4>, scheme: QuantScheme) -> Tensor<4> {
    let qmax = ((1u32 << (scheme.bits - 1)) - 1) as f32;
    let [o, i, kh, kw] = w.dims();
    let absmax = if scheme.deployed {
        w.clone().abs().reshape([o, i * kh * kw]).max_dim(1).reshape([o, 1, 1, 1])
    } else {
        w.clone().abs().max().reshape([1, 1, 1, 1]).expand([o, 1, 1, 1])
    };
    let zero = absmax.clone().equal_elem(0.0);
    (absmax / qmax).mask_fill(zero, 1.0).detach()
}

/// Fake-quantize conv weights symmetrically with [`weight_scale`].
pub fn fake_quant_weights(w: Tensor<4>, scheme: QuantScheme) -> Tensor<4> {
    let qmax = ((1u32 << (scheme.bits - 1)) - 1) as f32;
    let scale = weight_scale(&w, scheme);
    let q = (w.clone() / scale.clone()).round().clamp(-qmax, qmax) * scale;
    ste(w, q)
}

/// Fake-quantize a bias onto the engine's int32 grid `s_in · s_w[c]`, so that QAT sees
/// the bias the exporter writes.
pub fn fake_quant_bias(b: Tensor<1>, w_scale: Tensor<4>, s_in: f32) -> Tensor<1> {
    let [o, _, _, _] = w_scale.dims();
    let step = w_scale.reshape([o]).mul_scalar(s_in);
    let q = (b.clone() / step.clone()).round() * step;
    ste(b, q)
}

/// `(scale, zero point, qmin, qmax)` of one activation quantizer.
type QParams = (f32, i32, f32, f32);

/// Calibrated activation ranges and the fake quantizers built from them.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FakeQuant {
    /// Per layer (backbone, reduce, head), per channel `(min, max)`.
    pub ranges: Ranges,
}

impl FakeQuant {
    fn params(&self, lo: f32, hi: f32, scheme: QuantScheme) -> QParams {
        let (qmin, qmax) = (-(1i32 << (scheme.bits - 1)), (1i32 << (scheme.bits - 1)) - 1);
        if scheme.deployed {
            let (s, zp) = asymmetric_bits(lo, hi, scheme.bits);
            (s, zp, qmin as f32, qmax as f32)
        } else {
            let m = lo.abs().max(hi.abs()).max(1e-8);
            (m / qmax as f32, 0, -(qmax as f32), qmax as f32)
        }
    }

    /// Scale of buffer `b` (what a layer reads): the frame's 1/255 for `b = 0`, else the
    /// activation scale of layer `b − 1`.
    pub fn input_scale(&self, b: usize, scheme: QuantScheme) -> f32 {
        if b == 0 {
            return milsd_core::format::INPUT_SCALE;
        }
        let (lo, hi) = self.inner_range(b - 1);
        self.params(lo, hi, scheme).0
    }

    /// `(min, max)` of inner layer `i` over all channels, min clamped to ≥ 0 (ReLU).
    fn inner_range(&self, i: usize) -> (f32, f32) {
        let r = &self.ranges[i];
        let lo = r.iter().map(|r| r.0).fold(f32::MAX, f32::min).min(0.0);
        let hi = r.iter().map(|r| r.1).fold(f32::MIN, f32::max);
        (0.0f32.max(lo), hi)
    }

    /// Fake-quantize the output of inner layer `i` (one range over all channels).
    pub fn activation(&self, i: usize, x: Tensor<4>, scheme: QuantScheme) -> Tensor<4> {
        // After ReLU the range starts at 0, exactly as the exporter sets it.
        let (lo, hi) = self.inner_range(i);
        let (s, zp, qmin, qmax) = self.params(lo, hi, scheme);
        let q = ((x.clone() / s).round().add_scalar(zp as f32).clamp(qmin, qmax).sub_scalar(zp as f32)) * s;
        ste(x, q)
    }

    /// Fake-quantize the head output with one range per map.
    pub fn head(&self, x: Tensor<4>, scheme: QuantScheme) -> Tensor<4> {
        let r = match self.ranges.last() {
            Some(r) => r,
            None => return x,
        };
        let device = x.device();
        let [_, c, _, _] = x.dims();
        let p: Vec<QParams> = r.iter().map(|&(lo, hi)| self.params(lo, hi, scheme)).collect();
        let per_map = |v: Vec<f32>| Tensor::<1>::from_data(v.as_slice(), &device).reshape([1, c, 1, 1]);
        let s = per_map(p.iter().map(|p| p.0).collect());
        let zp = per_map(p.iter().map(|p| p.1 as f32).collect());
        let (qmin, qmax) = (p[0].2, p[0].3);
        let q = ((x.clone() / s.clone()).round() + zp.clone()).clamp(qmin, qmax);
        let q = (q - zp) * s;
        ste(x, q)
    }
}
