//! The LoI verifier: a model with a verifier section re-scores its candidates the same
//! way in the plain and the streamed engine (with and without TTA), the int8 MLP
//! tracks its float twin, and the result is sorted best first.

use milsd_core::decode::TtaAccumulator;
use milsd_core::pipeline::detect;
use milsd_core::stream::{StreamConfig, StreamEngine, StreamPlan};
use milsd_core::verify::{GEOMETRY, PRIOR_LENGTH, Sampling, features_f32, length_prior, quantize};
use milsd_core::{DecodeOptions, Engine, Model, Plan, Representation, Segment};
use milsd_export::{FloatLayer, Pooling, QuantizedModel, quantize_verifier, write_model};
use support::{dense, frame, random_model};

mod support;

fn forward(mlp: &[FloatLayer], x: &[f32]) -> Vec<Vec<f32>> {
    let mut acts = vec![x.to_vec()];
    for l in mlp {
        let inp = acts.last().unwrap();
        let y: Vec<f32> = (0..l.spec.out_c)
            .map(|o| {
                let v = l.bias[o]
                    + (0..l.spec.in_c).map(|i| l.weights[o * l.spec.in_c + i] * inp[i]).sum::<f32>();
                if l.spec.relu { v.max(0.0) } else { v }
            })
            .collect();
        acts.push(y);
    }
    acts
}

const CANDIDATES: usize = 40;

/// A random W=1 backbone with a random verifier calibrated on its own candidates.
fn model_with_verifier() -> (Vec<u8>, Vec<FloatLayer>) {
    let backbone = random_model(1, Representation::FClip, 11);
    let model = Model::parse(&backbone).unwrap();
    let mut q = QuantizedModel::from_model(&model);
    let mut arena = vec![0u32; Plan::plain(&model).arena_bytes() / 4];
    let mut engine = Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).unwrap();
    let opts = DecodeOptions { threshold: 0.0, ..Default::default() };
    let mut segs = vec![Segment::default(); CANDIDATES];
    let n = detect(&mut engine, &frame(3), &opts, &mut [], &mut [], &mut segs).unwrap();
    let grids = engine.loi_grids().unwrap();
    let sampling = Sampling { samples: 32, bins: 4, head_width: 128 };
    let f = (8 + 4) * 4 + GEOMETRY;
    let mut feats = vec![0f32; f];
    let mut scales = vec![1e-6f32; f];
    let mut xs = Vec::new();
    for s in &segs[..n] {
        features_f32(sampling, s, [&grids[0], &grids[1]], &mut feats);
        for (sc, v) in scales.iter_mut().zip(&feats) {
            *sc = sc.max(v.abs() / 127.0);
        }
        xs.push(feats.clone());
    }
    let mut seed = 7;
    let mlp =
        vec![dense(f, 16, true, &mut seed), dense(16, 8, true, &mut seed), dense(8, 1, false, &mut seed)];
    let mut ranges = vec![(f32::MAX, f32::MIN); mlp.len()];
    for x in &xs {
        for (r, a) in ranges.iter_mut().zip(forward(&mlp, x).iter().skip(1)) {
            for &v in a {
                *r = (r.0.min(v), r.1.max(v));
            }
        }
    }
    q.verifier = Some(
        quantize_verifier(
            &mlp,
            &scales,
            &ranges,
            Pooling { candidates: CANDIDATES, samples: 32, bins: 4, source_layer: 5 },
        )
        .unwrap(),
    );
    (write_model(&q).unwrap(), mlp)
}

fn plain(model: &Model<'_>, pixels: &[u8], opts: &DecodeOptions, tta: bool) -> Vec<Segment> {
    let mut arena = vec![0u32; Plan::plain(model).arena_bytes().div_ceil(4)];
    let mut engine = Engine::new(model, bytemuck::cast_slice_mut(&mut arena)).unwrap();
    let mut acc = vec![0i16; if tta { TtaAccumulator::len_for(128, 128, 4) } else { 0 }];
    let mut out = vec![Segment::default(); opts.peaks()];
    let n = detect(&mut engine, pixels, opts, &mut acc, &mut [], &mut out).unwrap();
    out.truncate(n);
    out
}

fn streamed(model: &Model<'_>, pixels: &[u8], opts: &DecodeOptions, band: usize, tta: bool) -> Vec<Segment> {
    let config = StreamConfig { band_rows: band, tta, top_k: opts.top_k, verify: true };
    let mut arena = vec![0u32; StreamPlan::new(model, config).arena_bytes().div_ceil(4)];
    let mut engine = StreamEngine::new(model, bytemuck::cast_slice_mut(&mut arena), config).unwrap();
    let mut out = vec![Segment::default(); opts.peaks()];
    let n = engine.detect(pixels, opts, &mut [], &mut out).unwrap();
    out.truncate(n);
    out
}

fn bits(s: &[Segment]) -> Vec<[u32; 5]> {
    s.iter().map(|s| [s.x1, s.y1, s.x2, s.y2, s.score].map(f32::to_bits)).collect()
}

#[test]
fn streamed_verifier_equals_plain() {
    let (bytes, _) = model_with_verifier();
    let model = Model::parse(&bytes).unwrap();
    assert_eq!(model.verifier().unwrap().features, 52);
    let pixels = frame(8);
    let opts = DecodeOptions { threshold: 0.0, verify: true, ..Default::default() };
    for tta in [false, true] {
        let want = plain(&model, &pixels, &opts, tta);
        assert_eq!(want.len(), CANDIDATES);
        assert!(want.windows(2).all(|w| w[0].score >= w[1].score), "sorted best first");
        for band in [1, 3, 128] {
            assert_eq!(
                bits(&streamed(&model, &pixels, &opts, band, tta)),
                bits(&want),
                "band {band} tta {tta}"
            );
        }
    }
    // Without `verify` the verifier is not run: the plain top-300.
    let off = DecodeOptions { verify: false, ..opts };
    assert_eq!(plain(&model, &pixels, &off, false).len(), 300);
}

#[test]
fn int8_verifier_tracks_its_float_twin() {
    let (bytes, mlp) = model_with_verifier();
    let model = Model::parse(&bytes).unwrap();
    let pixels = frame(8);
    let unverified = plain(&model, &pixels, &DecodeOptions { threshold: 0.0, ..Default::default() }, false);
    let verified =
        plain(&model, &pixels, &DecodeOptions { threshold: 0.0, verify: true, ..Default::default() }, false);
    // Float twin: features from the same int8 maps, quantized as the device does,
    // through the float MLP.
    let mut arena = vec![0u32; Plan::plain(&model).arena_bytes() / 4];
    let mut engine = Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).unwrap();
    engine.load_frame(&pixels).unwrap();
    engine.run().unwrap();
    let grids = engine.loi_grids().unwrap();
    let v = model.verifier().unwrap();
    let scales = v.feature_scales(&model);
    let sampling = Sampling::of(&model, v);
    let mut feats = vec![0f32; v.features];
    let mut worst = 0f32;
    for cand in &unverified[..CANDIDATES] {
        features_f32(sampling, cand, [&grids[0], &grids[1]], &mut feats);
        let x: Vec<f32> = feats
            .iter()
            .enumerate()
            .map(|(j, &f)| quantize(f, scales.get(j)) as f32 * scales.get(j))
            .collect();
        let logit = forward(&mlp, &x).last().unwrap()[0];
        let p = 1.0 / (1.0 + (-logit).exp());
        let got = verified
            .iter()
            .find(|s| (s.x1, s.y1, s.x2, s.y2) == (cand.x1, cand.y1, cand.x2, cand.y2))
            .unwrap();
        worst = worst.max((got.score - p * length_prior(cand, 128) * cand.score).abs());
    }
    // Three int8 layers: the final score within 0.05 of the float twin's.
    assert!(worst < 0.05, "int8 verifier off by {worst}");
}

#[test]
fn the_length_prior_ranks_short_candidates_lower_and_keeps_long_ones() {
    let seg = |len: f32| Segment { x1: 10.0, y1: 20.0, x2: 10.0 + len, y2: 20.0, score: 0.5 };
    let reference = PRIOR_LENGTH * 128.0;
    for len in [reference, reference + 0.5, 100.0, 300.0] {
        assert_eq!(length_prior(&seg(len), 128), 1.0, "length {len}");
    }
    // The fourth root of the share of the reference length.
    for (len, want) in [(reference / 4.0, 0.5f32.sqrt()), (reference / 16.0, 0.5), (0.0, 0.0)] {
        assert!((length_prior(&seg(len), 128) - want).abs() < 1e-3, "length {len}");
    }
    let priors: Vec<f32> = (0..=64).map(|l| length_prior(&seg(l as f32 * 0.25), 128)).collect();
    assert!(priors.windows(2).all(|w| w[0] <= w[1]), "monotone in the length");
    // In cells of the head grid: the same segment on a grid twice as wide is half as long.
    assert_eq!(length_prior(&seg(reference), 256), length_prior(&seg(reference / 2.0), 128));
}
