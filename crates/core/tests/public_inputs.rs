//! The core never panics on any input: values the public types allow (their fields are
//! public, and not only what `Model::parse` yields) reach the decoder, the TTA
//! accumulator, the verifier, the parameter readers and the arena planner without a
//! panic (the kernels' entry refuses such layers: `kernels/conformance.rs`). The test build
//! checks integer overflow, which the release build (proven panic-free on the
//! Cortex-M7) does not.

use milsd_core::decode::{TtaAccumulator, View, decode_heatmap};
use milsd_core::plan::VerifierNeeds;
use milsd_core::verify::{Grid, Sampling, features_f32, pool_int8, score};
use milsd_core::{Context, DecodeOptions, HeadMaps, LayerSpec, Model, Plan, Representation, Segment, decode};

fn maps(data: &[i8], (height, width, maps): (usize, usize, usize), r: Representation) -> HeadMaps<'_> {
    HeadMaps { data, rows: height.min(2), height, width, maps, quant: [(0.1, 0); 8], representation: r }
}

#[test]
fn head_maps_of_any_shape_decode_without_a_panic() {
    let mut out = [Segment::default(); 4];
    let opts = DecodeOptions::default();
    // Shapes whose arithmetic overflows in few cells (the decoder visits every cell).
    for shape in [(2, 2, usize::MAX), (2, usize::MAX / 2, 4), (0, 0, 0), (3, 0, 4)] {
        let m = maps(&[], shape, Representation::FClip);
        if shape.1 < 16 {
            decode(&m, &opts, &mut out);
        }
        assert_eq!(m.q(1, usize::MAX, 3), i8::MIN, "read past the data as missing");
    }
    for shape in [(usize::MAX, 2, 1), (2, 2, usize::MAX), (0, 0, 1)] {
        let heat = maps(&[], shape, Representation::Heatmap);
        assert_eq!(decode_heatmap(&heat, &opts, &mut [0u16; 64], &mut out), 0);
    }
}

#[test]
fn tta_accumulators_of_any_shape_take_maps_without_a_panic() {
    assert_eq!(TtaAccumulator::len_for(usize::MAX, 2, 2), usize::MAX);
    for view in View::ALL {
        assert!(matches!(view.source(0, 0, 0, 0), (_, _)));
    }
    let quant = [(0.1, 0); 8];
    for shape in [(1, 0, 4), (0, usize::MAX, 2), (2, 2, 0)] {
        let mut buf = [0i16; 16];
        let Some(mut acc) = TtaAccumulator::with_shape(&mut buf, shape, quant, Representation::FClip) else {
            continue;
        };
        for view in View::ALL {
            acc.add_row(view, 0, &[]);
            acc.add(view, &maps(&[], shape, Representation::FClip));
        }
    }
    assert!(
        TtaAccumulator::with_shape(&mut [0i16; 16], (usize::MAX, 2, 2), quant, Representation::FClip)
            .is_none()
    );
}

#[test]
fn the_verifier_pools_any_grid_and_scores_any_verifier_without_a_panic() {
    let data = [1i8; 64];
    let grid = |height: usize, width: usize, channels: usize| Grid {
        data: &data,
        ring_rows: height.min(4),
        height,
        width,
        channels,
        quant: [(0.1, 0); 8],
        uniform: true,
    };
    let segs = [
        Segment { x1: 0.0, y1: 0.0, x2: 127.0, y2: 127.0, score: 0.5 },
        Segment { x1: f32::INFINITY, y1: 1e30, x2: f32::NAN, y2: -1e30, score: f32::NAN },
    ];
    let samplings = [
        Sampling { samples: 8, bins: usize::MAX, head_width: 128 },
        Sampling { samples: 8, bins: 4, head_width: 0 },
    ];
    // Few channels each where rows are sampled (every channel of a sample is visited).
    let grids = [grid(4, usize::MAX / 2, 2), grid(2, usize::MAX, 2), grid(0, 4, usize::MAX), grid(4, 4, 2)];
    for s in samplings {
        for seg in &segs {
            for pair in grids.windows(2) {
                let mut pooled = [0i8; 32];
                pool_int8(s, seg, [&pair[0], &pair[1]], [&(0..4), &(0..usize::MAX)], &|_| 0.1, &mut pooled);
                features_f32(s, seg, [&pair[0], &pair[1]], &mut [0f32; 32]);
            }
        }
    }
    let bytes =
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/milsd-w1-v6.milsd")).unwrap();
    let model = Model::parse(&bytes).unwrap();
    let mut v = *model.verifier().expect("the default model has a verifier");
    for features in [0, 3, usize::MAX] {
        v.features = features;
        let p = score(&model, &v, &segs[0], &mut [0i8; 256], &mut [0i16; 256]);
        assert!(p.is_finite());
    }
    let head = model.params(model.head());
    assert_eq!((head.out_zp(usize::MAX), head.out_scale(usize::MAX)), (0, 0.0));
    assert_eq!((head.bias.get(usize::MAX), head.weight_scale.get(usize::MAX)), (0, 0.0));
}

#[test]
fn a_context_past_the_largest_is_the_largest() {
    let c = Context::new(0, 64, 1);
    assert_eq!(c.shift(), milsd_core::layer::MAX_CONTEXT_SHIFT);
    assert_eq!(c.coarse(17), 3);
    // A layer or channel count past the stored widths is not wrapped to a small one.
    let far = Context::new(256, 0, 65_536 + 3);
    assert_eq!((far.layer(), far.channels()), (255, 65_535));
}

#[test]
fn layer_descriptions_of_any_size_plan_without_a_panic() {
    // Sizes saturate: no buffer fits a plan of sizes beyond what a model file holds.
    let huge =
        LayerSpec { in_c: usize::MAX, out_c: usize::MAX, ..LayerSpec::conv3x3(1, 1, 0, true).upsampled() };
    assert_eq!((huge.weights_per_channel(), huge.parameters()), (usize::MAX, usize::MAX));
    assert_eq!(huge.out_size((usize::MAX, 3)), (usize::MAX, 6));
    assert_eq!(huge.macs((usize::MAX, 3)), u64::MAX);
    assert_eq!(LayerSpec::conv1x1(usize::MAX, 1, false).with_context(0, 9, 5).in_c, usize::MAX);
    let branch = LayerSpec::conv1x1(1, 1, false).reading(0).with_context(1, 1, 1);
    let layers = [(&huge, usize::MAX), (&branch, usize::MAX), (&huge, usize::MAX - 1), (&branch, 3)];
    let needs = VerifierNeeds::of(usize::MAX, [huge, branch].iter());
    assert_eq!(needs, VerifierNeeds { work_bytes: usize::MAX, scratch: usize::MAX });
    for n in 0..=layers.len() {
        for verifier in [None, Some(needs)] {
            let plan = Plan::from_sizes(usize::MAX - 2, layers.iter().copied().take(n), verifier);
            assert!(plan.arena_bytes() >= usize::MAX - 2, "{n} layers");
            assert!((0..plan.buffer_count()).all(|i| plan.buffer(i).end() <= plan.arena_bytes()));
        }
    }
    // A parsed layer whose public shape fields were changed.
    let bytes =
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/milsd-w1-v6.milsd")).unwrap();
    let model = Model::parse(&bytes).unwrap();
    let mut layer = *model.layer(5).expect("the default model's 1x1 reduce");
    (layer.in_h, layer.in_w, layer.out_h, layer.out_w) = (usize::MAX, 2, 3, usize::MAX);
    layer.spec = layer.spec.with_context(0, 0, usize::MAX);
    assert_eq!((layer.input_bytes(), layer.output_bytes()), (usize::MAX, usize::MAX));
    assert_eq!((layer.context_bytes(), layer.macs()), (usize::MAX, u64::MAX));
    // Its per-channel arrays, were they that long, would pass the file's end: they are
    // empty (run_layer then refuses them).
    layer.spec.out_c = usize::MAX;
    let p = model.params(&layer);
    assert!(p.bias.is_empty() && p.multiplier.is_empty() && p.shift.is_empty() && p.weight_scale.is_empty());
    assert_eq!(p.out_zp(0), 0);
}
