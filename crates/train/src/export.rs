//! From a trained burn model to the engine: BN folded with the running statistics,
//! weights re-laid from burn's `[O, I, kh, kw]` to the engine's `[O][ky][kx][I]`,
//! activation ranges calibrated (PTQ) or taken from QAT, then the `.milsd` bytes.

use crate::TrainError;
use crate::model::{MilsdNet, NetConfig, fold_bn};
use crate::quant::FakeQuant;
use burn::tensor::Tensor;
use milsd_export::{
    FloatLayer, FloatNetwork, QuantizedModel, calibrate, quantize_with_ranges, share_ranges, write_model,
};

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default()
}

/// `[O, I, kh, kw]` → `[O][kh][kw][I]`.
fn ohwi(w: Tensor<4>) -> Vec<f32> {
    let [o, i, kh, kw] = w.dims();
    let v = to_vec(w);
    let mut out = vec![0f32; v.len()];
    for oc in 0..o {
        for ic in 0..i {
            for y in 0..kh {
                for x in 0..kw {
                    out[((oc * kh + y) * kw + x) * i + ic] = v[((oc * i + ic) * kh + y) * kw + x];
                }
            }
        }
    }
    out
}

/// The model as a float network with BN folded (what the exporter and the float
/// reference run).
pub fn to_float_network(model: &MilsdNet, cfg: &NetConfig) -> FloatNetwork {
    let specs = cfg.layers();
    // (weights, bias) of every convolution in order: the BN-folded body, then the head.
    let body = model.layers.iter().map(|l| {
        let (w, b) = fold_bn(l);
        (ohwi(w), to_vec(b))
    });
    let head_out = model.head.weight.val().dims()[0];
    let head_bias = model.head.bias.as_ref().map(|b| to_vec(b.val())).unwrap_or_else(|| vec![0.0; head_out]);
    let head = std::iter::once((ohwi(model.head.weight.val()), head_bias));
    let layers = body
        .chain(head)
        .zip(specs)
        .map(|((weights, bias), spec)| FloatLayer { spec, weights, bias })
        .collect();
    let input = (cfg.input, cfg.input);
    FloatNetwork { input, width: cfg.width as u8, representation: cfg.repr.repr(), layers }
}

/// Calibrate activation ranges of the BN-folded model on frames (PTQ, and the start of QAT).
pub fn calibrate_model(
    model: &MilsdNet,
    cfg: &NetConfig,
    frames: &[Vec<u8>],
) -> Result<FakeQuant, TrainError> {
    let net = to_float_network(model, cfg);
    let mut ranges = calibrate(&net, frames)?;
    share_ranges(&net.layers, &mut ranges);
    Ok(FakeQuant { ranges })
}

/// Export to `.milsd` bytes with the given ranges (from QAT or [`calibrate_model`]).
pub fn export_model(
    model: &MilsdNet,
    cfg: &NetConfig,
    fq: &FakeQuant,
    name: &str,
) -> Result<Vec<u8>, TrainError> {
    let q = quantize_with_ranges(&to_float_network(model, cfg), &fq.ranges, name)?;
    Ok(write_model(&QuantizedModel { pieces: cfg.pieces, ..q })?)
}
