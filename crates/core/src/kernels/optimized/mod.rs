//! Portable optimised kernels: im2col of one output pixel into an i16 patch with the
//! zero point already subtracted (so padding is plain zeros), then one dot product
//! per output channel over contiguous memory. The i16×i8→i32 dot is the shape that
//! LLVM vectorises to `pmaddwd` on x86 and that maps to SMLAD on Cortex-M. With `std`
//! on x86-64 CPUs with AVX-512 VNNI, layers whose input zero point is −128 use a u8
//! patch and `vpdpbusd` instead (`vnni.rs`), chosen at run time. On the Cortex-M7 with
//! the `dsp` feature, the dot products and the requantization run in inline assembly
//! (`dsp.rs`), arranged per pixel by `cortex_m7.rs`.

mod conv2d_1x1_s8;
mod conv2d_3x3_s8;
#[cfg(all(feature = "dsp", target_arch = "arm"))]
mod cortex_m7;
#[cfg(all(feature = "dsp", target_arch = "arm"))]
mod dsp;
#[cfg(all(feature = "std", target_arch = "x86_64"))]
mod vnni;

pub use conv2d_1x1_s8::conv2d_1x1_s8;
pub use conv2d_3x3_s8::{conv2d_3x3_s8, conv2d_3x3_s8_row};

use crate::format::{Layer, LayerParams};
use crate::kernels::requant_channel;

/// The u8 patch of the VNNI path, when this CPU and layer can take it (input zero
/// point −128): `scratch` (i16 elements) reinterpreted as `len` bytes.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[inline(always)]
fn vnni_patch<'s>(layer: &Layer, scratch: &'s mut [i16], len: usize) -> Option<&'s mut [u8]> {
    if layer.in_zp != -128 || !vnni::available() {
        return None;
    }
    bytemuck::cast_slice_mut::<i16, u8>(scratch).get_mut(..len)
}

/// Sum of `patch[i] · w[i]` in i32. Both slices have the same length.
#[inline(always)]
fn dot(patch: &[i16], w: &[i8]) -> i32 {
    patch.iter().zip(w).map(|(&a, &b)| a as i32 * b as i32).sum()
}

/// Compute every output channel of one pixel from its patch. On the Cortex-M7 DSP path
/// a patch whose taps do not come in fours of channels (an input channel count that is
/// not a multiple of four) is put into SMLAD order here, hence `&mut`.
#[inline(always)]
fn channels_from_patch<'a>(layer: &Layer, p: &LayerParams<'a>, patch: &mut [i16], out: &mut [i8]) {
    let kc = patch.len();
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        if !layer.spec.in_c.is_multiple_of(4) {
            dsp::order_for_smlad(patch);
        }
        let patch = &*patch;
        if let Ok(words) = bytemuck::try_cast_slice::<i16, u32>(patch.get(..kc & !1).unwrap_or_default()) {
            return cortex_m7::channels(layer, p, out, kc, |ws, acc| {
                cortex_m7::dots(patch, words, ws, kc, acc)
            });
        }
    }
    for (oc, (o, w)) in out.iter_mut().zip(p.weights.chunks_exact(kc.max(1))).enumerate() {
        let acc = p.bias.get(oc).wrapping_add(dot(patch, w));
        *o = requant_channel(layer, p, oc, acc);
    }
}

/// A pixel's patch from its main input and its context pixel (empty without one): both
/// widened minus the zero point they share, in the order [`channels_from_patch`] reads.
#[inline(always)]
fn widen_parts(dst: &mut [i16], main: &[i8], context: &[i8], zp: i16) {
    if context.is_empty() {
        return widen_minus_zp(dst, main, zp);
    }
    let (a, b) = dst.split_at_mut(main.len().min(dst.len()));
    widen_natural(a, main, zp);
    widen_natural(b, context, zp);
    // The dot products read a patch of a multiple of four in SMLAD order (others are
    // put in it by `channels_from_patch`).
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    if dst.len().is_multiple_of(4) {
        dsp::order_for_smlad(dst);
    }
}

/// `dst[i] = src[i] − zp` widened to i16, in natural order on every target.
#[inline(always)]
fn widen_natural(dst: &mut [i16], src: &[i8], zp: i16) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = s as i16 - zp;
    }
}

/// `dst[i] = src[i] − zp` widened to i16 (on the Cortex-M7 DSP path, in SMLAD order
/// when the length is a multiple of four; the dot products then read it that way).
#[inline(always)]
fn widen_minus_zp(dst: &mut [i16], src: &[i8], zp: i16) {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    if dst.len().is_multiple_of(4) {
        return dsp::widen_minus_zp(dst, src, zp);
    }
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = s as i16 - zp;
    }
}
