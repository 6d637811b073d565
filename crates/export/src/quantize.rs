//! Post-training calibration and int8 quantization in the deployed scheme:
//! weights symmetric per output channel (`s_w = max|w| / 127`), activations
//! asymmetric per tensor from the calibrated range (always containing 0; after a
//! ReLU the zero point is −128 so all 256 levels cover `[0, max]`), and the head
//! with a separate `(scale, zero point)` per map — one shared head scale ruins the
//! angle maps (DESIGN.md, Quantization).

use crate::{ExportError, FloatLayer, FloatNetwork};
use milsd_core::format::INPUT_SCALE;
use milsd_core::quant::quantize_multiplier;
use milsd_core::{LayerSpec, Representation};

/// One quantized layer, ready to be written.
#[derive(Debug, Clone, PartialEq)]
pub struct QuantLayer {
    /// What it computes.
    pub spec: LayerSpec,
    /// Stored input `(h, w)`.
    pub in_hw: (usize, usize),
    /// Output `(h, w)`.
    pub out_hw: (usize, usize),
    /// `[out_c][ky][kx][in_c]` int8.
    pub weights: Vec<i8>,
    /// int32 at scale `s_in · s_w[c]`.
    pub bias: Vec<i32>,
    /// Q31 multipliers.
    pub multiplier: Vec<i32>,
    /// Exponents.
    pub shift: Vec<i32>,
    /// Weight scales.
    pub weight_scale: Vec<f32>,
    /// Output `(scale, zero point)` per channel (all equal except in the head).
    pub out_q: Vec<(f32, i32)>,
}

/// A quantized network.
#[derive(Debug, Clone, PartialEq)]
pub struct QuantizedModel {
    /// Name recorded in the file (at most 23 bytes are kept).
    pub name: String,
    /// Width multiplier.
    pub width: u8,
    /// Head representation.
    pub representation: Representation,
    /// Input `(h, w)`.
    pub input: (usize, usize),
    /// Layers.
    pub layers: Vec<QuantLayer>,
    /// The optional LoI verifier.
    pub verifier: Option<QuantVerifier>,
    /// Trained on piece targets: decoding links pieces (the header's pieces flag).
    pub pieces: bool,
}

impl QuantizedModel {
    /// The quantized model stored in a parsed file (every value is kept exactly), so
    /// that a file can be rewritten with a verifier section added.
    pub fn from_model(model: &milsd_core::Model<'_>) -> QuantizedModel {
        let layer = |l: &milsd_core::Layer| {
            let p = model.params(l);
            let c = l.spec.out_c;
            QuantLayer {
                spec: l.spec,
                in_hw: (l.in_h, l.in_w),
                out_hw: (l.out_h, l.out_w),
                weights: p.weights.to_vec(),
                bias: (0..c).map(|i| p.bias.get(i)).collect(),
                multiplier: (0..c).map(|i| p.multiplier.get(i)).collect(),
                shift: (0..c).map(|i| p.shift.get(i)).collect(),
                weight_scale: (0..c).map(|i| p.weight_scale.get(i)).collect(),
                out_q: (0..c).map(|i| (p.out_scale(i), p.out_zp(i))).collect(),
            }
        };
        let verifier = model.verifier().map(|v| QuantVerifier {
            candidates: v.candidates,
            samples: v.samples,
            bins: v.bins,
            source_layer: v.source_layer,
            feature_scales: (0..v.features).map(|j| v.feature_scales(model).get(j)).collect(),
            layers: v.layers().map(layer).collect(),
        });
        QuantizedModel {
            name: model.name().to_string(),
            width: model.width(),
            representation: model.representation(),
            input: model.input_size(),
            layers: model.layers().map(layer).collect(),
            verifier,
            pieces: model.links_pieces(),
        }
    }
}

/// A quantized LoI verifier (see `milsd_core::format::Verifier`).
#[derive(Debug, Clone, PartialEq)]
pub struct QuantVerifier {
    /// Candidates re-scored.
    pub candidates: usize,
    /// Points per candidate.
    pub samples: usize,
    /// Pooling bins.
    pub bins: usize,
    /// The sampled backbone layer (the one before the head).
    pub source_layer: usize,
    /// Scale of each MLP input (symmetric int8).
    pub feature_scales: Vec<f32>,
    /// The MLP as 1x1 layers on a 1x1 input; the first one's weights have the feature
    /// scales folded in (its input scale is 1).
    pub layers: Vec<QuantLayer>,
}

/// Asymmetric `(scale, zero point)` for a real range (widened to contain 0) at `bits`
/// bits: integers `[−2^(b−1), 2^(b−1) − 1]`.
pub fn asymmetric_bits(min: f32, max: f32, bits: u32) -> (f32, i32) {
    let (qmin, qmax) = (-(1i32 << (bits - 1)), (1i32 << (bits - 1)) - 1);
    let (lo, hi) = (min.min(0.0), max.max(0.0));
    let levels = (qmax - qmin) as f32;
    let scale = if hi - lo > 1e-8 { (hi - lo) / levels } else { 1e-8 };
    let zp = (qmin as f32 - lo / scale).round().clamp(qmin as f32, qmax as f32) as i32;
    (scale, zp)
}

/// Asymmetric int8 `(scale, zero point)` (the deployed activation scheme).
pub fn asymmetric(min: f32, max: f32) -> (f32, i32) {
    asymmetric_bits(min, max, 8)
}

/// Calibrated `(min, max)` per layer and output channel.
pub type Ranges = Vec<Vec<(f32, f32)>>;

/// Measure every layer's output range per channel over `calibration` frames (u8, the
/// network's input size). Frames of another size are ignored.
pub fn calibrate(net: &FloatNetwork, calibration: &[Vec<u8>]) -> Result<Ranges, ExportError> {
    let (h, w) = net.input;
    let frames: Vec<&Vec<u8>> = calibration.iter().filter(|f| f.len() == h * w).collect();
    if frames.is_empty() {
        return Err(ExportError::NoCalibration { h, w });
    }
    for (i, l) in net.layers.iter().enumerate() {
        if l.weights.iter().chain(&l.bias).any(|v| !v.is_finite()) {
            return Err(ExportError::NonFinite { layer: i, what: "weights" });
        }
    }
    let mut ranges: Ranges = net.layers.iter().map(|l| vec![(f32::MAX, f32::MIN); l.spec.out_c]).collect();
    for f in &frames {
        for (i, (y, _, _)) in net.forward_all(&FloatNetwork::frame_to_real(f)).into_iter().enumerate() {
            let c = net.layers[i].spec.out_c;
            for (k, v) in y.iter().enumerate() {
                if !v.is_finite() {
                    return Err(ExportError::NonFinite { layer: i, what: "activations" });
                }
                let r = &mut ranges[i][k % c];
                r.0 = r.0.min(*v);
                r.1 = r.1.max(*v);
            }
        }
    }
    Ok(ranges)
}

/// Quantize `net` with activation ranges measured on `calibration` frames.
pub fn quantize(
    net: &FloatNetwork,
    calibration: &[Vec<u8>],
    name: &str,
) -> Result<QuantizedModel, ExportError> {
    let ranges = calibrate(net, calibration)?;
    quantize_with_ranges(net, &ranges, name)
}

/// Quantize `net` with given per-layer, per-channel output ranges (as QAT trained
/// them). Inner layers use the range over all channels; the head one range per map.
pub fn quantize_with_ranges(
    net: &FloatNetwork,
    ranges: &Ranges,
    name: &str,
) -> Result<QuantizedModel, ExportError> {
    let n = net.layers.len();
    if ranges.len() != n || ranges.iter().zip(&net.layers).any(|(r, l)| r.len() != l.spec.out_c) {
        return Err(ExportError::Shape {
            layer: ranges.len().min(n),
            what: "ranges do not match the layers",
        });
    }
    let shapes = net.shapes();
    let inner = |i: usize| {
        let l = &net.layers[i];
        let lo = ranges[i].iter().map(|r| r.0).fold(f32::MAX, f32::min);
        let hi = ranges[i].iter().map(|r| r.1).fold(f32::MIN, f32::max);
        (if l.spec.relu { 0.0 } else { lo }, hi)
    };
    let shared = shared_activations(&net.layers);
    let mut layers: Vec<QuantLayer> = Vec::with_capacity(n);
    for (i, l) in net.layers.iter().enumerate() {
        let out_q: Vec<(f32, i32)> = if i + 1 == n {
            ranges[i].iter().map(|&(lo, hi)| asymmetric(lo, hi)).collect()
        } else {
            let (lo, hi) = (0..n)
                .filter(|&j| shared[j] == shared[i])
                .map(inner)
                .fold((f32::MAX, f32::MIN), |a, b| (a.0.min(b.0), a.1.max(b.1)));
            vec![asymmetric(lo, hi); l.spec.out_c]
        };
        let (in_scale, in_hw) = match l.spec.input_buffer(i) {
            0 => (INPUT_SCALE, net.input),
            b => (layers[b - 1].out_q[0].0, shapes[b - 1]),
        };
        layers.push(quantize_layer(l, in_scale, (in_hw, shapes[i]), out_q));
    }
    Ok(QuantizedModel {
        name: name.to_string(),
        width: net.width,
        representation: net.representation,
        input: net.input,
        layers,
        verifier: None,
        pieces: false,
    })
}

/// For each layer, the first layer whose output quantization it shares: a 1x1 reads
/// its main input and its context with one scale and zero point, so the layers writing
/// them are quantized together (with the union of their ranges).
pub fn shared_activations(layers: &[FloatLayer]) -> Vec<usize> {
    shared_of(layers.iter().map(|l| l.spec))
}

/// [`shared_activations`] of layer descriptions.
pub fn shared_of(specs: impl Iterator<Item = LayerSpec>) -> Vec<usize> {
    let specs: Vec<LayerSpec> = specs.collect();
    let mut group: Vec<usize> = (0..specs.len()).collect();
    let find = |g: &[usize], mut i: usize| {
        while g[i] != i {
            i = g[i];
        }
        i
    };
    for (i, s) in specs.iter().enumerate() {
        if let (Some(c), Some(b)) = (s.context, s.input_buffer(i).checked_sub(1)) {
            let (a, b) = (find(&group, b), find(&group, c.layer()));
            group[a.max(b)] = a.min(b);
        }
    }
    (0..specs.len()).map(|i| find(&group, i)).collect()
}

/// Give the layers that share an output quantization ([`shared_activations`]) the
/// union of their ranges, in every channel: what the exporter quantizes them with, so
/// that fake quantization in training sees the same grid.
pub fn share_ranges(layers: &[FloatLayer], ranges: &mut Ranges) {
    let shared = shared_activations(layers);
    let n = layers.len().min(ranges.len());
    for g in 0..n {
        let members: Vec<usize> = (0..n).filter(|&j| shared[j] == g && j + 1 < layers.len()).collect();
        if members.len() < 2 {
            continue;
        }
        let union = members
            .iter()
            .flat_map(|&j| ranges[j].iter().copied())
            .fold((f32::MAX, f32::MIN), |a, b| (a.0.min(b.0), a.1.max(b.1)));
        for &j in &members {
            ranges[j].iter_mut().for_each(|r| *r = union);
        }
    }
}

/// One layer: weights symmetric per output channel, bias at `in_scale · s_w`, the
/// requantization multiplier for `out_q`.
fn quantize_layer(
    l: &FloatLayer,
    in_scale: f32,
    (in_hw, out_hw): ((usize, usize), (usize, usize)),
    out_q: Vec<(f32, i32)>,
) -> QuantLayer {
    let per = l.spec.weights_per_channel();
    let mut weights = Vec::with_capacity(l.weights.len());
    let (mut bias, mut multiplier, mut shift, mut weight_scale) = (vec![], vec![], vec![], vec![]);
    for ((ws_f, &b_f), &(out_s, _)) in l.weights.chunks_exact(per.max(1)).zip(&l.bias).zip(&out_q) {
        let max_abs = ws_f.iter().fold(0f32, |m, v| m.max(v.abs()));
        let s_w = if max_abs > 0.0 { max_abs / 127.0 } else { 1.0 };
        weights.extend(ws_f.iter().map(|v| (v / s_w).round().clamp(-127.0, 127.0) as i8));
        let b = (b_f as f64 / (in_scale as f64 * s_w as f64)).round();
        bias.push(b.clamp(i32::MIN as f64, i32::MAX as f64) as i32);
        let (m, s) = quantize_multiplier(in_scale as f64 * s_w as f64 / out_s as f64);
        multiplier.push(m);
        shift.push(s);
        weight_scale.push(s_w);
    }
    QuantLayer { spec: l.spec, in_hw, out_hw, weights, bias, multiplier, shift, weight_scale, out_q }
}

/// How a verifier pools its candidates (see `milsd_core::format::Verifier`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pooling {
    /// Candidates re-scored.
    pub candidates: usize,
    /// Points sampled per candidate.
    pub samples: usize,
    /// Max-pooling bins.
    pub bins: usize,
    /// The sampled backbone layer (the one before the head).
    pub source_layer: usize,
}

/// Quantize a float verifier MLP (1x1 layers over real-valued features): fold each
/// input's scale into the first layer, quantize every layer per output channel, and
/// give each layer's output the int8 range `ranges[j]` (min, max over calibration).
pub fn quantize_verifier(
    mlp: &[FloatLayer],
    feature_scales: &[f32],
    ranges: &[(f32, f32)],
    pooling: Pooling,
) -> Result<QuantVerifier, ExportError> {
    let Pooling { candidates, samples, bins, source_layer } = pooling;
    if mlp.is_empty() || ranges.len() != mlp.len() || mlp[0].spec.in_c != feature_scales.len() {
        return Err(ExportError::Shape { layer: 0, what: "verifier layers, ranges and features disagree" });
    }
    let mut layers = Vec::with_capacity(mlp.len());
    let mut in_scale = 1.0;
    for (j, (l, &(lo, hi))) in mlp.iter().zip(ranges).enumerate() {
        let mut l = l.clone();
        if j == 0 {
            for row in l.weights.chunks_exact_mut(l.spec.in_c) {
                for (w, s) in row.iter_mut().zip(feature_scales) {
                    *w *= s;
                }
            }
        }
        if l.weights.iter().chain(&l.bias).any(|v| !v.is_finite()) {
            return Err(ExportError::NonFinite { layer: j, what: "verifier weights" });
        }
        let q = asymmetric(if l.spec.relu { 0.0 } else { lo }, hi);
        layers.push(quantize_layer(&l, in_scale, ((1, 1), (1, 1)), vec![q; l.spec.out_c]));
        in_scale = q.0;
    }
    Ok(QuantVerifier {
        candidates,
        samples,
        bins,
        source_layer,
        feature_scales: feature_scales.to_vec(),
        layers,
    })
}
