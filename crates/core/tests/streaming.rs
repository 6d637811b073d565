//! Row-band streaming: the streamed run gives bit-identical segments to the plain run
//! (every representation, W=1 and W=4, many band heights, with and without TTA), and
//! the planned arena equals a hand count.

use milsd_core::decode::TtaAccumulator;
use milsd_core::pipeline::detect;
use milsd_core::stream::{StreamConfig, StreamEngine, StreamPlan};
use milsd_core::{DecodeOptions, Engine, EngineError, Model, Plan, Representation, Segment};
use milsd_export::network::Arch;
use milsd_export::{FloatNetwork, QuantizedModel, quantize, write_model};
use support::{frame, random_model, random_model_of};

mod support;

fn bits(segs: &[Segment]) -> Vec<[u32; 5]> {
    segs.iter().map(|s| [s.x1, s.y1, s.x2, s.y2, s.score].map(f32::to_bits)).collect()
}

fn plain(model: &Model<'_>, pixels: &[u8], opts: &DecodeOptions, tta: bool) -> Vec<[u32; 5]> {
    let mut arena = vec![0u32; Plan::plain(model).arena_bytes().div_ceil(4)];
    let mut engine = Engine::new(model, bytemuck::cast_slice_mut(&mut arena)).unwrap();
    let head = model.head();
    let mut acc =
        vec![0i16; if tta { TtaAccumulator::len_for(head.out_h, head.out_w, head.spec.out_c) } else { 0 }];
    let mut linker = vec![0u16; 2 * head.out_h * head.out_w];
    let mut out = vec![Segment::default(); opts.peaks()];
    let n = detect(&mut engine, pixels, opts, &mut acc, &mut linker, &mut out).unwrap();
    bits(&out[..n])
}

fn streamed(model: &Model<'_>, pixels: &[u8], opts: &DecodeOptions, config: StreamConfig) -> Vec<[u32; 5]> {
    let mut arena = vec![0u32; StreamPlan::new(model, config).arena_bytes().div_ceil(4)];
    let mut engine = StreamEngine::new(model, bytemuck::cast_slice_mut(&mut arena), config).unwrap();
    let head = model.head();
    let mut linker = vec![0u16; 2 * head.out_h * head.out_w];
    let mut out = vec![Segment::default(); opts.peaks()];
    let n = engine.detect(pixels, opts, &mut linker, &mut out).unwrap();
    bits(&out[..n])
}

/// Compare plain and streamed for each band height; returns the segment count.
fn check(bytes: &[u8], bands: &[usize], tta: bool, opts: &DecodeOptions) -> usize {
    let model = Model::parse(bytes).unwrap();
    let pixels = frame(3);
    let want = plain(&model, &pixels, opts, tta);
    for &band in bands {
        let config = StreamConfig { band_rows: band, tta, top_k: opts.top_k, verify: opts.verify };
        let got = streamed(&model, &pixels, opts, config);
        assert_eq!(got, want, "band {band}, tta {tta}: {} segments against {}", got.len(), want.len());
    }
    want.len()
}

const BANDS: &[usize] = &[1, 2, 3, 5, 8, 17, 64, 128, 1000];

#[test]
fn streamed_equals_plain_v6_w1() {
    let bytes = random_model(1, Representation::FClip, 7);
    let wide = DecodeOptions { threshold: 0.0, top_k: 300, ..Default::default() };
    assert!(check(&bytes, BANDS, false, &wide) > 50);
    // A short list that fills early: ranking and displacement from the list must agree.
    let short = DecodeOptions { threshold: 0.0, top_k: 17, ..Default::default() };
    assert_eq!(check(&bytes, BANDS, false, &short), 17);
    let nms = DecodeOptions { threshold: 0.0, segment_nms: Some(4.0), ..Default::default() };
    check(&bytes, &[1, 4], false, &nms);
    // Piece linking runs after both decoders alike, over a third more peaks, for a model
    // marked as trained on pieces.
    let mut pieces = QuantizedModel::from_model(&Model::parse(&bytes).unwrap());
    pieces.pieces = true;
    let pieces = write_model(&pieces).unwrap();
    let link = DecodeOptions { threshold: 0.0, ..DecodeOptions::for_model(&Model::parse(&pieces).unwrap()) };
    assert_eq!(link.peaks(), 400);
    assert_eq!(check(&pieces, &[1, 4], false, &link), 300, "a list refilled to top_k");
    check(&pieces, &[1], true, &link);
}

#[test]
fn streamed_equals_plain_v2_and_v1() {
    let wide = DecodeOptions { threshold: 0.0, ..Default::default() };
    assert!(check(&random_model(1, Representation::CenterDisplacement, 3), BANDS, false, &wide) > 50);
    // v1 keeps the whole heatmap (the linker needs it); a random map whose line cells
    // (probability at least one half) form many components.
    let v1 = DecodeOptions { threshold: 0.0, ..Default::default() };
    assert!(check(&random_model(1, Representation::Heatmap, 2), &[1, 3, 128], false, &v1) > 50);
}

#[test]
fn streamed_equals_plain_with_tta() {
    let wide = DecodeOptions { threshold: 0.0, ..Default::default() };
    assert!(check(&random_model(1, Representation::FClip, 9), &[1, 3, 128], true, &wide) > 50);
    assert!(check(&random_model(1, Representation::CenterDisplacement, 2), &[2], true, &wide) > 50);
}

#[test]
fn streamed_equals_plain_w4() {
    let wide = DecodeOptions { threshold: 0.0, ..Default::default() };
    assert!(check(&random_model(4, Representation::FClip, 1), &[1, 6], false, &wide) > 50);
}

#[test]
fn streamed_equals_plain_dilated() {
    // Dilated rings hold 2d + 1 rows; bands smaller and larger than the dilation.
    let wide = DecodeOptions { threshold: 0.0, ..Default::default() };
    for arch in [Arch::D321, Arch::D521] {
        assert!(check(&random_model_of(1, Representation::FClip, arch, 5), BANDS, false, &wide) > 50);
        assert!(check(&random_model_of(1, Representation::FClip, arch, 6), &[1, 4], true, &wide) > 50);
    }
    assert!(check(&random_model_of(4, Representation::FClip, Arch::D321, 8), &[1, 7], false, &wide) > 50);
}

#[test]
fn streamed_equals_plain_context() {
    // The context path: a branch point (layer 1's output read by layers 2 and 6) whose
    // ring serves two readers far apart, and a 1x1 reading a 16x16 context upsampled x4.
    let wide = DecodeOptions { threshold: 0.0, ..Default::default() };
    let ctx = |w, repr, seed| random_model_of(w, repr, Arch::Context, seed);
    assert!(check(&ctx(1, Representation::FClip, 5), BANDS, false, &wide) > 50);
    assert!(check(&ctx(1, Representation::FClip, 6), &[1, 4], true, &wide) > 50);
    assert!(check(&ctx(2, Representation::CenterDisplacement, 8), &[1, 7], false, &wide) > 50);
}

/// The rows each of a plan's rings holds, in ring order, for the hand counts below.
fn ring_rows(plan: &StreamPlan) -> Vec<usize> {
    (0..plan.ring_count()).map(|i| plan.ring_rows(i)).collect()
}

#[test]
fn streamed_arena_equals_hand_count_context() {
    // The context model at W=1 (layers: L0, L1, the context C0–C3, L2–L4, the 1x1, the
    // head), one head row per step. Rings, rows × row bytes:
    //   frame, L0 out (as the paper's network):           3 × 256 + 3 × 1024 =  3840
    //   L1 out (64·16), read by C0 (stride 2) and L2:                16 × 1024 = 16384
    //     the first 1x1 row needs C3 row 0 → C2 rows 0..3 (dilation 2) → C1 rows 0..4
    //     → C0 rows 0..8 → L1 rows 0..16, while L2 still reads from row 0;
    //   C0 out (32·32), C1 out (16·32), read by stride-2 / 3x3: 3 × 1024 + 3 × 512 = 4608
    //   C2 out, read at dilation 2:                                   5 × 512 = 2560
    //   C3 out, read by the 1x1 one row at a time (row y >> 2):       1 × 512 =  512
    //   L2, L3 out (64·32), read by 3x3:                         2 × 3 × 2048 = 12288
    //   L4 fused with the 1x1 (one chunk), the 1x1 out, the head: 256 + 2 × 512 + 3 × 512
    // Ranking keys 300 × 4; im2col patch 9·32 i16.
    let bytes = random_model_of(1, Representation::FClip, Arch::Context, 7);
    let model = Model::parse(&bytes).unwrap();
    let plan = StreamPlan::new(&model, StreamConfig::default());
    let rows = ring_rows(&plan);
    assert_eq!(rows, [3, 3, 16, 3, 3, 5, 1, 3, 3, 0, 2, 3]);
    let rings = 3840 + 16_384 + 4608 + 2560 + 512 + 12_288 + 256 + 1024 + 1536;
    assert_eq!(plan.arena_bytes(), rings + 1200 + 576);
    assert_eq!(plan.arena_bytes(), 44_784);
    // The plain plan holds layer 1's output (64² · 16) and C3's (16² · 32) for the
    // whole run below the ping-pong region of the rest, whose largest pair is L2's and
    // L3's outputs (64² · 32 each); the patch follows.
    let plain = Plan::plain(&model);
    assert_eq!((plain.buffer(2).offset, plain.buffer(6).offset), (0, 65_536));
    assert_eq!(plain.arena_bytes(), 65_536 + 8192 + 2 * 131_072 + 576);
}

#[test]
fn streamed_equals_plain_one_layer_dilated() {
    // Each layer alone at a dilation larger than the band and than 2: a row near the top
    // (bottom) border reads lower (higher) rows than the rows below (above) it, which the
    // rings must keep; the stride-2 layers and the upsampling head included.
    let wide = DecodeOptions { threshold: 0.0, ..Default::default() };
    for (layer, d) in [(0, 2), (1, 3), (2, 5), (3, 5), (4, 5), (6, 2)] {
        let mut net = FloatNetwork::milsd_random(1, Representation::FClip, Arch::Paper, 5);
        net.layers[layer].spec.dilation = d;
        let bytes = write_model(&quantize(&net, &[frame(0), frame(5)], "dilated").unwrap()).unwrap();
        assert!(check(&bytes, &[1, 2, 3, 17], false, &wide) > 50, "layer {layer} at dilation {d}");
    }
}

#[test]
fn streamed_arena_equals_hand_count_dilated() {
    // As the W=1 hand count below, but the three stride-1 3x3 layers read 2d + 1 rows of
    // their input rings (of 1024, 2048, 2048 bytes): d321 holds 7, 5, 3 rows; d521 11, 5, 3.
    let common = 768 + 3072 + 256 + 1024 + 1536 + 1200 + 576;
    for (arch, rows, inner) in [
        (Arch::D321, [3, 3, 7, 5, 3, 0, 2, 3], 7 * 1024 + (5 + 3) * 2048),
        (Arch::D521, [3, 3, 11, 5, 3, 0, 2, 3], 11 * 1024 + (5 + 3) * 2048),
    ] {
        let bytes = random_model_of(1, Representation::FClip, arch, 7);
        let model = Model::parse(&bytes).unwrap();
        let plan = StreamPlan::new(&model, StreamConfig::default());
        let got = ring_rows(&plan);
        assert_eq!(got, rows, "{arch:?}");
        assert_eq!(plan.arena_bytes(), common + inner, "{arch:?}");
    }
}

#[test]
fn streamed_arena_equals_hand_count_dilated_w4() {
    // The W=4 long-lines network (d321), one head row per step. Rings, rows × row bytes:
    // the frame 3 × 256, L0 out (128·32) 3 × 4096, L1 out (64·64) read at dilation 3
    // 7 × 4096, L2 out (64·128) at dilation 2 5 × 8192, L3 out 3 × 8192, L4 fused with
    // the 1x1 (one chunk of 8 pixels · 128), the 1x1 out (64·32) 2 × 2048, the head
    // 3 × 512; ranking keys 300 × 4; im2col patch 9·128 i16.
    let bytes = random_model_of(4, Representation::FClip, Arch::D321, 7);
    let model = Model::parse(&bytes).unwrap();
    let plan = StreamPlan::new(&model, StreamConfig::default());
    let rows = ring_rows(&plan);
    assert_eq!(rows, [3, 3, 7, 5, 3, 0, 2, 3]);
    let rings = 768 + 3 * 4096 + 7 * 4096 + 5 * 8192 + 3 * 8192 + 1024 + 2 * 2048 + 3 * 512;
    assert_eq!(plan.arena_bytes(), rings + 1200 + 2304);
    assert_eq!(plan.arena_bytes(), 117_424);
}

#[test]
fn streamed_equals_plain_default_model() {
    let bytes =
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/milsd-w1-v6.milsd")).unwrap();
    let opts = DecodeOptions::default();
    assert!(check(&bytes, &[1, 2, 7, 128], false, &opts) > 10);
    check(&bytes, &[1], true, &opts);
}

#[test]
fn streamed_equals_plain_shipped_models_with_the_verifier() {
    // Each with its own decoding (the long-lines model links its pieces).
    for name in ["milsd-w1-v6.milsd", "milsd-w4-v6.milsd", "milsd-w1-v6-long.milsd", "milsd-w4-v6-long.milsd"]
    {
        let path = format!("{}/../../models/{name}", env!("CARGO_MANIFEST_DIR"));
        let bytes = std::fs::read(&path).unwrap();
        let opts = DecodeOptions { verify: true, ..DecodeOptions::for_model(&Model::parse(&bytes).unwrap()) };
        assert!(check(&bytes, &[1, 3], false, &opts) > 10, "{name}");
        assert!(check(&bytes, &[1], true, &opts) > 10, "{name} with TTA");
    }
}

#[test]
fn streamed_arena_equals_hand_count_w1() {
    let bytes = random_model(1, Representation::FClip, 7);
    let model = Model::parse(&bytes).unwrap();
    let plan = StreamPlan::new(&model, StreamConfig::default());
    // Rings (rows × row bytes) for one head row per step:
    //   frame rows, read by the stride-2 layer 0:   3 × 256·1  =   768
    //   layer 0 out (128·8), read by stride-2 L1:   3 × 1024   =  3072
    //   layer 1 out (64·16), read by 3x3 L2:        3 × 1024   =  3072
    //   layer 2, 3 out (64·32), read by 3x3:    2 × 3 × 2048   = 12288
    //   layer 4 out, fused with the 1x1 after it: one chunk of 8 pixels · 32 = 256
    //   reduce out (64·8), read by the upsampling head: 2 × 512 = 1024
    //   head out (128·4), rows y−1..y+1 for the decoder: 3 × 512 = 1536
    // Ranking keys 300 × 4 = 1200; im2col patch 9·32 i16 = 576.
    let rows = ring_rows(&plan);
    assert_eq!(rows, [3, 3, 3, 3, 3, 0, 2, 3]);
    assert_eq!(plan.arena_bytes(), 768 + 3072 + 3072 + 12_288 + 256 + 1024 + 1536 + 1200 + 576);
    assert_eq!(plan.arena_bytes(), 23_792);
    // Two head rows per step. Layer 0 computes two rows at once (frame rows 2r−1..2r+3:
    // 5); layer 1's first band is rows 0–1 (reading rows 0..3: 4); below the head the
    // demand is one row at a time (two head rows need one new reduce row: 3, 3, 3); the
    // fused chunk has no rows (0); head rows 2k, 2k+1 read reduce rows
    // k−1..k+1 (3); the decoder holds the band and a row either side (4).
    let band2 = StreamPlan::new(&model, StreamConfig { band_rows: 2, ..Default::default() });
    let rows2 = ring_rows(&band2);
    assert_eq!(rows2, [5, 4, 3, 3, 3, 0, 3, 4]);
    // TTA: the head ring holds one band, the accumulator 128²·4 i16, no ranking keys.
    let tta = StreamPlan::new(&model, StreamConfig { tta: true, ..Default::default() });
    assert_eq!(tta.ring_rows(7), 1);
    assert_eq!(tta.arena_bytes(), 23_792 - 1536 + 512 - 1200 + 131_072);
}

#[test]
fn streamed_engine_refuses_small_arena() {
    let bytes = random_model(1, Representation::FClip, 7);
    let model = Model::parse(&bytes).unwrap();
    let mut arena = vec![0u32; 100];
    let err = StreamEngine::new(&model, bytemuck::cast_slice_mut(&mut arena), StreamConfig::default()).err();
    assert_eq!(err, Some(EngineError::ArenaTooSmall { need: 23_792, have: 400 }));
    let mut arena = vec![0u32; 23_792 / 4];
    let mut engine =
        StreamEngine::new(&model, bytemuck::cast_slice_mut(&mut arena), StreamConfig::default()).unwrap();
    let err = engine.detect(&[0; 100], &DecodeOptions::default(), &mut [], &mut [Segment::default(); 4]);
    assert_eq!(err, Err(EngineError::InputSize { expected: 65_536, found: 100 }));
}
