//! Decoding a burn model's float maps with the core decoder, and sAP on labelled frames.

use crate::data::Frame;
use crate::model::MilsdNet;
use crate::quant::{FakeQuant, QuantScheme};
use burn::tensor::{Device, Tensor, TensorData};
use milsd_core::decode::decode_any;
use milsd_core::{DecodeOptions, Representation, Segment};
pub use milsd_data::targets::FloatMaps;
use milsd_eval::{ImageEval, Summary, summary};

/// Decode one image's maps (any representation) into segments on the grid.
pub fn decode_maps(maps: &FloatMaps<'_>, opts: &DecodeOptions) -> Vec<Segment> {
    let mut out = vec![Segment::default(); opts.peaks()];
    let mut linker =
        if maps.repr == Representation::Heatmap { vec![0u16; 2 * maps.size * maps.size] } else { vec![] };
    let n = decode_any(maps, opts, &mut linker, &mut out);
    out.truncate(n);
    out
}

/// Run the model (inference mode) on frames (square, of the network's input side), 8 at
/// a time; returns `[maps][S/2][S/2]` per frame. With `quant`, the fake-quantized forward
/// is used.
pub fn predict(
    model: &MilsdNet,
    frames: &[Frame],
    repr: Representation,
    device: &Device,
    quant: Option<(&FakeQuant, QuantScheme)>,
) -> Vec<Vec<f32>> {
    let mut out = Vec::with_capacity(frames.len());
    for chunk in frames.chunks(8) {
        let b = chunk.len();
        let side = chunk.first().map_or(0, Frame::side);
        let x: Vec<f32> = chunk.iter().flat_map(|f| f.pixels.iter().map(|&p| p as f32 / 255.0)).collect();
        let x = Tensor::<4>::from_data(TensorData::new(x, [b, 1, side, side]), device);
        let y = match quant {
            Some((fq, scheme)) => model.forward_quant(x, scheme, fq),
            None => model.forward(x),
        };
        let v = y.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
        let per = repr.maps() * (side / 2) * (side / 2);
        out.extend(v.chunks(per).map(|c| c.to_vec()));
    }
    out
}

/// sAP of the model on labelled frames.
pub fn evaluate(
    model: &MilsdNet,
    frames: &[Frame],
    repr: Representation,
    device: &Device,
    quant: Option<(&FakeQuant, QuantScheme)>,
    opts: &DecodeOptions,
) -> Summary {
    score_maps(&predict(model, frames, repr, device, quant), frames, repr, opts)
}

/// The decoded segments of each frame's maps (from [`predict`]) against its labels, in
/// the 128² space of the metric whatever the head's grid.
pub fn image_evals(
    maps: &[Vec<f32>],
    frames: &[Frame],
    repr: Representation,
    opts: &DecodeOptions,
) -> Vec<ImageEval> {
    frames
        .iter()
        .zip(maps)
        .map(|(f, m)| {
            let size = ((m.len() / repr.maps().max(1)) as f64).sqrt().round() as usize;
            let segs = decode_maps(&FloatMaps { data: m, size, repr }, opts);
            image_eval(f, &to_metric_space(&segs, size))
        })
        .collect()
}

/// Segments on a `grid`² head grid scaled to the 128² space of the metric.
pub fn to_metric_space(segs: &[Segment], grid: usize) -> Vec<Segment> {
    let k = 128.0 / grid.max(1) as f32;
    segs.iter().map(|s| Segment { x1: s.x1 * k, y1: s.y1 * k, x2: s.x2 * k, y2: s.y2 * k, ..*s }).collect()
}

/// A frame's labels and segments decoded on it, for scoring.
pub fn image_eval(frame: &Frame, segs: &[Segment]) -> ImageEval {
    ImageEval {
        gt: frame.lines.iter().map(|l| l.map(|v| v as f64)).collect(),
        pred: segs.iter().map(|s| [s.x1, s.y1, s.x2, s.y2].map(|v| v as f64)).collect(),
        scores: segs.iter().map(|s| s.score as f64).collect(),
    }
}

/// sAP of each frame's maps (from [`predict`]) against its labels.
pub fn score_maps(
    maps: &[Vec<f32>],
    frames: &[Frame],
    repr: Representation,
    opts: &DecodeOptions,
) -> Summary {
    summary(&image_evals(maps, frames, repr, opts))
}
