use super::{channels_from_patch, widen_minus_zp};
use crate::format::{Layer, LayerParams};

/// Optimised 1x1 convolution (stride 1), fused ReLU. `scratch` holds at least `in_c`.
// Same code compiled per ISA level; the dispatcher the macro generates is the only
// `unsafe` here (calling a `target_feature` function after detecting the feature).
#[cfg_attr(feature = "std", allow(unsafe_code))]
#[cfg_attr(
    feature = "std",
    multiversion::multiversion(targets(
        "x86_64+avx512f+avx512bw+avx512vl+avx2+fma",
        "x86_64+avx2+fma",
        "x86_64+sse4.1"
    ))
)]
pub fn conv2d_1x1_s8<'a>(
    layer: &Layer,
    p: &LayerParams<'a>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [i16],
) {
    let c = layer.spec.in_c;
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if let Some(patch) = super::vnni_patch(layer, scratch, c) {
        for (src, out) in input.chunks_exact(c).zip(output.chunks_exact_mut(layer.spec.out_c)) {
            super::vnni::widen(patch, src);
            // SAFETY: `vnni_patch` checked the CPU features.
            unsafe { super::vnni::channels(layer, p, patch, out) };
        }
        return;
    }
    let Some(patch) = scratch.get_mut(..c) else {
        debug_assert!(false, "the plan sizes the scratch patch for every layer");
        return;
    };
    let zp = layer.in_zp as i16;
    for (src, out) in input.chunks_exact(c.max(1)).zip(output.chunks_exact_mut(layer.spec.out_c.max(1))) {
        widen_minus_zp(patch, src, zp);
        channels_from_patch(layer, p, patch, out);
    }
}
