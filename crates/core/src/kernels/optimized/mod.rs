//! Portable optimised kernels: im2col of one output pixel into an i16 patch with the
//! zero point already subtracted (so padding is plain zeros), then one dot product
//! per output channel over contiguous memory. The i16×i8→i32 dot is the shape that
//! LLVM vectorises to `pmaddwd` on x86 and that maps to SMLAD on Cortex-M.

mod conv2d_1x1_s8;
mod conv2d_3x3_s8;

pub use conv2d_1x1_s8::conv2d_1x1_s8;
pub use conv2d_3x3_s8::conv2d_3x3_s8;

use crate::format::{Layer, LayerParams};
use crate::kernels::requant_channel;

/// Sum of `patch[i] · w[i]` in i32. Both slices have the same length.
#[inline(always)]
fn dot(patch: &[i16], w: &[i8]) -> i32 {
    patch.iter().zip(w).map(|(&a, &b)| a as i32 * b as i32).sum()
}

/// Compute every output channel of one pixel from its patch.
#[inline(always)]
fn channels_from_patch(layer: &Layer, p: &LayerParams<'_>, patch: &[i16], out: &mut [i8]) {
    let kc = patch.len();
    for (oc, (o, w)) in out.iter_mut().zip(p.weights.chunks_exact(kc)).enumerate() {
        let acc = p.bias.get(oc).wrapping_add(dot(patch, w));
        *o = requant_channel(layer, p, oc, acc);
    }
}

/// `dst[i] = src[i] − zp` widened to i16.
#[inline(always)]
fn widen_minus_zp(dst: &mut [i16], src: &[i8], zp: i16) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = s as i16 - zp;
    }
}
