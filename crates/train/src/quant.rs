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

/// Fake-quantize conv weights `[O, I, kh, kw]` symmetrically (`s = max|w| / (2^(b−1) − 1)`),
/// per output channel in the deployed scheme, per tensor in the study scheme.
pub fn fake_quant_weights(w: Tensor<4>, scheme: QuantScheme) -> Tensor<4> {
    let qmax = ((1u32 << (scheme.bits - 1)) - 1) as f32;
    let [o, i, kh, kw] = w.dims();
    let absmax = if scheme.deployed {
        w.clone().abs().reshape([o, i * kh * kw]).max_dim(1).reshape([o, 1, 1, 1])
    } else {
        w.clone().abs().max().reshape([1, 1, 1, 1])
    };
    // A channel of zeros keeps scale 1 (as the exporter does): its weights stay 0.
    let zero = absmax.clone().equal_elem(0.0);
    let scale = (absmax / qmax).mask_fill(zero, 1.0).detach();
    let q = (w.clone() / scale.clone()).round().clamp(-qmax, qmax) * scale;
    ste(w, q)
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

    /// Fake-quantize the output of inner layer `i` (one range over all channels).
    pub fn activation(&self, i: usize, x: Tensor<4>, scheme: QuantScheme) -> Tensor<4> {
        let r = &self.ranges[i];
        let lo = r.iter().map(|r| r.0).fold(f32::MAX, f32::min).min(0.0);
        let hi = r.iter().map(|r| r.1).fold(f32::MIN, f32::max);
        // After ReLU the range starts at 0, exactly as the exporter sets it.
        let (s, zp, qmin, qmax) = self.params(0.0f32.max(lo), hi, scheme);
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
