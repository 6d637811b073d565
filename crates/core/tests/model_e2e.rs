//! Whole-network tests: a randomly initialised W=1 MiLSD network, quantized by the
//! exporter, run by the int8 engine and compared with the float reference.

use milsd_core::{Engine, KernelSet, Model, Plan, Representation};
use milsd_export::network::Arch;
use milsd_export::{FloatNetwork, quantize, write_model};
use support::{frame, random_model};

mod support;

fn w1_model() -> Vec<u8> {
    random_model(1, Representation::FClip, 7)
}

fn run(bytes: &[u8], pixels: &[u8], set: KernelSet) -> Vec<i8> {
    let model = Model::parse(bytes).expect("parse");
    let mut arena = vec![0u32; Plan::plain(&model).arena_bytes().div_ceil(4)];
    let mut engine =
        Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).expect("engine").with_kernels(set);
    engine.load_frame(pixels).expect("frame");
    engine.run().unwrap().data.to_vec()
}

#[test]
fn planned_arena_equals_hand_count_w1() {
    let bytes = w1_model();
    let model = Model::parse(&bytes).unwrap();
    // Tensors (bytes): frame 256²·1 = 65536; L1 128²·8 = 131072; L2 64²·16 = 65536;
    // L3..L5 64²·32 = 131072 each; 1x1 reduce 64²·8 = 32768; head 128²·4 = 65536.
    // Largest input+output pair: L4 (or L5) 131072 + 131072 = 262144.
    // Scratch: im2col patch of the widest 3x3 (in_c 32): 9·32 i16 = 576 bytes,
    // after the activations (262144 is 4-aligned). Total 262720.
    assert_eq!(Plan::plain(&model).arena_bytes(), 262_144 + 576);
    assert_eq!(model.recorded_arena_bytes(), 262_720);
    assert_eq!(model.macs(), 106_037_248);
}

#[test]
fn planned_arena_equals_hand_count_w4() {
    let net = FloatNetwork::milsd_random(4, Representation::FClip, Arch::Paper, 1);
    let q = quantize(&net, &[frame(1)], "random-w4").unwrap();
    let bytes = write_model(&q).unwrap();
    let model = Model::parse(&bytes).unwrap();
    // L1 out 128²·32 = 524288 with frame 65536 → 589824; L2 in 524288 + out 64²·64 = 262144
    // → 786432; L4/L5 64²·128 in + out = 1048576 (the largest). Patch 9·128·2 = 2304.
    assert_eq!(Plan::plain(&model).arena_bytes(), 1_048_576 + 2_304);
    assert!(model.parameters() > 380_000 && model.parameters() < 400_000, "{}", model.parameters());
}

#[test]
fn engine_refuses_small_arena_saying_how_much() {
    let bytes = w1_model();
    let model = Model::parse(&bytes).unwrap();
    let mut arena = vec![0u32; 1000];
    let err = Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).err().unwrap();
    assert_eq!(err, milsd_core::EngineError::ArenaTooSmall { need: 262_720, have: 4000 });
    assert!(err.to_string().contains("262720"));
}

#[test]
fn int8_engine_tracks_float_reference() {
    let bytes = w1_model();
    let model = Model::parse(&bytes).unwrap();
    let float = FloatNetwork::from_model(&model);
    let pixels = frame(3); // not one of the calibration frames
    let q = run(&bytes, &pixels, KernelSet::Optimized);
    let f = float.forward_frame(&pixels);
    let head = model.params(model.head());
    let maps = model.head().spec.out_c;
    for m in 0..maps {
        let (s, zp) = (head.out_scale(m), head.out_zp(m));
        let (mut max_err, mut sum_err, mut lo, mut hi) = (0f32, 0f32, f32::MAX, f32::MIN);
        for (i, &v) in q.iter().enumerate().filter(|(i, _)| i % maps == m) {
            let r = f[i];
            lo = lo.min(r);
            hi = hi.max(r);
            let e = (s * (v as i32 - zp) as f32 - r).abs();
            max_err = max_err.max(e);
            sum_err += e;
        }
        let mean_err = sum_err / (q.len() / maps) as f32;
        let range = hi - lo;
        eprintln!(
            "map {m}: |int8 - float| max {:.2}%, mean {:.3}% of range",
            100.0 * max_err / range,
            100.0 * mean_err / range
        );
        // Stated tolerance, relative to the map's float range: every value within 8%,
        // the mean within 1% (seven layers of int8 rounding on an untrained network;
        // measured max 3.5-5.9%, see the printed figures).
        assert!(max_err <= 0.08 * range, "map {m}: max error {max_err} over range {range}");
        assert!(mean_err <= 0.01 * range, "map {m}: mean error {mean_err} over range {range}");
    }
}

#[test]
fn reference_and_optimized_engines_agree_on_whole_network() {
    let bytes = w1_model();
    let pixels = frame(9);
    assert_eq!(run(&bytes, &pixels, KernelSet::Reference), run(&bytes, &pixels, KernelSet::Optimized));
}

#[test]
fn a_tta_buffer_too_small_is_an_error_not_one_view() {
    use milsd_core::EngineError;
    use milsd_core::decode::TtaAccumulator;
    use milsd_core::pipeline::infer;
    let bytes = w1_model();
    let model = Model::parse(&bytes).unwrap();
    let mut arena = vec![0u32; Plan::plain(&model).arena_bytes().div_ceil(4)];
    let mut engine = Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).unwrap();
    let need = TtaAccumulator::len_for(128, 128, 4);
    let mut short = vec![0i16; need - 1];
    let err = infer(&mut engine, &frame(1), &mut short).err();
    assert_eq!(err, Some(EngineError::TtaBufferTooSmall { need, have: need - 1 }));
    // Empty: one view, deliberately.
    assert!(infer(&mut engine, &frame(1), &mut []).is_ok());
}
