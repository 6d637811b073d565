//! Training the LoI verifier on a frozen int8 backbone (`milsd train-verifier`).
//!
//! The backbone is the exported `.milsd` model itself, run by `milsd-core`: the
//! candidates and their features are exactly what the device computes. Per frame the
//! decoder's best `candidates` are labelled by greedy one-to-one matching with the
//! ground truth at squared endpoint distance < 10 (the sAP10 rule); their features are
//! pooled with `milsd_core::verify` and quantized with per-feature scales set from the
//! data (max |x| / 127), and an MLP is trained on the quantized values with BCE.
//! Export folds the scales into its first layer and quantizes it int8 (PTQ on the same
//! features) into the model's verifier section.

use crate::TrainError;
use crate::data::Frame;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use milsd_core::pipeline::detect;
use milsd_core::verify::{GEOMETRY, Sampling, features_f32, quantize};
use milsd_core::{DecodeOptions, Engine, LayerSpec, Model, Plan, Segment};
use milsd_eval::{ImageEval, true_positives};
use milsd_export::{FloatLayer, Pooling, QuantizedModel, quantize_verifier, write_model};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;

/// How the verifier is built and trained.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VerifierConfig {
    /// Candidates re-scored per frame (the paper: 150; 300, the decoder's whole list,
    /// measured better on York Urban, whose dense labels need the recall).
    pub candidates: usize,
    /// Points sampled along a candidate (32).
    pub samples: usize,
    /// Max-pooling bins (4).
    pub bins: usize,
    /// Hidden layer widths (W=4: 256, 128).
    pub hidden: [usize; 2],
    /// Training epochs over the candidate set.
    pub epochs: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Mini-batch size.
    pub batch: usize,
    /// Seed of initialisation and shuffling.
    pub seed: u64,
}

impl VerifierConfig {
    /// The paper's verifier, with hidden widths scaled to the backbone's width.
    pub fn for_width(width: u8) -> Self {
        let hidden = if width >= 4 { [256, 128] } else { [64, 32] };
        VerifierConfig {
            candidates: 300,
            samples: 32,
            bins: 4,
            hidden,
            epochs: 60,
            lr: 1e-3,
            batch: 256,
            seed: 42,
        }
    }
}

/// Candidate features (real-valued) and labels.
#[derive(Debug, Clone, Default)]
pub struct CandidateSet {
    /// Features per candidate.
    pub features: usize,
    /// `len × features` values.
    pub x: Vec<f32>,
    /// 1 for a true positive at sAP10, else 0.
    pub y: Vec<f32>,
}

impl CandidateSet {
    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.y.len()
    }
    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }
    /// Fraction of true positives.
    pub fn positive_rate(&self) -> f64 {
        self.y.iter().map(|&v| v as f64).sum::<f64>() / self.len().max(1) as f64
    }
}

/// Decode each frame with the int8 `model` and collect its best candidates' features
/// and sAP10 labels.
pub fn collect(
    model: &Model<'_>,
    frames: &[Frame],
    cfg: &VerifierConfig,
) -> Result<CandidateSet, TrainError> {
    let n = model.layer_count();
    let src = model.layer(n.saturating_sub(2)).ok_or_else(|| TrainError::Config("model too small".into()))?;
    let features = (src.spec.out_c + model.head().spec.out_c) * cfg.bins + GEOMETRY;
    let sampling = Sampling { samples: cfg.samples, bins: cfg.bins, head_width: model.head().out_w };
    let mut arena = vec![0u32; Plan::plain(model).arena_bytes().div_ceil(4)];
    let mut engine = Engine::new(model, bytemuck::cast_slice_mut(&mut arena))
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let opts = DecodeOptions { top_k: cfg.candidates, ..DecodeOptions::for_model(model) };
    let mut set = CandidateSet { features, ..Default::default() };
    // Room for every peak ranked, as `milsd detect --verify` decodes (a model that links
    // pieces ranks a third more than the candidates).
    let mut segs = vec![Segment::default(); opts.peaks()];
    let mut row = vec![0f32; features];
    for f in frames {
        let k = detect(&mut engine, &f.pixels, &opts, &mut [], &mut [], &mut segs)
            .map_err(|e| TrainError::Config(e.to_string()))?;
        let Some(grids) = engine.loi_grids() else { break };
        let img = ImageEval {
            gt: f.lines.iter().map(|l| l.map(|v| v as f64)).collect(),
            pred: segs[..k].iter().map(|s| [s.x1, s.y1, s.x2, s.y2].map(|v| v as f64)).collect(),
            scores: segs[..k].iter().map(|s| s.score as f64).collect(),
        };
        for (s, tp) in segs[..k].iter().zip(true_positives(&img, 10.0)) {
            features_f32(sampling, s, [&grids[0], &grids[1]], &mut row);
            set.x.extend_from_slice(&row);
            set.y.push(if tp { 1.0 } else { 0.0 });
        }
    }
    Ok(set)
}

/// Per-feature symmetric int8 scales: max |x| / 127 over the set.
pub fn feature_scales(set: &CandidateSet) -> Vec<f32> {
    let mut s = vec![1e-6f32; set.features];
    for row in set.x.chunks_exact(set.features) {
        for (s, v) in s.iter_mut().zip(row) {
            *s = s.max(v.abs() / 127.0);
        }
    }
    s
}

/// The features as the device's int8 MLP sees them: quantized and back to reals.
pub fn quantized(set: &CandidateSet, scales: &[f32]) -> Vec<f32> {
    set.x
        .chunks_exact(set.features)
        .flat_map(|r| r.iter().zip(scales).map(|(&v, &s)| quantize(v, s) as f32 * s))
        .collect()
}

/// The verifier MLP.
#[derive(Module, Debug)]
pub struct Mlp {
    /// Layers; ReLU after all but the last.
    pub layers: Vec<Linear>,
}

impl Mlp {
    fn new(features: usize, hidden: [usize; 2], device: &Device) -> Self {
        let dims = [features, hidden[0], hidden[1], 1];
        Mlp { layers: dims.windows(2).map(|d| LinearConfig::new(d[0], d[1]).init(device)).collect() }
    }

    /// Logits `[batch, 1]`.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(x);
            if i < last {
                x = burn::tensor::activation::relu(x);
            }
        }
        x
    }

    /// The layers as float 1x1 layers (`[out][in]` weights) for export.
    pub fn float_layers(&self) -> Vec<FloatLayer> {
        let last = self.layers.len() - 1;
        self.layers
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let [d_in, d_out] = l.weight.val().dims();
                let w = l.weight.val().into_data().try_to_vec::<f32>().unwrap_or_default(); // [in, out]
                let bias =
                    l.bias.as_ref().map(|b| b.val().into_data().try_to_vec::<f32>().unwrap_or_default());
                let weights = (0..d_out)
                    .flat_map(|o| (0..d_in).map(move |i| (o, i)))
                    .map(|(o, i)| w[i * d_out + o])
                    .collect();
                FloatLayer {
                    spec: LayerSpec::conv1x1(d_in, d_out, i < last),
                    weights,
                    bias: bias.unwrap_or_else(|| vec![0.0; d_out]),
                }
            })
            .collect()
    }
}

/// Binary cross-entropy with logits, mean over the batch.
fn bce(logits: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    let soft = logits.clone().abs().neg().exp().log1p() + logits.clone().clamp_min(0.0);
    (soft - logits * y).mean()
}

/// Train the MLP on quantized features `x` (rows of `features`) and labels `y`;
/// returns it and the mean loss of each epoch.
pub fn train_mlp(
    x: &[f32],
    y: &[f32],
    features: usize,
    cfg: &VerifierConfig,
    device: &Device,
) -> (Mlp, Vec<f64>) {
    device.seed(cfg.seed);
    let mut model = Mlp::new(features, cfg.hidden, device);
    let mut optim = AdamConfig::new().init();
    let n = y.len();
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let mut losses = Vec::with_capacity(cfg.epochs);
    for _ in 0..cfg.epochs {
        order.shuffle(&mut rng);
        let (mut sum, mut batches) = (0.0, 0);
        for chunk in order.chunks(cfg.batch.max(1)) {
            let xb: Vec<f32> =
                chunk.iter().flat_map(|&i| x[i * features..(i + 1) * features].iter().copied()).collect();
            let yb: Vec<f32> = chunk.iter().map(|&i| y[i]).collect();
            let xt = Tensor::from_data(TensorData::new(xb, [chunk.len(), features]), device);
            let yt = Tensor::from_data(TensorData::new(yb, [chunk.len(), 1]), device);
            let loss = bce(model.forward(xt), yt);
            sum += loss.clone().into_scalar::<f32>() as f64;
            batches += 1;
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(cfg.lr, model, grads);
        }
        losses.push(sum / batches.max(1) as f64);
    }
    (model, losses)
}

/// Each layer's output range of the float MLP over `x` (for PTQ).
pub fn activation_ranges(layers: &[FloatLayer], x: &[f32], features: usize) -> Vec<(f32, f32)> {
    let mut ranges = vec![(0f32, 0f32); layers.len()];
    for row in x.chunks_exact(features) {
        let mut a = row.to_vec();
        for (l, r) in layers.iter().zip(ranges.iter_mut()) {
            let n_in = l.spec.in_c;
            a = (0..l.spec.out_c)
                .map(|o| {
                    let v = l.bias[o]
                        + l.weights[o * n_in..(o + 1) * n_in].iter().zip(&a).map(|(w, v)| w * v).sum::<f32>();
                    if l.spec.relu { v.max(0.0) } else { v }
                })
                .collect();
            for &v in &a {
                *r = (r.0.min(v), r.1.max(v));
            }
        }
    }
    ranges
}

/// The backbone `model` with the trained MLP as its verifier section, as `.milsd` bytes.
pub fn export_with_verifier(
    model: &Model<'_>,
    mlp: &Mlp,
    scales: &[f32],
    x: &[f32],
    cfg: &VerifierConfig,
) -> Result<Vec<u8>, TrainError> {
    let layers = mlp.valid().float_layers();
    let ranges = activation_ranges(&layers, x, scales.len());
    let source = model.layer_count() - 2;
    let v = quantize_verifier(
        &layers,
        scales,
        &ranges,
        Pooling { candidates: cfg.candidates, samples: cfg.samples, bins: cfg.bins, source_layer: source },
    )?;
    let mut q = QuantizedModel::from_model(model);
    q.verifier = Some(v);
    Ok(write_model(&q)?)
}
