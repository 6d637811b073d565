use super::{channels_from_patch, widen_minus_zp};
use crate::format::{Layer, LayerParams};

/// Optimised 3x3 convolution, pad 1, stride 1/2, fused ReLU and fused nearest x2
/// upsampling of the input. `scratch` holds at least `9 · in_c` elements.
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
pub fn conv2d_3x3_s8<'a>(
    layer: &Layer,
    p: &LayerParams<'a>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [i16],
) {
    let c = layer.in_c;
    let kc = 9 * c;
    let Some(patch) = scratch.get_mut(..kc) else {
        return;
    };
    let shift = layer.upsample as usize;
    let (vh, vw) = (layer.in_h << shift, layer.in_w << shift);
    let zp = layer.in_zp as i16;
    for oy in 0..layer.out_h {
        for ox in 0..layer.out_w {
            for ky in 0..3 {
                let iy = (oy * layer.stride + ky).wrapping_sub(1);
                for kx in 0..3 {
                    let ix = (ox * layer.stride + kx).wrapping_sub(1);
                    let dst = &mut patch[(ky * 3 + kx) * c..][..c];
                    // wrapping_sub turns −1 into usize::MAX, so one compare covers both edges.
                    if iy >= vh || ix >= vw {
                        dst.fill(0);
                    } else {
                        let src = ((iy >> shift) * layer.in_w + (ix >> shift)) * c;
                        widen_minus_zp(dst, &input[src..src + c], zp);
                    }
                }
            }
            let o = (oy * layer.out_w + ox) * layer.out_c;
            channels_from_patch(layer, p, patch, &mut output[o..o + layer.out_c]);
        }
    }
}
