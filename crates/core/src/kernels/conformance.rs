//! Conformance of the optimised kernels with the reference kernels: bit-exact on
//! random shapes, strides, channel counts (odd ones included) and values.

use super::{KernelSet, reference, run_layer, scratch_len};
use crate::format::LayerKind;
use crate::format::testing::OwnedLayer;
use proptest::prelude::*;
use std::vec;
use std::vec::Vec;

#[derive(Debug, Clone)]
struct Case {
    kind: LayerKind,
    stride: usize,
    relu: bool,
    upsample: bool,
    shape: (usize, usize, usize),
    out_c: usize,
    in_zp: i32,
    input: Vec<i8>,
    weights: Vec<i8>,
    bias: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i32>,
    out_zp: Vec<i32>,
}

fn case() -> impl Strategy<Value = Case> {
    (
        prop_oneof![Just(LayerKind::Conv3x3), Just(LayerKind::Conv1x1)],
        1usize..=2,
        any::<bool>(),
        any::<bool>(),
        (1usize..=9, 1usize..=9, 1usize..=19),
        1usize..=40,
        // −128 (every MiLSD layer's input) takes the u8 VNNI path where the CPU has it.
        prop_oneof![Just(-128i32), -128i32..=127],
    )
        .prop_flat_map(|(kind, stride, relu, upsample, (h, w, c), out_c, in_zp)| {
            let (stride, upsample) = if kind == LayerKind::Conv1x1 { (1, false) } else { (stride, upsample) };
            let k = kind.kernel();
            (
                proptest::collection::vec(any::<i8>(), h * w * c),
                proptest::collection::vec(any::<i8>(), out_c * k * k * c),
                proptest::collection::vec(-(1i32 << 17)..(1 << 17), out_c),
                proptest::collection::vec((1i32 << 30)..=i32::MAX, out_c),
                proptest::collection::vec(-14i32..=1, out_c),
                proptest::collection::vec(-128i32..=127, out_c),
            )
                .prop_map(move |(input, weights, bias, mult, shift, out_zp)| Case {
                    kind,
                    stride,
                    relu,
                    upsample,
                    shape: (h, w, c),
                    out_c,
                    in_zp,
                    input,
                    weights,
                    bias,
                    mult,
                    shift,
                    out_zp,
                })
        })
}

fn owned(c: &Case, upsample: bool, shape: (usize, usize, usize)) -> OwnedLayer {
    OwnedLayer::new(
        c.kind, c.stride, c.relu, upsample, shape, c.out_c, c.in_zp, &c.weights, &c.bias, &c.mult, &c.shift,
        &c.out_zp,
    )
}

fn run(set: KernelSet, l: &OwnedLayer, input: &[i8]) -> Vec<i8> {
    let mut out = vec![0i8; l.layer.output_bytes()];
    let mut scratch = vec![0i16; scratch_len(&l.layer)];
    run_layer(set, &l.layer, &l.params(), input, &mut out, &mut scratch);
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn optimized_equals_reference(c in case()) {
        let l = owned(&c, c.upsample, c.shape);
        let reference = run(KernelSet::Reference, &l, &c.input);
        let optimized = run(KernelSet::Optimized, &l, &c.input);
        prop_assert_eq!(reference, optimized);
    }

    #[test]
    fn fused_upsample_equals_explicit_upsample(c in case().prop_filter("3x3", |c| c.kind == LayerKind::Conv3x3)) {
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
fn conv3x3_golden_by_hand() {
    // 3x3 input of ones (zp 0), one output channel with all weights 1, bias 0,
    // multiplier 0.5 (shift 0): the centre sees 9 ones → 4.5 → 5 (ties up),
    // a corner sees 4 → 2, an edge 6 → 3.
    let l = OwnedLayer::new(
        LayerKind::Conv3x3,
        1,
        false,
        false,
        (3, 3, 1),
        1,
        0,
        &[1; 9],
        &[0],
        &[1 << 30],
        &[0],
        &[0],
    );
    let expect = [2, 3, 2, 3, 5, 3, 2, 3, 2];
    assert_eq!(run(KernelSet::Reference, &l, &[1; 9]), expect);
    assert_eq!(run(KernelSet::Optimized, &l, &[1; 9]), expect);
}
