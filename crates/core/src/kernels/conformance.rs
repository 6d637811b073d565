//! Conformance of the optimised kernels with the reference kernels: bit-exact on
//! random shapes, strides, dilations (larger than the input too), channel counts (odd
//! ones included), context inputs of 1x1 layers and values.

use super::{KernelSet, reference, run_layer, scratch_len};
use crate::error::EngineError;
use crate::format::testing::OwnedLayer;
use crate::format::{Layer, LayerKind, LayerSpec};
use proptest::prelude::*;
use std::vec;
use std::vec::Vec;

#[derive(Debug, Clone)]
struct Case {
    spec: LayerSpec,
    shape: (usize, usize, usize),
    in_zp: i32,
    input: Vec<i8>,
    /// The whole context tensor (empty without one).
    context: Vec<i8>,
    weights: Vec<i8>,
    bias: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i32>,
    out_zp: Vec<i32>,
}

fn case() -> impl Strategy<Value = Case> {
    (
        prop_oneof![Just(LayerKind::Conv3x3), Just(LayerKind::Conv1x1)],
        (1usize..=2, prop_oneof![3 => Just(1usize), 2 => 2usize..=5]),
        any::<bool>(),
        any::<bool>(),
        (1usize..=9, 1usize..=9, 1usize..=19),
        1usize..=40,
        // −128 (every MiLSD layer's input) takes the u8 VNNI path where the CPU has it.
        prop_oneof![Just(-128i32), -128i32..=127],
        // A 1x1's context: channels (0: none) and upsampling shift.
        (prop_oneof![Just(0usize), 1usize..=12], 0usize..=3),
    )
        .prop_flat_map(
            |(kind, (stride, dilation), relu, upsample, (h, w, c), out_c, in_zp, (cc, shift))| {
                let spec = match kind {
                    LayerKind::Conv3x3 => {
                        LayerSpec { upsample, ..LayerSpec::conv3x3(c, out_c, stride, relu) }.dilated(dilation)
                    }
                    LayerKind::Conv1x1 if cc > 0 => {
                        LayerSpec::conv1x1(c, out_c, relu).with_context(0, shift, cc)
                    }
                    LayerKind::Conv1x1 => LayerSpec::conv1x1(c, out_c, relu),
                };
                let ctx_len = spec.context.map_or(0, |x| x.coarse(h) * x.coarse(w) * x.channels());
                (
                    proptest::collection::vec(any::<i8>(), h * w * c),
                    proptest::collection::vec(any::<i8>(), ctx_len),
                    proptest::collection::vec(any::<i8>(), out_c * spec.weights_per_channel()),
                    // A file's bias may be any i32: near either end the sums wrap.
                    proptest::collection::vec(
                        prop_oneof![
                            4 => -(1i32 << 17)..(1 << 17),
                            1 => (i32::MAX - (1 << 20))..=i32::MAX,
                            1 => i32::MIN..=(i32::MIN + (1 << 20)),
                        ],
                        out_c,
                    ),
                    proptest::collection::vec((1i32 << 30)..=i32::MAX, out_c),
                    proptest::collection::vec(-14i32..=1, out_c),
                    proptest::collection::vec(-128i32..=127, out_c),
                )
                    .prop_map(move |(input, context, weights, bias, mult, shift, out_zp)| {
                        Case {
                            spec,
                            shape: (h, w, c),
                            in_zp,
                            input,
                            context,
                            weights,
                            bias,
                            mult,
                            shift,
                            out_zp,
                        }
                    })
            },
        )
}

fn owned(c: &Case, upsample: bool, (h, w, _): (usize, usize, usize)) -> OwnedLayer {
    let spec = LayerSpec { upsample, ..c.spec };
    OwnedLayer::new(spec, (h, w), c.in_zp, &c.weights, (&c.bias, &c.mult, &c.shift, &c.out_zp))
}

fn run(set: KernelSet, l: &OwnedLayer, input: &[i8]) -> Vec<i8> {
    run_with_context(set, l, input, &[])
}

fn run_with_context(set: KernelSet, l: &OwnedLayer, input: &[i8], context: &[i8]) -> Vec<i8> {
    let mut out = vec![0i8; l.layer.output_bytes()];
    let mut scratch = vec![0i16; scratch_len(&l.layer)];
    run_layer(set, &l.layer, &l.params(), (input, context), &mut out, &mut scratch).unwrap();
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn optimized_equals_reference(c in case()) {
        let l = owned(&c, c.spec.upsample, c.shape);
        let reference = run_with_context(KernelSet::Reference, &l, &c.input, &c.context);
        let optimized = run_with_context(KernelSet::Optimized, &l, &c.input, &c.context);
        prop_assert_eq!(reference, optimized);
    }

    #[test]
    fn fused_upsample_equals_explicit_upsample(c in case().prop_filter("3x3", |c| c.spec.kind == LayerKind::Conv3x3)) {
        let (h, w, ch) = c.shape;
        let fused = owned(&c, true, c.shape);
        let mut up = vec![0i8; 4 * h * w * ch];
        reference::upsample2x_s8(&c.input, h, w, ch, &mut up);
        let explicit = owned(&c, false, (2 * h, 2 * w, ch));
        prop_assert_eq!(run(KernelSet::Optimized, &fused, &c.input), run(KernelSet::Reference, &explicit, &up));
    }
}

#[test]
fn upsample2x_golden() {
    // [2, 2, 1] → [4, 4, 1], each value repeated in a 2x2 block.
    let mut out = [0i8; 16];
    reference::upsample2x_s8(&[1, 2, 3, 4], 2, 2, 1, &mut out);
    assert_eq!(out, [1, 1, 2, 2, 1, 1, 2, 2, 3, 3, 4, 4, 3, 3, 4, 4]);
}

#[test]
fn conv1x1_context_golden_by_hand() {
    // A 3x3 input of one channel holding 1, 2, … (zp 0) and a 2x2 context (shift 1) of
    // 10, 20, 30, 40; weights [1, 1], multiplier 1: pixel (y, x) is its own value plus
    // context pixel (y / 2, x / 2).
    let spec = LayerSpec::conv1x1(1, 1, false).with_context(0, 1, 1);
    let l = OwnedLayer::new(spec, (3, 3), 0, &[1, 1], (&[0], &[1 << 30], &[1], &[0]));
    let input: Vec<i8> = (1..=9).collect();
    let expect = [11, 12, 23, 14, 15, 26, 37, 38, 49];
    for set in [KernelSet::Reference, KernelSet::Optimized] {
        assert_eq!(run_with_context(set, &l, &input, &[10, 20, 30, 40]), expect);
    }
    let (mut out, mut scratch) = (vec![0i8; 9], vec![0i16; 2]);
    let short =
        run_layer(KernelSet::Optimized, &l.layer, &l.params(), (&input, &[10; 3]), &mut out, &mut scratch);
    assert_eq!(short, Err(EngineError::LayerBuffer { what: "context", need: 4, have: 3 }));
}

#[test]
fn conv3x3_golden_by_hand() {
    // 3x3 input of ones (zp 0), one output channel with all weights 1, bias 0,
    // multiplier 0.5 (shift 0): the centre sees 9 ones → 4.5 → 5 (ties up),
    // a corner sees 4 → 2, an edge 6 → 3.
    let l = OwnedLayer::new(
        LayerSpec::conv3x3(1, 1, 1, false),
        (3, 3),
        0,
        &[1; 9],
        (&[0], &[1 << 30], &[0], &[0]),
    );
    let expect = [2, 3, 2, 3, 5, 3, 2, 3, 2];
    assert_eq!(run(KernelSet::Reference, &l, &[1; 9]), expect);
    assert_eq!(run(KernelSet::Optimized, &l, &[1; 9]), expect);
}

#[test]
fn dilated_conv3x3_golden_by_hand() {
    // 5x5 input holding its column index (zp 0), one output channel with only the
    // right-hand column of taps set to 1, multiplier 1 (2^30 · 2^1). At dilation 2 pixel
    // (y, x) sums column x + 2 over the rows y − 2, y, y + 2 that exist: for the
    // middle row (rows 0, 2, 4 exist) 3·(x + 2) while x + 2 < 5, else 0 (padding).
    let input: Vec<i8> = (0..25).map(|i| (i % 5) as i8).collect();
    let weights = [0, 0, 1, 0, 0, 1, 0, 0, 1];
    let spec = LayerSpec::conv3x3(1, 1, 1, false).dilated(2);
    let l = OwnedLayer::new(spec, (5, 5), 0, &weights, (&[0], &[1 << 30], &[1], &[0]));
    let out = run(KernelSet::Reference, &l, &input);
    assert_eq!(&out[10..15], &[6, 9, 12, 0, 0]);
    // Rows 0 and 1 see rows y and y + 2 only (y − 2 is padding).
    assert_eq!(&out[0..5], &[4, 6, 8, 0, 0]);
    assert_eq!(run(KernelSet::Optimized, &l, &input), out);
}

/// A buffer smaller than the layer needs is refused with the buffer named, for either
/// kernel set, before anything is written.
#[test]
fn run_layer_refuses_buffers_smaller_than_the_layer() {
    let spec = LayerSpec::conv3x3(3, 4, 1, true);
    let c = Case {
        spec,
        shape: (5, 6, 3),
        in_zp: 0,
        input: vec![],
        context: vec![],
        weights: vec![1; 4 * 27],
        bias: vec![0; 4],
        mult: vec![1 << 30; 4],
        shift: vec![0; 4],
        out_zp: vec![0; 4],
    };
    let l = owned(&c, false, c.shape);
    let (input, mut out, mut scratch) =
        (vec![1i8; 5 * 6 * 3], vec![7i8; 5 * 6 * 4], vec![0i16; scratch_len(&l.layer)]);
    for set in [KernelSet::Reference, KernelSet::Optimized] {
        let short = run_layer(set, &l.layer, &l.params(), (&input[1..], &[]), &mut out, &mut scratch);
        assert_eq!(short, Err(EngineError::LayerBuffer { what: "input", need: 90, have: 89 }));
        let short = run_layer(set, &l.layer, &l.params(), (&input, &[]), &mut out[..10], &mut scratch);
        assert_eq!(short, Err(EngineError::LayerBuffer { what: "output", need: 120, have: 10 }));
        assert!(out.iter().all(|&v| v == 7));
    }
    let short =
        run_layer(KernelSet::Optimized, &l.layer, &l.params(), (&input, &[]), &mut out, &mut scratch[..3]);
    assert_eq!(short, Err(EngineError::LayerBuffer { what: "scratch", need: 27, have: 3 }));
    assert!(
        run_layer(KernelSet::Optimized, &l.layer, &l.params(), (&input, &[]), &mut out, &mut scratch).is_ok()
    );
}

/// A layer or parameters whose public fields were changed beyond what the parser
/// accepts are refused, by either kernel set, before any size is computed from the
/// layer's fields (such sizes could overflow) and before anything is written.
#[test]
fn run_layer_refuses_layers_no_model_file_holds() {
    let spec = LayerSpec::conv3x3(3, 4, 1, true);
    let l = OwnedLayer::new(spec, (5, 6), 0, &[1; 4 * 27], (&[0; 4], &[1 << 30; 4], &[1; 4], &[0; 4]));
    // A 1x1 of the same input, its output of the same size (so only the 1x1 rules refuse).
    let one = OwnedLayer::new(
        LayerSpec::conv1x1(3, 4, true),
        (5, 6),
        0,
        &[1; 12],
        (&[0; 4], &[1 << 30; 4], &[0; 4], &[0; 4]),
    );
    type Edit<'l> = (&'l OwnedLayer, fn(&mut Layer));
    let edits: [Edit<'_>; 20] = [
        (&l, |l| l.in_h = usize::MAX),
        (&l, |l| (l.in_h, l.out_h) = (1025, 1025)),
        (&l, |l| l.in_w = 0),
        (&l, |l| l.out_w = usize::MAX / 2),
        (&l, |l| l.out_h = 4), // stride 1 gives 5
        (&l, |l| l.spec.stride = 0),
        (&l, |l| l.spec.stride = usize::MAX),
        (&l, |l| l.spec.dilation = 9),
        (&l, |l| l.spec.dilation = usize::MAX),
        (&l, |l| l.spec.in_c = 513),
        (&l, |l| l.spec.in_c = usize::MAX),
        (&l, |l| l.spec.out_c = 0),
        (&l, |l| l.in_zp = 128),
        (&l, |l| l.in_zp = i32::MIN),
        (&l, |l| l.spec = l.spec.with_context(0, 1, 2)), // only a 1x1 reads a context
        (&one, |l| (l.spec.stride, l.out_h, l.out_w) = (2, 3, 3)),
        (&one, |l| l.spec.dilation = 2),
        (&one, |l| (l.spec.upsample, l.out_h, l.out_w) = (true, 10, 12)),
        // More channels than the parameters hold.
        (&one, |l| l.spec.out_c = 5),
        (&one, |l| l.spec.in_c = 4),
    ];
    let (input, mut out, mut scratch) = (vec![1i8; 5 * 6 * 3], vec![7i8; 10 * 12 * 5], vec![0i16; 27]);
    for (i, (owned, edit)) in edits.iter().enumerate() {
        let mut layer = owned.layer;
        edit(&mut layer);
        for set in [KernelSet::Reference, KernelSet::Optimized] {
            let got = run_layer(set, &layer, &owned.params(), (&input, &[]), &mut out, &mut scratch);
            assert_eq!(got, Err(EngineError::InvalidLayer), "edit {i}");
        }
    }
    // Parameter arrays swapped between fields (shifts of 1 as multipliers, multipliers of
    // 2^30 as shifts), and weights one short.
    let mut swapped = l.params();
    swapped.multiplier = swapped.shift;
    let mut shifted = l.params();
    shifted.shift = shifted.multiplier;
    for p in [swapped, shifted] {
        let got = run_layer(KernelSet::Optimized, &l.layer, &p, (&input, &[]), &mut out, &mut scratch);
        assert_eq!(got, Err(EngineError::InvalidLayer));
    }
    let mut short = l.params();
    short.weights = &short.weights[1..];
    let got = run_layer(KernelSet::Reference, &l.layer, &short, (&input, &[]), &mut out, &mut scratch);
    assert_eq!(got, Err(EngineError::InvalidLayer));
    assert!(out.iter().all(|&v| v == 7));
    assert!(
        run_layer(KernelSet::Reference, &l.layer, &l.params(), (&input, &[]), &mut out, &mut scratch).is_ok()
    );
}
