use super::{channels_from_patch, widen_parts};
use crate::format::{Layer, LayerParams};
use crate::kernels::ContextRow;

/// Optimised 1x1 convolution (stride 1), fused ReLU, over the pixels of `input` (each
/// `main_c` channels). With a context input, pixel `j` is followed by context pixel
/// `(context.x0 + j) >> shift` of the one context row `context.data`. `scratch` holds at
/// least `in_c`.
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
pub fn conv2d_1x1_s8<'a, 'c>(
    layer: &Layer,
    p: &LayerParams<'a>,
    input: &[i8],
    context: ContextRow<'c>,
    output: &mut [i8],
    scratch: &mut [i16],
) {
    let (c, out_c) = (layer.spec.main_c().max(1), layer.spec.out_c.max(1));
    let (shift, cc) = layer.spec.context.map_or((0, 0), |x| (x.shift(), x.channels()));
    let ctx_px = |j: usize| {
        let at = ((context.x0 + j) >> shift) * cc;
        context.data.get(at..at + cc).unwrap_or_default()
    };
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if let Some(patch) = super::vnni_patch(layer, scratch, c + cc) {
        for (j, (src, out)) in input.chunks_exact(c).zip(output.chunks_exact_mut(out_c)).enumerate() {
            let (main, ctx) = patch.split_at_mut(c);
            super::vnni::widen(main, src);
            super::vnni::widen(ctx, ctx_px(j));
            // SAFETY: `vnni_patch` checked the CPU features.
            unsafe { super::vnni::channels(layer, p, patch, out) };
        }
        return;
    }
    let Some(patch) = scratch.get_mut(..c + cc) else {
        debug_assert!(false, "the plan sizes the scratch patch for every layer");
        return;
    };
    let zp = layer.in_zp as i16;
    for (j, (src, out)) in input.chunks_exact(c).zip(output.chunks_exact_mut(out_c)).enumerate() {
        widen_parts(patch, src, ctx_px(j), zp);
        channels_from_patch(layer, p, patch, out);
    }
}
