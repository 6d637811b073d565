//! Portable optimised kernels: im2col of one output pixel into an i16 patch with the
//! zero point already subtracted (so padding is plain zeros), then one dot product
//! per output channel over contiguous memory. The i16×i8→i32 dot is the shape that
//! LLVM vectorises to `pmaddwd` on x86 and that maps to SMLAD on Cortex-M. With `std`
//! on x86-64 CPUs with AVX-512 VNNI, layers whose input zero point is −128 use a u8
//! patch and `vpdpbusd` instead (`vnni.rs`), chosen at run time.

mod conv2d_1x1_s8;
mod conv2d_3x3_s8;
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
/// a patch whose taps do not come in fours of channels (the first layer's single
/// channel) is put into SMLAD order here, hence `&mut`.
#[inline(always)]
fn channels_from_patch(layer: &Layer, p: &LayerParams<'_>, patch: &mut [i16], out: &mut [i8]) {
    let kc = patch.len();
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        if !layer.in_c.is_multiple_of(4) {
            dsp::order_for_smlad(patch);
        }
        let patch = &*patch;
        if let Ok(words) = bytemuck::try_cast_slice::<i16, u32>(&patch[..kc & !1]) {
            if let (9, Ok(w8), &[.., p8]) = (kc, <&[u32; 4]>::try_from(words), patch) {
                for (k, (o, w)) in out.iter_mut().zip(p.weights.chunks_exact(9)).enumerate() {
                    let Ok(w) = <&[i8; 9]>::try_from(w) else { return };
                    *o = requant_channel(layer, p, k, p.bias.get(k).wrapping_add(dsp::dot9(w8, p8, w)));
                }
                return;
            }
            let full = out.len() / 4 * 4;
            let (head, tail) = out.split_at_mut(full);
            for (b, (o4, w4)) in head.chunks_exact_mut(4).zip(p.weights.chunks_exact(4 * kc)).enumerate() {
                requant4(layer, p, b * 4, dsp::dot4(patch, words, w4, kc), o4);
            }
            for (k, o) in tail.iter_mut().enumerate() {
                let oc = full + k;
                let w = p.weights.get(oc * kc..(oc + 1) * kc).unwrap_or(&[]);
                let acc = dsp::dot1(patch, words, w);
                *o = requant_channel(layer, p, oc, p.bias.get(oc).wrapping_add(acc));
            }
            return;
        }
    }
    for (oc, (o, w)) in out.iter_mut().zip(p.weights.chunks_exact(kc)).enumerate() {
        let acc = p.bias.get(oc).wrapping_add(dot(patch, w));
        *o = requant_channel(layer, p, oc, acc);
    }
}

/// Requantize the accumulators of output channels `oc..oc + 4` (bias not yet added),
/// reading each per-channel array once for the four.
#[cfg(all(feature = "dsp", target_arch = "arm"))]
#[inline(always)]
fn requant4(layer: &Layer, p: &LayerParams<'_>, oc: usize, acc: [i32; 4], out: &mut [i8]) {
    let (bias, mult, shift, zp) = (p.bias.get4(oc), p.multiplier.get4(oc), p.shift.get4(oc), p.out_zp4(oc));
    for (k, o) in out.iter_mut().enumerate().take(4) {
        let act_min = if layer.relu { zp[k].max(-128) } else { -128 };
        *o = crate::quant::requantize(acc[k].wrapping_add(bias[k]), mult[k], shift[k], zp[k], act_min);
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
